"""The adaptive macro step: estimator, PI controller, rollback, limits; mocks and real FMUs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator import references
from orchestrator.adaptive import PIController, StepControl, StepSizeError
from orchestrator.cli import main
from orchestrator.compare import error_against
from orchestrator.errors import ConfigurationError
from orchestrator.execution import Execution, MasterOptions, Recorder, simulate
from orchestrator.system import BuiltinSystem

from . import mocks


def adaptive_mock(tolerance: float, stop: float = 10.0, **control) -> tuple[Recorder, object, object]:
    plant, source = mocks.plant(), mocks.source()
    execution = Execution([plant, source], mocks.plant_source_connections(), MasterOptions(step=1.0, extrapolation=1))
    for s in (plant, source):
        s.initialize(0.0, stop, {})
    rec = Recorder()
    stats = execution.run_adaptive(0.0, stop, StepControl(tolerance, **control), [rec])
    return rec, stats, plant


def test_error_falls_in_proportion_to_the_tolerance():
    errors = []
    for tol in (1e-3, 1e-4, 1e-5):
        rec, stats, _ = adaptive_mock(tol)
        errors.append(float(np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times)))))
    # the local estimate is held at TOL per step: the global error follows TOL (measured ratios
    # ~10 per decade); the band 4..25 allows for the controller's variation
    for a, b in zip(errors, errors[1:]):
        assert 4 <= a / b <= 25


def test_the_clock_lands_on_stop_and_the_steps_add_up():
    rec, stats, _ = adaptive_mock(1e-4, stop=7.3)
    assert rec.times[0] == 0.0 and rec.times[-1] == 7.3
    assert np.all(np.diff(rec.times) > 0)
    assert len(rec.times) == stats.accepted + 1
    assert math.fsum(stats.steps) == pytest.approx(7.3, rel=1e-12)
    assert max(stats.steps) > 5 * min(stats.steps)  # the step really varies


def test_a_rejected_step_is_rolled_back_and_retried_smaller():
    rec, stats, plant = adaptive_mock(1e-4, initial_step=2.0, max_step=2.0)
    assert stats.rejected >= 1 and plant.restores == stats.rejected
    assert stats.steps[0] < 2.0
    # the accepted result still meets the tolerance's accuracy (error ~ TOL, within 10x)
    assert np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times))) < 1e-3


def test_rejection_at_the_minimum_step_stops_with_where_and_why():
    with pytest.raises(StepSizeError, match=r"minimum step 0\.5 s at t = 0 s: estimated coupling error"):
        adaptive_mock(1e-6, initial_step=0.5, min_step=0.5, max_step=1.0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(tolerance=0.0), "--tolerance"), (dict(tolerance=float("nan")), "--tolerance"),
    (dict(tolerance=1e-3, min_step=2.0, max_step=1.0), "--min-step = 2.0 is larger than --max-step"),
    (dict(tolerance=1e-3, initial_step=-1.0), "--initial-step"),
])
def test_bad_step_control(kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        StepControl(**kwargs)


def test_initial_step_outside_the_limits():
    with pytest.raises(ConfigurationError, match="--initial-step"):
        StepControl(1e-3, initial_step=5.0, max_step=1.0).steps_for(0.0, 10.0)


def test_the_step_never_falls_below_the_minimum_after_an_accepted_step():
    # a controller that always asks for the smallest factor: accepted steps shrink, but only to
    # --min-step (an earlier version shrank them to nothing and divided by a zero step)
    class Shrinking(PIController):
        def after_accept(self, error: float) -> float:
            return self.SHRINK_MAX

    import orchestrator.execution as execution_module

    original = execution_module.PIController
    execution_module.PIController = Shrinking
    try:
        rec, stats, _ = adaptive_mock(1.0, stop=1.0, initial_step=0.1, min_step=1e-3)
    finally:
        execution_module.PIController = original
    assert min(stats.steps) >= 1e-3 * (1 - 1e-12) and rec.times[-1] == 1.0


def test_controller_factors_are_bounded():
    pi = PIController(order=2)
    assert pi.after_accept(1e-12) == PIController.GROW_MAX
    assert PIController.SHRINK_MAX <= pi.after_accept(0.99) <= 1.0
    assert pi.after_reject(1e9) == PIController.REJECT_MIN and pi.after_reject(1.01) < 1.0


def test_advection_msd_adaptive_against_fixed_steps(fmu_dir):
    # Paper's case, t in [0, 50], linear extrapolation. Measured: error ~0.17 TOL (2.2e-3 at
    # TOL 1e-2, 1.8e-4 at 1e-3) and, at the same number of doSteps, 0.98x and 0.90x the error
    # of the fixed step; asserted: a decade of TOL gives 5..20x less error, and adaptive is no
    # worse than fixed at equal cost within 15 % (the fixed step is rounded to a whole number).
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=50.0)
    errors = []
    for tol in (1e-2, 1e-3):
        run = simulate(system, MasterOptions(step=1.0, extrapolation=1), stop=50.0, control=StepControl(tol))
        errors.append(error_against(run, reference).max)
        n = max(1, round(50.0 / (50.0 / (run.stats.do_steps // 2))))
        fixed = simulate(system, MasterOptions(step=50.0 / n, extrapolation=1), stop=50.0)
        assert errors[-1] <= 1.15 * error_against(fixed, reference).max
    assert 5 <= errors[0] / errors[1] <= 20


def test_cli_adaptive_run_writes_the_step_column(fmu_dir, tmp_path, capsys):
    out = tmp_path / "a.csv"
    assert main(["--build-dir", str(fmu_dir.parent), "run", "wave-msd", "--adaptive", "--tolerance", "1e-3",
                 "--extrapolation", "1", "--stop", "5", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["time", "wave.u_q", "body.q", "body.qdot", "body.impulse", "step"]
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    accepted = int(printed.split(" accepted")[0])
    assert data.shape[0] == accepted + 1 and "rejected steps" in printed
    np.testing.assert_allclose(np.diff(data[:, 0]), data[1:, -1], rtol=1e-12)
    assert data[-1, 0] == 5.0


def test_cli_rejection_at_the_minimum_step_writes_nothing(fmu_dir, tmp_path, capsys):
    out = tmp_path / "a.csv"
    status = main(["--build-dir", str(fmu_dir.parent), "run", "advection-msd", "--adaptive", "--tolerance", "1e-6",
                   "--initial-step", "0.5", "--min-step", "0.5", "--stop", "5", "--output", str(out)])
    assert status == 1 and not out.exists()
    assert "minimum step" in capsys.readouterr().err
