"""The FMI 2.0 edition's plumbing (pythonfmu 0.7.0) under our models (no physics here).

``ProjectSlave`` turns a model's declared variables (``model_base.Variable``) into pythonfmu's
and adds what pythonfmu leaves out and every one of our FMUs needs (design.md section 3):

- the real output dependencies in ModelStructure (pythonfmu writes none, which FMI 2.0 reads as
  "depends on every input"), outputs declared ``initial="calculated"`` (they depend on
  parameters, inputs or state), a unit on every Real with its UnitDefinitions, a
  DefaultExperiment and ``maxOutputDerivativeOrder``;
- numpy arrays and plain attributes in the saved FMU state (pythonfmu saves registered
  variables only).

Arrays (``Variable.dimension``) are not part of this edition; a structural parameter is a plain
Integer parameter. The lifecycle, the statuses and the output derivatives are the model's
(``model_base.Model``).

The contract with the project's FMI 2.0 binary (native/fmi2): the slave is instantiated as
pythonfmu's binary does (``cls(instance_name=..., resources=..., visible=..., logger=None)``),
logs through pythonfmu's log queue (``_get_log_queue``), and is called with pythonfmu's
method names and signatures (``setup_experiment``, ``enter_initialization_mode``,
``exit_initialization_mode``, ``do_step`` returning a bool, ``terminate``, ``get_real`` and
the other getters and setters, ``_get_fmu_state``, ``_set_fmu_state``, ``_fmu_state_to_bytes``,
``_fmu_state_from_bytes``) plus ``get_output_derivatives(vrs, orders) -> list[float]`` (one
value per (vr, order) pair; raises for a pair not offered), called by
fmi2GetRealOutputDerivatives, and ``value_plan(vrs, write)`` (``model_base.Model``: the
attributes the binary reads and sets itself for fmi2GetReal / fmi2SetReal). A Python exception leaving any method is an fmi2Error with
"<instance>: <ExceptionType>: <text>" logged; the instance stays usable.

Inside an FMU this module travels as ``<fmu module>_support.slave_base``.
"""

from __future__ import annotations

from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Integer, Real

from .model_base import EXPERIMENT, UNITS, Causality, Model, Severity, Variable


class ProjectSlave(Fmi2Slave):
    """pythonfmu's slave for one of our models (the model class comes first in the bases)."""

    default_experiment = DefaultExperiment(**EXPERIMENT)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.units: dict[str, str] = {}
        self.start_model()

    def register(self, variable: Variable) -> None:
        if variable.dimension is not None:  # arrays: FMI 3.0 only
            return
        kind = Real if variable.unit is not None else Integer
        if variable.causality is Causality.INPUT:
            fmi = kind(variable.name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                       description=variable.description,
                       setter=lambda value, name=variable.name: self.set_input(name, value))
        elif variable.causality is Causality.OUTPUT:
            fmi = kind(variable.name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                       initial=Fmi2Initial.calculated, getter=lambda: self.read(variable),
                       description=variable.description)
        else:  # parameters, the structural one included
            fmi = kind(variable.name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                       description=variable.description)
        if variable.unit is not None:
            self.units[variable.name] = variable.unit
        self.register_variable(fmi)
        self.remember_real(fmi.value_reference, variable, fmi.getter, fmi.setter)

    # get_real and set_real: the model's lean value path, pythonfmu's own loops behind it
    # (``Model.get_reals``: the values come as a sequence of numbers, which the binary converts)
    get_real = Model.get_reals
    set_real = Model.set_reals
    generic_get_reals = Fmi2Slave.get_real
    generic_set_reals = Fmi2Slave.set_real

    def report(self, severity: Severity, message: str) -> None:
        self.log(message, Fmi2Status(int(severity)))

    # -- model description ---------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:
        """pythonfmu's description plus the true ``dependencies`` of every output, the units and
        ``maxOutputDerivativeOrder``."""
        root = super().to_xml(model_options)
        root.find("CoSimulation").set("maxOutputDerivativeOrder", str(self.max_output_derivative_order))
        index = {v.name: i + 1 for i, v in enumerate(self.vars.values())}
        name_of = {str(i): name for name, i in index.items()}
        for unknown in root.iter("Unknown"):
            output = name_of[unknown.get("index")]
            deps = self.output_dependencies.get(output, ())
            unknown.set("dependencies", " ".join(str(index[d]) for d in deps))
            if deps:
                unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
        # Calculated outputs are initial unknowns (no dependencies attribute: they may depend
        # on every parameter and input, as q depends on q0).
        outputs = [unknown.get("index") for unknown in root.iter("Unknown")]
        initial = SubElement(root.find("ModelStructure"), "InitialUnknowns")
        for index in outputs:
            SubElement(initial, "Unknown", index=index)
        for variable in root.iter("ScalarVariable"):
            unit = self.units.get(variable.get("name"))
            real = variable.find("Real")
            if unit is not None and real is not None:
                real.set("unit", unit)
        definitions = Element("UnitDefinitions")
        for unit in sorted(set(self.units.values())):
            SubElement(SubElement(definitions, "Unit", name=unit), "BaseUnit",
                       {k: str(v) for k, v in UNITS[unit].items()})
        position = list(root).index(root.find("CoSimulation")) + 1  # the schema's order
        root.insert(position, definitions)
        return root

    # -- FMU state -----------------------------------------------------------------------
    def _get_fmu_state(self) -> dict[str, Any]:
        # registered variables except outputs, which are computed from the rest: reading them
        # here (as pythonfmu's own _get_fmu_state does) could log an error or a warning
        state = {v.name: v.getter() for v in self.vars.values() if v.causality != Fmi2Causality.output}
        return {**state, **self.model_state()}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        settable = {v.name for v in self.vars.values() if v.causality != Fmi2Causality.output}
        super()._set_fmu_state({k: v for k, v in state.items() if k in settable})
        self.restore_model_state(state)
