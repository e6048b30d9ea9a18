"""The paper's future work, done: two-way coupling, the Burgers fluid and the two together
(``orchestrator paper``).

Each extension is advection-msd with some fluid (and body) parameters set, co-simulated from
our FMUs and solved monolithically by ``pde-ode`` with the same values
(``study.reference_overrides``). For each: positions and velocities (monolithic and
co-simulated, with their difference), the co-simulated field as a space-time picture with the
body's path on it (the field the FMI 3.0 fluid outputs as its array ``u``, recorded at every
communication point of the run drawn), and the coupling error's order in H for the hold and
linear extrapolation; for two-way coupling also the momentum the coupling creates or destroys
(``orchestrator.master.balance``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..master.exchange import InputPolynomial
from ..master.execution import MasterOptions, RunResult, simulate
from ..references import models as references
from ..references.compare import error_against
from ..references.models import ReferenceModel, ReferenceSolution
from ..results import (POSITION, VELOCITY, Curve, FieldRecord, FieldRecorder, field_components, plot_comparison,
                       plot_space_time)
from ..systems.system import Endpoint, System
from .study import asymptotic_fit, captured_warnings, reference_overrides
from .styles import series_colour

#: Interval (s) of the extensions' runs, and the macro steps of their order fits.
STOP = 50.0
STEPS = (0.2, 0.1, 0.05, 0.025)
#: Extrapolation orders whose coupling error is measured (hold and linear).
ORDERS = (0, 1)


@dataclass(frozen=True)
class Extension:
    """One of the paper's future-work models: advection-msd with these parameters set."""

    key: str
    label: str
    settings: tuple[tuple[str, float | int], ...]  #: ``component.variable`` = value
    note: str
    polynomial: InputPolynomial = InputPolynomial.AUTO  #: in-step input polynomials where the FMUs have them


EXTENSIONS = (
    Extension("two-way", "two-way coupling (μ = 1 kg/m)", (("fluid.two_way", 1), ("fluid.mu", 1.0)),
              "The body's momentum F = h u(q) is taken out of the fluid at q (issue 8): the fluid's "
              "state now depends on q, so the exchange changes the field itself. Inputs as step averages: "
              "a moving q (in-step polynomial) makes the two-way fluid integrate each step by Radau, about "
              "100x the cost of the held q's matrix exponential (19 ms against 0.2 ms a step at n = 20).", InputPolynomial.OFF),
    Extension("inviscid-burgers", "inviscid Burgers, U0 = 0.6 m/s", (("fluid.equation", 1), ("fluid.U0", 0.6),
                                                                  ("body.q_rest", -0.1)),
              "u_t + (u^2/2)_x = 0 on the base flow U0 = 0.6 (A = 0.5): a shock forms inside [0, L] once "
              "per period (first at x = 0.099 m, t = 2.68 s). q_rest = 0.5 - U0 keeps the body about 0.5 m "
              "against the base flow's mean force h U0."),
    Extension("viscous-burgers", "viscous Burgers, ν = 0.01 m²/s, U0 = 0.6 m/s",
              (("fluid.equation", 2), ("fluid.nu", 0.01), ("fluid.U0", 0.6), ("body.q_rest", -0.1)),
              "u_t + (u^2/2)_x = nu u_xx: viscosity turns the shocks into fronts about nu / A wide."),
    Extension("two-way-burgers", "two-way coupling (μ = 1 kg/m) with inviscid Burgers, U0 = 1 m/s",
              (("fluid.two_way", 1), ("fluid.mu", 1.0), ("fluid.equation", 1), ("fluid.U0", 1.0),
               ("body.q_rest", 0.0)),
              "The pair: the body takes its momentum F = h u(q) out of a Burgers flow on the base flow U0 = 1. "
              "The sink holds a shock at the body (the flow behind it slows to 0.1 .. 0.6), so the body "
              "reads u at a front one cell wide. With the sink, u(q) averages about 0.5 instead of U0: "
              "q_rest = 0 keeps the body in [0.24, 0.75] (q_rest = 0.5 - U0 = -0.5, the one-way choice, "
              "would push it out through x = 0). See docs/two-way-burgers.md."),
)


@dataclass
class ExtensionResult:
    """What one extension measured."""

    extension: Extension
    system: System
    reference: ReferenceSolution
    errors: dict[tuple[int, float], float]  #: (k, H) -> max |q - q_ref| on [0, STOP]
    orders: dict[int, float | None]  #: k -> fitted order over the asymptotic range
    residual: dict[float, tuple[float, float]]  #: H -> (largest per step, sum) of the hold's momentum residual
    shown: RunResult  #: the co-simulation drawn in the figures (linear extrapolation, ``step``)
    field: FieldRecord | None = None  #: the field ``shown`` recorded (None: its fluid has no field output)


def solves(steps: Sequence[float] = STEPS) -> int:
    """How many solves ``solve_extension`` makes (the reference, each order and step, the one shown)."""
    return 1 + len(ORDERS) * len(steps) + 1


def solve_extension(extension: Extension, base: System, step: float, steps: Sequence[float] = STEPS,
                    stop: float = STOP, advance: Callable[[], None] = lambda: None,
                    shown_base: System | None = None) -> ExtensionResult:
    """Co-simulate ``base`` with the extension's settings at each step and order, against pde-ode
    (``advance`` is called after each of the ``solves`` solves: progress). The run drawn, at
    ``step`` with linear extrapolation, is of ``shown_base`` (default ``base``; the paper gives
    the FMI 3.0 advection-msd), with the settings too, and records its fluid's field if it has one."""
    settings = {Endpoint.parse(k): v for k, v in extension.settings}
    system = base.with_parameters(settings)
    shown_system = system if shown_base is None else shown_base.with_parameters(settings)
    reference = references.solve(ReferenceModel.PDE_ODE, stop=stop,
                                 overrides=dict(reference_overrides(system, ReferenceModel.PDE_ODE)))
    advance()
    errors, residual = {}, {}
    with captured_warnings():  # the body leaves [0, L] in every run: one clamp message each
        for k in ORDERS:
            for H in steps:
                run = simulate(system, MasterOptions(step=H, extrapolation=k, input_polynomial=extension.polynomial),
                               stop=stop)
                advance()
                errors[(k, H)] = error_against(run, reference).max
                if k == 0:
                    r = run.balance_residuals()["momentum_residual"]
                    residual[H] = (float(np.max(np.abs(r))), float(np.sum(r)))
        field = FieldRecorder(field_components(shown_system)[:1])
        shown = simulate(shown_system, MasterOptions(step=step, extrapolation=1,
                                                     input_polynomial=extension.polynomial), stop=stop,
                         observers=[field])
        advance()
    orders = {k: asymptotic_fit(list(steps), [errors[(k, H)] for H in steps])[0] for k in ORDERS}
    records = field.records()
    return ExtensionResult(extension, system, reference, errors, orders, residual, shown,
                           records[0] if records else None)


def figure_names(extension: Extension) -> list[str]:
    """The files an extension writes."""
    return [f"future_{extension.key}_motion.png", f"future_{extension.key}_field.png"]


def draw(result: ExtensionResult, paths: Sequence[Path], step: float) -> None:
    """The motion (q, qdot: monolithic, co-simulated and their difference) and the space-time
    field recorded from the co-simulation, with the co-simulated body's path."""
    ref, run, field = result.reference, result.shown, result.field
    if field is None:
        raise ValueError("the run drawn recorded no field: solve_extension needs a shown_base whose fluid "
                         "outputs it (the FMI 3.0 edition)")
    times = run.recorder.times
    mono = ref.sample(times)
    label = result.extension.label
    panels = [(quantity, [Curve(label, mono[var], series_colour(0), run.recorder.column(f"body.{var}"))])
              for var, quantity in (("q", POSITION), ("qdot", VELOCITY))]
    plot_comparison(paths[0], times, panels, f"{result.extension.label}: the body",
                    f"H = {step:g} s, Jacobi, linear extrapolation")

    plot_space_time(paths[1], field.x, field.times, field.u, run.recorder.column("body.q"),
                    f"{result.extension.label}: the field u(x, t), co-simulated\n(FMI 3.0 fluid, n = {field.x.size}, "
                    f"H = {step:g} s, Jacobi, linear extrapolation)")


def report_section(results: Sequence[ExtensionResult], step: float) -> list[str]:
    """The report's section on the extensions; every number from the runs."""
    out = ["## The paper's future work: two-way coupling and the Burgers fluid", "",
           f"advection-msd with the parameters below, co-simulated from our FMUs (Jacobi, ordered "
           f"exchange) against the monolithic `pde-ode` with the same values, on [0, {results[0].reference.t1:g}] s. "
           f"Figures, from one co-simulation per model at H = {step:g} s with linear extrapolation: the body "
           f"(monolithic and co-simulated, over the co-simulation's difference from the monolithic model) and "
           f"the co-simulated field u(x, t) with the body's path, the array u the fluid outputs in its FMI 3.0 "
           f"edition, recorded at every communication point (the run `orchestrator run advection-msd --fmi 3 "
           f"--step {step:g} --stop {results[0].reference.t1:g} --extrapolation 1 --set ... --record-field FILE` "
           f"with the settings below).", ""]
    for r in results:
        e = r.extension
        steps = sorted({H for _, H in r.errors}, reverse=True)
        settings = ", ".join(f"{k} = {v:g}" for k, v in e.settings) + f"; --input-polynomial {e.polynomial.value}"
        out += [f"### {e.label}", "", f"Settings: {settings}. {e.note}", "",
                f"![{e.label}: the body]({figure_names(e)[0]})", "",
                f"![{e.label}: the field]({figure_names(e)[1]})", "",
                "| extrapolation | " + " | ".join(f"H = {H:g}" for H in steps) + " | fitted order |",
                "|---|" + "---|" * (len(steps) + 1)]
        for k in ORDERS:
            order = r.orders[k]
            out.append(f"| k = {k} | " + " | ".join(f"{r.errors[(k, H)]:.3g}" for H in steps)
                       + f" | {'-' if order is None else f'{order:.2f}'} |")
        out += ["", "Max |q - q_ref| (m). Momentum residual of the hold (what the body received minus what "
                "the fluid handed over, N s), largest per step / sum: "
                + "; ".join(f"H = {H:g}: {r.residual[H][0]:.3g} / {r.residual[H][1]:.3g}" for H in steps) + ".",
                f"The monolithic body reaches q = {r.reference.q_max:.4f} m; the reference took "
                f"{r.reference.wall_s:.2f} s.", ""]
    return out
