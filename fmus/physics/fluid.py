"""The fluid's method of lines for its ``equation``: one entry point for the FMU and the reference.

``mol(params)`` is ``advection.SCHEMES[params.scheme]`` (linear advection, exact propagator) for
``Equation.LINEAR`` and ``burgers.BurgersMOL`` (CFL-bounded DOP853) for both Burgers equations.
Each offers ``rates(nodes)`` (du/dt of the n - 1 states from all n nodes, node 0 = U(t)),
``propagate(states, t, H)`` (the states at t + H) and ``propagate_path`` (the same and the
field's integral along the body's in-step path, the fluid's ``impulse`` over h).

``two_way(params)`` is the fluid with the body's momentum taken out at q (``advection.Sink``):
``advection.TwoWay`` (exact for a held q) for linear advection, ``burgers.BurgersMOL`` with the
sink inside its DOP853 step for both Burgers equations. It offers ``propagate_path`` (the step
needs q).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .advection import SCHEMES, AdvectionParams, Sink, TwoWay
from .burgers import BurgersMOL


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
