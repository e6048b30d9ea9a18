"""Build the test FMUs into a folder: Types2 (FMI 2.0, pythonfmu), Types3 (FMI 3.0, pythonfmu3)
and Types2Enum, Types2 with ``start_count``, ``i_in`` and ``i_echo`` declared as an FMI 2.0
Enumeration (pythonfmu 0.7.0 has none; an FMI 2.0 Enumeration is read and written with the
Integer functions, so the binary serves it unchanged).
"""

from __future__ import annotations

import re
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


#: The enumeration type of Types2Enum: item name -> value.
LEVELS = {"low": 0, "one": 1, "two": 2, "three": 3, "high": 100}
ENUMERATED = ("start_count", "i_in", "i_echo")


def build_types_fmus(dest: Path) -> dict[str, Path]:
    """``dest/Types2.fmu``, ``dest/Types3.fmu`` (each with ``types_model.py`` inside) and
    ``dest/Types2Enum.fmu``."""
    from pythonfmu.builder import FmuBuilder as Builder2
    from pythonfmu3.builder import FmuBuilder as Builder3

    built = {"Types2": _build(Builder2, "Types2", dest, canGetAndSetFMUstate=True),
             "Types3": _build(Builder3, "Types3", dest, canGetAndSetFMUState=True)}
    built["Types2Enum"] = enumerated(built["Types2"], dest / "Types2Enum.fmu")
    return built


def build_field_fmu(dest: Path) -> Path:
    """``dest/Field3.fmu``: the FMI 3.0 test FMU with a field ``u`` and grid ``x`` sized by the
    structural parameter ``n`` (``field3.py``)."""
    from pythonfmu3.builder import FmuBuilder as Builder3

    return _build(Builder3, "Field3", dest, canGetAndSetFMUState=True)


def _build(builder: Any, name: str, dest: Path, **options: bool) -> Path:
    """Build ``<name lower>.py`` (with ``types_model.py`` inside) into ``dest/<name>.fmu``."""
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"stage_{name}_") as tmp:
        script = Path(tmp) / f"{name.lower()}.py"
        shutil.copy2(HERE / script.name, script)
        shutil.copy2(HERE / "types_model.py", Path(tmp) / "types_model.py")
        try:
            return Path(builder.build_FMU(script, dest=dest, project_files=[Path(tmp) / "types_model.py"], **options))
        finally:  # the builders import the script; forget it so that a rebuild starts clean
            for module in [m for m in sys.modules if m in (script.stem, "types_model")]:
                del sys.modules[module]
            while tmp in sys.path:
                sys.path.remove(tmp)


def enumerated(fmu: Path, dest: Path) -> Path:
    """A copy of the Types2 FMU whose ``ENUMERATED`` variables are of the Enumeration ``Level``."""
    with zipfile.ZipFile(fmu) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    xml = members["modelDescription.xml"].decode()
    for name in ENUMERATED:
        xml, n = re.subn(rf'(<ScalarVariable name="{name}"[^>]*>\s*)<Integer', r'\1<Enumeration declaredType="Level"', xml)
        assert n == 1, name
    items = "".join(f'<Item name="{k}" value="{v}"/>' for k, v in LEVELS.items())
    xml = xml.replace("<LogCategories>", f'<TypeDefinitions><SimpleType name="Level"><Enumeration>{items}'
                      "</Enumeration></SimpleType></TypeDefinitions>\n\t<LogCategories>", 1)
    members["modelDescription.xml"] = xml.encode()
    with zipfile.ZipFile(dest, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return dest


#: The worked example of docs/master-support.md: FMI 3.0 -> FMI 2.0 -> FMI 3.0 through every
#: common type, an FMI 3.0 array beside, parameters of four types.
EXAMPLE_COMPONENTS = {"source": "Types3", "middle": "Types2", "sink": "Types3"}
EXAMPLE_CONNECTIONS = [
    ("source.x_out", "middle.r_in"), ("source.i_out", "middle.i_in"), ("source.b_out", "middle.b_in"),
    ("source.s_out", "middle.s_in"), ("middle.r_out", "sink.r_in"), ("middle.i_out", "sink.l_in"),
    ("middle.b_out", "sink.b_in"), ("middle.s_out", "sink.s_in"), ("source.a_out", "sink.a_in"),
]
EXAMPLE_PARAMETERS = {"source": {"rate": ("Real", "0.5"), "label": ("String", 'say "hi", source')},
                      "middle": {"start_count": ("Integer", "10")}, "sink": {"invert": ("Boolean", "true")}}


def build_example(dest: Path) -> Path:
    """The test FMUs in ``dest`` and ``dest/mixed.ssp``, the worked example's system."""
    from .ssp import write_system

    fmus = build_types_fmus(dest)
    return write_system(dest / "mixed.ssp", {c: fmus[k] for c, k in EXAMPLE_COMPONENTS.items()},
                        EXAMPLE_CONNECTIONS, EXAMPLE_PARAMETERS, stop=1.0, step=0.1)


def main(argv: list[str] | None = None) -> int:
    """``python -m tests.type_fmus.build [DEST]``: the test FMUs and mixed.ssp (default build/type_fmus)."""
    argv = sys.argv[1:] if argv is None else argv
    print(build_example(Path(argv[0]) if argv else Path("build/type_fmus")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
