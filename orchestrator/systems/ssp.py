"""SSP system descriptions: pack the project's systems into .ssp files, read any .ssp.

An .ssp (SSP 1.0) is a zip archive holding ``SystemStructure.ssd`` (components, connectors,
connections, parameter bindings, default experiment) and its resources (FMUs, ``.ssv``
parameter sets). The sources of the paper's systems live in ``ssp/<system>/`` beside the
project (an .ssp without its FMUs); ``pack_ssp`` adds the built FMUs and writes the archive
reproducibly.

``read_ssp(path)`` turns an .ssp into a ``System`` (FMUs extracted to a per-process cache):
components, connections with their SSP ``LinearTransformation`` (factor, offset), parameter
values from SSV files and inline ``ParameterValues``, the default experiment and the step size
of the ``com.opensimulationplatform`` annotation (libcosim's). Reading checks the description
against the FMUs' model descriptions; every problem is a ``Problem`` naming the file, the line
and the element, and ``read_ssp`` raises the first as a ``ConfigurationError``.
``orchestrator.systems.validate`` adds the SSP 1.0 schema to the same checks.

The supported subset: one flat system of FMI 2.0 and FMI 3.0 co-simulation FMUs stored in the
archive; connections between component connectors of equal types, or Integer, Enumeration or
Boolean to Real (``variable_types.connect_problem``; FMI 3.0 arrays to arrays of one shape);
Real, Integer, Boolean, String and Enumeration parameters (an Enumeration by item name or
value). docs/master-support.md has the table.
"""

from __future__ import annotations

import atexit
import logging
import math
import os
import re
import shutil
import sys
import tempfile
import urllib.parse
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from lxml import etree

from ..errors import ConfigurationError
from ..master.components import description_problem, model_description, unsupported_variables
from ..master.variable_types import Family, ValueType, connect_problem, value_type
from .fmu_store import FmiVersion
from .system import Balance, Component, Connection, Endpoint, ParameterValue, System

log = logging.getLogger("orchestrator")

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: Our annotation of a system's balances (``system.Balance``): <cpo:Balance name received given
#: [shared]/>, ``shared`` a space-separated list of parameter names both sides must agree on.
BALANCE_NS = "urn:cosim-pde-ode:ssp:balances"
BALANCE_ANNOTATION = "org.cosim-pde-ode.balances"
#: The prefixes libcosim needs literally (it matches tag names, not namespaces).
PREFIXES = {SSD_NS: "ssd", SSC_NS: "ssc", SSV_NS: "ssv"}

SSD_FILE = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"
OSP_ANNOTATION = "com.opensimulationplatform"

#: The sources of the project's systems: ``ssp/<system>/SystemStructure.ssd`` + ``resources/*.ssv``.
SOURCE_DIR = Path(__file__).resolve().parents[2] / "ssp"

#: Every zip entry of a packed .ssp gets this time stamp (the earliest a zip can hold).
ZIP_TIME = (1980, 1, 1, 0, 0, 0)

CONNECTOR_KINDS = ("input", "output", "parameter", "calculatedParameter", "inout")
#: FMU causalities an SSV value or ``--set`` may set: an FMI 3.0 structural parameter is set in
#: Configuration Mode (``components.Fmu3Slave``), a parameter in Initialization Mode.
PARAMETER_CAUSALITIES = ("parameter", "structuralParameter")
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
#: The parameter types of an SSV parameter set the orchestrator sets (an Enumeration by item name).
SSV_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
INT32 = (-2**31, 2**31 - 1)

_DOUBLE = re.compile(r"\s*[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?\s*|\s*(-?INF|NaN)\s*")
_INTEGER = re.compile(r"\s*[+-]?\d+\s*")


def _q(ns: str, local: str) -> str:
    return f"{{{ns}}}{local}"


def one_line(text: str) -> str:
    """``text`` with line breaks and other control characters as spaces (messages are one line)."""
    return re.sub(r"[\x00-\x1f\x7f]+", " ", text)


# --- problems --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Problem:
    """One thing wrong with an .ssp: where (file, part, line, element) and what."""

    location: str
    message: str
    warning: bool = False

    def __str__(self) -> str:
        kind = "warning: " if self.warning else ""
        return f"{self.location}: {kind}{self.message}" if self.location else f"{kind}{self.message}"


class _Report:
    """Collects the problems of one archive; ``where`` names an element by part and line."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.problems: list[Problem] = []

    def where(self, part: str, node: Any = None, element: str = "") -> str:
        line = getattr(node, "sourceline", None)
        text = f"{self.label}: {part}" + (f" line {line}" if line else "")
        return f"{text}: {element}" if element else text

    def add(self, part: str, node: Any, element: str, message: str, warning: bool = False) -> None:
        self.problems.append(Problem(one_line(self.where(part, node, element)), one_line(message), warning))

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if not p.warning]


# --- the archive -----------------------------------------------------------------------------

class SspArchive:
    """An .ssp file opened for reading: its members by normalised name (read on demand)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.label = str(path)
        if not self.path.exists():
            raise ConfigurationError(f"{self.label}: file not found")
        if self.path.is_dir():
            raise ConfigurationError(f"{self.label}: is a folder, not an .ssp file (a zip archive)")
        try:
            with zipfile.ZipFile(self.path) as zf:
                infos = [i for i in zf.infolist() if not i.is_dir()]
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError) as error:
            raise ConfigurationError(f"{self.label}: not a readable .ssp (zip) archive: {error}") from None
        self._infos = {_normalise(i.filename) or i.filename: i for i in infos}

    @property
    def names(self) -> list[str]:
        """The members' names (``resources/body.ssv``), sorted."""
        return sorted(self._infos)

    def __contains__(self, name: str) -> bool:
        return name in self._infos

    def read(self, name: str) -> bytes:
        """The bytes of one member (ConfigurationError if the archive is damaged there)."""
        try:
            with zipfile.ZipFile(self.path) as zf:
                return zf.read(self._infos[name])
        except KeyError:
            raise ConfigurationError(f"{self.label}: has no member {name!r}") from None
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError,
                RuntimeError) as error:
            raise ConfigurationError(f"{self.label}: {name} cannot be read from the archive: {error}") from None

    def xml(self, name: str) -> Any:
        """The parsed XML root of one member (no entities, no network, comments dropped)."""
        return parse_xml(self.read(name), f"{self.label}: {name}")


def parse_xml(data: bytes, label: str) -> Any:
    """An lxml root element from bytes; ConfigurationError naming ``label`` and the line if malformed."""
    parser = etree.XMLParser(resolve_entities=False, no_network=True, remove_comments=True,
                             remove_pis=True, huge_tree=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as error:
        line = f" line {error.lineno}" if error.lineno else ""
        raise ConfigurationError(f"{label}{line}: not well-formed XML: {error.msg}") from None
    except ValueError as error:  # e.g. unicode string with an encoding declaration
        raise ConfigurationError(f"{label}: not well-formed XML: {error}") from None
    if root is None:
        raise ConfigurationError(f"{label}: empty XML document")
    return root


def _normalise(uri: str) -> str | None:
    """The archive member a relative URI names (``./resources/x.fmu`` -> ``resources/x.fmu``).

    None for an absolute URI, a path that leaves the archive, or an empty one.
    """
    try:
        parts = urllib.parse.urlsplit(uri)
    except ValueError:
        return None
    if parts.scheme or parts.netloc or uri.startswith("/"):
        return None
    names: list[str] = []
    for piece in urllib.parse.unquote(parts.path).split("/"):
        if piece in ("", "."):
            continue
        if piece == "..":
            if not names:
                return None
            names.pop()
        else:
            names.append(piece)
    return "/".join(names) or None


# --- the parsed description (no running state) ----------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One parameter value of an SSV parameter set (inline or a file)."""

    name: str
    type: str
    value: Any
    part: str
    node: Any = field(compare=False, repr=False)


@dataclass(frozen=True)
class Binding:
    """A ParameterBinding: its parameters (after the binding's prefix) in file order."""

    source: str | None
    prefix: str
    parameters: tuple[Parameter, ...]
    node: Any = field(compare=False, repr=False)


@dataclass(frozen=True)
class Connector:
    name: str
    kind: str
    type: str | None
    node: Any = field(compare=False, repr=False)


@dataclass(frozen=True)
class SsdComponent:
    name: str
    source: str
    connectors: dict[str, Connector]
    bindings: tuple[Binding, ...]
    node: Any = field(compare=False, repr=False)


@dataclass(frozen=True)
class SsdConnection:
    start_element: str | None
    start_connector: str
    end_element: str | None
    end_connector: str
    factor: float
    offset: float
    node: Any = field(compare=False, repr=False)

    def __str__(self) -> str:
        return (f"Connection {self.start_element or '(system)'}.{self.start_connector} -> "
                f"{self.end_element or '(system)'}.{self.end_connector}")


@dataclass
class SsdDocument:
    """What ``SystemStructure.ssd`` says, as far as the orchestrator supports it."""

    name: str
    components: list[SsdComponent] = field(default_factory=list)
    connections: list[SsdConnection] = field(default_factory=list)
    system_bindings: list[Binding] = field(default_factory=list)
    balances: list[tuple[Balance, Any]] = field(default_factory=list)  #: with the element declaring each
    start: float = 0.0
    stop: float | None = None
    step: float | None = None


# --- numbers ---------------------------------------------------------------------------------

def _double(text: str | None) -> float | None:
    """An xs:double, or None if malformed (Python's float() accepts too much: '1_0', 'inf')."""
    if text is None or not _DOUBLE.fullmatch(text):
        return None
    token = text.strip()
    special = {"INF": math.inf, "-INF": -math.inf, "NaN": math.nan}
    return special[token] if token in special else float(token)


def _number_attr(report: _Report, part: str, node: Any, element: str, attr: str,
                 default: float | None = None, positive: bool = False) -> float | None:
    """A finite xs:double attribute (default if absent); a problem and None if malformed."""
    text = node.get(attr)
    if text is None:
        return default
    value = _double(text)
    if value is None or not math.isfinite(value):
        report.add(part, node, element, f"{attr} = {text!r} is not a finite number")
        return None
    if positive and value <= 0:
        report.add(part, node, element, f"{attr} = {text!r} must be > 0")
        return None
    return value


# --- parsing ---------------------------------------------------------------------------------

def parse_ssd(archive: SspArchive, report: _Report) -> SsdDocument:
    """The description in the archive; structural problems go to ``report``.

    Raises ConfigurationError only when nothing can be read: no or malformed SystemStructure.ssd,
    a root that is not an SSD, no system.
    """
    if SSD_FILE not in archive:
        found = ", ".join(archive.names[:8]) or "nothing"
        raise ConfigurationError(f"{archive.label}: has no {SSD_FILE} at its top level (it holds: {found})")
    root = archive.xml(SSD_FILE)
    part = SSD_FILE
    if root.tag != _q(SSD_NS, "SystemStructureDescription"):
        raise ConfigurationError(f"{report.where(part, root)}: the root element is {root.tag!r}, not "
                                 f"ssd:SystemStructureDescription (namespace {SSD_NS})")
    _check_prefixes(root, report, part)
    system = root.find(_q(SSD_NS, "System"))
    if system is None:
        raise ConfigurationError(f"{report.where(part, root)}: SystemStructureDescription has no ssd:System")
    doc = SsdDocument(name=root.get("name") or system.get("name") or archive.path.stem)

    for b in _children(system, SSD_NS, "ParameterBindings", "ParameterBinding"):
        binding = _parse_binding(archive, report, b, "system")
        if binding is not None:
            doc.system_bindings.append(binding)

    elements = system.find(_q(SSD_NS, "Elements"))
    names: set[str] = set()
    for node in (elements if elements is not None else []):
        if not isinstance(node.tag, str):
            continue
        local = etree.QName(node).localname
        if node.tag != _q(SSD_NS, "Component"):
            report.add(part, node, f"{local} {node.get('name', '')!r}",
                       "only components (FMUs) are supported as elements, not nested systems or signal dictionaries")
            continue
        component = _parse_component(archive, report, node)
        if component is None:
            continue
        if component.name in names:
            report.add(part, node, f"Component {component.name!r}", "a second component of this name")
            continue
        names.add(component.name)
        doc.components.append(component)

    for node in _children(system, SSD_NS, "Connections", "Connection"):
        connection = _parse_connection(report, node)
        if connection is not None:
            doc.connections.append(connection)

    for annotation in _annotations(system):
        if annotation.get("type") == BALANCE_ANNOTATION:
            for node in annotation.iter(_q(BALANCE_NS, "Balance")):
                balance = _parse_balance(report, node)
                if balance is not None:
                    doc.balances.append((balance, node))

    experiment = root.find(_q(SSD_NS, "DefaultExperiment"))
    if experiment is not None:
        _parse_experiment(report, experiment, doc)
    return doc


def _parse_balance(report: _Report, node: Any) -> Balance | None:
    """A <cpo:Balance name="..." received="component.output" given="component.output" [shared="p ..."]/>."""
    label = f"Balance {node.get('name', '')!r}"
    values = {attr: node.get(attr) for attr in ("name", "received", "given")}
    missing = [attr for attr, value in values.items() if not value]
    if missing:
        report.add(SSD_FILE, node, label, f"needs the attributes name, received and given (missing: {', '.join(missing)})")
        return None
    try:
        return Balance(values["name"], Endpoint.parse(values["received"]), Endpoint.parse(values["given"]),
                       tuple(node.get("shared", "").split()))
    except ConfigurationError as error:
        report.add(SSD_FILE, node, label, str(error))
        return None


def _children(node: Any, ns: str, container: str, child: str) -> list[Any]:
    box = node.find(_q(ns, container))
    return [] if box is None else box.findall(_q(ns, child))


def _annotations(node: Any) -> list[Any]:
    """The ssc:Annotation elements in the ssd:Annotations of ``node``."""
    box = node.find(_q(SSD_NS, "Annotations"))
    return [] if box is None else box.findall(_q(SSC_NS, "Annotation"))


def _check_prefixes(root: Any, report: _Report, part: str) -> None:
    """A warning per namespace bound to another prefix than libcosim's literal ssd:/ssc:/ssv:."""
    seen: set[tuple[str, str | None]] = set()
    for node in root.iter():
        if not isinstance(node.tag, str):
            continue
        ns = etree.QName(node).namespace
        if ns in PREFIXES and node.prefix != PREFIXES[ns] and (ns, node.prefix) not in seen:
            seen.add((ns, node.prefix))
            report.add(part, node, f"<{node.prefix + ':' if node.prefix else ''}{etree.QName(node).localname}>",
                       f"namespace {ns} should use the prefix '{PREFIXES[ns]}:' (libcosim reads the prefixes literally)",
                       warning=True)


def _parse_component(archive: SspArchive, report: _Report, node: Any) -> SsdComponent | None:
    part = SSD_FILE
    name = node.get("name")
    label = f"Component {name!r}"
    if not name:
        report.add(part, node, "Component", "has no name attribute")
        return None
    source = node.get("source")
    if not source:
        report.add(part, node, label, "has no source attribute (the FMU)")
        return None
    kind = node.get("type", FMU_TYPE)
    if kind != FMU_TYPE:
        report.add(part, node, label, f"type {kind!r} is not supported (FMUs only: {FMU_TYPE})")
    implementation = node.get("implementation", "any")
    if implementation not in ("any", "CoSimulation"):
        report.add(part, node, label, f"implementation {implementation!r} is not supported (co-simulation only)")
    connectors: dict[str, Connector] = {}
    for c in _children(node, SSD_NS, "Connectors", "Connector"):
        cname, ckind = c.get("name"), c.get("kind")
        clabel = f"Connector {name}.{cname}"
        if not cname:
            report.add(part, c, f"Connector of {name!r}", "has no name attribute")
            continue
        if ckind not in CONNECTOR_KINDS:
            report.add(part, c, clabel, f"kind {ckind!r} is not one of {', '.join(CONNECTOR_KINDS)}")
            continue
        if cname in connectors:
            report.add(part, c, clabel, "a second connector of this name")
            continue
        ctype = None
        for child in c:
            if isinstance(child.tag, str) and etree.QName(child).namespace == SSC_NS \
                    and etree.QName(child).localname in TYPES:
                ctype = etree.QName(child).localname
                break
        connectors[cname] = Connector(cname, ckind, ctype, c)
    bindings = []
    for b in _children(node, SSD_NS, "ParameterBindings", "ParameterBinding"):
        binding = _parse_binding(archive, report, b, name)
        if binding is not None:
            bindings.append(binding)
    return SsdComponent(name, source, connectors, tuple(bindings), node)


def _parse_binding(archive: SspArchive, report: _Report, node: Any, owner: str) -> Binding | None:
    part = SSD_FILE
    source = node.get("source")
    label = f"ParameterBinding of {owner!r}" + (f" (source {source!r})" if source else "")
    kind = node.get("type", PARAMETER_SET_TYPE)
    if kind != PARAMETER_SET_TYPE:
        report.add(part, node, label, f"type {kind!r} is not supported (only {PARAMETER_SET_TYPE})")
        return None
    if node.get("sourceBase", "SSD") != "SSD":
        report.add(part, node, label, "sourceBase='component' is not supported (parameter sets inside the FMU)")
        return None
    if node.find(_q(SSD_NS, "ParameterMapping")) is not None:
        report.add(part, node, label, "ParameterMapping is not supported")
        return None
    inline = node.find(_q(SSD_NS, "ParameterValues"))
    prefix = node.get("prefix", "")
    if source is not None:
        if inline is not None:
            report.add(part, node, label, "has both a source and inline ParameterValues")
            return None
        member = _normalise(source)
        if member is None:
            report.add(part, node, label, f"source {source!r} is not a relative path inside the archive")
            return None
        if member not in archive:
            report.add(part, node, label, f"the parameter set {member!r} is not in the archive")
            return None
        try:
            root = archive.xml(member)
        except ConfigurationError as error:
            report.problems.append(Problem("", one_line(str(error))))
            return None
        sets, set_part = [root], member
    else:
        sets = [] if inline is None else [s for s in inline if isinstance(s.tag, str)]
        set_part = SSD_FILE
        if not sets:
            report.add(part, node, label, "has neither a source nor inline ParameterValues")
            return None
    parameters: list[Parameter] = []
    for root in sets:
        if root.tag != _q(SSV_NS, "ParameterSet"):
            report.add(set_part, root, label, f"{root.tag!r} is not an ssv:ParameterSet (namespace {SSV_NS})")
            continue
        parameters.extend(_parse_parameter_set(report, root, set_part, prefix, owner))
    return Binding(source, prefix, tuple(parameters), node)


def _parse_parameter_set(report: _Report, root: Any, part: str, prefix: str, owner: str) -> list[Parameter]:
    result = []
    for p in _children(root, SSV_NS, "Parameters", "Parameter"):
        name = p.get("name")
        label = f"Parameter {name!r} (bound to {owner!r})"
        if not name:
            report.add(part, p, f"Parameter (bound to {owner!r})", "has no name attribute")
            continue
        typed = [c for c in p if isinstance(c.tag, str) and etree.QName(c).namespace == SSV_NS
                 and etree.QName(c).localname in TYPES]
        if not typed:
            report.add(part, p, label, "has no value element (ssv:Real, ssv:Integer, ...)")
            continue
        kind = etree.QName(typed[0]).localname
        text = typed[0].get("value")
        if text is None:
            report.add(part, typed[0], label, f"ssv:{kind} has no value attribute")
            continue
        value: Any = text
        if kind == "Real":
            value = _double(text)
            if value is None:
                report.add(part, typed[0], label, f"value {text!r} is not a number (xs:double)")
                continue
            if not math.isfinite(value):
                report.add(part, typed[0], label, f"value {text!r} is not a finite number")
                continue
        elif kind == "Integer":
            if not _INTEGER.fullmatch(text) or not INT32[0] <= int(text) <= INT32[1]:
                report.add(part, typed[0], label, f"value {text!r} is not a 32-bit integer")
                continue
            value = int(text)
        result.append(Parameter(prefix + name, kind, value, part, typed[0]))
    return result


def _parse_connection(report: _Report, node: Any) -> SsdConnection | None:
    part = SSD_FILE
    start_c, end_c = node.get("startConnector"), node.get("endConnector")
    start_e, end_e = node.get("startElement"), node.get("endElement")
    if not start_c or not end_c:
        report.add(part, node, "Connection", "needs startConnector and endConnector attributes")
        return None
    connection = SsdConnection(start_e, start_c, end_e, end_c, 1.0, 0.0, node)
    label = str(connection)
    factor, offset = 1.0, 0.0
    for child in node:
        if not isinstance(child.tag, str):
            continue
        if child.tag == _q(SSC_NS, "LinearTransformation"):
            f = _number_attr(report, part, child, label, "factor", 1.0)
            o = _number_attr(report, part, child, label, "offset", 0.0)
            if f is None or o is None:
                return None
            factor, offset = f, o
        elif child.tag not in (_q(SSD_NS, "ConnectionGeometry"), _q(SSD_NS, "Annotations")):
            report.add(part, child, label, f"{etree.QName(child).localname} is not supported "
                       "(transformations: ssc:LinearTransformation only)")
            return None
    return SsdConnection(start_e, start_c, end_e, end_c, factor, offset, node)


def _parse_experiment(report: _Report, node: Any, doc: SsdDocument) -> None:
    part, label = SSD_FILE, "DefaultExperiment"
    start = _number_attr(report, part, node, label, "startTime", 0.0)
    stop = _number_attr(report, part, node, label, "stopTime", None)
    doc.start = 0.0 if start is None else start
    doc.stop = stop
    if stop is not None and start is not None and stop <= start:
        report.add(part, node, label, f"stopTime = {stop!r} must be greater than startTime = {start!r}")
        doc.stop = None
    for annotation in _annotations(node):
        if annotation.get("type") != OSP_ANNOTATION:
            continue
        for algorithm in annotation.iter():
            if isinstance(algorithm.tag, str) and etree.QName(algorithm).localname == "FixedStepAlgorithm":
                label = "DefaultExperiment annotation FixedStepAlgorithm"
                if algorithm.get("baseStepSize") is None:
                    report.add(part, algorithm, label, "has no baseStepSize attribute")
                    continue
                doc.step = _number_attr(report, part, algorithm, label, "baseStepSize", positive=True)


# --- checking against the FMUs ---------------------------------------------------------------

@dataclass(frozen=True)
class FmuVariable:
    """A variable of a component's FMU as the checks need it."""

    name: str
    causality: str
    variability: str
    type: ValueType
    start: Any
    shape: tuple[int, ...] = ()
    items: dict[str, int] = field(default_factory=dict)  #: an enumeration's item names and values
    #: an output's inputs at the same instant (ModelStructure); None: not given, so every input
    dependencies: tuple[str, ...] | None = ()


@dataclass
class CheckedSsp:
    """A parsed .ssp with the FMUs it names extracted and their variables read."""

    archive: SspArchive
    document: SsdDocument
    fmus: dict[str, Path]  # component name -> extracted FMU file
    variables: dict[str, dict[str, FmuVariable]]  # component name -> variables
    parameters: dict[str, dict[str, ParameterValue]]  # component name -> merged values
    problems: list[Problem]


def check_ssp(path: Path | str) -> CheckedSsp:
    """Parse an .ssp and check it against its FMUs; every problem found is listed.

    Raises ConfigurationError only if the archive or its SSD cannot be read at all.
    """
    try:
        archive = SspArchive(path)
        report = _Report(archive.label)
        doc = parse_ssd(archive, report)
    except ConfigurationError as error:
        raise ConfigurationError(one_line(str(error))) from None
    part = SSD_FILE
    fmus: dict[str, Path] = {}
    variables: dict[str, dict[str, FmuVariable]] = {}
    for c in doc.components:
        label = f"Component {c.name!r}"
        member = _normalise(c.source)
        if member is None:
            report.add(part, c.node, label, f"source {c.source!r} is not a relative path inside the archive")
            continue
        if member not in archive:
            report.add(part, c.node, label, f"the FMU {member!r} is not in the archive")
            continue
        try:
            fmus[c.name] = _cached_fmu(archive, member)
            variables[c.name] = _fmu_variables(fmus[c.name])
        except ConfigurationError as error:
            report.add(part, c.node, label, str(error))
            continue
        _check_connectors(report, c, variables[c.name])

    by_name = {c.name: c for c in doc.components}
    _check_connections(report, doc, by_name, variables)
    parameters = _merge_parameters(report, doc, by_name, variables)
    _check_inputs(report, doc, variables)
    _check_loops(report, doc, variables)
    _check_balances(report, doc, variables)
    return CheckedSsp(archive, doc, fmus, variables, parameters, report.problems)


def _check_connectors(report: _Report, c: SsdComponent, fmu_vars: dict[str, FmuVariable]) -> None:
    for conn in c.connectors.values():
        label = f"Connector {c.name}.{conn.name}"
        var = fmu_vars.get(conn.name)
        if var is None:
            report.add(SSD_FILE, conn.node, label, f"the FMU of {c.name!r} has no variable {conn.name!r}"
                       f" ({_known(fmu_vars, ('input', 'output', *PARAMETER_CAUSALITIES))})")
            continue
        # SSP 1.0 has no structural kind: a connector of kind parameter stands for one too
        if conn.kind != var.causality and not (conn.kind == "parameter" and var.causality in PARAMETER_CAUSALITIES):
            report.add(SSD_FILE, conn.node, label,
                       f"kind {conn.kind!r} does not match the FMU variable's causality {var.causality!r}")
        ssc = var.type.family.value  # the SSP 1.0 connector type of the FMU type (Float64: Real)
        if conn.type is None:
            report.add(SSD_FILE, conn.node, label,
                       f"has no type (the FMU says {var.type}; libcosim needs <ssc:{ssc}/>)", warning=True)
        elif conn.type != ssc:
            report.add(SSD_FILE, conn.node, label, f"type ssc:{conn.type} does not match the FMU variable's type {var.type}")


def _check_balances(report: _Report, doc: SsdDocument, variables: dict[str, dict[str, FmuVariable]]) -> None:
    """Each balance's received and given must be Real outputs of components of the system, and
    each of its shared names a parameter of both components."""
    for balance, node in doc.balances:
        for end in (balance.received, balance.given):
            fmu_vars = variables.get(end.component)
            if fmu_vars is None:
                if end.component not in {c.name for c in doc.components}:
                    report.add(SSD_FILE, node, f"Balance {balance.name!r}", f"no component {end.component!r}")
                continue
            var = fmu_vars.get(end.variable)
            if var is None or var.causality != "output" or var.type.family is not Family.REAL or var.shape:
                report.add(SSD_FILE, node, f"Balance {balance.name!r}", f"{end} is not a Real output of the FMU "
                           f"({_known(fmu_vars, ('output',))})")
            for name in balance.shared:
                shared = fmu_vars.get(name)
                if shared is None or shared.causality not in PARAMETER_CAUSALITIES:
                    report.add(SSD_FILE, node, f"Balance {balance.name!r}", f"shared {name!r} is not a parameter of "
                               f"{end.component} ({_known(fmu_vars, PARAMETER_CAUSALITIES)})")


def _known(fmu_vars: dict[str, FmuVariable], causalities: Sequence[str]) -> str:
    groups = []
    for causality in causalities:
        names = [v.name for v in fmu_vars.values() if v.causality == causality]
        if names:
            groups.append(f"{re.sub('([A-Z])', lambda m: ' ' + m.group(1).lower(), causality)}s: {', '.join(names)}")
    return "; ".join(groups) or "it has none"


def _check_connections(report: _Report, doc: SsdDocument, by_name: dict[str, SsdComponent],
                       variables: dict[str, dict[str, FmuVariable]]) -> None:
    targets: dict[tuple[str, str], int] = {}
    for conn in doc.connections:
        label = str(conn)
        ok = True
        for end, element, connector, kind in (("start", conn.start_element, conn.start_connector, "output"),
                                              ("end", conn.end_element, conn.end_connector, "input")):
            if element is None:
                report.add(SSD_FILE, conn.node, label, f"the {end} is a system connector; only connections "
                           "between components are supported")
                ok = False
                continue
            component = by_name.get(element)
            if component is None:
                report.add(SSD_FILE, conn.node, label, f"{end}Element: no component {element!r} "
                           f"(components: {', '.join(by_name) or 'none'})")
                ok = False
                continue
            declared = component.connectors.get(connector)
            if declared is None:
                report.add(SSD_FILE, conn.node, label, f"{end}Connector: component {element!r} has no connector "
                           f"{connector!r} (connectors: {', '.join(component.connectors) or 'none'})")
                ok = False
                continue
            if declared.kind != kind:
                report.add(SSD_FILE, conn.node, label, f"{element}.{connector} is of kind {declared.kind!r}: a "
                           "connection goes from an output to an input")
                ok = False
                continue
        if ok:
            source = variables.get(str(conn.start_element), {}).get(conn.start_connector)
            target = variables.get(str(conn.end_element), {}).get(conn.end_connector)
            problem = None if source is None or target is None else connect_problem(source, target, conn.factor,
                                                                                      conn.offset)
            if problem:
                report.add(SSD_FILE, conn.node, label, f"{conn.start_element}.{conn.start_connector} "
                           f"({source.type}) -> {conn.end_element}.{conn.end_connector} "  # type: ignore[union-attr]
                           f"({target.type}): {problem}")  # type: ignore[union-attr]
                ok = False
        if ok:
            key = (conn.end_element or "", conn.end_connector)
            targets[key] = targets.get(key, 0) + 1
            if targets[key] == 2:
                report.add(SSD_FILE, conn.node, label, f"input {key[0]}.{key[1]} is already the end of another connection")


def _merge_parameters(report: _Report, doc: SsdDocument, by_name: dict[str, SsdComponent],
                      variables: dict[str, dict[str, FmuVariable]]) -> dict[str, dict[str, ParameterValue]]:
    """Values per component: component bindings in order, then system bindings (SSP precedence)."""
    merged: dict[str, dict[str, ParameterValue]] = {c.name: {} for c in doc.components}
    assignments: list[tuple[str, str, Parameter]] = []
    for c in doc.components:
        for b in c.bindings:
            assignments.extend((c.name, p.name, p) for p in b.parameters)
    for b in doc.system_bindings:
        for p in b.parameters:
            component, dot, name = p.name.partition(".")
            if not dot or component not in by_name:
                report.add(p.part, p.node, f"Parameter {p.name!r} (bound to the system)",
                           "a system-level parameter name must be component.variable "
                           f"(components: {', '.join(by_name) or 'none'})")
                continue
            assignments.append((component, name, p))
    for component, name, p in assignments:
        value = _parameter_value(report, p, component, name, variables.get(component))
        if value is not None:
            merged[component][name] = value
    return merged


def _parameter_value(report: _Report, p: Parameter, component: str, name: str,
                     fmu_vars: dict[str, FmuVariable] | None) -> ParameterValue | None:
    label = f"Parameter {p.name!r} (bound to {component!r})"
    if p.type not in SSV_TYPES:
        report.add(p.part, p.node, label, f"ssv:{p.type} parameters are not supported ({', '.join(SSV_TYPES)})")
        return None
    if fmu_vars is None:  # the component's FMU is missing: reported there
        return None
    var = fmu_vars.get(name)
    if var is None:
        report.add(p.part, p.node, label, f"the FMU of {component!r} has no variable {name!r} "
                   f"({_known(fmu_vars, PARAMETER_CAUSALITIES)})")
        return None
    if var.causality not in PARAMETER_CAUSALITIES or var.variability not in ("fixed", "tunable"):
        report.add(p.part, p.node, label, f"{component}.{name} is a {var.variability} {var.causality}, not a "
                   "parameter (the orchestrator sets parameters only)")
        return None
    family = var.type.family
    if var.shape or not var.type.supported:
        what = "an array" if var.shape else f"a {var.type} parameter"
        report.add(p.part, p.node, label, f"{component}.{name} is {what}: the orchestrator cannot set it")
        return None
    accepted = {Family.REAL: ("Real", "Integer"), Family.ENUMERATION: ("Enumeration", "Integer")}.get(family,
                                                                                                  (family.value,))
    if p.type not in accepted:
        article = "an" if var.type.name[0] in "AEIO" else "a"
        report.add(p.part, p.node, label, f"{component}.{name} is {article} {var.type}: give "
                   f"<ssv:{accepted[0]} value=.../>")
        return None
    value = p.value
    if p.type == "Enumeration":
        if value not in var.items:
            known = ", ".join(var.items) or "none"
            report.add(p.part, p.node, label, f"{value!r} is not an item of {component}.{name}'s enumeration "
                       f"(items: {known})")
            return None
        value = var.items[value]
    try:
        parsed = var.type.parse(value, f"{component}.{name}")
    except ConfigurationError as error:
        report.add(p.part, p.node, label, str(error))
        return None
    return float(parsed) if family is Family.REAL else parsed


def _check_inputs(report: _Report, doc: SsdDocument, variables: dict[str, dict[str, FmuVariable]]) -> None:
    connected = {(c.end_element, c.end_connector) for c in doc.connections}
    for c in doc.components:
        for var in variables.get(c.name, {}).values():
            if var.causality == "input" and (c.name, var.name) not in connected and var.start is None:
                report.add(SSD_FILE, c.node, f"Component {c.name!r}",
                           f"input {var.name!r} is not connected and has no start value")


def _check_loops(report: _Report, doc: SsdDocument, variables: dict[str, dict[str, FmuVariable]]) -> None:
    """A warning for an algebraic loop: a cycle of feedthrough outputs through the connections
    (``run`` refuses it unless ``--iterate`` resolves it)."""
    feeds: dict[tuple[str, str], list[tuple[str, str]]] = {}  # output -> the outputs it reaches at once
    for conn in doc.connections:
        target = variables.get(str(conn.end_element), {})
        for out in target.values():
            if out.causality == "output" and (out.dependencies is None or conn.end_connector in out.dependencies):
                feeds.setdefault((str(conn.start_element), conn.start_connector), []).append(
                    (str(conn.end_element), out.name))
    done: set[tuple[str, str]] = set()

    def cycle_from(node: tuple[str, str], path: list[tuple[str, str]]) -> list[tuple[str, str]] | None:
        if node in path:
            return path[path.index(node):] + [node]
        if node in done:
            return None
        for nxt in feeds.get(node, []):
            found = cycle_from(nxt, path + [node])
            if found:
                return found
        done.add(node)
        return None

    for start in list(feeds):
        loop = cycle_from(start, [])
        if loop:
            names = " -> ".join(f"{c}.{v}" for c, v in loop)
            report.add(SSD_FILE, doc.connections[0].node, "Connections", f"algebraic loop between feedthrough "
                       f"outputs: {names} (run needs --iterate)", warning=True)
            return


#: FMU bytes -> the file extracted from an .ssp; one per process and content, so that reading
#: the same .ssp again reuses the FMU (and the binary the master has loaded from it). Keyed by
#: the bytes themselves: exact, and no digest library to load (hashlib loads OpenSSL).
_FMU_CACHE: dict[bytes, Path] = {}
_CACHE_ROOT: list[Path] = []


def _cached_fmu(archive: SspArchive, member: str) -> Path:
    data = archive.read(member)
    path = _FMU_CACHE.get(data)
    if path is None or not path.is_file():
        if not _CACHE_ROOT:
            _CACHE_ROOT.append(Path(tempfile.mkdtemp(prefix="orchestrator-ssp-")))
            atexit.register(shutil.rmtree, _CACHE_ROOT[0], ignore_errors=True)
        folder = Path(tempfile.mkdtemp(dir=_CACHE_ROOT[0]))
        path = folder / (Path(member).name or "component.fmu")
        path.write_bytes(data)
        _FMU_CACHE[data] = path
    return path


def _fmu_variables(fmu: Path) -> dict[str, FmuVariable]:
    """The variables of an FMI 2.0 or 3.0 co-simulation FMU the master can run (ConfigurationError
    saying why if it cannot: the same checks as ``components.open_fmu``)."""
    try:
        md = model_description(fmu)
    except Exception as error:  # fmpy raises assorted errors for damaged FMUs
        raise ConfigurationError(f"not a readable FMU ({error})") from None
    problem = description_problem(md) or unsupported_variables(md)
    if problem:
        raise ConfigurationError(problem)
    deps = {u.variable.name: None if u.dependencies is None else tuple(d.name for d in u.dependencies)
            for u in md.outputs}
    return {v.name: FmuVariable(v.name, v.causality or "local", v.variability or "continuous",
                                value_type(v.type, md.fmiVersion), v.start, tuple(int(n) for n in (v.shape or ())),
                                {item.name: int(item.value) for item in getattr(v.declaredType, "items", None) or []},
                                deps.get(v.name, None) if v.causality == "output" else ())
            for v in md.modelVariables}


# --- reading ---------------------------------------------------------------------------------

def read_ssp(path: Path | str) -> System:
    """The system an .ssp describes, its FMUs extracted to a per-process cache.

    ConfigurationError (file, part, line and element named) for the first problem found;
    warnings (e.g. untyped connectors) go to the log.
    """
    checked = check_ssp(path)
    errors = [p for p in checked.problems if not p.warning]
    for p in checked.problems:
        if p.warning:
            log.debug("%s", p)
    if errors:
        more = f" (and {len(errors) - 1} more: orchestrator validate {checked.archive.label})" if len(errors) > 1 else ""
        raise ConfigurationError(f"{errors[0]}{more}")
    doc = checked.document
    components = tuple(Component(c.name, checked.fmus[c.name], dict(checked.parameters[c.name]))
                       for c in doc.components)
    connections = tuple(Connection(Endpoint(str(c.start_element), c.start_connector),
                                   Endpoint(str(c.end_element), c.end_connector), c.factor, c.offset)
                        for c in doc.connections)
    return System(doc.name, components, connections, start=doc.start, stop=doc.stop, step=doc.step,
                  balances=tuple(balance for balance, _ in doc.balances))


# --- packing ---------------------------------------------------------------------------------

def builtin_names() -> list[str]:
    """The systems with sources in ``ssp/`` (folders holding a SystemStructure.ssd), sorted."""
    return sorted(p.parent.name for p in SOURCE_DIR.glob(f"*/{SSD_FILE}"))


def _source_files(source: Path) -> list[tuple[str, Path]]:
    files = []
    for p in sorted(source.rglob("*")):
        rel = p.relative_to(source).as_posix()
        if p.is_file() and "__pycache__" not in rel and not p.name.startswith("."):
            files.append((rel, p))
    return files


def fmus_named(source: Path) -> list[str]:
    """The FMU members (``resources/X.fmu``) the SSD in ``source`` names, in order."""
    root = parse_xml((source / SSD_FILE).read_bytes(), str(source / SSD_FILE))
    names = []
    for node in root.iter(_q(SSD_NS, "Component")):
        member = _normalise(node.get("source", ""))
        if member is None:
            raise ConfigurationError(f"{source / SSD_FILE} line {node.sourceline}: Component "
                                     f"{node.get('name')!r}: source must be a path inside the archive")
        names.append(member)
    return names


def pack_ssp(source: Path, fmu_dir: Path, dest: Path) -> Path:
    """Pack ``source`` (an SSD + resources/*.ssv) with the FMUs it names from ``fmu_dir`` into ``dest``.

    Reproducible: entries sorted, every time stamp ZIP_TIME, fixed permissions; XML deflated,
    FMUs stored. The same sources and FMU files give the same bytes. Written atomically.
    """
    source, fmu_dir, dest = Path(source), Path(fmu_dir), Path(dest)
    if not (source / SSD_FILE).is_file():
        raise ConfigurationError(f"{source}: has no {SSD_FILE}")
    entries = dict(_source_files(source))
    for member in fmus_named(source):
        fmu = fmu_dir / Path(member).name
        if not fmu.is_file():
            raise ConfigurationError(f"{fmu}: FMU not found (named by {source / SSD_FILE}; run 'orchestrator build')")
        entries[member] = fmu
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w") as zf:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, date_time=ZIP_TIME)
                info.create_system = 3  # Unix, whatever the packing machine
                info.external_attr = 0o100644 << 16
                stored = name.endswith(".fmu")
                info.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
                zf.writestr(info, entries[name].read_bytes(), compresslevel=None if stored else 9)
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
    return dest


def pack_all(fmu_dir: Path, dest_dir: Path, names: Iterable[str] | None = None,
             fmi: FmiVersion | None = None) -> list[Path]:
    """Pack the project's systems into ``dest_dir/<system>.ssp``, each checked against its FMUs
    (and, with ``fmi``, that every FMU is of that edition)."""
    paths = []
    for name in (builtin_names() if names is None else names):
        path = pack_ssp(SOURCE_DIR / name, fmu_dir, Path(dest_dir) / f"{name}.ssp")
        checked = check_ssp(path)
        errors = [p for p in checked.problems if not p.warning]
        if errors:
            raise ConfigurationError(f"packed {path} is not valid: {errors[0]}")
        if fmi is not None:
            other = edition_problem(fmi_versions(checked.fmus.items()), fmi)
            if other:
                raise ConfigurationError(f"{fmu_dir}: {other}, not the {fmi.label} edition")
        paths.append(path)
    return paths


def pack_editions(fmu_root: Path, dest_root: Path) -> list[Path]:
    """Pack every system from each edition's FMUs: ``fmu_root/*.fmu`` into ``dest_root/<system>.ssp``
    (FMI 2.0), ``fmu_root/fmi3/*.fmu`` into ``dest_root/fmi3/<system>.ssp`` (FMI 3.0): the same
    SystemStructure.ssd and .ssv sources for both."""
    return [path for fmi in FmiVersion for path in pack_all(fmi.folder(fmu_root), fmi.folder(dest_root), fmi=fmi)]


def fmi_versions(fmus: Iterable[tuple[str, Path]]) -> dict[str, str]:
    """component -> the ``fmiVersion`` of its FMU (``2.0``, ``3.0``), for (component, FMU file) pairs."""
    return {name: model_description(fmu).fmiVersion for name, fmu in fmus}


def edition_problem(versions: dict[str, str], fmi: FmiVersion) -> str | None:
    """Which components are not FMUs of edition ``fmi`` (None if all are), e.g. ``fluid and body
    are FMI 2.0 FMUs``."""
    others = [name for name, version in versions.items() if version != fmi.model_description_version]
    if not others:
        return None
    kinds = sorted({f"FMI {versions[name]}" for name in others})
    verb = "is an" if len(others) == 1 else "are"
    return f"{' and '.join(others)} {verb} {' and '.join(kinds)} FMU{'s' if len(others) > 1 else ''}"


def builtin_ssp(name: str, build_dir: Path, fmi: FmiVersion = FmiVersion.FMI2) -> Path:
    """``build_dir/ssp/<name>.ssp`` (FMI 2.0) or ``build_dir/ssp/fmi3/<name>.ssp`` (FMI 3.0),
    (re)packed with a log line if missing or older than its inputs."""
    from .fmu_store import fmu_dir

    source = SOURCE_DIR / name
    named = [Path(m).name for m in fmus_named(source)]
    fmus = fmu_dir(build_dir, fmi, named)
    path = fmi.folder(Path(build_dir) / "ssp") / f"{name}.ssp"
    inputs = [p for _, p in _source_files(source)] + [fmus / n for n in named]
    if not path.is_file() or path.stat().st_mtime < max(p.stat().st_mtime for p in inputs if p.exists()):
        log.warning("packing %s (%s)", path, "first use" if not path.is_file() else "its FMUs or sources changed")
        pack_all(fmus, path.parent, [name], fmi)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestrator.systems.ssp [FMU_DIR [DEST_DIR]]``: pack every system of both
    editions (default build/fmus and build/fmus/fmi3 into build/ssp and build/ssp/fmi3)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    fmu_folder = Path(argv[0]) if argv else Path("build/fmus")
    dest = Path(argv[1]) if len(argv) > 1 else Path("build/ssp")
    try:
        for path in pack_editions(fmu_folder, dest):
            print(path)
    except ConfigurationError as error:
        print(f"orchestrator.systems.ssp: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
