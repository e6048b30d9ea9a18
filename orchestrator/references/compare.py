"""Errors of a co-simulation against a reference, and convergence orders from a sweep."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..master.execution import RunResult
from .models import ReferenceSolution


@dataclass(frozen=True)
class Error:
    """Max and RMS over the communication points of |co-simulation - reference|."""

    max: float
    rms: float


def error_of(values: np.ndarray, reference: np.ndarray) -> Error:
    """Max and RMS of |values - reference| (same sampling)."""
    diff = np.asarray(values) - np.asarray(reference)
    return Error(float(np.max(np.abs(diff))), float(np.sqrt(np.mean(diff**2))))


def error_against(result: RunResult, reference: ReferenceSolution, column: str = "body.q",
                  variable: str = "q") -> Error:
    """Error of one recorded output against the reference's variable, at the communication points."""
    rec = result.recorder
    return error_of(rec.column(column), reference.sample(rec.times)[variable])


def fitted_order(steps: Sequence[float], errors: Sequence[float]) -> float:
    """Least-squares slope of log(error) against log(step)."""
    slope, _ = np.polyfit(np.log(np.asarray(steps, float)), np.log(np.asarray(errors, float)), 1)
    return float(slope)
