"""Transfer of values at a communication point: dependency-ordered, or naive.

``Interface`` resolves a system's connections over running slaves into *signals* (connected
source outputs) and *links* (signal -> target input, with the SSP factor/offset). ``Exchange``
runs one transfer:

- ``ordered``: outputs are read in stages. Stage 0 holds the outputs that depend on no connected
  input (e.g. the body's q); the inputs they feed are set; stage 1 holds feedthrough outputs
  whose inputs are now set (the fluid's u_q), and so on (order from each FMU's ModelStructure).
  A cycle is an algebraic loop: an error naming the variables, unless iteration resolves it.
- ``naive``: read every output, then write every input: what FMPy's simulate_ssp and libcosim
  do. A feedthrough output is then evaluated with last step's input (an extra lag).

Values are read and written with one FMI call per component and stage.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Sequence

import numpy as np

from .components import Causality, Slave
from .errors import AlgebraicLoopError, ConfigurationError
from .system import Connection, Endpoint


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
    """An output of a slave: its endpoint, slave index and value reference."""

    endpoint: Endpoint
    slave: int
    vr: int


@dataclass
class LinkGroup:
    """The links into one slave, set with one FMI call."""

    slave: int
    vrs: list[int]
    terms: list[tuple[int, float, float]]  #: (signal, factor, offset) of each link, in vrs order
    #: per link: the value references of its input's ``_der1``, ``_der2`` inputs, or None
    derivatives: list[tuple[int, int] | None]
    #: sets the values of ``vrs`` (the slave's ``writer``)
    write: Callable[[Sequence[float]], None]


@dataclass(frozen=True)
class Link:
    """A connection resolved: signal index -> (target slave, target vr), value f * s + o."""

    signal: int
    slave: int
    vr: int
    factor: float
    offset: float


class Interface:
    """The resolved connections of a system over its running slaves."""

    def __init__(self, slaves: Sequence[Slave], connections: Sequence[Connection], companions: bool = False) -> None:
        """``companions``: also read the smooth companions ``X_smooth`` of outputs (only the
        adaptive step's estimate uses them; each read costs an FMU call's share)."""
        self.slaves = list(slaves)
        index = {s.name: i for i, s in enumerate(self.slaves)}
        #: every output of every slave (smooth companions only if asked for), in slave then
        #: declaration order (the record's columns)
        self.outputs: list[Output] = []
        for i, s in enumerate(self.slaves):
            names = s.names(Causality.OUTPUT)
            for name in names:
                if companions or not is_companion(name, names):
                    self.outputs.append(Output(Endpoint(s.name, name), i, s.variables[name].vr))
        column = {o.endpoint: k for k, o in enumerate(self.outputs)}
        self.signals: list[Output] = []
        signal_of: dict[Endpoint, int] = {}
        self.links: list[Link] = []
        fed: set[Endpoint] = set()
        for c in connections:
            for end in (c.source, c.target):
                if end.component not in index:
                    raise ConfigurationError(f"connection {c}: unknown component {end.component!r}")
            src = self.slaves[index[c.source.component]].variable(c.source.variable, Causality.OUTPUT)
            dst = self.slaves[index[c.target.component]].variable(c.target.variable, Causality.INPUT)
            for var, end in ((src, c.source), (dst, c.target)):
                if var.type != "Real":
                    raise ConfigurationError(f"connection {c}: {end} is {var.type}; only Real is supported")
            if c.target in fed:
                raise ConfigurationError(f"connection {c}: input {c.target} is already connected")
            fed.add(c.target)
            if c.source not in signal_of:
                signal_of[c.source] = len(self.signals)
                self.signals.append(self.outputs[column[c.source]])
            self.links.append(Link(signal_of[c.source], index[c.target.component], dst.vr,
                                   float(c.factor), float(c.offset)))
        #: column of each signal in the outputs array
        self.signal_columns = np.array([column[s.endpoint] for s in self.signals], dtype=int)
        #: per signal, the column of its producer's smooth companion ``<output>_smooth`` (the
        #: same value without an interpolation grid's kinks; our fluid's ``u_q_smooth``), or
        #: the signal's own column where there is none or companions are not read
        #: (``adaptive.SmoothEstimate``)
        self.smooth_columns = np.array([column.get(Endpoint(s.endpoint.component, s.endpoint.variable + SMOOTH_SUFFIX),
                                                   column[s.endpoint]) for s in self.signals], dtype=int)
        self._fed_by: dict[Endpoint, int] = {
            Endpoint(self.slaves[l.slave].name, _name_of(self.slaves[l.slave], l.vr)): l.signal
            for l in self.links
        }
        self.columns = [str(o.endpoint) for o in self.outputs]
        #: per slave: input value reference -> the value the master set last
        self._last_set: list[dict[int, float]] = [{} for _ in self.slaves]

    def feeding_signal(self, slave: int, input_name: str) -> int | None:
        """The signal connected to an input, or None if the input is not connected."""
        return self._fed_by.get(Endpoint(self.slaves[slave].name, input_name))

    def signal_slaves(self) -> np.ndarray:
        """Index of the slave that produces each signal."""
        return np.array([s.slave for s in self.signals], dtype=int)

    def link_groups(self, links: Sequence[Link] | None = None,
                    slaves: Sequence[int] | None = None) -> list[LinkGroup]:
        """Links (default all) grouped by target slave (only these slaves, if given)."""
        links = self.links if links is None else links
        groups = []
        for i in range(len(self.slaves)) if slaves is None else slaves:
            mine = [l for l in links if l.slave == i]
            if mine:
                vrs = [l.vr for l in mine]
                groups.append(LinkGroup(i, vrs, [(l.signal, l.factor, l.offset) for l in mine],
                                        [self._derivative_vrs(l) for l in mine], self.slaves[i].writer(vrs)))
        return groups

    def _derivative_vrs(self, link: Link) -> tuple[int, int] | None:
        """The target input's ``<name>_der1``, ``<name>_der2`` Real inputs, if it has both."""
        slave = self.slaves[link.slave]
        name = _name_of(slave, link.vr)
        found = [slave.variables.get(f"{name}_der{j}") for j in (1, 2)]
        if all(v is not None and v.causality is Causality.INPUT and v.type == "Real" for v in found):
            return found[0].vr, found[1].vr  # type: ignore[union-attr]
        return None

    def inputs_without_polynomial(self) -> list[str]:
        """Connected inputs that lack the ``_der1``/``_der2`` inputs of an in-step polynomial."""
        return [f"{self.slaves[l.slave].name}.{_name_of(self.slaves[l.slave], l.vr)}"
                for l in self.links if self._derivative_vrs(l) is None]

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
            vrs, values = g.vrs, [f * signal_values[s] + o for s, f, o in g.terms]
            write = g.write
            if rows is not None and any(g.derivatives):
                vrs = list(vrs)
                for j, ((s, f, o), ders) in enumerate(zip(g.terms, g.derivatives)):
                    if ders is not None:
                        values[j] = f * rows[0][s] + o
                        vrs += ders
                        values += [f * rows[1][s], f * rows[2][s]]
                write = functools.partial(self.slaves[g.slave].set_real, vrs)
            last = self._last_set[g.slave]
            if [last.get(vr) for vr in vrs] == values:
                continue
            write(values)
            last.update(zip(vrs, values))

    def forget_inputs(self) -> None:
        """Forget the values set last (after a slave's state, inputs included, was restored)."""
        for last in self._last_set:
            last.clear()

    def read_signals(self, slave: int) -> dict[int, float]:
        """Current values of the signals that one slave produces: {signal index: value}."""
        own = [k for k, s in enumerate(self.signals) if s.slave == slave]
        if not own:
            return {}
        values = self.slaves[slave].get_real([self.signals[k].vr for k in own])
        return dict(zip(own, values))


def _name_of(slave: Slave, vr: int) -> str:
    for v in slave.variables.values():
        if v.vr == vr and v.causality is Causality.INPUT:
            return v.name
    raise KeyError(vr)


@dataclass(frozen=True)
class Stage:
    """Outputs read together (per slave), then the inputs fed by signals among them set."""

    reads: tuple[tuple[int, list[int], list[int]], ...]  # (slave, vrs, columns)
    writes: list[LinkGroup]  # inputs fed by the signals read in this stage (ordered mode)
    readers: tuple[tuple[Callable[[], list[float]], list[int]], ...] = ()  # (read the vrs, columns), per read


class Exchange:
    """One transfer of all outputs and connected inputs at a communication point."""

    def __init__(self, interface: Interface, mode: ExchangeMode, allow_loops: bool = False) -> None:
        self.interface = interface
        self.mode = mode
        levels = (_levels(interface, allow_loops) if mode is ExchangeMode.ORDERED
                  else [0] * len(interface.outputs))
        # An output that feeds no input is read with its slave's last signal read (or in the
        # last stage if the slave feeds nothing), never before its own dependencies: fewer FMI
        # calls (one read per slave and stage), and nothing transferred changes.
        signal_columns = set(interface.signal_columns.tolist())
        last = max(levels, default=0)
        latest = [max((lv for k, lv in enumerate(levels) if k in signal_columns and interface.outputs[k].slave == i),
                      default=last) for i in range(len(interface.slaves))]
        levels = [lv if k in signal_columns else max(lv, latest[o.slave])
                  for k, (lv, o) in enumerate(zip(levels, interface.outputs))]
        self.stages: list[Stage] = []
        for level in range(max(levels, default=-1) + 1):
            reads = []
            for i in range(len(interface.slaves)):
                cols = [k for k, o in enumerate(interface.outputs) if o.slave == i and levels[k] == level]
                if cols:
                    reads.append((i, [interface.outputs[k].vr for k in cols], cols))
            read_cols = {k for k, lv in enumerate(levels) if lv == level}
            links = [l for l in interface.links if interface.signal_columns[l.signal] in read_cols]
            readers = tuple((interface.slaves[i].reader(vrs), cols) for i, vrs, cols in reads)
            self.stages.append(Stage(tuple(reads), interface.link_groups(links), readers))
        self._all_links = interface.link_groups()
        self._signal_columns = interface.signal_columns.tolist()

    def run(self) -> np.ndarray:
        """Transfer values now; return every output's value (columns of ``interface.outputs``).

        Afterwards each connected input holds factor * source + offset of the values read.
        """
        itf, signal_columns = self.interface, self._signal_columns
        values = [math.nan] * len(itf.outputs)
        ordered = self.mode is ExchangeMode.ORDERED
        for stage in self.stages:
            for read, cols in stage.readers:
                for col, value in zip(cols, read()):
                    values[col] = value
            if ordered and stage.writes:
                itf.set_inputs([values[c] for c in signal_columns], stage.writes)
        if not ordered:
            itf.set_inputs([values[c] for c in signal_columns], self._all_links)
        return np.array(values)


def _levels(interface: Interface, allow_loops: bool) -> list[int]:
    """Stage of each output: 0 if it depends on no connected input, else 1 + its sources' stage."""
    column = {o.endpoint: k for k, o in enumerate(interface.outputs)}
    depends: list[list[int]] = []
    for o in interface.outputs:
        slave = interface.slaves[o.slave]
        sources = []
        for inp in slave.output_dependencies(o.endpoint.variable):
            signal = interface.feeding_signal(o.slave, inp)
            if signal is not None:
                sources.append(column[interface.signals[signal].endpoint])
        depends.append(sources)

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
