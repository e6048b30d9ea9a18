"""What our FMUs cost at load: bytecode shipped in their resources, nothing compiled, no scipy
or builder imported by the body (fmus/build.py ``load_members``)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmus.build import FmuName, lean_package_init

#: Run in a fresh process: extract the FMU, instantiate it with FMPy, report what was compiled
#: from the FMU's folder (SourceFileLoader.source_to_code: a source without valid bytecode) and
#: which modules were imported. argv: FMU, then an optional module file to edit before loading.
LOADER = r'''
import importlib.machinery, json, sys
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
path = sys.argv[1]
md = read_model_description(path)
folder = extract(path)
if len(sys.argv) > 2:  # a changed source must win over its shipped bytecode
    edited = Path(folder, "resources", sys.argv[2])
    edited.write_text(edited.read_text() + "\nEDITED_AFTER_BUILD = True\n")
compiled = []
original = importlib.machinery.SourceFileLoader.source_to_code
def source_to_code(self, data, path, *args, **kwargs):
    compiled.append(str(path))
    return original(self, data, path, *args, **kwargs)
importlib.machinery.SourceFileLoader.source_to_code = source_to_code
kind = FMU2Slave if md.fmiVersion.startswith("2") else FMU3Slave
fmu = kind(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="b")
fmu.instantiate()
edited = [m for m in sys.modules.values() if getattr(m, "EDITED_AFTER_BUILD", False)]
print(json.dumps({"folder": str(folder), "compiled": compiled, "modules": sorted(sys.modules),
                  "edited": [m.__name__ for m in edited]}))
fmu.freeInstance()
'''


def load(fmu: Path, edit: str | None = None) -> dict:
    command = [sys.executable, "-c", LOADER, str(fmu), *([edit] if edit else [])]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(params=["fmi2", "fmi3"])
def body_fmu(request: pytest.FixtureRequest, fmu_paths, fmu3_paths) -> Path:
    return (fmu_paths if request.param == "fmi2" else fmu3_paths)[FmuName.MASS_SPRING_DAMPER]


@pytest.mark.parametrize("name", list(FmuName))
def test_every_module_ships_checked_hash_bytecode(name: FmuName, fmu_paths, fmu3_paths):
    for fmu in (fmu_paths[name], fmu3_paths[name]):
        with zipfile.ZipFile(fmu) as archive:
            names = set(archive.namelist())
            sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
            assert sources
            for source in sources:
                pyc = archive.read(importlib.util.cache_from_source(source))
                assert pyc[:4] == importlib.util.MAGIC_NUMBER
                assert int.from_bytes(pyc[4:8], "little") == 0b11  # PEP 552: hash-based, checked
                assert pyc[8:16] == importlib.util.source_hash(archive.read(source))


def test_the_body_loads_without_compiling_scipy_or_a_builder(body_fmu: Path):
    report = load(body_fmu)
    assert not [p for p in report["compiled"] if p.startswith(report["folder"])]
    modules = report["modules"]
    assert "mass_spring_damper_support.physics.body" in modules or "mass_spring_damper3_support.physics.body" in modules
    assert not [m for m in modules if m == "scipy" or m.startswith("scipy.")]
    assert not [m for m in modules if m.endswith(".builder") and m.startswith("pythonfmu")]


def test_a_changed_source_is_compiled_again(body_fmu: Path):
    stem = "mass_spring_damper" + ("3" if "fmi3" in body_fmu.parts else "")
    report = load(body_fmu, f"{stem}_support/physics/errors.py")
    assert report["edited"] == [f"{stem}_support.physics.errors"]
    assert any(p.endswith("physics/errors.py") for p in report["compiled"])


def test_lean_package_init_keeps_every_name():
    # pythonfmu's own __init__ made lean: the builder's names still resolve, on first use
    import pythonfmu

    text = Path(pythonfmu.__file__).read_text()
    lean = lean_package_init(text)
    assert "from .builder import" in text and "from .builder import" not in lean
    namespace: dict = {"__name__": "pythonfmu", "__package__": "pythonfmu"}
    exec(compile(lean, "lean", "exec"), namespace)
    assert namespace["__getattr__"]("FmuBuilder") is pythonfmu.FmuBuilder
    with pytest.raises(AttributeError):
        namespace["__getattr__"]("NoSuchName")
    assert lean_package_init("from .enums import A\n") == "from .enums import A\n"
