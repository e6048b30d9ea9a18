"""The matrix exponential in plain numpy (no scipy): scaling and squaring with Pade approximants.

Higham's algorithm (N. J. Higham, "The scaling and squaring method for the matrix exponential
revisited", SIAM J. Matrix Anal. Appl. 26(4), 2005, algorithm 2.3): the diagonal Pade
approximant r_m(A) = V_m(A) - U_m(A) \\ (V_m(A) + U_m(A)) of the lowest degree m in
(3, 5, 7, 9) whose bound theta_m (his table 2.3) covers the 1-norm of A is exact to the unit
roundoff in exact arithmetic; above theta_9, A is scaled by 2^-s until its norm is <= theta_13
and r_13(A / 2^s) is squared s times. For the small exponentials of our models (the body's
8x8 Van Loan matrix, norm ~ H) it costs a few 8x8 products and one solve.
"""

from __future__ import annotations

from fractions import Fraction
from math import factorial

import numpy as np

#: theta_m of Higham (2005), table 2.3: the largest 1-norm for which r_m is exact to the unit roundoff.
THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
         9: 2.097847961257068e0, 13: 5.371920351148152e0}


def pade_coefficients(m: int) -> tuple[float, ...]:
    """The coefficients b_0 .. b_m of the degree-m diagonal Pade approximant of exp:
    b_j = (2m - j)! m! / ((2m)! j! (m - j)!), scaled so that b_m = 1 (as Higham's tables)."""
    exact = [Fraction(factorial(2 * m - j) * factorial(m), factorial(2 * m) * factorial(j) * factorial(m - j))
             for j in range(m + 1)]
    return tuple(float(b / exact[m]) for b in exact)


COEFFICIENTS = {m: pade_coefficients(m) for m in THETA}


def _pade(a: np.ndarray, m: int) -> np.ndarray:
    """r_m(a): U is the odd part, V the even part of the Pade numerator."""
    b = COEFFICIENTS[m]
    identity = np.eye(a.shape[0])
    a2 = a @ a
    if m == 13:  # Higham's evaluation with a2, a4, a6 only
        a4 = a2 @ a2
        a6 = a4 @ a2
        u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * identity)
        v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * identity
    else:
        powers = [identity, a2]
        while len(powers) <= m // 2:
            powers.append(powers[-1] @ a2)
        u = a @ sum(b[2 * k + 1] * powers[k] for k in range(m // 2 + 1))
        v = sum(b[2 * k] * powers[k] for k in range(m // 2 + 1))
    return np.linalg.solve(v - u, v + u)


def expm(a: np.ndarray) -> np.ndarray:
    """exp(a) of a square float matrix (Higham 2005, algorithm 2.3)."""
    a = np.asarray(a, dtype=float)
    norm = float(np.abs(a).sum(axis=0).max()) if a.size else 0.0
    for m in (3, 5, 7, 9):
        if norm <= THETA[m]:
            return _pade(a, m)
    s = max(0, int(np.ceil(np.log2(norm / THETA[13]))))
    result = _pade(a / 2.0 ** s, 13)
    for _ in range(s):
        result = result @ result
    return result
