"""Which monolithic reference model a system is, recognised by what it is, never by its name.

A monolithic model (``references``) solves one arrangement of our FMUs: a field component
(``AdvectionMOL`` for ``pde-ode`` and ``characteristics``, ``TravellingWave`` for the wave
models) and a ``MassSpringDamper`` body, connected body.q -> field.q and field.u_q -> body.u
with no transformation. A system is that model's when

- it has exactly those two components, each an FMU of ours: model name, author and the
  variables the model reads (names and causalities) as the project builds them. The GUID is
  not compared: every build gets a new one, and the rest of the modelDescription (units,
  descriptions, initial attributes) may change without changing the model;
- its connections are exactly those two, factor 1 and offset 0;
- every parameter value it runs with that the model does not take is the FMU's own default,
  and every parameter the model takes but the system leaves unset has the model's default
  as the FMU's default (the model gets the values the system sets). ``characteristics``, the
  exact field, describes the MOL fluid at any grid (``n``, ``scheme``).

``differences(system, model)`` lists in words what differs ([] if the system is the model's);
``builtin_reference(system)`` is the model a system is, or None for a system of one's own.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from . import models as references
from ..master.variable_types import Family, value_type
from ..systems.system import Component, System
from .models import ReferenceModel

#: The author our FMUs declare (part of their build identity).
PROJECT_AUTHOR = "cosim-pde-ode project"
BODY_FMU = "MassSpringDamper"
#: FMU model name of each model's field component.
FIELD_FMU = {
    ReferenceModel.PDE_ODE: "AdvectionMOL",
    ReferenceModel.CHARACTERISTICS: "AdvectionMOL",
    ReferenceModel.TRAVELLING_WAVE: "TravellingWave",
    ReferenceModel.UNDERWATER: "TravellingWave",
}
#: Parameters of the system a model solves exactly instead: ``characteristics`` is the limit of
#: the MOL fluid's grid (any n, any spatial scheme), so it describes the fluid at every n.
DISCRETISATION = {ReferenceModel.CHARACTERISTICS: ("n", "scheme")}
#: The variables each FMU must have, with their causality, for the models to describe it.
INTERFACE = {
    BODY_FMU: {"u": "input", "q": "output", "qdot": "output"},
    "AdvectionMOL": {"q": "input", "u_q": "output"},
    "TravellingWave": {"q": "input", "u_q": "output"},
}


@dataclass(frozen=True)
class FmuIdentity:
    """What an FMU is, as far as the models care: model name, author, variables."""

    model_name: str
    author: str
    causality: Mapping[str, str]  #: variable name -> causality
    start: Mapping[str, float | int]  #: parameter name -> start value (numbers only)
    continuous_outputs: tuple[str, ...] = ()  #: continuous Real outputs, in declaration order


@functools.lru_cache(maxsize=64)
def _identity_of(path: str, mtime_ns: int) -> FmuIdentity:
    from fmpy import read_model_description

    md = read_model_description(path, validate=False)
    family = {v.name: value_type(v.type, md.fmiVersion).family for v in md.modelVariables}
    starts: dict[str, float | int] = {}
    for v in md.modelVariables:  # parameters of both editions (the FMI 3.0 fluid's n is structural)
        if v.causality in ("parameter", "structuralParameter") and v.start is not None:
            try:
                starts[v.name] = int(v.start) if family[v.name] is Family.INTEGER else float(v.start)
            except (TypeError, ValueError):
                continue
    continuous = tuple(v.name for v in md.modelVariables if v.causality == "output" and family[v.name] is Family.REAL
                       and not v.dimensions and (v.variability or "continuous") == "continuous")
    return FmuIdentity(md.modelName or "", md.author or "", {v.name: v.causality or "local" for v in md.modelVariables},
                       starts, continuous)


def identity(fmu: Path) -> FmuIdentity:
    """The identity of the FMU file (read once per file version)."""
    return _identity_of(str(fmu), Path(fmu).stat().st_mtime_ns)


def _fmu_problems(component: Component, wanted: str) -> list[str]:
    """Why ``component`` is not our FMU ``wanted`` ([] if it is)."""
    ident = identity(component.fmu)
    if ident.model_name != wanted:
        return [f"component {component.name} is {ident.model_name or 'an FMU without a model name'}, not {wanted}"]
    if ident.author != PROJECT_AUTHOR:
        return [f"component {component.name} is a {wanted} by {ident.author or 'no author'!r}, not the project's"]
    return [f"component {component.name} ({wanted}) has no {causality} {name!r}"
            for name, causality in INTERFACE[wanted].items() if ident.causality.get(name) != causality]


def differences(system: System, model: ReferenceModel) -> list[str]:
    """What makes ``system`` not the system ``model`` solves, one phrase each ([] if it is)."""
    field_fmu, name = FIELD_FMU[model], model.value
    by_fmu: dict[str, list[Component]] = {}
    for c in system.components:
        by_fmu.setdefault(identity(c.fmu).model_name, []).append(c)
    fields, bodies = by_fmu.get(field_fmu, []), by_fmu.get(BODY_FMU, [])
    if len(system.components) != 2 or len(fields) != 1 or len(bodies) != 1:
        found = ", ".join(f"{c.name} ({identity(c.fmu).model_name})" for c in system.components)
        return [f"{name} is one {field_fmu} driving one {BODY_FMU}; the system has {found}"]
    field, body = fields[0], bodies[0]
    problems = _fmu_problems(field, field_fmu) + _fmu_problems(body, BODY_FMU)
    if problems:
        return problems
    wanted = {(f"{body.name}.q", f"{field.name}.q"), (f"{field.name}.u_q", f"{body.name}.u")}
    seen = set()
    for c in system.connections:
        pair = (str(c.source), str(c.target))
        if pair not in wanted:
            problems.append(f"the system connects {c}; {name} has no such connection")
            continue
        seen.add(pair)
        if c.factor != 1.0 or c.offset != 0.0:
            what = ", ".join(part for part, on in ((f"factor {c.factor:g}", c.factor != 1.0),
                                                   (f"offset {c.offset:g}", c.offset != 0.0)) if on)
            problems.append(f"the {c.source.component} -> {c.target.component} connection has a transformation "
                            f"({what}); {name} has none")
    problems += [f"{name} connects {a} -> {b}; the system does not" for a, b in sorted(wanted - seen)]
    return problems + _parameter_problems(system, model)


def _parameter_problems(system: System, model: ReferenceModel) -> list[str]:
    """Parameters the system runs with that the model would not reproduce."""
    takes = references.parameters(model)
    exact = DISCRETISATION.get(model, ())
    problems, taken_from = [], {}
    for c in system.components:
        ident = identity(c.fmu)
        for pname, value in c.parameters.items():
            if pname in takes:
                if pname in taken_from and taken_from[pname][1] != value:
                    other, first = taken_from[pname]
                    problems.append(f"{other}.{pname} = {first:g} and {c.name}.{pname} = {value:g} differ: "
                                    f"{model.value} has one {pname}")
                taken_from.setdefault(pname, (c.name, value))
            elif pname in ident.start and ident.start[pname] != value and pname not in exact:
                problems.append(f"{c.name}.{pname} = {value:g} (the FMU's default is {ident.start[pname]:g}): "
                                f"{model.value} has no parameter {pname}")
    for c in system.components:
        for pname, start in identity(c.fmu).start.items():
            if pname in takes and pname not in taken_from and start != takes[pname]:
                problems.append(f"{c.name}.{pname} is left at the FMU's default {start:g}; {model.value}'s "
                                f"default is {takes[pname]:g}")
    return problems


def body_of(system: System) -> Component | None:
    """The system's first MassSpringDamper component, if any."""
    return next((c for c in system.components if identity(c.fmu).model_name == BODY_FMU), None)


def builtin_reference(system: System) -> ReferenceModel | None:
    """The monolithic model ``system`` is (pde-ode for the MOL fluid; underwater for the wave
    system whose body has added mass or drag, travelling-wave otherwise), or None."""
    body = body_of(system)
    underwater = body is not None and any(body.parameters.get(p, 0) != 0 for p in ("m_a", "gamma"))
    wave = (ReferenceModel.UNDERWATER, ReferenceModel.TRAVELLING_WAVE)
    for model in (ReferenceModel.PDE_ODE, *(wave if underwater else wave[::-1])):
        if not differences(system, model):
            return model
    return None
