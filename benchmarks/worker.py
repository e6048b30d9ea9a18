"""One measurement in a fresh process; run by ``benchmarks/run.py``, not by hand.

    python benchmarks/worker.py '{"kind": "master", "ssp": "build/ssp/advection-msd.ssp", ...}'

prints one line ``BENCH-RESULT {json}`` on stdout. Every contender runs in a process of its own
so that none inherits another's loaded FMU binaries, imported FMU modules or heap, and the
libcosim run gets the host environment it needs (libpython preloaded). Only the part named in
each function is timed (``time.perf_counter``); process start, imports and reading the .ssp are
not.

Kinds:

- ``master``: ``orchestrator.master.execution.simulate`` on the system read from the .ssp;
- ``minimal``: a hand-written FMPy loop over the same two FMUs (FMU2Slave: get body.q, set
  fluid.q, get fluid.u_q, set body.u, doStep both), the same sequence of FMI calls the master's
  ordered Jacobi exchange with zero-order hold needs;
- ``libcosim``: libcosimpy's ``CosimExecution.from_ssp_file`` on the same .ssp;
- ``fmpy-ssp``: FMPy's ``simulate_ssp`` on the same .ssp;
- ``reference``: the monolithic ``pde-ode`` model (``orchestrator.references.models.solve``);
- ``dostep``: the fluid FMU alone, ``FMU2Slave.doStep`` in a loop, for several n;
- ``profile``: cProfile of one ``simulate`` run, grouped (see ``group_profile``);
- ``fmi_calls``: one extracted MassSpringDamper alone, fmi2SetReal(u), fmi2DoStep,
  fmi2GetReal(q) through FMPy's ctypes functions, each call timed (``benchmarks/fmi_calls.py``).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

MARK = "BENCH-RESULT "


# --- helpers -------------------------------------------------------------------------------------

def _system(spec: dict[str, Any]) -> Any:
    import scipy.linalg  # noqa: F401  (our FMUs import these two when they load: untimed here,
    import scipy.special  # noqa: F401  as for every contender)
    from orchestrator.systems.ssp import read_ssp
    from orchestrator.systems.system import Endpoint

    system = read_ssp(Path(spec["ssp"]))
    if spec.get("n") is not None:
        system = system.with_parameters({Endpoint("fluid", "n"): int(spec["n"])})
    return system


def _steps(spec: dict[str, Any]) -> int:
    from orchestrator.master.execution import step_count

    return step_count(0.0, float(spec["stop"]), float(spec["step"]))


class LoopClock:
    """An observer that notes the time of the first and of the last communication point.

    ``Observer.start`` is called after the slaves are instantiated and initialised, just
    before the initial exchange; the last point is observed right after the last macro step
    (in the C loop, with its block: one Python call after it).
    """

    def __init__(self) -> None:
        self.begin = self.end = float("nan")
        self.last = -1

    def start(self, columns: Any, n_points: int) -> None:
        self.last = n_points - 1
        self.begin = time.perf_counter()

    def observe(self, index: int, t: float, outputs: Any) -> None:
        if index == self.last:
            self.end = time.perf_counter()

    def observe_block(self, first: int, times: Any, outputs: Any) -> None:
        """The points in blocks (the master's loop in C, ``native_loop``): the last block ends the loop."""
        if first + len(times) - 1 == self.last:
            self.end = time.perf_counter()


class Fmu:
    """An FMU instantiated with plain FMPy (no orchestrator code on the path of a call)."""

    _extracted: dict[str, str] = {}

    def __init__(self, fmu: Path, name: str) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(fmu))
        if str(fmu) not in self._extracted:  # one extraction (one loaded binary) per FMU and process
            self._extracted[str(fmu)] = extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._extracted[str(fmu)],
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate()

    def initialize(self, start: float, stop: float, parameters: dict[str, float | int]) -> None:
        s = self.slave
        s.setupExperiment(startTime=start, stopTime=stop)
        s.enterInitializationMode()
        for name, value in parameters.items():
            if self.type[name] == "Integer":
                s.setInteger([self.vr[name]], [int(value)])
            else:
                s.setReal([self.vr[name]], [float(value)])
        s.exitInitializationMode()

    def close(self) -> None:
        # fmi2FreeInstance without FMPy's freeLibrary: unloading pythonfmu binaries is not safe
        # (the orchestrator does the same, orchestrator/master/components.py FmuSlave.close).
        self.slave.terminate()
        self.slave.fmi2FreeInstance(self.slave.component)


# --- the contenders ------------------------------------------------------------------------------

def run_master(spec: dict[str, Any]) -> dict[str, Any]:
    """simulate(system, MasterOptions(step=H), stop=T): timed whole and its stepping loop."""
    from orchestrator.master.execution import MasterOptions, simulate

    system = _system(spec)
    clock = LoopClock()
    began = time.perf_counter()
    result = simulate(system, MasterOptions(step=float(spec["step"])), stop=float(spec["stop"]),
                      observers=[clock])
    total = time.perf_counter() - began
    return {"steps": result.steps, "total_s": total, "loop_s": clock.end - clock.begin,
            "setup_s": clock.begin - began, "q_end": float(result.recorder.column("body.q")[-1])}


def run_minimal(spec: dict[str, Any]) -> dict[str, Any]:
    """The minimal FMPy loop, timed whole (instantiate to terminate) and its stepping loop."""
    from orchestrator.systems.system import Endpoint

    system = _system(spec)
    H, stop, start, steps = float(spec["step"]), float(spec["stop"]), 0.0, _steps(spec)
    wanted = {(Endpoint("body", "q"), Endpoint("fluid", "q")), (Endpoint("fluid", "u_q"), Endpoint("body", "u"))}
    have = {(c.source, c.target) for c in system.connections}
    if have != wanted or any(c.factor != 1.0 or c.offset != 0.0 for c in system.connections):
        raise SystemExit(f"the minimal loop is written for advection-msd's two connections, not {have}")
    began = time.perf_counter()
    fmus = {c.name: Fmu(c.fmu, c.name) for c in system.components}
    for c in system.components:
        fmus[c.name].initialize(start, stop, dict(c.parameters))
    fluid, body = fmus["fluid"], fmus["body"]
    fs, bs = fluid.slave, body.slave
    body_q, fluid_q, fluid_u_q, body_u = [body.vr["q"]], [fluid.vr["q"]], [fluid.vr["u_q"]], [body.vr["u"]]
    loop_began = time.perf_counter()
    for i in range(steps):
        # the master's time: t_i = start + i H and the step t_(i+1) - t_i (never accumulated)
        t0, t1 = start + i * H, start + (i + 1) * H
        fs.setReal(fluid_q, bs.getReal(body_q))
        bs.setReal(body_u, fs.getReal(fluid_u_q))
        fs.doStep(t0, t1 - t0)
        bs.doStep(t0, t1 - t0)
    loop_s = time.perf_counter() - loop_began
    q_end = bs.getReal(body_q)[0]
    for f in fmus.values():
        f.close()
    total = time.perf_counter() - began
    return {"steps": steps, "total_s": total, "loop_s": loop_s, "setup_s": loop_began - began, "q_end": q_end}


def run_libcosim(spec: dict[str, Any]) -> dict[str, Any]:
    """libcosim from the .ssp (its step: the annotation's 0.01 s); timed: execution.step(N).

    ``step(N)`` runs all N steps in one call, no Python between steps; libcosim initialises the
    FMUs (SSV values, initialisation rounds) in the first step, so that is inside the time.
    Loading (``from_ssp_file``: unzipping, loading and instantiating the FMUs) is timed apart.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    H, stop = float(spec["step"]), float(spec["stop"])
    steps = round(stop / H)
    began = time.perf_counter()
    execution = CosimExecution.from_ssp_file(str(spec["ssp"]))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    body = {s.name.decode(): s.index for s in execution.slave_infos()}["body"]
    q = {v.name.decode(): v.reference for v in execution.slave_variables(body)}["q"]
    load_s = time.perf_counter() - began
    sim_began = time.perf_counter()
    ok = execution.step(steps)
    sim_s = time.perf_counter() - sim_began
    end_ns = execution.status().current_time
    if not ok or end_ns != round(stop * 1e9):
        raise SystemExit(f"libcosim stopped at {end_ns} ns (ok = {ok}), not {stop} s")
    return {"steps": steps, "sim_s": sim_s, "load_s": load_s, "q_end": observer.last_real_values(body, [q])[0]}


def run_fmpy_ssp(spec: dict[str, Any]) -> dict[str, Any]:
    """FMPy's own SSP runner, ``fmpy.ssp.simulation.simulate_ssp``, on the same .ssp (it ignores
    the .ssv files, so the FMUs run with their defaults, which are the same values)."""
    from fmpy.ssp.simulation import simulate_ssp

    began = time.perf_counter()
    result = simulate_ssp(str(spec["ssp"]), stop_time=float(spec["stop"]), step_size=float(spec["step"]))
    return {"sim_s": time.perf_counter() - began, "rows": len(result), "q_end": float(result["body.q"][-1])}


def run_reference(spec: dict[str, Any]) -> dict[str, Any]:
    """solve('pde-ode', stop=T) with the default tolerances (DOP853, rtol 1e-10, atol 1e-12)."""
    from orchestrator.references.models import solve

    overrides = {"n": int(spec["n"])} if spec.get("n") is not None else None
    began = time.perf_counter()
    solution = solve("pde-ode", stop=float(spec["stop"]), overrides=overrides)
    total = time.perf_counter() - began
    return {"total_s": total, "wall_s": solution.wall_s, "nfev": solution.nfev, "restarts": solution.restarts,
            "q_end": float(solution.sample(float(spec["stop"]))["q"].ravel()[0])}


def run_dostep(spec: dict[str, Any]) -> dict[str, Any]:
    """The fluid FMU alone: doStep(t_i, H) in a loop for each n (q at its start value 0.5).

    A few untimed steps first (the first steps build what the propagator caches per H).
    """
    system = _system(spec)
    fluid = system.component("fluid")
    H, steps, warm = float(spec["step"]), int(spec["steps"]), 20
    per_n = {}
    for n in spec["ns"]:
        fmu = Fmu(fluid.fmu, "fluid")
        fmu.initialize(0.0, (steps + warm) * H, {**fluid.parameters, "n": int(n)})
        s = fmu.slave
        for i in range(warm):
            s.doStep(i * H, H)
        began = time.perf_counter()
        for i in range(warm, warm + steps):
            s.doStep(i * H, H)
        per_n[str(n)] = (time.perf_counter() - began) / steps
        fmu.close()
    return {"steps": steps, "per_step_s": per_n}


def run_fmi_calls(spec: dict[str, Any]) -> dict[str, Any]:
    """Mean ns per call of fmi2SetReal(u), fmi2DoStep(H = 0.01), fmi2GetReal(q), buffers made once."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

    folder, steps, H = spec["folder"], int(spec["steps"]), 0.01
    md = read_model_description(folder)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="body")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    c, dll = slave.component, slave.dll
    u_vr, u = (fmi2ValueReference * 1)(vr["u"]), (fmi2Real * 1)(0.1)
    q_vr, q = (fmi2ValueReference * 1)(vr["q"]), (fmi2Real * 1)()
    set_real, do_step, get_real, clock = dll.fmi2SetReal, dll.fmi2DoStep, dll.fmi2GetReal, time.perf_counter_ns
    spent = [0, 0, 0]
    for k in range(steps):
        t0 = clock()
        s1 = set_real(c, u_vr, 1, u)
        t1 = clock()
        s2 = do_step(c, k * H, H, 1)
        t2 = clock()
        s3 = get_real(c, q_vr, 1, q)
        t3 = clock()
        if s1 or s2 or s3:
            raise RuntimeError(f"status {s1, s2, s3} at step {k}")
        spent[0] += t1 - t0
        spent[1] += t2 - t1
        spent[2] += t3 - t2
    return {name: total / steps for name, total in zip(("setReal", "doStep", "getReal"), spent)}


def run_profile(spec: dict[str, Any]) -> dict[str, Any]:
    """cProfile of simulate(system, MasterOptions(step=H), stop=T), grouped."""
    import cProfile
    import pstats

    from orchestrator.master.execution import MasterOptions, simulate

    system = _system(spec)
    _probe_fmi_functions()
    profiler = cProfile.Profile()
    began = time.perf_counter()
    profiler.enable()
    simulate(system, MasterOptions(step=float(spec["step"])), stop=float(spec["stop"]))
    profiler.disable()
    wall = time.perf_counter() - began
    stats = pstats.Stats(profiler)
    return {"steps": _steps(spec), "profiled_wall_s": wall, **group_profile(stats.stats, int(spec.get("top", 20)))}


PROBE_FILE = "<fmi probe>"


def _probe_fmi_functions() -> None:
    """Make the time inside each FMI function visible to cProfile (profile runs only).

    cProfile sees calls of Python functions and of builtins, not of ctypes foreign functions:
    the C time of an FMI call (ctypes argument conversion, libffi, pythonfmu's C wrapper,
    taking the GIL) would be counted in whichever Python function made the call, FMPy's
    wrapper or the master (which calls the binary's functions directly). So every fmi2*
    function FMPy loads is replaced, both in ``FMU.dll`` and in FMPy's own table, by a
    one-line Python function named after it, in the file ``<fmi probe>``: its own time is the
    FMI call's C time (plus one Python call). Python the FMU runs inside the call appears
    below it as usual.
    """
    import fmpy.fmi1

    original = fmpy.fmi1._FMU._loadFunctions
    if getattr(original, "probed", False):
        return

    def load_and_probe(self: Any) -> None:
        original(self)
        for name, function in list(self._functions.items()):
            probe = _probe(f"{name} ({self.modelIdentifier})", function)
            self._functions[name] = probe
            setattr(self.dll, name, probe)

    load_and_probe.probed = True  # type: ignore[attr-defined]
    fmpy.fmi1._FMU._loadFunctions = load_and_probe


def _probe(name: str, function: Any) -> Callable[..., Any]:
    def call(*args: Any) -> Any:
        return function(*args)

    call.__code__ = call.__code__.replace(co_name=name, co_filename=PROBE_FILE, co_firstlineno=1)
    for attribute in ("restype", "argtypes", "argnames"):
        if hasattr(function, attribute):
            setattr(call, attribute, getattr(function, attribute))
    return call


# --- grouping a profile ----------------------------------------------------------------------------

GROUPS = {
    "fmi": "FMI calls through fmpy/ctypes",
    "fmu": "Python inside the FMUs (their resources/, pythonfmu)",
    "master": "the master (orchestrator/*)",
    "other": "other",
}


def _package_dir(name: str) -> str:
    import importlib

    return str(Path(importlib.import_module(name).__file__).resolve().parent) + os.sep


def _inside_fmu(filename: str) -> bool:
    """A file under an extracted FMU's resources/ folder (beside its modelDescription.xml)."""
    path = Path(filename)
    return any(p.name == "resources" and (p.parent / "modelDescription.xml").is_file() for p in path.parents)


def direct_group(filename: str, roots: dict[str, str]) -> str | None:
    """The group a function's own time belongs to by its file, or None: charged to its callers.

    Builtins (``~``), numpy, scipy, the standard library etc. are library code: their time goes
    to whoever called them. pythonfmu's Python runtime belongs to the FMUs (each FMU carries a
    copy in its resources/; the host's identical installed copy is the one imported here).
    Python's import machinery (``<frozen ...>``) is ``other``.
    """
    if filename == "~":
        return None
    if filename == PROBE_FILE:
        return "fmi"
    if filename.startswith("<frozen"):
        return "other"
    resolved = str(Path(filename).resolve()) if os.path.isabs(filename) else filename
    if _inside_fmu(resolved) or resolved.startswith(roots["pythonfmu"]):
        return "fmu"
    if resolved.startswith(roots["fmpy"]) or resolved.startswith(roots["ctypes"]):
        return "fmi"
    if resolved.startswith(roots["orchestrator"]):
        return "master"
    if resolved == roots["worker"]:
        return "other"
    return None


def group_profile(raw: dict[Any, Any], top: int) -> dict[str, Any]:
    """Own time (tottime) of every function summed by group.

    A function without a group of its own (see ``direct_group``) has its time split over its
    callers in proportion to the time it spent called from each (cProfile's per-caller tottime),
    recursively; what reaches no grouped caller is ``other``.
    """
    roots = {name: _package_dir(name) for name in ("pythonfmu", "fmpy", "ctypes", "orchestrator")}
    roots["worker"] = str(Path(__file__).resolve())
    shares: dict[Any, dict[str, float]] = {}
    visiting: set[Any] = set()

    def share(func: Any) -> dict[str, float]:
        if func in shares:
            return shares[func]
        group = direct_group(func[0], roots)
        if group is not None:
            result = {group: 1.0}
        elif func in visiting or func not in raw or not raw[func][4]:
            result = {"other": 1.0}
        else:
            visiting.add(func)
            callers = raw[func][4]
            weights = {c: edge[2] for c, edge in callers.items()}
            total = sum(weights.values())
            if total <= 0:
                weights = {c: edge[1] for c, edge in callers.items()}
                total = sum(weights.values()) or 1.0
            result = {}
            for caller, w in weights.items():
                for g, f in share(caller).items():
                    result[g] = result.get(g, 0.0) + f * w / total
            visiting.discard(func)
        shares[func] = result
        return result

    totals = {g: 0.0 for g in GROUPS}
    for func, (_cc, _nc, tt, _ct, _callers) in raw.items():
        for g, f in share(func).items():
            totals[g] += tt * f
    entries = []
    for func, (cc, nc, tt, ct, _callers) in sorted(raw.items(), key=lambda kv: -kv[1][2])[:top]:
        s = share(func)
        main = max(s, key=s.get)
        entries.append({"function": _label(func, roots), "ncalls": nc, "tottime_s": tt, "cumtime_s": ct,
                        "group": main if s[main] > 0.999 else ", ".join(f"{g} {f:.0%}" for g, f in s.items())})
    return {"groups_s": totals, "total_tottime_s": sum(totals.values()), "top": entries}


def _label(func: Any, roots: dict[str, str]) -> str:
    filename, line, name = func
    if filename == "~" or filename == PROBE_FILE:
        return name if filename == "~" else f"{PROBE_FILE} {name}"
    path = str(Path(filename).resolve()) if os.path.isabs(filename) else filename
    p = Path(path)
    for parent in p.parents:
        if parent.name == "resources" and (parent.parent / "modelDescription.xml").is_file():
            path = f"<FMU>/resources/{p.relative_to(parent).as_posix()}"
            break
    else:
        for key in ("pythonfmu", "fmpy", "orchestrator"):
            if path.startswith(roots[key]):
                path = f"{key}/{path[len(roots[key]):]}"
                break
        else:
            site = roots["fmpy"].rsplit("fmpy", 1)[0]
            path = path.replace(site, "site-packages/")
    return f"{path}:{line}({name})"


KINDS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "master": run_master, "minimal": run_minimal, "libcosim": run_libcosim, "fmpy-ssp": run_fmpy_ssp,
    "reference": run_reference, "dostep": run_dostep, "profile": run_profile, "fmi_calls": run_fmi_calls,
}


def main() -> None:
    spec = json.loads(sys.argv[1])
    if not spec.get("whole"):
        # The FMUs import scipy when they are instantiated, inside the timed part of some kinds
        # (the master's whole run) and outside it in others (libcosim's loading): import it first,
        # untimed, so that its one-off import is in no contender's time. A whole process timed
        # from outside (``"whole": true``, item 6) imports only what its contender needs.
        import scipy.integrate  # noqa: F401
        import scipy.linalg  # noqa: F401
    result = KINDS[spec["kind"]](spec)
    sys.stdout.write(MARK + json.dumps(result) + "\n")
    sys.stdout.flush()
    sys.stderr.flush()
    # Skip the interpreter's teardown: FMPy/libcosim unloading pythonfmu binaries at exit has
    # aborted processes here (docs/ssp.md, "Running our .ssp in FMPy"); the result is already out.
    os._exit(0)


if __name__ == "__main__":
    main()
