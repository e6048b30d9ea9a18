"""The FMI 3.0 edition's plumbing (pythonfmu3 0.3.4) under our models (no physics here).

``ProjectSlave3`` turns a model's declared variables (``model_base.Variable``) into
pythonfmu3's: Float64 for a variable with a unit, Int32 for an integer parameter, UInt64 for a
structural parameter (``causality="structuralParameter"``, ``variability="fixed"``: set in
Configuration Mode only), Float64 arrays whose ``Dimension`` refers to the structural
parameter, and the independent variable ``time``. It adds what pythonfmu3 leaves out or gets
wrong: each output's true ``dependencies`` in ModelStructure, ``canHandleVariableCommunication
StepSize="true"`` (pythonfmu3 writes false), ``maxOutputDerivativeOrder``, the state flags, the
UnitDefinitions, a DefaultExperiment, the model's author and description, and numpy arrays and
plain attributes in the saved FMU state. The lifecycle, the statuses and the output
derivatives are the model's (``model_base.Model``).

The contract with the project's FMI 3.0 binary (native/fmi3), the same as pythonfmu3's own:

- instantiation as pythonfmu3's binary does: ``cls(instance_name=..., resources=...,
  visible=..., logger=None)``; log messages go through pythonfmu3's log queue
  (``_get_log_queue``);
- pythonfmu3's method names and signatures: ``setup_experiment(start_time)``,
  ``enter_initialization_mode()``, ``exit_initialization_mode()``, ``do_step(current_time,
  step_size)`` (a bool here: False => fmi3Discard, state unchanged), ``terminate()``,
  ``get_float64(vrs)`` and ``get_int32 / int64 / uint64 / boolean / string(vrs)`` returning a
  FLAT list (an array contributes all its elements; ``get_uint64`` returns ``ctypes.c_uint64``
  items, as pythonfmu3's does: the value is their ``.value``), ``set_float64(vrs, values)``
  and the other setters with a flat list (an array takes as many values as its current
  size), ``_get_fmu_state()``, ``_set_fmu_state(state)``, ``_fmu_state_to_bytes(state)``,
  ``_fmu_state_from_bytes(bytes)``;
- ours: ``enter_configuration_mode()`` and ``exit_configuration_mode()`` (from
  fmi3EnterConfigurationMode / fmi3ExitConfigurationMode; exit checks the structural
  parameters and re-sizes the arrays to them), ``get_output_derivatives(vrs, orders) ->
  list[float]`` (one value per (vr, order) pair; raises for a pair not offered),
  ``value_plan(vrs, write)`` (``model_base.Model``: the attributes the binary reads and sets
  itself for scalar fmi3GetFloat64 / fmi3SetFloat64);
- a Python exception leaving any method => fmi3Error with "<instance>: <ExceptionType>: <text>"
  logged; the instance stays usable.

Inside an FMU this module travels as ``<fmu module>_support.slave_base3``.
"""

from __future__ import annotations

from typing import Any
from xml.etree.ElementTree import Element

from pythonfmu3 import (DefaultExperiment, Dimension, Fmi3Causality, Fmi3Initial, Fmi3Slave,
                        Fmi3Status, Fmi3Variability, Float64, Int32, UInt64, Unit)

from .model_base import EXPERIMENT, UNITS, Causality, Model, Severity, Variable

#: Our causalities -> pythonfmu3's causality and variability.
CAUSALITY = {
    Causality.PARAMETER: (Fmi3Causality.parameter, Fmi3Variability.fixed),
    Causality.STRUCTURAL_PARAMETER: (Fmi3Causality.structuralParameter, Fmi3Variability.fixed),
    Causality.CALCULATED_PARAMETER: (Fmi3Causality.calculatedParameter, Fmi3Variability.fixed),
    Causality.INPUT: (Fmi3Causality.input, Fmi3Variability.continuous),
    Causality.OUTPUT: (Fmi3Causality.output, Fmi3Variability.continuous),
}

#: Variables whose value is computed (not part of the saved state).
COMPUTED = (Fmi3Causality.output, Fmi3Causality.calculatedParameter, Fmi3Causality.independent)


class ProjectSlave3(Fmi3Slave):
    """pythonfmu3's slave for one of our models (the model class comes first in the bases)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # pythonfmu3 reads these from the instance (its __init__ sets them to None)
        self.author, self.description = type(self).author, type(self).description
        self.default_experiment = DefaultExperiment(**EXPERIMENT)
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="Simulation time, s", unit="s"))
        self.start_model()
        used = sorted({v.unit for v in self.vars.values() if getattr(v, "unit", None)})
        self.register_units([Unit(name, **UNITS[name]) for name in used])

    def register(self, variable: Variable) -> None:
        causality, variability = CAUSALITY[variable.causality]
        common = {"causality": causality, "variability": variability, "description": variable.description}
        if variable.causality in (Causality.OUTPUT, Causality.CALCULATED_PARAMETER):
            common.update(initial=Fmi3Initial.calculated, getter=lambda: self.read(variable))
        elif variable.causality is Causality.INPUT:
            common.update(setter=lambda value, name=variable.name: self.set_input(name, value))
        if variable.causality is Causality.STRUCTURAL_PARAMETER:  # a start (pythonfmu3 writes none)
            fmi = UInt64(variable.name, start=variable.start, setter=self._set_size(variable.name), **common)
        elif variable.unit is None:
            fmi = Int32(variable.name, **common)
        else:
            dimensions = [] if variable.dimension is None else [Dimension(valueReference=str(self._vr(variable.dimension)))]
            fmi = Float64(variable.name, unit=variable.unit, dimensions=dimensions, **common)
        self.register_variable(fmi)
        self.remember_real(fmi.value_reference, variable, fmi.getter, fmi.setter)

    # get_float64 and set_float64: the model's lean value path for scalars, pythonfmu3's own
    # loops behind it (arrays; ``Model.get_reals``: a sequence of numbers, which the binary converts)
    get_float64 = Model.get_reals
    set_float64 = Model.set_reals
    generic_get_reals = Fmi3Slave.get_float64
    generic_set_reals = Fmi3Slave.set_float64

    def _vr(self, name: str) -> int:
        return next(vr for vr, v in self.vars.items() if v.name == name)

    def _set_size(self, name: str):
        """The setter of a structural parameter: an int (the binary passes Python ints)."""
        return lambda value: setattr(self, name, int(value))

    def report(self, severity: Severity, message: str) -> None:
        self.log(message, Fmi3Status(int(severity)))

    # -- Configuration Mode ----------------------------------------------------------------
    def enter_configuration_mode(self) -> None:
        """Structural parameters may be set from now on (the binary checks the FMI state)."""

    def exit_configuration_mode(self) -> None:
        """Check the structural parameters (ModelError names a bad one) and re-size the arrays:
        they are computed from the model, which follows the parameters as set."""
        self.build_model()
        self.initial_state()

    # -- model description ---------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:
        """pythonfmu3's description plus each output's true ``dependencies``, the co-simulation
        capabilities and the units of the Float64 variables."""
        root = super().to_xml(model_options)
        cosim = root.find("CoSimulation")
        for flag in ("canHandleVariableCommunicationStepSize", "canGetAndSetFMUState", "canSerializeFMUState"):
            cosim.set(flag, "true")
        cosim.set("maxOutputDerivativeOrder", str(self.max_output_derivative_order))
        vr = {v.name: str(v.value_reference) for v in self.vars.values()}
        name_of = {key: name for name, key in vr.items()}
        for output in root.find("ModelStructure").iter("Output"):
            deps = self.output_dependencies.get(name_of[output.get("valueReference")], ())
            output.set("dependencies", " ".join(vr[d] for d in deps))
            if deps:
                output.set("dependenciesKind", " ".join("dependent" for _ in deps))
        return root

    # -- FMU state -----------------------------------------------------------------------
    def _get_fmu_state(self) -> dict[str, Any]:
        # parameters and inputs (outputs are computed from the rest) and the model's state
        state = {v.name: v.getter() for v in self.vars.values() if v.causality not in COMPUTED}
        return {**state, **self.model_state()}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        for v in self.vars.values():
            if v.causality not in COMPUTED:
                v.setter(state[v.name])
        self.restore_model_state(state)
