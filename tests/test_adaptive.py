"""The adaptive macro step: estimator, PI controller, rollback, limits; mocks and real FMUs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.errors import ConfigurationError
from orchestrator.master.adaptive import ErrorPer, PIController, RippleFilter, SmoothEstimate, StepControl, StepSizeError
from orchestrator.master.execution import Execution, MasterOptions, Recorder, simulate
from orchestrator.references import models as references
from orchestrator.references.compare import error_against
from orchestrator.systems.system import BuiltinSystem

from . import mocks


def adaptive_mock(tolerance: float, stop: float = 10.0, **control) -> tuple[Recorder, object, object]:
    plant, source = mocks.plant(), mocks.source()
    execution = Execution([plant, source], mocks.plant_source_connections(), MasterOptions(step=1.0, extrapolation=1))
    for s in (plant, source):
        s.initialize(0.0, stop, {})
    rec = Recorder()
    stats = execution.run_adaptive(0.0, stop, StepControl(tolerance, **control), [rec])
    return rec, stats, plant


@pytest.mark.parametrize("error_per, low, high", [
    # unit-time: the mismatch m = C H^(k+1) is held at TOL, so every instant's error rate is
    # TOL: the global error is proportional to TOL (measured 9.99..10.00 per decade).
    (ErrorPer.UNIT_TIME, 8.0, 12.5),
    # step: m H/(k+2) = C' H^(k+2) is held at TOL, so H ~ TOL^(1/(k+2)) and the global error
    # (N C' H^(k+2) / H ~ H^(k+1)) ~ TOL^((k+1)/(k+2)): 10^(2/3) = 4.64 per decade for k = 1
    # (measured 4.62..4.67). The bands allow for the controller's variation.
    (ErrorPer.STEP, 4.64 / 1.25, 4.64 * 1.25),
])
@pytest.mark.slow
def test_error_falls_with_the_tolerance_as_theory_says(error_per, low, high):
    errors = []
    for tol in (1e-3, 1e-4, 1e-5):
        rec, stats, _ = adaptive_mock(tol, error_per=error_per)
        errors.append(float(np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times)))))
    for a, b in zip(errors, errors[1:]):
        assert low <= a / b <= high


def test_the_clock_lands_on_stop_and_the_steps_add_up():
    rec, stats, _ = adaptive_mock(1e-4, stop=7.3)
    assert rec.times[0] == 0.0 and rec.times[-1] == 7.3
    assert np.all(np.diff(rec.times) > 0)
    assert len(rec.times) == stats.accepted + 1
    assert math.fsum(stats.steps) == pytest.approx(7.3, rel=1e-12)
    assert max(stats.steps) > 5 * min(stats.steps)  # the step really varies


def test_a_rejected_step_is_rolled_back_and_retried_smaller():
    rec, stats, plant = adaptive_mock(1e-4, initial_step=2.0, max_step=2.0, error_per=ErrorPer.UNIT_TIME)
    assert stats.rejected >= 1 and plant.restores == stats.rejected
    assert stats.steps[0] < 2.0
    # the accepted result still meets the tolerance's accuracy (error ~ TOL, within 10x)
    assert np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times))) < 1e-3


def test_rejection_at_the_minimum_step_stops_with_where_and_why():
    with pytest.raises(StepSizeError, match=r"minimum step 0\.5 s at t = 0 s: estimated coupling error"):
        adaptive_mock(1e-6, initial_step=0.5, min_step=0.5, max_step=1.0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(tolerance=0.0), "--tolerance"), (dict(tolerance=float("nan")), "--tolerance"),
    (dict(tolerance=1e-3, min_step=2.0, max_step=1.0), "--min-step = 2.0 is larger than --max-step"),
    (dict(tolerance=1e-3, initial_step=-1.0), "--initial-step"),
    (dict(tolerance=1e-3, ripple_time=-0.1), "--ripple-time = -0.1"),
    (dict(tolerance=1e-3, ripple_time=float("inf")), "--ripple-time = inf"),
])
def test_bad_step_control(kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        StepControl(**kwargs)


def test_initial_step_outside_the_limits():
    with pytest.raises(ConfigurationError, match="--initial-step"):
        StepControl(1e-3, initial_step=5.0, max_step=1.0).steps_for(0.0, 10.0)


def test_the_step_never_falls_below_the_minimum_after_an_accepted_step():
    # a controller that always asks for the smallest factor: accepted steps shrink, but only to
    # --min-step (an earlier version shrank them to nothing and divided by a zero step)
    class Shrinking(PIController):
        def after_accept(self, error: float) -> float:
            return self.SHRINK_MAX

    import orchestrator.master.execution as execution_module

    original = execution_module.PIController
    execution_module.PIController = Shrinking
    try:
        rec, stats, _ = adaptive_mock(1.0, stop=1.0, initial_step=0.1, min_step=1e-3)
    finally:
        execution_module.PIController = original
    assert min(stats.steps) >= 1e-3 * (1 - 1e-12) and rec.times[-1] == 1.0


def test_controller_factors_are_bounded():
    pi = PIController(order=2)
    assert pi.after_accept(1e-12) == PIController.GROW_MAX
    assert PIController.SHRINK_MAX <= pi.after_accept(0.99) <= 1.0
    assert pi.after_reject(1e9) == PIController.REJECT_MIN and pi.after_reject(1.01) < 1.0


@pytest.mark.parametrize("order", [2, 3, 4])
def test_controller_settles_at_its_target_for_every_order(order):
    # A model estimate err = C H^p: the PI loop must drive err to the setpoint 0.25 whatever p
    # (the old form, safety * err^(-0.7/p) * ..., settled at 0.9^(p/0.3): 0.50 / 0.35 / 0.25).
    pi, H = PIController(order), 1.0
    for _ in range(200):
        H *= pi.after_accept(3.0 * H ** order)
    assert 3.0 * H ** order == pytest.approx(0.25, rel=1e-9)


@pytest.mark.parametrize("name, value", [("target", 0.0), ("target", 1.0), ("safety", 1.5), ("safety", math.nan)])
def test_bad_controller_constants(name, value):
    with pytest.raises(ConfigurationError, match=f"{name} = {value!r} must lie in"):
        StepControl(1e-3, **{name: value})


# --- the ripple filter -----------------------------------------------------------------------------

def filtered(ripple_time: float, steps: list[tuple[float, list[float]]]) -> list[float]:
    """err of each step (H, signed estimates), every step accepted, from t = 0."""
    f, t, out = RippleFilter(ripple_time), 0.0, []
    for H, signed in steps:
        t += H
        out.append(f.error(t, H, np.array(signed)))
        f.accept()
    return out


def test_ripple_time_zero_is_the_raw_estimate():
    steps = [(0.1, [0.5, -2.0]), (0.3, [0.25, 0.1]), (0.05, [-3.0, 1.0])]
    assert filtered(0.0, steps) == [2.0, 0.25, 3.0]


@pytest.mark.parametrize("H, tau", [(0.01, 0.1), (0.1, 0.1), (1.0, 0.1)])
def test_a_systematic_error_counts_fully_at_any_step(H, tau):
    # a constant e: I tends to e / (1 - exp(-H / tau)), so err tends to |e| itself
    errs = filtered(tau, [(H, [-0.7, 0.2])] * 2000)
    assert errs[-1] == pytest.approx(0.7, rel=1e-12)
    assert all(e <= 0.7 * (1 + 1e-12) for e in errs)  # and builds up from below


def test_a_cancelling_ripple_does_not_count():
    # the mismatches of quadratic extrapolation at a kink on a uniform step: a third difference,
    # e.g. (1, -2, 1) times the kink's size, plus a small systematic part s; raw, the ripple
    # dominates (err = 2 - s), filtered over tau = 10 steps what is left is s plus the ripple's
    # largest partial sum (1) times 1 - exp(-H/tau): 0.105, plus the little the decay leaves of
    # earlier blocks (measured 0.107)
    s, H = 0.01, 0.01
    steps = [(H, [r + s]) for _ in range(100) for r in (1.0, -2.0, 1.0, 0.0)]
    raw, smooth = filtered(0.0, steps), filtered(10 * H, steps)
    assert max(raw[-40:]) == pytest.approx(2.0 - s)
    assert max(smooth[-40:]) <= 0.12 and max(smooth[-40:]) < max(raw[-40:]) / 10


def test_a_rejected_trial_leaves_the_memory_as_it_was():
    f = RippleFilter(1.0)
    f.error(0.1, 0.1, np.array([1.0]))
    f.accept()
    first = f.error(0.2, 0.1, np.array([100.0]))  # rejected: not accepted
    again = f.error(0.2, 0.1, np.array([100.0]))
    assert first == again
    f.error(0.15, 0.05, np.array([0.0]))
    f.accept()  # the retry: the memory holds 1.0 decayed, not the rejected 100
    assert f.error(0.25, 0.1, np.array([0.0])) < 1.0


@pytest.mark.slow
def test_smooth_companions_are_found_and_used_from_k_2_on(fmu_dir):
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    from orchestrator.master.execution import opened
    with opened(system) as slaves:
        for slave, component in zip(slaves, system.components):
            slave.initialize(0.0, 1.0, component.parameters)
        for k in (0, 1, 2):
            for companions in (False, True):
                execution = Execution(slaves, system.connections, MasterOptions(step=0.1, extrapolation=k),
                                      companions=companions)
                interface = execution.interface
                smooth = sorted(interface.columns[j] for j in interface.smooth_columns)
                # body.q has no companion; fluid.u_q has fluid.u_q_smooth, read only if asked for
                assert smooth == ["body.q", "fluid.u_q_smooth" if companions else "fluid.u_q"]
                assert ("fluid.u_q_smooth" in interface.columns) is companions
                used = StepControl(1e-3).smooth_columns(execution.macro_step)
                assert (used is None) is (k < 2 or not companions)
                off = StepControl(1e-3, smooth_estimate=SmoothEstimate.OFF)
                assert off.smooth_columns(execution.macro_step) is None and not off.reads_companions(k)
            assert StepControl(1e-3).reads_companions(k) is (k >= 2)


def fixed_error_at(system, reference, do_steps: int, extrapolation: int) -> float:
    """The fixed step's error at ``do_steps`` doSteps (two FMUs), interpolated in log-log between
    the two whole numbers of steps on [0, 50] around it."""
    steps = do_steps / 2
    points = []
    for n in (math.floor(steps), math.ceil(steps) + 1):
        run = simulate(system, MasterOptions(step=50.0 / n, extrapolation=extrapolation), stop=50.0)
        points.append((math.log(run.stats.do_steps), math.log(error_against(run, reference).max)))
    (x0, y0), (x1, y1) = points
    return math.exp(y0 + (y1 - y0) * (math.log(do_steps) - x0) / (x1 - x0))


@pytest.mark.slow
def test_advection_msd_adaptive_beats_the_fixed_step_at_equal_doSteps(fmu_dir):
    # Paper's case, t in [0, 50], linear extrapolation, the default error per step. Measured:
    # 0.94x, 0.95x, 0.77x, 0.76x, 0.71x the fixed step's error at the same doSteps for TOL =
    # 1e-2 .. 1e-6, and 4.6, 6.0, 5.0, 5.2 times less error per decade of TOL (theory 10^(2/3)
    # = 4.6). Asserted: the criterion (no worse than fixed at equal doSteps) at the
    # loosest and two tight tolerances, and the error falling 3.5..8x per decade.
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=50.0)
    errors = []
    for tol in (1e-2, 1e-4, 1e-5):
        run = simulate(system, MasterOptions(step=1.0, extrapolation=1), stop=50.0, control=StepControl(tol))
        errors.append(error_against(run, reference).max)
        assert errors[-1] <= fixed_error_at(system, reference, run.stats.do_steps, 1)
    assert 3.5 <= errors[1] / errors[2] <= 8


@pytest.mark.slow
def test_the_smooth_companion_lets_k2_beat_the_fixed_step_on_advection_msd(fmu_dir):
    # Quadratic extrapolation on the paper's case. Estimated from u_q itself the step follows
    # the kinks of u(q(t)) (whose errors cancel on a uniform step), jitters, and loses: measured
    # 1.86x the fixed step's error at the same doSteps at TOL 1e-5. Estimated from u_q_smooth
    # (the default): 0.57x at 1e-5 and 0.67x at 1e-6. Asserted: the criterion at both
    # tolerances with the companion, and the loss without it.
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=50.0)
    for tol, smooth in ((1e-5, SmoothEstimate.AUTO), (1e-6, SmoothEstimate.AUTO), (1e-5, SmoothEstimate.OFF)):
        run = simulate(system, MasterOptions(step=1.0, extrapolation=2), stop=50.0,
                       control=StepControl(tol, smooth_estimate=smooth))
        ratio = error_against(run, reference).max / fixed_error_at(system, reference, run.stats.do_steps, 2)
        assert (ratio <= 1.0) is (smooth is SmoothEstimate.AUTO), (tol, smooth, ratio)


@pytest.mark.slow
def test_the_ripple_filter_brings_k2_to_the_fixed_steps_error_on_advection_msd(fmu_dir):
    # The same from u_q itself (as with an FMU that has no smooth companion), TOL 1e-5: raw,
    # 1.86x the fixed step's error at the same doSteps, 125 rejections; with ripple time 0.1 s
    # (about dx/|q'|, the kinks' spacing in time): 0.96x, 15 rejections (Intel Xeon). On an AMD
    # EPYC (numpy 2.4.6, 2026-12-19): 1.76x and 121 raw, 1.14x and 14 filtered: the accepted
    # steps follow the last bits of the platform's libm, and the ratio near 1 moves with them.
    # Asserted: the filter is what makes the difference (the ratio falls to 0.52 / 0.65 of the
    # raw one, rejections to an eighth), and brings k = 2 within 25 % of the fixed step.
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=50.0)
    ratios, rejected = [], []
    for ripple_time in (0.0, 0.1):
        run = simulate(system, MasterOptions(step=1.0, extrapolation=2), stop=50.0,
                       control=StepControl(1e-5, ripple_time=ripple_time, smooth_estimate=SmoothEstimate.OFF))
        ratios.append(error_against(run, reference).max / fixed_error_at(system, reference, run.stats.do_steps, 2))
        assert run.adaptive is not None
        rejected.append(run.adaptive.rejected)
    assert ratios[1] < 0.75 * ratios[0] and ratios[0] > 1.5
    assert ratios[1] <= 1.25
    assert rejected[1] < rejected[0] / 4


@pytest.mark.parametrize("ripple", [[], ["--ripple-time", "0.1"], ["--smooth-estimate", "off"]])
@pytest.mark.slow
def test_cli_adaptive_run_writes_the_step_column(fmu_dir, tmp_path, capsys, ripple):
    out = tmp_path / "a.csv"
    assert main(["--build-dir", str(fmu_dir.parent), "run", "wave-msd", "--adaptive", "--tolerance", "1e-3",
                 "--extrapolation", "1", "--stop", "5", *ripple, "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["time", "wave.u_q", "body.q", "body.qdot", "body.impulse", "step"]
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    accepted = int(printed.split(" accepted")[0])
    assert data.shape[0] == accepted + 1 and "rejected steps" in printed
    np.testing.assert_allclose(np.diff(data[:, 0]), data[1:, -1], rtol=1e-12)
    assert data[-1, 0] == 5.0


def test_cli_step_times_replay_an_adaptive_run_to_the_last_bit(fmu_dir, tmp_path, capsys):
    # A rejected step leaves no trace: the FMUs' states are restored and the extrapolation keeps
    # only accepted points. So the accepted times, replayed as given steps, give the same values
    # exactly, for fewer doSteps (the rejected ones are not repeated). advection-msd, k = 1,
    # TOL 1e-5 on [0, 10]: 367 accepted and 2 rejected steps.
    adaptive, replay = tmp_path / "a.csv", tmp_path / "r.csv"
    base = ["--build-dir", str(fmu_dir.parent), "run", "advection-msd", "--extrapolation", "1"]
    assert main([*base, "--adaptive", "--tolerance", "1e-5", "--stop", "10", "--output", str(adaptive)]) == 0
    printed = capsys.readouterr().out
    accepted, rejected = int(printed.split(" accepted")[0]), int(printed.split(" and ")[1].split(" rejected")[0])
    assert rejected >= 1
    assert main([*base, "--step-times", str(adaptive), "--output", str(replay)]) == 0
    assert capsys.readouterr().out.startswith(f"{accepted} steps, {2 * accepted} doSteps")
    a, r = (np.genfromtxt(path, delimiter=",", names=True) for path in (adaptive, replay))
    assert r.dtype.names == a.dtype.names
    for name in a.dtype.names:
        if name != "step":
            np.testing.assert_array_equal(r[name], a[name], err_msg=name)
    # the adaptive run writes the H it chose, the replay t_i+1 - t_i: equal to rounding
    np.testing.assert_allclose(r["step"], a["step"], rtol=1e-12)


def test_cli_rejection_at_the_minimum_step_writes_nothing(fmu_dir, tmp_path, capsys):
    out = tmp_path / "a.csv"
    status = main(["--build-dir", str(fmu_dir.parent), "run", "advection-msd", "--adaptive", "--tolerance", "1e-6",
                   "--initial-step", "0.5", "--min-step", "0.5", "--stop", "5", "--output", str(out)])
    assert status == 1 and not out.exists()
    assert "minimum step" in capsys.readouterr().err
