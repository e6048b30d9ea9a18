"""Result files: CSV tables and plots, always written atomically (no partial file on failure)."""

from __future__ import annotations

import contextlib
import csv
import os
import stat
import tempfile
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from .errors import ConfigurationError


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


def write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray]) -> None:
    """Write equally long columns under ``header`` as CSV, full float precision (17 digits).

    Writes ``path`` directly: wrap in ``atomic_paths`` for an all-or-nothing result.
    """
    data = np.column_stack([np.asarray(c, dtype=float) for c in columns])
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="", fmt="%.17g")


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path, legend_size: int = 7) -> None:
    """Grid and legend on every axis that has labelled lines, then write the PNG and close."""
    for ax in fig.axes:
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=legend_size)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    pyplot().close(fig)


def plot_motion(path: Path, times: np.ndarray, q: np.ndarray, qdot: np.ndarray, title: str) -> None:
    """Two panels: position q (m) and velocity qdot (m/s) against time (s), as a PNG at ``path``."""
    fig, (ax_q, ax_v) = pyplot().subplots(2, 1, sharex=True, figsize=(8, 5.5))
    ax_q.plot(times, q, lw=1.2)
    ax_q.set_ylabel("position q (m)")
    ax_q.set_title(title)
    ax_v.plot(times, qdot, lw=1.2, color="tab:orange")
    ax_v.set_ylabel("velocity qdot (m/s)")
    ax_v.set_xlabel("time (s)")
    save_figure(fig, path)


def plot_space_time(path: Path, x: np.ndarray, times: np.ndarray, field: np.ndarray, q: np.ndarray,
                    title: str) -> None:
    """The field u(x, t) as a picture (x across, time up) with the body's path q(t) on it."""
    fig, ax = pyplot().subplots(figsize=(9, 5))
    image = ax.pcolormesh(x, times, field, shading="nearest", cmap="viridis")
    fig.colorbar(image, ax=ax, label="u (field value)")
    ax.plot(np.clip(q, x[0], x[-1]), times, color="white", lw=1.0, label="body q(t), clamped to [0, L]")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("time (s)")
    ax.set_title(title)
    save_figure(fig, path)
