"""The output-derivative comparison of docs/output-derivatives.md: the extrapolation from the
FMUs' output derivatives (``--derivatives auto`` and ``outputs``) against the history's, on the
built-in systems against their monolithic references (max |body.q error|), at fixed steps
(errors and fitted orders) and with the adaptive step (doSteps and errors for a tolerance).

    python -m orchestrator.studies.derivatives --output-dir build/derivatives [--fmi 2|3]

writes ``derivatives.md`` (the tables) and ``derivatives.csv`` (one row per run) into the folder.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import sys
from dataclasses import astuple, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import OrchestratorError
from ..master.adaptive import StepControl
from ..master.algorithms import Algorithm
from ..master.execution import MasterOptions, simulate
from ..master.extrapolation import Derivatives
from ..references import models as references
from ..references.choice import choose
from ..references.compare import error_against
from ..results import atomic_paths
from ..systems.fmu_store import DEFAULT_BUILD_DIR, FmiVersion
from ..systems.ssp import builtin_ssp, read_ssp
from ..systems.system import Endpoint, System
from .report import _interpolate_loglog
from .runners import LocalRunner
from .study import asymptotic_fit, captured_warnings, reference_overrides

STEPS = (0.2, 0.1, 0.05, 0.025, 0.0125)
TOLERANCES = (1e-3, 1e-4, 1e-5)
ORDERS = (1, 2)


@dataclass(frozen=True)
class Case:
    """A built-in system with parameter values, an interval [0, stop] and the macro steps."""

    label: str
    system: str
    parameters: tuple[tuple[str, float], ...] = ()
    stop: float = 50.0
    steps: tuple[float, ...] = STEPS
    algorithms: tuple[Algorithm, ...] = tuple(Algorithm)
    adaptive: bool = True  #: also runs with the adaptive step at TOLERANCES (Jacobi)

    def system_of(self, build_dir: str, fmi: FmiVersion = FmiVersion.FMI2) -> System:
        packed = read_ssp(builtin_ssp(self.system, Path(build_dir), fmi))
        return packed.with_parameters({Endpoint.parse(name): value for name, value in self.parameters})


#: The one-way systems, and advection-msd with two-way coupling (the fluid's state depends on the
#: body's q: its moving-q steps take longer, hence the shorter interval and Jacobi only).
CASES = (Case("wave-msd", "wave-msd"), Case("advection-msd", "advection-msd"),
         Case("advection-msd, fluid.two_way = 1, [0, 10] s", "advection-msd", (("fluid.two_way", 1),), 10.0,
              STEPS[1:], (Algorithm.JACOBI,), adaptive=False))


@dataclass(frozen=True)
class Outcome:
    """What a run measured."""

    error: float  #: max |body.q error| against the system's monolithic reference, m
    do_steps: int
    rejected: int  #: rejected adaptive steps
    balance: float  #: the largest per-step residual of the system's balance (NaN: none), N s
    from_derivatives: str  #: the signals extrapolated from their output derivatives


@functools.lru_cache(maxsize=None)
def reference(case: Case, build_dir: str) -> references.ReferenceSolution:
    """The monolithic reference of a case (solved once per process)."""
    system = case.system_of(build_dir)
    model = choose(system, None, None).source
    return references.solve(model, stop=case.stop, overrides=dict(reference_overrides(system, model)))


@dataclass(frozen=True)
class Run:
    """One co-simulation of the comparison: a fixed ``step`` or an adaptive ``tolerance``."""

    case: Case
    build_dir: str
    algorithm: Algorithm
    k: int
    derivatives: Derivatives
    step: float | None = None
    tolerance: float | None = None
    fmi: FmiVersion = FmiVersion.FMI2

    def run(self) -> Outcome:
        options = MasterOptions(step=self.step or 1.0, algorithm=self.algorithm, extrapolation=self.k,
                                derivatives=self.derivatives)
        control = StepControl(self.tolerance) if self.tolerance is not None else None
        with captured_warnings():  # the fluid's "outside [0, L]" notice, once per run
            result = simulate(self.case.system_of(self.build_dir, self.fmi), options, start=0.0, stop=self.case.stop,
                              control=control)
        rejected = result.adaptive.rejected if result.adaptive is not None else 0
        balance = max((float(np.max(np.abs(r))) for r in result.balance_residuals().values()), default=math.nan)
        return Outcome(error_against(result, reference(self.case, self.build_dir)).max, result.stats.do_steps,
                       rejected, balance, ", ".join(result.derivatives))


def runs(build_dir: str, fmi: FmiVersion = FmiVersion.FMI2) -> list[Run]:
    """Every run of the comparison, with the FMUs of edition ``fmi``."""
    fixed = [Run(c, build_dir, a, k, d, step=h, fmi=fmi) for c in CASES for a in c.algorithms for k in ORDERS
             for d in Derivatives for h in c.steps]
    adaptive = [Run(c, build_dir, Algorithm.JACOBI, k, d, tolerance=tol, fmi=fmi) for c in CASES if c.adaptive
                for k in ORDERS for d in Derivatives for tol in TOLERANCES]
    return fixed + adaptive


def tables(tasks: Sequence[Run], outcomes: Sequence[object]) -> str:
    """The markdown tables: per case the errors at fixed steps with their fitted order (and the
    balance's largest residual where there is one), then the adaptive runs."""
    done = dict(zip(tasks, outcomes))
    build_dir, fmi = tasks[0].build_dir, tasks[0].fmi
    lines = []
    for case in CASES:
        grid = [[[done[Run(case, build_dir, a, k, d, step=h, fmi=fmi)] for h in case.steps] for d in Derivatives]
                for a in case.algorithms for k in ORDERS]
        balances = any(isinstance(o, Outcome) and not math.isnan(o.balance)
                       for rows in grid for row in rows for o in row)
        header = "| algorithm | k | derivatives | " + " | ".join(f"H = {h:g}" for h in case.steps) + " | order |"
        lines += [f"### {case.label}: max |body.q error|", "", header, "|---" * (len(case.steps) + 4) + "|"]
        keys = [(a, k) for a in case.algorithms for k in ORDERS]
        for (a, k), rows in zip(keys, grid):
            for d, row in zip(Derivatives, rows):
                errors = [o.error if isinstance(o, Outcome) else math.nan for o in row]
                order, _, _ = asymptotic_fit(case.steps, errors)
                lines.append(f"| {a.value} | {k} | {d.value} | " + " | ".join(f"{e:.2e}" for e in errors)
                             + f" | {'-' if order is None else format(order, '.2f')} |")
        if balances:
            lines += ["", f"{case.label}: the largest per-step momentum residual (N s)", "",
                      header.replace(" order |", ""), "|---" * (len(case.steps) + 3) + "|"]
            for (a, k), rows in zip(keys, grid):
                for d, row in zip(Derivatives, rows):
                    lines.append(f"| {a.value} | {k} | {d.value} | " + " | ".join(
                        f"{o.balance:.2e}" if isinstance(o, Outcome) else "failed" for o in row) + " |")
        lines.append("")
    lines += ["### Adaptive step (Jacobi): doSteps / rejected steps / max |body.q error| (error over the "
              "history's at the same doSteps)", "",
              "| system | k | derivatives | " + " | ".join(f"TOL {tol:g}" for tol in TOLERANCES) + " |",
              "|---" * (len(TOLERANCES) + 3) + "|"]
    for case in (c for c in CASES if c.adaptive):
        for k in ORDERS:
            row = {d: [done[Run(case, build_dir, Algorithm.JACOBI, k, d, tolerance=tol, fmi=fmi)]
                       for tol in TOLERANCES] for d in Derivatives}
            history = sorted((o.do_steps, o.error) for o in row[Derivatives.HISTORY] if isinstance(o, Outcome))
            for d, outcomes_of_d in row.items():
                cells = []
                for o in outcomes_of_d:
                    if not isinstance(o, Outcome):
                        cells.append("failed")
                        continue
                    same_cost = _interpolate_loglog(history, o.do_steps)
                    ratio = "-" if same_cost is None else f"{o.error / same_cost:.2f}"
                    cells.append(f"{o.do_steps} / {o.rejected} / {o.error:.2e} ({ratio})")
                lines.append(f"| {case.label} | {k} | {d.value} | " + " | ".join(cells) + " |")
    used = sorted({o.from_derivatives for o in outcomes if isinstance(o, Outcome) and o.from_derivatives})
    return "\n".join(lines + ["", "Signals extrapolated from output derivatives: " + "; ".join(used)]) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.studies.derivatives",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--output-dir", required=True, help="folder for derivatives.md and derivatives.csv")
    parser.add_argument("--build-dir", default=str(DEFAULT_BUILD_DIR), help="where the FMUs and .ssp files are")
    parser.add_argument("--fmi", choices=[v.value for v in FmiVersion], default=FmiVersion.FMI2.value,
                        help="the FMUs' edition: 2 (FMI 2.0, the default) or 3 (FMI 3.0)")
    parser.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    args = parser.parse_args(argv)
    tasks = runs(args.build_dir, FmiVersion(args.fmi))
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        outcomes = LocalRunner(args.jobs).map(tasks, "runs")
    except OrchestratorError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 1
    with atomic_paths(out / "derivatives.md", out / "derivatives.csv") as (md, table):
        md.write_text(tables(tasks, outcomes))
        with open(table, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["system", "algorithm", "k", "derivatives", "step", "tolerance", "error_max", "do_steps",
                             "rejected", "balance_residual_max", "from_derivatives", "failure"])
            for t, o in zip(tasks, outcomes):
                measured = list(astuple(o)) + [""] if isinstance(o, Outcome) else ["", "", "", "", "", o.message]
                writer.writerow([t.case.label, t.algorithm.value, t.k, t.derivatives.value, t.step or "",
                                 t.tolerance or "", *measured])
    print(f"{len(tasks)} runs; wrote {out / 'derivatives.md'}, {out / 'derivatives.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
