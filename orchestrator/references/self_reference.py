"""The co-simulation's own converged limit (``--reference self``): refinement, Richardson
extrapolation and the grid convergence index (GCI) in the manner of Roache.

The most accurate scheme is run at h_j = h_0 / 2^j, j = 0..J (h_0 the sweep's finest macro
step, J >= 3 halvings). Per compared output y, on the communication points of h_0 (which every
level shares):

    d_j = max |y_{j-1} - y_j|                    j = 1..J   (change per halving)
    R_j = d_{j-1} / d_j                          j = 2..J   (successive ratios)
    p   = log2(R_J)                                         (observed order, finest levels)

The finest levels are in the asymptotic range when the ratios before the last match the
observed order, |R_j / 2^p - 1| <= 10 % for j = 2..J-1: this is Roache's check that
GCI_coarse / (2^p GCI_fine) is 1, with four or more levels so that it can fail. Then the
reference is the Richardson extrapolation on the points of h_{J-1}

    y_ref = y_J + (y_J - y_{J-1}) / (2^p - 1)

and its estimated error the largest change of that extrapolation from the same extrapolation
one level coarser (y_{J-1} + (y_{J-1} - y_{J-2}) / (2^p - 1), on the points of h_{J-2}): a
limit that is right changes no more. Roache's GCI of the finest level, Fs |y_J - y_{J-1}| /
(2^p - 1) with Fs = 1.25, is reported beside it: it bounds the finest level's own error.
Outside the asymptotic range no extrapolation is trusted: the reference is the finest level
itself and its estimated error d_J, the last change (an error that halves or better per
halving is at most that). Levels that do not change at all (d_J = 0) are the limit itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..errors import ConfigurationError
from .tabulated import Trajectory

#: Successive ratios must match 2^p this closely for the asymptotic range.
RATIO_MATCH = 0.10
#: Roache's safety factor for a GCI from three or more levels.
SAFETY_FACTOR = 1.25
#: Halvings beyond the sweep's finest step by default (four levels: two ratios to compare).
DEFAULT_HALVINGS = 3


@dataclass(frozen=True)
class Level:
    """One refinement run: its step and its outputs at its communication points."""

    step: float
    times: np.ndarray
    values: Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Refinement:
    """What the refinement measured for one output."""

    output: str
    changes: tuple[float, ...]  #: d_j, j = 1..J
    ratios: tuple[float, ...]  #: R_j, j = 2..J
    order: float | None  #: observed p (None: no convergence seen)
    asymptotic: bool
    extrapolated: bool  #: the reference is the Richardson limit (else the finest level)
    error_estimate: float  #: of the reference, same unit as the output
    gci: float | None = None  #: Roache's GCI of the finest level (asymptotic range only)

    @property
    def verdict(self) -> str:
        """One phrase: in the asymptotic range or not, and why."""
        if self.order is None and self.changes and self.changes[-1] == 0.0:
            return "exact: the finest levels do not change"
        ratios = ", ".join(f"{r:.3g}" for r in self.ratios)
        if self.asymptotic:
            return f"in the asymptotic range (ratios {ratios} agree within {RATIO_MATCH:.0%}; p = {self.order:.3g})"
        if self.order is None:
            return f"NOT converging (ratios {ratios}: the change does not fall with the step)"
        return f"NOT in the asymptotic range (ratios {ratios} differ by more than {RATIO_MATCH:.0%})"


@dataclass(frozen=True)
class SelfReference:
    """The converged limit as a table, with what the refinement measured per output."""

    steps: tuple[float, ...]  #: h_0 .. h_J
    scheme: str  #: label of the scheme that was refined
    trajectory: Trajectory
    refinements: Mapping[str, Refinement]

    @property
    def asymptotic(self) -> bool:
        """Every compared output's finest levels are in the asymptotic range (or exact)."""
        return all(r.asymptotic for r in self.refinements.values())


def refinement_steps(finest: float, halvings: int) -> tuple[float, ...]:
    """h_0 = ``finest`` and its halvings h_j = finest / 2^j, j = 1..halvings."""
    if halvings < DEFAULT_HALVINGS:
        raise ConfigurationError(f"--self-halvings {halvings!r}: needs at least {DEFAULT_HALVINGS} (four levels: "
                                 "two successive ratios to check the asymptotic range)")
    return tuple(finest / 2**j for j in range(halvings + 1))


def _on_coarse(level: Level, output: str, factor: int) -> np.ndarray:
    return np.asarray(level.values[output])[::factor]


def refine(output: str, levels: Sequence[Level]) -> tuple[Refinement, np.ndarray, np.ndarray]:
    """The refinement of one output over ``levels`` (h_0 first, each half the one before):
    what was measured, and the reference's times and values."""
    J = len(levels) - 1
    coarse = [_on_coarse(lv, output, 2**j) for j, lv in enumerate(levels)]
    changes = tuple(float(np.max(np.abs(a - b))) for a, b in zip(coarse, coarse[1:]))
    ratios = tuple(a / b if b > 0 else math.inf for a, b in zip(changes, changes[1:]))
    finest, second = levels[J], levels[J - 1]
    if changes[-1] == 0.0:
        exact = Refinement(output, changes, ratios, None, True, False, 0.0)
        return exact, finest.times, np.asarray(finest.values[output])
    order = math.log2(ratios[-1]) if math.isfinite(ratios[-1]) and ratios[-1] > 1.0 else None
    asymptotic = order is not None and all(abs(r / 2**order - 1) <= RATIO_MATCH for r in ratios[:-1])
    if not asymptotic:
        return (Refinement(output, changes, ratios, order, False, False, changes[-1]), finest.times,
                np.asarray(finest.values[output]))
    def extrapolated(j: int) -> np.ndarray:
        """Richardson from levels j - 1 and j, on the points of h_{j-1}."""
        fine, coarse = np.asarray(levels[j].values[output])[::2], np.asarray(levels[j - 1].values[output])
        return fine + (fine - coarse) / (2**order - 1)

    limit = extrapolated(J)
    estimate = float(np.max(np.abs(limit[::2] - extrapolated(J - 1))))
    gci = SAFETY_FACTOR * float(np.max(np.abs(np.asarray(finest.values[output])[::2]
                                              - np.asarray(second.values[output])))) / (2**order - 1)
    return Refinement(output, changes, ratios, order, True, True, estimate, gci), second.times, limit


def self_reference(levels: Sequence[Level], outputs: Sequence[str], scheme: str) -> SelfReference:
    """The limit of ``levels`` (h_0 first, halving) for each of ``outputs``, as one table (on the
    points of h_{J-1}; an output not extrapolated is read there from the finest level)."""
    if len(levels) < DEFAULT_HALVINGS + 1:
        raise ConfigurationError(f"the self reference needs {DEFAULT_HALVINGS + 1} levels, got {len(levels)}")
    times = levels[-2].times
    values, refinements = {}, {}
    for output in outputs:
        refinement, t, y = refine(output, levels)
        values[output] = y if t.size == times.size else y[::2]
        refinements[output] = refinement
    return SelfReference(tuple(lv.step for lv in levels), scheme, Trajectory("self", times, values), refinements)


@dataclass(frozen=True)
class SelfRefinement:
    """``--reference self``: refine the sweep's finest step ``halvings`` times."""

    halvings: int = DEFAULT_HALVINGS

    def __post_init__(self) -> None:
        refinement_steps(1.0, self.halvings)  # validates

    label = "self"
