"""Computed-torque controller (18) in closed loop with the DART plant: real pinocchio, real DART."""

from __future__ import annotations

import numpy as np
import pytest

from opvc_codegen.errors import InputShapeError, ScenarioError
from opvc_codegen.model import load_panda
from opvc_runtime.control.controller import ComputedTorque
from opvc_runtime.simulation.plant import PandaPlant
import contract

pytestmark = pytest.mark.dart

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])
AMPLITUDE = 0.2


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def controller(robot):
    return ComputedTorque(robot)


def reference(t: float):
    """q_r(t) = q0 + 0.2 sin(t) per joint and its derivatives."""
    s, c = np.sin(t), np.cos(t)
    return Q0 + AMPLITUDE * s, np.full(7, AMPLITUDE * c), np.full(7, -AMPLITUDE * s)


def closed_loop(controller, plant, q_start, dq_start, steps):
    """Run (18) on the plant; return the max-abs joint error after every step (vs q_r(t_k+1))."""
    plant.reset(q_start, dq_start)
    errors = np.empty(steps)
    for k in range(steps):
        q_r, dq_r, ddq_r = reference(plant.time)
        tau, dv = controller.torque(plant.q, plant.dq, q_r, dq_r, ddq_r)
        plant.step(tau)
        errors[k] = np.abs(reference(plant.time)[0] - plant.q).max()
    return errors


def test_gains_match_paper(controller):
    w0 = 40 * np.pi
    assert controller.omega0 == pytest.approx(w0)
    np.testing.assert_allclose(controller.K_q, w0**2 * np.eye(7))
    np.testing.assert_allclose(controller.D_q, 2 * w0 * np.eye(7))


def test_torque_is_eq18_and_dv_is_feedback(controller, robot):
    rng = np.random.default_rng(0)
    for _ in range(50):
        q, dq, q_r, dq_r, ddq_r = rng.uniform(-1.5, 1.5, (5, 7))
        tau, dv = controller.torque(q, dq, q_r, dq_r, ddq_r)
        expected_dv = controller.K_q @ (q_r - q) + controller.D_q @ (dq_r - dq)
        np.testing.assert_allclose(dv, expected_dv, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
        expected_tau = (
            robot.mass_matrix(q) @ (ddq_r + expected_dv) + robot.coriolis(q, dq) + robot.gravity(q)
        )
        np.testing.assert_allclose(tau, expected_tau, rtol=contract.FORMULA_TOL, atol=1e-8)


def test_on_reference_dv_is_zero_and_tau_is_feedforward(controller, robot):
    q_r, dq_r, ddq_r = reference(0.3)
    tau, dv = controller.torque(q_r, dq_r, q_r, dq_r, ddq_r)
    np.testing.assert_array_equal(dv, np.zeros(7))
    np.testing.assert_allclose(tau, robot.rnea(q_r, dq_r, ddq_r), atol=contract.FORMULA_TOL)


def test_outputs_are_fresh_arrays(controller):
    tau1, dv1 = controller.torque(Q0, np.zeros(7), Q0 + 0.1, np.zeros(7), np.zeros(7))
    keep_tau, keep_dv = tau1.copy(), dv1.copy()
    controller.torque(Q0, np.ones(7), Q0 - 0.3, np.zeros(7), np.ones(7))
    np.testing.assert_array_equal(tau1, keep_tau)
    np.testing.assert_array_equal(dv1, keep_dv)


def test_custom_omega(robot):
    ctl = ComputedTorque(robot, omega0=10.0)
    _, dv = ctl.torque(Q0, np.zeros(7), Q0 + 0.01, np.full(7, 0.1), np.zeros(7))
    np.testing.assert_allclose(dv, np.full(7, 100 * 0.01 + 20 * 0.1))


def test_tracking_nominal_plant(controller):
    """Exact model: after the transient the error is at the discretisation level (< 1e-4 rad)."""
    plant = PandaPlant(mass_scale=1.0)
    errors = closed_loop(controller, plant, Q0 + 1e-3, np.full(7, AMPLITUDE), 2000)
    assert errors[:20].max() > 5e-4  # there is a transient
    assert errors[500:].max() < 1e-4
    assert plant.saturated_steps == 0


def test_tracking_true_plant_with_mass_mismatch(controller):
    """10 % heavier robot: the feedback keeps the error small (< 1e-2 rad)."""
    plant = PandaPlant(mass_scale=1.1)
    errors = closed_loop(controller, plant, Q0, np.full(7, AMPLITUDE), 3000)
    assert errors.max() < 1e-2
    assert errors[500:].max() > 1e-6  # the mismatch is visible
    assert plant.saturated_steps == 0


@pytest.mark.parametrize("which", range(5))
def test_wrong_shape_names_argument(controller, which):
    names = ["q", "dq", "q_r", "dq_r", "ddq_r"]
    args = [np.zeros(7) for _ in range(5)]
    args[which] = np.zeros(6)
    with pytest.raises(InputShapeError, match=rf"^{names[which]} must have shape \(7,\)"):
        controller.torque(*args)


@pytest.mark.parametrize("which", range(5))
def test_non_finite_names_argument(controller, which):
    names = ["q", "dq", "q_r", "dq_r", "ddq_r"]
    args = [np.zeros(7) for _ in range(5)]
    args[which] = np.zeros(7)
    args[which][2] = np.nan if which % 2 else np.inf
    with pytest.raises(InputShapeError, match=rf"^{names[which]} must be finite"):
        controller.torque(*args)


def test_non_numeric_input(controller):
    with pytest.raises(InputShapeError, match="q must be a numeric array"):
        controller.torque("x", np.zeros(7), np.zeros(7), np.zeros(7), np.zeros(7))


@pytest.mark.parametrize("omega0", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_omega(robot, omega0):
    with pytest.raises(ScenarioError, match="omega0"):
        ComputedTorque(robot, omega0=omega0)


def test_split_form_equals_torque():
    """delta_v + torque_from_dv (the 1 kHz loop's form) agrees with torque() (FORMULA_TOL)."""
    ctrl = ComputedTorque(load_panda())
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, dq, q_r, dq_r, ddq_r = (rng.uniform(-1, 1, 7) for _ in range(5))
        tau, dv = ctrl.torque(q, dq, q_r, dq_r, ddq_r)
        dv2 = ctrl.delta_v(q, dq, q_r, dq_r)
        np.testing.assert_allclose(dv, dv2, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(tau, ctrl.torque_from_dv(q, dq, ddq_r, dv2), rtol=contract.FORMULA_TOL,
                                   atol=contract.FORMULA_TOL)
