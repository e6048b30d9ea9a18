"""What a run or a study is compared with (``--reference``, ``--compare``, ``--force-reference``).

``--reference`` is ``self`` (the co-simulation's own converged limit, ``self_reference``), a
monolithic model (``references``: only for the system it is, ``builtin_match``) or a CSV file
(``tabulated``). Without it, a system that is a monolithic model's is compared with that model
and any other with ``self``. ``--compare`` names the outputs whose error is measured; by
default ``body.q`` for a system a monolithic model describes, else every connected continuous
Real output.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


from ..errors import ConfigurationError
from ..master.exchange import is_companion
from ..systems.system import System
from .builtin_match import body_of, builtin_reference, differences, identity
from .models import ReferenceModel
from .self_reference import SelfRefinement
from .tabulated import Trajectory, pick_outputs, read_trajectory

#: The outputs a monolithic model gives, by variable name: the body's q and qdot, the field's u_q.
MONOLITHIC_VARIABLES = ("q", "qdot", "u_q")

ReferenceSource = ReferenceModel | SelfRefinement | Trajectory


@dataclass(frozen=True)
class ReferenceChoice:
    """The reference, the outputs compared with it, and (if forced) what differs."""

    source: ReferenceSource
    compare: tuple[str, ...]
    forced: tuple[str, ...] = ()  #: why the forced model is not the system's (empty: not forced)

    @property
    def label(self) -> str:
        """The reference's name in files and reports: a model's name, ``self`` or ``file NAME``."""
        return label_of(self.source)


def label_of(source: ReferenceSource) -> str:
    return source.value if isinstance(source, ReferenceModel) else source.label


def recorded_outputs(system: System) -> list[str]:
    """Every output the master records (``component.variable``; smooth companions left out)."""
    names = []
    for c in system.components:
        outputs = [n for n, causality in identity(c.fmu).causality.items() if causality == "output"]
        names += [f"{c.name}.{n}" for n in outputs if not is_companion(n, outputs)]
    return names


def connected_outputs(system: System) -> tuple[str, ...]:
    """The sources of the connections that are continuous Real outputs, in connection order."""
    found: dict[str, None] = {}
    for connection in system.connections:
        component = system.component(connection.source.component)
        if connection.source.variable in identity(component.fmu).continuous_outputs:
            found[str(connection.source)] = None
    return tuple(found)


def monolithic_variable(model: ReferenceModel, output: str) -> str:
    """The model's variable for a system output (by the output's variable name)."""
    variable = output.partition(".")[2]
    if variable not in MONOLITHIC_VARIABLES:
        raise ConfigurationError(f"--compare {output}: the monolithic {model.value} gives the body's q and qdot "
                                 "and the field's u_q only (give --reference self or a file)")
    return variable


def _parse_compare(text: str, system: System) -> tuple[str, ...]:
    items = tuple(dict.fromkeys(item.strip() for item in text.split(",") if item.strip()))
    if not items:
        raise ConfigurationError(f"--compare {text!r}: give at least one component.variable")
    known = recorded_outputs(system)
    for item in items:
        if item not in known:
            raise ConfigurationError(f"--compare {item}: the system has no such output (outputs: {', '.join(known)})")
    return items


def _source(text: str) -> ReferenceModel | Trajectory | None:
    """A model or a file named by ``--reference`` (None for ``self``)."""
    if text == "self":
        return None
    if text in {m.value for m in ReferenceModel}:
        return ReferenceModel(text)
    path = Path(text)
    if path.suffix.lower() == ".csv" or path.exists():
        return read_trajectory(path)
    known = ", ".join(m.value for m in ReferenceModel)
    raise ConfigurationError(f"--reference {text!r}: not self, a model ({known}) or a CSV file")


def choose(system: System, reference: str | None, compare: str | None, force: bool = False,
           halvings: int | None = None) -> ReferenceChoice:
    """The reference and compared outputs for ``system`` from the command-line options.

    A model that is not the system's is refused with what differs, unless ``force``; ``halvings``
    (``--self-halvings``) applies to ``self`` only.
    """
    own = builtin_reference(system)
    source: ReferenceSource
    picked = own if reference is None else _source(reference)
    if picked is None:
        source = SelfRefinement() if halvings is None else SelfRefinement(halvings)
    else:
        source = picked
        if halvings is not None:
            raise ConfigurationError("--self-halvings applies to --reference self only")
    forced: tuple[str, ...] = ()
    if isinstance(source, ReferenceModel) and source is not own:
        forced = tuple(differences(system, source))
        if forced and not force:
            raise ConfigurationError(f"--reference {source.value}: system {system.name!r} is not the system "
                                     f"{source.value} solves: {'; '.join(forced)} (--force-reference to use it "
                                     "anyway, or --reference self)")
    if force and not forced:
        raise ConfigurationError("--force-reference: nothing to force (give --reference MODEL for a system that "
                                 "is not the model's)")
    body = body_of(system) if own is not None else None
    default = (f"{body.name}.q",) if body is not None else connected_outputs(system)
    wanted = _parse_compare(compare, system) if compare is not None else default
    if not wanted:
        raise ConfigurationError(f"system {system.name!r} has no connected continuous Real output: give --compare")
    if isinstance(source, Trajectory):
        wanted = pick_outputs(source, wanted, compare is not None)
    if isinstance(source, ReferenceModel):
        for output in wanted:
            monolithic_variable(source, output)
    return ReferenceChoice(source, wanted, forced)


def variables(choice: ReferenceChoice) -> tuple[tuple[str, str], ...]:
    """(output, model variable) of each compared output, for a monolithic reference."""
    assert isinstance(choice.source, ReferenceModel)
    return tuple((o, monolithic_variable(choice.source, o)) for o in choice.compare)
