"""Types3: an FMI 3.0 co-simulation FMU (pythonfmu3) with Float64, Int32, Int64, UInt64, Boolean,
String and Float64-array ports: ``types_model.py``'s model (as Types2) plus 64-bit integer and array
feedthrough (``l_out = l_in + count``, ``u_out = u_in + count``, ``a_out = a_in + x``, echoes).
With the parameter ``stop_at`` >= 0, a step that reaches it asks to terminate the simulation
(pythonfmu3 0.3.4 passes terminateSimulation on, not eventHandlingNeeded).

Works around four limits of pythonfmu3 0.3.4: its default array setter calls
``np.reshape(newshape=...)``, which numpy >= 2.4 refuses (each array gets its own setter here);
it writes no ModelStructure dependencies and canHandleVariableCommunicationStepSize="false"
(``to_xml`` adds the first and sets the second true); a Python exception leaving an FMI call
frees the slave twice (nothing here raises).
"""

from __future__ import annotations

from xml.etree.ElementTree import Element

import numpy as np
from pythonfmu3 import Boolean, Dimension, Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32, Int64, String
from pythonfmu3 import UInt64
from pythonfmu3.fmi3slave import Fmi3StepResult

import types_model as model

SIZE = 3  #: elements of each array port

#: output -> the inputs it depends on at the same instant
DEPENDENCIES = {"x_out": (), "d_out": (), "r_out": ("r_in",), "i_out": ("i_in",), "b_out": ("b_in",),
                "s_out": ("s_in",), "l_out": ("l_in",), "u_out": ("u_in",), "a_out": ("a_in",),
                "r_echo": ("r_in",), "i_echo": ("i_in",), "b_echo": ("b_in",), "s_echo": ("s_in",),
                "l_echo": ("l_in",), "u_echo": ("u_in",), "a_echo": ("a_in",)}


class Types3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.rate, self.start_count, self.invert, self.label = 1.0, 0, False, "src"
        self.r_in, self.i_in, self.b_in, self.s_in = 0.0, 0, False, ""
        self.l_in, self.u_in, self.a_in = model.L_START, model.U_START, np.array(model.A_START)
        self.stop_at = -1.0
        self.x, self.count = 0.0, 0
        C, V = Fmi3Causality, Fmi3Variability
        self.register_variable(Float64("time", causality=C.independent, variability=V.continuous))
        for kind, name in ((Float64, "rate"), (Int32, "start_count"), (Boolean, "invert"), (String, "label")):
            self.register_variable(kind(name, causality=C.parameter, variability=V.fixed))
        self.register_variable(Float64("r_in", causality=C.input, variability=V.continuous))
        self.register_variable(Float64("stop_at", causality=C.parameter, variability=V.fixed))
        for kind, name in ((Int32, "i_in"), (Boolean, "b_in"), (String, "s_in"), (Int64, "l_in"), (UInt64, "u_in")):
            self.register_variable(kind(name, causality=C.input, variability=V.discrete))
        self.register_variable(Float64("a_in", causality=C.input, variability=V.continuous,
                                       dimensions=[Dimension(start=str(SIZE))], setter=self._set_a_in))
        self.register_variable(Float64("x", causality=C.local, variability=V.continuous))
        self.register_variable(Int32("count", causality=C.local, variability=V.discrete))
        outputs = (
            (Float64, "x_out", V.continuous, lambda: self.x),
            (Float64, "d_out", V.discrete, lambda: model.d_out(self.count)),
            (Float64, "r_out", V.continuous, lambda: model.r_out(self.r_in, self.x)),
            (Int32, "i_out", V.discrete, lambda: model.i_out(self.i_in, self.count)),
            (Boolean, "b_out", V.discrete, lambda: model.b_out(self.b_in, self.count, self.invert)),
            (String, "s_out", V.discrete, lambda: model.s_out(self.s_in, self.label, self.count)),
            (Int64, "l_out", V.discrete, lambda: self.l_in + self.count),
            (UInt64, "u_out", V.discrete, lambda: self.u_in + self.count),
            (Float64, "r_echo", V.continuous, lambda: self.r_in),
            (Int32, "i_echo", V.discrete, lambda: self.i_in),
            (Boolean, "b_echo", V.discrete, lambda: self.b_in),
            (String, "s_echo", V.discrete, lambda: self.s_in),
            (Int64, "l_echo", V.discrete, lambda: self.l_in),
            (UInt64, "u_echo", V.discrete, lambda: self.u_in),
        )
        for kind, name, variability, getter in outputs:
            self.register_variable(kind(name, causality=C.output, variability=variability, getter=getter))
        for name, getter in (("a_out", lambda: (self.a_in + self.x).tolist()), ("a_echo", lambda: self.a_in.tolist())):
            self.register_variable(Float64(name, causality=C.output, variability=V.continuous, getter=getter,
                                           dimensions=[Dimension(start=str(SIZE))]))

    def _set_a_in(self, values):
        self.a_in = np.array(values, dtype=float).reshape(SIZE)

    def exit_initialization_mode(self):
        self.count = self.start_count

    def do_step(self, current_time, step_size):
        self.x, self.count = model.step(self.x, self.count, self.rate, self.r_in, step_size)
        return Fmi3StepResult(terminateSimulation=0 <= self.stop_at <= current_time + step_size)

    def to_xml(self, model_options=dict()) -> Element:
        """pythonfmu3's description plus each output's true ``dependencies`` (it writes none)."""
        root = super().to_xml(model_options)
        vr = {v.name: str(v.value_reference) for v in self.vars.values()}
        model.add_dependencies(root.iter("Output"), "valueReference", vr, DEPENDENCIES)
        root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", "true")  # its step takes any H
        return root
