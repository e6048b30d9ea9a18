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


def sine_derivative(amplitude: float, phase: float | np.ndarray, rate: float, order: int) -> float | np.ndarray:
    """d^order/ds^order of amplitude sin(phase + rate s) at s = 0, order >= 0:
    amplitude rate^order sin(phase + order pi/2), the quarter turns taken exactly (sin, cos,
    -sin, -cos)."""
    turn = (np.sin, np.cos, lambda p: -np.sin(p), lambda p: -np.cos(p))[order % 4]
    return amplitude * rate**order * turn(phase)


def wave_time_derivative(q: float | np.ndarray, t: float | np.ndarray, p: WaveParams,
                         order: int) -> float | np.ndarray:
    """d^order/dt^order of A sin(kappa q - omega t) at a fixed q: A (-omega)^order sin(kappa q -
    omega t + order pi/2)."""
    return sine_derivative(p.A, p.kappa * q - p.omega * t, -p.omega, order)
