"""The README as a user meets it: its Quick start runs as printed, its links lead to files.

The Quick start is run by bash in a scratch folder that looks like a clone after ``make demo``
(``.venv`` and ``build/fmus``, ``build/ssp`` linked from this checkout), so the commands write
their outputs there and not into the checkout.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
FENCED = re.compile(r"^```(\w*)\n(.*?)^```$", re.DOTALL | re.MULTILINE)
LINK = re.compile(r"\]\(([^)\s]+)\)")


def section(text: str, title: str) -> str:
    """The body of the ``## title`` section of a Markdown text (up to the next ``## ``)."""
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.DOTALL | re.MULTILINE)
    assert match, f"README has no section '## {title}'"
    return match.group(1)


def quick_start_blocks() -> list[str]:
    """The shell blocks of the README's Quick start, in order."""
    return [body for lang, body in FENCED.findall(section(README.read_text(), "Quick start")) if lang == "sh"]


def test_quick_start_has_a_run_a_study_and_an_fmu_in_fmpy() -> None:
    blocks = quick_start_blocks()
    text = "\n".join(blocks)
    assert blocks[0].startswith(". .venv/bin/activate\n"), "the Quick start must first put orchestrator on PATH"
    assert "orchestrator run " in text and "orchestrator study " in text and "simulate_fmu(" in text
    assert "../shared" not in README.read_text()
    assert len(README.read_text().splitlines()) <= 300, "the README is a short page: details go to docs/"


def test_set_up_section_names_the_two_commands() -> None:
    blocks = [body for _, body in FENCED.findall(section(README.read_text(), "Set-up: two commands"))]
    assert blocks == ["make demo\nmake test\n"]


@pytest.mark.parametrize("page", [README, *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name)
def test_relative_links_point_at_existing_files(page: Path) -> None:
    targets = [t.split("#")[0] for t in LINK.findall(page.read_text()) if not re.match(r"\w+://|#", t)]
    missing = [t for t in targets if t and not (page.parent / t).exists()]
    assert not missing, f"{page.name} links to missing files: {missing}"


@pytest.mark.slow
def test_quick_start_runs_as_printed(tmp_path: Path) -> None:
    # After `make demo` (or `make build`, which `make test` runs first) the checkout has .venv/
    # and the built FMUs and .ssp files; without them there is nothing to run the README with.
    needed = [ROOT / ".venv" / "bin" / "activate", ROOT / "build" / "fmus", ROOT / "build" / "ssp"]
    if not all(p.exists() for p in needed):
        pytest.skip("needs .venv and build/ (make build)")
    os.symlink(ROOT / ".venv", tmp_path / ".venv")
    (tmp_path / "build").mkdir()
    for name in ("fmus", "ssp"):
        os.symlink(ROOT / "build" / name, tmp_path / "build" / name)
    script = "set -euo pipefail\n" + "\n".join(quick_start_blocks())
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, f"Quick start failed:\n{done.stdout}\n{done.stderr}"
    out = done.stdout
    assert "usage: orchestrator" in out
    # run: 50 s at H = 0.05 is 1000 steps; the CSV has the start and every step, q moves.
    rows = (tmp_path / "build" / "run.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[0] == "time" and "body.q" in header and len(rows) == 1002
    # The README quotes the run's coupling error to two digits: 5.6e-4 m.
    error = max(abs(float(r.split(",")[header.index("error[body.q]")])) for r in rows[1:])
    assert f"{error:.1e}" == "5.6e-04", error
    assert (tmp_path / "build" / "run.png").stat().st_size > 0
    # study: the hold and linear extrapolation, each at three steps.
    study = tmp_path / "build" / "my-study"
    assert (study / "report.md").is_file()
    errors = (study / "errors.csv").read_text().splitlines()
    assert len(errors) == 1 + 6 and ",failed," not in "\n".join(errors)
    # FMPy: the body starts at q0 = 1 and swings below its rest position 0.5 (it moves).
    q = [float(m) for m in re.findall(r"q = ([+-][0-9.]+) m ", out)]
    assert q[0] == 1.0 and min(q) < 0.4 and len(q) == 11
