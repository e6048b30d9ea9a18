"""Errors a user can cause and act on: the command line prints them as one line, no traceback."""


class OrchestratorError(Exception):
    """Base of every user-facing error: its message names the problem (file, variable, value)."""


class ConfigurationError(OrchestratorError):
    """Bad system, option or parameter value given by the user."""


class AlgebraicLoopError(OrchestratorError):
    """Feedthrough outputs depend on each other in a cycle and iteration is off."""


class SlaveError(OrchestratorError):
    """A component (FMU or mock) failed; the message carries the component's own words."""
