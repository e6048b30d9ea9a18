"""The project's FMI 2.0 binary (native/) in hosts we did not write: a bare C host, FMPy alone.

``tests/c_host/fmu_host.c`` is compiled here with the system cc against FMPy's FMI 2.0 headers
and run in fresh processes, with neither LD_PRELOAD nor PYTHONPATH: the binary must find
libpython, numpy and scipy from its resources/native.cfg, and the process must exit with
status 0 (no crash at exit, no heap corruption) in every scenario (see fmu_host.c):
a clean run, a bad parameter, a failing step with state restore, state save and restore.
"""

from __future__ import annotations

import concurrent.futures
import os
import re
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from fmpy import read_model_description, simulate_fmu

from fmus import native
from fmus.build import FmuName

HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmu_host.c"
SCENARIOS = ("clean", "bad", "fail", "state")
FLUID, BODY, WAVE = FmuName.ADVECTION_MOL, FmuName.MASS_SPRING_DAMPER, FmuName.TRAVELLING_WAVE

#: Per FMU and scenario: the settings (name -> value) and what the failure message names.
SETTINGS = {
    (BODY, "clean"): {}, (BODY, "bad"): {"k": "nan"}, (BODY, "fail"): {"u": "nan"},
    (BODY, "state"): {"gamma": "0.2", "m_a": "1"},  # drag: the DOP853 path, state with its cache
    (WAVE, "clean"): {}, (WAVE, "bad"): {"A": "inf"}, (WAVE, "fail"): {"q": "nan"}, (WAVE, "state"): {},
    (FLUID, "clean"): {}, (FLUID, "bad"): {"n": "1"}, (FLUID, "fail"): {"q": "nan"},
    (FLUID, "state"): {"n": "50"},
}
NAMED = {"bad": {BODY: "k = nan", WAVE: "A = inf", FLUID: "n = 1"}, "fail": {BODY: "u = nan", WAVE: "q = nan",
                                                                              FLUID: "q = nan"}}
STEPS = {"clean": 1000, "bad": 0, "fail": 20, "state": 20}


@dataclass(frozen=True)
class Unpacked:
    """An extracted FMU and what the C host's command line needs."""

    binary: Path
    resources_uri: str
    guid: str
    vrs: dict[str, tuple[str, int]]  #: name -> (type, value reference)
    outputs: str  #: comma-separated value references of the outputs


def c_host_environment() -> dict[str, str]:
    """This environment without LD_PRELOAD, PYTHONPATH and the binary's own overrides."""
    drop = {"LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "COSIM_FMU_PYTHON_LIBRARY", "COSIM_FMU_SITE_PACKAGES"}
    return {k: v for k, v in os.environ.items() if k not in drop}


@pytest.fixture(scope="session")
def c_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fmu_host compiled with cc, warnings as errors."""
    output = tmp_path_factory.mktemp("c_host") / "fmu_host"
    compiler = native.c_compiler()
    done = subprocess.run([*compiler, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-g",
                           f"-I{native.fmi2_headers()}", str(HOST_SOURCE), "-o", str(output), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return output


@pytest.fixture(scope="session")
def unpacked(fmu_paths: dict[FmuName, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[FmuName, Unpacked]:
    result = {}
    for name, path in fmu_paths.items():
        folder = tmp_path_factory.mktemp(name.value)
        with zipfile.ZipFile(path) as archive:
            archive.extractall(folder)
        md = read_model_description(str(folder))
        result[name] = Unpacked(folder / "binaries" / "linux64" / f"{name.value}.so",
                                (folder / "resources").as_uri(), md.guid,
                                {v.name: (v.type, v.valueReference) for v in md.modelVariables},
                                ",".join(str(u.variable.valueReference) for u in md.outputs))
    return result


def host_command(host: Path, fmu: Unpacked, name: FmuName, scenario: str) -> list[str]:
    settings = [f"{'i' if fmu.vrs[k][0] == 'Integer' else 'r'}:{fmu.vrs[k][1]}={v}"
                for k, v in SETTINGS[(name, scenario)].items()]
    return [str(host), str(fmu.binary), fmu.resources_uri, fmu.guid, scenario, str(STEPS[scenario]),
            fmu.outputs, *settings]


def run_host(command: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, capture_output=True, text=True, env=c_host_environment(), timeout=300)


def run_in_100_processes(command: list[str]) -> list[subprocess.CompletedProcess[str]]:
    """``command`` in 100 processes, two at a time; asserts that every one exits with status 0."""
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda _: run_host(command), range(100)))
    failed = [r for r in runs if r.returncode != 0]
    assert not failed, f"{len(failed)} of 100 failed; first: {failed[0].returncode} {failed[0].stderr[-1500:]}"
    return runs


def check_run(done: subprocess.CompletedProcess[str], name: FmuName, scenario: str) -> None:
    assert done.returncode == 0, (done.returncode, done.stdout[-1500:], done.stderr[-1500:])
    assert f"fmu_host: {scenario} passed" in done.stdout
    errors = re.findall(r"^\[3\] host: (.*)$", done.stdout, re.MULTILINE)
    if scenario in NAMED:  # exactly one error message, naming the variable and its value
        assert len(errors) == 1 and errors[0].startswith("host: ") and NAMED[scenario][name] in errors[0], errors
    else:
        assert errors == [], errors


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("name", list(FmuName))
def test_c_host_runs_each_scenario(c_host: Path, unpacked: dict[FmuName, Unpacked], name: FmuName,
                                   scenario: str) -> None:
    check_run(run_host(host_command(c_host, unpacked[name], name, scenario)), name, scenario)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["clean", "bad", "fail"])
@pytest.mark.parametrize("name", list(FmuName))
def test_c_host_exits_cleanly_in_100_of_100_processes(c_host: Path, unpacked: dict[FmuName, Unpacked],
                                                      name: FmuName, scenario: str) -> None:
    # pythonfmu's own binary crashed at exit in 9 of 10 such processes (MassSpringDamper, clean
    # run). About 1 s of CPU per process (Python, numpy and scipy start in each): 900
    # processes, two at a time on a 2-core machine, take about 8 minutes when it is quiet.
    for done in run_in_100_processes(host_command(c_host, unpacked[name], name, scenario)):
        check_run(done, name, scenario)


def run_under_memcheck(command: list[str], log: Path) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """``command`` under valgrind memcheck: the process, and the reports in our code.

    CPython's allocator is off so that memcheck sees every block. Counted: invalid reads and
    writes, invalid or mismatched frees, except glibc's dynamic loader reading past a string
    while it resolves a library's rpath (ld.so's strncmp: a memcheck false positive on this
    system). CPython's interpreter loop has "uninitialised value" reports of its own without
    its suppression file; those are not counted.
    """
    done = subprocess.run(["valgrind", "--tool=memcheck", "--errors-for-leak-kinds=none", f"--log-file={log}",
                           *command], capture_output=True, text=True, timeout=900,
                          env=dict(c_host_environment(), PYTHONMALLOC="malloc"))
    lines = [re.sub(r"^==\d+== ?", "", line) for line in log.read_text().splitlines()]
    assert "ERROR SUMMARY" in lines[-1]
    blocks = "\n".join(lines).split("\n\n")  # memcheck separates its reports by an empty line
    bad = [b for b in blocks if re.match(r"(Invalid (read|write|free)|Mismatched free)", b.strip())]
    return done, [b for b in bad if "dl-load.c" not in b]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_valgrind_finds_no_invalid_access_or_free(c_host: Path, unpacked: dict[FmuName, Unpacked],
                                                   tmp_path: Path) -> None:
    # The failing-step scenario (an exception-free refusal, save/restore, free) under memcheck.
    done, problems = run_under_memcheck(host_command(c_host, unpacked[BODY], BODY, "fail"), tmp_path / "memcheck.log")
    check_run(done, BODY, "fail")
    assert not problems, "\n\n".join(problems[:3])


@pytest.mark.parametrize("name", list(FmuName))
def test_fmpy_simulates_each_fmu_alone(fmu_paths: dict[FmuName, Path], name: FmuName) -> None:
    # FMPy's simulate_fmu with nothing but the FMU: the DefaultExperiment gives 0 to 50 s in
    # steps of 0.1 (501 rows); our orchestrator must agree on the same communication points.
    result = simulate_fmu(str(fmu_paths[name]))
    assert len(result) == 501 and result["time"][0] == 0.0 and result["time"][-1] == 50.0
    outputs = [n for n in result.dtype.names if n != "time"]
    assert all(abs(result[n]).max() < 1e3 for n in outputs)


def test_fmpy_reports_a_bad_parameter_as_fmi2_error(fmu_paths: dict[FmuName, Path]) -> None:
    with pytest.raises(Exception, match=r"fmi2ExitInitializationMode failed with status 3"):
        simulate_fmu(str(fmu_paths[FLUID]), start_values={"n": 1})


def test_no_c_compiler_stops_the_build_with_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc or clang
    monkeypatch.delenv("CC", raising=False)
    from fmus.build import main

    assert main([str(tmp_path / "fmus")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no C compiler found" in err and "apt-get install gcc" in err
    assert not (tmp_path / "fmus").exists() or not any((tmp_path / "fmus").iterdir())


def test_the_fmus_ship_only_the_project_binary(fmu_paths: dict[FmuName, Path]) -> None:
    for name, path in fmu_paths.items():
        with zipfile.ZipFile(path) as archive:
            binaries = [n for n in archive.namelist() if n.startswith("binaries/")]
            config = archive.read("resources/native.cfg").decode()
        assert binaries == [f"binaries/linux64/{name.value}.so"]
        assert f"class = {name.value}" in config and "site_packages = " in config


def test_the_built_fmus_get_the_usual_file_mode(fmu_paths: dict[FmuName, Path]) -> None:
    """An FMU is for other users and tools to read: its mode follows the umask (0644 under the
    usual 022), not the 0600 of the temporary file it is written through."""
    umask = os.umask(0)
    os.umask(umask)
    for path in fmu_paths.values():
        assert path.stat().st_mode & 0o777 == 0o666 & ~umask, (path, oct(path.stat().st_mode))


def test_an_environment_variable_overrides_the_recorded_libpython(c_host: Path,
                                                                  unpacked: dict[FmuName, Unpacked]) -> None:
    command = host_command(c_host, unpacked[WAVE], WAVE, "clean")
    env = dict(c_host_environment(), COSIM_FMU_PYTHON_LIBRARY="/nonexistent/libpython3.so")
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 1 and "fmi2Instantiate returned NULL" in done.stderr
    assert "cannot load libpython (/nonexistent/libpython3.so)" in done.stdout and "COSIM_FMU_PYTHON_LIBRARY" in done.stdout


def test_orchestrator_build_without_a_c_compiler_is_a_one_line_error(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    from orchestrator.cli import main

    assert main(["--build-dir", str(tmp_path / "build"), "build"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("orchestrator: error: no C compiler found") and err.count("\n") == 1


def test_environment_variables_stand_in_for_paths_missing_on_another_machine(
        c_host: Path, unpacked: dict[FmuName, Unpacked], tmp_path: Path) -> None:
    # An FMU whose recorded libpython and site-packages do not exist (as on another machine)
    # runs when the two variables name real ones.
    fmu = unpacked[WAVE]
    moved = tmp_path / "moved"
    shutil.copytree(fmu.binary.parents[2], moved)
    config = moved / "resources" / "native.cfg"
    recorded = dict(line.split(" = ", 1) for line in config.read_text().splitlines() if " = " in line)
    config.write_text(config.read_text().replace(recorded["python_library"], "/gone/libpython3.so")
                      .replace(recorded["site_packages"], "/gone/site-packages"))
    command = host_command(c_host, fmu, WAVE, "clean")
    command[1:3] = [str(moved / fmu.binary.relative_to(fmu.binary.parents[2])), (moved / "resources").as_uri()]
    assert run_host(command).returncode != 0
    env = dict(c_host_environment(), COSIM_FMU_PYTHON_LIBRARY=recorded["python_library"],
               COSIM_FMU_SITE_PACKAGES=recorded["site_packages"])
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    check_run(done, WAVE, "clean")
