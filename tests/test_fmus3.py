"""The FMI 3.0 edition of the three FMUs, driven through FMPy's FMU3Slave.

Against the physics core called directly and against the FMI 2.0 edition: both editions run the
same model classes (fmus/advection_mol.py and siblings) and the same physics, with the same
floating-point inputs, so every comparison of values is exact (``==``); a difference would mean
the FMI 3.0 plumbing changed the numbers (a lost state, a wrong time, an input or a parameter
not passed on). Output derivatives are compared with the physics functions exactly (those are
tested against finite differences of exact solutions in tests/test_derivatives.py) and with
the equations they come from.

The FMUs run the project's FMI 3.0 binary (native/fmi3): the statuses checked here (fmi3Error
for a bad parameter or a derivative not offered, fmi3Discard for a refused step) are its
mapping of the slaves' exceptions and results.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmus.build import FmuName
from fmus.physics import advection as adv
from fmus.physics.body import acceleration, motion_derivatives
from fmus.physics.wave import WaveParams, travelling_wave, wave_time_derivative

from .fmi3_helpers import Fmu3
from .fmi_helpers import DISCARD, ERROR, WARNING, Fmu
from .test_fmus import BODY_PARAMS, FLUID_PARAMS, FluidReference, body_physics, expect_error, held_u
from .test_fmus import test_body_fmu_matches_physics as body_matches_physics
from .test_fmus import test_body_fmu_takes_an_in_step_polynomial as body_takes_a_polynomial
from .test_fmus import test_fluid_fmu_matches_physics as fluid_matches_physics
from .test_fmus import test_u_q_is_direct_feedthrough_from_q as u_q_is_feedthrough
from .test_fmus import test_wave_fmu_matches_physics as wave_matches_physics

FLUID, BODY, WAVE = FmuName.ADVECTION_MOL, FmuName.MASS_SPRING_DAMPER, FmuName.TRAVELLING_WAVE
H = 0.1
NAN = float("nan")


OpenFmu3 = Callable[..., Fmu3]


# ---------------------------------------------------------------------------------------------
# Same numbers as the physics core and as the FMI 2.0 edition
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("params", FLUID_PARAMS, ids=["paper", "custom"])
def test_fluid3_field_and_grid_arrays_match_physics(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    fluid = open_fmu3(FLUID)
    fluid.initialise(params)
    ref = FluidReference(**params)
    n = ref.p.n
    assert fluid.n() == n
    assert fluid.array("x", n) == ref.p.grid.tolist()
    for k in range(21):
        for q in (0.0, 0.37 * ref.p.L, ref.p.L):
            fluid.set("q", q)
            assert fluid.get("u_q") == ref.u_at(q), (k, q)
        assert fluid.array("u", n) == adv.nodes_with_inflow(ref.states, ref.t, ref.p).tolist(), k
        assert fluid.get("u_in") == ref.u_in()
        if k < 20:
            fluid.do_step(k * H, H)
            ref.step(k * H, H)
    assert max(abs(u) for u in fluid.array("u", n)) > 0.05  # the field moved
    assert fluid.logs == []


def test_n_set_in_configuration_mode_resizes_the_arrays(open_fmu3: OpenFmu3) -> None:
    fluid = open_fmu3(FLUID)
    assert fluid.n() == 20
    fluid.configure(n=40)
    assert fluid.n() == 40 and len(fluid.array("x", 40)) == 40
    fluid.initialise()
    ref = FluidReference(n=40)
    for k in range(10):
        fluid.do_step(k * H, H)
        ref.step(k * H, H)
    u = fluid.array("u", 40)
    assert u == adv.nodes_with_inflow(ref.states, ref.t, ref.p).tolist()
    assert fluid.array("x", 40) == np.linspace(0.0, 1.0, 40).tolist()
    fluid.set("q", 0.5)
    assert fluid.get("u_q") == ref.u_at(0.5) != FluidReference().u_at(0.5)  # n = 40, not 20


# The FMI 2.0 edition's tests against the physics core, run on the FMI 3.0 edition (Fmu3 has
# Fmu's methods; a structural parameter among the parameters is set in Configuration Mode).

@pytest.mark.parametrize("params", FLUID_PARAMS, ids=["paper", "custom"])
def test_fluid3_matches_physics(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    fluid_matches_physics(open_fmu3, params)


@pytest.mark.parametrize("params", BODY_PARAMS, ids=["paper", "underwater"])
def test_body3_matches_physics(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    body_matches_physics(open_fmu3, params)
    body_takes_a_polynomial(open_fmu3, params)


@pytest.mark.parametrize("params", [{}, {"A": 0.2, "omega": 1.3, "kappa": 2.0}], ids=["paper", "custom"])
def test_wave3_matches_physics(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    wave_matches_physics(open_fmu3, params)


@pytest.mark.parametrize("name", [FLUID, WAVE])
def test_u_q_is_direct_feedthrough_from_q_in_fmi3(open_fmu3: OpenFmu3, name: FmuName) -> None:
    u_q_is_feedthrough(open_fmu3, name)


EDITION_PARAMS = {FLUID: {"v": 0.7, "A": 0.4, "two_way": 1, "mu": 2.0}, BODY: {"m_a": 1.0, "gamma": 0.2, "q0": 0.2},
                  WAVE: {"kappa": 2.0}}


@pytest.mark.parametrize("name", list(FmuName))
@pytest.mark.slow
def test_fmi3_edition_gives_the_fmi2_editions_numbers(open_fmu: Callable[..., Fmu], open_fmu3: OpenFmu3,
                                                     name: FmuName) -> None:
    # The same model, physics and inputs: bit-identical outputs, step by step (the fluid with
    # its two-way sink and a moving q, the body with drag and an input polynomial).
    two, three = open_fmu(name), open_fmu3(name)
    for fmu in (two, three):
        fmu.initialise(EDITION_PARAMS[name])
    outputs = [u.variable.name for u in two.description.outputs]
    assert outputs == [u.variable.name for u in three.description.outputs if u.variable.name != "u"]
    inputs = {FLUID: ("q", "q_der1"), BODY: ("u", "u_der1"), WAVE: ("q", "q")}[name]
    for k in range(25):
        for fmu in (two, three):
            fmu.set(inputs[0], 0.2 + 0.5 * held_u(k))
            if inputs[1] != inputs[0]:
                fmu.set(inputs[1], 0.1 * math.cos(k))
        assert [three.get(o) for o in outputs] == [two.get(o) for o in outputs], k
        for fmu in (two, three):
            fmu.do_step(k * H, H)
    assert two.logs == [] and three.logs == []


# ---------------------------------------------------------------------------------------------
# Model description
# ---------------------------------------------------------------------------------------------

EXPECTED_DEPENDENCIES = {
    FLUID: {"u_q": ["q"], "u_q_smooth": ["q"], "u_in": [], "impulse": [], "u": []},
    BODY: {"q": [], "qdot": [], "impulse": []},
    WAVE: {"u_q": ["q"]},
}


@pytest.mark.parametrize("name", list(FmuName))
def test_fmi3_model_description(fmu_paths: dict[FmuName, Path], fmu3_paths: dict[FmuName, Path],
                                name: FmuName) -> None:
    assert validate_fmu(str(fmu3_paths[name])) == []
    with zipfile.ZipFile(fmu3_paths[name]) as zf:  # the project's binary only, not pythonfmu3's
        assert [f for f in zf.namelist() if f.startswith("binaries/")] == [f"binaries/x86_64-linux/{name.value}.so"]
        assert "resources/native.cfg" in zf.namelist()
    md = read_model_description(str(fmu3_paths[name]))
    assert md.fmiVersion == "3.0"
    cs = md.coSimulation
    assert cs.modelIdentifier == name.value
    assert cs.canHandleVariableCommunicationStepSize and cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.maxOutputDerivativeOrder == 2
    deps = {u.variable.name: None if u.dependencies is None else [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == EXPECTED_DEPENDENCIES[name]
    # every variable of the FMI 2.0 edition: same name, unit, start, description
    md2 = read_model_description(str(fmu_paths[name]))
    three = {v.name: v for v in md.modelVariables}
    for v in md2.modelVariables:
        w = three[v.name]
        assert (w.unit, w.description, w.causality if v.name != "n" else "parameter") == \
            (v.unit, v.description, v.causality), v.name
        assert (w.start is None) == (v.start is None) and (v.start is None or float(w.start) == float(v.start)), v.name
        assert w.type == {"Real": "Float64", "Integer": "UInt64" if v.name == "n" else "Int32"}[v.type]
    assert three["time"].causality == "independent"
    assert md.defaultExperiment.stopTime == md2.defaultExperiment.stopTime == "50.0"
    assert {u.name for u in md.unitDefinitions} >= {v.unit for v in md.modelVariables if v.unit}
    if name is FLUID:
        n = three["n"]
        assert (n.causality, n.variability, n.type, n.start) == ("structuralParameter", "fixed", "UInt64", "20")
        for array, causality in (("u", "output"), ("x", "calculatedParameter")):
            assert three[array].causality == causality
            assert [d.variable.name for d in three[array].dimensions] == ["n"]
        assert "x" in {u.variable.name for u in md.initialUnknowns}


# ---------------------------------------------------------------------------------------------
# FMU state and refused steps
# ---------------------------------------------------------------------------------------------

def drive3(fmu: Fmu3, name: FmuName, k0: int, steps: int = 8) -> list[tuple[float, ...]]:
    out: list[tuple[float, ...]] = []
    for k in range(k0, k0 + steps):
        fmu.set("u" if name is BODY else "q", held_u(k) if name is BODY else 0.15 + 0.06 * (k % 12))
        names = [u.variable.name for u in fmu.description.outputs if u.variable.name != "u"]
        out.append(tuple(fmu.get(o) for o in names) + (tuple(fmu.array("u", fmu.n())) if name is FLUID else ()))
        fmu.do_step(k * H, H)
    return out


@pytest.mark.parametrize("name", list(FmuName))
def test_fmi3_state_round_trip_and_serialisation(open_fmu3: OpenFmu3, name: FmuName) -> None:
    original = open_fmu3(name, "original")
    original.initialise({**EDITION_PARAMS[name], **({"n": 13} if name is FLUID else {})})
    drive3(original, name, 0, 5)
    state = original.slave.getFMUState()
    blob = original.slave.serializeFMUState(state)
    first = drive3(original, name, 5)
    original.slave.setFMUState(state)
    assert drive3(original, name, 5) == first  # replays bit for bit
    original.slave.freeFMUState(state)
    # a fresh instance with the default parameters (and n = 20) continues like the original
    fresh = open_fmu3(name, "fresh")
    fresh.initialise()
    restored = fresh.slave.deserializeFMUState(blob)
    fresh.slave.setFMUState(restored)
    fresh.slave.freeFMUState(restored)
    if name is FLUID:
        assert fresh.n() == 13
    assert drive3(fresh, name, 5) == first
    assert first[0] != first[-1]  # the state evolved in between


@pytest.mark.parametrize("name, variable", [(BODY, "u"), (FLUID, "q"), (WAVE, "q")])
def test_nan_input_discards_the_step_and_leaves_the_state(open_fmu3: OpenFmu3, name: FmuName, variable: str) -> None:
    fmu, twin = open_fmu3(name), open_fmu3(name, "twin")
    for each in (fmu, twin):
        each.initialise()
        each.set(variable, 0.3)
        each.do_step(0.0, H)
    fmu.set(variable, NAN)
    expect_error("fmi3DoStep", lambda: fmu.do_step(H, H), DISCARD)
    assert len(fmu.messages(ERROR)) == 1 and f"{variable} = nan" in fmu.messages(ERROR)[0], fmu.logs
    for each in (fmu, twin):  # the refused step changed nothing: a good retry matches the twin
        each.set(variable, 0.3)
        each.do_step(H, H)
    names = [u.variable.name for u in fmu.description.outputs if u.variable.name != "u"]
    assert [fmu.get(o) for o in names] == [twin.get(o) for o in names]
    assert twin.logs == []


def test_outside_clamp_warns_once(open_fmu3: OpenFmu3) -> None:
    fluid = open_fmu3(FLUID)
    fluid.initialise()
    fluid.set("q", 1.5)
    fluid.get("u_q")
    fluid.get("u_q")
    assert len(fluid.messages(WARNING)) == 1 and "q = 1.5" in fluid.messages(WARNING)[0]


# ---------------------------------------------------------------------------------------------
# Statuses: bad parameters, output derivatives
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, params, named", [(FLUID, {"L": 0.0}, "L = 0.0"), (FLUID, {"A": NAN}, "A = nan"),
                                                 (BODY, {"k": NAN}, "k = nan"), (WAVE, {"kappa": -math.inf}, "kappa = -inf")])
def test_bad_parameter_is_an_error_naming_it(open_fmu3: OpenFmu3, name: FmuName, params: dict[str, float],
                                             named: str) -> None:
    fmu = open_fmu3(name, "bad")
    fmu.slave.enterInitializationMode(startTime=0.0)
    for key, value in params.items():
        fmu.set(key, value)
    expect_error("fmi3ExitInitializationMode", fmu.slave.exitInitializationMode)
    errors = fmu.messages(ERROR)
    assert len(errors) == 1 and errors[0].startswith("bad: ModelError: ") and named in errors[0], fmu.logs


def test_bad_n_in_configuration_mode_is_an_error(open_fmu3: OpenFmu3) -> None:
    fluid = open_fmu3(FLUID, "bad")
    fluid.slave.enterConfigurationMode()
    fluid.slave.setUInt64([fluid.vr("n")], [1])
    expect_error("fmi3ExitConfigurationMode", fluid.slave.exitConfigurationMode)
    assert any("n = 1" in m for m in fluid.messages(ERROR)), fluid.logs


@pytest.mark.parametrize("params", BODY_PARAMS, ids=["paper", "underwater"])
def test_body_output_derivatives(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    body = open_fmu3(BODY)
    body.initialise(params)
    prop, _, _ = body_physics(params)
    pairs = [("q", 1), ("q", 2), ("qdot", 1), ("qdot", 2), ("impulse", 1), ("impulse", 2)]
    u, u1, u2 = 0.4, -0.3, 0.6
    for name, value in (("u", u), ("u_der1", u1), ("u_der2", u2)):
        body.set(name, value)
    for k in range(3):
        body.do_step(k * H, H)
    # Right after a step the input is the step's polynomial at its end: u(H), u'(H).
    q, v = body.get("q"), body.get("qdot")
    u_end, slope = u + H * (u1 + 0.5 * H * u2), u1 + H * u2
    d1, d2, d3 = motion_derivatives(q, v, u_end, slope, prop.params)
    h = prop.params.h
    assert body.derivatives(pairs) == [d1, d2, d2, d3, h * u_end, h * slope]
    assert d1 == v and d2 == float(acceleration(q, v, u_end, prop.params))  # q' = qdot, qdot' = the equation
    # Once the importer sets the input, its polynomial restarts there: u, u_der1 as set.
    body.set("u", 0.9)
    assert body.derivatives(pairs) == [*motion_derivatives(q, v, 0.9, u1, prop.params)[0:2],
                                       *motion_derivatives(q, v, 0.9, u1, prop.params)[1:3], h * 0.9, h * u1]


def test_body_qdot_derivative_matches_a_short_step(open_fmu3: OpenFmu3) -> None:
    # The FMU's own trajectory: qdot'(t) against (qdot(t + delta) - qdot(t - ...)) through its
    # state: steps of delta and 2 delta from the saved state, second-order one-sided difference
    # (-3 f0 + 4 f1 - f2) / (2 delta), error delta^2 |qdot'''| / 3 <= 1e-6 * 2 / 3 with delta = 1e-3.
    body = open_fmu3(BODY)
    body.initialise({"gamma": 0.2, "m_a": 1.0})
    body.set("u", 0.5)
    body.do_step(0.0, H)
    body.set("u", 0.5)  # held from here on
    f0, (rate,) = body.get("qdot"), body.derivatives([("qdot", 1)])
    state = body.slave.getFMUState()
    delta, values = 1e-3, []
    for j in (1, 2):
        body.slave.setFMUState(state)
        body.do_step(H, j * delta)
        values.append(body.get("qdot"))
    body.slave.freeFMUState(state)
    assert rate == pytest.approx((-3 * f0 + 4 * values[0] - values[1]) / (2 * delta), abs=1e-6)


@pytest.mark.parametrize("params", [{}, {"two_way": 1, "n": 9}], ids=["one-way", "two-way"])
def test_fluid_and_wave_output_derivatives_match_the_physics(open_fmu3: OpenFmu3, params: dict[str, float]) -> None:
    fluid, wave = open_fmu3(FLUID), open_fmu3(WAVE)
    fluid.initialise(params)
    wave.initialise({"kappa": 2.0})
    ref = FluidReference(**params)
    from fmus.physics import fluid as fluid_physics

    for k in range(12):
        fluid.set("q", 0.5)
        fluid.do_step(k * H, H)
        wave.do_step(k * H, H)
    t = 12 * H
    q = 0.41
    fluid.set("q", q)
    wave.set("q", q)
    nodes = adv.nodes_with_inflow(np.array(fluid.array("u", ref.p.n)[1:]), t, ref.p)
    mol = fluid_physics.mol(ref.p)
    x = q if ref.p.two_way else None
    d1 = fluid_physics.field_derivative(mol, nodes, t, x, 1)
    d2 = fluid_physics.field_derivative(mol, nodes, t, x, 2)
    got = fluid.derivatives([("u_q", 1), ("u_q", 2), ("u_q_smooth", 1), ("u_in", 1), ("u_in", 2), ("impulse", 1),
                             ("impulse", 2)])
    dx = ref.p.dx
    assert got == [adv.interpolate(d1, dx, q), adv.interpolate(d2, dx, q), adv.interpolate_cubic(d1, dx, q),
                   adv.inflow_derivative(t, ref.p.A, ref.p.omega, 1), adv.inflow_derivative(t, ref.p.A, ref.p.omega, 2),
                   ref.p.h * fluid.get("u_q"), ref.p.h * adv.interpolate(d1, dx, q)]
    assert wave.derivatives([("u_q", 1), ("u_q", 2)]) == \
        [float(wave_time_derivative(q, t, WaveParams(kappa=2.0), order)) for order in (1, 2)]


@pytest.mark.parametrize("name, params, pair, says", [
    (FLUID, {}, ("u_q", 3), "u_q: no output derivative of order 3 (orders 1 to 2 offered)"),
    (FLUID, {"equation": 1, "U0": 1.0}, ("u_q", 2), "u_q: no output derivative of order 2 (orders 1 to 1 offered)"),
    (FLUID, {}, ("v", 1), "v: no output derivative of order 1 (no derivatives offered)"),
    (WAVE, {}, ("u_q", 0), "u_q: no output derivative of order 0"),
])
def test_an_output_derivative_not_offered_is_an_error(open_fmu3: OpenFmu3, name: FmuName, params: dict[str, float],
                                                      pair: tuple[str, int], says: str) -> None:
    fmu = open_fmu3(name)
    fmu.initialise(params)
    expect_error("fmi3GetOutputDerivatives", lambda: fmu.derivatives([pair]))
    assert any(says in m for m in fmu.messages(ERROR)), fmu.logs
    fmu.do_step(0.0, H)  # the instance stays usable


def test_fmi2_edition_offers_the_same_output_derivatives(open_fmu: Callable[..., Fmu], open_fmu3: OpenFmu3) -> None:
    two, three = open_fmu(BODY), open_fmu3(BODY)
    pairs = [("q", 1), ("q", 2), ("qdot", 1), ("qdot", 2), ("impulse", 2)]
    for fmu in (two, three):
        fmu.initialise({"gamma": 0.2})
        fmu.set("u", 0.3)
        fmu.set("u_der1", 0.2)
        fmu.do_step(0.0, H)
    got = two.slave.getRealOutputDerivatives([two.vr(n) for n, _ in pairs], [o for _, o in pairs])
    assert got == three.derivatives(pairs) and got[2] != 0.0
    expect_error("fmi2GetRealOutputDerivatives", lambda: two.slave.getRealOutputDerivatives([two.vr("q")], [3]))
