"""The project's binary (native/) in hosts we did not write: a bare C host, FMPy alone.

``tests/c_host/fmu_host.c`` is compiled here with the system cc against FMPy's FMI headers and
run in fresh processes, with neither LD_PRELOAD nor PYTHONPATH: the binary must find libpython,
numpy and scipy from its resources/native.cfg, and the process must exit with status 0 (no
crash at exit, no heap corruption) in every scenario (see fmu_host.c), on both editions of our
three FMUs (``Edition``: the FMI 2.0 FMUs and their FMI 3.0 edition, build/fmus/fmi3): a clean
run, a bad parameter (Error from ExitInitializationMode), a failing step (Discard, the state
unchanged, stepping on after SetFMUState), state save and restore, the body's output
derivatives; in FMI 3.0 also Configuration Mode (AdvectionMOL's n and its array u).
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
from fmpy.model_description import ModelVariable

from fmus import native
from fmus.build import FmuName

HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmu_host.c"
FLUID, BODY, WAVE = FmuName.ADVECTION_MOL, FmuName.MASS_SPRING_DAMPER, FmuName.TRAVELLING_WAVE
Edition = native.FmiVersion
FMI2, FMI3 = Edition.FMI2, Edition.FMI3


@dataclass(frozen=True)
class HostCase:
    """A C host scenario on an FMU: steps, settings (name -> value), what the one error message
    logged must contain (None: no error message), the outputs read ("name" or "name:size",
    comma-separated; None: every output of the FMU, an array at its size)."""

    steps: int
    settings: dict[str, str]
    error: str | None = None
    outputs: str | None = None


STEPS = {"clean": 1000, "bad": 0, "fail": 20, "state": 20, "derivatives": 100, "config": 20}

#: Per FMU and scenario, in both editions: the settings and what the one error message names.
SETTINGS: dict[tuple[FmuName, str], tuple[dict[str, str], str | None]] = {
    (BODY, "clean"): ({}, None), (BODY, "bad"): ({"k": "nan"}, "k = nan"), (BODY, "fail"): ({"u": "nan"}, "u = nan"),
    (BODY, "state"): ({"gamma": "0.2", "m_a": "1"}, None),  # drag: the DOP853 path, state with its cache
    (BODY, "derivatives"): ({"u": "1.5", "gamma": "0.2"}, None),  # q' = qdot, qdot' = the equation, impulse' = h u
    (WAVE, "clean"): ({}, None), (WAVE, "bad"): ({"A": "inf"}, "A = inf"), (WAVE, "fail"): ({"q": "nan"}, "q = nan"),
    (WAVE, "state"): ({}, None),
    (FLUID, "clean"): ({}, None), (FLUID, "bad"): ({"n": "1"}, "n = 1"), (FLUID, "fail"): ({"q": "nan"}, "q = nan"),
    (FLUID, "state"): ({"n": "50"}, None),  # FMI 3.0: n in Configuration Mode, the array u of 50
}
#: What an edition adds or does otherwise. FMI 3.0: n is a structural parameter (set in
#: Configuration Mode; n = 1 is refused by fmi3ExitConfigurationMode, tests/test_fmus3.py), so
#: the bad parameter is L; reading u with one value more than n is fmi3Error.
EDITION_SETTINGS: dict[Edition, dict[tuple[FmuName, str], tuple[dict[str, str], str | None]]] = {
    FMI2: {},
    FMI3: {(FLUID, "bad"): ({"L": "0"}, "L = 0.0"),
           (FLUID, "config"): ({"n": "40"}, "get_float64 returned 40 values for 1 value references, not the 41")},
}
CASES = {(edition, name, scenario): HostCase(STEPS[scenario], *settings)
         for edition in Edition for (name, scenario), settings in {**SETTINGS, **EDITION_SETTINGS[edition]}.items()}
#: The FMU setting kinds of fmu_host (a structural parameter: "s", set in Configuration Mode).
KIND = {"Float64": "r", "Real": "r", "Int32": "i", "Integer": "i", "Int64": "l", "UInt64": "u"}


def case_id(key: tuple[Edition, FmuName, str]) -> str:
    return "-".join((key[0].name, key[1].value, key[2]))


@dataclass(frozen=True)
class Unpacked:
    """An extracted FMU and what the C host's command line needs."""

    binary: Path
    resources: str  #: FMI 2.0: a file URI; FMI 3.0: a path with a trailing separator, as FMPy passes it
    token: str  #: the GUID or instantiationToken
    variables: dict[str, ModelVariable]
    outputs: tuple[str, ...]  #: the names of the outputs


Unpackeds = dict[tuple[Edition, FmuName], Unpacked]  #: both editions of each FMU, extracted


def unpack(fmu: Path, folder: Path) -> Unpacked:
    """``fmu`` extracted into ``folder``."""
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    return unpack_folder(folder)


def unpack_folder(folder: Path) -> Unpacked:
    """The extracted FMU in ``folder``."""
    md = read_model_description(str(folder))
    edition = Edition.of(md.fmiVersion)
    return Unpacked(folder / "binaries" / edition.value.platform / f"{md.coSimulation.modelIdentifier}.so",
                    f"{folder / 'resources'}/" if edition is FMI3 else (folder / "resources").as_uri(), md.guid,
                    {v.name: v for v in md.modelVariables}, tuple(u.variable.name for u in md.outputs))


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
def unpacked(fmu_paths: dict[FmuName, Path], fmu3_paths: dict[FmuName, Path],
             tmp_path_factory: pytest.TempPathFactory) -> Unpackeds:
    """Both editions of each FMU, extracted."""
    paths = {FMI2: fmu_paths, FMI3: fmu3_paths}
    return {(edition, name): unpack(paths[edition][name], tmp_path_factory.mktemp(f"{edition.name}_{name.value}"))
            for edition in Edition for name in FmuName}


def every_output(fmu: Unpacked, settings: dict[str, str]) -> str:
    """The FMU's outputs, an array as name:size at the size its structural parameter has."""
    def size(variable: ModelVariable) -> str:
        dimension = variable.dimensions[0]
        return str(dimension.start or settings.get(dimension.variable.name, dimension.variable.start))

    return ",".join(f"{o}:{size(fmu.variables[o])}" if fmu.variables[o].dimensions else o for o in fmu.outputs)


def command(host: Path, fmu: Unpacked, scenario: str, case: HostCase) -> list[str]:
    """fmu_host's command line of ``case``."""
    vr = {name: v.valueReference for name, v in fmu.variables.items()}
    outputs = ",".join(f"{vr[name]}{':' + size if size else ''}" for name, _, size in
                       (o.partition(":") for o in (case.outputs or every_output(fmu, case.settings)).split(",")))
    def kind(v: ModelVariable) -> str:
        return "s" if v.causality == "structuralParameter" else KIND[v.type]

    settings = [f"{kind(fmu.variables[k])}:{vr[k]}={v}" for k, v in case.settings.items()]
    return [str(host), str(fmu.binary), fmu.resources, fmu.token, scenario, str(case.steps), outputs, *settings]


def host_command(host: Path, fmus: Unpackeds, key: tuple[Edition, FmuName, str]) -> list[str]:
    """The command line of one of our FMUs' cases (``CASES``)."""
    edition, name, scenario = key
    return command(host, fmus[(edition, name)], scenario, CASES[key])


def run_host(command: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, capture_output=True, text=True, env=c_host_environment(), timeout=300)


def run_in_100_processes(command: list[str]) -> list[subprocess.CompletedProcess[str]]:
    """``command`` in 100 processes, two at a time; asserts that every one exits with status 0."""
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(lambda _: run_host(command), range(100)))
    failed = [r for r in runs if r.returncode != 0]
    assert not failed, f"{len(failed)} of 100 failed; first: {failed[0].returncode} {failed[0].stderr[-1500:]}"
    return runs


def check(done: subprocess.CompletedProcess[str], scenario: str, case: HostCase) -> None:
    """Exit status 0, the scenario passed, and exactly the one error message expected (naming the
    variable and its value), or none."""
    assert done.returncode == 0, (done.returncode, done.stdout[-1500:], done.stderr[-1500:])
    assert f"fmu_host: {scenario} passed" in done.stdout
    errors = re.findall(r"^\[3\] host: (.*)$", done.stdout, re.MULTILINE)
    if case.error is None:
        assert errors == [], errors
    else:
        assert len(errors) == 1 and errors[0].startswith("host: ") and case.error in errors[0], errors


@pytest.mark.parametrize("key", list(CASES), ids=case_id)
@pytest.mark.slow
def test_c_host_runs_each_scenario(c_host: Path, unpacked: Unpackeds,
                                   key: tuple[Edition, FmuName, str]) -> None:
    check(run_host(host_command(c_host, unpacked, key)), key[2], CASES[key])


@pytest.mark.slow
@pytest.mark.parametrize("key", [k for k in CASES if k[2] in ("clean", "bad", "fail", "config")], ids=case_id)
def test_c_host_exits_cleanly_in_100_of_100_processes(c_host: Path, unpacked: Unpackeds,
                                                      key: tuple[Edition, FmuName, str]) -> None:
    # pythonfmu's own binary crashed at exit in 9 of 10 such processes (MassSpringDamper, clean
    # run). About 1 s of CPU per process (Python, numpy and scipy start in each), two at a time
    # on a 2-core machine: see docs/loading-fmus.md for the measured wall time.
    for done in run_in_100_processes(host_command(c_host, unpacked, key)):
        check(done, key[2], CASES[key])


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
@pytest.mark.parametrize("key", [(FMI2, BODY, "fail"), (FMI3, BODY, "fail"), (FMI3, FLUID, "config"),
                                 (FMI3, FLUID, "state")], ids=case_id)
def test_valgrind_finds_no_invalid_access_or_free(c_host: Path, unpacked: Unpackeds,
                                                   tmp_path: Path, key: tuple[Edition, FmuName, str]) -> None:
    # The failing step (an exception-free refusal, state get/set, free) in both editions; in FMI
    # 3.0 also Configuration Mode with the array u, and state restore with it (n = 50).
    done, problems = run_under_memcheck(host_command(c_host, unpacked, key), tmp_path / "memcheck.log")
    check(done, key[2], CASES[key])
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


@pytest.mark.parametrize("edition", list(Edition), ids=lambda e: e.name)
def test_an_environment_variable_overrides_the_recorded_libpython(c_host: Path, unpacked: Unpackeds,
                                                                  edition: Edition) -> None:
    command = host_command(c_host, unpacked, (edition, WAVE, "clean"))
    env = dict(c_host_environment(), COSIM_FMU_PYTHON_LIBRARY="/nonexistent/libpython3.so")
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    instantiate = "fmi3InstantiateCoSimulation" if edition is FMI3 else "fmi2Instantiate"
    assert done.returncode == 1 and f"{instantiate} returned NULL" in done.stderr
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


@pytest.mark.parametrize("edition", list(Edition), ids=lambda e: e.name)
def test_environment_variables_stand_in_for_paths_missing_on_another_machine(
        c_host: Path, unpacked: Unpackeds, tmp_path: Path, edition: Edition) -> None:
    # An FMU whose recorded libpython and site-packages do not exist (as on another machine)
    # runs when the two variables name real ones.
    key = (edition, WAVE, "clean")
    folder = unpacked[key[:2]].binary.parents[2]
    shutil.copytree(folder, tmp_path / "moved")
    moved = unpack_folder(tmp_path / "moved")
    config = tmp_path / "moved" / "resources" / "native.cfg"
    recorded = dict(line.split(" = ", 1) for line in config.read_text().splitlines() if " = " in line)
    config.write_text(config.read_text().replace(recorded["python_library"], "/gone/libpython3.so")
                      .replace(recorded["site_packages"], "/gone/site-packages"))
    command_line = command(c_host, moved, "clean", CASES[key])
    assert run_host(command_line).returncode != 0
    env = dict(c_host_environment(), COSIM_FMU_PYTHON_LIBRARY=recorded["python_library"],
               COSIM_FMU_SITE_PACKAGES=recorded["site_packages"])
    check(subprocess.run(command_line, capture_output=True, text=True, env=env, timeout=300), "clean", CASES[key])
