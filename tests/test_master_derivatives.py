"""The master's extrapolation from output derivatives (``--derivatives``) against mock components
(tests/test_derivatives.py tests the FMUs' derivatives themselves).

The mocks (tests/mocks.py) give exact output derivatives and have closed-form or
matrix-exponential solutions, so every check is against theory or an independent solution.
"""

from __future__ import annotations

import csv
import logging
import math

import numpy as np
import pytest

from orchestrator.master.adaptive import StepControl
from orchestrator.master.algorithms import Algorithm, Iteration
from orchestrator.master.exchange import ExchangeMode, InputPolynomial
from orchestrator.master.execution import Execution, MasterOptions, Recorder, fixed_step_times, simulate
from orchestrator.master.extrapolation import Derivatives, Predictor
from orchestrator.references import models as references
from orchestrator.references.compare import error_against, fitted_order
from orchestrator.studies import derivatives as comparison
from orchestrator.systems.system import BuiltinSystem, Connection, Endpoint

from . import mocks
from .test_cli import build_dir, cli  # noqa: F401  (build_dir: a fixture)

HISTORY, AUTO, OUTPUTS = Derivatives.HISTORY, Derivatives.AUTO, Derivatives.OUTPUTS
STEPS = (0.1, 0.05, 0.025)
#: communication points whose steps change by up to 8x (0.1, 0.05, 0.2, 0.05, 0.4, 0.05)
TIMES = [0.0, 0.1, 0.15, 0.35, 0.4, 0.8, 0.85]


def run(slaves, connections, options: MasterOptions, times, control: StepControl | None = None):
    """(recorder, execution) of a run over ``times`` (fixed step if ``options.step`` spaces them),
    or adaptive from times[0] to times[-1] with ``control``."""
    recorder = Recorder()
    execution = Execution(slaves, connections, options)
    for s in slaves:
        s.initialize(times[0], times[-1], {})
    if control is None:
        uniform = np.allclose(np.diff(times), options.step)
        execution.run(times, [recorder], options.step if uniform else None)
    else:
        execution.run_adaptive(times[0], times[-1], control, [recorder])
    return recorder, execution


def oscillator_error(H: float, stop: float = 10.0, max_order: int | None = 2, **options) -> float:
    slaves, connections = mocks.oscillators(max_order)
    rec, _ = run(slaves, connections, MasterOptions(step=H, **options), fixed_step_times(0.0, stop, H))
    return float(np.max(np.abs(rec.column("A.p") - mocks.exact_oscillators(rec.times))))


def signal_into_accumulator(coefficients, **options):
    connection = (Connection(Endpoint("signal", "y"), Endpoint("acc", "u")),)
    rec, execution = run([mocks.polynomial_signal(coefficients), mocks.polynomial_accumulator()], connection,
                         MasterOptions(step=1.0, **options), TIMES)
    exact = np.polynomial.Polynomial(coefficients).integ()(rec.times)
    return rec.column("acc.z") - exact, execution


# --- Taylor is exact for polynomials, from the first step and across step changes --------------------
@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("scheme", [dict(), dict(algorithm=Algorithm.GAUSS_SEIDEL), dict(exchange=ExchangeMode.NAIVE),
                                    dict(iteration=Iteration(1e-13)), dict(input_polynomial=InputPolynomial.OFF)],
                         ids=["jacobi", "gauss-seidel", "naive", "iterate", "step-averages"])
@pytest.mark.parametrize("derivatives", [AUTO, OUTPUTS])
def test_taylor_is_exact_for_a_polynomial_of_degree_k_from_the_first_step(k, scheme, derivatives):
    # A degree-k signal is its own order-k Taylor polynomial, so the accumulator integrates it
    # exactly at every point, whatever the steps (TIMES change them by up to 8x); the values are
    # O(1), so 1e-13 leaves room for the rounding of the few operations per step only.
    errors, execution = signal_into_accumulator((0.3, -1.2, 0.7)[:k + 1], extrapolation=k, derivatives=derivatives,
                                                **scheme)
    assert execution.coupling.derivatives.used() == [f"signal.y (order{'s 1-' if k > 1 else ' '}{k})"]
    np.testing.assert_allclose(errors, 0.0, atol=1e-13)


@pytest.mark.parametrize("k", [1, 2])
def test_history_needs_k_steps_before_it_is_exact(k):
    # The history starts at lower order (the first step holds the value): the same polynomial
    # costs O(H^2) there, 6e-3 for k = 1 at H = 0.1 (|y'| H^2 / 2 = 1.2 * 0.01 / 2)
    errors, _ = signal_into_accumulator((0.3, -1.2, 0.7)[:k + 1], extrapolation=k)
    assert abs(errors[1]) > 1e-3
    np.testing.assert_allclose(errors[k:], errors[k], atol=1e-13)  # no error added once k + 1 points are known


# --- order of the prediction right after a change of step size -------------------------------------
@pytest.mark.parametrize("k", [1, 2])
def test_the_taylor_prediction_after_a_step_change_keeps_order_k_plus_1(k):
    # y = sin t, known every h = 0.2 s up to t0 = 1, then a step H = h / r. Taylor's theorem
    # with |sin^(k+1)| <= 1 bounds the Taylor mismatch by H^(k+1) / (k+1)!, whatever came before.
    # The history's polynomial through the points h apart misses by about
    # |y^(k+1)| / (k+1)! H (H + h) .. (H + k h): of order 1 in H once H << h.
    h, t0 = 0.2, 1.0
    past = t0 - h * np.arange(k, -1, -1)
    ratios = (4, 8, 16, 32)
    taylor, history = [], []
    for r in ratios:
        H = h / r
        with_derivatives, plain = Predictor(1, k), Predictor(1, k)
        for t in past:
            with_derivatives.push(t, np.array([math.sin(t)]), np.array([[math.cos(t)], [-math.sin(t)]]))
            plain.push(t, np.array([math.sin(t)]))
        exact = math.sin(t0 + H)
        taylor.append(abs(with_derivatives.point(t0 + H, t0, t0 + H)[0] - exact))
        history.append(abs(plain.point(t0 + H, t0, t0 + H)[0] - exact))
        assert taylor[-1] <= H ** (k + 1) / math.factorial(k + 1) * (1 + 1e-9)
    steps = [h / r for r in ratios]
    # the leading remainder term sin^(k+1)(1) H^(k+1) / (k+1)! dominates (next term: H / (k+2) of it)
    assert abs(fitted_order(steps, taylor) - (k + 1)) < 0.1
    assert abs(fitted_order(steps, history) - 1) < 0.25  # measured 1.10 (k = 1), 1.13 (k = 2)
    assert history[-1] > 10 * taylor[-1]  # measured 31x (k = 1), 2600x (k = 2) at r = 32


def test_replayed_step_changes_keep_the_taylor_order():
    # The oscillators over steps that alternate between H and H/4 (as after adaptive rejections):
    # with derivatives the coupling error keeps order k + 1 = 3 (measured 2.99) and stays below the
    # history's (which keeps order 3 at a fixed ratio of steps, measured 2.91, with 2.3 to 2.6x the error).
    errors, history_errors, scales = [], [], (0.1, 0.05, 0.025)
    for H in scales:
        pattern = np.tile([H, H / 4, H / 4, H / 4, H / 4], round(4 / (2 * H)))
        times = list(np.concatenate([[0.0], np.cumsum(pattern)]))
        for derivatives, sink in ((AUTO, errors), (HISTORY, history_errors)):
            slaves, connections = mocks.oscillators()
            rec, _ = run(slaves, connections, MasterOptions(step=1.0, extrapolation=2, derivatives=derivatives), times)
            sink.append(float(np.max(np.abs(rec.column("A.p") - mocks.exact_oscillators(rec.times)))))
    assert 2.85 <= fitted_order(scales, errors) <= 3.15  # theory 3; +-0.15 as for the fixed step below
    assert all(e < h / 2 for e, h in zip(errors, history_errors))


# --- global order on a smooth coupled problem --------------------------------------------------------
# The coupled oscillators: every signal is a state output whose first two derivatives are exact
# (p'' needs the input's value only). The prediction mismatch per step is O(H^(k+1)); the
# oscillator integrates its input, so the state's error per step is O(H^(k+2)) and the global
# error O(H^(k+1)), for history and Taylor alike: Taylor changes the constant. Measured orders
# 2.01..2.02 (k = 1) and 2.88..2.97 (k = 2) over H = 0.1 .. 0.025; bands +-0.15 around theory.
@pytest.mark.parametrize("algorithm", list(Algorithm))
@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.slow
def test_taylor_keeps_order_k_plus_1_and_lowers_the_error(algorithm, k):
    taylor = [oscillator_error(H, extrapolation=k, derivatives=AUTO, algorithm=algorithm) for H in STEPS]
    history = [oscillator_error(H, extrapolation=k, algorithm=algorithm) for H in STEPS]
    assert abs(fitted_order(STEPS, taylor) - (k + 1)) <= 0.15
    assert abs(fitted_order(STEPS, history) - (k + 1)) <= 0.15
    assert taylor[-1] < history[-1] / 2  # measured 2.5x / 3.7x (k = 1), 8.2x / 10x (k = 2)


def test_fewer_derivatives_than_the_order_fill_in_from_the_history():
    # An FMU that offers order 1 only, k = 2: the quadratic meets value and slope at t_n and
    # passes through y(t_n-1) (Hermite), still order 3 (measured 2.93), between the two others in error.
    hermite = [oscillator_error(H, max_order=1, extrapolation=2, derivatives=AUTO) for H in STEPS]
    taylor = [oscillator_error(H, extrapolation=2, derivatives=AUTO) for H in STEPS]
    history = [oscillator_error(H, extrapolation=2) for H in STEPS]
    assert abs(fitted_order(STEPS, hermite) - 3) <= 0.15
    assert taylor[-1] < hermite[-1] < history[-1]


def test_iteration_with_derivatives_keeps_its_order_and_one_pass_is_the_plain_step():
    # k = 2 iterated: the quadratic through value and slope at t0 and the end value, order 3;
    # one allowed pass must be the plain step to the last bit (save and restore change nothing).
    # Measured order 2.99.
    iterated = [oscillator_error(H, extrapolation=2, derivatives=AUTO, iteration=Iteration(1e-12)) for H in STEPS]
    assert abs(fitted_order(STEPS, iterated) - 3) <= 0.15
    plain = oscillator_error(0.1, extrapolation=2, derivatives=AUTO)
    once = oscillator_error(0.1, extrapolation=2, derivatives=AUTO, iteration=Iteration(1e300, 1))
    assert once == plain


# --- feedthrough outputs -------------------------------------------------------------------------------
def test_feedthrough_derivatives_with_held_inputs_cost_the_order():
    # source.y = sin^3 t + 0.5 x feeds through from the plant's x; its derivative with x held misses
    # 0.5 x', an O(H) error of the prediction, so ``outputs`` falls to order 1 (band 0.8..1.2,
    # measured 0.95); ``auto`` takes the history for y and keeps order 2 (measured 2.01).
    from scipy.integrate import solve_ivp

    exact = solve_ivp(lambda t, x: -0.5 * x + np.sin(t) ** 3, (0.0, 10.0), [0.0], method="DOP853",
                      rtol=1e-13, atol=1e-15, dense_output=True).sol
    errors = {}
    for derivatives in (AUTO, OUTPUTS):
        errors[derivatives] = []
        for H in STEPS:
            rec, execution = run([mocks.derivative_plant(), mocks.feedthrough_source()],
                                 mocks.plant_source_connections(),
                                 MasterOptions(step=H, extrapolation=1, derivatives=derivatives),
                                 fixed_step_times(0.0, 10.0, H))
            errors[derivatives].append(float(np.max(np.abs(rec.column("plant.x") - exact(rec.times)[0]))))
        used = execution.coupling.derivatives.used()
        assert used == (["plant.x (order 1)"] if derivatives is AUTO else ["plant.x (order 1)", "source.y (order 1)"])
    assert 1.85 <= fitted_order(STEPS, errors[AUTO]) <= 2.15
    assert 0.8 <= fitted_order(STEPS, errors[OUTPUTS]) <= 1.2


# --- the history setting, and FMUs without derivatives ---------------------------------------------------
SCHEMES = [dict(), dict(algorithm=Algorithm.GAUSS_SEIDEL), dict(exchange=ExchangeMode.NAIVE),
           dict(iteration=Iteration(1e-12)), dict(input_polynomial=InputPolynomial.OFF),
           dict(control=StepControl(1e-5))]


@pytest.mark.parametrize("scheme", SCHEMES, ids=["jacobi", "gauss-seidel", "naive", "iterate", "averages", "adaptive"])
@pytest.mark.parametrize("k", [0, 1, 2])
@pytest.mark.slow
def test_history_is_the_run_without_derivatives_bit_for_bit(scheme, k):
    # ``history`` never reads a derivative; ``auto`` and ``outputs`` on components without any
    # fall back to it: all three give the run of components that offer none, to the last bit.
    scheme = dict(scheme)
    control = scheme.pop("control", None)
    times = [0.0, 3.0] if control else fixed_step_times(0.0, 3.0, 0.1)
    results = []
    for max_order, derivatives in ((None, HISTORY), (2, HISTORY), (None, AUTO), (None, OUTPUTS)):
        slaves, connections = mocks.oscillators(max_order)
        rec, _ = run(slaves, connections, MasterOptions(step=0.1, extrapolation=k, derivatives=derivatives, **scheme),
                     times, control)
        results.append(rec.values)
        assert all(s.derivative_reads == 0 for s in slaves)
    assert all(np.array_equal(results[0], r) for r in results[1:])


def test_the_hold_reads_no_derivatives():
    # k = 0 is the zero-order hold: there is nothing for a derivative to do
    slaves, connections = mocks.oscillators()
    run(slaves, connections, MasterOptions(step=0.1, derivatives=OUTPUTS), fixed_step_times(0.0, 1.0, 0.1))
    assert all(s.derivative_reads == 0 for s in slaves)


def test_a_refused_derivative_falls_back_to_the_history_logged_once(caplog):
    # B declares order 2 but refuses it: B.p keeps order 1 (Hermite with the history), with one
    # warning, and B's state from before the refused call is restored (FMI allows nothing else
    # after an error); A keeps both orders.
    a, b = mocks.oscillator("A", 1.0), mocks.oscillator("B", 0.0, refuse=lambda order: order == 2)
    _, connections = mocks.oscillators()
    with caplog.at_level(logging.WARNING, logger="orchestrator.master"):
        _, execution = run([a, b], connections, MasterOptions(step=0.1, extrapolation=2, derivatives=AUTO),
                           fixed_step_times(0.0, 2.0, 0.1))
    assert execution.coupling.derivatives.used() == ["B.p (order 1)", "A.p (orders 1-2)"]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "B.p: no output derivative of order 2" in warnings[0]
    assert b.restores == 1 and a.restores == 0
    assert b.derivative_reads == 2 + 21  # the refused and the accepted probe, then one read at each of 21 points


def test_a_fully_refused_output_is_extrapolated_from_the_history():
    a, b = mocks.oscillator("A", 1.0), mocks.oscillator("B", 0.0, refuse=lambda order: True)
    _, connections = mocks.oscillators()
    rec, execution = run([a, b], connections, MasterOptions(step=0.1, extrapolation=1, derivatives=AUTO),
                         fixed_step_times(0.0, 2.0, 0.1))
    assert execution.coupling.derivatives.used() == ["A.p (order 1)"]
    # the same as A alone offering derivatives
    a2, b2 = mocks.oscillator("A", 1.0), mocks.oscillator("B", 0.0, max_order=None)
    same, _ = run([a2, b2], connections, MasterOptions(step=0.1, extrapolation=1, derivatives=AUTO),
                  fixed_step_times(0.0, 2.0, 0.1))
    assert np.array_equal(rec.values, same.values)


# --- the adaptive step -------------------------------------------------------------------------------
@pytest.mark.parametrize("algorithm", list(Algorithm))
def test_the_adaptive_step_with_derivatives_replays_and_beats_the_history(algorithm):
    # The estimate compares y(t1) with the Taylor prediction, which needs no earlier point, so it
    # is as sound after a change of step as on a uniform step. Replaying the accepted steps gives
    # the same values to the last bit (the derivatives used are the accepted tries'); at
    # TOL 1e-4 with k = 2, measured: 236 doSteps and error 1.7e-3 (Jacobi; Gauss-Seidel 5.2e-4)
    # against the history's 364 and 4.0e-3 (1.6e-3).
    outcomes = {}
    for derivatives in (AUTO, HISTORY):
        slaves, connections = mocks.oscillators()
        options = MasterOptions(step=1.0, extrapolation=2, derivatives=derivatives, algorithm=algorithm)
        rec, execution = run(slaves, connections, options, [0.0, 10.0], StepControl(1e-4))
        replay_slaves, _ = mocks.oscillators()
        replay, _ = run(replay_slaves, connections, options, list(rec.times))
        assert np.array_equal(rec.values, replay.values)
        error = float(np.max(np.abs(rec.column("A.p") - mocks.exact_oscillators(rec.times))))
        outcomes[derivatives] = (execution.coupling.stats.do_steps, error)
    assert outcomes[AUTO][0] < 0.8 * outcomes[HISTORY][0] and outcomes[AUTO][1] < outcomes[HISTORY][1]


# --- our FMUs ---------------------------------------------------------------------------------
@pytest.mark.parametrize("edition", ["fmi2", "fmi3"])
def test_our_fmus_give_the_body_s_derivatives_in_both_editions(fmu_dir, edition):
    # fmi2GetRealOutputDerivatives and fmi3GetOutputDerivatives through the master: auto reads
    # body.q's (no feedthrough), outputs also the fluid's u_q (feedthrough from q); both editions
    # run the same physics, so they agree to rounding (1e-12 m on q of order 1)
    folder = fmu_dir if edition == "fmi2" else fmu_dir / "fmi3"
    values = {}
    for derivatives, used in ((AUTO, ("body.q (orders 1-2)",)),
                              (OUTPUTS, ("body.q (orders 1-2)", "fluid.u_q (orders 1-2)"))):
        result = simulate(BuiltinSystem.ADVECTION_MSD.build(folder),
                          MasterOptions(step=0.05, extrapolation=2, derivatives=derivatives), stop=2.0)
        assert result.derivatives == used
        values[derivatives] = result.recorder.column("body.q")
    if edition == "fmi3":
        reference = simulate(BuiltinSystem.ADVECTION_MSD.build(fmu_dir),
                             MasterOptions(step=0.05, extrapolation=2, derivatives=OUTPUTS), stop=2.0)
        np.testing.assert_allclose(values[OUTPUTS], reference.recorder.column("body.q"), rtol=0, atol=1e-12)


def test_the_body_s_derivatives_leave_a_one_way_field_alone(fmu_dir):
    # With Jacobi the fluid's state does not depend on q (one-way coupling) and u_q is read at the
    # exchange's q: body.q's Taylor polynomial moves only the fluid's own account of the momentum
    # (fluid.impulse, along its input path q), never body.q beyond rounding: the body's inputs
    # u, u_der1, u_der2 are the same polynomial of u_q's history in both modes, computed along
    # with different derivative rows for q, which can move them by an ulp (measured: body.q
    # within 1.1e-16, one ulp of 0.5). Bound: 8 ulps of |q| <= 1; the impulse moves by 1.7e-4 (> 1e-6).
    system = BuiltinSystem.ADVECTION_MSD.build(fmu_dir)
    runs = {d: simulate(system, MasterOptions(step=0.1, extrapolation=2, derivatives=d), stop=5.0).recorder
            for d in (HISTORY, AUTO)}
    q_moved = np.abs(runs[HISTORY].column("body.q") - runs[AUTO].column("body.q")).max()
    impulse_moved = np.abs(runs[HISTORY].column("fluid.impulse") - runs[AUTO].column("fluid.impulse")).max()
    assert q_moved <= 8 * np.finfo(float).eps
    assert impulse_moved > 1e-6


@pytest.mark.slow
def test_gauss_seidel_reads_the_field_at_a_better_predicted_q(fmu_dir):
    # Gauss-Seidel steps the field first and reads its u_q(t1) at the q predicted for t1: the
    # Taylor prediction of q lowers the error of wave-msd at k = 1 by 30 % (measured 1.77e-4
    # against 2.52e-4 m at H = 0.05 over [0, 50] s; docs/output-derivatives.md has the sweep).
    system = BuiltinSystem.WAVE_MSD.build(fmu_dir)
    reference = references.solve(references.ReferenceModel.TRAVELLING_WAVE, stop=50.0)
    errors = {d: error_against(simulate(system, MasterOptions(step=0.05, extrapolation=1, derivatives=d,
                                                              algorithm=Algorithm.GAUSS_SEIDEL), stop=50.0),
                               reference).max for d in (HISTORY, AUTO)}
    assert errors[AUTO] < 0.8 * errors[HISTORY]


def test_the_command_line_option(capsys, build_dir, tmp_path):
    # run --derivatives names what it read; a bad value is a usage error naming the choices
    out = tmp_path / "run.csv"
    outcome = cli(capsys, build_dir, "run", "wave-msd", "--step", "0.1", "--stop", "1", "--extrapolation", "2",
                  "--derivatives", "auto", "--output", str(out))
    assert outcome.status == 0 and "output derivatives of body.q (orders 1-2)" in outcome.out
    bad = cli(capsys, build_dir, "run", "wave-msd", "--step", "0.1", "--stop", "1", "--derivatives", "taylor",
              "--output", str(tmp_path / "bad.csv"))
    assert bad.status == 2 and "history" in bad.err and "outputs" in bad.err
    assert not (tmp_path / "bad.csv").exists()


def test_the_comparison_of_the_docs_runs_and_tabulates(build_dir, tmp_path, monkeypatch):
    # python -m orchestrator.studies.derivatives on a small case: every run in the CSV, the
    # tables with fitted orders and the adaptive runs' error at the history's cost
    small = comparison.Case("wave-msd", "wave-msd", stop=2.0, steps=(0.1, 0.05), algorithms=(Algorithm.JACOBI,))
    monkeypatch.setattr(comparison, "CASES", (small,))
    monkeypatch.setattr(comparison, "TOLERANCES", (1e-3, 1e-4))
    assert comparison.main(["--output-dir", str(tmp_path), "--build-dir", str(build_dir), "--jobs", "1"]) == 0
    with open(tmp_path / "derivatives.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 3 * 2 + 2 * 3 * 2 and not any(r["failure"] for r in rows)
    text = (tmp_path / "derivatives.md").read_text()
    assert "| jacobi | 2 | auto |" in text and "| wave-msd | 2 | history | " in text
    assert "body.q (orders 1-2), wave.u_q (orders 1-2)" in text
