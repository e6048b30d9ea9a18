"""fmus.physics.expm (plain-numpy matrix exponential) against scipy.linalg.expm and closed forms.

Tolerances: Higham's Pade degrees are chosen so that the approximant's truncation error is below
the unit roundoff u = 1.1e-16 relative to ||exp(A)||; what is left is the rounding of a few
matrix products and one linear solve, a small multiple of u times the condition of (V - U)
(~1 for these norms). scipy's expm (Al-Mohy & Higham 2009) has the same bound, so both agree
to a few hundred u: 1e-13 relative to the result's largest entry while no scaling is needed
(1-norm <= theta_9 ~ 2.1). Above, each of the s squarings can double the relative rounding
error of a non-normal matrix and both methods square differently: 1e-12 (~ 5000 u) for random
matrices of norm 5 and 10 (s = 0 and 1 with theta_13 = 5.37; measured up to 4e-13).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import linalg

from fmus.physics.body import BodyParams, BodyPropagator
from fmus.physics.expm import COEFFICIENTS, THETA, expm

TOLERANCE = 1e-13  # relative to max |exp(A)| without scaling, see the module docstring
SCALED_TOLERANCE = 1e-12  # with scaling and squaring of random non-normal matrices


def close(a: np.ndarray, b: np.ndarray, tolerance: float = TOLERANCE) -> bool:
    return float(np.abs(a - b).max()) <= tolerance * float(np.abs(b).max())


def test_pade_coefficients_are_highams():
    # Higham (2005), eq. (2.10)-(2.11): b for m = 3 and the first and last of m = 13
    assert COEFFICIENTS[3] == (120.0, 60.0, 12.0, 1.0)
    assert COEFFICIENTS[13][0] == 64764752532480000.0 and COEFFICIENTS[13][12] == 182.0


@pytest.mark.parametrize("norm", [1e-4, 1e-2, 0.2, 0.9, 2.0, 5.0, 10.0])
def test_random_matrices_match_scipy(norm: float):
    rng = np.random.default_rng(17)
    tolerance = TOLERANCE if norm <= THETA[9] else SCALED_TOLERANCE
    for size in (1, 2, 3, 8):
        for _ in range(5):
            a = rng.standard_normal((size, size))
            a *= norm / np.abs(a).sum(axis=0).max()
            assert close(expm(a), linalg.expm(a), tolerance), (size, norm)


def test_each_pade_degree_and_scaling_is_exercised():
    # one matrix just below each theta_m (degree m) and one above theta_13 (scaled and squared)
    base = np.array([[0.3, -1.0], [0.7, -0.2]])
    for m, theta in THETA.items():
        a = base * (0.99 * theta / np.abs(base).sum(axis=0).max())
        assert close(expm(a), linalg.expm(a)), m
    a = base * 3.0 * THETA[13]
    assert close(expm(a), linalg.expm(a))


def test_closed_forms():
    # a rotation: exp([[0, w], [-w, 0]]) = [[cos w, sin w], [-sin w, cos w]]; a nilpotent
    # Jordan block: exp(N) = I + N + N^2/2 exactly
    for w in (1e-3, 0.5, 3.0, 20.0):
        exact = np.array([[math.cos(w), math.sin(w)], [-math.sin(w), math.cos(w)]])
        assert close(expm(np.array([[0.0, w], [-w, 0.0]])), exact)
    n = np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    assert close(expm(n), np.eye(3) + n + n @ n / 2)
    assert np.array_equal(expm(np.zeros((4, 4))), np.eye(4))


@pytest.mark.parametrize("H", [1e-3, 0.01, 0.1, 1.0, 5.0])
@pytest.mark.parametrize("params", [BodyParams(), BodyParams(m=2.0, k=30.0, b=0.1, m_a=0.5)])
def test_body_van_loan_matrix_matches_scipy(H: float, params: BodyParams):
    # the body's 8x8 block chain (BodyPropagator._linear_maps): the entries the step uses
    prop = BodyPropagator(params)
    aug = np.zeros((8, 8))
    aug[:2, :2] = prop._A * H
    for j in range(3):
        aug[2 * j:2 * j + 2, 2 * j + 2:2 * j + 4] = np.eye(2) * H
    assert close(expm(aug), linalg.expm(aug))
    reference = linalg.expm(aug)
    used = (*reference[:2, :2].ravel(), *(reference[i, 2 * j + 1] for j in (1, 2, 3) for i in (0, 1)))
    assert np.allclose(prop._linear_maps(H), used, rtol=0.0, atol=TOLERANCE * np.abs(reference).max())
