"""Plain-numpy physics of the hydrodynamically actuated MSD (no FMI here).

One implementation of each equation, shared by the FMUs, the monolithic references and the
tests. Inside an FMU this package travels under a unique name (``<fmu module>_support.physics``),
so its modules import each other relatively only.
"""

from . import advection, body, burgers, errors, fluid, wave

__all__ = ["advection", "body", "burgers", "errors", "fluid", "wave"]
