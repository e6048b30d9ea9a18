"""The execution: owns time (t_i = start + i H, never accumulated) and the observers.

``Execution`` initialises the slaves, exchanges at the start, then runs the macro step of the
chosen algorithm N times, handing the outputs of every communication point (including the
start) to each observer. ``simulate`` does all of it for a ``System`` of FMUs.
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol, Sequence

import numpy as np

from .adaptive import (AdaptiveStats, CompanionHistory, Estimator, PIController, RippleFilter, StepControl,
                       StepSizeError, step_error)
from ..errors import ConfigurationError
from ..systems.system import Balance, Connection, System
from .algorithms import Algorithm, Coupling, Iteration, Jacobi, StepStats, iterate_step, make_step
from .balance import balance_columns, check_shared, residuals
from .components import Slave, open_fmu, parameter_values
from .exchange import Exchange, ExchangeMode, InputPolynomial, Interface
from .extrapolation import Derivatives
from .native_loop import native_loop
from .variable_types import ValueType

#: A stop this close to a whole number of steps (relative to the interval) counts as whole.
WHOLE_STEPS_TOLERANCE = 1e-9


@dataclass(frozen=True)
class MasterOptions:
    """How the master couples: macro step, scheme, predictor, exchange, iteration."""

    step: float
    algorithm: Algorithm = Algorithm.JACOBI
    order: tuple[str, ...] | None = None
    extrapolation: int = 0
    exchange: ExchangeMode = ExchangeMode.ORDERED
    iteration: Iteration | None = None
    input_polynomial: InputPolynomial = InputPolynomial.AUTO
    derivatives: Derivatives = Derivatives.HISTORY  #: where the extrapolation's slopes come from

    def __post_init__(self) -> None:
        if not (isinstance(self.step, (int, float)) and math.isfinite(self.step) and self.step > 0):
            raise ConfigurationError(f"--step = {self.step!r} must be a finite number > 0")


def step_count(start: float, stop: float, step: float, step_option: str = "--step") -> int:
    """Number of steps N with start + N * step = stop (error if not a whole number).

    ``step_option`` names the step in the error messages (the command-line option).
    """
    for name, value in (("--start", start), ("--stop", stop)):
        if not math.isfinite(value):
            raise ConfigurationError(f"{name} = {value!r} is not a finite number")
    if not (math.isfinite(step) and step > 0):
        raise ConfigurationError(f"{step_option} = {step!r} must be a finite number > 0")
    if stop <= start:
        raise ConfigurationError(f"--stop = {stop!r} must be greater than --start = {start!r}")
    n = round((stop - start) / step)
    if n < 1 or abs(start + n * step - stop) > WHOLE_STEPS_TOLERANCE * (stop - start):
        n = max(n, 1)
        raise ConfigurationError(
            f"--stop - --start = {clean(stop - start)} is not a whole number of steps of {step_option} = {step!r} "
            f"(nearest: {n} steps, stop = {clean(start + n * step)})")
    return n


def clean(x: float) -> str:
    """A computed number as the user would write it: its repr at 12 significant digits, so that
    the rounding of the arithmetic does not show (49.949999999999996 -> 49.95)."""
    return repr(float(f"{x:.12g}"))


def fixed_step_times(start: float, stop: float, step: float) -> list[float]:
    """The communication points start + i * step, i = 0 .. N, of a fixed step (``step_count``)."""
    return [start + i * step for i in range(step_count(start, stop, step) + 1)]


def check_step_times(times: Sequence[float], source: str) -> list[float]:
    """Given communication points as floats: at least two, finite, strictly increasing
    (ConfigurationError naming ``source``, e.g. the file they came from, and the bad entry)."""
    values = [float(t) for t in times]
    if len(values) < 2:
        raise ConfigurationError(f"{source}: needs at least two times (the start and the stop), has {len(values)}")
    for i, t in enumerate(values):
        if not math.isfinite(t):
            raise ConfigurationError(f"{source}: time {i} = {t!r} is not a finite number")
        if i and t <= values[i - 1]:
            raise ConfigurationError(f"{source}: time {i} = {t!r} s does not come after time {i - 1} = "
                                     f"{values[i - 1]!r} s (the times must increase)")
    return values


#: Why a run with unequal macro steps is refused (FMI: canHandleVariableCommunicationStepSize).
VARIABLE_STEP = ('{option} varies the macro step, which the FMU of {{names}} does not allow '
                 '(canHandleVariableCommunicationStepSize="false"): use a fixed --step')


def require(slaves: Sequence[Slave], capability: str, message: str) -> None:
    """ConfigurationError ``message`` (with ``{names}``: the components whose FMU lacks
    ``capability``, a Slave attribute; components without the attribute, e.g. mocks, have it)."""
    missing = [s.name for s in slaves if not getattr(s, capability, True)]
    if missing:
        raise ConfigurationError(message.format(names=", ".join(missing)))


def evenly_spaced(times: Sequence[float]) -> bool:
    """Whether the communication points are start + i H up to rounding (relative 1e-9 of H)."""
    steps = np.diff(np.asarray(times, dtype=float))
    return bool(np.all(np.abs(steps - steps[0]) <= 1e-9 * steps[0]))


class Observer(Protocol):
    """Receives the outputs at every communication point. An observer may also have a method
    ``initialized(slaves)``: ``simulate`` calls it once every FMU is initialised, before the
    first exchange (e.g. to read fixed values such as a field's grid)."""

    def start(self, columns: Sequence[str], n_points: int | None) -> None:
        """Called once before the first point (``n_points`` None: not known, adaptive step)."""

    def observe(self, index: int, t: float, outputs: Sequence[Any]) -> None:
        """Outputs (in ``columns`` order) at communication point ``index``, time t: a new
        sequence each time, which the observer may keep but must not change. After a macro
        step of ``Execution.run`` (not iterated) where every output is Real it is the list of
        floats the exchange read (no array built per step); otherwise, and at the start, an
        array (of objects if ``Interface.objects``). ``stack_rows`` makes one table of them."""


class BlockObserver(Observer, Protocol):
    """An observer that may also take the points in blocks (``observe_block``), after they
    were reached rather than at each one: the fixed-step loop in C (``native_loop``) runs
    only when every observer is one, and hands them all its points in one block when it
    ends (also when a step fails or Ctrl-C stops it)."""

    def observe_block(self, first: int, times: np.ndarray, outputs: np.ndarray) -> None:
        """Points first, first + 1, ... at ``times`` (s), their outputs one row each (float64)."""


def stack_rows(rows: Sequence[Sequence[Any]], width: int) -> np.ndarray:
    """The outputs an observer kept (``Observer.observe``) as one array, a row per point."""
    return np.array(rows) if rows else np.zeros((0, width))


class Recorder:
    """Keeps every communication point in memory (fixed or variable spacing; a BlockObserver)."""

    def __init__(self) -> None:
        self.columns: list[str] = []
        self._times: list[float] = []
        self._rows: list[Sequence[Any]] = []
        self._blocks: list[tuple[np.ndarray, np.ndarray]] = []  #: (times, values), the points in order

    def start(self, columns: Sequence[str], n_points: int | None) -> None:
        self.columns = list(columns)
        self._times, self._rows, self._blocks = [], [], []

    def observe(self, index: int, t: float, outputs: Sequence[Any]) -> None:
        self._times.append(t)
        self._rows.append(outputs)

    def observe_block(self, first: int, times: np.ndarray, outputs: np.ndarray) -> None:
        self._keep_rows()
        self._blocks.append((times, outputs))

    def _keep_rows(self) -> None:
        """The points observed one by one so far as a block."""
        if self._rows:
            self._blocks.append((np.array(self._times), stack_rows(self._rows, len(self.columns))))
            self._times, self._rows = [], []

    def _as_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) of every point so far, the blocks joined into one (kept for the next call)."""
        self._keep_rows()
        if len(self._blocks) != 1:
            times = np.concatenate([t for t, _ in self._blocks]) if self._blocks else np.zeros(0)
            values = (np.concatenate([v for _, v in self._blocks]) if self._blocks
                      else stack_rows([], len(self.columns)))
            self._blocks = [(times, values)]
        return self._blocks[0]

    @property
    def times(self) -> np.ndarray:
        """Time of each communication point, s."""
        return self._as_arrays()[0]

    @property
    def values(self) -> np.ndarray:
        """One row per communication point, one column per output."""
        return self._as_arrays()[1]

    def column(self, name: str) -> np.ndarray:
        """The recorded values of one output ``component.variable``."""
        try:
            return self.values[:, self.columns.index(name)]
        except ValueError:
            raise ConfigurationError(f"no recorded output {name!r} (outputs: {', '.join(self.columns)})") from None


@dataclass
class RunResult:
    """A finished run: the recorder, the algorithm's statistics and the wall time."""

    recorder: Recorder
    stats: StepStats
    wall_s: float
    steps: int
    polynomial: bool = False  #: inputs were set as in-step polynomials where an FMU accepts them
    adaptive: AdaptiveStats | None = None  #: accepted steps and rejections of an adaptive run
    balances: tuple[Balance, ...] = ()  #: the system's balances (``balance_residuals``)
    column_types: tuple[ValueType, ...] = ()  #: the type of each recorded column (``Recorder.columns``)
    #: the signals extrapolated from their FMUs' output derivatives, e.g. ``body.q (orders 1-2)``
    derivatives: tuple[str, ...] = ()

    def balance_residuals(self) -> dict[str, np.ndarray]:
        """Per balance, its residual per communication point (0 at the start, N s for momentum)."""
        rec = self.recorder
        return {b.name: residuals(b, rec.columns, rec.values) for b in self.balances}


class Execution:
    """Runs a coupling of initialised slaves from start to stop."""

    def __init__(self, slaves: Sequence[Slave], connections: Sequence[Connection], options: MasterOptions,
                 balances: Sequence[Balance] = (), companions: bool = False) -> None:
        """``companions``: read the outputs' smooth companions too (``Interface``)."""
        self.options = options
        self.interface = Interface(slaves, connections, companions)
        self.balances = tuple(balances)
        if options.iteration is not None:
            require(slaves, "can_rollback", "--iterate needs get/setFMUstate, which {names} lacks")
            for s in slaves:
                s.may_roll_back = True
        self.exchange = Exchange(self.interface, options.exchange, allow_loops=options.iteration is not None)
        self.coupling = Coupling(self.interface, self.exchange, options.extrapolation, options.input_polynomial,
                                 options.derivatives)
        self.macro_step = make_step(options.algorithm, self.coupling, options.order)

    def run(self, times: Sequence[float], observers: Sequence[Observer],
            nominal_step: float | None = None) -> StepStats:
        """Exchange at times[0], then one macro step to each later time; every point goes to
        every observer. ``nominal_step``: the step H if the times are start + i H (fixed step)."""
        self.coupling.nominal_step = nominal_step
        if nominal_step is None and not evenly_spaced(times):
            require(self.interface.slaves, "variable_step",
                    VARIABLE_STEP.format(option="--step-times with unequal steps"))
        for o in observers:
            o.start(self.interface.columns, len(times))
        outputs = self._initial_exchange()
        self._observe(observers, 0, times[0], outputs)
        iteration = self.options.iteration
        if iteration is None and isinstance(self.macro_step, Jacobi) and not self.macro_step.uses_history:
            loop = native_loop(self.exchange, observers)  # the hold's loop in C, where it can run it
            if loop is not None:
                steps = loop.run(times, self.coupling.step_size, observers)
                self.coupling.stats.do_steps += steps * len(self.interface.slaves)
                return self.coupling.stats
        if iteration is not None:
            step: Callable[[float, float], Sequence[Any]] = functools.partial(iterate_step, self.macro_step,
                                                                              iteration)
        else:  # the observers take the floats as read where they are all floats: no array per step
            step = self.macro_step.step_values if self.exchange.all_real else self.macro_step.step
        # the loop's hot path: the history is recorded only if something extrapolates from it
        record = self.coupling.record if iteration is not None or self.macro_step.uses_history else None
        observing = [o.observe for o in observers]
        for i in range(1, len(times)):
            t1 = times[i]
            outputs = step(times[i - 1], t1)
            if record is not None:
                record(t1, outputs)
            for observe in observing:
                observe(i, t1, outputs)
        return self.coupling.stats

    def run_adaptive(self, start: float, stop: float, control: StepControl,
                     observers: Sequence[Observer]) -> AdaptiveStats:
        """Exchange at start, then accepted macro steps of controlled size up to stop.

        Each step is checked by ``adaptive.step_error``; a rejected step restores every
        slave's state (get/setFMUstate) and is retried smaller; the PI controller sets the
        next step. The clock is t_{i+1} = t_i + H_i, the last step cut to land on stop.
        """
        if self.options.iteration is not None:
            raise ConfigurationError("--adaptive and --iterate cannot be combined (both use --tolerance)")
        require(self.interface.slaves, "can_rollback", "--adaptive needs get/setFMUstate, which {names} lacks")
        require(self.interface.slaves, "variable_step", VARIABLE_STEP.format(option="--adaptive"))
        for s in self.interface.slaves:
            s.may_roll_back = True
        H, h_min, h_max = control.steps_for(start, stop)
        balances = [balance_columns(b, self.interface.columns) for b in self.balances]
        if control.estimator is Estimator.BALANCE and not balances:
            raise ConfigurationError("--estimator balance: the system declares no balance "
                                     "(advection-msd's is the momentum the fluid hands the body)")
        self.coupling.nominal_step = None
        controller = PIController(control.order(self.options.extrapolation), control.target, control.safety)
        ripple = RippleFilter(control.ripple_time)
        companions = CompanionHistory.of(control, self.macro_step)
        stats = AdaptiveStats()
        for o in observers:
            o.start(self.interface.columns, None)
        before = self._initial_exchange()
        self._observe(observers, 0, start, before)
        if companions is not None:
            companions.record(start, before)
        t, slaves, c = start, self.interface.slaves, self.coupling
        while stop - t > WHOLE_STEPS_TOLERANCE * (stop - start):
            H = min(H, h_max, stop - t)
            if stop - (t + H) < h_min:  # no sliver of a last step
                H = stop - t
            t1 = stop if H == stop - t else t + H
            if t1 <= t:
                raise StepSizeError(f"the step {H:g} s is below the time resolution at t = {t!r} s "
                                    "(raise --min-step)")
            states = [s.get_state() for s in slaves]
            try:
                outputs, signed = step_error(self.macro_step, control, t, t1, before, balances, companions)
                error = ripple.error(t1, t1 - t, signed)
                if error <= 1.0:
                    ripple.accept()
                    if companions is not None:
                        companions.record(t1, outputs)
                    t, before = t1, outputs
                    stats.steps.append(H)
                    self._observe(observers, len(stats.steps), t, outputs)
                    H = max(h_min, H * controller.after_accept(error))
                    continue
                stats.rejected += 1
                if H <= h_min * (1 + 1e-12):
                    raise StepSizeError(
                        f"step rejected at the minimum step {h_min:g} s at t = {t:.9g} s: estimated "
                        f"coupling error {error * control.tolerance:.3g} > --tolerance {control.tolerance:g} "
                        f"({control.estimator.value} estimator; raise --tolerance or lower --min-step)")
                for s, state in zip(slaves, states):
                    s.set_state(state)
                c.interface.forget_inputs()  # the restored states hold their own input values
                H = max(h_min, H * controller.after_reject(error))
            finally:
                for s, state in zip(slaves, states):
                    s.free_state(state)
        stats.do_steps = c.stats.do_steps
        return stats

    def _initial_exchange(self) -> np.ndarray:
        """The exchange at the start; with iteration on, repeated until an algebraic loop settles."""
        outputs = self.exchange.run()
        iteration = self.options.iteration
        if iteration is not None:
            for _ in range(iteration.max_iterations - 1):
                previous, outputs = outputs, self.exchange.run()
                if self.interface.largest_change(previous, outputs) <= iteration.tolerance:
                    break
        return outputs

    def _observe(self, observers: Sequence[Observer], index: int, t: float, outputs: Sequence[Any]) -> None:
        self.coupling.record(t, outputs)
        for o in observers:
            o.observe(index, t, outputs)


@contextlib.contextmanager
def opened(system: System) -> Iterator[list[Slave]]:
    """The system's FMUs instantiated, their structural parameters set (and freed again on exit)."""
    slaves: list[Slave] = []
    try:
        for c in system.components:
            slaves.append(open_fmu(c.name, c.fmu, c.parameters))
        yield slaves
    finally:
        for s in slaves:
            s.close()


def simulate(system: System, options: MasterOptions, start: float | None = None, stop: float | None = None,
             observers: Sequence[Observer] = (), control: StepControl | None = None,
             times: Sequence[float] | None = None) -> RunResult:
    """Co-simulate ``system`` with ``options`` from start to stop (defaults: its experiment).

    With ``control`` the macro step is adaptive; with ``times`` the communication points are
    these (``check_step_times``; start and stop, if given, must be the first and the last).
    In both cases ``options.step`` is not used.
    """
    if times is not None:
        if control is not None:
            raise ConfigurationError("--adaptive and --step-times cannot be combined (both set the steps)")
        times = check_step_times(times, "--step-times")
        for name, given, which, t in (("--start", start, "first", times[0]), ("--stop", stop, "last", times[-1])):
            if given is not None and given != t:
                raise ConfigurationError(f"{name} = {given!r} differs from the step times' {which}, {t!r}")
        start, stop = times[0], times[-1]
    start = system.start if start is None else start
    stop = system.stop if stop is None else stop
    if stop is None:
        raise ConfigurationError(f"system {system.name!r} has no stop time: give --stop")
    nominal_step = None  # the fixed step, if the steps are one: start + i H
    if control is not None:
        control.steps_for(start, stop)
    elif times is None:
        times, nominal_step = fixed_step_times(start, stop, options.step), options.step
    recorder = Recorder()
    began = time.perf_counter()
    with opened(system) as slaves:
        parameters = [parameter_values(s, c.parameters) for s, c in zip(slaves, system.components)]
        defaults = {c.name: {n: v.start for n, v in s.variables.items()} for s, c in zip(slaves, system.components)}
        values = {c.name: {**defaults[c.name], **given} for c, given in zip(system.components, parameters)}
        for balance in system.balances:
            check_shared(balance, values, defaults)
        companions = control is not None and control.reads_companions(options.extrapolation)
        execution = Execution(slaves, system.connections, options, system.balances, companions)
        for slave, given in zip(slaves, parameters):
            slave.initialize(start, stop, given)
        for o in observers:
            if hasattr(o, "initialized"):
                o.initialized(slaves)
        adaptive = None
        if control is None:
            stats = execution.run(times, [recorder, *observers], nominal_step)
        else:
            adaptive = execution.run_adaptive(start, stop, control, [recorder, *observers])
            stats = execution.coupling.stats
    steps = len(times) - 1 if adaptive is None else adaptive.accepted
    return RunResult(recorder, stats, time.perf_counter() - began, steps, execution.coupling.polynomial, adaptive,
                     system.balances, tuple(execution.interface.column_types),
                     tuple(execution.coupling.derivatives.used()))
