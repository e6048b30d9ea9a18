"""``orchestrator validate FILE.ssp``: the SSP 1.0 schema plus the checks ``read_ssp`` makes.

The schema is FMPy's copy of the SSP 1.0 XSDs (``fmpy/ssp/schema``; FMPy is a run-time
dependency already): ``SystemStructure.ssd`` against SystemStructureDescription.xsd, every
``.ssv`` in the archive and every inline ``ssv:ParameterSet`` against
SystemStructureParameterValues.xsd. Then ``orchestrator.systems.ssp.check_ssp``: connectors, connections
and parameters against the FMUs' model descriptions, unconnected inputs without a start value.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lxml import etree

from ..errors import ConfigurationError
from .ssp import SSD_FILE, SSV_NS, CheckedSsp, Problem, SspArchive, check_ssp, one_line

SSD_SCHEMA = "SystemStructureDescription.xsd"
SSV_SCHEMA = "SystemStructureParameterValues.xsd"


@functools.lru_cache(maxsize=None)
def schema(name: str) -> Any:
    """One of the SSP 1.0 XSDs FMPy ships, compiled (imports resolved beside it)."""
    import fmpy.ssp

    return etree.XMLSchema(etree.parse(str(Path(fmpy.ssp.__file__).parent / "schema" / name)))


def schema_problems(archive: SspArchive) -> list[Problem]:
    """Every schema error of the SSD, the archive's .ssv files and inline parameter sets."""
    problems: list[Problem] = []
    members = [SSD_FILE] + [n for n in archive.names if n.lower().endswith(".ssv")]
    for member in members:
        if member not in archive:
            continue  # a missing SSD is reported by check_ssp
        try:
            root = archive.xml(member)
        except ConfigurationError as error:
            problems.append(Problem("", one_line(str(error))))
            continue
        if member == SSD_FILE:
            problems += _validate(archive, member, root, SSD_SCHEMA)
            for inline in root.iter(f"{{{SSV_NS}}}ParameterSet"):
                problems += _validate(archive, member, copy.deepcopy(inline), SSV_SCHEMA, inline.sourceline)
        else:
            problems += _validate(archive, member, root, SSV_SCHEMA)
    return problems


def _validate(archive: SspArchive, member: str, root: Any, xsd: str, line_offset: int | None = None) -> list[Problem]:
    compiled = schema(xsd)
    if compiled.validate(root):
        return []
    problems = []
    for entry in compiled.error_log:
        line = entry.line if line_offset is None else line_offset + max(entry.line, 1) - 1
        where = f"{archive.label}: {member}" + (f" line {line}" if line else "")
        problems.append(Problem(one_line(where), one_line(f"SSP 1.0 schema ({xsd}): {entry.message}")))
    return problems


@dataclass
class Validation:
    """The outcome of validating one .ssp: its problems (warnings included) and what was read."""

    path: str
    problems: list[Problem]
    checked: CheckedSsp | None

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if not p.warning]

    @property
    def ok(self) -> bool:
        return not self.errors

    def summary(self) -> str:
        """One line: OK with what the file holds, or the number of problems."""
        if not self.ok or self.checked is None:
            n = len(self.errors)
            return f"{self.path}: {n} problem{'s' if n != 1 else ''}"
        doc = self.checked.document
        n_params = sum(len(v) for v in self.checked.parameters.values())
        stop = f"{doc.stop:g}" if doc.stop is not None else "(none)"
        step = f", step {doc.step:g} s" if doc.step is not None else ""
        return (f"{self.path}: OK (SSP 1.0 schema; {len(doc.components)} components, {len(doc.connections)} "
                f"connections, {n_params} parameters; experiment {doc.start:g} to {stop} s{step})")


def validate_ssp(path: Path | str) -> Validation:
    """Every problem of an .ssp, schema first; ``ok`` when there are none (warnings aside)."""
    try:
        archive = SspArchive(path)
    except ConfigurationError as error:
        return Validation(str(path), [Problem("", one_line(str(error)))], None)
    problems = schema_problems(archive)
    checked = None
    try:
        checked = check_ssp(path)
        problems += checked.problems
    except ConfigurationError as error:
        problems.append(Problem("", str(error)))
    return Validation(str(path), _unique(problems), checked)


def _unique(problems: list[Problem]) -> list[Problem]:
    seen: set[str] = set()
    result = []
    for p in problems:
        if str(p) not in seen:
            seen.add(str(p))
            result.append(p)
    return result
