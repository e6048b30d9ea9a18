"""Native3: a small FMI 3.0 co-simulation FMU (pythonfmu3) for testing the project's FMI 3.0
binary (native/fmi3) on its own, with every behaviour the binary maps:

- the state x follows ``decay.py`` (x' = -k x + u); ``get_output_derivatives`` gives x' and x'';
- ``n`` is a structural parameter (UInt64, changeable in Configuration Mode): the input array
  ``w`` and the output array ``a`` (a_i = (i + 1) x + w_i) have n elements;
- a bad parameter (k not finite or <= 0) raises from ``exit_initialization_mode`` naming it;
- a step with a NaN or +inf u is refused (one error-status message, Fmi3StepResult of status
  discard), the state unchanged; u = -inf gives a result of status error; a step longer than
  1 s logs a warning; the output ``r`` = 1/u raises ZeroDivisionError at u = 0;
- exit_initialization_mode logs one status-OK message ("initialised with n = ...");
- Int32, Int64, UInt64, Boolean and String inputs, each with an output derived from it.

Works around pythonfmu3 0.3.4: the array setter is our own (its default calls np.reshape with
``newshape``, which numpy >= 2.4 refuses), and the FMU state is our own dict (its default calls
every getter, ``r`` included).
"""

from __future__ import annotations

import math

import decay
import numpy as np
from pythonfmu3 import Boolean, Dimension, Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32, Int64, String
from pythonfmu3 import UInt64
from pythonfmu3.enums import Fmi3Initial, Fmi3Status
from pythonfmu3.fmi3slave import Fmi3StepResult

#: The FMU state: these attributes, as plain Python values.
STATE = ("n", "k", "u", "x", "w", "i32_in", "i64_in", "u64_in", "b_in", "s_in")


class Native3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n, self.k, self.u, self.x = 3, 1.0, 0.5, 1.0
        self.w = np.zeros(self.n)
        self.i32_in, self.i64_in, self.u64_in, self.b_in, self.s_in = 0, 0, 0, False, ""
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(UInt64("n", causality=C.structuralParameter, variability=V.fixed,
                                      initial=Fmi3Initial.exact, setter=self._set_n))
        size = [Dimension(valueReference=str(self.vars_by_name("n")))]
        self.register_variable(Float64("k", causality=C.parameter, variability=V.fixed))
        self.register_variable(Float64("u", causality=C.input, variability=V.continuous))
        self.register_variable(Float64("w", causality=C.input, variability=V.continuous, dimensions=size,
                                       getter=lambda: self.w.tolist(), setter=self._set_w))
        self.register_variable(Float64("x", causality=C.output, variability=V.continuous))
        self.register_variable(Float64("a", causality=C.output, variability=V.continuous, dimensions=size,
                                       getter=lambda: (np.arange(1, self.n + 1) * self.x + self.w).tolist()))
        self.register_variable(Float64("r", causality=C.output, variability=V.continuous, getter=lambda: 1.0 / self.u))
        inputs = ((Int32, "i32_in", lambda: self.i32_in + 1), (Int64, "i64_in", lambda: self.i64_in + 1),
                  (UInt64, "u64_in", lambda: self.u64_in + 1), (Boolean, "b_in", lambda: not self.b_in),
                  (String, "s_in", lambda: self.s_in + "!"))
        for kind, name, output in inputs:
            self.register_variable(kind(name, causality=C.input, variability=V.discrete))
            self.register_variable(kind(name.replace("_in", "_out"), causality=C.output, variability=V.discrete,
                                        getter=output))

    def vars_by_name(self, name: str) -> int:
        """The value reference of the variable ``name``."""
        return next(vr for vr, v in self.vars.items() if v.name == name)

    def _set_n(self, value):
        self.n = int(value)

    def _set_w(self, values):
        self.w = np.array(values, dtype=float).reshape(self.n)

    def exit_configuration_mode(self):
        if self.n < 1:
            raise decay.ModelError(f"n = {self.n} must be >= 1")
        if self.w.size != self.n:
            self.w = np.zeros(self.n)

    def exit_initialization_mode(self):
        decay.check_rate(self.k)
        self.log(f"{self.instance_name}: initialised with n = {self.n}")

    def do_step(self, current_time, step_size):
        if self.u == -math.inf:
            return Fmi3StepResult(status=Fmi3Status.error)
        if not math.isfinite(self.u):
            self.log(f"{self.instance_name}: ModelError: u = {self.u} is not a finite number", Fmi3Status.error)
            return Fmi3StepResult(status=Fmi3Status.discard)
        if step_size > 1.0:
            self.log(f"{self.instance_name}: a step of {step_size} s is long for this model", Fmi3Status.warning)
        self.x = decay.step(self.x, self.u, self.k, step_size)
        return Fmi3StepResult()

    def get_output_derivatives(self, vrs, orders):
        return decay.output_derivatives(vrs, orders, self.vars_by_name("x"), self.x, self.u, self.k)

    def _get_fmu_state(self):
        return {name: (self.w.tolist() if name == "w" else getattr(self, name)) for name in STATE}

    def _set_fmu_state(self, state):
        for name, value in state.items():
            setattr(self, name, np.array(value, dtype=float) if name == "w" else value)
