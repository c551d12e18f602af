"""DART plant (runtime/simulation/plant.py) against the pinocchio model: real DART, real pinocchio."""

from __future__ import annotations

import numpy as np
import pytest

from opvc_codegen.errors import InputShapeError, OpvcError, ScenarioError, SimulationError
from opvc_codegen.model import load_panda
from opvc_codegen.robot_description import FINGER_JOINTS, TORQUE_LIMIT_SETS
from opvc_runtime.simulation.plant import ARM_JOINTS, PandaPlant
import contract

pytestmark = pytest.mark.dart

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])
PAYLOAD_COM = np.array([0.01, -0.02, 0.05])


@pytest.fixture(scope="module")
def nominal_plant() -> PandaPlant:
    return PandaPlant(mass_scale=1.0)


@pytest.fixture(scope="module")
def true_plant() -> PandaPlant:
    return PandaPlant()  # mass_scale 1.1, the paper's Sec. IV robot


@pytest.fixture(scope="module")
def nominal_robot():
    return load_panda()


def random_states(n: int, seed: int = 0, scale: float = 2.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-scale, scale, (3, 7))


def max_id_error(plant: PandaPlant, robot, n: int = 200, seed: int = 0) -> float:
    return max(
        float(np.abs(plant.inverse_dynamics(q, dq, a) - robot.rnea(q, dq, a)).max())
        for q, dq, a in random_states(n, seed)
    )


# --------------------------------------------------------------------------- dynamics agreement
def test_inverse_dynamics_matches_pinocchio_equal_parameters(nominal_plant, nominal_robot):
    assert max_id_error(nominal_plant, nominal_robot) < 1e-9


def test_mass_matrix_matches_pinocchio(nominal_plant, nominal_robot):
    for q, _, _ in random_states(20, seed=3):
        np.testing.assert_allclose(
            nominal_plant.mass_matrix(q), nominal_robot.mass_matrix(q), rtol=0, atol=contract.FORMULA_TOL
        )


def test_scaled_plant_is_exactly_scaled_nominal(true_plant, nominal_robot):
    assert true_plant.mass_scale == 1.1
    for q, dq, a in random_states(200, seed=1):
        np.testing.assert_allclose(
            true_plant.inverse_dynamics(q, dq, a), 1.1 * nominal_robot.rnea(q, dq, a), rtol=0, atol=contract.FORMULA_TOL
        )


def test_scaled_plant_matches_scaled_pinocchio(true_plant):
    assert max_id_error(true_plant, load_panda(mass_scale=1.1), seed=2) < 1e-9


@pytest.mark.parametrize(
    "mass_scale, payload_kg, com", [(1.0, 1.0, None), (1.1, 2.5, PAYLOAD_COM), (1.3, 0.7, -PAYLOAD_COM)]
)
def test_payload_matches_pinocchio(mass_scale, payload_kg, com):
    plant = PandaPlant(mass_scale=mass_scale, payload_kg=payload_kg, payload_com=com)
    robot = load_panda(mass_scale=mass_scale, payload_kg=payload_kg, payload_com=com)
    assert max_id_error(plant, robot, n=100, seed=4) < 1e-9
    # and the payload really changes the dynamics
    assert max_id_error(plant, load_panda(mass_scale=mass_scale), n=10, seed=4) > 1e-3


def test_total_mass_includes_hand_and_scale(true_plant, nominal_robot):
    nominal_mass = sum(Y.mass for Y in nominal_robot.model.inertias)
    assert true_plant.skeleton.getMass() == pytest.approx(1.1 * nominal_mass, abs=contract.FORMULA_TOL)
    hand = true_plant.skeleton.getBodyNode("panda_hand").getMass()
    assert hand == pytest.approx(1.1 * 0.73, abs=contract.FORMULA_TOL)


def test_tip_position_matches_pinocchio(nominal_plant, nominal_robot):
    for q, _, _ in random_states(20, seed=5):
        nominal_plant.reset(q)
        np.testing.assert_allclose(
            nominal_plant.tip_position(), nominal_robot.tip_pose(q)[0], rtol=0, atol=contract.FORMULA_TOL
        )


# --------------------------------------------------------------------------- structure
def test_seven_dof_fixed_base_fingers_welded_no_damping(true_plant):
    skel = true_plant.skeleton
    assert skel.getNumDofs() == 7 == true_plant.ndof
    assert tuple(skel.getDof(i).getName() for i in range(7)) == ARM_JOINTS
    assert skel.getRootJoint().getType() == "WeldJoint"
    for name in FINGER_JOINTS:
        assert skel.getJoint(name).getType() == "WeldJoint"
    for i in range(skel.getNumJoints()):
        joint = skel.getJoint(i)
        for k in range(joint.getNumDofs()):
            assert joint.getDampingCoefficient(k) == 0.0
            assert joint.getSpringStiffness(k) == 0.0
            assert joint.getCoulombFriction(k) == 0.0
    assert skel.getNumShapeNodes() == 0  # no geometry -> no collision work


def test_gravity_compensation_holds_still(true_plant):
    g = load_panda(mass_scale=1.1).gravity(Q0)
    true_plant.reset(Q0)
    base = true_plant.skeleton.getBodyNode(0).getWorldTransform().translation()
    for _ in range(1000):
        assert not true_plant.step(g)
    assert np.abs(true_plant.q - Q0).max() < 1e-6
    assert np.abs(true_plant.dq).max() < 1e-6
    assert true_plant.time == pytest.approx(1.0, abs=contract.FORMULA_TOL)
    np.testing.assert_array_equal(
        true_plant.skeleton.getBodyNode(0).getWorldTransform().translation(), base
    )


def test_zero_torque_falls(true_plant):
    """Sanity for the hold test: without the gravity torque the arm does move."""
    true_plant.reset(Q0)
    for _ in range(100):
        true_plant.step(np.zeros(7))
    assert np.abs(true_plant.q - Q0).max() > 1e-3


@pytest.mark.parametrize("plant_fixture", ["nominal_plant", "true_plant"])
def test_forward_consistency_semi_implicit_euler(plant_fixture, request):
    """τ = ID(q, q̇, a) gives (q̇⁺ − q̇)/dt = a and q⁺ = q + dt q̇⁺ (no damping, no clipping)."""
    plant: PandaPlant = request.getfixturevalue(plant_fixture)
    rng = np.random.default_rng(6)
    checked = 0
    while checked < 30:
        q = rng.uniform(-2, 2, 7)
        dq = rng.uniform(-1.5, 1.5, 7)
        a = rng.uniform(-3, 3, 7)
        tau = plant.inverse_dynamics(q, dq, a)
        if np.any(np.abs(tau) > plant.tau_max):
            continue
        plant.reset(q, dq)
        assert plant.step(tau) is False
        np.testing.assert_allclose((plant.dq - dq) / plant.dt, a, rtol=0, atol=1e-7)
        np.testing.assert_allclose(plant.q, q + plant.dt * plant.dq, rtol=0, atol=contract.FORMULA_TOL)
        checked += 1
    assert plant.saturated_steps == 0


# --------------------------------------------------------------------------- actuator limits
def test_torque_clipping_and_saturation_counter():
    plant = PandaPlant()
    tau_max = TORQUE_LIMIT_SETS["cylindrical"]
    np.testing.assert_array_equal(plant.tau_max, tau_max)
    plant.reset(Q0)
    cmd = np.array([100.0, -60.0, 10.0, 0.0, -12.5, 5.0, 1e6])
    assert plant.step(cmd) is True
    np.testing.assert_array_equal(plant.tau_applied, np.clip(cmd, -tau_max, tau_max))
    assert plant.saturated_steps == 1
    q_clipped, dq_clipped = plant.q, plant.dq
    assert plant.step(np.zeros(7)) is False
    assert plant.step(tau_max) is False  # exactly at the limit is not saturation
    assert plant.step(-1.5 * tau_max) is True
    assert plant.saturated_steps == 2 and plant.steps == 4

    # the clipped step equals a step with the clipped torque
    plant.reset(Q0)
    assert plant.saturated_steps == 0 and plant.time == 0.0
    plant.step(np.clip(cmd, -tau_max, tau_max))
    np.testing.assert_array_equal(plant.q, q_clipped)
    np.testing.assert_array_equal(plant.dq, dq_clipped)


def test_custom_torque_limits():
    plant = PandaPlant(tau_max=np.full(7, 5.0))
    plant.reset(Q0)
    assert plant.step(np.full(7, 6.0))
    np.testing.assert_array_equal(plant.tau_applied, np.full(7, 5.0))


# --------------------------------------------------------------------------- errors
def test_state_accessors_are_copies(nominal_plant):
    nominal_plant.reset(Q0, np.ones(7))
    q = nominal_plant.q
    q[:] = 99.0
    np.testing.assert_array_equal(nominal_plant.q, Q0)
    assert nominal_plant.q.shape == (7,) and nominal_plant.dq.shape == (7,)


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((7, 1)), np.zeros(8), 0.0, "abc"])
def test_step_wrong_shape_raises(nominal_plant, bad):
    nominal_plant.reset(Q0)
    with pytest.raises(InputShapeError, match=r"shape \(7,\)"):
        nominal_plant.step(bad)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_step_non_finite_torque_raises(nominal_plant, bad):
    nominal_plant.reset(Q0)
    nominal_plant.step(np.zeros(7))
    tau = np.zeros(7)
    tau[3] = bad
    with pytest.raises(SimulationError, match=r"t = 0\.001 s"):
        nominal_plant.step(tau)


def test_reset_validates(nominal_plant):
    with pytest.raises(InputShapeError, match="q0"):
        nominal_plant.reset(np.zeros(6))
    with pytest.raises(InputShapeError, match="dq0"):
        nominal_plant.reset(Q0, np.zeros(3))
    bad = Q0.copy()
    bad[2] = np.nan
    with pytest.raises(SimulationError, match="non-finite"):
        nominal_plant.reset(bad)
    with pytest.raises(SimulationError, match="dq0"):
        nominal_plant.reset(Q0, np.full(7, np.inf))


def test_divergence_detected_after_step(nominal_plant):
    """A non-finite state (here injected into DART directly) is reported with the time; the
    plant's state stays the one before the failed step."""
    nominal_plant.reset(Q0)
    for _ in range(5):
        nominal_plant.step(np.zeros(7))
    before = nominal_plant.q
    bad = Q0.copy()
    bad[1] = np.nan
    nominal_plant.skeleton.setPositions(bad)
    with pytest.raises(SimulationError, match=r"diverged at t = 0\.006 s"):
        nominal_plant.step(np.zeros(7))
    assert np.array_equal(nominal_plant.q, before) and nominal_plant.steps == 6
    nominal_plant.reset(Q0)  # recoverable
    nominal_plant.step(np.zeros(7))


def test_inverse_dynamics_validates(nominal_plant):
    with pytest.raises(InputShapeError, match="ddq"):
        nominal_plant.inverse_dynamics(Q0, Q0, np.zeros(5))
    with pytest.raises(InputShapeError, match="dq must be finite"):
        nominal_plant.inverse_dynamics(Q0, np.full(7, np.nan), Q0)


def test_inverse_dynamics_does_not_disturb_state(nominal_plant):
    nominal_plant.reset(Q0, 0.1 * np.ones(7))
    nominal_plant.inverse_dynamics(np.ones(7), np.ones(7), np.ones(7))
    np.testing.assert_array_equal(nominal_plant.skeleton.getPositions(), Q0)
    np.testing.assert_array_equal(nominal_plant.skeleton.getVelocities(), 0.1 * np.ones(7))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mass_scale": 0.0},
        {"mass_scale": float("nan")},
        {"payload_kg": -1.0},
        {"dt": 0.0},
        {"tau_max": np.ones(6)},
        {"tau_max": np.zeros(7)},
        {"payload_kg": 1.0, "payload_com": np.zeros(2)},
    ],
)
def test_bad_constructor_arguments(kwargs):
    with pytest.raises(OpvcError):
        PandaPlant(**kwargs)


def test_errors_are_value_errors():
    assert issubclass(SimulationError, ValueError) and issubclass(InputShapeError, ValueError)
    assert issubclass(ScenarioError, OpvcError)
