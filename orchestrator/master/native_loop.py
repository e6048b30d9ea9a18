"""The fixed-step loop in C (``_step_loop``, built from ``step_loop.c`` by ``make setup``).

``Execution.run`` hands it the runs it can take: every slave an FMI 2.0 or 3.0 FMU, every
output a 64-bit float (Real, Float64) read with one get call per slave and stage, every
connected input set with one set call, no held connections, Jacobi with the zero-order hold
(no extrapolation, no iteration) and observers that take the points in blocks
(``observe_block``). It makes the same FMI calls with the same arguments in the same order as
the loop in Python: per step doStep of every slave, then the exchange's plan
(``Exchange.plan``), a write skipped where the inputs hold the values already; the results are
the same to the bit. What it saves is the Python between the calls (the master's share of a
step; the FMUs' own code runs as before).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from ._step_loop import run as _run
from .exchange import Exchange, LinkGroup, Read

#: The kinds of failure ``_step_loop.run`` reports: doStep's status, a read, a write, doStep's flags.
_DO_STEP, _READ, _WRITE, _STEP_FLAGS = 0, 1, 2, 3


class NativeLoop:
    """The C loop's plan for one exchange: the slaves' functions and, per action of
    ``Exchange.plan``, its call and buffers (a write's ``last`` kept in step with its group's)."""

    def __init__(self, exchange: Exchange, functions: list[tuple[int, int, int, int, int]],
                 actions: list[tuple[Any, ...]], groups: list[LinkGroup | None], labels: list[str]) -> None:
        self.exchange = exchange
        self.functions = functions  #: per slave, ``FmuSlave.fmi_functions``
        self.actions = actions
        self.groups = groups  #: per action, its LinkGroup (None for a read)
        self.labels = labels  #: per action, the call in the Python loop's words (``getReal``, ``setFloat64``)

    def run(self, times: Sequence[float], step_size: Callable[[float, float], float],
            observers: Sequence[Any]) -> int:
        """Steps from times[0] to each later time (the exchange at times[0] done), in one call
        into C; then the points go to every observer's ``observe_block``, all in one block (a
        Ctrl-C between two steps of the C loop is raised there, so the points come after the
        loop, not between its steps). Returns the number of steps done; a failing FMI call raises
        its SlaveError, and Ctrl-C its KeyboardInterrupt, after the observers got every point
        before it."""
        slaves = self.exchange.interface.slaves
        calls = [(edition, do_step, instance, not slave.may_roll_back)
                 for slave, (edition, instance, do_step, _, _) in zip(slaves, self.functions)]
        starts = np.array(times[:-1], dtype=float)
        sizes = np.array([step_size(t0, t1) for t0, t1 in zip(times, times[1:])], dtype=float)
        out = np.empty((len(starts), len(self.exchange.interface.outputs)))
        done = np.zeros(1, dtype=np.int64)
        try:
            failure = _run(calls, self.actions, starts, sizes, out, done)
        finally:
            count = int(done[0])
            self._keep_last()
            if count:
                block = np.array(times[1:count + 1], dtype=float), out[:count]
                for o in observers:
                    o.observe_block(1, *block)
        if failure is not None:
            self._raise(failure, float(starts[count]), float(sizes[count]))
        return count

    def _keep_last(self) -> None:
        """Each write's group learns the values the C loop set last (``LinkGroup.last``)."""
        for action, group in zip(self.actions, self.groups):
            if group is not None:
                group.last.update((ref, value) for ref, value in zip(group.refs, action[-1].tolist())
                                  if not math.isnan(value) or ref in group.last)

    def _raise(self, failure: tuple[int, int, int, float], t: float, H: float) -> None:
        """Raise the SlaveError the loop in Python raises for this failed call."""
        kind, index, status, last_time = failure
        slaves = self.exchange.interface.slaves
        if kind == _DO_STEP:
            slaves[index].raise_failure(status, f"doStep at t = {t!r}, H = {H!r}")
        elif kind == _STEP_FLAGS:  # bits: 1 eventHandlingNeeded, 2 terminateSimulation, 4 earlyReturn
            slaves[index].raise_step_flags(bool(status & 1), bool(status & 2), last_time, t, H)
        else:
            slaves[self.exchange.plan[index].slave].raise_failure(status, self.labels[index])


def native_loop(exchange: Exchange, observers: Sequence[Any]) -> NativeLoop | None:
    """The C loop for this exchange, or None if it cannot take it (see the module's docstring;
    the caller checks the algorithm)."""
    slaves = exchange.interface.slaves
    if not exchange.all_real or not all(hasattr(o, "observe_block") for o in observers) \
            or not all(hasattr(s, "fmi_functions") for s in slaves):
        return None
    functions = [s.fmi_functions() for s in slaves]
    actions: list[tuple[Any, ...]] = []
    groups: list[LinkGroup | None] = []
    labels: list[str] = []
    for a in exchange.plan:
        if not isinstance(a, (Read, LinkGroup)):
            return None  # a held connection
        call = slaves[a.slave].real_call(a.refs)
        if call is None:
            return None
        (vrs, type_name), (edition, instance, _, get, set_) = call, functions[a.slave]
        if isinstance(a, Read):
            actions.append((0, edition, instance, get, vrs, np.array(a.columns, dtype=np.int64), None, None, None))
            groups.append(None)
            labels.append(f"get{type_name}")
        else:
            columns, factors, offsets = (np.array(x, dtype=dtype) for x, dtype in
                                         zip(zip(*a.terms), (np.int64, float, float)))
            last = np.array([a.last.get(r, math.nan) for r in a.refs], dtype=float)
            actions.append((1, edition, instance, set_, vrs, columns, factors, offsets, last))
            groups.append(a)
            labels.append(f"set{type_name}")
    return NativeLoop(exchange, functions, actions, groups, labels)
