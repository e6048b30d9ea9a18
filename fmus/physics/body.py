"""The body: a mass-spring-damper with optional added mass and quadratic drag (design.md 1).

    (m + m_a) q'' = -k (q - q_rest) - b q' + h u - gamma q' |q'|

Units: q in m, q' in m/s, m and m_a in kg, k in N/m, b in kg/s, gamma in kg/m, h in N per
unit of u, u the field value felt at the body.

Over a macro step the input is the polynomial u(t_k + s) = u + u_der1 s + u_der2 s^2 / 2 (held
constant when both derivatives are 0, as any FMI 2.0 importer leaves them). With gamma = 0 the
equation is linear and the step is propagated exactly with a matrix exponential; with drag it
is integrated by an adaptive 8th-order Runge-Kutta (DOP853) at rtol 1e-12, far below the
coupling errors studied. The linear step needs numpy only (``expm``, plain numpy); scipy loads
with the drag term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelError, require_finite
from .expm import expm


@dataclass(frozen=True)
class BodyParams:
    """Parameters of the body; validated on construction (ModelError names the bad one)."""

    m: float = 1.0
    k: float = 1.0
    b: float = 1.0
    h: float = 1.0
    q_rest: float = 0.5
    m_a: float = 0.0
    gamma: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m", "k", "b", "h", "q_rest", "m_a", "gamma"):
            require_finite(name, getattr(self, name))
        if self.m + self.m_a <= 0:
            raise ModelError(f"m + m_a = {self.m!r} + {self.m_a!r} must be > 0")

    @property
    def inertia(self) -> float:
        """Total mass m + m_a in kg."""
        return self.m + self.m_a


def acceleration(q: float | np.ndarray, qdot: float | np.ndarray, u: float | np.ndarray,
                 p: BodyParams) -> float | np.ndarray:
    """q'' = (-k (q - q_rest) - b q' + h u - gamma q' |q'|) / (m + m_a), in m/s^2."""
    force = -p.k * (q - p.q_rest) - p.b * qdot + p.h * u - p.gamma * qdot * np.abs(qdot)
    return force / p.inertia


def motion_derivatives(q: float, qdot: float, u: float, u_dot: float, p: BodyParams) -> tuple[float, float, float]:
    """(q', q'', q''') at an instant from the state and the input u with its rate u_dot:
    q' = qdot, q'' = ``acceleration`` and, differentiating the equation along the motion
    (d/dt (q'|q'|) = 2 |q'| q''),

        q''' = (-k q' - b q'' + h u_dot - 2 gamma |q'| q'') / (m + m_a)   (m/s^3).
    """
    a = float(acceleration(q, qdot, u, p))
    jerk = (-p.k * qdot - p.b * a + p.h * u_dot - 2.0 * p.gamma * abs(qdot) * a) / p.inertia
    return float(qdot), a, float(jerk)


def input_impulse(h: float, u: float, u_der1: float, u_der2: float, H: float) -> float:
    """Impulse of the input force over a step, N s: int_0^H h (u + u_der1 s + u_der2 s^2/2) ds
    = h (u H + u_der1 H^2/2 + u_der2 H^3/6)."""
    return h * H * (u + H * (u_der1 / 2.0 + H * u_der2 / 6.0))


class BodyPropagator:
    """Advances (q, q') over a step with a quadratic input: exact when linear, DOP853 otherwise."""

    RTOL = 1e-12
    ATOL = 1e-13

    def __init__(self, params: BodyParams) -> None:
        self.params = params
        p = params
        self._A = np.array([[0.0, 1.0], [-p.k / p.inertia, -p.b / p.inertia]])
        self._cache: dict[float, tuple[float, ...]] = {}
        # the step's fixed numbers (the same operations as written out in ``advance``)
        self._inertia = p.inertia
        self._spring = p.k * p.q_rest

    def _linear_maps(self, H: float) -> tuple[float, ...]:
        """Phi = exp(A H) and the second columns of E1, E2, E3 as ten floats (Phi row by row,
        then E1, E2, E3 as (q, q') pairs): E_j = int_0^H exp(A (H - s)) s^(j-1)/(j-1)! ds (the
        input enters q'' only: their second columns).

        From one 8x8 matrix exponential of the block chain [[A, I, 0, 0], [0, 0, I, 0],
        [0, 0, 0, I], [0, 0, 0, 0]] H (Van Loan), cached per H.
        """
        maps = self._cache.get(H)
        if maps is None:
            aug = np.zeros((8, 8))
            aug[:2, :2] = self._A * H
            for j in range(3):
                aug[2 * j:2 * j + 2, 2 * j + 2:2 * j + 4] = np.eye(2) * H
            E = expm(aug)
            columns = [value for j in (1, 2, 3) for value in E[:2, 2 * j + 1].tolist()]
            if len(self._cache) > 64:
                self._cache.clear()
            maps = self._cache[H] = (*E[:2, :2].ravel().tolist(), *columns)
        return maps

    def advance(self, q: float, qdot: float, u: float, H: float,
                u_der1: float = 0.0, u_der2: float = 0.0) -> tuple[float, float]:
        """State (q, q') after H seconds with the input u + u_der1 s + u_der2 s^2/2, s in [0, H]:
        x(H) = Phi x + E1 e_2 (k q_rest + h u) / M + E2 e_2 h u_der1 / M + E3 e_2 h u_der2 / M."""
        p = self.params
        if p.gamma == 0.0:  # in plain floats: an FMU step is a few microseconds
            p_qq, p_qv, p_vq, p_vv, e1q, e1v, e2q, e2v, e3q, e3v = self._cache.get(H) or self._linear_maps(H)
            forced = (self._spring + p.h * u) / self._inertia
            x_q = p_qq * q + p_qv * qdot + e1q * forced
            x_v = p_vq * q + p_vv * qdot + e1v * forced
            if u_der1 or u_der2:
                slope, curvature = p.h * u_der1 / self._inertia, p.h * u_der2 / self._inertia
                x_q += e2q * slope + e3q * curvature
                x_v += e2v * slope + e3v * curvature
            return x_q, x_v
        from scipy import integrate  # LAZY_SCIPY (the drag term only)

        sol = integrate.solve_ivp(
            lambda s, y: (y[1], acceleration(y[0], y[1], u + u_der1 * s + 0.5 * u_der2 * s * s, p)),
            (0.0, H), (q, qdot), method="DOP853", rtol=self.RTOL, atol=self.ATOL,
        )
        if not sol.success:
            raise ModelError(f"body integration failed over H = {H!r}: {sol.message}")
        return float(sol.y[0, -1]), float(sol.y[1, -1])
