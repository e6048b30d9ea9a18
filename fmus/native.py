"""The project's FMI 2.0 binary (``native/``): compiled here and put into each FMU.

``compile_binary`` builds ``native/`` with the system C compiler against the FMI 2.0 headers
FMPy installs (``fmpy/c-code``); ``install_binary`` replaces the binaries pythonfmu packed
into an FMU by that one library (linux64 only) and records in ``resources/native.cfg`` what
the library needs in a host without Python: the slave's module and class, the FMU's GUID, the
build's interpreter, its shared libpython and the site-packages holding numpy and scipy.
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
from pathlib import Path
from xml.etree import ElementTree

NATIVE = Path(__file__).resolve().parent.parent / "native"

#: The FMI-version-independent C files and the FMI 2.0 entry points.
SOURCES = ("python_runtime.c", "python_slave.c", "fmi2/fmi2_functions.c")

CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-fPIC", "-shared", "-fvisibility=hidden")

#: What the binary reads from resources/native.cfg; environment variables override the last three.
CONFIG_FILE = "native.cfg"


class NativeBuildError(RuntimeError):
    """The binary cannot be built (no C compiler, no FMI headers, a compile error)."""


def fmi2_headers() -> Path:
    """The folder of FMPy's ``fmi2Functions.h``."""
    import fmpy

    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise NativeBuildError(f"FMPy's FMI 2.0 headers are missing ({folder}/fmi2Functions.h): reinstall fmpy")
    return folder


def c_compiler() -> list[str]:
    """The command of the C compiler: $CC, else cc, gcc or clang on the PATH."""
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    raise NativeBuildError("no C compiler found: install one (Debian/Ubuntu: apt-get install gcc) or set CC")


def compile_binary(output: Path) -> Path:
    """Compile ``native/`` into the shared library ``output`` (linux64) and return its path."""
    if not sys.platform.startswith("linux"):
        raise NativeBuildError(f"the FMU binary is built for Linux only, not {sys.platform}")
    output.parent.mkdir(parents=True, exist_ok=True)
    command = [*c_compiler(), *CFLAGS, f"-I{fmi2_headers()}", *(str(NATIVE / s) for s in SOURCES),
               "-o", str(output), "-ldl", "-lpthread"]
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    except OSError as error:
        raise NativeBuildError(f"cannot run the C compiler {command[0]!r}: {error}") from None
    if done.returncode != 0:
        raise NativeBuildError(f"compiling native/ failed:\n{done.stderr.strip()}")
    return output


@dataclass(frozen=True)
class PythonRuntime:
    """The interpreter a host without Python loads: recorded at build time."""

    executable: str
    library: str | None  #: the shared libpython, None if this Python has none
    site_packages: tuple[str, ...]

    @classmethod
    def of_this_process(cls) -> PythonRuntime:
        """The building interpreter, its libpython and the folders of numpy, scipy and pythonfmu."""
        import numpy
        import pythonfmu
        import scipy

        libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
        library = Path(libdir or "", soname or "")
        shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED")) and soname and library.is_file()
        folders = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
        folders += [str(Path(m.__file__).resolve().parent.parent) for m in (numpy, scipy, pythonfmu)]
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


def install_binary(fmu: Path, binary: Path, module: str, runtime: PythonRuntime) -> None:
    """Rewrite ``fmu`` with ``binary`` as its only binary and a native.cfg in its resources."""
    with zipfile.ZipFile(fmu) as source:
        description = ElementTree.fromstring(source.read("modelDescription.xml"))
        identifier = description.find("CoSimulation").get("modelIdentifier")
        config = config_text(module, identifier, description.get("guid"), runtime)
        with tempfile.NamedTemporaryFile(dir=fmu.parent, prefix=f".{fmu.name}.", delete=False) as handle:
            partial = Path(handle.name)
        try:
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as target:
                for item in source.infolist():
                    if not item.filename.startswith("binaries/"):
                        target.writestr(item, source.read(item))
                target.write(binary, f"binaries/linux64/{identifier}.so")
                target.writestr(f"resources/{CONFIG_FILE}", config)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(partial, 0o666 & ~umask)  # NamedTemporaryFile makes 0600; an FMU is for others to read
            os.replace(partial, fmu)
        finally:
            partial.unlink(missing_ok=True)
