"""``python -m orchestrator``: the command line."""

from .cli import console

console()
