"""Plots a reader can read: one style per series, and the warm stepping time of the cost plot."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from orchestrator.master.adaptive import Estimator
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.exchange import ExchangeMode, InputPolynomial
from orchestrator.references.models import ReferenceModel
from orchestrator.results import new_figure, save_figure
from orchestrator.studies.study import AdaptiveRow, RunRow, StepClock, StudyConfig, StudyResult, schemes
from orchestrator.studies.report import (ErrorMeasure, output_measure, plot_error_vs_cost, plot_error_vs_step,
                                       series_styles)
from orchestrator.studies.styles import scheme_style
from orchestrator.systems.system import BuiltinSystem

DEMO_STEPS = (0.2, 0.1, 0.05)


def _look(style):
    return style.color, str(style.linestyle), style.marker, style.filled


def demo_result(fmu_dir, adaptive_series=((Estimator.INTERFACE, 0.0),)) -> StudyResult:
    """The demo study's series (Makefile: every algorithm, k = 0, 1, 2, both exchanges, an
    adaptive step for Jacobi ordered) with made-up errors: styles depend on the series only."""
    config = StudyConfig(BuiltinSystem.ADVECTION_MSD.build(fmu_dir), DEMO_STEPS,
                         schemes(list(Algorithm), [0, 1, 2], list(ExchangeMode)), ReferenceModel.PDE_ODE)
    rows = [RunRow(s, h, error_max=h * (i + 1), do_steps=int(100 / h)) for i, s in enumerate(config.schemes)
            for h in DEMO_STEPS]
    adaptive = [AdaptiveRow(s, tol, error_max=tol, do_steps=1000, estimator=estimator, ripple_time=ripple)
                for estimator, ripple in adaptive_series for s in config.schemes[:6:2] for tol in (1e-3, 1e-4)]
    return StudyResult(config, rows, [], [], 1.0, 1.0, adaptive=adaptive)


def test_every_series_of_the_demo_study_has_its_own_style(fmu_dir):
    result = demo_result(fmu_dir)
    styles = series_styles(result)
    assert len(styles) == 12 + 3  # fixed-step schemes, adaptive series
    looks = [_look(s) for s in styles.values()]
    assert len(set(looks)) == len(looks)
    # every fixed-step scheme its own colour (the bug: "jacobi k=0 ordered" and "gauss-seidel k=2
    # ordered" were both solid blue); an adaptive series shares its scheme's colour only
    fixed = [styles[s.label] for s in result.config.schemes]
    assert len({s.color for s in fixed}) == len(fixed)
    for label, style in styles.items():
        if "adaptive" in label:
            base = styles[label.split(", adaptive")[0]]
            assert style.color == base.color and (style.linestyle, style.marker) != (base.linestyle, base.marker)


def test_styles_stay_distinct_with_polynomial_variants_and_several_estimators(fmu_dir):
    every = [scheme_style(s) for s in schemes(list(Algorithm), [0, 1, 2], list(ExchangeMode), list(InputPolynomial))]
    assert len({_look(s) for s in every}) == len(every) == 36
    result = demo_result(fmu_dir, [(e, r) for e in Estimator for r in (0.0, 0.1)])
    looks = [_look(s) for s in series_styles(result).values()]
    assert len(looks) == 12 + 3 * 4 and len(set(looks)) == len(looks)


def _clock_of(durations):
    ticks = iter(np.concatenate([[0.0], np.cumsum(durations)]))
    clock = StepClock(clock=lambda: float(next(ticks)))
    clock.start([], None)
    for i in range(len(durations) + 1):
        clock.observe(i, 0.1 * i, np.zeros(0))
    return clock


def test_step_clock_leaves_out_the_warm_up_and_a_disturbed_block():
    # 100 steps of 10 ms: the first three slow (a cold worker: imports, first calls), and a
    # burst of disturbance in the middle (e.g. a core shared with another process)
    durations = [0.5, 0.2, 0.1] + [0.01] * 40 + [0.03] * 15 + [0.01] * 42
    clock = _clock_of(durations)
    assert clock.warm_seconds() == pytest.approx(100 * 0.01, rel=1e-9)  # the median of blocks of 18 steps
    assert sum(durations) > 1.8 * clock.warm_seconds()  # what timing the whole run would have said
    # a heavier step every fourth (e.g. a cache refill) is part of the cost: a mean, not a median step
    regular = _clock_of([0.01, 0.01, 0.01, 0.05] * 25)
    # (blocks of 18 steps hold 4 or 5 heavy ones: 0.019..0.021 s per step; a median step says 0.01)
    assert regular.warm_seconds() == pytest.approx(100 * 0.02, rel=0.1)
    assert _clock_of([0.01]).warm_seconds() == pytest.approx(0.01)  # one step: itself
    clock = StepClock()
    clock.start([], None)
    clock.observe(0, 0.0, np.zeros(0))
    assert math.isnan(clock.warm_seconds())  # no step timed


def test_step_clock_times_every_macro_step(fmu_dir):
    from orchestrator.studies.study import CosimTask, Scheme

    task = CosimTask(BuiltinSystem.WAVE_MSD.build(fmu_dir), Scheme(Algorithm.JACOBI, 0, ExchangeMode.ORDERED),
                     0.1, 0.0, 5.0)
    out = task.run()
    # the stepping of a warm process is part of the run's wall time (which also loads the FMUs)
    assert 0 < out.warm_step_s < out.wall_s
    assert out.do_steps == 2 * 50  # two FMUs, 50 steps


def test_the_legend_is_outside_every_axes(tmp_path):
    fig, axes = new_figure(1, 2, figsize=(8, 4))
    for ax in axes:
        for i in range(8):  # as many series as would cover the data of a small axes
            ax.plot([0, 1], [i, i + 1], label=f"series {i}")  # the same labels in both: listed once
    save_figure(fig, tmp_path / "plot.png", legend="right")
    assert (tmp_path / "plot.png").read_bytes().startswith(b"\x89PNG")
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [f"series {i}" for i in range(8)]
    box = legend.get_window_extent()  # as laid out when the file was written
    for ax in axes:
        assert ax.get_legend() is None and not box.overlaps(ax.get_window_extent())


@pytest.mark.slow
def test_error_plots_take_the_measure_to_show(fmu_dir, tmp_path):
    """A plot of another error (e.g. of another output) is a call with another measure."""
    result = demo_result(fmu_dir)
    result.rows[:] = [replace(r, error_rms=r.error_max / 2, warm_step_s=1e-4 * r.do_steps) for r in result.rows]
    result.adaptive[:] = [replace(a, error_rms=a.error_max / 2, warm_step_s=0.3) for a in result.adaptive]
    rms = ErrorMeasure("rms |q - q_ref|", "m", lambda r: r.error_rms)
    plot_error_vs_step(result, tmp_path / "step.png", [rms, output_measure(result, "body.q")])  # two panels
    plot_error_vs_cost(result, tmp_path / "cost.png", rms)
    assert all((tmp_path / n).stat().st_size > 20_000 for n in ("step.png", "cost.png"))
