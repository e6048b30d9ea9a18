"""Build the project's FMUs: ``python -m fmus.build [DEST]`` (default build/fmus).

Two editions of each FMU (``Edition``): FMI 2.0 (``DEST/<Name>.fmu``, packed by pythonfmu) and
FMI 3.0 (``DEST/fmi3/<Name>.fmu``, packed by pythonfmu3). Both come from one model class per
FMU (``fmus/advection_mol.py`` and its siblings, on ``fmus/model_base.py``) and one plumbing
module per edition (``slave_base.py``, ``slave_base3.py``): the slave script the builder packs
is the two-line class statement ``SLAVE_SCRIPT`` joining them. The project's own binary
(``native/``, compiled by ``fmus.native`` in the edition's FMI version) then replaces the
builder's in every FMU.

Each FMU is staged in a temporary folder as its script plus a private copy of the support code
(``physics/``, ``model_base.py``, the model module and the edition's plumbing) named
``<script>_support``, so that all of an FMU's Python travels inside it and no two of our FMUs
loaded in one process share a module name (design.md section 3; the FMI 3.0 scripts end in 3).

What an FMU's Python costs at load is kept small (``load_members``): every module under
``resources/`` travels with its bytecode, compiled here as PEP 552 checked-hash ``.pyc`` files
in ``__pycache__/`` (valid in whatever folder a host extracts the FMU to; a changed source is
recompiled; another Python version ignores them), and the FMU's copy of its FMI library
imports the library's builder on first use only (``lean_package_init``).
"""

from __future__ import annotations

import importlib.util
import marshal
import re
import shutil
import sys
import tempfile
import zipfile
from enum import Enum
from pathlib import Path

from .native import FmiVersion, NativeBuildError, PythonRuntime, compile_binary, install_binary

SOURCE = Path(__file__).resolve().parent

#: The slave script of one FMU in one edition: the model class on the edition's plumbing.
SLAVE_SCRIPT = '''"""FMU {name}, FMI {version}: the model {model} (fmus/{module}.py) on {plumbing}.{base}.

Written by fmus/build.py for {builder}'s builder.
"""

import importlib
{imports}
# The support package travels inside the FMU under a name unique to it (fmus/build.py).
_support = importlib.import_module(f"{{__name__}}_support")


class {name}(_support.{module}.{model}, _support.{plumbing}.{base}{extra_base}):
    __doc__ = _support.{module}.{model}.__doc__
'''

#: Package __init__ of a staged support copy: loads what the FMU script reaches through it.
SUPPORT_INIT = '"""Support code of one FMU (a private copy of fmus/ without the build)."""\n\nfrom . import {modules}\n'


class Edition(Enum):
    """The FMI editions of our FMUs: (version, plumbing module, its slave class, builder package)."""

    FMI2 = ("2.0", "slave_base", "ProjectSlave", "pythonfmu")
    FMI3 = ("3.0", "slave_base3", "ProjectSlave3", "pythonfmu3")

    def __init__(self, version: str, plumbing: str, base: str, builder: str) -> None:
        self.version, self.plumbing, self.base, self.builder = version, plumbing, base, builder

    @property
    def binary(self) -> FmiVersion:
        """The edition of the project's binary (native/) these FMUs carry."""
        return FmiVersion.FMI2 if self is Edition.FMI2 else FmiVersion.FMI3

    @property
    def suffix(self) -> str:
        """What the FMU's module names end in (unique across the editions)."""
        return "" if self is Edition.FMI2 else "3"

    def folder(self, dest: Path) -> Path:
        """Where this edition's FMUs go below the build folder."""
        return dest if self is Edition.FMI2 else dest / "fmi3"

    def build(self, script: Path, dest: Path, support: Path) -> Path:
        """Run this edition's builder on ``script`` (with the state capabilities) into ``dest``."""
        if self is Edition.FMI2:
            from pythonfmu.builder import FmuBuilder

            return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=[support],
                                             canGetAndSetFMUstate=True, canSerializeFMUstate=True))
        from pythonfmu3.builder import FmuBuilder as Builder3

        return Path(Builder3.build_FMU(script, dest=dest.parent, project_files=[support],
                                       canGetAndSetFMUState=True, canSerializeFMUState=True))


class FmuName(str, Enum):
    """The project's FMUs: model name -> module in fmus/ holding its model class."""

    ADVECTION_MOL = "AdvectionMOL"
    TRAVELLING_WAVE = "TravellingWave"
    MASS_SPRING_DAMPER = "MassSpringDamper"

    @property
    def module(self) -> str:
        """The module (in fmus/) of this FMU's edition-neutral model class."""
        return {
            FmuName.ADVECTION_MOL: "advection_mol",
            FmuName.TRAVELLING_WAVE: "travelling_wave",
            FmuName.MASS_SPRING_DAMPER: "mass_spring_damper",
        }[self]

    @property
    def model_class(self) -> str:
        return f"{self.value}Model"

    def script(self, edition: Edition) -> str:
        """The text of this FMU's slave script in ``edition``."""
        third = edition is Edition.FMI3
        return SLAVE_SCRIPT.format(name=self.value, version=edition.version, model=self.model_class,
                                   module=self.module, plumbing=edition.plumbing, base=edition.base,
                                   builder=edition.builder,
                                   imports="from pythonfmu3 import Fmi3Slave  # pythonfmu3's builder looks for it\n"
                                   if third else "", extra_base=", Fmi3Slave" if third else "")


#: Modules of pythonfmu and pythonfmu3 only their builders use: an FMU's copy of the package
#: imports them when first used (the slave never does), not when it loads.
BUILD_ONLY = ("builder",)

#: The end of a lean package __init__: its build-only names, imported on first use (PEP 562).
LAZY_EXPORTS = '''

# fmus/build.py: the builder is not needed to run a slave; it is imported when first asked for.
_BUILD_ONLY = {lazy!r}


def __getattr__(name):
    if name in _BUILD_ONLY:
        import importlib

        return getattr(importlib.import_module(_BUILD_ONLY[name], __name__), name)
    raise AttributeError(f"module {{__name__!r}} has no attribute {{name!r}}")
'''


def lean_package_init(text: str) -> str:
    """An FMI library's package ``__init__`` without its imports of BUILD_ONLY modules: their names
    load on first use instead. ``text`` unchanged if it imports none."""
    lazy: dict[str, str] = {}
    kept = []
    for line in text.splitlines():
        found = re.fullmatch(r"from (\.\w+) import ([\w, ]+)", line.strip())
        if found and found[1][1:] in BUILD_ONLY:
            lazy.update({name.strip(): found[1] for name in found[2].split(",")})
        else:
            kept.append(line)
    return "\n".join(kept) + "\n" + LAZY_EXPORTS.format(lazy=lazy) if lazy else text


def bytecode(source: bytes, filename: str) -> bytes:
    """The checked-hash .pyc (PEP 552) of ``source``: this interpreter's magic number, flags 0b11
    (hash-based, checked against the source on import), the source's hash, the marshalled code."""
    code = compile(source, filename, "exec", dont_inherit=True)
    flags = (0b11).to_bytes(4, "little")
    return importlib.util.MAGIC_NUMBER + flags + importlib.util.source_hash(source) + marshal.dumps(code)


def load_members(fmu: Path, library: str) -> dict[str, bytes]:
    """What ``fmu`` gets to load fast: ``library``'s package __init__ made lean, and the bytecode
    of every Python module in its resources (archive name -> contents)."""
    members: dict[str, bytes] = {}
    with zipfile.ZipFile(fmu) as archive:
        sources = {name: archive.read(name) for name in archive.namelist()
                   if name.startswith("resources/") and name.endswith(".py")}
    init = f"resources/{library}/__init__.py"
    if init in sources:
        lean = lean_package_init(sources[init].decode()).encode()
        if lean != sources[init]:
            members[init] = sources[init] = lean
    for name, source in sources.items():
        cached = importlib.util.cache_from_source(name)  # <folder>/__pycache__/<module>.<tag>.pyc
        members[cached] = bytecode(source, name)
    return members


def build_fmu(name: FmuName, dest: Path, binary: Path, runtime: PythonRuntime,
              edition: Edition = Edition.FMI2) -> Path:
    """Build one FMU of ``edition`` with ``binary`` (of the edition's FMI version) into
    ``edition.folder(dest)/<name>.fmu`` and return its path.

    The FMU is finished in a staging folder and moved to its folder only when complete.
    """
    folder = edition.folder(dest)
    folder.mkdir(parents=True, exist_ok=True)
    stem = name.module + edition.suffix
    with tempfile.TemporaryDirectory(prefix=f"stage_{name.value}_") as tmp:
        stage = Path(tmp) / "src"
        stage.mkdir()
        script = stage / f"{stem}.py"
        script.write_text(name.script(edition))
        support = stage / f"{stem}_support"
        shutil.copytree(SOURCE / "physics", support / "physics", ignore=shutil.ignore_patterns("__pycache__"))
        modules = ("physics", "model_base", name.module, edition.plumbing)
        for module in modules[1:]:
            shutil.copy2(SOURCE / f"{module}.py", support / f"{module}.py")
        (support / "__init__.py").write_text(SUPPORT_INIT.format(modules=", ".join(modules)))
        try:
            packed = edition.build(script, Path(tmp) / f"{name.value}.fmu", support)
            install_binary(packed, binary, stem, runtime, load_members(packed, edition.builder))
            return Path(shutil.move(packed, folder / packed.name))
        finally:  # the builder imports the staged modules; forget them so the next build is clean
            for module in [m for m in sys.modules if m == stem or m.startswith(f"{stem}_support")]:
                del sys.modules[module]
            while str(stage) in sys.path:
                sys.path.remove(str(stage))


def build_all(dest: Path) -> list[Path]:
    """Compile the two binaries, then build every FMU of the project in both editions into ``dest``.

    Raises NativeBuildError (before any FMU is written) if a binary cannot be built.
    """
    runtime = PythonRuntime.of_this_process()
    with tempfile.TemporaryDirectory(prefix="native_") as tmp:
        binaries = {edition: compile_binary(Path(tmp) / edition.name.lower() / "cosim.so", edition.binary)
                    for edition in Edition}
        return [build_fmu(name, dest, binaries[edition], runtime, edition) for edition in Edition for name in FmuName]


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
