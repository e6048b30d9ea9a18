"""Input predictors: polynomials through past communication points, held constant in a step.

FMI 2.0 CS FMUs (and pythonfmu ones in particular) hold every input constant during doStep.
The best constant a master can set for the step [t0, t1] is the step average of its
extrapolation polynomial (design.md section 2), which keeps the coupling at O(H^2):

    y_set = 1/(t1 - t0) * integral_{t0}^{t1} p(t) dt,   p the polynomial through the last k+1 points

For a fixed step these are the Adams-Bashforth weights: k = 1 -> (3/2, -1/2); k = 2 ->
(23/12, -16/12, 5/12). Order 0 is the zero-order hold. The same machinery gives point values
(``point_weights``) and interpolation through a newly known end value (Gauss-Seidel, iteration).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

MAX_ORDER = 2


@lru_cache(maxsize=256)
def _weights(nodes: tuple[float, ...], moments: tuple[float, ...]) -> np.ndarray:
    vandermonde = np.vander(np.array(nodes), N=len(nodes), increasing=True)
    return np.linalg.solve(vandermonde.T, np.array(moments))


def _scaled(times: np.ndarray, t0: float, t1: float) -> tuple[float, ...]:
    # Rounded so that a fixed step reuses one cached solve; 1e-12 is far below any effect.
    return tuple(round(float(s), 12) for s in (times - t0) / (t1 - t0))


def average_weights(times: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Weights w with sum_j w_j y_j = step average over [t0, t1] of the polynomial through (times, y)."""
    nodes = _scaled(times, t0, t1)
    return _weights(nodes, tuple(1.0 / (k + 1) for k in range(len(nodes))))


def taylor_weights(times: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Rows w0, w1, w2 with w_j . y = the j-th time derivative at t0 of the polynomial through (times, y)."""
    nodes = _scaled(times, t0, t1)
    H = t1 - t0
    rows = []
    for j, scale in enumerate((1.0, 1.0 / H, 2.0 / H**2)):
        moments = tuple(scale if k == j else 0.0 for k in range(len(nodes)))  # d^j/ds^j s^k at s = 0 / j!
        rows.append(_weights(nodes, moments) if j < len(nodes) else np.zeros(len(nodes)))
    return np.vstack(rows)


@dataclass(frozen=True)
class StepPolynomial:
    """The polynomial through (times, values) that stands for the inputs over [t0, t1].

    ``values`` has one row per node and one column per signal. An FMU that holds inputs
    constant gets ``average()``; one with input-polynomial inputs gets ``taylor()``.
    """

    times: np.ndarray
    values: np.ndarray
    t0: float
    t1: float

    def average(self) -> np.ndarray:
        """Step average over [t0, t1] per signal."""
        if len(self.times) == 1:
            return self.values[0]
        return average_weights(self.times, self.t0, self.t1) @ self.values

    def taylor(self) -> np.ndarray:
        """Rows: value, first and second time derivative at t0, per signal (3 x n_signals)."""
        return taylor_weights(self.times, self.t0, self.t1) @ self.values


def point_weights(times: np.ndarray, t: float, t0: float, t1: float) -> np.ndarray:
    """Weights w with sum_j w_j y_j = value at t of the polynomial through (times, y)."""
    nodes = _scaled(times, t0, t1)
    s = (t - t0) / (t1 - t0)
    return _weights(nodes, tuple(s**k for k in range(len(nodes))))


class History:
    """The last few interface values at communication points, for all signals at once."""

    def __init__(self, n_signals: int, depth: int = MAX_ORDER + 1) -> None:
        self._times: list[float] = []
        self._values: list[np.ndarray] = []
        self.n_signals = n_signals
        self.depth = depth

    def push(self, t: float, values: np.ndarray) -> None:
        """Add the values at communication point t (keeping the newest ``depth`` points)."""
        self._times.append(t)
        self._values.append(np.asarray(values, dtype=float))
        if len(self._times) > self.depth:
            del self._times[0], self._values[0]

    def last(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Times and values of the newest min(k, available) points."""
        start = max(len(self._times) - k, 0)  # not [-k:], which is everything for k = 0
        values = self._values[start:]
        return np.array(self._times[start:]), (np.vstack(values) if values else np.zeros((0, self.n_signals)))

    def extrapolation(self, order: int, t0: float, t1: float) -> StepPolynomial:
        """The order-k extrapolation polynomial for the step (lower order at the start)."""
        times, values = self.last(order + 1)
        return StepPolynomial(times, values, t0, t1)

    def point(self, order: int, t: float, t0: float, t1: float) -> np.ndarray:
        """Value at t of the order-k extrapolation polynomial."""
        times, values = self.last(order + 1)
        return point_weights(times, t, t0, t1) @ values

    def with_end(self, order: int, t1: float, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nodes of the degree-``order`` polynomial through the newest points and (t1, end)."""
        times, values = self.last(order)
        return np.append(times, t1), np.vstack([values, end[None, :]])


def through_end(history: History, order: int, t0: float, t1: float, end: np.ndarray) -> StepPolynomial:
    """The degree-``order`` polynomial through the newest past points and (t1, end).

    ``order`` 0 is the end value itself (the held input of Gauss-Seidel's zero-order hold).
    """
    times, values = history.with_end(order, t1, end)
    return StepPolynomial(times, values, t0, t1)
