"""`orchestrator paper`: every figure and the report, with numbers from the run."""

from __future__ import annotations

import re

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.paper import FIGURES, steady_state
from orchestrator import references

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_steady_state_fit_recovers_a_sinusoid():
    t = np.linspace(0, 200, 4001)
    c, a, phi = steady_state(t, 0.3 + 0.2 * np.cos(t - 0.7))
    assert (c, a, phi) == pytest.approx((0.3, 0.2, -0.7), abs=1e-12)


@pytest.mark.slow
def test_paper_writes_every_figure_and_the_report(fmu_dir, tmp_path, capsys):
    out_dir = tmp_path / "paper"
    assert main(["--build-dir", str(fmu_dir.parent), "paper", "--output-dir", str(out_dir), "--step", "0.1"]) == 0
    assert sorted(p.name for p in out_dir.iterdir()) == sorted([*FIGURES, "report.md"])
    for name in FIGURES:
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
