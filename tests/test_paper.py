"""`orchestrator paper`: every figure and the report, with numbers from the run."""

from __future__ import annotations

import re

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.references import models as references
from orchestrator.studies.future_work import EXTENSIONS, ORDERS, draw, figure_names, report_section, solve_extension
from orchestrator.studies.paper import FIGURES, steady_state
from orchestrator.systems.system import BuiltinSystem

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_steady_state_fit_recovers_a_sinusoid():
    t = np.linspace(0, 200, 4001)
    c, a, phi = steady_state(t, 0.3 + 0.2 * np.cos(t - 0.7))
    assert (c, a, phi) == pytest.approx((0.3, 0.2, -0.7), abs=1e-12)


@pytest.mark.slow
def test_paper_writes_every_figure_and_the_report(fmu_dir, tmp_path, capsys, monkeypatch):
    import orchestrator.studies.runners

    bars = []

    class Progress(orchestrator.studies.runners.Progress):  # the progress bar: as many steps as it announces
        def __init__(self, total: int, label: str) -> None:
            super().__init__(total, label)
            bars.append(self)

    monkeypatch.setattr(orchestrator.studies.runners, "Progress", Progress)
    out_dir = tmp_path / "paper"
    assert main(["--build-dir", str(fmu_dir.parent), "paper", "--output-dir", str(out_dir), "--step", "0.1"]) == 0
    assert len(bars) == 1 and bars[0].done == bars[0].total > 30
    future = [n for e in EXTENSIONS for n in figure_names(e)]
    assert sorted(p.name for p in out_dir.iterdir()) == sorted([*FIGURES, *future, "report.md"])
    for name in [*FIGURES, *future]:
        data = (out_dir / name).read_bytes()
        assert data.startswith(PNG_MAGIC)
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        assert width >= 800 and height >= 400 and len(data) > 30_000  # a real plot, not a blank image
    report = (out_dir / "report.md").read_text()
    # the excursion in the report is the reference's own maximum of q
    q_max = references.solve(references.ReferenceModel.PDE_ODE, stop=200.0).q_max
    assert f"q = {q_max:.4f} m > L = 1 m" in report
    # the steady amplitude of the sine-forced MSD: analytic |h A / (k - m w^2 + i b w)| ~ 0.5 for a
    # wave read at a fixed q; the body moves, so the fit differs; the report's value is the run's
    amplitudes = re.findall(r"\| sine-forced MSD \(eq. 10\) \| [0-9.]+ \| ([0-9.]+) \|", report)
    assert amplitudes and 0.3 < float(amplitudes[0]) < 0.7
    assert "H = 0.1 s" in report
    # the default it ran with, in its own words: linear extrapolation as in-step polynomials
    assert "linear extrapolation set as the in-step polynomial" in report and "step-averaged" not in report
    assert "## The paper's future work: two-way coupling and the Burgers fluid" in report
    assert all(f"### {e.label}" in report for e in EXTENSIONS)


@pytest.mark.slow
@pytest.mark.parametrize("extension", EXTENSIONS, ids=[e.key for e in EXTENSIONS])
def test_future_work_models_converge_at_their_orders(fmu_dir, tmp_path, extension):
    """Each extension's co-simulation against its own monolithic pde-ode, on [0, 20] s."""
    result = solve_extension(extension, BuiltinSystem.ADVECTION_MSD.build(fmu_dir), 0.1,
                             steps=(0.1, 0.05, 0.025), stop=20.0,
                             shown_base=BuiltinSystem.ADVECTION_MSD.build(fmu_dir / "fmi3"))
    # the reference really is the extension's model: its parameters carry the settings
    for name, value in extension.settings:
        assert result.reference.parameters[name.split(".")[1]] == value
    # Theory: hold 1, linear extrapolation 2 (step averages or polynomials, with the fluid's
    # kinks). Measured on [0, 50]: 1.01..1.12 and 1.94..2.17; +-0.3 as the study's agreement.
    # Two-way Burgers: 0.77 and 1.97 here (the hold reads u at the front the sink holds at the
    # body; docs/two-way-burgers.md), inside the same band.
    for k in ORDERS:
        assert result.orders[k] is not None and abs(result.orders[k] - (k + 1)) <= 0.3, result.orders
    # the hold's momentum residual per step falls at order 2 (ratio 4 per halving; 3..5.5)
    largest = [result.residual[H][0] for H in (0.1, 0.05, 0.025)]
    assert all(3.0 <= a / b <= 5.5 for a, b in zip(largest, largest[1:])), largest
    # the field drawn is the FMI 3.0 fluid's, recorded at every communication point of the run shown
    assert result.field is not None and result.field.u.shape == (201, 20)
    assert np.array_equal(result.field.times, result.shown.recorder.times)
    paths = [tmp_path / n for n in figure_names(extension)]
    draw(result, paths, 0.1)
    assert all(p.read_bytes().startswith(PNG_MAGIC) and p.stat().st_size > 20_000 for p in paths)
    section = "\n".join(report_section([result], 0.1))
    assert f"{result.errors[(1, 0.025)]:.3g}" in section
