"""Where the master unpacks FMUs (``components._unpacked``): one folder per FMU content under a
root private to the user, kept and shared between opens and processes; a temporary folder of
its own when the root is one that others can write in."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

from orchestrator.master import components


def archive(text: str) -> bytes:
    """A small FMU-like zip archive whose content differs with ``text``."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        zf.writestr("resources/data.txt", text)
    return buffer.getvalue()


def test_an_fmu_is_unpacked_once_per_content(tmp_path, monkeypatch):
    root = tmp_path / "unpacked"
    monkeypatch.setattr(components, "UNPACKED_ROOT", root)
    first = Path(components._unpacked(archive("a")))
    (first / "resources" / "marker").write_text("kept")  # as the bytecode Python writes beside its sources
    again = Path(components._unpacked(archive("a")))
    other = Path(components._unpacked(archive("b")))
    assert again == first and (again / "resources" / "marker").read_text() == "kept"
    assert other != first and (other / "resources" / "data.txt").read_text() == "b"
    assert sorted(p.name for p in root.iterdir()) == sorted([first.name, other.name])  # no partial folder left
    assert os.stat(root).st_mode & 0o077 == 0


def test_a_root_others_can_write_in_is_not_used(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setattr(components, "UNPACKED_ROOT", shared)
    folder = Path(components._unpacked(archive("a")))
    assert shared not in folder.parents and (folder / "resources" / "data.txt").read_text() == "a"
    assert list(shared.iterdir()) == []
