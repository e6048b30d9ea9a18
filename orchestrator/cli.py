"""Command line: orchestrator build | run | reference | study | paper | validate (or python -m orchestrator).

User errors (bad option, file, variable or value; a failing FMU) end in one line on stderr
naming the problem and exit status 1; no output file is left behind. Ctrl-C ends a command
with exit status 130, also without a file. Only what a command needs is imported, and only
when it runs (``--help`` loads neither scipy nor matplotlib nor the physics).
"""

from __future__ import annotations

import argparse
import atexit
import logging
import os
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TypeVar

import numpy as np

from .errors import ConfigurationError, OrchestratorError
from .master import interrupt
from .master.adaptive import ErrorPer, Estimator, SmoothEstimate, StepControl
from .master.algorithms import Algorithm, Iteration
from .master.exchange import ExchangeMode, InputPolynomial
from .master.extrapolation import Derivatives
from .master.execution import MasterOptions, RunResult, check_step_times, simulate, step_count
from .master.variable_types import REAL, parse_number
from .references.names import ReferenceModel, as_model
from .results import (FieldRecorder, atomic_paths, check_outputs, field_components, plot_motion, read_csv_column,
                      write_csv, write_field_csv)
from .systems.fmu_store import DEFAULT_BUILD_DIR, FmiVersion
from .systems.system import BuiltinSystem, Endpoint, System

log = logging.getLogger("orchestrator")
T = TypeVar("T")

def parse_assignments(items: Sequence[str], as_text: bool = False) -> dict[str, Any]:
    """``name=value`` pairs from repeated --set options: numbers, or with ``as_text`` the
    text after ``=`` as given (the FMU variable's type reads it: ``variable_types``)."""
    result: dict[str, Any] = {}
    for item in items:
        name, eq, text = item.partition("=")
        if not eq or not name.strip():
            raise ConfigurationError(f"--set {item!r} is not of the form name=value")
        result[name.strip()] = text if as_text else parse_number(text.strip(), f"--set {name.strip()}")
    return result


def typed_overrides(system: System, texts: Mapping[str, str]) -> dict[Endpoint, Any]:
    """``--set component.variable=text`` values read by each variable's type in the component's
    FMU (a number, 0/1 for a Boolean, the text for a String; ``check_parameter``)."""
    from .master.components import check_parameter, describe

    described = {}
    result = {}
    for key, text in texts.items():
        end = Endpoint.parse(key)
        component = system.component(end.component)
        if component.name not in described:
            described[component.name] = describe(component.name, component.fmu)
        result[end] = check_parameter(described[component.name], end.variable, text)[1]
    return result


def resolve_system(name: str, build_dir: Path, fmi: FmiVersion | None = None) -> System:
    """A built-in system by name, read from its packed ``BUILD_DIR/ssp/<name>.ssp`` (``fmi`` 3:
    ``BUILD_DIR/ssp/fmi3/<name>.ssp``), or an .ssp by path, taken as it is (with ``fmi`` given,
    every FMU in it must be of that edition)."""
    return read_ssp_of(system_file(name, build_dir, fmi), fmi)


def system_file(name: str, build_dir: Path, fmi: FmiVersion | None = None) -> Path:
    """The .ssp a SYSTEM argument names: a built-in system's packed file of edition ``fmi``
    (default FMI 2.0), or the path given."""
    from .systems.ssp import builtin_ssp

    try:
        builtin = BuiltinSystem(name)
    except ValueError:
        path = Path(name)
        if path.suffix.lower() == ".ssp" or path.exists():
            return path
        known = ", ".join(s.value for s in BuiltinSystem)
        raise ConfigurationError(f"unknown system {name!r} (built-in: {known}; or the path of an .ssp file)") from None
    return builtin_ssp(builtin.value, build_dir, fmi or FmiVersion.FMI2)


def read_ssp_of(path: Path, fmi: FmiVersion | None) -> System:
    """The system of an .ssp; with ``fmi`` given, ConfigurationError unless every FMU in it is
    of that edition (``--fmi 3`` with an FMI 2.0 system's file contradicts it)."""
    from .systems.ssp import edition_problem, fmi_versions, read_ssp

    system = read_ssp(path)
    if fmi is not None:
        problem = edition_problem(fmi_versions((c.name, c.fmu) for c in system.components), fmi)
        if problem:
            raise ConfigurationError(f"--fmi {fmi.value}: in {path}, {problem} (--fmi picks the edition of a "
                                     "built-in system; an .ssp file runs as it is: leave --fmi out)")
    return system


def fmi_option(args: argparse.Namespace) -> FmiVersion | None:
    """The edition ``--fmi`` asks for (None: not given, FMI 2.0 for a built-in name)."""
    return None if getattr(args, "fmi", None) is None else FmiVersion(args.fmi)


def step_control(args: argparse.Namespace) -> StepControl | None:
    """The adaptive step's control from the ``run`` options (None without --adaptive)."""
    step_options = ("initial_step", "min_step", "max_step", "estimator", "error_per", "ripple_time",
                    "smooth_estimate")
    if not args.adaptive:
        given = [f"--{name.replace('_', '-')}" for name in step_options if getattr(args, name) is not None]
        if given:
            raise ConfigurationError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} --adaptive")
        return None
    if args.iterate:
        raise ConfigurationError("--adaptive and --iterate cannot be combined (both use --tolerance)")
    if args.step is not None:
        raise ConfigurationError("--adaptive sets the step itself: give --initial-step instead of --step")
    if args.tolerance is None:
        raise ConfigurationError("--adaptive needs --tolerance")
    estimator = Estimator(args.estimator) if args.estimator else Estimator.INTERFACE
    error_per = ErrorPer(args.error_per) if args.error_per else ErrorPer.STEP
    return StepControl(args.tolerance, args.initial_step, args.min_step, args.max_step, estimator=estimator,
                       error_per=error_per, ripple_time=args.ripple_time if args.ripple_time is not None else 0.0,
                       smooth_estimate=SmoothEstimate(args.smooth_estimate or "auto"))


def master_options(args: argparse.Namespace, control: StepControl | None = None) -> MasterOptions:
    """MasterOptions from the ``run`` options (with --adaptive or --step-times, the step is a placeholder)."""
    iteration = None
    if args.iterate:
        iteration = Iteration(tolerance=args.tolerance, max_iterations=args.max_iterations)
    elif (args.tolerance is not None and control is None) or args.max_iterations is not None:
        raise ConfigurationError("--tolerance and --max-iterations need --iterate (or --adaptive for --tolerance)")
    order = tuple(n.strip() for n in args.order.split(",")) if args.order else None
    if order and Algorithm(args.algorithm) is not Algorithm.GAUSS_SEIDEL:
        raise ConfigurationError("--order applies to --algorithm gauss-seidel only")
    return MasterOptions(step=args.step if args.step is not None else 1.0, algorithm=Algorithm(args.algorithm),
                         order=order, extrapolation=args.extrapolation, exchange=ExchangeMode(args.exchange),
                         iteration=iteration, input_polynomial=InputPolynomial(args.input_polynomial),
                         derivatives=Derivatives(args.derivatives))


def command_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    from .systems.ssp import pack_editions

    build_dir = Path(args.build_dir)
    for path in build_all(build_dir / "fmus"):
        print(path)
    for path in pack_editions(build_dir / "fmus", build_dir / "ssp"):
        print(path)
    return 0


def command_validate(args: argparse.Namespace) -> int:
    """Check an .ssp (or a built-in system's packed one): each problem on a line, then a summary."""
    from .systems.ssp import builtin_ssp
    from .systems.validate import validate_ssp

    fmi = fmi_option(args)
    builtin = args.file in {s.value for s in BuiltinSystem}
    path = builtin_ssp(args.file, Path(args.build_dir), fmi or FmiVersion.FMI2) if builtin else Path(args.file)
    if fmi is not None and not builtin:
        read_ssp_of(path, fmi)
    result = validate_ssp(path)
    for problem in result.problems:
        print(problem)
    print(result.summary())
    return 0 if result.ok else 1


def step_times(args: argparse.Namespace) -> list[float] | None:
    """The communication points of ``run --step-times FILE`` (its column ``time``), or None."""
    if args.step_times is None:
        return None
    for option, given in (("--step", args.step is not None), ("--adaptive", args.adaptive)):
        if given:
            raise ConfigurationError(f"--step-times and {option} cannot be combined (both set the steps)")
    path = Path(args.step_times)
    return check_step_times(read_csv_column(path, "time"), f"--step-times {path}")


def command_run(args: argparse.Namespace) -> int:
    times = step_times(args)
    control = step_control(args)
    options = master_options(args, control)
    check_outputs(output_options(args))
    system = resolve_system(args.system, Path(args.build_dir), fmi_option(args))
    system = system.with_parameters(typed_overrides(system, parse_assignments(args.set, as_text=True)))
    fields = _field_components(args, system)
    choice = _run_reference_choice(args, system)
    clock, field = interrupt.Clock(), FieldRecorder(fields)
    try:
        result = simulate(system, options, start=args.start, stop=args.stop, control=control, times=times,
                          observers=[clock, field] if fields else [clock])
    except KeyboardInterrupt:
        raise interrupt.Interrupted(clock.where()) from None
    rec = result.recorder
    header, columns = ["time", *rec.columns], [rec.times, *rec.values.T]
    types = [REAL, *result.column_types]
    errors_text = ""
    if choice is not None:
        from .references.for_run import reference_at

        if choice.forced:
            log.warning("reference forced: %s is not this system's model: %s", choice.label, "; ".join(choice.forced))
        finest = float(np.min(np.diff(rec.times)))
        values, limit = reference_at(choice, system, rec.times, finest, options.order)
        parts = []
        for output in choice.compare:
            difference = np.asarray(rec.column(output), dtype=float) - values[output]
            header += [f"reference[{output}]", f"error[{output}]"]
            columns += [values[output], difference]
            types += [REAL, REAL]
            parts.append(f"{output} max {np.max(np.abs(difference)):.3g}, rms {np.sqrt(np.mean(difference ** 2)):.3g}")
        errors_text = f"; error against {choice.label}: " + "; ".join(parts)
        if limit is not None:
            errors_text += " (self reference: " + "; ".join(f"{o} {r.verdict}, estimated error {r.error_estimate:.2g}"
                                                            for o, r in limit.refinements.items()) + ")"
    if result.adaptive is not None:
        step_text = f"adaptive, TOL = {control.tolerance:g}"  # type: ignore[union-attr]
    elif times is not None:
        step_text = f"steps of {args.step_times}"
    else:
        step_text = f"H = {options.step:g}"
    if result.adaptive is not None or times is not None:  # variable spacing: the step that ended at each point
        header.append("step")
        steps = result.adaptive.steps if result.adaptive is not None else np.diff(times)
        columns.append(np.concatenate([[0.0], steps]))
        types.append(REAL)
    residuals = result.balance_residuals()
    for name, residual in residuals.items():  # per step, 0 at the start
        header.append(name)
        columns.append(residual)
        types.append(REAL)
    with atomic_paths(Path(args.output), Path(args.plot) if args.plot else None,
                      Path(args.record_field) if args.record_field else None) as (csv_tmp, png_tmp, field_tmp):
        write_csv(csv_tmp, header, columns, types)
        if field_tmp:
            write_field_csv(field_tmp, field.records())
        if png_tmp:
            plot_motion(png_tmp, rec.times, rec.column("body.q"), rec.column("body.qdot"),
                        f"{system.name}: {options.algorithm.value}, {step_text}, "
                        f"extrapolation {options.extrapolation}, {options.exchange.value} exchange")
    fields_text = f"; the field of {', '.join(fields)} in {args.record_field}" if fields else ""
    print(summary(result, Path(args.output), residuals) + errors_text + fields_text)
    return 0


def output_options(args: argparse.Namespace) -> dict[str, str | None]:
    """The output files of ``run`` and ``reference`` as the user named them (``check_outputs``)."""
    record_field = getattr(args, "record_field", None)
    return {f"--output {args.output}": args.output, f"--plot {args.plot}": args.plot,
            f"--record-field {record_field}": record_field}


def _field_components(args: argparse.Namespace, system: System) -> list[str]:
    """The components whose field ``run --record-field`` records (none without it);
    ConfigurationError, before any work, if the system has none."""
    if args.record_field is None:
        return []
    found = field_components(system)
    if not found:
        raise ConfigurationError(
            f"--record-field: {system.name} has no field to record (no component has a Float64 array output u "
            f"with its grid x); the field is an output of the FMI 3.0 fluid: run advection-msd with --fmi 3")
    return found


def _run_reference_choice(args: argparse.Namespace, system: System):  # type: ignore[no-untyped-def]
    """The reference of ``run --reference`` (None without it; its companions need it)."""
    if args.reference is None:
        given = [name for name, on in (("--compare", args.compare is not None),
                                       ("--force-reference", args.force_reference),
                                       ("--self-halvings", args.self_halvings is not None)) if on]
        if given:
            raise ConfigurationError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} --reference")
        return None
    from .references.choice import choose  # scipy and the references: only a run that compares needs them

    return choose(system, args.reference, args.compare, args.force_reference, args.self_halvings)


def summary(result: RunResult, output: Path, residuals: Mapping[str, np.ndarray]) -> str:
    """One line about a finished run (``residuals``: its ``balance_residuals()``)."""
    text = f"{result.steps} steps, {result.stats.do_steps} doSteps, {result.wall_s:.2f} s wall"
    if result.adaptive is not None:
        steps = result.adaptive.steps
        text = (f"{result.adaptive.accepted} accepted and {result.adaptive.rejected} rejected steps "
                f"(H from {min(steps):.3g} to {max(steps):.3g} s), {result.stats.do_steps} doSteps, "
                f"{result.wall_s:.2f} s wall")
    for name, residual in residuals.items():
        text += f", {name}: largest per step {np.max(np.abs(residual)):.3g}, sum {np.sum(residual):.3g}"
    its = result.stats.iterations
    if its:
        text += (f", iterations per step: mean {np.mean(its):.2f}, max {max(its)}, "
                 f"not converged {result.stats.not_converged} (largest change left {result.stats.max_change:.2e})")
    if result.derivatives:
        text += f", output derivatives of {', '.join(result.derivatives)}"
    return f"{text}; wrote {output}"


def command_reference(args: argparse.Namespace) -> int:
    from .references import models as references

    model = as_model(args.model)
    start = args.start
    n = step_count(start, args.stop, args.step_out, "--step-out")
    overrides = {references.parameter_name(model, name, "--set"): value
                 for name, value in parse_assignments(args.set).items()}
    check_outputs(output_options(args))
    began = time.perf_counter()
    solution = references.solve(model, stop=args.stop, start=start, overrides=overrides)
    times = start + np.arange(n + 1) * args.step_out
    sample = solution.sample(times)
    with atomic_paths(Path(args.output), Path(args.plot) if args.plot else None) as (csv_tmp, png_tmp):
        write_csv(csv_tmp, ["time", "q", "qdot", "u_q"], [times, sample["q"], sample["qdot"], sample["u_q"]])
        if png_tmp:
            plot_motion(png_tmp, times, sample["q"], sample["qdot"], f"reference {model.value}")
    print(f"{model.value}: {time.perf_counter() - began:.2f} s wall; wrote {args.output}")
    return 0


def parse_list(text: str, option: str, parse: Callable[[str], T], choices: Sequence[object] = ()) -> list[T]:
    """Comma-separated values of one option, each parsed (ConfigurationError naming the option
    and the valid ``choices``; an Enum's values are its choices)."""
    if not choices and isinstance(parse, type) and issubclass(parse, Enum):
        choices = [m.value for m in parse]
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise ConfigurationError(f"{option} {text!r}: give at least one value")
    result = []
    for item in items:
        try:
            result.append(parse(item))
        except ConfigurationError:  # names the option and the value already
            raise
        except ValueError:
            valid = f" (choose from {', '.join(map(str, choices))})" if choices else ""
            raise ConfigurationError(f"{option}: {item!r} is not valid{valid}") from None
    return result


def parse_numbers(text: str, option: str) -> list[float]:
    """Comma-separated finite numbers of one option, as floats."""
    return parse_list(text, option, lambda x: float(parse_number(x, option)))


def command_study(args: argparse.Namespace) -> int:
    from .references.choice import choose
    from .studies.report import OUTPUT_NAMES, write_study
    from .studies.runners import DaskRunner, LocalRunner
    from .studies.study import StudyConfig, run_study, schemes

    system = resolve_system(args.system, Path(args.build_dir), fmi_option(args))
    system = system.with_parameters({Endpoint.parse(k): v for k, v in parse_assignments(args.set).items()})
    choice = choose(system, args.reference, args.compare, args.force_reference, args.self_halvings)
    reference = choice.source
    steps = parse_numbers(args.steps, "--steps")
    config = StudyConfig(
        system=system, steps=tuple(steps),
        schemes=schemes(parse_list(args.algorithms, "--algorithms", Algorithm),
                        parse_list(args.extrapolation, "--extrapolation", _extrapolation_order, (0, 1, 2)),
                        parse_list(args.exchange, "--exchange", ExchangeMode),
                        parse_list(args.input_polynomial, "--input-polynomial", InputPolynomial)),
        reference=reference, compare=choice.compare, forced=choice.forced, start=args.start, stop=args.stop,
        order=tuple(n.strip() for n in args.order.split(",")) if args.order else None,
        budget_ns=_budget_ns(args.budget_n, system, reference),
        adaptive_tolerances=tuple(parse_numbers(args.adaptive_tolerances, "--adaptive-tolerances"))
        if args.adaptive_tolerances else (),
        adaptive_estimators=tuple(parse_list(args.adaptive_estimators, "--adaptive-estimators", Estimator)),
        adaptive_ripple_times=tuple(parse_numbers(args.adaptive_ripple_times, "--adaptive-ripple-times")),
        adaptive_smooth_estimates=tuple(parse_list(args.adaptive_smooth_estimates, "--adaptive-smooth-estimates",
                                                   SmoothEstimate)),
    )
    runner = DaskRunner(args.scheduler) if args.scheduler else LocalRunner(args.jobs)
    out_dir = Path(args.output_dir)
    check_outputs({f"--output-dir {out_dir}: {name}": out_dir / name for name in OUTPUT_NAMES})
    result = run_study(config, runner)
    paths = write_study(result, out_dir)
    print(f"{result.count_text()} in {result.wall_s:.1f} s; wrote " + ", ".join(str(p) for p in paths))
    return 0 if result.reference_failure is None else 1


def _budget_ns(text: str | None, system: System, reference: object) -> tuple[int, ...]:
    """The budget's grid sizes: as given, or by default 20, 40, 80, 160 where the budget applies
    (the pde-ode reference of linear advection; skipped with a log line for Burgers)."""
    from .studies.study import fluid_equation

    if text is not None:
        return tuple(parse_list(text, "--budget-n", int)) if text else ()
    if reference is not ReferenceModel.PDE_ODE:
        return ()
    equation = fluid_equation(system)
    if equation != 0:
        log.info("error budget skipped: it needs linear advection's exact field, not equation = %s", equation)
        return ()
    return (20, 40, 80, 160)


def _extrapolation_order(text: str) -> int:
    value = int(text)
    if value not in (0, 1, 2):
        raise ValueError(text)
    return value


def command_paper(args: argparse.Namespace) -> int:
    from .studies.paper import run_paper

    return run_paper(Path(args.output_dir), Path(args.build_dir), step=args.step,
                     fmi=fmi_option(args) or FmiVersion.FMI2)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default, unless the help already says it or there is
    none to show (a flag, an option that is off or derived when not given)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text or not action.option_strings or default is None or default is False
                or default is argparse.SUPPRESS or default in ("", [])):
            return text
        return text + " (default: %(default)s)"


def global_options(parser: argparse.ArgumentParser, top: bool) -> None:
    """--build-dir and -v, accepted before and after the command: with their defaults at the top
    only, so that a command's own copy does not undo what was given before the command."""
    parser.add_argument("--build-dir", default=str(DEFAULT_BUILD_DIR) if top else argparse.SUPPRESS,
                        help=f"folder of the built FMUs (fmus/) and systems (ssp/) (default: {DEFAULT_BUILD_DIR})")
    parser.add_argument("-v", "--verbose", action="store_true", default=False if top else argparse.SUPPRESS,
                        help="also show the FMUs' info messages")


def _reference_options(p: argparse.ArgumentParser, run: bool = False) -> None:
    """--reference, --compare, --force-reference, --self-halvings (``study``; ``run`` too)."""
    p.add_argument("--reference", metavar="self|MODEL|FILE.csv", default=None,
                   help=("add reference and error columns: " if run else "")
                   + "self (the co-simulation's own converged limit, Richardson-extrapolated), a monolithic "
                     "model (" + ", ".join(m.value for m in ReferenceModel) + "; only for the system "
                     "it is) or a CSV file with a time column and component.variable columns"
                   + (" (default: none)" if run else " (default: the model the system is, else self)"))
    p.add_argument("--compare", metavar="COMPONENT.VARIABLE[,...]", default=None,
                   help="outputs whose error is measured (default: body.q for a system a model describes, "
                        "else every connected continuous Real output)")
    p.add_argument("--force-reference", action="store_true",
                   help="use --reference MODEL on a system that is not the model's (the report says so)")
    p.add_argument("--self-halvings", type=int, default=None,
                   help="--reference self: halvings of the finest step (default 3, at least 3)")


def _fmi_option(p: argparse.ArgumentParser, paper: bool = False) -> None:
    """--fmi 2|3: the edition of our FMUs (``FmiVersion``)."""
    what = "the paper's systems" if paper else "a built-in system"
    p.add_argument("--fmi", choices=[v.value for v in FmiVersion], default=None,
                   help=f"the edition of our FMUs {what} runs: 2 (FMI 2.0, BUILD_DIR/ssp/NAME.ssp) or 3 (FMI 3.0, "
                        "BUILD_DIR/ssp/fmi3/NAME.ssp)"
                        + ("" if paper else "; an .ssp path runs as it is, and --fmi must then agree with its FMUs")
                        + " (default: 2)")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="orchestrator", formatter_class=HelpFormatter,
        description="Co-simulate FMI 2.0 and 3.0 co-simulation FMUs (the paper's PDE-ODE systems, or any system in an "
                    ".ssp file), solve the monolithic reference models, and study the coupling error.",
        epilog="'orchestrator COMMAND --help' lists a command's options with their defaults. The global "
               "options --build-dir and -v may also follow the command.")
    global_options(p, top=True)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
        parser = sub.add_parser(name, help=help, description=help, formatter_class=HelpFormatter)
        global_options(parser, top=False)
        parser.set_defaults(func=func, usage_error=parser.error)
        return parser

    command("build", "build the FMUs into BUILD_DIR/fmus and pack the systems into BUILD_DIR/ssp", command_build)

    r = command("run", "co-simulate a system", command_run)
    r.add_argument("system", help="built-in system (" + ", ".join(s.value for s in BuiltinSystem)
                   + ") or the path of an .ssp file")
    r.add_argument("--step", type=float, default=None,
                   help="macro step H in s (required unless --adaptive or --step-times)")
    r.add_argument("--stop", type=float, default=None,
                   help="stop time in s (start + a whole number of steps, unless --adaptive; required "
                        "unless --step-times)")
    r.add_argument("--start", type=float, default=None, help="start time in s (default: 0, or the first of --step-times)")
    r.add_argument("--step-times", metavar="FILE", default=None,
                   help="communication points from the column 'time' of a CSV file, e.g. an adaptive run's "
                        "output, to replay its steps (instead of --step; --start and --stop, if given, must "
                        "be its first and last time; default: the fixed step --step)")
    r.add_argument("--algorithm", choices=[a.value for a in Algorithm], default=Algorithm.JACOBI.value,
                   help="master algorithm")
    r.add_argument("--order", help="Gauss-Seidel component order, e.g. body,fluid (default: system order)")
    r.add_argument("--extrapolation", type=int, choices=[0, 1, 2], default=0,
                   help="order k of the polynomial through the last k+1 communication points that predicts "
                        "each input over a step (0 = zero-order hold); see --input-polynomial for how it is set")
    r.add_argument("--exchange", choices=[m.value for m in ExchangeMode], default=ExchangeMode.ORDERED.value,
                   help="ordered: outputs in dependency order, so a feedthrough output sees this step's "
                        "inputs; naive: all outputs, then all inputs")
    r.add_argument("--input-polynomial", choices=[m.value for m in InputPolynomial], default=InputPolynomial.AUTO.value,
                   help="how the extrapolation reaches an input: as the polynomial itself (value and _der1/_der2 "
                        "inputs, which our FMUs have) or as its step average. auto: the polynomial where the FMU "
                        "has the derivative inputs, else the average; on: require them everywhere; off: step "
                        "averages only")
    r.add_argument("--derivatives", choices=[d.value for d in Derivatives], default=Derivatives.HISTORY.value,
                   help="where the extrapolation's slope and curvature at the last communication point come "
                        "from: history (the polynomial through past points, the default); auto: the FMU's "
                        "output derivatives (Taylor polynomial) for outputs without feedthrough from an "
                        "extrapolated input, e.g. body.q, history for the others; outputs: the FMU's output "
                        "derivatives wherever offered (see docs/output-derivatives.md)")
    r.add_argument("--iterate", action="store_true", help="iterate each step to a fixed point with rollback")
    r.add_argument("--adaptive", action="store_true",
                   help="adaptive macro step: each step's coupling-error estimate must stay within --tolerance")
    r.add_argument("--initial-step", type=float, default=None, help="adaptive: first step in s (default T/1000)")
    r.add_argument("--min-step", type=float, default=None, help="adaptive: smallest step in s (default T*1e-9)")
    r.add_argument("--max-step", type=float, default=None, help="adaptive: largest step in s (default T/10)")
    r.add_argument("--error-per", choices=[e.value for e in ErrorPer], default=None,
                   help="adaptive: what --tolerance bounds per step (step: the mismatch integrated over "
                        "the step, the default; unit-time: the mismatch itself)")
    r.add_argument("--estimator", choices=[e.value for e in Estimator], default=None,
                   help="adaptive: what --tolerance bounds (interface: the interface values at the step's end "
                        "against their extrapolation, the default; balance: the residual of the system's "
                        "balance per unit time, advection-msd: the momentum mismatch in N)")
    r.add_argument("--ripple-time", type=float, default=None,
                   help="adaptive: memory in s over which the signed estimates are summed, so that a ripple "
                        "whose errors cancel within it does not count (about its period; advection-msd with "
                        "k = 2: 0.1); default 0, the raw estimate")
    r.add_argument("--smooth-estimate", choices=[e.value for e in SmoothEstimate], default=None,
                   help="adaptive, interface estimator, k >= 2: estimate from an output's X_smooth companion "
                        "where the FMU has one (auto, the default; the fluid's u_q_smooth) or from the "
                        "interface values themselves (off)")
    r.add_argument("--tolerance", type=float, default=None,
                   help="iteration tolerance (default with --iterate: 1e-10), or the adaptive step's error "
                        "tolerance (required with --adaptive), on the interface values")
    r.add_argument("--max-iterations", type=int, default=None, help="iterations per step at most (default 20)")
    r.add_argument("--set", action="append", default=[], metavar="COMPONENT.VARIABLE=VALUE",
                   help="set a parameter, e.g. body.m=2 (repeatable; default: the system's values)")
    _reference_options(r, run=True)
    r.add_argument("--output", required=True, help="CSV file to write (a regular file; a symlink is written through)")
    r.add_argument("--plot", help="PNG of q and qdot to write (default: none)")
    r.add_argument("--record-field", metavar="FILE", default=None,
                   help="also write the field snapshots, time by x, to this CSV file: 'time' then 'u(x=...)' per "
                        "grid position, one row per communication point, of every component with a Float64 array "
                        "output u and its grid x (the FMI 3.0 fluid: --fmi 3) (default: none)")
    _fmi_option(r)

    f = command("reference", "solve a monolithic reference model", command_reference)
    f.add_argument("model", help="one of: " + ", ".join(m.value for m in ReferenceModel))
    f.add_argument("--stop", type=float, required=True, help="stop time in s")
    f.add_argument("--start", type=float, default=0.0, help="start time in s")
    f.add_argument("--step-out", type=float, default=0.01, help="output interval in s")
    f.add_argument("--set", action="append", default=[], metavar="COMPONENT.VARIABLE=VALUE",
                   help="set a parameter as in run, e.g. body.m=2 or fluid.n=40, or by its plain name, m=2 "
                        "(repeatable; default: the model's values)")
    f.add_argument("--output", required=True, help="CSV file to write (a regular file; a symlink is written through)")
    f.add_argument("--plot", help="PNG of q and qdot to write (default: none)")

    st = command("study", "errors of every scheme and macro step against a reference", command_study)
    st.add_argument("system", help="built-in system name or .ssp path (see run)")
    st.add_argument("--steps", default="0.4,0.2,0.1,0.05,0.025", help="macro steps in s, comma-separated")
    st.add_argument("--algorithms", default="jacobi,gauss-seidel",
                    help="comma-separated algorithms: " + ", ".join(a.value for a in Algorithm))
    st.add_argument("--extrapolation", default="0,1,2", help="comma-separated extrapolation orders: 0, 1, 2")
    st.add_argument("--exchange", default="ordered,naive",
                    help="comma-separated exchange modes: " + ", ".join(m.value for m in ExchangeMode))
    st.add_argument("--input-polynomial", default="auto",
                    help="comma-separated: auto (polynomial inputs where the FMUs have them), off (step "
                         "averages), on; e.g. auto,off compares the two")
    st.add_argument("--order", help="Gauss-Seidel component order (default: system order)")
    _reference_options(st)
    st.add_argument("--set", action="append", default=[], metavar="COMPONENT.VARIABLE=VALUE",
                    help="set a parameter of the system (repeatable; default: the system's values); the reference "
                         "gets the same value under the same name, e.g. --set fluid.equation=1 --set fluid.U0=1")
    st.add_argument("--start", type=float, default=0.0, help="start time in s")
    st.add_argument("--stop", type=float, default=50.0, help="stop time in s")
    st.add_argument("--budget-n", default=None,
                    help="grid sizes of the error budget (default 20,40,80,160 with the pde-ode reference and "
                         "linear advection; '' for none)")
    st.add_argument("--adaptive-tolerances", default="",
                    help="add adaptive-step runs at these tolerances, e.g. 1e-2,1e-3,1e-4 (first algorithm, "
                         "ordered exchange, each extrapolation order; default none)")
    st.add_argument("--adaptive-estimators", default="interface",
                    help="comma-separated estimators of the adaptive runs: interface, balance")
    st.add_argument("--adaptive-smooth-estimates", default="auto",
                    help="comma-separated smooth-estimate settings of the adaptive runs: auto, off")
    st.add_argument("--adaptive-ripple-times", default="0",
                    help="comma-separated ripple times (s) of the adaptive runs, e.g. 0,0.1 to compare the raw "
                         "estimate with the ripple filter (default 0)")
    st.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    st.add_argument("--scheduler", help="address of a Dask scheduler to run the tasks on (default: local processes)")
    st.add_argument("--output-dir", required=True, help="folder for errors.csv, orders.csv, plots, report.md")
    _fmi_option(st)

    pa = command("paper", "reproduce the paper's figures with our models", command_paper)
    pa.add_argument("--output-dir", required=True, help="folder for the figures and report.md")
    pa.add_argument("--step", type=float, default=0.05,
                    help="co-simulation macro step in s (it must divide 50 s and 200 s into whole numbers of steps)")
    _fmi_option(pa, paper=True)

    v = command("validate", "check an .ssp: SSP 1.0 schema, connections, parameters, inputs", command_validate)
    v.add_argument("file", help="an .ssp file (or a built-in system's name: its packed BUILD_DIR/ssp/<name>.ssp)")
    _fmi_option(v)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    args = parser().parse_args(argv)
    if args.command == "run" and args.step_times is None:
        if args.step is None and not args.adaptive:
            args.usage_error("the following arguments are required: --step (unless --adaptive or --step-times)")
        if args.stop is None:
            args.usage_error("the following arguments are required: --stop (unless --step-times)")
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="orchestrator: %(message)s", stream=sys.stderr)
    if args.command == "run":
        if args.iterate and args.tolerance is None:
            args.tolerance = 1e-10
        if args.iterate and args.max_iterations is None:
            args.max_iterations = 20
    try:
        with interrupt.deferred_to_master():
            return args.func(args)
    except Exception as error:
        if not user_error(error):
            raise
        print(f"orchestrator: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as stop:
        print(f"orchestrator: interrupted {stop}".rstrip(), file=sys.stderr)
        return 130


def console() -> None:
    """The ``orchestrator`` process (console script, ``python -m orchestrator``): ``main`` on the
    command line, then the process ends at once with its status, after the atexit handlers (they
    remove the extracted FMU folders and flush the logs) but without the interpreter's native
    clean-up. That clean-up unloads the FMU binaries and every extension module: with scipy
    loaded it costs about as much as loading it, and with pythonfmu's binaries it has aborted
    processes at exit (tests/conftest.py leaves the same way)."""
    try:
        status = main()
    except SystemExit as exit_:  # argparse: --help (0), usage errors (2)
        status = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # e.g. a closed pipe: nothing more to say
            pass
    atexit._run_exitfuncs()
    os._exit(status)


def user_error(error: Exception) -> bool:
    """An error the user caused and can act on: the orchestrator's, the physics' ModelError
    (a value a model cannot take), or a NativeBuildError (the FMUs' binary cannot be built).
    Both modules are imported only by the commands that use them, and their errors can only
    come from there."""
    physics = sys.modules.get("fmus.physics.errors")
    native = sys.modules.get("fmus.native")  # building the FMUs: no C compiler, a compile error
    return (isinstance(error, OrchestratorError) or (physics is not None and isinstance(error, physics.ModelError))
            or (native is not None and isinstance(error, native.NativeBuildError)))
