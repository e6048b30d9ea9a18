"""A single run's reference (``run --reference``): the reference's compared outputs at the
run's communication points, by the same rules as a study's (``reference_choice``)."""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from . import models as references
from ..studies.study import SELF_SCHEME, CosimTask, reference_overrides
from ..systems.system import System
from .choice import ReferenceChoice, monolithic_variable
from .models import ReferenceModel
from .self_reference import Level, SelfReference, SelfRefinement, refinement_steps, self_reference


def uniform_step(start: float, stop: float, finest: float) -> float:
    """The largest step (stop - start) / N that is no larger than ``finest``."""
    span = stop - start
    return span / math.ceil(span / finest * (1 - 1e-12))


def reference_at(choice: ReferenceChoice, system: System, times: np.ndarray, finest: float,
                 order: tuple[str, ...] | None = None) -> tuple[Mapping[str, np.ndarray], SelfReference | None]:
    """The compared outputs of ``choice`` at ``times`` (a run's communication points, ``finest``
    its smallest step), and the self reference if that is the reference."""
    start, stop = float(times[0]), float(times[-1])
    source = choice.source
    if isinstance(source, ReferenceModel):
        solution = references.solve(source, stop=stop, start=start,
                                    overrides=dict(reference_overrides(system, source)))
        sample = solution.sample(times)
        return {o: sample[monolithic_variable(source, o)] for o in choice.compare}, None
    if isinstance(source, SelfRefinement):
        steps = refinement_steps(uniform_step(start, stop, finest), source.halvings)
        levels = []
        for h in steps:
            out = CosimTask(system, SELF_SCHEME, h, start, stop, order, outputs=choice.compare, keep_times=True).run()
            levels.append(Level(h, out.times, out.values))  # type: ignore[arg-type]
        limit = self_reference(levels, choice.compare, SELF_SCHEME.label)
        return {o: limit.trajectory.sample(o, times) for o in choice.compare}, limit
    source.check_covers(start, stop, finest)
    return {o: source.sample(o, times) for o in choice.compare}, None
