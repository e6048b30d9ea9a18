"""``make bench``: what a co-simulation costs on this machine, written to benchmarks/results/<date>.md.

    .venv/bin/python benchmarks/run.py [--build-dir build] [--output FILE] [--quick]

Measures (each contender in a fresh process, ``benchmarks/worker.py``; medians over repeats,
the contenders interleaved within each repeat and their order rotated from repeat to repeat,
so that load from elsewhere hits all of them alike; every ratio is computed within a repeat,
then its median taken):

1. the master (``orchestrator.master.execution.simulate``, H = 0.01 s, 200 s: 20,000 steps) on
   advection-msd read from its .ssp, against a minimal hand-written FMPy loop over the same two
   FMUs: time per macro step and the ratio (target <= 1.2);
2. libcosim (libcosimpy) on the same .ssp, in a process with libpython preloaded: the ratio
   libcosim / ours (target >= 4);
3. the monolithic ``pde-ode`` reference (``orchestrator.references.models.solve``) over the same 200 s;
4. cost against the number of steps (H = 0.1 ... 0.001 over 30 s) and against the fluid's n
   (20, 200, 2000; H = 0.01, 30 s), and the fluid FMU's doStep alone for each n, with the
   exponent of its cost in n (target: not faster than linear, exponent <= 1);
5. a cProfile of one run (H = 0.01, 50 s) grouped into FMI calls, Python inside the FMUs, the
   master and other, with its top entries;
6. whole processes, timed from outside (start-up, imports, loading, the run, writing, exit):
   ``orchestrator run advection-msd --step 0.01 --stop 200 --output FILE`` against libcosim
   and FMPy's ``simulate_ssp`` on the same .ssp (targets: >= 4 and > 1), and ``orchestrator
   --help`` against ``python -c 'import fmpy.fmi2'`` (target <= 2);
7. one FMI call (fmi2SetReal, fmi2DoStep, fmi2GetReal on MassSpringDamper) with the project's
   binary against pythonfmu's, in a C host and in FMPy, and in instructions under callgrind
   (``benchmarks/fmi_calls.py``).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence


import fmi_calls  # noqa: E402  (benchmarks/, beside this file)

REPO = Path(__file__).resolve().parent.parent
WORKER = REPO / "benchmarks" / "worker.py"
RESULTS = REPO / "benchmarks" / "results"
MARK = "BENCH-RESULT "

SYSTEM = "advection-msd"
H_MAIN, STOP_MAIN = 0.01, 200.0  #: items 1-3: 20,000 steps
SWEEP_STOP = 30.0  #: item 4: every H below divides 30 s into a whole number of steps
SWEEP_STEPS = (0.1, 0.03, 0.01, 0.003, 0.001)
SWEEP_N = (20, 200, 2000)
DOSTEP_STEPS = 3000  #: doSteps of the fluid alone per n (after 20 untimed ones)
PROFILE_STOP = 50.0
PROFILE_TOP = 20

TARGET_OVERHEAD = 1.2  #: master / minimal loop, per step, at most
TARGET_LIBCOSIM = 4.0  #: libcosim / ours, at least (also for whole processes)
TARGET_EXPONENT = 1.0  #: exponent of the fluid's doStep cost in n, at most
TARGET_FMPY_SSP = 1.0  #: FMPy simulate_ssp / ours, whole processes, more than
TARGET_HELP = 2.0  #: orchestrator --help / python -c 'import fmpy.fmi2', at most
STARTUP_RUNS = 3  #: runs of each start-up command per repeat of item 6 (their median counts)


# --- running workers -----------------------------------------------------------------------------

def host_environment() -> dict[str, str]:
    """This environment without LD_PRELOAD and PYTHONPATH: our FMUs' binary needs neither."""
    return {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}


def worker(spec: dict[str, Any], env: dict[str, str] | None = None, timeout: float = 900) -> dict[str, Any]:
    """Run one measurement in a fresh process and return its result."""
    done = subprocess.run([sys.executable, str(WORKER), json.dumps(spec)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)
    for line in done.stdout.splitlines():
        if line.startswith(MARK):
            return json.loads(line[len(MARK):])
    raise RuntimeError(f"worker {spec} failed (exit {done.returncode}):\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}")


def rotated(items: Sequence[Any], r: int) -> list[Any]:
    """``items`` rotated by r places: each contender takes each position in turn."""
    items = list(items)
    k = r % len(items) if items else 0
    return items[k:] + items[:k]


class Progress:
    def __init__(self) -> None:
        self.began = time.perf_counter()

    def __call__(self, text: str) -> None:
        print(f"[{time.perf_counter() - self.began:6.0f} s] {text}", file=sys.stderr, flush=True)


# --- the measurements ----------------------------------------------------------------------------

def measure_main(ssp: Path, repeats: int, repeats_libcosim: int, repeats_reference: int,
                 progress: Progress) -> list[dict[str, Any]]:
    """Items 1-3: per repeat, the master, the minimal loop, libcosim and the reference."""
    common = {"ssp": str(ssp), "step": H_MAIN, "stop": STOP_MAIN}
    libcosim_env = host_environment()
    rows = []
    for r in range(repeats):
        contenders = ["master", "minimal"]
        if r < repeats_libcosim:
            contenders.append("libcosim")
        if r < repeats_reference:
            contenders.append("reference")
        row = {}
        for kind in rotated(contenders, r):
            progress(f"main repeat {r + 1}/{repeats}: {kind}")
            row[kind] = worker({"kind": kind, **common}, env=libcosim_env if kind == "libcosim" else None)
        rows.append(row)
    return rows


def measure_sweeps(ssp: Path, repeats: int, progress: Progress) -> dict[str, Any]:
    """Item 4: the step sweep, the n sweep, the fluid's doStep alone."""
    steps_rows: list[dict[str, Any]] = []
    n_rows: list[dict[str, Any]] = []
    dostep_rows: list[dict[str, Any]] = []
    for r in range(repeats):
        row: dict[str, Any] = {}
        for H in rotated(SWEEP_STEPS, r):
            for kind in rotated(["master", "minimal"], r):
                progress(f"sweep repeat {r + 1}/{repeats}: H = {H} {kind}")
                row[f"{kind} {H}"] = worker({"kind": kind, "ssp": str(ssp), "step": H, "stop": SWEEP_STOP})
        steps_rows.append(row)
        row = {}
        for n in rotated(SWEEP_N, r):
            for kind in rotated(["master", "minimal"], r):
                progress(f"sweep repeat {r + 1}/{repeats}: n = {n} {kind}")
                row[f"{kind} {n}"] = worker({"kind": kind, "ssp": str(ssp), "step": H_MAIN, "stop": SWEEP_STOP, "n": n})
        n_rows.append(row)
        progress(f"sweep repeat {r + 1}/{repeats}: fluid doStep alone")
        dostep_rows.append(worker({"kind": "dostep", "ssp": str(ssp), "step": H_MAIN, "steps": DOSTEP_STEPS,
                                   "ns": rotated(SWEEP_N, r)}))
    return {"steps": steps_rows, "n": n_rows, "dostep": dostep_rows}


def timed(command: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall time and CPU time (user + system, all its threads) of one whole process (s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{shlex.join(command)} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def whole_commands(ssp: Path, build_dir: Path, output: Path) -> dict[str, tuple[list[str], dict[str, str] | None]]:
    """Item 6's contenders: each a command and its environment (None: ours)."""
    spec = {"ssp": str(ssp), "step": H_MAIN, "stop": STOP_MAIN, "whole": True}  # no untimed pre-imports
    return {
        "orchestrator run": ([sys.executable, "-m", "orchestrator", "--build-dir", str(build_dir), "run", SYSTEM,
                              "--step", str(H_MAIN), "--stop", f"{STOP_MAIN:g}", "--output", str(output)], None),
        "libcosim": ([sys.executable, str(WORKER), json.dumps({"kind": "libcosim", **spec})], host_environment()),
        "fmpy simulate_ssp": ([sys.executable, str(WORKER), json.dumps({"kind": "fmpy-ssp", **spec})], None),
    }


STARTUPS = {"orchestrator --help": [sys.executable, "-m", "orchestrator", "--help"],
            "import fmpy.fmi2": [sys.executable, "-c", "import fmpy.fmi2"]}


def with_bytecode_cache(env: dict[str, str] | None) -> dict[str, str]:
    """``env`` (None: this process's environment) without PYTHONDONTWRITEBYTECODE."""
    result = dict(os.environ if env is None else env)
    result.pop("PYTHONDONTWRITEBYTECODE", None)
    return result


def measure_whole(ssp: Path, build_dir: Path, repeats: int, libcosim: bool, progress: Progress) -> list[dict[str, float]]:
    """Item 6: per repeat, each whole process once (rotated) and each start-up STARTUP_RUNS times.

    As a user runs them: with Python's bytecode cache (PYTHONDONTWRITEBYTECODE unset, so our
    modules are not compiled anew in every process as a sandbox may make them), after one
    untimed run of each command that writes it."""
    rows = []
    cached = with_bytecode_cache(None)
    with tempfile.TemporaryDirectory() as folder:
        commands = whole_commands(ssp, build_dir, Path(folder) / "run.csv")
        if not libcosim:
            del commands["libcosim"]
        commands = {name: (command, with_bytecode_cache(env)) for name, (command, env) in commands.items()}
        progress("whole processes: one untimed run of each")
        for command, env in [*commands.values(), *((c, cached) for c in STARTUPS.values())]:
            timed(command, env)
        for r in range(repeats):
            row: dict[str, float] = {}
            for name in rotated(list(commands), r):
                progress(f"whole-process repeat {r + 1}/{repeats}: {name}")
                command, env = commands[name]
                row[name], row[f"{name} cpu"] = timed(command, env)
            times: dict[str, list[float]] = {name: [] for name in STARTUPS}
            for _ in range(STARTUP_RUNS):
                for name in rotated(list(STARTUPS), r):
                    times[name].append(timed(STARTUPS[name], cached)[0])
            row.update({name: median(t) for name, t in times.items()})
            rows.append(row)
    return rows


def analyse_whole(rows: list[dict[str, float]]) -> dict[str, Any]:
    """Medians of item 6 and the ratios, each computed within a repeat."""
    w: dict[str, Any] = {name: median([r[name] for r in rows]) for name in rows[0]} if rows else {}
    for key, num, den in (("libcosim_ratio", "libcosim", "orchestrator run"),
                          ("fmpy_ratio", "fmpy simulate_ssp", "orchestrator run"),
                          ("libcosim_cpu_ratio", "libcosim cpu", "orchestrator run cpu"),
                          ("fmpy_cpu_ratio", "fmpy simulate_ssp cpu", "orchestrator run cpu"),
                          ("help_ratio", "orchestrator --help", "import fmpy.fmi2")):
        if rows and num in rows[0]:
            w[key + "s"] = [r[num] / r[den] for r in rows]
            w[key] = median(w[key + "s"])
    return w


def measure_profile(ssp: Path, progress: Progress) -> dict[str, Any]:
    progress("profile")
    return worker({"kind": "profile", "ssp": str(ssp), "step": H_MAIN, "stop": PROFILE_STOP, "top": PROFILE_TOP})


# --- statistics ----------------------------------------------------------------------------------

def median(values: Sequence[float]) -> float:
    return statistics.median(values) if values else math.nan


def slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares slope of log y on log x."""
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def line_fit(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float]:
    """Least-squares (intercept, slope) of y = a + b x."""
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    return my - b * mx, b


def local_exponents(xs: Sequence[float], ys: Sequence[float]) -> list[float]:
    return [math.log(ys[i + 1] / ys[i]) / math.log(xs[i + 1] / xs[i]) for i in range(len(xs) - 1)]


def analyse(main: list[dict[str, Any]], sweeps: dict[str, Any]) -> dict[str, Any]:
    steps = main[0]["master"]["steps"]
    a: dict[str, Any] = {"steps": steps}
    master_loop = [r["master"]["loop_s"] for r in main]
    minimal_loop = [r["minimal"]["loop_s"] for r in main]
    a["master_step_us"] = median(master_loop) / steps * 1e6
    a["minimal_step_us"] = median(minimal_loop) / steps * 1e6
    a["master_total_s"] = median([r["master"]["total_s"] for r in main])
    a["minimal_total_s"] = median([r["minimal"]["total_s"] for r in main])
    a["master_setup_s"] = median([r["master"]["setup_s"] for r in main])
    a["minimal_setup_s"] = median([r["minimal"]["setup_s"] for r in main])
    a["overhead_ratios"] = [r["master"]["loop_s"] / r["minimal"]["loop_s"] for r in main]
    a["overhead_ratio"] = median(a["overhead_ratios"])
    a["overhead_total_ratio"] = median([r["master"]["total_s"] / r["minimal"]["total_s"] for r in main])
    a["q_difference"] = max(abs(r["master"]["q_end"] - r["minimal"]["q_end"]) for r in main)
    a["q_master"] = main[0]["master"]["q_end"]

    lc = [r for r in main if "libcosim" in r]
    a["libcosim_repeats"] = len(lc)
    if lc:
        a["libcosim_sim_s"] = median([r["libcosim"]["sim_s"] for r in lc])
        a["libcosim_load_s"] = median([r["libcosim"]["load_s"] for r in lc])
        a["libcosim_step_us"] = a["libcosim_sim_s"] / steps * 1e6
        a["libcosim_ratios"] = [r["libcosim"]["sim_s"] / r["master"]["total_s"] for r in lc]
        a["libcosim_ratio"] = median(a["libcosim_ratios"])
        a["libcosim_step_ratio"] = median([r["libcosim"]["sim_s"] / r["master"]["loop_s"] for r in lc])
        a["q_libcosim"] = lc[0]["libcosim"]["q_end"]

    ref = [r for r in main if "reference" in r]
    a["reference_repeats"] = len(ref)
    if ref:
        a["reference_total_s"] = median([r["reference"]["total_s"] for r in ref])
        a["reference_solve_s"] = median([r["reference"]["wall_s"] for r in ref])
        a["reference_ratios"] = [r["reference"]["total_s"] / r["master"]["total_s"] for r in ref]
        a["reference_ratio"] = median(a["reference_ratios"])
        a["reference_nfev"] = ref[0]["reference"]["nfev"]
        a["q_reference"] = ref[0]["reference"]["q_end"]

    # item 4: steps
    rows = sweeps["steps"]
    table = []
    for H in SWEEP_STEPS:
        n_steps = rows[0][f"master {H}"]["steps"]
        m = median([r[f"master {H}"]["loop_s"] for r in rows])
        f = median([r[f"minimal {H}"]["loop_s"] for r in rows])
        ratio = median([r[f"master {H}"]["loop_s"] / r[f"minimal {H}"]["loop_s"] for r in rows])
        total = median([r[f"master {H}"]["total_s"] for r in rows])
        table.append({"H": H, "steps": n_steps, "master_loop_s": m, "minimal_loop_s": f, "master_total_s": total,
                      "master_step_us": m / n_steps * 1e6, "minimal_step_us": f / n_steps * 1e6, "ratio": ratio})
    a["steps_table"] = table
    counts = [t["steps"] for t in table]
    a["steps_exponent_master"] = slope(counts, [t["master_loop_s"] for t in table])
    a["steps_fit_master"] = line_fit(counts, [t["master_loop_s"] for t in table])
    a["steps_fit_minimal"] = line_fit(counts, [t["minimal_loop_s"] for t in table])

    # item 4: n
    rows = sweeps["n"]
    dostep = sweeps["dostep"]
    n_steps = rows[0][f"master {SWEEP_N[0]}"]["steps"]
    table = []
    for n in SWEEP_N:
        m = median([r[f"master {n}"]["loop_s"] for r in rows])
        f = median([r[f"minimal {n}"]["loop_s"] for r in rows])
        ratio = median([r[f"master {n}"]["loop_s"] / r[f"minimal {n}"]["loop_s"] for r in rows])
        d = median([r["per_step_s"][str(n)] for r in dostep])
        table.append({"n": n, "steps": n_steps, "master_step_us": m / n_steps * 1e6,
                      "minimal_step_us": f / n_steps * 1e6, "ratio": ratio, "dostep_us": d * 1e6})
    a["n_table"] = table
    ns = [t["n"] for t in table]
    a["dostep_exponent"] = slope(ns, [t["dostep_us"] for t in table])
    a["dostep_local_exponents"] = local_exponents(ns, [t["dostep_us"] for t in table])
    a["master_n_exponent"] = slope(ns, [t["master_step_us"] for t in table])
    return a


# --- the report ----------------------------------------------------------------------------------

def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for package in ("numpy", "scipy", "fmpy", "pythonfmu", "libcosimpy"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "not installed"
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(), "usable_cores": usable,
            "python": platform.python_version(), **versions}


def git_info() -> dict[str, str]:
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return ""

    modified = [line[3:] for line in git("status", "--porcelain", "--untracked-files=no").splitlines() if line.strip()]
    return {"commit": git("rev-parse", "HEAD").strip() or "unknown", "subject": git("log", "-1", "--format=%s").strip(),
            "modified": ", ".join(modified) or "none"}


def us(x: float) -> str:
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def status(ok: bool) -> str:
    return "met" if ok else "not met"


def targets(a: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    rows = [("master / minimal FMPy loop, per macro step (H = 0.01, 20,000 steps)",
             f"{a['overhead_ratio']:.2f}", f"<= {TARGET_OVERHEAD}", status(a["overhead_ratio"] <= TARGET_OVERHEAD))]
    if "libcosim_ratio" in a:
        rows.append(("libcosim / ours, whole simulation (same .ssp, 20,000 steps)",
                     f"{a['libcosim_ratio']:.2f}", f">= {TARGET_LIBCOSIM}", status(a["libcosim_ratio"] >= TARGET_LIBCOSIM)))
    rows.append((f"exponent of the fluid FMU's doStep cost in n (least-squares fit over n = {', '.join(map(str, SWEEP_N))})",
                 f"{a['dostep_exponent']:.2f}", f"<= {TARGET_EXPONENT}", status(a["dostep_exponent"] <= TARGET_EXPONENT)))
    w = a.get("whole", {})
    if "libcosim_ratio" in w:
        rows.append(("libcosim / ours, whole processes (`orchestrator run`, start-up and writing the CSV included)",
                     f"{w['libcosim_ratio']:.2f}", f">= {TARGET_LIBCOSIM}", status(w["libcosim_ratio"] >= TARGET_LIBCOSIM)))
    if "fmpy_ratio" in w:
        rows.append(("FMPy simulate_ssp / ours, whole processes", f"{w['fmpy_ratio']:.2f}", f"> {TARGET_FMPY_SSP}",
                     status(w["fmpy_ratio"] > TARGET_FMPY_SSP)))
    if "help_ratio" in w:
        rows.append(("`orchestrator --help` / `python -c 'import fmpy.fmi2'`, whole processes",
                     f"{w['help_ratio']:.2f}", f"<= {TARGET_HELP}", status(w["help_ratio"] <= TARGET_HELP)))
    top = a["dostep_local_exponents"][-1]
    rows.append((f"the same, local exponent between the two largest n ({SWEEP_N[-2]} -> {SWEEP_N[-1]}; the "
                 "fixed cost of a call weighs least there)", f"{top:.2f}", f"<= {TARGET_EXPONENT}",
                 status(top <= TARGET_EXPONENT)))
    return rows


def write_report(path: Path, a: dict[str, Any], main: list[dict[str, Any]], sweeps: dict[str, Any],
                 prof: dict[str, Any], calls: dict[str, Any], info: dict[str, Any]) -> str:
    m, g = info["machine"], info["git"]
    L: list[str] = []
    add = L.append
    add(f"# Benchmarks {info['date']}")
    add("")
    add(f"- command: `{info['command']}`")
    add(f"- commit: `{g['commit']}` ({g['subject']}); files modified in the working tree: {g['modified']}")
    add(f"- run: {info['started']} to {info['finished']} ({info['duration_s']:.0f} s); FMUs built {info['fmus_built']}")
    add(f"- machine: {m['platform']}; CPU {m['cpu']}; {m['cores']} cores ({m['usable_cores']} usable)")
    add(f"- Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, FMPy {m['fmpy']}, "
        f"pythonfmu {m['pythonfmu']}, libcosimpy {m['libcosimpy']}")
    add(f"- load average (1, 5, 15 min) at start: {info['load_start']}, at end: {info['load_end']}")
    add(f"- repeats: {info['repeats']}")
    add("")
    add("## Targets")
    add("")
    add("| measure | measured | target | status |")
    add("|---|---|---|---|")
    for row in targets(a):
        add("| " + " | ".join(row) + " |")
    add("")
    add("## Summary")
    add("")
    add(summary_table(a))
    add("")
    add("## 1. The master against a minimal FMPy loop")
    add("")
    add(f"advection-msd from `{info['ssp']}`, H = {H_MAIN} s, 0 to {STOP_MAIN:g} s ({a['steps']} steps). The master: "
        "`orchestrator.master.execution.simulate(system, MasterOptions(step=0.01), stop=200)` (Jacobi, ordered exchange, "
        "zero-order hold, every output recorded). The minimal loop (benchmarks/worker.py `run_minimal`): FMPy "
        "`FMU2Slave` per FMU, per step `fluid.setReal(q, body.getReal(q))`, `body.setReal(u, fluid.getReal(u_q))`, "
        "`doStep` both, nothing recorded. Loop: from the end of initialisation to the last step; whole: "
        "instantiation to the end (the master's `simulate` call; the loop's instantiate to free).")
    add("")
    add("| repeat | master loop s | minimal loop s | ratio | master whole s | minimal whole s |")
    add("|---|---|---|---|---|---|")
    for k, r in enumerate(main):
        add(f"| {k + 1} | {r['master']['loop_s']:.3f} | {r['minimal']['loop_s']:.3f} | "
            f"{r['master']['loop_s'] / r['minimal']['loop_s']:.3f} | {r['master']['total_s']:.3f} | {r['minimal']['total_s']:.3f} |")
    add(f"| median | {a['master_step_us'] * a['steps'] / 1e6:.3f} | {a['minimal_step_us'] * a['steps'] / 1e6:.3f} | "
        f"{a['overhead_ratio']:.3f} | {a['master_total_s']:.3f} | {a['minimal_total_s']:.3f} |")
    add("")
    add(f"Per step (median): master {us(a['master_step_us'])} us, minimal loop {us(a['minimal_step_us'])} us; "
        f"ratio of whole runs {a['overhead_total_ratio']:.3f}. Set-up (instantiate + initialise, median): master "
        f"{a['master_setup_s'] * 1e3:.0f} ms, minimal loop {a['minimal_setup_s'] * 1e3:.0f} ms. body.q(200 s): "
        f"{a['q_master']!r}; largest |master - minimal| over the repeats: {a['q_difference']:.3g}"
        + (" (bit for bit the same trajectory)." if a["q_difference"] == 0 else "."))
    add("")
    add("## 2. libcosim on the same .ssp")
    add("")
    if "libcosim_ratio" in a:
        add("libcosimpy `CosimExecution.from_ssp_file` on the same file (its step from the file's annotation, 0.01 s), "
            "in a process without LD_PRELOAD or PYTHONPATH (as tests/test_ssp.py runs it). "
            "Timed: `execution.step(20000)`, one call for all steps (libcosim initialises the FMUs in the first "
            "step); loading (`from_ssp_file`: unzip, load, instantiate) apart. Ratio: libcosim's time over our "
            "whole `simulate` call (which includes instantiation) in the same repeat; also against our loop.")
        add("")
        add("| repeat | libcosim s | ours whole s | libcosim / ours |")
        add("|---|---|---|---|")
        for k, r in enumerate(x for x in main if "libcosim" in x):
            add(f"| {k + 1} | {r['libcosim']['sim_s']:.3f} | {r['master']['total_s']:.3f} | "
                f"{r['libcosim']['sim_s'] / r['master']['total_s']:.2f} |")
        add("")
        add(f"Median: libcosim {a['libcosim_sim_s']:.3f} s ({us(a['libcosim_step_us'])} us per step), "
            f"ratio {a['libcosim_ratio']:.2f} (against our loop alone: {a['libcosim_step_ratio']:.2f}); "
            f"libcosim's loading {a['libcosim_load_s']:.3f} s. body.q(200 s): libcosim {a['q_libcosim']!r} (naive "
            f"exchange), ours {a['q_master']!r} (ordered exchange).")
    else:
        add("Not run (no repeats).")
    add("")
    add("## 3. The monolithic reference")
    add("")
    if "reference_ratio" in a:
        add(f"`orchestrator.references.models.solve('pde-ode', stop=200)` (DOP853, rtol 1e-10, atol 1e-12, restarted at "
            f"every kink of the field): {a['reference_total_s']:.3f} s (median of {a['reference_repeats']}; the "
            f"integration alone {a['reference_solve_s']:.3f} s, {a['reference_nfev']} right-hand-side "
            f"evaluations); {a['reference_ratio']:.2f}x our co-simulation's whole run in the same repeat "
            f"(ratios: {', '.join(f'{x:.2f}' for x in a['reference_ratios'])}). body.q(200 s): {a['q_reference']!r}.")
    else:
        add("Not run (no repeats).")
    add("")
    add("## 4. Scaling")
    add("")
    add(f"### With the number of steps (0 to {SWEEP_STOP:g} s, n = 20)")
    add("")
    add("| H | steps | master whole s | master loop s | master us/step | minimal us/step | master / minimal |")
    add("|---|---|---|---|---|---|---|")
    for t in a["steps_table"]:
        add(f"| {t['H']} | {t['steps']} | {t['master_total_s']:.3f} | {t['master_loop_s']:.3f} | {us(t['master_step_us'])} | "
            f"{us(t['minimal_step_us'])} | {t['ratio']:.2f} |")
    add("")
    (ma, mb), (fa, fb) = a["steps_fit_master"], a["steps_fit_minimal"]
    add(f"Exponent of the master's loop time in the number of steps (least squares on logs): "
        f"{a['steps_exponent_master']:.3f}. Straight-line fit of loop time against steps: master {ma * 1e3:.0f} ms "
        f"+ {mb * 1e6:.3g} us per step, minimal loop {fa * 1e3:.0f} ms + {fb * 1e6:.3g} us per step (the fixed part: "
        "work done a bounded number of times per run inside the loop).")
    add("")
    add(f"### With the fluid's n (H = {H_MAIN}, 0 to {SWEEP_STOP:g} s, `fluid.n` set with `system.with_parameters`)")
    add("")
    add("| n | master us/step | minimal us/step | master / minimal | fluid doStep alone, us |")
    add("|---|---|---|---|---|")
    for t in a["n_table"]:
        add(f"| {t['n']} | {us(t['master_step_us'])} | {us(t['minimal_step_us'])} | {t['ratio']:.2f} | {us(t['dostep_us'])} |")
    add("")
    add(f"Fluid doStep alone: FMPy `FMU2Slave.doStep` in a loop, {DOSTEP_STEPS} steps of H = {H_MAIN} after 20 untimed, "
        f"q at its start value. Exponent of its cost in n: least squares {a['dostep_exponent']:.2f}; local "
        + ", ".join(f"n {SWEEP_N[i]} -> {SWEEP_N[i + 1]}: {e:.2f}" for i, e in enumerate(a["dostep_local_exponents"]))
        + f". The master's time per step against n: exponent {a['master_n_exponent']:.2f}.")
    add("")
    add("## 5. Where the time goes")
    add("")
    add(profile_section(prof))
    add("")
    add("## 6. Whole processes")
    add("")
    add(whole_section(a.get("whole", {}), info["whole_rows"]))
    add("")
    L.extend(fmi_calls.section(calls))
    add("## Raw data")
    add("")
    add("<details><summary>every worker's result (JSON)</summary>")
    add("")
    add("```json")
    add(json.dumps({"main": main, "sweeps": sweeps, "whole": info["whole_rows"], "fmi_calls": calls}, indent=1))
    add("```")
    add("")
    add("</details>")
    text = "\n".join(L) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return text


def whole_section(w: dict[str, Any], rows: list[dict[str, float]]) -> str:
    """Item 6 in the report: the commands, every repeat and the medians."""
    if not rows:
        return "Not run (no repeats)."
    names = list(rows[0])
    L = [f"Each command as a process of its own, timed from outside (`time.perf_counter` around "
         f"`subprocess.run`): start-up, imports, loading the FMUs, {STOP_MAIN:g} s at H = {H_MAIN} "
         f"({round(STOP_MAIN / H_MAIN)} steps), writing and exit. `orchestrator run`: `python -m orchestrator run "
         f"{SYSTEM} --step {H_MAIN} --stop {STOP_MAIN:g} --output FILE` (every output of every step to a CSV file). "
         "libcosim: `benchmarks/worker.py` kind `libcosim` (libcosimpy's `from_ssp_file` on the same .ssp and "
         "`step(20000)`, in the host environment it needs). FMPy: kind `fmpy-ssp` (`simulate_ssp` on the same "
         ".ssp). Both workers end with `os._exit` (no teardown; FMPy and libcosim unloading pythonfmu binaries "
         "has aborted processes here), ours exits normally. Start-up: `python -m orchestrator --help` and "
         f"`python -c 'import fmpy.fmi2'`, each run {STARTUP_RUNS} times per repeat, interleaved (their median). "
         "`cpu`: the process's user + system time, all threads (less sensitive to load from elsewhere than "
         "the wall time, which the targets use; libcosim's threads also wait).", "",
         "| repeat | " + " | ".join(f"{n} s" for n in names) + " |", "|---" * (len(names) + 1) + "|"]
    for k, r in enumerate(rows):
        L.append(f"| {k + 1} | " + " | ".join(f"{r[n]:.3f}" for n in names) + " |")
    L.append("| median | " + " | ".join(f"{w[n]:.3f}" for n in names) + " |")
    ratios = [f"{label} {w[key]:.2f} (repeats {', '.join(f'{x:.2f}' for x in w[key + 's'])})"
              for key, label in (("libcosim_ratio", "libcosim / ours"), ("fmpy_ratio", "FMPy simulate_ssp / ours"),
                                 ("libcosim_cpu_ratio", "in CPU time libcosim / ours"),
                                 ("fmpy_cpu_ratio", "in CPU time FMPy / ours"),
                                 ("help_ratio", "`--help` / `import fmpy.fmi2`")) if key in w]
    L += ["", "Ratios (within each repeat, then the median): " + "; ".join(ratios) + "."]
    return "\n".join(L)


def summary_table(a: dict[str, Any]) -> str:
    rows = ["| measure | value |", "|---|---|",
            f"| master, per macro step (H = 0.01, 20,000 steps) | {us(a['master_step_us'])} us |",
            f"| minimal FMPy loop, per step | {us(a['minimal_step_us'])} us |",
            f"| master / minimal loop | {a['overhead_ratio']:.2f} |"]
    if "libcosim_ratio" in a:
        rows += [f"| libcosim, per step (whole simulation / steps) | {us(a['libcosim_step_us'])} us |",
                 f"| libcosim / ours (whole simulation) | {a['libcosim_ratio']:.2f} |"]
    if "reference_ratio" in a:
        rows += [f"| monolithic pde-ode, 0 to 200 s | {a['reference_total_s']:.2f} s |",
                 f"| monolithic / ours (whole run) | {a['reference_ratio']:.2f} |"]
    ma, mb = a["steps_fit_master"]
    rows += [f"| master's loop time vs number of steps (H = 0.1 to 0.001, 30 s): exponent; line fit | "
             f"{a['steps_exponent_master']:.2f}; {ma * 1e3:.0f} ms + {mb * 1e6:.3g} us per step |"]
    for t in a["n_table"]:
        rows.append(f"| fluid doStep alone, n = {t['n']} | {us(t['dostep_us'])} us |")
    rows.append(f"| exponent of fluid doStep cost in n (fit; local) | {a['dostep_exponent']:.2f}; "
                + ", ".join(f"{e:.2f}" for e in a["dostep_local_exponents"]) + " |")
    return "\n".join(rows)


def profile_section(prof: dict[str, Any]) -> str:
    from worker import GROUPS  # benchmarks/ is sys.path[0] when this script runs

    total = prof["total_tottime_s"]
    L = [f"cProfile of one `simulate` run (H = {H_MAIN}, 0 to {PROFILE_STOP:g} s, {prof['steps']} steps, set-up "
         f"included): {prof['profiled_wall_s']:.3f} s under the profiler. Each function's own time is charged "
         "to a group by its file: fmpy/ctypes and the FMI functions themselves (FMI calls); the FMUs' resources/ "
         "and pythonfmu (Python inside the FMUs); orchestrator/ (the master); Python's import machinery and the "
         "rest (other). Library code (builtins, numpy, scipy, the standard library) is charged to its callers in "
         "proportion to the time it spent called from each. The master calls the binaries' ctypes functions "
         "directly, which cProfile does not see; in this run only, each fmi2* function is wrapped in a one-line "
         "Python function (`<fmi probe> fmi2...`) so that the C time of the call (ctypes, libffi, pythonfmu's C "
         "wrapper) is counted as FMI calls and not as the caller's. The profiler inflates the cost of every Python "
         "call, so the shares are indicative (compare the unprofiled per-step time in section 1).", "",
         "| group | own time s | share |", "|---|---|---|"]
    for key, label in GROUPS.items():
        L.append(f"| {label} | {prof['groups_s'][key]:.3f} | {prof['groups_s'][key] / total:.0%} |")
    L += ["", f"Top {len(prof['top'])} functions by own time:", "",
          "| own time s | calls | cumulative s | charged to | function |", "|---|---|---|---|---|"]
    for e in prof["top"]:
        L.append(f"| {e['tottime_s']:.4f} | {e['ncalls']} | {e['cumtime_s']:.4f} | {e['group']} | `{e['function']}` |")
    return "\n".join(L)


def print_summary(a: dict[str, Any], prof: dict[str, Any], calls: dict[str, Any], path: Path) -> None:
    from worker import GROUPS

    print(f"Results: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    print()
    for measure, value, target, state in targets(a):
        print(f"  {state:8s} {measure}: {value} (target {target})")
    print()
    print(summary_table(a))
    print()
    total = prof["total_tottime_s"]
    print("Profile (own time under cProfile): " + ", ".join(
        f"{label} {prof['groups_s'][k] / total:.0%}" for k, label in GROUPS.items()))
    for e in prof["top"][:5]:
        print(f"  {e['tottime_s']:.4f} s  {e['ncalls']:>6} calls  {e['group']:<8} {e['function']}")
    print("One FMI call, MassSpringDamper, pythonfmu's binary / ours:")
    for line in fmi_calls.summary(calls):
        print(line)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--build-dir", type=Path, default=REPO / "build", help="where the FMUs and .ssp files are")
    parser.add_argument("--output", type=Path, help="results file (default benchmarks/results/<date>.md)")
    parser.add_argument("--repeats", type=int, default=7, help="repeats of item 1 (master and minimal loop)")
    parser.add_argument("--repeats-libcosim", type=int, default=5, help="repeats (of those) that also run libcosim")
    parser.add_argument("--repeats-reference", type=int, default=5, help="repeats that also run the monolithic reference")
    parser.add_argument("--repeats-sweep", type=int, default=3, help="repeats of the scaling sweeps (item 4)")
    parser.add_argument("--repeats-whole", type=int, default=5, help="repeats of the whole-process comparison (item 6)")
    parser.add_argument("--repeats-calls", type=int, default=5, help="repeats of item 7 (one FMI call, both binaries)")
    parser.add_argument("--quick", action="store_true", help="one repeat of everything (a smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats = args.repeats_libcosim = args.repeats_reference = args.repeats_sweep = args.repeats_whole = 1
        args.repeats_calls = 1
    if importlib.util.find_spec("libcosimpy") is None:
        print("benchmarks: libcosimpy is not installed; item 2 is skipped", file=sys.stderr)
        args.repeats_libcosim = 0
    args.repeats_libcosim = min(args.repeats_libcosim, args.repeats)
    args.repeats_reference = min(args.repeats_reference, args.repeats)

    from orchestrator.systems.ssp import builtin_ssp  # packs the .ssp if it is missing or stale

    started = datetime.datetime.now()
    load_start = os.getloadavg()
    progress = Progress()
    ssp = builtin_ssp(SYSTEM, args.build_dir).resolve()
    main_rows = measure_main(ssp, args.repeats, args.repeats_libcosim, args.repeats_reference, progress)
    sweeps = measure_sweeps(ssp, args.repeats_sweep, progress)
    prof = measure_profile(ssp, progress)
    whole_rows = measure_whole(ssp, args.build_dir, args.repeats_whole, args.repeats_libcosim > 0, progress)
    calls = fmi_calls.measure(args.build_dir / "fmus" / "MassSpringDamper.fmu", args.repeats_calls, worker, rotated,
                              progress)
    load_end = os.getloadavg()
    finished = datetime.datetime.now()

    a = analyse(main_rows, sweeps)
    a["whole"] = analyse_whole(whole_rows)
    fmus = sorted((args.build_dir / "fmus").glob("*.fmu"))
    info = {
        "date": started.date().isoformat(),
        "started": started.isoformat(timespec="seconds"), "finished": finished.isoformat(timespec="seconds"),
        "duration_s": (finished - started).total_seconds(),
        "command": " ".join(shlex.quote(x) for x in [Path(sys.executable).name, *sys.argv]),
        "git": git_info(), "machine": machine(),
        "load_start": ", ".join(f"{x:.2f}" for x in load_start), "load_end": ", ".join(f"{x:.2f}" for x in load_end),
        "fmus_built": max((datetime.datetime.fromtimestamp(p.stat().st_mtime).isoformat(timespec="seconds")
                           for p in fmus), default="?"),
        "ssp": ssp.relative_to(REPO) if ssp.is_relative_to(REPO) else ssp,
        "repeats": (f"item 1: {args.repeats}; item 2: {args.repeats_libcosim}; item 3: {args.repeats_reference}; "
                    f"item 4: {args.repeats_sweep}; item 5: 1; item 6: {args.repeats_whole}; "
                    f"item 7: {args.repeats_calls}"),
        "whole_rows": whole_rows,
    }
    path = args.output or RESULTS / f"{info['date']}.md"
    write_report(path, a, main_rows, sweeps, prof, calls, info)
    print_summary(a, prof, calls, path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
