"""The Burgers fluid (issue 8): equation = 1 (inviscid) and 2 (viscous), base flow U0.

    u_t + (u^2/2)_x = nu u_xx on [0, L],  u(0, t) = U0 + A sin(-omega t),  u(x, 0) = U0

References used: the exact inviscid solution by characteristics before any shock (root solve,
derived below), the Cole-Hopf travelling viscous shock, an independent statement of the
semi-discrete equations solved by scipy's Radau (implicit, unlike the DOP853 inside the FMU),
DOP853's own Butcher tableau for the step bound, and for linear advection with U0 the exact
field shifted by U0.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from scipy import integrate, optimize
from scipy.integrate._ivp import dop853_coefficients

from .fmi_helpers import DISCARD, ERROR, WARNING, Fmu, failed_initialisation, fmu_nodes
from fmus.build import FmuName
from fmus.physics import burgers, fluid
from fmus.physics.advection import (
    AdvectionParams,
    Equation,
    Upwind1,
    exact_field,
    inflow,
    interpolate,
    nodes_with_inflow,
)
from fmus.physics.burgers import BurgersMOL, godunov_flux
from fmus.physics.errors import ModelError
from orchestrator.references import models as references
FLUID = FmuName.ADVECTION_MOL
OpenFmu = Callable[..., Fmu]
NAN = float("nan")

#: Shock-free example: the first characteristics cross at x = 1.18 > L = 1 (see below).
SMOOTH = {"equation": 1, "U0": 1.0, "A": 0.5, "omega": 1.0}
#: Shocked example: a shock forms at x = 0.099, t = 2.68 s, inside [0, 1], once per period.
SHOCKED = {"equation": 1, "U0": 0.6, "A": 0.5, "omega": 1.0}


# ---------------------------------------------------------------------------------------------
# An independent statement of the exact inviscid solution and of the semi-discrete equations
# ---------------------------------------------------------------------------------------------

def boundary_value(tau: float | np.ndarray, U0: float, A: float, omega: float) -> float | np.ndarray:
    return U0 - A * np.sin(omega * tau)


def characteristic_solution(x: np.ndarray, t: float, U0: float, A: float, omega: float) -> np.ndarray:
    """Inviscid Burgers by characteristics, valid while no two characteristics have crossed.

    u is constant along the straight characteristics dx/dt = u. Those from the initial data
    u(x0, 0) = U0 fill x >= U0 t with u = U0. The one that leaves x = 0 at time tau carries
    U(tau): x = U(tau) (t - tau). The first of them (tau = 0) runs at U(0) = U0, along the edge
    of the initial-data region, so there is no fan and no gap: for 0 <= x < U0 t, u = U(tau)
    with tau the root in [0, t] of g(tau) = U(tau) (t - tau) - x (g(0) = U0 t - x > 0,
    g(t) = -x <= 0, and g is monotone as long as characteristics have not crossed).
    """
    out = np.full(np.shape(x), U0, dtype=float)
    for k, xk in enumerate(np.atleast_1d(x)):
        if xk < U0 * t:
            tau = optimize.brentq(lambda s: boundary_value(s, U0, A, omega) * (t - s) - xk, 0.0, t,
                                  xtol=1e-15)
            out[k] = boundary_value(tau, U0, A, omega)
    return out


def first_crossing(U0: float, A: float, omega: float) -> tuple[float, float]:
    """(t_s, x_s): where the boundary characteristics first cross (the first shock forms).

    x(tau, t) = U(tau) (t - tau) has dx/dtau = U'(tau) (t - tau) - U(tau), zero (neighbouring
    characteristics meet) at t = tau + U/U' where U' > 0, at x = U^2 / U'. The shock forms at the
    earliest such point; it is periodic in tau, so one period is enough.
    """
    tau = np.linspace(0.0, 2 * math.pi / omega, 400_001)
    U = boundary_value(tau, U0, A, omega)
    dU = -A * omega * np.cos(omega * tau)
    rising = dU > 0
    t_s = tau[rising] + U[rising] / dU[rising]
    k = int(np.argmin(t_s))
    return float(t_s[k]), float(U[rising][k] ** 2 / dU[rising][k])


def independent_rates(n: int, L: float, U0: float, A: float, omega: float,
                      nu: float) -> Callable[[float, np.ndarray], np.ndarray]:
    """du/dt of the states, written face by face with the Riemann problem solved case by case."""
    dx = L / (n - 1)

    def riemann(ul: float, ur: float) -> float:
        if ul > ur:                                  # shock, speed (ul + ur)/2
            return ul * ul / 2 if ul + ur > 0 else ur * ur / 2
        if ul >= 0:                                  # rarefaction moving right
            return ul * ul / 2
        if ur <= 0:                                  # rarefaction moving left
            return ur * ur / 2
        return 0.0                                   # transonic fan: u = 0 at the face

    def rhs(t: float, u: np.ndarray) -> np.ndarray:
        nodes = [U0 + A * math.sin(-omega * t), *u, u[-1]]   # ghost u_n = u_{n-1}
        du = np.empty(n - 1)
        for i in range(1, n):
            conv = riemann(nodes[i], nodes[i + 1]) - riemann(nodes[i - 1], nodes[i])
            du[i - 1] = -conv / dx + nu * (nodes[i + 1] - 2 * nodes[i] + nodes[i - 1]) / dx**2
        return du
    return rhs


def assert_fmu_holds(fmu: Fmu, states: np.ndarray, t: float, p: AdvectionParams) -> None:
    """The FMU's u_q at every node and between nodes is the physics core's reading of
    ``states`` at time t, bit for bit (the same interpolation of the same numbers)."""
    nodes = nodes_with_inflow(states, t, p)
    for x in np.concatenate([p.grid, p.grid[:-1] + 0.3 * p.dx]):
        fmu.set("q", float(x))
        assert fmu.get("u_q") == interpolate(nodes, p.dx, float(x)), x


# ---------------------------------------------------------------------------------------------
# (a) Inviscid Burgers against the exact solution by characteristics
# ---------------------------------------------------------------------------------------------

def test_shock_positions_of_the_examples() -> None:
    # The examples of docs/model.md: U0 = 1 forms its shocks beyond L = 1 (the domain stays smooth for
    # ever: each period's caustic is the same); U0 = 0.6 forms one inside, early.
    t_s, x_s = first_crossing(1.0, 0.5, 1.0)
    assert x_s > 1.15 and 4.1 < t_s < 4.3, (t_s, x_s)
    t_s, x_s = first_crossing(0.6, 0.5, 1.0)
    assert x_s < 0.11 and 2.6 < t_s < 2.8, (t_s, x_s)


def test_inviscid_mol_converges_to_the_characteristic_solution_at_first_order() -> None:
    # U0 = 1, A = 0.5, omega = 1: no shock in [0, 1] ever (previous test). At T = 3 s the
    # domain holds the characteristics that left x = 0 at tau ~ 2..3, inside the compressive
    # phase (U' > 0 for tau in (pi/2, 3 pi/2)): a steepened, not a trivial, wave.
    T = 3.0
    ns = [40, 80, 160, 320]
    dxs, errors = [], []
    for n in ns:
        p = AdvectionParams(n=n, **SMOOTH)
        states = BurgersMOL(p).propagate(p.initial_states(), 0.0, T)
        exact = characteristic_solution(p.grid, T, p.U0, p.A, p.omega)
        dxs.append(p.dx)
        errors.append(float(np.max(np.abs(nodes_with_inflow(states, T, p) - exact))))
    order = np.polyfit(np.log(dxs), np.log(errors), 1)[0]
    pairwise = np.diff(np.log(errors)) / np.diff(np.log(dxs))
    # Measured errors 2.2e-2 .. 3.1e-3, pairwise rates 0.90, 0.94, 0.97 (fit 0.94): the first-
    # order numerical viscosity u dx / 2 acts on a steepening wave whose curvature the coarse
    # grids still smear (O(dx^2) terms ~ 10 % at n = 40). The band 0.85..1.1 takes first order
    # and rejects both no convergence and second order; the finest pair must be within 0.06.
    assert 0.85 <= order <= 1.1, (errors, order)
    assert abs(pairwise[-1] - 1.0) < 0.06, pairwise
    assert errors[-1] < 5e-3
    assert np.ptp(characteristic_solution(np.linspace(0, 1, 50), T, 1.0, 0.5, 1.0)) > 0.3   # not flat


# ---------------------------------------------------------------------------------------------
# (b) Conservation
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("equation, nu", [(1, 0.0), (2, 0.03)])
def test_rates_add_up_to_the_boundary_fluxes(equation: int, nu: float) -> None:
    """dx sum(du/dt) = G(u_0, u_1) - f(u_{n-1}) - nu (u_1 - u_0)/dx at any state (mixed signs,
    so shocks, fans and left-moving faces all occur): the interior fluxes telescope."""
    p = AdvectionParams(n=15, equation=equation, nu=nu, U0=1.0)
    mol = BurgersMOL(p)
    rng = np.random.default_rng(3)
    for _ in range(20):
        nodes = rng.normal(scale=1.5, size=p.n)
        terms = mol.boundary_fluxes(nodes)
        lhs = p.dx * float(np.sum(mol.rates(nodes)))
        rhs = terms["inflow"] - terms["outflow"] + terms["viscous"]
        assert abs(lhs - rhs) <= 1e-13 * max(1.0, *map(abs, terms.values()))


@pytest.mark.slow
def test_a_run_conserves_momentum_up_to_the_boundary_fluxes() -> None:
    # The FMU's integrator over 12 macro steps of 0.5 s on the shocked viscous case (its first
    # shock forms at t = 2.68 s); the time
    # integral of the boundary fluxes by Radau at rtol 1e-12 on the independent equations with
    # the flux integral appended as a state. Measured |residual| ~1e-11 on a change of ~0.3:
    # the two solvers' own errors; 1e-9 allows 100x that.
    p = AdvectionParams(n=30, equation=2, nu=0.01, U0=0.6)
    mol = BurgersMOL(p)
    states, T = p.initial_states(), 6.0
    for k in range(12):
        states = mol.propagate(states, 0.5 * k, 0.5)
    rhs = independent_rates(p.n, p.L, p.U0, p.A, p.omega, p.nu)

    def augmented(t: float, y: np.ndarray) -> np.ndarray:
        nodes = nodes_with_inflow(y[:-1], t, p)
        flux_in = godunov_flux(nodes[0], nodes[1]) - p.nu * (nodes[1] - nodes[0]) / p.dx
        return np.append(rhs(t, y[:-1]), flux_in - nodes[-1] ** 2 / 2)

    sol = integrate.solve_ivp(augmented, (0.0, T), np.append(p.initial_states(), 0.0), method="Radau",
                              rtol=1e-12, atol=1e-13)
    change = p.dx * (np.sum(states) - np.sum(p.initial_states()))
    assert abs(change - sol.y[-1, -1]) <= 1e-9, (change, sol.y[-1, -1])
    assert abs(change) > 1e-2


# ---------------------------------------------------------------------------------------------
# (c) Against an independent solve; the FMU runs the same numbers as the physics core
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", [SMOOTH, SHOCKED, {**SHOCKED, "equation": 2, "nu": 0.01}],
                         ids=["smooth", "shocked", "viscous"])
@pytest.mark.slow
def test_propagate_matches_radau_on_the_independent_equations(case: dict[str, float]) -> None:
    # 12 steps of 0.5 s (through the first shock of the shocked case, t_s = 2.68 s). Radau at
    # rtol 1e-12 is accurate to ~1e-11 here; the DOP853 of the FMU at rtol 1e-10 to ~1e-11
    # (measured disagreement 4e-11 .. 2e-10); 1e-9 is the brief's budget.
    p = AdvectionParams(n=20, **case)
    mol = BurgersMOL(p)
    states = p.initial_states()
    for k in range(12):
        states = mol.propagate(states, 0.5 * k, 0.5)
    expected = integrate.solve_ivp(independent_rates(p.n, p.L, p.U0, p.A, p.omega, burgers.viscosity(p)),
                                   (0.0, 6.0), p.initial_states(), method="Radau", rtol=1e-12,
                                   atol=1e-13).y[:, -1]
    assert np.max(np.abs(states - expected)) <= 1e-9
    assert np.ptp(states) > 0.1


def test_internal_time_error_is_far_below_the_coupling_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    # Against the same integrator at 10x tighter tolerances: the measured internal error of
    # 100 macro steps of 0.1 s is ~1e-11 (measured); 1e-9 is 1e5 below the coupling errors we
    # measure at H = 0.1 (~1e-4 and up).
    p = AdvectionParams(n=20, **SHOCKED)
    mol = BurgersMOL(p)

    def run() -> np.ndarray:
        states = p.initial_states()
        for k in range(100):
            states = mol.propagate(states, 0.1 * k, 0.1)
        return states

    default = run()
    monkeypatch.setattr(burgers, "RTOL", burgers.RTOL / 10)
    monkeypatch.setattr(burgers, "ATOL", burgers.ATOL / 10)
    assert np.max(np.abs(default - run())) <= 1e-9


@pytest.mark.parametrize("params", [{**SHOCKED, "n": 12}, {**SHOCKED, "equation": 2, "nu": 0.02, "L": 1.3}],
                         ids=["inviscid", "viscous"])
def test_fluid_fmu_runs_the_physics_core(open_fmu: OpenFmu, params: dict[str, float]) -> None:
    fmu = open_fmu(FLUID)
    fmu.initialise(params)
    p = AdvectionParams(**params)
    mol = fluid.mol(p)
    states, impulse = p.initial_states(), 0.0
    for k in range(10):
        q = 0.37 + 0.05 * k   # crosses nodes between steps
        fmu.set("q", q)
        fmu.do_step(0.4 * k, 0.4)
        states, integral = mol.propagate_path(states, 0.4 * k, 0.4, q, 0.0, 0.0)
        impulse += p.h * integral
        for q in (0.0, 0.21, p.L):
            fmu.set("q", q)
            assert fmu.get("u_q") == interpolate(nodes_with_inflow(states, 0.4 * k + 0.4, p), p.dx, q)
        assert fmu.get("u_in") == float(inflow(0.4 * k + 0.4, p.A, p.omega, p.U0))
        assert fmu.get("impulse") == impulse
    assert_fmu_holds(fmu, states, 4.0, p)
    assert impulse > 1.0   # u ~ U0 = 0.6 for 4 s: the impulse is not trivially 0
    assert fmu.messages(ERROR) == [] and fmu.messages(WARNING) == []


@pytest.mark.slow
def test_fluid_fmu_step_matches_an_independent_solve(open_fmu: OpenFmu) -> None:
    params = {**SHOCKED, "n": 20}
    fmu = open_fmu(FLUID)
    fmu.initialise(params)
    p = AdvectionParams(**params)
    for k in range(6):
        fmu.do_step(0.75 * k, 0.75)
    expected = integrate.solve_ivp(independent_rates(p.n, p.L, p.U0, p.A, p.omega, 0.0), (0.0, 4.5),
                                   p.initial_states(), method="Radau", rtol=1e-12, atol=1e-13).y[:, -1]
    # as the physics-level comparison above: measured ~1e-10, budget 1e-9
    assert np.max(np.abs(fmu_nodes(fmu, p.n, p.L) - expected)) <= 1e-9


def test_fluid_fmu_state_round_trip_replays_bit_for_bit(open_fmu: OpenFmu) -> None:
    fmu = open_fmu(FLUID)
    fmu.initialise({**SHOCKED, "equation": 2})
    fmu.do_step(0.0, 1.0)
    state = fmu.slave.getFMUstate()
    fmu.do_step(1.0, 2.0)
    first = fmu_nodes(fmu, 20, 1.0)
    fmu.slave.setFMUstate(state)
    fmu.do_step(1.0, 2.0)
    np.testing.assert_array_equal(fmu_nodes(fmu, 20, 1.0), first)
    fmu.slave.freeFMUstate(state)


@pytest.mark.parametrize("q, q_der1, q_der2", [(0.37, 0.0, 0.0), (-0.2, 0.0, 0.0), (0.2, 0.9, -1.1)],
                         ids=["held", "clamped", "moving"])
@pytest.mark.slow
def test_field_integral_along_the_path_matches_an_independent_solve(q: float, q_der1: float,
                                                                    q_der2: float) -> None:
    # The impulse over h: J = int u(q(s), t + s) ds, here through node crossings of the moving
    # path (q from 0.2 up to 0.57 and back) and at the clamped end x = 0 (u = U(t) there). The
    # reference integrates the independent equations with J appended, by Radau at rtol 1e-12
    # through the kinks (where q(s) crosses a node) with a max_step of 1e-3 s so they cost
    # nothing visible; measured agreement ~1e-11, budget 1e-9.
    p = AdvectionParams(n=20, **SHOCKED)
    mol = BurgersMOL(p)
    start = mol.propagate(p.initial_states(), 0.0, 2.5)   # a steepened field, just before the shock
    t, H = 2.5, 1.2
    states, J = mol.propagate_path(start, t, H, q, q_der1, q_der2)
    rhs = independent_rates(p.n, p.L, p.U0, p.A, p.omega, 0.0)

    def augmented(time: float, y: np.ndarray) -> np.ndarray:
        s = time - t
        x = min(max(q + q_der1 * s + 0.5 * q_der2 * s * s, 0.0), p.L)
        nodes = np.concatenate([[p.U0 + p.A * math.sin(-p.omega * time)], y[:-1]])
        return np.append(rhs(time, y[:-1]), np.interp(x, p.grid, nodes))

    ref = integrate.solve_ivp(augmented, (t, t + H), np.append(start, 0.0), method="Radau", rtol=1e-12,
                              atol=1e-13, max_step=1e-3).y[:, -1]
    assert abs(J - ref[-1]) <= 1e-9 and np.max(np.abs(states - ref[:-1])) <= 1e-9, (J, ref[-1])
    assert J > (p.U0 - p.A) * H   # u > U0 - |A| everywhere (monotone scheme): J is not trivially small


# ---------------------------------------------------------------------------------------------
# (d) The step bound: no internal step is ever CFL-unstable, whatever H
# ---------------------------------------------------------------------------------------------

def dop853_stability(z: np.ndarray) -> np.ndarray:
    """|R(z)| of DOP853 from scipy's own tableau: R(z) = 1 + z b^T (I - z A)^-1 1."""
    stages = dop853_coefficients.N_STAGES
    A, b = dop853_coefficients.A[:stages, :stages], dop853_coefficients.B
    eye, ones = np.eye(stages), np.ones(stages)
    return np.array([abs(1 + zk * b @ np.linalg.solve(eye - zk * A, ones)) for zk in np.atleast_1d(z)])


def test_step_bound_is_inside_the_stability_region_of_dop853() -> None:
    # With 1/dt = a/(C dx) + 2 nu/(C dx^2), r = a dt/dx and d = nu dt/dx^2 satisfy r + 2 d = C.
    # The linearised operator's symbol -r (1 - e^{-i th}) - 4 d sin^2(th/2) must lie where
    # |R| <= 1, for every mix of convection and diffusion: it does up to C = 3 (the docstring's
    # claim), and we use C = 1.5.
    theta = np.linspace(0.0, 2 * math.pi, 181)

    def worst(C: float) -> float:
        return max(float(np.max(dop853_stability(-lam * C * (1 - np.exp(-1j * theta))
                                                 - 2 * (1 - lam) * C * np.sin(theta / 2) ** 2)))
                   for lam in np.linspace(0.0, 1.0, 11))

    assert worst(burgers.CFL) <= 1.0 + 1e-12
    assert worst(3.0) <= 1.0 + 1e-12
    assert worst(3.5) > 1.5           # the bound is not vacuous: beyond it DOP853 blows up


def record_dop853_steps(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float]]:
    """From now on (until ``monkeypatch.undo()``) every internal step of the Burgers fluid's
    DOP853 appends (its size, the bound it was given) to the returned list."""
    steps: list[tuple[float, float]] = []

    class Recording(integrate.DOP853):
        def _step_impl(self):   # type: ignore[no-untyped-def]
            bound, t_old = self.max_step, self.t
            result = super()._step_impl()
            steps.append((self.t - t_old, bound))
            return result

    monkeypatch.setattr(integrate, "DOP853", Recording)  # the module burgers imports it from when it steps
    return steps


def test_one_long_step_is_stable_and_matches_many_short_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    # n = 200, H = 5 s: 1000x the CFL limit dx/max|u| = 0.0045 s. The internal steps must each
    # respect the bound computed from the field at their start (recorded by wrapping DOP853).
    p = AdvectionParams(n=200, **SHOCKED)
    mol = BurgersMOL(p)
    rng = np.random.default_rng(5)
    start = p.U0 + 0.3 * rng.uniform(-1, 1, p.n - 1)       # rough: every wavenumber present
    steps = record_dop853_steps(monkeypatch)
    long = mol.propagate(start, 0.0, 5.0)
    monkeypatch.undo()
    assert steps and all(h <= bound * (1 + 1e-12) for h, bound in steps)
    assert len(steps) >= 5.0 / (burgers.CFL * p.dx / (p.U0 + p.A))
    short = start
    for k in range(500):
        short = mol.propagate(short, 0.01 * k, 0.01)
    # both runs are accurate to ~1e-11 (DOP853 at rtol 1e-10); measured 2e-12 apart
    assert np.max(np.abs(long - short)) <= 1e-9
    # monotone scheme: no new extremes (an unstable step would blow up instead)
    assert p.U0 - p.A - 1e-9 <= long.min() and long.max() <= max(start.max(), p.U0 + p.A) + 1e-9


def test_fluid_fmu_takes_one_long_step(open_fmu: OpenFmu) -> None:
    fmu = open_fmu(FLUID)
    fmu.initialise({**SHOCKED, "n": 200})
    fmu.do_step(0.0, 5.0)
    p = AdvectionParams(n=200, **SHOCKED)
    assert_fmu_holds(fmu, BurgersMOL(p).propagate_path(p.initial_states(), 0.0, 5.0, 0.5, 0.0, 0.0)[0], 5.0, p)
    assert fmu.messages(ERROR) == []


# ---------------------------------------------------------------------------------------------
# (e) Bad input
# ---------------------------------------------------------------------------------------------

BAD = [
    ({"equation": 1, "U0": 0.0}, "U0 = 0.0 must be > |A| = 0.5"),          # the paper's U0 with Burgers
    ({"equation": 2, "U0": 0.5}, "U0 = 0.5 must be > |A| = 0.5"),          # U0 = A: the flow stops
    ({"equation": 1, "U0": 0.4, "A": -0.5}, "U0 = 0.4 must be > |A| = 0.5"),
    ({"equation": 3}, "equation = 3 is unknown"),
    ({"equation": 1.5}, "equation = 1.5 is unknown"),
    ({"nu": -0.01}, "nu = -0.01 must be >= 0"),
    ({"nu": NAN}, "nu = nan"),
    ({"U0": float("inf")}, "U0 = inf"),
    ({"mu": 0.0}, "mu = 0.0 must be > 0"),
    ({"equation": 1, "U0": 0.5, "two_way": 1}, "U0 = 0.5 must be > |A| = 0.5"),   # two-way: the same rule
]
BAD_IDS = ["U0-zero", "U0-equals-A", "U0-below-negative-A", "equation-3", "equation-1.5", "nu-negative",
           "nu-nan", "U0-inf", "mu-zero", "two-way-U0-equals-A"]


@pytest.mark.parametrize("params, message", BAD, ids=BAD_IDS)
def test_bad_parameters_raise_naming_them(params: dict[str, float], message: str) -> None:
    with pytest.raises(ModelError) as info:
        AdvectionParams(**params)
    assert message in str(info.value)


@pytest.mark.parametrize("params, message", [BAD[0], BAD[5], BAD[9]], ids=[BAD_IDS[0], BAD_IDS[5], BAD_IDS[9]])
def test_bad_parameters_fail_the_fmu_initialisation(open_fmu: OpenFmu, params: dict[str, float],
                                                    message: str) -> None:
    fmu = open_fmu(FLUID, "bad")
    errors = failed_initialisation(fmu, params)
    assert len(errors) == 1 and message in errors[0] and errors[0].startswith("bad: "), fmu.logs


@pytest.mark.parametrize("overrides, message", [
    ({"equation": 1}, "U0 = 0.0 must be > |A| = 0.5"),
    ({"equation": 2, "U0": 1.0, "nu": -1.0}, "nu = -1.0"),
    ({"equation": 7, "U0": 1.0}, "equation = 7"),
])
def test_bad_parameters_in_the_reference(overrides: dict[str, float], message: str) -> None:
    with pytest.raises(ModelError, match=message.replace("|", r"\|")):
        references.solve("pde-ode", stop=1.0, overrides=overrides)


@pytest.mark.parametrize("model", ["characteristics", "travelling-wave"])
def test_models_without_burgers_reject_its_parameters(model: str) -> None:
    with pytest.raises(references.UnknownParameter, match="'equation'"):
        references.solve(model, stop=1.0, overrides={"equation": 1})
    with pytest.raises(references.UnknownParameter, match="'nu'"):
        references.solve(model, stop=1.0, overrides={"nu": 0.1})


def test_a_flow_that_reverses_at_the_inflow_stops_naming_the_time() -> None:
    # A slug of left-moving fluid (u = -0.5) next to node 1 runs into the inflow: node 1 falls
    # through 0 during the step. The time is located on the dense output (to ~1e-12 s, printed
    # to 9 digits); an independent Radau solve with an event gives the same crossing.
    p = AdvectionParams(n=20, **SHOCKED)
    start = np.full(p.n - 1, p.U0)
    start[0], start[1:5] = 0.3, -0.5
    with pytest.raises(ModelError, match=r"flow reverses at the inflow at t = ") as info:
        BurgersMOL(p).propagate(start, 1.0, 2.0)
    when = float(str(info.value).split("t = ")[1].split(" s")[0])
    event = lambda t, u: u[0]   # noqa: E731
    event.terminal = True       # type: ignore[attr-defined]
    sol = integrate.solve_ivp(independent_rates(p.n, p.L, p.U0, p.A, p.omega, 0.0), (1.0, 3.0), start,
                              method="Radau", rtol=1e-12, atol=1e-13, events=event)
    assert sol.t_events[0].size == 1 and abs(when - sol.t_events[0][0]) < 1e-7, (when, sol.t_events)
    assert 1.0 < when < 3.0
    with pytest.raises(ModelError, match="flow reverses at the inflow at t = 1 s"):
        BurgersMOL(p).propagate(np.append(-0.1, start[1:]), 1.0, 2.0)   # reversed already


def test_a_flow_reversal_inside_the_fmu_discards_the_step_naming_the_time(open_fmu: OpenFmu) -> None:
    # One-way Burgers with U0 > |A| cannot reverse (the scheme is monotone), so the reversing
    # field is put into the FMU through its own serialised state (pythonfmu's JSON): the
    # error goes to the log, the step is discarded, the state is kept, the host survives.
    fmu = open_fmu(FLUID, "fluid")
    fmu.initialise(SHOCKED)
    fmu.do_step(0.0, 1.0)
    state = fmu.slave.getFMUstate()
    saved = json.loads(fmu.slave.serializeFMUstate(state))
    fmu.slave.freeFMUstate(state)
    field = np.full(19, 0.6)
    field[0], field[1:5] = 0.3, -0.5   # as the physics-level test above
    saved["__field"] = field.tolist()
    restored = fmu.slave.deSerializeFMUstate(json.dumps(saved).encode("utf-8"))
    fmu.slave.setFMUstate(restored)
    fmu.slave.freeFMUstate(restored)
    with pytest.raises(FMICallException) as info:
        fmu.do_step(1.0, 2.0)
    assert info.value.status == DISCARD and not fmu.fatal
    errors = fmu.messages(ERROR)
    assert len(errors) == 1 and errors[0].startswith("fluid: ModelError: flow reverses at the inflow at t = 1."), errors
    fmu.set("q", 0.0)
    assert fmu.get("u_q") == float(inflow(1.0, 0.5, 1.0, 0.6))   # still at t = 1: the step was refused
    fmu.set("q", 1.0 / 19)   # node 1: the state is the one set
    assert fmu.get("u_q") == pytest.approx(0.3, abs=1e-15)


# ---------------------------------------------------------------------------------------------
# (f) Viscous Burgers
# ---------------------------------------------------------------------------------------------

def test_viscous_mol_converges_to_the_cole_hopf_travelling_shock() -> None:
    # Exact: u = s - (d/2) tanh(d (x - x0 - s t) / (4 nu)), s = (uL + uR)/2, d = uL - uR,
    # here uL = 1 (the inflow: U0 = 1, A = 0), uR = 0.5, nu = 0.01 (width 4 nu/d = 0.08 m), the
    # front from x0 = 0.3 to 0.6 at T = 0.4. The half-line's boundary data differ from the
    # profile by <= 2.8e-4 at x = 0 and the outflow gradient is 3e-4, far below the errors.
    # Measured errors 2.7e-2, 1.5e-2, 7.8e-3 (rates 0.86, 0.92: the upwind numerical viscosity
    # u dx / 2 = 0.006 .. 0.0016 is not small against nu on the coarse grid); band 0.8..1.1.
    uL, uR, nu, x0, T = 1.0, 0.5, 0.01, 0.3, 0.4
    s, d = 0.5 * (uL + uR), uL - uR

    def exact(x: np.ndarray, t: float) -> np.ndarray:
        return s - 0.5 * d * np.tanh(d * (x - x0 - s * t) / (4 * nu))

    dxs, errors = [], []
    for n in (81, 161, 321):
        p = AdvectionParams(n=n, equation=2, nu=nu, U0=uL, A=0.0)
        states = BurgersMOL(p).propagate(exact(p.grid[1:], 0.0), 0.0, T)
        dxs.append(p.dx)
        errors.append(float(np.max(np.abs(nodes_with_inflow(states, T, p) - exact(p.grid, T)))))
    order = np.polyfit(np.log(dxs), np.log(errors), 1)[0]
    assert 0.8 <= order <= 1.1 and errors[-1] < 1e-2, (errors, order)


def test_vanishing_viscosity_approaches_the_inviscid_solution() -> None:
    # Same grid (n = 80), shocked case to t = 8 s: |viscous - inviscid| falls like nu (measured
    # 1.2e-2, 2.1e-3, 2.8e-4, 2.9e-5 for nu = 1e-2 .. 1e-5: rates tending to 1 per decade).
    p = AdvectionParams(n=80, **SHOCKED)
    inviscid = BurgersMOL(p).propagate(p.initial_states(), 0.0, 8.0)
    gaps = []
    for nu in (1e-3, 1e-4, 1e-5):
        q = AdvectionParams(n=80, **{**SHOCKED, "equation": 2}, nu=nu)
        gaps.append(float(np.max(np.abs(BurgersMOL(q).propagate(q.initial_states(), 0.0, 8.0) - inviscid))))
    rates = -np.diff(np.log10(gaps))
    assert np.all((0.8 < rates) & (rates < 1.1)), gaps
    assert gaps[-1] < 1e-4
    # and equation 2 with nu = 0 is the inviscid equation
    zero = AdvectionParams(n=80, **{**SHOCKED, "equation": 2}, nu=0.0)
    assert np.max(np.abs(BurgersMOL(zero).propagate(zero.initial_states(), 0.0, 8.0) - inviscid)) < 1e-10


# ---------------------------------------------------------------------------------------------
# (g) Linear advection with the base flow U0
# ---------------------------------------------------------------------------------------------

def test_linear_advection_with_u0_is_the_field_shifted_by_u0() -> None:
    # Linear: the field with base flow U0 is the U0 = 0 field plus U0 (initial field and inflow
    # both shift by U0), and so is its exact solution.
    base, shifted = AdvectionParams(n=30), AdvectionParams(n=30, U0=0.3)
    a, b = base.initial_states(), shifted.initial_states()
    for k in range(10):
        a = Upwind1(base).propagate(a, 0.7 * k, 0.7)
        b = Upwind1(shifted).propagate(b, 0.7 * k, 0.7)
    assert np.max(np.abs(b - (a + 0.3))) < 1e-14
    np.testing.assert_allclose(exact_field(shifted.grid, 1.3, 0.5, 0.5, 1.0, 0.3),
                               exact_field(shifted.grid, 1.3, 0.5, 0.5, 1.0) + 0.3, rtol=0, atol=1e-15)
    # ... and the MOL error against the shifted exact field is the unshifted one
    err = lambda p, s: np.max(np.abs(nodes_with_inflow(s, 7.0, p) - exact_field(p.grid, 7.0, p.v, p.A, p.omega, p.U0)))   # noqa: E731
    assert abs(err(shifted, b) - err(base, a)) < 1e-14 and err(base, a) > 1e-3


@pytest.mark.parametrize("q, q_der1, q_der2", [(0.43, 0.0, 0.0), (0.0, 0.0, 0.0), (0.3, 0.8, -0.9)])
def test_linear_field_integral_with_u0_adds_u0_h(q: float, q_der1: float, q_der2: float) -> None:
    # The fluid's impulse over h, int u(q(s), t + s) ds, of the shifted field: + U0 H exactly
    # (the exact node integrals and, on a moving path, Gauss-Legendre on exact node values).
    base, shifted = AdvectionParams(n=30), AdvectionParams(n=30, U0=0.3)
    a = Upwind1(base).propagate(base.initial_states(), 0.0, 3.0)
    b = Upwind1(shifted).propagate(shifted.initial_states(), 0.0, 3.0)
    Ja = Upwind1(base).propagate_path(a, 3.0, 0.7, q, q_der1, q_der2)[1]
    Jb = Upwind1(shifted).propagate_path(b, 3.0, 0.7, q, q_der1, q_der2)[1]
    assert abs(Jb - (Ja + 0.3 * 0.7)) < 1e-13, (Ja, Jb)


def test_u0_in_the_references_is_a_shift_of_the_spring_rest_position() -> None:
    # The body feels h (u + U0) = h u + h U0: the same as q_rest + h U0 / k without U0 (the
    # body's path, hence where it reads the field, is the same). Both solved to rtol 1e-10.
    for model in ("pde-ode", "characteristics"):
        with_u0 = references.solve(model, stop=20.0, overrides={"U0": 0.3})
        moved = references.solve(model, stop=20.0, overrides={"q_rest": 0.8})
        times = np.linspace(0.0, 20.0, 201)
        assert np.max(np.abs(with_u0.sample(times)["q"] - moved.sample(times)["q"])) < 1e-8, model


def test_equation_0_with_u0_0_is_unchanged(open_fmu: OpenFmu) -> None:
    fmu = open_fmu(FLUID)
    fmu.initialise({"equation": 0, "U0": 0.0, "nu": 0.5})   # nu unused by linear advection
    p = AdvectionParams()
    assert fluid.mol(p).__class__ is Upwind1 and p.equation is Equation.LINEAR
    states = p.initial_states()
    for k in range(10):
        fmu.do_step(0.1 * k, 0.1)
        states = Upwind1(p).propagate(states, 0.1 * k, 0.1)
    assert_fmu_holds(fmu, states, 1.0, p)


# ---------------------------------------------------------------------------------------------
# The monolithic reference with Burgers
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", [SMOOTH, {**SHOCKED, "equation": 2, "nu": 0.005}], ids=["smooth", "viscous"])
def test_pde_ode_fluid_is_the_fmu_fluid(case: dict[str, float]) -> None:
    # One-way: the fluid inside the monolithic solve does not feel the body, so its nodes must
    # be the FMU propagator's (both DOP853 at rtol 1e-10 on the same rates; measured ~1e-10).
    # q_rest = 0.5 - U0 keeps the body around x = 0.5 (it reaches 1.04, briefly outside).
    sol = references.solve("pde-ode", stop=8.0, overrides={**case, "q_rest": 0.5 - case["U0"]})
    p = AdvectionParams(**case)
    states = p.initial_states()
    for k in range(8):
        states = BurgersMOL(p).propagate(states, float(k), 1.0)
        assert np.max(np.abs(sol.dense(k + 1.0)[:-2] - states)) < 1e-8, k
    assert sol.q_min > 0.1 and sol.time_outside < 2.0   # the body mostly reads the field inside
