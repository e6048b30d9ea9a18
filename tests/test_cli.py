"""The ``orchestrator`` command line: ``run``, ``reference``, ``build``, ``study``.

Most tests call ``orchestrator.cli.main`` in-process (fast, output captured with capsys). The
real exit status and stderr of ``python -m orchestrator`` are checked in subprocesses, and so
is every case in which an FMU itself fails: with pythonfmu 0.7.0 a Python exception escaping an
FMI call corrupts the host's heap (its objects are released again by fmi2FreeInstance), and if
that ever comes back it must crash a child process, not the pytest process.
"""

from __future__ import annotations

import csv
import os
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main

REPO = Path(__file__).resolve().parents[1]

H = 0.1
STOP = 2.0
N = 20  # STOP / H

RUN_HEADERS = {
    "advection-msd": ["time", "fluid.u_q", "fluid.u_in", "fluid.impulse", "body.q", "body.qdot", "body.impulse",
                      "momentum_residual"],
    "wave-msd": ["time", "wave.u_q", "body.q", "body.qdot", "body.impulse"],
    "wave-underwater-msd": ["time", "wave.u_q", "body.q", "body.qdot", "body.impulse"],
}
REFERENCE_HEADER = ["time", "q", "qdot", "u_q"]
REFERENCE_MODELS = ["pde-ode", "characteristics", "travelling-wave", "underwater"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --- helpers -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def build_dir(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder whose ``fmus/`` holds the session's built FMUs (the CLI's --build-dir)."""
    if fmu_dir.name == "fmus":
        return fmu_dir.parent
    root = tmp_path_factory.mktemp("cli_build")  # mktemp numbers its folders (fmus0, ...)
    (root / "fmus").symlink_to(fmu_dir, target_is_directory=True)
    return root


@dataclass
class Outcome:
    status: int
    out: str
    err: str


def cli(capsys: pytest.CaptureFixture[str], build_dir: Path, *args: str) -> Outcome:
    """``orchestrator --build-dir BUILD_DIR ARGS`` in-process; argparse exits become a status."""
    capsys.readouterr()
    try:
        status = main(["--build-dir", str(build_dir), *args])
    except SystemExit as exit_:
        status = exit_.code if isinstance(exit_.code, int) else 1
    captured = capsys.readouterr()
    return Outcome(status, captured.out, captured.err)


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def orchestrator_command(build_dir: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator", "--build-dir", str(build_dir), *args]


def run_subprocess(build_dir: Path, cwd: Path, *args: str) -> Outcome:
    """``python -m orchestrator ...`` as a real process."""
    done = subprocess.run(orchestrator_command(build_dir, *args), cwd=cwd, env=subprocess_env(),
                          capture_output=True, text=True, timeout=300)
    return Outcome(done.returncode, done.stdout, done.stderr)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    """Header and data (one row per line) of a result CSV."""
    with path.open(newline="") as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data


def assert_time_grid(times: np.ndarray, start: float, stop: float, step: float) -> None:
    """One row per communication point: start + i * step for i = 0..N, exactly."""
    n = round((stop - start) / step)
    assert times.shape == (n + 1,)
    assert times[0] == start
    assert times[-1] == pytest.approx(stop, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(times, start + np.arange(n + 1) * step)
    np.testing.assert_allclose(np.diff(times), step, rtol=1e-9)


def assert_one_error(outcome: Outcome, *names: str) -> None:
    """Exit status 1, no traceback, and stderr ends in one ``orchestrator: error:`` line naming ``names``."""
    assert outcome.status == 1, outcome
    assert "Traceback" not in outcome.err, outcome.err
    lines = outcome.err.splitlines()
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert last.startswith("orchestrator: error: "), outcome.err
    for line in lines[:-1]:  # warnings may come first; they are not errors
        assert line.startswith("orchestrator: ") and not line.startswith("orchestrator: error:"), outcome.err
    for name in names:
        assert name in last, f"{name!r} not named in {last!r}"


def assert_empty(folder: Path) -> None:
    """No output file and no temporary file left behind."""
    leftovers = sorted(p.name for p in folder.iterdir()) if folder.exists() else []
    assert leftovers == []


# --- run: results --------------------------------------------------------------------------------

@pytest.mark.parametrize("system", sorted(RUN_HEADERS))
def test_run_writes_one_row_per_communication_point(capsys, build_dir, tmp_path, system):
    out = tmp_path / "out.csv"
    outcome = cli(capsys, build_dir, "run", system, "--step", str(H), "--stop", str(STOP), "--output", str(out))
    assert outcome.status == 0, outcome
    assert "error" not in outcome.err
    assert str(out) in outcome.out and f"{N} steps" in outcome.out
    header, data = read_csv(out)
    assert header == RUN_HEADERS[system]
    assert data.shape == (N + 1, len(header))
    assert_time_grid(data[:, 0], 0.0, STOP, H)
    assert np.isfinite(data).all()
    q = data[:, header.index("body.q")]
    assert q[0] == 0.5  # the body's q0
    assert np.ptp(q) > 1e-3  # the field moves the body
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]  # no temporary file left


def test_run_csv_is_plain_comma_separated(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    assert cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2",
               "--output", str(out)).status == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "time,fluid.u_q,fluid.u_in,fluid.impulse,body.q,body.qdot,body.impulse,momentum_residual"
    assert len(lines) == N + 1 + 1
    rows = list(csv.reader(lines[1:]))
    assert all(len(r) == 8 for r in rows)
    assert [float(r[0]) for r in rows] == [i * 0.1 for i in range(N + 1)]


def test_run_with_start(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--start", "1", "--stop", "3",
                  "--output", str(out))
    assert outcome.status == 0, outcome
    header, data = read_csv(out)
    assert_time_grid(data[:, 0], 1.0, 3.0, 0.1)
    assert data[0, header.index("body.q")] == 0.5


def test_run_longer_with_other_step(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    outcome = cli(capsys, build_dir, "run", "wave-msd", "--step", "0.05", "--stop", "5", "--output", str(out))
    assert outcome.status == 0, outcome
    _, data = read_csv(out)
    assert_time_grid(data[:, 0], 0.0, 5.0, 0.05)


@pytest.mark.parametrize("options", [
    ["--algorithm", "jacobi"],
    ["--algorithm", "gauss-seidel"],
    ["--algorithm", "gauss-seidel", "--order", "body,fluid"],
    ["--algorithm", "gauss-seidel", "--order", "fluid,body"],
    ["--extrapolation", "1"],
    ["--extrapolation", "2", "--exchange", "naive"],
    ["--exchange", "ordered"],
    ["--iterate"],
    ["--iterate", "--tolerance", "1e-8", "--max-iterations", "5"],
], ids=" ".join)
def test_run_master_options(capsys, build_dir, tmp_path, options):
    out = tmp_path / "out.csv"
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2", *options,
                  "--output", str(out))
    assert outcome.status == 0, outcome
    header, data = read_csv(out)
    assert header == RUN_HEADERS["advection-msd"]
    assert_time_grid(data[:, 0], 0.0, 2.0, 0.1)
    assert np.isfinite(data).all()
    if "--iterate" in options:
        assert "iterations per step" in outcome.out


def test_run_schemes_differ(capsys, build_dir, tmp_path):
    """The options reach the master: fluid-first Gauss-Seidel and extrapolation change q.

    Body-first Gauss-Seidel is Jacobi exactly: the fluid's state does not depend on its input q
    (the field only is read at q), so stepping it with the body's new q changes nothing.
    """
    q = {}
    for name, options in {"jacobi": [], "gs": ["--algorithm", "gauss-seidel", "--order", "fluid,body"],
                          "gs-body-first": ["--algorithm", "gauss-seidel", "--order", "body,fluid"],
                          "k1": ["--extrapolation", "1"]}.items():
        out = tmp_path / f"{name}.csv"
        assert cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "5", *options,
                   "--output", str(out)).status == 0
        header, data = read_csv(out)
        q[name] = data[:, header.index("body.q")]
    assert np.max(np.abs(q["gs"] - q["jacobi"])) > 1e-6
    assert np.max(np.abs(q["k1"] - q["jacobi"])) > 1e-6
    np.testing.assert_allclose(q["gs-body-first"], q["jacobi"], rtol=0, atol=1e-12)


def run_q(capsys, build_dir: Path, out: Path, *sets: str, column: str = "body.q") -> np.ndarray:
    args = [a for s in sets for a in ("--set", s)]
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "5", *args,
                  "--output", str(out))
    assert outcome.status == 0, outcome
    header, data = read_csv(out)
    assert_time_grid(data[:, 0], 0.0, 5.0, 0.1)
    return data[:, header.index(column)]


def test_set_body_mass_changes_q(capsys, build_dir, tmp_path):
    default = run_q(capsys, build_dir, tmp_path / "default.csv")
    heavy = run_q(capsys, build_dir, tmp_path / "heavy.csv", "body.m=2")
    assert heavy[0] == default[0] == 0.5
    assert np.max(np.abs(heavy - default)) > 1e-3


def test_set_same_value_twice_is_the_default(capsys, build_dir, tmp_path):
    default = run_q(capsys, build_dir, tmp_path / "default.csv")
    explicit = run_q(capsys, build_dir, tmp_path / "explicit.csv", "body.m=5", "body.m=1")  # the last wins
    np.testing.assert_array_equal(explicit, default)


def test_set_integer_parameter(capsys, build_dir, tmp_path):
    default = run_q(capsys, build_dir, tmp_path / "default.csv", column="fluid.u_q")
    fine = run_q(capsys, build_dir, tmp_path / "fine.csv", "fluid.n=40", column="fluid.u_q")
    assert np.isfinite(fine).all()
    assert np.max(np.abs(fine - default)) > 1e-9  # a finer grid reads another u_q


def test_set_several_parameters(capsys, build_dir, tmp_path):
    q = run_q(capsys, build_dir, tmp_path / "out.csv", "body.q0=0.3", "body.k=2", "fluid.A=0.25")
    assert q[0] == 0.3


def test_run_plot_is_a_png(capsys, build_dir, tmp_path):
    out, plot = tmp_path / "out.csv", tmp_path / "out.png"
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                  "--output", str(out), "--plot", str(plot))
    assert outcome.status == 0, outcome
    data = plot.read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 10_000
    assert out.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "out.png"]


def test_run_output_folder_is_created(capsys, build_dir, tmp_path):
    out = tmp_path / "a" / "b" / "out.csv"
    assert cli(capsys, build_dir, "run", "wave-msd", "--step", "0.1", "--stop", "2",
               "--output", str(out)).status == 0
    assert out.is_file()


def test_run_output_file_permissions_follow_umask(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    old = os.umask(0o022)
    try:
        assert cli(capsys, build_dir, "run", "wave-msd", "--step", "0.1", "--stop", "2",
                   "--output", str(out)).status == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o644


# --- run: bad input --------------------------------------------------------------------------------

RUN_ERRORS = {
    "unknown system": (["run", "no-such-system", "--step", "0.1", "--stop", "2"], ["no-such-system"]),
    "unknown component": (["--set", "hull.m=2"], ["hull"]),
    "unknown variable": (["--set", "fluid.bogus=1"], ["bogus"]),
    "output not a parameter": (["--set", "body.q=2"], ["'q'"]),
    "input not a parameter": (["--set", "body.u=2"], ["'u'"]),
    "non-numeric value": (["--set", "body.m=heavy"], ["heavy"]),
    "NaN value": (["--set", "body.m=nan"], ["nan"]),
    "infinite value": (["--set", "body.m=inf"], ["inf"]),
    "empty value": (["--set", "body.m="], ["body.m"]),
    "no equals sign": (["--set", "body.m"], ["body.m"]),
    "no component": (["--set", "m=2"], ["'m'"]),
    "non-integer Integer": (["--set", "fluid.n=2.5"], ["fluid.n", "2.5"]),
    "zero step": (["--step", "0"], ["--step"]),
    "negative step": (["--step", "-0.1"], ["--step", "-0.1"]),
    "NaN step": (["--step", "nan"], ["--step", "nan"]),
    "stop equals start": (["--stop", "0"], ["--stop"]),
    "stop before start": (["--start", "3"], ["--stop", "--start"]),
    "NaN stop": (["--stop", "nan"], ["--stop", "nan"]),
    "not a whole number of steps": (["--step", "0.3", "--stop", "1"], ["0.3"]),
    "order: unknown component": (["--algorithm", "gauss-seidel", "--order", "body,fluidx"], ["fluidx"]),
    "order: missing component": (["--algorithm", "gauss-seidel", "--order", "body"], ["--order"]),
    "order: repeated component": (["--algorithm", "gauss-seidel", "--order", "body,body"], ["--order"]),
    "order without gauss-seidel": (["--order", "body,fluid"], ["--order"]),
    "tolerance without iterate": (["--tolerance", "1e-6"], ["--tolerance"]),
    "estimator without adaptive": (["--estimator", "balance"], ["--estimator"]),
    "ripple time without adaptive": (["--ripple-time", "0.1"], ["--ripple-time needs --adaptive"]),
    "smooth estimate without adaptive": (["--smooth-estimate", "off"], ["--smooth-estimate needs --adaptive"]),
    "negative ripple time": (["run", "advection-msd", "--adaptive", "--tolerance", "1e-3", "--stop", "2",
                              "--ripple-time", "-1"], ["--ripple-time = -1.0"]),
    "balance: h differs on its sides": (["--set", "fluid.h=2"], ["fluid.h = 2", "body.h = 1.0", "momentum_residual"]),
    "balance estimator without a balance": (["run", "wave-msd", "--adaptive", "--tolerance", "1e-3", "--stop", "2",
                                             "--estimator", "balance"], ["--estimator balance", "no balance"]),
}


def run_args(extra: list[str]) -> list[str]:
    """``run advection-msd --step 0.1 --stop 2`` with ``extra`` (later options win)."""
    if extra[:1] == ["run"]:
        return extra
    return ["run", "advection-msd", "--step", "0.1", "--stop", "2", *extra]


@pytest.mark.parametrize("case", sorted(RUN_ERRORS))
def test_run_bad_input(capsys, build_dir, tmp_path, case):
    extra, names = RUN_ERRORS[case]
    out_dir = tmp_path / "results"
    outcome = cli(capsys, build_dir, *run_args(extra), "--output", str(out_dir / "out.csv"),
                  "--plot", str(out_dir / "out.png"))
    assert_one_error(outcome, *names)
    assert outcome.out == ""
    assert_empty(out_dir)


STEP_TIMES_ERRORS = {  # file text, further options, what the error line must name
    "decreasing": ("time,x\n0,1\n0.5,2\n0.4,3\n", [], ["steps.csv", "time 2 = 0.4", "increase"]),
    "not a number": ("time\n0\nabc\n", [], ["steps.csv", "line 3", "'abc'"]),
    "NaN": ("time\n0\nnan\n", [], ["steps.csv", "nan"]),
    "no time column": ("t\n0\n1\n", [], ["steps.csv", "no column 'time'", "t"]),
    "empty file": ("", [], ["steps.csv", "empty"]),
    "one time": ("time\n0\n", [], ["steps.csv", "at least two"]),
    "with --step": ("time\n0\n1\n", ["--step", "0.1"], ["--step-times and --step"]),
    "with --adaptive": ("time\n0\n1\n", ["--adaptive", "--tolerance", "1e-3"], ["--step-times and --adaptive"]),
    "--stop is not the last time": ("time\n0\n1\n", ["--stop", "2"], ["--stop = 2.0", "last", "1.0"]),
    "--start is not the first time": ("time\n0\n1\n", ["--start", "0.5"], ["--start = 0.5", "first", "0.0"]),
}


@pytest.mark.parametrize("case", sorted(STEP_TIMES_ERRORS))
def test_run_bad_step_times(capsys, build_dir, tmp_path, case):
    text, extra, names = STEP_TIMES_ERRORS[case]
    steps = tmp_path / "steps.csv"
    steps.write_text(text)
    out_dir = tmp_path / "results"
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step-times", str(steps), *extra,
                  "--output", str(out_dir / "out.csv"))
    assert_one_error(outcome, *names)
    assert_empty(out_dir)


def test_run_step_times_file_missing(capsys, build_dir, tmp_path):
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step-times", str(tmp_path / "none.csv"),
                  "--output", str(tmp_path / "out.csv"))
    assert_one_error(outcome, "none.csv", "cannot read")
    assert_empty(tmp_path)


def test_run_bad_input_keeps_existing_output(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("previous results\n")
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                  "--set", "body.m=nan", "--output", str(out))
    assert_one_error(outcome, "nan")
    assert out.read_text() == "previous results\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_run_output_is_a_folder(capsys, build_dir, tmp_path):
    folder = tmp_path / "results"
    folder.mkdir()
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2", "--output", str(folder))
    assert_one_error(outcome, str(folder))
    assert_empty(folder)


def test_run_bad_plot_path_leaves_no_csv(capsys, build_dir, tmp_path):
    folder = tmp_path / "plot.png"
    folder.mkdir()
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                  "--output", str(tmp_path / "out.csv"), "--plot", str(folder))
    assert_one_error(outcome, str(folder))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


@pytest.mark.parametrize("args", [
    ["run", "advection-msd", "--step", "0.1", "--stop", "2"],                          # no --output
    ["run", "advection-msd", "--stop", "2", "--output", "OUT"],                        # no --step
    ["run", "advection-msd", "--step", "0.1", "--output", "OUT"],                      # no --stop
    ["run", "--step", "0.1", "--stop", "2", "--output", "OUT"],                        # no SYSTEM
    ["run", "advection-msd", "--step", "x", "--stop", "2", "--output", "OUT"],
    ["run", "advection-msd", "--step", "0.1", "--stop", "2", "--extrapolation", "3", "--output", "OUT"],
    ["run", "advection-msd", "--step", "0.1", "--stop", "2", "--algorithm", "newton", "--output", "OUT"],
    ["run", "advection-msd", "--step", "0.1", "--stop", "2", "--exchange", "random", "--output", "OUT"],
    ["reference", "pde-ode", "--stop", "2"],                                           # no --output
    ["reference", "pde-ode", "--output", "OUT"],                                       # no --stop
    ["frobnicate"],
    [],
], ids=lambda a: " ".join(a) or "no command")
def test_usage_errors_exit_2(capsys, build_dir, tmp_path, args):
    out = tmp_path / "out.csv"
    outcome = cli(capsys, build_dir, *[str(out) if a == "OUT" else a for a in args])
    assert outcome.status == 2, outcome
    assert "usage:" in outcome.err
    assert "Traceback" not in outcome.err
    assert_empty(tmp_path)


# --- reference -------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", REFERENCE_MODELS)
def test_reference_writes_the_output_grid(capsys, build_dir, tmp_path, model):
    out = tmp_path / "ref.csv"
    outcome = cli(capsys, build_dir, "reference", model, "--stop", "2", "--step-out", "0.1", "--output", str(out))
    assert outcome.status == 0, outcome
    assert str(out) in outcome.out
    header, data = read_csv(out)
    assert header == REFERENCE_HEADER
    assert_time_grid(data[:, 0], 0.0, 2.0, 0.1)
    assert np.isfinite(data).all()
    assert data[0, 1] == 0.5 and data[0, 2] == 0.0  # q0, qdot0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.csv"]


def test_reference_default_output_interval(capsys, build_dir, tmp_path):
    out = tmp_path / "ref.csv"
    assert cli(capsys, build_dir, "reference", "travelling-wave", "--stop", "1", "--output", str(out)).status == 0
    _, data = read_csv(out)
    assert_time_grid(data[:, 0], 0.0, 1.0, 0.01)


def test_reference_with_start(capsys, build_dir, tmp_path):
    out = tmp_path / "ref.csv"
    assert cli(capsys, build_dir, "reference", "underwater", "--start", "1", "--stop", "3", "--step-out", "0.1",
               "--output", str(out)).status == 0
    _, data = read_csv(out)
    assert_time_grid(data[:, 0], 1.0, 3.0, 0.1)


def reference_q(capsys, build_dir: Path, out: Path, model: str, *sets: str) -> np.ndarray:
    args = [a for s in sets for a in ("--set", s)]
    outcome = cli(capsys, build_dir, "reference", model, "--stop", "5", "--step-out", "0.1", *args,
                  "--output", str(out))
    assert outcome.status == 0, outcome
    return read_csv(out)[1][:, 1]


def test_reference_set_changes_q(capsys, build_dir, tmp_path):
    default = reference_q(capsys, build_dir, tmp_path / "a.csv", "characteristics")
    heavy = reference_q(capsys, build_dir, tmp_path / "b.csv", "characteristics", "m=2")
    assert np.max(np.abs(heavy - default)) > 1e-3


def test_reference_set_integer_parameter(capsys, build_dir, tmp_path):
    default = reference_q(capsys, build_dir, tmp_path / "a.csv", "pde-ode")
    fine = reference_q(capsys, build_dir, tmp_path / "b.csv", "pde-ode", "n=40")
    assert np.max(np.abs(fine - default)) > 1e-9


def test_reference_matches_the_cosimulation_roughly(capsys, build_dir, tmp_path):
    """The wave co-simulation's body.q and the monolithic travelling-wave q agree to O(H)."""
    ref, run = tmp_path / "ref.csv", tmp_path / "run.csv"
    assert cli(capsys, build_dir, "reference", "travelling-wave", "--stop", "5", "--step-out", "0.1",
               "--output", str(ref)).status == 0
    assert cli(capsys, build_dir, "run", "wave-msd", "--step", "0.1", "--stop", "5",
               "--output", str(run)).status == 0
    ref_header, ref_data = read_csv(ref)
    run_header, run_data = read_csv(run)
    np.testing.assert_array_equal(ref_data[:, 0], run_data[:, 0])
    error = np.max(np.abs(ref_data[:, ref_header.index("q")] - run_data[:, run_header.index("body.q")]))
    assert error < 0.05


def test_reference_plot_is_a_png(capsys, build_dir, tmp_path):
    out, plot = tmp_path / "ref.csv", tmp_path / "ref.png"
    outcome = cli(capsys, build_dir, "reference", "underwater", "--stop", "5", "--output", str(out),
                  "--plot", str(plot))
    assert outcome.status == 0, outcome
    data = plot.read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 10_000
    assert out.is_file()


REFERENCE_ERRORS = {
    "unknown model": (["no-such-model"], ["no-such-model"]),
    "unknown parameter": (["pde-ode", "--set", "bogus=1"], ["bogus"]),
    "grid parameter of the exact field": (["characteristics", "--set", "n=40"], ["'n'"]),
    "unknown component": (["pde-ode", "--set", "hull.m=2"], ["--set hull.m", "'hull'", "fluid, body"]),
    "component without the variable": (["pde-ode", "--set", "fluid.m=2"], ["--set fluid.m", "'m'"]),
    "wave component of a fluid model": (["pde-ode", "--set", "wave.A=2"], ["'wave'"]),
    "non-numeric value": (["pde-ode", "--set", "m=heavy"], ["heavy"]),
    "NaN value": (["pde-ode", "--set", "m=nan"], ["nan"]),
    "no equals sign": (["pde-ode", "--set", "m"], ["'m'"]),
    "non-integer Integer": (["pde-ode", "--set", "n=2.5"], ["2.5"]),
    "too few grid points": (["pde-ode", "--set", "n=1"], ["n = 1"]),
    "zero mass": (["travelling-wave", "--set", "m=0"], ["m"]),
    "q0 outside with outside = 1": (["pde-ode", "--set", "q0=5", "--set", "outside=1"], ["5.0"]),
    "body leaves the domain": (["pde-ode", "--stop", "8", "--set", "outside=1"], ["outside"]),
    "negative step-out": (["pde-ode", "--step-out", "-0.1"], ["-0.1"]),
    "stop equals start": (["pde-ode", "--stop", "0"], ["--stop"]),
    "NaN stop": (["pde-ode", "--stop", "nan"], ["nan"]),
    "not a whole number of steps": (["pde-ode", "--stop", "1", "--step-out", "0.3"], ["0.3"]),
}


def reference_args(extra: list[str]) -> list[str]:
    model, *rest = extra
    return ["reference", model, "--stop", "2", "--step-out", "0.1", *rest]


@pytest.mark.parametrize("case", sorted(REFERENCE_ERRORS))
def test_reference_bad_input(capsys, build_dir, tmp_path, case):
    extra, names = REFERENCE_ERRORS[case]
    out_dir = tmp_path / "results"
    outcome = cli(capsys, build_dir, *reference_args(extra), "--output", str(out_dir / "ref.csv"),
                  "--plot", str(out_dir / "ref.png"))
    assert_one_error(outcome, *names)
    assert outcome.out == ""
    assert_empty(out_dir)


@pytest.mark.parametrize("extra, names", [
    pytest.param(["pde-ode", "--step-out", "0"], ["--step-out"], id="zero step-out"),
    pytest.param(["pde-ode", "--step-out", "nan"], ["nan"], id="NaN step-out"),
    pytest.param(["characteristics", "--start", "-1", "--stop", "1"], ["-1"], id="characteristics before t = 0"),
])
def test_reference_bad_input_steps_and_start(capsys, build_dir, tmp_path, extra, names):
    out_dir = tmp_path / "results"
    outcome = cli(capsys, build_dir, *reference_args(extra[:1]), *extra[1:], "--output", str(out_dir / "ref.csv"))
    assert_one_error(outcome, *names)
    assert_empty(out_dir)


def test_reference_bad_plot_path_leaves_no_csv(capsys, build_dir, tmp_path):
    folder = tmp_path / "plot.png"
    folder.mkdir()
    outcome = cli(capsys, build_dir, "reference", "travelling-wave", "--stop", "1",
                  "--output", str(tmp_path / "ref.csv"), "--plot", str(folder))
    assert_one_error(outcome, str(folder))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


# --- python -m orchestrator ------------------------------------------------------------------------

def test_subprocess_run_succeeds(build_dir, tmp_path):
    out = tmp_path / "out.csv"
    outcome = run_subprocess(build_dir, tmp_path, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                             "--output", "out.csv")
    assert outcome.status == 0, outcome
    assert outcome.err == ""
    assert "wrote out.csv" in outcome.out
    header, data = read_csv(out)
    assert header == RUN_HEADERS["advection-msd"]
    assert_time_grid(data[:, 0], 0.0, 2.0, 0.1)


def test_subprocess_bad_value(build_dir, tmp_path):
    outcome = run_subprocess(build_dir, tmp_path, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                             "--set", "body.m=nan", "--output", "out.csv")
    assert_one_error(outcome, "body.m", "nan")
    assert len(outcome.err.splitlines()) == 1
    assert outcome.out == ""
    assert_empty(tmp_path)


def test_subprocess_usage_error(build_dir, tmp_path):
    outcome = run_subprocess(build_dir, tmp_path, "run", "advection-msd", "--step", "0.1", "--stop", "2")
    assert outcome.status == 2
    assert "--output" in outcome.err.splitlines()[-1]
    assert "Traceback" not in outcome.err
    assert_empty(tmp_path)


@pytest.mark.parametrize("setting, names", [
    ("fluid.n=1", ["fluid", "n = 1"]),
    ("body.m=0", ["body", "m"]),
])
def test_subprocess_fmu_fails_at_initialisation(build_dir, tmp_path, setting, names):
    """The FMU itself refuses the value (fmi2Fatal in exitInitializationMode)."""
    outcome = run_subprocess(build_dir, tmp_path, "run", "advection-msd", "--step", "0.1", "--stop", "2",
                             "--set", setting, "--output", "out.csv", "--plot", "out.png")
    assert_one_error(outcome, *names)
    assert outcome.out == ""
    assert_empty(tmp_path)


ATTEMPTS = 2


def test_subprocess_fmu_fails_mid_run(build_dir, tmp_path):
    """fluid.outside = 1: the body leaves [0, L] near t = 7 and the fluid's getReal fails.

    When a failed FMI call corrupted the heap (see the module docstring), the process printed the
    right error and then died of a segfault at exit in about 85 % of the runs; so several
    processes run in parallel and every one must end with status 1.
    """
    folders = [tmp_path / f"attempt{i}" for i in range(ATTEMPTS)]
    processes = []
    for folder in folders:
        folder.mkdir()
        processes.append(subprocess.Popen(
            orchestrator_command(build_dir, "run", "advection-msd", "--step", "0.1", "--stop", "8",
                                 "--set", "fluid.outside=1", "--output", "out.csv"),
            cwd=folder, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outcomes = []
    for process in processes:
        out, err = process.communicate(timeout=300)
        outcomes.append(Outcome(process.returncode, out, err))
    for folder, outcome in zip(folders, outcomes):
        assert "outside" in outcome.err  # the FMU's own words reach the user ...
        assert_one_error(outcome, "fluid", "outside")  # ... and the process ends cleanly with status 1
        assert_empty(folder)


# --- build and study --------------------------------------------------------------------------------

@pytest.mark.slow
def test_build_writes_the_three_fmus_in_both_editions_and_the_ssp_files(capsys, tmp_path):
    outcome = cli(capsys, tmp_path, "build")
    assert outcome.status == 0, outcome
    paths = sorted(Path(line) for line in outcome.out.splitlines())
    fmus = ["AdvectionMOL.fmu", "MassSpringDamper.fmu", "TravellingWave.fmu"]
    systems = ["advection-msd.ssp", "wave-msd.ssp", "wave-underwater-msd.ssp"]
    assert sorted(p.name for p in paths) == sorted(fmus * 2 + systems * 2)
    assert sorted(p.name for p in paths if p.parent == tmp_path / "fmus" / "fmi3") == fmus  # the FMI 3.0 edition
    assert sorted(p.name for p in paths if p.parent == tmp_path / "ssp" / "fmi3") == systems  # packed with them
    for path in paths:
        assert path.parent in (tmp_path / "fmus", tmp_path / "fmus" / "fmi3", tmp_path / "ssp", tmp_path / "ssp" / "fmi3")
        assert path.stat().st_size > 1000


@pytest.mark.slow
def test_study_writes_its_files(capsys, build_dir, tmp_path):
    out_dir = tmp_path / "study"
    outcome = cli(capsys, build_dir, "study", "wave-msd", "--steps", "0.2,0.1", "--algorithms", "jacobi",
                  "--extrapolation", "0,1", "--exchange", "ordered", "--stop", "5", "--jobs", "1",
                  "--output-dir", str(out_dir))
    assert outcome.status == 0, outcome
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "error_vs_cost.png", "error_vs_step.png", "errors.csv", "model_motion.png", "orders.csv", "report.md"]
    with (out_dir / "errors.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    assert "travelling-wave" in (out_dir / "report.md").read_text()  # the wave systems' default reference


@pytest.mark.parametrize("extra, names", [
    (["--steps", "0.1,abc"], ["--steps", "abc"]),
    (["--extrapolation", "3"], ["--extrapolation", "3"]),
    (["--algorithms", "newton"], ["--algorithms", "newton"]),
    (["--exchange", "sideways"], ["--exchange", "sideways"]),
    (["--steps", "0.3"], ["0.3", "whole number"]),
    (["--reference", "nope"], ["nope"]),
    (["--jobs", "0", "--steps", "0.5"], ["--jobs"]),
    (["--adaptive-tolerances", "1e-3", "--adaptive-ripple-times", "0,x"], ["--adaptive-ripple-times", "x"]),
    (["--adaptive-tolerances", "1e-3", "--adaptive-ripple-times", "-1"], ["--adaptive-ripple-times: -1.0"]),
    (["--adaptive-tolerances", "0"], ["--adaptive-tolerances: 0.0"]),
    (["--adaptive-tolerances", "1e-3", "--adaptive-smooth-estimates", "auto,maybe"],
     ["--adaptive-smooth-estimates", "maybe"]),
])
def test_study_bad_input(capsys, build_dir, tmp_path, extra, names):
    out_dir = tmp_path / "study"
    outcome = cli(capsys, build_dir, "study", "wave-msd", "--stop", "1", *extra, "--output-dir", str(out_dir))
    assert_one_error(outcome, *names)
    assert not out_dir.exists() or not any(out_dir.iterdir())
