"""The paper's travelling-wave approximation of the field (eq. 10).

    u(q, t) = A sin(kappa q - omega t)

kappa in rad/m (the paper uses 1; the exact advection solution has kappa = omega / v = 2),
omega in rad/s, q in m, t in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import require_finite


@dataclass(frozen=True)
class WaveParams:
    """Amplitude, angular frequency and wavenumber of the travelling wave."""

    A: float = 0.5
    omega: float = 1.0
    kappa: float = 1.0

    def __post_init__(self) -> None:
        for name in ("A", "omega", "kappa"):
            require_finite(name, getattr(self, name))


def travelling_wave(q: float | np.ndarray, t: float | np.ndarray, p: WaveParams) -> float | np.ndarray:
    """A sin(kappa q - omega t)."""
    return p.A * np.sin(p.kappa * q - p.omega * t)
