"""DART stepped from C (runtime/dart_direct.py) against the dartpy calls it replaces: bit for bit."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from opvc_codegen.errors import SimulationError
from opvc_runtime import dart_direct
from opvc_runtime.plant import RobotPlant

pytestmark = [pytest.mark.dart, pytest.mark.codegen]

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])


def test_available_here():
    # dartpy 6.x exports DART's symbols and uses pybind11's simple layout: the fast path is on
    assert dart_direct.unavailable_reason() is None
    assert RobotPlant().direct is not None


def test_not_a_skeleton():
    assert dart_direct.direct_skeleton(object(), 1e-3) is None
    assert dart_direct._skeleton_address(np.zeros(3)) is None


def test_binding_keeps_the_state():
    plant = RobotPlant()
    plant.reset(Q0, 0.3 * Q0)
    q, dq = plant.skeleton.getPositions(), plant.skeleton.getVelocities()
    d = dart_direct.direct_skeleton(plant.skeleton, plant.dt)
    assert np.array_equal(plant.skeleton.getPositions(), q)
    assert np.array_equal(plant.skeleton.getVelocities(), dq)
    a, b = np.empty(7), np.empty(7)
    d.get(a, b)
    assert np.array_equal(a, q) and np.array_equal(b, dq)


def test_step_equals_dartpy_calls():
    """setForces, computeForwardDynamics, integrateVelocities, integratePositions, get*: same
    numbers as the binding's calls on a twin skeleton, from random states and torques."""
    mine, twin = RobotPlant(), RobotPlant()
    d = mine.direct
    s = twin.skeleton
    rng = np.random.default_rng(3)
    q, dq = np.empty(7), np.empty(7)
    for _ in range(20):
        x, v = rng.uniform(-2, 2, 7), rng.uniform(-1, 1, 7)
        for p in (mine, twin):
            p.skeleton.setPositions(x)
            p.skeleton.setVelocities(v)
        for _ in range(25):
            tau = rng.uniform(-30, 30, 7)
            d.step(tau, q, dq)
            s.setForces(tau)
            s.computeForwardDynamics()
            s.integrateVelocities(twin.dt)
            s.integratePositions(twin.dt)
            assert np.array_equal(q, s.getPositions()) and np.array_equal(dq, s.getVelocities())
            assert np.array_equal(mine.skeleton.getPositions(), q)


@pytest.mark.parametrize("kw", [{}, {"viscous_friction": [0.5] * 7, "coulomb_friction": [0.3] * 7,
                                     "armature": [0.1] * 7, "delay_steps": 2}])
def test_plant_step_equals_world_step(kw):
    """RobotPlant.step through C is World.step through dartpy (the plant without ``direct``):
    state, clock, applied torque and saturation count, bit for bit."""
    mine, ref = RobotPlant(**kw), RobotPlant(**kw)
    ref._direct = None
    rng = np.random.default_rng(5)
    for p in (mine, ref):
        p.reset(Q0, 0.1 * Q0)
    for _ in range(300):
        tau = rng.uniform(-60, 60, 7)  # some steps saturate
        assert mine.step(tau) == ref.step(tau)
        assert np.array_equal(mine.q, ref.q) and np.array_equal(mine.dq, ref.dq)
        assert np.array_equal(mine.tau_applied, ref.tau_applied)
        assert mine.time == ref.time
    assert mine.saturated_steps == ref.saturated_steps > 0


def test_divergence_still_raises():
    plant = RobotPlant()
    plant.reset(Q0)
    plant.skeleton.setVelocities(np.full(7, np.inf))
    plant._dq = plant.skeleton.getVelocities()
    with pytest.raises(SimulationError, match="diverged"):
        plant.step(np.zeros(7))
    assert np.array_equal(plant.q, Q0)  # the state before the failed step is kept


def test_run_equals_python_loop():
    """DirectSkeleton.run (kernel and plant in one C loop) against the Python loop of
    step_engine.run on the dartpy calls: the same trace, steps, event and final state."""
    from opvc_codegen import step_codegen as sc
    from opvc_runtime import step_engine as se
    from opvc_codegen.scenario import method_params
    from opvc_runtime.simulate import build_offline, make_plant

    off = build_offline("cylinder")
    params = method_params("opvc", off.scenario.params("opvc"))
    n_max = 1500
    py_plant = make_plant(off)
    py_plant._direct = None  # the dartpy loop
    _, _, _, cs = se.start_run(off, "opvc", params, py_plant)
    ref = se.run(cs, py_plant, n_max)
    plant = make_plant(off)
    _, _, _, cs = se.start_run(off, "opvc", params, plant)
    trace, cmd = np.zeros((n_max + 1, sc.NOUT)), np.zeros(7)
    loop = se.StepLoop(cs.dptr, cs.sptr, cs.mptr, trace.ctypes.data, cmd.ctypes.data)
    qv, dqv = cs.meas[0:7], cs.meas[7:14]
    qv[:], dqv[:] = plant.q, plant.dq
    n, i, ev = plant.direct.run(cs.fn_row, ctypes.addressof(loop), n_max, cmd, qv, dqv,
                                (sc.EVENT_DIVERGED, sc.EVENT_PLANT))
    assert (n, i, ev) == (ref["n"], ref["i"], ref["event"]) == (n_max, n_max - 1, 0)
    assert np.array_equal(trace, ref["trace"])
    assert np.array_equal(qv, ref["q_final"]) and np.array_equal(dqv, ref["dq_final"])
    assert plant.direct.run(cs.fn_row, ctypes.addressof(loop), 0, cmd, qv, dqv, (1, 2)) == (0, -1, 0)
