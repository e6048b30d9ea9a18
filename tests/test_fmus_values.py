"""The slaves' lean value path (model_base.Model.get_reals / set_reals, what the binary calls)
against pythonfmu's and pythonfmu3's own generic loops, in-process, for the body (attribute
outputs) and the fluid (computed outputs) in both editions."""

from __future__ import annotations

import pytest
from pythonfmu import Fmi2Slave
from pythonfmu3 import Fmi3Slave

from fmus.advection_mol import AdvectionMOLModel
from fmus.mass_spring_damper import MassSpringDamperModel
from fmus.slave_base import ProjectSlave
from fmus.slave_base3 import ProjectSlave3


class Body2(MassSpringDamperModel, ProjectSlave):
    pass


class Body3(MassSpringDamperModel, ProjectSlave3, Fmi3Slave):
    pass


class Fluid2(AdvectionMOLModel, ProjectSlave):
    pass


EDITIONS = {Body2: Fmi2Slave, Body3: Fmi3Slave, Fluid2: Fmi2Slave}


def started(kind: type):
    slave = kind(instance_name="s", resources=None, visible=False, logger=None)
    slave.setup_experiment(0.0) if kind is Body3 else slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    return slave


def generic(slave, vrs):
    library = EDITIONS[type(slave)]
    return (library.get_real if library is Fmi2Slave else library.get_float64)(slave, list(vrs))


def refs(slave, *names: str) -> tuple[int, ...]:
    by_name = {v.name: vr for vr, v in slave.vars.items()}
    return tuple(by_name[name] for name in names)


@pytest.mark.parametrize("kind", [Body2, Body3])
def test_body_values_are_the_generic_loops(kind: type):
    slave = started(kind)
    get = slave.get_real if kind is Body2 else slave.get_float64
    put = slave.set_real if kind is Body2 else slave.set_float64
    outs = refs(slave, "q", "qdot", "impulse", "u", "m")
    put(refs(slave, "q0", "k"), [0.25, 3.0])  # parameters in initialisation mode
    assert list(get(outs)) == generic(slave, outs)  # before the end of initialisation: the generic loop
    slave.exit_initialization_mode()
    inputs = refs(slave, "u", "u_der1", "u_der2")
    for i in range(3):
        put(inputs, [0.3 + i, 0.1, -0.2])
        assert slave.input_age == 0.0  # a set restarts the input polynomial
        assert slave.do_step(0.1 * i, 0.1)
        assert slave.input_age == 0.1
        for vrs in (outs, outs[:1], outs[::-1], refs(slave, "q", "qdot", "impulse")):
            assert list(get(vrs)) == generic(slave, vrs)
            assert all(type(v) is float for v in get(vrs))
    assert (slave.u, slave.u_der1, slave.u_der2, slave.q0) == (2.3, 0.1, -0.2, 0.25)


def outcome(call) -> str:
    try:
        call()
    except Exception as error:  # noqa: BLE001 (the type is compared)
        return type(error).__name__
    return "ok"


@pytest.mark.parametrize("kind", [Body2, Body3])
def test_body_bad_references_do_what_the_generic_loops_do(kind: type):
    library = EDITIONS[kind]
    generic_put = library.set_real if library is Fmi2Slave else library.set_float64
    for vrs, values in (((999,), [1.0]), ((0, 999), [1.0, 2.0]), ((0, 1), [1.0]), ((0,), [1.0, 2.0])):
        lean, plain = started(kind), started(kind)
        lean.exit_initialization_mode()
        plain.exit_initialization_mode()
        put = lean.set_real if kind is Body2 else lean.set_float64
        assert outcome(lambda: put(vrs, values)) == outcome(lambda: generic_put(plain, list(vrs), values))
        assert (lean.u, lean.u_der1) == (plain.u, plain.u_der1)
        get = lean.get_real if kind is Body2 else lean.get_float64
        assert outcome(lambda: get(vrs)) == outcome(lambda: generic(plain, vrs))


def test_fluid_computed_outputs_are_the_generic_loops():
    slave = started(Fluid2)
    slave.exit_initialization_mode()
    q = refs(slave, "q", "q_der1", "q_der2")
    outs = refs(slave, "u_q", "u_q_smooth", "u_in", "impulse")
    for i in range(3):
        slave.set_real(q, [0.4 + 0.01 * i, 0.02, 0.0])
        assert slave.do_step(0.05 * i, 0.05)
        assert list(slave.get_real(outs)) == generic(slave, outs)


@pytest.mark.parametrize("kind", [Body2, Body3])
def test_value_plans_name_the_attributes(kind: type):
    slave = started(kind)
    outs, inputs, params = refs(slave, "q", "qdot", "impulse"), refs(slave, "u", "u_der2"), refs(slave, "k", "m")
    assert slave.value_plan(outs, False) is None  # before initialisation: read builds the state
    assert slave.value_plan(params, True) == (("k", "m"), None)
    names, after = slave.value_plan(inputs, True)
    assert names == ("u", "u_der2") and after == slave.input_changed  # the input polynomial restarts
    slave.exit_initialization_mode()
    assert slave.value_plan(outs, False) == (("position", "velocity", "impulse"), None)
    assert slave.value_plan(outs, True) is None  # outputs are not set
    assert slave.value_plan((999,), False) is None and slave.value_plan((999,), True) is None


def test_fluid_outputs_plan_reads_what_the_generic_loop_reads():
    # The fluid's outputs are attributes or properties computing them: the binary's plan reads
    # each by attribute access; after steps with q moving, what it reads is exactly what
    # pythonfmu's generic loop (the getters) reads.
    slave = started(Fluid2)
    slave.exit_initialization_mode()
    outputs = refs(slave, "u_q", "u_q_smooth", "u_in", "impulse")
    names = slave.value_plan(outputs, False)[0]
    assert names == ("field_at_q", "field_at_q_smooth", "inflow_now", "impulse")
    assert slave.value_plan(refs(slave, "q", "q_der1", "q_der2"), True)[0] == ("q", "q_der1", "q_der2")
    for i in range(5):
        slave.q = 0.3 + 0.07 * i
        assert slave.do_step(0.1 * i, 0.1)
        assert [getattr(slave, name) for name in names] == slave.generic_get_reals(list(outputs))


def test_the_binary_drops_its_plans_when_the_state_changes(open_fmu):
    # Through the binary (native/python_slave.c): q read by its plan after initialisation; a
    # state saved before initialisation restored: q must be read as before initialisation again
    # (the initial state of the parameters), not from the stepped attribute.
    from fmus.build import FmuName

    fmu = open_fmu(FmuName.MASS_SPRING_DAMPER)
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    fmu.set("q0", 0.25)
    early = fmu.slave.getFMUstate()
    assert fmu.get("q") == 0.25
    fmu.slave.exitInitializationMode()
    fmu.set("u", 2.0)
    for i in range(3):
        fmu.do_step(0.1 * i, 0.1)
    stepped = fmu.get("q")
    assert stepped != 0.25 and fmu.get("q") == stepped
    fmu.slave.setFMUstate(early)
    assert fmu.get("q") == 0.25
    fmu.slave.exitInitializationMode()
    fmu.do_step(0.0, 0.1)
    fmu.slave.freeFMUstate(early)
    assert fmu.get("q") != 0.25
    fmu.slave.reset()  # a fresh slave object: plans of the old one must not be used
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    fmu.slave.exitInitializationMode()
    assert fmu.get("q") == 0.5  # the default q0
    fmu.set("u", 1.0)
    fmu.do_step(0.0, 0.1)
    assert fmu.get("q") != 0.5
