"""Issue 8 wired into the closed loop: sensors → hold-last-valid → the law in force → plant.

Real pieces throughout (IK, TOPP, DART, the generated OPVC solver). The online keys ([sensors],
[controller]) are applied to the offline result's scenario as ``opvc sweep`` does.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen.scenario import apply_overrides, method_params
from opvc_runtime.control.controller import ComputedTorque, ExperimentLaw
from opvc_runtime.control.reference import make_generator
from opvc_runtime.simulation.simulate import make_law, make_plant, simulate
import contract

pytestmark = pytest.mark.dart


@pytest.fixture(scope="module")
def offline(cylinder_offline):
    return cylinder_offline  # once per session (conftest.py)


def _with(offline, **keys):
    """The offline result with online scenario keys overridden (``section.key`` as a__b)."""
    sc = apply_overrides(offline.scenario, {k.replace("__", "."): v for k, v in keys.items()})
    return dataclasses.replace(offline, scenario=sc)


#: The reproduce rows (label: method, parameter overrides), the adaptive one at its searched k_γ = 5.
ROWS = {"pvc": ("pvc", {"inversion_policy": "saturate"}),
        "pvc_least_violation": ("pvc", {"inversion_policy": "least_violation"}),
        "adaptive_min_k_gamma": ("adaptive", {"k_gamma": 5.0}),
        "opvc": ("opvc", {})}


@pytest.fixture(scope="module")
def clean_and_faulty(offline, cylinder_run):
    """(clean, dropout) runs per row; the clean ones are the session's (conftest.py)."""
    faulty = _with(offline, sensors__dropout=0.01)
    plant = make_plant(offline)
    out = {}
    for label, (method, over) in ROWS.items():
        p = method_params(method, offline.scenario.params(method), **over)
        out[label] = (cylinder_run(method, p), simulate(faulty, method, p, plant=plant))
    return out


@pytest.mark.xdist_group("dropout")  # one worker builds clean_and_faulty
@pytest.mark.parametrize("label", ROWS)
def test_dropout_is_survived_like_the_clean_run(clean_and_faulty, label):
    """dropout = 0.01: every method whose clean run reaches s = 1 (finished or overran_end — with
    the honest end every row here arrives moving) reaches it too, T within 0.5 %, and no
    inversion cluster the clean run does not have; the held steps are counted and no NaN reaches
    the torque command."""
    clean, faulty = clean_and_faulty[label]
    assert clean.sensor_faults == 0
    assert faulty.sensor_faults > 0.005 * faulty.extra["steps"]
    assert np.isfinite(faulty.tau_cmd).all()
    if not clean.reached_end:  # PVC with the literal sat stalls clean: nothing to compare
        pytest.skip(f"{label}: clean run {clean.status}")
    assert faulty.reached_end, faulty.message
    assert abs(faulty.T - clean.T) <= 0.005 * clean.T
    if clean.bound_inversions == 0:
        assert faulty.bound_inversions == 0
    else:
        for a, b, _ in faulty.inversion_clusters():
            assert any(a <= d + 0.02 and c - 0.02 <= b for c, d, _ in clean.inversion_clusters()), (a, b)


def test_noise_is_deterministic_per_seed(offline):
    noisy = dict(sensors__q_noise_std=1e-5, sensors__dq_noise_std=1e-3)
    a = simulate(_with(offline, **noisy, sensors__seed=4), "opvc")
    b = simulate(_with(offline, **noisy, sensors__seed=4), "opvc")
    c = simulate(_with(offline, **noisy, sensors__seed=5), "opvc")
    assert np.array_equal(a.tau_cmd, b.tau_cmd) and a.T == b.T and np.array_equal(a.gamma, b.gamma)
    assert not np.array_equal(a.tau_cmd[:100], c.tau_cmd[:100])


def test_tip_error_is_measured_on_the_true_state(offline):
    """With 1 mrad of position noise the controller sees a different q, but the q trace and the tip
    error are the plant's: the tip is the forward kinematics of the recorded (true) q."""
    r = simulate(_with(offline, sensors__q_noise_std=1e-3), "pvc", {"inversion_policy": "least_violation"})
    model = offline.robot.model
    data = model.createData()
    fid = model.getFrameId(offline.robot.tip_frame)
    for i in range(0, r.q.shape[0], 500):
        pin.framesForwardKinematics(model, data, r.q[i])
        assert np.allclose(data.oMf[fid].translation, r.tip[i], atol=contract.FORMULA_TOL)
    assert np.allclose(r.tip_error, np.linalg.norm(r.tip - r.p_ref, axis=1))


def test_the_law_in_force_reaches_generator_and_command(offline):
    """[controller] law = "experiment": the generator's bounds (6) are those of (37); the command
    is τ = β1 s̈ + β2 + F̂ for the chosen s̈ (F̂ not in the bounds, as in the paper)."""
    exp = _with(offline, controller__law="experiment", controller__friction_compensation=0.5,
                true_model__coulomb_friction=[0.3] * 7)
    law = make_law(exp)
    assert isinstance(law, ExperimentLaw) and isinstance(make_law(offline), ComputedTorque)
    rng = np.random.default_rng(0)
    for lw in (make_law(offline), law):
        gen = make_generator("pvc", offline.robot, offline.joint_path, offline.profile, law=lw)
        for s in (0.1, 0.33, 0.7):
            f, f1, f2 = gen.path(s)
            sd = 0.5
            q = f + 1e-3 * rng.standard_normal(7)
            dq = f1 * sd + 1e-2 * rng.standard_normal(7)
            fb = lw.feedback(q, dq, f, f1 * sd)
            sdd = gen.step(0.0, s, sd, q, dq, fb, f1, f2)
            tau = lw.torque_from_feedback(q, dq, f1 * sdd + f2 * sd * sd, fb)
            expected = gen.beta1 * sdd + gen.beta2 + lw.friction_compensation_torque(dq)
            assert np.allclose(tau, expected, atol=contract.FORMULA_TOL)
            b1, b2 = lw.beta(q, dq, f1, f2, sd, fb)
            assert np.array_equal(b1, gen.beta1) and np.array_equal(b2, gen.beta2)


def test_experiment_law_on_the_nominal_robot_reaches_the_end(offline):
    """Wiring check of (37): no noise, no model error (mass_scale 1 plant), motor inertia as in
    the experiment scenarios: PVC and OPVC reach s = 1 without any bound inversion."""
    exp = _with(offline, controller__law="experiment", true_model__armature=[0.1] * 7)
    for method in ("pvc", "opvc"):
        r = simulate(exp, method, mass_scale=1.0)
        assert r.reached_end and r.bound_inversions == 0, (method, r.message)
        assert r.emax_mm < 20.0  # (37) omits Ĉ and B̂ on the feedback: mm-level, not 0.07 mm
