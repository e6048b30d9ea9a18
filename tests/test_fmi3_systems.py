"""The FMI 3.0 systems: structural parameters in Configuration Mode, ``--fmi``, ``--record-field``.

First with ``Field3`` (``tests/type_fmus/field3.py``, pythonfmu3), an FMI 3.0 FMU whose field
``u`` and grid ``x`` are arrays sized by the UInt64 structural parameter ``n``, with an exact
field (a travelling sine) to compare against; then with our FMUs' FMI 3.0 edition
(``build/ssp/fmi3/``) against the FMI 2.0 edition and the monolithic reference.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import ConfigurationError
from orchestrator.master.components import open_fmu
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.systems.ssp import read_ssp
from orchestrator.systems.validate import validate_ssp

from .test_ssp import cli
from .type_fmus.build import build_field_fmu
from .type_fmus.ssp import write_system

#: Field3's defaults (field3.py): u(x, t) = A sin(kappa x - omega t) on n points over [0, L].
A, KAPPA, OMEGA, L, N = 0.5, 2.0, 1.0, 1.0, 5


def exact_field(times: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Field3's grid and field, computed here as the FMU does (numpy's linspace, math.sin)."""
    x = np.linspace(0.0, L, n)
    return x, np.array([[A * math.sin(KAPPA * xi - OMEGA * t) for xi in x] for t in times])


def read_table(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.fixture(scope="module")
def field_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_field_fmu(tmp_path_factory.mktemp("field_fmu"))


def field_ssp(path: Path, fmu: Path, n: str | None = "7", components: tuple[str, ...] = ("field",)) -> Path:
    """An .ssp of Field3 components, ``n`` bound as an ssv:Integer (None: not bound)."""
    parameters = {c: {"n": ("Integer", n)} for c in components} if n is not None else None
    return write_system(path, {c: fmu for c in components}, [], parameters, stop=1.0, step=0.25)


# --- structural parameters ------------------------------------------------------------------------

def test_structural_parameter_sizes_the_arrays_in_configuration_mode(field_fmu):
    default = open_fmu("field", field_fmu)
    configured = open_fmu("field", field_fmu, {"n": 9, "A": 2.0})
    try:
        assert default.variables["n"].structural and default.variables["u"].shape == (N,)
        assert configured.variables["u"].shape == configured.variables["x"].shape == (9,)
        assert configured.structural == {"n": 9}  # A is an ordinary parameter: set in initialize
        # the references follow the new sizes: x starts where u's 9 elements end
        assert configured.variables["x"].ref == configured.variables["u"].ref + 9
        configured.initialize(0.0, 1.0, {"n": 9, "A": 2.0})
        x = configured.get_values(list(range(configured.variables["x"].ref, configured.variables["x"].ref + 9)))
        assert x == pytest.approx(np.linspace(0.0, L, 9), abs=0)
    finally:
        default.close()
        configured.close()


def test_a_structural_parameter_not_set_at_opening_is_refused_by_initialize(field_fmu):
    slave = open_fmu("field", field_fmu)
    try:
        with pytest.raises(ConfigurationError, match="field.n is a structural parameter: it is set in "
                                                     "Configuration Mode when the FMU is opened"):
            slave.initialize(0.0, 1.0, {"n": 9})
        slave.initialize(0.0, 1.0, {"n": N})  # its own value is no change
    finally:
        slave.close()


def test_an_ssv_integer_reaches_the_uint64_structural_parameter(field_fmu, tmp_path):
    path = field_ssp(tmp_path / "field.ssp", field_fmu, "7")
    system = read_ssp(path)
    assert system.component("field").parameters == {"n": 7}
    result = validate_ssp(path)
    assert result.ok, result.problems
    rec = simulate(system, MasterOptions(step=0.25)).recorder
    assert [c for c in rec.columns if c.startswith("field.x[")] == [f"field.x[{k}]" for k in range(1, 8)]
    x, u = exact_field(rec.times, 7)
    # the FMU and this test evaluate the same expression in float64: equal to the last bit
    assert np.array_equal(rec.values[:, 1:8], u)


@pytest.mark.parametrize("value, message", [
    ("-1", "field.n = '-1' is out of the range of UInt64"),
    ("2.5", "field.n = '2.5' must be an integer"),
])
def test_a_bad_structural_value_is_the_same_error_in_validate_and_run(field_fmu, tmp_path, value, message):
    status, out, _ = cli("validate", str(field_ssp(tmp_path / "bad.ssp", field_fmu, None)))
    assert status == 0, out
    # --set: run checks it before any FMU is opened
    status, _, err = cli("run", str(tmp_path / "bad.ssp"), "--step", "0.25", "--stop", "1",
                         "--output", str(tmp_path / "out.csv"), "--set", f"field.n={value}")
    assert status == 1 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "out.csv").exists()
    # the same value bound in the .ssp: validate and run name it alike
    if value == "-1":  # an ssv:Integer is whole; its range is the FMU type's
        bound = field_ssp(tmp_path / "bound.ssp", field_fmu, value)
        status, out, _ = cli("validate", str(bound))
        assert status == 1 and message.replace("'", "") in out.replace("'", ""), out
        status, _, err = cli("run", str(bound), "--step", "0.25", "--stop", "1", "--output", str(tmp_path / "out.csv"))
        assert status == 1 and message.replace("'", "") in err.replace("'", ""), err


def test_set_changes_the_structural_parameter(field_fmu, tmp_path):
    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, stdout, err = cli("run", str(field_ssp(tmp_path / "f.ssp", field_fmu)), "--step", "0.25", "--stop", "1",
                              "--set", "field.n=4", "--output", str(out), "--record-field", str(field))
    assert status == 0, err
    header, values = read_table(out)
    assert header == ["time", "field.u_q", *(f"field.u[{k}]" for k in range(1, 5)),
                      *(f"field.x[{k}]" for k in range(1, 5))]
    assert f"the field of field in {field}" in stdout


# --- --record-field -------------------------------------------------------------------------------

def test_record_field_writes_time_by_x(field_fmu, tmp_path):
    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, _, err = cli("run", str(field_ssp(tmp_path / "f.ssp", field_fmu, "6")), "--step", "0.25", "--stop", "1",
                         "--output", str(out), "--record-field", str(field))
    assert status == 0, err
    header, table = read_table(field)
    # the grid linspace(0, 1, 6): 0, 0.2, ..., 1, each written as short as it stays distinct
    assert header == ["time", "u(x=0)", "u(x=0.2)", "u(x=0.4)", "u(x=0.6)", "u(x=0.8)", "u(x=1)"]
    assert table.shape == (5, 7)
    assert np.array_equal(table[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])
    x, u = exact_field(table[:, 0], 6)
    assert np.array_equal(table[:, 1:], u)  # 17 significant digits: read back bit for bit
    # the same numbers as the main CSV's array columns
    main_header, main = read_table(out)
    assert np.array_equal(main[:, [main_header.index(f"field.u[{k}]") for k in range(1, 7)]], table[:, 1:])


def test_record_field_names_each_component_when_there_are_several(field_fmu, tmp_path):
    path = write_system(tmp_path / "two.ssp", {"left": field_fmu, "right": field_fmu}, [],
                        {"left": {"n": ("Integer", "2")}, "right": {"n": ("Integer", "3")}}, stop=1.0, step=0.5)
    status, stdout, err = cli("run", str(path), "--step", "0.5", "--stop", "1", "--output", str(tmp_path / "o.csv"),
                              "--record-field", str(tmp_path / "f.csv"))
    assert status == 0, err
    header, table = read_table(tmp_path / "f.csv")
    assert header == ["time", "left.u(x=0)", "left.u(x=1)", "right.u(x=0)", "right.u(x=0.5)", "right.u(x=1)"]
    assert table.shape == (3, 6)
    assert "the field of left, right in" in stdout


def test_record_field_refuses_a_system_without_a_field(tmp_path, field_fmu):
    from .type_fmus.build import build_types_fmus

    fmus = build_types_fmus(tmp_path / "types")
    path = write_system(tmp_path / "types.ssp", {"source": fmus["Types3"]}, [], stop=1.0, step=0.5)
    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, _, err = cli("run", str(path), "--step", "0.5", "--stop", "1", "--output", str(out),
                         "--record-field", str(field))
    # Types3 has a Float64 array output a_out, but no u and x
    assert status == 1 and err.count("\n") == 1, err
    assert "--record-field: types has no field to record" in err and "the field is an output of the FMI 3.0 fluid" in err
    assert "--fmi 3" in err
    assert not out.exists() and not field.exists()


@pytest.mark.parametrize("clash", ["--output", "--plot"])
def test_record_field_is_checked_like_every_output(field_fmu, tmp_path, clash):
    path = field_ssp(tmp_path / "f.ssp", field_fmu)
    out = tmp_path / "out.csv"
    args = ["run", str(path), "--step", "0.25", "--stop", "1", "--output", str(out)]
    if clash == "--plot":
        args += ["--plot", str(tmp_path / "same.png")]
    target = out if clash == "--output" else tmp_path / "same.png"
    status, _, err = cli(*args, "--record-field", str(target))
    assert status == 1 and "are the same file" in err and "--record-field" in err, err
    assert not out.exists()
    # a folder is refused before the run
    status, _, err = cli(*args[:-2], "--output", str(out), "--record-field", str(tmp_path))
    assert status == 1 and f"--record-field {tmp_path}: is a folder" in err, err
    assert not out.exists()


def test_record_field_leaves_no_file_when_the_run_fails(field_fmu, tmp_path):
    path = field_ssp(tmp_path / "f.ssp", field_fmu)
    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, _, err = cli("run", str(path), "--step", "0.3", "--stop", "1", "--output", str(out),
                         "--record-field", str(field))
    assert status == 1 and "whole number of steps" in err
    assert not out.exists() and not field.exists()


# --- --fmi ----------------------------------------------------------------------------------------

def test_fmi_with_a_path_must_agree_with_its_fmus(field_fmu, tmp_path):
    path = field_ssp(tmp_path / "f.ssp", field_fmu)
    common = ["--step", "0.25", "--stop", "1", "--output", str(tmp_path / "out.csv")]
    status, _, err = cli("run", str(path), "--fmi", "2", *common)
    assert status == 1 and "--fmi 2: in" in err and "field is an FMI 3.0 FMU" in err, err
    assert not (tmp_path / "out.csv").exists()
    assert cli("run", str(path), "--fmi", "3", *common)[0] == 0
    assert cli("run", str(path), *common)[0] == 0  # a path without --fmi: as it is
    status, out, _ = cli("validate", str(path), "--fmi", "2")
    assert status == 1
    assert cli("validate", str(path), "--fmi", "3")[0] == 0


def test_fmi_option_is_offered_by_run_study_paper_and_validate():
    for command in ("run", "study", "paper", "validate"):
        status, out, _ = cli(command, "--help")
        assert status == 0 and "--fmi {2,3}" in out, command
    status, _, err = cli("run", "advection-msd", "--fmi", "4", "--step", "1", "--stop", "1", "--output", "x.csv")
    assert status == 2 and "invalid choice: '4'" in err


# --- our FMUs' FMI 3.0 edition --------------------------------------------------------------------

SYSTEMS = ("advection-msd", "wave-msd", "wave-underwater-msd")
#: What the FMI 3.0 edition must reproduce: the FMI 2.0 edition's every shared column, to 1e-12
#: absolute (both run the same physics code; the values are of order 1).
SAME = 1e-12


@pytest.fixture(scope="module")
def editions(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A --build-dir with the session's FMUs of both editions and every system packed from them."""
    from orchestrator.systems.ssp import pack_editions

    root = tmp_path_factory.mktemp("editions")
    (root / "fmus").symlink_to(fmu_dir, target_is_directory=True)
    pack_editions(root / "fmus", root / "ssp")
    return root


def ssp_of(build: Path, name: str, fmi: str) -> Path:
    return build / "ssp" / ("fmi3" if fmi == "3" else "") / f"{name}.ssp"


def largest_difference(first, second) -> tuple[int, float]:
    """(number of shared columns, largest absolute difference over them) of two recorders."""
    shared = [c for c in first.columns if c in second.columns]
    assert np.array_equal(first.times, second.times)
    a = first.values[:, [first.columns.index(c) for c in shared]].astype(float)
    b = second.values[:, [second.columns.index(c) for c in shared]].astype(float)
    return len(shared), float(np.max(np.abs(a - b)))


@pytest.mark.parametrize("name", SYSTEMS)
def test_packed_fmi3_systems_pass_the_schema_and_validate(editions, name):
    from fmpy.ssp.ssd import read_ssd

    path = ssp_of(editions, name, "3")
    ssd = read_ssd(str(path), validate=True)  # FMPy's SSP 1.0 XSDs; raises on any error
    assert len(ssd.system.elements) == 2 and len(ssd.system.connections) == 2
    status, out, err = cli("--build-dir", str(editions), "validate", name, "--fmi", "3")
    assert status == 0 and out.startswith(f"{path}: OK (SSP 1.0 schema; 2 components, 2 connections"), out + err
    # the same SystemStructure.ssd and .ssv files as the FMI 2.0 edition's, other FMUs
    import zipfile

    with zipfile.ZipFile(path) as three, zipfile.ZipFile(ssp_of(editions, name, "2")) as two:
        assert three.namelist() == two.namelist()
        for member in three.namelist():
            same = three.read(member) == two.read(member)
            assert same != member.endswith(".fmu"), member
    versions = {c.name: c.fmu for c in read_ssp(path).components}
    from orchestrator.systems.ssp import fmi_versions

    assert set(fmi_versions(versions.items()).values()) == {"3.0"}


def scheme_grid() -> list[tuple[str, str, int, str]]:
    """Every algorithm, exchange and extrapolation order, each plain, iterated and adaptive."""
    return [(algorithm, exchange, k, mode) for algorithm in ("jacobi", "gauss-seidel")
            for exchange in ("ordered", "naive") for k in (0, 1, 2) for mode in ("fixed", "iterate", "adaptive")]


def run_scheme(path: Path, algorithm: str, exchange: str, k: int, mode: str, stop: float):
    from orchestrator.master.adaptive import StepControl
    from orchestrator.master.algorithms import Algorithm, Iteration
    from orchestrator.master.exchange import ExchangeMode

    options = MasterOptions(step=0.05, algorithm=Algorithm(algorithm), exchange=ExchangeMode(exchange),
                            extrapolation=k, iteration=Iteration(tolerance=1e-10, max_iterations=20)
                            if mode == "iterate" else None)
    control = StepControl(1e-4, initial_step=0.01) if mode == "adaptive" else None
    return simulate(read_ssp(path), options, stop=stop, control=control).recorder


def check_editions_agree(editions: Path, name: str, scheme: tuple[str, str, int, str], stop: float) -> None:
    two, three = (run_scheme(ssp_of(editions, name, fmi), *scheme, stop=stop) for fmi in ("2", "3"))
    shared, difference = largest_difference(two, three)
    assert shared == len(two.columns)  # every FMI 2.0 column is in the FMI 3.0 record
    assert difference <= SAME, (scheme, difference)
    if name == "advection-msd":  # the FMI 3.0 fluid's field: u at node 0 is the inflow u_in
        assert np.array_equal(three.column("fluid.u[1]"), three.column("fluid.u_in"))


@pytest.mark.parametrize("scheme", scheme_grid(), ids=lambda s: "-".join(map(str, s)))
@pytest.mark.slow
def test_fmi3_advection_msd_gives_the_fmi2_numbers(editions, scheme):
    """The whole grid on advection-msd, 1 s (20 steps of 0.05 s, or the adaptive step)."""
    check_editions_agree(editions, "advection-msd", scheme, stop=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("scheme", scheme_grid(), ids=lambda s: "-".join(map(str, s)))
def test_fmi3_systems_give_the_fmi2_numbers_on_longer_runs(editions, name, scheme):
    """Every system, the whole grid, 10 s: past the wave front, the body outside [0, L]."""
    check_editions_agree(editions, name, scheme, stop=10.0)


def test_cli_run_fmi3_gives_the_fmi2_csv_and_takes_a_new_n(editions, tmp_path):
    outs = {}
    for fmi in ("2", "3"):
        outs[fmi] = tmp_path / f"fmi{fmi}.csv"
        status, _, err = cli("--build-dir", str(editions), "run", "advection-msd", "--fmi", fmi, "--step", "0.05",
                             "--stop", "2", "--extrapolation", "1", "--set", "fluid.n=40", "--output", str(outs[fmi]))
        assert status == 0, err
    (h2, v2), (h3, v3) = read_table(outs["2"]), read_table(outs["3"])
    assert [c for c in h3 if not c.startswith("fluid.u[")] == h2
    assert [c for c in h3 if c.startswith("fluid.u[")] == [f"fluid.u[{k}]" for k in range(1, 41)]
    assert np.max(np.abs(v3[:, [h3.index(c) for c in h2]] - v2)) <= SAME
    # without --fmi a built-in name is the FMI 2.0 edition
    status, _, err = cli("--build-dir", str(editions), "run", "advection-msd", "--step", "0.05", "--stop", "2",
                         "--extrapolation", "1", "--set", "fluid.n=40", "--output", str(tmp_path / "default.csv"))
    assert status == 0 and (tmp_path / "default.csv").read_bytes() == outs["2"].read_bytes()


def test_record_field_of_the_fmi3_fluid_against_the_monolithic_field(editions, tmp_path):
    from orchestrator.references import models as references

    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, _, err = cli("--build-dir", str(editions), "run", "advection-msd", "--fmi", "3", "--step", "0.05",
                         "--stop", "20", "--extrapolation", "1", "--output", str(out), "--record-field", str(field))
    assert status == 0, err
    header, table = read_table(field)
    times, u = table[:, 0], table[:, 1:]
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=20.0)
    x, u_ref = reference.field(times)
    assert header == ["time", *(f"u(x={v:.12g})" for v in x)] and u.shape == (401, 20)
    # The fluid does not feel the body (one-way coupling): its field is the monolithic model's
    # with no coupling error. The FMU advances the linear MOL exactly (matrix exponential); the
    # reference integrates it by DOP853 at rtol 1e-10, atol 1e-12: on a field of size 0.5 the two
    # differ by 3.7e-10 at most over [0, 200] s (measured), so 1e-8 bounds it with room.
    assert np.max(np.abs(u - u_ref)) <= 1e-8, np.max(np.abs(u - u_ref))
    # the recorded field read at the co-simulated body's position is the u_q the body felt
    # (linear interpolation on the grid, as the fluid reads it, inside [0, L])
    main_header, main = read_table(out)
    q, u_q = main[:, main_header.index("body.q")], main[:, main_header.index("fluid.u_q")]
    inside = (q >= 0) & (q <= 1)
    felt = np.array([np.interp(qi, x, row) for qi, row in zip(q, u)])
    assert inside.sum() > 300 and np.max(np.abs(felt - u_q)[inside]) <= 1e-14


def test_record_field_of_an_fmi2_system_says_use_fmi3(editions, tmp_path):
    out, field = tmp_path / "out.csv", tmp_path / "field.csv"
    status, _, err = cli("--build-dir", str(editions), "run", "advection-msd", "--step", "0.05", "--stop", "1",
                         "--output", str(out), "--record-field", str(field))
    assert status == 1 and err.count("\n") == 1, err
    assert "advection-msd has no field to record" in err and "run advection-msd with --fmi 3" in err
    assert not out.exists() and not field.exists()


def test_fmi_with_a_contradicting_builtin_file(editions, tmp_path):
    path = ssp_of(editions, "advection-msd", "2")
    status, _, err = cli("--build-dir", str(editions), "run", str(path), "--fmi", "3", "--step", "0.05", "--stop", "1",
                         "--output", str(tmp_path / "out.csv"))
    assert status == 1 and "fluid and body are FMI 2.0 FMUs" in err, err


STUDY_NUMBERS = ("error_max", "error_rms", "do_steps", "balance_residual_max", "balance_residual_sum")


@pytest.mark.slow
def test_study_reproduces_the_fmi2_errors(editions, tmp_path):
    tables = {}
    for fmi in ("2", "3"):
        status, _, err = cli("--build-dir", str(editions), "study", "advection-msd", "--fmi", fmi, "--steps", "0.2,0.1",
                             "--algorithms", "jacobi", "--extrapolation", "0,1", "--exchange", "ordered", "--stop", "2",
                             "--budget-n", "", "--jobs", "1", "--output-dir", str(tmp_path / fmi))
        assert status == 0, err
        tables[fmi] = list(csv.DictReader(open(tmp_path / fmi / "errors.csv")))
    two, three = tables["2"], tables["3"]
    assert len(two) == len(three) == 4
    for a, b in zip(two, three):
        assert (a["algorithm"], a["extrapolation"], a["step"], a["reference"], a["status"]) == \
               (b["algorithm"], b["extrapolation"], b["step"], "pde-ode", "ok")
        for column in STUDY_NUMBERS:
            assert abs(float(a[column]) - float(b[column])) <= SAME, (column, a[column], b[column])


@pytest.mark.slow
def test_paper_reproduces_the_fmi2_numbers(editions):
    from orchestrator.studies import future_work
    from orchestrator.studies.paper import solve_all
    from orchestrator.systems.fmu_store import FmiVersion, fmu_dir
    from orchestrator.systems.system import BuiltinSystem

    runs = {fmi: solve_all(0.1, editions, fmi=fmi) for fmi in FmiVersion}
    (times2, two), (times3, three) = runs[FmiVersion.FMI2], runs[FmiVersion.FMI3]
    assert np.array_equal(times2, times3) and two.keys() == three.keys()
    for key in two:
        for var in ("q", "qdot", "u_q"):
            assert np.max(np.abs(two[key].cosim[var] - three[key].cosim[var])) <= SAME, (key, var)
    # the future work: errors, orders and residuals of each edition, on a shorter interval
    extension = future_work.EXTENSIONS[0]  # two-way coupling: the fluid's field depends on the body
    results = {fmi: future_work.solve_extension(extension, BuiltinSystem.ADVECTION_MSD.build(fmu_dir(editions, fmi)),
                                                0.1, steps=(0.1, 0.05), stop=5.0) for fmi in FmiVersion}
    first, second = results[FmiVersion.FMI2], results[FmiVersion.FMI3]
    assert first.errors.keys() == second.errors.keys()
    assert all(abs(first.errors[k] - second.errors[k]) <= SAME for k in first.errors)
    assert first.field is None and second.field is not None and second.field.u.shape == (51, 20)
