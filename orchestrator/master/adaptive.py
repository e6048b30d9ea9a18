"""Adaptive macro step: the coupling-error estimate of a step and the PI step-size controller.

Two estimators (``Estimator``, ``--estimator``). The default, ``interface``, compares at the end
t1 of a step the interface values the exchange reads there with the values the master's
order-k extrapolation p predicted for t1 from the past, m = max_i |y_i(t1) - p_i(t1)|. p is the
polynomial the inputs of the step were made from, so m measures how far the trajectory the
FMUs were fed strays from the one they produced: the local coupling error, O(H^(k+1)). It is
sound with direct feedthrough because y(t1) comes from the exchange at t1 (with the ordered
exchange, the fluid's u_q is read at the body's new q), and it costs no extra doStep. Plain
Richardson extrapolation (step doubling) is not: with feedthrough the coupling error of a
step is not a smooth function of H of the assumed order (the exchange order and the held
inputs add terms of lower order; design.md section 2), and it doubles the cost. With output
derivatives (``--derivatives``) p is, for the signals that use them, the Taylor polynomial at
t0, which needs no earlier point: right after a change of step size the estimate is of order
k + 1 in the new step, where the history's polynomial misses by about H h_prev^k.

The second, ``balance`` (the idea of libcosim's energy-conserving ECCO, applied to a quantity
both sides count, ``orchestrator.master.balance``), needs a system that declares a balance
(advection-msd: the momentum the fluid hands the body) and takes the step's residual r: the
two sides' input mismatch integrated over the step. It sees only what crosses the balance: an
error in the q the fluid was given shows only through u(q).

What TOL bounds (``ErrorPer``, ``--error-per``):

    step (default):  err = m H / (k + 2) / TOL   or  |r| / TOL          order p = k + 2
    unit-time:       err = m / TOL               or  |r| / (H TOL)      order p = k + 1

"step" is the mismatch integrated over the step (it grows like s^(k+1) inside the step), the
share of the error the step adds; holding it equal in every step gives, for a given number
of steps, the smallest sum of those shares (the classical error-per-step argument). That sum
weighs every step's error alike, however it propagates, so where the solution leaves the step
little to adapt to, a fixed step of the same cost can be as accurate (docs/adaptive.md, "At loose TOL").
"unit-time" puts the same bound on every instant and spends more steps where the mismatch is
large.

Smooth companions (``SmoothEstimate``, ``--smooth-estimate auto|off``). An FMU may give, beside
an output X, an output X_smooth: the same quantity without the kinks of an interpolation grid
(our fluid's ``u_q_smooth``, the field at q by cubic instead of linear interpolation). With
``auto`` (the default) and k >= 2 the interface estimator measures the mismatch of X_smooth,
extrapolated from its own values at the same communication points, instead of X's. The
reason is the identity below: for k >= 2 the kinks' mismatches cancel on a uniform step and do
not accumulate, so what the step must control is the smooth part. For k <= 1 they do not
cancel (for linear extrapolation they sum to the first difference of the kink's ramp), so X
itself is used. ``off`` always uses X.

Ripple (``--ripple-time tau``, default 0: off), for interfaces without a smooth companion. An
interface can carry a fast ripple whose coupling errors cancel: advection-msd's u(q(t)) kinks
wherever q crosses a grid node (linear interpolation), about every dx/|q'| = 0.1 s. On a
uniform step the mismatch of the quadratic (k = 2) extrapolation is the third difference of
the signal, so a kink's mismatches over the k + 1 steps it touches sum to exactly zero, and
the fixed step keeps its order of about 3; the raw estimate, though, is dominated by that
ripple at small H (3.6x the mismatch of a fluid with 16x weaker kinks at H = 0.04 s), scales
like H^2 there, and makes the steps jitter, which breaks the cancellation (docs/adaptive.md, "Ripple
filter", has the measurements). With tau > 0 the signed per-step estimates e_n (a vector: one
per signal or balance) are summed with memory tau,

    I_n = exp(-H_n / tau) I_(n-1) + e_n,
    err = (1 - exp(-H_n / tau)) * max(|I_n|, |I_j| of the accepted points in (t1 - tau, t1]),

so ripple that cancels within tau does not count, a systematic error counts fully (a
constant e gives err = |e| at any H), and the max over the last tau keeps a momentary zero
of I from opening the step. tau = 0 is the raw estimate. Choose tau about one period of the
ripple (advection-msd: 0.1 s), shorter than the time the receiver takes to respond.

Controller (Gustafsson's PI, exponents for the order p of the estimate, setpoint err* =
``target``):

    H_next = H * (err* / err)^(0.7/p) * (err_prev / err*)^(0.4/p),   limited to [0.2, 5] x H

It settles at err = err* whatever p. The common form, H * safety * err^(-0.7/p) *
err_prev^(0.4/p), settles at err = safety^(p/0.3): with safety 0.9 that is 0.50 for the hold
(p = 2), 0.35 for k = 1 and 0.25 for k = 2, so TOL meant a different margin for every k.
err* = 0.25 is that old k = 2 setpoint. It leaves the estimate room to jump 4x in one step
before a rejection; advection-msd's k = 1 estimate jumps up to 3.6x from one step to the next
(TOL 1e-2). After a rejection the retry is H * max(0.1, safety * err^(-1/min(p, 2))), safety
0.9. err <= 1 accepts the step.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Sequence

import numpy as np

from ..errors import ConfigurationError, OrchestratorError
from .algorithms import MacroStep
from .balance import step_residual
from .exchange import OutputDerivatives
from .extrapolation import Predictor


class SmoothEstimate(Enum):
    """Whether the interface estimate uses the producers' ``X_smooth`` companions (``--smooth-estimate``)."""

    AUTO = "auto"  #: where an FMU has one, and the extrapolation order is at least 2
    OFF = "off"    #: the interface values themselves


class StepSizeError(OrchestratorError):
    """A step was rejected at the minimum step size."""


class ErrorPer(Enum):
    """What an estimate measures (``--error-per``): the error a step adds, or its rate."""

    #: the mismatch integrated over the step (interface: |y(t1) - p(t1)| H / (k + 2), as the
    #: mismatch grows like s^(k+1); balance: the residual itself), order k + 2. Equal shares per
    #: step: for a given number of steps the smallest accumulated error, hence the default.
    STEP = "step"
    #: the mismatch itself (interface) or the residual per unit time (balance), order k + 1
    UNIT_TIME = "unit-time"


class Estimator(Enum):
    """What the adaptive step controls (``--estimator``)."""

    INTERFACE = "interface"  #: the interface values at t1 against their extrapolation
    BALANCE = "balance"  #: the residual of the system's balances per unit time


@dataclass(frozen=True)
class StepControl:
    """Tolerance and step limits of an adaptive run (steps in s; None: a default)."""

    tolerance: float
    initial_step: float | None = None
    min_step: float | None = None
    max_step: float | None = None
    target: float = 0.25  #: the PI controller's setpoint err* (``PIController``), 0 < err* < 1
    safety: float = 0.9   #: the retry after a rejection aims at safety^min(p, 2)
    estimator: Estimator = Estimator.INTERFACE
    error_per: ErrorPer = ErrorPer.STEP
    ripple_time: float = 0.0  #: memory tau of the ripple filter in s (``RippleFilter``); 0 = off
    smooth_estimate: SmoothEstimate = SmoothEstimate.AUTO

    def reads_companions(self, extrapolation: int) -> bool:
        """Whether the estimate may use smooth companions: interface estimator, ``auto``, k >= 2."""
        return (self.estimator is Estimator.INTERFACE and self.smooth_estimate is SmoothEstimate.AUTO
                and extrapolation >= 2)

    def smooth_columns(self, macro_step: MacroStep) -> np.ndarray | None:
        """The output columns the interface estimate reads instead of the signals' own, or None
        (the interface must read the companions: ``Interface(..., companions=True)``)."""
        c = macro_step.c
        if not self.reads_companions(c.order) or np.array_equal(c.interface.smooth_columns,
                                                                 c.interface.signal_columns):
            return None
        return c.interface.smooth_columns

    def order(self, extrapolation: int) -> int:
        """The order in H of the estimate with extrapolation order k: k + 2 per step, k + 1 per unit time."""
        return extrapolation + (2 if self.error_per is ErrorPer.STEP else 1)

    def __post_init__(self) -> None:
        if not (isinstance(self.tolerance, (int, float)) and math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConfigurationError(f"--tolerance = {self.tolerance!r} must be a finite number > 0")
        for name, value in (("--initial-step", self.initial_step), ("--min-step", self.min_step),
                            ("--max-step", self.max_step)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} = {value!r} must be a finite number > 0")
        if not (isinstance(self.ripple_time, (int, float)) and math.isfinite(self.ripple_time)
                and self.ripple_time >= 0):
            raise ConfigurationError(f"--ripple-time = {self.ripple_time!r} must be a finite number >= 0 (s)")
        for name, value in (("target", self.target), ("safety", self.safety)):
            if not (isinstance(value, (int, float)) and 0 < value < 1):
                raise ConfigurationError(f"the step control's {name} = {value!r} must lie in (0, 1)")
        if self.min_step is not None and self.max_step is not None and self.min_step > self.max_step:
            raise ConfigurationError(f"--min-step = {self.min_step!r} is larger than --max-step = {self.max_step!r}")

    def steps_for(self, start: float, stop: float) -> tuple[float, float, float]:
        """(initial, minimum, maximum) step for the interval; defaults T/1000, T*1e-9, T/10."""
        T = stop - start
        h_max = self.max_step if self.max_step is not None else T / 10
        h_min = self.min_step if self.min_step is not None else min(T * 1e-9, h_max)
        h0 = self.initial_step if self.initial_step is not None else min(max(T / 1000, h_min), h_max)
        if not h_min <= h0 <= h_max:
            raise ConfigurationError(f"--initial-step = {h0!r} must lie between --min-step = {h_min!r} "
                                     f"and --max-step = {h_max!r}")
        return h0, h_min, h_max


@dataclass
class AdaptiveStats:
    """What an adaptive run did: the accepted steps (in order), rejections and doSteps."""

    steps: list[float] = field(default_factory=list)
    rejected: int = 0
    do_steps: int = 0

    @property
    def accepted(self) -> int:
        """Number of accepted steps."""
        return len(self.steps)


class PIController:
    """Step-size factors from the error estimates (err <= 1 accepts)."""

    GROW_MAX, SHRINK_MAX, REJECT_MIN = 5.0, 0.2, 0.1

    def __init__(self, order: int, target: float = 0.25, safety: float = 0.9) -> None:
        self.p = order
        self.target = target
        self.safety = safety
        self.previous: float | None = None

    def after_accept(self, error: float) -> float:
        """Factor for the next step after an accepted one with estimate ``error``."""
        error = max(error, 1e-10)
        factor = (self.target / error) ** (0.7 / self.p)
        if self.previous is not None:
            factor *= (self.previous / self.target) ** (0.4 / self.p)
        self.previous = error
        return min(self.GROW_MAX, max(self.SHRINK_MAX, factor))

    def after_reject(self, error: float) -> float:
        """Factor for the retry after a rejected step."""
        return max(self.REJECT_MIN, min(0.9, self.safety * error ** (-1.0 / min(self.p, 2))))


class CompanionHistory:
    """The smooth companions' values at the communication points, whose extrapolation the
    interface estimate compares with their values at a step's end (``StepControl.smooth_columns``);
    with ``--derivatives``, their output derivatives where their signals' are used."""

    def __init__(self, columns: np.ndarray, derivatives: OutputDerivatives, order: int) -> None:
        self.columns = columns
        self.derivatives = derivatives
        self.predictor = Predictor(len(columns), order)

    @classmethod
    def of(cls, control: StepControl, macro_step: MacroStep) -> CompanionHistory | None:
        """The history for ``control``'s estimate on this coupling, or None if it uses no companions."""
        columns = control.smooth_columns(macro_step)
        if columns is None:
            return None
        c = macro_step.c
        outputs = [c.interface.outputs[k] for k in columns]
        return cls(columns, OutputDerivatives(c.interface, outputs, c.derivatives.choice, c.order), c.order)

    def record(self, t: float, outputs: np.ndarray) -> None:
        """Keep the companions' values at communication point t (the start, then each accepted step)."""
        self.predictor.push(t, outputs[self.columns], self.derivatives.read())


def step_error(macro_step: MacroStep, control: StepControl, t0: float, t1: float, before: np.ndarray,
               balances: Sequence[tuple[int, int]] = (),
               companions: CompanionHistory | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Take one macro step; return the outputs at t1 and the signed estimates, scaled by TOL (see
    above): one per interface signal (``interface``) or per balance (``balance``).

    ``before`` are the outputs at t0; ``balances`` the output columns (received, given) of each
    balance (``balance.balance_columns``), used by ``Estimator.BALANCE``; ``companions`` the smooth
    companions whose mismatch stands for the signals' own (``CompanionHistory``).
    """
    c = macro_step.c
    H = t1 - t0
    per_step = control.error_per is ErrorPer.STEP
    if control.estimator is Estimator.BALANCE:
        outputs = macro_step.step(t0, t1)
        signed = np.array([step_residual(columns, before, outputs) for columns in balances])
        return outputs, signed / ((1.0 if per_step else H) * control.tolerance)
    columns, predictor = ((c.interface.signal_columns, c.predictor) if companions is None
                          else (companions.columns, companions.predictor))
    predicted = predictor.point(t1, t0, t1)
    outputs = macro_step.step(t0, t1)
    mismatch = np.asarray(outputs[columns], dtype=float) - predicted
    return outputs, mismatch * (H / (c.order + 2) if per_step else 1.0) / control.tolerance


class RippleFilter:
    """The scaled error err of a step from its signed estimates, with memory ``ripple_time``
    (the ripple filter above; 0: err = max |e|). ``error`` scores a trial step, ``accept``
    keeps its sum once the step is accepted."""

    def __init__(self, ripple_time: float) -> None:
        self.tau = ripple_time
        self._sum: np.ndarray | None = None     # I of the last accepted step
        self._recent: deque[tuple[float, float]] = deque()   # (t_j, max |I_j|) within tau
        self._trial: tuple[float, np.ndarray, float] | None = None   # (t1, I, max |I|) of the last trial

    def error(self, t1: float, H: float, signed: np.ndarray) -> float:
        """err of the step [t1 - H, t1] whose signed estimates are ``signed``."""
        decay = math.exp(-H / self.tau) if self.tau > 0 else 0.0
        total = signed if self._sum is None or decay == 0.0 else decay * self._sum + signed
        largest = float(np.max(np.abs(total))) if total.size else 0.0
        self._trial = (t1, total, largest)
        recent = max((m for t, m in self._recent if t > t1 - self.tau), default=0.0)
        return (1.0 - decay) * max(largest, recent)

    def accept(self) -> None:
        """The last scored step was accepted: its sum joins the memory."""
        assert self._trial is not None
        t1, self._sum, largest = self._trial
        if self.tau > 0:
            self._recent.append((t1, largest))
            while self._recent and self._recent[0][0] <= t1 - self.tau:
                self._recent.popleft()
