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


# ----------------------------------------------------------------- the realistic plant in C

REALISTIC = {"viscous_friction": [0.05] * 7, "coulomb_friction": [0.27, 0.44, 0.32, 0.64, 0.42, 0.15, 0.28],
             "coulomb_velocity": [0.39, 0.0, 0.20, 0.36, 0.0, 0.12, 0.19], "armature": [0.1] * 7,
             "delay_steps": 2, "link_mass_error": 0.1, "link_seed": 3}


def test_the_c_step_is_bound_and_its_routines_are_numpys():
    """numpy's own tanh loop and dgesv, reached from C, give np.tanh / np.linalg.solve bit for bit
    (checked at load on probe values; here the plant with tanh friction and armature binds)."""
    lib, _ = dart_direct._load()
    assert dart_direct._extras(lib) is not None, dart_direct._state.get("extra_error")
    plant = RobotPlant(**REALISTIC)
    assert plant._cplant is not None and plant._cplant.direct is plant.direct
    x = np.linspace(-3.0, 3.0, 1001)
    y = np.empty_like(x)
    lib.opvc_plant_tanh(plant._cplant.ptr, x.ctypes.data, y.ctypes.data, x.size)
    assert np.array_equal(y, np.tanh(x))


@pytest.mark.parametrize("kw", [REALISTIC, {**REALISTIC, "delay_steps": 0, "coulomb_velocity": None},
                                {"coulomb_friction": [0.3] * 7, "delay_steps": 1}])
@pytest.mark.parametrize("hold", [False, True])
def test_realistic_step_equals_the_python_step(kw, hold):
    """RobotPlant.step in C (DirectPlant: FIFO, clipping, friction, armature, DART) against the
    Python step on the dartpy calls (a twin without ``direct``), from a moving state with
    saturating commands: state, clock, applied and friction torque, counters, bit for bit."""
    mine, ref = RobotPlant(**kw), RobotPlant(**kw)
    ref._direct = None
    rng = np.random.default_rng(9)
    for p in (mine, ref):
        p.reset(Q0, 0.2 * Q0, tau_hold=rng.uniform(-5, 5, 7) if hold else None)
        rng = np.random.default_rng(9)
    for k in range(400):
        tau = rng.uniform(-60, 60, 7)
        assert mine.step(tau) == ref.step(tau), k
        assert np.array_equal(mine.q, ref.q) and np.array_equal(mine.dq, ref.dq), k
        assert np.array_equal(mine.tau_applied, ref.tau_applied), k
        assert np.array_equal(mine.tau_friction, ref.tau_friction), k
        assert mine.time == ref.time
    assert (mine.saturated_steps, mine.steps) == (ref.saturated_steps, ref.steps) == (mine.saturated_steps, 400)
    assert mine.saturated_steps > 0


@pytest.mark.parametrize("delay", [0, 1])
def test_realistic_step_errors_are_the_python_ones(delay):
    """A non-finite command and a diverged state: the same SimulationError message, state and
    counters through C as through Python."""
    kw = {**REALISTIC, "delay_steps": delay}
    msgs = []
    for direct in (True, False):
        p = RobotPlant(**kw)
        if not direct:
            p._direct = None
        p.reset(Q0)
        p.step(np.ones(7))
        with pytest.raises(SimulationError) as e1:
            p.step(np.array([1.0, np.nan, 0, 0, 0, 0, 0]))
        p.skeleton.setVelocities(np.full(7, np.inf))
        p._dq = p.skeleton.getVelocities()
        with pytest.raises(SimulationError) as e2:
            p.step(np.zeros(7))
        msgs.append((str(e1.value), str(e2.value), p.q.tolist(), p.steps, p.time))
    assert msgs[0] == msgs[1]
    assert "non-finite torque command" in msgs[0][0] and "diverged" in msgs[0][1]


def _counted_c_loop(monkeypatch):
    from opvc_runtime import step_engine as se

    calls = []
    real = se._run_c_plant

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(se, "_run_c_plant", counted)
    return calls


def _same_result(a, b) -> None:
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "wall_time_s":
            continue
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True), f.name
        elif f.name == "extra":
            assert {k: v for k, v in x.items() if "wall" not in k} == {k: v for k, v in y.items()
                                                                      if "wall" not in k}
        else:
            assert x == y, f.name


#: the experiment built-ins with the plant features the C step has (its tanh friction, no torque
#: rate limit): the Gaz shape and the rate limit run RobotPlant.step in Python only
C_STEP_EXPERIMENT = {"true_model.friction_model": "tanh", "true_model.friction_offset": [0.0] * 7,
                     "true_model.torque_rate_limit": 0.0}


def _general_and_c(scenario, method, monkeypatch, overrides=None, dartpy=True):
    """(the run with the general loop in C, the reference run): the reference is step_engine.run's
    Python loop on RobotPlant.step, through the dartpy calls (``dartpy``) or through the C step
    (itself checked against them above and on the zigzag_experiment runs)."""
    from opvc_codegen.scenario import method_params
    from opvc_runtime import step_engine as se
    from opvc_runtime.simulate import build_offline, make_plant

    if scenario.endswith("_experiment"):
        overrides = {**C_STEP_EXPERIMENT, **(overrides or {})}
    off = build_offline(scenario, overrides)
    params = method_params(method, off.scenario.params(method))
    ref_plant = make_plant(off)
    calls = _counted_c_loop(monkeypatch)
    if dartpy:
        ref_plant._direct = None  # the Python loop on RobotPlant.step with the dartpy calls
        ref = se.simulate_compiled(off, method, params, plant=ref_plant)
    else:
        with monkeypatch.context() as m:  # the Python loop on the C step
            m.setattr(se, "_c_plant", lambda plant, sensor: None)
            ref = se.simulate_compiled(off, method, params, plant=ref_plant)
        assert ref_plant._cplant is not None
    assert not calls
    mine = se.simulate_compiled(off, method, params, plant=make_plant(off))
    assert len(calls) == 1 + (mine.settle_emax_mm is not None)  # the path, the settle window
    return mine, ref


#: the cylinder_experiment runs `opvc bench` makes itself (its experiment section: the same
#: simulate_compiled calls, C loop and Python loop), read from the session's bench run
BENCH_EXPERIMENT_METHODS = ("opvc", "adaptive", "opvc_robust")


@pytest.mark.xdist_group("dart_direct_experiment")  # one worker builds the experiment offlines
@pytest.mark.parametrize("scenario, method", [
    *(("cylinder_experiment", m) for m in ["opvc", "adaptive", "pvc", "opvc_robust"]
      if m not in BENCH_EXPERIMENT_METHODS),
    *(("zigzag_experiment", m) for m in ["opvc", "adaptive", "pvc", "opvc_robust"])])
def test_experiment_run_in_c_equals_the_general_path(scenario, method, monkeypatch):
    """A whole closed-loop run of an experiment scenario (law (37), Gaz friction, armature,
    delay 1, encoder noise, per-link model error) with the general loop in C against the Python
    loop on the dartpy plant: every trace, status, T, inversions, saturated steps and sensor
    faults bit for bit. The reference of the longer cylinder runs steps the plant in C (the dartpy
    reference of every step costs 4x). The cylinder runs of BENCH_EXPERIMENT_METHODS: below."""
    mine, ref = _general_and_c(scenario, method, monkeypatch, dartpy=scenario == "zigzag_experiment")
    _same_result(mine, ref)
    assert mine.saturated_steps > 0


@pytest.mark.xdist_group("bench")  # reads the session's bench run (conftest.bench_run)
@pytest.mark.parametrize("method", BENCH_EXPERIMENT_METHODS)
def test_bench_experiment_run_in_c_equals_the_general_path(method, bench_run):
    """The same on cylinder_experiment for the methods `opvc bench` runs there: its C-loop and
    Python-loop runs are _general_and_c's two calls (the scenario's parameters of ``method``, a
    fresh plant of make_plant for the C loop, sensors made per call; the Python loop steps the
    plant in C, as _general_and_c's cylinder reference; its plant, the C loop's, reset by
    start_run), so they are read from the bench run instead of made again, and compared bit for
    bit as above, with the C loop entered once for the path and once for the settle window and
    never by the Python loop."""
    from opvc_codegen.scenario import method_params
    from opvc_runtime.simulate import build_offline

    off = build_offline("cylinder_experiment", C_STEP_EXPERIMENT)
    params = method_params(method, off.scenario.params(method))
    runs = bench_run["experiment_runs"]
    assert (method, params, None) in runs and (method, params, False) in runs, sorted(runs, key=str)
    c, py = runs[method, params, None], runs[method, params, False]
    assert c["kwargs"] == py["kwargs"] == ("direct", "plant")  # nothing else set: the defaults
    assert c["fresh_plant"] and c["c_step_plant"] and py["c_step_plant"]
    mine, ref = c["result"], py["result"]
    assert c["c_loop_calls"] == 1 + (mine.settle_emax_mm is not None) and py["c_loop_calls"] == 0
    assert mine.extra["engine"] == ref.extra["engine"] == "c"
    _same_result(mine, ref)
    assert mine.saturated_steps > 0


@pytest.mark.xdist_group("dart_direct_experiment")
def test_dropout_run_in_c_equals_the_general_path(monkeypatch):
    """The same with 3 % measurement dropout on top (NaN measurements held by the kernel)."""
    mine, ref = _general_and_c("zigzag_experiment", "opvc", monkeypatch, {"sensors.dropout": 0.03})
    _same_result(mine, ref)
    assert mine.sensor_faults > 20


@pytest.mark.xdist_group("dart_direct_experiment")
@pytest.mark.parametrize("block", [97, 4096])
def test_c_loop_leaves_the_sensor_streams_as_the_per_step_path(block, monkeypatch):
    """step_engine.run with sensor draws made ahead in blocks (here also of 97 steps, so runs end
    inside a block and the streams are rewound): trace, final state and the three streams' states
    after the run equal those of the per-step Python loop."""
    from opvc_codegen.scenario import method_params
    from opvc_runtime import step_engine as se
    from opvc_runtime.sensors import SensorModel
    from opvc_runtime.simulate import build_offline, make_plant

    monkeypatch.setattr(se, "SENSOR_BLOCK", block)
    off = build_offline("zigzag_experiment")
    params = method_params("opvc", off.scenario.params("opvc"))
    out = []
    for direct in (True, False):
        plant = make_plant(off)
        if not direct:
            plant._direct = None
        sensor = SensorModel(1e-4, 1e-2, 5, 0.05)
        _, _, _, cs = se.start_run(off, "opvc", params, plant, meas_is_true=False)
        r = se.run(cs, plant, 1000, sensor=sensor)
        states = [g.bit_generator.state for g in (sensor._rng_q, sensor._rng_dq, sensor._rng_drop)]
        out.append((r, states, sensor.steps, sensor.dropped, plant.q, plant.steps, plant.time))
    (a, sa, *ra), (b, sb, *rb) = out
    assert (a["n"], a["i"], a["event"]) == (b["n"], b["i"], b["event"]) == (1000, 999, 0)
    assert np.array_equal(a["trace"], b["trace"]) and np.array_equal(a["q_final"], b["q_final"])
    assert sa == sb
    assert all(np.array_equal(x, y) for x, y in zip(ra, rb))
    assert ra[1] > 20  # some steps were dropped


@pytest.mark.xdist_group("dart_direct_experiment")
def test_noise_run_on_the_ideal_plant_in_c_equals_the_general_path(monkeypatch):
    """Sensor noise on the paper's plant (no friction, armature or delay): the general loop in C
    (clipping and DART only) against the Python loop on the dartpy plant, bit for bit."""
    mine, ref = _general_and_c("cylinder", "opvc", monkeypatch,
                               {"sensors.q_noise_std": 1e-5, "sensors.dq_noise_std": 1e-3})
    _same_result(mine, ref)
    assert mine.status == ref.status and mine.T is not None


@pytest.mark.xdist_group("dart_direct_experiment")
def test_c_loop_divergence_is_the_python_loops(monkeypatch):
    """A plant that diverges in its first step (DART's velocity made infinite behind the plant's
    back): the C loop reports the same step, message and trace as the Python loop on dartpy."""
    from opvc_codegen.scenario import method_params
    from opvc_runtime import step_engine as se
    from opvc_runtime.simulate import build_offline, make_plant, make_sensors

    off = build_offline("zigzag_experiment", C_STEP_EXPERIMENT)
    params = method_params("pvc", off.scenario.params("pvc"))
    calls = _counted_c_loop(monkeypatch)
    out = []
    for direct in (True, False):
        plant = make_plant(off)
        if not direct:
            plant._direct = None
        sensor = make_sensors(off)
        _, _, _, cs = se.start_run(off, "pvc", params, plant, meas_is_true=False)
        plant.skeleton.setVelocities(np.full(7, np.inf))
        r = se.run(cs, plant, 50, sensor=sensor)
        out.append((r, plant.steps, plant.time, plant.q, sensor.steps))
    assert len(calls) == 1
    (a, *ra), (b, *rb) = out
    assert a["diverged"] is not None and "simulation diverged at t = 0.001 s" in a["diverged"]
    assert (a["diverged"], a["n"], a["i"], a["event"]) == (b["diverged"], b["n"], b["i"], b["event"]) == (
        a["diverged"], 1, 0, 0)
    assert np.array_equal(a["trace"], b["trace"], equal_nan=True)  # (γ̂, x* of an unset QP: NaN)
    assert np.array_equal(a["q_final"], b["q_final"])
    assert all(np.array_equal(x, y) for x, y in zip(ra, rb))
