"""Issue 8 building blocks: per-link model error, plant friction and delay, sensors, law (37).

Real DART, real pinocchio. The acceptance test of issue 8 ("DART's friction and the per-link
perturbation act as specified: inverse dynamics of the perturbed plant against pinocchio with the
same perturbation, to 1e-9") is ``test_perturbed_plant_with_friction_matches_pinocchio``, with
``test_dart_bodies_are_perturbed_as_specified`` and ``test_forward_step_applies_friction``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen.errors import InputShapeError, ScenarioError, SimulationError
from opvc_codegen.model import load_panda
from opvc_codegen.model_error import PERTURBED_BODIES, LinkPerturbation
from opvc_runtime.control.controller import (
    EXPERIMENT_KD,
    EXPERIMENT_KQ,
    ComputedTorque,
    ExperimentLaw,
    make_control_law,
)
from opvc_runtime.simulation.plant import PandaPlant
from opvc_runtime.simulation.sensors import EXPERIMENT_LEVELS, HoldLastValid, SensorModel
import contract

pytestmark = pytest.mark.dart

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])
FV = np.array([0.3, 0.25, 0.2, 0.2, 0.1, 0.05, 0.02])
FC = np.array([0.6, 0.9, 0.6, 1.3, 0.8, 0.3, 0.5])
DT = 1e-3


VS = np.array([0.0, 0.2, 0.0, 0.36, 0.1, 0.0, 0.19])  # mixed: 0 = ideal sign on that joint


def friction(dq, fv=FV, fc=FC, vs=None):
    """The specified joint friction torque −F_v q̇ − F_c sign(q̇) (tanh(q̇/v_s) where v_s > 0),
    written out independently, joint by joint."""
    out = np.empty(7)
    for i in range(7):
        sig = np.sign(dq[i]) if vs is None or vs[i] == 0 else np.tanh(dq[i] / vs[i])
        out[i] = -fv[i] * dq[i] - fc[i] * sig
    return out


def states(n, seed, scale=2.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-scale, scale, (3, 7))


# --------------------------------------------------------------------------- per-link perturbation
def test_draw_order_is_documented():
    p = LinkPerturbation.draw(0.3, 11)
    rng = np.random.default_rng(11)
    np.testing.assert_array_equal(p.u, rng.uniform(-0.3, 0.3, 8))
    np.testing.assert_array_equal(p.v, rng.uniform(-0.3, 0.3, (8, 3)))
    assert PERTURBED_BODIES == tuple(f"panda_link{i}" for i in range(1, 8)) + ("panda_hand",)
    assert LinkPerturbation.draw(0.0, 11) is None


JA = np.array([0.1, 0.1, 0.08, 0.08, 0.05, 0.05, 0.02])  # armature (kg m²)


@pytest.mark.parametrize("e, seed, mass_scale, payload, vs, arm", [
    (0.1, 0, 1.0, 0.0, None, None), (0.3, 5, 1.1, 0.0, None, JA), (0.6, 2, 1.1, 1.2, VS, None),
    (0.95, 9, 1.0, 0.0, VS, JA)])
def test_perturbed_plant_with_friction_matches_pinocchio(e, seed, mass_scale, payload, vs, arm):
    """Acceptance (issue 8): ID of the perturbed DART plant with friction = pinocchio with the
    same perturbation + the friction model, to 1e-9 N m on random states."""
    com = np.array([0.01, -0.02, 0.05])
    plant = PandaPlant(mass_scale=mass_scale, payload_kg=payload, payload_com=com,
                       link_mass_error=e, link_seed=seed, viscous_friction=FV, coulomb_friction=FC,
                       coulomb_velocity=vs, armature=arm)
    robot = load_panda(mass_scale=mass_scale, payload_kg=payload, payload_com=com,
                       link_mass_error=e, link_seed=seed, armature=arm)
    assert robot.link_mass_error == e and robot.link_seed == seed
    nominal = load_panda(mass_scale=mass_scale, payload_kg=payload, payload_com=com)
    err, diff = 0.0, 0.0
    for q, dq, a in states(200, seed=seed):
        tau_model = robot.rnea(q, dq, a) - friction(dq, vs=vs)
        err = max(err, float(np.abs(plant.inverse_dynamics(q, dq, a) - tau_model).max()))
        diff = max(diff, float(np.abs(robot.rnea(q, dq, a) - nominal.rnea(q, dq, a)).max()))
    assert err < 1e-9
    assert diff > 0.05 * e  # the perturbation really changes the dynamics


def test_different_seeds_different_robots():
    a, b = load_panda(link_mass_error=0.2, link_seed=0), load_panda(link_mass_error=0.2, link_seed=1)
    q, dq, ddq = next(states(1, 3))
    assert np.abs(a.rnea(q, dq, ddq) - b.rnea(q, dq, ddq)).max() > 1e-2
    c = load_panda(link_mass_error=0.2, link_seed=0)
    np.testing.assert_array_equal(a.rnea(q, dq, ddq), c.rnea(q, dq, ddq))


def _spatial(body):
    """(mass, CoM, inertia about the CoM) of a DART body in its own frame."""
    I = body.getInertia()
    return I.getMass(), np.array(I.getLocalCOM()), np.array(I.getMoment())


def _merged_hand(skel):
    """Hand + fingers as one body in the hand frame: (mass, CoM, inertia about that CoM)."""
    hand = skel.getBodyNode("panda_hand")
    parts = [(hand, np.eye(4))]
    for name in ("panda_leftfinger", "panda_rightfinger"):
        b = skel.getBodyNode(name)
        parts.append((b, b.getTransform(hand).matrix()))
    m_tot, mc = 0.0, np.zeros(3)
    for b, T in parts:
        m, c, _ = _spatial(b)
        m_tot += m
        mc += m * (T[:3, :3] @ c + T[:3, 3])
    c_tot = mc / m_tot
    I_tot = np.zeros((3, 3))
    for b, T in parts:
        m, c, I = _spatial(b)
        R = T[:3, :3]
        d = R @ c + T[:3, 3] - c_tot
        I_tot += R @ I @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return m_tot, c_tot, I_tot


def test_dart_bodies_are_perturbed_as_specified():
    """Per body: mass and inertia about the CoM × (1 + u_b), CoM × (1 + v_b) componentwise; the
    hand counted with its fingers as one rigid body."""
    e, seed = 0.4, 7
    p = LinkPerturbation.draw(e, seed)
    nom = PandaPlant(mass_scale=1.0).skeleton
    per = PandaPlant(mass_scale=1.0, link_mass_error=e, link_seed=seed).skeleton
    for b, name in enumerate(PERTURBED_BODIES[:-1]):
        m0, c0, I0 = _spatial(nom.getBodyNode(name))
        m1, c1, I1 = _spatial(per.getBodyNode(name))
        assert m1 == pytest.approx((1 + p.u[b]) * m0, rel=contract.FORMULA_TOL)
        np.testing.assert_allclose(c1, (1 + p.v[b]) * c0, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(I1, (1 + p.u[b]) * I0, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    m0, c0, I0 = _merged_hand(nom)
    m1, c1, I1 = _merged_hand(per)
    assert m1 == pytest.approx((1 + p.u[-1]) * m0, rel=contract.FORMULA_TOL)
    np.testing.assert_allclose(c1, (1 + p.v[-1]) * c0, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(I1, (1 + p.u[-1]) * I0, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    # the base and the massless frames are untouched
    for name in ("panda_link0", "panda_link8", "panda_hand_tcp"):
        assert _spatial(per.getBodyNode(name))[0] == _spatial(nom.getBodyNode(name))[0]


def test_zero_error_is_todays_model_bit_for_bit():
    plant, ref = PandaPlant(link_mass_error=0.0, link_seed=3), PandaPlant()
    robot, ref_robot = load_panda(link_mass_error=0.0, link_seed=3), load_panda()
    for q, dq, a in states(20, seed=8):
        np.testing.assert_array_equal(plant.inverse_dynamics(q, dq, a), ref.inverse_dynamics(q, dq, a))
        np.testing.assert_array_equal(robot.rnea(q, dq, a), ref_robot.rnea(q, dq, a))


@pytest.mark.parametrize("e", [1.0, 1.5, -0.1, float("nan"), "0.1", True, None])
def test_bad_link_mass_error(e):
    with pytest.raises(ScenarioError, match=r"^link_mass_error must be"):
        load_panda(link_mass_error=e)
    with pytest.raises(ScenarioError, match=r"^link_mass_error must be"):
        PandaPlant(link_mass_error=e)


@pytest.mark.parametrize("seed", [-1, 1.5, "3", False])
def test_bad_link_seed(seed):
    with pytest.raises(ScenarioError, match=r"^link_seed must be a non-negative integer"):
        load_panda(link_mass_error=0.1, link_seed=seed)


# --------------------------------------------------------------------------- friction in the plant
@pytest.mark.parametrize("vs, arm", [(None, None), (VS, None), (None, JA)])
def test_forward_step_applies_friction(vs, arm):
    """One DART step from (q, q̇) with motor torque τ: q̇⁺ = q̇ + dt ABA(q, q̇, τ − F_v q̇ − F_c sign q̇),
    q⁺ = q + dt q̇⁺ (semi-implicit Euler), pinocchio with the same perturbation (and armature)."""
    e, seed = 0.2, 4
    plant = PandaPlant(link_mass_error=e, link_seed=seed, viscous_friction=FV, coulomb_friction=FC,
                       coulomb_velocity=vs, armature=arm)
    bare = PandaPlant(link_mass_error=e, link_seed=seed, armature=arm)
    robot = load_panda(mass_scale=1.1, link_mass_error=e, link_seed=seed, armature=arm)
    data = robot.model.createData()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, dq = rng.uniform(-1.5, 1.5, (2, 7))
        tau = rng.uniform(-0.5, 0.5, 7) * plant.tau_max
        dq[rng.integers(7)] = 0.0  # sign(0) = 0: no Coulomb torque at rest
        for p in (plant, bare):
            p.reset(q, dq)
            assert not p.step(tau)
        dq1 = dq + DT * pin.aba(robot.model, data, q, dq, tau + friction(dq, vs=vs))
        np.testing.assert_allclose(plant.dq, dq1, rtol=0, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(plant.q, q + DT * dq1, rtol=0, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(plant.tau_friction, friction(dq, vs=vs), rtol=0, atol=contract.FORMULA_TOL)
        np.testing.assert_array_equal(plant.tau_applied, tau)  # friction is not motor torque
        # and without friction the same step is different by dt B⁻¹ τ_f
        assert np.abs(bare.dq - plant.dq).max() > 1e-4


def _spin_down(plant, robot, steps=1500):
    """Joint 1 starts at 0.5 rad/s, the others at rest; the motors cancel gravity and Coriolis
    (rnea at q̈ = 0), so only friction acts. Returns the velocity history (steps, 7)."""
    dq0 = np.zeros(7)
    dq0[0] = 0.5
    plant.reset(Q0, dq0)
    out = np.empty((steps, 7))
    for k in range(steps):
        plant.step(robot.rnea(plant.q, plant.dq, np.zeros(7)))
        out[k] = plant.dq
    return out


def test_friction_decelerates_a_free_joint():
    """Friction on joint 1 only: it decelerates at (F_c + F_v q̇) / B_11 and comes to rest."""
    robot = load_panda()
    fv, fc = np.zeros(7), np.zeros(7)
    fv[0], fc[0] = FV[0], FC[0]
    speeds = _spin_down(PandaPlant(mass_scale=1.0, viscous_friction=fv, coulomb_friction=fc), robot)[:, 0]
    inv_b11 = np.linalg.inv(robot.mass_matrix(Q0))[0, 0]  # the other joints are free
    k = int(np.argmax(speeds <= 0.0))
    assert k > 0 and np.all(np.diff(speeds[:k]) < 0)
    assert speeds[0] == pytest.approx(0.5 - DT * (FC[0] + FV[0] * 0.5) * inv_b11, rel=1e-3)
    # explicit Coulomb at rest: chatter about 0 within one step's worth, dt F_c (B⁻¹)_11
    assert np.abs(speeds[k:]).max() <= 1.01 * DT * FC[0] * inv_b11


def test_smooth_coulomb_does_not_chatter():
    """Ideal sign(q̇) on the light wrist joints chatters at rest (the module docstring's
    dt F_c (B⁻¹)_jj); the smooth form with Gaz et al.'s v_s comes to rest."""
    robot = load_panda()
    vs = np.array(EXPERIMENT_LEVELS["coulomb_velocity"])
    fc = np.array(EXPERIMENT_LEVELS["coulomb_friction"])
    sharp = _spin_down(PandaPlant(mass_scale=1.0, coulomb_friction=fc), robot)
    smooth = _spin_down(PandaPlant(mass_scale=1.0, coulomb_friction=fc, coulomb_velocity=vs), robot)
    def reversals(v):  # steps where the acceleration changes sign: a limit cycle flips every step
        return int((np.diff(np.sign(np.diff(v))) != 0).sum())

    assert np.abs(sharp[-200:, 6]).max() > 1e-2            # rad/s of chatter on joint 7
    assert reversals(sharp[:, 6]) > 500
    assert max(reversals(smooth[:, j]) for j in range(7)) <= 3
    assert smooth[-1, 0] < 0.5 * smooth[0, 0]              # and it did slow joint 1 down


@pytest.mark.parametrize("kw, msg", [
    ({"viscous_friction": [0.1] * 6}, r"^viscous_friction must be a list of 7 numbers"),
    ({"coulomb_friction": [0.1] * 8}, r"^coulomb_friction must be a list of 7 numbers"),
    ({"viscous_friction": [-0.1] + [0.0] * 6}, r"^viscous_friction must be 7 finite numbers >= 0"),
    ({"coulomb_friction": [float("nan")] * 7}, r"^coulomb_friction must be 7 finite numbers >= 0"),
    ({"coulomb_friction": "abc"}, r"^coulomb_friction must be a list of 7 numbers"),
    ({"delay_steps": -1}, r"^delay_steps must be an integer >= 0"),
    ({"armature": [0.1] * 5}, r"^armature must be a list of 7 numbers"),
    ({"coulomb_velocity": [-1.0] * 7}, r"^coulomb_velocity must be 7 finite numbers >= 0"),
    ({"delay_steps": 1.5}, r"^delay_steps must be an integer >= 0"),
])
def test_bad_plant_parameters(kw, msg):
    with pytest.raises(ScenarioError, match=msg) as info:
        PandaPlant(**kw)
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------- actuation delay
def test_delay_shifts_the_command_sequence():
    """With d = 3 the plant applies the commands 3 steps late, the first one held before that:
    identical (bit for bit) to an undelayed plant given the shifted sequence."""
    robot = load_panda(mass_scale=1.1)
    g = robot.gravity(Q0)
    rng = np.random.default_rng(2)
    cmds = [g + rng.uniform(-1, 1, 7) for _ in range(50)]
    late, now = PandaPlant(delay_steps=3), PandaPlant()
    late.reset(Q0)
    now.reset(Q0)
    shifted = [cmds[0]] * 3 + cmds[:-3]
    for c, s in zip(cmds, shifted):
        late.step(c)
        now.step(s)
        np.testing.assert_array_equal(late.tau_applied, s)
        np.testing.assert_array_equal(late.q, now.q)
        np.testing.assert_array_equal(late.dq, now.dq)
    # an explicit hold torque, and the FIFO restarts on reset
    late.reset(Q0, tau_hold=g)
    for k in range(4):
        late.step(cmds[k])
        np.testing.assert_array_equal(late.tau_applied, g if k < 3 else cmds[0])


def test_delay_rejects_a_non_finite_command_at_once():
    plant = PandaPlant(delay_steps=2)
    plant.reset(Q0)
    with pytest.raises(SimulationError, match="non-finite torque command"):
        plant.step(np.full(7, np.nan))


# --------------------------------------------------------------------------- sensors
def test_sensor_noise_statistics_and_determinism():
    q, dq = Q0, np.linspace(-1, 1, 7)
    s1 = SensorModel(q_noise_std=1e-4, dq_noise_std=2e-3, seed=3)
    s2 = SensorModel(q_noise_std=1e-4, dq_noise_std=2e-3, seed=3)
    a = np.array([np.concatenate(s1.measure(q, dq)) for _ in range(4000)])
    b = np.array([np.concatenate(s2.measure(q, dq)) for _ in range(4000)])
    np.testing.assert_array_equal(a, b)
    err_q, err_dq = a[:, :7] - q, a[:, 7:] - dq
    assert np.std(err_q) == pytest.approx(1e-4, rel=0.03)
    assert np.std(err_dq) == pytest.approx(2e-3, rel=0.03)
    assert abs(np.mean(err_q)) < 1e-4 / 20
    assert abs(np.corrcoef(err_q[:-1, 0], err_q[1:, 0])[0, 1]) < 0.05  # white
    s3 = SensorModel(q_noise_std=1e-4, dq_noise_std=2e-3, seed=4)
    assert not np.array_equal(np.concatenate(s3.measure(q, dq)), a[0])
    s1.reset()
    np.testing.assert_array_equal(np.concatenate(s1.measure(q, dq)), a[0])


def test_dropout_delivers_nan_and_keeps_the_noise_stream():
    q, dq = Q0, np.zeros(7)
    clean = SensorModel(q_noise_std=1e-5, dq_noise_std=1e-3, seed=1)
    lossy = SensorModel(q_noise_std=1e-5, dq_noise_std=1e-3, seed=1, dropout=0.05)
    lost = 0
    for _ in range(5000):
        qc, dqc = clean.measure(q, dq)
        ql, dql = lossy.measure(q, dq)
        if np.isnan(ql).any():
            assert np.isnan(ql).all() and np.isnan(dql).all()
            lost += 1
        else:
            np.testing.assert_array_equal(ql, qc)
            np.testing.assert_array_equal(dql, dqc)
    assert lost == lossy.dropped
    assert lost / 5000 == pytest.approx(0.05, abs=0.01)


def test_ideal_sensor_is_the_identity():
    s = SensorModel()
    q, dq = Q0.copy(), np.ones(7)
    qm, dqm = s.measure(q, dq)
    assert qm is q and dqm is dq and not s.active


def test_hold_last_valid_counts_faults():
    guard = HoldLastValid(Q0, np.zeros(7))
    nan = np.full(7, np.nan)
    q, dq = guard(nan, nan)  # first step lost: the start state
    np.testing.assert_array_equal(q, Q0)
    assert guard.fault and guard.sensor_faults == 1
    q1, dq1 = Q0 + 0.1, np.ones(7)
    q, dq = guard(q1, dq1)
    assert not guard.fault and q is q1
    bad = dq1.copy()
    bad[3] = np.inf
    q, dq = guard(Q0 - 1, bad)  # one bad entry rejects the whole measurement
    np.testing.assert_array_equal(q, q1)
    np.testing.assert_array_equal(dq, dq1)
    assert guard.sensor_faults == 2


@pytest.mark.parametrize("kw, msg", [
    ({"q_noise_std": -1e-5}, r"^q_noise_std must be a finite number >= 0"),
    ({"dq_noise_std": float("inf")}, r"^dq_noise_std must be a finite number >= 0"),
    ({"dropout": 1.0}, r"^dropout must be a probability in \[0, 1\)"),
    ({"dropout": -0.01}, r"^dropout must be a probability in \[0, 1\)"),
    ({"seed": -2}, r"^sensors seed must be a non-negative integer"),
    ({"q_noise_std": "a"}, r"^q_noise_std must be a number >= 0"),
])
def test_bad_sensor_parameters(kw, msg):
    with pytest.raises(ScenarioError, match=msg):
        SensorModel(**kw)


def test_experiment_levels_are_valid_inputs():
    lv = EXPERIMENT_LEVELS
    SensorModel(lv["q_noise_std"], lv["dq_noise_std"], 0, lv["dropout"])
    PandaPlant(link_mass_error=lv["link_mass_error"], viscous_friction=lv["viscous_friction"],
               coulomb_friction=lv["coulomb_friction"], coulomb_velocity=lv["coulomb_velocity"],
               delay_steps=lv["delay_steps"], armature=lv["armature"],
               friction_model=lv["friction_model"], friction_offset=lv["friction_offset"],
               friction_error=lv["friction_error"], torque_rate_limit=lv["torque_rate_limit"])


def test_paper_wrist_damping_is_unstable_without_armature():
    """(37)'s D_q = 15 on joint 7 against the URDF's link-side wrist inertia alone:
    dt D (B⁻¹)_77 > 2, the 1 kHz loop diverges from a 0.1 mrad offset; with the motor inertia of
    EXPERIMENT_LEVELS (and its 1-step delay) the same law settles."""
    robot = load_panda()
    law = ExperimentLaw(robot)
    assert DT * law.kd[6] * np.linalg.inv(robot.mass_matrix(Q0))[6, 6] > 2.0

    def hold(plant, steps=1500):
        plant.reset(Q0 + 1e-4)
        worst = 0.0
        for _ in range(steps):
            tau, _ = law.torque(plant.q, plant.dq, Q0, np.zeros(7), np.zeros(7))
            plant.step(tau)
            worst = max(worst, float(np.abs(plant.q - Q0).max()))
        return worst, float(np.abs(plant.q - Q0).max())

    big = np.full(7, 1e3)
    worst, _ = hold(PandaPlant(mass_scale=1.0, tau_max=big))
    assert worst > 1e-2
    lv = EXPERIMENT_LEVELS
    worst, final = hold(PandaPlant(mass_scale=1.0, tau_max=big, armature=lv["armature"],
                                   delay_steps=lv["delay_steps"]))
    assert worst < 2e-4 and final < 1e-6


# --------------------------------------------------------------------------- control laws
@pytest.fixture(scope="module")
def robot():
    return load_panda()


def _laws(robot):
    return [ComputedTorque(robot), ComputedTorque(robot, 28.0),
            ExperimentLaw(robot, viscous_friction=FV, coulomb_friction=FC, friction_compensation=0.7),
            ExperimentLaw(robot, viscous_friction=FV, coulomb_friction=FC, coulomb_velocity=VS)]


def _law_states(seed, n=100):
    """Near-reference states (errors of mm/mrad order, as in closed loop)."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q, f1, f2 = rng.uniform(-1.5, 1.5, (3, 7))
        dq = rng.uniform(-1.5, 1.5, 7)
        q_r = q + rng.uniform(-1e-3, 1e-3, 7)
        dq_r = dq + rng.uniform(-1e-2, 1e-2, 7)
        yield q, dq, q_r, dq_r, f1, f2, rng.uniform(0, 1.5), rng.uniform(-5, 5)


def test_torque_is_beta1_sddot_plus_beta2(robot):
    """τ = β1 s̈ + β2 (eq. 2) to 1e-10 for (18) and (37); the paper's bounds (6) leave F̂ out."""
    for law in _laws(robot):
        for q, dq, q_r, dq_r, f1, f2, sd, sdd in _law_states(1):
            fb = law.feedback(q, dq, q_r, dq_r)
            tau = law.torque_from_feedback(q, dq, f1 * sdd + f2 * sd * sd, fb)
            b1, b2 = law.beta(q, dq, f1, f2, sd, fb, include_friction=True)
            np.testing.assert_allclose(b1 * sdd + b2, tau, rtol=0, atol=contract.FORMULA_TOL)
            b1p, b2p = law.beta(q, dq, f1, f2, sd, fb)
            np.testing.assert_array_equal(b1p, b1)
            np.testing.assert_allclose(b2p, b2 - law.friction_compensation_torque(dq), rtol=0, atol=contract.FORMULA_TOL)
            np.testing.assert_allclose(b1, robot.mass_matrix(q) @ f1, rtol=0, atol=contract.FORMULA_TOL)


def test_experiment_law_is_eq37(robot):
    law = ExperimentLaw(robot, viscous_friction=FV, coulomb_friction=FC, friction_compensation=0.7)
    np.testing.assert_array_equal(law.kq, [800, 800, 800, 800, 250, 150, 50])
    np.testing.assert_array_equal(law.kd, [60, 60, 60, 60, 30, 25, 15])
    np.testing.assert_array_equal(np.diag(law.K_q), EXPERIMENT_KQ)
    np.testing.assert_array_equal(np.diag(law.D_q), EXPERIMENT_KD)
    for q, dq, q_r, dq_r, f1, f2, sd, sdd in _law_states(2, 30):
        ddq_r = f1 * sdd + f2 * sd * sd
        tau, fb = law.torque(q, dq, q_r, dq_r, ddq_r)
        expected = (robot.mass_matrix(q) @ ddq_r + robot.gravity(q) + 0.7 * (FV * dq + FC * np.sign(dq))
                    + EXPERIMENT_KQ * (q_r - q) + EXPERIMENT_KD * (dq_r - dq))
        np.testing.assert_allclose(tau, expected, rtol=0, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(law.feedback_torque(q, fb), fb, rtol=0, atol=0)


def test_experiment_law_without_gains_and_compensation_is_feedforward(robot):
    law = ExperimentLaw(robot, np.zeros(7), np.zeros(7), viscous_friction=FV, coulomb_friction=FC,
                        friction_compensation=0.0)
    for q, dq, q_r, dq_r, f1, f2, sd, sdd in _law_states(3, 30):
        ddq_r = f1 * sdd + f2 * sd * sd
        tau, _ = law.torque(q, dq, q_r, dq_r, ddq_r)
        np.testing.assert_allclose(tau, robot.mass_matrix(q) @ ddq_r + robot.gravity(q), rtol=0, atol=contract.FORMULA_TOL)


def test_opvc_prediction_equals_the_command_on_the_reference(robot):
    """c_k = Ĝ + B̂ dv_k + τ_c with a_k = Γ1 s̈ + Γ2 ṡ² (Γ2 with Coriolis, eq. 21): at q = f(s),
    q̇ = f' ṡ the prediction a_0 + c_0 is the law's command, for (18) and (37)."""
    for law in _laws(robot):
        for q, _, q_r, dq_r, f1, f2, sd, sdd in _law_states(4, 40):
            dq = f1 * sd
            fb = law.feedback(q, dq, q_r, dq_r)
            ddq_r = f1 * sdd + f2 * sd * sd
            tau = law.torque_from_feedback(q, dq, ddq_r, fb)
            gamma1 = robot.mass_matrix(q) @ f1
            gamma2 = robot.mass_matrix(q) @ f2 + robot.coriolis(q, f1)
            dv_k, tau_c = law.opvc_terms(q, dq, fb, include_friction=True)
            pred = gamma1 * sdd + gamma2 * sd * sd + robot.gravity(q) + robot.mass_matrix(q) @ dv_k + tau_c
            np.testing.assert_allclose(pred, tau, rtol=0, atol=contract.FORMULA_TOL)
    # (18) keeps the paper's B̂_k Δv form
    ct = ComputedTorque(robot)
    dv = np.arange(7.0)
    dv_k, tau_c = ct.opvc_terms(Q0, np.zeros(7), dv)
    np.testing.assert_array_equal(dv_k, dv)
    np.testing.assert_array_equal(tau_c, np.zeros(7))


def test_computed_torque_interface_matches_its_old_form(robot):
    ct = ComputedTorque(robot)
    for q, dq, q_r, dq_r, f1, f2, sd, sdd in _law_states(5, 20):
        dv = ct.delta_v(q, dq, q_r, dq_r)
        np.testing.assert_array_equal(ct.feedback(q, dq, q_r, dq_r), dv)
        ddq_r = f1 * sdd + f2 * sd * sd
        np.testing.assert_array_equal(ct.torque_from_feedback(q, dq, ddq_r, dv),
                                      ct.torque_from_dv(q, dq, ddq_r, dv))
        np.testing.assert_allclose(ct.feedback_torque(q, dv), robot.mass_matrix(q) @ dv, rtol=0, atol=contract.FORMULA_TOL)


def test_full_friction_compensation_cancels_the_plant_friction(robot):
    """(37) with c = 1 on a plant with friction (exact measurement) runs the same trajectory as
    c = 0 on the frictionless plant (to rounding); with c = 0 the friction shows."""
    def run(plant, law, steps=800):
        plant.reset(Q0)
        for k in range(steps):
            t = k * DT
            q_r = Q0 + 0.2 * np.sin(t)
            dq_r = np.full(7, 0.2 * np.cos(t))
            tau, _ = law.torque(plant.q, plant.dq, q_r, dq_r, np.full(7, -0.2 * np.sin(t)))
            plant.step(tau)
        return plant.q

    big = np.full(7, 1e3)  # no clipping: the command differs by F̂, a clip would differ too
    fric = PandaPlant(mass_scale=1.0, viscous_friction=FV, coulomb_friction=FC, tau_max=big)
    # D_q of joint 7 at 5, not (37)'s 15: see test_paper_wrist_damping_is_unstable_without_armature
    kd = EXPERIMENT_KD.copy()
    kd[6] = 5.0
    comp = ExperimentLaw(robot, kd=kd, viscous_friction=FV, coulomb_friction=FC, friction_compensation=1.0)
    none = ExperimentLaw(robot, kd=kd, viscous_friction=FV, coulomb_friction=FC, friction_compensation=0.0)
    q_comp = run(fric, comp)
    q_free = run(PandaPlant(mass_scale=1.0, tau_max=big), none)
    q_raw = run(fric, none)
    np.testing.assert_allclose(q_comp, q_free, rtol=0, atol=contract.FORMULA_TOL)
    assert np.abs(q_raw - q_free).max() > 1e-4


@pytest.mark.parametrize("kw, msg", [
    ({"law": "pid"}, r"^unknown controller law 'pid'; choose one of computed_torque, experiment"),
    ({"law": "computed_torque", "kq": [1] * 7}, r"^kq/kd are the gains of law = \"experiment\""),
    ({"law": "experiment", "kq": [1] * 6}, r"^kq must be a list of 7 numbers"),
    ({"law": "experiment", "kd": [-1] + [1] * 6}, r"^kd must be 7 finite numbers >= 0"),
    ({"law": "experiment", "friction_compensation": -0.5}, r"^friction_compensation must be a number >= 0"),
    ({"law": "experiment", "coulomb_friction": [1] * 3}, r"^coulomb_friction must be a list of 7"),
])
def test_bad_law_parameters(robot, kw, msg):
    with pytest.raises(ScenarioError, match=msg):
        make_control_law(robot, **kw)


def test_make_control_law(robot):
    assert isinstance(make_control_law(robot), ComputedTorque)
    law = make_control_law(robot, "experiment", kq=np.ones(7))
    assert isinstance(law, ExperimentLaw) and law.law == "experiment"
    np.testing.assert_array_equal(law.kq, np.ones(7))
    np.testing.assert_array_equal(law.kd, EXPERIMENT_KD)


def test_law_torque_checks_inputs(robot):
    law = ExperimentLaw(robot)
    with pytest.raises(InputShapeError, match=r"^dq must have shape \(7,\)"):
        law.torque(Q0, np.zeros(6), Q0, np.zeros(7), np.zeros(7))
    with pytest.raises(InputShapeError, match=r"^q_r must be finite"):
        law.torque(Q0, np.zeros(7), np.full(7, np.nan), np.zeros(7), np.zeros(7))
