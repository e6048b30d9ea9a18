"""The one exception type the physics raises for bad parameters or inputs."""

import math


class ModelError(ValueError):
    """A parameter or input value the model cannot accept; the message names it and its value."""


def require_finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise ModelError naming ``name`` if it is NaN or infinite."""
    value = float(value)
    if not math.isfinite(value):
        raise ModelError(f"{name} = {value!r} is not a finite number")
    return value
