"""Coupling-step studies: every (scheme, step) run against a reference.

A study co-simulates one system with each combination of algorithm, extrapolation order and
exchange at each macro step, measures the error of each compared output (``body.q`` by
default) against the reference at the communication points (max and RMS), fits convergence
orders over the asymptotic range, and for
the MOL system adds an error budget: the coupling error (co-simulation against ``pde-ode`` of
the same n) beside the spatial discretisation error (``pde-ode`` against ``characteristics``)
for n = 20, 40, 80, 160. Runs are tasks for a ``runners.Runner`` (local processes or Dask).

The reference (``reference_choice``) is a monolithic model, solved once; the co-simulation's
own limit (``self``: ``SELF_SCHEME`` refined beyond the finest step and Richardson-extrapolated,
``self_reference``); or a table from a CSV file (``tabulated``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from ..errors import ConfigurationError
from ..master.adaptive import Estimator, SmoothEstimate, StepControl
from ..master.algorithms import Algorithm
from ..master.exchange import ExchangeMode, InputPolynomial
from ..master.execution import MasterOptions, RunResult, simulate, step_count
from ..references import models as references
from ..references.choice import ReferenceSource, label_of, monolithic_variable
from ..references.compare import Error, error_of
from ..references.models import ReferenceModel
from ..references.self_reference import Level, SelfReference, SelfRefinement, refinement_steps, self_reference
from ..references.tabulated import Trajectory
from ..systems.system import Component, Endpoint, System
from .runners import Runner, TaskFailure

#: Grid (s) on which the budget compares the two references with each other.
BUDGET_GRID = 0.01
#: A local order this far from the mean of the range so far ends the asymptotic range.
ASYMPTOTIC_SPREAD = 0.3


@dataclass(frozen=True)
class Scheme:
    """A coupling scheme: algorithm, extrapolation order and exchange."""

    algorithm: Algorithm
    extrapolation: int
    exchange: ExchangeMode
    input_polynomial: InputPolynomial = InputPolynomial.AUTO

    @property
    def label(self) -> str:
        """Short name, e.g. ``jacobi k=1 ordered`` (`` averages`` when polynomials are off)."""
        suffix = {InputPolynomial.AUTO: "", InputPolynomial.OFF: " averages", InputPolynomial.ON: " polynomial"}
        return f"{self.algorithm.value} k={self.extrapolation} {self.exchange.value}{suffix[self.input_polynomial]}"

    def options(self, step: float, order: tuple[str, ...] | None) -> MasterOptions:
        """MasterOptions for this scheme at macro step ``step``."""
        return MasterOptions(step=step, algorithm=self.algorithm, extrapolation=self.extrapolation,
                             exchange=self.exchange, input_polynomial=self.input_polynomial,
                             order=order if self.algorithm is Algorithm.GAUSS_SEIDEL else None)


# -- tasks -----------------------------------------------------------------------------------
#: The share of a run's first macro steps that ``StepClock`` leaves out as warm-up.
WARM_UP_FRACTION = 0.1
#: Into how many consecutive blocks ``StepClock`` splits the rest, to take the median block.
TIMING_BLOCKS = 5


class StepClock:
    """An observer that times the macro steps of a run (between communication points) by the
    CPU time of the thread stepping the FMUs, for the cost of the stepping in a warm process on
    an idle machine.

    ``warm_seconds``: the steps after the first ``WARM_UP_FRACTION`` of them (first calls,
    imports, caches) are split into ``TIMING_BLOCKS`` consecutive blocks, repeated timings of
    the same work; the median block's CPU time per step, times the number of steps. A run's
    wall time (``wall_s``) also holds loading the FMUs, a fresh worker's first calls and the
    time the shared machine gave to other processes and threads (on a loaded machine most of
    it); the thread's CPU time counts none of these and equals the steps' wall time when the
    machine is idle (the FMUs step in the caller's thread, numpy's BLAS single-threaded:
    ``OPENBLAS_NUM_THREADS=1``); the median block leaves out a burst of disturbance that
    remains (cache and core sharing), and unlike a median step it keeps the cost of the
    occasional heavier step (and of rejected adaptive steps). No extra run is made.
    """

    def __init__(self, clock: Callable[[], float] = time.thread_time) -> None:
        self.clock = clock
        self.stamps: list[float] = []

    def start(self, columns: Sequence[str], n_points: int | None) -> None:
        self.stamps = []

    def observe(self, index: int, t: float, outputs: Sequence[Any]) -> None:
        self.stamps.append(self.clock())

    def warm_seconds(self) -> float:
        """The median block's time per step times every step timed; NaN if no step was timed."""
        steps = len(self.stamps) - 1
        if steps < 1:
            return math.nan
        first = int(steps * WARM_UP_FRACTION)
        edges = np.unique(np.linspace(first, steps, min(TIMING_BLOCKS, steps - first) + 1).round().astype(int))
        stamps = np.asarray(self.stamps)
        per_step = np.diff(stamps[edges]) / np.diff(edges)
        return float(np.median(per_step)) * steps


@dataclass(frozen=True)
class CosimOutcome:
    """What a co-simulation task returns: the task's outputs at the communication points, its
    cost and the FMUs' warnings (kept for the report instead of flooding the terminal)."""

    values: Mapping[str, np.ndarray]
    wall_s: float
    do_steps: int
    warnings: tuple[str, ...] = ()
    polynomial: bool = False  #: inputs were set as in-step polynomials (some FMU accepts them)
    balance: BalanceSummary | None = None  #: the system's first balance, if it declares one
    times: np.ndarray | None = None  #: the communication points (kept for the self reference's levels)
    warm_step_s: float = math.nan  #: ``StepClock.warm_seconds``: the stepping's cost, warm

    @property
    def q(self) -> np.ndarray:
        """body.q (the error budget's output)."""
        return self.values["body.q"]


@dataclass(frozen=True)
class BalanceSummary:
    """A run's balance residual (``orchestrator.master.balance``): largest per step and the sum."""

    name: str
    largest: float
    total: float

    @classmethod
    def of(cls, result: RunResult) -> BalanceSummary | None:
        """The first balance of a finished run, or None if the system declares none."""
        for name, residual in result.balance_residuals().items():
            return cls(name, float(np.max(np.abs(residual))), float(np.sum(residual)))
        return None


@dataclass(frozen=True)
class CosimTask:
    """Co-simulate ``system`` with ``scheme`` at ``step`` (optionally with the fluid's n set)."""

    system: System
    scheme: Scheme
    step: float
    start: float
    stop: float
    order: tuple[str, ...] | None = None
    n: int | None = None
    outputs: tuple[str, ...] = ("body.q",)  #: what the outcome keeps
    keep_times: bool = False

    def run(self) -> CosimOutcome:
        system = self.system
        if self.n is not None:
            system = system.with_parameters({Endpoint("fluid", "n"): self.n})
        clock = StepClock()
        with captured_warnings() as warnings:
            result = simulate(system, self.scheme.options(self.step, self.order), start=self.start, stop=self.stop,
                              observers=[clock])
        values = {name: result.recorder.column(name).copy() for name in self.outputs}
        return CosimOutcome(values, result.wall_s, result.stats.do_steps, tuple(warnings), result.polynomial,
                            BalanceSummary.of(result), result.recorder.times.copy() if self.keep_times else None,
                            clock.warm_seconds())

    def fmu_paths(self) -> list[Path]:
        return [c.fmu for c in self.system.components]

    def with_fmus(self, local: Mapping[str, Path]) -> CosimTask:
        return replace(self, system=with_local_fmus(self.system, local))


@dataclass(frozen=True)
class ReferenceOutcome:
    """A reference's q sampled on each requested grid (keyed by grid step) and its cost."""

    q: dict[float, np.ndarray]
    wall_s: float
    q_max: float
    picture: ModelPicture | None = None
    values: dict[float, dict[str, np.ndarray]] = field(default_factory=dict)  #: compared outputs per grid


@dataclass(frozen=True)
class ModelPicture:
    """The monolithic model on a grid of ``PICTURE_STEP``: the body, and the field (pde-ode)."""

    times: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    x: np.ndarray | None = None  #: grid, m (None: the model has no field)
    field: np.ndarray | None = None  #: one row per time, one column per node


#: Time step (s) of the study's pictures of the monolithic model.
PICTURE_STEP = 0.05


@dataclass(frozen=True)
class ReferenceTask:
    """Solve a reference model once and sample q on the grids start + i * h for each h
    (``picture``: also the body and the field every ``PICTURE_STEP`` for the report)."""

    model: ReferenceModel
    start: float
    stop: float
    grids: tuple[float, ...]
    overrides: tuple[tuple[str, float | int], ...] = ()
    picture: bool = False
    compare: tuple[tuple[str, str], ...] = ()  #: (output, model variable) to sample on each grid

    def run(self) -> ReferenceOutcome:
        began = time.perf_counter()
        solution = references.solve(self.model, stop=self.stop, start=self.start, overrides=dict(self.overrides))
        samples = {h: solution.sample(grid(self.start, self.stop, h)) for h in self.grids}
        q = {h: sample["q"] for h, sample in samples.items()}
        values = {h: {output: sample[variable] for output, variable in self.compare} for h, sample in samples.items()}
        picture = None
        if self.picture:
            times = np.arange(self.start, self.stop + 1e-9, PICTURE_STEP)
            body = solution.sample(times)
            x, field = solution.field(times) if self.model is ReferenceModel.PDE_ODE else (None, None)
            picture = ModelPicture(times, body["q"], body["qdot"], x, field)
        return ReferenceOutcome(q, time.perf_counter() - began, solution.q_max, picture, values)

    def fmu_paths(self) -> list[Path]:
        return []

    def with_fmus(self, local: Mapping[str, Path]) -> ReferenceTask:
        return self


@contextlib.contextmanager
def captured_warnings() -> Iterator[list[str]]:
    """Collect the FMUs' log warnings (logger ``orchestrator.fmu``) instead of printing them."""
    messages: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            messages.append(record.getMessage())

    fmu_log = logging.getLogger("orchestrator.fmu")
    handler, propagate = Collect(logging.WARNING), fmu_log.propagate
    fmu_log.addHandler(handler)
    fmu_log.propagate = False
    try:
        yield messages
    finally:
        fmu_log.removeHandler(handler)
        fmu_log.propagate = propagate


@dataclass(frozen=True)
class AdaptiveOutcome:
    """What an adaptive co-simulation task returns."""

    times: np.ndarray
    q: np.ndarray
    wall_s: float
    do_steps: int
    accepted: int
    rejected: int
    warm_step_s: float = math.nan  #: ``StepClock.warm_seconds`` of every step tried


@dataclass(frozen=True)
class AdaptiveTask:
    """Co-simulate ``system`` with ``scheme`` and an adaptive step at ``tolerance``."""

    system: System
    scheme: Scheme
    tolerance: float
    start: float
    stop: float
    order: tuple[str, ...] | None = None
    estimator: Estimator = Estimator.INTERFACE
    ripple_time: float = 0.0
    smooth_estimate: SmoothEstimate = SmoothEstimate.AUTO
    output: str = "body.q"  #: the output whose error is measured

    def run(self) -> AdaptiveOutcome:
        control = StepControl(self.tolerance, estimator=self.estimator, ripple_time=self.ripple_time,
                              smooth_estimate=self.smooth_estimate)
        clock = StepClock()
        with captured_warnings():
            result = simulate(self.system, self.scheme.options(1.0, self.order), start=self.start, stop=self.stop,
                              control=control, observers=[clock])
        assert result.adaptive is not None
        return AdaptiveOutcome(result.recorder.times.copy(), result.recorder.column(self.output).copy(), result.wall_s,
                               result.stats.do_steps, result.adaptive.accepted, result.adaptive.rejected,
                               clock.warm_seconds())

    fmu_paths = CosimTask.fmu_paths

    def with_fmus(self, local: Mapping[str, Path]) -> AdaptiveTask:
        return replace(self, system=with_local_fmus(self.system, local))


@dataclass(frozen=True)
class AdaptiveRow:
    """One adaptive run of the study."""

    scheme: Scheme
    tolerance: float
    error_max: float = math.nan
    error_rms: float = math.nan
    wall_s: float = math.nan
    do_steps: int = 0
    accepted: int = 0
    rejected: int = 0
    failure: str | None = None
    estimator: Estimator = Estimator.INTERFACE
    ripple_time: float = 0.0  #: s; 0 = the raw estimate
    smooth_estimate: SmoothEstimate = SmoothEstimate.AUTO
    warm_step_s: float = math.nan  #: warm stepping cost (``StepClock``), s

    @property
    def series(self) -> str:
        """How the adaptive step was controlled: the estimator, whether smooth companions were
        allowed (``smooth off`` if not) and the ripple time if any."""
        return (self.estimator.value + (", smooth off" if self.smooth_estimate is SmoothEstimate.OFF else "")
                + (f", ripple {self.ripple_time:g} s" if self.ripple_time else ""))


def with_local_fmus(system: System, local: Mapping[str, Path]) -> System:
    """The system with each component's FMU path replaced by its local copy (Dask workers)."""
    components = tuple(Component(c.name, local[str(c.fmu)], c.parameters) for c in system.components)
    return replace(system, components=components)


def reference_overrides(system: System, model: ReferenceModel) -> tuple[tuple[str, float | int], ...]:
    """The system's parameter values that the reference model also has (the FMU tables' names),
    so that the reference solves the same problem: e.g. ``fluid.n``, ``fluid.equation``,
    ``body.m``. A name set to different values in two components (``fluid.h`` and ``body.h``:
    the reference has one h) is a ConfigurationError."""
    known = references.parameters(model)
    found: dict[str, tuple[str, float | int]] = {}
    for c in system.components:
        for name, value in c.parameters.items():
            if name not in known:
                continue
            if name in found and found[name][1] != value:
                raise ConfigurationError(f"{found[name][0]}.{name} = {found[name][1]!r} and {c.name}.{name} = "
                                         f"{value!r} differ: the reference {model.value} has one {name}")
            found[name] = (c.name, value)
    return tuple(sorted((name, value) for name, (_, value) in found.items()))


def fluid_equation(system: System) -> int | float:
    """The ``equation`` the system's fluid solves as the pde-ode reference sees it (0, linear
    advection, where no component sets it)."""
    return dict(reference_overrides(system, ReferenceModel.PDE_ODE)).get("equation", 0)


def grid(start: float, stop: float, h: float) -> np.ndarray:
    """Communication points start + i h, i = 0..N (the master's own time rule)."""
    return start + np.arange(step_count(start, stop, h) + 1) * h


# -- configuration and results ---------------------------------------------------------------
@dataclass(frozen=True)
class StudyConfig:
    """What a study runs."""

    system: System
    steps: tuple[float, ...]
    schemes: tuple[Scheme, ...]
    reference: ReferenceSource
    start: float = 0.0
    stop: float = 50.0
    order: tuple[str, ...] | None = None
    budget_ns: tuple[int, ...] = ()
    adaptive_tolerances: tuple[float, ...] = ()
    adaptive_estimators: tuple[Estimator, ...] = (Estimator.INTERFACE,)
    adaptive_ripple_times: tuple[float, ...] = (0.0,)
    adaptive_smooth_estimates: tuple[SmoothEstimate, ...] = (SmoothEstimate.AUTO,)
    #: the outputs whose error is measured (the first is errors.csv's error_max and error_rms)
    compare: tuple[str, ...] = ("body.q",)
    #: what differs between the system and a forced monolithic reference (empty: not forced)
    forced: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.steps or not self.schemes:
            raise ConfigurationError("a study needs at least one step and one scheme")
        if not self.compare:
            raise ConfigurationError("a study needs at least one output to compare")
        if isinstance(self.reference, ReferenceModel):
            for output in self.compare:
                monolithic_variable(self.reference, output)
        if isinstance(self.reference, Trajectory):
            self.reference.check_covers(self.start, self.stop, min(self.steps))
        if Estimator.BALANCE in self.adaptive_estimators and self.adaptive_tolerances and not self.system.balances:
            raise ConfigurationError(f"--adaptive-estimators balance: system {self.system.name!r} declares no balance")
        if not self.adaptive_ripple_times:
            raise ConfigurationError("--adaptive-ripple-times needs at least one value (0: the raw estimate)")
        if not self.adaptive_smooth_estimates:
            raise ConfigurationError("--adaptive-smooth-estimates needs at least one value (auto, off)")
        for option, values, low in (("--adaptive-tolerances", self.adaptive_tolerances, "> 0"),
                                    ("--adaptive-ripple-times", self.adaptive_ripple_times, ">= 0 (s)")):
            for value in values:
                if not (math.isfinite(value) and (value > 0 if low == "> 0" else value >= 0)):
                    raise ConfigurationError(f"{option}: {value!r} must be a finite number {low}")
        for tol in self.adaptive_tolerances:
            for ripple_time in self.adaptive_ripple_times:
                StepControl(tol, ripple_time=ripple_time)  # validates
        for h in self.steps:
            step_count(self.start, self.stop, h, "--steps")
        for n in self.budget_ns:
            if n < 2:
                raise ConfigurationError(f"--budget-n {n!r}: n must be >= 2")
        equation = fluid_equation(self.system) if self.budget_ns else 0
        if equation != 0:
            raise ConfigurationError(f"--budget-n: the error budget compares with the exact field of linear "
                                     f"advection (characteristics), not equation = {equation} (give --budget-n '')")

    @property
    def reference_label(self) -> str:
        """The reference's name: a model's, ``self`` or ``file NAME``."""
        return label_of(self.reference)


@dataclass(frozen=True)
class RunRow:
    """One co-simulation run of the study (``failure`` set when it did not finish)."""

    scheme: Scheme
    step: float
    error_max: float = math.nan
    error_rms: float = math.nan
    wall_s: float = math.nan
    do_steps: int = 0
    failure: str | None = None
    warnings: tuple[str, ...] = ()
    polynomial: bool = False
    balance: BalanceSummary | None = None
    warm_step_s: float = math.nan  #: warm stepping cost (``StepClock``), s
    errors: tuple[tuple[str, Error], ...] = ()  #: per compared output (the first: error_max, error_rms)

    def error(self, output: str) -> Error:
        """The error of one compared output (NaN if the run failed)."""
        return dict(self.errors).get(output, Error(math.nan, math.nan))


@dataclass(frozen=True)
class OrderFit:
    """Least-squares order of log(error_max) on log(step) over the asymptotic range."""

    scheme: Scheme
    order: float | None
    steps_used: tuple[float, ...]
    local_orders: tuple[float, ...]
    output: str = "body.q"


@dataclass(frozen=True)
class BudgetRow:
    """Coupling beside spatial discretisation error for one n, scheme and step."""

    n: int
    scheme: Scheme
    step: float
    coupling: float
    discretisation: float
    total: float
    failure: str | None = None

    @property
    def dominant(self) -> str:
        """Which error is larger."""
        if self.failure or math.isnan(self.coupling):
            return "failed"
        return "coupling" if self.coupling > self.discretisation else "discretisation"


@dataclass
class StudyResult:
    """Everything a study measured."""

    config: StudyConfig
    rows: list[RunRow]
    orders: list[OrderFit]
    budget: list[BudgetRow]
    reference_wall_s: float
    reference_q_max: float
    discretisation: dict[int, float] = field(default_factory=dict)
    wall_s: float = 0.0
    reference_failure: str | None = None
    adaptive: list[AdaptiveRow] = field(default_factory=list)
    picture: ModelPicture | None = None  #: the monolithic model, for the report's figures
    self_reference: SelfReference | None = None  #: with ``--reference self``: the limit and its checks

    @property
    def orders_sound(self) -> bool:
        """Whether the fitted orders rest on a sound reference: not one whose refinement is
        outside the asymptotic range."""
        return self.self_reference is None or self.self_reference.asymptotic

    def count_text(self) -> str:
        """What was run, counted: e.g. ``78 co-simulations (36 at the study's steps, 36 for the
        error budget, 6 adaptive; 0 failed) and 6 reference solutions``."""
        c = self.config
        own = len(reference_tasks(c))  # the monolithic solve, or the self reference's runs
        self_runs = own if isinstance(c.reference, SelfRefinement) else 0
        parts = [(len(self.rows), "at the study's steps"), (self_runs, "for the self reference"),
                 (len(self.budget), "for the error budget"), (len(self.adaptive), "adaptive")]
        runs = sum(n for n, _ in parts)
        failed = sum(1 for r in (*self.rows, *self.budget, *self.adaptive) if r.failure)
        solves = (own - self_runs) + (len(c.budget_ns) + 1 if c.budget_ns else 0)
        detail = ", ".join(f"{n} {what}" for n, what in parts if n)
        text = f"{runs} co-simulation{'s' * (runs != 1)} ({detail}; {failed} failed)"
        return text + (f" and {solves} reference solution{'s' * (solves != 1)}" if solves else "")


def asymptotic_fit(steps: Sequence[float], errors: Sequence[float]) -> tuple[float | None, tuple[float, ...], tuple[float, ...]]:
    """(order, steps used, local orders) from the smallest steps up while the order is steady.

    The range starts with the two smallest steps with a finite, positive error and grows
    towards larger steps while each new local order is within ``ASYMPTOTIC_SPREAD`` of the
    mean of the range's local orders; the order is the least-squares slope over that range.
    """
    points = sorted((h, e) for h, e in zip(steps, errors) if math.isfinite(e) and e > 0)
    if len(points) < 2:
        return None, tuple(h for h, _ in points), ()
    h = np.log([p[0] for p in points])
    e = np.log([p[1] for p in points])
    local = np.diff(e) / np.diff(h)  # local[j] between points j and j+1 (ascending steps)
    end = 1
    while end < len(local) and abs(local[end] - local[:end].mean()) <= ASYMPTOTIC_SPREAD:
        end += 1
    used = slice(0, end + 1)
    slope = float(np.polyfit(h[used], e[used], 1)[0])
    return slope, tuple(p[0] for p in points[used]), tuple(float(x) for x in local)


#: The scheme the self reference refines: Gauss-Seidel, extrapolation order 2, ordered exchange,
#: polynomial inputs where the FMUs take them. Measured best (2026-12-15, [0, 50] s, h_0 = 0.05 s
#: and three to four halvings): on advection-msd its runs are closer to pde-ode than Jacobi's
#: with k = 1 or 2 at every step (1.4 to 40 times; 2.2e-7 m at h_0 / 8), and about as close as
#: Jacobi k = 2 iterated to 1e-12 at a third of the cost; on wave-msd it converges at order 3
#: (ratios 8.5, 8.1) and its Richardson limit is within 3e-10 m of travelling-wave, where
#: Jacobi's converge at order 2.
SELF_SCHEME = Scheme(Algorithm.GAUSS_SEIDEL, 2, ExchangeMode.ORDERED)


def reference_tasks(c: StudyConfig) -> list[object]:
    """The tasks that make the study's reference: one monolithic solve, the self reference's
    refinement runs (h_0 the finest step first), or none for a table."""
    if isinstance(c.reference, ReferenceModel):
        return [ReferenceTask(c.reference, c.start, c.stop, c.steps, reference_overrides(c.system, c.reference),
                              picture=True, compare=tuple((o, monolithic_variable(c.reference, o)) for o in c.compare))]
    if isinstance(c.reference, SelfRefinement):
        return [CosimTask(c.system, SELF_SCHEME, h, c.start, c.stop, c.order, outputs=c.compare, keep_times=True)
                for h in refinement_steps(min(c.steps), c.reference.halvings)]
    return []


@dataclass(frozen=True)
class StudyReference:
    """The reference as the study uses it: the compared outputs on each step's grid."""

    values: Mapping[float, Mapping[str, np.ndarray]]
    failure: str | None = None  #: why the reference could not be made
    solved: ReferenceOutcome | None = None  #: the monolithic solve
    limit: SelfReference | None = None  #: the self reference
    wall_s: float = math.nan  #: cost of the reference's tasks


def study_reference(c: StudyConfig, tasks: Sequence[object], results: Mapping[int, object]) -> StudyReference:
    """The study's reference from the outcomes of its ``reference_tasks``."""
    outcomes = [results[id(t)] for t in tasks]
    for task, outcome in zip(tasks, outcomes):
        if isinstance(outcome, TaskFailure):
            where = "" if isinstance(task, ReferenceTask) else f"the self reference's run at H = {task.step:g}: "  # type: ignore[attr-defined]
            return StudyReference({}, f"{where}{outcome.message}")
    wall = sum(o.wall_s for o in outcomes) if outcomes else math.nan  # type: ignore[attr-defined]
    if isinstance(c.reference, ReferenceModel):
        return StudyReference(outcomes[0].values, solved=outcomes[0], wall_s=wall)  # type: ignore[attr-defined]
    limit = None
    if isinstance(c.reference, SelfRefinement):
        levels = [Level(t.step, o.times, o.values) for t, o in zip(tasks, outcomes)]  # type: ignore[attr-defined]
        limit = self_reference(levels, c.compare, SELF_SCHEME.label)
        table = limit.trajectory
    else:
        table = c.reference
    values = {h: {o: table.sample(o, grid(c.start, c.stop, h)) for o in c.compare} for h in c.steps}
    return StudyReference(values, limit=limit, wall_s=wall)


def run_study(config: StudyConfig, runner: Runner) -> StudyResult:
    """Run every task of the study on ``runner`` and compute errors, orders and budget."""
    began = time.perf_counter()
    c = config
    tasks: list[object] = reference_tasks(c)
    own_reference = list(tasks)
    cosims = [CosimTask(c.system, s, h, c.start, c.stop, c.order, outputs=c.compare)
              for s in c.schemes for h in c.steps]
    tasks += cosims
    budget_schemes = [s for s in c.schemes if s.exchange is ExchangeMode.ORDERED
                      and s.algorithm is c.schemes[0].algorithm]
    budget_grids = tuple(sorted(set(c.steps) | {BUDGET_GRID}))
    own = dict(reference_overrides(c.system, ReferenceModel.PDE_ODE)) if c.budget_ns else {}
    budget_refs = {n: ReferenceTask(ReferenceModel.PDE_ODE, c.start, c.stop, budget_grids,
                                    tuple(sorted({**own, "n": n}.items())))
                   for n in c.budget_ns}
    exact_field = ReferenceTask(ReferenceModel.CHARACTERISTICS, c.start, c.stop, budget_grids,
                                reference_overrides(c.system, ReferenceModel.CHARACTERISTICS) if c.budget_ns else ())
    budget_runs = [CosimTask(c.system, s, h, c.start, c.stop, c.order, n)
                   for n in c.budget_ns for s in budget_schemes for h in c.steps]
    if c.budget_ns:
        tasks += [exact_field, *budget_refs.values(), *budget_runs]
    adaptive_runs = [AdaptiveTask(c.system, s, tol, c.start, c.stop, c.order, estimator, ripple, smooth, c.compare[0])
                     for estimator in c.adaptive_estimators for smooth in c.adaptive_smooth_estimates
                     for ripple in c.adaptive_ripple_times for s in budget_schemes for tol in c.adaptive_tolerances]
    tasks += adaptive_runs
    results = dict(zip(map(id, tasks), runner.map(tasks, "study")))

    reference = study_reference(c, own_reference, results)
    rows = [_row(task, results[id(task)], reference) for task in cosims]
    orders = []
    for output in c.compare:
        for s in c.schemes:
            mine = [r for r in rows if r.scheme == s]
            order, used, local = asymptotic_fit([r.step for r in mine], [r.error(output).max for r in mine])
            orders.append(OrderFit(s, order, used, local, output))

    budget, discretisation = [], {}
    if c.budget_ns:
        exact = results[id(exact_field)]
        for n, ref_task in budget_refs.items():
            ref = results[id(ref_task)]
            if isinstance(ref, TaskFailure) or isinstance(exact, TaskFailure):
                why = (ref if isinstance(ref, TaskFailure) else exact).message
                budget += [BudgetRow(n, s, h, math.nan, math.nan, math.nan, f"reference failed: {why}")
                           for s in budget_schemes for h in c.steps]
                continue
            discretisation[n] = error_of(ref.q[BUDGET_GRID], exact.q[BUDGET_GRID]).max
            for task in (t for t in budget_runs if t.n == n):
                out = results[id(task)]
                if isinstance(out, TaskFailure):
                    budget.append(BudgetRow(n, task.scheme, task.step, math.nan, discretisation[n], math.nan,
                                            out.message))
                else:
                    budget.append(BudgetRow(n, task.scheme, task.step, error_of(out.q, ref.q[task.step]).max,
                                            discretisation[n], error_of(out.q, exact.q[task.step]).max))
    if reference.failure is None:
        adaptive = _adaptive_rows(c, adaptive_runs, results, reference.limit)
    else:
        adaptive = [replace(_adaptive_row(t), failure=f"reference failed: {reference.failure}") for t in adaptive_runs]
    solved = reference.solved
    return StudyResult(c, rows, orders, budget, reference.wall_s, solved.q_max if solved else math.nan,
                       discretisation, time.perf_counter() - began, reference.failure, adaptive,
                       solved.picture if solved else None, reference.limit)


def _adaptive_row(task: AdaptiveTask) -> AdaptiveRow:
    return AdaptiveRow(task.scheme, task.tolerance, estimator=task.estimator, ripple_time=task.ripple_time,
                       smooth_estimate=task.smooth_estimate)


def _adaptive_rows(c: StudyConfig, tasks: Sequence[AdaptiveTask], results: Mapping[int, object],
                   limit: SelfReference | None) -> list[AdaptiveRow]:
    """Errors of the adaptive runs at their own (variable) communication points (a table
    reference is read there by its spline)."""
    output = c.compare[0]
    if isinstance(c.reference, ReferenceModel):
        variable = monolithic_variable(c.reference, output)
        try:
            solution = references.solve(c.reference, stop=c.stop, start=c.start,
                                        overrides=dict(reference_overrides(c.system, c.reference)))
        except Exception as error:  # reported per row like any failed run
            return [replace(_adaptive_row(t), failure=f"reference failed: {error}") for t in tasks]
        sample = lambda times: solution.sample(times)[variable]  # noqa: E731
    else:
        table = limit.trajectory if limit is not None else c.reference
        sample = lambda times: table.sample(output, times)  # type: ignore[union-attr]  # noqa: E731
    rows = []
    for task in tasks:
        out = results[id(task)]
        if isinstance(out, TaskFailure):
            rows.append(replace(_adaptive_row(task), failure=f"{out.kind}: {out.message}"))
            continue
        assert isinstance(out, AdaptiveOutcome)
        err = error_of(out.q, sample(out.times))
        rows.append(replace(_adaptive_row(task), error_max=err.max, error_rms=err.rms, wall_s=out.wall_s,
                            do_steps=out.do_steps, accepted=out.accepted, rejected=out.rejected,
                            warm_step_s=out.warm_step_s))
    return rows


def _row(task: CosimTask, outcome: object, reference: StudyReference) -> RunRow:
    """The run's errors against the reference's values on its grid."""
    if isinstance(outcome, TaskFailure):
        return RunRow(task.scheme, task.step, failure=f"{outcome.kind}: {outcome.message}")
    assert isinstance(outcome, CosimOutcome)
    if reference.failure is not None:
        return RunRow(task.scheme, task.step, wall_s=outcome.wall_s, do_steps=outcome.do_steps,
                      failure=f"reference failed: {reference.failure}", warnings=outcome.warnings)
    errors = tuple((o, error_of(outcome.values[o], reference.values[task.step][o])) for o in task.outputs)
    first = errors[0][1]
    return RunRow(task.scheme, task.step, first.max, first.rms, outcome.wall_s, outcome.do_steps,
                  warnings=outcome.warnings, polynomial=outcome.polynomial, balance=outcome.balance,
                  warm_step_s=outcome.warm_step_s, errors=errors)


def schemes(algorithms: Sequence[Algorithm], extrapolations: Sequence[int], exchanges: Sequence[ExchangeMode],
            polynomials: Sequence[InputPolynomial] = (InputPolynomial.AUTO,)) -> tuple[Scheme, ...]:
    """Every combination, in the order given."""
    return tuple(Scheme(a, k, x, p) for a in algorithms for k in extrapolations for x in exchanges
                 for p in polynomials)
