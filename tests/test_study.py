"""`orchestrator study`: the sweep, the fitted orders, the error budget, failures, Dask."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import ConfigurationError
from orchestrator.master.adaptive import Estimator, SmoothEstimate
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.exchange import ExchangeMode
from orchestrator.references.models import ReferenceModel
from orchestrator.studies.runners import LocalRunner, TaskFailure, run_task
from orchestrator.studies.study import (CosimTask, Scheme, StudyConfig, asymptotic_fit, reference_overrides, run_study,
                                 schemes)
from orchestrator.studies.report import write_study
from orchestrator.systems.system import BuiltinSystem, Endpoint

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STEPS = (0.2, 0.1, 0.05)


def config(fmu_dir: Path, **changes) -> StudyConfig:
    base = StudyConfig(system=BuiltinSystem.ADVECTION_MSD.build(fmu_dir), steps=STEPS,
                       schemes=schemes([Algorithm.JACOBI], [0, 1], [ExchangeMode.ORDERED]),
                       reference=ReferenceModel.PDE_ODE, stop=20.0, budget_ns=(20, 40, 80))
    return replace(base, **changes)


@pytest.fixture(scope="module")
def study(fmu_dir):
    return run_study(config(fmu_dir), LocalRunner(jobs=2))


@pytest.mark.slow
def test_fitted_orders_are_one_and_two(study):
    order = {o.scheme.extrapolation: o.order for o in study.orders}
    # theory: hold 1, step-averaged linear 2; measured 0.99 and 2.00 on [0, 20] (bands +-0.15)
    assert 0.85 <= order[0] <= 1.15
    assert 1.85 <= order[1] <= 2.15


def test_error_budget_discretisation_falls_with_n(study):
    d = study.discretisation
    assert d[20] > d[40] > d[80]
    # first-order upwind: halves per doubling of n (measured 2.02, 2.01); band 1.7..2.3
    for a, b in ((20, 40), (40, 80)):
        assert 1.7 <= d[a] / d[b] <= 2.3
    # the coupling error hardly depends on n: the same scheme and step within 20 % across n
    by_n = {(b.n, b.scheme.extrapolation, b.step): b.coupling for b in study.budget}
    for k in (0, 1):
        for h in STEPS:
            assert by_n[(80, k, h)] == pytest.approx(by_n[(20, k, h)], rel=0.2)


@pytest.mark.slow
def test_files_of_a_study(study, tmp_path):
    paths = write_study(study, tmp_path)
    names = {p.name for p in paths}
    assert names == {"errors.csv", "orders.csv", "budget.csv", "error_vs_step.png", "error_vs_cost.png",
                     "error_budget.png", "model_motion.png", "model_field.png", "report.md"}
    for p in paths:
        if p.suffix == ".png":
            data = p.read_bytes()
            assert data.startswith(PNG_MAGIC) and len(data) > 20_000
    with (tmp_path / "errors.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:7] == ["algorithm", "extrapolation", "exchange", "step", "error_max", "error_rms", "wall_s"]
    assert len(rows) == 2 * len(STEPS) and all(r["status"] == "ok" for r in rows)
    report = (tmp_path / "report.md").read_text()
    first = study.rows[0]
    assert f"{first.error_max:.3g}" in report  # the report's numbers come from the run
    assert "discretisation error falls by" in report
    # the momentum balance of every run: largest per-step residual, in errors.csv and the report
    assert all(r["balance"] == "momentum_residual" and float(r["balance_residual_max"]) > 0 for r in rows)
    assert "## Balance: `momentum_residual`" in report
    assert "![the field](model_field.png)" in report
    # the picture is the reference itself: its q at the picture's times
    picture = study.picture
    assert picture.field.shape == (picture.times.size, 20)
    np.testing.assert_allclose(picture.field[:, 0], 0.5 * np.sin(-picture.times), atol=1e-15)  # node 0: U(t)
    hold = [r for r in study.rows if r.scheme.extrapolation == 0]
    # per step O(H^2) with the hold (measured ratio 4.0 per halving of H)
    assert 3.0 <= hold[0].balance.largest / hold[1].balance.largest <= 5.0


def test_asymptotic_range_drops_the_pre_asymptotic_step():
    steps = [0.8, 0.4, 0.2, 0.1, 0.05]
    errors = [5.0, 0.5 * 0.4**2 * 1.8, 0.5 * 0.2**2, 0.5 * 0.1**2, 0.5 * 0.05**2]  # the two largest are off
    order, used, local = asymptotic_fit(steps, errors)
    assert order == pytest.approx(2.0, abs=1e-12)
    assert used == (0.05, 0.1, 0.2)
    assert asymptotic_fit([0.1], [1e-3])[0] is None


class FailingOne(LocalRunner):
    """Runs the study's tasks, but one co-simulation gets an FMU that fails (fluid n = 1)."""

    def __init__(self, victim: tuple[Scheme, float]) -> None:
        super().__init__(jobs=1)
        self.victim = victim

    def map(self, tasks, label):
        broken = [replace(t, system=t.system.with_parameters({Endpoint("fluid", "n"): 1}))
                  if isinstance(t, CosimTask) and (t.scheme, t.step) == self.victim and t.n is None else t
                  for t in tasks]
        return super().map(broken, label)


@pytest.mark.slow
def test_a_failing_run_is_reported_and_the_others_finish(fmu_dir, tmp_path):
    cfg = config(fmu_dir, budget_ns=())
    victim = (cfg.schemes[1], 0.1)
    result = run_study(cfg, FailingOne(victim))
    failed = [r for r in result.rows if r.failure]
    assert [(r.scheme, r.step) for r in failed] == [victim]
    assert "n = 1 must be an integer >= 2" in failed[0].failure
    assert all(np.isfinite(r.error_max) for r in result.rows if not r.failure)
    write_study(result, tmp_path)
    with (tmp_path / "errors.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(cfg.schemes) * len(STEPS)
    bad = [r for r in rows if r["status"] == "failed"]
    assert len(bad) == 1 and "n = 1" in bad[0]["message"]
    report = (tmp_path / "report.md").read_text()
    assert "## Failed runs" in report and "n = 1 must be an integer" in report
    # the order of the broken scheme is fitted on the two steps that finished
    fit = next(o for o in result.orders if o.scheme == victim[0])
    assert fit.steps_used == (0.05, 0.2)


def test_run_task_turns_exceptions_into_failures():
    class Boom:
        def run(self):
            raise RuntimeError("boom")

    assert run_task(Boom()) == TaskFailure("RuntimeError", "boom")


DASK_SCRIPT = """
import sys
from pathlib import Path
import distributed
from orchestrator.studies.runners import DaskRunner, LocalRunner
from orchestrator.studies.study import run_study
from tests.test_study import config

cfg = config(Path(sys.argv[1]), steps=(0.2, 0.1), budget_ns=(), stop=10.0)
local = run_study(cfg, LocalRunner(jobs=1))
with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                              dashboard_address=None) as cluster, distributed.Client(cluster) as client:
    remote = run_study(cfg, DaskRunner(client))
same = [(r.scheme, r.step, r.error_max, r.error_rms) for r in remote.rows] == \\
       [(r.scheme, r.step, r.error_max, r.error_rms) for r in local.rows]
print("SAME" if same else f"DIFFERENT: {remote.rows} vs {local.rows}", flush=True)
"""


@pytest.mark.slow
def test_dask_cluster_gives_the_same_table(fmu_dir):
    # Its own process: Dask's cluster threads and exit-time clean-up (a tornado timeout seen
    # once under load, printed after pytest's summary) stay out of the test session.
    pytest.importorskip("distributed", reason="the distributed extra is not installed")
    done = subprocess.run([sys.executable, "-c", DASK_SCRIPT, str(fmu_dir)], capture_output=True, text=True,
                          timeout=300, cwd=Path(__file__).resolve().parent.parent)
    # same runs, same deterministic numbers: identical errors (wall times differ)
    assert "SAME" in done.stdout.splitlines(), done.stdout + done.stderr


@pytest.mark.slow
def test_adaptive_series_beside_the_fixed_steps(fmu_dir, tmp_path):
    cfg = replace(config(fmu_dir, budget_ns=(), stop=10.0), adaptive_tolerances=(1e-2, 1e-3),
                  schemes=schemes([Algorithm.JACOBI], [1], [ExchangeMode.ORDERED]),
                  adaptive_estimators=(Estimator.INTERFACE, Estimator.BALANCE))
    result = run_study(cfg, LocalRunner(jobs=1))
    assert [(a.estimator, a.tolerance) for a in result.adaptive] == [
        (e, tol) for e in (Estimator.INTERFACE, Estimator.BALANCE) for tol in (1e-2, 1e-3)]
    assert all(a.failure is None and a.accepted > 0 for a in result.adaptive)
    # a tighter tolerance costs more doSteps and gives a smaller error (error per step: theory
    # TOL^(2/3) for k = 1, 4.6x per decade; 3x leaves room for the controller)
    for loose, tight in (result.adaptive[:2], result.adaptive[2:]):
        assert tight.do_steps > loose.do_steps and tight.error_max < loose.error_max / 3
    paths = write_study(result, tmp_path)
    assert (tmp_path / "adaptive.csv") in paths
    with (tmp_path / "adaptive.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["estimator"], float(r["tolerance"])) for r in rows] == [
        (e.value, tol) for e in (Estimator.INTERFACE, Estimator.BALANCE) for tol in (1e-2, 1e-3)]
    assert "## Adaptive macro step" in (tmp_path / "report.md").read_text()


@pytest.mark.slow
def test_adaptive_series_per_ripple_time(fmu_dir, tmp_path):
    cfg = replace(config(fmu_dir, budget_ns=(), stop=10.0), adaptive_tolerances=(1e-3,),
                  schemes=schemes([Algorithm.JACOBI], [2], [ExchangeMode.ORDERED]), adaptive_ripple_times=(0.0, 0.1))
    result = run_study(cfg, LocalRunner(jobs=1))
    assert [(a.ripple_time, a.series) for a in result.adaptive] == [(0.0, "interface"),
                                                                    (0.1, "interface, ripple 0.1 s")]
    assert all(a.failure is None and a.accepted > 0 for a in result.adaptive)
    write_study(result, tmp_path)
    with (tmp_path / "adaptive.csv").open() as f:
        assert [float(r["ripple_time"]) for r in csv.DictReader(f)] == [0.0, 0.1]
    assert "| interface, ripple 0.1 s | 0.001 |" in (tmp_path / "report.md").read_text()


@pytest.mark.slow
def test_the_report_names_adaptive_runs_that_lose_to_the_fixed_step(fmu_dir, tmp_path):
    # k = 2 at TOL 1e-5 on the paper's case, estimated from u_q itself (smooth off): the estimate
    # follows the kinks of u(q(t)) and loses (measured 1.50x the fixed step at equal doSteps,
    # interpolated, on an Intel Xeon; 1.48x on an AMD EPYC: the accepted steps follow the
    # platform's last bits); the report says so and points at the smooth companion and the
    # ripple filter. From u_q_smooth (auto) it wins (0.61x) and is not named. Asserted: a loss
    # of at least 1.3x, well clear of both platforms' figures and of 1.
    cfg = replace(config(fmu_dir, budget_ns=(), stop=50.0, steps=(0.1, 0.05, 0.025)), adaptive_tolerances=(1e-5,),
                  schemes=schemes([Algorithm.JACOBI], [2], [ExchangeMode.ORDERED]),
                  adaptive_smooth_estimates=(SmoothEstimate.AUTO, SmoothEstimate.OFF))
    write_study(run_study(cfg, LocalRunner(jobs=1)), tmp_path)
    report = (tmp_path / "report.md").read_text()
    named = re.search(r"A fixed step of the same cost was more accurate for: jacobi k=2 ordered "
                      r"\(interface, smooth off\) at TOL 1e-05: ([0-9.]+)x\.", report)
    assert named and float(named.group(1)) >= 1.3, report
    assert "--adaptive-smooth-estimates auto" in report and "--adaptive-ripple-times 0,0.1" in report
    assert "At loose TOL" not in report


@pytest.mark.slow
def test_the_report_explains_a_small_loss_at_loose_tol(fmu_dir, tmp_path):
    # The hold at TOL 3e-2 on the paper's case: measured 1.02x the fixed step at equal doSteps
    # (docs/adaptive.md, "At loose TOL"); the report names it and says why, without the kinks' advice.
    cfg = replace(config(fmu_dir, budget_ns=(), stop=50.0, steps=(0.4, 0.2, 0.1)), adaptive_tolerances=(3e-2,),
                  schemes=schemes([Algorithm.JACOBI], [0], [ExchangeMode.ORDERED]))
    write_study(run_study(cfg, LocalRunner(jobs=1)), tmp_path)
    report = (tmp_path / "report.md").read_text()
    assert ("A fixed step of the same cost was more accurate for: jacobi k=0 ordered (interface) at TOL 0.03: "
            "1.02x.") in report
    assert "docs/adaptive.md, \"At loose TOL\"" in report and "--adaptive-ripple-times" not in report


@pytest.mark.parametrize("times, message", [((-0.1,), "--adaptive-ripple-times: -0.1"), ((), "--adaptive-ripple-times")])
def test_bad_adaptive_ripple_times(fmu_dir, times, message):
    with pytest.raises(ConfigurationError, match=message):
        replace(config(fmu_dir, budget_ns=()), adaptive_tolerances=(1e-3,), adaptive_ripple_times=times)


def test_balance_estimator_needs_a_system_with_a_balance(fmu_dir):
    with pytest.raises(ConfigurationError, match="--adaptive-estimators balance: system 'wave-msd' declares no balance"):
        StudyConfig(system=BuiltinSystem.WAVE_MSD.build(fmu_dir), steps=STEPS,
                    schemes=schemes([Algorithm.JACOBI], [0], [ExchangeMode.ORDERED]),
                    reference=ReferenceModel.TRAVELLING_WAVE, adaptive_tolerances=(1e-3,),
                    adaptive_estimators=(Estimator.BALANCE,))


def test_reference_gets_the_systems_parameters(fmu_dir):
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir).with_parameters(
        {Endpoint("fluid", "n"): 40, Endpoint("body", "m"): 2.0})
    overrides = dict(reference_overrides(system, ReferenceModel.PDE_ODE))
    assert overrides["n"] == 40 and overrides["m"] == 2.0
    assert "n" not in dict(reference_overrides(system, ReferenceModel.CHARACTERISTICS))  # no grid there
    clash = system.with_parameters({Endpoint("fluid", "h"): 2.0, Endpoint("body", "h"): 1.5})
    with pytest.raises(ConfigurationError, match=r"fluid.h = 2.0 and body.h = 1.5 differ"):
        reference_overrides(clash, ReferenceModel.PDE_ODE)


@pytest.mark.slow
def test_cli_study_of_the_burgers_fluid(fmu_dir, tmp_path, capsys):
    from orchestrator.cli import main

    out = tmp_path / "burgers"
    assert main(["--build-dir", str(fmu_dir.parent), "study", "advection-msd", "--set", "fluid.equation=1",
                 "--set", "fluid.U0=1", "--set", "body.q_rest=-0.5", "--steps", "0.2,0.1,0.05",
                 "--algorithms", "jacobi", "--extrapolation", "0", "--exchange", "ordered", "--stop", "20",
                 "--output-dir", str(out)]) == 0
    assert not (out / "budget.csv").exists()   # the budget needs linear advection: skipped
    with (out / "errors.csv").open() as f:
        errors = [float(r["error_max"]) for r in csv.DictReader(f)]
    # against pde-ode with the same Burgers fluid: the hold's first order (measured ~2.0 per
    # halving on [0, 50]); a reference of the linear fluid would leave an O(1) gap instead
    assert errors[0] < 0.1 and all(1.7 <= a / b <= 2.3 for a, b in zip(errors, errors[1:])), errors
    report = (out / "report.md").read_text()
    assert "`fluid`: " in report and "equation = 1" in report and "U0 = 1" in report
