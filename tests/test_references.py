"""The monolithic reference models, each against an independent solution.

Tolerance budget: the references run at rtol 1e-10 / atol 1e-12. The body's states are O(1)
and the body is damped (b = 1), so integration errors do not pile up: measured errors are
1e-13..1e-10 on [0, 50] s. Where the check is itself numerical at rtol <= 1e-12, or analytic,
we assert 1e-8: two orders of margin over what is measured, and still two orders below the
smallest coupling error the studies resolve (0.17 H^2 ~ 2e-7 at H = 1e-3, design.md 2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from fmus.physics import advection, body
from fmus.physics.errors import ModelError
from orchestrator.errors import ConfigurationError
from orchestrator.references.models import (
    ReferenceModel,
    ReferenceSolution,
    UnknownParameter,
    parameters,
    solve,
)

T_END = 50.0
TIMES = np.linspace(0.0, T_END, 2001)
AGREE = 1e-8   # see the module docstring


@pytest.fixture(scope="module")
def paper_pde_ode() -> ReferenceSolution:
    """pde-ode with the paper's values (n = 20): the body leaves [0, L] (q_max ~ 1.054)."""
    return solve(ReferenceModel.PDE_ODE, T_END)


@pytest.fixture(scope="module")
def paper_characteristics() -> ReferenceSolution:
    return solve(ReferenceModel.CHARACTERISTICS, T_END)


def linear_oscillator(t: np.ndarray, *, M: float, k: float, b: float, force_hat: complex,
                      omega: float, x0: float, v0: float, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed form of M x'' + b x' + k x = Re(force_hat e^{i omega t}), x(t0) = x0, x'(t0) = v0,
    underdamped (b^2 < 4 M k): steady state Re(X e^{i omega t}), X = force_hat / (k - M omega^2
    + i b omega), plus the transient e^{-s tau} (c1 cos(w tau) + c2 sin(w tau)), s = b / 2M,
    w = sqrt(k/M - s^2), tau = t - t0. Returns (x, x')."""
    X = force_hat / (k - M * omega**2 + 1j * b * omega)
    phase0 = np.exp(1j * omega * t0)
    c1 = x0 - (X * phase0).real
    s, w = b / (2 * M), math.sqrt(k / M - (b / (2 * M)) ** 2)
    c2 = (v0 - (1j * omega * X * phase0).real + s * c1) / w
    tau = t - t0
    decay = np.exp(-s * tau)
    phase = np.exp(1j * omega * t)
    x = (X * phase).real + decay * (c1 * np.cos(w * tau) + c2 * np.sin(w * tau))
    v = ((1j * omega * X * phase).real
         + decay * ((-s * c1 + w * c2) * np.cos(w * tau) + (-s * c2 - w * c1) * np.sin(w * tau)))
    return x, v


# --- pde-ode -----------------------------------------------------------------------------------

def plain_pde_ode(times: np.ndarray, n: int = 20, q0: float = 0.5, qdot0: float = 0.0) -> np.ndarray:
    """The pde-ode system assembled here from the physics functions, without the reference's
    kink-by-kink restarts, integrated by plain solve_ivp with another method (LSODA, rtol 1e-12;
    the kinks cost it some accuracy: ~1e-11 in q). Returns the states at ``times``."""
    fluid, params = advection.AdvectionParams(n=n), body.BodyParams()
    scheme = advection.SCHEMES[fluid.scheme](fluid)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        nodes = advection.nodes_with_inflow(y[:-2], t, fluid)
        x, _ = advection.clamp_position(y[-2], fluid.L, advection.Outside.CLAMP)
        u = advection.interpolate(nodes, fluid.dx, x)
        return np.concatenate([scheme.rates(nodes), [y[-1], body.acceleration(y[-2], y[-1], u, params)]])

    y0 = np.concatenate([fluid.initial_states(), [q0, qdot0]])
    plain = integrate.solve_ivp(rhs, (times[0], times[-1]), y0, method="LSODA", t_eval=times,
                                rtol=1e-12, atol=1e-14)
    assert plain.success
    return plain.y


@pytest.mark.slow
def test_pde_ode_matches_plain_solve_ivp_with_another_method(paper_pde_ode: ReferenceSolution) -> None:
    """Measured: 8e-12 in q and qdot, 5e-10 in the fluid nodes (LSODA's). Asserted 1e-8."""
    plain = plain_pde_ode(TIMES)
    ref = paper_pde_ode.sample(TIMES)
    assert np.max(np.abs(ref["q"] - plain[-2])) < AGREE
    assert np.max(np.abs(ref["qdot"] - plain[-1])) < AGREE
    assert np.max(np.abs(paper_pde_ode.dense(TIMES)[:-2] - plain[:-2])) < AGREE


@pytest.mark.parametrize(("q0", "qdot0"), [
    (0.5, -0.5),    # on a node (n = 21: dx = 0.05), moving down at once
    (1.0, 0.3),     # on x = L, leaving the domain at once
    (-0.1, 0.6),    # outside below, coming in
])
def test_pde_ode_starting_on_a_kink(q0: float, qdot0: float) -> None:
    """Starts on or beyond a kink exercise the region bookkeeping; same check as above."""
    times = np.linspace(0.0, 10.0, 401)
    plain = plain_pde_ode(times, n=21, q0=q0, qdot0=qdot0)
    ref = solve(ReferenceModel.PDE_ODE, 10.0, overrides={"n": 21, "q0": q0, "qdot0": qdot0})
    assert np.max(np.abs(ref.sample(times)["q"] - plain[-2])) < AGREE
    assert ref.q_min <= min(q0, plain[-2].min()) and ref.q_max >= plain[-2].max()


@pytest.mark.parametrize("start", [0.0, 3.0])
def test_pde_ode_fluid_equals_exact_propagator(start: float) -> None:
    """The fluid does not feel the body, and its MOL system is linear: Upwind1.propagate gives
    its exact states (Poisson-weight matrix exponential, an independent method). Measured
    3e-11; asserted 1e-8. start = 3 checks 'field zero at start'."""
    stop = start + 20.0
    sol = solve(ReferenceModel.PDE_ODE, stop, start=start)
    fluid = advection.AdvectionParams()
    scheme = advection.SCHEMES[fluid.scheme](fluid)
    for t in np.linspace(start + 0.5, stop, 9):
        exact = scheme.propagate(fluid.initial_states(), start, t - start)
        assert np.max(np.abs(sol.dense(t)[:-2] - exact)) < AGREE


@pytest.mark.slow
def test_pde_ode_approaches_characteristics_at_first_order(paper_characteristics: ReferenceSolution) -> None:
    """Upwind MOL error in q is first order in dx: doubling (n - 1) halves max |q_n - q_exact|
    on [0, 50] (measured ratios 2.02, 2.01; errors 0.047, 0.023, 0.012). The references' own
    errors (< 1e-9) are negligible at this scale. Ratio band [1.8, 2.2]."""
    exact = paper_characteristics.sample(TIMES)["q"]
    errors = []
    for n in (20, 39, 77):   # n - 1 = 19, 38, 76: dx halves exactly
        q = solve(ReferenceModel.PDE_ODE, T_END, overrides={"n": n}).sample(TIMES)["q"]
        errors.append(np.max(np.abs(q - exact)))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert 0.03 < errors[0] < 0.07
    assert all(1.8 < r < 2.2 for r in ratios), (errors, ratios)


@pytest.mark.slow
def test_pde_ode_large_n_close_to_characteristics(paper_characteristics: ReferenceSolution) -> None:
    """n = 640 (about 10 s): error ~ 0.047 * 19 / 639 = 1.4e-3 (first order from n = 20)."""
    exact = paper_characteristics.sample(TIMES)["q"]
    q = solve(ReferenceModel.PDE_ODE, T_END, overrides={"n": 640}).sample(TIMES)["q"]
    error = np.max(np.abs(q - exact))
    assert 1.2e-3 < error < 1.7e-3


@pytest.mark.slow
def test_pde_ode_with_radau_agrees() -> None:
    """The reference's own loop driven by Radau (implicit, order 5, sparse Jacobian) instead of
    DOP853 (explicit, order 8), on a shorter span to stay fast. Measured 3e-12 in q, 1.2e-10 in
    u_q (the fluid nodes carry DOP853's rtol-sized error); asserted 1e-8."""
    times = np.linspace(0.0, 15.0, 301)
    dop = solve(ReferenceModel.PDE_ODE, 15.0).sample(times)
    radau = solve(ReferenceModel.PDE_ODE, 15.0, method="Radau", rtol=1e-11, atol=1e-13).sample(times)
    for key in ("q", "qdot", "u_q"):
        assert np.max(np.abs(dop[key] - radau[key])) < AGREE


def test_excursion_is_recorded(paper_pde_ode: ReferenceSolution) -> None:
    """With the paper's values q reaches ~1.054 > L = 1: q_max (located at q' = 0) must match a
    fine sampling of the dense output (grid 1 ms: q is flat at its maximum, so a sampled maximum
    is within ~|q''| dt^2 / 8 < 1e-7 below it), and the time outside must match the sampled
    fraction of time outside (each of the ~16 crossings contributes at most one 1 ms cell)."""
    fine = np.linspace(0.0, T_END, 50001)
    q = paper_pde_ode.sample(fine)["q"]
    assert paper_pde_ode.domain == (0.0, 1.0)
    assert 1.05 < paper_pde_ode.q_max < 1.06
    assert 0.0 <= paper_pde_ode.q_max - q.max() < 1e-7
    assert 0.0 <= q.min() - paper_pde_ode.q_min < 1e-7
    assert paper_pde_ode.excursion == pytest.approx(paper_pde_ode.q_max - 1.0)
    sampled_outside = np.mean(q > 1.0) * T_END
    assert paper_pde_ode.time_outside > 1.0
    assert abs(paper_pde_ode.time_outside - sampled_outside) < 0.02
    # u_q outside is the last node's value (the clamp): read it back from the states.
    outside = q > 1.0 + 1e-9
    states = paper_pde_ode.dense(fine[outside])
    assert np.allclose(paper_pde_ode.sample(fine[outside])["u_q"], states[-3], rtol=0, atol=1e-15)


def test_outside_error_rule_stops_at_the_boundary(paper_pde_ode: ReferenceSolution) -> None:
    """outside = 1: ModelError at the first time q reaches L (located from the clamp run)."""
    with pytest.raises(ModelError, match=r"outside = 1") as info:
        solve(ReferenceModel.PDE_ODE, T_END, overrides={"outside": 1})
    fine = np.linspace(0.0, T_END, 50001)
    first = fine[np.argmax(paper_pde_ode.sample(fine)["q"] > 1.0)]
    t_hit = float(str(info.value).split("t = ")[1].split(" s")[0])
    assert first - 1e-3 <= t_hit <= first
    # A body that stays inside runs the same with either rule.
    inside = {"A": 0.2}
    a = solve(ReferenceModel.PDE_ODE, 20.0, overrides={**inside, "outside": 1}).sample(TIMES[:801])
    b = solve(ReferenceModel.PDE_ODE, 20.0, overrides=inside).sample(TIMES[:801])
    assert np.array_equal(a["q"], b["q"])


# --- characteristics ---------------------------------------------------------------------------

def test_characteristics_feels_the_exact_field_and_its_front() -> None:
    """u_q is exact_field at the clamped q; nothing arrives before the front (t = start + q/v)."""
    sol = solve(ReferenceModel.CHARACTERISTICS, 20.0, start=2.0)
    t = np.linspace(2.0, 20.0, 721)
    s = sol.sample(t)
    x = np.clip(s["q"], 0.0, 1.0)
    before = t - x / 0.5 < 2.0
    assert np.all(s["u_q"][before] == 0.0)
    assert np.all(s["q"][t <= 3.0] == 0.5)        # at rest until the front reaches q = 0.5
    expected = advection.exact_field(x, t, 0.5, 0.5, 1.0)
    assert np.allclose(s["u_q"][~before], expected[~before], rtol=0, atol=1e-15)


# --- travelling wave and underwater ------------------------------------------------------------

@pytest.mark.parametrize("zero", ["A", "h"])
def test_travelling_wave_without_forcing_is_the_free_damped_oscillator(zero: str) -> None:
    """A = 0 or h = 0: x = q - q_rest obeys x'' + x' + x = 0; closed form. Measured 1e-10."""
    sol = solve(ReferenceModel.TRAVELLING_WAVE, T_END, overrides={zero: 0.0, "q0": 0.9, "qdot0": -0.3})
    x, v = linear_oscillator(TIMES, M=1.0, k=1.0, b=1.0, force_hat=0j, omega=1.0, x0=0.4, v0=-0.3)
    s = sol.sample(TIMES)
    assert np.max(np.abs(s["q"] - 0.5 - x)) < AGREE
    assert np.max(np.abs(s["qdot"] - v)) < AGREE


@pytest.mark.parametrize("start", [0.0, 2.5])
def test_travelling_wave_kappa0_is_the_linear_forced_oscillator(start: float) -> None:
    """kappa = 0: the force h A sin(-omega t) = Re(i h A e^{i omega t}) does not depend on q;
    steady state plus transient in closed form (omega = 1.3, A = 0.7 to leave the defaults)."""
    over = {"kappa": 0.0, "A": 0.7, "omega": 1.3, "q0": 0.3, "qdot0": 0.2}
    times = start + TIMES
    s = solve(ReferenceModel.TRAVELLING_WAVE, start + T_END, start=start, overrides=over).sample(times)
    x, v = linear_oscillator(times, M=1.0, k=1.0, b=1.0, force_hat=1j * 0.7, omega=1.3,
                             x0=-0.2, v0=0.2, t0=start)
    assert np.max(np.abs(s["q"] - 0.5 - x)) < AGREE
    assert np.max(np.abs(s["qdot"] - v)) < AGREE
    assert np.allclose(s["u_q"], 0.7 * np.sin(-1.3 * times), rtol=0, atol=1e-15)


def test_underwater_without_drag_is_the_oscillator_with_added_mass() -> None:
    """gamma = 0: (m + m_a) = 2 kg. kappa = 0: closed form; kappa = 1: the travelling-wave
    model with m = 2 kg, m_a = 0 integrates the identical ODE (agreement at round-off)."""
    s = solve(ReferenceModel.UNDERWATER, T_END, overrides={"gamma": 0.0, "kappa": 0.0}).sample(TIMES)
    x, v = linear_oscillator(TIMES, M=2.0, k=1.0, b=1.0, force_hat=0.5j, omega=1.0, x0=0.0, v0=0.0)
    assert np.max(np.abs(s["q"] - 0.5 - x)) < AGREE
    assert np.max(np.abs(s["qdot"] - v)) < AGREE

    a = solve(ReferenceModel.UNDERWATER, T_END, overrides={"gamma": 0.0}).sample(TIMES)
    b = solve(ReferenceModel.TRAVELLING_WAVE, T_END, overrides={"m": 2.0}).sample(TIMES)
    assert np.max(np.abs(a["q"] - b["q"])) < 1e-12


@pytest.mark.slow
def test_underwater_with_drag_agrees_with_radau() -> None:
    """gamma = 0.2 (default): DOP853 at rtol 1e-10 against Radau at rtol 1e-11 (scipy's Radau
    costs ~0.4 ms a step, hence the shorter span). Measured 1.4e-10, the same at Radau rtol 1e-12:
    DOP853's own error (the q'|q'| term is only C^1 at q' = 0). Asserted 1e-8."""
    times = TIMES[TIMES <= 30.0]
    dop = solve(ReferenceModel.UNDERWATER, 30.0).sample(times)
    radau = solve(ReferenceModel.UNDERWATER, 30.0, method="Radau", rtol=1e-11, atol=1e-13).sample(times)
    assert np.max(np.abs(dop["q"] - radau["q"])) < AGREE
    assert np.max(np.abs(dop["qdot"] - radau["qdot"])) < AGREE
    # The drag matters: the run differs visibly from the drag-free one.
    free = solve(ReferenceModel.UNDERWATER, 30.0, overrides={"gamma": 0.0}).sample(times)
    assert np.max(np.abs(dop["q"] - free["q"])) > 1e-3


# --- parameters and errors ---------------------------------------------------------------------

def test_parameter_tables() -> None:
    body_names = {"m", "k", "b", "h", "q_rest", "m_a", "gamma", "q0", "qdot0"}
    assert set(parameters("pde-ode")) == ({"equation", "v", "L", "n", "A", "omega", "U0", "nu", "scheme",
                                           "outside", "two_way", "mu"} | body_names)   # two-way: F uses the body's h
    assert set(parameters("characteristics")) == {"v", "L", "A", "omega", "U0", "outside"} | body_names
    assert set(parameters("travelling-wave")) == {"A", "omega", "kappa"} | body_names
    assert set(parameters(ReferenceModel.UNDERWATER)) == set(parameters("travelling-wave"))
    uw, tw = parameters(ReferenceModel.UNDERWATER), parameters(ReferenceModel.TRAVELLING_WAVE)
    assert (uw["m_a"], uw["gamma"], tw["m_a"], tw["gamma"]) == (1.0, 0.2, 0.0, 0.0)
    pde = parameters(ReferenceModel.PDE_ODE)
    assert pde["n"] == 20 and isinstance(pde["n"], int)
    assert (pde["v"], pde["L"], pde["A"], pde["omega"], pde["q0"], pde["qdot0"]) == (0.5, 1.0, 0.5, 1.0, 0.5, 0.0)
    assert tw["kappa"] == 1.0
    pde["n"] = 99    # a fresh copy each call
    assert parameters(ReferenceModel.PDE_ODE)["n"] == 20


@pytest.mark.parametrize(("model", "name"), [
    (ReferenceModel.PDE_ODE, "kappa"),
    (ReferenceModel.CHARACTERISTICS, "n"),
    (ReferenceModel.TRAVELLING_WAVE, "v"),
    (ReferenceModel.UNDERWATER, "nonsense"),
])
def test_unknown_parameter_names_it_and_lists_the_valid_ones(model: ReferenceModel, name: str) -> None:
    with pytest.raises(UnknownParameter) as info:
        solve(model, 1.0, overrides={name: 1.0})
    message = str(info.value)
    assert repr(name) in message and model.value in message
    assert all(valid in message for valid in parameters(model))
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(("model", "name", "value"), [
    (ReferenceModel.PDE_ODE, "n", 1),
    (ReferenceModel.PDE_ODE, "n", 20.5),
    (ReferenceModel.PDE_ODE, "v", 0.0),
    (ReferenceModel.PDE_ODE, "scheme", 7),
    (ReferenceModel.PDE_ODE, "outside", 3),
    (ReferenceModel.CHARACTERISTICS, "L", -1.0),
    (ReferenceModel.TRAVELLING_WAVE, "kappa", math.inf),
    (ReferenceModel.TRAVELLING_WAVE, "A", "abc"),
    (ReferenceModel.TRAVELLING_WAVE, "m", 0.0),
    (ReferenceModel.UNDERWATER, "q0", math.nan),
    (ReferenceModel.UNDERWATER, "qdot0", math.inf),
])
def test_bad_values_raise_model_error_naming_the_parameter(model: ReferenceModel, name: str,
                                                           value: object) -> None:
    with pytest.raises(ModelError, match=rf"\b{name}\b"):
        solve(model, 1.0, overrides={name: value})


def test_outside_rule_refuses_a_start_outside() -> None:
    with pytest.raises(ModelError, match="q = 1.5"):
        solve(ReferenceModel.CHARACTERISTICS, 1.0, overrides={"q0": 1.5, "outside": 1})


def test_bad_calls() -> None:
    with pytest.raises(ConfigurationError, match="bogus"):
        solve("bogus", 1.0)
    with pytest.raises(ValueError, match="stop"):
        solve(ReferenceModel.TRAVELLING_WAVE, 0.0)
    with pytest.raises(ValueError, match="method"):
        solve(ReferenceModel.TRAVELLING_WAVE, 1.0, method="Euler")
    sol = solve(ReferenceModel.TRAVELLING_WAVE, 1.0)
    with pytest.raises(ValueError, match="outside the solved interval"):
        sol.sample(np.array([0.5, 1.5]))
    assert sol.sample(np.zeros(0))["q"].size == 0
    assert sol.sample(1.0)["q"].shape == (1,)
