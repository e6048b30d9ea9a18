"""Result files: CSV tables and plots, always written atomically (no partial file on failure)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .errors import ConfigurationError


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``; moved onto ``path`` only if the block succeeds."""
    path = Path(path)
    if path.is_dir():
        raise ConfigurationError(f"{path}: is a folder, not a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigurationError(f"{path.parent}: cannot create the folder ({error.strerror})") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray]) -> None:
    """Write equally long columns under ``header`` as CSV, full float precision (repr)."""
    data = np.column_stack([np.asarray(c, dtype=float) for c in columns])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(header), comments="", fmt="%.17g")


def plot_motion(path: Path, times: np.ndarray, q: np.ndarray, qdot: np.ndarray, title: str) -> None:
    """Two panels: position q (m) and velocity qdot (m/s) against time (s), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_q, ax_v) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    ax_q.plot(times, q, lw=1.2)
    ax_q.set_ylabel("position q (m)")
    ax_q.set_title(title)
    ax_v.plot(times, qdot, lw=1.2, color="tab:orange")
    ax_v.set_ylabel("velocity qdot (m/s)")
    ax_v.set_xlabel("time (s)")
    for ax in (ax_q, ax_v):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
