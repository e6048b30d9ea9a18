"""FMI plumbing shared by the project's three pythonfmu slaves (no physics here).

What pythonfmu 0.7.0 leaves out and every one of our FMUs needs (design.md section 3):

- the real output dependencies in ModelStructure (pythonfmu writes none, which FMI 2.0 reads as
  "depends on every input"), outputs declared ``initial="calculated"`` (they depend on
  parameters, inputs or state), a unit on every Real with its UnitDefinitions, and a
  DefaultExperiment;
- numpy arrays and plain attributes in the saved FMU state (pythonfmu saves registered
  variables only);
- model errors reported the FMI way, through the project's binary (native/, which calls these
  methods): a bad parameter raises ModelError from ``exit_initialization_mode`` (fmi2Error, the
  message logged), a step the model refuses logs one error-status message naming the variable
  and returns False (fmi2Discard, state unchanged), an output that cannot be computed raises
  (fmi2Error from fmi2GetReal).

Inside an FMU this module travels as ``<fmu module>_support.slave_base``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, ClassVar
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Integer, Real

from .physics.errors import ModelError

#: The units our Real variables use -> their SI base-unit exponents (FMI 2.0 BaseUnit).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "m": {"m": 1},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.s": {"kg": 1, "m": 1, "s": -1},
    "N.s/m": {"kg": 1, "s": -1},
    "N/m": {"kg": 1, "s": -2},
    "kg/s": {"kg": 1, "s": -1},
    "kg/m": {"kg": 1, "m": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m2/s": {"m": 2, "s": -1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "rad/s": {"rad": 1, "s": -1},
    "rad/m": {"rad": 1, "m": -1},
}


class ProjectSlave(Fmi2Slave):
    """Base of our slaves: declare variables, dependencies and state; implement the hooks.

    Subclasses set ``output_dependencies`` (output name -> names of the inputs it depends on at
    the same instant), ``saved_attributes`` (attributes saved in the FMU state besides the
    registered variables; numpy arrays are saved as lists), and implement ``build_model`` (check
    the parameters, raising ModelError on a bad one, and build what the steps use),
    ``initial_state`` and ``step``.
    """

    output_dependencies: ClassVar[dict[str, tuple[str, ...]]] = {}
    saved_attributes: ClassVar[tuple[str, ...]] = ()
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=50.0, step_size=0.1)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.time = 0.0
        self.initialised = False
        self.units: dict[str, str] = {}

    # -- declaring variables -------------------------------------------------------------
    def parameter(self, name: str, value: float | int, description: str, unit: str | None = None) -> None:
        """Register a fixed parameter with its default as attribute ``name`` (int -> Integer,
        without a unit; a Real needs ``unit``, a key of UNITS)."""
        setattr(self, name, value)
        kind = Integer if isinstance(value, int) else Real
        self._declare(kind(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                           description=description), unit)

    def input(self, name: str, value: float, description: str, unit: str) -> None:
        """Register a continuous Real input with start value ``value``."""
        setattr(self, name, value)
        self._declare(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                           description=description), unit)

    def output(self, name: str, compute: Callable[[], float], description: str, unit: str) -> None:
        """Register a continuous Real output computed by ``compute`` whenever it is read
        (``initial="calculated"``: it depends on parameters, inputs or state). A ModelError
        from ``compute`` makes the read fail (fmi2Error)."""
        self._declare(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                           initial=Fmi2Initial.calculated, getter=lambda: self._read(compute),
                           description=description), unit)

    def _read(self, compute: Callable[[], float]) -> float:
        """An output's value; before initialisation ends, from the parameters set so far."""
        if not self.initialised:  # initialisation mode: the initial state of these parameters
            self.build_model()
            self.initial_state()
        return float(compute())

    def _declare(self, variable: Integer | Real, unit: str | None) -> None:
        if isinstance(variable, Real) and unit not in UNITS:
            raise ValueError(f"Real variable {variable.name!r} needs a unit from UNITS, not {unit!r}")
        if unit is not None:
            self.units[variable.name] = unit
        self.register_variable(variable)

    # -- model description ---------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:
        """pythonfmu's description plus the true ``dependencies`` of every output and the units."""
        root = super().to_xml(model_options)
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

    # -- lifecycle -----------------------------------------------------------------------
    # The project's binary (native/) turns an exception leaving any of these methods into
    # fmi2Error with "<instance>: <ExceptionType>: <text>" logged, and keeps the instance.
    # A step the model refuses is not an exception: one error-status log message naming the
    # variable, then do_step returns False (fmi2Discard; the state is unchanged).

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self.time = float(start_time)

    def exit_initialization_mode(self) -> None:
        self.build_model()  # a ModelError names the bad parameter: fmi2Error
        self.initial_state()
        self.initialised = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            self._checked_step(current_time, step_size)
        except ModelError as error:  # worded as the binary words an exception (native/python_slave.c)
            self.log(f"{self.instance_name}: ModelError: {error}", Fmi2Status.error)
            return False
        return True

    def _checked_step(self, current_time: float, step_size: float) -> None:
        if not self.initialised:
            raise ModelError("doStep called before initialisation")
        if not (step_size > 0 and math.isfinite(step_size)):
            raise ModelError(f"step size = {step_size!r} must be a finite number > 0")
        self.step(float(current_time), float(step_size))
        self.time = float(current_time) + float(step_size)

    def build_model(self) -> None:
        """Check the parameters (ModelError names a bad one) and build the step's machinery."""
        raise NotImplementedError

    def initial_state(self) -> None:
        """Set the state at the start time."""
        raise NotImplementedError

    def step(self, t: float, H: float) -> None:
        """Advance the model from t to t + H with the inputs held constant."""
        raise NotImplementedError

    def warn(self, message: str) -> None:
        """Log a warning the importer shows (fmi2Warning)."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.warning)

    # -- FMU state -----------------------------------------------------------------------
    def _get_fmu_state(self) -> dict[str, Any]:
        # registered variables except outputs, which are computed from the rest: reading them
        # here (as pythonfmu's own _get_fmu_state does) could log an error or a warning
        state = {v.name: v.getter() for v in self.vars.values() if v.causality != Fmi2Causality.output}
        state["__time"] = self.time
        state["__initialised"] = self.initialised
        for name in self.saved_attributes:
            value = getattr(self, name)
            state["__" + name] = value.tolist() if isinstance(value, np.ndarray) else value
        return state

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        state = dict(state)
        self.time = state.pop("__time")
        self.initialised = state.pop("__initialised")
        for name in self.saved_attributes:
            value = state.pop("__" + name)
            current = getattr(self, name)
            setattr(self, name, np.asarray(value, dtype=float) if isinstance(current, np.ndarray) else value)
        outputs = {v.name for v in self.vars.values() if v.causality == Fmi2Causality.output}
        super()._set_fmu_state({k: v for k, v in state.items() if k not in outputs})
        if self.initialised:  # a state restored into a fresh instance needs the machinery too
            self.build_model()
