"""Reference trajectories given as tables: a CSV file (``--reference FILE.csv``) or the
co-simulation's own extrapolated limit (``--reference self``).

A table holds one row per time and one column per output ``component.variable``; it is read
at other times by a cubic spline (not-a-knot) through its points, which returns the table's
own values at its points, so a run whose communication points are among the table's times is
compared with the table itself. Between points the spline's error is O(dt^4) for a smooth
trajectory (O(dt^3) where the trajectory's third derivative jumps).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from ..errors import ConfigurationError

#: Relative slack on times (s) when checking a table's coverage and sampling.
TIME_SLACK = 1e-9


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Values of outputs at increasing times, sampled anywhere in [times[0], times[-1]]."""

    label: str  #: how errors.csv and the report name it, e.g. ``self`` or ``file ref.csv``
    times: np.ndarray
    values: Mapping[str, np.ndarray]
    _splines: dict[str, CubicSpline] = field(default_factory=dict, repr=False)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self.values)

    def sample(self, output: str, times: np.ndarray) -> np.ndarray:
        """The output at ``times`` (in the table's span), by the cubic spline through its points."""
        if output not in self.values:
            raise ConfigurationError(f"the reference {self.label} has no output {output!r} "
                                     f"(it has: {', '.join(self.values)})")
        t = np.asarray(times, dtype=float)
        if output not in self._splines:
            self._splines[output] = CubicSpline(self.times, self.values[output])
        exact = np.searchsorted(self.times, t)
        exact = np.minimum(exact, self.times.size - 1)
        hit = self.times[exact] == t
        out = self._splines[output](t)
        out[hit] = self.values[output][exact[hit]]  # the table's own value where it has one
        return out

    def check_covers(self, start: float, stop: float, finest: float) -> None:
        """ConfigurationError unless the table spans [start, stop] with points at most ``finest`` apart."""
        slack = TIME_SLACK * max(1.0, abs(start), abs(stop))
        first, last = float(self.times[0]), float(self.times[-1])
        if first > start + slack or last < stop - slack:
            raise ConfigurationError(f"the reference {self.label} covers [{first:g}, {last:g}] s, not the run's "
                                     f"[{start:g}, {stop:g}] s")
        low = max(int(np.searchsorted(self.times, start + slack, side="right")) - 1, 0)
        high = min(int(np.searchsorted(self.times, stop - slack, side="left")), self.times.size - 1)
        spanning = self.times[low:high + 1]  # from the last point at or before start to the first at or after stop
        widest = float(np.max(np.diff(spanning))) if spanning.size > 1 else math.inf
        if widest > finest * (1 + TIME_SLACK) + slack:
            raise ConfigurationError(f"the reference {self.label} is sampled coarser ({widest:g} s between "
                                     f"points) than the finest macro step, {finest:g} s: it cannot resolve "
                                     "the errors of the finest runs")


def read_trajectory(path: Path) -> Trajectory:
    """A reference table from a CSV file: a ``time`` column (s, increasing) and columns named
    like the run's outputs (``component.variable``). ConfigurationError naming the file and
    the problem (missing ``time``, a value that is not a number, times not increasing)."""
    try:
        with open(path, newline="") as f:
            rows = [row for row in csv.reader(f) if row]
    except OSError as error:
        raise ConfigurationError(f"--reference {path}: cannot read ({error.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigurationError(f"--reference {path}: is not a text CSV file") from None
    if not rows:
        raise ConfigurationError(f"--reference {path}: the file is empty")
    header = [h.strip() for h in rows[0]]
    if "time" not in header:
        raise ConfigurationError(f"--reference {path}: has no column 'time' (its columns: {', '.join(header)})")
    data = np.empty((len(rows) - 1, len(header)))
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigurationError(f"--reference {path}: line {line} has {len(row)} values, the header "
                                     f"{len(header)}")
        for k, text in enumerate(row):
            try:
                data[line - 2, k] = float(text)
            except ValueError:
                raise ConfigurationError(f"--reference {path}: line {line}: {header[k]} = {text.strip()!r} "
                                         "is not a number") from None
    times = data[:, header.index("time")]
    if times.size < 2 or not np.all(np.diff(times) > 0) or not np.all(np.isfinite(data)):
        raise ConfigurationError(f"--reference {path}: needs at least two rows, finite values and times that "
                                 "increase from row to row")
    values = {name: data[:, k].copy() for k, name in enumerate(header) if name != "time"}
    return Trajectory(f"file {Path(path).name}", times, values)


def pick_outputs(trajectory: Trajectory, wanted: Sequence[str], given: bool) -> tuple[str, ...]:
    """The outputs to compare with a table: all of ``wanted`` if given (each must be a column),
    else those of the defaults ``wanted`` that the table has (at least one)."""
    missing = [name for name in wanted if name not in trajectory.values]
    if given and missing:
        raise ConfigurationError(f"the reference {trajectory.label} has no column {missing[0]!r} "
                                 f"(its columns: {', '.join(trajectory.outputs)})")
    chosen = tuple(name for name in wanted if name in trajectory.values)
    if not chosen:
        raise ConfigurationError(f"the reference {trajectory.label} has none of the outputs to compare "
                                 f"({', '.join(wanted)}); its columns: {', '.join(trajectory.outputs)} "
                                 "(name them component.variable, or give --compare)")
    return chosen
