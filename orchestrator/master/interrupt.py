"""Ctrl-C that stops a command cleanly: never inside an FMU's own Python code.

Python turns SIGINT into KeyboardInterrupt in whatever Python code runs at that moment. In a
co-simulation that is mostly the FMUs' Python (pythonfmu runs it inside each FMI call), where
the exception takes pythonfmu's fatal-error path (``Fatal py exception encountered``) instead
of stopping the run; in a logger callback that C calls during an FMI call, ctypes prints it
and drops it. ``deferred_to_master`` installs a handler that raises KeyboardInterrupt only when
no frame of the interrupted call stack belongs to an FMU, pythonfmu or such a ``callback``;
otherwise it asks again a few milliseconds later (SIGALRM), by which time the FMI call has
usually returned to the master. The run then unwinds as for any error: the FMUs are freed, no
output file is written.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import threading
from pathlib import Path
from types import CodeType, FrameType
from typing import Any, Callable, Iterator, Sequence, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: Seconds between attempts to raise while the interrupted code is an FMU's.
RETRY_S = 0.005


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with where the run had got to (the message: e.g. ``at t = 12.3 s``)."""


@functools.lru_cache(maxsize=None)
def _fmu_code(filename: str) -> bool:
    """Code that runs inside an FMI call: pythonfmu, or a file under an extracted FMU's
    ``resources/`` (beside its modelDescription.xml)."""
    parts = Path(filename).parts
    return "pythonfmu" in parts or any(
        part == "resources" and Path(*parts[:i], "modelDescription.xml").is_file() for i, part in enumerate(parts))


#: Python functions that C code calls back during an FMI call (the FMUs' logger): ctypes
#: swallows an exception raised in them, so Ctrl-C waits until they have returned.
_CALLBACKS: set[CodeType] = set()


def callback(function: F) -> F:
    """Mark ``function`` as called from C during FMI calls (``deferred_to_master`` waits for it)."""
    _CALLBACKS.add(function.__code__)
    return function


def _inside_fmu(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code in _CALLBACKS or _fmu_code(frame.f_code.co_filename):
            return True
        frame = frame.f_back
    return False


def _handler(signum: int, frame: FrameType | None) -> None:
    if _inside_fmu(frame):
        signal.setitimer(signal.ITIMER_REAL, RETRY_S)  # try again when the FMI call has returned
        return
    signal.setitimer(signal.ITIMER_REAL, 0)
    raise KeyboardInterrupt


@contextlib.contextmanager
def deferred_to_master() -> Iterator[None]:
    """Within the block, Ctrl-C raises KeyboardInterrupt in the master's code only (signal
    handlers belong to the main thread: in another thread the block changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler), signal.signal(signal.SIGALRM, _handler)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGALRM, previous[1])


def ignore_in_worker() -> None:
    """For worker processes of a pool: Ctrl-C at the terminal reaches the whole process group;
    the parent process stops the workers, they do not stop themselves inside an FMU."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Clock:
    """An observer that keeps the time of the last communication point (for ``Interrupted``; a
    ``BlockObserver``)."""

    def __init__(self) -> None:
        self.t: float | None = None

    def start(self, columns: Sequence[str], n_points: int | None) -> None:
        pass

    def observe(self, index: int, t: float, outputs: Sequence[Any]) -> None:
        self.t = t

    def observe_block(self, first: int, times: Any, outputs: Any) -> None:
        self.t = float(times[-1])

    def where(self) -> str:
        """``at t = ... s`` (the last point reached), or ``before the first step``."""
        return "before the first step" if self.t is None else f"at t = {self.t:.12g} s"

