"""What our three FMUs' slaves share whatever the FMI edition (no FMI library here).

A model class (``fmus/advection_mol.py``, ``travelling_wave.py``, ``mass_spring_damper.py``)
subclasses ``Model``: ``declare`` sets its attributes and declares its variables, in their
order, with ``parameter``, ``structural_parameter``, ``input``, ``output`` and ``array``;
``build_model`` checks the parameters (ModelError names a bad one) and builds what the steps
use; ``initial_state`` and ``step`` do the physics (``fmus/physics``); ``derivative_orders``
and ``output_derivative`` offer the outputs' time derivatives. The slave class of an FMU is
that model plus one edition's plumbing, which turns the declared ``Variable`` records into
its library's variables and writes the modelDescription:

    class AdvectionMOL(AdvectionMOLModel, slave_base.ProjectSlave)              # FMI 2.0, pythonfmu
    class AdvectionMOL(AdvectionMOLModel, slave_base3.ProjectSlave3, Fmi3Slave)  # FMI 3.0, pythonfmu3

(``fmus/build.py`` writes these two lines per FMU). The plumbing's ``__init__`` calls
``declare`` and ``build_model``; the lifecycle below (``setup_experiment``,
``exit_initialization_mode``, ``do_step``, ``get_output_derivatives``) is the same in both
editions, and the plumbing provides ``register`` (one variable) and ``report`` (one log
message).

Statuses (the project's binary, native/): a bad parameter raises ModelError from
``exit_initialization_mode`` (fmi2Error / fmi3Error, the message logged); a step the model
refuses logs one error-status message naming the variable and returns False (fmi2Discard /
fmi3Discard, state unchanged); an output, or an output derivative, that cannot be computed or
is not offered raises (fmi2Error / fmi3Error from the get function).

Inside an FMU this module travels as ``<fmu module>_support.model_base``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from functools import partial
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from .physics.errors import ModelError

#: The units our Float variables use -> their SI base-unit exponents (UnitDefinitions).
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

#: ``Model.real_readers`` / ``real_writers``: value references not seen yet.
_UNKNOWN = object()


def _planned(cache: dict, vrs: tuple[int, ...], plan: Callable[[tuple[int, ...]], Any]) -> Any:
    """``plan(vrs)``, kept in ``cache`` for the next calls with the same references (None, "no
    lean path", is kept too); the cache is emptied when it holds more than 256 of them."""
    found = cache.get(vrs, _UNKNOWN)
    if found is _UNKNOWN:
        if len(cache) > 256:
            cache.clear()
        found = cache[vrs] = plan(vrs)
    return found

#: The DefaultExperiment of every FMU (both editions).
EXPERIMENT = {"start_time": 0.0, "stop_time": 50.0, "step_size": 0.1}


class Causality(Enum):
    """What a declared variable is (each edition maps it to its own causality and variability)."""

    PARAMETER = "parameter"                         #: fixed, set before initialisation
    STRUCTURAL_PARAMETER = "structuralParameter"    #: an array size (FMI 2.0: a plain parameter)
    CALCULATED_PARAMETER = "calculatedParameter"    #: fixed, computed from the parameters
    INPUT = "input"                                 #: continuous input
    OUTPUT = "output"                               #: continuous output, computed when read


class Severity(IntEnum):
    """The status of a log message (both editions number them alike)."""

    WARNING = 1
    ERROR = 3


@dataclass(frozen=True)
class Variable:
    """One declared variable.

    ``unit`` is None for an integer (FMI 2.0 Integer; FMI 3.0 Int32, or UInt64 for a structural
    parameter), else a key of UNITS (a Real / Float64). ``start`` is the default of a parameter
    or input; ``compute`` gives an output's or calculated parameter's value when read;
    ``attribute`` names the model attribute an output is (then ``compute`` reads it).
    ``dimension`` names the structural parameter whose value is the length of this array
    variable; arrays exist in the FMI 3.0 edition only.
    """

    name: str
    causality: Causality
    description: str
    unit: str | None = None
    start: float | int | None = None
    compute: Callable[[], Any] | None = None
    dimension: str | None = None
    attribute: str | None = None

    def __post_init__(self) -> None:
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"variable {self.name!r}: unit {self.unit!r} is not in UNITS")


class Model:
    """Base of our three models: the lifecycle, the state and the output derivatives.

    Subclasses set ``description``, ``output_dependencies`` (output name -> names of the inputs
    it depends on at the same instant), ``saved_attributes`` (attributes saved in the FMU state
    besides the parameters and inputs; numpy arrays are saved as lists) and implement
    ``declare``, ``build_model``, ``initial_state``, ``step``, ``derivative_orders`` and
    ``output_derivative``.
    """

    author: ClassVar[str] = "cosim-pde-ode project"
    description: ClassVar[str] = ""
    output_dependencies: ClassVar[dict[str, tuple[str, ...]]] = {}
    saved_attributes: ClassVar[tuple[str, ...]] = ()
    #: The highest order of time derivative any output offers (maxOutputDerivativeOrder).
    max_output_derivative_order: ClassVar[int] = 2

    # Provided by the edition's plumbing, which follows the model in the slave's bases (so
    # that the model's lifecycle methods win over the FMI library's defaults):
    #   register(variable: Variable) -> None       register a declared variable with the library
    #   report(severity: Severity, message: str)   log one message
    instance_name: str
    vars: dict[int, Any]  # value reference -> the edition library's variable (it has .name)

    # -- declaring variables (the model's ``declare`` calls these in the variables' order) ----
    def start_model(self) -> None:
        """Called by the plumbing's ``__init__``: the model's clock, attributes and variables."""
        self.time = 0.0
        self.initialised = False
        self.real_getters: dict[int, Callable[[], Any]] = {}
        self.real_setters: dict[int, Callable[[Any], None]] = {}
        self.real_attributes: dict[int, str] = {}  # scalar Reals that are plain attributes
        self.real_settable: set[int] = set()  # the parameters and inputs among them with a setter
        self.real_inputs: set[int] = set()  # the inputs among those
        self.real_readers: dict[tuple[int, ...], Callable[[Any], Sequence[Any]] | None] = {}
        self.real_writers: dict[tuple[int, ...], tuple[tuple[str, ...], bool] | None] = {}
        self.declare()
        self.build_model()

    def parameter(self, name: str, value: float | int, description: str, unit: str | None = None) -> None:
        """A fixed parameter with its default as attribute ``name`` (an int has no unit; a float needs one)."""
        setattr(self, name, value)
        self.register(Variable(name, Causality.PARAMETER, description, unit, start=value))

    def structural_parameter(self, name: str, value: int, description: str) -> None:
        """An integer parameter that sizes the arrays (FMI 3.0: a structural parameter, set in
        Configuration Mode; FMI 2.0: a plain Integer parameter)."""
        setattr(self, name, value)
        self.register(Variable(name, Causality.STRUCTURAL_PARAMETER, description, start=value))

    def input(self, name: str, value: float, description: str, unit: str) -> None:
        """A continuous input with start value ``value``."""
        setattr(self, name, value)
        self.register(Variable(name, Causality.INPUT, description, unit, start=value))

    def output(self, name: str, compute: Callable[[], float] | str, description: str, unit: str) -> None:
        """A continuous output computed by ``compute`` whenever it is read (it depends on
        parameters, inputs or state). A ModelError from ``compute`` makes the read fail. A str
        names the attribute holding the value (a state, or a property computing it): the binary
        reads it by attribute access (``value_plan``), with no ``get_reals`` call."""
        if isinstance(compute, str):
            self.register(Variable(name, Causality.OUTPUT, description, unit, compute=partial(getattr, self, compute),
                                   attribute=compute))
        else:
            self.register(Variable(name, Causality.OUTPUT, description, unit, compute=compute))

    def array(self, name: str, compute: Callable[[], np.ndarray], description: str, unit: str,
              dimension: str, causality: Causality = Causality.OUTPUT) -> None:
        """An array output (or calculated parameter) of length ``getattr(self, dimension)``
        (FMI 3.0 only), computed by ``compute`` whenever it is read."""
        self.register(Variable(name, causality, description, unit, compute=compute, dimension=dimension))

    def read(self, variable: Variable) -> float | list[float]:
        """An output's value (a list for an array); before initialisation ends, from the
        parameters set so far."""
        if not self.initialised:  # initialisation mode: the initial state of these parameters
            self.build_model()
            self.initial_state()
        value = variable.compute()
        return [float(v) for v in value] if variable.dimension else float(value)

    # -- the lean value path (the plumbing's get_real / set_real, get_float64 / set_float64) ---
    # The project's binary passes the value references as a tuple: the machinery for each tuple
    # is built once (``real_readers``, ``real_writers``); pythonfmu's and pythonfmu3's generic
    # loops (``generic_get_reals``, ``generic_set_reals``, from the plumbing) answer the rest.
    generic_get_reals: Callable[[Any, list[int]], list[Any]]
    generic_set_reals: Callable[[Any, list[int], list[Any]], None]

    def remember_real(self, vr: int, variable: Variable, getter: Callable[[], Any] | None,
                      setter: Callable[[Any], None] | None) -> None:
        """Note the library's getter and setter of scalar Real variable ``vr`` (an output is read
        by its ``compute``, which is what ``read`` calls once initialised) and, for a parameter,
        an input or an attribute output, the attribute holding it, for ``get_reals`` and
        ``set_reals``."""
        if variable.unit is None or variable.dimension is not None:
            return
        compute = variable.compute if variable.causality is Causality.OUTPUT else getter
        if compute is not None:
            self.real_getters[vr] = compute
        if setter is not None:
            self.real_setters[vr] = setter
        if variable.causality in (Causality.PARAMETER, Causality.INPUT):  # the library's getter reads the attribute
            self.real_attributes[vr] = variable.name
            if setter is not None:
                self.real_settable.add(vr)
                if variable.causality is Causality.INPUT:
                    self.real_inputs.add(vr)
        elif variable.attribute is not None:
            self.real_attributes[vr] = variable.attribute

    def get_reals(self, vrs: Sequence[int]) -> Sequence[Any]:
        """The values of the Real variables ``vrs`` (convertible to float), the same values as the
        library's generic loop, which answers before initialisation ends (``read`` then builds
        the state) and for a reference that is not a scalar Real (its error). Scalar Reals are
        read straight from their getters (the binary reads attributes itself: ``value_plan``)."""
        if type(vrs) is not tuple:
            vrs = tuple(vrs)
        reader = _planned(self.real_readers, vrs, self._real_reader)
        if reader is None or not self.initialised:
            return self.generic_get_reals(list(vrs))
        return reader(self)

    def _real_reader(self, vrs: tuple[int, ...]) -> Callable[[Any], Sequence[Any]] | None:
        getters = tuple(self.real_getters.get(vr) for vr in vrs)
        if vrs and all(get is not None for get in getters):
            return lambda model: [get() for get in getters]
        return None

    def set_reals(self, vrs: Sequence[int], values: Sequence[Any]) -> None:
        """Set the Real variables ``vrs``: parameters and inputs as their setters do (the
        attribute; ``input_changed`` once if an input was among them); the library's generic
        loop for anything else (a reference that is not a settable scalar Real, or as many values
        as references not given: its error)."""
        if type(vrs) is not tuple:
            vrs = tuple(vrs)
        writer = _planned(self.real_writers, vrs, self._real_writer)
        if writer is None or len(values) != len(vrs):
            self.generic_set_reals(list(vrs), list(values))
            return
        names, inputs = writer
        for name, value in zip(names, values):
            setattr(self, name, value)
        if inputs:
            self.input_changed()

    def _real_writer(self, vrs: tuple[int, ...]) -> tuple[tuple[str, ...], bool] | None:
        """The attributes of ``vrs`` if all are settable parameters or inputs, and whether an
        input is among them; None otherwise."""
        if vrs and all(vr in self.real_settable for vr in vrs):
            return tuple(self.real_attributes[vr] for vr in vrs), any(vr in self.real_inputs for vr in vrs)
        return None

    def value_plan(self, vrs: tuple[int, ...], write: bool) -> tuple[tuple[str, ...], Callable[[], None] | None] | None:
        """For the project's binary (native/python_slave.c): the attributes holding the Real
        variables ``vrs`` if reading (``write`` False: once initialised) or writing them is plain
        attribute access, and what to call once after a write (``input_changed`` if an input is
        among them and the model has its own); None where ``get_reals`` /
        ``set_reals`` must answer. The binary then reads or sets the attributes itself, with no
        Python call, and drops the plan at any call but a get, a set, a step or the output
        derivatives (those change neither the variables nor ``initialised``)."""
        if write:
            writer = _planned(self.real_writers, vrs, self._real_writer)
            if writer is None:
                return None
            names, inputs = writer
            hooked = inputs and type(self).input_changed is not Model.input_changed  # the base's hook does nothing
            return names, self.input_changed if hooked else None
        if not (self.initialised and vrs and all(vr in self.real_attributes and vr in self.real_getters for vr in vrs)):
            return None
        return tuple(self.real_attributes[vr] for vr in vrs), None

    def set_input(self, name: str, value: float) -> None:
        """The setter of every input: the value, then ``input_changed``."""
        setattr(self, name, value)
        self.input_changed()

    def input_changed(self) -> None:
        """Hook: the importer set one or more inputs (the body restarts its input polynomial)."""

    # -- the model (subclasses) ------------------------------------------------------------
    def declare(self) -> None:
        """Set the attributes and declare the variables (in their order)."""
        raise NotImplementedError

    def build_model(self) -> None:
        """Check the parameters (ModelError names a bad one) and build the step's machinery."""
        raise NotImplementedError

    def initial_state(self) -> None:
        """Set the state at the start time."""
        raise NotImplementedError

    def step(self, t: float, H: float) -> None:
        """Advance the model from t to t + H with the inputs as set."""
        raise NotImplementedError

    def derivative_orders(self) -> dict[str, int]:
        """Output name -> the highest order of its time derivative offered (1 .. that order),
        for the parameters as set; outputs not listed offer none."""
        return {}

    def output_derivative(self, name: str, order: int) -> float:
        """The order-th time derivative of output ``name`` at the current time (offered only)."""
        raise NotImplementedError

    # -- lifecycle -------------------------------------------------------------------------
    # The project's binary (native/) turns an exception leaving any of these methods into an
    # error status with "<instance>: <ExceptionType>: <text>" logged, and keeps the instance.
    # A step the model refuses is not an exception: one error-status log message naming the
    # variable, then do_step returns False (discard; the state is unchanged).

    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self.time = float(start_time)

    def exit_initialization_mode(self) -> None:
        self.build_model()  # a ModelError names the bad parameter: an error status
        self.initial_state()
        self.initialised = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            if not self.initialised:
                raise ModelError("doStep called before initialisation")
            if not (step_size > 0 and math.isfinite(step_size)):
                raise ModelError(f"step size = {step_size!r} must be a finite number > 0")
            t, H = float(current_time), float(step_size)
            self.step(t, H)
        except ModelError as error:  # worded as the binary words an exception (native/python_slave.c)
            self.report(Severity.ERROR, f"{self.instance_name}: ModelError: {error}")
            return False
        self.time = t + H
        return True

    def warn(self, message: str) -> None:
        """Log a warning the importer shows."""
        self.report(Severity.WARNING, f"{self.instance_name}: {message}")

    # -- output derivatives ----------------------------------------------------------------
    def get_output_derivatives(self, vrs: Sequence[int], orders: Sequence[int]) -> list[float]:
        """One value per (value reference, order) pair (fmi2GetRealOutputDerivatives,
        fmi3GetOutputDerivatives); ModelError for a pair not offered."""
        if len(vrs) != len(orders):
            raise ModelError(f"{len(vrs)} value references but {len(orders)} orders")
        if not self.initialised:
            self.build_model()
            self.initial_state()
        values = []
        for vr, order in zip(vrs, orders):
            variable = self.vars.get(vr)
            if variable is None:
                raise ModelError(f"valueReference {vr} is not a variable of this FMU")
            offered = self.derivative_orders().get(variable.name, 0)
            if not (isinstance(order, int) and 1 <= order <= offered):
                what = f"orders 1 to {offered}" if offered else "no derivatives"
                raise ModelError(f"{variable.name}: no output derivative of order {order!r} ({what} offered)")
            values.append(float(self.output_derivative(variable.name, order)))
        return values

    # -- FMU state -------------------------------------------------------------------------
    def model_state(self) -> dict[str, Any]:
        """The model's part of the FMU state: the clock and ``saved_attributes`` (JSON-ready)."""
        state: dict[str, Any] = {"__time": self.time, "__initialised": self.initialised}
        for name in self.saved_attributes:
            value = getattr(self, name)
            state["__" + name] = value.tolist() if isinstance(value, np.ndarray) else value
        return state

    def restore_model_state(self, state: dict[str, Any]) -> None:
        """Restore the model's part of ``state`` (call it after the variables: setting an input
        restarts the body's input polynomial) and rebuild the machinery if initialised."""
        self.time = state["__time"]
        self.initialised = state["__initialised"]
        for name in self.saved_attributes:
            value = state["__" + name]
            current = getattr(self, name)
            setattr(self, name, np.asarray(value, dtype=float) if isinstance(current, np.ndarray) else value)
        if self.initialised:  # a state restored into a fresh instance needs the machinery too
            self.build_model()
