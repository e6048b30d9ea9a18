"""The model of the native-binary test FMUs (Native2, FMI 2.0; Native3, FMI 3.0): a state x with
x' = -k x + u, stepped exactly for an input u held over the step."""

from __future__ import annotations

import math


class ModelError(ValueError):
    """A value the model refuses."""


def check_rate(k: float) -> None:
    """k must be a finite number > 0."""
    if not (math.isfinite(k) and k > 0):
        raise ModelError(f"k = {k} must be a finite number > 0")


def step(x: float, u: float, k: float, h: float) -> float:
    """x(t + h) = u/k + (x - u/k) exp(-k h)."""
    rest = u / k
    return rest + (x - rest) * math.exp(-k * h)


def derivatives(x: float, u: float, k: float) -> dict[int, float]:
    """x' = -k x + u and x'' = -k x' (u held), by order."""
    first = -k * x + u
    return {1: first, 2: -k * first}


def output_derivatives(vrs, orders, x_vr: int, x: float, u: float, k: float) -> list[float]:
    """The derivatives asked for (vrs, orders): only x, of order 1 or 2, has any."""
    known = derivatives(x, u, k)
    pairs = list(zip(vrs, orders))
    if any(vr != x_vr or order not in known for vr, order in pairs):
        raise ModelError(f"output derivatives are offered for x (valueReference {x_vr}) of order 1 and 2 only, "
                         f"not {pairs}")
    return [known[order] for order in orders]
