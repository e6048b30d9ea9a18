"""``orchestrator demo``: the paper's coupled PDE-ODE case as co-simulation, against pde-ode.

Runs advection-msd on t in [0, 50] with several coupling schemes at H = 0.2, 0.1, 0.05 and
prints the max error of body.q against the monolithic pde-ode reference and the fitted order.
Writes ``errors.csv``, one run and the reference as CSV and PNG into the output folder.
"""

from __future__ import annotations

import csv
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import references
from .algorithms import Algorithm, Iteration
from .compare import error_against, fitted_order
from .exchange import ExchangeMode
from .execution import MasterOptions, simulate
from .fmu_store import fmu_dir
from .results import atomic_paths, plot_motion, write_csv
from .system import BuiltinSystem

STOP = 50.0
STEPS = (0.2, 0.1, 0.05)
SCHEMES: dict[str, MasterOptions] = {
    "jacobi, hold (k=0), ordered": MasterOptions(step=1.0),
    "jacobi, linear (k=1), ordered": MasterOptions(step=1.0, extrapolation=1),
    "jacobi, quadratic (k=2), ordered": MasterOptions(step=1.0, extrapolation=2),
    "jacobi, linear (k=1), naive": MasterOptions(step=1.0, extrapolation=1, exchange=ExchangeMode.NAIVE),
    "gauss-seidel fluid,body, hold": MasterOptions(step=1.0, algorithm=Algorithm.GAUSS_SEIDEL,
                                                   order=("fluid", "body")),
    "iterated (trapezoidal), tol 1e-10": MasterOptions(step=1.0, iteration=Iteration(1e-10)),
}


def run_demo(out_dir: Path, build_dir: Path) -> int:
    """Run the demo, print the table, write the files; return the exit status."""
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir(build_dir))
    # Every run's fluid logs the clamp once; the excursion is reported once below instead.
    logging.getLogger("orchestrator.fmu").setLevel(logging.ERROR)
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=STOP)
    print(f"advection-msd on [0, {STOP:g}] s against the monolithic pde-ode reference "
          f"(solve_ivp {reference.method}, rtol {reference.rtol:g}; {reference.wall_s:.2f} s); "
          f"body reaches q = {reference.q_max:.3f} m (domain [0, 1], clamped)")
    print(f"{'scheme':38s}" + "".join(f"  H={h:<9g}" for h in STEPS) + "  order")
    rows = []
    for label, options in SCHEMES.items():
        errors = []
        for H in STEPS:
            result = simulate(system, replace(options, step=H), stop=STOP)
            error = error_against(result, reference)
            errors.append(error.max)
            rows.append((label, H, error.max, error.rms, result.wall_s))
        print(f"{label:38s}" + "".join(f"  {e:<11.3e}" for e in errors) + f"  {fitted_order(STEPS, errors):.2f}")
    with atomic_paths(out_dir / "errors.csv") as (tmp,):
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["scheme", "step", "error_max", "error_rms", "wall_s"])
            writer.writerows([label, repr(H), repr(e_max), repr(e_rms), f"{wall:.4f}"]
                             for label, H, e_max, e_rms, wall in rows)
    result = simulate(system, MasterOptions(step=0.05, extrapolation=1), stop=STOP)
    rec = result.recorder
    times = np.linspace(0.0, STOP, 5001)
    ref = reference.sample(times)
    names = ("advection-msd.csv", "advection-msd.png", "pde-ode.csv", "pde-ode.png")
    with atomic_paths(*(out_dir / n for n in names)) as (run_csv, run_png, ref_csv, ref_png):
        write_csv(run_csv, ["time", *rec.columns], [rec.times, *rec.values.T])
        plot_motion(run_png, rec.times, rec.column("body.q"), rec.column("body.qdot"),
                    "advection-msd co-simulation: jacobi, linear extrapolation, H = 0.05")
        write_csv(ref_csv, ["time", "q", "qdot", "u_q"], [times, ref["q"], ref["qdot"], ref["u_q"]])
        plot_motion(ref_png, times, ref["q"], ref["qdot"], "monolithic pde-ode reference")
    print(f"wrote {out_dir}/errors.csv, advection-msd.csv/.png, pde-ode.csv/.png")
    return 0
