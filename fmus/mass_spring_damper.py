"""FMU ``MassSpringDamper``: the body, (m + m_a) q'' = -k (q - q_rest) - b q' + h u - gamma q'|q'|.

Input ``u`` (field felt by the body) with optional ``u_der1``, ``u_der2``: inside a step the input
is u + u_der1 s + u_der2 s^2 / 2 (held constant when both are 0, as any FMI 2.0 importer leaves
them; pythonfmu cannot receive fmi2SetRealInputDerivatives). Outputs ``q`` (m) and ``qdot``
(m/s), both states (no direct feedthrough), and ``impulse`` (N s), the momentum received from
the field so far, int h u dt over the inputs as set. Exact propagator when gamma = 0, DOP853 at
rtol 1e-12 otherwise; equations in ``fmus/physics/body.py``.

Output derivatives of orders 1 and 2 (``physics.body.motion_derivatives``), from the state and
the input at the current time: the input polynomial restarts when an input is set and at each
step's start, so right after a step of H it is u + u_der1 H + u_der2 H^2/2 (slope u_der1 +
u_der2 H), the input the step ended with.
"""

from __future__ import annotations

from math import isfinite

from .model_base import Model
from .physics import body
from .physics.errors import require_finite


class MassSpringDamperModel(Model):
    """Mass-spring-damper body with optional added mass and quadratic drag."""

    description = "Body: (m + m_a) q'' = -k (q - q_rest) - b q' + h u - gamma q'|q'|"
    output_dependencies = {"q": (), "qdot": (), "impulse": ()}
    saved_attributes = ("position", "velocity", "impulse", "input_age")

    def declare(self) -> None:
        defaults = body.BodyParams()
        self.input("u", 0.0, "Field value felt by the body (force h u)", "1")
        self.input("u_der1", 0.0, "First derivative of u inside the step, 1/s (0: u held)", "1/s")
        self.input("u_der2", 0.0, "Second derivative of u inside the step, 1/s^2 (0: u held)", "1/s2")
        self.output("q", "position", "Position, m", "m")
        self.output("qdot", "velocity", "Velocity, m/s", "m/s")
        self.output("impulse", "impulse",
                    "Momentum received from the field since the start, int h u dt over the inputs as set, N s", "N.s")
        self.parameter("m", defaults.m, "Mass, kg", unit="kg")
        self.parameter("k", defaults.k, "Spring stiffness, N/m", unit="N/m")
        self.parameter("b", defaults.b, "Viscous damping, kg/s", unit="kg/s")
        self.parameter("h", defaults.h, "Force per unit field value", unit="N")
        self.parameter("q_rest", defaults.q_rest, "Spring rest position, m", unit="m")
        self.parameter("m_a", defaults.m_a, "Added mass, kg", unit="kg")
        self.parameter("gamma", defaults.gamma, "Quadratic drag coefficient, kg/m", unit="kg/m")
        self.parameter("q0", 0.5, "Initial position, m", unit="m")
        self.parameter("qdot0", 0.0, "Initial velocity, m/s", unit="m/s")
        self.position, self.velocity = self.q0, self.qdot0
        self.impulse = 0.0
        self.input_age = 0.0  # s since the input polynomial started (an input set, a step's start)

    def build_model(self) -> None:
        require_finite("q0", self.q0)
        require_finite("qdot0", self.qdot0)
        self.propagator = body.BodyPropagator(body.BodyParams(
            m=self.m, k=self.k, b=self.b, h=self.h, q_rest=self.q_rest, m_a=self.m_a, gamma=self.gamma))

    def initial_state(self) -> None:
        self.position, self.velocity = float(self.q0), float(self.qdot0)
        self.impulse = 0.0
        self.input_age = 0.0

    def input_changed(self) -> None:
        self.input_age = 0.0

    def step(self, t: float, H: float) -> None:
        u, u_der1, u_der2 = self.u, self.u_der1, self.u_der2
        if not (isfinite(u) and isfinite(u_der1) and isfinite(u_der2)):
            for name in ("u", "u_der1", "u_der2"):  # the ModelError naming the first bad one
                require_finite(name, getattr(self, name))
        self.position, self.velocity = self.propagator.advance(self.position, self.velocity, u, H, u_der1, u_der2)
        self.impulse += body.input_impulse(self.propagator.params.h, u, u_der1, u_der2, H)
        self.input_age = H

    def derivative_orders(self) -> dict[str, int]:
        top = self.max_output_derivative_order
        return {"q": top, "qdot": top, "impulse": top}

    def output_derivative(self, name: str, order: int) -> float:
        s = self.input_age
        u1, u2 = require_finite("u_der1", self.u_der1), require_finite("u_der2", self.u_der2)
        u_now = require_finite("u", self.u) + s * (u1 + 0.5 * s * u2)
        u_dot = u1 + s * u2
        if name == "impulse":
            return self.propagator.params.h * (u_now if order == 1 else u_dot)
        rates = body.motion_derivatives(self.position, self.velocity, u_now, u_dot, self.propagator.params)
        return rates[order - 1] if name == "q" else rates[order]
