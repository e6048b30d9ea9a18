"""Tests of the plain-numpy physics core (fmus/physics), each against an independent reference.

References used: the exact characteristic solution of the advection PDE, scipy's DOP853 on the
semi-discrete ODEs, scipy's Poisson probabilities and incomplete gamma function, the closed-form solution of the linear oscillator derived below, scipy's
Radau (an implicit method, unlike the DOP853 inside BodyPropagator) on the drag equation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats
from scipy.integrate import solve_ivp

from fmus.physics import advection, body
from fmus.physics.advection import (
    AdvectionParams,
    Outside,
    Upwind1,
    clamp_position,
    exact_field,
    interpolate,
    interpolate_cubic,
    nodes_with_inflow,
)
from fmus.physics.body import BodyParams, BodyPropagator
from fmus.physics.errors import ModelError
from fmus.physics.wave import WaveParams, travelling_wave

NAN, INF = float("nan"), float("inf")


# ---------------------------------------------------------------------------------------------
# Advection MOL
# ---------------------------------------------------------------------------------------------

def mol_max_error(n: int, t_end: float = 10.0, H: float = 1.0) -> tuple[float, float]:
    """(dx, max over the grid nodes of |MOL - exact|) at t_end, stepping with the exact propagator."""
    p = AdvectionParams(n=n)
    scheme = Upwind1(p)
    states = p.initial_states()
    steps = round(t_end / H)
    for k in range(steps):
        states = scheme.propagate(states, k * H, H)
    nodes = nodes_with_inflow(states, steps * H, p)
    exact = exact_field(p.grid, steps * H, p.v, p.A, p.omega)
    return p.dx, float(np.max(np.abs(nodes - exact)))


def test_mol_error_falls_at_first_order_in_dx() -> None:
    # t = 10: the front (x = v t = 5) left the domain at t = 2, and the start-up transient has
    # decayed (Poisson weights of mean c t >= 95 at lags <= 19), so what is left is the
    # periodic discretisation error of upwind-1. Its leading term (expand r^i, r = 1/(1 + i eps),
    # eps = omega dx / v) is an amplitude loss A x omega^2 dx / (2 v^2), largest at x = L, so
    # max error ~ C dx with C = A L omega^2 / (2 v^2) = 1 for the paper's values; the next
    # term is O(dx^2) (a phase error), about 5 % of the first at n = 20.
    ns = [20, 40, 80, 160, 320]
    dx, err = np.array([mol_max_error(n) for n in ns]).T
    order, _ = np.polyfit(np.log(dx), np.log(err), 1)
    pairwise = np.diff(np.log(err)) / np.diff(np.log(dx))
    # Band: the O(dx^2) term bends the fit by ~dx/2 at the coarse end (measured 0.985).
    assert 0.9 <= order <= 1.1, f"fitted order {order:.3f}, errors {err}"
    # The finest pair is deep in the asymptotic range: its rate is 1 to within ~dx.
    assert abs(pairwise[-1] - 1.0) < 0.02, f"pairwise rates {pairwise}"
    # The constant, not only the slope: C = A L omega^2 / (2 v^2) = 1; finite-dx terms make
    # the measured err/dx approach it from below (0.94 at n = 20, 0.99 at n = 320).
    p = AdvectionParams()
    C = p.A * p.L * p.omega**2 / (2 * p.v**2)
    assert np.all((0.9 * C < err / dx) & (err / dx < 1.02 * C)), err / dx


def test_one_long_step_equals_many_short_steps() -> None:
    # The propagator is exact, so the step size must not matter (up to rounding, ~1e-15).
    p = AdvectionParams(n=40)
    scheme = Upwind1(p)
    one = scheme.propagate(p.initial_states(), 0.0, 10.0)
    many = p.initial_states()
    for k in range(100):
        many = scheme.propagate(many, k * 0.1, 0.1)
    assert np.max(np.abs(one - many)) < 1e-12


@pytest.mark.parametrize("n", [2, 20, 2000])
@pytest.mark.parametrize("H", [0.001, 0.1, 5.0])
@pytest.mark.slow
def test_exact_propagator_matches_dop853_on_the_semi_discrete_odes(n: int, H: float) -> None:
    # Independent solve of the same ODEs du/dt = rates(nodes_with_inflow(u, t)) from a
    # non-trivial state (smooth + random, so every Poisson diagonal of exp(M H) matters) at
    # t0 = 0.3 (so the phase of the forced part matters). DOP853 at rtol = atol = 1e-12 is
    # accurate to ~1e-11 here (measured); 1e-8 leaves three orders of margin either way.
    p = AdvectionParams(n=n)
    scheme = Upwind1(p)
    rng = np.random.default_rng(n)
    t0 = 0.3
    start = 0.5 * np.sin(3.0 * p.grid[1:]) + 0.1 * rng.standard_normal(n - 1)
    sol = solve_ivp(lambda t, y: scheme.rates(nodes_with_inflow(y, t, p)), (t0, t0 + H), start,
                    method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    exact = scheme.propagate(start, t0, H)
    assert np.max(np.abs(exact - sol.y[:, -1])) < 1e-8


def test_rates_are_the_upwind_stencil() -> None:
    p = AdvectionParams(n=5, L=2.0, v=0.8)
    nodes = np.array([1.0, 3.0, 2.0, 2.0, -1.0])
    c = p.v / p.dx
    expected = [-c * (3 - 1), -c * (2 - 3), -c * (2 - 2), -c * (-1 - 2)]
    np.testing.assert_allclose(Upwind1(p).rates(nodes), expected, rtol=1e-15)


def test_nodes_with_inflow_prepends_the_boundary_value() -> None:
    p = AdvectionParams(n=4, A=0.7, omega=2.0)
    nodes = nodes_with_inflow(np.array([1.0, 2.0, 3.0]), 0.4, p)
    assert nodes[0] == 0.7 * math.sin(-2.0 * 0.4)
    assert list(nodes[1:]) == [1.0, 2.0, 3.0]


def test_many_steps_stay_on_the_periodic_solution() -> None:
    # After the start-up transient (gone by t = 10: Poisson weights of mean c t >= 95 at lags
    # <= 19) the exact semi-discrete field is the particular solution u_p(t) = Re(z e^{i omega t}).
    # 20,000 steps of H = 0.01 (the default run) must stay on it to rounding: each step adds
    # ~1e-16, and exp(M H) forgets it within the ~2 s a disturbance takes to leave the grid
    # (~200 steps), so ~4e-14 at most; 1e-13 leaves a factor 2. A step that mixed the times
    # t + H and (k + 1) H (different floats) drifted by ulp(t): 8e-13 at t = 200.
    p = AdvectionParams()
    scheme = Upwind1(p)
    states, H = p.initial_states(), 0.01
    worst = 0.0
    for k in range(20_000):
        states = scheme.propagate(states, k * H, H)
        t = (k + 1) * H
        if t >= 10.0 and k % 100 == 99:
            worst = max(worst, float(np.max(np.abs(states - scheme.particular(t)))))
    assert worst < 1e-13, worst


EPS = np.finfo(float).eps
#: Poisson means c H over the cases the fluid meets: tiny steps, the default n = 20 at H = 0.01
#: (a = 0.095), n = 200, 2000 at small and large H (a up to 5000).
POISSON_MEANS = [1e-9, 1e-3, 0.095, 0.5, 1.0, 9.5, 100.0, 999.5, 2000.0, 5000.0]


def exponent_scale(a: float, k: np.ndarray) -> np.ndarray:
    """1 + the magnitudes of the terms of the weights' exponent k log a - a - log k!: each is
    rounded to within an ulp or so (lgamma to a few), so the exponent's absolute error, and
    hence the weight's relative error, is a small multiple of EPS times this."""
    return 1.0 + np.abs(k * math.log(a)) + a + special.gammaln(k + 1.0)


@pytest.mark.parametrize("a", POISSON_MEANS)
@pytest.mark.parametrize("k_max", [19, 199, 1999])
def test_poisson_weights_match_scipy_stats(a: float, k_max: int) -> None:
    # scipy.stats.poisson.pmf is an independent implementation (not exp of a log-difference).
    k = np.arange(k_max + 1)
    ours, reference = advection.poisson_weights(a, k), stats.poisson.pmf(k, a)
    normal = reference > 1e-290   # below, subnormal numbers carry fewer digits
    # Measured up to 1.9 EPS * exponent_scale; 4 leaves room for another libm's lgamma.
    bound = 4.0 * EPS * exponent_scale(a, k)
    assert np.all(np.abs(ours - reference)[normal] <= bound[normal] * reference[normal])
    assert np.all(ours[~normal] < 1e-280)


@pytest.mark.parametrize("a", POISSON_MEANS)
@pytest.mark.parametrize("k_max", [1, 19, 199, 1999])
def test_poisson_tail_matches_scipy_gammainc(a: float, k_max: int) -> None:
    # P(k, a) summed from the weights (each with the relative error above) against scipy's
    # regularised lower incomplete gamma function (series, continued fraction, asymptotics).
    ours = advection.poisson_tail(a, k_max)
    reference = special.gammainc(np.arange(1, k_max + 1, dtype=float), a)
    top = max(k_max, a) + 40.0 * math.sqrt(a) + 40.0   # the largest weight index summed
    # A sum of weights each within 4 EPS * exponent_scale (at most its value at ``top``):
    # measured up to 0.8 of 2 EPS * that; 4 leaves the same room as above.
    bound = 4.0 * EPS * float(exponent_scale(a, np.array([top]))[0])
    normal = reference > 1e-290
    assert np.all(np.abs(ours - reference)[normal] <= bound * reference[normal])
    assert np.all(ours[~normal] < 1e-280)


@pytest.mark.parametrize("n", [2, 20, 65, 66])
@pytest.mark.parametrize("H", [0.01, 3.0, 100.0])
def test_dense_and_toeplitz_exponentials_agree(n: int, H: float) -> None:
    # E = exp(M H) as a dense matrix (up to DENSE_LIMIT states) and as the convolution of its
    # diagonals are the same sums in another order: they agree to rounding (~1e-16 of the
    # largest term; 1e-14 leaves a factor 100).
    p = AdvectionParams(n=n)
    scheme = Upwind1(p)
    first, weights = scheme.poisson_band(scheme.c * H, n - 2)
    x = np.random.default_rng(n).standard_normal(n - 1)
    toeplitz = advection.Exponential(n - 1, first, weights)
    dense = toeplitz.densified()
    np.testing.assert_allclose(dense.apply(x), toeplitz.apply(x), rtol=0, atol=1e-14)
    # The steps use the dense E up to DENSE_LIMIT states:
    assert (scheme.operator(H).exponential.dense is not None) == (n - 1 <= advection.Exponential.DENSE_LIMIT)


@pytest.mark.parametrize("U0", [0.0, 0.8])
@pytest.mark.parametrize("omega", [1.0, 0.0])
def test_held_field_integral_at_the_inflow_is_the_inflows_integral(U0: float, omega: float) -> None:
    # At q = 0 the field is the inflow U(t) = U0 + A sin(-omega t), whatever the states:
    # int_0^H U(t + s) ds = U0 H + A (cos(omega (t + H)) - cos(omega t)) / omega (U0 H at
    # omega = 0), to rounding.
    p = AdvectionParams(n=20, U0=U0, omega=omega, A=0.5)
    states = np.random.default_rng(3).standard_normal(19)
    t, H = 2.3, 0.7
    expected = U0 * H + (0.0 if omega == 0.0 else p.A * (math.cos(omega * (t + H)) - math.cos(omega * t)) / omega)
    assert Upwind1(p).field_integral(states, t, H, 0.0, 0.0, 0.0) == pytest.approx(expected, rel=1e-14, abs=1e-15)


# ---------------------------------------------------------------------------------------------
# Body
# ---------------------------------------------------------------------------------------------

def oscillator_closed_form(q0: float, v0: float, u: float, t: float, p: BodyParams) -> tuple[float, float]:
    """Exact (q, q') at t of M q'' = -k (q - q_rest) - b q' + h u (u constant, gamma = 0).

    With y = q - q_eq, q_eq = q_rest + h u / k: y'' + 2 alpha y' + w0^2 y = 0, alpha = b / 2M,
    w0^2 = k / M. Underdamped (w0 > alpha), wd = sqrt(w0^2 - alpha^2):
        y = e^{-alpha t} (y0 cos wd t + (v0 + alpha y0) / wd sin wd t)
        y' = e^{-alpha t} (v0 cos wd t - (alpha (v0 + alpha y0) / wd + wd y0) sin wd t)
    (m = k = b = 1: alpha = 1/2, wd = sqrt(3)/2). Overdamped: y = C1 e^{r1 t} + C2 e^{r2 t},
    r = -alpha +- sqrt(alpha^2 - w0^2), C1 = (v0 - r2 y0) / (r1 - r2), C2 = y0 - C1.
    """
    M = p.m + p.m_a
    q_eq = p.q_rest + p.h * u / p.k
    y0 = q0 - q_eq
    alpha = p.b / (2 * M)
    disc = p.k / M - alpha**2
    if disc > 0:
        wd = math.sqrt(disc)
        c2 = (v0 + alpha * y0) / wd
        decay = math.exp(-alpha * t)
        y = decay * (y0 * math.cos(wd * t) + c2 * math.sin(wd * t))
        ydot = decay * (v0 * math.cos(wd * t) - (alpha * c2 + wd * y0) * math.sin(wd * t))
    elif disc < 0:
        root = math.sqrt(-disc)
        r1, r2 = -alpha + root, -alpha - root
        c1 = (v0 - r2 * y0) / (r1 - r2)
        c2 = y0 - c1
        y = c1 * math.exp(r1 * t) + c2 * math.exp(r2 * t)
        ydot = c1 * r1 * math.exp(r1 * t) + c2 * r2 * math.exp(r2 * t)
    else:  # pragma: no cover - not used
        raise NotImplementedError("critically damped")
    return q_eq + y, ydot


LINEAR_BODIES = {
    "paper": BodyParams(),                                 # m = k = b = h = 1: underdamped
    "added-mass": BodyParams(m_a=1.0),                     # inertia m + m_a = 2 on the linear path
    "overdamped": BodyParams(b=3.0, k=2.0, h=0.5, q_rest=0.2),
}


@pytest.mark.parametrize("body_name", list(LINEAR_BODIES))
@pytest.mark.parametrize("H", [0.001, 1.0, 5.0])
@pytest.mark.parametrize("q0, v0, u", [(0.5, 0.0, 0.0), (0.5, 0.0, 0.3), (0.8, -0.3, -0.45)])
def test_linear_body_matches_closed_form(body_name: str, H: float, q0: float, v0: float, u: float) -> None:
    # The linear step is a 4x4 matrix exponential: error a few ulp times ||A H|| <= ~10, and
    # ten composed steps (t up to 50) keep it ~1e-14; 1e-10 is far above rounding and far
    # below any modelling mistake (a wrong inertia or sign is O(0.1)).
    p = LINEAR_BODIES[body_name]
    prop = BodyPropagator(p)
    q, v = prop.advance(q0, v0, u, H)
    q_ref, v_ref = oscillator_closed_form(q0, v0, u, H, p)
    assert abs(q - q_ref) < 1e-10 and abs(v - v_ref) < 1e-10
    q, v = q0, v0
    for _ in range(10):
        q, v = prop.advance(q, v, u, H)
    q_ref, v_ref = oscillator_closed_form(q0, v0, u, 10 * H, p)
    assert abs(q - q_ref) < 1e-10 and abs(v - v_ref) < 1e-10


def test_body_at_rest_at_equilibrium_stays_there() -> None:
    # q0 = q_rest = 0.5, u = 0: the paper's start is an equilibrium (design note 1).
    q, v = BodyPropagator(BodyParams()).advance(0.5, 0.0, 0.0, 3.0)
    assert abs(q - 0.5) < 1e-15 and abs(v) < 1e-15


@pytest.mark.parametrize("H", [0.001, 1.0, 5.0])
@pytest.mark.parametrize("q0, v0, u", [(0.5, 0.0, 0.4), (0.2, 1.5, -0.3)])
def test_drag_body_matches_radau(H: float, q0: float, v0: float, u: float) -> None:
    # Underwater body (m_a = 1, gamma = 0.2): BodyPropagator uses DOP853 at rtol 1e-12; the
    # reference is Radau (implicit, a different family) at rtol 1e-12, atol 1e-14. Measured
    # disagreement <= 3e-13; 1e-8 is the accuracy the physics promises (docstring of body.py).
    p = BodyParams(m_a=1.0, gamma=0.2)
    M = p.m + p.m_a

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        return [y[1], float(body.acceleration(y[0], y[1], u, p))]

    def jac(_t: float, y: np.ndarray) -> list[list[float]]:
        return [[0.0, 1.0], [-p.k / M, -(p.b + 2 * p.gamma * abs(y[1])) / M]]

    sol = solve_ivp(rhs, (0.0, H), (q0, v0), method="Radau", jac=jac, rtol=1e-12, atol=1e-14)
    assert sol.success, sol.message
    q, v = BodyPropagator(p).advance(q0, v0, u, H)
    assert abs(q - sol.y[0, -1]) < 1e-8 and abs(v - sol.y[1, -1]) < 1e-8
    # The drag matters at this size: the same body without drag lands elsewhere (> 1e-4),
    # so the comparison above could not pass with gamma ignored (except over the tiny step).
    if H >= 1.0:
        q_lin, _ = BodyPropagator(BodyParams(m_a=1.0)).advance(q0, v0, u, H)
        assert abs(q_lin - q) > 1e-4


@pytest.mark.parametrize("params", [BodyParams(), BodyParams(m_a=1.0, gamma=0.2)], ids=["linear", "drag"])
@pytest.mark.parametrize("H", [0.01, 1.0, 5.0])
@pytest.mark.slow
def test_body_with_an_in_step_polynomial_matches_radau(params: BodyParams, H: float) -> None:
    # u(s) = u + u1 s + u2 s^2 / 2 inside the step: the exact propagator (linear, Van Loan's
    # block exponential) or DOP853 (drag) against Radau at rtol 1e-12 on the same equation;
    # 1e-8 is the accuracy the physics promises.
    u, u1, u2 = 0.2, -0.3, 0.15

    def rhs(s: float, y: np.ndarray) -> list[float]:
        return [y[1], float(body.acceleration(y[0], y[1], u + u1 * s + 0.5 * u2 * s * s, params))]

    sol = solve_ivp(rhs, (0.0, H), (0.4, 0.1), method="Radau", rtol=1e-12, atol=1e-14)
    q, v = BodyPropagator(params).advance(0.4, 0.1, u, H, u1, u2)
    assert abs(q - sol.y[0, -1]) < 1e-8 and abs(v - sol.y[1, -1]) < 1e-8
    held = BodyPropagator(params).advance(0.4, 0.1, u, H)
    assert abs(held[0] - q) > 1e-7 * H  # the polynomial changed the answer


def test_acceleration_formula() -> None:
    p = BodyParams(m=2.0, k=3.0, b=0.5, h=1.5, q_rest=0.1, m_a=0.5, gamma=0.2)
    q, qdot, u = 0.7, -1.2, 0.3
    force = -3.0 * (0.7 - 0.1) - 0.5 * (-1.2) + 1.5 * 0.3 - 0.2 * (-1.2) * 1.2
    assert body.acceleration(q, qdot, u, p) == pytest.approx(force / 2.5, rel=1e-15)


# ---------------------------------------------------------------------------------------------
# Travelling wave
# ---------------------------------------------------------------------------------------------

def test_travelling_wave_formula_and_broadcasting() -> None:
    p = WaveParams(A=0.3, omega=1.7, kappa=0.9)
    q = np.linspace(-0.5, 1.5, 7)[:, None]
    t = np.linspace(0.0, 20.0, 5)[None, :]
    np.testing.assert_allclose(travelling_wave(q, t, p), 0.3 * np.sin(0.9 * q - 1.7 * t), rtol=0, atol=1e-15)
    assert travelling_wave(0.25, 2.0, WaveParams()) == pytest.approx(0.5 * math.sin(0.25 - 2.0), abs=1e-16)


def test_travelling_wave_with_kappa_omega_over_v_is_the_exact_advection_field() -> None:
    # Independent cross-check of two modules (design note 1): U(t - x/v) = A sin(omega x / v -
    # omega t) once the wave has arrived (t >= x / v); before that the exact field is 0.
    a = AdvectionParams()
    w = WaveParams(A=a.A, omega=a.omega, kappa=a.omega / a.v)
    x = a.grid
    for t in (2.0, 7.3, 31.0):
        np.testing.assert_allclose(exact_field(x, t, a.v, a.A, a.omega), travelling_wave(x, t, w),
                                   rtol=0, atol=1e-13)
    early = exact_field(x, 0.5, a.v, a.A, a.omega)
    assert np.all(early[x > 0.5 * a.v] == 0.0) and np.any(early[x < 0.5 * a.v] != 0.0)


# ---------------------------------------------------------------------------------------------
# Parameter validation
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, named", [
    ({"n": 1}, "n = 1"),
    ({"n": 0}, "n = 0"),
    ({"n": 2.5}, "n = 2.5"),
    ({"L": 0.0}, "L = 0.0"),
    ({"L": -1.0}, "L = -1.0"),
    ({"v": 0.0}, "v = 0.0"),
    ({"v": -1.0}, "v = -1.0"),
    ({"v": NAN}, "v = nan"),
    ({"L": INF}, "L = inf"),
    ({"A": NAN}, "A = nan"),
    ({"A": -INF}, "A = -inf"),
    ({"omega": NAN}, "omega = nan"),
    ({"scheme": 7}, "scheme = 7"),
    ({"scheme": 0}, "scheme = 0"),
    ({"scheme": NAN}, "scheme = nan"),
    ({"outside": 2}, "outside = 2"),
])
def test_advection_params_reject_bad_values_naming_them(kwargs: dict[str, float], named: str) -> None:
    with pytest.raises(ModelError) as info:
        AdvectionParams(**kwargs)
    assert named in str(info.value)


@pytest.mark.parametrize("kwargs, named", [
    ({"n": NAN}, "n = nan"),
    ({"n": INF}, "n = inf"),
    ({"scheme": INF}, "scheme = inf"),
    ({"outside": INF}, "outside = inf"),
])
def test_advection_params_reject_non_finite_integers_naming_them(kwargs: dict[str, float], named: str) -> None:
    with pytest.raises(ModelError) as info:
        AdvectionParams(**kwargs)
    assert named in str(info.value)


@pytest.mark.parametrize("kwargs", [{"scheme": 1.5}, {"outside": 0.7}])
def test_advection_params_reject_non_integer_codes(kwargs: dict[str, float]) -> None:
    with pytest.raises(ModelError):
        AdvectionParams(**kwargs)


def test_advection_params_accept_good_values() -> None:
    p = AdvectionParams(n=2, L=3.0, v=2.0, scheme=1, outside=1)
    assert p.n == 2 and p.dx == 3.0 and p.scheme is advection.Scheme.UPWIND1
    assert p.outside is Outside.ERROR
    assert list(p.grid) == [0.0, 3.0] and list(p.initial_states()) == [0.0]


@pytest.mark.parametrize("kwargs, named", [
    ({"m": 0.0, "m_a": 0.0}, "m + m_a = 0.0 + 0.0"),
    ({"m": 1.0, "m_a": -1.0}, "m + m_a = 1.0 + -1.0"),
    ({"m": -2.0, "m_a": 1.0}, "m + m_a = -2.0 + 1.0"),
    ({"m": NAN}, "m = nan"),
    ({"k": INF}, "k = inf"),
    ({"b": NAN}, "b = nan"),
    ({"h": -INF}, "h = -inf"),
    ({"q_rest": NAN}, "q_rest = nan"),
    ({"m_a": NAN}, "m_a = nan"),
    ({"gamma": INF}, "gamma = inf"),
])
def test_body_params_reject_bad_values_naming_them(kwargs: dict[str, float], named: str) -> None:
    with pytest.raises(ModelError) as info:
        BodyParams(**kwargs)
    assert named in str(info.value)


def test_body_params_accept_zero_mass_with_added_mass() -> None:
    assert BodyParams(m=0.0, m_a=1.0).inertia == 1.0


@pytest.mark.parametrize("kwargs, named", [
    ({"A": NAN}, "A = nan"), ({"omega": INF}, "omega = inf"), ({"kappa": NAN}, "kappa = nan"),
])
def test_wave_params_reject_non_finite_values_naming_them(kwargs: dict[str, float], named: str) -> None:
    with pytest.raises(ModelError) as info:
        WaveParams(**kwargs)
    assert named in str(info.value)


# ---------------------------------------------------------------------------------------------
# Reading the field: clamp and interpolate
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("rule", list(Outside))
@pytest.mark.parametrize("q", [0.0, 0.37, 1.0])
def test_clamp_position_inside_is_identity(rule: Outside, q: float) -> None:
    assert clamp_position(q, 1.0, rule) == (q, False)


@pytest.mark.parametrize("q, where", [(-0.2, 0.0), (2.5, 2.0), (2.0 + 1e-12, 2.0), (1e9, 2.0), (-1e-12, 0.0)])
def test_clamp_position_clamps_outside(q: float, where: float) -> None:
    assert clamp_position(q, 2.0, Outside.CLAMP) == (where, True)


@pytest.mark.parametrize("q", [-0.2, 1.5, 1.0 + 1e-12])
def test_clamp_position_error_rule_raises_naming_q(q: float) -> None:
    with pytest.raises(ModelError) as info:
        clamp_position(q, 1.0, Outside.ERROR)
    assert f"q = {q!r}" in str(info.value)


@pytest.mark.parametrize("rule", list(Outside))
@pytest.mark.parametrize("q", [NAN, INF, -INF])
def test_clamp_position_rejects_non_finite_q(rule: Outside, q: float) -> None:
    with pytest.raises(ModelError) as info:
        clamp_position(q, 1.0, rule)
    assert f"q = {q!r}" in str(info.value)


@pytest.mark.parametrize("n, L", [(2, 1.0), (20, 1.0), (7, 2.5)])
def test_interpolate_reproduces_a_linear_field(n: int, L: float) -> None:
    # Linear interpolation is exact for a linear field: only rounding (~1e-15) remains.
    p = AdvectionParams(n=n, L=L)
    nodes = 0.3 - 1.7 * p.grid
    xs = np.concatenate([[0.0, L], p.grid, np.random.default_rng(0).uniform(0.0, L, 50)])
    for x in xs:
        assert abs(interpolate(nodes, p.dx, float(x)) - (0.3 - 1.7 * x)) < 1e-14


def test_interpolate_is_piecewise_linear_not_smoothing() -> None:
    # A kinked field: at the midpoint between nodes i, i+1 the value is their mean, and at a
    # node it is the node value (a spline or a wider stencil would not give these).
    p = AdvectionParams(n=5)
    nodes = np.array([0.0, 1.0, -1.0, 4.0, 2.0])
    assert interpolate(nodes, p.dx, 0.375) == pytest.approx(0.0, abs=1e-15)    # mid of 1, -1
    assert interpolate(nodes, p.dx, 0.625) == pytest.approx(1.5, abs=1e-15)    # mid of -1, 4
    assert interpolate(nodes, p.dx, 0.5) == pytest.approx(-1.0, abs=1e-15)
    assert interpolate(nodes, p.dx, 1.0) == pytest.approx(2.0, abs=1e-15)


@pytest.mark.parametrize("n", [4, 5, 21])
def test_cubic_interpolation_is_exact_for_cubics_and_hits_the_nodes(n: int) -> None:
    p = AdvectionParams(n=n, L=2.0)
    cubic = lambda x: 0.3 - 1.7 * x + 0.8 * x**2 - 0.45 * x**3  # noqa: E731
    nodes = cubic(p.grid)
    for x in np.linspace(0.0, 2.0, 97):  # every cell, the ends' shifted stencils included
        assert interpolate_cubic(nodes, p.dx, float(x)) == pytest.approx(cubic(x), abs=1e-12)
    rough = np.random.default_rng(3).normal(size=n)
    for i, x in enumerate(p.grid):
        assert interpolate_cubic(rough, p.dx, float(x)) == pytest.approx(rough[i], abs=1e-12)


def test_cubic_interpolation_converges_at_order_4_and_has_no_grid_kinks() -> None:
    # u = sin(3x) on [0, 1]: the max error over x falls 16x per halving of dx (measured orders
    # 3.99, 4.00; theory dx^4), and the slope of u(x) jumps at a node by O(dx^3) only (measured
    # 0.013, 0.0017, 0.00021 at n = 11, 21, 41) against O(dx) for linear interpolation (0.89,
    # 0.45, 0.22): at least 30x less is asserted, 67x..1060x measured
    errors, jumps, linear_jumps = [], [], []
    for n in (11, 21, 41):
        p = AdvectionParams(n=n)
        nodes = np.sin(3 * p.grid)
        xs = np.linspace(0.0, 1.0, 2001)
        errors.append(max(abs(interpolate_cubic(nodes, p.dx, float(x)) - math.sin(3 * x)) for x in xs))
        e = 1e-7
        node = p.grid[n // 2]
        slope = lambda f, x: (f(nodes, p.dx, x + e) - f(nodes, p.dx, x)) / e  # noqa: E731
        jumps.append(abs(slope(interpolate_cubic, node) - slope(interpolate_cubic, node - e)))
        linear_jumps.append(abs(slope(interpolate, node) - slope(interpolate, node - e)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.7) & (orders < 4.5)), orders
    assert all(j < lj / 30 for j, lj in zip(jumps, linear_jumps)), (jumps, linear_jumps)


def test_a_moving_q_crosses_the_nodes_numpy_roots_find_on_its_path():
    """``path_pieces`` cuts a step where q(s) = q + q1 s + q2 s^2/2 meets a grid node; its
    crossings come from the nodes within the path's range only. Reference: numpy.roots of the
    quadratic for every node of the grid, the real roots in (0, H). Paths with a root within
    1e-9 H of 0 or H, or a double root (tangent to a node), are left out: there the rounding of
    either side decides. Tolerance 1e-12 s: both solve the same quadratic in doubles (H <= 1)."""
    rng = np.random.default_rng(11)
    p = AdvectionParams()
    checked = 0
    for _ in range(600):
        q, q1, q2 = rng.uniform(0.0, 1.0), rng.uniform(-3.0, 3.0), rng.choice([0.0, rng.uniform(-40.0, 40.0)])
        H = float(rng.choice([0.01, 0.1, 0.5, 1.0]))
        expected, degenerate = [], False
        for node in p.grid:
            coefficients = [0.5 * q2, q1, q - node] if q2 else [q1, q - node]
            for root in np.roots(coefficients):
                if abs(root.imag) > 1e-12 * max(1.0, abs(root.real)):
                    continue
                s = root.real
                degenerate = degenerate or min(abs(s), abs(s - H)) < 1e-9 * H or (q2 != 0.0 and abs(q1 * q1 - 2 * q2 * (q - node)) < 1e-9)
                if 0.0 < s < H:
                    expected.append(s)
        if degenerate:
            continue
        found = sorted(piece.start for piece in advection.path_pieces(q, q1, q2, 0.0, H, p))[1:]
        assert found == pytest.approx(sorted(expected), abs=1e-12), (q, q1, q2, H)
        checked += 1
    assert checked > 500
