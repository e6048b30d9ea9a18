"""Field3: an FMI 3.0 co-simulation FMU (pythonfmu3) with a field as array outputs whose size is
a structural parameter, as the FMI 3.0 edition of our fluid has them, but with an exact field
any test can compute: the travelling wave u(x, t) = A sin(kappa x - omega t) on the grid
x_i = i L / (n - 1), i = 0 .. n - 1.

- ``n`` (UInt64, structural parameter, default 5): the grid's size, set in Configuration Mode;
- ``A``, ``kappa``, ``omega``, ``L`` (Float64 parameters);
- ``u`` and ``x`` (Float64 array outputs of dimension ``n``): the field and the grid at the
  communication point;
- ``q`` (Float64 input) and ``u_q`` (output, feedthrough of q): the wave read at q;
- ``stop_at`` (Float64 parameter, default -1): when >= 0, a step that reaches it asks to
  terminate the simulation (fmi3DoStep's terminateSimulation).

pythonfmu3 0.3.4 limits (docs/DEVELOPERS.md): nothing here raises (an exception leaving an FMI
call frees the slave twice), ``to_xml`` adds the ModelStructure dependencies it leaves out.
"""

from __future__ import annotations

import math
from xml.etree.ElementTree import Element

import numpy as np
from pythonfmu3 import Dimension, Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, UInt64
from pythonfmu3.fmi3slave import Fmi3StepResult

import types_model as model

#: output -> the inputs it depends on at the same instant
DEPENDENCIES = {"u": (), "x": (), "u_q": ("q",)}


class Field3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "cosim-pde-ode tests"
        self.time = 0.0
        self.n = 5
        self.A, self.kappa, self.omega, self.L = 0.5, 2.0, 1.0, 1.0
        self.q = 0.5
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        self.register_variable(UInt64("n", causality=C.structuralParameter, variability=V.fixed, start=5))
        size = [Dimension(valueReference=str(self.vars[len(self.vars) - 1].value_reference))]
        for name in ("A", "kappa", "omega", "L"):
            self.register_variable(Float64(name, causality=C.parameter, variability=V.fixed))
        self.register_variable(Float64("q", causality=C.input, variability=V.continuous))
        self.register_variable(Float64("u_q", causality=C.output, variability=V.continuous,
                                       getter=lambda: self.wave(self.q)))
        self.register_variable(Float64("u", causality=C.output, variability=V.continuous, dimensions=size,
                                       getter=lambda: [self.wave(x) for x in self.grid()]))
        self.register_variable(Float64("x", causality=C.output, variability=V.continuous, dimensions=size,
                                       getter=lambda: self.grid()))
        self.stop_at = -1.0
        self.register_variable(Float64("stop_at", causality=C.parameter, variability=V.fixed))

    def grid(self) -> list[float]:
        return [float(x) for x in np.linspace(0.0, self.L, int(self.n))]

    def wave(self, x: float) -> float:
        return self.A * math.sin(self.kappa * x - self.omega * self.time)

    def do_step(self, current_time, step_size):
        self.time = current_time + step_size
        return Fmi3StepResult(terminateSimulation=0 <= self.stop_at <= self.time)

    def to_xml(self, model_options=dict()) -> Element:
        """pythonfmu3's description plus each output's true ``dependencies`` (it writes none)."""
        root = super().to_xml(model_options)
        vr = {v.name: str(v.value_reference) for v in self.vars.values()}
        model.add_dependencies(root.iter("Output"), "valueReference", vr, DEPENDENCIES)
        return root
