"""The master (exchange, extrapolation, algorithms, execution) against mock components.

The mocks (tests/mocks.py) have exact solutions, so every check here is against theory or a
closed form, without any FMU.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.errors import AlgebraicLoopError, ConfigurationError
from orchestrator.master.algorithms import Algorithm, Iteration
from orchestrator.master.exchange import Exchange, ExchangeMode, InputPolynomial, Interface
from orchestrator.master.execution import Execution, MasterOptions, Recorder, fixed_step_times, step_count
from orchestrator.master.extrapolation import History, average_weights, point_weights, taylor_weights
from orchestrator.references.compare import fitted_order
from orchestrator.systems.system import Connection, Endpoint

from . import mocks


def run(slaves, connections, options: MasterOptions, stop: float, start: float = 0.0) -> Recorder:
    recorder = Recorder()
    execution = Execution(slaves, connections, options)
    for s in slaves:
        s.initialize(start, stop, {})
    execution.run(fixed_step_times(start, stop, options.step), [recorder], options.step)
    return recorder


def plant_source_error(H: float, stop: float = 10.0, **options) -> float:
    rec = run([mocks.plant(), mocks.source()], mocks.plant_source_connections(),
              MasterOptions(step=H, **options), stop)
    return float(np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times))))


STEPS = (0.1, 0.05, 0.025)


# --- extrapolation ----------------------------------------------------------------------
def test_adams_bashforth_weights_for_a_fixed_step():
    H = 0.1
    np.testing.assert_allclose(average_weights(np.array([0.0]), 0.0, H), [1.0])
    np.testing.assert_allclose(average_weights(np.array([-H, 0.0]), 0.0, H), [-0.5, 1.5])
    np.testing.assert_allclose(average_weights(np.array([-2 * H, -H, 0.0]), 0.0, H),
                               [5 / 12, -16 / 12, 23 / 12])


@settings(max_examples=60, deadline=None)
@given(coeffs=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
       t0=st.floats(-100, 100), H=st.floats(1e-3, 5), gaps=st.lists(st.floats(0.2, 3), min_size=2, max_size=2))
def test_step_average_and_point_are_exact_for_quadratics(coeffs, t0, H, gaps):
    # A degree-2 polynomial through 3 points is the quadratic itself, so its step average and
    # its value at t1 are exact up to rounding (relative 1e-8 allows for the ill-conditioned
    # extrapolation when the past points are far apart compared with H).
    c0, c1, c2 = coeffs
    times = np.array([t0 - H * (gaps[0] + gaps[1]), t0 - H * gaps[0], t0])
    p = lambda t: c0 + c1 * (t - t0) + c2 * (t - t0) ** 2
    t1 = t0 + H
    exact_avg = c0 + c1 * H / 2 + c2 * H**2 / 3
    scale = 1 + abs(c0) + abs(c1) * H + abs(c2) * H**2
    assert abs(average_weights(times, t0, t1) @ p(times) - exact_avg) <= 1e-8 * scale * (1 + sum(gaps)) ** 2
    assert abs(point_weights(times, t1, t0, t1) @ p(times) - p(t1)) <= 1e-8 * scale * (1 + sum(gaps)) ** 2
    # the in-step polynomial's coefficients (value, first and second derivative at t0), also
    # for unequal gaps (the adaptive step's history)
    value, first, second = taylor_weights(times, t0, t1) @ p(times)
    bound = 1e-8 * (1 + sum(gaps)) ** 2
    assert abs(value - c0) <= bound * scale
    assert abs(first - c1) <= bound * scale / H
    assert abs(second - 2 * c2) <= bound * scale / H**2


def test_history_falls_back_to_lower_order_at_the_start():
    h = History(1)
    h.push(0.0, np.array([2.0]))
    assert h.extrapolation(2, 0.0, 0.1).average() == pytest.approx([2.0])
    h.push(0.1, np.array([3.0]))
    assert h.extrapolation(2, 0.1, 0.2).average() == pytest.approx([3.5])  # linear: 3 + 10 * 0.05


# --- exchange ---------------------------------------------------------------------------
def test_ordered_exchange_reads_feedthrough_after_its_input_is_set():
    plant, source = mocks.plant(), mocks.source()
    itf = Interface([plant, source], mocks.plant_source_connections())
    # at t = 0: x = 1, source.x starts at 0: ordered gives y = sin 0 + 0.5 * 1, naive 0.5 * 0
    ordered = Exchange(itf, ExchangeMode.ORDERED).run()
    assert ordered[itf.columns.index("source.y")] == pytest.approx(0.5)
    plant2, source2 = mocks.plant(), mocks.source()
    itf2 = Interface([plant2, source2], mocks.plant_source_connections())
    naive = Exchange(itf2, ExchangeMode.NAIVE).run()
    assert naive[itf2.columns.index("source.y")] == 0.0
    # both leave the inputs set from what they read
    assert source2.get_values([source2.variables["x"].ref]) == [1.0]
    assert plant2.get_values([plant2.variables["y"].ref]) == [0.0]


def test_ordered_exchange_stages_follow_model_structure():
    itf = Interface([mocks.plant(), mocks.source()], mocks.plant_source_connections())
    stages = Exchange(itf, ExchangeMode.ORDERED).stages
    first = [itf.outputs[c].endpoint for _s, _v, cols in stages[0].reads for c in cols]
    second = [itf.outputs[c].endpoint for _s, _v, cols in stages[1].reads for c in cols]
    assert first == [Endpoint("plant", "x")] and second == [Endpoint("source", "y")]


def loop_system():
    a, b = mocks.feedthrough("A", 1.0, 1.0), mocks.feedthrough("B", 0.5, 0.0)
    connections = (Connection(Endpoint("A", "y"), Endpoint("B", "a")),
                   Connection(Endpoint("B", "y"), Endpoint("A", "a")))
    return [a, b], connections


def test_algebraic_loop_is_reported_with_the_variables():
    slaves, connections = loop_system()
    with pytest.raises(AlgebraicLoopError, match=r"A\.y -> B\.y -> A\.y|B\.y -> A\.y -> B\.y"):
        Execution(slaves, connections, MasterOptions(step=0.1))


def test_iteration_resolves_an_algebraic_loop():
    # y_A = a + 1, a = y_B = 0.5 y_A: fixed point y_A = 2, y_B = 1 (contraction factor 0.5)
    slaves, connections = loop_system()
    rec = run(slaves, connections, MasterOptions(step=0.1, iteration=Iteration(1e-12, 100)), 0.3)
    np.testing.assert_allclose(rec.column("A.y"), 2.0, atol=1e-11)
    np.testing.assert_allclose(rec.column("B.y"), 1.0, atol=1e-11)


def test_connection_errors_name_the_endpoint():
    with pytest.raises(ConfigurationError, match="plant.*no output variable 'nope'"):
        Interface([mocks.plant(), mocks.source()],
                  (Connection(Endpoint("plant", "nope"), Endpoint("source", "x")),))
    with pytest.raises(ConfigurationError, match="already connected"):
        Interface([mocks.plant(), mocks.source(), mocks.ramp()],
                  mocks.plant_source_connections() + (Connection(Endpoint("ramp", "x"), Endpoint("source", "x")),))


def test_linear_transformation_of_a_connection():
    # target = factor * source + offset: acc integrates 2 t + 1 exactly with GS linear inputs
    conn = (Connection(Endpoint("ramp", "x"), Endpoint("acc", "u"), factor=2.0, offset=1.0),)
    rec = run([mocks.ramp(), mocks.accumulator()], conn,
              MasterOptions(step=0.1, algorithm=Algorithm.GAUSS_SEIDEL, extrapolation=1), 1.0)
    assert rec.column("acc.z")[-1] == pytest.approx(1.0**2 + 1.0, abs=1e-12)


# --- algorithms -------------------------------------------------------------------------
@pytest.mark.parametrize("order,expected", [(None, lambda N, H: H**2 * N * (N + 1) / 2),
                                            (("acc", "ramp"), lambda N, H: H**2 * N * (N - 1) / 2)])
def test_gauss_seidel_uses_the_new_value_of_earlier_components(order, expected):
    # z' = u, u = x = t. Gauss-Seidel (ramp first) holds x(t_{k+1}) over the step:
    # z_N = H^2 N (N+1) / 2; with acc first it is the Jacobi sum H^2 N (N-1) / 2.
    H, N = 0.1, 10
    conn = (Connection(Endpoint("ramp", "x"), Endpoint("acc", "u")),)
    rec = run([mocks.ramp(), mocks.accumulator()], conn,
              MasterOptions(step=H, algorithm=Algorithm.GAUSS_SEIDEL, order=order), N * H)
    assert rec.column("acc.z")[-1] == pytest.approx(expected(N, H), rel=1e-12)
    jac = run([mocks.ramp(), mocks.accumulator()], conn, MasterOptions(step=H), N * H)
    assert jac.column("acc.z")[-1] == pytest.approx(H**2 * N * (N - 1) / 2, rel=1e-12)


def test_gauss_seidel_order_must_name_each_component():
    with pytest.raises(ConfigurationError, match="--order"):
        Execution([mocks.plant(), mocks.source()], mocks.plant_source_connections(),
                  MasterOptions(step=0.1, algorithm=Algorithm.GAUSS_SEIDEL, order=("plant", "nobody")))


# Bands of the fitted orders over H = 0.1, 0.05, 0.025: theory says 1 for the hold and 2 for the
# step-averaged linear and quadratic predictors (capped at 2 with constant inputs); +-0.15 covers
# the pre-asymptotic curvature measured here (all fits within 0.05 of theory).
@pytest.mark.parametrize("options,low,high", [
    (dict(), 0.85, 1.15),
    (dict(extrapolation=1), 1.85, 2.15),
    (dict(extrapolation=2), 1.85, 2.3),
    (dict(algorithm=Algorithm.GAUSS_SEIDEL, order=("plant", "source")), 0.85, 1.15),
    (dict(iteration=Iteration(1e-12)), 1.85, 2.15),
])
def test_convergence_order_against_the_exact_solution(options, low, high):
    errors = [plant_source_error(H, **options) for H in STEPS]
    assert low <= fitted_order(STEPS, errors) <= high


def test_naive_exchange_loses_the_second_order():
    ordered = [plant_source_error(H, extrapolation=1) for H in STEPS]
    naive = [plant_source_error(H, extrapolation=1, exchange=ExchangeMode.NAIVE) for H in STEPS]
    # the naive exchange evaluates y with last step's x: an O(H) lag, so order 1 (band +-0.2)
    assert 0.8 <= fitted_order(STEPS, naive) <= 1.2
    assert naive[-1] > 5 * ordered[-1]


def test_iteration_converges_and_beats_the_hold():
    plant, source = mocks.plant(), mocks.source()
    execution = Execution([plant, source], mocks.plant_source_connections(),
                          MasterOptions(step=0.1, iteration=Iteration(1e-12, 50)))
    for s in (plant, source):
        s.initialize(0.0, 10.0, {})
    rec = Recorder()
    stats = execution.run(fixed_step_times(0.0, 10.0, 0.1), [rec], 0.1)
    assert stats.not_converged == 0 and stats.max_change <= 1e-12
    assert max(stats.iterations) > 1  # it really iterated (and rolled back)
    assert plant.restores == sum(i - 1 for i in stats.iterations)
    iterated = float(np.max(np.abs(rec.column("plant.x") - mocks.exact_x(rec.times))))
    assert iterated <= plant_source_error(0.1)


def test_iteration_with_one_pass_equals_the_plain_step_bit_for_bit():
    # save + restore must not disturb anything: one allowed iteration is the plain Jacobi step
    plain = run([mocks.plant(), mocks.source()], mocks.plant_source_connections(),
                MasterOptions(step=0.1, extrapolation=1), 2.0)
    once = run([mocks.plant(), mocks.source()], mocks.plant_source_connections(),
               MasterOptions(step=0.1, extrapolation=1, iteration=Iteration(1e300, 1)), 2.0)
    assert np.array_equal(plain.values, once.values)


def test_observers_get_the_floats_as_read_and_the_recorder_stacks_them_as_they_come():
    # all outputs Real, no iteration: each point after the start is the exchange's own list
    seen = []

    class Keep:
        def start(self, columns, n_points):
            pass

        def observe(self, index, t, outputs):
            seen.append(outputs)

    rec = Recorder()
    execution = Execution([mocks.plant(), mocks.source()], mocks.plant_source_connections(), MasterOptions(step=0.1))
    for s in execution.interface.slaves:
        s.initialize(0.0, 1.0, {})
    execution.run(fixed_step_times(0.0, 1.0, 0.1), [rec, Keep()], 0.1)
    assert all(type(row) is list and all(type(v) is float for v in row) for row in seen[1:])
    assert np.array_equal(rec.values, np.array([list(row) for row in seen]))
    assert rec.values.dtype == np.float64 and rec.values.shape == (11, len(rec.columns))
    rec.observe(11, 1.1, seen[-1])  # a point added after the values were read shows in them
    assert rec.values.shape[0] == 12 and rec.times[-1] == 1.1


# --- execution: time ---------------------------------------------------------------------
def test_every_communication_point_is_recorded_at_start_plus_i_h():
    start, H = 0.1, 0.1
    rec = run([mocks.ramp(), mocks.accumulator()], (Connection(Endpoint("ramp", "x"), Endpoint("acc", "u")),),
              MasterOptions(step=H), 2.0, start=start)
    assert np.array_equal(rec.times, start + np.arange(20) * H)
    assert rec.column("ramp.x")[0] == 0.0


@pytest.mark.parametrize("start,stop,H,message", [
    (0.0, 1.0, 0.3, "not a whole number of steps"),
    (1.0, 1.0, 0.1, "must be greater"),
    (0.0, float("nan"), 0.1, "not a finite number"),
])
def test_bad_time_intervals(start, stop, H, message):
    with pytest.raises(ConfigurationError, match=message):
        step_count(start, stop, H)


@pytest.mark.parametrize("H", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_step(H):
    with pytest.raises(ConfigurationError, match="--step"):
        MasterOptions(step=H)


def test_step_count_accepts_rounding_of_decimal_steps():
    assert step_count(0.0, 50.0, 0.1) == 500
    assert step_count(0.0, 200.0, 0.01) == 20000


# --- in-step input polynomials ------------------------------------------------------------
@pytest.fixture(scope="module")
def smooth_exact():
    """x' = -0.5 x + sin(t)^3, x(0) = 0, by DOP853 at rtol 1e-13 (an independent solve)."""
    from scipy.integrate import solve_ivp

    return solve_ivp(lambda t, x: -0.5 * x + np.sin(t) ** 3, (0.0, 10.0), [0.0], method="DOP853",
                     rtol=1e-13, atol=1e-15, dense_output=True).sol


def smooth_error(exact, H: float, **options) -> float:
    rec = run([mocks.polynomial_plant(x0=0.0), mocks.smooth_source()], mocks.plant_source_connections(),
              MasterOptions(step=H, **options), 10.0)
    return float(np.max(np.abs(rec.column("plant.x") - exact(rec.times)[0])))


def test_polynomial_inputs_lift_the_order_cap(smooth_exact):
    # theory: O(H^(k+1)) once the input is the polynomial itself (k = 2: 3, band 2.8..3.3),
    # against the cap of 2 for step averages (band 1.85..2.3)
    poly = [smooth_error(smooth_exact, H, extrapolation=2) for H in STEPS]
    averages = [smooth_error(smooth_exact, H, extrapolation=2, input_polynomial=InputPolynomial.OFF) for H in STEPS]
    assert 2.8 <= fitted_order(STEPS, poly) <= 3.3
    assert 1.85 <= fitted_order(STEPS, averages) <= 2.3
    assert poly[-1] < averages[-1] / 2  # measured 2.3x at H = 0.025, growing as H falls


def test_derivative_inputs_left_at_zero_are_the_held_input():
    # with polynomials off the polynomial plant gets u_der = 0: exactly the plain plant
    off = run([mocks.polynomial_plant(), mocks.source()], mocks.plant_source_connections(),
              MasterOptions(step=0.1, extrapolation=2, input_polynomial=InputPolynomial.OFF), 2.0)
    plain = run([mocks.plant(), mocks.source()], mocks.plant_source_connections(),
                MasterOptions(step=0.1, extrapolation=2), 2.0)
    assert np.array_equal(off.values, plain.values)
def test_polynomial_hold_is_the_plain_hold_bit_for_bit():
    hold = run([mocks.polynomial_plant(), mocks.source()], mocks.plant_source_connections(),
               MasterOptions(step=0.1), 2.0)
    plain = run([mocks.plant(), mocks.source()], mocks.plant_source_connections(), MasterOptions(step=0.1), 2.0)
    assert np.array_equal(hold.values, plain.values)


def test_polynomial_on_needs_the_derivative_inputs():
    with pytest.raises(ConfigurationError, match=r"source\.x has no _der1/_der2 inputs"):
        Execution([mocks.polynomial_plant(), mocks.source()], mocks.plant_source_connections(),
                  MasterOptions(step=0.1, input_polynomial=InputPolynomial.ON))
