"""Pure-Python components for testing the master without FMUs.

The coupled test problem (``plant`` + ``source``):

    plant:  x' = -x + y,  x(0) = 1        (state output x, no feedthrough)
    source: y = sin(t) + 0.5 x            (direct feedthrough from its input x)

Monolithic: x' = -0.5 x + sin t, so x(t) = 0.4 sin t - 0.8 cos t + 1.8 exp(-t/2).
"""

from __future__ import annotations

import math

import numpy as np

from orchestrator.master.components import MockSlave
from orchestrator.systems.system import Connection, Endpoint


def exact_x(t: np.ndarray) -> np.ndarray:
    """Exact x(t) of the coupled plant + source problem."""
    return 0.4 * np.sin(t) - 0.8 * np.cos(t) + 1.8 * np.exp(-0.5 * t)


def plant() -> MockSlave:
    """x' = -x + y with y held constant over a step (exact propagation)."""
    def step(state, inputs, _p, _t, H):
        y = inputs["y"]
        return {"x": y + (state["x"] - y) * math.exp(-H)}

    return MockSlave("plant", inputs={"y": 0.0}, outputs={"x": ()}, state={"x": 1.0},
                     step=step, output=lambda s, i, p, t: {"x": s["x"]})


def source() -> MockSlave:
    """y = sin(t) + 0.5 x, feedthrough from the input x; no state."""
    return MockSlave("source", inputs={"x": 0.0}, outputs={"y": ("x",)}, state={},
                     step=lambda s, i, p, t, H: s,
                     output=lambda s, i, p, t: {"y": math.sin(t) + 0.5 * i["x"]})


def plant_source_connections() -> tuple[Connection, ...]:
    return (Connection(Endpoint("plant", "x"), Endpoint("source", "x")),
            Connection(Endpoint("source", "y"), Endpoint("plant", "y")))


def ramp() -> MockSlave:
    """x = t exactly (x' = 1), output x."""
    return MockSlave("ramp", inputs={}, outputs={"x": ()}, state={"x": 0.0},
                     step=lambda s, i, p, t, H: {"x": s["x"] + H},
                     output=lambda s, i, p, t: {"x": s["x"]})


def accumulator() -> MockSlave:
    """z' = u with u held constant over a step: z += H u."""
    return MockSlave("acc", inputs={"u": 0.0}, outputs={"z": ()}, state={"z": 0.0},
                     step=lambda s, i, p, t, H: {"z": s["z"] + H * i["u"]},
                     output=lambda s, i, p, t: {"z": s["z"]})


def feedthrough(name: str, gain: float, offset: float) -> MockSlave:
    """y = gain * a + offset, feedthrough from a (for algebraic loops)."""
    return MockSlave(name, inputs={"a": 0.0}, outputs={"y": ("a",)}, state={},
                     step=lambda s, i, p, t, H: s,
                     output=lambda s, i, p, t: {"y": gain * i["a"] + offset})


def smooth_source() -> MockSlave:
    """y = sin(t)^3 + 0.5 x: with x(0) = 0 the coupled problem starts flat (y ~ t^3), so the
    master's lower-order start-up steps cost nothing and the asymptotic order shows."""
    return MockSlave("source", inputs={"x": 0.0}, outputs={"y": ("x",)}, state={},
                     step=lambda s, i, p, t, H: s,
                     output=lambda s, i, p, t: {"y": math.sin(t) ** 3 + 0.5 * i["x"]})


def polynomial_plant(x0: float = 1.0) -> MockSlave:
    """The plant x' = -x + y(s) taking the in-step polynomial y + y_der1 s + y_der2 s^2 / 2.

    Exact step: particular solution a + b s + c s^2 with c = y_der2 / 2, b = y_der1 - y_der2,
    a = y - b, plus (x0 - a) exp(-s).
    """
    def step(state, inputs, _p, _t, H):
        y, y1, y2 = inputs["y"], inputs["y_der1"], inputs["y_der2"]
        c, b = y2 / 2, y1 - y2
        a = y - b
        return {"x": a + b * H + c * H * H + (state["x"] - a) * math.exp(-H)}

    return MockSlave("plant", inputs={"y": 0.0, "y_der1": 0.0, "y_der2": 0.0}, outputs={"x": ()},
                     state={"x": x0}, step=step, output=lambda s, i, p, t: {"x": s["x"]})
