"""Studies of systems of one's own: the self reference, table references, --compare, and
built-in references only for the systems they describe."""

from __future__ import annotations

import csv
import math
import shutil
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.errors import ConfigurationError
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.exchange import ExchangeMode
from orchestrator.references.builtin_match import builtin_reference, differences
from orchestrator.references.choice import choose
from orchestrator.references.models import ReferenceModel
from orchestrator.references.self_reference import Level, SelfRefinement, self_reference
from orchestrator.studies.runners import LocalRunner
from orchestrator.studies.study import StudyConfig, run_study, schemes
from orchestrator.systems.ssp import pack_ssp, read_ssp
from orchestrator.systems.system import BuiltinSystem, Endpoint

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "wave-two-bodies"


class Reusing(LocalRunner):
    """Runs each co-simulation once: a second study of the same runs reuses their outcomes, so
    two references are compared on the very same runs."""

    def __init__(self) -> None:
        super().__init__(jobs=2)
        self.done: dict[tuple, object] = {}

    @staticmethod
    def key(task: object) -> tuple:
        fields = ("scheme", "step", "tolerance", "n", "outputs", "estimator", "ripple_time", "smooth_estimate",
                  "keep_times", "model", "grids", "compare")
        return (type(task).__name__, *(repr(getattr(task, f, None)) for f in fields))

    def map(self, tasks, label):
        todo = [t for t in tasks if self.key(t) not in self.done]
        for task, outcome in zip(todo, super().map(todo, label)):
            self.done[self.key(task)] = outcome
        return [self.done[self.key(t)] for t in tasks]


def transformed_wave_msd(tmp_path: Path, build_dir: Path, factor: str = "2", name: str = "my-wave") -> Path:
    """A copy of wave-msd.ssp with a LinearTransformation on the wave -> body connection, renamed."""
    source = build_dir / "ssp" / "wave-msd.ssp"
    dest = tmp_path / f"{name}.ssp"
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                text = data.decode()
                text = text.replace('name="wave-msd"', f'name="{name}"')
                if factor != "1":
                    text = text.replace('endElement="body" endConnector="u"/>',
                                        f'endElement="body" endConnector="u"><ssc:LinearTransformation '
                                        f'factor="{factor}"/></ssd:Connection>')
                data = text.encode()
            zout.writestr(item, data)
    return dest


@pytest.fixture(scope="module")
def build_dir(fmu_dir: Path) -> Path:
    """A build folder with the session's FMUs and the packed built-in systems."""
    from orchestrator.systems.ssp import pack_all

    pack_all(fmu_dir, fmu_dir.parent / "ssp")
    return fmu_dir.parent


# --- recognising the built-in systems ------------------------------------------------------------

def test_builtin_systems_are_recognised_by_what_they_are(build_dir, tmp_path):
    for system, model in ((BuiltinSystem.ADVECTION_MSD, ReferenceModel.PDE_ODE),
                          (BuiltinSystem.WAVE_MSD, ReferenceModel.TRAVELLING_WAVE),
                          (BuiltinSystem.WAVE_UNDERWATER_MSD, ReferenceModel.UNDERWATER)):
        assert builtin_reference(read_ssp(build_dir / "ssp" / f"{system.value}.ssp")) is model
    renamed = read_ssp(transformed_wave_msd(tmp_path, build_dir, factor="1", name="renamed"))
    assert renamed.name == "renamed" and builtin_reference(renamed) is ReferenceModel.TRAVELLING_WAVE
    transformed = read_ssp(transformed_wave_msd(tmp_path, build_dir))
    assert builtin_reference(transformed) is None
    assert differences(transformed, ReferenceModel.TRAVELLING_WAVE) == [
        "the wave -> body connection has a transformation (factor 2); travelling-wave has none"]
    advection = read_ssp(build_dir / "ssp" / "advection-msd.ssp")
    assert "is one TravellingWave driving one MassSpringDamper" in differences(advection,
                                                                               ReferenceModel.TRAVELLING_WAVE)[0]
    heavier = advection.with_parameters({Endpoint("fluid", "h"): 2.0})
    assert differences(heavier, ReferenceModel.PDE_ODE) == ["fluid.h = 2 and body.h = 1 differ: pde-ode has one h"]
    # the exact field describes the MOL fluid at any grid, but only linear advection
    assert differences(advection.with_parameters({Endpoint("fluid", "n"): 40}), ReferenceModel.CHARACTERISTICS) == []
    burgers = advection.with_parameters({Endpoint("fluid", "equation"): 1})
    assert differences(burgers, ReferenceModel.CHARACTERISTICS) == [
        "fluid.equation = 1 (the FMU's default is 0): characteristics has no parameter equation"]
    assert builtin_reference(burgers) is ReferenceModel.PDE_ODE


@pytest.mark.slow
def test_a_model_on_another_system_is_refused_unless_forced(build_dir, tmp_path, capsys):
    args = ["--build-dir", str(build_dir), "study", "advection-msd", "--reference", "travelling-wave",
            "--steps", "0.2,0.1", "--algorithms", "jacobi", "--extrapolation", "0", "--exchange", "ordered",
            "--stop", "2", "--budget-n", "", "--jobs", "1", "--output-dir", str(tmp_path / "refused")]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("orchestrator: error: --reference travelling-wave: system 'advection-msd' is not the "
                          "system travelling-wave solves: travelling-wave is one TravellingWave driving one "
                          "MassSpringDamper; the system has fluid (AdvectionMOL), body (MassSpringDamper)")
    assert "--force-reference" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "refused").exists()
    forced = tmp_path / "forced"
    assert main(args[:-1] + [str(forced), "--force-reference"]) == 0
    first = (forced / "report.md").read_text().splitlines()[0]
    assert first.startswith("**Reference forced** (`--force-reference`): `travelling-wave` is not this system's model")
    with (forced / "errors.csv").open() as f:
        assert {r["reference"] for r in csv.DictReader(f)} == {"travelling-wave"}


def test_force_reference_without_a_mismatch_is_an_error(build_dir):
    system = read_ssp(build_dir / "ssp" / "wave-msd.ssp")
    with pytest.raises(ConfigurationError, match="nothing to force"):
        choose(system, "travelling-wave", None, force=True)


# --- defaults of --reference and --compare --------------------------------------------------------

def test_defaults_self_for_a_system_of_ones_own(build_dir, tmp_path):
    system = read_ssp(transformed_wave_msd(tmp_path, build_dir))
    choice = choose(system, None, None)
    assert isinstance(choice.source, SelfRefinement) and choice.compare == ("body.q", "wave.u_q")
    builtin = choose(read_ssp(build_dir / "ssp" / "advection-msd.ssp"), None, None)
    assert builtin.source is ReferenceModel.PDE_ODE and builtin.compare == ("body.q",)
    with pytest.raises(ConfigurationError, match=r"--compare body.x: the system has no such output \(outputs: "):
        choose(system, None, "body.x")
    with pytest.raises(ConfigurationError, match="the monolithic pde-ode gives the body's q and qdot"):
        choose(read_ssp(build_dir / "ssp" / "advection-msd.ssp"), None, "body.impulse")
    with pytest.raises(ConfigurationError, match="--self-halvings 2: needs at least 3"):
        choose(system, "self", None, halvings=2)
    with pytest.raises(ConfigurationError, match="not self, a model"):
        choose(system, "monolithic", None)


# --- the self reference ---------------------------------------------------------------------------

def levels_of(f, h0: float, n: int) -> list[Level]:
    """Levels of a made-up refinement: y_j(t) = exact(t) + f(h_j, t) on [0, 1]."""
    out = []
    for j in range(n):
        h = h0 / 2**j
        t = np.arange(round(1 / h) + 1) * h
        out.append(Level(h, t, {"x.y": np.sin(t) + f(h, t)}))
    return out


def test_richardson_of_a_clean_second_order_refinement():
    # y_h = sin t + 0.3 h^2 cos t + 0.05 h^3: p -> 2, the limit within the h^3 term's trace
    levels = levels_of(lambda h, t: 0.3 * h**2 * np.cos(t) + 0.05 * h**3, 0.1, 4)
    limit = self_reference(levels, ("x.y",), "test")
    r = limit.refinements["x.y"]
    assert r.asymptotic and r.extrapolated and r.order == pytest.approx(2.0, abs=0.02)
    t = limit.trajectory.times
    truth = np.sin(t)
    error = np.max(np.abs(limit.trajectory.values["x.y"] - truth))
    # the h^2 term is removed; what is left is O(h^3) at h = 0.025 / 0.0125: ~1e-7, far below the
    # finest level's own 0.3 * 0.0125^2 = 4.7e-5; the estimate bounds it (a level coarser: larger)
    assert error < 1e-6 and error <= r.error_estimate
    # sampling between the table's points: the spline through a smooth table (dt = 0.025) to ~1e-8
    mid = np.linspace(0.01, 0.99, 57)
    np.testing.assert_allclose(limit.trajectory.sample("x.y", mid), np.sin(mid), atol=1e-6)


def test_an_irregular_refinement_is_not_asymptotic():
    # the error's order changes from level to level (ratios 4, 4, 2): no extrapolation is trusted
    sizes = {0.1: 1.0, 0.05: 0.25, 0.025: 0.0625, 0.0125: 0.03125}
    levels = levels_of(lambda h, t: 1e-3 * sizes[round(h, 6)] * np.ones_like(t), 0.1, 4)
    r = self_reference(levels, ("x.y",), "test").refinements["x.y"]
    assert not r.asymptotic and not r.extrapolated and r.error_estimate == pytest.approx(1e-3 * 0.03125)
    assert r.verdict.startswith("NOT in the asymptotic range")


def test_the_worked_example_ssp_studied_against_itself(fmu_dir, tmp_path):
    source = tmp_path / "wave-two-bodies"
    shutil.copytree(EXAMPLE, source)
    system = read_ssp(pack_ssp(source, fmu_dir, tmp_path / "wave-two-bodies.ssp"))
    choice = choose(system, None, "body.q,float.q")
    cfg = StudyConfig(system=system, steps=(0.2, 0.1), schemes=schemes([Algorithm.JACOBI], [0, 1],
                                                                         [ExchangeMode.ORDERED]),
                      reference=choice.source, compare=choice.compare, stop=10.0)
    result = run_study(cfg, LocalRunner(jobs=1))
    assert result.self_reference is not None and result.self_reference.asymptotic
    orders = {(o.output, o.scheme.extrapolation): o.order for o in result.orders}
    # the hold and linear extrapolation: orders 1 and 2 for both bodies (measured 0.99..2.02 on
    # [0, 10]; the band +-0.15 as in test_study)
    for output in ("body.q", "float.q"):
        assert orders[(output, 0)] == pytest.approx(1.0, abs=0.15)
        assert orders[(output, 1)] == pytest.approx(2.0, abs=0.15)


@pytest.mark.slow
def test_self_agrees_with_pde_ode_on_the_demo_study(fmu_dir):
    # `make demo`'s study (advection-msd, H = 0.2, 0.1, 0.05 on [0, 50] s, every scheme, adaptive
    # TOL 1e-3, 1e-4) against self instead of pde-ode, on the very same runs: every error within
    # 10 % (the bar we set). Measured 2026-12-15: largest relative difference 0.37 % of the 42
    # errors; the self reference (not in the asymptotic range here: kinks at the grid nodes) is the
    # finest level, h = 0.00625 s, within 2.2e-7 m of pde-ode, against errors of 2e-5 m and up.
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    base = StudyConfig(system=system, steps=(0.2, 0.1, 0.05),
                       schemes=schemes([Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL], [0, 1, 2],
                                       [ExchangeMode.ORDERED, ExchangeMode.NAIVE]),
                       reference=ReferenceModel.PDE_ODE, stop=50.0, adaptive_tolerances=(1e-3, 1e-4))
    runner = Reusing()
    monolithic = run_study(base, runner)
    own = run_study(replace(base, reference=SelfRefinement()), runner)
    pairs = [(a.error_max, b.error_max) for a, b in zip(monolithic.rows, own.rows)]
    pairs += [(a.error_max, b.error_max) for a, b in zip(monolithic.adaptive, own.adaptive)]
    assert len(pairs) == 36 + 6 and all(math.isfinite(x) and x > 0 for pair in pairs for x in pair)
    worst = max(abs(b / a - 1) for a, b in pairs)
    print(f"largest relative difference of {len(pairs)} errors: {worst:.3%}")
    assert worst <= 0.10


# --- the command line: study and run --------------------------------------------------------------

def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


QUICK = ["--steps", "0.2,0.1", "--algorithms", "jacobi", "--extrapolation", "0", "--exchange", "ordered",
         "--stop", "5", "--jobs", "1"]  # in this process: no pool to start for a few short runs


@pytest.mark.slow
def test_cli_study_of_a_transformed_copy_uses_self(build_dir, tmp_path, capsys):
    ssp = transformed_wave_msd(tmp_path, build_dir)
    out = tmp_path / "study"
    assert main(["--build-dir", str(build_dir), "study", str(ssp), *QUICK, "--output-dir", str(out)]) == 0
    rows = rows_of(out / "errors.csv")
    assert {r["reference"] for r in rows} == {"self"}
    assert list(rows[0])[-4:] == ["error_max[body.q]", "error_rms[body.q]", "error_max[wave.u_q]",
                                  "error_rms[wave.u_q]"]
    assert rows[0]["error_max"] == rows[0]["error_max[body.q]"]
    errors = [float(r["error_max"]) for r in rows]
    # the hold against the system's own limit: first order (ratio 2 per halving; measured 1.9
    # on [0, 5]); against the built-in travelling-wave (which ignores the factor) it was ~0.7 m
    assert errors[0] < 0.2 and 1.7 <= errors[0] / errors[1] <= 2.3
    report = (out / "report.md").read_text()
    assert "## The self reference" in report and "in the asymptotic range" in report
    assert "1 of 1 fitted orders agree" in report


@pytest.mark.slow
def test_cli_study_against_a_table(build_dir, tmp_path, capsys):
    base = ["--build-dir", str(build_dir)]
    fine = tmp_path / "fine.csv"
    assert main([*base, "run", "wave-msd", "--step", "0.0125", "--stop", "5", "--algorithm", "gauss-seidel",
                 "--extrapolation", "2", "--output", str(fine)]) == 0
    out = tmp_path / "study"
    assert main([*base, "study", "wave-msd", *QUICK, "--reference", str(fine), "--output-dir", str(out)]) == 0
    table = [float(r["error_max"]) for r in rows_of(out / "errors.csv")]
    assert {r["reference"] for r in rows_of(out / "errors.csv")} == {"file fine.csv"}
    model = tmp_path / "model"
    assert main([*base, "study", "wave-msd", *QUICK, "--output-dir", str(model)]) == 0
    monolithic = [float(r["error_max"]) for r in rows_of(model / "errors.csv")]
    # the table's own error (Gauss-Seidel k = 2 at H = 0.0125: ~7e-8 m) is far below the hold's
    # errors (~1e-2 m): the two references give the same errors to 1e-4 relative
    np.testing.assert_allclose(table, monolithic, rtol=1e-4)
    capsys.readouterr()
    short = tmp_path / "short.csv"
    assert main([*base, "run", "wave-msd", "--step", "0.05", "--stop", "3", "--output", str(short)]) == 0
    coarse = tmp_path / "coarse.csv"
    assert main([*base, "run", "wave-msd", "--step", "0.5", "--stop", "5", "--output", str(coarse)]) == 0
    capsys.readouterr()
    for table_file, message in ((short, "covers [0, 3] s, not the run's [0, 5] s"),
                                (coarse, "is sampled coarser (0.5 s between points) than the finest macro step, "
                                         "0.1 s")):
        assert main([*base, "study", "wave-msd", *QUICK, "--reference", str(table_file),
                     "--output-dir", str(tmp_path / "refused")]) == 1
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "refused").exists()
    assert main([*base, "study", "wave-msd", *QUICK, "--reference", str(fine), "--compare", "body.x",
                 "--output-dir", str(tmp_path / "refused")]) == 1
    assert "--compare body.x: the system has no such output" in capsys.readouterr().err


def test_cli_run_with_a_reference_adds_error_columns(build_dir, tmp_path, capsys):
    base = ["--build-dir", str(build_dir), "run", "wave-msd", "--step", "0.1", "--stop", "5"]
    model, own = tmp_path / "model.csv", tmp_path / "self.csv"
    assert main([*base, "--reference", "travelling-wave", "--output", str(model)]) == 0
    assert "error against travelling-wave: body.q max" in capsys.readouterr().out
    assert main([*base, "--reference", "self", "--output", str(own)]) == 0
    line = capsys.readouterr().out
    assert "error against self: body.q max" in line and "in the asymptotic range" in line
    a, b = rows_of(model), rows_of(own)
    assert list(a[0])[-2:] == ["reference[body.q]", "error[body.q]"]
    for ra, rb in zip(a, b):
        assert float(ra["error[body.q]"]) == pytest.approx(float(ra["body.q"]) - float(ra["reference[body.q]"]))
        # self (its limit within ~1e-9 m of the model) against travelling-wave: the same errors
        assert float(rb["error[body.q]"]) == pytest.approx(float(ra["error[body.q]"]), abs=1e-7)
    assert main([*base, "--compare", "body.q", "--output", str(tmp_path / "x.csv")]) == 1
    assert "--compare needs --reference" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    transformed = transformed_wave_msd(tmp_path, build_dir)
    assert main(["--build-dir", str(build_dir), "run", str(transformed), "--step", "0.1", "--stop", "5",
                 "--reference", "travelling-wave", "--output", str(tmp_path / "y.csv")]) == 1
    assert "(factor 2); travelling-wave has none" in capsys.readouterr().err
