"""Result files: CSV tables and plots, always written atomically (no partial file on failure)."""

from __future__ import annotations

import contextlib
import csv
import os
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ._float_text import csv_rows
from .errors import ConfigurationError
from .master.components import Slave
from .master.execution import stack_rows
from .master.variable_types import REAL, REAL_CSV, Family, ValueType
from .systems.system import System
from .studies.styles import COSIMULATION, COSIMULATION_MARKERS, FIELD_UNIT, MONOLITHIC, Style, series_colour


@contextlib.contextmanager
def atomic_paths(*paths: Path | None) -> Iterator[list[Path | None]]:
    """Temporary paths beside the targets (None stays None), moved onto them only if the block succeeds.

    Either every target file appears, complete, or none is touched. A target that is a symlink
    is written through: its file is replaced and the link stays. Each target must be a
    regular file or not exist yet (``check_outputs``), and no two may be the same file.
    """
    targets = [None if p is None else Path(p) for p in paths]
    _check_all([(p, str(p)) for p in targets if p is not None])
    resolved = [None if p is None else _resolved(p) for p in targets]
    temps: list[Path | None] = []
    try:
        for path in resolved:
            temps.append(None if path is None else _temporary_beside(path))
        yield temps
        for tmp, path in zip(temps, resolved):
            if tmp is not None and path is not None:
                os.replace(tmp, path)
    finally:
        for tmp in temps:
            if tmp is not None and tmp.exists():
                tmp.unlink()


def check_outputs(named: Mapping[str, Path | str | None]) -> None:
    """Before any work: every output file can be written, so that a long run does not fail at
    its end. ``named`` maps how the user named each file (e.g. ``--output out.csv``, the start
    of an error message) to its path (None: not given). Each must be a regular file we may
    replace, or not exist yet in a folder we can create files in, and no two may be the same
    file (compared after following symlinks): ConfigurationError naming the option. Nothing is
    created (a probe file in the folder is removed at once)."""
    _check_all([(Path(path), label) for label, path in named.items() if path is not None])


def _check_all(files: Sequence[tuple[Path, str]]) -> None:
    seen: dict[Path, str] = {}
    for path, label in files:
        target = _resolved(path)
        if target in seen:
            raise ConfigurationError(f"{seen[target]} and {label} are the same file: give two different files")
        seen[target] = label
        _check_writable(target, label)


def _resolved(path: Path) -> Path:
    """The file a path names, symlinks followed (also a dangling link's target), made absolute."""
    return Path(os.path.realpath(path))


#: What a non-regular file is, by its stat mode.
_KINDS = ((stat.S_ISDIR, "a folder, not a file name"), (stat.S_ISCHR, "a character device, not a regular file"),
          (stat.S_ISBLK, "a block device, not a regular file"), (stat.S_ISFIFO, "a FIFO, not a regular file"),
          (stat.S_ISSOCK, "a socket, not a regular file"))


def _check_writable(target: Path, label: str) -> None:
    try:
        mode = os.stat(target).st_mode
    except (FileNotFoundError, NotADirectoryError):  # not there yet (or a file stands where a folder should)
        mode = None
    except OSError as error:
        raise ConfigurationError(f"{label}: cannot write here ({error.strerror})") from None
    if mode is not None:
        for test, kind in _KINDS:
            if test(mode):
                raise ConfigurationError(f"{label}: is {kind}")
        if not os.access(target, os.W_OK):
            raise ConfigurationError(f"{label}: the file is read-only, not ours to replace")
    folder = target.parent
    while not folder.exists():  # the nearest existing folder: the missing ones would be created there
        folder = folder.parent
    if not folder.is_dir():
        raise ConfigurationError(f"{label}: {folder} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".probe", dir=folder)
    except OSError as error:
        raise ConfigurationError(f"{label}: cannot write in {folder} ({error.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def _temporary_beside(path: Path) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    except OSError as error:
        raise ConfigurationError(f"{path}: cannot write here ({error.strerror})") from None
    os.close(fd)
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)  # a file we replace keeps its mode
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask  # mkstemp makes 0600; a new result file gets the usual mode
    os.chmod(tmp, mode)
    return Path(tmp)


def read_csv_column(path: Path, column: str) -> list[float]:
    """The values of one column of a CSV file with a header row (e.g. a run's output).

    ConfigurationError naming the file, and the line of a value that is not a number.
    """
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as error:
        raise ConfigurationError(f"{path}: cannot read ({error.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigurationError(f"{path}: is not a text CSV file") from None
    header = [h.strip() for h in rows[0]] if rows else []
    if column not in header:
        found = f"its columns: {', '.join(header)}" if header else "it is empty"
        raise ConfigurationError(f"{path}: has no column {column!r} ({found})")
    k = header.index(column)
    values = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        text = row[k].strip() if k < len(row) else ""
        try:
            values.append(float(text))
        except ValueError:
            raise ConfigurationError(f"{path}: line {line}: {column} = {text!r} is not a number") from None
    return values


def write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray],
              types: Sequence[ValueType] | None = None) -> None:
    """Write equally long columns under ``header`` as CSV, full float precision (17 digits).

    ``types`` (default: every column Real) formats each column (``ValueType.csv``): integers
    as integers, Booleans 0/1, Strings quoted with inner quotes doubled (RFC 4180); a header
    name with a comma, quote or line break is quoted too. Lines end in LF.
    Writes ``path`` directly: wrap in ``atomic_paths`` for an all-or-nothing result.
    """
    with open(path, "w", newline="", encoding="utf-8") as f:
        f.write(",".join(_header_field(h) for h in header) + "\n")
        if types is None or all(t.family is Family.REAL for t in types):
            f.write(_real_rows(columns))
            return
        # One printf format per row formats the Real fields; the others are CSV text already.
        row = ",".join(REAL_CSV if t.family is Family.REAL else "%s" for t in types) + "\n"
        cells = [_cells(t, c) for t, c in zip(types, columns)]
        f.writelines(row % values for values in zip(*cells))


def _real_rows(columns: Sequence[Sequence[float]]) -> str:
    """Real columns as CSV rows, by the C formatter ``csv_rows``: every value exactly as
    ``REAL_CSV % value`` gives it, about 10 times faster (docs/benchmarks.md)."""
    if not len(columns):
        return ""
    return csv_rows(np.column_stack([np.asarray(c, dtype=np.float64) for c in columns]))


def _cells(vtype: ValueType, column: Sequence[Any]) -> list[Any]:
    """A column as ``write_csv``'s row format takes it: Real values as numbers, others as CSV text."""
    if vtype.family is Family.REAL:
        return column.tolist() if isinstance(column, np.ndarray) else list(column)
    return [vtype.csv(v) for v in column]


#: The variables of a component with a field (the FMI 3.0 fluid): the field ``u``, a Float64
#: array output, and its grid ``x``, a Float64 array of the same size (an output or a
#: calculated parameter), both of one dimension.
FIELD_OUTPUT, GRID_OUTPUT = "u", "x"
GRID_CAUSALITIES = ("output", "calculatedParameter")


@dataclass(frozen=True)
class FieldRecord:
    """The field snapshots of one component: the grid ``x`` (m) and the field ``u`` at each
    communication point (one row per time)."""

    component: str
    x: np.ndarray
    times: np.ndarray
    u: np.ndarray


def field_components(system: System) -> list[str]:
    """The components of ``system`` that have a field: a Float64 array output ``u`` and a
    Float64 array ``x`` of the same dimensions, an output or a calculated parameter (read from
    their FMUs' model descriptions)."""
    from .master.components import read_description

    found = []
    for c in system.components:
        md = read_description(c.name, Path(c.fmu))
        by_name = {v.name: v for v in md.modelVariables}
        u, x = by_name.get(FIELD_OUTPUT), by_name.get(GRID_OUTPUT)
        if (u is not None and x is not None and u.causality == "output" and x.causality in GRID_CAUSALITIES
                and u.type == x.type == "Float64" and len(u.dimensions) == len(x.dimensions) == 1
                and u.shape == x.shape):
            found.append(c.name)
    return found


class FieldRecorder:
    """An observer of a run (``execution.simulate``) that keeps the field of the given
    components: the grid ``x`` read once, when every FMU is initialised (a fixed grid), and the
    field ``u`` at every communication point from the outputs."""

    def __init__(self, components: Sequence[str]) -> None:
        self.components = list(components)
        self._grids: dict[str, np.ndarray] = {}
        self._columns: dict[str, list[int]] = {}
        self._times: list[float] = []
        self._rows: list[Sequence[Any]] = []

    def initialized(self, slaves: Sequence[Slave]) -> None:
        """Read each component's grid (its variables have their final shapes by now)."""
        for slave in slaves:
            if slave.name in self.components:
                x = slave.variable(GRID_OUTPUT)
                self._grids[slave.name] = np.asarray(slave.get_values(range(x.ref, x.ref + x.size)), dtype=float)

    def start(self, columns: Sequence[str], n_points: int | None) -> None:
        index = {name: k for k, name in enumerate(columns)}
        for c in self.components:
            self._columns[c] = [index[f"{c}.{FIELD_OUTPUT}[{k + 1}]"] for k in range(self._grids[c].size)]
        self._times, self._rows = [], []

    def observe(self, index: int, t: float, outputs: Sequence[Any]) -> None:
        self._times.append(t)
        self._rows.append(outputs)

    def records(self) -> list[FieldRecord]:
        """One FieldRecord per component, in the order given."""
        values = stack_rows(self._rows, 0)
        times = np.array(self._times)
        return [FieldRecord(c, self._grids[c], times, np.asarray(values[:, self._columns[c]], dtype=float))
                for c in self.components]


def position_labels(x: np.ndarray) -> list[str]:
    """Each grid position as short as it can be written while the positions stay distinct
    (12 significant digits, more only if two would read alike): 0.05, 0.1, 0.15, ..."""
    for digits in range(12, 18):
        labels = [f"{v:.{digits}g}" for v in x]
        if len(set(labels)) == len(labels):
            return labels
    return [repr(float(v)) for v in x]


def field_header(fields: Sequence[FieldRecord]) -> list[str]:
    """``time`` then ``u(x=<position>)`` per grid position; with several components each
    name is ``<component>.u(x=<position>)``."""
    named = len(fields) > 1
    return ["time"] + [f"{f.component + '.' if named else ''}{FIELD_OUTPUT}(x={label})"
                       for f in fields for label in position_labels(f.x)]


def write_field_csv(path: Path, fields: Sequence[FieldRecord]) -> None:
    """The fields as one CSV table, time by x: one row per communication point, columns
    ``field_header``, full precision (``write_csv``; wrap in ``atomic_paths``)."""
    columns = [fields[0].times] + [f.u[:, k] for f in fields for k in range(f.x.size)]
    write_csv(path, field_header(fields), columns, [REAL] * len(columns))


def _header_field(name: str) -> str:
    return f'"{name.replace(chr(34), chr(34) * 2)}"' if any(c in name for c in ',"\r\n') else name


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def new_figure(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Any, Any]:
    """``pyplot.subplots`` with constrained layout: no clipped labels, room for ``save_figure``'s
    legend outside the axes."""
    return pyplot().subplots(nrows, ncols, layout="constrained", **kwargs)


#: Where ``save_figure`` puts the figure's legend: outside the axes, right of them or below.
LEGEND_PLACES = {"right": "outside right upper", "below": "outside lower center"}


def save_figure(fig: Any, path: Path, legend_size: int = 8, legend: str = "right", legend_columns: int = 1) -> None:
    """Grid on every axis, one legend for the figure outside the axes (each label once, in the
    order drawn), then write the PNG with nothing clipped and close. ``fig``: from ``new_figure``."""
    entries: dict[str, Any] = {}
    for ax in fig.axes:
        if hasattr(ax, "_colorbar"):
            continue
        ax.grid(alpha=0.3, which="both")
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    if entries:
        fig.legend(list(entries.values()), list(entries), loc=LEGEND_PLACES[legend], fontsize=legend_size,
                   ncols=legend_columns, frameon=False)
    fig.savefig(path, dpi=110, format="png", bbox_inches="tight", pad_inches=0.1)
    pyplot().close(fig)


@dataclass(frozen=True)
class Quantity:
    """What a plot's axis shows, e.g. ``Quantity("position", "q", "m")``."""

    name: str
    symbol: str
    unit: str

    @property
    def label(self) -> str:
        """The axis label: name, symbol and unit."""
        return f"{self.name} {self.symbol} ({self.unit})"


POSITION = Quantity("position", "q", "m")
VELOCITY = Quantity("velocity", "qdot", "m/s")
FIELD = Quantity("field", "u", FIELD_UNIT)


@dataclass(frozen=True)
class Curve:
    """One series of a comparison: the monolithic model's values and, if given, the
    co-simulation's, drawn over them and as a difference in the panel below."""

    label: str
    values: np.ndarray
    color: str
    cosimulation: np.ndarray | None = None


def plot_comparison(path: Path, times: np.ndarray, panels: Sequence[tuple[Quantity, Sequence[Curve]]],
                    title: str, cosimulation: str = "") -> None:
    """One panel per quantity (monolithic solid, co-simulation dashed with sparse markers), each
    followed by a panel of the co-simulation's difference from the monolithic model where it
    has one (``cosimulation``: how the co-simulation was run, for the title)."""
    rows: list[tuple[Quantity, Sequence[Curve], bool]] = []
    for quantity, curves in panels:
        rows.append((quantity, curves, False))
        if any(c.cosimulation is not None for c in curves):
            rows.append((quantity, curves, True))
    fig, axes = new_figure(len(rows), 1, sharex=True, squeeze=False, figsize=(10, 1.8 + 1.9 * len(rows)),
                           height_ratios=[1 if diff else 2 for _, _, diff in rows])
    every = max(1, len(times) // COSIMULATION_MARKERS)
    for ax, (quantity, curves, diff) in zip(axes[:, 0], rows):
        if diff:
            for c in curves:
                if c.cosimulation is not None:
                    ax.plot(times, c.cosimulation - c.values, color=c.color, lw=1.2)
            ax.axhline(0.0, color="black", lw=0.6)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
            ax.set_ylabel(f"{quantity.symbol}: co-simulation\n− monolithic ({quantity.unit})")
            continue
        for c in curves:
            if c.cosimulation is None:
                ax.plot(times, c.values, color=c.color, lw=1.6, label=c.label)
            else:
                ax.plot(times, c.values, color=c.color, label=f"{c.label}, monolithic", **MONOLITHIC)
                ax.plot(times, c.cosimulation, color=c.color, markevery=every, label=f"{c.label}, co-simulation",
                        **COSIMULATION)
        ax.set_ylabel(quantity.label)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title + (f"\nco-simulation: {cosimulation}" if cosimulation else ""))
    save_figure(fig, path, legend="below", legend_columns=2)


def plot_motion(path: Path, times: np.ndarray, q: np.ndarray, qdot: np.ndarray, title: str) -> None:
    """Two panels: position q (m) and velocity qdot (m/s) against time (s), as a PNG at ``path``."""
    fig, (ax_q, ax_v) = new_figure(2, 1, sharex=True, figsize=(8, 5.5))
    ax_q.plot(times, q, **Style(series_colour(0)).kwargs())
    ax_q.set_ylabel(POSITION.label)
    ax_q.set_title(title)
    ax_v.plot(times, qdot, **Style(series_colour(1)).kwargs())
    ax_v.set_ylabel(VELOCITY.label)
    ax_v.set_xlabel("time (s)")
    save_figure(fig, path)


def plot_space_time(path: Path, x: np.ndarray, times: np.ndarray, field: np.ndarray, q: np.ndarray,
                    title: str) -> None:
    """The field u(x, t) as a picture (x across, time up) with the body's path q(t) on it
    (white with a black edge: visible on the picture and in the legend)."""
    from matplotlib import patheffects

    fig, ax = new_figure(figsize=(9, 5.5))
    image = ax.pcolormesh(x, times, field, shading="nearest", cmap="viridis")
    fig.colorbar(image, ax=ax, label=FIELD.label)
    ax.plot(np.clip(q, x[0], x[-1]), times, color="white", lw=1.4, label="body q(t), clamped to [0, L]",
            path_effects=[patheffects.Stroke(linewidth=3.0, foreground="black"), patheffects.Normal()])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("time (s)")
    ax.set_title(title)
    save_figure(fig, path, legend="below")
