"""Master algorithms: one macro step each, from communication point t0 to t1 = t0 + H.

Every algorithm ends its step with the exchange at t1 and returns the outputs read there.
FMI 2.0 FMUs hold the inputs constant over a step, so each input set is the step average of a
polynomial (``extrapolation``); an input that has ``_der1``/``_der2`` inputs beside it (our
FMUs) gets the polynomial itself instead, as value and derivatives at the step's start
(``InputPolynomial``), which lifts the order cap of 2. Only the continuous Real connections
(the interface's signals) are extrapolated; held connections (discrete Reals, every other type)
keep the value the exchange at the step's start set, in every scheme below:

- Jacobi: every component steps with inputs from the order-k extrapolation of the past.
- Gauss-Seidel: components step one after another in the given order; an input whose source
  already reached t1 uses the polynomial through the past points and that new end value
  (order 0: the end value itself), others the extrapolation. Before reading a stepped
  component's feedthrough outputs, its inputs are set to the end values known or predicted.
- Iteration (on top of either): save every state, step, exchange at t1, and while the end
  values changed by more than the tolerance restore the states and step again with inputs
  from the polynomial of degree max(k, 1) through the past points and the latest end values.
  The fixed point is an implicit scheme: for k <= 1 the trapezoidal coupling (inputs = step
  averages of the linear interpolant between t0 and t1), of order 2.

Output derivatives (``--derivatives``, ``extrapolation.Derivatives``): a signal whose FMU gives
its time derivatives is extrapolated by its Taylor polynomial at t0 (``extrapolation.Predictor``)
in every scheme above; Gauss-Seidel's and the iteration's polynomials through the end value
start from its value and slope at t0. The derivatives are read after the exchange of each
communication point the run keeps (``Coupling.record``): after an iterated step, those of the
iterate the step ends with; after an adaptive step, those of the accepted try.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Sequence

import numpy as np

from ..errors import ConfigurationError, SlaveError
from .exchange import Exchange, InputPolynomial, Interface, LinkGroup, OutputDerivatives
from .extrapolation import MAX_ORDER, Derivatives, Polynomial, Predictor


class Algorithm(Enum):
    """Coupling scheme of the macro step."""

    JACOBI = "jacobi"
    GAUSS_SEIDEL = "gauss-seidel"


@dataclass(frozen=True)
class Iteration:
    """Fixed-point iteration of each macro step with rollback."""

    tolerance: float
    max_iterations: int = 20

    def __post_init__(self) -> None:
        if not (self.tolerance > 0 and np.isfinite(self.tolerance)):
            raise ConfigurationError(f"--tolerance = {self.tolerance!r} must be a finite number > 0")
        if self.max_iterations < 1:
            raise ConfigurationError(f"--max-iterations = {self.max_iterations!r} must be >= 1")


@dataclass
class StepStats:
    """What the algorithm did so far: doSteps, iterations, rollbacks."""

    do_steps: int = 0
    iterations: list[int] = field(default_factory=list)
    not_converged: int = 0
    max_change: float = 0.0  #: largest end-value change left at the end of a step

class Coupling:
    """The algorithm's working set: slaves, interface, exchange and the signals' predictor
    (their history and, with ``derivatives``, their FMUs' output derivatives)."""

    def __init__(self, interface: Interface, exchange: Exchange, extrapolation: int,
                 polynomial: InputPolynomial = InputPolynomial.AUTO,
                 derivatives: Derivatives = Derivatives.HISTORY) -> None:
        if extrapolation not in range(MAX_ORDER + 1):
            raise ConfigurationError(f"--extrapolation = {extrapolation!r} must be 0, 1 or 2")
        lacking = interface.inputs_without_polynomial()
        if polynomial is InputPolynomial.ON and lacking:
            raise ConfigurationError(f"--input-polynomial on: {', '.join(lacking)} has no _der1/_der2 inputs "
                                     "for an in-step polynomial (use auto or off)")
        self.interface = interface
        self.exchange = exchange
        self.order = extrapolation
        #: polynomials are set where some input accepts them (and they are not switched off)
        self.polynomial = polynomial is not InputPolynomial.OFF and len(lacking) < len(interface.links)
        self.predictor = Predictor(len(interface.signals), extrapolation)
        #: the signals' output derivatives read at each communication point (``--derivatives``)
        self.derivatives = OutputDerivatives(interface, interface.signals, derivatives, extrapolation)
        self.all_links = interface.link_groups()
        self._signal_columns: list[int] = interface.signal_columns.tolist()
        self._do_steps = [s.do_step for s in interface.slaves]
        self.stats = StepStats()
        #: the fixed macro step, if there is one (set by the execution)
        self.nominal_step: float | None = None

    def set_step_inputs(self, polynomial: Polynomial, groups: Sequence[LinkGroup],
                        replace: tuple[np.ndarray, Polynomial] | None = None) -> None:
        """Set the inputs of a step from its polynomial: the step average, or the polynomial
        itself where the input accepts one. ``replace = (mask, other)`` takes the signals in
        ``mask`` from ``other`` instead (Gauss-Seidel's newly known end values)."""
        average = polynomial.average()
        taylor = polynomial.taylor() if self.polynomial else None
        if replace is not None and replace[0].any():
            mask, other = replace
            average = np.where(mask, other.average(), average)
            if taylor is not None:
                taylor = np.where(mask[None, :], other.taylor(), taylor)
        self.interface.set_inputs(average, groups, taylor)

    def record(self, t: float, outputs: Sequence[Any]) -> None:
        """Remember the signal values of the outputs exchanged at communication point t (an
        array or ``Exchange.values``' list; and read the signals' output derivatives there, if
        they are used)."""
        self.predictor.push(t, [outputs[k] for k in self._signal_columns], self.derivatives.read())

    def signal_values(self, outputs: np.ndarray) -> np.ndarray:
        """The signals' values among the outputs of an exchange, as floats."""
        return np.asarray(outputs[self.interface.signal_columns], dtype=float)

    def step_size(self, t0: float, t1: float) -> float:
        """The H the FMUs get for the step from t0 to t1.

        With a fixed step it is the nominal H, not t1 - t0 (which differs from it in the last
        bits from step to step): FMUs that cache per step size (ours) then build their
        propagators once.
        """
        H = t1 - t0
        if self.nominal_step is not None and abs(H - self.nominal_step) <= 1e-9 * self.nominal_step:
            return self.nominal_step
        return H

    def step_slave(self, i: int, t0: float, t1: float) -> None:
        """doStep one slave from t0 to t1, counting it."""
        self.interface.slaves[i].do_step(t0, self.step_size(t0, t1))
        self.stats.do_steps += 1

    def step_all(self, t0: float, t1: float) -> None:
        """doStep every slave from t0 to t1 (in system order), counting them."""
        H = self.step_size(t0, t1)
        for do_step in self._do_steps:
            do_step(t0, H)
        self.stats.do_steps += len(self._do_steps)


class MacroStep:
    """Base: one macro step of a coupling scheme (subclasses: Jacobi, GaussSeidel)."""

    def __init__(self, coupling: Coupling) -> None:
        self.c = coupling

    @property
    def uses_history(self) -> bool:
        """Whether the step extrapolates the signals from the communication points recorded
        before it (``Coupling.record``)."""
        return True

    def advance(self, t0: float, t1: float) -> None:
        """Step every slave from t0 to t1 (without the final exchange)."""
        raise NotImplementedError

    def step(self, t0: float, t1: float) -> np.ndarray:
        """Step and exchange at t1; return the outputs there."""
        self.advance(t0, t1)
        return self.c.exchange.run()

    def step_values(self, t0: float, t1: float) -> list[Any]:
        """As ``step``, the outputs as read (``Exchange.values``: a list, no array built)."""
        self.advance(t0, t1)
        return self.c.exchange.values()


class Jacobi(MacroStep):
    """All slaves step in parallel on extrapolated inputs."""

    @property
    def uses_history(self) -> bool:
        # The hold (order 0) needs none: the exchange at t0 (or the state restored to just
        # after it) has set every connected input to exactly the newest values; derivative
        # inputs stay 0.
        return self.c.order > 0

    def advance(self, t0: float, t1: float) -> None:
        c = self.c
        if c.order:
            c.set_step_inputs(c.predictor.extrapolation(t0, t1), c.all_links)
        c.step_all(t0, t1)


class GaussSeidel(MacroStep):
    """Slaves step one after another; later ones use the new values of earlier ones."""

    def __init__(self, coupling: Coupling, order: Sequence[int]) -> None:
        super().__init__(coupling)
        itf = coupling.interface
        self.order = list(order)
        self.groups = [itf.link_groups(slaves=[i]) for i in range(len(itf.slaves))]
        produced = itf.signal_slaves()
        self.own_signals = [np.nonzero(produced == i)[0] for i in range(len(itf.slaves))]
        # a slave's signals need its inputs at t1 first if one of them is feedthrough
        self.needs_inputs = [
            any(itf.slaves[i].output_dependencies(itf.signals[k].variable) for k in self.own_signals[i])
            for i in range(len(itf.slaves))
        ]

    def advance(self, t0: float, t1: float) -> None:
        c = self.c
        extrapolated = c.predictor.extrapolation(t0, t1)
        end = c.predictor.point(t1, t0, t1)
        known = np.zeros(end.size, dtype=bool)
        for i in self.order:
            c.set_step_inputs(extrapolated, self.groups[i],
                              (known, c.predictor.through_end(c.order, t0, t1, end)))
            c.step_slave(i, t0, t1)
            if self.own_signals[i].size:
                if self.needs_inputs[i]:
                    c.interface.set_inputs(end, self.groups[i])
                for k, value in c.interface.read_signals(i).items():
                    end[k] = value
                    known[k] = True


def iterate_step(base: MacroStep, iteration: Iteration, t0: float, t1: float) -> np.ndarray:
    """One macro step of ``base`` iterated to a fixed point with rollback; outputs at t1."""
    c = base.c
    slaves = c.interface.slaves
    states = [s.get_state() for s in slaves]
    try:
        assumed = c.predictor.point(t1, t0, t1)
        outputs = base.step(t0, t1)
        degree = max(c.order, 1)
        for count in range(1, iteration.max_iterations + 1):
            end = c.signal_values(outputs)
            change = float(np.max(np.abs(end - assumed))) if end.size else 0.0
            if change <= iteration.tolerance:
                break
            if count == iteration.max_iterations:
                c.stats.not_converged += 1
                break
            for s, state in zip(slaves, states):
                s.set_state(state)
            c.interface.forget_inputs()  # the restored states hold their own input values
            c.set_step_inputs(c.predictor.through_end(degree, t0, t1, end), c.all_links)
            c.step_all(t0, t1)
            assumed = end
            outputs = c.exchange.run()
        c.stats.iterations.append(count)
        c.stats.max_change = max(c.stats.max_change, change)
        return outputs
    finally:
        for s, state in zip(slaves, states):
            try:
                s.free_state(state)
            except SlaveError:
                pass


def make_step(algorithm: Algorithm, coupling: Coupling, order: Sequence[str] | None) -> MacroStep:
    """The macro step of ``algorithm``; ``order`` (component names) is Gauss-Seidel's sequence."""
    names = [s.name for s in coupling.interface.slaves]
    if algorithm is Algorithm.JACOBI:
        return Jacobi(coupling)
    sequence = list(order) if order else names
    unknown = [n for n in sequence if n not in names]
    if unknown or sorted(sequence) != sorted(names):
        raise ConfigurationError(
            f"--order {','.join(sequence)!s} must name each component once (components: {', '.join(names)})")
    return GaussSeidel(coupling, [names.index(n) for n in sequence])
