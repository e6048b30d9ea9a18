"""The names of the monolithic reference models (the models themselves: ``references``).

Apart so that the command line can list them without importing scipy and the physics.
"""

from __future__ import annotations

from enum import Enum

from ..errors import ConfigurationError


class ReferenceModel(Enum):
    """The monolithic reference models (values are the public names)."""

    PDE_ODE = "pde-ode"
    CHARACTERISTICS = "characteristics"
    TRAVELLING_WAVE = "travelling-wave"
    UNDERWATER = "underwater"


def as_model(model: ReferenceModel | str) -> ReferenceModel:
    """The model itself, or the one with this public name (ConfigurationError listing them)."""
    if isinstance(model, ReferenceModel):
        return model
    try:
        return ReferenceModel(model)
    except ValueError:
        known = ", ".join(m.value for m in ReferenceModel)
        raise ConfigurationError(f"unknown reference model {model!r} (known: {known})") from None
