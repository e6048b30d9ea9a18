"""Running components: an FMI 2.0 or 3.0 co-simulation FMU through FMPy, or a pure-Python mock.

All offer the same small interface (``Slave``): variables with their causality, type and
feedthrough dependencies, typed get/set by *reference* (the master's handle of one scalar: a
scalar variable has one, an FMI 3.0 array one per element, ``Variable.ref`` to
``ref + size - 1``), ``do_step``, and state save/restore. The master (exchange, algorithms,
execution) only ever talks to this interface; the FMU slaves map references to value
references and to the get/set functions of each type (``variable_types``).
"""

from __future__ import annotations

import atexit
import functools
import logging
import math
import os
import shutil
import threading
from abc import ABC, abstractmethod
from ctypes import byref, c_bool, c_double, c_int32, c_size_t, c_void_p, cast
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fmpy.fmi2 import fmi2ValueReference

from ..errors import ConfigurationError, SlaveError
from .interrupt import callback
from .variable_types import REAL, Family, ValueType, value_type

log = logging.getLogger("orchestrator.fmu")


class Causality(Enum):
    """What a variable is to the master."""

    INPUT = "input"
    OUTPUT = "output"
    PARAMETER = "parameter"
    OTHER = "other"


ParameterInput = float | int | str  #: a parameter value as given: a number, or text to parse


@dataclass(frozen=True)
class Variable:
    """A component variable as the master sees it.

    ``ref`` is the master's handle of its first scalar (an array of ``size`` elements has
    ``ref`` .. ``ref + size - 1``, in FMI 3.0's row-major order); ``vr`` the FMU's value
    reference. ``dependencies`` are the names of the inputs an output depends on at the same
    instant (direct feedthrough); ``None`` means the FMU did not say, which FMI reads as
    "every input". ``structural``: an FMI 3.0 structural parameter (a ``PARAMETER`` the FMU
    takes in Configuration Mode only, e.g. an array's size; ``Fmu3Slave``).
    """

    name: str
    ref: int
    causality: Causality
    type: ValueType = REAL
    dependencies: tuple[str, ...] | None = ()
    start: Any = None
    variability: str = "continuous"
    shape: tuple[int, ...] = ()
    vr: int | None = None
    structural: bool = False

    @property
    def size(self) -> int:
        """Number of scalar elements (1 for a scalar)."""
        return math.prod(self.shape)

    @property
    def extrapolated(self) -> bool:
        """Whether the master extrapolates it as a connection's source: continuous Reals only."""
        return self.type.family is Family.REAL and self.variability == "continuous"

    def element_names(self) -> list[str]:
        """``name`` for a scalar; ``name[1]``, ``name[2]``, ... (``name[i,j]`` in n-D) for an array."""
        if not self.shape:
            return [self.name]
        import itertools

        return [f"{self.name}[{','.join(str(i + 1) for i in index)}]"
                for index in itertools.product(*(range(n) for n in self.shape))]


class Slave(ABC):
    """A running component the master steps."""

    name: str
    variables: Mapping[str, Variable]
    may_roll_back: bool = False  #: the master may restore a state before the current point
    #: the highest order of output derivative the component offers (FMI's maxOutputDerivativeOrder)
    max_output_derivative_order: int = 0

    @abstractmethod
    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, ParameterInput]) -> None:
        """Set parameters, run the initialisation at ``start``."""

    @abstractmethod
    def get_values(self, refs: Sequence[int]) -> list[Any]:
        """Values of the scalars with these references (floats, ints, 0/1, str by type)."""

    @abstractmethod
    def set_values(self, refs: Sequence[int], values: Sequence[Any]) -> None:
        """Set inputs (an array's references all together)."""

    def reader(self, refs: Sequence[int]) -> Callable[[], list[Any]]:
        """``get_values(refs)`` as a function of no arguments, for a master that reads the same
        variables at every step (a slave may bind its buffers once)."""
        return functools.partial(self.get_values, list(refs))

    def writer(self, refs: Sequence[int]) -> Callable[[Sequence[Any]], None]:
        """``set_values(refs, values)`` as a function of the values (buffers bound once, as ``reader``)."""
        return functools.partial(self.set_values, list(refs))

    def output_derivatives(self, refs: Sequence[int], orders: Sequence[int]) -> Callable[[], list[float]]:
        """A function of no arguments that reads the time derivatives of the scalar Real
        outputs ``refs`` at the current time, of ``orders`` (pairwise), at each call
        (``max_output_derivative_order`` says up to which order there are any); SlaveError if
        the component does not give one of them."""
        raise SlaveError(f"{self.name}: gives no output derivatives")

    @abstractmethod
    def do_step(self, t: float, H: float) -> None:
        """Advance from communication point t to t + H (inputs held constant)."""

    @abstractmethod
    def get_state(self) -> Any:
        """A saved copy of the full state (to roll back to)."""

    @abstractmethod
    def set_state(self, state: Any) -> None:
        """Restore a state saved by ``get_state``."""

    def free_state(self, state: Any) -> None:
        """Release a saved state."""

    def close(self) -> None:
        """Terminate and free the component."""

    # -- helpers shared by all slaves ------------------------------------------------
    def variable(self, name: str, causality: Causality | None = None) -> Variable:
        """The variable ``name`` (ConfigurationError naming component and variable if absent)."""
        return find_variable(self.name, self.variables, name, causality)

    def names(self, causality: Causality) -> list[str]:
        """Names of the variables of one causality, in declaration order."""
        return [v.name for v in self.variables.values() if v.causality is causality]

    def output_dependencies(self, output: str) -> tuple[str, ...]:
        """Inputs the output depends on at the same instant (all inputs if undeclared)."""
        deps = self.variables[output].dependencies
        return tuple(self.names(Causality.INPUT)) if deps is None else deps


    def scalar(self, ref: int) -> tuple[Variable, int]:
        """The variable holding the scalar ``ref`` and the element's index in it."""
        table = getattr(self, "_scalars", None)  # not self.__dict__: that slows every attribute read
        if table is None:
            table = self._scalars = {v.ref + k: (v, k) for v in self.variables.values() for k in range(v.size)}
        return table[ref]


def find_variable(component: str, variables: Mapping[str, Variable], name: str,
                  causality: Causality | None = None) -> Variable:
    """The variable ``name`` of a component (ConfigurationError naming component and variable if absent)."""
    var = variables.get(name)
    if var is None or (causality is not None and var.causality is not causality):
        what = f"{causality.value} " if causality else ""
        known = ", ".join(v.name for v in variables.values() if causality is None or v.causality is causality)
        raise ConfigurationError(f"component {component!r} has no {what}variable {name!r} (known: {known})")
    return var


@dataclass(frozen=True)
class Description:
    """A component's variables read from its FMU's model description, without an instance
    (``describe``): enough to check and convert parameter values (``check_parameter``)."""

    name: str
    variables: Mapping[str, Variable]

    def variable(self, name: str, causality: Causality | None = None) -> Variable:
        return find_variable(self.name, self.variables, name, causality)


def check_parameter(slave: Slave | Description, name: str, value: ParameterInput) -> tuple[Variable, Any]:
    """The parameter variable ``name`` and ``value`` as its type takes it (a number, or text
    parsed for the type: ``true``/``false`` for a Boolean, the text itself for a String)."""
    var = slave.variable(name, Causality.PARAMETER)
    if var.shape or not var.type.supported:
        what = "an array" if var.shape else f"a {var.type} parameter"
        raise ConfigurationError(f"{slave.name}.{name} is {what}: the master cannot set it")
    return var, var.type.parse(value, f"{slave.name}.{name}")


def parameter_values(slave: Slave, parameters: Mapping[str, ParameterInput]) -> dict[str, Any]:
    """Every parameter value checked and converted for its variable's type (``check_parameter``)."""
    return {name: check_parameter(slave, name, value)[1] for name, value in parameters.items()}


# ---------------------------------------------------------------------------------------
def read_description(name: str, fmu: Path) -> Any:
    """The model description of a co-simulation FMU the master can run (FMI 2.0 or 3.0).

    ConfigurationError naming the FMU for a missing or unreadable file, another FMI version,
    and an FMU without a co-simulation interface (Model Exchange or Scheduled Execution only).
    """
    if not fmu.is_file():
        raise ConfigurationError(f"{fmu}: FMU file not found (component {name!r}; run 'orchestrator build')")
    try:
        md = model_description(fmu)
    except Exception as error:  # fmpy raises assorted errors for bad archives
        raise ConfigurationError(f"{fmu}: not a readable FMU ({error})") from None
    problem = description_problem(md)
    if problem:
        raise ConfigurationError(f"{fmu}: {problem}")
    return md


def model_description(fmu: Path | str) -> Any:
    """FMPy's model description of an FMU file (its errors for a bad one), read once per process
    and version of the file: the same object for every caller, to be read, not changed."""
    info = os.stat(fmu)
    return _model_description(os.path.realpath(fmu), info.st_mtime_ns, info.st_size)


@functools.lru_cache(maxsize=64)
def _model_description(path: str, mtime_ns: int, size: int) -> Any:
    from fmpy import read_model_description

    return read_model_description(path, validate=False)


def description_problem(md: Any) -> str | None:
    """Why the master cannot run the FMU of this model description, or None."""
    if md.fmiVersion not in ("2.0", "3.0"):
        return f"FMI {md.fmiVersion} is not supported (FMI 2.0 and 3.0 co-simulation FMUs)"
    if md.coSimulation is None:
        others = [label for label, part in (("Model Exchange", md.modelExchange),
                                            ("Scheduled Execution", getattr(md, "scheduledExecution", None)))
                  if part is not None]
        only = f"only a {' and a '.join(others)} interface" if others else "no co-simulation interface"
        return f"the FMU has {only}: the master runs co-simulation FMUs only"
    return None


def variables_of(md: Any, sizes: Mapping[int, int] | None = None) -> dict[str, Variable]:
    """The variables of a model description as the master sees them (ConfigurationError for
    a variable of a type the master does not know). An array's size from a structural
    parameter is its value in ``sizes`` (value reference -> value), else the parameter's start."""
    causality = {"input": Causality.INPUT, "output": Causality.OUTPUT, "parameter": Causality.PARAMETER,
                 "structuralParameter": Causality.PARAMETER}
    deps: dict[str, tuple[str, ...] | None] = {}
    for unknown in md.outputs:
        deps[unknown.variable.name] = (None if unknown.dependencies is None
                                       else tuple(d.name for d in unknown.dependencies))
    result = {}
    ref = 0
    for v in md.modelVariables:
        c = causality.get(v.causality, Causality.OTHER)
        vtype = value_type(v.type, md.fmiVersion)
        shape = _shape(v, sizes or {})
        start = None
        if v.start is not None and vtype.supported and not shape:
            try:
                start = vtype.parse(v.start, v.name)
            except ConfigurationError:
                start = None
            if vtype.family is Family.REAL and start is not None:
                start = float(start)
        result[v.name] = Variable(v.name, ref, c, vtype, deps.get(v.name, None) if c is Causality.OUTPUT else (),
                                  start, v.variability or "continuous", shape, v.valueReference,
                                  v.causality == "structuralParameter")
        ref += math.prod(shape)
    return result


def _shape(v: Any, sizes: Mapping[int, int]) -> tuple[int, ...]:
    """An FMI 3.0 array's shape: each Dimension's start, or its structural parameter's value
    (``sizes``, else that parameter's start: FMPy's ``v.shape``); () for a scalar."""
    dimensions = getattr(v, "dimensions", None) or []
    if not dimensions:
        return tuple(int(n) for n in (v.shape or ()))
    return tuple(int(d.start) if d.start is not None else int(sizes.get(d.valueReference, d.variable.start))
                 for d in dimensions)


def unsupported_variables(md: Any) -> str | None:
    """Why the master cannot run an FMU with clocks (Clock inputs or outputs, clocked variables:
    they need Event Mode, which the master never enters), or None. Binary variables do not stop
    an FMU: they are not recorded, and a connection or parameter of one is refused."""
    names = [f"{v.causality} {v.name} ({v.type}{', clocked' if v.clocks else ''})" for v in md.modelVariables
             if v.causality in ("input", "output") and (v.type == "Clock" or v.clocks)]
    if not names:
        return None
    return (f"{', '.join(names)}: Clock and clocked variables are not supported (they need Event Mode, "
            "which the master never enters)")


def describe(name: str, fmu: Path) -> Description:
    """The variables of component ``name``'s FMU (``read_description``'s errors for a bad one)."""
    return Description(name, variables_of(read_description(name, Path(fmu))))


def open_fmu(name: str, fmu: Path, parameters: Mapping[str, ParameterInput] | None = None) -> FmuSlave:
    """An instance of the FMU at ``fmu``: an FMI 2.0 or an FMI 3.0 co-simulation slave. The
    structural parameters among ``parameters`` (FMI 3.0) are set now, in Configuration Mode,
    so that the variables have their final shapes; ``initialize`` sets the others."""
    md = read_description(name, Path(fmu))
    return (Fmu3Slave if md.fmiVersion.startswith("3") else FmuSlave)(name, Path(fmu), md, parameters)


@dataclass
class _TypedCall:
    """One get/set call of one type: the function, value references and value buffers."""

    type: ValueType
    function: Any
    vrs: Any
    values: Any
    variables: list[Variable]


class FmuSlave(Slave):
    """An FMI 2.0 co-simulation FMU instantiated through FMPy's ``FMU2Slave``
    (``Fmu3Slave``: FMI 3.0); ``open_fmu`` picks the class for an FMU.

    FMU log messages go to the ``orchestrator.fmu`` logger (warnings shown); a call fails when
    its status is above fmi2Warning, and the SlaveError then carries the FMU's last error
    message (the reason it logged), not FMPy's generic status text.
    """

    PREFIX = "fmi2"  #: of the binary's function names
    STATE = "FMUstate"  #: FMPy's spelling in get<STATE>, set<STATE>, free<STATE>
    FAST_REAL = True  #: whether an all-Real read or write takes the fmi2GetReal/SetReal path
    EDITION = 2  #: the FMI edition (major version)
    FLOAT64 = value_type("Real")  #: the type of 64-bit floats

    def __init__(self, name: str, fmu: Path, md: Any = None,
                 parameters: Mapping[str, ParameterInput] | None = None) -> None:
        """``parameters``: those the run will set; the structural ones (FMI 3.0) are set here."""
        self.name = name
        self.fmu = Path(fmu)
        md = md if md is not None else read_description(name, self.fmu)
        self.model_description = md
        self.can_rollback = bool(md.coSimulation.canGetAndSetFMUstate)
        self.variable_step = bool(md.coSimulation.canHandleVariableCommunicationStepSize)  #: steps may differ
        self.max_output_derivative_order = int(md.coSimulation.maxOutputDerivativeOrder or 0)
        self.variables = variables_of(md)
        unsupported = unsupported_variables(md)
        if unsupported:
            raise ConfigurationError(f"{self.fmu}: {unsupported}")
        self.last_error: str | None = None  #: the latest error-status message, the reason of a failure
        self._unzip = _extracted(self.fmu)
        self.instance_name = _register_instance(name, self._on_log)
        try:
            self._fmu = self._instantiate(md)
        except SlaveError:
            _HANDLERS.pop(self.instance_name, None)
            raise
        self._open = True
        self._component = self._fmu.component  #: the instance handle every FMI call takes
        # The per-step calls go straight to the binary's ctypes functions with value-reference
        # and value buffers made once per set of variables: FMPy's wrappers rebuild both and
        # re-check the status on every call.
        self._dll = self._fmu.dll
        self._do_step = getattr(self._dll, f"{self.PREFIX}DoStep")
        if self.FAST_REAL:  # the all-Real path of ``reader`` and ``writer``, and doStep
            self._get_real, self._set_real = self._function("Get", REAL), self._function("Set", REAL)
            self._raw_get_real, self._raw_set_real = (_unconverted(self._dll, f"fmi2{d}Real") for d in ("Get", "Set"))
            self._raw_do_step = _unconverted(self._dll, "fmi2DoStep")
            self._handle = c_void_p(self._component)
            self._step_start, self._step_size = c_double(), c_double()
        self._plans: dict[tuple[int, ...], list[_TypedCall]] = {}
        self._plans_by_id: dict[int, tuple[Sequence[int], list[_TypedCall]]] = {}
        #: False promises the FMU no state before the current point will be restored
        #: (doStep's noSetFMUStatePriorToCurrentPoint); the execution sets it for iteration.
        self.may_roll_back = False
        #: the structural parameters set in Configuration Mode (name -> value)
        self.structural: dict[str, Any] = {}
        try:
            self._configure(md, parameters or {})
        except Exception:
            self.close()
            raise

    def _instantiate(self, md: Any) -> Any:
        from fmpy.fmi2 import FMU2Slave

        fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        self._call(lambda: fmu.instantiate(callbacks=_shared_callbacks(), loggingOn=True), "instantiate")
        return fmu

    def _function(self, direction: str, vtype: ValueType) -> Any:
        """The binary's ``fmi2Get<function>`` (or Set, or fmi3...) of a type."""
        return getattr(self._dll, f"{self.PREFIX}{direction}{vtype.function}")

    def _on_log(self, status: int, category: str, message: str) -> None:
        if status >= 3:  # error, fatal
            self.last_error = message
            log.debug("%s [%s] %s", self.name, category, message)
        elif status in (1, 2):  # warning, discard
            log.warning("%s", message if message.startswith(f"{self.instance_name}:") else f"{self.name}: {message}")
        else:
            log.debug("%s [%s] %s", self.name, category, message)

    def _call(self, action: Callable[[], Any], what: str) -> Any:
        """Run one FMI call through FMPy's wrapper (which raises on a status above fmi2Warning);
        a failure is a SlaveError."""
        self.last_error = None
        try:
            return action()
        except Exception as error:
            if "(fatal)" in str(error):  # fmi2Fatal (FMPy says so in the text): no further call allowed
                self._open = False
            raise SlaveError(self._failure(str(error), what)) from None

    def _failure(self, status_text: str, what: str) -> str:
        """The message of a failed call (the FMU's error message, if it logged one)."""
        detail = self.last_error or status_text
        self.last_error = None
        if not detail.startswith(f"{self.instance_name}:"):
            detail = f"{self.name}: {detail}"
        return f"{detail} (in {what})"

    def _configure(self, md: Any, parameters: Mapping[str, ParameterInput]) -> None:
        """Set the structural parameters among ``parameters`` in Configuration Mode (FMI 3.0:
        ``Fmu3Slave``; an FMI 2.0 FMU has none)."""

    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, ParameterInput]) -> None:
        checked = [check_parameter(self, n, v) for n, v in parameters.items()]
        for var, value in checked:
            if var.structural and value != self.structural.get(var.name, var.start):
                raise ConfigurationError(f"{self.name}.{var.name} is a structural parameter: it is set in "
                                         "Configuration Mode when the FMU is opened (open_fmu(name, fmu, parameters))")
        self._enter_initialization(start, stop)
        for var, value in checked:
            if not var.structural:
                self._set_one(var, value)
        self._call(self._fmu.exitInitializationMode, "exitInitializationMode")

    def _set_one(self, var: Variable, value: Any) -> None:
        """Set one scalar variable (a parameter) to ``value`` (a master value of its type)."""
        call = self._plan([var.ref])[0]
        call.values[0] = var.type.to_c(value)
        status = self._typed_set(call)
        if status > 1:
            self.raise_failure(status, f"set {var.name}")

    def _enter_initialization(self, start: float, stop: float | None) -> None:
        f = self._fmu
        self._call(lambda: f.setupExperiment(startTime=start, stopTime=stop), "setupExperiment")
        self._call(f.enterInitializationMode, "enterInitializationMode")

    # -- typed get and set ----------------------------------------------------------------
    def _plan(self, refs: Sequence[int]) -> list[_TypedCall]:
        """The calls that get or set these references: one per type, whole variables, buffers
        made once. The master passes the same list objects every step: they are looked up by
        identity first (the entry keeps the list alive, so its id cannot be reused)."""
        entry = self._plans_by_id.get(id(refs))
        if entry is not None and entry[0] is refs:
            return entry[1]
        key = tuple(refs)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._make_plan(key)
        if isinstance(refs, list) and len(self._plans_by_id) < 256:
            self._plans_by_id[id(refs)] = (refs, plan)
        return plan

    def _make_plan(self, refs: tuple[int, ...]) -> list[_TypedCall]:
        by_type: dict[ValueType, list[Variable]] = {}
        for ref in refs:
            var, _ = self.scalar(ref)
            chosen = by_type.setdefault(var.type, [])
            if var not in chosen:
                chosen.append(var)
        calls = []
        for vtype, variables in by_type.items():
            n = sum(v.size for v in variables)
            vrs = (fmi2ValueReference * len(variables))(*(v.vr for v in variables))
            calls.append(_TypedCall(vtype, (self._function("Get", vtype), self._function("Set", vtype)), vrs,
                                    (vtype.ctype * n)(), variables))
        return calls

    def _positions(self, refs: Sequence[int], plan: list[_TypedCall]) -> list[tuple[int, int]]:
        """(call, index in its value buffer) of each reference."""
        where = {}
        for c, call in enumerate(plan):
            offset = 0
            for v in call.variables:
                for k in range(v.size):
                    where[v.ref + k] = (c, offset + k)
                offset += v.size
        return [where[r] for r in refs]

    def _typed_get(self, call: _TypedCall) -> int:
        return call.function[0](self._component, call.vrs, len(call.vrs), call.values)

    def _typed_set(self, call: _TypedCall) -> int:
        return call.function[1](self._component, call.vrs, len(call.vrs), call.values)

    def get_values(self, refs: Sequence[int]) -> list[Any]:
        return self.reader(refs)()

    def reader(self, refs: Sequence[int]) -> Callable[[], list[Any]]:
        # Closures rather than partials: a call from Python code to a Python function stays in
        # the interpreter's loop, where a partial goes through C (which costs more than the closure).
        refs = list(refs)
        plan = self._plan(refs)
        if self.FAST_REAL and len(plan) == 1 and plan[0].function[0] is self._get_real \
                and [self.scalar(r)[0].ref for r in refs] == [v.ref for v in plan[0].variables]:
            return self._real_reader(plan[0].vrs, plan[0].values)  # the all-Real path
        positions = self._positions(refs, plan)
        return lambda: self._read_typed(plan, positions)

    def real_call(self, refs: Sequence[int]) -> tuple[Any, str] | None:
        """(value-reference array, type name) of the one call of 64-bit floats (fmi2GetReal or
        fmi2SetReal, fmi3GetFloat64 or fmi3SetFloat64) whose values are ``refs`` in their order
        (whole arrays in order), or None where other calls are needed (other types, parts of
        arrays): for C code calling the binary (``native_loop``, with ``fmi_functions``)."""
        refs = list(refs)
        plan = self._plan(refs)
        if len(plan) != 1 or plan[0].type is not self.FLOAT64 or len(plan[0].values) != len(refs) \
                or self._positions(refs, plan) != [(0, k) for k in range(len(refs))]:
            return None
        return plan[0].vrs, plan[0].type.function

    def fmi_functions(self) -> tuple[int, int, int, int, int]:
        """(FMI edition, then the addresses of the instance and of the binary's doStep and its get
        and set of 64-bit floats), for C code calling them (``native_loop``)."""
        get, set_ = (self._function(direction, self.FLOAT64) for direction in ("Get", "Set"))
        addresses = [cast(f, c_void_p).value for f in (self._do_step, get, set_)]
        return (self.EDITION, self._component, *addresses)  # type: ignore[return-value]

    def _real_reader(self, vrs: Any, values: Any) -> Callable[[], list[float]]:
        """fmi2GetReal of ``vrs`` into the buffer ``values``, as a function returning the values."""
        get_real, handle, n, fail = self._raw_get_real, self._handle, c_size_t(len(vrs)), self.raise_failure

        def read() -> list[float]:
            status = get_real(handle, vrs, n, values)
            if status > 1:
                fail(status, f"get{REAL.function}")
            return values[:]
        return read

    def _read_typed(self, plan: list[_TypedCall], positions: list[tuple[int, int]]) -> list[Any]:
        read = []
        for call in plan:
            status = self._typed_get(call)
            if status > 1:
                self.raise_failure(status, f"get{call.type.function}")
            convert = call.type.from_c
            read.append(call.values[:] if call.type.family in (Family.REAL, Family.INTEGER, Family.ENUMERATION)
                        else [convert(v) for v in call.values])
        return [read[c][k] for c, k in positions]

    def set_values(self, refs: Sequence[int], values: Sequence[Any]) -> None:
        self.writer(refs)(values)

    def writer(self, refs: Sequence[int]) -> Callable[[Sequence[Any]], None]:
        refs = list(refs)
        plan = self._plan(refs)
        positions = self._positions(refs, plan)
        missing = {(c, k) for c, call in enumerate(plan) for k in range(len(call.values))} - set(positions)
        if missing:
            names = sorted({v.name for c, _ in missing for v in plan[c].variables})
            raise ConfigurationError(f"{self.name}: the array input(s) {', '.join(names)} must be set whole")
        if self.FAST_REAL and len(plan) == 1 and plan[0].function[1] is self._set_real \
                and positions == [(0, k) for k in range(len(refs))]:
            return self._real_writer(plan[0].vrs, plan[0].values)  # the all-Real path
        return lambda values: self._write_typed(plan, positions, values)

    def _real_writer(self, vrs: Any, buffer: Any) -> Callable[[Sequence[float]], None]:
        """fmi2SetReal of ``vrs`` through the buffer ``buffer``, as a function of the values."""
        set_real, handle, n, fail = self._raw_set_real, self._handle, c_size_t(len(vrs)), self.raise_failure

        def write(values: Sequence[float]) -> None:
            buffer[:] = values
            status = set_real(handle, vrs, n, buffer)
            if status > 1:
                fail(status, f"set{REAL.function}")
        return write

    def _write_typed(self, plan: list[_TypedCall], positions: list[tuple[int, int]], values: Sequence[Any]) -> None:
        for (c, k), value in zip(positions, values):
            plan[c].values[k] = plan[c].type.to_c(value)
        for call in plan:
            status = self._typed_set(call)
            if status > 1:
                self.raise_failure(status, f"set{call.type.function}")

    def output_derivatives(self, refs: Sequence[int], orders: Sequence[int]) -> Callable[[], list[float]]:
        n = len(refs)
        vrs = (fmi2ValueReference * n)(*(self.scalar(r)[0].vr for r in refs))
        return functools.partial(self._read_derivatives, vrs, (c_int32 * n)(*orders), (c_double * n)())

    def _read_derivatives(self, vrs: Any, orders: Any, values: Any) -> list[float]:
        status = self._dll.fmi2GetRealOutputDerivatives(self._component, vrs, len(vrs), orders, values)
        if status > 1:
            self.raise_failure(status, "getRealOutputDerivatives")
        return values[:]

    def raise_failure(self, status: int, what: str) -> None:
        """Raise the SlaveError of a call that returned above warning (``what``: the call, e.g.
        ``getReal``; the message carries the FMU's last error message)."""
        if status == 4:  # fatal: FMI allows no further call
            self._open = False
        label = ["ok", "warning", "discard", "error", "fatal", "pending"][status] if 0 <= status <= 5 else "?"
        raise SlaveError(self._failure(f"{what.split(' ')[0]} returned {label}", what))

    def do_step(self, t: float, H: float) -> None:
        self._step_start.value, self._step_size.value = t, H
        status = self._raw_do_step(self._handle, self._step_start, self._step_size, 0 if self.may_roll_back else 1)
        if status > 1:
            self.raise_failure(status, f"doStep at t = {t!r}, H = {H!r}")

    def get_state(self) -> Any:
        return self._call(getattr(self._fmu, f"get{self.STATE}"), f"get{self.STATE}")

    def set_state(self, state: Any) -> None:
        self._call(lambda: getattr(self._fmu, f"set{self.STATE}")(state), f"set{self.STATE}")

    def free_state(self, state: Any) -> None:
        self._call(lambda: getattr(self._fmu, f"free{self.STATE}")(state), f"free{self.STATE}")

    def close(self) -> None:
        if getattr(self, "_open", False):
            self._open = False
            try:
                self._fmu.terminate()
            except Exception:  # a failed FMU may refuse terminate; freeing is what matters
                pass
            # FreeInstance without FMPy's freeLibrary: instances of one FMU share one loaded
            # binary for the process's life (unloading pythonfmu binaries is not safe either).
            getattr(self._fmu, f"{self.PREFIX}FreeInstance")(self._fmu.component)
        _HANDLERS.pop(getattr(self, "instance_name", None), None)


class Fmu3Slave(FmuSlave):
    """An FMI 3.0 co-simulation FMU through FMPy's ``FMU3Slave``.

    Instantiated without Event Mode and without early return: a doStep that asks for event
    handling, returns early or asks to terminate is a SlaveError saying so. Array variables
    are read and written whole (``nValues`` = their element count).
    """

    PREFIX = "fmi3"
    STATE = "FMUState"
    FAST_REAL = False
    EDITION = 3
    FLOAT64 = value_type("Float64", "3.0")

    def _instantiate(self, md: Any) -> Any:
        from fmpy.fmi3 import FMU3Slave

        fmu = FMU3Slave(guid=md.guid, unzipDirectory=self._unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        handler = _HANDLERS[self.instance_name]

        @callback
        def log_message(_env: Any, status: int, category: bytes, message: bytes) -> None:
            handler(int(status), (category or b"").decode("utf-8", "replace"),
                    (message or b"").decode("utf-8", "replace"))

        self._call(lambda: fmu.instantiate(loggingOn=True, eventModeUsed=False, earlyReturnAllowed=False,
                                           logMessage=log_message), "instantiate")
        self._event = c_bool()
        self._terminate = c_bool()
        self._early = c_bool()
        self._last_time = c_double()
        self._step_flags = (byref(self._event), byref(self._terminate), byref(self._early), byref(self._last_time))
        return fmu

    def _configure(self, md: Any, parameters: Mapping[str, ParameterInput]) -> None:
        """Enter Configuration Mode, set the structural parameters given, exit it; the arrays
        they size get their new shapes (and references). Nothing happens if none is given."""
        checked = [check_parameter(self, n, v) for n, v in parameters.items()
                   if n in self.variables and self.variables[n].structural]
        if not checked:
            return
        self._call(self._fmu.enterConfigurationMode, "enterConfigurationMode")
        for var, value in checked:
            self._set_one(var, value)
        self._call(self._fmu.exitConfigurationMode, "exitConfigurationMode")
        self.structural = {var.name: value for var, value in checked}
        self.variables = variables_of(md, {var.vr: value for var, value in checked})
        self._scalars = None  # the table of ``scalar``: the references have moved
        self._plans.clear()
        self._plans_by_id.clear()

    def _enter_initialization(self, start: float, stop: float | None) -> None:
        f = self._fmu
        self._call(lambda: f.enterInitializationMode(startTime=start, stopTime=stop), "enterInitializationMode")

    def _typed_get(self, call: _TypedCall) -> int:
        return call.function[0](self._component, call.vrs, len(call.vrs), call.values, len(call.values))

    def _typed_set(self, call: _TypedCall) -> int:
        return call.function[1](self._component, call.vrs, len(call.vrs), call.values, len(call.values))

    def _read_derivatives(self, vrs: Any, orders: Any, values: Any) -> list[float]:
        status = self._dll.fmi3GetOutputDerivatives(self._component, vrs, len(vrs), orders, values, len(values))
        if status > 1:
            self.raise_failure(status, "getOutputDerivatives")
        return values[:]

    def do_step(self, t: float, H: float) -> None:
        status = self._do_step(self._component, t, H, not self.may_roll_back, *self._step_flags)
        if status > 1:
            self.raise_failure(status, f"doStep at t = {t!r}, H = {H!r}")
        if self._event.value or self._terminate.value or self._early.value:
            self.raise_step_flags(self._event.value, self._terminate.value, self._last_time.value, t, H)

    def raise_step_flags(self, event: bool, terminate: bool, last_time: float, t: float, H: float) -> None:
        """Raise the SlaveError of an fmi3DoStep that set eventHandlingNeeded (``event``),
        terminateSimulation or else earlyReturn (``last_time``: its lastSuccessfulTime)."""
        what = ("asks for Event Mode (eventHandlingNeeded), which the master does not enter: FMUs that "
                "need Event Mode are not supported" if event
                else "asks to terminate the simulation (terminateSimulation)" if terminate
                else f"returned early at t = {last_time!r} (earlyReturn was not allowed)")
        raise SlaveError(f"{self.name}: {what} (in doStep at t = {t!r}, H = {H!r})")



#: FMU file (path, modification time) -> its extracted folder, kept for the process's life so
#: that every instance of one FMU shares one loaded binary (never unloaded; see close()).
_EXTRACTED: dict[tuple[str, float], str] = {}


def _unconverted(dll: Any, name: str) -> Any:
    """The binary's function ``name`` as a ctypes function without FMPy's argument types: it
    returns the C int (the fmi2Status) and converts nothing, so every argument must be a ctypes
    object of the C parameter's type (``c_void_p`` for the instance, ``c_size_t`` for a count,
    ``c_double``, arrays for pointers; a Python int only for a C int). Converting the four
    arguments of fmi2GetReal through argument types costs more than the call itself
    (about 8,000 instructions against 3,100 for an empty C function, callgrind)."""
    return dll[name]  # CDLL.__getitem__: a new function object each time, not FMPy's cached one


def _extracted(fmu: Path) -> str:
    """The folder the FMU is unpacked in (unpacked once per process and FMU version)."""
    from fmpy import extract

    key = (str(fmu.resolve()), fmu.stat().st_mtime)
    if key not in _EXTRACTED:
        _EXTRACTED[key] = extract(str(fmu))
        atexit.register(shutil.rmtree, _EXTRACTED[key], ignore_errors=True)
    return _EXTRACTED[key]


#: FMPy's native logger proxy holds one Python logger per process, so one set of callbacks
#: serves every FMU and hands each message to the slave of that instance name.
_HANDLERS: dict[str, Callable[[int, str, str], None]] = {}
_HANDLERS_LOCK = threading.Lock()


def _register_instance(name: str, handler: Callable[[int, str, str], None]) -> str:
    """A process-unique instance name (the component name, or ``name#k`` if that is live)."""
    with _HANDLERS_LOCK:
        unique, k = name, 1
        while unique in _HANDLERS:
            k += 1
            unique = f"{name}#{k}"
        _HANDLERS[unique] = handler
    return unique


_CALLBACKS: list[Any] = []


def _shared_callbacks() -> Any:
    """The process's FMI 2.0 callback functions (created once)."""
    if not _CALLBACKS:
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        @callback
        def logger(_env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
            text = (message or b"").decode("utf-8", "replace")
            name = (instance or b"").decode("utf-8", "replace")
            handler = _HANDLERS.get(name)
            if handler is None:
                log.warning("%s: %s", name, text)
            else:
                handler(int(status), (category or b"").decode("utf-8", "replace"), text)

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(callbacks))
        _CALLBACKS.append(callbacks)
    return _CALLBACKS[0]


# ---------------------------------------------------------------------------------------
StepFunction = Callable[[dict[str, float], Mapping[str, float], Mapping[str, float], float, float], dict[str, float]]
OutputFunction = Callable[[Mapping[str, float], Mapping[str, float], Mapping[str, float], float], dict[str, float]]
#: (state, inputs, parameters, t, output, order) -> that time derivative of the output, or None if not offered
DerivativeFunction = Callable[[Mapping[str, float], Mapping[str, float], Mapping[str, float], float, str, int],
                              float | None]


class MockSlave(Slave):
    """A pure-Python component for testing the master without FMUs.

    ``step(state, inputs, parameters, t, H) -> new state`` and
    ``outputs(state, inputs, parameters, t) -> {output: value}``; ``feedthrough`` maps each
    output to the inputs it reads at the same instant. Counts its steps, state restores and
    output-derivative reads.
    """

    def __init__(self, name: str, inputs: Mapping[str, float], outputs: Mapping[str, tuple[str, ...]],
                 state: Mapping[str, float], step: StepFunction, output: OutputFunction,
                 parameters: Mapping[str, float] | None = None, types: Mapping[str, str] | None = None,
                 discrete: Sequence[str] = (), derivative: DerivativeFunction | None = None,
                 max_derivative_order: int = 2) -> None:
        """``types``: FMI 2.0 type names of variables that are not Real; ``discrete``: names of
        variables of variability discrete (the rest are continuous); ``derivative``: the
        outputs' time derivatives, offered up to ``max_derivative_order`` (none without it)."""
        self.name = name
        self._derivative = derivative
        self.max_output_derivative_order = max_derivative_order if derivative is not None else 0
        self.derivative_reads = 0
        names = list(inputs) + list(outputs) + list(parameters or {})
        self.variables = {}
        for vr, n in enumerate(names):
            vtype = value_type((types or {}).get(n, "Real"))
            variability = "discrete" if n in discrete else "continuous"
            if n in inputs:
                self.variables[n] = Variable(n, vr, Causality.INPUT, vtype, start=inputs[n], variability=variability)
            elif n in outputs:
                self.variables[n] = Variable(n, vr, Causality.OUTPUT, vtype, dependencies=tuple(outputs[n]),
                                             variability=variability)
            else:
                self.variables[n] = Variable(n, vr, Causality.PARAMETER, vtype, start=(parameters or {})[n],
                                             variability=variability)
        self._names = names
        self._values = {n: self._typed(n, v) for n, v in inputs.items()}
        self._params = dict(parameters or {})
        self._state0 = dict(state)
        self._state = dict(state)
        self._step, self._output = step, output
        self.t = 0.0
        self.steps = 0
        self.restores = 0

    def _typed(self, name: str, value: Any) -> Any:
        vtype = self.variables[name].type
        return float(value) if vtype.family is Family.REAL else vtype.parse(value, f"{self.name}.{name}")

    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, ParameterInput]) -> None:
        for n, v in parameters.items():
            self._params[n] = check_parameter(self, n, v)[1]
        self.t = start
        self._state = dict(self._state0)

    def get_values(self, refs: Sequence[int]) -> list[Any]:
        outs = self._output(self._state, self._values, self._params, self.t)
        result = []
        for ref in refs:
            n = self._names[ref]
            result.append(outs[n] if n in outs else self._values.get(n, self._params.get(n)))
        return result

    def set_values(self, refs: Sequence[int], values: Sequence[Any]) -> None:
        for ref, v in zip(refs, values):
            name = self._names[ref]
            self._values[name] = self._typed(name, v)

    def output_derivatives(self, refs: Sequence[int], orders: Sequence[int]) -> Callable[[], list[float]]:
        return functools.partial(self._read_derivatives, [self._names[r] for r in refs], list(orders))

    def _read_derivatives(self, names: list[str], orders: list[int]) -> list[float]:
        self.derivative_reads += 1
        values = []
        for name, order in zip(names, orders):
            value = (self._derivative(self._state, self._values, self._params, self.t, name, order)
                     if self._derivative is not None and 1 <= order <= self.max_output_derivative_order else None)
            if value is None:
                raise SlaveError(f"{self.name}: no output derivative of order {order} of {name}")
            values.append(float(value))
        return values

    def do_step(self, t: float, H: float) -> None:
        self._state = self._step(dict(self._state), self._values, self._params, t, H)
        self.t = t + H
        self.steps += 1

    def get_state(self) -> Any:
        return (dict(self._state), dict(self._values), self.t)

    def set_state(self, state: Any) -> None:
        s, values, self.t = state
        self._state, self._values = dict(s), dict(values)
        self.restores += 1
