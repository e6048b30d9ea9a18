"""The fixed-step loop in C (``orchestrator.master.native_loop``) against the loop in Python.

The C loop makes the same FMI calls with the same arguments as ``Execution.run``'s loop in
Python, so both must give the same numbers to the bit (no tolerance: any difference is a
different call or different arithmetic): our FMUs in both editions, and ``Field3``
(``tests/type_fmus/field3.py``), whose binary is pythonfmu3's own. An observer without
``observe_block`` makes a run take the Python loop; ``Blocks`` counts how the points arrived,
which tells which loop ran.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from orchestrator.errors import SlaveError
from orchestrator.master.algorithms import Algorithm
from orchestrator.master.exchange import ExchangeMode
from orchestrator.master.execution import MasterOptions, RunResult, simulate
from orchestrator.systems.ssp import read_ssp
from orchestrator.systems.system import BuiltinSystem, Endpoint, System

from .type_fmus.build import build_field_fmu
from .type_fmus.ssp import write_system


class PointByPoint:
    """An observer that takes the points one by one only: the run takes the Python loop."""

    def __init__(self) -> None:
        self.rows: list[list[float]] = []

    def start(self, columns: Any, n_points: Any) -> None:
        pass

    def observe(self, index: int, t: float, outputs: Any) -> None:
        self.rows.append([t, *outputs])


class Blocks(PointByPoint):
    """An observer that also takes blocks (``BlockObserver``): counts the blocks it got."""

    def __init__(self) -> None:
        super().__init__()
        self.blocks = 0

    def observe_block(self, first: int, times: np.ndarray, outputs: np.ndarray) -> None:
        assert first == len(self.rows)  # the points arrive in order, none left out
        self.blocks += 1
        self.rows += [[t, *row] for t, row in zip(times.tolist(), outputs.tolist())]


@pytest.fixture(scope="module")
def advection_msd(fmu_dir: Path) -> System:
    return BuiltinSystem.ADVECTION_MSD.build(fmu_dir)


def both_loops(system: System, options: MasterOptions,
               stop: float) -> tuple[RunResult, Blocks, RunResult, PointByPoint]:
    blocks, points = Blocks(), PointByPoint()
    in_c = simulate(system, options, stop=stop, observers=[blocks])
    in_python = simulate(system, options, stop=stop, observers=[points])
    return in_c, blocks, in_python, points


def scaled(system: System) -> System:
    """The system with factor 0.9 and offset 0.01 on every connection (the C loop's arithmetic)."""
    return dataclasses.replace(system, connections=tuple(dataclasses.replace(c, factor=0.9, offset=0.01)
                                                         for c in system.connections))


CASES = {
    "ordered": lambda s: (s, MasterOptions(step=0.01)),
    "naive": lambda s: (s, MasterOptions(step=0.01, exchange=ExchangeMode.NAIVE)),
    "factor and offset": lambda s: (scaled(s), MasterOptions(step=0.01)),
}


@pytest.mark.parametrize("case", CASES)
def test_the_c_loop_gives_the_python_loops_numbers_to_the_bit(advection_msd, case):
    system, options = CASES[case](advection_msd)
    in_c, blocks, in_python, points = both_loops(system, options, 25.0)
    assert blocks.blocks == 1 and len(blocks.rows) == 2501  # the C loop ran
    assert in_c.recorder.columns == in_python.recorder.columns
    assert in_c.recorder.times.tobytes() == in_python.recorder.times.tobytes()
    assert in_c.recorder.values.tobytes() == in_python.recorder.values.tobytes()
    assert np.array(blocks.rows).tobytes() == np.array(points.rows).tobytes()
    assert in_c.stats.do_steps == in_python.stats.do_steps == 2 * 2500


def test_the_wave_system_takes_the_c_loop_alike(fmu_dir):
    wave = BuiltinSystem.WAVE_MSD.build(fmu_dir)
    in_c, blocks, in_python, _ = both_loops(wave, MasterOptions(step=0.05), 20.0)
    assert blocks.blocks == 1
    assert in_c.recorder.values.tobytes() == in_python.recorder.values.tobytes()


@pytest.mark.parametrize("options", [MasterOptions(step=0.1, extrapolation=1),
                                     MasterOptions(step=0.1, algorithm=Algorithm.GAUSS_SEIDEL)],
                         ids=["extrapolation", "gauss-seidel"])
def test_schemes_other_than_the_jacobi_hold_take_the_python_loop(advection_msd, options):
    blocks = Blocks()
    simulate(advection_msd, options, stop=1.0, observers=[blocks])
    assert blocks.blocks == 0 and len(blocks.rows) == 11


def test_the_fmi3_edition_takes_the_c_loop_alike(fmu_dir):
    # fmi3DoStep, fmi3GetFloat64 and fmi3SetFloat64; the fluid's output array u (n = 20 values
    # for one value reference) is read whole with the scalars in one call.
    fmi3 = BuiltinSystem.ADVECTION_MSD.build(fmu_dir / "fmi3")
    in_c, blocks, in_python, _ = both_loops(fmi3, MasterOptions(step=0.01), 10.0)
    assert blocks.blocks == 1 and "fluid.u[19]" in in_c.recorder.columns
    assert in_c.recorder.values.tobytes() == in_python.recorder.values.tobytes()
    strict = fmi3.with_parameters({Endpoint("fluid", "outside"): 1})
    message, rows = failure(strict, Blocks())
    assert (message, rows) == failure(strict, PointByPoint())
    assert "(in getFloat64)" in message and 6.5 < rows[-1][0] < 7.5


def failure(system: System, observer: PointByPoint) -> tuple[str, list[list[float]]]:
    with pytest.raises(SlaveError) as raised:
        simulate(system, MasterOptions(step=0.1), stop=20.0, observers=[observer])
    return str(raised.value), observer.rows


def test_a_failing_read_stops_both_loops_alike(advection_msd):
    # The body leaves [0, L] near t = 7 s; with outside = 1 the fluid's fmi2GetReal of u_q fails.
    strict = advection_msd.with_parameters({Endpoint("fluid", "outside"): 1})
    message, rows = failure(strict, Blocks())
    assert (message, rows) == failure(strict, PointByPoint())
    assert "(in getReal)" in message and "outside the fluid domain" in message
    assert 6.5 < rows[-1][0] < 7.5  # the points before the failing step were observed


def test_a_failing_step_stops_both_loops_alike(advection_msd):
    # u = 10 u_q with u_q = U0 = 1e308 overflows to inf: the body refuses its first doStep.
    connections = tuple(dataclasses.replace(c, factor=10.0) if c.target.component == "body" else c
                        for c in advection_msd.connections)
    flooding = dataclasses.replace(advection_msd, connections=connections).with_parameters(
        {Endpoint("fluid", "U0"): 1e308, Endpoint("fluid", "A"): 0.0})
    message, rows = failure(flooding, Blocks())
    assert (message, rows) == failure(flooding, PointByPoint())
    assert message == "body: ModelError: u = inf is not a finite number (in doStep at t = 0.0, H = 0.1)"
    assert len(rows) == 1  # only the start


@pytest.fixture(scope="module")
def field_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_field_fmu(tmp_path_factory.mktemp("field_fmu"))


def field_and_body(tmp_path: Path, field_fmu: Path, fmu_dir: Path, parameters: dict | None = None) -> System:
    """Field3 (pythonfmu3's own binary) feeding our FMI 3.0 body: field.u_q -> body.u, body.q -> field.q."""
    fmus = {"field": field_fmu, "body": fmu_dir / "fmi3" / "MassSpringDamper.fmu"}
    path = write_system(tmp_path / "field-body.ssp", fmus, [("field.u_q", "body.u"), ("body.q", "field.q")],
                        parameters, stop=10.0, step=0.01)
    return read_ssp(path)


def test_the_c_loop_runs_an_fmu_on_pythonfmu3s_own_binary_alike(tmp_path, field_fmu, fmu_dir):
    # Field3's fmi3DoStep, fmi3GetFloat64 and fmi3SetFloat64 are pythonfmu3 0.3.4's, not ours.
    system = field_and_body(tmp_path, field_fmu, fmu_dir)
    in_c, blocks, in_python, points = both_loops(system, MasterOptions(step=0.01), 10.0)
    assert blocks.blocks == 1 and len(blocks.rows) == 1001
    assert in_c.recorder.values.tobytes() == in_python.recorder.values.tobytes()
    assert np.array(blocks.rows).tobytes() == np.array(points.rows).tobytes()


def test_a_request_to_terminate_stops_both_loops_alike(tmp_path, field_fmu, fmu_dir):
    # Field3 asks to terminate (terminateSimulation) in the step that reaches t = 0.5 s (H = 0.1).
    system = field_and_body(tmp_path, field_fmu, fmu_dir, {"field": {"stop_at": ("Real", "0.5")}})
    message, rows = failure(system, Blocks())
    assert (message, rows) == failure(system, PointByPoint())
    assert message == "field: asks to terminate the simulation (terminateSimulation) (in doStep at t = 0.4, H = 0.1)"
    assert rows[-1][0] == 0.4  # the points before the step that asked
