"""Item 7 of ``make bench``: the cost of one FMI call, our binary against pythonfmu's.

The same MassSpringDamper.fmu twice: as built (the project's binary, native/) and with
pythonfmu 0.7.0's own linux64 binary (taken from the installed pythonfmu package) in its place;
the Python inside is the same. Per repeat, in an order rotated from repeat to repeat, each in a
fresh process:

- a C host (tests/c_host/fmu_host.c, scenario ``calls``): STEPS rounds of fmi2SetReal(u),
  fmi2DoStep(H = 0.01), fmi2GetReal(q), timed per call with clock_gettime;
- a Python host (benchmarks/worker.py kind ``fmi_calls``): the same calls through FMPy's ctypes
  functions with buffers made once, as the orchestrator calls them.

pythonfmu's binary gets what its documentation asks of a C host (LD_PRELOAD of libpython, numpy
on PYTHONPATH); ours nothing. Once per binary, the C host also runs under callgrind with
collection on inside the three functions only: instructions per call, repeatable on a loaded
machine.
"""

from __future__ import annotations

import os
import re
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parent.parent
HOST_SOURCE = REPO / "tests" / "c_host" / "fmu_host.c"
FUNCTIONS = ("setReal", "doStep", "getReal")
BINARIES = ("ours", "pythonfmu")
STEPS = 20000
CALLGRIND_STEPS = 2000


def fmi_name(function: str) -> str:
    """``doStep`` -> ``fmi2DoStep``."""
    return f"fmi2{function[0].upper()}{function[1:]}"


def pythonfmu_binary() -> Path:
    """pythonfmu's own linux64 binary, as the installed package ships it."""
    import pythonfmu

    return Path(pythonfmu.__file__).resolve().parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"


def prepare(fmu: Path, work: Path) -> dict[str, dict[str, Any]]:
    """Extract ``fmu`` twice under ``work``: with our binary and with pythonfmu's in its place."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folders = {}
    for binary in BINARIES:
        folder = work / binary
        with zipfile.ZipFile(fmu) as archive:
            archive.extractall(folder)
        library = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        if binary == "pythonfmu":
            shutil.copy2(pythonfmu_binary(), library)
        folders[binary] = {"folder": folder, "library": library, "guid": md.guid, "u": vr["u"], "q": vr["q"]}
    return folders


def compile_host(work: Path) -> Path:
    from fmus.native import c_compiler, fmi2_headers

    host = work / "fmu_host"
    subprocess.run([*c_compiler(), "-std=c99", "-O2", f"-I{fmi2_headers()}", str(HOST_SOURCE), "-o", str(host),
                    "-ldl"], check=True, capture_output=True, text=True)
    return host


def environment(binary: str) -> dict[str, str]:
    """Ours: the environment without LD_PRELOAD or PYTHONPATH; pythonfmu's: both, as it needs."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    if binary == "pythonfmu":
        import numpy

        env["LD_PRELOAD"] = str(Path(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")))
        env["PYTHONPATH"] = str(Path(numpy.__file__).resolve().parents[1])
    return env


def host_command(host: Path, fmu: dict[str, Any], steps: int) -> list[str]:
    return [str(host), str(fmu["library"]), fmu["folder"].joinpath("resources").as_uri(), fmu["guid"], "calls",
            str(steps), str(fmu["q"]), f"r:{fmu['u']}=0.1"]


def run_c_host(host: Path, fmu: dict[str, Any], binary: str) -> dict[str, float]:
    """Mean ns per call of each function. pythonfmu's binary may crash at exit (the reason the
    project has its own); the times are printed (and flushed) before."""
    done = subprocess.run(host_command(host, fmu, STEPS), capture_output=True, text=True, env=environment(binary),
                          timeout=600)
    match = re.search(r"per call \(ns\): setReal (\S+) doStep (\S+) getReal (\S+)", done.stdout)
    if not match:
        raise RuntimeError(f"C host with {binary}'s binary: no timing (exit {done.returncode}): {done.stderr[-500:]}")
    return {f: float(x) for f, x in zip(FUNCTIONS, match.groups())} | {"exit_status": done.returncode}


def run_callgrind(host: Path, fmu: dict[str, Any], binary: str, work: Path) -> dict[str, float]:
    """Instructions per call of each function (inclusive of everything it calls)."""
    out = work / f"callgrind.{binary}"
    toggles = [f"--toggle-collect={fmi_name(f)}" for f in FUNCTIONS]
    subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", *toggles, f"--callgrind-out-file={out}",
                    *host_command(host, fmu, CALLGRIND_STEPS)], capture_output=True, text=True,
                   env=environment(binary), timeout=1800)
    annotated = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(out)], capture_output=True,
                               text=True).stdout
    counts = {}
    for function in FUNCTIONS:
        match = re.search(rf"^\s*([\d,]+)\s.*\b{fmi_name(function)}\b", annotated, re.MULTILINE)
        counts[function] = int(match.group(1).replace(",", "")) / CALLGRIND_STEPS if match else float("nan")
    return counts


def measure(fmu: Path, repeats: int, worker: Callable[..., dict[str, Any]], rotated: Callable[..., list[Any]],
            progress: Callable[[str], None]) -> dict[str, Any]:
    """Every repeat's per-call times in both hosts, and the callgrind counts."""
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="fmi_calls_") as tmp:
        work = Path(tmp)
        fmus = prepare(fmu, work)
        host = compile_host(work)
        for r in range(repeats):
            row: dict[str, Any] = {}
            for binary in rotated(list(BINARIES), r):
                progress(f"FMI calls repeat {r + 1}/{repeats}: the {binary} binary")
                row[f"c {binary}"] = run_c_host(host, fmus[binary], binary)
                row[f"python {binary}"] = worker({"kind": "fmi_calls", "folder": str(fmus[binary]["folder"]),
                                                  "steps": STEPS}, env=environment(binary))
            rows.append(row)
        callgrind = {}
        if shutil.which("valgrind") and shutil.which("callgrind_annotate"):
            for binary in BINARIES:
                progress(f"FMI calls: callgrind, the {binary} binary")
                callgrind[binary] = run_callgrind(host, fmus[binary], binary, work)
    return {"rows": rows, "callgrind": callgrind}


def analyse(result: dict[str, Any]) -> dict[str, Any]:
    """Medians per host, binary and function; ratios pythonfmu / ours within each repeat."""
    table: dict[str, Any] = {}
    for host in ("c", "python"):
        for function in FUNCTIONS:
            ours = [row[f"{host} ours"][function] for row in result["rows"]]
            theirs = [row[f"{host} pythonfmu"][function] for row in result["rows"]]
            table[(host, function)] = (statistics.median(ours), statistics.median(theirs),
                                       statistics.median(t / o for o, t in zip(ours, theirs)))
    return table


def section(result: dict[str, Any]) -> list[str]:
    """The results file's item 7."""
    table = analyse(result)
    lines = ["## 7. One FMI call: our binary against pythonfmu's", "", (__doc__ or "").split("\n\n", 1)[1].strip(), "",
             f"{STEPS} rounds per process; medians over {len(result['rows'])} repeats; ratio = pythonfmu's / ours "
             "within a repeat (> 1: ours is cheaper).", "",
             "| host | call | ours (us) | pythonfmu's (us) | ratio |", "|---|---|---|---|---|"]
    for (host, function), (ours, theirs, ratio) in table.items():
        lines.append(f"| {'C' if host == 'c' else 'Python (FMPy ctypes)'} | {fmi_name(function)} "
                     f"| {ours / 1e3:.2f} | {theirs / 1e3:.2f} | {ratio:.2f} |")
    exits = [row["c pythonfmu"]["exit_status"] for row in result["rows"]]
    lines += ["", f"Exit status of the C host with pythonfmu's binary: {exits} (ours: "
              f"{[row['c ours']['exit_status'] for row in result['rows']]}).", ""]
    if result["callgrind"]:
        lines += ["Instructions per call (callgrind, C host, "
                  f"{CALLGRIND_STEPS} rounds; everything the call executes, Python included):", "",
                  "| call | ours | pythonfmu's | ratio |", "|---|---|---|---|"]
        for function in FUNCTIONS:
            ours, theirs = result["callgrind"]["ours"][function], result["callgrind"]["pythonfmu"][function]
            lines.append(f"| {fmi_name(function)} | {ours:,.0f} | {theirs:,.0f} "
                         f"| {theirs / ours:.2f} |")
        lines.append("")
    return lines


def summary(result: dict[str, Any]) -> list[str]:
    """One line per function for the printed summary."""
    table = analyse(result)
    return [f"  {fmi_name(f)}: pythonfmu's / ours = {table[('c', f)][2]:.2f} (C host), {table[('python', f)][2]:.2f} "
            f"(FMPy)" + (f"; instructions {result['callgrind']['pythonfmu'][f] / result['callgrind']['ours'][f]:.2f}"
                         if result["callgrind"] else "") for f in FUNCTIONS]


if __name__ == "__main__":
    sys.exit("run by benchmarks/run.py (make bench)")
