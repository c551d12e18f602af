"""CasADi kinematics vs pinocchio, and the IK joint path (tracking, limits, f', f'', dynamics)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen import ik
from opvc_codegen import path as P
from opvc_codegen.errors import InputShapeError, JointLimitError, UnreachablePathError
from opvc_codegen.kinematics import robot_tip_kinematics, rotation_angle, tip_kinematics
from opvc_codegen.model import load_panda
import contract

MARGIN = 0.05


@pytest.fixture(scope="module")
def robot():
    return load_panda()


def _pose_errors(robot, path, q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip errors by pinocchio's own FK (independent of the CasADi FK used inside the IK), at
    every sample; p(s) and the angles evaluated batched."""
    p, R = np.empty((s.size, 3)), np.empty((s.size, 3, 3))
    for k in range(s.size):
        p[k], R[k] = robot.tip_pose(q[k])
    ep = np.linalg.norm(p - path.p(np.asarray(s, float)), axis=1)
    eo = rotation_angle(path.R0, R)
    return ep, eo


# ---------------------------------------------------------------------------------------------
# Kinematics


def test_fk_and_jacobian_match_pinocchio(robot):
    kin = robot_tip_kinematics(robot)
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(robot.limits.q_min, robot.limits.q_max)
        p, R = kin.fk(q)
        p_ref, R_ref = robot.tip_pose(q)
        np.testing.assert_allclose(np.asarray(p).ravel(), p_ref, atol=contract.FORMULA_TOL, rtol=0)
        np.testing.assert_allclose(np.asarray(R), R_ref, atol=contract.FORMULA_TOL, rtol=0)
        pin.computeJointJacobians(robot.model, robot.data, q)
        pin.updateFramePlacements(robot.model, robot.data)
        J_ref = pin.getFrameJacobian(robot.model, robot.data, robot.tip_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(np.asarray(kin.jac(q)), J_ref, atol=contract.FORMULA_TOL, rtol=0)


def test_fk_general_joint_types():
    """RX, RY, RevoluteUnaligned, PZ, PrismaticUnaligned joints with rotated placements."""
    model = pin.Model()
    rng = np.random.default_rng(3)
    joints = [pin.JointModelRX(), pin.JointModelRY(),
              pin.JointModelRevoluteUnaligned(np.array([1.0, 2.0, -0.5]) / np.sqrt(5.25)),
              pin.JointModelPZ(), pin.JointModelPrismaticUnaligned(np.array([0.6, 0.0, 0.8])),
              pin.JointModelRZ()]
    parent = 0
    for i, jm in enumerate(joints):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.2)
        parent = model.addJoint(parent, jm, placement, f"j{i}")
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
    tip = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.1)
    fid = model.addFrame(pin.Frame("tip", parent, 0, tip, pin.FrameType.OP_FRAME))
    data = model.createData()
    kin = tip_kinematics(model, fid)
    for _ in range(50):
        q = rng.uniform(-2, 2, model.nq)
        pin.framesForwardKinematics(model, data, q)
        p, R = kin.fk(q)
        np.testing.assert_allclose(np.asarray(p).ravel(), data.oMf[fid].translation, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(np.asarray(R), data.oMf[fid].rotation, atol=contract.FORMULA_TOL)
        pin.computeJointJacobians(model, data, q)
        J_ref = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(np.asarray(kin.jac(q)), J_ref, atol=contract.FORMULA_TOL)


def test_fk_rejects_unsupported_joint():
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    fid = model.addFrame(pin.Frame("tip", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(InputShapeError, match="nq=4"):
        tip_kinematics(model, fid)


# ---------------------------------------------------------------------------------------------
# IK on three paths

PATHS = {
    "cylinder": lambda: P.builtin_path("cylinder"),
    "zigzag": lambda: P.builtin_path("zigzag"),
    # A vertical circle in the x-z plane, in front of the robot.
    "vcircle": lambda: P.parametric("0.5 + 0.15*cos(2*pi*s)", "0", "0.4 + 0.15*sin(2*pi*s)",
                                    name="vcircle"),
}


@pytest.fixture(scope="module")
def solved(robot, cylinder_offline, zigzag_offline):
    """(path, ik.solve_ik(robot, path, n_points=2001, limit_margin=MARGIN)) per path; the
    cylinder's and the zig-zag's are those of the session's offline results (conftest.py), whose
    pipeline makes exactly this call (default IkSettings, margin 0.05, 2001 nodes)."""
    out = {}
    for name, make in PATHS.items():
        off = {"cylinder": cylinder_offline, "zigzag": zigzag_offline}.get(name)
        if off is not None and off.scenario.motion_weights is None and off.scenario.ik_points == 2001:
            assert MARGIN == 0.05  # solve_ik's default limit_margin, the pipeline's
            out[name] = (off.path, off.joint_path)
            continue
        path = make()
        jp = ik.solve_ik(robot, path, n_points=2001, limit_margin=MARGIN)
        out[name] = (path, jp)
    return out


@pytest.mark.parametrize("name", list(PATHS))
def test_ik_tracks_path_at_and_between_nodes(robot, solved, name):
    path, jp = solved[name]
    assert jp.s.shape == (2001,) and jp.q.shape == (2001, 7)
    np.testing.assert_allclose(jp.s, np.linspace(0, 1, 2001), atol=0)
    ep, eo = _pose_errors(robot, path, jp.q, jp.s)
    assert ep.max() <= 1e-6 and eo.max() <= 1e-6
    fine = np.linspace(0, 1, 4 * 2000 + 1)
    q, _, _ = jp.eval(fine)
    ep, eo = _pose_errors(robot, path, q, fine)
    assert ep.max() <= 1e-6 and eo.max() <= 1e-6


@pytest.mark.parametrize("name", list(PATHS))
def test_ik_respects_joint_limits_with_margin(robot, solved, name):
    _, jp = solved[name]
    q, _, _ = jp.eval(np.linspace(0, 1, 8001))
    assert np.all(q >= robot.limits.q_min + MARGIN / 2)
    assert np.all(q <= robot.limits.q_max - MARGIN / 2)
    # The start configuration honours the full margin.
    assert np.all(jp.q[0] >= robot.limits.q_min + MARGIN - 1e-9)
    assert np.all(jp.q[0] <= robot.limits.q_max - MARGIN + 1e-9)


def test_cylinder_keeps_joint_4_off_its_lower_limit(robot, solved):
    """Minimum-motion IK takes joint 4 below -3.0718 near s = 0.5; the optimised posture must not."""
    _, jp = solved["cylinder"]
    q4 = jp.eval(np.linspace(0, 1, 8001))[0][:, 3]
    assert q4.min() - robot.limits.q_min[3] >= MARGIN / 2
    # ... and that is the posture optimisation's doing: the plain pseudo-inverse (step 2 of the
    # module docstring) from the same start crosses the limit near s = 0.5.
    path = P.builtin_path("cylinder")
    settings = ik.IkSettings()
    kin = ik.robot_tip_kinematics(robot)
    s_c = np.linspace(0.0, 1.0, 201)
    free = np.full(7, np.inf)
    plain = ik.ik_functions(kin, path, settings, 1.0 / 200, k_n=0.0)
    Q0 = ik.integrate_path(plain, path, s_c, jp.q[0], None, -free, free, robot.limits.q_min,
                       robot.limits.q_max, settings, None)
    k = int(np.argmin(Q0[:, 3]))
    assert Q0[k, 3] < robot.limits.q_min[3]
    assert 0.45 < s_c[k] < 0.55
    # The optimised posture departs from the minimum-motion one only where it must: far from
    # s = 0.5 (before the elbow has to make room) the two agree closely.
    q_opt = jp.eval(s_c[:10])[0]
    assert np.abs(q_opt - Q0[:10]).max() < 0.2


@pytest.mark.parametrize("name", list(PATHS))
def test_ik_derivatives_match_finite_differences(solved, name):
    _, jp = solved[name]
    # Nodes and mid-points, away from the clamped ends.
    s = np.concatenate([jp.s[5:-5:37], 0.5 * (jp.s[5:-6:41] + jp.s[6:-5:41])])
    h = 1e-5
    f_p, d_p, _ = jp.eval(s + h)
    f_m, d_m, _ = jp.eval(s - h)
    _, d, dd = jp.eval(s)
    scale1, scale2 = np.abs(jp.dq).max(), np.abs(jp.ddq).max()
    assert np.abs((f_p - f_m) / (2 * h) - d).max() <= 1e-5 * scale1
    assert np.abs((d_p - d_m) / (2 * h) - dd).max() <= 1e-5 * scale2


@pytest.mark.parametrize("name", list(PATHS))
def test_ik_node_derivatives_are_the_ode_solution(solved, name):
    """f' at the nodes equals the slope of the integrated q (not just of the interpolant)."""
    _, jp = solved[name]
    ds = jp.s[1] - jp.s[0]
    # 4th-order central difference of the stored nodes q_k.
    fd = (-jp.q[4:] + 8 * jp.q[3:-1] - 8 * jp.q[1:-3] + jp.q[:-4]) / (12 * ds)
    assert np.abs(fd - jp.dq[2:-2]).max() <= 1e-4 * np.abs(jp.dq).max()
    fd2 = (-jp.dq[4:] + 8 * jp.dq[3:-1] - 8 * jp.dq[1:-3] + jp.dq[:-4]) / (12 * ds)
    assert np.abs(fd2 - jp.ddq[2:-2]).max() <= 1e-3 * np.abs(jp.ddq).max()


@pytest.mark.parametrize("name", ["cylinder", "zigzag"])
def test_dynamics_consistency_with_time_law(robot, solved, name):
    """τ from pinocchio on q(t) = f(s(t)) equals Γ1 s̈ + Γ2 ṡ² + G (eq. 21) with Γ from f', f''."""
    _, jp = solved[name]
    T = 3.0
    s_of_t = lambda t: 3 * (t / T) ** 2 - 2 * (t / T) ** 3  # noqa: E731  smoothstep
    sd_of_t = lambda t: 6 * t / T**2 - 6 * t**2 / T**3  # noqa: E731
    sdd_of_t = lambda t: 6 / T**2 - 12 * t / T**3  # noqa: E731
    dt = 1e-4
    errs = []
    for t in np.linspace(0.2, 2.8, 27):
        # 5-point stencils in time on q(t) = f(s(t)).
        qs = [jp.eval(s_of_t(t + k * dt))[0] for k in (-2, -1, 0, 1, 2)]
        qd = (qs[0] - 8 * qs[1] + 8 * qs[3] - qs[4]) / (12 * dt)
        qdd = (-qs[0] + 16 * qs[1] - 30 * qs[2] + 16 * qs[3] - qs[4]) / (12 * dt**2)
        tau_fd = pin.rnea(robot.model, robot.data, qs[2], qd, qdd)
        f, df, ddf = jp.eval(s_of_t(t))
        B = robot.mass_matrix(f)
        G = robot.gravity(f)
        C = pin.rnea(robot.model, robot.data, f, df, np.zeros(7)) - G  # C(f, f'), quadratic
        gamma1 = B @ df
        gamma2 = B @ ddf + C
        tau = gamma1 * sdd_of_t(t) + gamma2 * sd_of_t(t) ** 2 + G
        dyn = tau - G
        errs.append(np.linalg.norm(tau_fd - tau) / max(np.linalg.norm(dyn), 1.0))
    assert max(errs) <= 1e-5


def test_ik_is_deterministic(robot, solved):
    """A fresh solve equals the session's (``solved``: the zig-zag's offline result) bit for bit."""
    path, jp = solved["zigzag"]
    again = ik.solve_ik(robot, path, n_points=jp.q.shape[0], limit_margin=MARGIN)
    for f in ("q", "dq", "ddq"):
        assert np.array_equal(getattr(again, f), getattr(jp, f)), f


def test_ik_converges_with_the_grid(robot, solved):
    """The nodes sample one ODE solution: a coarser grid gives the same f at shared s."""
    _, fine = solved["cylinder"]
    coarse = ik.solve_ik(robot, P.builtin_path("cylinder"), n_points=1001)
    np.testing.assert_allclose(coarse.q, fine.q[::2], atol=1e-8)


def test_ik_on_waypoint_path(robot):
    pts = np.array([[0.45, -0.15, 0.30], [0.55, 0.0, 0.35], [0.45, 0.15, 0.40], [0.40, 0.0, 0.30]])
    path = P.waypoints(pts)
    jp = ik.solve_ik(robot, path, n_points=801)
    fine = np.linspace(0, 1, 3201)
    ep, eo = _pose_errors(robot, path, jp.eval(fine)[0], fine)
    assert ep.max() <= 1e-6 and eo.max() <= 1e-6


# ---------------------------------------------------------------------------------------------
# Failures


def test_unreachable_far_path(robot):
    far = P.parametric("1.5", "0.1*sin(2*pi*s)", "0.3")
    with pytest.raises(UnreachablePathError, match=r"unreachable at s=0\.000.*closer to the base"):
        ik.solve_ik(robot, far)


def test_unreachable_path_that_leaves_the_workspace(robot):
    out = P.parametric("0.5 + 0.4*s", "0", "0.3")  # reaches x = 0.9 m at s = 1
    with pytest.raises(UnreachablePathError) as info:
        ik.solve_ik(robot, out)
    assert not isinstance(info.value, JointLimitError)
    msg = str(info.value)
    s_fail = float(msg.split("s=")[1][:5])
    assert 0.5 < s_fail < 1.0  # fails where the arm stretches, not at the start
    assert "closer to the base" in msg


def test_joint_limit_with_narrowed_limit(robot):
    lim = dataclasses.replace(robot.limits, q_min=robot.limits.q_min.copy(),
                              q_max=robot.limits.q_max.copy())
    lim.q_min[0], lim.q_max[0] = -0.3, 0.3
    narrow = dataclasses.replace(robot, limits=lim)
    msg = r"joint 1 reaches its lower limit -0\.3 rad at s=0\.\d{3}"
    with pytest.raises(JointLimitError, match=msg):
        ik.solve_ik(narrow, P.builtin_path("cylinder"))


def test_joint_limit_at_the_start(robot):
    lim = dataclasses.replace(robot.limits, q_min=robot.limits.q_min.copy(),
                              q_max=robot.limits.q_max.copy())
    lim.q_min[3], lim.q_max[3] = -1.0, -0.1  # the cylinder's start needs q4 ≈ -1.6
    narrow = dataclasses.replace(robot, limits=lim)
    with pytest.raises(JointLimitError, match=r"s=0\.000.*joint 4 beyond its lower limit -1 rad"):
        ik.solve_ik(narrow, P.builtin_path("cylinder"))


def test_joint_limit_on_an_arc_behind_the_robot(robot):
    """Sweeping the tip 230° around the base forces a joint past its limit."""
    arc = P.parametric("0.5*cos(4*s)", "0.5*sin(4*s)", "0.3", name="arc")
    msg = r"joint \d reaches its (lower|upper) limit .* at s=0\.\d{3}"
    with pytest.raises(JointLimitError, match=msg):
        ik.solve_ik(robot, arc)


def test_nan_path_and_bad_arguments(robot):
    s = ca.SX.sym("s")
    bad = P.CartesianPath("nanpath", s, ca.vertcat(0.5, ca.sqrt(s - 0.5), 0.3))
    with pytest.raises(InputShapeError, match=r"not finite .* at s=0\.000"):
        ik.solve_ik(robot, bad)
    cyl = P.builtin_path("cylinder")
    with pytest.raises(InputShapeError, match="n_points"):
        ik.solve_ik(robot, cyl, n_points=2)
    with pytest.raises(InputShapeError, match="limit_margin"):
        ik.solve_ik(robot, cyl, limit_margin=float("nan"))
