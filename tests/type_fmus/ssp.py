"""Write an .ssp of the test FMUs: components, typed connectors, connections, inline parameters."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Mapping, Sequence
from xml.sax.saxutils import quoteattr

from fmpy import read_model_description

from orchestrator.master.variable_types import value_type

#: ``component -> {parameter: (ssv type, value text)}``
Parameters = Mapping[str, Mapping[str, tuple[str, str]]]


def write_system(path: Path, components: Mapping[str, Path], connections: Sequence[tuple[str, str]],
                 parameters: Parameters | None = None, stop: float = 1.0, step: float = 0.1,
                 factors: Mapping[tuple[str, str], tuple[float, float]] | None = None) -> Path:
    """An .ssp at ``path``: ``components`` name -> FMU (stored as ``resources/<name>.fmu``),
    connections ``("a.y", "b.u")`` (with a LinearTransformation where ``factors`` gives one),
    inline parameter values, a default experiment and libcosim's step annotation."""
    used: dict[str, set[str]] = {name: set() for name in components}
    for pair in connections:
        for end in pair:
            component, _, variable = end.partition(".")
            used[component].add(variable)
    elements = []
    for name, fmu in components.items():
        md = read_model_description(str(fmu), validate=False)
        connectors = "".join(
            f'<ssd:Connector name={quoteattr(v.name)} kind="{v.causality}"><ssc:{value_type(v.type, md.fmiVersion).family.value}'
            + (f' name="{v.declaredType.name}"' if v.type == "Enumeration" else "") + '/></ssd:Connector>'
            for v in md.modelVariables if v.name in used[name])
        values = "".join(f'<ssv:Parameter name={quoteattr(p)}><ssv:{kind} value={quoteattr(text)}/></ssv:Parameter>'
                         for p, (kind, text) in (parameters or {}).get(name, {}).items())
        bindings = (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                    f'<ssv:ParameterSet version="1.0" name="{name}"><ssv:Parameters>{values}</ssv:Parameters>'
                    f'</ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>'
                    if values else "")
        connectors = f"<ssd:Connectors>{connectors}</ssd:Connectors>" if connectors else ""
        elements.append(f'<ssd:Component name="{name}" source="resources/{name}.fmu">'
                        f'{connectors}{bindings}</ssd:Component>')
    links = []
    for source, target in connections:
        (se, _, sc), (te, _, tc) = source.partition("."), target.partition(".")
        factor = (factors or {}).get((source, target))
        transform = (f'<ssc:LinearTransformation factor="{factor[0]!r}" offset="{factor[1]!r}"/>'
                     if factor else "")
        links.append(f'<ssd:Connection startElement="{se}" startConnector="{sc}" endElement="{te}" '
                     f'endConnector="{tc}">{transform}</ssd:Connection>')
    ssd = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
        'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
        'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" version="1.0" name="types">\n'
        f'<ssd:System name="types"><ssd:Elements>{"".join(elements)}</ssd:Elements>'
        + (f'<ssd:Connections>{"".join(links)}</ssd:Connections>' if links else "") + '</ssd:System>\n'
        f'<ssd:DefaultExperiment startTime="0" stopTime="{stop!r}"><ssd:Annotations>'
        '<ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
        f'<osp:FixedStepAlgorithm baseStepSize="{step!r}"/></osp:Algorithm></ssc:Annotation>'
        '</ssd:Annotations></ssd:DefaultExperiment>\n'
        '</ssd:SystemStructureDescription>\n')
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for name, fmu in components.items():
            zf.write(fmu, f"resources/{name}.fmu")
    return path
