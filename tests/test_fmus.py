"""The three FMUs driven through fmpy's FMU2Slave, each against the physics core called directly.

The FMUs run the same physics code (a private copy packed into each FMU), so every numerical
comparison here is exact (``==``): any difference means the FMI plumbing changed the numbers
(a lost state, a wrong time, an input read at the wrong moment, a parameter not passed on).

Status codes: see the comment above section 9 (the project's binary, native/: fmi2Error for a
bad parameter or an output that cannot be computed, fmi2Discard for a refused step). Every FMU instance here has logging on and its
own logger (tests/fmi_helpers.py), so the tests can check which messages it sent.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Terminated
from fmpy.validation import validate_fmu

from .fmi_helpers import DISCARD, ERROR, WARNING, Fmu, failed_initialisation
from fmus.build import FmuName
from fmus.physics.advection import (
    AdvectionParams,
    Upwind1,
    inflow,
    interpolate,
    nodes_with_inflow,
)
from fmus.physics.body import BodyParams, BodyPropagator
from fmus.physics.wave import WaveParams, travelling_wave

FLUID, BODY, WAVE = FmuName.ADVECTION_MOL, FmuName.MASS_SPRING_DAMPER, FmuName.TRAVELLING_WAVE
H = 0.1
NAN, INF = float("nan"), float("inf")

OpenFmu = Callable[..., Fmu]




class FluidReference:
    """The fluid computed by the physics core: states propagated by Upwind1, read like the FMU."""

    def __init__(self, **params: float) -> None:
        self.p = AdvectionParams(**params)
        self.scheme = Upwind1(self.p)
        self.states = self.p.initial_states()
        self.t = 0.0

    def step(self, t: float, h: float) -> None:
        self.states = self.scheme.propagate(self.states, t, h)
        self.t = t + h  # the FMU's clock after doStep(t, h)

    def u_at(self, q: float) -> float:
        return interpolate(nodes_with_inflow(self.states, self.t, self.p), self.p.dx, q)

    def u_in(self) -> float:
        return float(inflow(self.t, self.p.A, self.p.omega))


def body_physics(params: dict[str, float]) -> tuple[BodyPropagator, float, float]:
    """(propagator, q0, qdot0) for the FMU parameters ``params`` (q0, qdot0 are the FMU's)."""
    params = dict(params)
    q0, qdot0 = params.pop("q0", 0.5), params.pop("qdot0", 0.0)
    return BodyPropagator(BodyParams(**params)), q0, qdot0


def held_u(k: int) -> float:
    """An input sequence that changes every step (so a step using a stale input shows)."""
    return 0.3 * math.sin(0.7 * k) + 0.05


# ---------------------------------------------------------------------------------------------
# 5. Same numbers as the physics core
# ---------------------------------------------------------------------------------------------

FLUID_PARAMS = [{}, {"n": 7, "v": 0.8, "L": 1.3, "A": 0.3, "omega": 2.0}]


@pytest.mark.parametrize("params", FLUID_PARAMS, ids=["paper", "custom"])
def test_fluid_fmu_matches_physics(open_fmu: OpenFmu, params: dict[str, float]) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise(params)
    ref = FluidReference(**params)
    L = ref.p.L
    qs = [0.0, 0.13 * L, 0.5 * L, 0.77 * L, L]
    seen: list[float] = []
    for k in range(21):
        for q in qs:
            fluid.set("q", q)
            got = fluid.get("u_q")
            assert got == ref.u_at(q), (k, q)
            seen.append(got)
        assert fluid.get("u_in") == ref.u_in()
        if k < 20:
            fluid.set("q", 0.5 * L)
            fluid.do_step(k * H, H)
            ref.step(k * H, H)
    assert max(abs(u) for u in seen) > 0.05  # the field really moved: the test is not 0 == 0
    assert fluid.messages(ERROR) == [] and fluid.messages(WARNING) == []


BODY_PARAMS = [{}, {"m_a": 1.0, "gamma": 0.2, "q0": 0.2, "qdot0": 0.1, "k": 1.5, "h": 2.0}]


@pytest.mark.parametrize("params", BODY_PARAMS, ids=["paper", "underwater"])
def test_body_fmu_matches_physics(open_fmu: OpenFmu, params: dict[str, float]) -> None:
    body = open_fmu(BODY)
    body.initialise(params)
    prop, q, v = body_physics(params)
    assert (body.get("q"), body.get("qdot")) == (q, v)
    for k in range(20):
        body.set("u", held_u(k))
        body.do_step(k * H, H)
        q, v = prop.advance(q, v, held_u(k), H)
        assert (body.get("q"), body.get("qdot")) == (q, v), k
    assert abs(q - 0.5) > 0.01  # it moved


@pytest.mark.parametrize("params", BODY_PARAMS, ids=["paper", "underwater"])
def test_body_fmu_takes_an_in_step_polynomial(open_fmu: OpenFmu, params: dict[str, float]) -> None:
    body = open_fmu(BODY)
    body.initialise(params)
    prop, q, v = body_physics(params)
    for k in range(10):
        u, u1, u2 = held_u(k), 0.3 - 0.05 * k, 0.1 * (-1) ** k
        for name, value in (("u", u), ("u_der1", u1), ("u_der2", u2)):
            body.set(name, value)
        body.do_step(k * H, H)
        q, v = prop.advance(q, v, u, H, u1, u2)
        assert (body.get("q"), body.get("qdot")) == (q, v), k
    held, _, _ = body_physics(params)
    assert abs(q - held.advance(0.5, 0.0, held_u(0), H)[0]) > 1e-6  # the derivatives act


@pytest.mark.parametrize("params", [{}, {"A": 0.2, "omega": 1.3, "kappa": 2.0}], ids=["paper", "custom"])
def test_wave_fmu_matches_physics(open_fmu: OpenFmu, params: dict[str, float]) -> None:
    wave = open_fmu(WAVE)
    wave.initialise(params)
    p = WaveParams(**params)
    t = 0.0
    for k in range(21):
        for q in (-0.2, 0.0, 0.4, 1.0, 1.05):
            wave.set("q", q)
            assert wave.get("u_q") == float(travelling_wave(q, t, p)), (k, q)
        if k < 20:
            wave.do_step(k * H, H)
            t = k * H + H


@pytest.mark.parametrize("name", [FLUID, WAVE])
def test_u_q_is_direct_feedthrough_from_q(open_fmu: OpenFmu, name: FmuName) -> None:
    # Change q twice at one instant without stepping: u_q follows q at once (no lag, no
    # hidden state: going back to the first q gives the first value again).
    fmu = open_fmu(name)
    fmu.initialise()
    ref = FluidReference()
    wave_p = WaveParams()
    for k in range(7):
        fmu.do_step(k * H, H)
        ref.step(k * H, H)
    t = 6 * H + H  # the FMU's clock after doStep(6 H, H)

    def expected(q: float) -> float:
        return ref.u_at(q) if name is FLUID else float(travelling_wave(q, t, wave_p))

    fmu.set("q", 0.2)
    u_a = fmu.get("u_q")
    fmu.set("q", 0.7)
    u_b = fmu.get("u_q")
    fmu.set("q", 0.2)
    u_c = fmu.get("u_q")
    assert (u_a, u_b, u_c) == (expected(0.2), expected(0.7), expected(0.2))
    assert abs(u_a - u_b) > 1e-3


def test_body_outputs_do_not_depend_on_u_at_the_same_instant(open_fmu: OpenFmu) -> None:
    body = open_fmu(BODY)
    body.initialise({"q0": 0.3, "qdot0": 0.2})
    body.set("u", 0.4)
    body.do_step(0.0, H)
    before = (body.get("q"), body.get("qdot"))
    body.set("u", 5.0)
    assert (body.get("q"), body.get("qdot")) == before


# ---------------------------------------------------------------------------------------------
# 6. Model description
# ---------------------------------------------------------------------------------------------

EXPECTED_DEPENDENCIES = {
    FLUID: {"u_q": ["q"], "u_q_smooth": ["q"], "u_in": [], "impulse": []},
    BODY: {"q": [], "qdot": [], "impulse": []},
    WAVE: {"u_q": ["q"]},
}


@pytest.mark.parametrize("name", list(FmuName))
def test_model_structure_states_the_real_dependencies(fmu_paths: dict[FmuName, Path], name: FmuName) -> None:
    md = read_model_description(str(fmu_paths[name]))
    # A missing ``dependencies`` attribute reads as None = "depends on everything" (FMI 2.0);
    # it must be present, empty for outputs that depend on no input.
    deps = {u.variable.name: None if u.dependencies is None else [d.name for d in u.dependencies]
            for u in md.outputs}
    assert deps == EXPECTED_DEPENDENCIES[name]
    for u in md.outputs:
        if u.dependencies:
            assert u.dependenciesKind == ["dependent"] * len(u.dependencies)


@pytest.mark.parametrize("name", list(FmuName))
def test_fmu_validates_and_can_save_state(fmu_paths: dict[FmuName, Path], name: FmuName) -> None:
    assert validate_fmu(str(fmu_paths[name])) == []
    cs = read_model_description(str(fmu_paths[name])).coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.modelIdentifier == name.value


#: The unit of every Real variable (FMI 2.0 UnitDefinitions; "1" = dimensionless).
EXPECTED_UNITS = {
    BODY: {"u": "1", "u_der1": "1/s", "u_der2": "1/s2", "q": "m", "qdot": "m/s", "impulse": "N.s",
           "m": "kg", "k": "N/m", "b": "kg/s", "h": "N", "q_rest": "m", "m_a": "kg", "gamma": "kg/m",
           "q0": "m", "qdot0": "m/s"},
    WAVE: {"q": "m", "u_q": "1", "A": "1", "omega": "rad/s", "kappa": "rad/m"},
    FLUID: {"q": "m", "q_der1": "m/s", "q_der2": "m/s2", "u_q": "1", "u_q_smooth": "1", "u_in": "1",
            "impulse": "N.s", "v": "m/s", "L": "m", "A": "1", "omega": "rad/s", "U0": "1", "nu": "m2/s",
            "mu": "N.s/m", "h": "N"},
}


@pytest.mark.parametrize("name", list(FmuName))
def test_model_description_states_units_initial_and_default_experiment(fmu_paths: dict[FmuName, Path],
                                                                      name: FmuName) -> None:
    md = read_model_description(str(fmu_paths[name]))
    reals = {v.name: v for v in md.modelVariables if v.type == "Real"}
    assert {n: v.unit for n, v in reals.items()} == EXPECTED_UNITS[name]
    defined = {u.name for u in md.unitDefinitions}
    assert set(EXPECTED_UNITS[name].values()) <= defined
    newton = next(u for u in md.unitDefinitions if u.name == "N.s") if "N.s" in defined else None
    assert newton is None or (newton.baseUnit.kg, newton.baseUnit.m, newton.baseUnit.s) == (1, 1, -1)
    for output in (v for v in md.modelVariables if v.causality == "output"):
        assert (output.initial, output.start) == ("calculated", None), output.name
    assert sorted(u.variable.name for u in md.initialUnknowns) == sorted(u.variable.name for u in md.outputs)
    experiment = md.defaultExperiment
    assert (experiment.startTime, experiment.stopTime, experiment.stepSize) == ("0.0", "50.0", "0.1")


def test_outputs_read_in_initialisation_mode_follow_the_parameters(open_fmu: OpenFmu) -> None:
    body = open_fmu(BODY)
    body.slave.setupExperiment(startTime=0.0)
    body.slave.enterInitializationMode()
    body.set("q0", 1.0)
    body.set("qdot0", -0.25)
    assert (body.get("q"), body.get("qdot"), body.get("impulse")) == (1.0, -0.25, 0.0)
    body.slave.exitInitializationMode()
    assert (body.get("q"), body.get("qdot")) == (1.0, -0.25)


# ---------------------------------------------------------------------------------------------
# 7. Several FMUs in one process
# ---------------------------------------------------------------------------------------------

def test_fluid_body_and_wave_coupled_by_hand_match_plain_python(open_fmu: OpenFmu) -> None:
    # Three different FMUs in one process, stepped alternately for 50 steps of a Gauss-Seidel
    # style exchange (body q -> fluid and wave, fluid u_q -> body), against the same loop on
    # the physics core: identical numbers, so no FMU disturbs another's modules or state.
    fluid, body, wave = open_fmu(FLUID), open_fmu(BODY), open_fmu(WAVE)
    for fmu in (fluid, body, wave):
        fmu.initialise()
    ref_fluid = FluidReference()
    prop, q_ref, v_ref = body_physics({})
    wave_p = WaveParams()
    got, expected = [], []
    for k in range(50):
        t = k * H
        q = body.get("q")
        fluid.set("q", q)
        wave.set("q", q)
        u = fluid.get("u_q")
        body.set("u", u)
        got.append((q, body.get("qdot"), u, fluid.get("u_in"), wave.get("u_q")))
        fluid.do_step(t, H)
        body.do_step(t, H)
        wave.do_step(t, H)

        u_ref = ref_fluid.u_at(q_ref)
        expected.append((q_ref, v_ref, u_ref, ref_fluid.u_in(), float(travelling_wave(q_ref, ref_fluid.t, wave_p))))
        ref_fluid.step(t, H)
        q_ref, v_ref = prop.advance(q_ref, v_ref, u_ref, H)
    assert got == expected
    assert max(abs(row[0] - 0.5) for row in got) > 0.05  # the body was really driven


def test_two_instances_of_one_fmu_keep_separate_states(open_fmu: OpenFmu) -> None:
    a, b = open_fmu(FLUID, "fluid_a"), open_fmu(FLUID, "fluid_b")
    a.initialise({"n": 20})
    b.initialise({"n": 41, "A": 0.8})
    ref_a, ref_b = FluidReference(n=20), FluidReference(n=41, A=0.8)
    for k in range(15):
        for fmu, ref in ((a, ref_a), (b, ref_b)):
            fmu.set("q", 0.37)
            assert fmu.get("u_q") == ref.u_at(0.37)
            fmu.do_step(k * H, H)
            ref.step(k * H, H)
    assert a.get("u_q") != b.get("u_q")


# ---------------------------------------------------------------------------------------------
# 8. FMU state
# ---------------------------------------------------------------------------------------------

def drive(fmu: Fmu, name: FmuName, k0: int, steps: int = 10) -> list[tuple[float, ...]]:
    """Steps k0 .. k0+steps-1 of H with inputs that vary by step; the outputs at each point."""
    out: list[tuple[float, ...]] = []
    for k in range(k0, k0 + steps):
        if name is BODY:
            fmu.set("u", held_u(k))
            out.append((fmu.get("q"), fmu.get("qdot")))
        else:
            fmu.set("q", 0.15 + 0.06 * (k % 12))  # q across the domain, so the whole field shows
            out.append((fmu.get("u_q"),) + ((fmu.get("u_in"),) if name is FLUID else ()))
        fmu.do_step(k * H, H)
    return out


STATE_PARAMS = {
    FLUID: {"n": 12, "v": 0.7, "A": 0.4},
    BODY: {"m_a": 1.0, "gamma": 0.2, "q0": 0.2},
    WAVE: {"kappa": 2.0},
}


@pytest.mark.parametrize("name", [FLUID, BODY])
def test_fmu_state_round_trip_replays_bit_for_bit(open_fmu: OpenFmu, name: FmuName) -> None:
    fmu = open_fmu(name)
    fmu.initialise(STATE_PARAMS[name])
    drive(fmu, name, 0, 5)
    state = fmu.slave.getFMUstate()
    first = drive(fmu, name, 5)
    after_first = drive(fmu, name, 15, 1)
    fmu.slave.setFMUstate(state)
    second = drive(fmu, name, 5)
    fmu.slave.freeFMUstate(state)
    assert second == first
    # The state evolved in between (so a restore that lost the numpy field or the body's
    # position would have shown): the outputs at step 15 differ from those at step 5.
    assert after_first[0] != first[0]


@pytest.mark.parametrize("name", list(FmuName))
def test_serialised_state_restores_into_a_fresh_instance(open_fmu: OpenFmu, name: FmuName) -> None:
    # The fresh instance is initialised with the DEFAULT parameters: the FMU state carries the
    # parameters too (FMI 2.0: the state is everything), so it must continue like the original.
    original = open_fmu(name, "original")
    original.initialise(STATE_PARAMS[name])
    drive(original, name, 0, 5)
    state = original.slave.getFMUstate()
    blob = original.slave.serializeFMUstate(state)
    original.slave.freeFMUstate(state)
    assert isinstance(blob, bytes) and len(blob) > 0

    fresh = open_fmu(name, "fresh")
    fresh.initialise()
    restored = fresh.slave.deSerializeFMUstate(blob)
    fresh.slave.setFMUstate(restored)
    fresh.slave.freeFMUstate(restored)

    assert drive(fresh, name, 5) == drive(original, name, 5)


def test_get_fmu_state_with_an_unreadable_output_logs_no_error(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise({"outside": 1})
    fluid.set("q", 1.5)  # an input the next step will refuse; saving the state must still be clean
    state = fluid.slave.getFMUstate()
    blob = fluid.slave.serializeFMUstate(state)
    fluid.slave.freeFMUstate(state)
    assert fluid.messages(ERROR) == [], fluid.logs
    assert b"NaN" not in blob


def test_get_fmu_state_has_no_side_effect_on_the_outside_warning(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise()
    fluid.set("q", 1.5)
    state = fluid.slave.getFMUstate()
    fluid.slave.freeFMUstate(state)
    assert fluid.messages(WARNING) == []
    fluid.get("u_q")
    assert len(fluid.messages(WARNING)) == 1


# ---------------------------------------------------------------------------------------------
# 9. Errors: bad parameters, bad inputs, outside the domain
#
# The project's binary (native/, docs/loading-fmus.md "Error statuses"): every failure is ONE
# log message of status error naming the variable and its value, and
#   - at initialisation: fmi2ExitInitializationMode returns fmi2Error; every later call but
#     fmi2Reset, fmi2Terminate and fmi2FreeInstance returns fmi2Error; the instance can be freed;
#   - at a step: fmi2Discard, state unchanged, fmi2Terminated false (stepping may go on);
#   - at an output read: fmi2GetReal returns fmi2Error; the instance stays usable.
# ---------------------------------------------------------------------------------------------

BAD_PARAMETERS = [
    (FLUID, {"n": 1}, "n = 1"),
    (FLUID, {"L": 0.0}, "L = 0.0"),
    (FLUID, {"v": -1.0}, "v = -1.0"),
    (FLUID, {"A": NAN}, "A = nan"),
    (FLUID, {"scheme": 7}, "scheme = 7"),
    (FLUID, {"outside": 3}, "outside = 3"),
    (BODY, {"m": 0.0, "m_a": 0.0}, "m + m_a = 0.0 + 0.0"),
    (BODY, {"k": NAN}, "k = nan"),
    (BODY, {"q0": INF}, "q0 = inf"),
    (WAVE, {"A": NAN}, "A = nan"),
    (WAVE, {"kappa": -INF}, "kappa = -inf"),
]
BAD_IDS = [f"{n.value}-{'-'.join(p)}" for n, p, _ in BAD_PARAMETERS]


def expect_error(function: str, call: Callable[[], object], status: int = ERROR) -> None:
    """``call()`` must fail in the FMI function ``function`` with ``status``."""
    with pytest.raises(FMICallException) as info:
        call()
    assert (info.value.function, info.value.status) == (function, status)


@pytest.mark.parametrize("name, params, named", BAD_PARAMETERS, ids=BAD_IDS)
def test_bad_parameter_fails_initialisation_naming_it(open_fmu: OpenFmu, name: FmuName,
                                                      params: dict[str, float], named: str) -> None:
    fmu = open_fmu(name, "bad")
    errors = failed_initialisation(fmu, params)
    assert len(errors) == 1, fmu.logs
    assert errors[0].startswith("bad: ModelError: ") and named in errors[0], errors  # instance name first
    output = fmu.description.outputs[0].variable.name
    for _ in range(2):  # refused, with the reason, however often it is tried
        expect_error("fmi2DoStep", lambda: fmu.do_step(0.0, H))
        expect_error("fmi2GetReal", lambda: fmu.get(output))
    assert all("the initialisation failed" in m for m in fmu.messages(ERROR)[1:]), fmu.logs
    fmu.slave.terminate()
    fmu.free()  # the host survives and freeInstance works
    good = open_fmu(name, "good")
    good.initialise()
    good.do_step(0.0, H)
    assert good.logs == []


def test_reset_after_a_failed_initialisation_gives_a_working_instance(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    failed_initialisation(fluid, {"n": 1})
    fluid.slave.reset()
    fluid.initialise()
    fluid.do_step(0.0, H)
    ref = FluidReference()
    ref.step(0.0, H)
    assert (fluid.get("u_in"), fluid.get("u_q")) == (ref.u_in(), ref.u_at(0.5))


CHILD_IMPORTS = """
import sys
sys.path.insert(0, sys.argv[2])
from tests.fmi_helpers import Fmu
assert "scipy" not in sys.modules, "the host imported scipy itself"
fmu = Fmu(sys.argv[1], "fluid")
fmu.initialise({"n": int(sys.argv[3])})
for k in range(20):   # held q (the default run), then q moving inside the step (extrapolation)
    fmu.set("q", 0.5 + 0.01 * k)
    fmu.set("q_der1", 0.0 if k < 10 else 0.3)
    fmu.set("q_der2", 0.0 if k < 10 else -0.1)
    fmu.do_step(0.1 * k, 0.1)
    [fmu.get(name) for name in ("u_q", "u_q_smooth", "u_in", "impulse")]
print(sorted(name for name in sys.modules if name == "scipy" or name.startswith("scipy.")))
"""


@pytest.mark.parametrize("n", [20, 2000])
@pytest.mark.slow
def test_one_way_linear_fluid_imports_no_scipy(fmu_paths: dict[FmuName, Path], n: int) -> None:
    # scipy costs ~0.2 s to import; the one-way linear fluid (held or moving q, its Poisson
    # weights) needs none of it, up to the FFT convolution at large n (scipy.signal, imported
    # where used). In a child process: modules once imported stay in sys.modules.
    root = Path(__file__).resolve().parent.parent
    child = subprocess.run([sys.executable, "-c", CHILD_IMPORTS, str(fmu_paths[FLUID]), str(root), str(n)],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, child.stderr[-2000:]
    scipy_modules = child.stdout.strip().splitlines()[-1]
    assert (scipy_modules == "[]") == (n == 20), scipy_modules


CHILD_FAILURES = """
import gc, math, sys
sys.path.insert(0, sys.argv[3])
from fmpy.fmi1 import FMICallException
from tests.fmi_helpers import Fmu
path, kind = sys.argv[1], sys.argv[2]
for i in range(15):
    fmu = Fmu(path, f"instance{i}")
    try:
        if kind == "init":
            fmu.initialise({"n": 1})
        else:
            fmu.initialise({"outside": 1})
            fmu.set("q", float("nan") if i % 2 else 1.5)
            fmu.get("u_q")
        raise AssertionError("no failure")
    except FMICallException:
        pass
    try:
        fmu.do_step(0.0, 0.1)
    except FMICallException:
        pass
    assert not fmu.fatal
    fmu.slave.freeInstance()
    gc.collect()
print("survived")
"""


@pytest.mark.parametrize("kind", ["init", "read"])
@pytest.mark.slow
def test_host_survives_many_failures_and_frees(fmu_paths: dict[FmuName, Path], kind: str) -> None:
    # In a child process because a heap corruption is a crash (SIGSEGV in the GC or an abort),
    # not an exception: pythonfmu's own binary released the slave's objects twice on such
    # failures (10 cycles killed 10 of 10 runs). 15 cycles of failed initialisation or failed
    # reads + refused step + freeInstance + gc must leave the child alive.
    root = Path(__file__).resolve().parent.parent
    child = subprocess.run([sys.executable, "-c", CHILD_FAILURES, str(fmu_paths[FLUID]), kind, str(root)],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 0 and "survived" in child.stdout, (child.returncode, child.stderr[-2000:])


@pytest.mark.parametrize("name, variable", [(BODY, "u"), (FLUID, "q"), (WAVE, "q")])
def test_nan_input_discards_the_step_and_leaves_the_state(open_fmu: OpenFmu, name: FmuName,
                                                          variable: str) -> None:
    fmu = open_fmu(name)
    fmu.initialise()
    twin = open_fmu(name, "twin")  # the same FMU never given the NaN
    twin.initialise()
    good_input = 0.3
    for each in (fmu, twin):
        each.set(variable, good_input)
        each.do_step(0.0, H)
    fmu.set(variable, NAN)
    expect_error("fmi2DoStep", lambda: fmu.do_step(H, H), DISCARD)
    assert len(fmu.messages(ERROR)) == 1 and f"{variable} = nan" in fmu.messages(ERROR)[0], fmu.logs
    assert fmu.slave.getBooleanStatus(fmi2Terminated) is False  # the importer may go on
    # The refused step changed nothing: retrying it with a good input matches the twin.
    for each in (fmu, twin):
        each.set(variable, good_input)
        each.do_step(H, H)
    names = [u.variable.name for u in fmu.description.outputs]
    assert [fmu.get(n) for n in names] == [twin.get(n) for n in names]
    assert len(fmu.messages(ERROR)) == 1 and twin.logs == []


@pytest.mark.parametrize("name", [FLUID, WAVE])
def test_nan_q_fails_the_read_of_u_q_naming_q(open_fmu: OpenFmu, name: FmuName) -> None:
    fmu = open_fmu(name)
    fmu.initialise()
    ref = FluidReference()
    for k in range(5):
        fmu.do_step(k * H, H)
        ref.step(k * H, H)
    fmu.set("q", NAN)
    expect_error("fmi2GetReal", lambda: fmu.get("u_q"))
    assert len(fmu.messages(ERROR)) == 1 and "q = nan" in fmu.messages(ERROR)[0], fmu.logs
    fmu.set("q", 0.1)  # a good q reads normally again: the instance survived the error
    expected = ref.u_at(0.1) if name is FLUID else float(travelling_wave(0.1, ref.t, WaveParams()))
    assert fmu.get("u_q") == expected != 0.0


def test_fluid_outside_error_refuses_the_read_and_the_step(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise({"outside": 1})
    fluid.set("q", 1.5)
    expect_error("fmi2GetReal", lambda: fluid.get("u_q"))
    assert len(fluid.messages(ERROR)) == 1 and "q = 1.5" in fluid.messages(ERROR)[0], fluid.logs
    expect_error("fmi2DoStep", lambda: fluid.do_step(0.0, H), DISCARD)
    assert len(fluid.messages(ERROR)) == 2 and "q = 1.5" in fluid.messages(ERROR)[1], fluid.logs
    assert fluid.messages(WARNING) == []
    fluid.set("q", 1.0)  # back inside (the end is inside): the same step now succeeds
    fluid.do_step(0.0, H)
    assert math.isfinite(fluid.get("u_q")) and len(fluid.messages(ERROR)) == 2


def test_fluid_outside_clamp_reads_the_end_node_and_warns_once(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise({"outside": 0})
    ref = FluidReference()
    for k in range(10):
        fluid.set("q", 0.5)
        fluid.do_step(k * H, H)
        ref.step(k * H, H)
    assert fluid.logs == []
    fluid.set("q", 1.5)
    assert fluid.get("u_q") == ref.u_at(1.0) == ref.states[-1]
    assert fluid.get("u_q") == ref.u_at(1.0)   # read again: no second warning
    fluid.do_step(10 * H, H)                    # stepping with q outside is fine when clamping
    ref.step(10 * H, H)
    assert fluid.get("u_q") == ref.u_at(1.0)
    fluid.set("q", -0.3)
    assert fluid.get("u_q") == ref.u_in() == ref.u_at(0.0)
    warnings = fluid.messages(WARNING)
    assert len(warnings) == 1, fluid.logs
    assert "q = 1.5" in warnings[0] and "x = 1.0" in warnings[0]
    assert fluid.messages(ERROR) == []
