"""``orchestrator paper``: the paper's numerical section (figures 5-11) with our models.

Each of the paper's models is solved monolithically (the references, rtol 1e-10) and
co-simulated from our FMUs (Jacobi, ordered exchange, linear extrapolation set as the in-step
polynomial on the FMUs' inputs, the default ``--input-polynomial auto``; a stated macro step) on
[0, 200] s with the paper's parameters. The figures overlay both, each over a panel of the
co-simulation's difference from the monolithic model; the report gives the parameters, the
steady-state amplitudes and phases, the body's excursion outside the PDE domain, and the
computation time of each model (the paper's own criterion).
"""

from __future__ import annotations

import logging
import math
import platform
from dataclasses import dataclass, replace
from datetime import date
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import future_work

from ..errors import ConfigurationError
from ..master.execution import MasterOptions, simulate, step_count
from ..references import models as references
from ..references.compare import error_of
from ..references.models import ReferenceModel
from ..results import FIELD, POSITION, VELOCITY, Curve, Quantity, atomic_paths, plot_comparison
from ..systems.fmu_store import FmiVersion, fmu_dir
from ..systems.system import BuiltinSystem, Endpoint
from .study import captured_warnings, grid
from .styles import series_colour

STOP = 200.0
TRANSIENT = (0.0, 30.0)
STEADY = (150.0, 200.0)
OMEGA = 1.0  # rad/s, the forcing frequency of every model


@dataclass(frozen=True)
class PaperModel:
    """One of the paper's models: its reference, its co-simulation and its figure label."""

    key: str
    label: str
    reference: ReferenceModel
    system: BuiltinSystem
    reference_overrides: tuple[tuple[str, float], ...] = ()
    system_overrides: tuple[tuple[str, float], ...] = ()


MODELS = (
    PaperModel("pde-ode", "coupled PDE-ODE (MOL, n = 20)", ReferenceModel.PDE_ODE, BuiltinSystem.ADVECTION_MSD),
    PaperModel("sine", "sine-forced MSD (eq. 10)", ReferenceModel.TRAVELLING_WAVE, BuiltinSystem.WAVE_MSD),
    PaperModel("underwater", "underwater MSD, no drag (m_a = 1 kg)", ReferenceModel.UNDERWATER,
               BuiltinSystem.WAVE_UNDERWATER_MSD, (("gamma", 0.0),), (("body.gamma", 0.0),)),
    PaperModel("drag", "underwater MSD with drag (γ = 0.2 kg/m)", ReferenceModel.UNDERWATER,
               BuiltinSystem.WAVE_UNDERWATER_MSD),
)


@dataclass
class Solved:
    """A model's monolithic and co-simulated q, qdot, u_q on the communication grid."""

    model: PaperModel
    mono: dict[str, np.ndarray]
    cosim: dict[str, np.ndarray]
    mono_wall_s: float
    cosim_wall_s: float
    q_max: float
    time_outside: float
    warnings: int
    polynomial: bool = True  #: the co-simulation's inputs were set as in-step polynomials


def solve_all(step: float, build_dir: Path, advance: Callable[[], None] = lambda: None,
              fmi: FmiVersion = FmiVersion.FMI2) -> tuple[np.ndarray, dict[str, Solved]]:
    """Every model, monolithic and co-simulated at ``step`` from the FMUs of edition ``fmi``,
    sampled at 0, step, ..., STOP (``advance`` is called after each solve: progress)."""
    times = grid(0.0, STOP, step)
    folder = fmu_dir(build_dir, fmi)
    solved = {}
    for m in MODELS:
        ref = references.solve(m.reference, stop=STOP, overrides=dict(m.reference_overrides))
        advance()
        system = m.system.build(folder).with_parameters(
            {Endpoint.parse(k): v for k, v in m.system_overrides})
        with captured_warnings() as warnings:
            run = simulate(system, MasterOptions(step=step, extrapolation=1), stop=STOP)
        advance()
        rec = run.recorder
        field = "fluid.u_q" if "fluid.u_q" in rec.columns else "wave.u_q"
        solved[m.key] = Solved(m, ref.sample(times),
                               {"q": rec.column("body.q"), "qdot": rec.column("body.qdot"), "u_q": rec.column(field)},
                               ref.wall_s, run.wall_s, ref.q_max, ref.time_outside, len(warnings), run.polynomial)
    return times, solved


def inputs_text(solved: dict[str, Solved]) -> str:
    """How the co-simulations' linear extrapolation reached the FMUs, as it was."""
    used = {s.polynomial for s in solved.values()}
    if used == {True}:
        return "linear extrapolation set as the in-step polynomial on the FMUs' inputs (value and derivative)"
    if used == {False}:
        return "step-averaged linear extrapolation"
    return "linear extrapolation (in-step polynomial where the FMU accepts it, else its step average)"


def steady_state(times: np.ndarray, x: np.ndarray, window: tuple[float, float] = STEADY) -> tuple[float, float, float]:
    """(offset, amplitude, phase in rad) of x ~ c + a cos(omega t) + b sin(omega t) on the window."""
    sel = (times >= window[0]) & (times <= window[1])
    t = times[sel]
    basis = np.column_stack([np.ones_like(t), np.cos(OMEGA * t), np.sin(OMEGA * t)])
    (c, a, b), *_ = np.linalg.lstsq(basis, x[sel], rcond=None)
    return float(c), float(math.hypot(a, b)), float(math.atan2(-b, a))


# -- figures -----------------------------------------------------------------------------------
FIGURES = {
    "fig05_input.png": "Fig. 5: the input: inflow U(t) and the field felt by the body",
    "fig06_position_transient.png": "Fig. 6: position, transient",
    "fig07_velocity_transient.png": "Fig. 7: velocity, transient",
    "fig08_position_steady.png": "Fig. 8: position, steady state",
    "fig09_velocity_steady.png": "Fig. 9: velocity, steady state",
    "fig10_position_drag.png": "Fig. 10: position with drag",
    "fig11_velocity_drag.png": "Fig. 11: velocity with drag",
}


def _curves(solved: dict[str, Solved], keys: Sequence[str], var: str, window: np.ndarray) -> list[Curve]:
    """The models' monolithic and co-simulated ``var`` on the window, each in its model's colour."""
    return [Curve(solved[k].model.label, solved[k].mono[var][window], _colour(k), solved[k].cosim[var][window])
            for k in keys]


def _colour(key: str) -> str:
    return series_colour([m.key for m in MODELS].index(key))


def draw_figures(times: np.ndarray, solved: dict[str, Solved], paths: dict[str, Path], step: float) -> None:
    """Write the seven figures to ``paths`` (name -> temporary path): each quantity over the
    co-simulation's difference from the monolithic model; Figs. 10-11 also drag's own effect."""
    lumped = ("pde-ode", "sine", "underwater")
    cosim = f"H = {step:g} s, Jacobi, linear extrapolation"
    window = _window(times, (0.0, 50.0))
    inflow = Curve("inflow U(t) = A sin(-ωt)", 0.5 * np.sin(-OMEGA * times[window]), "black")
    felt = [replace(c, label=f"felt by the body: {c.label}")
            for c in _curves(solved, ("pde-ode", "sine"), "u_q", window)]
    plot_comparison(paths["fig05_input.png"], times[window], [(FIELD, [inflow, *felt])],
                    FIGURES["fig05_input.png"], cosim)
    for name, var, interval, keys, quantity in (
        ("fig06_position_transient.png", "q", TRANSIENT, lumped, POSITION),
        ("fig07_velocity_transient.png", "qdot", TRANSIENT, lumped, VELOCITY),
        ("fig08_position_steady.png", "q", STEADY, lumped, POSITION),
        ("fig09_velocity_steady.png", "qdot", STEADY, lumped, VELOCITY),
        ("fig10_position_drag.png", "q", (0.0, STOP), ("underwater", "drag"), POSITION),
        ("fig11_velocity_drag.png", "qdot", (0.0, STOP), ("underwater", "drag"), VELOCITY),
    ):
        window = _window(times, interval)
        panels = [(quantity, _curves(solved, keys, var, window))]
        if "drag" in keys:  # drag's own effect, which the overlaid curves hide
            effect = solved["drag"].mono[var][window] - solved["underwater"].mono[var][window]
            panels.append((Quantity("drag − no drag:", quantity.symbol, quantity.unit),
                           [Curve("drag's effect: with drag − without drag (monolithic)", effect, "black")]))
        plot_comparison(paths[name], times[window], panels, FIGURES[name], cosim)


def _window(times: np.ndarray, interval: tuple[float, float]) -> np.ndarray:
    return (times >= interval[0]) & (times <= interval[1])


# -- report --------------------------------------------------------------------------------------
def report_markdown(times: np.ndarray, solved: dict[str, Solved], step: float,
                    fmi: FmiVersion = FmiVersion.FMI2) -> str:
    """The paper reproduction report; every number comes from this run."""
    fits = {k: steady_state(times, s.mono["q"]) for k, s in solved.items()}
    vfits = {k: steady_state(times, s.mono["qdot"]) for k, s in solved.items()}
    out = ["# The paper's numerical experiments, reproduced", "",
           f"Run on {date.today().isoformat()}, {platform.node()}. Monolithic: scipy solve_ivp (DOP853, "
           f"rtol 1e-10). Co-simulation: our {fmi.label} FMUs, Jacobi, ordered exchange, {inputs_text(solved)}, "
           f"H = {step:g} s. Interval [0, {STOP:g}] s.", "",
           "## Parameters", "",
           "| | value |", "|---|---|",
           "| body | m = 1 kg, k = 1 N/m, b = 1 kg/s, h = 1, q_rest = 0.5 m, q0 = 0.5 m, qdot0 = 0 |",
           "| fluid | v = 0.5 m/s, L = 1 m, n = 20, A = 0.5, omega = 1 rad/s, inflow at x = 0, clamp outside [0, L] |",
           "| travelling wave (eq. 10) | A = 0.5, omega = 1 rad/s, kappa = 1 rad/m (the exact advection wave has omega/v = 2) |",
           "| underwater (eq. 11) | m_a = 1 kg; gamma = 0 (Figs. 6-9) or 0.2 kg/m (Figs. 10-11) |", "",
           "## Figures", "",
           "Each figure: the monolithic model (solid) and the co-simulation (dashed, open circles), over a "
           "panel of the co-simulation's difference from the monolithic model (the coupling error); "
           "Figs. 10-11 add drag's own effect, with drag minus without drag (monolithic).", ""]
    out += [f"![{title}]({name})" for name, title in FIGURES.items()] + [""]
    out += ["## Steady state (least-squares fit of c + a cos t + b sin t on t in [150, 200] s)", "",
            "| model | mean q (m) | amplitude of q (m) | phase of q (rad) | amplitude of qdot (m/s) |",
            "|---|---|---|---|---|"]
    for k, s in solved.items():
        c, a, phi = fits[k]
        out.append(f"| {s.model.label} | {c:.4f} | {a:.4f} | {phi:.3f} | {vfits[k][1]:.4f} |")
    amp = {k: fits[k][1] for k in solved}
    spread = max(amp[k] for k in ("pde-ode", "sine", "underwater")) / min(amp[k] for k in ("pde-ode", "sine", "underwater"))
    phase_gap = abs(_wrap(fits["pde-ode"][2] - fits["sine"][2]))
    out += ["", "## What matches the paper and what does not", "",
            f"- Paper: the three representations are 'very similar in steady-state response'. Measured: the "
            f"steady amplitudes of q differ by a factor {spread:.2f} (largest / smallest), and the coupled "
            f"PDE-ODE and the sine-forced MSD differ in phase by {phase_gap:.2f} rad. The added mass halves "
            f"the underwater MSD's stiffness-to-inertia ratio, so at omega = 1 its response is not the "
            f"sine-forced one: amplitude {amp['underwater']:.3f} m against {amp['sine']:.3f} m. "
            + ("So 'very similar' holds only loosely." if spread > 1.2 else "So they are indeed similar."),
            f"- Paper: with drag the behaviour is 'very different'. Measured: drag reduces the steady "
            f"amplitude from {amp['underwater']:.3f} m to {amp['drag']:.3f} m "
            f"({100 * (1 - amp['drag'] / amp['underwater']):.0f} % less).",
            "- Paper: the PDE-ODE's transient 'looks more like a sine'. In our model the body feels no "
            "force until the wave front reaches it (x/v = 1 s for q = 0.5 m), and the upwind MOL smooths "
            "the front; the wave models are forced from t = 0. See Figs. 6-7.",
            "- The paper's eq. 10 uses wavenumber 1; the exact advection wave has omega/v = 2, so the "
            "sine-forced MSD is not the PDE's solution read at q, only a model of the same kind.", "",
            "## The body outside the PDE domain", ""]
    for k in ("pde-ode",):
        s = solved[k]
        out.append(f"- {s.model.label}: the body reaches q = {s.q_max:.4f} m > L = 1 m and spends "
                   f"{s.time_outside:.1f} s of {STOP:g} s outside [0, L], where the field is read at x = L "
                   "(clamp" + ("; the fluid FMU's log says so)." if s.warnings else ")."))
    out += ["", "## Computation time (the paper's comparison criterion)", "",
            "| model | monolithic (s) | co-simulation (s) | max abs(q_cosim - q_mono) (m) |", "|---|---|---|---|"]
    for s in solved.values():
        diff = error_of(s.cosim["q"], s.mono["q"]).max
        out.append(f"| {s.model.label} | {s.mono_wall_s:.2f} | {s.cosim_wall_s:.2f} | {diff:.2e} |")
    out += ["", "The co-simulation differs from its monolithic model by the coupling error only (the "
            "FMUs integrate their own equations exactly or at rtol 1e-12); see `orchestrator study`."]
    return "\n".join(out) + "\n"


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def output_names() -> list[str]:
    """The files ``run_paper`` writes into its folder."""
    return [*FIGURES, *(name for e in future_work.EXTENSIONS for name in future_work.figure_names(e)), "report.md"]


def check_step(step: float) -> None:
    """The step must divide both of the paper's intervals, [0, 200] and [0, 50] s, into whole
    steps (ConfigurationError naming --step and a step that does)."""
    MasterOptions(step=step)
    for stop in (STOP, future_work.STOP):
        try:
            step_count(0.0, stop, step)
        except ConfigurationError:
            raise ConfigurationError(
                f"--step = {step!r} does not divide the paper's intervals, [0, {STOP:g}] s and [0, "
                f"{future_work.STOP:g}] s, into whole numbers of steps (e.g. --step {_dividing_step(step)!r})") from None


def _dividing_step(step: float) -> float:
    """The largest of 1, 2, 2.5, 5 times a power of ten, at most ``step``, that divides both intervals."""
    exponent = math.floor(math.log10(step))
    candidates = [m * 10.0 ** e for e in range(exponent + 1, exponent - 4, -1) for m in (5, 2.5, 2, 1)]
    for h in candidates:
        h = float(f"{h:.12g}")
        if h <= step and all(abs(round(stop / h) * h - stop) <= 1e-9 * stop for stop in (STOP, future_work.STOP)):
            return h
    return 0.05


def run_paper(out_dir: Path, build_dir: Path, step: float = 0.05, fmi: FmiVersion = FmiVersion.FMI2) -> int:
    """Solve every model from the FMUs of edition ``fmi``, write the figures and the report into
    ``out_dir``. The future work's figures are drawn from runs of the FMI 3.0 edition, whose
    fluid outputs the field."""
    from ..results import check_outputs
    from .runners import Progress

    check_step(step)  # before any work, as the output files
    names = output_names()
    check_outputs({f"--output-dir {out_dir}: {name}": out_dir / name for name in names})
    progress = Progress(2 * len(MODELS) + len(future_work.EXTENSIONS) * future_work.solves(), "paper")
    logging.getLogger("orchestrator").info("solving the paper's models")
    times, solved = solve_all(step, build_dir, progress.advance, fmi)
    logging.getLogger("orchestrator").info("solving the future-work models (two-way coupling, Burgers)")
    base = BuiltinSystem.ADVECTION_MSD.build(fmu_dir(build_dir, fmi))
    shown = BuiltinSystem.ADVECTION_MSD.build(fmu_dir(build_dir, FmiVersion.FMI3))
    extensions = [future_work.solve_extension(e, base, step, advance=progress.advance, shown_base=shown)
                  for e in future_work.EXTENSIONS]
    extra = [name for r in extensions for name in future_work.figure_names(r.extension)]
    with atomic_paths(*(out_dir / n for n in names)) as temps:
        paths = dict(zip(names, temps))
        draw_figures(times, solved, paths, step)
        for r in extensions:
            future_work.draw(r, [paths[n] for n in future_work.figure_names(r.extension)], step)
        report = report_markdown(times, solved, step, fmi) + "\n" + "\n".join(future_work.report_section(extensions, step))
        paths["report.md"].write_text(report + "\n")
    print(f"wrote {len(FIGURES) + len(extra)} figures and report.md to {out_dir}")
    return 0
