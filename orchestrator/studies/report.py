"""Writes a study's files: errors.csv, orders.csv, budget.csv, the plots and report.md.

All files of one study are written together (``atomic_paths``): either the folder gets the
complete set or nothing is touched. The report's statements are computed from the numbers.
"""

from __future__ import annotations

import csv
import io
import math
import os
import platform
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Callable, Sequence

from ..master.adaptive import SmoothEstimate
from ..master.algorithms import Algorithm
from ..master.exchange import ExchangeMode
from ..references.self_reference import RATIO_MATCH, SAFETY_FACTOR
from ..results import atomic_paths, new_figure, plot_motion, plot_space_time, save_figure
from .study import (BUDGET_GRID, PICTURE_STEP, AdaptiveRow, BudgetRow, RunRow, Scheme, StudyResult,
                    asymptotic_fit)
from .styles import FIELD_UNIT, Style, adaptive_style, scheme_style

ERRORS_HEADER = ["algorithm", "extrapolation", "exchange", "step", "error_max", "error_rms", "wall_s",
                 "do_steps", "status", "message", "input_polynomial", "balance", "balance_residual_max",
                 "balance_residual_sum", "reference", "warm_step_s"]
ORDERS_HEADER = ["algorithm", "extrapolation", "exchange", "order", "theory", "steps_used", "local_orders",
                 "input_polynomial", "output", "sound"]
ADAPTIVE_HEADER = ["algorithm", "extrapolation", "exchange", "tolerance", "error_max", "error_rms", "wall_s",
                   "do_steps", "accepted", "rejected", "status", "message", "estimator", "ripple_time",
                   "smooth_estimate", "warm_step_s"]
BUDGET_HEADER = ["n", "algorithm", "extrapolation", "exchange", "step", "coupling_error",
                 "discretisation_error", "total_error", "dominant"]
#: A measured order this close to the theory's counts as agreeing.
ORDER_AGREEMENT = 0.3


def theory_order(scheme: Scheme, polynomial: bool) -> int:
    """Expected global order with direct feedthrough.

    Ordered exchange: O(H^(k+1)); capped at 2 when the inputs are held constant in a step
    (design.md section 2), not when they are set as in-step polynomials (``polynomial``).
    Naive exchange with Jacobi: the feedthrough output is read with last step's input, an O(H)
    lag: 1. With Gauss-Seidel the master sets a stepped component's inputs to the newest known
    or order-k predicted end values before the exchange reads it, so naive keeps the order.
    """
    if scheme.exchange is ExchangeMode.NAIVE and scheme.algorithm is Algorithm.JACOBI:
        return 1
    return scheme.extrapolation + 1 if polynomial else min(scheme.extrapolation + 1, 2)


def _polynomial(result: StudyResult, scheme: Scheme) -> bool:
    return any(r.polynomial for r in result.rows if r.scheme == scheme)


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}g}"


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def errors_header(compare: Sequence[str]) -> list[str]:
    """errors.csv's columns: the fixed ones (error_max, error_rms of the first compared output),
    the reference, then error_max[OUTPUT] and error_rms[OUTPUT] for every compared output."""
    return ERRORS_HEADER + [f"{kind}[{o}]" for o in compare for kind in ("error_max", "error_rms")]


def errors_rows(rows: Sequence[RunRow], compare: Sequence[str], reference: str) -> list[list[object]]:
    return [[r.scheme.algorithm.value, r.scheme.extrapolation, r.scheme.exchange.value, repr(r.step),
             repr(r.error_max), repr(r.error_rms), f"{r.wall_s:.4f}", r.do_steps,
             "failed" if r.failure else "ok", r.failure or "", _polynomial_label(r.scheme, r.polynomial),
             *((r.balance.name, repr(r.balance.largest), repr(r.balance.total)) if r.balance else ("", "", "")),
             reference, _seconds(r.warm_step_s), *(repr(x) for o in compare for x in (r.error(o).max, r.error(o).rms))]
            for r in rows]


def _seconds(x: float) -> str:
    """A time in s to 0.1 ms ('' if not measured)."""
    return "" if math.isnan(x) else f"{x:.4f}"


def _polynomial_label(scheme: Scheme, used: bool) -> str:
    """The --input-polynomial setting, and whether polynomials were really set."""
    return f"{scheme.input_polynomial.value} ({'used' if used else 'not used'})"


#: Every file a study may write into its folder (which of them: ``write_study``).
OUTPUT_NAMES = ("errors.csv", "orders.csv", "adaptive.csv", "budget.csv", "error_budget.png", "model_motion.png",
                "model_field.png", "error_vs_step.png", "error_vs_cost.png", "report.md")


def write_study(result: StudyResult, out_dir: Path) -> list[Path]:
    """Write every file of the study into ``out_dir`` (some of ``OUTPUT_NAMES``); return their paths."""
    names = ["errors.csv", "orders.csv", "error_vs_step.png", "error_vs_cost.png", "report.md"]
    if result.picture is not None:
        names[2:2] = ["model_motion.png"] + (["model_field.png"] if result.picture.field is not None else [])
    if result.budget:
        names[2:2] = ["budget.csv", "error_budget.png"]
    if result.adaptive:
        names[2:2] = ["adaptive.csv"]
    paths = [out_dir / n for n in names]
    with atomic_paths(*paths) as temps:
        tmp = dict(zip(names, temps))
        c = result.config
        tmp["errors.csv"].write_text(_csv_text(errors_header(c.compare),
                                               errors_rows(result.rows, c.compare, c.reference_label)))
        tmp["orders.csv"].write_text(_csv_text(ORDERS_HEADER, [
            [o.scheme.algorithm.value, o.scheme.extrapolation, o.scheme.exchange.value, _fmt(o.order, 4),
             theory_order(o.scheme, _polynomial(result, o.scheme)), ";".join(repr(h) for h in o.steps_used),
             ";".join(f"{x:.3f}" for x in o.local_orders),
             _polynomial_label(o.scheme, _polynomial(result, o.scheme)), o.output,
             "yes" if result.orders_sound else "no"] for o in result.orders]))
        if result.budget:
            tmp["budget.csv"].write_text(_csv_text(BUDGET_HEADER, [
                [b.n, b.scheme.algorithm.value, b.scheme.extrapolation, b.scheme.exchange.value, repr(b.step),
                 repr(b.coupling), repr(b.discretisation), repr(b.total), b.dominant] for b in result.budget]))
            plot_budget(result.budget, tmp["error_budget.png"])
        if result.adaptive:
            tmp["adaptive.csv"].write_text(_csv_text(ADAPTIVE_HEADER, [
                [a.scheme.algorithm.value, a.scheme.extrapolation, a.scheme.exchange.value, repr(a.tolerance),
                 repr(a.error_max), repr(a.error_rms), f"{a.wall_s:.4f}", a.do_steps, a.accepted, a.rejected,
                 "failed" if a.failure else "ok", a.failure or "", a.estimator.value, repr(a.ripple_time),
                 a.smooth_estimate.value, _seconds(a.warm_step_s)]
                for a in result.adaptive]))
        if result.picture is not None:
            picture, name = result.picture, result.config.system.name
            plot_motion(tmp["model_motion.png"], picture.times, picture.q, picture.qdot,
                        f"{name}: the body, monolithic {result.config.reference_label}")
            if picture.field is not None:
                plot_space_time(tmp["model_field.png"], picture.x, picture.times, picture.field, picture.q,
                                f"{name}: the field u(x, t), monolithic {result.config.reference_label} "
                                f"(n = {len(picture.x)})")
        plot_error_vs_step(result, tmp["error_vs_step.png"])
        plot_error_vs_cost(result, tmp["error_vs_cost.png"])
        tmp["report.md"].write_text(report_markdown(result))
    return paths


# -- plots ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorMeasure:
    """What an error plot shows of each run: its name, unit and value (``of``)."""

    name: str
    unit: str
    of: Callable[[RunRow | AdaptiveRow], float]

    @property
    def label(self) -> str:
        return f"{self.name} ({self.unit})"


#: Units of the built-in systems' outputs (other outputs are in their FMU's own unit).
OUTPUT_UNITS = {"body.q": "m", "body.qdot": "m/s", "fluid.u_q": FIELD_UNIT, "wave.u_q": FIELD_UNIT}


def output_measure(result: StudyResult, output: str) -> ErrorMeasure:
    """Max error of one compared output. The first compared output is also the one of the
    adaptive runs (``error_max`` of both kinds of row); the others exist for fixed steps only."""
    name = "max |q - q_ref|" if output == "body.q" else f"max |{output} - reference|"
    unit = OUTPUT_UNITS.get(output, f"unit of {output}")
    if output == result.config.compare[0]:
        return ErrorMeasure(name, unit, lambda r: r.error_max)
    return ErrorMeasure(name, unit, lambda r: r.error(output).max)  # type: ignore[union-attr]


def _series(result: StudyResult, measure: ErrorMeasure | None = None) -> dict[Scheme, list[RunRow]]:
    """Per scheme, the finished runs with a positive error (default: of the first compared output)."""
    of = measure.of if measure is not None else (lambda r: r.error_max)
    series: dict[Scheme, list[RunRow]] = {}
    for r in result.rows:
        if not r.failure and of(r) > 0:
            series.setdefault(r.scheme, []).append(r)
    return series


def _adaptive_series(result: StudyResult, measure: ErrorMeasure) -> dict[tuple[Scheme, str], list[AdaptiveRow]]:
    """The finished adaptive runs by scheme and way of control, each sorted by cost."""
    series: dict[tuple[Scheme, str], list[AdaptiveRow]] = {}
    for a in result.adaptive:
        if not a.failure and measure.of(a) > 0:
            series.setdefault((a.scheme, a.series), []).append(a)
    return {key: sorted(rows, key=lambda a: a.do_steps) for key, rows in series.items()}


def series_styles(result: StudyResult, measure: ErrorMeasure | None = None) -> dict[str, Style]:
    """The style of every series the error plots draw, by its legend label."""
    measure = measure or output_measure(result, result.config.compare[0])
    styles = {scheme.label: scheme_style(scheme) for scheme in _series(result, measure)}
    index: dict[Scheme, int] = {}
    for scheme, series in _adaptive_series(result, measure):
        styles[f"{scheme.label}, adaptive ({series})"] = adaptive_style(scheme_style(scheme), index.get(scheme, 0))
        index[scheme] = index.get(scheme, 0) + 1
    return styles


def plot_error_vs_step(result: StudyResult, path: Path, measures: Sequence[ErrorMeasure] = ()) -> None:
    """Log-log error against H, one panel per measure (default: per compared output) and one
    line per scheme, with reference slopes 1 and 2."""
    measures = measures or [output_measure(result, o) for o in result.config.compare]
    fig, axes = new_figure(1, len(measures), figsize=(1.5 + 8.5 * len(measures), 6), squeeze=False)
    steps = sorted(result.config.steps)
    for ax, measure in zip(axes[0], measures):
        series, styles = _series(result, measure), series_styles(result, measure)
        for scheme, rows in series.items():
            ax.loglog([r.step for r in rows], [measure.of(r) for r in rows], label=scheme.label,
                      **styles[scheme.label].kwargs())
        if series and len(steps) > 1:
            errors = [measure.of(r) for rows in series.values() for r in rows]
            anchor = math.exp(sum(math.log(e) for e in errors) / len(errors))
            mid = math.sqrt(steps[0] * steps[-1])
            for p, ls in ((1, (0, (1, 2))), (2, (0, (4, 2, 1, 2)))):
                ax.loglog(steps, [anchor * (h / mid) ** p for h in steps], ls=ls, color="grey", lw=1)
                ax.annotate(f"slope {p}", (steps[0], anchor * (steps[0] / mid) ** p), xytext=(4, 4),
                            textcoords="offset points", fontsize=8, color="dimgrey")  # at the left end: inside
        ax.set_xlabel("macro step H (s)")
        ax.set_ylabel(f"{measure.label}, reference {result.config.reference_label}")
        ax.set_title(f"{result.config.system.name}: coupling error against the macro step"
                     + (f"\n{measure.name}" if len(measures) > 1 else ""))
    save_figure(fig, path)


def plot_error_vs_cost(result: StudyResult, path: Path, measure: ErrorMeasure | None = None) -> None:
    """Error (default: of the first compared output) against cost per run: the FMU doSteps (main
    panel) and, beside it, the stepping's time in a warm process (``warm_step_s``,
    ``StepClock``); adaptive runs beside the fixed steps."""
    measure = measure or output_measure(result, result.config.compare[0])
    fig, axes = new_figure(1, 2, figsize=(14, 6), sharey=True, width_ratios=[3, 2])
    styles = series_styles(result, measure)
    drawn = [(scheme.label, rows) for scheme, rows in _series(result, measure).items()]
    drawn += [(f"{scheme.label}, adaptive ({series})", rows)
              for (scheme, series), rows in _adaptive_series(result, measure).items()]
    for ax, cost in zip(axes, ("do_steps", "warm_step_s")):
        for label, rows in drawn:
            rows = sorted(rows, key=lambda r: getattr(r, cost))
            ax.loglog([getattr(r, cost) for r in rows], [measure.of(r) for r in rows], label=label,
                      **styles[label].kwargs())
    axes[0].set_xlabel("cost: FMU doSteps of the run")
    axes[0].set_title("against doSteps")
    axes[1].set_xlabel("warm stepping time of the run (s): after the first 10 % of the steps, the median of\n"
                       "5 blocks' CPU time per step, times the steps (wall time on an idle machine)")
    axes[1].set_title(f"against time ({platform.node()}, {os.cpu_count()} cores)")
    axes[0].set_ylabel(measure.label)
    fig.suptitle(f"{result.config.system.name}: error against cost (fixed steps: circles and triangles; "
                 "adaptive: squares, diamonds)")
    save_figure(fig, path)


def plot_budget(budget: Sequence[BudgetRow], path: Path) -> None:
    """Coupling error against H for each n and scheme, with each n's discretisation error."""
    ns = sorted({b.n for b in budget})
    fig, axes = new_figure(1, len(ns), figsize=(4 * len(ns) + 2, 4.5), sharey=True, squeeze=False)
    for ax, n in zip(axes[0], ns):
        mine = [b for b in budget if b.n == n and not b.failure]
        for scheme in dict.fromkeys(b.scheme for b in mine):
            rows = sorted((b for b in mine if b.scheme == scheme), key=lambda b: b.step)
            ax.loglog([b.step for b in rows], [b.coupling for b in rows], label=f"coupling, {scheme.label}",
                      **scheme_style(scheme).kwargs())
        if mine:
            ax.axhline(mine[0].discretisation, color="black", ls=(0, (6, 3)), label="discretisation (MOL)")
        ax.set_title(f"n = {n}")
        ax.set_xlabel("macro step H (s)")
    axes[0][0].set_ylabel("max error in q (m)")
    save_figure(fig, path)


# -- report ------------------------------------------------------------------------------------
def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _smallest_common(result: StudyResult, a: Scheme, b: Scheme) -> tuple[float, float, float] | None:
    """(step, error of a, error of b) at the smallest step where both finished."""
    err = {(r.scheme, r.step): r.error_max for r in result.rows if not r.failure}
    common = [h for h in sorted(result.config.steps) if (a, h) in err and (b, h) in err]
    if not common:
        return None
    h = common[0]
    return h, err[(a, h)], err[(b, h)]


def _comparisons(result: StudyResult, field: str, left: object, right: object) -> list[str]:
    """Lines comparing schemes that differ only in ``field`` (right / left error ratio)."""
    lines = []
    for a in result.config.schemes:
        if getattr(a, field) != left:
            continue
        b = Scheme(**{**a.__dict__, field: right})
        if b not in result.config.schemes:
            continue
        found = _smallest_common(result, a, b)
        if found is None:
            continue
        h, ea, eb = found
        if ea > 0 and eb > 0:
            verdict = ("the two are equal (within 1 %)" if abs(eb / ea - 1) <= 0.01
                       else f"{a.label if ea < eb else b.label} is better")
            lines.append(f"- {a.label} vs {b.label}: at H = {h:g} the errors are {ea:.3g} and {eb:.3g} "
                         f"(ratio {eb / ea:.3g}); {verdict}.")
    return lines


def report_markdown(result: StudyResult) -> str:
    """The study's report: what was run, the tables and plots, and what they show."""
    c = result.config
    failed = [r for r in result.rows if r.failure]
    out = []
    if c.forced:
        out += [f"**Reference forced** (`--force-reference`): `{c.reference_label}` is not this system's model: "
                + "; ".join(c.forced) + ". The errors below include that difference, not only the coupling error.",
                ""]
    out += [f"# Coupling-step study: {c.system.name}", ""]
    out += [f"Run on {date.today().isoformat()}, {platform.node()} ({os.cpu_count()} cores), "
            f"{result.wall_s:.1f} s in all.", ""]
    out += ["## What was run", "",
            f"- System `{c.system.name}`: " + ", ".join(f"`{x.name}` ({x.fmu.name})" for x in c.system.components) + ".",
            f"- Interval [{c.start:g}, {c.stop:g}] s; macro steps H = " + ", ".join(f"{h:g}" for h in c.steps) + " s.",
            "- Schemes: " + ", ".join(f"`{s.label}`" for s in c.schemes)
            + (f"; Gauss-Seidel order {','.join(c.order)}" if c.order else "; Gauss-Seidel in system order") + ".",
            _error_line(result),
            "- Parameters (the .ssp's values and `--set`; the reference gets those it has): "
            + "; ".join(f"`{x.name}`: " + (", ".join(f"{k} = {v:g}" for k, v in sorted(x.parameters.items())) or "defaults")
                        for x in c.system.components) + ".",
            f"- {result.count_text()}.", *_warnings_lines(result.rows), ""]
    if result.reference_failure:
        out += [f"**The reference failed**: {result.reference_failure}. No errors could be computed.", ""]
    if result.self_reference is not None:
        out += self_reference_section(result)
    if result.picture is not None:
        out += ["## The model", "",
                f"The monolithic `{c.reference_label}` solution the runs are compared with: the body's position "
                f"and velocity" + (", and the field u(x, t) with the body's path" if result.picture.field is not None
                                   else "") + f" (every {PICTURE_STEP:g} s).", "",
                "![the body](model_motion.png)", ""]
        if result.picture.field is not None:
            out += ["![the field](model_field.png)", ""]
    out += ["## Errors", "", "![error against step](error_vs_step.png)", "",
            "![error against cost](error_vs_cost.png)", ""]
    steps = sorted(c.steps, reverse=True)
    err = {(r.scheme, r.step): r for r in result.rows}
    for output in c.compare:
        if len(c.compare) > 1:
            out += [f"Max error of `{output}`:", ""]
        out += [_table(["scheme", *[f"H = {h:g}" for h in steps]],
                       [[s.label, *[("FAILED" if err[(s, h)].failure else _fmt(err[(s, h)].error(output).max))
                                    for h in steps]] for s in c.schemes]), ""]
    out += _unresolved_lines(result)
    out += ["## Convergence orders", "",
            "Least-squares slope of log(max error) on log(H) over the asymptotic range (from the "
            "smallest steps up, while the local orders stay within 0.3 of their mean). Theory with "
            "direct feedthrough: O(H^(k+1)) for extrapolation order k, capped at 2 where the FMUs "
            "hold inputs constant within a step, not where the master sets the polynomial itself "
            "(inputs with _der1/_der2 beside them, our FMUs; `averages` in a scheme's name switches "
            "that off); with the naive exchange under Jacobi the feedthrough output lags one step, "
            "so 1 (Gauss-Seidel: see below). For k = 2 with polynomials on the MOL system the kinks "
            "of u(q(t)) where q crosses a grid node (linear interpolation) keep the order below 3.", ""]
    if not result.orders_sound:
        out += ["**These orders are not sound**: the self reference's finest levels are not in the asymptotic "
                "range (see \"The self reference\"), so its error is not known well enough to trust slopes "
                "measured against it. They are shown for inspection only; refine further (`--self-halvings`) "
                "or compare with a reference of known accuracy.", ""]
    for output in c.compare:
        rows, agree = [], 0
        mine = [o for o in result.orders if o.output == output]
        for o in mine:
            theory = theory_order(o.scheme, _polynomial(result, o.scheme))
            verdict = "-" if o.order is None else ("agrees" if abs(o.order - theory) <= ORDER_AGREEMENT else "differs")
            if not result.orders_sound and o.order is not None:
                verdict = "not sound"
            agree += verdict == "agrees"
            rows.append([o.scheme.label, _fmt(o.order, 3), str(theory), verdict,
                         ", ".join(f"{h:g}" for h in o.steps_used)])
        if len(c.compare) > 1:
            out += [f"Orders of `{output}`:", ""]
        out += [_table(["scheme", "measured", "theory", "", "steps used"], rows), ""]
        if result.orders_sound:
            out += [f"{agree} of {len(mine)} fitted orders agree with the theory within {ORDER_AGREEMENT}.", ""]
    exchange_lines = _comparisons(result, "exchange", ExchangeMode.ORDERED, ExchangeMode.NAIVE)
    if exchange_lines:
        out += ["## Exchange: ordered against naive", "",
                "The ordered exchange reads the fluid's u_q after setting its q; the naive one "
                "(FMPy's simulate_ssp, libcosim) reads it first, so with Jacobi u_q is evaluated at the "
                "previous q. Gauss-Seidel sets each stepped component's inputs to the newest known or "
                "predicted values before the exchange, so there the naive read costs much less.", "",
                *exchange_lines, ""]
    ordering_lines = _comparisons(result, "algorithm", Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL)
    if ordering_lines:
        order = ",".join(c.order) if c.order else ",".join(x.name for x in c.system.components)
        out += ["## Ordering: Jacobi against Gauss-Seidel", "",
                f"Gauss-Seidel steps the components in the order {order}. The fluid's state does not "
                "depend on q, so the ordering acts only through the values exchanged: fluid first, the "
                "body is held at u(q_hat, t_k+1) with q_hat predicted; body first, the result equals "
                "Jacobi's.", "", *ordering_lines, ""]
    if any(r.balance for r in result.rows):
        out += balance_section(result)
    if result.budget:
        out += budget_section(result)
    if result.adaptive:
        out += adaptive_section(result)
    if failed:
        out += ["## Failed runs", "", _table(["scheme", "H", "why"],
                                             [[r.scheme.label, f"{r.step:g}", r.failure or ""] for r in failed]), ""]
    out += ["## Files", "", "- `errors.csv`: one row per run (`status`, `message` say why a run failed; `reference` "
            "names the reference; `wall_s`: the whole run, loading the FMUs and the time the machine gave to "
            "other work included; `warm_step_s`: the cost of the macro steps in a warm process: the steps after "
            "the first 10 % in 5 blocks, the median block's CPU time per step times the number of steps, which is "
            "their wall time on an idle machine; `error_max[OUTPUT]`, `error_rms[OUTPUT]` per compared output).",
            "- `orders.csv`: fitted order per scheme and compared output, with the theory, the steps used, the local "
            "orders and whether the reference makes them sound."]
    if result.budget:
        out += ["- `budget.csv`: coupling and discretisation error per n, scheme and step."]
    if result.adaptive:
        out += ["- `adaptive.csv`: one row per adaptive run (tolerance, errors, cost, accepted and rejected steps)."]
    return "\n".join(out) + "\n"


def _error_line(result: StudyResult) -> str:
    """What the error is measured against."""
    c = result.config
    outputs = ", ".join(f"`{o}`" for o in c.compare)
    head = f"- Error: max and RMS over the communication points of |output - reference| for {outputs}"
    if c.compare == ("body.q",) and result.self_reference is None and not c.reference_label.startswith("file"):
        head = "- Error: max and RMS over the communication points of |body.q - q|"
    if result.self_reference is not None:
        limit = result.self_reference
        return (f"{head} against the co-simulation's own limit (`self`): `{limit.scheme}` at H = "
                + ", ".join(f"{h:g}" for h in limit.steps) + f" s, Richardson-extrapolated (runs: "
                f"{_fmt(result.reference_wall_s)} s in all; see \"The self reference\").")
    if c.reference_label.startswith("file"):
        return f"{head} against the table `{c.reference_label[5:]}` (`--reference`), read by a cubic spline."
    return (f"{head} against the monolithic `{c.reference_label}` reference (scipy solve_ivp, rtol 1e-10; solved in "
            f"{_fmt(result.reference_wall_s)} s). The body reaches q = {_fmt(result.reference_q_max, 4)} m.")


def self_reference_section(result: StudyResult) -> list[str]:
    """The refinement behind ``--reference self``: changes, ratios, order, verdict, error."""
    limit = result.self_reference
    assert limit is not None
    out = ["## The self reference", "",
           f"The reference is the co-simulation's own limit as H -> 0: `{limit.scheme}` run at h_0 = "
           f"{limit.steps[0]:g} s (the finest step of the sweep) and {len(limit.steps) - 1} halvings down to "
           f"{limit.steps[-1]:g} s. Per output, d_j is the largest change between levels j-1 and j at the "
           "communication points of h_0, R_j = d_(j-1) / d_j the successive ratios and p = log2 of the last "
           "ratio the observed order. The finest levels are in the asymptotic range (Roache's grid convergence "
           f"index check) when the earlier ratios match 2^p within {RATIO_MATCH:.0%}; then the reference is the "
           "Richardson extrapolation y_J + (y_J - y_(J-1)) / (2^p - 1) of the two finest levels, its estimated "
           "error the largest change of that extrapolation from the one a level coarser, and GCI_fine = "
           f"{SAFETY_FACTOR:g} max|y_J - y_(J-1)| / (2^p - 1) bounds the finest level's own error. Outside the "
           "range the reference is the finest level unextrapolated, its estimated error the last change d_J.", ""]
    rows = []
    for output, r in limit.refinements.items():
        rows.append([f"`{output}`", ", ".join(_fmt(d) for d in r.changes), ", ".join(_fmt(x) for x in r.ratios),
                     _fmt(r.order, 3), _fmt(r.error_estimate), _fmt(r.gci), r.verdict])
    out += [_table(["output", "changes d_j", "ratios R_j", "observed p", "estimated error", "GCI_fine", "verdict"],
                   rows), ""]
    if limit.asymptotic:
        out += ["Every compared output's finest levels are in the asymptotic range: the errors below are "
                "measured against an extrapolated limit whose own error is the estimate above.", ""]
    else:
        out += ["**Not in the asymptotic range** for " + ", ".join(f"`{o}`" for o, r in limit.refinements.items()
                                                                  if not r.asymptotic)
                + ": the refinement does not converge regularly at its finest levels (kinks in the signals, an "
                "FMU's internal tolerance, or steps still too coarse), so the estimated error is only the last "
                "change and the fitted orders below are not sound.", ""]
    return out


def _unresolved_lines(result: StudyResult) -> list[str]:
    """Runs whose error is within ten times the self reference's estimated error."""
    if result.self_reference is None:
        return []
    close = [(r, o) for r in result.rows if not r.failure for o, ref in result.self_reference.refinements.items()
             if r.error(o).max < 10 * ref.error_estimate]
    if not close:
        return ["Every error is at least ten times the self reference's estimated error.", ""]
    return [f"{len(close)} errors are below ten times the self reference's estimated error and are not resolved "
            "by it, e.g. `" + close[0][0].scheme.label + f"` at H = {close[0][0].step:g} ({close[0][1]}).", ""]


def _warnings_lines(rows: Sequence[RunRow]) -> list[str]:
    """How many runs had FMU warnings, with one example."""
    warned = [r for r in rows if r.warnings]
    if not warned:
        return []
    return [f"- {len(warned)} runs logged FMU warnings, e.g. `{warned[0].warnings[0]}`."]


def adaptive_section(result: StudyResult) -> list[str]:
    """Adaptive runs: error against TOL, and against a fixed step of the same cost."""
    out = ["## Adaptive macro step", "",
           "Each step's estimate must stay within TOL (per step: the mismatch integrated over the step); "
           "rejected steps are rolled back. Estimators: `interface` (the interface values at the step's "
           "end against the extrapolation's prediction), `balance` (the step's balance residual); with a "
           "ripple time tau the signed estimates are summed with memory tau first, so that a ripple whose "
           "errors cancel within tau does not count. Error against the same reference.", "",
           "![error against cost](error_vs_cost.png)", ""]
    fixed = {s: sorted(((r.do_steps, r.error_max) for r in rows), key=lambda x: x[0])
             for s, rows in _series(result).items()}
    rows, losing, kinks_may_explain = [], [], False
    for a in result.adaptive:
        if a.failure:
            rows.append([a.scheme.label, a.series, f"{a.tolerance:g}", "FAILED", "-", "-", "-", "-"])
            continue
        same_cost = _interpolate_loglog(fixed.get(a.scheme, []), a.do_steps)
        ratio = None if same_cost is None else round(a.error_max / same_cost, 2)  # as shown
        rows.append([a.scheme.label, a.series, f"{a.tolerance:g}", _fmt(a.error_max),
                     _fmt(a.error_max / a.tolerance, 2),
                     str(a.do_steps), f"{a.rejected} of {a.accepted + a.rejected}",
                     "-" if ratio is None else f"{ratio:.2f}"])
        if ratio is not None and ratio > 1.0:
            losing.append(f"{a.scheme.label} ({a.series}) at TOL {a.tolerance:g}: {ratio:.2f}x")
            kinks_may_explain |= (a.scheme.extrapolation >= 2 and a.ripple_time == 0
                                  and a.smooth_estimate is SmoothEstimate.OFF)
    out += [_table(["scheme", "estimator", "TOL", "max error", "error / TOL", "doSteps", "rejected",
                    "error / fixed-step error at equal doSteps"], rows), "",
            "The last column interpolates the fixed-step errors (log-log) at the adaptive run's number of "
            "doSteps, to two decimals; below 1 the adaptive run is more accurate for the same number of doSteps "
            "('-': outside the fixed steps' range).", ""]
    if losing:
        advice = (" Where extrapolation of order 2 meets an interface with kinks (a grid read by linear "
                  "interpolation), the estimate from the interface values follows the kinks, whose errors cancel "
                  "on a uniform step: estimate from the FMU's smooth companion output where it has one "
                  "(`--adaptive-smooth-estimates auto`, the default), or try a ripple time of about the kinks' "
                  "spacing in time (`--adaptive-ripple-times 0,0.1`; docs/adaptive.md, \"Ripple filter\")."
                  if kinks_may_explain else
                  " A loss of a few percent at a loose TOL means the solution leaves the step little to adapt "
                  "to at that cost (advection-msd, the hold at TOL 3e-2: replayed step profiles do no better "
                  "than the uniform step; docs/adaptive.md, \"At loose TOL\"): a fixed step is as good there.")
        out += ["A fixed step of the same cost was more accurate for: " + "; ".join(losing) + "." + advice, ""]
    return out


def balance_section(result: StudyResult) -> list[str]:
    """The balance residual per run: largest per step, its order in H, and the sum."""
    name = next(r.balance.name for r in result.rows if r.balance)
    steps = sorted(result.config.steps, reverse=True)
    cell = {(r.scheme, r.step): r.balance for r in result.rows if r.balance and not r.failure}
    out = [f"## Balance: `{name}`", "",
           "What one component received minus what the other handed over, per step (the system's "
           "balance; advection-msd: the momentum the fluid hands the body, N s, 0 for an exact exchange). "
           "Largest |residual| of a step, then (last columns) the fitted order of that largest value and the "
           "sum over the run. Theory: O(H^(k+2)) per step where u(q(t)) is smooth; the largest steps are "
           "where q crosses a grid node or leaves [0, L], and fall at order 2.", ""]
    rows = []
    for s in result.config.schemes:
        mine = [(h, cell[(s, h)]) for h in steps if (s, h) in cell]
        order = None
        if len(mine) >= 2 and all(b.largest > 0 for _, b in mine):
            order, _, _ = asymptotic_fit([h for h, _ in mine], [b.largest for _, b in mine])
        rows.append([s.label, *[_fmt(cell[(s, h)].largest) if (s, h) in cell else "-" for h in steps],
                     _fmt(order, 3), _fmt(mine[-1][1].total) if mine else "-"])
    out += [_table(["scheme", *[f"H = {h:g}" for h in steps], "order", "sum, smallest H"], rows), ""]
    return out


def _interpolate_loglog(points: Sequence[tuple[int, float]], x: float) -> float | None:
    """Log-log interpolation of (cost, error) points at cost x; None outside their range."""
    pts = [(c, e) for c, e in points if c > 0 and e > 0]
    for (c0, e0), (c1, e1) in zip(pts, pts[1:]):
        if c0 <= x <= c1 and c1 > c0:
            w = math.log(x / c0) / math.log(c1 / c0)
            return math.exp((1 - w) * math.log(e0) + w * math.log(e1))
    return None


def budget_section(result: StudyResult) -> list[str]:
    """The error budget: coupling error beside the MOL's spatial error, per n."""
    ns = sorted(result.discretisation)
    steps = sorted(result.config.steps, reverse=True)
    out = ["## Error budget", "",
           "Coupling error: co-simulation against `pde-ode` with the same n. Discretisation error: "
           f"`pde-ode` against `characteristics` (the exact field), max over a {BUDGET_GRID:g} s grid. "
           "Both in max |q error| (m).", "", "![error budget](error_budget.png)", ""]
    schemes = list(dict.fromkeys(b.scheme for b in result.budget))
    cell = {(b.n, b.scheme, b.step): b for b in result.budget}
    rows = []
    for n in ns:
        for s in schemes:
            rows.append([str(n), _fmt(result.discretisation[n]), s.label,
                         *[_fmt(cell[(n, s, h)].coupling) if (n, s, h) in cell else "-" for h in steps]])
    out += [_table(["n", "discretisation", "scheme", *[f"coupling, H = {h:g}" for h in steps]], rows), ""]
    if len(ns) >= 2:
        ratios = [result.discretisation[a] / result.discretisation[b] for a, b in zip(ns, ns[1:])
                  if result.discretisation[b] > 0]
        out += ["The discretisation error falls by " + ", ".join(f"{r:.2f}" for r in ratios)
                + " per doubling of n (first-order upwind: 2).", ""]
    for s in schemes:
        parts, coupling_everywhere = [], []
        for n in ns:
            below = [h for h in steps if (n, s, h) in cell and not cell[(n, s, h)].failure
                     and cell[(n, s, h)].coupling < result.discretisation[n]]
            if below:
                parts.append(f"for H <= {below[0]:g} at n = {n}")
            else:
                coupling_everywhere.append(str(n))
        text = f"- {s.label}: the discretisation error dominates " + ", ".join(parts) if parts \
            else f"- {s.label}: the discretisation error never dominates"
        if coupling_everywhere:
            text += f"; the coupling error dominates at every step studied for n = {', '.join(coupling_everywhere)}"
        out.append(text + ".")
    return out + [""]
