"""Build the project's FMUs: ``python -m fmus.build [DEST]`` (default build/fmus).

pythonfmu packs each FMU (its Python and modelDescription.xml); the project's own binary
(``native/``, compiled by ``fmus.native``) then replaces pythonfmu's. Each FMU is staged in a
temporary folder as its script plus a private copy of the support code (``slave_base.py`` and
``physics/``) named ``<script>_support``, so that all of an FMU's Python travels inside it and
two of our FMUs loaded in one process never share a module name (design.md section 3).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from enum import Enum
from pathlib import Path

from pythonfmu.builder import FmuBuilder

from .native import NativeBuildError, PythonRuntime, compile_binary, install_binary

SOURCE = Path(__file__).resolve().parent

#: Package __init__ of a staged support copy: loads what the FMU script reaches through it.
SUPPORT_INIT = '"""Support code of one FMU (a private copy of fmus/slave_base.py and fmus/physics)."""\n\nfrom . import physics, slave_base\n'


class FmuName(str, Enum):
    """The project's FMUs: model name -> script in fmus/."""

    ADVECTION_MOL = "AdvectionMOL"
    TRAVELLING_WAVE = "TravellingWave"
    MASS_SPRING_DAMPER = "MassSpringDamper"

    @property
    def script(self) -> Path:
        """The pythonfmu script that defines this FMU's slave class."""
        return SOURCE / {
            FmuName.ADVECTION_MOL: "advection_mol.py",
            FmuName.TRAVELLING_WAVE: "travelling_wave.py",
            FmuName.MASS_SPRING_DAMPER: "mass_spring_damper.py",
        }[self]


def build_fmu(name: FmuName, dest: Path, binary: Path, runtime: PythonRuntime) -> Path:
    """Build one FMU with ``binary`` into ``dest/<name>.fmu`` and return its path.

    The FMU is finished in a staging folder and moved to ``dest`` only when complete.
    """
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"stage_{name.value}_") as tmp:
        stage = Path(tmp) / "src"
        stage.mkdir()
        script = stage / name.script.name
        shutil.copy2(name.script, script)
        support = stage / f"{name.script.stem}_support"
        shutil.copytree(SOURCE / "physics", support / "physics",
                        ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy2(SOURCE / "slave_base.py", support / "slave_base.py")
        (support / "__init__.py").write_text(SUPPORT_INIT)
        try:
            packed = Path(FmuBuilder.build_FMU(
                script, dest=Path(tmp) / f"{name.value}.fmu", project_files=[support],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            ))
            install_binary(packed, binary, name.script.stem, runtime)
            return Path(shutil.move(packed, dest / packed.name))
        finally:  # the builder imports the staged modules; forget them so the next build is clean
            for module in [m for m in sys.modules if m.startswith(name.script.stem)]:
                del sys.modules[module]
            while str(stage) in sys.path:
                sys.path.remove(str(stage))


def build_all(dest: Path) -> list[Path]:
    """Compile the binary, then build every FMU of the project into ``dest``.

    Raises NativeBuildError (before any FMU is written) if the binary cannot be built.
    """
    runtime = PythonRuntime.of_this_process()
    with tempfile.TemporaryDirectory(prefix="native_") as tmp:
        binary = compile_binary(Path(tmp) / "linux64" / "cosim_fmi2.so")
        return [build_fmu(name, dest, binary, runtime) for name in FmuName]


def main(argv: list[str] | None = None) -> int:
    """Command line: build all FMUs into the folder given (default build/fmus)."""
    argv = sys.argv[1:] if argv is None else argv
    dest = Path(argv[0]) if argv else Path("build/fmus")
    try:
        paths = build_all(dest)
    except NativeBuildError as error:
        print(f"fmus.build: {error}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
