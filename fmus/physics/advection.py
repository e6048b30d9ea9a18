"""Linear advection u_t = -v u_x on x in [0, L] by the method of lines (design.md section 1).

Grid: n points x_i = i dx, dx = L / (n - 1). Node 0 is the inflow boundary,
u_0(t) = U(t) = U0 + A sin(-omega t); nodes 1..n-1 are the n - 1 states. Initial field
u(x, 0) = U0 (the fluid at rest relative to the base flow U0; the paper has U0 = 0).

The parameters also select the equation (``Equation``): linear advection (here) or inviscid or
viscous Burgers (``burgers.py``, which shares the grid, the inflow and the reading of the field).

Units: x, L, q in m; t in s; v in m/s; omega in rad/s; u (and A) in the unit of the field.

The semi-discrete system is linear and time-invariant, driven by the known inflow:

    du/dt = M u + b U(t)

so it has an exact propagator over any step H (see ``Upwind1.propagate``); no CFL limit applies.

Two-way coupling (``two_way = 1``, see ``Sink``; for every equation): the body takes the
momentum it receives, F = h u(q), out of the fluid at its position, u_t + v u_x = -(F / mu)
delta(x - q). On the grid the delta is spread over the two nodes around q with the
interpolation weights that read u(q), divided by dx. Node 0 is prescribed (the inflow), so the
share of the weight that falls on node 0 is not applied: it is absorbed by the boundary, and
the fluid's momentum balance counts it (``Sink.momentum_terms``). ``TwoWay`` is the linear
fluid's exact two-way step; ``burgers.BurgersMOL`` takes the same ``Sink`` into its DOP853 step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

# LAZY_SCIPY: scipy (about 200 ms to import: linalg, integrate, sparse, signal) is imported in
# the functions that need it (two-way coupling, drag, Burgers, the FFT convolution at large n),
# not on import: every process that runs one of our FMUs imports this package, and the
# one-way linear fluid needs none of it (its Poisson weights are ``poisson_weights``).

from .errors import ModelError, require_finite
from .wave import sine_derivative


class Scheme(IntEnum):
    """Spatial discretisation of u_x (the FMU parameter ``scheme``)."""

    UPWIND1 = 1  #: first-order upwind (u_i - u_{i-1}) / dx, the paper's eq. (7)


class Equation(IntEnum):
    """The fluid's equation (the FMU parameter ``equation``)."""

    LINEAR = 0            #: u_t + v u_x = 0 (the paper's)
    INVISCID_BURGERS = 1  #: u_t + (u^2/2)_x = 0 (``burgers.py``)
    VISCOUS_BURGERS = 2   #: u_t + (u^2/2)_x = nu u_xx (``burgers.py``)

    @property
    def is_burgers(self) -> bool:
        """True for both Burgers equations (the field itself is the speed: it must enter at x = 0)."""
        return self is not Equation.LINEAR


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


def inflow(t: float | np.ndarray, A: float, omega: float, U0: float = 0.0) -> float | np.ndarray:
    """Inflow boundary value U(t) = U0 + A sin(-omega t) (the travelling wave at x = 0 on the
    base flow U0; U0 = 0 adds an exact 0.0, so the paper's values are unchanged bit for bit).
    A float t gives a float (math.sin: a numpy call costs more than the sum)."""
    return U0 + A * (math.sin(-omega * t) if isinstance(t, float) else np.sin(-omega * t))


def inflow_derivative(t: float, A: float, omega: float, order: int) -> float:
    """d^order/dt^order of the inflow U(t) = U0 + A sin(-omega t), order >= 1 (U0 drops out)."""
    return float(sine_derivative(A, -omega * t, -omega, order))


def exact_field(x: float | np.ndarray, t: float, v: float, A: float, omega: float,
                U0: float = 0.0) -> float | np.ndarray:
    """Exact linear-advection solution by characteristics: u(x, t) = U(t - x/v) for t >= x/v,
    else the initial field U0."""
    x = np.asarray(x, dtype=float)
    arrival = t - x / v
    return np.where(arrival >= 0.0, inflow(arrival, A, omega, U0), U0)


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
    two_way: int = 0     #: 0 = the fluid does not feel the body (the paper); 1 = momentum exchange
    mu: float = 1.0      #: fluid momentum per unit length and per unit u (two-way only), > 0
    h: float = 1.0       #: force per unit u, F = h u(q) (two-way only; the body's h)
    equation: Equation = Equation.LINEAR
    nu: float = 0.01     #: viscosity, m^2/s, >= 0 (viscous Burgers only; see burgers.py)
    U0: float = 0.0      #: base flow: U(t) = U0 + A sin(-omega t), u(x, 0) = U0

    def __post_init__(self) -> None:
        for name in ("v", "L", "A", "omega", "mu", "h", "nu", "U0"):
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
        two_way = _whole(self.two_way)
        if two_way not in (0, 1):
            raise ModelError(f"two_way = {self.two_way!r} is unknown (known: 0 = off, 1 = on)")
        object.__setattr__(self, "two_way", two_way)
        if self.mu <= 0:
            raise ModelError(f"mu = {self.mu!r} must be > 0 (the fluid's momentum per unit length and u)")
        known = ", ".join(f"{e.value} = {e.name.lower().replace('_', ' ')}" for e in Equation)
        object.__setattr__(self, "equation", _member(Equation, "equation", self.equation, known))
        if self.nu < 0:
            raise ModelError(f"nu = {self.nu!r} must be >= 0 (the viscosity, m^2/s)")
        if self.equation.is_burgers and not self.U0 > abs(self.A):
            raise ModelError(f"U0 = {self.U0!r} must be > |A| = {abs(self.A)!r} for Burgers (equation = "
                             f"{int(self.equation)}): the flow U0 + A sin(-omega t) must enter at x = 0")

    @functools.cached_property
    def dx(self) -> float:
        """Grid spacing L / (n - 1) in m."""
        return self.L / (self.n - 1)

    @functools.cached_property
    def grid(self) -> np.ndarray:
        """Node positions x_0..x_{n-1} in m (read-only: computed once)."""
        grid = np.linspace(0.0, self.L, self.n)
        grid.flags.writeable = False
        return grid

    def initial_states(self) -> np.ndarray:
        """The n - 1 state nodes at rest relative to the base flow: u(x, 0) = U0."""
        return np.full(self.n - 1, self.U0)


@functools.lru_cache(maxsize=16)
def log_factorials(count: int) -> np.ndarray:
    """log k! for k = 0..count - 1 (math.lgamma(k + 1), within a few ulp), read-only."""
    values = np.array([math.lgamma(k + 1.0) for k in range(count)])
    values.flags.writeable = False
    return values


def poisson_weights(a: float | np.ndarray, k: np.ndarray) -> np.ndarray:
    """The Poisson(a) probabilities a^k e^-a / k! = exp(k log a - a - log k!) for the integers
    k >= 0 (a 1-d array) at each a > 0 (a float or an array; shape a.shape + k.shape). The
    exponent is a difference of terms up to about k log k: its rounding, a few ulp of those
    terms, is the weights' relative error (~1e-15 at k ~ 20, ~1e-12 at k ~ 2000)."""
    a = np.asarray(a, dtype=float)[..., None]
    return np.exp(k * np.log(a) - a - log_factorials(int(k[-1]) + 1 if k.size else 0)[k])


def poisson_support(a: float, k_max: int) -> np.ndarray:
    """The Poisson(a) weights w_j (``poisson_weights``) for j = 0..max(k_max, a) + 40 sqrt(a) +
    40: all that ``poisson_tail`` and ``Upwind1.poisson_band`` of k_max read (one computation
    for both)."""
    return poisson_weights(a, np.arange(int(max(k_max, a) + 40.0 * math.sqrt(a) + 40.0) + 1))


def poisson_tail(a: float, k_max: int, support: np.ndarray | None = None) -> np.ndarray:
    """P(k, a) for k = 1..k_max: the regularised lower incomplete gamma function of an integer
    k, the probability that a Poisson(a) count is at least k (a > 0):

        P(k, a) = int_0^a x^(k-1) e^-x / (k-1)! dx = sum_{j >= k} a^j e^-a / j!

    summed the stable way from the weights w_j (``poisson_weights``): as 1 - sum_{j<k} w_j for
    k <= a (there P >= ~1/2), as the tail sum_{j>=k} w_j, smallest first, for k > a (there P
    can be tiny). The tail is cut at j = max(k_max, a) + 40 sqrt(a) + 40, beyond which the
    weights fall below 1e-20 of the tail they would add to (ratio w_{j+1} / w_j = a / (j + 1)).
    ``support``: ``poisson_support(a, k_max)`` if computed already."""
    w = poisson_support(a, k_max) if support is None else support
    k = np.arange(1, k_max + 1)
    below = w[:k_max].cumsum()            # sum_{j<k} w_j for k = 1..k_max
    tail = w[::-1].cumsum()[::-1][1 : k_max + 1]
    return np.where(k <= a, 1.0 - below, tail)


def lower_toeplitz(first: int, weights: np.ndarray, x: np.ndarray) -> np.ndarray:
    """y_i = sum_k weights[k] x_(i - first - k) (x_j = 0 for j < 0): the lower-triangular
    Toeplitz matrix with diagonals first, first + 1, ... = weights applied to x (real or
    complex). Direct up to ``Upwind1.DIRECT_CONVOLUTION_LIMIT`` multiply-adds, else by FFT."""
    kept = x[: x.size - first]   # only these reach the grid
    if not (weights.size and kept.size):
        return np.zeros_like(x)
    if kept.size * weights.size <= Upwind1.DIRECT_CONVOLUTION_LIMIT:
        body = np.convolve(kept, weights)[: kept.size]
    else:  # FFT: O(n log n); its rounding (~1e-16 of the largest value) is far below 1e-8
        from scipy.signal import oaconvolve  # LAZY_SCIPY

        body = oaconvolve(kept, weights)[: kept.size]
    return body if first == 0 else np.concatenate([np.zeros(first, dtype=body.dtype), body])


@functools.lru_cache(maxsize=8)
def _toeplitz_index(size: int) -> np.ndarray:
    """size - 1 + i - j for i, j = 0..size-1: a Toeplitz matrix T[i, j] = column[size - 1 + i - j]
    is column[this] (``column`` holding size - 1 zeros, then T's first column)."""
    rows = np.arange(size)
    index = size - 1 + rows[:, None] - rows[None, :]
    index.flags.writeable = False
    return index


@dataclass(frozen=True)
class Exponential:
    """E = exp(M H) of one step size H on ``size`` states: lower-triangular Toeplitz, its
    diagonals ``first``, first + 1, ... the significant Poisson(c H) ``weights``; ``dense`` is E
    as a matrix (``densified``, up to ``DENSE_LIMIT`` states; None: not built), where one
    matrix-vector product costs less than a convolution's calls (0.5 against 2.5 us at n = 20)."""

    #: Up to this many states E is applied as a dense matrix (at most 64^2 multiply-adds).
    DENSE_LIMIT: ClassVar[int] = 64

    size: int
    first: int
    weights: np.ndarray
    dense: np.ndarray | None = None

    def densified(self) -> Exponential:
        """This E with its dense matrix (``DENSE_LIMIT`` states at most)."""
        column = np.zeros(2 * self.size - 1)   # size - 1 zeros, then E's first column
        reach = self.weights[: max(self.size - self.first, 0)]
        column[self.size - 1 + self.first : self.size - 1 + self.first + reach.size] = reach
        return Exponential(self.size, self.first, self.weights, column[_toeplitz_index(self.size)])

    def apply(self, x: np.ndarray) -> np.ndarray:
        """E x (x real or complex)."""
        return self.dense.dot(x) if self.dense is not None else lower_toeplitz(self.first, self.weights, x)


@dataclass(frozen=True)
class StepOperator:
    """What ``Upwind1``'s steps of one size H use, computed once per H (z the particular
    solution's phasors, I_E = int_0^H exp(M s) ds, lower-triangular Toeplitz as E is):

    - ``exponential``: E = exp(M H) (``Exponential``), ``apply_exponential`` x -> E x (its dense
      matrix's product where it has one: no call between);
    - ``integrated_reversed``: I_E's diagonals P(k + 1, c H) / c, k = 0..n-2 (``poisson_tail``),
      last first: node j's row of I_E is its last j entries (a contiguous dot product with
      states[:j]);
    - the step's forcing u_p(t + H) - E u_p(t) = ``forcing_constant`` + Re(``forcing_phasor``
      e^{i omega t}), with forcing_constant = U0 (1 - E 1), forcing_phasor = e^{i omega H} z - E z;
    - the forcing's integral int_0^H u_p(t + s) ds - I_E u_p(t) = ``integral_constant`` +
      Re(``integral_phasor`` e^{i omega t}) per grid node j = 0..n-1, with integral_constant =
      U0 (H - I_E 1), integral_phasor = z (e^{i omega H} - 1) / (i omega) - I_E z (z H at
      omega = 0), as Python numbers (two nodes are read per step). Node 0, the inflow U(t) =
      U0 + Re(i A e^{i omega t}), is the node with z_0 = i A and no state part;
    - ``held`` (with E's dense matrix only): all of one step as one matrix on v = (u(t), cos
      omega t, sin omega t, 1), Re(X e^{i omega t}) = Re X cos omega t - Im X sin omega t:
      rows 0..n-2 give u(t + H) = [E, Re forcing_phasor, -Im forcing_phasor, forcing_constant] v,
      rows n - 1 + j the node integrals J_j = [I_E row j, Re integral_phasor_j,
      -Im integral_phasor_j, integral_constant_j] v (``Upwind1.cell_integral``'s J_j), j = 0..n-1.
    """

    exponential: Exponential
    apply_exponential: Callable[[np.ndarray], np.ndarray]
    integrated_reversed: np.ndarray
    forcing_constant: np.ndarray
    forcing_phasor: np.ndarray
    integral_constant: list[float]
    integral_phasor: list[complex]
    held: np.ndarray | None = None


class Upwind1:
    """First-order upwind MOL: du_i/dt = -c (u_i - u_{i-1}), c = v / dx, i = 1..n-1.

    In matrix form du/dt = M u + b U with M = c (S - I), S the shift u_i <- u_{i-1}, b = c e_1.
    Exact propagator: S is nilpotent, so exp(M H) = exp(-a) sum_k a^k S^k / k!, a = c H: a
    lower-triangular Toeplitz matrix whose k-th diagonal is the Poisson weight a^k e^-a / k!.
    The forced part uses the particular solution u_p(t) = U0 + Re(z e^{i omega t}), with
    U(t) = U0 + Re(U_hat e^{i omega t}), U_hat = i A and z_i = U_hat r^i, r = c / (c + i omega)
    (the constant U0 is the steady state of the upwind system under constant inflow U0: M 1 +
    b = 0). A step is u(t + H) = u_p(t + H) + exp(M H) (u(t) - u_p(t)) = exp(M H) u(t) +
    u_p(t + H) - exp(M H) u_p(t); the last two terms are ``StepOperator``'s forcing.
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
        self._z_nodes = np.append(1j * params.A, self._z)   # z_0 = i A: the inflow U(t) = U0 + Re(i A e^{i omega t})
        self._operators: dict[float, StepOperator] = {}
        self._particular_cache: dict[float, np.ndarray] = {}
        self._step_vector = np.ones(params.n + 2)   # ``propagate_path``'s v = (states, cos, sin, 1)
        self._held: tuple[float | None, tuple[int, float, float]] = (None, (0, 1.0, 0.0))  # ``held_cell``'s q, cell

    def rates(self, nodes: np.ndarray) -> np.ndarray:
        """du/dt of the states (nodes[1:]) given all n nodes (nodes[0] = U(t))."""
        return -self.c * (nodes[1:] - nodes[:-1])

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, b) of du/dt = M u + b U as dense arrays: M = c (S - I), b = c e_1."""
        n_states = self.params.n - 1
        M = -self.c * np.eye(n_states) + self.c * np.eye(n_states, k=-1)
        b = np.zeros(n_states)
        b[0] = self.c
        return M, b

    def phase(self, t: float) -> complex:
        """e^{i omega t}."""
        angle = self.params.omega * t
        return complex(math.cos(angle), math.sin(angle))

    def particular(self, t: float) -> np.ndarray:
        """The periodic particular solution u_p(t) of the forced MOL system (read-only: a step's
        end is the next step's start, so the last few times are kept)."""
        return self._remembered(self._particular_cache, t, self._particular, limit=4)

    def _particular(self, t: float) -> np.ndarray:
        value = self.params.U0 + (self._z * self.phase(t)).real
        value.flags.writeable = False
        return value

    @staticmethod
    def poisson_band(a: float, k_max: int, support: np.ndarray | None = None) -> tuple[int, np.ndarray]:
        """Significant Poisson(a) weights a^k e^-a / k! for k in [0, k_max]: (first k, weights);
        ``support``: ``poisson_support(a, k_max)`` or beyond (a > 0) if computed already."""
        # Poisson(a) mass lies within a +- 40 sqrt(a) + 40 to far below WEIGHT_CUTOFF.
        spread = 40.0 * math.sqrt(a) + 40.0
        lo = max(0, int(a - spread))
        hi = min(k_max, int(a + spread) + 1)
        if lo > k_max:
            return 0, np.zeros(0)
        if not a > 0:
            w = (np.arange(lo, hi + 1) == 0).astype(float)
        else:
            w = poisson_weights(a, np.arange(lo, hi + 1)) if support is None else support[lo : hi + 1]
        keep = np.nonzero(w > Upwind1.WEIGHT_CUTOFF)[0]
        return (lo + keep[0], w[keep[0] : keep[-1] + 1]) if keep.size else (0, np.zeros(0))

    @staticmethod
    def _remembered(cache: dict, H: float, compute: Callable[[float], Any], limit: int = 64) -> Any:
        """compute(H), kept in ``cache`` per step size (or time) for the next steps (at most
        ``limit`` of them)."""
        value = cache.get(H)
        if value is None:
            if len(cache) > limit:
                cache.clear()
            value = cache[H] = compute(H)
        return value

    def operator(self, H: float) -> StepOperator:
        """The ``StepOperator`` of step size H (kept for the next steps)."""
        return self._remembered(self._operators, H, self._operator)

    def _operator(self, H: float) -> StepOperator:
        p = self.params
        support = poisson_support(self.c * H, p.n - 1)
        first, weights = self.poisson_band(self.c * H, p.n - 2, support)
        integrated = poisson_tail(self.c * H, p.n - 1, support) / self.c
        E = Exponential(p.n - 1, first, weights)
        if E.size <= Exponential.DENSE_LIMIT:   # the same E every time: a step's result never depends on the cache
            E = E.densified()
        step_phase = self.phase(H)
        growth = H if p.omega == 0.0 else (step_phase - 1.0) / (1j * p.omega)
        integral_phasor = self._z_nodes * growth          # node 0 (the inflow) has no state part
        integral_phasor[1:] -= lower_toeplitz(0, integrated, self._z)
        integral_constant = np.full(p.n, p.U0 * H)
        integral_constant[1:] = p.U0 * (H - integrated.cumsum())   # I_E 1: partial sums of the diagonals
        forcing_constant = p.U0 * (1.0 - E.apply(np.ones(p.n - 1)))
        forcing_phasor = self._z * step_phase - E.apply(self._z)
        held = None
        if E.dense is not None:   # I_E's rows j - 1 are node j's: its first column (zeros above) by one index
            N = p.n - 1
            held = np.zeros((N + p.n, N + 3))
            held[:N, :N] = E.dense
            held[N + 1:, :N] = np.concatenate([np.zeros(N - 1), integrated])[_toeplitz_index(N)]
            for rows, phasor, constant in ((slice(0, N), forcing_phasor, forcing_constant),
                                           (slice(N, None), integral_phasor, integral_constant)):
                held[rows, N] = phasor.real
                held[rows, N + 1] = -phasor.imag
                held[rows, N + 2] = constant
        return StepOperator(
            E, E.dense.dot if E.dense is not None else E.apply, np.ascontiguousarray(integrated[::-1]),
            forcing_constant=forcing_constant, forcing_phasor=forcing_phasor,
            integral_constant=integral_constant.tolist(), integral_phasor=integral_phasor.tolist(), held=held)

    def propagate(self, states: np.ndarray, t: float, H: float) -> np.ndarray:
        """Exact states at t + H from states at t: exp(M H) u(t) + u_p(t + H) - exp(M H) u_p(t)."""
        operator = self.operator(H)
        if operator.held is not None:
            return self._held_product(states, t, operator)[: self.params.n - 1]
        return self._advance(states, operator, self.phase(t))

    def _held_product(self, states: np.ndarray, t: float, operator: StepOperator) -> np.ndarray:
        """``operator.held`` v, v = (states, cos omega t, sin omega t, 1): the states at t + H,
        then the n node integrals (``StepOperator``)."""
        N = self.params.n - 1
        v = self._step_vector
        angle = self.params.omega * t
        v[:N] = states
        v[N] = math.cos(angle)
        v[N + 1] = math.sin(angle)
        return operator.held.dot(v)

    @staticmethod
    def _advance(states: np.ndarray, operator: StepOperator, phase: complex) -> np.ndarray:
        """exp(M H) u(t) + the step's forcing (``StepOperator``; phase = e^{i omega t})."""
        forcing = (operator.forcing_phasor * phase).real + operator.forcing_constant
        return operator.apply_exponential(states) + forcing

    @staticmethod
    def cell_integral(states: np.ndarray, cell: tuple[int, float, float], operator: StepOperator,
                      phase: complex) -> float:
        """int_0^H u(x, t + s) ds at a held x in cell (i, 1 - theta, theta) (``interpolation_weights``),
        exact: (1 - theta) J_i + theta J_(i+1) with the node integrals (node 0: the inflow)

            J_j = int_0^H u_j(t + s) ds = (I_E u(t))_j + the forcing's integral
                = (I_E row j) . states[:j] + integral_constant[j] + Re(integral_phasor[j] e^{i omega t})

        (``StepOperator``; phase = e^{i omega t}), the two nodes' terms written out (one call)."""
        i, w_lo, w_hi = cell
        weights, constant, phasor = operator.integrated_reversed, operator.integral_constant, operator.integral_phasor
        j, n = i + 1, weights.size   # I_E row j: the last j reversed diagonals
        return (w_lo * (float(weights[n - i:].dot(states[:i])) + constant[i] + (phasor[i] * phase).real)
                + w_hi * (float(weights[n - j:].dot(states[:j])) + constant[j] + (phasor[j] * phase).real))

    def held_cell(self, q: float) -> tuple[int, float, float]:
        """The cell (i, 1 - theta, theta) the field is read in at a held q (clamped into [0, L]
        by ``params.outside``), kept while q stays."""
        held, cell = self._held
        if q != held:   # a NaN q differs from itself: refused anew
            p = self.params
            cell = interpolation_weights(p.n, p.dx, clamp_position(q, p.L, p.outside)[0])
            self._held = (q, cell)
        return cell

    def node_values(self, deviation: np.ndarray, t: float, s: np.ndarray, nodes: tuple[int, int]) -> np.ndarray:
        """u_j(t + s) for the two grid nodes j in ``nodes`` (0 = the inflow) at each s > 0,
        exact, from the deviation u(t) - u_p(t): shape (len(s), 2)."""
        p = self.params
        s = np.asarray(s, dtype=float)
        out = np.empty((s.size, 2))
        a = self.c * s
        a_max = float(a.max())
        top = min(max(nodes) - 1, int(a_max + 40.0 * math.sqrt(a_max) + 40.0))  # beyond: < 1e-20
        poisson = poisson_weights(a, np.arange(top + 1))
        phase = np.exp(1j * p.omega * (t + s))
        for m, j in enumerate(nodes):
            if j == 0:
                out[:, m] = inflow(t + s, p.A, p.omega, p.U0)
            else:
                reach = min(j, top + 1)   # diagonals k < j reach node j
                out[:, m] = p.U0 + (self._z[j - 1] * phase).real + poisson[:, :reach] @ deviation[j - 1 :: -1][:reach]
        return out

    def field_integral(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> float:
        """int_0^H u(q(s), t + s) ds along the in-step path q(s) (``position_path``), in u s.

        A held q (both derivatives 0) is exact (``node_integral`` of the two nodes around q). A
        moving q is integrated piece by piece between node crossings (``path_pieces``; u is
        smooth on each) by Gauss-Legendre quadrature with 12 + 2 c H points per piece on exact
        node values: the integrand is a sum of exponentials in c s and sinusoids, integrated to
        about 1e-13.
        """
        return self._integral(states, t, H, q, q_der1, q_der2, self.operator(H), self.phase(t))

    def _integral(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float, q_der2: float,
                  operator: StepOperator, phase: complex) -> float:
        p = self.params
        if q_der1 == 0.0 and q_der2 == 0.0:
            return self.cell_integral(states, self.held_cell(q), operator, phase)
        deviation = states - self.particular(t)
        total = 0.0
        for piece in path_pieces(q, q_der1, q_der2, t, H, p):
            points, weights = _gauss_legendre(12 + 2 * math.ceil(self.c * (piece.end - piece.start)))
            half = 0.5 * (piece.end - piece.start)
            s = piece.start + half * (points + 1.0)
            i, w_lo, w_hi = piece.weights_at(s)   # one cell per piece: the same i throughout
            values = self.node_values(deviation, t, s, (i, i + 1))
            total += half * float(weights @ (values[:, 0] * w_lo + values[:, 1] * w_hi))
        return total

    def propagate_path(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> tuple[np.ndarray, float]:
        """(states at t + H, int_0^H u(q(s), t + s) ds): ``propagate`` and ``field_integral``
        with one ``StepOperator`` and phase (the one-way fluid's step does not depend on q; the
        integral does). Where the operator has ``held`` (E dense), one product of it gives the
        states at t + H and, for a held q, the two node integrals (``StepOperator``)."""
        operator = self._operators.get(H)
        if operator is None:
            operator = self.operator(H)
        if operator.held is not None:   # one product: u(t + H) and the node integrals
            N = self.params.n - 1
            y = self._held_product(states, t, operator)
            if q_der1 == 0.0 and q_der2 == 0.0:
                i, w_lo, w_hi = self.held_cell(q)
                return y[:N], w_lo * float(y[N + i]) + w_hi * float(y[N + i + 1])
            return y[:N], self._integral(states, t, H, q, q_der1, q_der2, operator, self.phase(t))
        phase = self.phase(t)
        return (self._advance(states, operator, phase),
                self._integral(states, t, H, q, q_der1, q_der2, operator, phase))


@functools.lru_cache(maxsize=64)
def _gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1]."""
    return np.polynomial.legendre.leggauss(points)


#: Registry: scheme -> implementation class (all offer rates, propagate).
SCHEMES: dict[Scheme, type[Upwind1]] = {Scheme.UPWIND1: Upwind1}


def nodes_with_inflow(states: np.ndarray, t: float, params: AdvectionParams) -> np.ndarray:
    """Prepend the inflow value U(t) to the n - 1 state nodes."""
    nodes = np.empty(params.n)
    nodes[0] = inflow(t, params.A, params.omega, params.U0)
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


def interpolate(nodes: Sequence[float] | np.ndarray, dx: float, x: float) -> float:
    """Field value at x in [0, L] by linear interpolation between the two nodes around it."""
    return interpolate_in_cell(nodes, interpolation_weights(len(nodes), dx, x))


def interpolate_in_cell(nodes: Sequence[float] | np.ndarray, cell: tuple[int, float, float]) -> float:
    """(1 - theta) nodes[i] + theta nodes[i + 1] in the cell (i, 1 - theta, theta) of a position
    (``interpolation_weights``): ``interpolate`` with the cell known."""
    i, w_lo, w_hi = cell
    return float(w_lo * nodes[i] + w_hi * nodes[i + 1])


def interpolate_cubic(nodes: Sequence[float] | np.ndarray, dx: float, x: float) -> float:
    """Field value at x in [0, L] by the cubic through the four nodes around it (nodes i - 1 ..
    i + 2 for x in cell i, shifted inwards at the ends; linear below 4 nodes).

    Lagrange form with s = x / dx - j0 the position in node spacings from the stencil's first
    node j0: u = sum_k u_(j0+k) prod_(m != k) (s - m) / (k - m), k, m = 0..3. Error O(dx^4) for
    a smooth field, and continuous in x; its slope jumps at nodes by O(dx^3) only, against O(dx)
    for linear interpolation, so u(q(t)) read this way has no kinks of the grid's size. The
    FMU's ``u_q_smooth``: a smooth companion of ``u_q`` for the coupling-error estimate.
    """
    n = len(nodes)
    if n < 4:
        return interpolate(nodes, dx, x)
    s = x / dx
    j0 = min(max(int(s) - 1, 0), n - 4)
    s -= j0
    u0, u1, u2, u3 = nodes[j0:j0 + 4]   # Python floats (a list of them) cost less than numpy scalars
    a, b, c, d = s, s - 1.0, s - 2.0, s - 3.0
    return (-u0 * b * c * d + u3 * a * b * c) / 6.0 + (u1 * a * c * d - u2 * a * b * d) / 2.0


def interpolation_weights(n: int, dx: float, x: float) -> tuple[int, float, float]:
    """(i, 1 - theta, theta): ``interpolate`` reads (1 - theta) nodes[i] + theta nodes[i + 1] at x."""
    s = x / dx
    i = min(int(s), n - 2)
    theta = s - i
    return i, 1.0 - theta, theta


def position_path(q: float, q_der1: float, q_der2: float) -> Callable[[float], float]:
    """The in-step position q(s) = q + q_der1 s + q_der2 s^2 / 2, s from the step's start."""
    return lambda s: q + q_der1 * s + 0.5 * q_der2 * s * s


def _crossings(q: float, q_der1: float, q_der2: float, H: float, nodes: np.ndarray) -> list[float]:
    """The s in (0, H) where q + q_der1 s + q_der2 s^2/2 equals one of the ``nodes`` (increasing).

    Only the nodes within the path's range over [0, H] (its ends and, if it turns inside the
    step, its vertex), widened by a relative 1e-9 for rounding, can be crossed: the roots of
    q_der2/2 s^2 + q_der1 s + (q - node) = 0 are computed for those alone, in floats."""
    if q_der1 == 0.0 and q_der2 == 0.0:   # held: crosses nothing
        return []
    ends = [q, q + q_der1 * H + 0.5 * q_der2 * H * H]
    if q_der2 != 0.0 and 0.0 < -q_der1 / q_der2 < H:
        ends.append(q - 0.5 * q_der1 * q_der1 / q_der2)
    low, high = min(ends), max(ends)
    margin = 1e-9 * (high - low + abs(low) + abs(high))
    first, last = np.searchsorted(nodes, (low - margin, high + margin))
    roots = []
    for node in nodes[first:last].tolist():
        gap = q - node
        if q_der2 == 0.0:
            roots.append(-gap / q_der1)
            continue
        disc = q_der1 * q_der1 - 2.0 * q_der2 * gap
        if disc >= 0.0:
            half = -0.5 * (q_der1 + math.copysign(1.0, q_der1) * math.sqrt(disc))   # the stable pair of formulas
            roots.append(half / (0.5 * q_der2))
            if half != 0.0:
                roots.append(gap / half)
    return [r for r in roots if 0.0 < r < H]


@dataclass(frozen=True)
class PathPiece:
    """A part [start, end] of a step (s from the step's start) on which the body stays in grid
    cell ``cell``, or is clamped at an end of [0, L] (``path`` None: the weights ``clamped``)."""

    start: float
    end: float
    cell: int
    dx: float
    path: tuple[float, float, float] | None  #: (q, q_der1, q_der2) of q(s) = q + q_der1 s + q_der2 s^2/2
    clamped: tuple[float, float] = (1.0, 0.0)  #: (1 - theta, theta) at the end, if clamped

    def weights_at(self, s: float | np.ndarray) -> tuple[int, Any, Any]:
        """(cell, 1 - theta, theta) at s (a float, or an array of them: arrays of weights), the
        interpolation at q(s): a straight line in q(s) on the piece, also just beyond it."""
        if self.path is None:
            return self.cell, *self.clamped
        q, q_der1, q_der2 = self.path
        theta = (q + q_der1 * s + 0.5 * q_der2 * s * s) / self.dx - self.cell
        return self.cell, 1.0 - theta, theta


def path_pieces(q: float, q_der1: float, q_der2: float, t: float, H: float,
                params: AdvectionParams) -> list[PathPiece]:
    """The step [0, H] cut where q(s) = q + q_der1 s + q_der2 s^2/2 crosses a grid node.

    With ``outside = 1`` a path that leaves [0, L] inside the step raises ModelError naming q
    and the time; with ``outside = 0`` the parts outside are clamped to the end.
    """
    p = params
    path = position_path(q, q_der1, q_der2)
    cuts = [0.0, H, *_crossings(q, q_der1, q_der2, H, p.grid)]
    cuts = sorted(set(cuts))
    pieces = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a <= 1e-15 * H:
            continue
        try:
            x_mid, outside = clamp_position(path(0.5 * (a + b)), p.L, p.outside)
        except ModelError as error:
            raise ModelError(f"{error} at t = {t + 0.5 * (a + b):.9g} inside the step (q_der1 = "
                             f"{q_der1!r}, q_der2 = {q_der2!r})") from None
        i, w_lo, w_hi = interpolation_weights(p.n, p.dx, x_mid)
        if outside:   # the clamped end: the weights do not move
            pieces.append(PathPiece(a, b, i, p.dx, None, (w_lo, w_hi)))
        else:
            pieces.append(PathPiece(a, b, i, p.dx, (q, q_der1, q_der2)))
    return pieces


class Sink:
    """The body's momentum taken out of the fluid at x (``two_way = 1``), for every equation:

        u_t + (flux)_x = -(F / mu) delta(x - q),   F = h u(q)

    On the grid the delta is spread over the two nodes around x with the interpolation weights
    w that read u(x) (``interpolation_weights``; w_0 on node 0, the inflow), divided by dx. With
    sigma = w restricted to the state nodes 1..n-1 and beta = -h / (mu dx) the states get

        du/dt += beta (w . nodes) sigma

    The share w_0 on node 0 (prescribed) is not applied: the boundary absorbs it, and the
    fluid's momentum balance counts it (``momentum_terms``). The term's Jacobian is
    beta sigma sigma^T, one eigenvalue beta |sigma|^2 with |sigma|^2 <= 1: its stiffness is at
    most |beta| (1/s, ``stiffness``).
    """

    def __init__(self, params: AdvectionParams) -> None:
        self.params = params
        self.beta = -params.h / (params.mu * params.dx)

    @property
    def stiffness(self) -> float:
        """|beta| = |h| / (mu dx): the largest decay (or growth) rate of the sink term, 1/s."""
        return abs(self.beta)

    def weights(self, x: float) -> tuple[float, np.ndarray]:
        """(w_0, sigma): the weight on the inflow node and the weights on the state nodes at x."""
        i, w_lo, w_hi = interpolation_weights(self.params.n, self.params.dx, x)
        return self.weights_in_cell(i, w_lo, w_hi)

    def weights_in_cell(self, i: int, w_lo: float, w_hi: float) -> tuple[float, np.ndarray]:
        """(w_0, sigma) for the weights (1 - theta, theta) on nodes i, i + 1."""
        sigma = np.zeros(self.params.n - 1)
        w0 = 0.0
        if i == 0:
            w0 = w_lo
        else:
            sigma[i - 1] = w_lo
        sigma[i] = w_hi
        return w0, sigma

    def force(self, nodes: np.ndarray, x: float) -> float:
        """F = h u(x): the force on the body (u read by ``interpolate``)."""
        return self.params.h * interpolate(nodes, self.params.dx, x)

    def rates(self, nodes: np.ndarray, x: float) -> np.ndarray:
        """The sink's part of du/dt of the states with the body at x (clamped into [0, L])."""
        return self.beta * interpolate(nodes, self.params.dx, x) * self.weights(x)[1]

    def momentum_terms(self, nodes: np.ndarray, x: float) -> dict[str, float]:
        """The sink's terms of the fluid's momentum balance: force = F = h u(x) (leaves the
        fluid) and boundary = w_0 F (the share on the prescribed node 0, which the fluid does
        not give)."""
        F = self.force(nodes, x)
        return {"force": F, "boundary": self.weights(x)[0] * F}

    def momentum(self, states: np.ndarray) -> float:
        """The fluid's momentum P = mu dx sum(u_i) over the state nodes 1..n-1."""
        return self.params.mu * self.params.dx * float(np.sum(states))


class TwoWay:
    """The linear MOL fluid with the body's momentum taken out at x (``Sink``).

    With w_0, sigma and beta as in ``Sink``:

        du/dt = M u + b U(t) + beta sigma (w . nodes) = (M + beta sigma sigma^T) u + (b + beta w_0 sigma) U(t)

    For a held x this is linear and time-invariant, forced by U = U0 + A sin(-omega t):
    ``propagate_held`` appends the oscillator (A sin(-omega t), A cos(-omega t)) (and, if
    U0 != 0, the constant 1) to the state and takes one matrix exponential of the
    (n + 2) x (n + 2) (or (n + 3) x (n + 3)) system (scipy.linalg.expm, exact to rounding;
    O(n^3) per step, as q changes every step). For a moving x(s) (``propagate_path``) the step
    is cut where x(s) crosses a grid node (the weights bend there) and each piece is integrated
    by scipy Radau at rtol 1e-12, atol 1e-14 with the exact (sparse) Jacobian.
    """

    RTOL = 1e-12
    ATOL = 1e-14

    def __init__(self, params: AdvectionParams) -> None:
        if params.scheme is not Scheme.UPWIND1:  # pragma: no cover - the only scheme so far
            raise ModelError(f"scheme = {int(params.scheme)} has no two-way coupling")
        self.params = params
        self.upwind = Upwind1(params)
        self.sink = Sink(params)
        self.M, self.b = self.upwind.matrices()
        from scipy import sparse  # LAZY_SCIPY

        self.M_sparse = sparse.csc_matrix(self.M)   # bidiagonal: Radau's Newton solves stay O(n)
        self.beta = self.sink.beta

    # -- the equations ---------------------------------------------------------------------
    def rates(self, nodes: np.ndarray, x: float) -> np.ndarray:
        """du/dt of the states with the body at x (already clamped into [0, L])."""
        return self.upwind.rates(nodes) + self.sink.rates(nodes, x)

    def momentum_rates(self, nodes: np.ndarray, x: float) -> dict[str, float]:
        """The terms of the fluid's momentum balance, P = mu dx sum(states) (``Sink.momentum``):

        dP/dt = inflow - outflow - force + boundary, with inflow = mu v U, outflow = mu v u_{n-1}
        (the upwind fluxes) and force, boundary from ``Sink.momentum_terms``.
        """
        p = self.params
        return {"inflow": p.mu * p.v * nodes[0], "outflow": p.mu * p.v * nodes[-1],
                **self.sink.momentum_terms(nodes, x)}

    def momentum(self, states: np.ndarray) -> float:
        """P = mu dx sum(u_i) over the state nodes 1..n-1."""
        return self.sink.momentum(states)

    # -- the steps -------------------------------------------------------------------------
    def generator(self, x: float) -> np.ndarray:
        """G of z' = G z, z = (states, A sin(-omega t), A cos(-omega t), J[, 1]), the body held at x.

        J' = w0 U + sigma . u = u(x, t): J(H) is the field's integral at x over the step. The
        constant 1 carries the base flow U0 and is there only if U0 != 0 (so that U0 = 0 is the
        base-flow-free system, bit for bit).
        """
        p = self.params
        w0, sigma = self.sink.weights(x)
        N = p.n - 1
        size = N + 3 + (p.U0 != 0.0)
        G = np.zeros((size, size))
        G[N + 2, :N] = sigma
        G[N + 2, N] = w0
        G[:N, :N] = self.M + self.beta * np.outer(sigma, sigma)
        G[:N, N] = self.b + self.beta * w0 * sigma
        omega = p.omega
        G[N, N + 1] = -omega   # A sin(-omega t)' = -omega A cos(-omega t)
        G[N + 1, N] = omega    # (A cos(-omega t))' = omega A sin(-omega t)
        if p.U0 != 0.0:        # U = U0 * 1 + A sin(-omega t): the constant enters as the sinusoid does
            G[:N, N + 3] = p.U0 * G[:N, N]
            G[N + 2, N + 3] = p.U0 * w0
        return G

    def propagate_held(self, states: np.ndarray, t: float, H: float, x: float) -> tuple[np.ndarray, float]:
        """(states at t + H, int_0^H u(x, t + s) ds) with the body held at x (clamped into
        [0, L]): one matrix exponential."""
        p = self.params
        N = p.n - 1
        z = np.concatenate([states, [p.A * math.sin(-p.omega * t), p.A * math.cos(-p.omega * t), 0.0],
                            [1.0] if p.U0 != 0.0 else []])
        from scipy import linalg  # LAZY_SCIPY

        end = linalg.expm(self.generator(x) * H) @ z
        return end[:N], float(end[N + 2])

    def propagate_path(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> tuple[np.ndarray, float]:
        """(states at t + H, int_0^H u(q(s), t + s) ds) with the body on q(s) = q + q_der1 s +
        q_der2 s^2/2: exact for a held q, else Radau per piece (``path_pieces``).

        The integral J (the impulse over h) rides along as one more state, J' = w0 U + sigma . u.
        The field is felt at clamp(q(s)) (``params.outside``; with ``outside = 1`` a path that
        leaves [0, L] inside the step raises ModelError naming q and the time).
        """
        if q_der1 == 0.0 and q_der2 == 0.0:
            return self.propagate_held(states, t, H, clamp_position(q, self.params.L, self.params.outside)[0])
        from scipy import integrate, sparse  # LAZY_SCIPY

        p = self.params
        N = p.n - 1
        y = np.append(np.asarray(states, dtype=float), 0.0)
        for piece in path_pieces(q, q_der1, q_der2, t, H, p):
            def rhs(s: float, z: np.ndarray, piece: PathPiece = piece) -> np.ndarray:
                w0, sigma = self.sink.weights_in_cell(*piece.weights_at(s))
                U = p.U0 + p.A * math.sin(-p.omega * (t + s))
                u = z[:N]
                felt = w0 * U + sigma @ u
                return np.append(self.M_sparse @ u + self.b * U + self.beta * felt * sigma, felt)

            def jac(s: float, z: np.ndarray, piece: PathPiece = piece) -> sparse.csc_matrix:
                sigma = self.sink.weights_in_cell(*piece.weights_at(s))[1]
                idx = np.flatnonzero(sigma)   # at most two nodes: the rank-one part is a 2x2 block
                rows, cols = np.meshgrid(idx, idx, indexing="ij")
                block = self.beta * np.outer(sigma[idx], sigma[idx])
                field = self.M_sparse + sparse.csc_matrix((block.ravel(), (rows.ravel(), cols.ravel())),
                                                          shape=self.M.shape)
                column = sparse.csc_matrix((N, 1))   # nothing depends on J
                return sparse.bmat([[field, column], [sparse.csr_matrix(sigma), None]], format="csc")

            solution = integrate.solve_ivp(rhs, (piece.start, piece.end), y, method="Radau", jac=jac,
                                           rtol=self.RTOL, atol=self.ATOL)
            if not solution.success:
                raise ModelError(f"two-way step at t = {t!r} failed: {solution.message}")
            y = solution.y[:, -1]
        return y[:N], float(y[N])
