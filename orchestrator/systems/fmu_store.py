"""Where the built FMUs live, and building them on first use.

Our FMUs come in two editions of the same physics and variables (docs/fmus.md): FMI 2.0 in
``BUILD_DIR/fmus``, FMI 3.0 in ``BUILD_DIR/fmus/fmi3`` (the FMI 3.0 fluid also has the field
``u`` and its grid ``x`` as array outputs); the systems packed from each are in
``BUILD_DIR/ssp`` and ``BUILD_DIR/ssp/fmi3``.
"""

from __future__ import annotations

import logging
from enum import Enum
from pathlib import Path
from typing import Iterable


log = logging.getLogger("orchestrator")

#: Where ``orchestrator build`` puts the FMUs (``fmus/``), beside the source tree.
DEFAULT_BUILD_DIR = Path(__file__).resolve().parents[2] / "build"


class FmiVersion(Enum):
    """An edition of our FMUs (``--fmi``): the FMI version they implement."""

    FMI2 = "2"
    FMI3 = "3"

    @property
    def label(self) -> str:
        """``FMI 2.0`` or ``FMI 3.0``."""
        return f"FMI {self.value}.0"

    @property
    def model_description_version(self) -> str:
        """The ``fmiVersion`` attribute of an FMU of this edition: ``2.0`` or ``3.0``."""
        return f"{self.value}.0"

    def folder(self, root: Path) -> Path:
        """This edition's folder under ``root`` (``BUILD_DIR/fmus`` or ``BUILD_DIR/ssp``): the
        root itself for FMI 2.0, ``root/fmi3`` for FMI 3.0."""
        return Path(root) if self is FmiVersion.FMI2 else Path(root) / "fmi3"


def fmu_dir(build_dir: Path = DEFAULT_BUILD_DIR, fmi: FmiVersion = FmiVersion.FMI2,
            needed: Iterable[str] | None = None) -> Path:
    """The folder of the built FMUs of one edition, ``build_dir/fmus`` (FMI 2.0) or
    ``build_dir/fmus/fmi3`` (FMI 3.0); both are built (with a log line) if any is missing:
    any of the ``needed`` FMU file names (e.g. ``AdvectionMOL.fmu``), by default any of ours."""
    root = Path(build_dir) / "fmus"
    folder = fmi.folder(root)
    if needed is not None and all((folder / name).is_file() for name in needed):
        return folder  # all there: no need for the builder (pythonfmu's, slow to import)
    from fmus.build import FmuName, build_all  # pythonfmu's builder: only where FMUs may be built

    if not all((folder / f"{n.value}.fmu").is_file() for n in FmuName):
        log.warning("building the FMUs into %s (first use)", root)
        build_all(root)
    return folder
