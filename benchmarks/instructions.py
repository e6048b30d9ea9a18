"""Instruction counts (callgrind) of the benchmark's run, which load from elsewhere does not change:

    .venv/bin/python benchmarks/instructions.py [--build-dir build]

- per macro step, the master (``worker.py`` kind ``master``) and the minimal FMPy loop (kind
  ``minimal``) on advection-msd at H = 0.01: the count of a 1300-step run less that of a
  300-step run, over 1000; and, inside that, the instructions of the FMI calls themselves
  (ctypes' ``PyCFuncPtr_call``, inclusive: the FMUs' Python runs inside them);
- the whole ``orchestrator run advection-msd --step 0.01 --stop T --output FILE`` process, with
  Python's bytecode cache (as item 6 of ``run.py`` runs it): per step the same difference, and
  the fixed part (start-up, imports, loading, writing, exit) = the 300-step count less 300 steps.

Prints a Markdown table. Each callgrind run takes about a minute on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SSP = "ssp/advection-msd.ssp"
SHORT, LONG = 3, 13  #: stop times (s) of the two runs: 300 and 1300 steps of 0.01 s


def environment() -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def callgrind(command: list[str], out: Path) -> tuple[int, int]:
    """Instructions of the whole process, and those inside ctypes foreign calls (inclusive)."""
    done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *command], cwd=REPO,
                          env=environment(), capture_output=True, text=True, timeout=3600)
    total = re.search(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or total is None:
        raise SystemExit(f"callgrind failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    annotated = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(out)], capture_output=True,
                               text=True).stdout
    calls = re.search(r"^\s*([\d,]+)\s.*:PyCFuncPtr_call\b", annotated, re.MULTILINE)
    return int(total.group(1)), int(calls.group(1).replace(",", "")) if calls else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--build-dir", type=Path, default=REPO / "build")
    args = parser.parse_args()
    ssp = str((args.build_dir / SSP).resolve())
    steps = {stop: round(stop / 0.01) for stop in (SHORT, LONG)}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for kind in ("master", "minimal"):
            worker = [sys.executable, "benchmarks/worker.py"]
            spec = {"kind": kind, "ssp": ssp, "step": 0.01}
            subprocess.run([*worker, json.dumps({**spec, "stop": 0.1})], cwd=REPO, env=environment(),
                           capture_output=True)  # the bytecode cache: no compiling inside the counted runs
            counts = {stop: callgrind([*worker, json.dumps({**spec, "stop": stop})], work / f"{kind}.{stop}")
                      for stop in steps}
            per = [(counts[LONG][j] - counts[SHORT][j]) / (steps[LONG] - steps[SHORT]) for j in (0, 1)]
            rows.append(f"| {kind} (worker.py), per macro step | {per[0]:,.0f} | {per[1]:,.0f} | {per[0] - per[1]:,.0f} |")
        run = [sys.executable, "-m", "orchestrator", "--build-dir", str(args.build_dir), "run", "advection-msd",
               "--step", "0.01", "--output", str(work / "run.csv")]
        subprocess.run([*run, "--stop", "0.1"], cwd=REPO, env=environment(), capture_output=True)  # the bytecode cache
        counts = {stop: callgrind([*run, "--stop", str(stop)], work / f"run.{stop}") for stop in steps}
        per = [(counts[LONG][j] - counts[SHORT][j]) / (steps[LONG] - steps[SHORT]) for j in (0, 1)]
        rows.append(f"| orchestrator run, per macro step | {per[0]:,.0f} | {per[1]:,.0f} | {per[0] - per[1]:,.0f} |")
        fixed = counts[SHORT][0] - steps[SHORT] * per[0]
        rows.append(f"| orchestrator run, fixed part (start-up, imports, loading, exit) | {fixed:,.0f} | | |")
    print("| instructions (callgrind) | total | in FMI calls | outside them |")
    print("|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
