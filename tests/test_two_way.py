"""Two-way coupling (issue 8): the body's momentum F = h u(q) taken out of the fluid at q.

    u_t + v u_x = -(F / mu) delta(x - q),  on the grid: -(h u_q / (mu dx)) w_i at the two nodes
    around q, w the interpolation weights that read u_q (the share on node 0, the prescribed
    inflow, is absorbed by the boundary).

Checked here: the monolithic ``pde-ode`` reference conserves the fluid's momentum up to the
boundary fluxes and the impulse the body received; the FMU's step against an independent
solve of the same semi-discrete equations; ``two_way = 0`` is the old model bit for bit;
co-simulation with ``two_way = 1`` (Jacobi and Gauss-Seidel now differ, hold order ~1);
bad parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from .fmi_helpers import ERROR, Fmu, failed_initialisation, fmu_nodes
from fmus.build import FmuName
from fmus.physics import advection
from fmus.physics import fluid as fluid_models
from fmus.physics.errors import ModelError
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.references import models as references
from orchestrator.references.compare import error_against, fitted_order
from orchestrator.systems.system import BuiltinSystem, Endpoint

FLUID = FmuName.ADVECTION_MOL
OpenFmu = Callable[..., Fmu]




# ---------------------------------------------------------------------------------------------
# An independent statement of the semi-discrete two-way equations (not the physics core's code)
# ---------------------------------------------------------------------------------------------

def two_way_rhs(n: int, L: float, v: float, A: float, omega: float, mu: float, h: float,
                x_of: Callable[[float], float]) -> Callable[[float, np.ndarray], np.ndarray]:
    """du/dt of the n - 1 state nodes; the body at clamp(x_of(t)) into [0, L]."""
    dx = L / (n - 1)

    def rhs(t: float, u: np.ndarray) -> np.ndarray:
        nodes = np.concatenate([[A * math.sin(-omega * t)], u])
        du = -(v / dx) * np.diff(nodes)
        x = min(max(x_of(t), 0.0), L)
        i = min(int(x / dx), n - 2)
        theta = x / dx - i
        u_q = (1 - theta) * nodes[i] + theta * nodes[i + 1]
        sink = np.zeros(n)
        sink[i], sink[i + 1] = 1 - theta, theta
        return du - (h * u_q / (mu * dx)) * sink[1:]   # sink[0]: on the prescribed node, dropped
    return rhs


# ---------------------------------------------------------------------------------------------
# (1) Momentum conservation in the monolithic model
# ---------------------------------------------------------------------------------------------

def test_sink_rates_add_up_to_the_momentum_balance() -> None:
    """At any state, mu dx sum(du/dt) = inflow - outflow - F + w_0 F exactly (to rounding)."""
    rng = np.random.default_rng(8)
    params = advection.AdvectionParams(two_way=1, mu=0.7, h=1.3, n=11)
    tw = advection.TwoWay(params)
    for x in (0.0, 0.03, 0.1, 0.42, 0.999, 1.0):
        nodes = rng.normal(size=params.n)
        terms = tw.momentum_rates(nodes, x)
        lhs = params.mu * params.dx * np.sum(tw.rates(nodes, x))
        rhs = terms["inflow"] - terms["outflow"] - terms["force"] + terms["boundary"]
        assert abs(lhs - rhs) <= 1e-14 * max(1.0, *map(abs, terms.values())), (x, lhs, rhs)
        assert (terms["boundary"] != 0.0) == (x < params.dx)   # only in the first cell


@pytest.mark.parametrize("overrides", [
    {"mu": 0.7},                        # the paper's case, body stays inside
    {"mu": 0.7, "h": 2.0, "q0": 0.05},  # starts in the first cell: part of the sink on node 0
    {"mu": 0.4, "q0": 1.3},             # starts outside: the force acts at the clamped x = L
], ids=["paper", "first-cell", "outside"])
@pytest.mark.slow
def test_monolithic_exchange_conserves_momentum(overrides: dict[str, float]) -> None:
    T = 50.0
    sol = references.solve("pde-ode", stop=T, overrides={"two_way": 1, **overrides})
    values = sol.parameters
    fluid = advection.AdvectionParams(two_way=1, h=values["h"], mu=values["mu"])
    tw = advection.TwoWay(fluid)
    # Integrate the balance's terms along the dense output, piece by piece: the solver restarts
    # at every kink (q on a grid node), so each piece is smooth (a polynomial of degree 7 in t,
    # the sinusoid U) and 12-point Gauss-Legendre is exact far below the solver's tolerance.
    nodes_gl, weights_gl = np.polynomial.legendre.leggauss(12)
    total = dict.fromkeys(("inflow", "outflow", "force", "boundary"), 0.0)
    for a, b in zip(sol.dense.ts[:-1], sol.dense.ts[1:]):
        for xi, wi in zip(nodes_gl, weights_gl):
            t = 0.5 * (a + b) + 0.5 * (b - a) * xi
            y = sol.dense(t)
            x = advection.clamp_position(y[-2], fluid.L, advection.Outside.CLAMP)[0]
            for name, value in tw.momentum_rates(advection.nodes_with_inflow(y[:-2], t, fluid), x).items():
                total[name] += 0.5 * (b - a) * wi * value
    change = tw.momentum(sol.dense(T)[:-2]) - tw.momentum(sol.dense(0.0)[:-2])
    balance = total["inflow"] - total["outflow"] - total["force"] + total["boundary"]
    # Measured residual 2.3e-13 .. 3.8e-12 (DOP853, rtol 1e-10, atol 1e-12): the states' own
    # error. 1e-9 is 10x rtol on a momentum change of ~0.1, and 1e-6 of the impulse terms.
    assert abs(change - balance) <= 1e-9, (change, balance, total)
    assert abs(total["force"]) > 5e-3   # the body really took momentum: the test is not 0 = 0
    if overrides.get("q0") == 0.05:
        assert abs(total["boundary"]) > 1e-6   # the node-0 share was exercised
    if overrides.get("q0") == 1.3:
        assert sol.time_outside > 0.5


# ---------------------------------------------------------------------------------------------
# (2) The FMU's step against an independent solve of the same equations
# ---------------------------------------------------------------------------------------------

PARAMS = {"n": 12, "v": 0.8, "L": 1.3, "A": 0.4, "omega": 2.0, "mu": 0.6, "h": 1.7, "two_way": 1}


@pytest.mark.slow
def test_fmu_two_way_steps_match_an_independent_solve(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise(PARAMS)
    p = {k: PARAMS[k] for k in ("n", "L", "v", "A", "omega", "mu", "h")}
    L = p["L"]
    # q per step: inside, in the first cell (sink partly on node 0), on a node, outside (clamp)
    schedule = [(0.0, 0.7, 0.5 * L), (0.7, 0.25, 0.03), (0.95, 1.0, 0.9 * L), (1.95, 0.4, 3 * L / 11),
                (2.35, 2.0, 1.4 * L), (4.35, 0.05, -0.2), (4.4, 0.6, 0.61 * L)]
    states = np.zeros(p["n"] - 1)
    worst = 0.0
    for t, H, q in schedule:
        fluid.set("q", q)
        fluid.do_step(t, H)
        # Independent: Radau at rtol 1e-12 from the FMU's own state (so each comparison is one step)
        rhs = two_way_rhs(**p, x_of=lambda s, q=q: q)
        expected = integrate.solve_ivp(rhs, (t, t + H), states, method="Radau", rtol=1e-12,
                                       atol=1e-14).y[:, -1]
        states = fmu_nodes(fluid, p["n"], L)
        worst = max(worst, float(np.max(np.abs(states - expected))))
    # Measured <= 8.3e-16 (the FMU's matrix exponential is exact to rounding, and Radau at rtol
    # 1e-12 on this linear system lands as close); 1e-8 is the per-step budget.
    assert worst <= 1e-8, worst
    assert np.max(np.abs(states)) > 0.05
    assert fluid.messages(ERROR) == []


def test_fmu_two_way_step_follows_the_in_step_position(open_fmu: OpenFmu) -> None:
    """With q_der1, q_der2 set, the sink moves with q(s) = q + q_der1 s + q_der2 s^2/2."""
    fluid = open_fmu(FLUID)
    fluid.initialise(PARAMS)
    p = {k: PARAMS[k] for k in ("n", "L", "v", "A", "omega", "mu", "h")}
    fluid.set("q", 0.6)
    fluid.do_step(0.0, 1.5)   # a field that is not zero
    start = fmu_nodes(fluid, p["n"], p["L"])
    q, d1, d2, t, H = 0.45, 0.5, -1.2, 1.5, 0.6   # crosses several nodes, turns, goes back
    for name, value in (("q", q), ("q_der1", d1), ("q_der2", d2)):
        fluid.set(name, value)
    fluid.do_step(t, H)
    got = fmu_nodes(fluid, p["n"], p["L"])
    rhs = two_way_rhs(**p, x_of=lambda s: q + d1 * (s - t) + 0.5 * d2 * (s - t) ** 2)
    # DOP853 through the kinks (where q(s) crosses a node) at rtol 1e-13: measured 8.7e-15 off the
    # FMU's piecewise Radau on this step; 1e-8 is the per-step budget.
    expected = integrate.solve_ivp(rhs, (t, t + H), start, method="DOP853", rtol=1e-13,
                                   atol=1e-15).y[:, -1]
    assert np.max(np.abs(got - expected)) <= 1e-8
    # and the path mattered: holding q gives a different field (measured 1.9e-2 apart)
    held = integrate.solve_ivp(two_way_rhs(**p, x_of=lambda s: q), (t, t + H), start,
                               method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    assert np.max(np.abs(held - expected)) > 1e-4


@pytest.mark.parametrize("extra", [{}, {"U0": 0.4}, {"equation": 1, "U0": 1.0},
                                   {"equation": 2, "U0": 0.7, "nu": 0.02}],
                         ids=["linear", "linear-U0", "inviscid-burgers", "viscous-burgers"])
def test_fmu_two_way_matches_the_physics_core_exactly(open_fmu: OpenFmu, extra: dict[str, float]) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise({**PARAMS, **extra})
    params = advection.AdvectionParams(**{k: PARAMS[k] for k in ("n", "L", "v", "A", "omega", "mu",
                                                               "h", "two_way")}, **extra)
    tw = fluid_models.two_way(params)
    states = params.initial_states()
    for k in range(8):
        q = 0.1 + 0.15 * k
        fluid.set("q", q)
        fluid.do_step(0.3 * k, 0.3)
        states = tw.propagate_path(states, 0.3 * k, 0.3, q, 0.0, 0.0)[0]
        nodes = advection.nodes_with_inflow(states, 0.3 * k + 0.3, params)
        assert fluid.get("u_q") == advection.interpolate(nodes, params.dx, min(q, params.L))


# ---------------------------------------------------------------------------------------------
# (3) two_way = 0 is the old model, bit for bit
# ---------------------------------------------------------------------------------------------

def test_two_way_off_is_the_one_way_fluid_bit_for_bit(open_fmu: OpenFmu) -> None:
    fluid = open_fmu(FLUID)
    fluid.initialise({"two_way": 0, "mu": 0.3, "h": 5.0})   # mu and h unused when off
    params = advection.AdvectionParams()
    scheme = advection.Upwind1(params)
    states = params.initial_states()
    for k in range(20):
        fluid.set("q", 0.05 + 0.05 * k)
        fluid.do_step(0.1 * k, 0.1)
        states = scheme.propagate(states, 0.1 * k, 0.1)
        for q in (0.0, 0.33, 0.5, 1.0):
            fluid.set("q", q)
            assert fluid.get("u_q") == advection.interpolate(
                advection.nodes_with_inflow(states, 0.1 * k + 0.1, params), params.dx, q)


def test_reference_with_two_way_off_is_unchanged() -> None:
    default = references.solve("pde-ode", stop=10.0)
    off = references.solve("pde-ode", stop=10.0, overrides={"two_way": 0, "mu": 0.3})
    times = np.linspace(0.0, 10.0, 101)
    for name, values in default.sample(times).items():
        assert np.array_equal(values, off.sample(times)[name]), name


# ---------------------------------------------------------------------------------------------
# (4) Co-simulation with two-way coupling
# ---------------------------------------------------------------------------------------------

STOP = 50.0
SCHEMES = {
    "jacobi": MasterOptions(step=1.0),
    "gs-body-first": MasterOptions(step=1.0, algorithm=Algorithm.GAUSS_SEIDEL, order=("body", "fluid")),
    "gs-fluid-first": MasterOptions(step=1.0, algorithm=Algorithm.GAUSS_SEIDEL, order=("fluid", "body")),
}


def _run(system, scheme: str, H: float):
    options = SCHEMES[scheme]
    return simulate(system, MasterOptions(step=H, algorithm=options.algorithm, order=options.order),
                    stop=STOP)


@pytest.fixture(scope="module")
def advection_msd(fmu_dir: Path):
    return BuiltinSystem.ADVECTION_MSD.build(fmu_dir)


def test_jacobi_and_gauss_seidel_differ_only_with_two_way(advection_msd) -> None:
    H = 0.1
    off = {s: _run(advection_msd.with_parameters({Endpoint("fluid", "two_way"): 0}), s, H)
           for s in ("jacobi", "gs-body-first")}
    on = {s: _run(advection_msd.with_parameters({Endpoint("fluid", "two_way"): 1}), s, H)
          for s in ("jacobi", "gs-body-first")}
    q_off = [r.recorder.column("body.q") for r in off.values()]
    q_on = [r.recorder.column("body.q") for r in on.values()]
    # One-way: the fluid's step ignores q, so stepping the body first changes nothing.
    assert np.array_equal(q_off[0], q_off[1])
    # Two-way: the body-first fluid steps with the body's new q, Jacobi's with the old one.
    # Measured max difference 4.8e-2 at H = 0.1 (an O(H) effect, of the size of the coupling
    # error itself, 3.0e-2 here); 1e-3 leaves a wide margin.
    assert np.max(np.abs(q_on[0] - q_on[1])) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_two_way_cosimulation_converges_to_the_reference_at_first_order(advection_msd, scheme) -> None:
    reference = references.solve("pde-ode", stop=STOP, overrides={"two_way": 1})
    system = advection_msd.with_parameters({Endpoint("fluid", "two_way"): 1})
    steps = (0.05, 0.025, 0.0125)
    errors = [error_against(_run(system, scheme, H), reference).max for H in steps]
    # Measured orders on these steps: Jacobi 1.04, Gauss-Seidel body first 0.94, fluid first
    # 0.92 (errors 3.0e-3 / 3.4e-3 / 2.6e-3 at H = 0.0125); at H >= 0.1 still pre-asymptotic
    # (Jacobi 1.21, Gauss-Seidel 0.86-0.88 between 0.1 and 0.05). Band 0.8..1.2 admits the
    # first order of the hold and excludes the second.
    order = fitted_order(steps, errors)
    assert 0.8 <= order <= 1.2, (scheme, errors, order)
    assert errors[-1] <= 5e-3


# ---------------------------------------------------------------------------------------------
# (5) Bad input
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("params, named", [
    ({"two_way": 1, "mu": 0.0}, "mu = 0.0"),
    ({"two_way": 1, "mu": -1.0}, "mu = -1.0"),
    ({"mu": -1.0}, "mu = -1.0"),               # checked even with two_way = 0
    ({"two_way": 2}, "two_way = 2"),
    ({"two_way": -1}, "two_way = -1"),
    ({"two_way": 1, "h": float("nan")}, "h = nan"),
], ids=["mu-zero", "mu-negative", "mu-negative-off", "two_way-2", "two_way-minus-1", "h-nan"])
def test_bad_two_way_parameter_fails_initialisation_naming_it(open_fmu: OpenFmu, params, named) -> None:
    fmu = open_fmu(FLUID, "bad")
    errors = failed_initialisation(fmu, params)
    assert len(errors) == 1 and named in errors[0] and errors[0].startswith("bad: "), fmu.logs


@pytest.mark.parametrize("overrides, named", [
    ({"two_way": 1, "mu": 0.0}, "mu = 0.0"), ({"two_way": 3}, "two_way = 3"),
])
def test_bad_two_way_parameter_in_the_reference(overrides, named) -> None:
    with pytest.raises(ModelError, match=named):
        references.solve("pde-ode", stop=1.0, overrides=overrides)
