"""Balances: a quantity one component hands another, counted by both, that coupling must conserve.

A ``system.Balance`` names two cumulative outputs of the same quantity: what the receiver got so far
and what the giver handed over by its own account. In ``advection-msd`` it is the momentum
the fluid hands the body, ``body.impulse`` (int h u dt over the inputs the body was given)
against ``fluid.impulse`` (int h u(q(t), t) dt along the q the fluid was given). The residual
of a macro step from t_i to t_{i+1} is

    r_i = (received(t_{i+1}) - received(t_i)) - (given(t_{i+1}) - given(t_i))     (N s)

zero for an exact exchange; a held or extrapolated input makes it O(H^(k+2)) per step (the
mismatch between the two sides' inputs, O(H^(k+1)), integrated over the step). Divided by H
it is the step's mean force mismatch, which the adaptive step can control
(``adaptive.Estimator.BALANCE``).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..errors import ConfigurationError
from ..systems.system import Balance, ParameterValue


def balance_columns(balance: Balance, columns: Sequence[str]) -> tuple[int, int]:
    """Positions of (received, given) among the recorded ``columns`` (error if missing)."""
    found = []
    for end in (balance.received, balance.given):
        if str(end) not in columns:
            raise ConfigurationError(f"balance {balance.name!r}: {end} is not an output of the system "
                                     f"(outputs: {', '.join(columns)})")
        found.append(list(columns).index(str(end)))
    return found[0], found[1]


def check_shared(balance: Balance, values: Mapping[str, Mapping[str, ParameterValue | None]],
                 defaults: Mapping[str, Mapping[str, ParameterValue | None]] | None = None) -> None:
    """ConfigurationError if the two sides of ``balance`` give one of its ``shared`` parameters
    different values. ``values[component][parameter]``: the value the run uses (set, else the
    FMU's start value; None if the FMU lacks it); ``defaults``: the FMUs' start values, so that
    the suggested fix keeps the value that was set on purpose (the one that is not the default)."""
    for name in balance.shared:
        sides = [(end.component, values.get(end.component, {}).get(name))
                 for end in (balance.received, balance.given)]
        for component, value in sides:
            if value is None:
                raise ConfigurationError(f"balance {balance.name!r}: {component} has no parameter {name!r}, "
                                         "which both sides must share")
        (a, va), (b, vb) = sides
        if va == vb:
            continue
        chosen = [(c, v) for c, v in sides if defaults is not None and v != defaults.get(c, {}).get(name)]
        if len(chosen) == 1:  # keep the value that was set; give it to the other side too
            (c, v), = chosen
            other = b if c == a else a
            fix = f"to use {c}.{name} = {v!r} on both sides, add --set {other}.{name}={v!r}"
        else:
            fix = f"set one value on both sides, e.g. --set {b}.{name}={va!r} or --set {a}.{name}={vb!r}"
        raise ConfigurationError(f"{a}.{name} = {va!r} and {b}.{name} = {vb!r} differ: the balance "
                                 f"{balance.name!r} needs one {name} on both sides ({fix})")


def residuals(balance: Balance, columns: Sequence[str], values: np.ndarray) -> np.ndarray:
    """r_i per communication point (rows of ``values``): 0 at the first, then per step."""
    received, given = balance_columns(balance, columns)
    out = np.zeros(values.shape[0])
    out[1:] = np.diff(values[:, received]) - np.diff(values[:, given])
    return out


def step_residual(columns: tuple[int, int], before: np.ndarray, after: np.ndarray) -> float:
    """The residual of one step from the outputs at its start and end (``balance_columns``)."""
    received, given = columns
    return float((after[received] - before[received]) - (after[given] - before[given]))
