"""Every FMI 2.0 type, FMI 3.0 co-simulation FMUs, arrays, held connections, refusals.

The FMUs are the project's test FMUs (``tests/type_fmus``), built once per session: Types2
(FMI 2.0, pythonfmu), Types3 (FMI 3.0, pythonfmu3) and Types2Enum (Types2 with Enumeration
ports). Their model is ``types_model.py``: a ramp state ``x``, a step counter, feedthrough
outputs and ``*_echo`` outputs that return an input unchanged, so what the master transferred
can be compared, bit for bit, with what it read.
"""

from __future__ import annotations

import csv
import io
import math
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import AlgebraicLoopError, ConfigurationError, SlaveError
from orchestrator.master.adaptive import StepControl
from orchestrator.master.algorithms import Algorithm, Iteration
from orchestrator.master.components import open_fmu
from orchestrator.master.exchange import ExchangeMode
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.master.variable_types import connection_problem, value_type
from orchestrator.systems.ssp import read_ssp
from orchestrator.systems.validate import validate_ssp

from .test_ssp import cli
from .type_fmus.build import LEVELS, build_types_fmus
from .type_fmus.ssp import write_system
from .type_fmus.types_model import A_START, L_START, U_START
from .type_fmus.types_model import step as model_step

#: A String with every character RFC 4180 quotes: a quote, a comma and a line break.
AWKWARD = 'q"uote, comma\nline'
#: A rate whose ramp has every bit of a float64 in use.
RATE = repr(math.pi / 3)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Types2.fmu, Types3.fmu and Types2Enum.fmu, built for this session."""
    return build_types_fmus(tmp_path_factory.mktemp("type_fmus"))


def system(tmp_path: Path, fmus: dict[str, Path], kinds: dict[str, str], connections, parameters=None,
           name: str = "system", **kwargs) -> Path:
    """An .ssp of components ``name -> FMU kind`` (``Types2``, ...)."""
    return write_system(tmp_path / f"{name}.ssp", {c: fmus[k] for c, k in kinds.items()}, connections,
                        parameters, **kwargs)


def run(path: Path, stop: float = 1.0, **options):
    """The recorder of a run of the .ssp at ``path`` (fixed step 0.1 unless given)."""
    options.setdefault("step", 0.1)
    control = options.pop("control", None)
    return simulate(read_ssp(path), MasterOptions(**options), stop=stop, control=control)


def column(rec, name: str) -> list:
    return rec.values[:, rec.columns.index(name)].tolist()


def same_bits(a: list, b: list) -> bool:
    """Equal values, floats compared by their bits."""
    return len(a) == len(b) and all((x.hex() == y.hex()) if isinstance(x, float) else x == y for x, y in zip(a, b))


SOURCE_PARAMETERS = {"a": {"label": ("String", AWKWARD), "rate": ("Real", RATE), "invert": ("Boolean", "true")}}
#: source output -> the echo of the input it feeds on b
ROUND_TRIP_2 = {"a.x_out": "r", "a.i_out": "i", "a.b_out": "b", "a.s_out": "s"}
ROUND_TRIP_3 = {**ROUND_TRIP_2, "a.l_out": "l", "a.u_out": "u"}


# --- types and connections, without FMUs ---------------------------------------------------------

@pytest.mark.parametrize("source, target, allowed", [
    (("Real", "2.0"), ("Real", "2.0"), True),
    (("Integer", "2.0"), ("Real", "2.0"), True),  # widening
    (("Boolean", "2.0"), ("Real", "2.0"), True),
    (("Enumeration", "2.0"), ("Real", "2.0"), True),
    (("Enumeration", "2.0"), ("Enumeration", "2.0"), True),
    (("Real", "2.0"), ("Integer", "2.0"), False),
    (("Integer", "2.0"), ("Boolean", "2.0"), False),
    (("String", "2.0"), ("Real", "2.0"), False),
    (("Integer", "2.0"), ("Enumeration", "2.0"), False),
    (("Real", "2.0"), ("Float64", "3.0"), True),
    (("Float32", "3.0"), ("Float64", "3.0"), True),
    (("Float64", "3.0"), ("Float32", "3.0"), False),  # values lost
    (("Int8", "3.0"), ("Integer", "2.0"), True),
    (("Int64", "3.0"), ("Int32", "3.0"), False),
    (("UInt32", "3.0"), ("Int64", "3.0"), True),
    (("UInt64", "3.0"), ("Int64", "3.0"), False),
    (("Int64", "3.0"), ("Float64", "3.0"), True),
    (("Binary", "3.0"), ("Binary", "3.0"), False),
    (("Clock", "3.0"), ("Clock", "3.0"), False),
])
def test_which_types_a_connection_joins(source, target, allowed):
    problem = connection_problem(value_type(*source), value_type(*target))
    assert (problem is None) is allowed, problem
    if not allowed:
        assert source[0] in problem


# --- every type through a connection -------------------------------------------------------------

@pytest.mark.parametrize("kinds, pairs", [
    ({"a": "Types2", "b": "Types2"}, ROUND_TRIP_2),
    ({"a": "Types3", "b": "Types3"}, ROUND_TRIP_3),
    ({"a": "Types2", "b": "Types3"}, ROUND_TRIP_2),  # one SSP, FMI 2.0 and 3.0 components
    ({"a": "Types3", "b": "Types2"}, ROUND_TRIP_2),
], ids=["fmi2", "fmi3", "fmi2-to-fmi3", "fmi3-to-fmi2"])
def test_every_type_round_trips_bit_exactly(tmp_path, fmus, kinds, pairs):
    connections = [(src, f"b.{kind}_in") for src, kind in pairs.items()]
    if kinds == {"a": "Types3", "b": "Types3"}:
        connections.append(("a.a_out", "b.a_in"))
    path = system(tmp_path, fmus, kinds, connections, SOURCE_PARAMETERS)
    assert validate_ssp(path).ok
    rec = run(path, extrapolation=1).recorder
    for src, kind in pairs.items():
        sent, received = column(rec, src), column(rec, f"b.{kind}_echo")
        assert same_bits(sent, received), src
    if "a.l_out" in pairs:  # the 64-bit integers are beyond what a float64 holds
        assert column(rec, "a.l_out")[0] == L_START and column(rec, "a.u_out")[0] == U_START
        for k in (1, 2, 3):
            assert same_bits(column(rec, f"a.a_out[{k}]"), column(rec, f"b.a_echo[{k}]"))
    assert column(rec, "a.s_out")[3] == f"{AWKWARD}:3"


def test_the_csv_holds_every_value_exactly(tmp_path, fmus):
    """``run``'s CSV: integers as integers, Booleans 0/1, Strings quoted (RFC 4180); read back
    with Python's csv module every echo equals its source, text for text."""
    path = system(tmp_path, fmus, {"a": "Types3", "b": "Types3"},
                  [(src, f"b.{kind}_in") for src, kind in ROUND_TRIP_3.items()] + [("a.a_out", "b.a_in")],
                  SOURCE_PARAMETERS)
    out = tmp_path / "out.csv"
    status, _, err = cli("run", str(path), "--stop", "0.5", "--step", "0.1", "--output", str(out))
    assert status == 0, err
    text = out.read_text()
    rows = list(csv.reader(io.StringIO(text)))
    header, data = rows[0], rows[1:]
    assert len(data) == 6
    assert "a.a_out[1]" in header and "b.a_echo[3]" in header
    for src, kind in ROUND_TRIP_3.items():
        assert [r[header.index(src)] for r in data] == [r[header.index(f"b.{kind}_echo")] for r in data]
    assert {r[header.index("a.b_out")] for r in data} == {"0", "1"}
    assert data[0][header.index("a.l_out")] == str(L_START)
    assert f'"{AWKWARD.replace(chr(34), 2 * chr(34))}:0"' in text  # quoted, inner quote doubled
    assert [float(r[header.index("b.a_echo[2]")]) for r in data] == [float(r[header.index("a.a_out[2]")]) for r in data]


def test_enumerations_connect_and_widen_to_real(tmp_path, fmus):
    path = system(tmp_path, fmus, {"a": "Types2Enum", "b": "Types2Enum", "c": "Types2"},
                  [("a.i_echo", "b.i_in"), ("a.i_echo", "c.r_in")],
                  {"a": {"start_count": ("Enumeration", "two")}, "b": {"start_count": ("Integer", "3")}})
    assert validate_ssp(path).ok
    rec = run(path).recorder
    assert column(rec, "b.i_echo") == column(rec, "a.i_echo")
    assert column(rec, "c.r_echo") == [float(v) for v in column(rec, "a.i_echo")]
    assert column(rec, "a.i_out")[0] == LEVELS["two"] and column(rec, "b.i_out")[0] == 3


def test_integer_and_boolean_widen_to_real(tmp_path, fmus):
    path = system(tmp_path, fmus, {"a": "Types2", "b": "Types3", "c": "Types3"},
                  [("a.i_out", "b.r_in"), ("a.b_out", "c.r_in")], {"a": {"start_count": ("Integer", "-7")}})
    rec = run(path).recorder
    assert column(rec, "b.r_echo") == [float(v) for v in column(rec, "a.i_out")]
    assert column(rec, "c.r_echo") == [float(v) for v in column(rec, "a.b_out")]


# --- held and extrapolated connections -------------------------------------------------------------

ALGORITHMS = {
    "jacobi k=1": dict(extrapolation=1),
    "jacobi k=2 naive": dict(extrapolation=2, exchange=ExchangeMode.NAIVE),
    "gauss-seidel k=2": dict(extrapolation=2, algorithm=Algorithm.GAUSS_SEIDEL),
    "jacobi k=1 iterated": dict(extrapolation=1, iteration=Iteration(tolerance=1e-12)),
    "adaptive k=1": dict(extrapolation=1, control=StepControl(tolerance=1e-3, initial_step=0.05)),
}


@pytest.mark.parametrize("options", ALGORITHMS.values(), ids=ALGORITHMS.keys())
def test_discrete_and_non_real_sources_are_held(tmp_path, fmus, options):
    """An input fed by an Integer or a discrete Real output gets, for the whole step, the value
    read at the step's start, in every algorithm: the receiver's ramp x integrates exactly
    those values (types_model.step). A continuous Real is extrapolated (x differs)."""
    path = system(tmp_path, fmus, {"a": "Types3", "held_int": "Types3", "held_real": "Types2", "smooth": "Types2"},
                  [("a.i_out", "held_int.r_in"), ("a.d_out", "held_real.r_in"), ("a.x_out", "smooth.r_in")],
                  {"a": {"rate": ("Real", RATE)}})
    result = run(path, stop=2.0, **options)
    rec = result.recorder
    times = rec.times.tolist()
    fixed = "control" not in options
    for receiver, source in (("held_int", "a.i_out"), ("held_real", "a.d_out"), ("smooth", "a.x_out")):
        sent, x = column(rec, source), column(rec, f"{receiver}.x_out")
        expected, count = [0.0], 0
        for n in range(len(times) - 1):
            H = 0.1 if fixed else times[n + 1] - times[n]
            value, count = model_step(expected[-1], count, 1.0, float(sent[n]), H)
            expected.append(value)
        if receiver == "smooth":
            assert x[-1] != expected[-1]  # extrapolated, not held
            assert x[-1] == pytest.approx(expected[-1], rel=0.1)
        else:
            assert same_bits(x, expected), receiver


def test_fmi3_chain_gives_what_the_fmi2_chain_gives(tmp_path, fmus):
    """a -> b -> c through feedthrough outputs of every common type, extrapolated and held, with
    FMI 3.0 FMUs and with FMI 2.0 FMUs: every output bit-identical (the ordered exchange reads
    each feedthrough output after its input is set, three stages deep)."""
    chain = [("a.r_out", "b.r_in"), ("a.i_out", "b.i_in"), ("a.b_out", "b.b_in"), ("a.s_out", "b.s_in"),
             ("b.r_out", "c.r_in"), ("b.i_out", "c.i_in"), ("b.b_out", "c.b_in"), ("b.s_out", "c.s_in")]
    parameters = {"a": {"rate": ("Real", RATE), "label": ("String", "a")}, "b": {"label": ("String", "b")},
                  "c": {"invert": ("Boolean", "1"), "start_count": ("Integer", "5")}}
    records = {}
    for kind in ("Types2", "Types3"):
        path = system(tmp_path, fmus, {c: kind for c in "abc"}, chain, parameters, name=kind)
        records[kind] = run(path, stop=2.0, extrapolation=2).recorder
    fmi2, fmi3 = records["Types2"], records["Types3"]
    common = [c for c in fmi2.columns if c in fmi3.columns]
    assert len(common) == 30
    for name in common:
        assert same_bits(column(fmi2, name), column(fmi3, name)), name
    assert column(fmi3, "c.s_out")[4] == "a:4|b:4|src:9"
    assert same_bits(column(fmi3, "c.r_echo"), column(fmi3, "b.r_out"))  # same instant, not one step late


# --- parameters ------------------------------------------------------------------------------------

def test_set_gives_parameters_of_every_type(tmp_path, fmus):
    path = system(tmp_path, fmus, {"a": "Types2", "b": "Types3"}, [("a.x_out", "b.r_in")])
    out = tmp_path / "out.csv"
    sets = ["a.label=x, \"y\"", "a.invert=true", "a.start_count=-3", "a.rate=0.5",
            "b.label=", "b.invert=0", "b.start_count=2147483640"]
    status, _, err = cli("run", str(path), "--stop", "0.2", "--step", "0.1", "--output", str(out),
                         *[a for s in sets for a in ("--set", s)])
    assert status == 0, err
    rows = list(csv.DictReader(out.open(newline="")))
    assert rows[1]["a.s_out"] == 'x, "y":-2' and rows[0]["b.s_out"] == ":2147483640"
    assert rows[0]["a.b_out"] == "0" and rows[1]["a.b_out"] == "1"  # inverted, count -3 then -2
    assert float(rows[2]["a.x_out"]) == 0.5 * 0.1 + 0.5 * 0.1


@pytest.mark.parametrize("setting, words", [
    ("a.invert=maybe", ["a.invert", "maybe", "Boolean"]),
    ("a.start_count=1.5", ["a.start_count", "1.5", "integer"]),
    ("b.start_count=2147483648", ["b.start_count", "Int32"]),
    ("a.rate=fast", ["a.rate", "fast"]),
])
def test_a_bad_parameter_value_is_one_clear_error(tmp_path, fmus, setting, words):
    path = system(tmp_path, fmus, {"a": "Types2", "b": "Types3"}, [("a.x_out", "b.r_in")])
    out = tmp_path / "out.csv"
    status, _, err = cli("run", str(path), "--stop", "0.2", "--step", "0.1", "--output", str(out), "--set", setting)
    assert status == 1 and not out.exists()
    assert all(w in err for w in words), err
    assert err.count("\n") == 1


# --- refusals: validate and run agree ----------------------------------------------------------------

REFUSED = {
    "String to Real": ([("a.s_out", "b.r_in")], {}, ["a.s_out", "b.r_in", "String"]),
    "Real to Integer": ([("a.x_out", "b.i_in")], {}, ["a.x_out", "b.i_in", "Float64", "Int32"]),
    "Int64 to Int32": ([("a.l_out", "b.i_in")], {}, ["a.l_out", "b.i_in", "Int64"]),
    "array to scalar": ([("a.a_out", "b.r_in")], {}, ["a_out", "r_in", "shape"]),
    "scalar to array": ([("a.x_out", "b.a_in")], {}, ["x_out", "a_in", "shape"]),
    "factor into an Integer": ([("a.i_out", "b.i_in")], {("a.i_out", "b.i_in"): (2.0, 0.0)}, ["i_in", "Real input"]),
}


@pytest.mark.parametrize("case", REFUSED, ids=REFUSED)
def test_validate_and_run_refuse_the_same_connection(tmp_path, fmus, case):
    connections, factors, words = REFUSED[case]
    path = system(tmp_path, fmus, {"a": "Types3", "b": "Types3"}, connections, factors=factors)
    validation = validate_ssp(path)
    assert not validation.ok
    message = str(validation.errors[0])
    assert all(w in message for w in words), message
    with pytest.raises(ConfigurationError) as run_error:
        run(path)
    assert str(run_error.value) == message


ACCEPTED = {
    "all types, FMI 3.0": ({"a": "Types3", "b": "Types3"}, [(s, f"b.{k}_in") for s, k in ROUND_TRIP_3.items()]),
    "arrays": ({"a": "Types3", "b": "Types3", "c": "Types3"}, [("a.a_out", "b.a_in"), ("b.a_echo", "c.a_in")]),
    "mixed versions": ({"a": "Types2", "b": "Types3"}, [(s, f"b.{k}_in") for s, k in ROUND_TRIP_2.items()]
                       + [("b.x_out", "a.r_in")]),
    "widening": ({"a": "Types2Enum", "b": "Types3"}, [("a.i_echo", "b.r_in")]),
}


@pytest.mark.parametrize("case", ACCEPTED, ids=ACCEPTED)
def test_whatever_validates_runs(tmp_path, fmus, case):
    kinds, connections = ACCEPTED[case]
    path = system(tmp_path, fmus, kinds, connections)
    assert validate_ssp(path).ok, validate_ssp(path).problems
    for options in ALGORITHMS.values():
        assert run(path, stop=0.5, **dict(options)).recorder.times[-1] == 0.5


def _description_only_fmu(path: Path, xml: str) -> Path:
    """An FMU archive holding only a model description (enough for validate, never run)."""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", xml)
    return path


FMI3_HEAD = ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="3.0" modelName="M" '
             'instantiationToken="{1}"><CoSimulation modelIdentifier="M"/><ModelVariables>'
             '<Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>')
FMI3_TAIL = '</ModelVariables><ModelStructure>{outputs}</ModelStructure></fmiModelDescription>'

UNSUPPORTED = {
    "Clock": ('<Clock name="tick" valueReference="1" causality="output" intervalVariability="constant" '
              'intervalDecimal="1"/>', ["tick", "Clock"]),
    "clocked": ('<Clock name="tick" valueReference="2" causality="input" intervalVariability="triggered"/>'
                '<Float64 name="y" valueReference="1" causality="output" variability="discrete" clocks="2"/>',
                ["y", "clocked"]),
}


@pytest.mark.parametrize("case", UNSUPPORTED, ids=UNSUPPORTED)
def test_fmus_with_clocks_are_refused(tmp_path, fmus, case):
    variables, words = UNSUPPORTED[case]
    outputs = "".join(f'<Output valueReference="{vr}"/>' for vr in (1,))
    fmu = _description_only_fmu(tmp_path / "M.fmu", FMI3_HEAD + variables + FMI3_TAIL.format(outputs=outputs))
    path = write_system(tmp_path / "s.ssp", {"m": fmu, "b": fmus["Types3"]}, [])
    validation = validate_ssp(path)
    assert not validation.ok
    assert all(w in str(validation.errors[0]) for w in words), validation.errors
    with pytest.raises(ConfigurationError) as error:
        open_fmu("m", fmu)
    assert all(w in str(error.value) for w in words)


def test_narrow_fmi3_types_are_checked_without_running(tmp_path, fmus):
    """Float32, Int8 and UInt16 (types pythonfmu3 cannot build): what fits is accepted, what
    loses values is refused, with both variables named."""
    variables = ('<Float32 name="f32_in" valueReference="1" causality="input" start="0"/>'
                 '<Float32 name="f32_out" valueReference="2" causality="output"/>'
                 '<Int8 name="i8_in" valueReference="3" causality="input" variability="discrete" start="0"/>'
                 '<Int8 name="i8_out" valueReference="4" causality="output" variability="discrete"/>'
                 '<UInt16 name="u16_out" valueReference="5" causality="output" variability="discrete"/>')
    outputs = "".join(f'<Output valueReference="{vr}" dependencies=""/>' for vr in (2, 4, 5))
    fmu = _description_only_fmu(tmp_path / "N.fmu", FMI3_HEAD + variables + FMI3_TAIL.format(outputs=outputs))
    accepted = [("n.f32_out", "b.r_in"), ("n.i8_out", "b.i_in"), ("n.u16_out", "b.l_in")]
    assert validate_ssp(write_system(tmp_path / "ok.ssp", {"n": fmu, "b": fmus["Types3"]}, accepted)).ok
    refused = [("b.x_out", "n.f32_in"), ("b.i_out", "n.i8_in")]
    errors = [str(p) for p in validate_ssp(write_system(tmp_path / "bad.ssp", {"n": fmu, "b": fmus["Types3"]},
                                                        refused)).errors]
    assert len(errors) == 2
    assert "b.x_out (Float64) -> n.f32_in (Float32)" in errors[0] and "b.i_out (Int32) -> n.i8_in (Int8)" in errors[1]


def test_model_exchange_only_fmus_are_refused_saying_so(tmp_path, fmus):
    xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="M" guid="{1}">'
           '<ModelExchange modelIdentifier="M"/><ModelVariables><ScalarVariable name="x" valueReference="0" '
           'causality="output"><Real/></ScalarVariable></ModelVariables><ModelStructure><Outputs>'
           '<Unknown index="1"/></Outputs></ModelStructure></fmiModelDescription>')
    fmu = _description_only_fmu(tmp_path / "M.fmu", xml)
    path = write_system(tmp_path / "s.ssp", {"m": fmu, "b": fmus["Types2"]}, [])
    message = str(validate_ssp(path).errors[0])
    assert "only a Model Exchange interface" in message and "co-simulation" in message
    with pytest.raises(ConfigurationError, match="only a Model Exchange interface"):
        open_fmu("m", fmu)
    with pytest.raises(ConfigurationError, match="only a Model Exchange interface"):
        run(path)


def test_an_fmu_that_asks_to_terminate_stops_the_run_saying_so(tmp_path, fmus):
    path = system(tmp_path, fmus, {"a": "Types3", "b": "Types3"}, [("a.x_out", "b.r_in")],
                  {"b": {"stop_at": ("Real", "0.25")}})
    with pytest.raises(SlaveError) as error:
        run(path)
    text = str(error.value)
    assert text.startswith("b: ") and "terminate" in text and "t = 0.2" in text


@pytest.mark.parametrize("flag, words", [("_event", ["Event Mode", "not supported"]), ("_early", ["early"])])
def test_an_fmu_that_asks_for_event_mode_is_refused(fmus, flag, words):
    """pythonfmu3 cannot set eventHandlingNeeded or earlyReturn, so the binary's doStep is
    replaced by one that returns OK and sets the flag, as an FMU would."""
    slave = open_fmu("s", fmus["Types3"])
    try:
        slave.initialize(0.0, 1.0, {})
        real = slave._do_step

        def do_step(*args):
            status = real(*args)
            getattr(slave, flag).value = True
            return status

        slave._do_step = do_step
        with pytest.raises(SlaveError) as error:
            slave.do_step(0.0, 0.1)
        assert all(w in str(error.value) for w in words) and "t = 0.0" in str(error.value)
    finally:
        slave.close()


def test_fmi3_state_is_saved_and_restored(fmus):
    """get/setFMUState of an FMI 3.0 FMU through the slave: a restored state steps again to the same bits."""
    slave = open_fmu("s", fmus["Types3"])
    try:
        slave.initialize(0.0, 1.0, {"rate": 0.75})
        out = [slave.variables[n].ref for n in ("x_out", "l_out")] + [slave.variables["a_out"].ref + k for k in range(3)]
        slave.do_step(0.0, 0.1)
        state = slave.get_state()
        slave.do_step(0.1, 0.1)
        first = slave.get_values(out)
        slave.set_state(state)
        assert slave.get_values(out)[0] == model_step(0.0, 0, 0.75, 0.0, 0.1)[0]
        slave.do_step(0.1, 0.1)
        assert same_bits(slave.get_values(out), first)
        assert first[1] == L_START + 2 and first[2:] == [a + first[0] for a in A_START]
        slave.free_state(state)
    finally:
        slave.close()


def test_binary_variables_are_left_out_and_cannot_be_connected(tmp_path, fmus):
    """An FMU with Binary ports runs (they are not recorded); a connection of one is refused."""
    variables = ('<Binary name="blob" valueReference="1" causality="output" variability="discrete"/>'
                 '<Float64 name="y" valueReference="2" causality="output"/>')
    outputs = '<Output valueReference="1" dependencies=""/><Output valueReference="2" dependencies=""/>'
    fmu = _description_only_fmu(tmp_path / "M.fmu", FMI3_HEAD + variables + FMI3_TAIL.format(outputs=outputs))
    assert validate_ssp(write_system(tmp_path / "ok.ssp", {"m": fmu, "b": fmus["Types3"]}, [("m.y", "b.r_in")])).ok
    bad = validate_ssp(write_system(tmp_path / "bad.ssp", {"m": fmu, "b": fmus["Types3"]}, [("m.blob", "b.s_in")]))
    assert not bad.ok and "m.blob (Binary) -> b.s_in (String): Binary variables are not supported" in str(bad.errors[0])


def test_the_worked_example_gives_what_the_docs_show(tmp_path):
    """docs/master-support.md's example: its commands, and each value its table shows at t = 0.1 s."""
    from .type_fmus.build import build_example

    path = build_example(tmp_path / "type_fmus")
    status, out, _ = cli("validate", str(path))
    assert status == 0 and "OK (SSP 1.0 schema; 3 components, 9 connections, 4 parameters" in out
    csv_path = tmp_path / "mixed.csv"
    status, out, err = cli("run", str(path), "--step", "0.1", "--stop", "1", "--extrapolation", "1",
                           "--output", str(csv_path))
    assert status == 0 and out.startswith("10 steps, 30 doSteps"), err
    lines = csv_path.read_text().splitlines()
    header = next(csv.reader([lines[0]]))
    assert len(header) == 51  # time and 50 outputs
    row = dict(zip(header, _fields(lines[2])))
    docs = (Path(__file__).resolve().parents[1] / "docs" / "master-support.md").read_text()
    shown = [re.split(r"(?<!\\)\|", line)[1:3]
             for line in docs.split("| column | value | what it shows |")[1].splitlines()[2:] if line.startswith("| `")]
    assert len(shown) == 10
    for name, value in shown:
        assert row[name.strip().strip("`")] == value.strip().strip("`").replace("\\|", "|"), name


def _fields(line: str) -> list[str]:
    """The raw fields of one CSV line, quotes kept (the docs show them as written)."""
    fields, current, quoted = [], "", False
    for ch in line:
        if ch == '"':
            quoted = not quoted
        if ch == "," and not quoted:
            fields.append(current)
            current = ""
        else:
            current += ch
    return fields + [current]


def test_an_algebraic_loop_is_a_warning_of_validate_and_runs_with_iterate(tmp_path, fmus):
    path = system(tmp_path, fmus, {"a": "Types3", "b": "Types3"}, [("a.a_out", "b.a_in"), ("b.a_echo", "a.a_in")])
    validation = validate_ssp(path)
    assert validation.ok
    warnings = [str(p) for p in validation.problems if p.warning]
    assert any("algebraic loop" in w and "--iterate" in w and "a.a_out" in w for w in warnings), warnings
    with pytest.raises(AlgebraicLoopError):
        run(path)
    assert run(path, iteration=Iteration(tolerance=1e-9)).recorder.times[-1] == 1.0


# --- capabilities ------------------------------------------------------------------------------


def test_fixed_step_only_fmu_refuses_unequal_steps(tmp_path, fmus):
    """An FMU declaring canHandleVariableCommunicationStepSize="false" runs at a fixed step, and
    an adaptive run or unequal --step-times is refused before any step, naming the component."""
    fixed_only = tmp_path / "FixedOnly.fmu"
    with zipfile.ZipFile(fmus["Types3"]) as source, zipfile.ZipFile(fixed_only, "w") as copy:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'canHandleVariableCommunicationStepSize="true"',
                                    b'canHandleVariableCommunicationStepSize="false"')
                assert b'canHandleVariableCommunicationStepSize="false"' in data
            copy.writestr(item, data)
    path = system(tmp_path, {"FixedOnly": fixed_only}, {"a": "FixedOnly"}, [])
    assert len(run(path).recorder.times) == 11
    needs = 'varies the macro step, which the FMU of a does not allow .canHandleVariableCommunicationStepSize="false"'
    with pytest.raises(ConfigurationError, match="--adaptive " + needs):
        run(path, control=StepControl(tolerance=1e-3, initial_step=0.05))
    with pytest.raises(ConfigurationError, match="--step-times with unequal steps " + needs):
        simulate(read_ssp(path), MasterOptions(step=0.1), times=[0.0, 0.1, 0.3])
