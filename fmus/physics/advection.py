"""Linear advection u_t = -v u_x on x in [0, L] by the method of lines (design.md section 1).

Grid: n points x_i = i dx, dx = L / (n - 1). Node 0 is the inflow boundary,
u_0(t) = U(t) = A sin(-omega t); nodes 1..n-1 are the n - 1 states. Initial field u(x, 0) = 0.

Units: x, L, q in m; t in s; v in m/s; omega in rad/s; u (and A) in the unit of the field.

The semi-discrete system is linear and time-invariant, driven by the known inflow:

    du/dt = M u + b U(t)

so it has an exact propagator over any step H (see ``Upwind1.propagate``); no CFL limit applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from scipy import signal, stats

from .errors import ModelError, require_finite


class Scheme(IntEnum):
    """Spatial discretisation of u_x (the FMU parameter ``scheme``)."""

    UPWIND1 = 1  #: first-order upwind (u_i - u_{i-1}) / dx, the paper's eq. (7)


class Outside(IntEnum):
    """What reading the field outside [0, L] does (the FMU parameter ``outside``)."""

    CLAMP = 0  #: hold the nearest boundary node's value (and log it once)
    ERROR = 1  #: refuse: raise ModelError


def _whole(value: float) -> int | None:
    """``value`` as an int if it is a finite whole number, else None."""
    value = float(value)
    return int(value) if math.isfinite(value) and value.is_integer() else None


def _member(kind: type[IntEnum], name: str, value: float, known: str) -> IntEnum:
    """The enum member numbered ``value`` (ModelError naming ``name`` for anything else)."""
    number = _whole(value)
    if number is None or number not in {m.value for m in kind}:
        raise ModelError(f"{name} = {value!r} is unknown (known: {known})")
    return kind(number)


def inflow(t: float | np.ndarray, A: float, omega: float) -> float | np.ndarray:
    """Inflow boundary value U(t) = A sin(-omega t) (the travelling wave at x = 0)."""
    return A * np.sin(-omega * t)


def exact_field(x: float | np.ndarray, t: float, v: float, A: float, omega: float) -> float | np.ndarray:
    """Exact solution by characteristics: u(x, t) = U(t - x/v) for t >= x/v, else 0."""
    x = np.asarray(x, dtype=float)
    arrival = t - x / v
    return np.where(arrival >= 0.0, inflow(arrival, A, omega), 0.0)


@dataclass(frozen=True)
class AdvectionParams:
    """Parameters of the advection MOL, validated on construction (ModelError names the bad one)."""

    v: float = 0.5
    L: float = 1.0
    n: int = 20
    A: float = 0.5
    omega: float = 1.0
    scheme: Scheme = Scheme.UPWIND1
    outside: Outside = Outside.CLAMP

    def __post_init__(self) -> None:
        for name in ("v", "L", "A", "omega"):
            require_finite(name, getattr(self, name))
        if self.v <= 0:
            raise ModelError(f"v = {self.v!r} must be > 0 (inflow at x = 0 needs flow towards +x)")
        if self.L <= 0:
            raise ModelError(f"L = {self.L!r} must be > 0")
        if _whole(self.n) is None or self.n < 2:
            raise ModelError(f"n = {self.n!r} must be an integer >= 2")
        object.__setattr__(self, "n", _whole(self.n))
        known = ", ".join(f"{s.value} = {s.name.lower()}" for s in Scheme)
        object.__setattr__(self, "scheme", _member(Scheme, "scheme", self.scheme, known))
        object.__setattr__(self, "outside", _member(Outside, "outside", self.outside, "0 = clamp, 1 = error"))

    @property
    def dx(self) -> float:
        """Grid spacing L / (n - 1) in m."""
        return self.L / (self.n - 1)

    @property
    def grid(self) -> np.ndarray:
        """Node positions x_0..x_{n-1} in m."""
        return np.linspace(0.0, self.L, self.n)

    def initial_states(self) -> np.ndarray:
        """The n - 1 state nodes at rest: u(x, 0) = 0."""
        return np.zeros(self.n - 1)


class Upwind1:
    """First-order upwind MOL: du_i/dt = -c (u_i - u_{i-1}), c = v / dx, i = 1..n-1.

    In matrix form du/dt = M u + b U with M = c (S - I), S the shift u_i <- u_{i-1}, b = c e_1.
    Exact propagator: S is nilpotent, so exp(M H) = exp(-a) sum_k a^k S^k / k!, a = c H: a
    lower-triangular Toeplitz matrix whose k-th diagonal is the Poisson weight a^k e^-a / k!.
    The forced part uses the particular solution u_p(t) = Re(z e^{i omega t}), with
    U(t) = Re(U_hat e^{i omega t}), U_hat = i A and z_i = U_hat r^i, r = c / (c + i omega).
    """

    #: Poisson weights below this are dropped (relative to 1): far below the 1e-8 budget.
    WEIGHT_CUTOFF = 1e-20
    #: Up to this many multiply-adds the convolution is direct, beyond it by FFT.
    DIRECT_CONVOLUTION_LIMIT = 50_000

    def __init__(self, params: AdvectionParams) -> None:
        self.params = params
        self.c = params.v / params.dx
        i = np.arange(1, params.n)
        ratio = self.c / (self.c + 1j * params.omega)
        self._z = (1j * params.A) * ratio**i
        self._weights_cache: dict[float, tuple[int, np.ndarray]] = {}

    def rates(self, nodes: np.ndarray) -> np.ndarray:
        """du/dt of the states (nodes[1:]) given all n nodes (nodes[0] = U(t))."""
        return -self.c * (nodes[1:] - nodes[:-1])

    def particular(self, t: float) -> np.ndarray:
        """The periodic particular solution u_p(t) of the forced MOL system."""
        return (self._z * complex(math.cos(self.params.omega * t), math.sin(self.params.omega * t))).real

    def _weights(self, H: float) -> tuple[int, np.ndarray]:
        """Significant Poisson weights of exp(M H): (first diagonal index, weights)."""
        cached = self._weights_cache.get(H)
        if cached is None:
            a = self.c * H
            n_states = self.params.n - 1
            k_max = n_states - 1
            # Poisson(a) mass lies within a +- 40 sqrt(a) + 40 to far below WEIGHT_CUTOFF.
            spread = 40.0 * math.sqrt(a) + 40.0
            lo = max(0, int(a - spread))
            hi = min(k_max, int(a + spread) + 1)
            if lo > k_max:
                cached = (0, np.zeros(0))
            else:
                k = np.arange(lo, hi + 1)
                w = stats.poisson.pmf(k, a)
                keep = np.nonzero(w > self.WEIGHT_CUTOFF)[0]
                cached = (lo + keep[0], w[keep[0] : keep[-1] + 1]) if keep.size else (0, np.zeros(0))
            if len(self._weights_cache) > 64:
                self._weights_cache.clear()
            self._weights_cache[H] = cached
        return cached

    def homogeneous(self, w: np.ndarray, H: float) -> np.ndarray:
        """exp(M H) w: the unforced propagation of the state vector w over H seconds."""
        first, weights = self._weights(H)
        out = np.zeros_like(w)
        if weights.size and first < w.size:
            kept = w[: w.size - first]  # only these reach the grid
            if kept.size * weights.size <= self.DIRECT_CONVOLUTION_LIMIT:
                out[first:] = np.convolve(kept, weights)[: kept.size]
            else:  # FFT: O(n log n); its rounding (~1e-16 of the largest value) is far below 1e-8
                out[first:] = signal.oaconvolve(kept, weights)[: kept.size]
        return out

    def propagate(self, states: np.ndarray, t: float, H: float) -> np.ndarray:
        """Exact states at t + H from states at t: u_p(t+H) + exp(M H) (u(t) - u_p(t))."""
        return self.particular(t + H) + self.homogeneous(states - self.particular(t), H)


#: Registry: scheme -> implementation class (all offer rates, propagate).
SCHEMES: dict[Scheme, type[Upwind1]] = {Scheme.UPWIND1: Upwind1}


def nodes_with_inflow(states: np.ndarray, t: float, params: AdvectionParams) -> np.ndarray:
    """Prepend the inflow value U(t) to the n - 1 state nodes."""
    nodes = np.empty(params.n)
    nodes[0] = inflow(t, params.A, params.omega)
    nodes[1:] = states
    return nodes


def clamp_position(q: float, L: float, rule: Outside) -> tuple[float, bool]:
    """The position where the field is read: q itself inside [0, L], else the nearest end.

    Returns (position, was_outside). With ``Outside.ERROR`` a q outside raises ModelError.
    A NaN q raises ModelError.
    """
    q = require_finite("q", q)
    if 0.0 <= q <= L:
        return q, False
    if rule is Outside.ERROR:
        raise ModelError(f"q = {q!r} is outside the fluid domain [0, {L!r}] (outside = 1: error)")
    return min(max(q, 0.0), L), True


def interpolate(nodes: np.ndarray, dx: float, x: float) -> float:
    """Field value at x in [0, L] by linear interpolation between the two nodes around it."""
    s = x / dx
    i = min(int(s), nodes.size - 2)
    theta = s - i
    return float((1.0 - theta) * nodes[i] + theta * nodes[i + 1])
