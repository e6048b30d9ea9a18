"""What a user meets first: safe output files, help, messages, options in any position, Ctrl-C.

Uses the helpers of ``test_cli`` (in-process ``main`` with captured output; real processes
where the exit status, stderr or a signal matter).
"""

from __future__ import annotations

import argparse
import ast
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import orchestrator.cli
import orchestrator.studies.paper
import orchestrator.studies.study
from orchestrator.cli import HelpFormatter, parser
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.exchange import ExchangeMode
from orchestrator.studies.study import AdaptiveRow, BudgetRow, RunRow, Scheme, StudyConfig, StudyResult
from orchestrator.systems.system import BuiltinSystem

from .test_cli import (Outcome, assert_empty, assert_one_error, build_dir, cli, orchestrator_command,  # noqa: F401
                       read_csv, subprocess_env)

RUN = ["run", "advection-msd", "--step", "0.1", "--stop", "2"]


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any co-simulation, study or paper solve fails the test: an error must come before the work."""
    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("the work started before the outputs were checked")

    monkeypatch.setattr(orchestrator.cli, "simulate", forbidden)
    monkeypatch.setattr(orchestrator.studies.study, "run_study", forbidden)
    monkeypatch.setattr(orchestrator.studies.paper, "solve_all", forbidden)


# --- safe outputs ----------------------------------------------------------------------------------

def test_a_device_is_refused_and_left_alone(capsys, build_dir, no_work):
    outcome = cli(capsys, build_dir, *RUN, "--output", "/dev/null")
    assert_one_error(outcome, "--output /dev/null", "character device", "not a regular file")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_a_fifo_is_refused_and_left_alone(capsys, build_dir, tmp_path, no_work):
    fifo = tmp_path / "out.csv"
    os.mkfifo(fifo)
    outcome = cli(capsys, build_dir, *RUN, "--output", str(tmp_path / "ok.csv"), "--plot", str(fifo))
    assert_one_error(outcome, f"--plot {fifo}", "FIFO")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_a_folder_is_refused_before_the_work(capsys, build_dir, tmp_path, no_work):
    outcome = cli(capsys, build_dir, *RUN, "--output", str(tmp_path))
    assert_one_error(outcome, f"--output {tmp_path}", "folder")


@pytest.mark.parametrize("plot", ["same", "relative", "symlink"])
def test_output_and_plot_must_be_different_files(capsys, build_dir, tmp_path, monkeypatch, no_work, plot):
    """The same file named twice, also as a relative path or through a symlink (compared resolved)."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "ok.csv"
    (tmp_path / "link.png").symlink_to(out)
    other = {"same": str(out), "relative": "ok.csv", "symlink": str(tmp_path / "link.png")}[plot]
    outcome = cli(capsys, build_dir, *RUN, "--output", str(out), "--plot", other)
    assert_one_error(outcome, "--output", "--plot", "same file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.png"]


def test_a_symlink_is_written_through(capsys, build_dir, tmp_path):
    target = tmp_path / "real" / "results.csv"
    target.parent.mkdir()
    target.write_text("old\n")
    link = tmp_path / "out.csv"
    link.symlink_to(target)
    dangling = tmp_path / "out.png"
    dangling.symlink_to(tmp_path / "real" / "plot.png")
    outcome = cli(capsys, build_dir, *RUN, "--output", str(link), "--plot", str(dangling))
    assert outcome.status == 0, outcome
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert dangling.is_symlink() and (tmp_path / "real" / "plot.png").read_bytes().startswith(b"\x89PNG")
    header, data = read_csv(target)
    assert header[0] == "time" and data.shape[0] == 21
    assert sorted(p.name for p in target.parent.iterdir()) == ["plot.png", "results.csv"]  # no temporary left


def test_a_replaced_file_keeps_its_mode(capsys, build_dir, tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("old\n")
    out.chmod(0o600)
    assert cli(capsys, build_dir, *RUN, "--output", str(out)).status == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and out.read_text().startswith("time,")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write a read-only file")
def test_a_read_only_file_is_not_replaced(capsys, build_dir, tmp_path, no_work):
    out = tmp_path / "out.csv"
    out.write_text("not ours\n")
    out.chmod(0o444)
    assert_one_error(cli(capsys, build_dir, *RUN, "--output", str(out)), "read-only")
    assert out.read_text() == "not ours\n"


@pytest.mark.parametrize("command", [
    [*RUN, "--output", "/sys/x.csv"],
    [*RUN, "--output", str(Path(__file__)) + "/x.csv"],    # a file where a folder should be
    ["reference", "pde-ode", "--stop", "2", "--output", "/sys/x.csv"],
    ["study", "wave-msd", "--steps", "0.5", "--stop", "1", "--output-dir", "/sys/study"],
    ["paper", "--output-dir", "/sys/paper"],
], ids=["run", "run-not-a-folder", "reference", "study", "paper"])
def test_an_unwritable_place_is_found_before_the_work(capsys, build_dir, no_work, monkeypatch, command):
    import orchestrator.references.models

    monkeypatch.setattr(orchestrator.references.models, "solve", lambda *a, **k: pytest.fail("solved first"))
    outcome = cli(capsys, build_dir, *command)
    assert_one_error(outcome, "/sys" if "/sys" in " ".join(command) else "not a folder")


def test_study_output_dir_that_is_a_file(capsys, build_dir, tmp_path, no_work):
    file = tmp_path / "study"
    file.write_text("mine\n")
    outcome = cli(capsys, build_dir, "study", "wave-msd", "--steps", "0.5", "--stop", "1", "--output-dir", str(file))
    assert_one_error(outcome, str(file), "not a folder")
    assert file.read_text() == "mine\n"


# --- help and options --------------------------------------------------------------------------------

def modules_loaded_by(call: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has loaded after ``from orchestrator.cli import
    main`` and the statement ``call``."""
    code = (f"import sys\nfrom orchestrator.cli import main\n{call}\n"
            f"print(sorted(m for m in {modules!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], env=subprocess_env(), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return ast.literal_eval(done.stdout.splitlines()[-1])


def test_help_imports_neither_scipy_nor_matplotlib_nor_the_physics():
    call = "try:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    assert modules_loaded_by(call, ("scipy", "scipy.signal", "scipy.stats", "matplotlib", "fmus.physics")) == []


def test_a_run_imports_only_what_it_needs(build_dir, tmp_path):
    """A plain run loads neither the references (scipy.integrate, the physics' solvers) nor
    matplotlib; nor do our FMUs load scipy.signal or scipy.stats (the start-up of every run)."""
    call = (f"assert main(['--build-dir', {str(build_dir)!r}, 'run', 'advection-msd', '--step', '0.1', "
            f"'--stop', '1', '--output', {str(tmp_path / 'out.csv')!r}]) == 0")
    heavy = ("scipy.integrate", "scipy.optimize", "scipy.signal", "scipy.stats", "scipy.interpolate", "matplotlib",
             "orchestrator.references.models")
    assert modules_loaded_by(call, heavy) == []


def test_top_level_help_lists_every_command_in_plain_text(capsys):
    with pytest.raises(SystemExit):
        parser().parse_args(["--help"])
    text = capsys.readouterr().out
    assert "``" not in text
    for name in ("build", "run", "reference", "study", "paper", "validate"):
        assert f"    {name} " in text


def subcommands() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("name", sorted(subcommands()))
def test_every_option_help_gives_its_default(name):
    """Each option says its default (shown by the formatter or in its text), unless it is a
    flag, required, or has no value without being given (then its text says so)."""
    formatter = HelpFormatter(prog="orchestrator")
    for action in subcommands()[name]._actions:
        if not action.option_strings or action.required or isinstance(action, (argparse._HelpAction,
                                                                               argparse._StoreTrueAction)):
            continue
        text = formatter._get_help_string(action)
        assert "default" in text or "required" in text, (name, action.option_strings, text)


@pytest.mark.parametrize("where", ["before", "after"])
def test_global_options_before_or_after_the_command(where):
    args = ["--build-dir", "B", "-v"]
    argv = [*args, "run", "x", "--output", "o"] if where == "before" else ["run", "x", "--output", "o", *args]
    parsed = parser().parse_args(argv)
    assert parsed.verbose is True and parsed.build_dir == "B"
    default = parser().parse_args(["run", "x", "--output", "o"])
    assert default.verbose is False and Path(default.build_dir).name == "build"


@pytest.mark.parametrize("args, missing", [
    (["run", "advection-msd", "--step", "0.1", "--output", "o.csv"], "--stop"),
    (["run", "advection-msd", "--stop", "2", "--output", "o.csv"], "--step"),
    (["reference", "pde-ode", "--output", "o.csv"], "--stop"),
])
def test_a_missing_option_shows_the_command_usage(capsys, build_dir, args, missing):
    outcome = cli(capsys, build_dir, *args)
    assert outcome.status == 2
    assert outcome.err.startswith(f"usage: orchestrator {args[0]} ")
    assert missing in outcome.err.splitlines()[-1]


# --- messages -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("option, value, choices", [
    ("--algorithms", "gs", "jacobi, gauss-seidel"),
    ("--exchange", "sideways", "ordered, naive"),
    ("--extrapolation", "3", "0, 1, 2"),
    ("--adaptive-estimators", "exact", "interface, balance"),
])
def test_study_list_errors_give_the_choices(capsys, build_dir, tmp_path, option, value, choices):
    outcome = cli(capsys, build_dir, "study", "wave-msd", "--stop", "1", option, value, "--output-dir",
                  str(tmp_path / "s"))
    assert_one_error(outcome, f"{option}: {value!r}", choices)


def test_study_step_error_names_steps_with_clean_numbers(capsys, build_dir, tmp_path):
    outcome = cli(capsys, build_dir, "study", "wave-msd", "--steps", "0.15", "--stop", "50", "--output-dir",
                  str(tmp_path / "s"))
    assert_one_error(outcome, "--steps = 0.15", "nearest: 333 steps, stop = 49.95)")
    assert "--step " not in outcome.err and "49.9499" not in outcome.err


def test_paper_step_error_speaks_of_the_paper(capsys, build_dir, tmp_path, no_work):
    outcome = cli(capsys, build_dir, "paper", "--step", "0.03", "--output-dir", str(tmp_path / "p"))
    assert_one_error(outcome, "--step = 0.03", "[0, 200] s", "--step 0.025")
    assert "--stop" not in outcome.err and "--start" not in outcome.err
    assert_empty(tmp_path)


@pytest.mark.parametrize("setting, fix", [("body.h=2", "--set fluid.h=2"), ("fluid.h=2", "--set body.h=2")])
def test_balance_error_suggests_keeping_the_value_given(capsys, build_dir, tmp_path, setting, fix):
    outcome = cli(capsys, build_dir, *RUN, "--set", setting, "--output", str(tmp_path / "o.csv"))
    assert_one_error(outcome, fix)
    assert "=1.0" not in outcome.err.splitlines()[-1]  # the default is not what the user gave


@pytest.mark.parametrize("model, dotted, plain", [
    ("pde-ode", "fluid.n=40", "n=40"),
    ("pde-ode", "body.m=2", "m=2"),
    ("travelling-wave", "wave.kappa=2", "kappa=2"),
])
def test_reference_set_takes_the_system_form_and_plain_names(capsys, build_dir, tmp_path, model, dotted, plain):
    files = {}
    for name, setting in (("dotted", dotted), ("plain", plain), ("default", None)):
        files[name] = tmp_path / f"{name}.csv"
        extra = ["--set", setting] if setting else []
        outcome = cli(capsys, build_dir, "reference", model, "--stop", "3", "--step-out", "0.1", *extra,
                      "--output", str(files[name]))
        assert outcome.status == 0, outcome
    assert files["dotted"].read_bytes() == files["plain"].read_bytes()
    assert files["dotted"].read_bytes() != files["default"].read_bytes()


def test_study_counts_every_run():
    """The count printed (and in report.md) is of every co-simulation run, with the references."""
    scheme = Scheme(Algorithm.JACOBI, 1, ExchangeMode.ORDERED)
    system = BuiltinSystem.ADVECTION_MSD.build(Path("fmus"))
    config = StudyConfig(system=system, steps=(0.1, 0.05), schemes=(scheme,),
                         reference=orchestrator.studies.study.ReferenceModel.PDE_ODE, budget_ns=(20, 40),
                         adaptive_tolerances=(1e-3,))
    rows = [RunRow(scheme, 0.1), RunRow(scheme, 0.05, failure="SlaveError: x")]
    budget = [BudgetRow(n, scheme, h, 0.0, 0.0, 0.0) for n in (20, 40) for h in (0.1, 0.05)]
    result = StudyResult(config, rows, [], budget, 1.0, 1.0, adaptive=[AdaptiveRow(scheme, 1e-3)])
    assert result.count_text() == ("7 co-simulations (2 at the study's steps, 4 for the error budget, 1 adaptive; "
                                   "1 failed) and 4 reference solutions")


# --- Ctrl-C --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_ctrl_c_ends_the_run_cleanly(build_dir, tmp_path):
    """SIGINT while the FMUs step: exit 130, ``interrupted at t = ...``, no file, no FMU noise.

    Python raises KeyboardInterrupt wherever it runs, mostly inside an FMU's doStep, where
    pythonfmu turns it into "Fatal py exception encountered"; the master defers it to its own
    code. The signal is sent once the run is past t = 6.9 s (the fluid's first warning).
    """
    process = subprocess.Popen(
        orchestrator_command(build_dir, "run", "advection-msd", "--step", "0.001", "--stop", "200",
                             "--output", "out.csv", "--plot", "out.png"),
        cwd=tmp_path, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    before = ""
    while "outside" not in before and process.poll() is None:  # log lines (e.g. packing the .ssp) first
        before += process.stderr.readline()
    assert "outside" in before, before
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, (out, err)
    lines = (before + err).splitlines()
    assert lines[-1].startswith("orchestrator: interrupted at t = "), lines
    assert float(lines[-1].split("= ")[1].split()[0]) > 6.9
    assert "Fatal" not in err and "Traceback" not in err and out == ""
    assert_empty(tmp_path)


@pytest.mark.slow
def test_ctrl_c_ends_a_study_and_its_workers(build_dir, tmp_path):
    """SIGINT to the whole process group (as a terminal sends it) while the workers run: exit 130,
    one line, no file, no worker left, no FMU noise."""
    process = subprocess.Popen(
        orchestrator_command(build_dir, "study", "advection-msd", "--jobs", "2", "--output-dir", "out"),
        cwd=tmp_path, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        process.wait(timeout=10)  # the default study takes minutes: it is still running
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, (out, err)
    assert err.splitlines()[-1] == "orchestrator: interrupted", err
    assert "Fatal" not in err and "Traceback" not in err and out == ""
    assert_empty(tmp_path / "out")
    for _ in range(100):  # the group is gone: no worker outlived the study (they may take a moment)
        try:
            os.killpg(process.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("a worker of the study is still running")
