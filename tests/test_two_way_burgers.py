"""Two-way coupling with the Burgers fluid, and with a base flow U0 (every equation).

    u_t + (flux)_x = [nu u_xx] - (F / mu) delta(x - q),   F = h u(q),   u(0, t) = U0 + A sin(-omega t)

on the grid: -(h u_q / (mu dx)) w_i at the two nodes around q, w the weights that read u_q, the
share on node 0 (the prescribed inflow) dropped. Checked here against an independent statement
of the semi-discrete equations (the fluids face by face as in test_burgers / test_two_way, the
sink written out again) solved by scipy's Radau or DOP853 at tight tolerance: the FMU's held and
moving-q steps and its ``impulse``; the momentum balance at random states, over a monolithic
``pde-ode`` run, and over FMU steps (what the fluid says it gave the body is what it lost); the
step bound with the sink's stiffness against DOP853's own stability region; the co-simulation
against the monolithic two-way Burgers model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from .fmi_helpers import ERROR, Fmu, fmu_nodes
from .test_burgers import dop853_stability, independent_rates, record_dop853_steps
from .test_cli import assert_one_error, build_dir, cli, read_csv  # noqa: F401 (build_dir: a fixture)
from fmus.build import FmuName
from fmus.physics import advection, burgers, fluid
from fmus.physics.advection import AdvectionParams, nodes_with_inflow
from fmus.physics.burgers import BurgersMOL
from fmus.physics.errors import ModelError
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.references import models as references
from orchestrator.references.compare import error_against
from orchestrator.systems.system import BuiltinSystem, Endpoint

FLUID = FmuName.ADVECTION_MOL
OpenFmu = Callable[..., Fmu]
Rhs = Callable[[float, np.ndarray], np.ndarray]

#: The fluids checked (with two_way = 1, mu and h not 1): linear advection on a base flow,
#: inviscid Burgers (shock-free in [0, L] at U0 = 1) and shocked viscous Burgers.
CASES = {
    "linear-U0": {"equation": 0, "U0": 0.4, "v": 0.8},
    "inviscid": {"equation": 1, "U0": 1.0},
    "viscous": {"equation": 2, "U0": 0.7, "nu": 0.02},
}
COMMON = {"n": 12, "L": 1.3, "A": 0.4, "omega": 2.0, "mu": 0.6, "h": 1.7, "two_way": 1}


def upwind_rates(n: int, L: float, v: float, U0: float, A: float, omega: float) -> Rhs:
    """du/dt of linear advection by first-order upwind, with the inflow U0 + A sin(-omega t)."""
    dx = L / (n - 1)

    def rhs(t: float, u: np.ndarray) -> np.ndarray:
        return -(v / dx) * np.diff(np.concatenate([[U0 + A * math.sin(-omega * t)], u]))
    return rhs


def independent_fluid(p: dict[str, float]) -> Rhs:
    if p["equation"] == 0:
        return upwind_rates(p["n"], p["L"], p["v"], p["U0"], p["A"], p["omega"])
    return independent_rates(p["n"], p["L"], p["U0"], p["A"], p["omega"], p.get("nu", 0.0) if p["equation"] == 2 else 0.0)


def two_way_rates(p: dict[str, float], fluid_rhs: Rhs, t: float, u: np.ndarray,
                  x: float) -> tuple[np.ndarray, float]:
    """(du/dt, u_q): the fluid ``fluid_rhs`` with the sink of the body at clamp(x) into [0, L]."""
    n, L = p["n"], p["L"]
    dx = L / (n - 1)
    nodes = np.concatenate([[p["U0"] + p["A"] * math.sin(-p["omega"] * t)], u])
    x = min(max(x, 0.0), L)
    i = min(int(x / dx), n - 2)
    theta = x / dx - i
    u_q = (1 - theta) * nodes[i] + theta * nodes[i + 1]
    share = np.zeros(n)
    share[i], share[i + 1] = 1 - theta, theta
    return fluid_rhs(t, u) - (p["h"] * u_q / (p["mu"] * dx)) * share[1:], u_q   # share[0] dropped


def with_sink(p: dict[str, float], x_of: Callable[[float], float]) -> Rhs:
    """(du/dt, dJ/dt) of y = (states, J) with the body on x_of(t), J' = u(q) (h J is the impulse
    the fluid hands the body)."""
    fluid_rhs = independent_fluid(p)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        du, u_q = two_way_rates(p, fluid_rhs, t, y[:-1], x_of(t))
        return np.append(du, u_q)
    return rhs


def params_of(case: str) -> dict[str, float]:
    return {**COMMON, **CASES[case]}


# ---------------------------------------------------------------------------------------------
# (1) The FMU's steps against the independent equations
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", list(CASES))
def test_fmu_held_steps_and_impulse_match_an_independent_solve(open_fmu: OpenFmu, case: str) -> None:
    p = params_of(case)
    fmu = open_fmu(FLUID)
    fmu.initialise(p)
    L = p["L"]
    dx = L / (p["n"] - 1)
    # q per step: inside, in the first cell (sink partly on node 0), on a node, beyond L (clamped),
    # below 0 (clamped onto node 0: the fluid gives nothing), inside again; one long step
    schedule = [(0.0, 0.7, 0.5 * L), (0.7, 0.25, 0.3 * dx), (0.95, 1.0, 0.9 * L), (1.95, 0.4, 3 * dx),
                (2.35, 2.0, 1.4 * L), (4.35, 0.3, -0.2), (4.65, 0.6, 0.61 * L)]
    states = np.full(p["n"] - 1, p["U0"])
    worst_states = worst_impulse = 0.0
    for t, H, q in schedule:
        before = fmu.get("impulse")
        fmu.set("q", q)
        fmu.do_step(t, H)
        expected = integrate.solve_ivp(with_sink(p, lambda s, q=q: q), (t, t + H), np.append(states, 0.0),
                                       method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
        states = fmu_nodes(fmu, p["n"], L)
        worst_states = max(worst_states, float(np.max(np.abs(states - expected[:-1]))))
        worst_impulse = max(worst_impulse, abs(fmu.get("impulse") - before - p["h"] * expected[-1]))
    # Measured (states / impulse): linear 8e-15 / 4e-16 (the exact held step), Burgers 3e-11 ..
    # 1.5e-10 / 6e-13 .. 5e-11 (the FMU's DOP853 at rtol 1e-10 against DOP853 at 1e-13). 1e-8 is
    # the per-step budget of the FMUs (README), far below the coupling errors studied (1e-4 up).
    assert worst_states <= 1e-8, worst_states
    assert worst_impulse <= 1e-8, worst_impulse
    assert np.ptp(states) > 0.05   # the field moved: not a comparison of two constants
    assert fmu.messages(ERROR) == []


@pytest.mark.parametrize("case", list(CASES))
def test_fmu_step_follows_the_in_step_position(open_fmu: OpenFmu, case: str) -> None:
    """With q_der1, q_der2 set, the sink and J move with q(s) = q + q_der1 s + q_der2 s^2/2."""
    p = params_of(case)
    fmu = open_fmu(FLUID)
    fmu.initialise(p)
    fmu.set("q", 0.6)
    fmu.do_step(0.0, 1.5)
    start = fmu_nodes(fmu, p["n"], p["L"])
    before = fmu.get("impulse")
    q, d1, d2, t, H = 0.45, 0.5, -1.2, 1.5, 0.6   # crosses several nodes, turns, goes back
    for name, value in (("q", q), ("q_der1", d1), ("q_der2", d2)):
        fmu.set(name, value)
    fmu.do_step(t, H)
    got = fmu_nodes(fmu, p["n"], p["L"])
    path = lambda s: q + d1 * (s - t) + 0.5 * d2 * (s - t) ** 2   # noqa: E731
    # DOP853 at rtol 1e-13 straight through the kinks (q(s) on a node): measured 1.2e-14 (linear)
    # to 1e-10 (Burgers, the FMU's own DOP853 at rtol 1e-10) off the FMU, impulse 4e-15 ..
    # 1.5e-11; 1e-8 is the budget.
    expected = integrate.solve_ivp(with_sink(p, path), (t, t + H), np.append(start, 0.0), method="DOP853",
                                   rtol=1e-13, atol=1e-15).y[:, -1]
    assert np.max(np.abs(got - expected[:-1])) <= 1e-8
    assert abs(fmu.get("impulse") - before - p["h"] * expected[-1]) <= 1e-8
    held = integrate.solve_ivp(with_sink(p, lambda s: q), (t, t + H), np.append(start, 0.0),
                               method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    assert np.max(np.abs(held - expected)) > 1e-4   # the path mattered (measured ~1e-2)


def test_burgers_with_a_sink_steps_only_along_a_path() -> None:
    mol = fluid.two_way(AdvectionParams(**params_of("inviscid")))
    assert isinstance(mol, BurgersMOL) and mol.sink is not None
    with pytest.raises(ModelError, match="needs the body's position"):
        mol.propagate(mol.params.initial_states(), 0.0, 0.1)


# ---------------------------------------------------------------------------------------------
# (2) The momentum balance
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("equation, nu", [(1, 0.0), (2, 0.03)])
def test_sink_rates_add_up_to_the_momentum_balance(equation: int, nu: float) -> None:
    """mu dx sum(du/dt) = mu (G(u_0, u_1) - f(u_{n-1}) - nu (u_1 - u_0)/dx) - F + w_0 F at any
    state and position (mixed signs: shocks, fans, left-moving faces)."""
    params = AdvectionParams(n=11, equation=equation, nu=nu, U0=1.0, two_way=1, mu=0.7, h=1.3)
    mol = fluid.two_way(params)
    rng = np.random.default_rng(18)
    for x in (0.0, 0.03, 0.1, 0.42, 0.999, 1.0):
        nodes = rng.normal(scale=1.5, size=params.n)
        terms = mol.momentum_rates(nodes, x)
        lhs = params.mu * params.dx * float(np.sum(mol.rates(nodes) + mol.sink.rates(nodes, x)))
        rhs = terms["inflow"] - terms["outflow"] + terms["viscous"] - terms["force"] + terms["boundary"]
        assert abs(lhs - rhs) <= 1e-13 * max(1.0, *map(abs, terms.values())), (x, lhs, rhs)
        assert (terms["boundary"] != 0.0) == (x < params.dx)   # only in the first cell


def balance_over_run(sol: references.ReferenceSolution) -> tuple[float, dict[str, float]]:
    """(P(T) - P(0), the time integrals of the balance's terms) along the dense output."""
    fluid_params = sol.fluid_params()
    mol = fluid.two_way(fluid_params)
    # Piece by piece: the solver restarts at every kink (q on a node), so each piece is smooth
    # (degree-7 polynomials; the fluxes of degree 14 in t) and 12-point Gauss-Legendre (exact to
    # degree 23) is exact far below the solver's tolerance.
    points, weights = np.polynomial.legendre.leggauss(12)
    total: dict[str, float] = {}
    for a, b in zip(sol.dense.ts[:-1], sol.dense.ts[1:]):
        for xi, wi in zip(points, weights):
            t = 0.5 * (a + b) + 0.5 * (b - a) * xi
            y = sol.dense(t)
            x = advection.clamp_position(y[-2], fluid_params.L, advection.Outside.CLAMP)[0]
            for name, value in mol.momentum_rates(nodes_with_inflow(y[:-2], t, fluid_params), x).items():
                total[name] = total.get(name, 0.0) + 0.5 * (b - a) * wi * value
    change = mol.sink.momentum(sol.dense(sol.t1)[:-2]) - mol.sink.momentum(sol.dense(sol.t0)[:-2])
    return change, total


@pytest.mark.parametrize("overrides", [
    {"equation": 1, "U0": 1.0, "q_rest": 0.0},                         # the docs' case
    {"equation": 2, "nu": 0.01, "U0": 0.7, "mu": 0.6, "q_rest": 0.0},   # shocks inside [0, L]
    {"equation": 1, "U0": 1.0, "q_rest": -0.5},                        # leaves through x = 0
    {"equation": 0, "U0": 0.4, "q_rest": 0.1},                         # linear on a base flow
], ids=["inviscid", "viscous-shocked", "first-cell", "linear-U0"])
@pytest.mark.slow
def test_monolithic_two_way_burgers_conserves_momentum(overrides: dict[str, float]) -> None:
    sol = references.solve("pde-ode", stop=30.0, overrides={"two_way": 1, **overrides})
    change, total = balance_over_run(sol)
    balance = total["inflow"] - total["outflow"] + total.get("viscous", 0.0) - total["force"] + total["boundary"]
    # Measured residual 1.3e-12 .. 5e-11 (DOP853, rtol 1e-10, atol 1e-12): the states' own error.
    # 1e-9 is 10x rtol on momentum terms of 4.5 .. 20 N s.
    assert abs(change - balance) <= 1e-9, (change, balance, total)
    assert total["force"] > 3.0   # the body really took momentum (measured 4.5 .. 19 N s)
    if overrides["q_rest"] == -0.5:
        assert abs(total["boundary"]) > 1e-3 and sol.time_outside > 1.0   # node 0's share, x < 0


@pytest.mark.parametrize("equation", [1, 2])
def test_fmu_impulse_is_the_momentum_the_fluid_lost(open_fmu: OpenFmu, equation: int) -> None:
    """Over FMU steps P(T) - P(0) = mu int (inflow - outflow + viscous) dt - impulse + int w_0 F,
    the flux integrals from an independent DOP853 solve with them appended as states."""
    # mu = 2: with COMMON's mu = 0.6 the sink in the first cell stops the inflow (h/mu = 2.8 > U)
    p = {**COMMON, "equation": equation, "U0": 0.7, "nu": 0.02, "mu": 2.0}
    params = AdvectionParams(**p)
    fmu = open_fmu(FLUID)
    fmu.initialise(p)
    dx = params.dx
    schedule = [(0.5 * k, 0.5, q) for k, q in enumerate((0.6, 0.2 * dx, 0.9, 0.45, 0.7 * dx, 1.1))]
    nu = burgers.viscosity(params)
    y = np.concatenate([params.initial_states(), [0.0, 0.0]])
    for t, H, q in schedule:
        fmu.set("q", q)
        fmu.do_step(t, H)
        x = min(q, params.L)
        w0 = 1.0 - x / dx if x < dx else 0.0
        sink_rhs = with_sink(p, lambda s, q=q: q)

        def augmented(s: float, z: np.ndarray, w0: float = w0) -> np.ndarray:
            nodes = np.concatenate([[p["U0"] + p["A"] * math.sin(-p["omega"] * s)], z[:-2]])
            flux_in = burgers.godunov_flux(nodes[0], nodes[1]) - nu * (nodes[1] - nodes[0]) / dx
            rates = sink_rhs(s, z[:-1])   # (du/dt, u_q)
            return np.concatenate([rates[:-1], [params.mu * (flux_in - nodes[-1] ** 2 / 2),
                                                w0 * p["h"] * rates[-1]]])

        y = integrate.solve_ivp(augmented, (t, t + H), y, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    states = fmu_nodes(fmu, p["n"], p["L"])
    change = params.mu * dx * (np.sum(states) - np.sum(params.initial_states()))
    balance = y[-2] - fmu.get("impulse") + y[-1]
    # The FMU's DOP853 (rtol 1e-10) against DOP853 (1e-13): measured 2e-13 .. 4e-13 on a change
    # of 0.35 and an impulse of 1.8 N s; 1e-11 allows 25x that.
    assert abs(change - balance) <= 1e-11, (change, balance)
    assert fmu.get("impulse") > 1.0 and abs(y[-1]) > 1e-3   # the sink and node 0's share acted


# ---------------------------------------------------------------------------------------------
# (3) The step bound with the sink
# ---------------------------------------------------------------------------------------------

def test_step_bound_with_the_sink_is_inside_the_stability_region_of_dop853() -> None:
    """With 1/dt = a/(C dx) + 2 nu/(C dx^2) + |beta|/C every mix of convection r, diffusion d
    and sink s (r + 2d + s = C, the sink a real decay up to s) lies where |R| <= 1 (C = 1.5,
    and up to C = 3); and the real linearisation of a sink-dominated two-way fluid (mu small)
    at its own dt_max has every eigenvalue there too."""
    theta = np.linspace(0.0, 2 * math.pi, 91)
    shares = [(a, b) for a in np.linspace(0, 1, 6) for b in np.linspace(0, 1 - a, 6)]

    def worst(C: float) -> float:
        return max(float(np.max(dop853_stability(-a * C * (1 - np.exp(-1j * theta)) - 2 * b * C * np.sin(theta / 2) ** 2
                                                 - (1 - a - b) * C * kappa)))
                   for a, b in shares for kappa in (0.5, 1.0))

    assert worst(burgers.CFL) <= 1.0 + 1e-12
    assert worst(3.0) <= 1.0 + 1e-12

    for mu, nu, x in ((0.05, 0.0, 0.5), (0.05, 0.01, 0.53), (1.0, 0.01, 0.5)):
        params = AdvectionParams(n=40, equation=2 if nu else 1, nu=nu, U0=1.0, two_way=1, mu=mu)
        mol = fluid.two_way(params)
        states = np.full(params.n - 1, 1.2)
        dt = mol.max_step(states, mol.sink.stiffness)

        def rates(u: np.ndarray) -> np.ndarray:
            nodes = nodes_with_inflow(u, 0.0, params)
            return mol.rates(nodes) + mol.sink.rates(nodes, x)

        eps = 1e-7
        jac = np.column_stack([(rates(states + eps * e) - rates(states - eps * e)) / (2 * eps)
                               for e in np.eye(params.n - 1)])
        eig = np.linalg.eigvals(jac * dt)
        assert np.max(dop853_stability(eig)) <= 1.0 + 1e-9, (mu, nu)
        assert np.min(eig.real) < -0.5   # the bound binds: dt is not vacuously small


@pytest.mark.slow
def test_one_long_two_way_step_is_stable_and_matches_many_short_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    # n = 60, mu = 0.05: the sink's rate |h|/(mu dx) = 1180 1/s dominates the convective
    # u/dx ~ 90 1/s. H = 3 s from a rough field; every internal step within its bound.
    params = AdvectionParams(n=60, equation=1, U0=1.0, two_way=1, mu=0.05)
    mol = fluid.two_way(params)
    rng = np.random.default_rng(18)
    start = params.U0 + 0.3 * rng.uniform(-1, 1, params.n - 1)
    steps = record_dop853_steps(monkeypatch)
    long, _ = mol.propagate_path(start, 0.0, 3.0, 0.5, 0.0, 0.0)
    monkeypatch.undo()
    assert steps and all(h <= bound * (1 + 1e-12) for h, bound in steps)
    assert min(bound for _, bound in steps) <= burgers.CFL / mol.sink.stiffness   # the sink set it
    short = start
    for k in range(60):
        short, _ = mol.propagate_path(short, 0.05 * k, 0.05, 0.5, 0.0, 0.0)
    # both accurate to ~1e-11 (DOP853 at rtol 1e-10; the bound-limited steps are far more
    # accurate still): measured ~2e-15 apart; 1e-9 is the budget
    assert np.max(np.abs(long - short)) <= 1e-9
    # A strong sink drives nodes near the body below 0 (the share on one node is fed by the
    # other node's value too): the model's, not an instability (the long and short runs agree).
    assert np.all(np.isfinite(long)) and np.max(np.abs(long)) < 2.0


def test_a_strong_sink_in_the_first_cell_reverses_the_flow_naming_the_time() -> None:
    # Body in the first cell, h / mu = 20: the sink on node 1 outweighs the inflow's flux.
    params = AdvectionParams(n=20, equation=1, U0=0.6, two_way=1, mu=0.05)
    with pytest.raises(ModelError, match=r"flow reverses at the inflow at t = "):
        fluid.two_way(params).propagate_path(params.initial_states(), 0.0, 5.0, 0.5 * params.dx, 0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# (4) The reference, and co-simulation against it
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["inviscid", "linear-U0"])
def test_pde_ode_two_way_matches_a_plain_solve_of_the_independent_equations(case: str) -> None:
    """The monolithic two-way model against the independent fluid and sink with the body
    (m = k = b = h = 1) integrated by plain solve_ivp (LSODA at rtol 1e-12, straight through
    the kinks)."""
    p = {**params_of(case), "h": 1.0}
    overrides = {**p, "q_rest": 0.0}
    sol = references.solve("pde-ode", stop=10.0, overrides=overrides)
    fluid_rhs = independent_fluid(p)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        du, u_q = two_way_rates(p, fluid_rhs, t, y[:-2], y[-2])
        return np.concatenate([du, [y[-1], -y[-2] - y[-1] + u_q]])

    times = np.linspace(0.0, 10.0, 201)
    plain = integrate.solve_ivp(rhs, (0.0, 10.0), np.concatenate([np.full(p["n"] - 1, p["U0"]), [0.5, 0.0]]),
                                method="LSODA", t_eval=times, rtol=1e-12, atol=1e-14)
    assert plain.success
    # Measured 7e-11 (linear) and 9.6e-10 (Burgers): LSODA's own error through the kinks; 1e-8
    # as for the one-way pde-ode test.
    assert np.max(np.abs(sol.dense(times) - plain.y)) < 1e-8
    assert np.ptp(plain.y[-2]) > 0.1 and sol.time_outside == 0.0


@pytest.fixture(scope="module")
def advection_msd(fmu_dir: Path):
    return BuiltinSystem.ADVECTION_MSD.build(fmu_dir)


PAIR = {"fluid.two_way": 1, "fluid.equation": 1, "fluid.U0": 1.0, "body.q_rest": 0.0}


@pytest.mark.slow
def test_the_front_at_the_body_makes_the_hold_s_error_grow_with_the_grid(advection_msd) -> None:
    """The sink holds a shock at the body, about a cell wide: on a finer grid the body reads u at
    a steeper front and the hold's coupling error grows (the orders are in test_paper and
    docs/two-way-burgers.md)."""
    errors = {}
    for n in (20, 40):
        pair = {**PAIR, "fluid.n": n}
        system = advection_msd.with_parameters({Endpoint.parse(k): v for k, v in pair.items()})
        reference = references.solve("pde-ode", stop=20.0, overrides={k.split(".")[1]: v for k, v in pair.items()})
        errors[n] = error_against(simulate(system, MasterOptions(step=0.05), stop=20.0), reference).max
    # Measured 0.034 (n = 20) and 0.061 (n = 40) on [0, 20] s at H = 0.05; one-way the hold's
    # error hardly depends on n (README: 0.0127 at n = 20 and 0.0141 at n = 160, U0 = 0.6).
    assert errors[40] > 1.4 * errors[20], errors


# ---------------------------------------------------------------------------------------------
# (5) The command line
# ---------------------------------------------------------------------------------------------

def test_reference_command_runs_the_pair(capsys, build_dir, tmp_path) -> None:
    out = tmp_path / "ref.csv"
    sets = ["two_way=1", "equation=1", "U0=1", "q_rest=0"]
    outcome = cli(capsys, build_dir, "reference", "pde-ode", "--stop", "5", "--step-out", "0.1",
                  *[a for s in sets for a in ("--set", s)], "--output", str(out))
    assert outcome.status == 0, outcome
    _, data = read_csv(out)
    expected = references.solve("pde-ode", stop=5.0, overrides={"two_way": 1, "equation": 1, "U0": 1.0,
                                                                  "q_rest": 0.0}).sample(data[:, 0])
    assert np.max(np.abs(data[:, 1] - expected["q"])) <= 1e-12   # the CSV holds the solve, as printed
    assert np.min(data[:, 3]) < 0.6   # the sink: the body feels far less than U0 - |A| = 0.5 .. U0


def test_run_command_co_simulates_the_pair(capsys, build_dir, tmp_path) -> None:
    out = tmp_path / "run.csv"
    sets = ["fluid.two_way=1", "fluid.equation=1", "fluid.U0=1", "body.q_rest=0"]
    outcome = cli(capsys, build_dir, "run", "advection-msd", "--stop", "2", "--step", "0.1",
                  *[a for s in sets for a in ("--set", s)], "--output", str(out))
    assert outcome.status == 0, outcome
    assert read_csv(out)[1].shape[0] == 21


def test_a_pair_that_cannot_be_names_the_reason(capsys, build_dir, tmp_path) -> None:
    """Burgers needs flow into the domain: U0 <= |A| is refused with two-way coupling too."""
    outcome = cli(capsys, build_dir, "reference", "pde-ode", "--stop", "1", "--set", "two_way=1",
                  "--set", "equation=1", "--set", "U0=0.5", "--output", str(tmp_path / "ref.csv"))
    assert_one_error(outcome, "U0 = 0.5 must be > |A| = 0.5")
