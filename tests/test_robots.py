"""Any serial arm (issue 11): the UR5 and the xArm7 of example-robot-data, a URDF by path, bad input.

For each new robot: load and limits, IK on a horizontal circle with the tool pointing down (the
built-in scenarios ``ur5_circle`` / ``xarm7_circle``), the TOPP against toppra on the same joint
path (< 0.1 %), a critical region on the circle with masses x1.1 at the scenario's torque limits,
DART vs pinocchio inverse dynamics (1e-9) and the CasADi RNEA vs pinocchio (1e-10).
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen import casadi_dynamics as cd
from opvc_codegen import ik, mvc, topp
from opvc_codegen import path as P
from opvc_codegen.errors import (
    ChainError,
    InputShapeError,
    MissingLimitError,
    RobotFileError,
    UnreachablePathError,
    UnsupportedJointError,
)
from opvc_codegen.kinematics import robot_tip_kinematics, tip_kinematics, tool_rotation
from opvc_codegen.model import load_panda, load_robot
from opvc_codegen.model_error import PERTURBED_BODIES
from opvc_codegen.robot_description import RobotSpec, describe_robot, urdf_path
from opvc_codegen.toppra_ref import toppra_T
import contract

# The circles and limits of the built-in scenarios (values reported in the issue-11 notes):
# two turns of a horizontal circle, tool z axis down; torque limits = URDF effort x factor.
CIRCLES = {
    "ur5": dict(centre=(0.4, 0.0, 0.2), radius=0.15, turns=2, torque_factor=0.2, acc=4.0),
    "xarm7": dict(centre=(0.4, 0.0, 0.2), radius=0.15, turns=2, torque_factor=0.55, acc=20.0),
}
N = {"ur5": 6, "xarm7": 7}


def circle(name: str) -> P.CartesianPath:
    c = CIRCLES[name]
    (cx, cy, cz), r, w = c["centre"], c["radius"], 2 * c["turns"]
    return P.parametric(f"{cx} + {r}*cos({w}*pi*s)", f"{cy} + {r}*sin({w}*pi*s)", f"{cz}",
                        name=f"{name}_circle")


def scenario_spec(name: str) -> RobotSpec:
    """The robot of the scenario: URDF torque limits x factor, the stated acceleration limits."""
    c = CIRCLES[name]
    effort = describe_robot(RobotSpec(name, acceleration_limits=(1.0,) * N[name])).tau_max
    return RobotSpec(name, torque_limits=tuple(np.round(c["torque_factor"] * effort, 3)),
                     acceleration_limits=(c["acc"],) * N[name])


@pytest.fixture(scope="module", params=["ur5", "xarm7"])
def arm(request):
    name = request.param
    robot = load_robot(scenario_spec(name))
    jp = ik.solve_ik(robot, circle(name), n_points=1001)
    return name, robot, jp


# --------------------------------------------------------------------------- loading and limits
@pytest.mark.parametrize("name, tip, effort, velocity", [
    ("ur5", "tool0", [150, 150, 150, 28, 28, 28], [3.15, 3.15, 3.15, 3.2, 3.2, 3.2]),
    ("xarm7", "link_eef", [50, 50, 30, 30, 30, 20, 20], [3.14] * 7),
])
def test_builtin_robot_limits_come_from_its_urdf(name, tip, effort, velocity):
    n = len(effort)
    robot = load_robot(RobotSpec(name, acceleration_limits=tuple(range(1, n + 1))))
    assert robot.n_joints == n == robot.model.nq and robot.tip_frame == tip
    assert robot.description.locked == ()
    np.testing.assert_array_equal(robot.limits.tau_max, effort)
    np.testing.assert_array_equal(robot.limits.dq_max, velocity)
    np.testing.assert_array_equal(robot.limits.ddq_max, np.arange(1, n + 1))
    np.testing.assert_array_equal(robot.limits.q_min, robot.model.lowerPositionLimit)
    # the perturbed bodies: the moving links (the tip links are massless frames)
    children = {"ur5": ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
                        "wrist_2_link", "wrist_3_link"),
                "xarm7": tuple(f"link{i}" for i in range(1, 8))}
    assert robot.description.bodies == children[name]
    # overrides replace the URDF's limits
    over = load_robot(RobotSpec(name, torque_limits=(9.0,) * n, velocity_limits=(1.5,) * n,
                                acceleration_limits=(2.0,) * n))
    np.testing.assert_array_equal(over.limits.tau_max, 9.0)
    np.testing.assert_array_equal(over.limits.dq_max, 1.5)


def test_panda_keeps_its_defaults_bit_for_bit():
    robot, old = load_robot("panda"), load_panda()
    np.testing.assert_array_equal(robot.limits.tau_max, [54, 54, 54, 54, 12, 12, 12])
    np.testing.assert_array_equal(robot.limits.dq_max, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_array_equal(robot.limits.ddq_max, [15, 7.5, 10, 12.5, 15, 20, 20])
    assert robot.description.locked == ("panda_finger_joint1", "panda_finger_joint2")
    assert robot.description.bodies == PERTURBED_BODIES
    assert ik.motion_weights(robot).tolist() == [1, 1, 1, 1, 1, 1, 3]
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, v, a = rng.uniform(-1, 1, (3, 7))
        assert np.array_equal(robot.rnea(q, v, a), old.rnea(q, v, a))
    z = load_robot(RobotSpec("panda", torque_limits="zigzag"))
    np.testing.assert_array_equal(z.limits.tau_max, load_panda("zigzag").limits.tau_max)


def test_tool_rpy_gives_R0():
    np.testing.assert_array_equal(tool_rotation([np.pi, 0, 0]), P.R0_DOWN)
    np.testing.assert_array_equal(tool_rotation(None), P.R0_DOWN)
    R = tool_rotation([np.pi, 0, np.pi / 2])
    np.testing.assert_allclose(R @ np.array([0, 0, 1.0]), [0, 0, -1], atol=contract.FORMULA_TOL)
    with pytest.raises(InputShapeError, match="tool_rpy must be 3"):
        tool_rotation([1.0, 2.0])


# --------------------------------------------------------------------------- IK, TOPP, critical region
def test_ik_follows_the_circle_within_the_limits(arm):
    name, robot, jp = arm
    ep, eo = ik.tracking_errors(robot, circle(name), jp, np.linspace(0, 1, 4001))
    assert ep.max() <= 1e-6 and eo.max() <= 1e-6
    margin = np.minimum(jp.q - robot.limits.q_min, robot.limits.q_max - jp.q).min()
    assert margin >= 0.3                       # rad: the elbow (UR5) / joint 4 (xArm7) is closest
    kin = robot_tip_kinematics(robot)
    J = np.moveaxis(np.asarray(kin.jac.map(jp.q.shape[0])(jp.q.T)).reshape(6, jp.q.shape[0], -1), 1, 0)
    assert np.linalg.svd(J, compute_uv=False)[:, -1].min() >= 0.1  # far from singular
    assert ik.manipulability(kin, jp.q).min() >= 5 * ik.IkSettings().manipulability_min


def test_topp_matches_toppra_and_the_circle_has_a_critical_region(arm):
    name, robot, jp = arm
    # the formulation on another arm, not the NLP solver: the in-process fatrop backend (a third of
    # IPOPT's time; tests/test_topp_codegen.py shows the backends agree to 1e-6)
    prof = topp.solve_topp(robot, jp, 1000, backend="fatrop")
    T_ref, _ = toppra_T(robot, jp, 4000)
    assert abs(prof.T - T_ref) <= 1e-3 * T_ref
    true = load_robot(scenario_spec(name), mass_scale=1.1)
    regions = mvc.infeasible_regions(prof, true, jp)
    # the nominal profile exceeds the x1.1 robot's torque limits mid-path (and near the ends)
    assert any(a < 0.5 < b for a, b in regions), regions
    prof_true = topp.solve_topp(true, jp, 1000, backend="fatrop")
    assert prof_true.T > 1.05 * prof.T


def test_ur5_singular_path_is_a_one_line_error():
    """A straight line that stretches the UR5 out to its reach: named s, no traceback noise."""
    robot = load_robot(scenario_spec("ur5"))
    line = P.parametric("0.3 + 0.6*s", "0.109", "0.3", name="stretch")
    with pytest.raises(UnreachablePathError, match=r"at s=0\.9\d\d: the arm is near a singularity "
                                                   r"\(manipulability") as exc:
        ik.solve_ik(robot, line, n_points=401)
    assert "\n" not in str(exc.value)


def test_ur5_branch_switch_is_named():
    """Through the wrist singularity (q5 = 0) det J changes sign: a branch switch, named by s."""
    robot = load_robot(scenario_spec("ur5"))
    kin = robot_tip_kinematics(robot)
    s = np.linspace(0, 1, 11)
    Q = np.tile(robot.description.q_home, (11, 1))
    Q[:, 4] = np.linspace(-0.5, 0.5, 11) + 0.05       # q5 crosses 0 between s = 0.4 and 0.5
    with pytest.raises(UnreachablePathError, match=r"switches branch between s=0\.400 and s=0\.500"):
        ik.check_branch(kin, circle("ur5"), s, Q)
    ik.check_branch(kin, circle("ur5"), s[:5], Q[:5])  # one side only: no error


def test_tool_rpy_reaches_the_ik():
    """A tool turned 90° about its own axis: R0 from tool_rpy, and the UR5 follows it."""
    c = CIRCLES["ur5"]
    R0 = tool_rotation([np.pi, 0.0, np.pi / 2])
    path = P.parametric("0.4 + 0.1*cos(2*pi*s)", "0.1*sin(2*pi*s)", "0.2", name="turned", R0=R0)
    robot = load_robot(scenario_spec("ur5"))
    jp = ik.solve_ik(robot, path, n_points=401)
    _, R = robot.tip_pose(jp.q[200])
    np.testing.assert_allclose(R, R0, atol=contract.FORMULA_TOL)
    assert c["turns"] == 2


# --------------------------------------------------------------------------- dynamics agreement
@pytest.mark.parametrize("name", ["ur5", "xarm7"])
def test_dart_inverse_dynamics_equals_pinocchio(name):
    from opvc_runtime.simulation.plant import RobotPlant

    spec = scenario_spec(name)
    kw = dict(mass_scale=1.1, link_mass_error=0.1, link_seed=4, payload_kg=0.3,
              payload_com=np.array([0.0, 0.01, 0.02]))
    plant, robot = RobotPlant(robot=spec, **kw), load_robot(spec, **kw)
    assert plant.ndof == N[name]
    rng = np.random.default_rng(7)
    for _ in range(30):
        q, v, a = rng.uniform(-2, 2, (3, N[name]))
        np.testing.assert_allclose(plant.inverse_dynamics(q, v, a), robot.rnea(q, v, a),
                                   rtol=0, atol=contract.FORMULA_TOL)
    plant.reset(q)
    np.testing.assert_allclose(plant.tip_position(), robot.tip_pose(q)[0], atol=contract.FORMULA_TOL)


@pytest.mark.parametrize("name", ["ur5", "xarm7"])
def test_casadi_rnea_equals_pinocchio(name):
    robot = load_robot(scenario_spec(name), mass_scale=1.1)
    f = cd.rnea_function(robot)
    rng = np.random.default_rng(3)
    for _ in range(30):
        q, v, a = rng.uniform(-3, 3, (3, N[name]))
        tau = np.asarray(f(q, v, a)).ravel()
        np.testing.assert_allclose(tau, robot.rnea(q, v, a), rtol=0, atol=contract.FORMULA_TOL)


# --------------------------------------------------------------------------- a URDF given by path
def _strip_geometry(text: str) -> str:
    text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.S)
    return re.sub(r"<collision\b.*?</collision>", "", text, flags=re.S)


UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")


@pytest.fixture
def user_urdf(tmp_path):
    """The UR5's URDF copied, meshes-free, to a temporary folder."""
    p = tmp_path / "my_arm.urdf"
    p.write_text(_strip_geometry(urdf_path("ur5").read_text()))
    return p


def user_spec(path, **kw) -> RobotSpec:
    base = dict(model=None, urdf=str(path), joints=UR5_JOINTS, tip_frame="tool0",
                acceleration_limits=(4.0,) * 6)
    return RobotSpec(**{**base, **kw})


def test_user_urdf_by_path_is_the_same_robot(user_urdf):
    from opvc_runtime.simulation.plant import RobotPlant

    mine, builtin = load_robot(user_spec(user_urdf)), load_robot(RobotSpec("ur5", acceleration_limits=(4.0,) * 6))
    assert mine.description.name == "my_arm" and mine.joint_names == UR5_JOINTS
    rng = np.random.default_rng(1)
    q, v, a = rng.uniform(-1, 1, (3, 6))
    np.testing.assert_array_equal(mine.rnea(q, v, a), builtin.rnea(q, v, a))
    np.testing.assert_array_equal(mine.limits.tau_max, builtin.limits.tau_max)
    plant = RobotPlant(robot=user_spec(user_urdf), mass_scale=1.0)
    np.testing.assert_allclose(plant.inverse_dynamics(q, v, a), mine.rnea(q, v, a), atol=contract.FORMULA_TOL)
    # a dict (what a scenario's [robot] table gives) works too
    d = load_robot({"urdf": str(user_urdf), "joints": list(UR5_JOINTS), "tip_frame": "tool0",
                    "acceleration_limits": [4.0] * 6})
    assert d.joint_names == UR5_JOINTS


def test_user_urdf_locks_the_joints_left_out(user_urdf):
    """wrist_3 left out: locked at 0, 5 DOF, same dynamics as the full arm at q6 = 0."""
    from opvc_runtime.simulation.plant import RobotPlant

    spec = user_spec(user_urdf, joints=UR5_JOINTS[:5], acceleration_limits=(4.0,) * 5)
    five, six = load_robot(spec), load_robot(user_spec(user_urdf))
    assert five.description.locked == ("wrist_3_joint",) and five.n_joints == 5
    q, v, a = np.random.default_rng(2).uniform(-1, 1, (3, 5))
    full = six.rnea(np.append(q, 0), np.append(v, 0), np.append(a, 0))
    np.testing.assert_allclose(five.rnea(q, v, a), full[:5], atol=contract.FORMULA_TOL)
    plant = RobotPlant(robot=spec, mass_scale=1.0)
    np.testing.assert_allclose(plant.inverse_dynamics(q, v, a), full[:5], atol=contract.FORMULA_TOL)
    with pytest.raises(InputShapeError, match="needs at least 6 joints"):
        ik.solve_ik(five, circle("ur5"), n_points=101)


def test_continuous_joint_is_an_unbounded_revolute_joint(user_urdf):
    text = user_urdf.read_text()
    text = re.sub(r'(<joint name="shoulder_pan_joint" type=)"revolute"', r'\1"continuous"', text)
    text = re.sub(r'(<joint name="shoulder_pan_joint".*?<limit )effort="150.0" lower="[^"]+" upper="[^"]+"',
                  r'\1effort="150.0"', text, flags=re.S)
    cont = user_urdf.with_name("continuous.urdf")
    cont.write_text(text)
    robot = load_robot(user_spec(cont))
    ref = load_robot(user_spec(user_urdf))
    assert robot.description.continuous == ("shoulder_pan_joint",)
    assert robot.limits.q_min[0] == -np.inf and robot.limits.q_max[0] == np.inf
    q, v, a = np.random.default_rng(5).uniform(-3, 3, (3, 6))
    np.testing.assert_array_equal(robot.rnea(q, v, a), ref.rnea(q, v, a))
    # pinocchio's own unbounded joint (nq = 7, (cos, sin)): same FK in angle coordinates
    rub = pin.buildModelFromUrdf(str(cont))
    assert rub.nq == 7 and rub.nv == 6
    fid = rub.getFrameId("tool0")
    kin = tip_kinematics(rub, fid)
    data = rub.createData()
    pin.framesForwardKinematics(rub, data, cd.pinocchio_configuration(rub, q))
    p, R = kin.fk(q)
    np.testing.assert_allclose(np.asarray(p).ravel(), data.oMf[fid].translation, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(np.asarray(R), data.oMf[fid].rotation, atol=contract.FORMULA_TOL)
    J = pin.computeFrameJacobian(rub, data, cd.pinocchio_configuration(rub, q), fid,
                                 pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(np.asarray(kin.jac(q)), J, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(np.asarray(robot_tip_kinematics(robot).jac(q)), J, atol=contract.FORMULA_TOL)


# --------------------------------------------------------------------------- bad input
def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


def test_urdf_that_does_not_exist_or_parse(tmp_path):
    with pytest.raises(RobotFileError, match="does not exist") as e:
        load_robot(user_spec(tmp_path / "nope.urdf"))
    _one_line(e)
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(RobotFileError, match="does not parse") as e:
        load_robot(user_spec(bad))
    _one_line(e)
    html = tmp_path / "page.urdf"
    html.write_text("<html><body/></html>")
    with pytest.raises(RobotFileError, match="not a URDF"):
        load_robot(user_spec(html))


def test_joint_list_errors(user_urdf):
    with pytest.raises(ChainError, match="'elbow' is not in") as e:
        load_robot(user_spec(user_urdf, joints=("shoulder_pan_joint", "elbow")))
    _one_line(e)
    with pytest.raises(ChainError, match="not on the chain from the base to tip_frame 'upper_arm_link'"):
        load_robot(user_spec(user_urdf, tip_frame="upper_arm_link"))
    with pytest.raises(ChainError, match="base to the tip"):
        load_robot(user_spec(user_urdf, joints=UR5_JOINTS[::-1]))
    with pytest.raises(ChainError, match="is fixed"):
        load_robot(user_spec(user_urdf, joints=UR5_JOINTS + ("ee_fixed_joint",)))
    with pytest.raises(ChainError, match="tip_frame 'hand' is not a link"):
        load_robot(user_spec(user_urdf, tip_frame="hand"))
    with pytest.raises(ChainError, match="listed twice"):
        load_robot(user_spec(user_urdf, joints=UR5_JOINTS + ("wrist_3_joint",)))


def test_unsupported_joint_type_is_named(user_urdf):
    text = re.sub(r'(<joint name="elbow_joint" type=)"revolute"', r'\1"planar"', user_urdf.read_text())
    planar = user_urdf.with_name("planar.urdf")
    planar.write_text(text)
    with pytest.raises(UnsupportedJointError, match="'elbow_joint' .* is planar: only revolute, "
                                                    "continuous and prismatic") as e:
        load_robot(user_spec(planar))
    _one_line(e)


def test_missing_limits_say_which_key(user_urdf):
    with pytest.raises(MissingLimitError, match=r"robot 'ur5' has no default acceleration limits: "
                                                r"set \[robot\] acceleration_limits = \[6 numbers"):
        load_robot("ur5")
    with pytest.raises(MissingLimitError, match="acceleration_limits"):
        load_robot(user_spec(user_urdf, acceleration_limits=None))
    text = re.sub(r'effort="28.0" ', 'effort="0" ', user_urdf.read_text())
    no_effort = user_urdf.with_name("no_effort.urdf")
    no_effort.write_text(text)
    with pytest.raises(MissingLimitError, match="'wrist_1_joint' .* give torque_limits"):
        load_robot(user_spec(no_effort))
    load_robot(user_spec(no_effort, torque_limits=(10.0,) * 6))  # the override fixes it
    unparsable = user_urdf.with_name("no_effort_attr.urdf")
    unparsable.write_text(re.sub(r'effort="28.0" ', "", user_urdf.read_text()))
    with pytest.raises(RobotFileError, match="pinocchio cannot build a model"):
        load_robot(user_spec(unparsable, torque_limits=(10.0,) * 6))
    with pytest.raises(Exception, match="torque_limits must be 6 positive numbers"):
        load_robot(user_spec(user_urdf, torque_limits=(10.0,) * 7))


def test_prismatic_joint_in_the_chain(user_urdf):
    """The UR5 on a vertical slide (world_joint made prismatic): 7 DOF, FK, DART and CasADi agree
    with pinocchio, and the redundant IK follows the circle."""
    from opvc_runtime.simulation.plant import RobotPlant

    text = user_urdf.read_text().replace(
        '<joint name="world_joint" type="fixed">',
        '<joint name="world_joint" type="prismatic"><axis xyz="0 0 1"/>'
        '<limit effort="200" velocity="0.5" lower="-0.3" upper="0.3"/>')
    slide = user_urdf.with_name("slide.urdf")
    slide.write_text(text)
    spec = user_spec(slide, joints=("world_joint",) + UR5_JOINTS,
                     acceleration_limits=(4.0,) * 7)
    robot = load_robot(spec, mass_scale=1.1)
    assert robot.description.kinds[0] == "prismatic" and robot.n_joints == 7
    assert robot.limits.q_min[0] == -0.3 and robot.limits.tau_max[0] == 200
    kin = robot_tip_kinematics(robot)
    q, v, a = np.random.default_rng(9).uniform(-0.3, 0.3, (3, 7))
    p, R = robot.tip_pose(q)
    np.testing.assert_allclose(np.asarray(kin.fk(q)[0]).ravel(), p, atol=contract.FORMULA_TOL)
    pin.computeJointJacobians(robot.model, robot.data, q)
    J = pin.getFrameJacobian(robot.model, robot.data, robot.tip_id, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(np.asarray(kin.jac(q)), J, atol=contract.FORMULA_TOL)
    plant = RobotPlant(robot=spec, mass_scale=1.1)
    np.testing.assert_allclose(plant.inverse_dynamics(q, v, a), robot.rnea(q, v, a), atol=contract.FORMULA_TOL)
    tau = np.asarray(cd.rnea_function(robot)(q, v, a)).ravel()
    np.testing.assert_allclose(tau, robot.rnea(q, v, a), atol=contract.FORMULA_TOL)
    jp = ik.solve_ik(robot, circle("ur5"), n_points=401)
    ep, eo = ik.tracking_errors(robot, circle("ur5"), jp, np.linspace(0, 1, 801))
    assert ep.max() <= 1e-6 and eo.max() <= 1e-6
