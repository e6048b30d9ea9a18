"""Test helper: drive one of the project's FMI 3.0 FMUs through FMPy's ``FMU3Slave``.

``Fmu3`` offers what ``fmi_helpers.Fmu`` offers for FMI 2.0 (the same method names, so a test
written for one drives the other) plus Configuration Mode, arrays and output derivatives.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave

from .fmi_helpers import LogRecord


class Fmu3:
    """One instance of an FMI 3.0 FMU through FMPy's ``FMU3Slave``, with a recording logger."""

    def __init__(self, path: Path, instance_name: str = "instance") -> None:
        self.logs: list[LogRecord] = []
        self.unzip_dir = Path(tempfile.mkdtemp(prefix=f"fmu3_{Path(path).stem}_"))
        extract(str(path), str(self.unzip_dir))
        self.description = read_model_description(str(self.unzip_dir))
        self.variables = {v.name: v for v in self.description.modelVariables}

        def logger(_env: object, status: int, category: bytes | None, message: bytes | None) -> None:
            self.logs.append(LogRecord(int(status), (category or b"").decode(), (message or b"").decode()))

        self.slave = FMU3Slave(guid=self.description.guid, unzipDirectory=str(self.unzip_dir),
                               modelIdentifier=self.description.coSimulation.modelIdentifier,
                               instanceName=instance_name)
        self.slave.instantiate(loggingOn=True, logMessage=logger)
        self._freed = False

    def configure(self, **structural: int) -> None:
        """Set structural parameters in Configuration Mode."""
        self.slave.enterConfigurationMode()
        for name, value in structural.items():
            self.slave.setUInt64([self.vr(name)], [value])
        self.slave.exitConfigurationMode()

    def initialise(self, parameters: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """The structural parameters among ``parameters`` in Configuration Mode, then the others
        in Initialization Mode."""
        parameters = dict(parameters or {})
        structural = {k: int(parameters.pop(k)) for k in list(parameters)
                      if self.variables[k].causality == "structuralParameter"}
        if structural:
            self.configure(**structural)
        self.slave.enterInitializationMode(startTime=start_time)
        for name, value in parameters.items():
            self.set(name, value)
        self.slave.exitInitializationMode()

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def set(self, name: str, value: float) -> None:
        kind = self.variables[name].type
        if kind == "Int32":
            self.slave.setInt32([self.vr(name)], [int(value)])
        else:
            assert kind == "Float64", (name, kind)
            self.slave.setFloat64([self.vr(name)], [float(value)])

    def get(self, name: str) -> float:
        return self.slave.getFloat64([self.vr(name)])[0]

    def array(self, name: str, size: int) -> list[float]:
        return self.slave.getFloat64([self.vr(name)], nValues=size)

    def n(self) -> int:
        return self.slave.getUInt64([self.vr("n")])[0]

    def derivatives(self, pairs: list[tuple[str, int]]) -> list[float]:
        return self.slave.getOutputDerivatives([self.vr(name) for name, _ in pairs], [order for _, order in pairs])

    def do_step(self, t: float, h: float) -> None:
        self.slave.doStep(t, h)

    def messages(self, status: int) -> list[str]:
        return [r.message for r in self.logs if r.status == status]

    def free(self) -> None:
        if not self._freed:
            self._freed = True
            self.slave.freeInstance()
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
