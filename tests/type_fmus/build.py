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

HERE = Path(__file__).resolve().parent


#: The enumeration type of Types2Enum: item name -> value.
LEVELS = {"low": 0, "one": 1, "two": 2, "three": 3, "high": 100}
ENUMERATED = ("start_count", "i_in", "i_echo")


def build_types_fmus(dest: Path) -> dict[str, Path]:
    """``dest/Types2.fmu``, ``dest/Types3.fmu`` (each with ``types_model.py`` inside) and
    ``dest/Types2Enum.fmu``."""
    from pythonfmu.builder import FmuBuilder as Builder2
    from pythonfmu3.builder import FmuBuilder as Builder3

    dest.mkdir(parents=True, exist_ok=True)
    built = {}
    for name, builder, state in (("Types2", Builder2, {"canGetAndSetFMUstate": True}),
                                 ("Types3", Builder3, {"canGetAndSetFMUState": True})):
        with tempfile.TemporaryDirectory(prefix=f"stage_{name}_") as tmp:
            script = Path(tmp) / f"{name.lower()}.py"
            shutil.copy2(HERE / script.name, script)
            shutil.copy2(HERE / "types_model.py", Path(tmp) / "types_model.py")
            try:
                built[name] = Path(builder.build_FMU(script, dest=dest, project_files=[Path(tmp) / "types_model.py"],
                                                     **state))
            finally:  # the builders import the script; forget it so that a rebuild starts clean
                for module in [m for m in sys.modules if m in (script.stem, "types_model")]:
                    del sys.modules[module]
                while tmp in sys.path:
                    sys.path.remove(tmp)
    built["Types2Enum"] = enumerated(built["Types2"], dest / "Types2Enum.fmu")
    return built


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
