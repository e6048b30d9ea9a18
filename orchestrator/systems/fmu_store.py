"""Where the built FMUs live, and building them on first use."""

from __future__ import annotations

import logging
from pathlib import Path


log = logging.getLogger("orchestrator")

#: Where ``orchestrator build`` puts the FMUs (``fmus/``), beside the source tree.
DEFAULT_BUILD_DIR = Path(__file__).resolve().parents[2] / "build"


def fmu_dir(build_dir: Path = DEFAULT_BUILD_DIR) -> Path:
    """The folder of the built FMUs, ``build_dir/fmus``; built (with a log line) if any is missing."""
    from fmus.build import FmuName, build_all  # pythonfmu's builder: only where FMUs may be built

    folder = Path(build_dir) / "fmus"
    if not all((folder / f"{n.value}.fmu").is_file() for n in FmuName):
        log.warning("building the FMUs into %s (first use)", folder)
        build_all(folder)
    return folder
