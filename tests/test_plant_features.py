"""Issue 16 items 6-7: the controller's own friction model, the plant's friction shape and error,
libfranka's torque rate limit and the plant's sub-steps (runtime/simulation/plant.py, runtime/control/controller.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import contract

from opvc_codegen.errors import ScenarioError
from opvc_codegen.model_error import JointFriction
from opvc_codegen.scenario import PANDA_CONTROLLER_FRICTION, apply_overrides, load_scenario
from opvc_runtime.simulation.plant import RobotPlant
from opvc_runtime.simulation.sensors import GAZ2019_FRICTION
from opvc_runtime.simulation.simulate import make_law, make_plant, simulate

pytestmark = pytest.mark.dart

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.7])
PHI1, PHI2, PHI3 = (np.array(GAZ2019_FRICTION[k]) for k in ("phi1", "phi2", "phi3"))


def _with(offline, overrides):
    return dataclasses.replace(offline, scenario=apply_overrides(offline.scenario, overrides))


# ------------------------------------------------------------------ the controller's own F̂
def test_the_law_never_reads_the_plants_friction(cylinder_offline):
    """(37)'s F̂ is the controller's model: the default (Gaz et al.'s, rounded, no φ3) or its own
    [controller] keys, whatever the plant's friction; the compiled step gets the same numbers."""
    from opvc_runtime.control.step_engine import law_par

    exp = {"controller.law": "experiment", "controller.friction_compensation": 0.9}
    plants = ({}, {"true_model.coulomb_friction": [2.0] * 7, "true_model.coulomb_velocity": [0.05] * 7,
                   "true_model.viscous_friction": [0.3] * 7, "true_model.friction_model": "gaz",
                   "true_model.friction_offset": [0.02] * 7, "true_model.friction_error": 0.2})
    laws = [make_law(_with(cylinder_offline, {**exp, **p})) for p in plants]
    for law in laws:
        np.testing.assert_array_equal(law.friction.coulomb, PANDA_CONTROLLER_FRICTION["friction_coulomb"])
        np.testing.assert_array_equal(law.friction.coulomb_velocity, PANDA_CONTROLLER_FRICTION["friction_velocity"])
        np.testing.assert_array_equal(law.friction.viscous, PANDA_CONTROLLER_FRICTION["friction_viscous"])
        par = law_par(law, 7)
        np.testing.assert_array_equal(par["fric_c"], PANDA_CONTROLLER_FRICTION["friction_coulomb"])
        assert par["fric_comp"] == 0.9 and par["fric_on"] == 1.0
    dq = np.linspace(-0.5, 0.5, 7)
    np.testing.assert_array_equal(laws[0].friction_compensation_torque(dq), laws[1].friction_compensation_torque(dq))
    own = make_law(_with(cylinder_offline, {**exp, **plants[1], "controller.friction_coulomb": [0.1] * 7,
                                            "controller.friction_velocity": [0.2] * 7,
                                            "controller.friction_viscous": [0.01] * 7}))
    np.testing.assert_allclose(own.friction_compensation_torque(dq), 0.9 * (0.01 * dq + 0.1 * np.tanh(dq / 0.2)),
                               rtol=1e-8, atol=0)
    assert not make_plant(_with(cylinder_offline, plants[1])).friction.coulomb.tolist() == [0.1] * 7


def test_controller_friction_default_is_zero_on_another_robot():
    from opvc_codegen.scenario import controller_friction

    sc = load_scenario("ur5_circle")
    assert controller_friction(sc) == ((0.0,) * 6,) * 3


# ------------------------------------------------------------------ the plant's friction shape
def test_gaz_shape_is_their_sigmoid():
    """friction_model = "gaz" with F_c = φ1/2, v_s = 2/φ2 and the offset φ3 is Gaz et al.'s
    φ1/(1+exp(−φ2(q̇+φ3))) − φ1/(1+exp(−φ2 φ3)) (their identified values), F(0) = 0."""
    fr = JointFriction.make(None, PHI1 / 2, 2 / PHI2, 7, model="gaz", offset=PHI3)
    for dq in (np.linspace(-1.0, 1.0, 7), np.array([0.01, -0.02, 0.03, -0.04, 0.3, -2.0, 0.0]), np.zeros(7)):
        expected = PHI1 / (1 + np.exp(-PHI2 * (dq + PHI3))) - PHI1 / (1 + np.exp(-PHI2 * PHI3))
        np.testing.assert_allclose(fr.torque(dq), expected, rtol=0, atol=1e-8 * PHI1.max())
    assert not np.any(fr.torque(np.zeros(7)))
    # asymmetric about 0 by the offset, symmetric without it (then the tanh model)
    dq = np.full(7, 0.1)
    assert np.all(np.abs(fr.torque(dq) + fr.torque(-dq)) > 0)
    sym = JointFriction.make(None, PHI1 / 2, 2 / PHI2, 7, model="gaz")
    tanh = JointFriction.make(None, PHI1 / 2, 2 / PHI2, 7)
    np.testing.assert_allclose(sym.torque(dq), tanh.torque(dq), rtol=1e-8, atol=0)


def test_plant_applies_the_gaz_friction_with_its_per_joint_error():
    fc, vs = PHI1 / 2, 2 / PHI2
    plant = RobotPlant(1.0, coulomb_friction=fc, coulomb_velocity=vs, friction_model="gaz",
                       friction_offset=PHI3, friction_error=0.2, friction_seed=3)
    rng = np.random.default_rng(3)
    u, w = rng.uniform(-0.2, 0.2, 7), rng.uniform(-0.2, 0.2, 7)
    np.testing.assert_allclose(plant.friction.coulomb, fc * (1 + u), rtol=1e-8, atol=0)
    np.testing.assert_allclose(plant.friction.coulomb_velocity, vs * (1 + w), rtol=1e-8, atol=0)
    dq0 = np.linspace(-0.3, 0.3, 7)
    plant.reset(Q0, dq0)
    plant.step(np.zeros(7))
    phi1, phi2 = 2 * plant.friction.coulomb, 2 / plant.friction.coulomb_velocity
    expected = phi1 / (1 + np.exp(-phi2 * (dq0 + PHI3))) - phi1 / (1 + np.exp(-phi2 * PHI3))
    np.testing.assert_allclose(plant.tau_friction, -expected, rtol=0, atol=1e-8 * phi1.max())
    assert plant.needs_python_step  # the ideal-plant fast path does not know the shape


# ------------------------------------------------------------------ torque rate limit
def test_rate_limit_is_libfrankas_on_the_user_torque():
    """A 5 N m step of the user torque reaches the joint at 1 N m per 1 ms step (1000 N m/s);
    gravity (``tau_robot``) is not limited; the count is the steps on which any joint was
    limited; a joint with rate 0 is unlimited."""
    plant = RobotPlant(1.0, torque_rate_limit=[1000.0] * 6 + [0.0])
    plant.reset(Q0)
    g = plant.inverse_dynamics(Q0, np.zeros(7), np.zeros(7))
    assert np.abs(g).max() > 10  # gravity alone would take many 1 N m steps
    user = np.array([5.0, -2.5, 0.0, 0.0, 0.0, 0.0, 3.0])
    seen = []
    for _ in range(7):
        plant.step(g + user, g)
        seen.append(plant.tau_applied - g)
    seen = np.array(seen)
    np.testing.assert_allclose(seen[:, 0], [1, 2, 3, 4, 5, 5, 5], rtol=0, atol=1e-8)
    np.testing.assert_allclose(seen[:, 1], [-1, -2, -2.5, -2.5, -2.5, -2.5, -2.5], rtol=0, atol=1e-8)
    np.testing.assert_allclose(seen[:, 6], 3.0, rtol=0, atol=1e-8)   # rate 0: no limit
    assert plant.rate_limited_steps == 4
    # without the split the whole command is the user's: gravity itself is limited
    whole = RobotPlant(1.0, torque_rate_limit=1000.0)
    whole.reset(Q0)
    whole.step(g)
    assert np.abs(whole.tau_applied).max() <= 1.0 + 1e-8 and whole.rate_limited_steps == 1
    whole.reset(Q0)
    assert whole.rate_limited_steps == 0


def test_rate_limited_run_counts_and_engines_agree(cylinder_offline):
    """On the cylinder with libfranka's limit, law (18) (the user torque τ − Ĝ): its 1 kHz
    demand exceeds 1 N m per step (957 limited steps) and OPVC leaves the path (measured: RMSE
    231 mm, did_not_finish); both engines run the same plant step and count the same steps."""
    off = _with(cylinder_offline, {"true_model.torque_rate_limit": 1000.0})
    rows = [simulate(off, "opvc", engine=e) for e in ("c", "python")]
    assert rows[0].extra["engine"] == "c" and rows[1].extra["engine"] == "python"
    assert rows[0].rate_limited_steps == rows[1].rate_limited_steps > 0
    assert rows[0].metrics()["rate_limited_steps"] == rows[0].rate_limited_steps
    assert rows[0].status == rows[1].status
    assert rows[0].rmse_mm == pytest.approx(rows[1].rmse_mm, rel=1e-6)


# ------------------------------------------------------------------ sub-steps
def test_integration_converges_on_the_cylinder(cylinder_run, cylinder_offline):
    """DART at the 1 ms control step against 4 sub-steps of 0.25 ms (torque held), OPVC on the
    cylinder. Measured: T 6.1913 -> 6.1962 s, RMSE 0.0557 -> 0.0598 mm, e_max 0.0712 -> 0.1039 mm
    (the final sample, the reference arriving at s = 1), Δp_true 2.23 -> 2.32 %; 8 sub-steps move
    them by another 0.2 ms, 0.001 mm, 0.002 mm. The bounds below state that the 1 ms
    integration moves the paper's metrics by less than 0.2 % in T, 0.01 mm in RMSE, 0.05 mm in
    e_max and 0.2 points in Δp."""
    one = cylinder_run("opvc")
    four = simulate(_with(cylinder_offline, {"true_model.substeps": 4}), "opvc")
    assert four.status == one.status and four.bound_inversions == one.bound_inversions == 0
    assert abs(four.T - one.T) < 2e-3 * one.T
    assert abs(four.rmse_mm - one.rmse_mm) < 0.01
    assert abs(four.emax_mm - one.emax_mm) < 0.05
    assert abs(four.dp_true - one.dp_true) < 2e-3
    assert four.T != one.T  # the sub-steps did change the integration


def test_one_substep_is_todays_plant():
    """substeps = 1 is the same code path as before (DART's own 1 ms step): equal states."""
    a, b = RobotPlant(1.1), RobotPlant(1.1, substeps=1, torque_rate_limit=0.0, friction_model="tanh")
    assert not b.needs_python_step and b.torque_rate_limit is None
    c = RobotPlant(1.1, substeps=2)
    tau = np.array([1.0, -2.0, 0.5, 3.0, -0.2, 0.1, 0.05])
    for p in (a, b, c):
        p.reset(Q0)
        for _ in range(20):
            p.step(tau + p.inverse_dynamics(Q0, np.zeros(7), np.zeros(7)))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.dq, b.dq)
    assert not np.array_equal(a.q, c.q) and c.time == pytest.approx(a.time, rel=contract.FORMULA_TOL)


@pytest.mark.parametrize("kw, python_only", [
    ({}, False), ({"coulomb_friction": [0.3] * 7, "coulomb_velocity": [0.2] * 7, "friction_error": 0.2}, False),
    ({"coulomb_friction": [0.3] * 7, "coulomb_velocity": [0.2] * 7, "friction_model": "gaz"}, True),
    ({"torque_rate_limit": 1000.0}, True), ({"substeps": 2}, True), ({"delay_steps": 1}, False),
    ({"armature": [0.1] * 7}, False)])
def test_features_only_the_python_step_has_are_flagged(kw, python_only):
    """needs_python_step: a feature only RobotPlant.step has; ideal: step_ideal is the plant's
    step (the loop takes it then), only without any of these features."""
    plant = RobotPlant(1.0, **kw)
    assert plant.needs_python_step is python_only
    assert plant.ideal is (kw == {})


def test_explicit_defaults_reproduce_the_cylinder(cylinder_run, cylinder_offline):
    """The new keys at their defaults change nothing (same path, same numbers)."""
    off = _with(cylinder_offline, {"true_model.substeps": 1, "true_model.torque_rate_limit": 0.0,
                                   "true_model.friction_model": "tanh", "true_model.friction_error": 0.0})
    r = simulate(off, "opvc")
    base = cylinder_run("opvc")
    assert r.rate_limited_steps == base.rate_limited_steps == 0
    strip = lambda m: {k: v for k, v in m.items() if k != "wall_time_s"}  # noqa: E731
    assert strip(r.metrics()) == strip(base.metrics())


# ------------------------------------------------------------------ validation: one line each
@pytest.mark.parametrize("over, fragment", [
    ({"true_model.friction_model": "lugre"}, "friction_model must be one of 'tanh', 'gaz'"),
    ({"true_model.friction_offset": [0.01] * 7}, 'friction_offset is the φ3 of friction_model = "gaz"'),
    ({"true_model.friction_model": "gaz", "true_model.friction_offset": [0.01] * 6},
     "friction_offset must be a list of 7 numbers"),
    ({"true_model.friction_model": "gaz", "true_model.friction_offset": [2.0] * 7},
     "friction_offset must be 7 finite numbers in [-1, 1] rad/s"),
    ({"true_model.friction_model": "gaz", "true_model.coulomb_friction": [0.3] * 7},
     'friction_model = "gaz" needs coulomb_velocity > 0'),
    ({"true_model.friction_error": 1.0}, "friction_error must be in [0, 1)"),
    ({"true_model.friction_seed": -1}, "friction_seed must be a non-negative integer"),
    ({"true_model.torque_rate_limit": -1.0}, "torque_rate_limit must be a number or 7 numbers in [0, 1e+06]"),
    ({"true_model.torque_rate_limit": [1000.0] * 3}, "torque_rate_limit must be a number or 7 numbers"),
    ({"true_model.substeps": 0}, "substeps must be an integer in [1, 100]"),
    ({"true_model.substeps": 101}, "substeps must be an integer in [1, 100]"),
    ({"controller.friction_coulomb": [0.1] * 7}, 'are the friction model of law = "experiment"'),
    ({"controller.law": "experiment", "controller.friction_velocity": [-0.1] * 7},
     "friction_velocity must be 7 finite numbers >= 0"),
])
def test_bad_plant_and_controller_keys(over, fragment):
    with pytest.raises(ScenarioError) as exc:
        apply_overrides(load_scenario("cylinder"), over)
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg, msg
