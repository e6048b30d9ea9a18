"""Shared fixtures: the FMUs are built once per test session into a temporary folder."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from fmus.build import FmuName, build_all


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder holding freshly built AdvectionMOL.fmu, TravellingWave.fmu, MassSpringDamper.fmu."""
    dest = tmp_path_factory.mktemp("fmus")
    build_all(dest)
    return dest


@pytest.fixture(scope="session")
def fmu_paths(fmu_dir: Path) -> dict[FmuName, Path]:
    """Path of each built FMU by name."""
    return {name: fmu_dir / f"{name.value}.fmu" for name in FmuName}


@pytest.fixture
def open_fmu(fmu_paths: dict[FmuName, Path]) -> Iterator[Callable[..., "Fmu"]]:
    """Factory: open_fmu(name, instance_name) -> a fresh, instantiated Fmu; all freed at the end."""
    from .fmi_helpers import Fmu

    opened: list[Fmu] = []

    def _open(name: FmuName, instance_name: str | None = None) -> Fmu:
        fmu = Fmu(fmu_paths[name], instance_name or name.value)
        opened.append(fmu)
        return fmu

    yield _open
    for fmu in reversed(opened):
        fmu.free()
