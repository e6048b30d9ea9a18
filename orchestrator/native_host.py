"""The environment a non-Python FMI host (libcosim, a C/C++ tool) needs for pythonfmu FMUs.

A pythonfmu FMU embeds the CPython interpreter of the process that loads it, so such a host
needs libpython preloaded and a PYTHONPATH with numpy and scipy (design.md section 3); the
FMUs carry their own code.
"""

from __future__ import annotations

import os
import sysconfig
from pathlib import Path


def native_host_environment() -> dict[str, str]:
    """This process's environment plus LD_PRELOAD of libpython and a PYTHONPATH with numpy."""
    import numpy

    env = dict(os.environ)
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and soname and (Path(libdir) / soname).exists():
        env["LD_PRELOAD"] = str(Path(libdir) / soname)
    env["PYTHONPATH"] = str(Path(numpy.__file__).resolve().parents[1])
    return env
