"""CasADi RNEA/CRBA/FK (opvc_codegen.casadi_dynamics) against pinocchio, and its generated C.

Agreement norm: max over states and joints of |x_casadi − x_pinocchio| ≤ 1e-10 · max(1, max|x_pin|)
(N·m for torques, kg·m² for B, m for positions; a relative bound once the values exceed 1).
"""

from __future__ import annotations

import ctypes
import subprocess

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen import casadi_dynamics as cd
from opvc_codegen.artifacts import find_compiler
from opvc_codegen.errors import InputShapeError
from opvc_codegen.model import load_panda
from opvc_codegen.robot_description import urdf_path
import contract

N_STATES = 50
TOL = 1e-10

# installed example-robot-data (found next to the Panda's URDF, no network): robots/<desc>/...
OTHER_URDFS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef"),
    "kinova": ("kinova_description/robots/kinova.urdf", None),  # unbounded (cos, sin) joints
}


def _urdf_model(rel: str) -> pin.Model:
    return pin.buildModelFromUrdf(str(urdf_path().parents[2] / rel))


def _mixed_tree() -> pin.Model:
    """A synthetic tree with every supported joint type, a branch and a tilted gravity."""
    m = pin.Model()
    rng = np.random.default_rng(7)
    unit = np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98)  # pinocchio requires unit axes
    kinds = [pin.JointModelRX(), pin.JointModelRevoluteUnaligned(unit),
             pin.JointModelPY(), pin.JointModelRUBZ(),
             pin.JointModelPrismaticUnaligned(np.array([1.0, 1.0, 0.0]) / np.sqrt(2)),
             pin.JointModelRY(), pin.JointModelPZ()]
    parents = [0, 1, 2, 3, 2, 5, 1]  # joint 5 branches off joint 2, joint 7 off joint 1
    for i, (jm, par) in enumerate(zip(kinds, parents), 1):
        place = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-0.3, 0.3, 3))
        jid = m.addJoint(par, jm, place, f"j{i}")
        A = rng.normal(size=(3, 3))
        m.appendBodyToJoint(jid, pin.Inertia(rng.uniform(0.5, 3.0), rng.uniform(-0.1, 0.1, 3),
                                             A @ A.T + 0.01 * np.eye(3)), pin.SE3.Identity())
    m.addFrame(pin.Frame("tip", 4, 0, pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3),
                                               np.array([0.0, 0.0, 0.1])), pin.FrameType.OP_FRAME))
    m.gravity = pin.Motion(np.array([0.5, -1.0, -9.7]), np.zeros(3))
    return m


# a continuous joint about a tilted axis (pinocchio: RevoluteUnboundedUnaligned) and a revolute
# joint about -z (RevoluteUnaligned), as a user's URDF would give them
UNALIGNED_URDF = """<robot name="unaligned">
 <link name="base"/>
 <link name="l1"><inertial><mass value="1.5"/><origin xyz="0.1 0 0.2"/>
  <inertia ixx="0.1" iyy="0.2" izz="0.3" ixy="0.01" ixz="0" iyz="0.02"/></inertial></link>
 <link name="l2"><inertial><mass value="0.7"/><origin xyz="0 0.1 0.1"/>
  <inertia ixx="0.05" iyy="0.02" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial></link>
 <link name="tool"/>
 <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
  <axis xyz="0 0.6 -0.8"/><origin xyz="0 0 0.3" rpy="0.1 0.2 0.3"/></joint>
 <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 0 -1"/>
  <origin xyz="0.2 0 0" rpy="1.5707963267948966 0 0"/>
  <limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
 <joint name="jt" type="fixed"><parent link="l2"/><child link="tool"/><origin xyz="0 0 0.15"/></joint>
</robot>"""


def _models():
    out = {
        "panda": (load_panda().model, "panda_hand_tcp"),
        "panda_true": (load_panda(mass_scale=1.1, payload_kg=0.5, payload_com=[0, 0, 0.05]).model,
                       "panda_hand_tcp"),
        "mixed_tree": (_mixed_tree(), "tip"),
        "unaligned_urdf": (pin.buildModelFromXML(UNALIGNED_URDF), "tool"),
    }
    for name, (rel, frame) in OTHER_URDFS.items():
        m = _urdf_model(rel)
        out[name] = (m, frame or m.frames[m.nframes - 1].name)
    return out


MODELS = _models()


def _states(model: pin.Model, seed: int):
    """N_STATES random (q, v, a): q within the joint limits (±π where unbounded or wider)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.full(model.nv, -np.pi), np.full(model.nv, np.pi)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == jm.nv == 1:
            lo[jm.idx_v] = max(-np.pi, model.lowerPositionLimit[jm.idx_q])
            hi[jm.idx_v] = min(np.pi, model.upperPositionLimit[jm.idx_q])
    q = rng.uniform(lo, hi, (N_STATES, model.nv))
    v = rng.uniform(-2.5, 2.5, (N_STATES, model.nv))
    a = rng.uniform(-15.0, 15.0, (N_STATES, model.nv))
    return q, v, a


def _batch(f: ca.Function, *cols):
    """Evaluate f on N_STATES columns at once (f.map); returns numpy arrays, states first."""
    res = f.map(N_STATES)(*[c.T for c in cols])
    res = res if isinstance(res, tuple) else (res,)
    return [np.asarray(r) for r in res]


def _close(x, ref):
    err = np.max(np.abs(x - ref))
    assert err <= TOL * max(1.0, np.max(np.abs(ref))), err


@pytest.mark.parametrize("name", list(MODELS))
def test_dynamics_match_pinocchio(name):
    model, frame = MODELS[name]
    d = cd.SymbolicDynamics(model)
    data = model.createData()
    q, v, a = _states(model, seed=len(name))
    qp = [cd.pinocchio_configuration(model, x) for x in q]
    ref = {k: [] for k in ("tau", "G", "nle", "C", "B", "Bx", "p", "R")}
    fid = model.getFrameId(frame)
    for k in range(N_STATES):
        ref["tau"].append(pin.rnea(model, data, qp[k], v[k], a[k]).copy())
        ref["G"].append(pin.computeGeneralizedGravity(model, data, qp[k]).copy())
        ref["nle"].append(pin.nonLinearEffects(model, data, qp[k], v[k]).copy())
        ref["C"].append(ref["nle"][-1] - ref["G"][-1])
        M = pin.crba(model, data, qp[k])
        ref["B"].append(np.triu(M) + np.triu(M, 1).T)
        ref["Bx"].append(ref["B"][-1] @ a[k])
        pin.forwardKinematics(model, data, qp[k])
        pin.updateFramePlacements(model, data)
        ref["p"].append(data.oMf[fid].translation.copy())
        ref["R"].append(data.oMf[fid].rotation.copy())
    ref = {k: np.array(x) for k, x in ref.items()}

    _close(_batch(cd.rnea_function(d), q, v, a)[0].T, ref["tau"])
    _close(_batch(cd.gravity_function(d), q)[0].T, ref["G"])
    _close(_batch(cd.nonlinear_effects_function(d), q, v)[0].T, ref["nle"])
    _close(_batch(cd.coriolis_function(d), q, v)[0].T, ref["C"])
    _close(_batch(cd.mass_matrix_times_function(d), q, a)[0].T, ref["Bx"])
    B = _batch(cd.mass_matrix_function(d), q)[0]  # (nv, N * nv), blocks per state
    _close(B.reshape(model.nv, N_STATES, model.nv).transpose(1, 0, 2), ref["B"])
    p, R = _batch(cd.frame_placement_function(d, frame), q)
    _close(p.T, ref["p"])
    _close(R.reshape(3, N_STATES, 3).transpose(1, 0, 2), ref["R"])
    # eq. (21) and the online-bound terms (6): the shared-transform multi-pass functions
    g1, g2, G = _batch(cd.path_dynamics_function(d), q, v, a)
    _close(g1.T, np.einsum("kij,kj->ki", ref["B"], v))
    _close(g2.T + G.T, np.array([pin.rnea(model, data, qp[k], v[k], a[k]) for k in range(N_STATES)]))
    _close(G.T, ref["G"])
    b1, b2 = _batch(cd.online_bounds_terms_function(d), q, v, a, np.flip(a, 1))
    _close(b1.T, np.einsum("kij,kj->ki", ref["B"], np.flip(a, 1)))
    _close(b2.T, ref["tau"])


def test_payload_and_mass_scale_change_the_dynamics():
    """The "true" model's own inertias are used: its torques differ from the nominal ones."""
    q, v, a = (x[0] for x in _states(MODELS["panda"][0], seed=3))
    nom = np.asarray(cd.rnea_function(MODELS["panda"][0])(q, v, a)).ravel()
    robot = load_panda(mass_scale=1.1, payload_kg=0.5, payload_com=[0, 0, 0.05])
    true = np.asarray(cd.rnea_function(robot)(q, v, a)).ravel()  # a RobotModel is accepted too
    assert np.max(np.abs(true - nom)) > 0.05 * np.max(np.abs(nom))
    np.testing.assert_allclose(true, robot.rnea(q, v, a), rtol=0, atol=contract.FORMULA_TOL)


def test_mx_graph_matches_sx():
    model = MODELS["ur5"][0]
    q, v, a = (x[0] for x in _states(model, seed=5))
    sx = np.asarray(cd.rnea_function(model, ca.SX)(q, v, a))
    mx = np.asarray(cd.rnea_function(model, ca.MX)(q, v, a))
    np.testing.assert_allclose(mx, sx, rtol=0, atol=contract.FORMULA_TOL)


def test_configuration_round_trip():
    model = MODELS["kinova"][0]  # three (cos, sin) joints among six
    q = _states(model, seed=2)[0][0]
    qp = cd.pinocchio_configuration(model, q)
    assert qp.shape == (model.nq,) and model.nq == 9
    np.testing.assert_allclose(cd.coordinates_from_configuration(model, qp), q, rtol=0, atol=contract.FORMULA_TOL)
    unbounded = np.array([b.unbounded for b in cd.SymbolicDynamics(model).bodies])
    assert unbounded.sum() == 3
    np.testing.assert_allclose(cd.pinocchio_configuration(model, q + 2 * np.pi * unbounded),
                               qp, rtol=0, atol=contract.FORMULA_TOL)


def test_unsupported_joint_and_bad_input():
    m = pin.Model()
    m.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(InputShapeError, match="ball.*JointModelSpherical"):
        cd.SymbolicDynamics(m)
    with pytest.raises(InputShapeError, match="frame 'nope'"):
        cd.frame_placement_function(MODELS["panda"][0], "nope")
    with pytest.raises(InputShapeError, match="7 entries"):
        cd.pinocchio_configuration(MODELS["panda"][0], np.zeros(6))
    with pytest.raises(InputShapeError, match="ball"):
        cd.pinocchio_configuration(m, np.zeros(3))


def test_generated_c_matches(tmp_path):
    """rnea generated to C, compiled -O2 with the system compiler and called through ctypes."""
    model = MODELS["panda_true"][0]
    f = cd.rnea_function(model, name="opvc_rnea")
    cg = ca.CodeGenerator("opvc_rnea", {"casadi_real": "double", "casadi_int": "long long int"})
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    so = tmp_path / "opvc_rnea.so"
    subprocess.run([find_compiler(), "-O2", "-shared", "-fPIC", str(tmp_path / "opvc_rnea.c"),
                    "-o", str(so), "-lm"], check=True, capture_output=True, timeout=60)
    lib = ctypes.CDLL(str(so))
    dbl_p = ctypes.POINTER(ctypes.c_double)
    lib.opvc_rnea.restype = ctypes.c_int
    lib.opvc_rnea.argtypes = [ctypes.POINTER(dbl_p), ctypes.POINTER(dbl_p),
                              ctypes.POINTER(ctypes.c_longlong), dbl_p, ctypes.c_int]
    assert f.sz_iw() == 0
    w = np.zeros(f.sz_w())
    data = model.createData()
    q, v, a = _states(model, seed=11)
    for k in range(10):
        ins = [np.ascontiguousarray(x[k]) for x in (q, v, a)]
        tau = np.zeros(model.nv)
        arg = (dbl_p * 3)(*[x.ctypes.data_as(dbl_p) for x in ins])
        res = (dbl_p * 1)(tau.ctypes.data_as(dbl_p))
        assert lib.opvc_rnea(arg, res, None, w.ctypes.data_as(dbl_p), 0) == 0
        _close(tau, pin.rnea(model, data, *ins))
        np.testing.assert_allclose(tau, np.asarray(f(*ins)).ravel(), rtol=0, atol=contract.FORMULA_TOL)
