"""FMU ``AdvectionMOL``: the fluid, linear advection (or Burgers) by the method of lines.

Input ``q`` (body position, m); outputs ``u_q`` (field at q, direct feedthrough from q) and
``u_in`` (inflow value U(t)) and ``impulse`` (N s): the momentum the fluid hands the body by its
own account, int h u(q(s), s) ds along its input q (held, or the polynomial of ``q_der1``,
``q_der2``); with ``two_way = 1`` it is what the fluid lost to the body. The state (n - 1 nodes)
is propagated exactly over each step (``physics.advection.Upwind1``); equations in
``fmus/physics/advection.py``. With ``equation`` 1 or 2 the fluid is inviscid or viscous
Burgers (``physics.burgers.BurgersMOL``: conservative Godunov MOL, sub-stepped by DOP853 within
the CFL bound; the impulse integral rides along as one more state). With ``two_way = 1``
the body's momentum is taken out of the fluid at q (``physics.fluid.two_way``, for every
equation and U0): for linear advection exactly for a held q, by Radau at rtol 1e-12 when
``q_der1``/``q_der2`` move q inside the step; for Burgers inside the same DOP853 step.

The FMI 3.0 edition adds the field ``u`` and the grid ``x`` as arrays of the structural
parameter ``n``. Output derivatives (inputs held, ``physics.fluid.field_derivative``): u_q and
u_q_smooth of orders 1 and 2 for linear advection, 1 for Burgers; u_in and impulse of orders
1 and 2 (impulse' = h u_q).
"""

from __future__ import annotations

import numpy as np

from .model_base import Causality, Model
from .physics import advection, fluid
from .physics.errors import require_finite


class AdvectionMOLModel(Model):
    """MOL fluid on [0, L], inflow U(t) = U0 + A sin(-omega t) at x = 0: u_t = -v u_x (equation 0),
    u_t + (u^2/2)_x = 0 (1) or u_t + (u^2/2)_x = nu u_xx (2)."""

    description = ("Linear advection u_t = -v u_x or Burgers u_t + (u^2/2)_x = nu u_xx by the method of lines; "
                   "u_q = u(q, t) by linear interpolation")
    output_dependencies = {"u_q": ("q",), "u_q_smooth": ("q",), "u_in": (), "impulse": (), "u": ()}
    saved_attributes = ("field", "impulse")

    def declare(self) -> None:
        defaults = advection.AdvectionParams()
        self.field = defaults.initial_states()
        self.impulse = 0.0
        self.warned_outside = False
        self.input("q", 0.5, "Position where the field is read, m", "m")
        self.input("q_der1", 0.0, "First derivative of q inside the step, m/s (used with two_way = 1 "
                   "only: otherwise the fluid's state does not depend on q)", "m/s")
        self.input("q_der2", 0.0, "Second derivative of q inside the step, m/s^2 (as q_der1)", "m/s2")
        self.output("u_q", "field_at_q", "Field value at q (linear interpolation), direct feedthrough from q", "1")
        self.output("u_q_smooth", "field_at_q_smooth",
                    "Field value at q by cubic interpolation (four nodes): u_q without the grid's kinks, "
                    "for the master's coupling-error estimate; direct feedthrough from q", "1")
        self.output("u_in", "inflow_now", "Inflow boundary value U(t) = U0 + A sin(-omega t)", "1")
        self.output("impulse", "impulse",
                    "Momentum handed to the body since the start by the fluid's account, int h u(q) dt "
                    "along the input q, N s (with two_way = 1: taken out of the fluid)", "N.s")
        self.parameter("equation", int(defaults.equation),
                       "0 = linear advection u_t = -v u_x; 1 = inviscid Burgers u_t + (u^2/2)_x = 0; "
                       "2 = viscous Burgers u_t + (u^2/2)_x = nu u_xx (Burgers needs U0 > |A|)")
        self.parameter("v", defaults.v, "Advection speed, m/s (> 0; linear advection only)", unit="m/s")
        self.parameter("L", defaults.L, "Domain length, m (> 0)", unit="m")
        self.structural_parameter("n", defaults.n, "Number of grid points including the inflow node (>= 2)")
        self.parameter("A", defaults.A, "Inflow amplitude", unit="1")
        self.parameter("omega", defaults.omega, "Inflow angular frequency, rad/s", unit="rad/s")
        self.parameter("U0", defaults.U0, "Base flow: inflow U0 + A sin(-omega t) and initial field U0", unit="1")
        self.parameter("nu", defaults.nu, "Viscosity, m^2/s (>= 0; viscous Burgers, equation = 2, only)", unit="m2/s")
        self.parameter("scheme", int(defaults.scheme), "Spatial scheme: 1 = first-order upwind")
        self.parameter("outside", int(defaults.outside),
                       "Reading outside [0, L]: 0 = clamp to the nearest end (logged once), 1 = error")
        self.parameter("two_way", int(defaults.two_way),
                       "0 = the fluid does not feel the body (the paper's model); 1 = the body's "
                       "momentum F = h u_q is taken out of the fluid at q")
        self.parameter("mu", defaults.mu, "Fluid momentum per unit length and per unit u (> 0; two_way = 1)",
                       unit="N.s/m")
        self.parameter("h", defaults.h, "Force per unit u, F = h u_q, as the body's h (the impulse output; "
                       "the sink with two_way = 1)", unit="N")
        self.array("u", self._nodes, "The field at the n grid nodes x (node 0: the inflow U(t))", "1", "n")
        self.array("x", lambda: self.params.grid, "Positions of the n grid nodes, m (x_i = i L / (n - 1))", "m",
                   "n", Causality.CALCULATED_PARAMETER)

    def build_model(self) -> None:
        self.params = advection.AdvectionParams(v=self.v, L=self.L, n=self.n, A=self.A, omega=self.omega,
                                                scheme=self.scheme, outside=self.outside, two_way=self.two_way,
                                                mu=self.mu, h=self.h, equation=self.equation, nu=self.nu,
                                                U0=self.U0)
        self.scheme_impl = fluid.mol(self.params)
        self.two_way_impl = fluid.two_way(self.params) if self.params.two_way else None
        self.stepper = self.scheme_impl if self.two_way_impl is None else self.two_way_impl
        self.nodes_read = (None, None, None, None)  # (time, field, params, nodes) of the last ``_node_values``
        self.position_read = (None, None, (0.0, (0, 1.0, 0.0)))  # (q, params, (x, cell)) of the last ``_position``

    def initial_state(self) -> None:
        self.field = self.params.initial_states()
        self.impulse = 0.0

    def _node_values(self) -> list[float]:
        """The n nodes now as Python floats (node 0: the inflow U(t); read-only), kept until the
        time, the field or the parameters change: the outputs read after a step share them."""
        time, field, params, nodes = self.nodes_read
        if time != self.time or field is not self.field or params is not self.params:
            nodes = [advection.inflow(self.time, self.params.A, self.params.omega, self.params.U0),
                     *self.field.tolist()]
            self.nodes_read = (self.time, self.field, self.params, nodes)
        return nodes

    def _nodes(self) -> np.ndarray:
        """The n nodes now as an array (the output ``u``, the output derivatives)."""
        return advection.nodes_with_inflow(self.field, self.time, self.params)

    # The outputs u_in, u_q, u_q_smooth are these properties (declared by name: the binary reads
    # them by attribute access, with no get_reals call between).
    @property
    def inflow_now(self) -> float:
        """The output ``u_in``: U(t) now."""
        return self._node_values()[0]

    @property
    def field_at_q(self) -> float:
        """The output ``u_q``: the field at q by linear interpolation."""
        return advection.interpolate_in_cell(self._node_values(), self._position()[1])

    @property
    def field_at_q_smooth(self) -> float:
        """The output ``u_q_smooth``: the field at q by cubic interpolation."""
        return advection.interpolate_cubic(self._node_values(), self.params.dx, self._position()[0])

    def _position(self) -> tuple[float, tuple[int, float, float]]:
        """(x, cell): where the field is read, q clamped into [0, L] (logged once) or refused
        (outside = 1), and its cell (i, 1 - theta, theta) (``advection.interpolation_weights``);
        kept while q and the parameters stay (u_q and u_q_smooth share them)."""
        q, params, reading = self.position_read
        if q != self.q or params is not self.params:   # a NaN q differs from itself: refused anew
            x, outside = advection.clamp_position(self.q, self.params.L, self.params.outside)
            if outside and not self.warned_outside:
                self.warned_outside = True
                self.warn(f"q = {self.q:.6g} at t = {self.time:.6g} is outside [0, {self.params.L!r}]: "
                          f"the field is read at x = {x!r} (outside = 0: clamp; logged once)")
            reading = (x, advection.interpolation_weights(self.params.n, self.params.dx, x))
            self.position_read = (self.q, self.params, reading)
        return reading

    def _read_at_q(self, interpolation, order: int = 0) -> float:
        """The field (order 0) or its order-th time derivative at q (q held) by ``interpolation``."""
        x = self._position()[0]
        nodes = self._nodes()
        if order:
            nodes = fluid.field_derivative(self.scheme_impl, nodes, self.time, x if self.params.two_way else None,
                                           order)
        return interpolation(nodes, self.params.dx, x)

    def step(self, t: float, H: float) -> None:
        q, q_der1, q_der2 = self.q, self.q_der1, self.q_der2
        advection.clamp_position(q, self.params.L, self.params.outside)   # ModelError for a q refused
        if q_der1 != 0.0 or q_der2 != 0.0:   # both 0.0 (held): finite
            require_finite("q_der1", q_der1)
            require_finite("q_der2", q_der2)
        self.field, integral = self.stepper.propagate_path(self.field, t, H, q, q_der1, q_der2)
        self.impulse += self.params.h * integral

    def derivative_orders(self) -> dict[str, int]:
        top = self.max_output_derivative_order
        field = min(fluid.max_derivative_order(self.params) or top, top)
        return {"u_q": field, "u_q_smooth": field, "u_in": top, "impulse": min(field + 1, top)}

    def output_derivative(self, name: str, order: int) -> float:
        p = self.params
        if name == "u_in":
            return advection.inflow_derivative(self.time, p.A, p.omega, order)
        if name == "impulse":  # impulse' = h u_q along the held q
            return p.h * self._read_at_q(advection.interpolate, order - 1)
        interpolation = advection.interpolate if name == "u_q" else advection.interpolate_cubic
        return self._read_at_q(interpolation, order)
