"""Native2: a small FMI 2.0 co-simulation FMU (pythonfmu) with output derivatives, for testing
fmi2GetRealOutputDerivatives of the project's FMI 2.0 binary: the state x of ``decay.py``
(x' = -k x + u), its derivatives of order 1 and 2 from ``get_output_derivatives``."""

from __future__ import annotations

import decay
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Native2(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k, self.u, self.x = 1.0, 0.5, 1.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        decay.check_rate(self.k)

    def do_step(self, current_time, step_size):
        self.x = decay.step(self.x, self.u, self.k, step_size)
        return True

    def get_output_derivatives(self, vrs, orders):
        x_vr = next(vr for vr, v in self.vars.items() if v.name == "x")
        return decay.output_derivatives(vrs, orders, x_vr, self.x, self.u, self.k)
