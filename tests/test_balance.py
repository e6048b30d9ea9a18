"""The momentum balance between fluid and body (issue 8): both sides' impulse outputs, the
per-step residual the master records, and the adaptive step's second estimator.

The fluid's ``impulse`` output is int h u(q(s), s) ds along the q it was given, the body's
int h u ds over the inputs it was given; the master's ``momentum_residual`` is the difference
of their increments per step (``orchestrator.master.balance``). Checked against independent
quadrature and ODE solves, and for its order in H in co-simulation.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from .fmi_helpers import Fmu
from .test_two_way import PARAMS as TWO_WAY_PARAMS
from .test_two_way import two_way_rhs
from fmus.build import FmuName
from fmus.physics import advection, body
from orchestrator.errors import ConfigurationError
from orchestrator.master.adaptive import ErrorPer, Estimator, StepControl
from orchestrator.master.balance import balance_columns, residuals, step_residual
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.systems.ssp import SSD_FILE, check_ssp, pack_all, read_ssp
from orchestrator.systems.system import MOMENTUM_BALANCE, BuiltinSystem, Endpoint

OpenFmu = Callable[..., Fmu]


def quad_along_path(f: Callable[[float], float], pieces: list[advection.PathPiece]) -> float:
    """Adaptive quadrature piece by piece (the integrand kinks where q crosses a node)."""
    return sum(integrate.quad(f, piece.start, piece.end, epsabs=1e-14, epsrel=1e-13, limit=200)[0]
               for piece in pieces)


# --- the fluid's integral of u along its input path ----------------------------------------------

@pytest.mark.parametrize("n", [20, 200])
@pytest.mark.parametrize("q, d1, d2, H", [
    (0.43, 0.0, 0.0, 0.1),      # held
    (0.43, 0.0, 0.0, 5.0),      # held, a long step (c H up to 1000)
    (0.43, 0.3, -0.5, 0.1),     # moving, turning
    (0.43, 0.3, -0.5, 1.3),     # crossing many nodes
    (0.02, -0.3, 0.0, 0.2),     # leaving through x = 0 (clamped)
    (0.97, 0.4, 0.0, 0.3),      # leaving through x = L (clamped)
])
def test_fluid_field_integral_matches_quadrature(n: int, q: float, d1: float, d2: float, H: float) -> None:
    p = advection.AdvectionParams(n=n)
    fluid = advection.Upwind1(p)
    t = 3.7
    states = fluid.propagate(p.initial_states(), 0.0, t)
    path = advection.position_path(q, d1, d2)

    def u_on_path(s: float) -> float:
        now = fluid.propagate(states, t, s) if s > 0 else states
        return advection.interpolate(advection.nodes_with_inflow(now, t + s, p), p.dx, min(max(path(s), 0.0), p.L))

    expected = quad_along_path(u_on_path, advection.path_pieces(q, d1, d2, t, H, p))
    # Measured <= 3e-15 (exact Poisson integrals held; Gauss-Legendre on exact node values
    # moving). 1e-12 of integrals of size ~0.01..0.3 is far below any coupling error studied.
    assert abs(fluid.field_integral(states, t, H, q, d1, d2) - expected) <= 1e-12
    assert abs(expected) > 1e-3


def test_body_input_impulse_is_the_integral_of_the_polynomial() -> None:
    h, u, d1, d2, H = 1.7, 0.3, -0.8, 2.5, 0.7
    expected = integrate.quad(lambda s: h * (u + d1 * s + 0.5 * d2 * s * s), 0.0, H)[0]
    assert body.input_impulse(h, u, d1, d2, H) == pytest.approx(expected, rel=1e-14, abs=0.0)


@pytest.mark.parametrize("d1, d2", [(0.0, 0.0), (0.5, -1.2)])
def test_two_way_integral_matches_an_independent_solve(d1: float, d2: float) -> None:
    """The two-way step's J = int u(q(s)) ds against DOP853 on (u, J) from the test's own rhs."""
    p = {k: TWO_WAY_PARAMS[k] for k in ("n", "L", "v", "A", "omega", "mu", "h")}
    params = advection.AdvectionParams(**p, two_way=1)
    tw = advection.TwoWay(params)
    states, _ = tw.propagate_path(params.initial_states(), 0.0, 1.5, 0.6, 0.0, 0.0)
    q, t, H = 0.45, 1.5, 0.6
    x_of = lambda s: q + d1 * (s - t) + 0.5 * d2 * (s - t) ** 2  # noqa: E731
    rhs = two_way_rhs(**p, x_of=x_of)
    dx = p["L"] / (p["n"] - 1)

    def augmented(s: float, y: np.ndarray) -> np.ndarray:
        nodes = np.concatenate([[p["A"] * math.sin(-p["omega"] * s)], y[:-1]])
        return np.append(rhs(s, y[:-1]), advection.interpolate(nodes, dx, min(max(x_of(s), 0.0), p["L"])))

    expected = integrate.solve_ivp(augmented, (t, t + H), np.append(states, 0.0), method="DOP853",
                                   rtol=1e-13, atol=1e-15).y[:, -1]
    got_states, got_integral = tw.propagate_path(states, t, H, q, d1, d2)
    # DOP853 at rtol 1e-13 through the kinks: measured agreement ~1e-14; 1e-10 is the budget.
    assert abs(got_integral - expected[-1]) <= 1e-10
    assert np.max(np.abs(got_states - expected[:-1])) <= 1e-8


# --- the FMUs' outputs ---------------------------------------------------------------------------

def test_fmu_impulse_outputs_accumulate_and_roll_back(open_fmu: OpenFmu) -> None:
    fluid, mass = open_fmu(FmuName.ADVECTION_MOL), open_fmu(FmuName.MASS_SPRING_DAMPER, "body")
    fluid.initialise({"h": 2.0})
    mass.initialise({"h": 2.0})
    p = advection.AdvectionParams(h=2.0)
    core = advection.Upwind1(p)
    states, expected_fluid, expected_body = p.initial_states(), 0.0, 0.0
    for k, (q, d1, u, du) in enumerate([(0.5, 0.0, 0.1, 0.0), (0.55, 0.2, -0.2, 0.3), (0.3, -0.1, 0.4, -1.0)]):
        t, H = 0.4 * k, 0.4
        fluid.set("q", q)
        fluid.set("q_der1", d1)
        mass.set("u", u)
        mass.set("u_der1", du)
        expected_fluid += 2.0 * core.field_integral(states, t, H, q, d1, 0.0)
        expected_body += body.input_impulse(2.0, u, du, 0.0, H)
        states = core.propagate(states, t, H)
        state = (fluid.slave.getFMUstate(), mass.slave.getFMUstate())
        fluid.do_step(t, H)
        mass.do_step(t, H)
        assert fluid.get("impulse") == pytest.approx(expected_fluid, rel=1e-13, abs=1e-16)
        assert mass.get("impulse") == pytest.approx(expected_body, rel=1e-13, abs=1e-16)
    # a restored state restores the accumulated impulse
    fluid.slave.setFMUstate(state[0])
    mass.slave.setFMUstate(state[1])
    assert fluid.get("impulse") != pytest.approx(expected_fluid)
    assert mass.get("impulse") == pytest.approx(expected_body - body.input_impulse(2.0, 0.4, -1.0, 0.0, 0.4))


# --- the master's residual -----------------------------------------------------------------------

def test_residuals_are_the_difference_of_the_increments() -> None:
    columns = ["fluid.impulse", "body.q", "body.impulse"]
    values = np.array([[0.0, 0.5, 0.0], [1.0, 0.6, 1.5], [3.0, 0.7, 3.25]])
    np.testing.assert_allclose(residuals(MOMENTUM_BALANCE, columns, values), [0.0, 0.5, -0.25])
    cols = balance_columns(MOMENTUM_BALANCE, columns)
    assert step_residual(cols, values[1], values[2]) == pytest.approx(-0.25)
    with pytest.raises(ConfigurationError, match="body.impulse is not an output"):
        balance_columns(MOMENTUM_BALANCE, ["fluid.impulse"])


@pytest.fixture(scope="module")
def advection_msd(fmu_dir: Path):
    return BuiltinSystem.ADVECTION_MSD.build(fmu_dir)


@pytest.mark.parametrize("extrapolation, expected", [(0, 2.0), (1, 3.0)])
@pytest.mark.slow
def test_momentum_residual_per_step_falls_at_order_k_plus_2(advection_msd, extrapolation, expected) -> None:
    """Per step the two sides' inputs differ by O(H^(k+1)), integrated over H: O(H^(k+2))."""
    medians = []
    steps = (0.1, 0.05, 0.025)
    for H in steps:
        run = simulate(advection_msd, MasterOptions(step=H, extrapolation=extrapolation), stop=50.0)
        residual = run.balance_residuals()["momentum_residual"]
        late = run.recorder.times > 20.0   # past the start-up, where the history is short
        medians.append(float(np.median(np.abs(residual[late]))))
    orders = np.log2(np.array(medians[:-1]) / np.array(medians[1:]))
    # Measured orders: k = 0: 1.98, 1.99; k = 1: 2.76, 3.08 (the median step; the largest
    # steps, where q crosses a grid node or leaves [0, L] and u(q(t)) kinks, fall at order 2).
    # 0.35 below the theory's order separates k = 0 from k = 1 and allows the kinks' pull.
    assert np.all(orders >= expected - 0.35), orders
    assert np.all(orders <= expected + 0.5), orders


def test_two_way_cosimulation_residual_vanishes_with_the_step(advection_msd) -> None:
    system = advection_msd.with_parameters({Endpoint("fluid", "two_way"): 1})
    sums = []
    for H in (0.1, 0.05):
        run = simulate(system, MasterOptions(step=H), stop=20.0)
        sums.append(float(np.max(np.abs(np.cumsum(run.balance_residuals()["momentum_residual"])))))
    # The accumulated momentum mismatch of the hold is O(H) (T/H steps of O(H^2)); measured
    # ratio ~2 per halving. 1.6 allows for the start-up and the kinks.
    assert sums[0] / sums[1] >= 1.6, sums


@pytest.mark.parametrize("error_per", list(ErrorPer))
@pytest.mark.slow
def test_adaptive_balance_estimator_bounds_the_residual(advection_msd, error_per) -> None:
    residuals_max, do_steps = [], []
    for tol in (1e-3, 1e-4):
        run = simulate(advection_msd, MasterOptions(step=1.0, extrapolation=1), stop=20.0,
                       control=StepControl(tol, estimator=Estimator.BALANCE, error_per=error_per))
        residual = run.balance_residuals()["momentum_residual"]
        steps = np.concatenate([[1.0], run.adaptive.steps])
        # every accepted step keeps its residual (step) or its mean force mismatch (unit-time,
        # h = 1: in u) within the tolerance
        bound = tol * (steps[1:] if error_per is ErrorPer.UNIT_TIME else 1.0)
        assert np.all(np.abs(residual[1:]) <= bound * (1 + 1e-12))
        residuals_max.append(float(np.max(np.abs(residual))))
        do_steps.append(run.stats.do_steps)
    assert residuals_max[1] < residuals_max[0] / 3   # measured 1/5 .. 1/10 per decade of TOL
    assert do_steps[1] > do_steps[0]


def test_a_balance_refuses_different_shared_parameters(advection_msd) -> None:
    """Both sides count h u dt: a run with fluid.h != body.h is refused before any step, naming
    both values; the FMU's start value stands for an unset one."""
    options = MasterOptions(0.5)
    for sets in ({"body": 2.0}, {"fluid": 2.0}, {"fluid": 2.0, "body": 3.0}):
        system = advection_msd.with_parameters({Endpoint(c, "h"): v for c, v in sets.items()})
        with pytest.raises(ConfigurationError, match=r"body\.h = .* and fluid\.h = .* differ"):
            simulate(system, options, stop=1.0)
    same = advection_msd.with_parameters({Endpoint("fluid", "h"): 2.0, Endpoint("body", "h"): 2.0})
    assert simulate(same, options, stop=1.0).steps == 2


# --- SSP: the balance annotation -----------------------------------------------------------------

def test_packed_advection_msd_declares_the_momentum_balance(fmu_dir: Path, tmp_path: Path) -> None:
    ssps = {p.stem: p for p in pack_all(fmu_dir, tmp_path)}
    assert read_ssp(ssps["advection-msd"]).balances == (MOMENTUM_BALANCE,)
    assert read_ssp(ssps["wave-msd"]).balances == ()


@pytest.mark.parametrize("old, new, named", [
    ('given="fluid.impulse"', 'given="fluid.impulsx"', ["fluid.impulsx", "not a Real output"]),
    ('received="body.impulse"', 'received="bodyx.impulse"', ["no component 'bodyx'"]),
    ('received="body.impulse" ', '', ["missing: received"]),
    ('given="fluid.impulse"', 'given="fluid"', ["'fluid' is not of the form component.variable"]),
    ('shared="h"', 'shared="h v"', ["shared 'v' is not a parameter of body"]),
])
def test_a_bad_balance_is_reported_naming_it(fmu_dir: Path, tmp_path: Path, old: str, new: str,
                                             named: list[str]) -> None:
    source = {p.stem: p for p in pack_all(fmu_dir, tmp_path)}["advection-msd"]
    with zipfile.ZipFile(source) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    text = members[SSD_FILE].decode()
    assert old in text
    members[SSD_FILE] = text.replace(old, new, 1).encode()
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(bad, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    problems = [str(p) for p in check_ssp(bad).problems if not p.warning]
    assert len(problems) == 1 and all(n in problems[0] for n in named), problems
    assert "Balance 'momentum_residual'" in problems[0] or "Balance ''" in problems[0]
    with pytest.raises(ConfigurationError):
        read_ssp(bad)
