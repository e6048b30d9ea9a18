"""Types2: an FMI 2.0 co-simulation FMU (pythonfmu) with Real, Integer, Boolean and String ports.

The model is ``types_model.py``'s; ``orchestrator`` tests build it into a temporary folder.
Never raises out of an FMI call (pythonfmu 0.7.0 frees the slave twice after an exception).
"""

from __future__ import annotations

from xml.etree.ElementTree import Element

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

import types_model as model

#: output -> the inputs it depends on at the same instant
DEPENDENCIES = {"x_out": (), "d_out": (), "r_out": ("r_in",), "i_out": ("i_in",), "b_out": ("b_in",),
                "s_out": ("s_in",), "r_echo": ("r_in",), "i_echo": ("i_in",), "b_echo": ("b_in",),
                "s_echo": ("s_in",)}


class Types2(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.rate, self.start_count, self.invert, self.label = 1.0, 0, False, "src"
        self.r_in, self.i_in, self.b_in, self.s_in = 0.0, 0, False, ""
        self.x, self.count = 0.0, 0
        fixed, local = Fmi2Variability.fixed, Fmi2Causality.local
        for kind, name in ((Real, "rate"), (Integer, "start_count"), (Boolean, "invert"), (String, "label")):
            self.register_variable(kind(name, causality=Fmi2Causality.parameter, variability=fixed))
        self.register_variable(Real("r_in", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for kind, name in ((Integer, "i_in"), (Boolean, "b_in"), (String, "s_in")):
            self.register_variable(kind(name, causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Real("x", causality=local, variability=Fmi2Variability.continuous))
        self.register_variable(Integer("count", causality=local, variability=Fmi2Variability.discrete))
        outputs = (
            (Real, "x_out", "continuous", lambda: self.x),
            (Real, "d_out", "discrete", lambda: model.d_out(self.count)),
            (Real, "r_out", "continuous", lambda: model.r_out(self.r_in, self.x)),
            (Integer, "i_out", "discrete", lambda: model.i_out(self.i_in, self.count)),
            (Boolean, "b_out", "discrete", lambda: model.b_out(self.b_in, self.count, self.invert)),
            (String, "s_out", "discrete", lambda: model.s_out(self.s_in, self.label, self.count)),
            (Real, "r_echo", "continuous", lambda: self.r_in),
            (Integer, "i_echo", "discrete", lambda: self.i_in),
            (Boolean, "b_echo", "discrete", lambda: self.b_in),
            (String, "s_echo", "discrete", lambda: self.s_in),
        )
        for kind, name, variability, getter in outputs:
            self.register_variable(kind(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability[variability], getter=getter))

    def exit_initialization_mode(self):
        self.count = self.start_count

    def do_step(self, current_time, step_size):
        self.x, self.count = model.step(self.x, self.count, self.rate, self.r_in, step_size)
        return True

    def to_xml(self, model_options=dict()) -> Element:
        """pythonfmu's description plus each output's true ``dependencies`` (it writes none)."""
        root = super().to_xml(model_options)
        index = {v.name: str(i + 1) for i, v in enumerate(self.vars.values())}
        model.add_dependencies(root.iter("Unknown"), "index", index, DEPENDENCIES)
        return root
