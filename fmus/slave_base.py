"""FMI plumbing shared by the project's three pythonfmu slaves (no physics here).

What pythonfmu 0.7.0 leaves out and every one of our FMUs needs (design.md section 3):

- the real output dependencies in ModelStructure (pythonfmu writes none, which FMI 2.0 reads as
  "depends on every input");
- numpy arrays and plain attributes in the saved FMU state (pythonfmu saves registered
  variables only);
- model errors reported as an error-status log message naming the variable and the value and
  a refused step (fmi2Discard) or a NaN output, never as a Python exception (see below).

Inside an FMU this module travels as ``<fmu module>_support.slave_base``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, ClassVar
from xml.etree.ElementTree import Element

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.variables import Integer, Real

from .physics.errors import ModelError


#: What ``_guarded`` returns when the action failed.
_FAILED = object()


class ProjectSlave(Fmi2Slave):
    """Base of our slaves: declare variables, dependencies and state; implement the hooks.

    Subclasses set ``output_dependencies`` (output name -> names of the inputs it depends on at
    the same instant), ``saved_attributes`` (attributes saved in the FMU state besides the
    registered variables; numpy arrays are saved as lists), and implement ``build_model`` (check
    the parameters, raising ModelError on a bad one, and build what the steps use),
    ``initial_state`` and ``step``.
    """

    output_dependencies: ClassVar[dict[str, tuple[str, ...]]] = {}
    saved_attributes: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.time = 0.0
        self.initialised = False
        self.broken = False

    # -- declaring variables -------------------------------------------------------------
    def parameter(self, name: str, value: float | int, description: str) -> None:
        """Register a fixed parameter with its default as attribute ``name`` (int -> Integer)."""
        setattr(self, name, value)
        kind = Integer if isinstance(value, int) else Real
        self.register_variable(kind(name, causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, description=description))

    def input(self, name: str, value: float, description: str) -> None:
        """Register a continuous Real input with start value ``value``."""
        setattr(self, name, value)
        self.register_variable(Real(name, causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous, description=description))

    def output(self, name: str, compute: Callable[[], float], description: str) -> None:
        """Register a continuous Real output computed by ``compute`` whenever it is read.

        A failure to compute it, or a broken instance, reads as NaN (see ``output_value``).
        """
        self.register_variable(Real(name, causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    initial=Fmi2Initial.exact, getter=lambda: self.output_value(compute),
                                    description=description))

    # -- model description ---------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:
        """pythonfmu's description plus the true ``dependencies`` of every output."""
        root = super().to_xml(model_options)
        index = {v.name: i + 1 for i, v in enumerate(self.vars.values())}
        name_of = {str(i): name for name, i in index.items()}
        for unknown in root.iter("Unknown"):
            output = name_of[unknown.get("index")]
            deps = self.output_dependencies.get(output, ())
            unknown.set("dependencies", " ".join(str(index[d]) for d in deps))
            if deps:
                unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
        return root

    # -- lifecycle -----------------------------------------------------------------------
    # No Python exception may leave an FMI call: pythonfmu 0.7.0 turns one into fmi2Fatal and,
    # while doing so, releases the slave's Python objects a second time when the instance is
    # freed, which corrupts the host's heap (measured: a segfault within 30 such calls).
    # So a failure is an error-status log message plus a refused step (fmi2Discard) or a NaN
    # output; a failed initialisation leaves the instance ``broken`` and every step refused.

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self.time = float(start_time)

    def exit_initialization_mode(self) -> None:
        if self._guarded(self.build_model) is not _FAILED:
            self.initial_state()
            self.initialised = True
        else:
            self.broken = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        return self._guarded(lambda: self._checked_step(current_time, step_size)) is not _FAILED

    def _checked_step(self, current_time: float, step_size: float) -> None:
        if self.broken:
            raise ModelError("initialisation failed (see the error above); refusing to step")
        if not self.initialised:
            raise ModelError("doStep called before initialisation")
        if not (step_size > 0 and math.isfinite(step_size)):
            raise ModelError(f"step size = {step_size!r} must be a finite number > 0")
        self.step(float(current_time), float(step_size))
        self.time = float(current_time) + float(step_size)

    def _guarded(self, action: Callable[[], Any]) -> Any:
        """``action()``, or ``_FAILED`` after logging its error (fmi2Error status) instead of raising."""
        try:
            return action()
        except ModelError as error:
            self.log(f"{self.instance_name}: {error}", Fmi2Status.error)
        except Exception as error:  # a bug: still never let it reach pythonfmu (see above)
            self.log(f"{self.instance_name}: internal error: {type(error).__name__}: {error}", Fmi2Status.error)
        return _FAILED

    def output_value(self, compute: Callable[[], float]) -> float:
        """An output's value; NaN if the instance is broken, or after logging why it failed."""
        if self.broken:
            return math.nan
        value = self._guarded(compute)
        return math.nan if value is _FAILED else float(value)

    def build_model(self) -> None:
        """Check the parameters (ModelError names a bad one) and build the step's machinery."""
        raise NotImplementedError

    def initial_state(self) -> None:
        """Set the state at the start time."""
        raise NotImplementedError

    def step(self, t: float, H: float) -> None:
        """Advance the model from t to t + H with the inputs held constant."""
        raise NotImplementedError

    def warn(self, message: str) -> None:
        """Log a warning the importer shows (fmi2Warning)."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.warning)

    # -- FMU state -----------------------------------------------------------------------
    def _get_fmu_state(self) -> dict[str, Any]:
        state = self._guarded(self._state_dict)
        return {} if state is _FAILED else state

    def _state_dict(self) -> dict[str, Any]:
        # registered variables except outputs, which are computed from the rest: reading them
        # here (as pythonfmu's own _get_fmu_state does) could log an error or a warning
        state = {v.name: v.getter() for v in self.vars.values() if v.causality != Fmi2Causality.output}
        state["__time"] = self.time
        state["__initialised"] = self.initialised
        for name in self.saved_attributes:
            value = getattr(self, name)
            state["__" + name] = value.tolist() if isinstance(value, np.ndarray) else value
        return state

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self._guarded(lambda: self._restore(state))

    def _restore(self, state: dict[str, Any]) -> None:
        if not state:
            raise ModelError("cannot restore an empty FMU state (its capture failed)")
        state = dict(state)
        self.time = state.pop("__time")
        self.initialised = state.pop("__initialised")
        for name in self.saved_attributes:
            value = state.pop("__" + name)
            current = getattr(self, name)
            setattr(self, name, np.asarray(value, dtype=float) if isinstance(current, np.ndarray) else value)
        outputs = {v.name for v in self.vars.values() if v.causality == Fmi2Causality.output}
        super()._set_fmu_state({k: v for k, v in state.items() if k not in outputs})
        if self.initialised:  # a state restored into a fresh instance needs the machinery too
            self.build_model()
