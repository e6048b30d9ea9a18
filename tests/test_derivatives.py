"""The output derivatives' physics (fmus/physics) against finite differences of exact solutions.

Every function here gives time derivatives at an instant; each is compared with a fourth-order
central difference of an independent, exact-to-rounding solution of the same model at five
times t0 + j delta, j = -2..2:

    f'(t0)  ~ (f_-2 - 8 f_-1 + 8 f_1 - f_2) / (12 delta),          error delta^4 |f^(5)| / 30
    f''(t0) ~ (-f_-2 + 16 f_-1 - 30 f_0 + 16 f_1 - f_2) / (12 delta^2), error delta^4 |f^(6)| / 90

plus rounding: about (18/12) e / delta and (64/12) e / delta^2 for an error e of each value.
Each test states its bound on f^(5), f^(6) and e and the tolerance it gives.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.physics.advection import AdvectionParams, TwoWay, Upwind1, inflow, inflow_derivative, nodes_with_inflow
from fmus.physics.body import BodyParams, BodyPropagator, motion_derivatives
from fmus.physics.burgers import BurgersMOL
from fmus.physics.errors import ModelError
from fmus.physics.fluid import field_derivative, max_derivative_order
from fmus.physics.wave import WaveParams, travelling_wave, wave_time_derivative


def central(values: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """(f', f'') at the middle of five samples f(t0 + j delta), j = -2..2 (axis 0)."""
    m2, m1, f0, p1, p2 = values
    first = (m2 - 8.0 * m1 + 8.0 * p1 - p2) / (12.0 * delta)
    second = (-m2 + 16.0 * m1 - 30.0 * f0 + 16.0 * p1 - p2) / (12.0 * delta**2)
    return first, second


JS = range(-2, 3)


# ---------------------------------------------------------------------------------------------
# The travelling wave and the inflow: closed forms
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("q", [-0.3, 0.0, 0.4, 1.7])
def test_wave_time_derivatives_match_finite_differences(q: float) -> None:
    # f = A sin(kappa q - omega t): |f^(k)| <= A omega^k = 0.3 * 1.7^k; delta = 1e-3: truncation
    # <= 1e-12 * 0.3 * 1.7^6 / 30 = 2.4e-13 (first), 8e-14 (second); rounding (e = 1e-16 * 0.3)
    # 5e-14 / 1.6e-10. Tolerances 1e-11 and 1e-9.
    p = WaveParams(A=0.3, omega=1.7, kappa=0.9)
    t0, delta = 2.3, 1e-3
    samples = np.array([travelling_wave(q, t0 + j * delta, p) for j in JS])
    first, second = central(samples, delta)
    assert wave_time_derivative(q, t0, p, 1) == pytest.approx(first, abs=1e-11)
    assert wave_time_derivative(q, t0, p, 2) == pytest.approx(second, abs=1e-9)
    # orders 3 and 4: the differences of the exact orders 1 and 2 (same bounds times omega^2)
    d1 = np.array([wave_time_derivative(q, t0 + j * delta, p, 1) for j in JS])
    d2 = np.array([wave_time_derivative(q, t0 + j * delta, p, 2) for j in JS])
    assert wave_time_derivative(q, t0, p, 3) == pytest.approx(central(d1, delta)[1], abs=3e-9)
    assert wave_time_derivative(q, t0, p, 4) == pytest.approx(central(d2, delta)[1], abs=3e-9)
    assert wave_time_derivative(q, t0, p, 0) == travelling_wave(q, t0, p)


def test_inflow_derivatives_match_finite_differences() -> None:
    # U = U0 + A sin(-omega t): the wave's bounds with A = 0.4, omega = 1.3, U0 = 0.7 (rounding
    # of |U| <= 1.1: e = 2.2e-16): tolerances 1e-11 and 1e-9.
    A, omega, U0, t0, delta = 0.4, 1.3, 0.7, 0.9, 1e-3
    first, second = central(np.array([inflow(t0 + j * delta, A, omega, U0) for j in JS]), delta)
    assert inflow_derivative(t0, A, omega, 1) == pytest.approx(first, abs=1e-11)
    assert inflow_derivative(t0, A, omega, 2) == pytest.approx(second, abs=1e-9)
    assert inflow_derivative(t0, A, omega, 1) == pytest.approx(-A * omega * math.cos(omega * t0), abs=1e-16)


# ---------------------------------------------------------------------------------------------
# The body: its exact propagator (and DOP853 with drag) over +- delta
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [{}, {"m_a": 1.0, "gamma": 0.2, "k": 1.5, "h": 2.0}], ids=["paper", "underwater"])
def test_body_motion_derivatives_match_finite_differences(params: dict[str, float]) -> None:
    # The trajectory through (q, qdot) at s = 0 under the input u + u1 s + u2 s^2/2, propagated
    # to s = j delta (negative s too: the propagator's matrix exponentials and DOP853 go either
    # way). Its derivatives of order <= 6 are below 10 here (|q'''| ~ 1, each order about
    # (k + b)/m more); delta = 1e-2: truncation <= 1e-8 * 10 / 30 = 3.3e-9 (first), 1.1e-9
    # (second); rounding: exact propagator e = 1e-15 -> 1.5e-13 / 5.3e-11; DOP853 at rtol
    # 1e-12 e = 1e-12 -> 1.5e-10 / 5.3e-8. Tolerances 1e-8 (first) and 1e-7 (second).
    p = BodyParams(**params)
    prop = BodyPropagator(p)
    q, v, u, u1, u2, delta = 0.3, 0.4, 0.7, -0.5, 0.8, 1e-2
    path = np.array([prop.advance(q, v, u, j * delta, u1, u2) if j else (q, v) for j in JS])
    first, second = central(path, delta)      # (q', qdot') and (q'', qdot'')
    d1, d2, d3 = motion_derivatives(q, v, u, u1, p)
    assert d1 == pytest.approx(first[0], abs=1e-8) and d1 == v
    assert d2 == pytest.approx(first[1], abs=1e-8)
    assert d2 == pytest.approx(second[0], abs=1e-7)
    assert d3 == pytest.approx(second[1], abs=1e-7)


# ---------------------------------------------------------------------------------------------
# The fluid: its exact propagators over delta
# ---------------------------------------------------------------------------------------------

def fluid_samples(params: AdvectionParams, x: float | None, delta: float) -> tuple[np.ndarray, float, np.ndarray]:
    """(nodes at t0 + j delta for j = -2..2, t0, the states at t0): from a developed field at
    T = 3 s, propagated exactly (Upwind1, or TwoWay held at x)."""
    scheme = Upwind1(params)
    states = params.initial_states()
    for k in range(30):
        states = scheme.propagate(states, 0.1 * k, 0.1)
    T = 3.0
    stepper = (lambda s, t, H: scheme.propagate(s, t, H)) if x is None else \
        (lambda s, t, H: TwoWay(params).propagate_held(s, t, H, x)[0])
    samples = []
    for j in range(5):
        at = states if j == 0 else stepper(states, T, j * delta)
        samples.append(nodes_with_inflow(at, T + j * delta, params))
    t0 = T + 2 * delta
    return np.array(samples), t0, samples[2][1:]


@pytest.mark.parametrize("two_way", [0, 1], ids=["one-way", "two-way"])
@pytest.mark.parametrize("n", [7, 20])
def test_linear_field_derivatives_match_finite_differences(n: int, two_way: int) -> None:
    # u' = f(u), f linear with |f| <= 2 c (+ |beta| <= h / (mu dx) with the sink), c = v / dx:
    # n = 20: 2c = 19, |beta| = 19; |u^(k)| <= (2c + |beta|)^k |u| <= 38^k 0.5. delta = 2e-4:
    # truncation <= 1.6e-15 * 38^5 * 0.5 / 30 = 2.1e-9 (first), 38^6 * 0.5 * 1.6e-15 / 90 = 2.7e-8
    # (second); rounding of the exact propagators e = 1e-15: 7.5e-12 / 1.3e-7. Tolerances
    # 1e-8 (first) and 3e-7 (second), against derivatives of size 1 to 10.
    p = AdvectionParams(n=n, v=0.5, A=0.5, two_way=two_way)
    x = 0.43 if two_way else None
    delta = 2e-4
    samples, t0, states = fluid_samples(p, x, delta)
    first, second = central(samples, delta)
    nodes = nodes_with_inflow(states, t0, p)
    d1 = field_derivative(Upwind1(p), nodes, t0, x, 1)
    d2 = field_derivative(Upwind1(p), nodes, t0, x, 2)
    np.testing.assert_allclose(d1, first, rtol=0, atol=1e-8)
    np.testing.assert_allclose(d2, second, rtol=0, atol=3e-7)
    assert np.max(np.abs(d1)) > 0.1 and np.max(np.abs(d2)) > 0.1  # a moving field, not 0 == 0
    assert max_derivative_order(p) is None


def test_burgers_field_offers_the_first_derivative_only() -> None:
    p = AdvectionParams(equation=2, U0=1.0, A=0.3, n=12)
    mol = BurgersMOL(p)
    nodes = nodes_with_inflow(np.linspace(1.2, 0.8, p.n - 1), 0.4, p)
    d1 = field_derivative(mol, nodes, 0.4, None, 1)
    np.testing.assert_array_equal(d1[1:], mol.rates(nodes))
    assert d1[0] == inflow_derivative(0.4, p.A, p.omega, 1)
    assert max_derivative_order(p) == 1
    with pytest.raises(ModelError, match="order 2 is not available for equation = 2"):
        field_derivative(mol, nodes, 0.4, None, 2)
