"""Shared fixtures: the FMUs are built once per test session into a temporary folder."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from fmus.build import FmuName, build_all


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder holding freshly built AdvectionMOL.fmu, TravellingWave.fmu, MassSpringDamper.fmu (FMI 2.0)
    and fmi3/ with their FMI 3.0 editions."""
    dest = tmp_path_factory.mktemp("fmus")
    build_all(dest)
    return dest


@pytest.fixture(scope="session")
def fmu_paths(fmu_dir: Path) -> dict[FmuName, Path]:
    """Path of each built FMU by name."""
    return {name: fmu_dir / f"{name.value}.fmu" for name in FmuName}


@pytest.fixture(scope="session")
def fmu3_paths(fmu_dir: Path) -> dict[FmuName, Path]:
    """Path of each built FMU's FMI 3.0 edition (``fmi3/`` beside the FMI 2.0 ones) by name."""
    return {name: fmu_dir / "fmi3" / f"{name.value}.fmu" for name in FmuName}


def _opened(paths: dict[FmuName, Path], kind: type) -> Iterator[Callable[..., object]]:
    """A factory _open(name, instance_name) -> a fresh instance of ``kind``; all freed at the end."""
    opened: list = []

    def _open(name: FmuName, instance_name: str | None = None):
        fmu = kind(paths[name], instance_name or name.value)
        opened.append(fmu)
        return fmu

    yield _open
    for fmu in reversed(opened):
        fmu.free()


@pytest.fixture
def open_fmu(fmu_paths: dict[FmuName, Path]) -> Iterator[Callable[..., "Fmu"]]:
    """Factory: open_fmu(name, instance_name) -> a fresh, instantiated Fmu (FMI 2.0); all freed at the end."""
    from .fmi_helpers import Fmu

    yield from _opened(fmu_paths, Fmu)


@pytest.fixture
def open_fmu3(fmu3_paths: dict[FmuName, Path]) -> Iterator[Callable[..., "Fmu3"]]:
    """Factory: open_fmu3(name, instance_name) -> a fresh, instantiated Fmu3 (FMI 3.0); all freed at the end."""
    from .fmi3_helpers import Fmu3

    yield from _opened(fmu3_paths, Fmu3)


# --- leaving the test process -------------------------------------------------------------------
# Once in about 11 full runs on 2026-12-13 (all 529 tests passed), the pytest process aborted
# after its summary with glibc's "corrupted double-linked list", inside the interpreter's
# final clean-up of the loaded pythonfmu binaries and their embedded objects. That is the same
# family as the exit-time aborts noted in components.py and docs/ssp.md, and make then reports
# the passed suite as failed. The suite's verdict is final by then, so the process leaves with
# pytest's own exit status, after running the Python atexit handlers (the extracted FMU folders
# are removed), without the native finalisation.

@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    session.config.stash[_EXIT_STATUS] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    import atexit
    import os
    import sys

    status = config.stash.get(_EXIT_STATUS, None)
    if status is None or hasattr(config, "workerinput"):  # not a finished session of our own
        return
    sys.stdout.flush()
    sys.stderr.flush()
    atexit._run_exitfuncs()
    os._exit(status)


_EXIT_STATUS = pytest.StashKey[int]()
