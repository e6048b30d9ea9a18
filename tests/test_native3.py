"""The project's FMI 3.0 binary (native/fmi3) in hosts we did not write: the bare C host and FMPy.

The binary runs small pythonfmu3 test slaves (``tests/native_fmus/``: Native3, which exercises
every status the binary maps, and our Types3 of ``tests/type_fmus``) with both binaries
compiled here; Native2 (pythonfmu) tests the FMI 2.0 binary's output derivatives. The C host
(``tests/c_host/fmu_host.c``, which runs a binary exporting fmi3DoStep through FMI 3.0) runs in
fresh processes with neither LD_PRELOAD nor PYTHONPATH, and must exit with status 0.
"""

from __future__ import annotations

import ctypes
import math
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi3 import FMU3Slave

from fmus import native

from .test_native import (HostCase, Unpacked, c_host, check, command, run_host,  # noqa: F401 (c_host: a fixture)
                          run_in_100_processes, run_under_memcheck, unpack)

NATIVE_FMUS = Path(__file__).resolve().parent / "native_fmus"
HEADER = Path(native.fmi_headers(native.FmiVersion.FMI3)) / "fmi3Functions.h"


def build_fmu(script: Path, dest: Path, binary: Path, fmi3: bool) -> Path:
    """The pythonfmu(3) FMU of ``script`` (with decay.py) in ``dest``, with ``binary`` installed."""
    if fmi3:
        from pythonfmu3.builder import FmuBuilder
        options = {"canGetAndSetFMUState": True, "canSerializeFMUState": True}
    else:
        from pythonfmu.builder import FmuBuilder
        options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
    with tempfile.TemporaryDirectory(prefix=f"stage_{script.stem}_") as tmp:
        staged = [Path(shutil.copy2(f, tmp)) for f in (script, NATIVE_FMUS / "decay.py")]
        try:
            fmu = Path(FmuBuilder.build_FMU(staged[0], dest=dest, project_files=staged[1:], **options))
        finally:  # the builder imports the staged modules; forget them
            for module in (script.stem, "decay"):
                sys.modules.pop(module, None)
            while tmp in sys.path:
                sys.path.remove(tmp)
    native.install_binary(fmu, binary, script.stem, native.PythonRuntime.of_this_process())
    return fmu


@pytest.fixture(scope="session")
def binaries(tmp_path_factory: pytest.TempPathFactory) -> dict[native.FmiVersion, Path]:
    folder = tmp_path_factory.mktemp("binaries")
    return {v: native.compile_binary(folder / v.value.platform / "cosim.so", v) for v in native.FmiVersion}


@pytest.fixture(scope="session")
def native3_fmu(binaries, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_fmu(NATIVE_FMUS / "native3.py", tmp_path_factory.mktemp("native3"),
                     binaries[native.FmiVersion.FMI3], fmi3=True)


@pytest.fixture(scope="session")
def native2_fmu(binaries, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_fmu(NATIVE_FMUS / "native2.py", tmp_path_factory.mktemp("native2"),
                     binaries[native.FmiVersion.FMI2], fmi3=False)


@pytest.fixture(scope="session")
def types3_fmu(binaries, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Our Types3 test FMU (every FMI 3.0 type, an array, terminateSimulation) with our binary."""
    from .type_fmus.build import build_types_fmus

    fmu = build_types_fmus(tmp_path_factory.mktemp("types"))["Types3"]
    native.install_binary(fmu, binaries[native.FmiVersion.FMI3], "types3", native.PythonRuntime.of_this_process())
    return fmu


# ---- the build --------------------------------------------------------------------------------


@pytest.mark.slow
def test_both_editions_compile_without_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(native, "CFLAGS", (*native.CFLAGS, "-Werror"))
    for version in native.FmiVersion:
        native.compile_binary(tmp_path / f"{version.name}.so", version)


def exported(binary: Path) -> set[str]:
    done = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in done.stdout.splitlines()}


@pytest.mark.slow
def test_the_fmi3_binary_exports_every_function_of_the_header_and_nothing_else(binaries) -> None:
    declared = set(re.findall(r"FMI3_Export\s+fmi3\w+TYPE\s+(fmi3\w+);", HEADER.read_text()))
    assert len(declared) == 75  # FMI 3.0's fmi3Functions.h, as FMPy ships it
    assert exported(binaries[native.FmiVersion.FMI3]) == declared
    assert all(name.startswith("fmi2") for name in exported(binaries[native.FmiVersion.FMI2]))


def test_the_fmi3_fmu_ships_only_our_binary_in_the_fmi3_layout(native3_fmu: Path) -> None:
    with zipfile.ZipFile(native3_fmu) as archive:
        names = archive.namelist()
        config = archive.read("resources/native.cfg").decode()
        token = read_model_description(str(native3_fmu)).guid
    # pythonfmu3 packs x86_64-linux and x86_64-windows binaries and its C++ sources: all dropped
    assert [n for n in names if n.startswith(("binaries/", "sources/"))] == ["binaries/x86_64-linux/Native3.so"]
    assert "module = native3" in config and "class = Native3" in config and f"guid = {token}" in config


def test_install_binary_refuses_the_binary_of_the_other_edition(binaries, native3_fmu: Path, tmp_path: Path) -> None:
    copy = Path(shutil.copy2(native3_fmu, tmp_path / "Native3.fmu"))
    with pytest.raises(native.NativeBuildError, match="is no FMI 3.0 binary"):
        native.install_binary(copy, binaries[native.FmiVersion.FMI2], "native3", native.PythonRuntime.of_this_process())


# ---- FMPy's FMU3Slave through every implemented entry point ----------------------------------


class Fmu3:
    """An instantiated FMU3Slave, its value references by name and the messages it logged."""

    def __init__(self, path: Path, **instantiate) -> None:
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=extract(str(path)),
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="inst")
        self.slave.instantiate(logMessage=self._log, **instantiate)

    def _log(self, environment, status, category, message) -> None:
        self.messages.append((status, message.decode()))

    def errors(self) -> list[str]:
        return [m for s, m in self.messages if s >= 3]


@pytest.fixture
def fmu3(native3_fmu: Path):
    opened: list[Fmu3] = []

    def _open(**instantiate) -> Fmu3:
        opened.append(Fmu3(native3_fmu, **instantiate))
        return opened[-1]

    yield _open
    for fmu in opened:
        fmu.slave.freeInstance()


def initialised(fmu: Fmu3) -> FMU3Slave:
    fmu.slave.enterInitializationMode(startTime=0.0)
    fmu.slave.exitInitializationMode()
    return fmu.slave


def test_fmpy_runs_native3_through_stepping_arrays_and_every_type(fmu3) -> None:
    f = fmu3()
    s, vr = f.slave, f.vr
    assert s.getVersion() == "3.0"
    initialised(f)
    s.setFloat64([vr["w"]], [0.5, -1.0, 2.0])
    x = 1.0
    for i in range(10):
        event, terminate, early, last = s.doStep(currentCommunicationPoint=i * 0.1, communicationStepSize=0.1)
        assert (event, terminate, early) == (False, False, False) and last == i * 0.1 + 0.1
        x = 0.5 + (x - 0.5) * math.exp(-0.1)  # the exact solution of x' = -x + 0.5 (k = 1, u = 0.5)
    values = s.getFloat64([vr["x"], vr["a"], vr["w"]], nValues=7)
    assert values == pytest.approx([x, x + 0.5, 2 * x - 1.0, 3 * x + 2.0, 0.5, -1.0, 2.0], rel=1e-14)
    s.setInt32([vr["i32_in"]], [-2**31 + 1])
    s.setInt64([vr["i64_in"]], [2**40])
    s.setUInt64([vr["u64_in"]], [2**64 - 2])
    s.setBoolean([vr["b_in"]], [True])
    s.setString([vr["s_in"]], ["héllo %s"])
    assert s.getInt32([vr["i32_out"]]) == [-2**31 + 2]
    assert s.getInt64([vr["i64_out"]]) == [2**40 + 1]
    assert s.getUInt64([vr["u64_out"], vr["u64_in"]]) == [2**64 - 1, 2**64 - 2]
    assert s.getBoolean([vr["b_out"]]) == [False]
    assert s.getString([vr["s_out"], vr["s_in"]]) == ["héllo %s!", "héllo %s"]
    s.terminate()
    assert f.errors() == []


def test_a_getter_of_the_wrong_count_is_fmi3_error_naming_both_counts(fmu3) -> None:
    f = fmu3()
    initialised(f)
    with pytest.raises(Exception, match="status 3"):
        f.slave.getFloat64([f.vr["a"]], nValues=2)
    assert f.errors() == ["inst: get_float64 returned 3 values for 1 value references, not the 2 asked for (nValues)"]
    assert f.slave.getFloat64([f.vr["a"]], nValues=3)  # still usable


def test_an_exception_is_fmi3_error_and_the_instance_stays_usable(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    s.setFloat64([f.vr["u"]], [0.0])
    with pytest.raises(Exception, match="fmi3GetFloat64 failed with status 3"):
        s.getFloat64([f.vr["r"]])
    assert f.errors() == ["inst: ZeroDivisionError: float division by zero"]
    s.setFloat64([f.vr["u"]], [4.0])
    s.doStep(0.0, 0.1)
    assert s.getFloat64([f.vr["r"]]) == [0.25]


def test_a_bad_parameter_is_fmi3_error_from_exit_initialization_mode(fmu3) -> None:
    f = fmu3()
    f.slave.enterInitializationMode(startTime=0.0)
    f.slave.setFloat64([f.vr["k"]], [-1.0])
    with pytest.raises(Exception, match="fmi3ExitInitializationMode failed with status 3"):
        f.slave.exitInitializationMode()
    with pytest.raises(Exception, match="status 3"):  # refused after a failed initialisation
        f.slave.doStep(0.0, 0.1)
    assert f.errors()[0] == "inst: ModelError: k = -1.0 must be a finite number > 0"
    assert "fmi3DoStep refused: the initialisation failed" in f.errors()[1]
    f.slave.terminate()
    f.slave.reset()  # usable again
    assert initialised(f).getFloat64([f.vr["k"]]) == [1.0]


def test_a_refused_step_is_fmi3_discard_and_leaves_the_state(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    s.doStep(0.0, 0.1)
    before = s.getFloat64([f.vr["x"]])
    s.setFloat64([f.vr["u"]], [math.nan])
    with pytest.raises(Exception, match=r"fmi3DoStep failed with status 2 \(discard\)"):
        s.doStep(0.1, 0.1)
    assert s.getFloat64([f.vr["x"]]) == before
    assert f.errors() == ["inst: ModelError: u = nan is not a finite number"]
    s.setFloat64([f.vr["u"]], [-math.inf])  # a result of status error
    with pytest.raises(Exception, match="fmi3DoStep failed with status 3"):
        s.doStep(0.1, 0.1)
    assert f.errors()[-1] == "inst: do_step returned status 3 (error)"


def test_a_warning_logged_in_a_step_is_fmi3_warning(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    status = s.fmi3DoStep(s.component, 0.0, 2.0, False, *(ctypes.byref(v) for v in (
        ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double())))
    assert status == 1 and f.messages == [(1, "inst: a step of 2.0 s is long for this model")]


def test_status_ok_messages_need_logging_on_and_an_enabled_category(fmu3) -> None:
    quiet = fmu3()
    initialised(quiet)
    assert quiet.messages == []
    loud = fmu3(loggingOn=True)
    initialised(loud)
    assert loud.messages == [(0, "inst: initialised with n = 3")]
    filtered = fmu3()
    filtered.slave.setDebugLogging(True, ["logStatusError"])
    initialised(filtered)
    assert filtered.messages == []
    logall = fmu3()
    logall.slave.setDebugLogging(True, ["logAll"])
    initialised(logall)
    assert logall.messages == [(0, "inst: initialised with n = 3")]


def test_configuration_mode_changes_the_array_size(fmu3) -> None:
    f = fmu3()
    s, vr = f.slave, f.vr
    s.enterConfigurationMode()
    s.setUInt64([vr["n"]], [5])
    s.exitConfigurationMode()
    initialised(f)
    s.doStep(0.0, 0.1)
    x = s.getFloat64([vr["x"]])[0]
    assert s.getFloat64([vr["a"]], nValues=5) == pytest.approx([x * i for i in range(1, 6)], rel=1e-15)
    s.setFloat64([vr["w"]], [1.0] * 5)
    assert s.getFloat64([vr["w"]], nValues=5) == [1.0] * 5
    g = fmu3()  # a bad structural parameter: fmi3Error from fmi3ExitConfigurationMode
    g.slave.enterConfigurationMode()
    g.slave.setUInt64([vr["n"]], [0])
    with pytest.raises(Exception, match="fmi3ExitConfigurationMode failed with status 3"):
        g.slave.exitConfigurationMode()
    assert g.errors() == ["inst: ModelError: n = 0 must be >= 1"]
    with pytest.raises(Exception, match="fmi3ExitConfigurationMode failed with status 3"):
        initialised(f).exitConfigurationMode()  # not in Configuration Mode


def test_output_derivatives_are_the_slaves(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    s.doStep(0.0, 0.1)
    x = s.getFloat64([f.vr["x"]])[0]
    assert s.getOutputDerivatives([f.vr["x"], f.vr["x"]], [1, 2]) == pytest.approx([-x + 0.5, x - 0.5], rel=1e-15)
    with pytest.raises(Exception, match="status 3"):
        s.getOutputDerivatives([f.vr["a"]], [1])
    assert "offered for x (valueReference 5) of order 1 and 2 only" in f.errors()[0]


def test_the_state_is_got_set_serialised_and_deserialised(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    s.doStep(0.0, 0.1)
    state = s.getFMUState()
    blob = s.serializeFMUState(state)
    after = [s.doStep(0.1 * i, 0.1) and s.getFloat64([f.vr["x"]])[0] for i in range(1, 4)]
    copy = s.deserializeFMUState(blob)
    for saved in (state, copy):
        s.setFMUState(saved)
        assert [s.doStep(0.1 * i, 0.1) and s.getFloat64([f.vr["x"]])[0] for i in range(1, 4)] == after
        s.freeFMUState(saved)
    assert f.errors() == []


def test_every_other_entry_point_is_fmi3_error_not_supported(fmu3) -> None:
    f = fmu3()
    s = initialised(f)
    with pytest.raises(Exception, match="status 3"):
        s.getFloat32([f.vr["x"]])
    with pytest.raises(Exception, match="status 3"):
        s.enterEventMode()
    with pytest.raises(Exception, match="status 3"):
        s.updateDiscreteStates()
    assert f.errors() == ["inst: fmi3GetFloat32 is not supported", "inst: fmi3EnterEventMode is not supported",
                          "inst: fmi3UpdateDiscreteStates is not supported"]


def test_event_mode_is_refused_and_early_return_accepted(native3_fmu: Path) -> None:
    with pytest.raises(Exception, match="Failed to instantiate"):
        Fmu3(native3_fmu, eventModeUsed=True)
    fmu = Fmu3(native3_fmu, earlyReturnAllowed=True)
    assert initialised(fmu).doStep(0.0, 0.1)[2] is False  # never returns early
    fmu.slave.freeInstance()


def test_a_wrong_instantiation_token_is_refused(native3_fmu: Path) -> None:
    md = read_model_description(str(native3_fmu))
    slave = FMU3Slave(guid="not-the-token", unzipDirectory=extract(str(native3_fmu)), modelIdentifier="Native3")
    messages = []
    with pytest.raises(Exception, match="Failed to instantiate"):
        slave.instantiate(logMessage=lambda env, status, category, message: messages.append(message.decode()))
    assert messages == [f"Native3: fmi3InstantiateCoSimulation: instantiationToken not-the-token is not this FMU's "
                        f"({md.guid})"]


def test_types3_runs_every_type_and_asks_to_terminate(types3_fmu: Path) -> None:
    # Our Types3 (tests/type_fmus) with our binary: Fmi3StepResult(terminateSimulation=...) passes on.
    result = simulate_fmu(str(types3_fmu), stop_time=1.0, output_interval=0.1,
                          start_values={"stop_at": 0.5, "a_in": [1.0, 2.0, 3.0], "l_in": 2**40, "u_in": 2**63})
    assert result["time"][-1] == pytest.approx(0.5) and result["l_out"][-1] == 2**40 + 5
    assert result["u_out"][-1] == 2**63 + 5


def test_fmpy_simulates_native3_alone(native3_fmu: Path) -> None:
    result = simulate_fmu(str(native3_fmu), stop_time=1.0, output_interval=0.1)
    assert result["x"][-1] == pytest.approx(0.5 + 0.5 * math.exp(-1.0), rel=1e-12)


def test_fmi2_output_derivatives_are_the_slaves(native2_fmu: Path) -> None:
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(native2_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(native2_fmu)), modelIdentifier="Native2")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 0.1)
    x = slave.getReal([vr["x"]])[0]
    assert slave.getRealOutputDerivatives([vr["x"], vr["x"]], [1, 2]) == pytest.approx([-x + 0.5, x - 0.5], rel=1e-15)
    with pytest.raises(Exception, match="status 3"):
        slave.getRealOutputDerivatives([vr["u"]], [1])
    slave.terminate()
    slave.freeInstance()


# ---- the C host ------------------------------------------------------------------------------


CASES = {
    "clean": HostCase(1000, {}, outputs="x,a:3"),
    "bad": HostCase(0, {"k": "nan"}, "host: ModelError: k = nan must be a finite number > 0", "x"),
    "fail": HostCase(20, {"u": "nan"}, "host: ModelError: u = nan is not a finite number", "x,a:3"),
    "config": HostCase(20, {"n": "5"}, "host: get_float64 returned 5 values for 1 value references, not the 6 asked for",
                       "x,a:5"),
    "derivatives": HostCase(100, {"u": "2"}, outputs="x"),
    "state": HostCase(20, {"u": "0.25"}, outputs="x,a:3"),
}


@pytest.fixture(scope="session")
def unpacked3(native3_fmu: Path, native2_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Unpacked]:
    return {p.stem: unpack(p, tmp_path_factory.mktemp(p.stem)) for p in (native3_fmu, native2_fmu)}


@pytest.mark.parametrize("scenario", list(CASES))
@pytest.mark.slow
def test_c_host_runs_each_scenario_on_the_fmi3_binary(c_host: Path, unpacked3: dict[str, Unpacked],
                                                      scenario: str) -> None:
    case = CASES[scenario]
    check(run_host(command(c_host, unpacked3["Native3"], scenario, case)), scenario, case)


def test_c_host_reads_fmi2_output_derivatives(c_host: Path, unpacked3: dict[str, Unpacked]) -> None:
    case = HostCase(100, {"u": "2"}, outputs="x")
    check(run_host(command(c_host, unpacked3["Native2"], "derivatives", case)), "derivatives", case)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(CASES))
def test_c_host_exits_cleanly_in_100_of_100_fmi3_processes(c_host: Path, unpacked3: dict[str, Unpacked],
                                                           scenario: str) -> None:
    # About 0.5 s of CPU per process (Python and numpy start in each), two at a time.
    case = CASES[scenario]
    for done in run_in_100_processes(command(c_host, unpacked3["Native3"], scenario, case)):
        check(done, scenario, case)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
@pytest.mark.parametrize("scenario", ["fail", "config", "state"])
def test_valgrind_finds_no_invalid_access_or_free_in_the_fmi3_binary(c_host: Path, unpacked3: dict[str, Unpacked],
                                                                      tmp_path: Path, scenario: str) -> None:
    # As the FMI 2.0 test (test_native.py), on a refused step, a resize and state restores.
    case = CASES[scenario]
    done, problems = run_under_memcheck(command(c_host, unpacked3["Native3"], scenario, case), tmp_path / "memcheck.log")
    check(done, scenario, case)
    assert not problems, "\n\n".join(problems[:3])
