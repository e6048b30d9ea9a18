"""Where a sweep's tasks run: in this process, in a local process pool, or on a Dask cluster.

A task is any picklable object with ``run() -> result``; a runner returns the results in the
order of the tasks. A task that raises is not lost: the runner returns a ``TaskFailure`` in its
place (message and exception type), so the other tasks still finish and the table shows it.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import multiprocessing
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from ..errors import ConfigurationError
from ..master.interrupt import ignore_in_worker


class Task(Protocol):
    """One unit of work of a sweep."""

    def run(self) -> Any:
        """Do the work and return a picklable result."""


@dataclass(frozen=True)
class TaskFailure:
    """What is returned in place of the result of a task that raised."""

    kind: str
    message: str


def run_task(task: Task) -> Any:
    """``task.run()``, or a TaskFailure describing why it failed (never raises)."""
    try:
        return task.run()
    except Exception as error:  # reported per task; the sweep goes on
        return TaskFailure(type(error).__name__, str(error) or type(error).__name__)


class Progress:
    """A one-line progress bar on a terminal (stderr); silent when stderr is not a terminal."""

    def __init__(self, total: int, label: str, stream: Any = None) -> None:
        self.total, self.done, self.label = total, 0, label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())

    def advance(self) -> None:
        """One more task finished."""
        self.done += 1
        if self.enabled:
            width = 30
            filled = int(width * self.done / max(self.total, 1))
            self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}")
            if self.done == self.total:
                self.stream.write("\n")
            self.stream.flush()


class Runner(Protocol):
    """Runs tasks, returning results (or TaskFailures) in task order."""

    def map(self, tasks: Sequence[Task], label: str) -> list[Any]:
        """Run every task."""


class LocalRunner:
    """A pool of ``jobs`` worker processes (spawned); ``jobs = 1`` runs in this process."""

    def __init__(self, jobs: int | None = None) -> None:
        if jobs is None:
            jobs = os.cpu_count() or 1
        if jobs < 1:
            raise ConfigurationError(f"--jobs = {jobs!r} must be >= 1")
        self.jobs = jobs

    def map(self, tasks: Sequence[Task], label: str) -> list[Any]:
        progress = Progress(len(tasks), label)
        if self.jobs == 1 or len(tasks) <= 1:
            results = []
            for task in tasks:
                results.append(run_task(task))
                progress.advance()
            return results
        context = multiprocessing.get_context("spawn")  # no FMU state inherited by fork
        with cf.ProcessPoolExecutor(max_workers=min(self.jobs, len(tasks)), mp_context=context,
                                    initializer=ignore_in_worker) as pool:
            futures = [pool.submit(run_task, t) for t in tasks]
            try:
                return _collect(futures, cf.as_completed, progress)
            except KeyboardInterrupt:  # Ctrl-C: this process stops the workers (they ignore it)
                workers = list((getattr(pool, "_processes", None) or {}).values())  # no public way before 3.14
                pool.shutdown(wait=False, cancel_futures=True)
                for process in workers:
                    process.terminate()
                raise


def _collect(futures: list[Any], as_completed: Callable[[list[Any]], Any], progress: Progress) -> list[Any]:
    index = {id(f): i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    for future in as_completed(futures):
        try:
            results[index[id(future)]] = future.result()
        except Exception as error:  # the worker itself died (e.g. a crash inside an FMU)
            results[index[id(future)]] = TaskFailure(type(error).__name__, str(error) or "worker failed")
        progress.advance()
    return results


# -- Dask --------------------------------------------------------------------------------
def fmu_blobs(paths: Sequence[Path]) -> dict[str, bytes]:
    """The FMU files' bytes by content hash, to ship to workers that lack the files."""
    blobs = {}
    for path in paths:
        data = Path(path).read_bytes()
        blobs[hashlib.sha256(data).hexdigest()] = data
    return blobs


def materialise(digest: str, blobs: dict[str, bytes]) -> Path:
    """The FMU with this content hash as a local file on the worker (written once, atomically)."""
    folder = Path(tempfile.gettempdir()) / "cosim-pde-ode-fmus"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{digest}.fmu"
    if not path.is_file():
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part")
        with os.fdopen(fd, "wb") as f:
            f.write(blobs[digest])
        os.replace(tmp, path)
    return path


class DaskRunner:
    """Sends the tasks to a Dask distributed scheduler; the FMUs travel with them.

    Each task must offer ``fmu_paths()`` and ``with_fmus(mapping)``: the runner ships every
    FMU once (scattered to all workers) and each worker rewrites its task's FMU paths to local
    copies. Workers need only this package installed (``pip install '.[distributed]'``).
    """

    def __init__(self, address: str | Any) -> None:
        try:
            from dask.distributed import Client
        except ImportError:
            raise ConfigurationError("--scheduler needs Dask: pip install '.[distributed]'") from None
        try:
            self.client = address if isinstance(address, Client) else Client(address, timeout=30)
        except (OSError, TimeoutError, ValueError) as error:
            raise ConfigurationError(f"--scheduler {address!r}: cannot connect ({error})") from None

    def map(self, tasks: Sequence[Task], label: str) -> list[Any]:
        from dask.distributed import as_completed

        paths = sorted({p for t in tasks for p in t.fmu_paths()})  # type: ignore[attr-defined]
        blobs = fmu_blobs(paths)
        digest_of = {p: hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}
        shipped = self.client.scatter(blobs, broadcast=True)
        futures = [self.client.submit(_run_remote, t, {str(p): d for p, d in digest_of.items()}, shipped,
                                      pure=False) for t in tasks]
        return _collect(futures, as_completed, Progress(len(tasks), label))


def _run_remote(task: Any, digests: dict[str, str], blobs: dict[str, bytes]) -> Any:
    """On a worker: point the task at local copies of its FMUs, then run it."""
    try:
        local = {path: materialise(digest, blobs) for path, digest in digests.items()}
        task = task.with_fmus(local)
    except Exception as error:
        return TaskFailure(type(error).__name__, f"cannot set up the FMUs on the worker: {error}")
    return run_task(task)
