"""End-to-end co-simulation of the real FMUs against the monolithic references (paper's case).

The `pde-ode` reference has the same MOL discretisation as the fluid FMU, so the difference
is the coupling error alone (the FMUs integrate their own equations exactly or at rtol 1e-12).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import SlaveError
from orchestrator.errors import ConfigurationError
from orchestrator.master.algorithms import Algorithm, Iteration
from orchestrator.master.exchange import ExchangeMode, InputPolynomial
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.references import models as references
from orchestrator.references.compare import error_against, fitted_order
from orchestrator.systems.system import BuiltinSystem, Endpoint

STOP = 50.0
STEPS = (0.2, 0.1, 0.05)


@pytest.fixture(scope="module")
def pde_ode() -> references.ReferenceSolution:
    return references.solve(references.ReferenceModel.PDE_ODE, stop=STOP)


@pytest.fixture(scope="module")
def advection_msd(fmu_dir: Path):
    return BuiltinSystem.ADVECTION_MSD.build(fmu_dir)


def errors(system, reference, options: MasterOptions) -> list[float]:
    return [error_against(simulate(system, replace(options, step=H), stop=STOP), reference).max
            for H in STEPS]


@pytest.fixture(scope="module")
def hold_errors(advection_msd, pde_ode) -> list[float]:
    return errors(advection_msd, pde_ode, MasterOptions(step=1.0))


@pytest.fixture(scope="module")
def linear_errors(advection_msd, pde_ode) -> list[float]:
    return errors(advection_msd, pde_ode, MasterOptions(step=1.0, extrapolation=1))


# Measured on this case: hold 0.99, linear 1.99 (design.md: ~0.3 H and ~0.17 H^2). The bands
# (+-0.15) leave room for the pre-asymptotic range at H = 0.2 without admitting the other order.
def test_zero_order_hold_is_first_order(hold_errors):
    assert 0.85 <= fitted_order(STEPS, hold_errors) <= 1.15
    assert 0.2 <= hold_errors[1] / 0.1 <= 0.4  # error constant ~0.3 H (design.md section 2)


def test_step_averaged_linear_extrapolation_is_second_order(linear_errors):
    assert 1.85 <= fitted_order(STEPS, linear_errors) <= 2.15
    assert 0.1 <= linear_errors[1] / 0.1**2 <= 0.25  # ~0.17 H^2


def test_naive_exchange_loses_the_second_order(advection_msd, pde_ode, linear_errors):
    naive = errors(advection_msd, pde_ode, MasterOptions(step=1.0, extrapolation=1, exchange=ExchangeMode.NAIVE))
    # u_q evaluated at last step's q is an O(H) lag: order 1 (band 0.8..1.4, measured 1.13)
    assert 0.8 <= fitted_order(STEPS, naive) <= 1.4
    assert naive[1] >= 5 * linear_errors[1]  # 5-10x at H = 0.1 (design.md section 2)


@pytest.mark.slow
def test_iteration_converges_and_is_no_worse_than_the_hold(advection_msd, pde_ode, hold_errors):
    H = 0.1
    result = simulate(advection_msd, MasterOptions(step=H, iteration=Iteration(1e-10)), stop=STOP)
    assert result.stats.not_converged == 0
    assert result.stats.max_change <= 1e-10
    assert max(result.stats.iterations) >= 2
    assert error_against(result, pde_ode).max <= hold_errors[STEPS.index(H)]


@pytest.mark.slow
def test_iteration_is_second_order(advection_msd, pde_ode):
    iterated = errors(advection_msd, pde_ode, MasterOptions(step=1.0, iteration=Iteration(1e-10)))
    assert 1.85 <= fitted_order(STEPS, iterated) <= 2.15  # trapezoidal coupling: order 2


def test_rollback_restores_exactly(advection_msd):
    # One allowed iteration saves and frees the FMU states but changes nothing: bit-identical.
    options = MasterOptions(step=0.1, extrapolation=1)
    plain = simulate(advection_msd, options, stop=5.0).recorder.values
    once = simulate(advection_msd, replace(options, iteration=Iteration(1e300, 1)), stop=5.0).recorder.values
    assert np.array_equal(plain, once)
    # Two iterations roll back once per step: the redo from restored states with the same
    # inputs would reproduce the step, so a converged iteration differs only by the new inputs.
    twice = simulate(advection_msd, replace(options, iteration=Iteration(1e-14, 2)), stop=5.0)
    assert twice.stats.do_steps == 2 * 2 * 50


def test_gauss_seidel_orders_differ_only_through_the_exchange(advection_msd, pde_ode, hold_errors):
    # The fluid's state does not depend on q: body-first Gauss-Seidel equals Jacobi exactly.
    body_first = simulate(advection_msd, MasterOptions(step=0.1, algorithm=Algorithm.GAUSS_SEIDEL,
                                                       order=("body", "fluid")), stop=STOP)
    assert error_against(body_first, pde_ode).max == pytest.approx(hold_errors[1], rel=1e-12)


@pytest.mark.parametrize("system,model", [
    (BuiltinSystem.WAVE_MSD, references.ReferenceModel.TRAVELLING_WAVE),
    (BuiltinSystem.WAVE_UNDERWATER_MSD, references.ReferenceModel.UNDERWATER),
])
def test_wave_systems_converge_to_their_references(fmu_dir, system, model):
    reference = references.solve(model, stop=20.0)
    errs = [error_against(simulate(system.build(fmu_dir), MasterOptions(step=H, extrapolation=1), stop=20.0),
                          reference).max for H in (0.1, 0.05)]
    assert 1.8 <= np.log2(errs[0] / errs[1]) <= 2.2  # step-averaged linear: order 2


def test_parameter_overrides_reach_the_fmus(advection_msd):
    heavy = advection_msd.with_parameters({Endpoint("body", "m"): 3.0})
    reference = references.solve(references.ReferenceModel.PDE_ODE, stop=10.0, overrides={"m": 3.0})
    result = simulate(heavy, MasterOptions(step=0.05, extrapolation=1), stop=10.0)
    assert error_against(result, reference).max < 1e-3  # ~0.17 H^2 = 4e-4 for m = 1


def test_failing_fmu_stops_with_its_own_message(advection_msd):
    strict = advection_msd.with_parameters({Endpoint("fluid", "outside"): 1})
    with pytest.raises(SlaveError, match=r"fluid: ModelError: q = 1\.0\d* .*outside the fluid domain"):
        simulate(strict, MasterOptions(step=0.1), stop=20.0)


@pytest.mark.slow
def test_polynomial_inputs_reach_third_order(advection_msd, pde_ode):
    # Issue: with in-step polynomials, quadratic extrapolation reaches order >= 2.6 over
    # H = 0.1, 0.05, 0.025 (theory 3; u(q(t)) is kinked where q crosses a grid node, since
    # the field is read by linear interpolation: measured 2.75), against ~2 with averages.
    steps = (0.1, 0.05, 0.025)
    poly = [error_against(simulate(advection_msd, MasterOptions(step=H, extrapolation=2), stop=STOP), pde_ode).max
            for H in steps]
    off = [error_against(simulate(advection_msd, MasterOptions(step=H, extrapolation=2,
                                                               input_polynomial=InputPolynomial.OFF),
                                  stop=STOP), pde_ode).max for H in steps]
    assert fitted_order(steps, poly) >= 2.6
    assert 1.85 <= fitted_order(steps, off) <= 2.3
    assert poly[-1] < off[-1] / 2


def test_polynomial_on_refuses_an_fmu_without_derivative_inputs(fmu_dir):
    with pytest.raises(ConfigurationError, match=r"wave\.q has no _der1/_der2 inputs"):
        simulate(BuiltinSystem.WAVE_MSD.build(fmu_dir),
                 MasterOptions(step=0.1, input_polynomial=InputPolynomial.ON), stop=1.0)
