"""What is connected: components, connections and the default experiment (no running state).

A ``System`` is a plain description: it names each component's FMU and parameter values and
the connections between output and input variables. Running instances live in
``components``; the built-in systems of the paper are defined at the bottom.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Mapping

from ..errors import ConfigurationError

ParameterValue = float | int | str  #: a number, or text the variable's type reads (a Boolean, a String)


@dataclass(frozen=True)
class Endpoint:
    """A variable of a component, written ``component.variable``."""

    component: str
    variable: str

    def __str__(self) -> str:
        return f"{self.component}.{self.variable}"

    @classmethod
    def parse(cls, text: str) -> Endpoint:
        """Read ``component.variable`` (the variable may itself contain dots)."""
        component, dot, variable = text.partition(".")
        if not dot or not component or not variable:
            raise ConfigurationError(f"{text!r} is not of the form component.variable")
        return cls(component, variable)


@dataclass(frozen=True)
class Connection:
    """target := factor * source + offset (SSP linear transformation), at every exchange."""

    source: Endpoint
    target: Endpoint
    factor: float = 1.0
    offset: float = 0.0

    def __str__(self) -> str:
        return f"{self.source} -> {self.target}"


@dataclass(frozen=True)
class Component:
    """One FMU instance of the system: its name, FMU file and parameter values to set."""

    name: str
    fmu: Path
    parameters: Mapping[str, ParameterValue] = field(default_factory=dict)


@dataclass(frozen=True)
class Balance:
    """A quantity handed from one component to another, counted by both as cumulative outputs:
    per step, what ``received`` gained should equal what ``given`` handed over.

    ``shared`` names parameters both components have and must agree on for the two counts to
    be of the same quantity (advection-msd: ``h``, as both count h u); ``simulate`` refuses a
    system in which they differ.
    """

    name: str
    received: Endpoint
    given: Endpoint
    shared: tuple[str, ...] = ()


#: advection-msd's balance: the momentum the fluid hands the body (both outputs in N s, both h u dt).
MOMENTUM_BALANCE = Balance("momentum_residual", Endpoint("body", "impulse"), Endpoint("fluid", "impulse"),
                           shared=("h",))


@dataclass(frozen=True)
class System:
    """Components, connections and the default experiment of a co-simulation."""

    name: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    start: float = 0.0
    stop: float | None = None
    step: float | None = None
    #: quantities handed between components that the coupling should conserve (``orchestrator.master.balance``)
    balances: tuple[Balance, ...] = ()

    def component(self, name: str) -> Component:
        """The component called ``name`` (ConfigurationError listing the known ones)."""
        for c in self.components:
            if c.name == name:
                return c
        known = ", ".join(c.name for c in self.components)
        raise ConfigurationError(f"system {self.name!r} has no component {name!r} (components: {known})")

    def with_parameters(self, overrides: Mapping[Endpoint, ParameterValue]) -> System:
        """A copy with ``component.parameter = value`` overrides applied (names checked later)."""
        components = []
        for c in self.components:
            params = dict(c.parameters)
            params.update({e.variable: v for e, v in overrides.items() if e.component == c.name})
            components.append(Component(c.name, c.fmu, params))
        for e in overrides:
            self.component(e.component)
        return replace(self, components=tuple(components))


class BuiltinSystem(Enum):
    """The paper's systems as co-simulations of our FMUs."""

    ADVECTION_MSD = "advection-msd"  #: fluid = AdvectionMOL + body = MassSpringDamper
    WAVE_MSD = "wave-msd"  #: wave = TravellingWave + body
    WAVE_UNDERWATER_MSD = "wave-underwater-msd"  #: the same with m_a = 1, gamma = 0.2

    def build(self, fmu_dir: Path) -> System:
        """The system description with FMUs taken from ``fmu_dir``."""
        body_params: dict[str, ParameterValue] = {}
        if self is BuiltinSystem.ADVECTION_MSD:
            field_name, field_fmu = "fluid", "AdvectionMOL"
        else:
            field_name, field_fmu = "wave", "TravellingWave"
            if self is BuiltinSystem.WAVE_UNDERWATER_MSD:
                body_params = {"m_a": 1.0, "gamma": 0.2}
        components = (
            Component(field_name, fmu_dir / f"{field_fmu}.fmu"),
            Component("body", fmu_dir / "MassSpringDamper.fmu", body_params),
        )
        connections = (
            Connection(Endpoint("body", "q"), Endpoint(field_name, "q")),
            Connection(Endpoint(field_name, "u_q"), Endpoint("body", "u")),
        )
        balances = (MOMENTUM_BALANCE,) if self is BuiltinSystem.ADVECTION_MSD else ()
        return System(self.value, components, connections, start=0.0, stop=200.0, step=0.01, balances=balances)
