"""Running components: an FMI 2.0 CS FMU through FMPy, or a pure-Python mock for tests.

Both offer the same small interface (``Slave``): variables with their causality and
feedthrough dependencies, Real get/set by value reference, ``do_step``, and state save/restore.
The master (exchange, algorithms, execution) only ever talks to this interface.
"""

from __future__ import annotations

import atexit
import functools
import logging
import math
import shutil
import threading
from abc import ABC, abstractmethod
from ctypes import byref
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fmpy.fmi2 import fmi2Real, fmi2ValueReference

from .errors import ConfigurationError, SlaveError
from .interrupt import callback

log = logging.getLogger("orchestrator.fmu")


class Causality(Enum):
    """What a variable is to the master."""

    INPUT = "input"
    OUTPUT = "output"
    PARAMETER = "parameter"
    OTHER = "other"


@dataclass(frozen=True)
class Variable:
    """A component variable as the master sees it.

    ``dependencies`` are the names of the inputs an output depends on at the same instant
    (direct feedthrough); ``None`` means the FMU did not say, which FMI 2.0 reads as "every input".
    """

    name: str
    vr: int
    causality: Causality
    type: str = "Real"
    dependencies: tuple[str, ...] | None = ()
    start: float | int | None = None


class Slave(ABC):
    """A running component the master steps."""

    name: str
    variables: Mapping[str, Variable]
    may_roll_back: bool = False  #: the master may restore a state before the current point

    @abstractmethod
    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, float | int]) -> None:
        """Set parameters, run the initialisation at ``start``."""

    @abstractmethod
    def get_real(self, vrs: Sequence[int]) -> list[float]:
        """Values of the Real variables with these value references."""

    @abstractmethod
    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        """Set Real inputs."""

    def reader(self, vrs: Sequence[int]) -> Callable[[], list[float]]:
        """``get_real(vrs)`` as a function of no arguments, for a master that reads the same
        variables at every step (a slave may bind its buffers once)."""
        return functools.partial(self.get_real, list(vrs))

    def writer(self, vrs: Sequence[int]) -> Callable[[Sequence[float]], None]:
        """``set_real(vrs, values)`` as a function of the values (buffers bound once, as ``reader``)."""
        return functools.partial(self.set_real, list(vrs))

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
        var = self.variables.get(name)
        if var is None or (causality is not None and var.causality is not causality):
            what = f"{causality.value} " if causality else ""
            known = ", ".join(v.name for v in self.variables.values()
                              if causality is None or v.causality is causality)
            raise ConfigurationError(f"component {self.name!r} has no {what}variable {name!r} (known: {known})")
        return var

    def names(self, causality: Causality) -> list[str]:
        """Names of the variables of one causality, in declaration order."""
        return [v.name for v in self.variables.values() if v.causality is causality]

    def output_dependencies(self, output: str) -> tuple[str, ...]:
        """Inputs the output depends on at the same instant (all inputs if undeclared)."""
        deps = self.variables[output].dependencies
        return tuple(self.names(Causality.INPUT)) if deps is None else deps


def check_parameter(slave: Slave, name: str, value: float | int) -> Variable:
    """The parameter variable ``name``, after checking that ``value`` is a finite number."""
    var = slave.variable(name, Causality.PARAMETER)
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigurationError(f"{slave.name}.{name} = {value!r} is not a finite number")
    if var.type == "Integer" and int(value) != value:
        raise ConfigurationError(f"{slave.name}.{name} = {value!r} must be an integer")
    return var


# ---------------------------------------------------------------------------------------
@functools.cache
def import_scipy_first() -> None:
    """Import in the host the parts of scipy our FMUs import when they load, before the first
    FMU is loaded.

    A pythonfmu FMU that is the first to import scipy in a process makes the process abort at
    exit in 5-40 % of runs (measured here); importing them in the host first avoided it in 100
    of 100 runs. Harmless for FMUs that do not use scipy. Done on the first FMU, not on import,
    so that commands which load no FMU (``--help``, ``reference``) do not pay for it. Our FMUs
    import scipy.linalg and scipy.special when they load; scipy.integrate, scipy.sparse and
    scipy.signal only in the step that needs them (fmus/physics/advection.py, LAZY_SCIPY), when
    scipy itself is long loaded.
    """
    import scipy.linalg  # noqa: F401
    import scipy.special  # noqa: F401


class FmuSlave(Slave):
    """An FMI 2.0 co-simulation FMU instantiated through FMPy's ``FMU2Slave``.

    FMU log messages go to the ``orchestrator.fmu`` logger (warnings shown); a call fails when
    its status is above fmi2Warning, and the SlaveError then carries the FMU's last error
    message (the reason it logged), not FMPy's generic status text.
    """

    def __init__(self, name: str, fmu: Path) -> None:
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave

        import_scipy_first()
        self.name = name
        self.fmu = Path(fmu)
        if not self.fmu.is_file():
            raise ConfigurationError(f"{self.fmu}: FMU file not found (component {name!r}; run 'orchestrator build')")
        try:
            md = read_model_description(str(self.fmu))
        except Exception as error:  # fmpy raises assorted errors for bad archives
            raise ConfigurationError(f"{self.fmu}: not a readable FMU ({error})") from None
        if md.coSimulation is None:
            raise ConfigurationError(f"{self.fmu}: the FMU has no co-simulation interface")
        if md.fmiVersion != "2.0":
            raise ConfigurationError(f"{self.fmu}: FMI {md.fmiVersion} is not supported (FMI 2.0 only)")
        self.model_description = md
        self.can_rollback = bool(md.coSimulation.canGetAndSetFMUstate)
        self.variables = _variables_of(md)
        self.last_error: str | None = None  #: the latest error-status message, the reason of a failure
        self._unzip = _extracted(self.fmu)
        self.instance_name = _register_instance(name, self._on_log)
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        try:
            self._call(lambda: self._fmu.instantiate(callbacks=_shared_callbacks(), loggingOn=True), "instantiate")
        except SlaveError:
            _HANDLERS.pop(self.instance_name, None)
            raise
        self._open = True
        # The per-step calls go straight to the binary's ctypes functions (argument types set
        # by FMPy) with value-reference and value buffers made once per set of variables:
        # FMPy's wrappers rebuild both and re-check the status on every call.
        dll = self._fmu.dll
        self._get_real, self._set_real, self._do_step = dll.fmi2GetReal, dll.fmi2SetReal, dll.fmi2DoStep
        self._buffers: dict[tuple[int, ...], tuple[Any, Any]] = {}
        self._buffers_by_id: dict[int, tuple[Sequence[int], tuple[Any, Any]]] = {}
        #: False promises the FMU no state before the current point will be restored
        #: (doStep's noSetFMUStatePriorToCurrentPoint); the execution sets it for iteration.
        self.may_roll_back = False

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

    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, float | int]) -> None:
        checked = [(check_parameter(self, n, v), v) for n, v in parameters.items()]
        f = self._fmu
        self._call(lambda: f.setupExperiment(startTime=start, stopTime=stop), "setupExperiment")
        self._call(f.enterInitializationMode, "enterInitializationMode")
        for var, value in checked:
            if var.type == "Integer":
                self._call(lambda: f.setInteger([var.vr], [int(value)]), f"set {var.name}")
            else:
                self._call(lambda: f.setReal([var.vr], [float(value)]), f"set {var.name}")
        self._call(f.exitInitializationMode, "exitInitializationMode")

    def _buffer(self, vrs: Sequence[int]) -> tuple[Any, Any]:
        # The master passes the same list objects every step: look them up by identity first
        # (the entry keeps the list alive, so its id cannot be reused), by content otherwise.
        entry = self._buffers_by_id.get(id(vrs))
        if entry is not None and entry[0] is vrs:
            return entry[1]
        key = tuple(vrs)
        pair = self._buffers.get(key)
        if pair is None:
            pair = self._buffers[key] = ((fmi2ValueReference * len(key))(*key), (fmi2Real * len(key))())
        if isinstance(vrs, list) and len(self._buffers_by_id) < 256:
            self._buffers_by_id[id(vrs)] = (vrs, pair)
        return pair

    def _raise(self, status: int, what: str) -> None:
        """The SlaveError of a call that returned above warning."""
        if status == 4:  # fmi2Fatal: FMI 2.0 allows no further call
            self._open = False
        label = ["ok", "warning", "discard", "error", "fatal", "pending"][status] if 0 <= status <= 5 else "?"
        raise SlaveError(self._failure(f"{what.split(' ')[0]} returned {label}", what))

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        return self._read(*self._buffer(vrs))

    def reader(self, vrs: Sequence[int]) -> Callable[[], list[float]]:
        return functools.partial(self._read, *self._buffer(list(vrs)))

    def _read(self, vr: Any, value: Any) -> list[float]:
        status = self._get_real(self._fmu.component, vr, len(vr), value)
        if status > 1:
            self._raise(status, "getReal")
        return value[:]

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        self._write(*self._buffer(vrs), values)

    def writer(self, vrs: Sequence[int]) -> Callable[[Sequence[float]], None]:
        return functools.partial(self._write, *self._buffer(list(vrs)))

    def _write(self, vr: Any, value: Any, values: Sequence[float]) -> None:
        value[:] = values
        status = self._set_real(self._fmu.component, vr, len(vr), value)
        if status > 1:
            self._raise(status, "setReal")

    def do_step(self, t: float, H: float) -> None:
        status = self._do_step(self._fmu.component, t, H, 0 if self.may_roll_back else 1)
        if status > 1:
            self._raise(status, f"doStep at t = {t!r}, H = {H!r}")

    def get_state(self) -> Any:
        return self._call(self._fmu.getFMUstate, "getFMUstate")

    def set_state(self, state: Any) -> None:
        self._call(lambda: self._fmu.setFMUstate(state), "setFMUstate")

    def free_state(self, state: Any) -> None:
        self._call(lambda: self._fmu.freeFMUstate(state), "freeFMUstate")

    def close(self) -> None:
        if getattr(self, "_open", False):
            self._open = False
            try:
                self._fmu.terminate()
            except Exception:  # a failed FMU may refuse terminate; freeing is what matters
                pass
            # fmi2FreeInstance without FMPy's freeLibrary: instances of one FMU share one loaded
            # binary for the process's life (and binaries of other FMUs may not be safe to unload).
            self._fmu.fmi2FreeInstance(self._fmu.component)
        _HANDLERS.pop(getattr(self, "instance_name", None), None)


#: FMU file (path, modification time) -> its extracted folder, kept for the process's life so
#: that every instance of one FMU shares one loaded binary (never unloaded; see close()).
_EXTRACTED: dict[tuple[str, float], str] = {}


def _extracted(fmu: Path) -> str:
    """The folder the FMU is unpacked in (unpacked once per process and FMU version)."""
    from fmpy import extract

    key = (str(fmu.resolve()), fmu.stat().st_mtime)
    if key not in _EXTRACTED:
        _EXTRACTED[key] = extract(str(fmu))
        atexit.register(shutil.rmtree, _EXTRACTED[key], ignore_errors=True)
    return _EXTRACTED[key]


def _variables_of(md: Any) -> dict[str, Variable]:
    causality = {"input": Causality.INPUT, "output": Causality.OUTPUT, "parameter": Causality.PARAMETER}
    deps: dict[str, tuple[str, ...] | None] = {}
    for unknown in md.outputs:
        deps[unknown.variable.name] = (None if unknown.dependencies is None
                                       else tuple(d.name for d in unknown.dependencies))
    result = {}
    for v in md.modelVariables:
        c = causality.get(v.causality, Causality.OTHER)
        start = None
        if v.start is not None:
            start = int(v.start) if v.type == "Integer" else float(v.start) if v.type == "Real" else None
        result[v.name] = Variable(v.name, v.valueReference, c, v.type,
                                  deps.get(v.name, None) if c is Causality.OUTPUT else (), start)
    return result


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


class MockSlave(Slave):
    """A pure-Python component for testing the master without FMUs.

    ``step(state, inputs, parameters, t, H) -> new state`` and
    ``outputs(state, inputs, parameters, t) -> {output: value}``; ``feedthrough`` maps each
    output to the inputs it reads at the same instant. Counts its steps and state restores.
    """

    def __init__(self, name: str, inputs: Mapping[str, float], outputs: Mapping[str, tuple[str, ...]],
                 state: Mapping[str, float], step: StepFunction, output: OutputFunction,
                 parameters: Mapping[str, float] | None = None) -> None:
        self.name = name
        names = list(inputs) + list(outputs) + list(parameters or {})
        self.variables = {}
        for vr, n in enumerate(names):
            if n in inputs:
                self.variables[n] = Variable(n, vr, Causality.INPUT, start=inputs[n])
            elif n in outputs:
                self.variables[n] = Variable(n, vr, Causality.OUTPUT, dependencies=tuple(outputs[n]))
            else:
                self.variables[n] = Variable(n, vr, Causality.PARAMETER, start=(parameters or {})[n])
        self._names = names
        self._values = {n: float(v) for n, v in inputs.items()}
        self._params = dict(parameters or {})
        self._state0 = dict(state)
        self._state = dict(state)
        self._step, self._output = step, output
        self.t = 0.0
        self.steps = 0
        self.restores = 0

    def initialize(self, start: float, stop: float | None, parameters: Mapping[str, float | int]) -> None:
        for n, v in parameters.items():
            check_parameter(self, n, v)
            self._params[n] = v
        self.t = start
        self._state = dict(self._state0)

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        outs = self._output(self._state, self._values, self._params, self.t)
        result = []
        for vr in vrs:
            n = self._names[vr]
            result.append(outs[n] if n in outs else self._values.get(n, self._params.get(n)))
        return result

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        for vr, v in zip(vrs, values):
            self._values[self._names[vr]] = float(v)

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
