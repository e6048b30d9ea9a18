"""FMU ``MassSpringDamper``: the body, (m + m_a) q'' = -k (q - q_rest) - b q' + h u - gamma q'|q'|.

Input ``u`` (field felt by the body) with optional ``u_der1``, ``u_der2``: inside a step the input
is u + u_der1 s + u_der2 s^2 / 2 (held constant when both are 0, as any FMI 2.0 importer leaves
them; pythonfmu cannot receive fmi2SetRealInputDerivatives). Outputs ``q`` (m) and ``qdot``
(m/s), both states (no direct feedthrough), and ``impulse`` (N s), the momentum received from
the field so far, int h u dt over the inputs as set. Exact propagator when gamma = 0, DOP853 at
rtol 1e-12 otherwise; equations in ``fmus/physics/body.py``.
"""

import importlib

# The support package travels inside the FMU under a name unique to it (fmus/build.py).
_support = importlib.import_module(f"{__name__}_support")
body = _support.physics.body
require_finite = _support.physics.errors.require_finite


class MassSpringDamper(_support.slave_base.ProjectSlave):
    """Mass-spring-damper body with optional added mass and quadratic drag."""

    author = "cosim-pde-ode project"
    description = "Body: (m + m_a) q'' = -k (q - q_rest) - b q' + h u - gamma q'|q'|"
    output_dependencies = {"q": (), "qdot": (), "impulse": ()}
    saved_attributes = ("position", "velocity", "impulse")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = body.BodyParams()
        self.input("u", 0.0, "Field value felt by the body (force h u)", "1")
        self.input("u_der1", 0.0, "First derivative of u inside the step, 1/s (0: u held)", "1/s")
        self.input("u_der2", 0.0, "Second derivative of u inside the step, 1/s^2 (0: u held)", "1/s2")
        self.output("q", lambda: self.position, "Position, m", "m")
        self.output("qdot", lambda: self.velocity, "Velocity, m/s", "m/s")
        self.output("impulse", lambda: self.impulse,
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
        self.build_model()

    def build_model(self):
        require_finite("q0", self.q0)
        require_finite("qdot0", self.qdot0)
        self.propagator = body.BodyPropagator(body.BodyParams(
            m=self.m, k=self.k, b=self.b, h=self.h, q_rest=self.q_rest, m_a=self.m_a, gamma=self.gamma))

    def initial_state(self):
        self.position, self.velocity = float(self.q0), float(self.qdot0)
        self.impulse = 0.0

    def step(self, t, H):
        u = require_finite("u", self.u)
        u_der1, u_der2 = require_finite("u_der1", self.u_der1), require_finite("u_der2", self.u_der2)
        self.position, self.velocity = self.propagator.advance(self.position, self.velocity, u, H, u_der1, u_der2)
        self.impulse += body.input_impulse(self.propagator.params.h, u, u_der1, u_der2, H)
