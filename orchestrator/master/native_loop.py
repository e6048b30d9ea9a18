"""The fixed-step loop in C (``_step_loop``, built from ``step_loop.c`` by ``make setup``).

``Execution.run`` hands it the runs it can take: every slave an FMI 2.0 FMU, every output Real
and read with one fmi2GetReal per slave and stage, every connected input set with one
fmi2SetReal, no held connections, Jacobi with the zero-order hold (no extrapolation, no
iteration) and observers that take the points in blocks (``observe_block``). It makes the same
FMI calls with the same arguments in the same order as the loop in Python: per step
fmi2DoStep of every slave, then the exchange's plan (``Exchange.plan``), a write skipped where
the inputs hold the values already; the results are the same to the bit. What it saves is the
Python between the calls (the master's share of a step; the FMUs' own code runs as before).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from ._step_loop import run as _run
from .exchange import Exchange, LinkGroup, Read
from .variable_types import REAL

#: The kinds of failure ``_step_loop.run`` reports: doStep, a read, a write.
_DO_STEP, _READ = 0, 1  # 2: a write


class NativeLoop:
    """The C loop's plan for one exchange: the slaves' functions and, per action of
    ``Exchange.plan``, its call and buffers (a write's ``last`` kept in step with its group's)."""

    def __init__(self, exchange: Exchange, slaves: list[tuple[int, int, int, bool]],
                 actions: list[tuple[Any, ...]], groups: list[LinkGroup | None]) -> None:
        self.exchange = exchange
        self.slaves = slaves
        self.actions = actions
        self.groups = groups

    def run(self, times: Sequence[float], step_size: Callable[[float, float], float],
            observers: Sequence[Any]) -> int:
        """Steps from times[0] to each later time (the exchange at times[0] done), in one call
        into C; then the points go to every observer's ``observe_block``, all in one block (a
        Ctrl-C between two steps of the C loop is raised there, so the points come after the
        loop, not between its steps). Returns the number of steps done; a failing FMI call raises
        its SlaveError, and Ctrl-C its KeyboardInterrupt, after the observers got every point
        before it."""
        slaves = self.exchange.interface.slaves
        calls = [(do_step, component, not slaves[i].may_roll_back) for i, (component, do_step, _, _) in
                 enumerate(self.slaves)]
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
                group.last.update((ref, value) for ref, value in zip(group.refs, action[7].tolist())
                                  if not math.isnan(value) or ref in group.last)

    def _raise(self, failure: tuple[int, int, int], t: float, H: float) -> None:
        """Raise the SlaveError the loop in Python raises for this failed call."""
        kind, index, status = failure
        slaves = self.exchange.interface.slaves
        if kind == _DO_STEP:
            slaves[index].raise_failure(status, f"doStep at t = {t!r}, H = {H!r}")
        else:
            slave = slaves[self.exchange.plan[index].slave]
            slave.raise_failure(status, f"{'get' if kind == _READ else 'set'}{REAL.function}")


def native_loop(exchange: Exchange, observers: Sequence[Any]) -> NativeLoop | None:
    """The C loop for this exchange, or None if it cannot take it (see the module's docstring;
    the caller checks the algorithm)."""
    slaves = exchange.interface.slaves
    if not exchange.all_real or not all(hasattr(o, "observe_block") for o in observers):
        return None
    functions = [getattr(s, "fmi2_functions", lambda: None)() for s in slaves]
    if any(f is None for f in functions):
        return None
    actions: list[tuple[Any, ...]] = []
    groups: list[LinkGroup | None] = []
    for a in exchange.plan:
        if not isinstance(a, (Read, LinkGroup)):
            return None  # a held connection
        vrs = slaves[a.slave].real_call(a.refs)
        if vrs is None:
            return None
        component, _, get_real, set_real = functions[a.slave]
        if isinstance(a, Read):
            actions.append((0, component, get_real, vrs, np.array(a.columns, dtype=np.int64), None, None, None))
            groups.append(None)
        else:
            columns, factors, offsets = (np.array(x, dtype=dtype) for x, dtype in
                                         zip(zip(*a.terms), (np.int64, float, float)))
            last = np.array([a.last.get(r, math.nan) for r in a.refs], dtype=float)
            actions.append((1, component, set_real, vrs, columns, factors, offsets, last))
            groups.append(a)
    return NativeLoop(exchange, functions, actions, groups)  # type: ignore[arg-type]
