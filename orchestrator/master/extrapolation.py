"""Input predictors: polynomials through past communication points, held constant in a step.

FMI 2.0 CS FMUs (and pythonfmu ones in particular) hold every input constant during doStep.
The best constant a master can set for the step [t0, t1] is the step average of its
extrapolation polynomial (design.md section 2), which keeps the coupling at O(H^2):

    y_set = 1/(t1 - t0) * integral_{t0}^{t1} p(t) dt,   p the polynomial through the last k+1 points

For a fixed step these are the Adams-Bashforth weights: k = 1 -> (3/2, -1/2); k = 2 ->
(23/12, -16/12, 5/12). Order 0 is the zero-order hold. The same machinery gives point values
(``point_weights``) and interpolation through a newly known end value (Gauss-Seidel, iteration).

Output derivatives (``Derivatives``, ``--derivatives``). Where an FMU gives the time derivatives
y', .., y^(m) of a signal at the newest point t_n (m <= k), the degree-k polynomial meets them
there instead of passing through m of the past points: with m = k it is the Taylor polynomial

    p(t_n + s) = y + y' s + y'' s^2 / 2    (k = 2),

which needs no past point, so order k holds from the first step and right after a change of
step size; with 0 < m < k (an FMU that offers fewer orders) the k - m newest past points fill in
(Hermite conditions). Every weight below takes such conditions: a node with derivative order j
stands for y^(j) at its time (``orders``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import lru_cache
from typing import Sequence, Union

import numpy as np

MAX_ORDER = 2


class Derivatives(Enum):
    """Where the extrapolation of a signal takes its slope and curvature at the newest
    communication point from (``--derivatives``)."""

    #: the polynomial through the last k + 1 communication points (no derivative is read)
    HISTORY = "history"
    #: the FMU's output derivatives where they are the signal's own: outputs that depend on no
    #: extrapolated input at the same instant (state outputs such as the body's q); history for
    #: feedthrough outputs, whose derivatives an FMU gives with its inputs held
    AUTO = "auto"
    #: the FMU's output derivatives for every signal whose FMU offers them, feedthrough outputs
    #: included (with their inputs held, as the FMU computes them)
    OUTPUTS = "outputs"


def _condition_row(s: float, order: int, n: int) -> list[float]:
    """d^order/ds^order of s^0 .. s^(n-1) at s."""
    return [math.perm(k, order) * s ** (k - order) if k >= order else 0.0 for k in range(n)]


@lru_cache(maxsize=256)
def _weights(nodes: tuple[float, ...], moments: tuple[float, ...], orders: tuple[int, ...] = ()) -> np.ndarray:
    """Weights w with sum_i w_i c_i = the functional of ``moments`` (its values on s^0, s^1, ..)
    of the polynomial meeting conditions c_i: its ``orders[i]``-th s-derivative at ``nodes[i]``
    (all values if ``orders`` is empty)."""
    if any(orders):
        matrix = np.array([_condition_row(s, j, len(nodes)) for s, j in zip(nodes, orders)])
    else:
        matrix = np.vander(np.array(nodes), N=len(nodes), increasing=True)
    return np.linalg.solve(matrix.T, np.array(moments))


def _per_time(weights: np.ndarray, orders: Sequence[int], H: float) -> np.ndarray:
    """Weights on the conditions in s scaled to weights on time derivatives (d/ds = H d/dt)."""
    return weights * H ** np.asarray(orders, dtype=float) if any(orders) else weights


def _scaled(times: np.ndarray, t0: float, t1: float) -> tuple[float, ...]:
    # Rounded so that a fixed step reuses one cached solve; 1e-12 is far below any effect.
    return tuple(round(float(s), 12) for s in (times - t0) / (t1 - t0))


def average_weights(times: np.ndarray, t0: float, t1: float, orders: Sequence[int] = ()) -> np.ndarray:
    """Weights w with sum_j w_j y_j = step average over [t0, t1] of the polynomial through (times, y)
    (y_j the ``orders[j]``-th derivative at times[j], if given)."""
    nodes = _scaled(times, t0, t1)
    weights = _weights(nodes, tuple(1.0 / (k + 1) for k in range(len(nodes))), tuple(orders))
    return _per_time(weights, orders, t1 - t0)


def taylor_weights(times: np.ndarray, t0: float, t1: float, orders: Sequence[int] = ()) -> np.ndarray:
    """Rows w0, w1, w2 with w_j . y = the j-th time derivative at t0 of the polynomial through
    (times, y) (conditions of ``orders`` as in ``average_weights``)."""
    nodes = _scaled(times, t0, t1)
    H = t1 - t0
    rows = []
    for j, scale in enumerate((1.0, 1.0 / H, 2.0 / H**2)):
        moments = tuple(scale if k == j else 0.0 for k in range(len(nodes)))  # d^j/ds^j s^k at s = 0 / j!
        rows.append(_per_time(_weights(nodes, moments, tuple(orders)), orders, H) if j < len(nodes)
                    else np.zeros(len(nodes)))
    return np.vstack(rows)


@dataclass(frozen=True)
class StepPolynomial:
    """The polynomial through (times, values) that stands for the inputs over [t0, t1].

    ``values`` has one row per node and one column per signal; a row whose entry in ``orders``
    is j > 0 holds the signals' j-th time derivatives at its time instead of their values. An
    FMU that holds inputs constant gets ``average()``; one with input-polynomial inputs gets
    ``taylor()``.
    """

    times: np.ndarray
    values: np.ndarray
    t0: float
    t1: float
    orders: tuple[int, ...] = ()

    def average(self) -> np.ndarray:
        """Step average over [t0, t1] per signal."""
        if len(self.times) == 1:
            return self.values[0]
        return average_weights(self.times, self.t0, self.t1, self.orders) @ self.values

    def taylor(self) -> np.ndarray:
        """Rows: value, first and second time derivative at t0, per signal (3 x n_signals)."""
        return taylor_weights(self.times, self.t0, self.t1, self.orders) @ self.values

    def at(self, t: float) -> np.ndarray:
        """Value at t per signal."""
        return point_weights(self.times, t, self.t0, self.t1, self.orders) @ self.values


@dataclass(frozen=True)
class SignalPolynomials:
    """Signals of one step whose polynomials meet different conditions: ``parts`` are (the
    signals' indices, their StepPolynomial); the methods are StepPolynomial's, for all signals."""

    parts: tuple[tuple[np.ndarray, StepPolynomial], ...]
    size: int

    def average(self) -> np.ndarray:
        result = np.empty(self.size)
        for signals, polynomial in self.parts:
            result[signals] = polynomial.average()
        return result

    def taylor(self) -> np.ndarray:
        result = np.empty((MAX_ORDER + 1, self.size))
        for signals, polynomial in self.parts:
            result[:, signals] = polynomial.taylor()
        return result

    def at(self, t: float) -> np.ndarray:
        result = np.empty(self.size)
        for signals, polynomial in self.parts:
            result[signals] = polynomial.at(t)
        return result


#: What stands for the signals over a step (both have ``average``, ``taylor`` and ``at``).
Polynomial = Union[StepPolynomial, SignalPolynomials]


def point_weights(times: np.ndarray, t: float, t0: float, t1: float, orders: Sequence[int] = ()) -> np.ndarray:
    """Weights w with sum_j w_j y_j = value at t of the polynomial through (times, y)
    (conditions of ``orders`` as in ``average_weights``)."""
    nodes = _scaled(times, t0, t1)
    s = (t - t0) / (t1 - t0)
    return _per_time(_weights(nodes, tuple(s**k for k in range(len(nodes))), tuple(orders)), orders, t1 - t0)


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


class Predictor:
    """The order-k extrapolation of every signal over a step: the History, and for the signals
    whose FMU gave them, the time derivatives at the newest point (``push``).

    A signal with m derivatives (1 <= m <= k) gets the degree-k polynomial that meets its value
    and its first m derivatives at the newest point and passes through its k - m newest earlier
    points (m = k: the Taylor polynomial). Without derivatives every method is the History's
    own, to the last bit.
    """

    def __init__(self, n_signals: int, order: int) -> None:
        self.history = History(n_signals)
        self.order = order
        #: per signal, how many derivatives of the newest point the polynomials use (0: none)
        self.counts = np.zeros(n_signals, dtype=int)
        self._derivatives = np.zeros((MAX_ORDER, n_signals))

    def push(self, t: float, values: np.ndarray, derivatives: np.ndarray | None = None) -> None:
        """Add the values at communication point t and, if given, the signals' time derivatives
        there (rows: orders 1 .. MAX_ORDER; NaN where a signal has none)."""
        self.history.push(t, values)
        if derivatives is None:
            self.counts[:] = 0
            return
        available = np.cumprod(~np.isnan(derivatives), axis=0).sum(axis=0)  # leading orders present
        self.counts = np.minimum(available, self.order)
        self._derivatives = derivatives

    def extrapolation(self, t0: float, t1: float) -> Polynomial:
        """The order-k extrapolation polynomial for the step [t0, t1] (lower order at the start,
        unless derivatives stand in for the missing points)."""
        if not self.counts.any():
            return self.history.extrapolation(self.order, t0, t1)
        return self._parts(lambda m: self._conditions(self.order + 1 - m, m), t0, t1)

    def point(self, t: float, t0: float, t1: float) -> np.ndarray:
        """Value at t of the order-k extrapolation polynomial of the step [t0, t1]."""
        if not self.counts.any():
            return self.history.point(self.order, t, t0, t1)
        return self.extrapolation(t0, t1).at(t)

    def through_end(self, degree: int, t0: float, t1: float, end: np.ndarray) -> Polynomial:
        """The degree-``degree`` polynomial through the newest points and (t1, end): the
        newest point's value and up to degree - 1 of its derivatives come first, earlier
        points fill in (``through_end`` without derivatives)."""
        if not self.counts.any():
            return through_end(self.history, degree, t0, t1, end)

        def conditions(m: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
            used = max(min(m, degree - 1), 0)
            times, values, orders = self._conditions(degree - used, used)
            return np.append(times, t1), np.vstack([values, end[None, :]]), orders + (0,)

        return self._parts(conditions, t0, t1)

    def _conditions(self, points: int, m: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """The newest ``points`` values and, at the newest point, the first m derivatives (all
        signals' columns; times, values, orders)."""
        times, values = self.history.last(points)
        if m == 0 or not len(times):
            return times, values, (0,) * len(times)
        return (np.append(times, [times[-1]] * m), np.vstack([values, self._derivatives[:m]]),
                (0,) * len(times) + tuple(range(1, m + 1)))

    def _parts(self, conditions, t0: float, t1: float) -> Polynomial:
        """One StepPolynomial per group of signals with the same derivative count."""
        parts = []
        for m in np.unique(self.counts):
            signals = np.nonzero(self.counts == m)[0]
            times, values, orders = conditions(int(m))
            parts.append((signals, StepPolynomial(times, values[:, signals], t0, t1, orders)))
        return parts[0][1] if len(parts) == 1 else SignalPolynomials(tuple(parts), len(self.counts))
