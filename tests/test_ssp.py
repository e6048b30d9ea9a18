"""SSP system descriptions: sources, packing, schema, reading, validation, bad input, libcosim.

The .ssp files are packed from ``ssp/`` with the session's freshly built FMUs (``fmu_dir``) into a
temporary folder, never into the repository's build/. Tools that are not ours (FMPy's
``read_ssd`` and ``simulate_ssp``, pyssp-standard, libcosimpy) check that what we write is SSP as
others read it; libcosim's co-simulation of our .ssp must equal ``orchestrator run --exchange
naive`` (the scheme it implements) to 1e-9.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from lxml import etree

from orchestrator.cli import main
from orchestrator.errors import ConfigurationError
from orchestrator.master.exchange import ExchangeMode
from orchestrator.master.execution import MasterOptions, simulate
from orchestrator.systems.ssp import (SOURCE_DIR, SSC_NS, SSD_FILE, SSD_NS, SSV_NS, ZIP_TIME, builtin_names,
                              pack_all, pack_ssp, read_ssp)
from orchestrator.systems.system import BuiltinSystem, Component, Connection, Endpoint, System
from orchestrator.systems.validate import validate_ssp

REPO = Path(__file__).resolve().parents[1]

#: The paper's parameter values (design.md section 1), per component name.
FLUID = {"v": 0.5, "L": 1.0, "n": 20, "A": 0.5, "omega": 1.0}
WAVE = {"A": 0.5, "omega": 1.0, "kappa": 1.0}
BODY = {"m": 1.0, "k": 1.0, "b": 1.0, "h": 1.0, "q_rest": 0.5, "m_a": 0.0, "gamma": 0.0, "q0": 0.5, "qdot0": 0.0}
UNDERWATER = {**BODY, "m_a": 1.0, "gamma": 0.2}
PAPER = {
    "advection-msd": ({"fluid": FLUID, "body": BODY}, "fluid", {"fluid": "AdvectionMOL", "body": "MassSpringDamper"}),
    "wave-msd": ({"wave": WAVE, "body": BODY}, "wave", {"wave": "TravellingWave", "body": "MassSpringDamper"}),
    "wave-underwater-msd": ({"wave": WAVE, "body": UNDERWATER}, "wave",
                            {"wave": "TravellingWave", "body": "MassSpringDamper"}),
}


# --- fixtures and helpers ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ssps(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The three systems packed with the session's FMUs: name -> .ssp path."""
    dest = tmp_path_factory.mktemp("ssp")
    return {p.stem: p for p in pack_all(fmu_dir, dest)}


@pytest.fixture(scope="module")
def build_dir(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A --build-dir whose fmus/ is the session's FMUs (the CLI packs its ssp/ on first use)."""
    root = tmp_path_factory.mktemp("ssp_build")
    (root / "fmus").symlink_to(fmu_dir, target_is_directory=True)
    return root


class Members(dict):
    """Members of an .ssp by name, with a short repr (hypothesis prints its arguments)."""

    def __repr__(self) -> str:
        return f"<members {', '.join(self)}>"


@pytest.fixture(scope="module")
def members(ssps: dict[str, Path]) -> Members:
    """The members of the packed advection-msd.ssp, by name (the base of the variants)."""
    with zipfile.ZipFile(ssps["advection-msd"]) as zf:
        return Members({name: zf.read(name) for name in zf.namelist()})


def write_ssp(path: Path, members: dict[str, bytes | None]) -> Path:
    """An .ssp holding ``members`` (None values left out)."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            if data is not None:
                zf.writestr(name, data)
    return path


def variant(members: dict[str, bytes], path: Path, member: str = SSD_FILE, old: str | None = None,
            new: str = "", extra: dict[str, bytes | None] | None = None) -> Path:
    """advection-msd.ssp with ``old`` replaced by ``new`` in one member (and ``extra`` members replaced)."""
    edited = dict(members)
    if old is not None:
        text = edited[member].decode()
        assert old in text, f"{old!r} not in {member}"
        edited[member] = text.replace(old, new, 1).encode()
    edited.update(extra or {})
    return write_ssp(path, edited)


def run(system: System, step: float, stop: float, exchange: ExchangeMode = ExchangeMode.ORDERED):
    return simulate(system, MasterOptions(step=step, exchange=exchange), stop=stop).recorder


def cli(*args: str) -> tuple[int, str, str]:
    """``orchestrator ARGS`` in-process: status, stdout, stderr (argparse exits become a status)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(list(args))
        except SystemExit as exit_:
            status = exit_.code if isinstance(exit_.code, int) else 1
    return status, out.getvalue(), err.getvalue()


# --- the sources ---------------------------------------------------------------------------------

def test_sources_are_the_builtin_systems():
    assert builtin_names() == sorted(s.value for s in BuiltinSystem)
    for name in builtin_names():
        files = sorted(p.relative_to(SOURCE_DIR / name).as_posix() for p in (SOURCE_DIR / name).rglob("*.s*"))
        assert files[0] == SSD_FILE and all(f.startswith("resources/") and f.endswith(".ssv") for f in files[1:])
        text = (SOURCE_DIR / name / SSD_FILE).read_text()
        # libcosim matches tag names literally: the prefixes must be ssd:, ssc:, ssv:
        for prefix, ns in (("ssd", SSD_NS), ("ssc", SSC_NS), ("ssv", SSV_NS)):
            assert f'xmlns:{prefix}="{ns}"' in text


@pytest.mark.parametrize("name", sorted(PAPER))
def test_read_ssp_gives_the_papers_system(ssps, name):
    parameters, field_name, fmus = PAPER[name]
    system = read_ssp(ssps[name])
    assert system.name == name
    assert [c.name for c in system.components] == [field_name, "body"]
    for c in system.components:
        assert c.fmu.name == f"{fmus[c.name]}.fmu" and c.fmu.is_file()
        assert dict(c.parameters) == parameters[c.name]
        for key, value in c.parameters.items():  # Integer parameters stay integers (fluid.n)
            assert type(value) is type(parameters[c.name][key])
    assert system.connections == (Connection(Endpoint("body", "q"), Endpoint(field_name, "q")),
                                  Connection(Endpoint(field_name, "u_q"), Endpoint("body", "u")))
    assert (system.start, system.stop, system.step) == (0.0, 200.0, 0.01)


@pytest.mark.parametrize("builtin", list(BuiltinSystem))
def test_ssp_runs_exactly_like_the_builtin_system(ssps, fmu_dir, builtin):
    # The SSV values are the FMUs' defaults plus the built-in overrides: bit-identical results.
    from_ssp = run(read_ssp(ssps[builtin.value]), 0.1, 3.0)
    builtin_run = run(builtin.build(fmu_dir), 0.1, 3.0)
    assert from_ssp.columns == builtin_run.columns
    np.testing.assert_array_equal(from_ssp.values, builtin_run.values)


# --- packing -------------------------------------------------------------------------------------

def test_packed_archive_layout(ssps, fmu_dir):
    for name, path in ssps.items():
        source = SOURCE_DIR / name
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            assert names == sorted(names)
            assert names[0] == SSD_FILE
            fmus = {f"resources/{f}.fmu" for f in PAPER[name][2].values()}
            ssvs = {f"resources/{p.name}" for p in (source / "resources").glob("*.ssv")}
            assert set(names) == {SSD_FILE} | fmus | ssvs
            assert all(i.date_time == ZIP_TIME for i in infos)
            assert zf.read(SSD_FILE) == (source / SSD_FILE).read_bytes()
            for f in fmus:
                assert zf.read(f) == (fmu_dir / Path(f).name).read_bytes()


def test_packing_is_reproducible(fmu_dir, tmp_path):
    first = pack_ssp(SOURCE_DIR / "advection-msd", fmu_dir, tmp_path / "a" / "x.ssp")
    source = tmp_path / "source"
    shutil.copytree(SOURCE_DIR / "advection-msd", source)
    for p in source.rglob("*"):  # time stamps and the folder's place do not matter
        os.utime(p, (1e9, 1e9))
    second = pack_ssp(source, fmu_dir, tmp_path / "b" / "x.ssp")
    assert first.read_bytes() == second.read_bytes()
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["x.ssp"]  # no temporary left


def test_packing_without_the_fmus_fails_naming_the_fmu(tmp_path):
    with pytest.raises(ConfigurationError, match="TravellingWave.fmu: FMU not found"):
        pack_ssp(SOURCE_DIR / "wave-msd", tmp_path, tmp_path / "x.ssp")
    assert not (tmp_path / "x.ssp").exists()


def test_cli_build_packs_the_ssp_files(build_dir, fmu_dir, monkeypatch):
    import fmus.build

    monkeypatch.setattr(fmus.build, "build_all", lambda dest: sorted(Path(dest).glob("*.fmu")))
    status, out, err = cli("--build-dir", str(build_dir), "build")
    assert status == 0, err
    for name in builtin_names():
        for folder in (build_dir / "ssp", build_dir / "ssp" / "fmi3"):  # both editions
            assert str(folder / f"{name}.ssp") in out
            assert validate_ssp(folder / f"{name}.ssp").ok


# --- schema: tools that are not ours -------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(PAPER))
def test_fmpy_reads_and_validates(ssps, name):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(ssps[name]), validate=True)  # SSP 1.0 XSD; raises on any error
    assert [e.name for e in ssd.system.elements] == list(PAPER[name][0])
    assert len(ssd.system.connections) == 2


@pytest.mark.parametrize("name", sorted(PAPER))
@pytest.mark.slow
def test_pyssp_standard_validates(ssps, name):
    from pyssp_standard.ssp import SSP
    from pyssp_standard.ssv import SSV

    with SSP(ssps[name], mode="r") as ssp:
        with ssp.system_structure as ssd:
            ssd.__check_compliance__()  # xmlschema, SSP 1.0 (XSD 1.1 variant); raises on any error
            assert [c.name for c in ssd.system.elements] == list(PAPER[name][0])
            assert len(ssd.connections()) == 2
        ssvs = sorted((ssp.unpacked_path / "resources").glob("*.ssv"))
        assert len(ssvs) == 2
        for path in ssvs:
            with SSV(path) as ssv:
                ssv.__check_compliance__()


@pytest.mark.parametrize("name", sorted(PAPER))
def test_validate_accepts_the_builtin_ssp(build_dir, name):
    status, out, err = cli("--build-dir", str(build_dir), "validate", name)
    assert status == 0, out + err
    path = build_dir / "ssp" / f"{name}.ssp"
    assert out.splitlines() == [f"{path}: OK (SSP 1.0 schema; 2 components, 2 connections, "
                                f"{sum(map(len, PAPER[name][0].values()))} parameters; experiment 0 to 200 s, step 0.01 s)"]
    assert validate_ssp(path).problems == []  # not even a warning


# --- reading: transformations, inline values, precedence, the command line ------------------------

def test_linear_transformation_inline_values_and_binding_precedence(members, tmp_path, fmu_dir):
    connection = '<ssd:Connection startElement="body" startConnector="q" endElement="fluid" endConnector="q"/>'
    transformed = ('<ssd:Connection startElement="body" startConnector="q" endElement="fluid" endConnector="q">'
                   '<ssc:LinearTransformation factor="0.5" offset="0.25"/></ssd:Connection>')
    binding = '<ssd:ParameterBinding source="resources/body.ssv"/>'
    bindings = (binding +  # file, then inline values that take priority (later binding wins)
                '<ssd:ParameterBinding><ssd:ParameterValues>'
                '<ssv:ParameterSet version="1.0" name="heavier"><ssv:Parameters>'
                '<ssv:Parameter name="m"><ssv:Real value="2"/></ssv:Parameter>'
                '<ssv:Parameter name="x.k"><ssv:Real value="3"/></ssv:Parameter>'
                '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>')
    system_binding = ('<ssd:ParameterBindings><ssd:ParameterBinding prefix="body."><ssd:ParameterValues>'
                      '<ssv:ParameterSet version="1.0" name="system"><ssv:Parameters>'
                      '<ssv:Parameter name="m"><ssv:Real value="4"/></ssv:Parameter>'
                      '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
                      '</ssd:ParameterBindings>')
    text = members[SSD_FILE].decode()
    text = text.replace(connection, transformed).replace(binding, bindings.replace('name="x.k"', 'name="k"'))
    text = text.replace('<ssd:System name="advection-msd">', '<ssd:System name="advection-msd">' + system_binding)
    path = write_ssp(tmp_path / "t.ssp", {**members, SSD_FILE: text.encode()})
    assert validate_ssp(path).ok, [str(p) for p in validate_ssp(path).problems]
    system = read_ssp(path)
    assert system.connections[0] == Connection(Endpoint("body", "q"), Endpoint("fluid", "q"), 0.5, 0.25)
    body = system.component("body").parameters
    assert body["m"] == 4.0  # system-level binding beats the component's (SSP 1.0 precedence)
    assert body["k"] == 3.0  # the later component binding beats the file
    assert body["b"] == 1.0  # from the file
    # The master applies the transformation: the same as a hand-made System with that connection.
    by_hand = System("by-hand", (Component("fluid", fmu_dir / "AdvectionMOL.fmu"),
                                 Component("body", fmu_dir / "MassSpringDamper.fmu", {"m": 4.0, "k": 3.0})),
                     system.connections)
    np.testing.assert_array_equal(run(system, 0.1, 2.0).values, run(by_hand, 0.1, 2.0).values)


def test_cli_runs_an_ssp_path_and_builtin_names(build_dir, ssps, tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    common = ["--step", "0.1", "--stop", "2", "--exchange", "naive"]
    status, out, err = cli("--build-dir", str(build_dir), "run", str(ssps["wave-underwater-msd"]), *common,
                           "--output", str(a))
    assert status == 0, err
    # a built-in name is its packed .ssp; --set overrides the SSV values
    status, out, err = cli("--build-dir", str(build_dir), "run", "wave-msd", *common, "--output", str(b),
                           "--set", "body.m_a=1", "--set", "body.gamma=0.2")
    assert status == 0, err
    assert (build_dir / "ssp" / "wave-msd.ssp").is_file()
    assert a.read_text() == b.read_text()
    status, out, err = cli("--build-dir", str(build_dir), "run", "wave-msd", *common, "--output", str(c))
    assert status == 0, err
    assert c.read_text() != a.read_text()


# --- validation ----------------------------------------------------------------------------------

def test_validate_reports_each_problem_on_its_own_line(members, tmp_path):
    text = members[SSD_FILE].decode()
    text = text.replace('<ssd:Connector name="u_in" kind="output"><ssc:Real/>',
                        '<ssd:Connector name="u_in" kind="input"><ssc:Integer/>')
    text = text.replace('<ssd:Connector name="qdot" kind="output"><ssc:Real/></ssd:Connector>',
                        '<ssd:Connector name="qdot" kind="output"/><ssd:Connector name="z" kind="output"><ssc:Real/></ssd:Connector>')
    ssv = members["resources/body.ssv"].decode().replace(
        '</ssv:Parameters>', '<ssv:Parameter name="mass"><ssv:Real value="2"/></ssv:Parameter>'
        '<ssv:Parameter name="u"><ssv:Real value="0"/></ssv:Parameter></ssv:Parameters>')
    fluid = members["resources/fluid.ssv"].decode().replace('<ssv:Integer value="20"/>', '<ssv:Real value="20"/>')
    path = write_ssp(tmp_path / "bad.ssp", {**members, SSD_FILE: text.encode(),
                                            "resources/body.ssv": ssv.encode(), "resources/fluid.ssv": fluid.encode()})
    status, out, err = cli("validate", str(path))
    assert status == 1
    lines = out.splitlines()
    assert lines[-1] == f"{path}: 6 problems"
    expected = [
        ("Connector fluid.u_in", "kind 'input' does not match the FMU variable's causality 'output'"),
        ("Connector fluid.u_in", "type ssc:Integer does not match the FMU variable's type Real"),
        ("Connector body.z", "the FMU of 'body' has no variable 'z'"),
        ("resources/body.ssv line", "Parameter 'mass' (bound to 'body'): the FMU of 'body' has no variable 'mass'"),
        ("Parameter 'u' (bound to 'body')", "body.u is a continuous input, not a parameter"),
        ("Parameter 'n' (bound to 'fluid')", "fluid.n is an Integer: give <ssv:Integer"),
    ]
    for element, message in expected:
        hits = [line for line in lines if element in line and message in line]
        assert len(hits) == 1, (element, message, out)
        assert hits[0].startswith(f"{path}: ")
    warnings = [line for line in lines if "warning:" in line]
    assert len(warnings) == 1 and "Connector body.qdot" in warnings[0] and "has no type" in warnings[0]
    assert len(lines) == len(expected) + 1 + 1  # problems, one warning, the summary


def test_validate_reports_schema_errors_with_lines(members, tmp_path):
    path = variant(members, tmp_path / "s.ssp", old='version="1.0" name="advection-msd"', new='name="advection-msd"')
    result = validate_ssp(path)
    assert not result.ok
    assert [str(p) for p in result.errors] == [
        f"{path}: SystemStructure.ssd line 9: SSP 1.0 schema (SystemStructureDescription.xsd): Element "
        f"'{{{SSD_NS}}}SystemStructureDescription': The attribute 'version' is required but missing."]
    read_ssp(path)  # the reader itself is lenient about the schema


def test_validate_finds_an_unconnected_input_without_start(members, tmp_path, fmu_dir):
    # FMI 2.0 wants a start value on inputs; this FMU's model description lacks one for u.
    with zipfile.ZipFile(fmu_dir / "MassSpringDamper.fmu") as zf:
        fmu = {n: zf.read(n) for n in zf.namelist()}
    md = fmu["modelDescription.xml"].decode()
    # only the first input, u (u_der1 and u_der2 keep their start values)
    fmu["modelDescription.xml"] = md.replace('causality="input" variability="continuous">\n\t\t\t<Real start="0" ',
                                             'causality="input" variability="continuous">\n\t\t\t<Real ', 1).encode()
    assert fmu["modelDescription.xml"].decode() != md
    no_start = write_ssp(tmp_path / "MassSpringDamper.fmu", fmu).read_bytes()
    connected = variant(members, tmp_path / "c.ssp", extra={"resources/MassSpringDamper.fmu": no_start})
    assert validate_ssp(connected).ok
    drop = '<ssd:Connection startElement="fluid" startConnector="u_q" endElement="body" endConnector="u"/>'
    unconnected = variant(members, tmp_path / "u.ssp", old=drop, new="",
                          extra={"resources/MassSpringDamper.fmu": no_start})
    errors = [str(p) for p in validate_ssp(unconnected).errors]
    assert errors == [f"{unconnected}: SystemStructure.ssd line 22: Component 'body': "
                      "input 'u' is not connected and has no start value"]
    # with the FMU's start value an unconnected input is fine
    assert validate_ssp(variant(members, tmp_path / "v.ssp", old=drop, new="")).ok


# --- bad input: one clear error each -------------------------------------------------------------

BAD_INPUTS = {
    "not a zip": (lambda m, p: (p.write_bytes(b"PK? no, just text\n"), p)[1],
                  ["not a readable .ssp (zip) archive"]),
    "truncated": (lambda m, p: (p.write_bytes(write_ssp(p, m).read_bytes()[:p.stat().st_size // 2]), p)[1],
                  ["not a readable .ssp (zip) archive"]),
    "no SSD": (lambda m, p: write_ssp(p, {**m, SSD_FILE: None}), ["has no SystemStructure.ssd"]),
    "malformed SSD": (lambda m, p: write_ssp(p, {**m, SSD_FILE: m[SSD_FILE][:900]}),
                      ["SystemStructure.ssd line", "not well-formed XML"]),
    "FMU missing": (lambda m, p: write_ssp(p, {**m, "resources/MassSpringDamper.fmu": None}),
                    ["SystemStructure.ssd line 22: Component 'body'",
                     "the FMU 'resources/MassSpringDamper.fmu' is not in the archive"]),
    "SSV missing": (lambda m, p: write_ssp(p, {**m, "resources/fluid.ssv": None}),
                    ["ParameterBinding of 'fluid' (source 'resources/fluid.ssv')", "is not in the archive"]),
    "unknown connector": (lambda m, p: variant(m, p, old='endElement="fluid" endConnector="q"',
                                               new='endElement="fluid" endConnector="qq"'),
                          ["line 34: Connection body.q -> fluid.qq",
                           "endConnector: component 'fluid' has no connector 'qq' (connectors: q, u_q, u_in)"]),
    "unknown SSV parameter": (lambda m, p: variant(m, p, "resources/body.ssv", '<ssv:Parameter name="m">',
                                                   '<ssv:Parameter name="mass">'),
                              ["resources/body.ssv line 5: Parameter 'mass' (bound to 'body')",
                               "the FMU of 'body' has no variable 'mass' (parameters: m, k, b"]),
    "malformed SSV number": (lambda m, p: variant(m, p, "resources/fluid.ssv", 'value="0.5"', 'value="0,5"'),
                             ["resources/fluid.ssv line 5: Parameter 'v' (bound to 'fluid')",
                              "value '0,5' is not a number (xs:double)"]),
    "malformed experiment": (lambda m, p: variant(m, p, old='stopTime="200"', new='stopTime="2OO"'),
                             ["line 43: DefaultExperiment", "stopTime = '2OO' is not a finite number"]),
    "malformed step": (lambda m, p: variant(m, p, old='baseStepSize="0.01"', new='baseStepSize="-0.01"'),
                       ["line 47: DefaultExperiment annotation FixedStepAlgorithm", "baseStepSize = '-0.01' must be > 0"]),
    "malformed factor": (lambda m, p: variant(m, p, old='endConnector="u"/>',
                                              new='endConnector="u"><ssc:LinearTransformation factor="1_0"/></ssd:Connection>'),
                         ["Connection fluid.u_q -> body.u", "factor = '1_0' is not a finite number"]),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_clear_error(members, tmp_path, build_dir, case):
    make, fragments = BAD_INPUTS[case]
    path = make(members, tmp_path / "bad.ssp")
    with pytest.raises(ConfigurationError) as info:
        read_ssp(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    for fragment in fragments:
        assert fragment in message
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    status, out, err = cli("--build-dir", str(build_dir), "run", str(path), "--step", "0.1", "--stop", "1",
                           "--output", str(out_dir / "r.csv"))
    assert status == 1
    assert err.splitlines() == [f"orchestrator: error: {message}"]
    assert list(out_dir.iterdir()) == []
    status, out, err = cli("validate", str(path))
    assert status == 1 and err == ""
    assert any(all(f in line for f in fragments) for line in out.splitlines()), out


def test_bad_input_from_a_real_process(members, tmp_path, build_dir):
    path = BAD_INPUTS["truncated"][0](members, tmp_path / "t.ssp")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]))
    for args, stream in ((["run", str(path), "--step", "0.1", "--stop", "1", "--output", str(tmp_path / "o.csv")],
                          "stderr"), (["validate", str(path)], "stdout")):
        done = subprocess.run([sys.executable, "-m", "orchestrator", "--build-dir", str(build_dir), *args],
                              capture_output=True, text=True, env=env, timeout=120)
        assert done.returncode == 1, done
        assert "Traceback" not in done.stderr + done.stdout
        assert "not a readable .ssp (zip) archive" in getattr(done, stream)
    assert not (tmp_path / "o.csv").exists()


# --- property-based: mutated SSD and SSV files never crash the orchestrator ----------------------

NAMES = [f"{{{SSD_NS}}}{n}" for n in ("Component", "Connector", "Connection", "Connections", "Elements",
                                      "ParameterBinding", "ParameterValues", "System", "Annotations", "Bogus")] + \
        [f"{{{SSC_NS}}}{n}" for n in ("Real", "Integer", "Boolean", "LinearTransformation", "Annotation")] + \
        [f"{{{SSV_NS}}}{n}" for n in ("Real", "Integer", "String", "Parameter", "ParameterSet")] + ["{urn:x}Component"]
VALUES = st.one_of(
    st.sampled_from(["", "0", "-1", "1e999", "NaN", "INF", "-INF", "1,5", "0x10", "1_0", " 2 ", "2147483648",
                     "body", "fluid", "q", "u", "u_q", "m", "n", "input", "output", "parameter",
                     "resources/body.ssv", "resources/AdvectionMOL.fmu", "../x.fmu", "http://h/x.fmu", "/abs.fmu",
                     "application/x-ssp-parameter-set", "ModelExchange", "2.0"]),
    st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=10))


@st.composite
def mutation(draw: st.DrawFn, data: bytes) -> bytes:
    """One mutation of an XML file: drop/rename/duplicate an element, drop/rename/set an attribute,
    or damage the bytes (truncate, flip a byte)."""
    kind = draw(st.sampled_from(["drop", "rename", "duplicate", "drop-attr", "rename-attr", "set-attr",
                                 "set-attr", "truncate", "flip"]))
    if not data:
        return data
    if kind == "truncate":
        return data[:draw(st.integers(0, len(data) - 1))]
    if kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError:
        return data
    nodes = [n for n in root.iter() if isinstance(n.tag, str)]
    node = draw(st.sampled_from(nodes))
    parent = node.getparent()
    if kind == "drop" and parent is not None:
        parent.remove(node)
    elif kind == "rename":
        node.tag = draw(st.sampled_from(NAMES))
    elif kind == "duplicate" and parent is not None:
        parent.insert(parent.index(node), etree.fromstring(etree.tostring(node)))
    elif kind in ("drop-attr", "rename-attr", "set-attr") and node.attrib:
        attr = draw(st.sampled_from(sorted(node.attrib)))
        if kind == "drop-attr":
            del node.attrib[attr]
        elif kind == "rename-attr":
            value = node.attrib.pop(attr)
            node.set(draw(st.sampled_from(["name", "kind", "source", "value", "factor", "startTime", "prefix",
                                           "startElement", "endConnector", "baseStepSize", "bogus"])), value)
        else:
            node.set(attr, draw(VALUES))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8")


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.mark.slow
@settings(max_examples=int(os.environ.get("SSP_FUZZ_EXAMPLES", "150")), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_files_never_crash(members, fuzz_dir, build_dir, data):
    member = data.draw(st.sampled_from([SSD_FILE, SSD_FILE, SSD_FILE, "resources/body.ssv", "resources/fluid.ssv"]))
    content = members[member]
    for _ in range(data.draw(st.integers(1, 3))):
        content = data.draw(mutation(content))
    path = write_ssp(fuzz_dir / "m.ssp", {**members, member: content})
    try:
        system = read_ssp(path)
        event("read")
    except ConfigurationError as error:
        system = None
        assert str(error).startswith(str(path))
        event("read: ConfigurationError")
    result = validate_ssp(path)  # never raises
    if system is None:
        assert not result.ok  # whatever stops the reader is a problem the validator reports
    status, out, err = cli("validate", str(path))
    assert status == (0 if result.ok else 1) and "Traceback" not in err
    output = fuzz_dir / "out.csv"
    output.unlink(missing_ok=True)
    status, out, err = cli("--build-dir", str(build_dir), "run", str(path), "--step", "0.1", "--stop", "0.3",
                           "--output", str(output))
    assert status == (1 if system is None else status) and status in (0, 1), err
    event(f"run: exit {status}")
    if status == 1:
        assert err.splitlines()[-1].startswith("orchestrator: error: ") and not output.exists()
    else:
        assert output.is_file()


# --- other tools run our .ssp --------------------------------------------------------------------

def host_environment() -> dict[str, str]:
    """This environment without LD_PRELOAD and PYTHONPATH: our FMUs' binary needs neither."""
    return {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}


#: Run in its own process: libcosim unloads the FMUs' binaries when it is done (design.md: not
#: safe in a process that goes on). Records body.q after every step, with libcosim's time (ns).
LIBCOSIM_SCRIPT = textwrap.dedent("""
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ssp, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    execution = CosimExecution.from_ssp_file(ssp)  # step size from the com.opensimulationplatform annotation
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    body = {s.name.decode(): s.index for s in execution.slave_infos()}["body"]
    q = {v.name.decode(): v.reference for v in execution.slave_variables(body)}["q"]
    times, values = [], []
    for _ in range(steps):
        assert execution.step(1)
        times.append(execution.status().current_time)
        values.append(observer.last_real_values(body, [q])[0])
    with open(out, "w") as f:
        json.dump({"time_ns": times, "q": values}, f)
""")


def run_libcosim(ssp: Path, steps: int, tmp_path: Path) -> tuple[np.ndarray, np.ndarray]:
    script, out = tmp_path / "libcosim_run.py", tmp_path / f"{ssp.stem}.json"
    script.write_text(LIBCOSIM_SCRIPT)
    done = subprocess.run([sys.executable, str(script), str(ssp), str(steps), str(out)], capture_output=True,
                          text=True, env=host_environment(), timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(out.read_text())
    return np.array(result["time_ns"]) / 1e9, np.array(result["q"])


needs_libcosim = pytest.mark.skipif(importlib.util.find_spec("libcosimpy") is None,
                                    reason="libcosimpy is not installed (pip install libcosimpy; Linux/Windows x86-64 wheels only)")


@pytest.mark.slow
@needs_libcosim
@pytest.mark.parametrize("name", ["advection-msd", "wave-underwater-msd"])
def test_libcosim_matches_the_naive_exchange(ssps, tmp_path, name):
    """libcosim's fixed-step algorithm is our Jacobi, hold, naive exchange.

    What libcosim does (libcosim src/cosim/algorithm/fixed_step_algorithm.cpp, slave_simulator.cpp):
    it sets the SSV parameter values before fmi2EnterInitializationMode, then in initialisation
    mode runs as many set-inputs/get-outputs/transfer rounds as there are simulators, exits
    initialisation mode and transfers the outputs once more. Each step then sets the transferred
    values, calls fmi2DoStep(t_i, H) on every FMU and reads all outputs at t_i + H: every input
    holds the other FMU's output at t_i, so the fluid's u_q is evaluated at the previous q,
    exactly our ``--exchange naive`` with Jacobi and zero-order hold. Its observer samples after
    each step, at t_i + H counted in integer nanoseconds; we compare at the same communication
    points (ours: start + i H), so there is no shift to align. The only other difference is at
    the start: libcosim's initialisation rounds hand body.q0 to the field's input before the
    first step, while our naive exchange evaluates the first u_q at the field's start value of q.
    With the paper's values both are 0.5, and the fluid's u_q(0) = 0 for any q (see
    test_libcosim_initialisation_differs_only_at_the_first_exchange).
    """
    H, steps = 0.01, 2000  # 20 s: through the clamp at q > L (t = 6.94 s) and several periods
    times, q_libcosim = run_libcosim(ssps[name], steps, tmp_path)
    system = read_ssp(ssps[name])
    assert system.step == H
    naive = run(system, H, steps * H, ExchangeMode.NAIVE)
    np.testing.assert_allclose(times, naive.times[1:], rtol=0, atol=1e-12)
    difference = np.max(np.abs(q_libcosim - naive.column("body.q")[1:]))
    assert difference <= 1e-9, difference  # measured: about 2e-15 (rounding only)
    # the comparison tells the schemes apart: the ordered exchange is off by ~1e-3 at this H
    ordered = run(system, H, steps * H)
    assert np.max(np.abs(q_libcosim - ordered.column("body.q")[1:])) > 1e-4


@needs_libcosim
def test_libcosim_initialisation_hands_the_initial_state_to_the_first_step(tmp_path, fmu_dir):
    """q0 = 0.7, not the wave's start value of q (0.5): the first exchange matters.

    Our body computes its outputs in initialisation mode (q reads q0 = 0.7 there), so
    libcosim's initialisation rounds hand 0.7 to wave.q and the body's first step gets
    u_q(0.7); our naive exchange evaluates the first u_q at the wave's start value of q, 0.5.
    The two differ by that first input only: after one step q(H) differs by the kick
    h du H^2 / (2 m) (to O(H): 2 % at H = 0.01 is several times the b H / (3 m) term)."""
    wave = pack_ssp(SOURCE_DIR / "wave-msd", fmu_dir, tmp_path / "w.ssp")
    with zipfile.ZipFile(wave) as zf:
        wave_members = {n: zf.read(n) for n in zf.namelist()}
    body = wave_members["resources/body.ssv"].decode()
    wave_members["resources/body.ssv"] = body.replace('name="q0"><ssv:Real value="0.5"', 'name="q0"><ssv:Real value="0.7"').encode()
    path = write_ssp(tmp_path / "q0.ssp", wave_members)
    H, steps = 0.01, 200
    _, q_libcosim = run_libcosim(path, steps, tmp_path)
    naive = run(read_ssp(path), H, steps * H, ExchangeMode.NAIVE).column("body.q")[1:]
    kick = 0.5 * (math.sin(0.7) - math.sin(0.5)) * H ** 2 / 2
    assert kick > 4e-6
    assert abs((q_libcosim - naive)[0] - kick) <= 0.02 * kick, ((q_libcosim - naive)[0], kick)


FMPY_SCRIPT = textwrap.dedent("""
    import json, os, sys
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    ssp, out = sys.argv[1], sys.argv[2]
    underwater = ParameterSet(name="underwater")
    underwater.parameters = [Parameter(name="body.m_a", type="Real", value="1"),
                             Parameter(name="body.gamma", type="Real", value="0.2")]
    plain = simulate_ssp(ssp, stop_time=1.0, step_size=0.1)
    given = simulate_ssp(ssp, stop_time=1.0, step_size=0.1, parameter_set=underwater)
    with open(out, "w") as f:
        json.dump({"time": plain["time"].tolist(), "u_q": plain["wave.u_q"].tolist(),
                   "q_plain": plain["body.q"].tolist(), "q_given": given["body.q"].tolist()}, f)
    sys.stdout.flush()
    os._exit(0)  # skip FMPy's unloading of the pythonfmu binaries at exit (it can corrupt the heap)
""")


def test_fmpy_simulate_ssp_runs_our_ssp_with_its_caveats(ssps, tmp_path):
    """The caveats (docs/ssp.md) of fmpy.simulate_ssp, measured: SSV bindings are ignored (give a
    parameter_set with component-prefixed names), inputs start at 0 instead of the FMUs' outputs,
    and the row at time t holds the values after the step from t to t + H."""
    script, out = tmp_path / "fmpy_run.py", tmp_path / "fmpy.json"
    script.write_text(FMPY_SCRIPT)
    done = subprocess.run([sys.executable, str(script), str(ssps["wave-underwater-msd"]), str(out)],
                          capture_output=True, text=True, env=host_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(out.read_text())
    # 11 rows, not 10: it steps while time < stop with time += H, and 10 * 0.1 added up is < 1
    assert len(r["time"]) == 11
    np.testing.assert_allclose(r["time"], np.arange(11) * 0.1, atol=1e-12)
    # row 0 (time 0): wave.u_q after the first step, read at q = 0 (the connector's initial 0)
    assert r["u_q"][0] == pytest.approx(0.5 * math.sin(0.0 - 1.0 * 0.1), abs=1e-15)
    assert r["q_plain"] != r["q_given"]  # the SSV's m_a = 1, gamma = 0.2 only when passed explicitly
    ours = run(read_ssp(ssps["wave-underwater-msd"]), 0.1, 1.0, ExchangeMode.NAIVE).column("body.q")
    difference = np.max(np.abs(np.array(r["q_given"][:10]) - ours[1:]))  # row i holds t_(i+1)
    # not equal: FMPy's first step holds body.u = 0 instead of u_q(0) = A sin(kappa q0) = 0.24
    # (measured: 0.017 at t <= 1 s, H = 0.1)
    assert 1e-3 < difference < 0.05
