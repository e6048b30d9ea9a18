"""Transfer of values at a communication point: dependency-ordered, or naive.

``Interface`` resolves a system's connections over running slaves into *signals* (connected
continuous Real outputs, which the algorithms extrapolate), *links* (signal -> target input,
with the SSP factor/offset) and *held* links (every other connection: discrete Reals and the
other types, set to the value read at the exchange and left alone by the algorithms).
``Exchange`` runs one transfer:

- ``ordered``: outputs are read in stages. Stage 0 holds the outputs that depend on no connected
  input (e.g. the body's q); the inputs they feed are set; stage 1 holds feedthrough outputs
  whose inputs are now set (the fluid's u_q), and so on (order from each FMU's ModelStructure).
  A cycle is an algebraic loop: an error naming the variables, unless iteration resolves it.
- ``naive``: read every output, then write every input: what FMPy's simulate_ssp and libcosim
  do. A feedthrough output is then evaluated with last step's input (an extra lag).

Values are read and written with one FMI call per component, stage and type.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np

from ..errors import AlgebraicLoopError, ConfigurationError, SlaveError
from ..systems.system import Connection, Endpoint
from .components import Causality, Slave
from .extrapolation import MAX_ORDER, Derivatives
from .variable_types import REAL, Family, ValueType, connect_problem, needs_objects

log = logging.getLogger("orchestrator.master")


#: An output ``X_smooth`` beside an output ``X`` is X's smooth companion (``Interface.smooth_columns``).
SMOOTH_SUFFIX = "_smooth"


def is_companion(name: str, outputs: Sequence[str]) -> bool:
    """Whether output ``name`` is the smooth companion of another of the same FMU's ``outputs``."""
    return name.endswith(SMOOTH_SUFFIX) and name[:-len(SMOOTH_SUFFIX)] in outputs


class InputPolynomial(Enum):
    """Whether the inputs of a step are set as a polynomial where the FMU accepts one.

    An input ``x`` with Real inputs ``x_der1`` and ``x_der2`` beside it takes the polynomial
    x + x_der1 s + x_der2 s^2 / 2 over the step (our FMUs; FMI 2.0's own
    fmi2SetRealInputDerivatives is not available in pythonfmu).
    """

    AUTO = "auto"  #: polynomials where the FMU has the inputs, step averages elsewhere
    ON = "on"  #: as auto, but every connected input must have them
    OFF = "off"  #: step averages everywhere (derivative inputs left at 0)


class ExchangeMode(Enum):
    """How the values are transferred at a communication point."""

    ORDERED = "ordered"
    NAIVE = "naive"


@dataclass(frozen=True)
class Output:
    """A scalar output of a slave (an array's element): its endpoint (``name[k]`` for an
    element), slave index, reference, type and the name of its variable."""

    endpoint: Endpoint
    slave: int
    ref: int
    type: ValueType = REAL
    variable: str = ""


def write_changed(last: dict[int, Any], refs: Sequence[int], values: list[Any],
                  write: Callable[[Sequence[Any]], None]) -> None:
    """``write(values)`` into ``refs`` unless ``last`` (reference -> the value the master set
    last) says they hold these values already; then remember them."""
    if list(map(last.get, refs)) != values:
        write(values)
        last.update(zip(refs, values))


@dataclass
class LinkGroup:
    """The links into one slave, set with one FMI call."""

    slave: int
    refs: list[int]
    #: (source, factor, offset) of each link, in refs order; the source is the link's signal
    #: (``Interface.set_inputs``) or, in the exchange's groups, its output column
    terms: list[tuple[int, float, float]]
    #: per link: the references of its input's ``_der1``, ``_der2`` inputs, or None
    derivatives: list[tuple[int, int] | None]
    #: sets the values of ``refs`` (the slave's ``writer``)
    write: Callable[[Sequence[float]], None]
    #: the target slave's inputs as the master set them last (reference -> value; shared by
    #: every group into that slave)
    last: dict[int, Any] = field(default_factory=dict)
    #: ``refs`` followed by the ``_der1``, ``_der2`` references of each link that has them, and
    #: their writer (None if no link has them): the in-step polynomial's call
    polynomial_refs: list[int] | None = None
    polynomial_write: Callable[[Sequence[float]], None] | None = None

    def set(self, source: Sequence[float]) -> None:
        """Set each input to factor * source[k] + offset (no FMI call if it holds that already)."""
        write_changed(self.last, self.refs, [f * source[k] + o for k, f, o in self.terms], self.write)


@dataclass(frozen=True)
class Link:
    """A connection resolved: signal index -> (target slave, target reference), value f * s + o."""

    signal: int
    slave: int
    ref: int
    factor: float
    offset: float


@dataclass(frozen=True)
class HeldGroup:
    """Held links into one slave (discrete and non-Real sources): set at each exchange to the
    value read there, ``factor * value + offset`` for a Real input, the value itself otherwise."""

    slave: int
    refs: list[int]
    terms: list[tuple[int, float | None, float]]  #: (output column, factor or None, offset) per link
    write: Callable[[Sequence[Any]], None]
    last: dict[int, Any] = field(default_factory=dict)  #: as ``LinkGroup.last``

    def set(self, values: Sequence[Any]) -> None:
        """Set the inputs from the output values just read (by column), unless they hold them already."""
        write_changed(self.last, self.refs, [values[c] if f is None else f * values[c] + o for c, f, o in self.terms],
                      self.write)


class Interface:
    """The resolved connections of a system over its running slaves.

    A connection whose source is a continuous Real is a *signal* (extrapolated by the
    algorithms, ``signals`` and ``links``); every other one is *held* (``held``): its input
    gets the value of the last exchange, in every algorithm.
    """

    def __init__(self, slaves: Sequence[Slave], connections: Sequence[Connection], companions: bool = False) -> None:
        """``companions``: also read the smooth companions ``X_smooth`` of outputs (only the
        adaptive step's estimate uses them; each read costs an FMU call's share)."""
        self.slaves = list(slaves)
        index = {s.name: i for i, s in enumerate(self.slaves)}
        #: every scalar output of every slave (smooth companions only if asked for; Binary
        #: outputs never), in slave then declaration order (the record's columns)
        self.outputs: list[Output] = []
        first_column: dict[Endpoint, int] = {}
        for i, s in enumerate(self.slaves):
            names = s.names(Causality.OUTPUT)
            for name in names:
                var = s.variables[name]
                if var.type.supported and (companions or not is_companion(name, names)):
                    first_column[Endpoint(s.name, name)] = len(self.outputs)
                    for k, element in enumerate(var.element_names()):
                        self.outputs.append(Output(Endpoint(s.name, element), i, var.ref + k, var.type, name))
        column = {o.endpoint: k for k, o in enumerate(self.outputs)}
        self.signals: list[Output] = []
        signal_of: dict[int, int] = {}
        self.links: list[Link] = []
        held: list[tuple[int, int, int, float | None, float]] = []  # (column, slave, ref, factor, offset)
        fed: set[Endpoint] = set()
        #: (slave, input name) -> the output columns that feed it
        self._fed_by: dict[tuple[int, str], list[int]] = {}
        for c in connections:
            for end in (c.source, c.target):
                if end.component not in index:
                    raise ConfigurationError(f"connection {c}: unknown component {end.component!r}")
            src = self.slaves[index[c.source.component]].variable(c.source.variable, Causality.OUTPUT)
            dst = self.slaves[index[c.target.component]].variable(c.target.variable, Causality.INPUT)
            problem = connect_problem(src, dst, float(c.factor), float(c.offset))
            if problem:
                raise ConfigurationError(f"connection {c}: {problem}")
            if c.target in fed:
                raise ConfigurationError(f"connection {c}: input {c.target} is already connected")
            if c.source not in first_column:  # the problem check refuses Binary sources
                raise ConfigurationError(f"connection {c}: {c.source} is a smooth companion, read only by "
                                         "the adaptive step's estimate")
            fed.add(c.target)
            target = index[c.target.component]
            columns = [first_column[c.source] + k for k in range(src.size)]
            self._fed_by[(target, dst.name)] = columns
            for k, col in enumerate(columns):
                if src.extrapolated:
                    if col not in signal_of:
                        signal_of[col] = len(self.signals)
                        self.signals.append(self.outputs[col])
                    self.links.append(Link(signal_of[col], target, dst.ref + k, float(c.factor), float(c.offset)))
                else:
                    real = dst.type.family is Family.REAL
                    held.append((col, target, dst.ref + k, float(c.factor) if real else None, float(c.offset)))
        #: column of each signal in the outputs array
        self.signal_columns = np.array([column[s.endpoint] for s in self.signals], dtype=int)
        #: per signal, the column of its producer's smooth companion ``<output>_smooth`` (the
        #: same value without an interpolation grid's kinks; our fluid's ``u_q_smooth``), or
        #: the signal's own column where there is none or companions are not read
        #: (``adaptive.SmoothEstimate``)
        self.smooth_columns = np.array([column.get(Endpoint(s.endpoint.component, s.endpoint.variable + SMOOTH_SUFFIX),
                                                   column[s.endpoint]) for s in self.signals], dtype=int)
        #: per slave: input reference -> the value the master set last
        self._last_set: list[dict[int, Any]] = [{} for _ in self.slaves]
        #: the held links, by target slave
        self.held: list[HeldGroup] = []
        for i in range(len(self.slaves)):
            mine = [h for h in held if h[1] == i]
            if mine:
                refs = [h[2] for h in mine]
                self.held.append(HeldGroup(i, refs, [(h[0], h[3], h[4]) for h in mine], self.slaves[i].writer(refs),
                                           self._last_set[i]))
        self.columns = [str(o.endpoint) for o in self.outputs]
        #: the type of each column
        self.column_types = [o.type for o in self.outputs]
        #: whether the outputs need an object array (Int64, UInt64, String values)
        self.objects = needs_objects(self.column_types)
        #: columns whose values are numbers (all of them unless ``objects``)
        self.number_columns = [k for k, o in enumerate(self.outputs) if o.type.family is not Family.STRING]

    def feeding_columns(self, slave: int, input_name: str) -> list[int]:
        """The output columns connected to an input (none if it is not connected)."""
        return self._fed_by.get((slave, input_name), [])

    def feeds_through(self, output: Output) -> bool:
        """Whether an output depends at the same instant on an input that an extrapolated signal feeds."""
        signals = set(self.signal_columns.tolist())
        return any(col in signals for inp in self.slaves[output.slave].output_dependencies(output.variable)
                   for col in self.feeding_columns(output.slave, inp))

    def signal_slaves(self) -> np.ndarray:
        """Index of the slave that produces each signal."""
        return np.array([s.slave for s in self.signals], dtype=int)

    def link_groups(self, links: Sequence[Link] | None = None, slaves: Sequence[int] | None = None,
                    by_column: bool = False) -> list[LinkGroup]:
        """Links (default all) grouped by target slave (only these slaves, if given); their
        terms' sources are signals, or with ``by_column`` the signals' output columns."""
        links = self.links if links is None else links
        groups = []
        for i in range(len(self.slaves)) if slaves is None else slaves:
            mine = [l for l in links if l.slave == i]
            if mine:
                slave, refs = self.slaves[i], [l.ref for l in mine]
                derivatives = [self._derivative_refs(l) for l in mine]
                polynomial_refs = refs + [r for d in derivatives if d is not None for r in d]
                polynomial = len(polynomial_refs) > len(refs)
                groups.append(LinkGroup(i, refs, [(int(self.signal_columns[l.signal]) if by_column else l.signal,
                                                   l.factor, l.offset) for l in mine],
                                        derivatives, slave.writer(refs), self._last_set[i],
                                        polynomial_refs if polynomial else None,
                                        slave.writer(polynomial_refs) if polynomial else None))
        return groups

    def held_groups(self, columns: set[int] | None = None) -> list[HeldGroup]:
        """The held links (only those from these output columns, if given), by target slave."""
        if columns is None:
            return self.held
        groups = []
        for g in self.held:
            keep = [j for j, (c, _, _) in enumerate(g.terms) if c in columns]
            if keep:
                refs = [g.refs[j] for j in keep]
                groups.append(HeldGroup(g.slave, refs, [g.terms[j] for j in keep], self.slaves[g.slave].writer(refs),
                                        g.last))
        return groups

    def _derivative_refs(self, link: Link) -> tuple[int, int] | None:
        """The target input's ``<name>_der1``, ``<name>_der2`` Real inputs, if it has both."""
        slave = self.slaves[link.slave]
        var, _ = slave.scalar(link.ref)
        if var.shape:
            return None
        found = [slave.variables.get(f"{var.name}_der{j}") for j in (1, 2)]
        if all(v is not None and v.causality is Causality.INPUT and v.type.family is Family.REAL and not v.shape
               for v in found):
            return found[0].ref, found[1].ref  # type: ignore[union-attr]
        return None

    def inputs_without_polynomial(self) -> list[str]:
        """Connected inputs that lack the ``_der1``/``_der2`` inputs of an in-step polynomial."""
        return [f"{self.slaves[l.slave].name}.{self.slaves[l.slave].scalar(l.ref)[0].name}"
                for l in self.links if self._derivative_refs(l) is None]

    def set_inputs(self, signal_values: Sequence[float], groups: Sequence[LinkGroup],
                   taylor: np.ndarray | None = None) -> None:
        """Set the inputs of these link groups: factor * signal + offset, one call per slave.

        With ``taylor`` (rows: value, first, second derivative at the step's start, per signal)
        an input that has ``_der1``/``_der2`` inputs gets the polynomial (value and both
        derivatives, times the factor) instead of ``signal_values``. A group whose values
        equal the ones it set last is skipped (no FMI call): e.g. the zero-order hold sets
        for the step exactly what the ordered exchange just set.
        """
        if isinstance(signal_values, np.ndarray):
            signal_values = signal_values.tolist()
        rows = taylor.tolist() if taylor is not None else None
        for g in groups:
            if rows is None or g.polynomial_refs is None:
                g.set(signal_values)
                continue
            values = [f * signal_values[s] + o for s, f, o in g.terms]
            for j, ((s, f, o), ders) in enumerate(zip(g.terms, g.derivatives)):
                if ders is not None:
                    values[j] = f * rows[0][s] + o
                    values += [f * rows[1][s], f * rows[2][s]]
            write_changed(g.last, g.polynomial_refs, values, g.polynomial_write)  # type: ignore[arg-type]

    def set_held(self, values: Sequence[Any], groups: Sequence[HeldGroup]) -> None:
        """Set held inputs to the output values just read (``values``: by column), skipping a
        group whose values equal the ones it set last."""
        for g in groups:
            g.set(values)

    def forget_inputs(self) -> None:
        """Forget the values set last (after a slave's state, inputs included, was restored)."""
        for last in self._last_set:
            last.clear()

    def read_signals(self, slave: int) -> dict[int, float]:
        """Current values of the signals that one slave produces: {signal index: value}."""
        own = [k for k, s in enumerate(self.signals) if s.slave == slave]
        if not own:
            return {}
        values = self.slaves[slave].get_values([self.signals[k].ref for k in own])
        return dict(zip(own, values))

    def largest_change(self, before: np.ndarray, after: np.ndarray) -> float:
        """The largest change of an output between two exchanges (inf if only a String changed)."""
        if not self.objects:
            return float(np.max(np.abs(after - before), initial=0.0))
        cols = self.number_columns
        change = float(np.max(np.abs(after[cols].astype(float) - before[cols].astype(float)), initial=0.0))
        return math.inf if change == 0.0 and any(a != b for a, b in zip(after, before)) else change


class OutputDerivatives:
    """The time derivatives of some outputs at the current communication point, read from their
    FMUs (fmi2GetRealOutputDerivatives, fmi3GetOutputDerivatives) for the extrapolation
    (``extrapolation.Derivatives``).

    Output i gets the orders 1 .. ``counts[i]``: the extrapolation order k, capped at its FMU's
    maxOutputDerivativeOrder; none with ``history``, for an array element, and with ``auto``
    for an output that depends on an extrapolated input at the same instant (``feeds_through``:
    an FMU gives its derivatives with the inputs held, not along the coupled inputs). The first
    ``read`` asks for each output's orders alone: an output whose FMU refuses one keeps the
    orders below it (none: the history), with one warning, and the FMU's state from before the
    refused call is restored where it can be (FMI allows no further call after an error, except
    a state restore). Later reads take one call per FMU; a refusal then stops the run.
    """

    def __init__(self, interface: Interface, outputs: Sequence[Output], choice: Derivatives, order: int) -> None:
        self.interface = interface
        self.outputs = list(outputs)
        self.choice = choice
        self.counts = [self._wanted(o, choice, order) for o in self.outputs]
        #: per slave: (output positions, derivative rows, read): one call for all its pairs
        self._readers: list[tuple[list[int], list[int], Callable[[], list[float]]]] | None = None

    def _wanted(self, output: Output, choice: Derivatives, order: int) -> int:
        slave = self.interface.slaves[output.slave]
        var = slave.variables[output.variable]
        feedthrough = choice is Derivatives.AUTO and self.interface.feeds_through(output)
        if choice is Derivatives.HISTORY or var.shape or feedthrough:
            return 0
        return min(order, slave.max_output_derivative_order)

    def used(self) -> list[str]:
        """The outputs whose derivatives are read, e.g. ``body.q (orders 1-2)``."""
        return [f"{o.endpoint} (order{'s 1-' if m > 1 else ' '}{m})" for o, m in zip(self.outputs, self.counts) if m]

    def read(self) -> np.ndarray | None:
        """The derivatives now (rows: orders 1 .. MAX_ORDER, columns: the outputs; NaN where an
        output has none), or None if no output's are read."""
        if not any(self.counts):
            return None
        if self._readers is None:
            self.counts = [self._offered(o, m) if m else 0 for o, m in zip(self.outputs, self.counts)]
            self._readers = []
            for i, slave in enumerate(self.interface.slaves):
                pairs = [(k, j) for k, (o, m) in enumerate(zip(self.outputs, self.counts)) if o.slave == i
                         for j in range(1, m + 1)]
                if pairs:
                    read = slave.output_derivatives([self.outputs[k].ref for k, _ in pairs], [j for _, j in pairs])
                    self._readers.append(([k for k, _ in pairs], [j - 1 for _, j in pairs], read))
        result = np.full((MAX_ORDER, len(self.outputs)), np.nan)
        for positions, rows, read in self._readers:
            result[rows, positions] = read()
        return result

    def _offered(self, output: Output, wanted: int) -> int:
        """The highest m <= wanted for which the FMU gives the output's orders 1 .. m now."""
        slave = self.interface.slaves[output.slave]
        state = slave.get_state() if getattr(slave, "can_rollback", True) else None
        refused = None
        try:
            for m in range(wanted, 0, -1):
                try:
                    slave.output_derivatives([output.ref] * m, list(range(1, m + 1)))()
                    break
                except SlaveError as error:
                    refused = refused or (m, error)
                    if state is not None:
                        slave.set_state(state)
                        self.interface.forget_inputs()
            else:
                m = 0
        finally:
            if state is not None:
                slave.free_state(state)
        if refused is not None:
            kept = (f"the extrapolation takes order{'s 1 to' if m > 1 else ''} {m} from the FMU and the rest from "
                    "the history" if m else "extrapolated from the history")
            log.warning("%s: no output derivative of order %d (%s); %s", output.endpoint, refused[0], refused[1], kept)
        return m


class Read(NamedTuple):
    """Outputs of one slave read with one reader: their references and columns (in the
    exchange's list of values)."""

    slave: int
    refs: list[int]
    columns: list[int]
    read: Callable[[], list[Any]]


@dataclass(frozen=True)
class Stage:
    """Outputs read together (per slave), then the inputs fed by outputs among them set."""

    reads: tuple[tuple[int, list[int], list[int]], ...]  # (slave, refs, columns)
    writes: list[LinkGroup]  # inputs fed by the signals read in this stage (by column; ordered mode)
    readers: tuple[tuple[Callable[[], list[Any]], list[int]], ...] = ()  # (read the refs, columns), per read
    held: list[HeldGroup] = field(default_factory=list)  # held inputs fed by outputs read in this stage


class Exchange:
    """One transfer of all outputs and connected inputs at a communication point."""

    def __init__(self, interface: Interface, mode: ExchangeMode, allow_loops: bool = False) -> None:
        self.interface = interface
        self.mode = mode
        levels = (_levels(interface, allow_loops) if mode is ExchangeMode.ORDERED
                  else [0] * len(interface.outputs))
        # An array is read (and the array input it feeds set) whole, in the stage of its last element.
        whole: dict[tuple[int, str], int] = {}
        for lv, o in zip(levels, interface.outputs):
            whole[(o.slave, o.variable)] = max(lv, whole.get((o.slave, o.variable), lv))
        levels = [whole[(o.slave, o.variable)] for o in interface.outputs]
        # An output that feeds no input is read with its slave's last signal read (or in the
        # last stage if the slave feeds nothing), never before its own dependencies: fewer FMI
        # calls (one read per slave and stage), and nothing transferred changes.
        feeding = set(interface.signal_columns.tolist()) | {c for g in interface.held for c, _, _ in g.terms}
        last = max(levels, default=0)
        latest = [max((lv for k, lv in enumerate(levels) if k in feeding and interface.outputs[k].slave == i),
                      default=last) for i in range(len(interface.slaves))]
        levels = [lv if k in feeding else max(lv, latest[o.slave])
                  for k, (lv, o) in enumerate(zip(levels, interface.outputs))]
        self.stages: list[Stage] = []
        for level in range(max(levels, default=-1) + 1):
            reads = []
            for i in range(len(interface.slaves)):
                cols = [k for k, o in enumerate(interface.outputs) if o.slave == i and levels[k] == level]
                if cols:
                    reads.append((i, [interface.outputs[k].ref for k in cols], cols))
            read_cols = {k for k, lv in enumerate(levels) if lv == level}
            links = [l for l in interface.links if interface.signal_columns[l.signal] in read_cols]
            readers = tuple((interface.slaves[i].reader(refs), cols) for i, refs, cols in reads)
            self.stages.append(Stage(tuple(reads), interface.link_groups(links, by_column=True), readers,
                                     interface.held_groups(read_cols)))
        #: what ``values`` does, in order: per stage (naive: one stage) read its outputs (a
        #: ``Read`` per slave), then set the inputs they feed (``LinkGroup``, ``HeldGroup``)
        self.plan: list[Read | LinkGroup | HeldGroup] = []
        for stage in self.stages:
            self.plan += [Read(i, refs, cols, read) for (i, refs, cols), (read, _) in zip(stage.reads, stage.readers)]
            if mode is ExchangeMode.ORDERED:
                self.plan += [*stage.writes, *stage.held]
        if mode is ExchangeMode.NAIVE:
            self.plan += [*interface.link_groups(by_column=True), *interface.held]
        #: the plan as functions of the list of output values (by column)
        self._actions: list[Callable[[list[Any]], None]] = [
            _storing(a.read, a.columns) if isinstance(a, Read) else a.set for a in self.plan]
        #: all outputs Real: ``values`` gives plain floats (and numpy picks float64 from them)
        self.all_real = all(o.type.family is Family.REAL for o in interface.outputs)
        self._dtype = object if interface.objects else float
        self._width = len(interface.outputs)

    def values(self) -> list[Any]:
        """Transfer values now; return every output's value as read (a new list, by column of
        ``interface.outputs``).

        Afterwards each connected input holds factor * source + offset of the values read.
        """
        values: list[Any] = [math.nan] * self._width
        for action in self._actions:
            action(values)
        return values

    def run(self) -> np.ndarray:
        """``values`` as an array (an object array if some are not floats exactly,
        ``Interface.objects``)."""
        values = self.values()
        return np.array(values) if self.all_real else np.array(values, dtype=self._dtype)


def _storing(read: Callable[[], list[Any]], columns: list[int]) -> Callable[[list[Any]], None]:
    """A function that puts the values ``read()`` returns into a list of values at ``columns``."""
    first, end = columns[0], columns[0] + len(columns)
    if columns == list(range(first, end)):  # one slice: the usual case, a slave's outputs in a row
        def store(values: list[Any]) -> None:
            values[first:end] = read()
    else:
        def store(values: list[Any]) -> None:
            for col, value in zip(columns, read()):
                values[col] = value
    return store


def _levels(interface: Interface, allow_loops: bool) -> list[int]:
    """Stage of each output: 0 if it depends on no connected input, else 1 + its sources' stage."""
    depends: list[list[int]] = []
    for o in interface.outputs:
        slave = interface.slaves[o.slave]
        depends.append([col for inp in slave.output_dependencies(o.variable)
                        for col in interface.feeding_columns(o.slave, inp)])

    level: list[int | None] = [None] * len(interface.outputs)
    on_path: list[int] = []

    def visit(k: int) -> int:
        if level[k] is not None:
            return level[k]  # type: ignore[return-value]
        if k in on_path:
            cycle = on_path[on_path.index(k):] + [k]
            if allow_loops:
                return -1  # cut the loop: iteration supplies the value
            names = " -> ".join(str(interface.outputs[c].endpoint) for c in cycle)
            raise AlgebraicLoopError(f"algebraic loop between feedthrough outputs: {names} "
                                     "(turn on --iterate, or break the loop in a component)")
        on_path.append(k)
        result = 1 + max((visit(d) for d in depends[k]), default=-1)
        on_path.pop()
        level[k] = result
        return result

    return [visit(k) for k in range(len(interface.outputs))]
