"""The project's FMI binaries (``native/``): compiled here and put into each FMU.

One C code base, two editions (``FmiVersion``): the FMI 2.0 binary exports the ``fmi2*``
functions, the FMI 3.0 binary the ``fmi3*`` ones. ``compile_binary`` builds an edition with the
system C compiler against the headers FMPy installs (``fmpy/c-code``); ``install_binary``
replaces the binaries pythonfmu or pythonfmu3 packed into an FMU by that one library (Linux
x86-64 only: ``binaries/linux64/`` in FMI 2.0, ``binaries/x86_64-linux/`` in FMI 3.0) and
records in ``resources/native.cfg`` what the library needs in a host without Python: the
slave's module and class, the FMU's GUID or instantiationToken, the build's interpreter, its
shared libpython and the site-packages holding numpy and scipy.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Mapping
from xml.etree import ElementTree

NATIVE = Path(__file__).resolve().parent.parent / "native"

#: The FMI-version-independent C files (each edition adds its entry points).
COMMON_SOURCES = ("python_runtime.c", "python_slave.c", "fmu_instance.c")

CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-fPIC", "-shared", "-fvisibility=hidden")

#: What install_binary drops from an FMU: the packer's binaries (every platform) and the sources
#: of pythonfmu3's binary (its C++; the FMU's binary is ours).
REPLACED = ("binaries/", "sources/")

#: What the binary reads from resources/native.cfg; environment variables override the last three.
CONFIG_FILE = "native.cfg"


class NativeBuildError(RuntimeError):
    """The binary cannot be built (no C compiler, no FMI headers, a compile error)."""


@dataclass(frozen=True)
class Edition:
    """What one FMI edition of the binary is made of and where it goes in an FMU."""

    fmi_version: str  #: the modelDescription's fmiVersion
    entry_points: str  #: the C file of its entry points, in native/
    header: str  #: FMPy's header the entry points are compiled against
    platform: str  #: the folder under binaries/ for Linux x86-64
    token_attribute: str  #: the modelDescription attribute the host passes to instantiate (checked)
    probe: bytes  #: a symbol only this edition's binary exports (install_binary checks for it)


class FmiVersion(Enum):
    """The FMI editions of the binary."""

    FMI2 = Edition("2.0", "fmi2/fmi2_functions.c", "fmi2Functions.h", "linux64", "guid", b"fmi2DoStep")
    FMI3 = Edition("3.0", "fmi3/fmi3_functions.c", "fmi3Functions.h", "x86_64-linux", "instantiationToken",
                   b"fmi3DoStep")

    @classmethod
    def of(cls, fmi_version: str | None) -> FmiVersion:
        """The edition of a modelDescription's ``fmiVersion``."""
        for version in cls:
            if version.value.fmi_version == fmi_version:
                return version
        raise NativeBuildError(f"no binary for fmiVersion {fmi_version!r} (2.0 and 3.0 are built)")


def fmi_headers(version: FmiVersion) -> Path:
    """The folder of FMPy's headers of ``version``."""
    import fmpy

    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / version.value.header).is_file():
        raise NativeBuildError(f"FMPy's FMI {version.value.fmi_version} headers are missing "
                               f"({folder}/{version.value.header}): reinstall fmpy")
    return folder


def fmi2_headers() -> Path:
    """The folder of FMPy's ``fmi2Functions.h``."""
    return fmi_headers(FmiVersion.FMI2)


def c_compiler() -> list[str]:
    """The command of the C compiler: $CC, else cc, gcc or clang on the PATH."""
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    raise NativeBuildError("no C compiler found: install one (Debian/Ubuntu: apt-get install gcc) or set CC")


def compile_binary(output: Path, version: FmiVersion = FmiVersion.FMI2) -> Path:
    """Compile the ``version`` edition of ``native/`` into the shared library ``output`` (Linux)
    and return its path."""
    if not sys.platform.startswith("linux"):
        raise NativeBuildError(f"the FMU binary is built for Linux only, not {sys.platform}")
    output.parent.mkdir(parents=True, exist_ok=True)
    sources = (*COMMON_SOURCES, version.value.entry_points)
    command = [*c_compiler(), *CFLAGS, f"-I{fmi_headers(version)}", *(str(NATIVE / s) for s in sources),
               "-o", str(output), "-ldl", "-lpthread"]
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    except OSError as error:
        raise NativeBuildError(f"cannot run the C compiler {command[0]!r}: {error}") from None
    if done.returncode != 0:
        raise NativeBuildError(f"compiling native/ (FMI {version.value.fmi_version}) failed:\n{done.stderr.strip()}")
    return output


@dataclass(frozen=True)
class PythonRuntime:
    """The interpreter a host without Python loads: recorded at build time."""

    executable: str
    library: str | None  #: the shared libpython, None if this Python has none
    site_packages: tuple[str, ...]

    @classmethod
    def of_this_process(cls) -> PythonRuntime:
        """The building interpreter, its libpython and the folders of numpy, scipy, pythonfmu and
        pythonfmu3."""
        import numpy
        import pythonfmu
        import pythonfmu3
        import scipy

        libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
        library = Path(libdir or "", soname or "")
        shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED")) and soname and library.is_file()
        folders = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
        folders += [str(Path(m.__file__).resolve().parent.parent) for m in (numpy, scipy, pythonfmu, pythonfmu3)]
        unique = tuple(dict.fromkeys(str(Path(f).resolve()) for f in folders))
        return cls(sys.executable, str(library) if shared else None, unique)


def config_text(module: str, slave_class: str, guid: str, runtime: PythonRuntime) -> str:
    """The contents of resources/native.cfg."""
    lines = [
        "# Read by the FMU's binary (fmus/native.py writes it; docs/loading-fmus.md explains it).",
        f"module = {module}",
        f"class = {slave_class}",
        f"guid = {guid}",
        f"python_executable = {runtime.executable}",
    ]
    if runtime.library:
        lines.append(f"python_library = {runtime.library}")
    lines.append(f"site_packages = {os.pathsep.join(runtime.site_packages)}")
    return "\n".join(lines) + "\n"


def install_binary(fmu: Path, binary: Path, module: str, runtime: PythonRuntime,
                   members: Mapping[str, bytes] | None = None) -> None:
    """Rewrite ``fmu`` with ``binary`` as its only binary and a native.cfg in its resources.

    The FMU's modelDescription says its FMI version; ``binary`` must be that edition (from
    ``compile_binary(..., version)``). Every binary pythonfmu or pythonfmu3 packed (all platforms)
    and pythonfmu3's ``sources/`` are dropped. ``members`` (archive name -> contents) replace the
    FMU's files of those names or are added (fmus/build.py: the resources' bytecode).
    """
    with zipfile.ZipFile(fmu) as source:
        description = ElementTree.fromstring(source.read("modelDescription.xml"))
        edition = FmiVersion.of(description.get("fmiVersion")).value
        if edition.probe not in binary.read_bytes():
            raise NativeBuildError(f"{binary} is no FMI {edition.fmi_version} binary, as {fmu.name} needs")
        identifier = description.find("CoSimulation").get("modelIdentifier")
        config = config_text(module, identifier, description.get(edition.token_attribute), runtime)
        with tempfile.NamedTemporaryFile(dir=fmu.parent, prefix=f".{fmu.name}.", delete=False) as handle:
            partial = Path(handle.name)
        try:
            added = dict(members or {})
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as target:
                for item in source.infolist():
                    if not item.filename.startswith(REPLACED):
                        data = added.pop(item.filename) if item.filename in added else source.read(item)
                        target.writestr(item, data)
                for name, data in added.items():
                    target.writestr(name, data)
                target.write(binary, f"binaries/{edition.platform}/{identifier}.so")
                target.writestr(f"resources/{CONFIG_FILE}", config)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(partial, 0o666 & ~umask)  # NamedTemporaryFile makes 0600; an FMU is for others to read
            os.replace(partial, fmu)
        finally:
            partial.unlink(missing_ok=True)
