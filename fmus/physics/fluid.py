"""The fluid's method of lines for its ``equation``: one entry point for the FMU and the reference.

``mol(params)`` is ``advection.SCHEMES[params.scheme]`` (linear advection, exact propagator) for
``Equation.LINEAR`` and ``burgers.BurgersMOL`` (CFL-bounded DOP853) for both Burgers equations.
Each offers ``rates(nodes)`` (du/dt of the n - 1 states from all n nodes, node 0 = U(t)),
``propagate(states, t, H)`` (the states at t + H) and ``propagate_path`` (the same and the
field's integral along the body's in-step path, the fluid's ``impulse`` over h).

``field_derivative`` gives the time derivatives of the n nodes at an instant with the body held
(the FMU's output derivatives).

``two_way(params)`` is the fluid with the body's momentum taken out at q (``advection.Sink``):
``advection.TwoWay`` (exact for a held q) for linear advection, ``burgers.BurgersMOL`` with the
sink inside its DOP853 step for both Burgers equations. It offers ``propagate_path`` (the step
needs q).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .advection import SCHEMES, AdvectionParams, Sink, TwoWay, inflow_derivative
from .burgers import BurgersMOL
from .errors import ModelError


class FluidMOL(Protocol):
    """What every fluid discretisation offers."""

    params: AdvectionParams

    def rates(self, nodes: np.ndarray) -> np.ndarray:
        """du/dt of the states (nodes[1:]) given all n nodes (nodes[0] = U(t))."""
        ...

    def propagate(self, states: np.ndarray, t: float, H: float) -> np.ndarray:
        """The states at t + H from the states at t (the inflow is known; no other input)."""
        ...

    def propagate_path(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> tuple[np.ndarray, float]:
        """(states at t + H, int_0^H u(q(s), t + s) ds along q(s) = q + q_der1 s + q_der2 s^2/2)."""
        ...


def mol(params: AdvectionParams) -> FluidMOL:
    """The MOL of ``params.equation`` (and, for linear advection, ``params.scheme``)."""
    if params.equation.is_burgers:
        return BurgersMOL(params)
    return SCHEMES[params.scheme](params)


class TwoWayFluid(Protocol):
    """What every two-way fluid offers: the step along the body's path (the sink needs q)."""

    params: AdvectionParams
    sink: Sink

    def propagate_path(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> tuple[np.ndarray, float]:
        """As ``FluidMOL.propagate_path``, with the body's momentum taken out along q(s)."""
        ...


def two_way(params: AdvectionParams) -> TwoWayFluid:
    """The two-way fluid of ``params.equation``: the body's momentum F = h u(q) taken out at q."""
    if params.equation.is_burgers:
        return BurgersMOL(params, Sink(params))
    return TwoWay(params)


def max_derivative_order(params: AdvectionParams) -> int | None:
    """The highest order ``field_derivative`` gives exactly: None (any) for linear advection,
    whose right-hand side is linear in the nodes; 1 for Burgers, whose is not."""
    return 1 if params.equation.is_burgers else None


def field_derivative(mol: FluidMOL, nodes: np.ndarray, t: float, x: float | None, order: int) -> np.ndarray:
    """d^order/dt^order of all n nodes at time t (node 0: the inflow U(t)), order >= 1, from the
    nodes at t, with the body held at x (the two-way sink's position, clamped into [0, L];
    None: one-way).

    Order 1 is the MOL's right-hand side f(nodes) (+ the ``Sink``'s rates at x) beside U'(t).
    For linear advection f is linear in the nodes (upwind differences, the sink's beta (w .
    nodes) sigma), so d/dt f(nodes) = f(d nodes/dt): order k applies f to the order k - 1
    derivatives beside U^(k)(t), exact. Burgers' flux is not linear: order 1 only (ModelError
    beyond).
    """
    p = mol.params
    top = max_derivative_order(p)
    if order < 1 or (top is not None and order > top):
        raise ModelError(f"the field's time derivative of order {order} is not available for equation = "
                         f"{int(p.equation)} (orders 1 to {top if top is not None else 'any'})")
    sink = Sink(p) if x is not None else None
    current = np.asarray(nodes, dtype=float)
    for k in range(1, order + 1):
        rates = mol.rates(current)
        if sink is not None:
            rates = rates + sink.rates(current, x)
        current = np.concatenate([[inflow_derivative(t, p.A, p.omega, k)], rates])
    return current
