"""Pure-Python components for testing the master without FMUs.

The coupled test problem (``plant`` + ``source``):

    plant:  x' = -x + y,  x(0) = 1        (state output x, no feedthrough)
    source: y = sin(t) + 0.5 x            (direct feedthrough from its input x)

Monolithic: x' = -0.5 x + sin t, so x(t) = 0.4 sin t - 0.8 cos t + 1.8 exp(-t/2).
"""

from __future__ import annotations

import math
from typing import Callable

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


# --- components with exact output derivatives (tests/test_derivatives.py) ----------------------
def polynomial_signal(coefficients: tuple[float, ...], max_order: int = 2) -> MockSlave:
    """y = sum_j c_j t^j, no inputs; its time derivatives exactly, offered up to ``max_order``."""
    poly = np.polynomial.Polynomial(coefficients)

    def derivative(_s, _i, _p, t, name, order):
        return poly.deriv(order)(t)

    return MockSlave("signal", inputs={}, outputs={"y": ()}, state={}, step=lambda s, i, p, t, H: s,
                     output=lambda s, i, p, t: {"y": poly(t)}, derivative=derivative, max_derivative_order=max_order)


def polynomial_accumulator() -> MockSlave:
    """z' = u(s) = u + u_der1 s + u_der2 s^2 / 2 inside the step, integrated exactly; output z."""
    def step(state, inputs, _p, _t, H):
        u, u1, u2 = inputs["u"], inputs["u_der1"], inputs["u_der2"]
        return {"z": state["z"] + u * H + u1 * H**2 / 2 + u2 * H**3 / 6}

    return MockSlave("acc", inputs={"u": 0.0, "u_der1": 0.0, "u_der2": 0.0}, outputs={"z": ()}, state={"z": 0.0},
                     step=step, output=lambda s, i, p, t: {"z": s["z"]})


#: The coupled oscillators: p'' = -STIFFNESS p - DAMPING p' + u, A's input is B's p, B's input is
#: -GAIN times A's p; A starts at p = 1, B at rest at 0.
STIFFNESS, DAMPING, GAIN = 4.0, 0.4, 2.0


def oscillator(name: str, p0: float, max_order: int | None = 2,
               refuse: Callable[[int], bool] = lambda order: False) -> MockSlave:
    """p'' = -STIFFNESS p - DAMPING p' + u(s), u(s) the in-step polynomial u + u_der1 s + u_der2 s^2/2,
    stepped exactly (the matrix exponential of the state augmented by u, u', u''); output p, with
    its derivatives p' and p'' = -STIFFNESS p - DAMPING p' + u (u: the input now), exact for the
    coupled signal since p'' needs no derivative of u. They are offered up to ``max_order`` (None:
    no derivatives at all); a call for an order that ``refuse`` picks fails, as an FMU that
    declares an order it does not give for this output."""
    from scipy.linalg import expm

    matrix = np.zeros((5, 5))
    matrix[0, 1] = 1.0
    matrix[1, :3] = (-STIFFNESS, -DAMPING, 1.0)
    matrix[2, 3] = matrix[3, 4] = 1.0
    propagators: dict[float, np.ndarray] = {}

    def step(state, inputs, _p, _t, H):
        if H not in propagators:
            propagators[H] = expm(matrix * H)
        x = propagators[H] @ [state["p"], state["v"], inputs["u"], inputs["u_der1"], inputs["u_der2"]]
        return {"p": x[0], "v": x[1]}

    def derivative(state, inputs, _p, _t, _name, order):
        if refuse(order):
            return None
        return state["v"] if order == 1 else -STIFFNESS * state["p"] - DAMPING * state["v"] + inputs["u"]

    return MockSlave(name, inputs={"u": 0.0, "u_der1": 0.0, "u_der2": 0.0}, outputs={"p": ()},
                     state={"p": p0, "v": 0.0}, step=step, output=lambda s, i, p, t: {"p": s["p"]},
                     derivative=None if max_order is None else derivative, max_derivative_order=max_order or 0)


def oscillators(max_order: int | None = 2) -> tuple[list[MockSlave], tuple[Connection, ...]]:
    """The two coupled oscillators A and B (``exact_oscillators`` is their monolithic solution),
    with output derivatives up to ``max_order`` (None: none)."""
    return [oscillator("A", 1.0, max_order), oscillator("B", 0.0, max_order)], (
        Connection(Endpoint("B", "p"), Endpoint("A", "u")),
        Connection(Endpoint("A", "p"), Endpoint("B", "u"), factor=-GAIN))


def exact_oscillators(t: np.ndarray) -> np.ndarray:
    """A's p at times t, from the matrix exponential of the monolithic 4-state system."""
    from scipy.linalg import expm

    matrix = np.array([[0, 1, 0, 0], [-STIFFNESS, -DAMPING, 1, 0], [0, 0, 0, 1], [-GAIN, 0, -STIFFNESS, -DAMPING]])
    return np.array([(expm(matrix * s) @ [1.0, 0.0, 0.0, 0.0])[0] for s in t])


def feedthrough_source(max_order: int = 2) -> MockSlave:
    """``smooth_source``'s y = sin(t)^3 + 0.5 x with its time derivatives at a held x (as an FMU
    gives a feedthrough output's): 3 sin^2 cos, and 6 sin cos^2 - 3 sin^3."""
    def derivative(_s, _i, _p, t, _name, order):
        s, c = math.sin(t), math.cos(t)
        return 3 * s * s * c if order == 1 else 6 * s * c * c - 3 * s**3

    return MockSlave("source", inputs={"x": 0.0}, outputs={"y": ("x",)}, state={},
                     step=lambda s, i, p, t, H: s,
                     output=lambda s, i, p, t: {"y": math.sin(t) ** 3 + 0.5 * i["x"]},
                     derivative=derivative, max_derivative_order=max_order)


def derivative_plant(x0: float = 0.0) -> MockSlave:
    """``polynomial_plant`` that also gives x' = -x + y (y: the input now), its one exact output
    derivative (x'' would need y')."""
    slave = polynomial_plant(x0)
    return MockSlave("plant", inputs={"y": 0.0, "y_der1": 0.0, "y_der2": 0.0}, outputs={"x": ()},
                     state={"x": x0}, step=slave._step, output=slave._output,
                     derivative=lambda s, i, p, t, name, order: -s["x"] + i["y"], max_derivative_order=1)
