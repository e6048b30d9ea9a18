"""Plain-numpy physics of the hydrodynamically actuated MSD (no FMI here).

One implementation of each equation, shared by the FMUs, the monolithic references and the
tests. Inside an FMU this package travels under a unique name (``<fmu module>_support.physics``),
so its modules import each other relatively only. The modules load when first imported (``from
.physics import body`` loads body.py and errors.py only: the body's FMU compiles no fluid).
"""

import importlib
import os

# One BLAS thread. Our matrices are small (8x8 to (n+3)^2 exponentials), where OpenBLAS's threads
# only cost, and on a loaded machine they spin: an 8x8 expm took 7.8 ms with the default threads
# against 13 us with one (2 cores, another process busy; 2026-12-13). It must be set before numpy
# loads OpenBLAS, so it is done on import; a value set in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["advection", "body", "burgers", "errors", "fluid", "wave"]


def __getattr__(name: str):
    """``physics.<module>`` for a module not imported yet (PEP 562)."""
    if name in __all__:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
