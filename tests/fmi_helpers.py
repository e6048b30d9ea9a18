"""Test helper: drive one of the project's FMUs through fmpy's low-level ``FMU2Slave``.

``Fmu`` extracts an FMU, instantiates it with logging on and its own logger callback that
records every message (status, category, text), and offers name-based get/set plus the
lifecycle calls the tests need. No master logic here: the tests call ``do_step`` themselves;
the FMI functions not wrapped here are called on ``Fmu.slave`` directly.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.model_description import ModelDescription

#: FMI 2.0 status codes (fmi2OK .. fmi2Fatal) by value, for readable assertions.
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class LogRecord:
    """One message the FMU sent to the logger callback."""

    status: int
    category: str
    message: str


class Fmu:
    """One instance of an FMU, loaded through fmpy's ``FMU2Slave`` with a recording logger."""

    def __init__(self, path: Path, instance_name: str = "instance") -> None:
        self.path = Path(path)
        self.instance_name = instance_name
        self.logs: list[LogRecord] = []
        self._freed = False
        self.unzip_dir = Path(tempfile.mkdtemp(prefix=f"fmu_{self.path.stem}_"))
        extract(str(self.path), str(self.unzip_dir))
        self.description: ModelDescription = read_model_description(str(self.unzip_dir))
        self.variables = {v.name: v for v in self.description.modelVariables}

        def logger(_env: int | None, _instance: bytes | None, status: int, category: bytes | None,
                   message: bytes | None) -> None:
            self.logs.append(LogRecord(int(status), _text(category), _text(message)))

        # Our own callbacks, WITHOUT fmpy.logging.addLoggerProxy: that native proxy keeps one
        # Python logger per process (a C static, the last one registered), so with it every
        # instance's messages would reach whichever logger was registered last (measured: two
        # instances, all messages in the second one's list), and any other code in the
        # process calling it (the orchestrator does) would steal them. The proxy only exists
        # to expand printf arguments; pythonfmu passes each message as the whole format
        # string, without arguments, so the plain ctypes callback receives it intact.
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave = FMU2Slave(
            guid=self.description.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.description.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)

    # -- lifecycle -------------------------------------------------------------------------
    def initialise(self, parameters: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """setupExperiment, set the parameters in initialisation mode, exitInitializationMode."""
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.slave.exitInitializationMode()

    @property
    def fatal(self) -> bool:
        """True once the FMU logged a status-fatal message (what precedes fmi2Fatal)."""
        return any(r.status == FATAL for r in self.logs)

    def free(self) -> None:
        """freeInstance (also unloads the library) and remove the extracted files; idempotent.

        After fmi2Fatal the instance is abandoned instead (left allocated, never called
        again): FMI 2.0 allows no further call on any instance after fmi2Fatal. (The project's
        binary never returns it; the rule matters for other binaries, such as pythonfmu's,
        whose fatal path already released the slave's objects.)
        """
        if self._freed:
            return
        self._freed = True
        if not self.fatal:
            self.slave.freeInstance()
        shutil.rmtree(self.unzip_dir, ignore_errors=True)

    def __enter__(self) -> Fmu:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.free()

    # -- variables -------------------------------------------------------------------------
    def vr(self, name: str) -> int:
        """Value reference of the variable called ``name``."""
        return self.variables[name].valueReference

    def set(self, name: str, value: float) -> None:
        """Set a Real or Integer variable by name."""
        variable = self.variables[name]
        if variable.type == "Integer":
            self.slave.setInteger([variable.valueReference], [int(value)])
        else:
            self.slave.setReal([variable.valueReference], [float(value)])

    def get(self, name: str) -> float:
        """Read one Real variable by name."""
        return self.slave.getReal([self.vr(name)])[0]

    def do_step(self, t: float, H: float) -> None:
        """fmi2DoStep from t over H (raises FMICallException on a status other than OK/warning)."""
        self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=H)

    def messages(self, status: int) -> list[str]:
        """Texts of the recorded log messages of the given status."""
        return [r.message for r in self.logs if r.status == status]


def failed_initialisation(fmu: Fmu, parameters: dict[str, float]) -> list[str]:
    """The error messages of an initialisation with bad ``parameters``, after checking what the
    project's binary promises: fmi2ExitInitializationMode returns fmi2Error, and a step after
    it is refused with fmi2Error naming the failed initialisation (never fmi2Fatal)."""
    from fmpy.fmi1 import FMICallException

    try:
        fmu.initialise(parameters)
    except FMICallException as error:
        assert (error.function, error.status) == ("fmi2ExitInitializationMode", ERROR), error
    else:
        raise AssertionError(f"{parameters} initialised")
    messages = fmu.messages(ERROR)
    try:
        fmu.do_step(0.0, 0.1)
    except FMICallException as error:
        assert (error.function, error.status) == ("fmi2DoStep", ERROR), error
    else:
        raise AssertionError("a step after a failed initialisation was accepted")
    assert "the initialisation failed" in fmu.messages(ERROR)[-1] and not fmu.fatal, fmu.logs
    return messages


def fmu_nodes(fmu: Fmu, n: int, L: float) -> np.ndarray:
    """The FMU's state nodes 1..n-1, read as u_q at the nodes (q is set back afterwards)."""
    q = fmu.get("q")
    dx = L / (n - 1)
    values = []
    for i in range(1, n):
        fmu.set("q", i * dx)
        values.append(fmu.get("u_q"))
    fmu.set("q", q)
    return np.array(values)


def _text(value: bytes | None) -> str:
    return value.decode("utf-8", "replace") if value else ""
