"""Rigid-body dynamics of eq. (1) as CasADi functions, built from a pinocchio model's own parameters.

``pinocchio.casadi`` is not in the pin wheel, so the recursive Newton–Euler algorithm (RNEA) and the
composite-rigid-body algorithm (CRBA) are written here on CasADi symbols (Featherstone, *Rigid Body
Dynamics Algorithms*, 2008: RNEA Table 5.1, CRBA Table 6.2). Everything is read from the
``pin.Model`` -- ``jointPlacements``, each joint's type and axis, ``inertias`` (mass, lever = CoM,
rotational inertia about the CoM) and ``gravity`` -- so a model that :func:`~opvc_codegen.model.
load_panda` modified (``mass_scale``, tip payload) or any other serial/tree arm gives its own
dynamics, with any number of joints.

Conventions are pinocchio's, so each quantity equals its pinocchio counterpart term by term:
spatial motion vectors are ``(linear, angular)``, forces ``(force, moment)``, all expressed in the
body (joint) frame; ``liMi(q) = jointPlacements[i] * jMj(q)`` maps body i to its parent.

Coordinates: **one per degree of freedom** (length ``nv``). For a bounded revolute or prismatic joint
this is pinocchio's own ``q`` entry; an unbounded ("continuous") revolute joint (``RUBX/RUBY/RUBZ``,
``RevoluteUnboundedUnaligned``: pinocchio ``nq = 2``, q = (cos θ, sin θ)) is taken as the angle θ --
its dynamics are those of a revolute joint; :func:`pinocchio_configuration` and
:func:`coordinates_from_configuration` convert between the two.

Supported joints: ``RX, RY, RZ, RevoluteUnaligned, RUBX, RUBY, RUBZ, RevoluteUnboundedUnaligned,
PX, PY, PZ, PrismaticUnaligned``; anything else (free-flyer, spherical, planar, helical, universal,
mimic, composite ...) raises :class:`~opvc_codegen.errors.InputShapeError` naming the joint.

Generated C (Panda, ``gcc -O2``; ``n_instructions`` / C bytes / median ns per call, measured by a
1e5-call loop): rnea 1067 / 27.5 kB / 180 ns; online-bound terms β1, β2 (two passes, shared
transforms) 1492 / 36 kB / 220 ns; B(q) 673 / 18 kB / 140 ns; G(q) 259 / 9 kB / 90 ns; tip
placement 188 / 8 kB / 90 ns (the sin/cos of the joints are a large part of the small ones).

Rotation entries of the constant placements that are within 4 ulp of 0 or ±1 (URDF ``rpy = ±π/2``
gives cos = 6e-17 or 2e-16) are snapped to exactly 0/±1: the SX graph then folds those products away
(on the Panda 13 % fewer RNEA and 28 % fewer CRBA instructions) at a relative change of at most
1e-15 in every output.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import pinocchio as pin

from .errors import InputShapeError

SUPPORTED_JOINTS = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned",
                    "JointModelRUBX", "JointModelRUBY", "JointModelRUBZ",
                    "JointModelRevoluteUnboundedUnaligned",
                    "JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")
_SNAP = 4 * np.finfo(float).eps


def _snap_rotation(R: np.ndarray) -> np.ndarray:
    """Copy of R with entries within _SNAP of 0 or ±1 set to exactly 0 or ±1 (see module doc)."""
    R = np.array(R, float)
    R[np.abs(R) <= _SNAP] = 0.0
    near_one = np.abs(np.abs(R) - 1.0) <= _SNAP
    R[near_one] = np.sign(R[near_one])
    return R


@dataclass(frozen=True)
class Body:
    """One moving body of the kinematic tree, as read from pinocchio (all arrays numeric).

    ``parent`` indexes :attr:`SymbolicDynamics.bodies` (-1: the fixed base); ``placement_R``,
    ``placement_p`` are ``jointPlacements[joint_id]`` (parent frame <- joint frame at q = 0;
    rotation snapped, see the module docstring);
    ``kind`` is ``"revolute"`` or ``"prismatic"``, ``axis`` the unit joint axis in the joint frame
    and ``idx_v`` the index of the body's coordinate; ``unbounded`` marks a (cos, sin) joint.
    ``mass``, ``com`` and ``inertia_com`` are pinocchio's ``Inertia`` (mass, lever, inertia).
    """

    joint_id: int
    name: str
    parent: int
    kind: str
    axis: np.ndarray
    idx_v: int
    idx_q: int
    unbounded: bool
    placement_R: np.ndarray
    placement_p: np.ndarray
    mass: float
    com: np.ndarray
    inertia_com: np.ndarray


def _joint_kind(model: pin.Model, j: int) -> tuple[str, np.ndarray, bool]:
    """``(kind, unit axis, unbounded)`` of joint ``j``; the axis is pinocchio's own motion
    subspace S (constant for these joints), which also covers ``RevoluteUnboundedUnaligned``,
    whose axis the Python bindings do not expose."""
    joint = model.joints[j]
    name = joint.shortname()
    if name not in SUPPORTED_JOINTS:
        raise InputShapeError(
            f"joint {model.names[j]!r} is a {name}, which the CasADi dynamics do not support; "
            f"use a chain of 1-DOF joints ({', '.join(s[10:] for s in SUPPORTED_JOINTS)})")
    jdata = joint.createData()
    joint.calc(jdata, pin.neutral(model))
    S = np.asarray(jdata.S, float).reshape(6)
    kind = "prismatic" if name.startswith("JointModelP") else "revolute"
    axis = S[:3] if kind == "prismatic" else S[3:]
    return kind, axis / np.linalg.norm(axis), name.startswith(("JointModelRUB",
                                                             "JointModelRevoluteUnbounded"))


# --------------------------------------------------------------------------- spatial algebra
# Featherstone's 6-D vectors, pinocchio's ordering: motion m = (v, w) (linear, angular), force
# f = (f, n). A transform X = (R, p) is aMb: a point x_b of frame b is x_a = R x_b + p.


def _c(x):
    """A numeric array as a CasADi constant (its zeros and ones then fold out of the SX graph)."""
    return ca.DM(x) if isinstance(x, np.ndarray) else x


def _lin(R, x):
    """R x for a 3x3 rotation and a 3-vector, either numeric or symbolic."""
    return ca.mtimes(_c(R), _c(x))


def _motion_act_inv(R, p, v, w, Rt=None):
    """bMa m_a for X = aMb: (Rᵀ(v − p × w), Rᵀ w); p None means p = 0; ``Rt``: Rᵀ if known."""
    if p is not None:
        v = v - ca.cross(_c(p), w)
    Rt = _c(R).T if Rt is None else Rt
    return ca.mtimes(Rt, v), ca.mtimes(Rt, w)


def _force_act(R, p, f, n):
    """aMb f_b (forces): (R f, R n + p × R f); p None means p = 0."""
    f, n = _lin(R, f), _lin(R, n)
    if p is not None:
        n = n + ca.cross(_c(p), f)
    return f, n


def _motion_cross(v1, w1, v2, w2):
    """Spatial motion cross product m1 × m2 = (w1 × v2 + v1 × w2, w1 × w2)."""
    return ca.cross(w1, v2) + ca.cross(v1, w2), ca.cross(w1, w2)


def _force_cross(v, w, f, n):
    """Spatial force cross product m ×* f = (w × f, w × n + v × f)."""
    return ca.cross(w, f), ca.cross(w, n) + ca.cross(v, f)


def _rot_axis(axis: np.ndarray, c, s):
    """Rotation by an angle with cosine c and sine s about a constant unit axis (Rodrigues).

    For a coordinate axis the matrix holds the constants 0/1, which the SX graph folds away.
    """
    if np.count_nonzero(axis) == 1:
        i = int(np.flatnonzero(axis)[0])
        sign = float(axis[i])
        j, k = (i + 1) % 3, (i + 2) % 3
        rows = [[None] * 3 for _ in range(3)]
        rows[i][i], rows[j][j], rows[k][k] = 1, c, c
        rows[i][j] = rows[i][k] = rows[j][i] = rows[k][i] = 0
        rows[k][j], rows[j][k] = sign * s, -sign * s
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    K = ca.DM([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return ca.DM.eye(3) + s * K + (1.0 - c) * ca.mtimes(K, K)


def _origin_inertia(body: Body) -> tuple[np.ndarray, np.ndarray]:
    """First moment h = m c and rotational inertia about the frame origin I_o = I_c − m [c]×²."""
    c = body.com
    Cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    return body.mass * c, body.inertia_com - body.mass * Cx @ Cx


def _inertia_mul(body: Body, v, w, h, Io):
    """Y m = (m v − h × w, I_o w + h × v) for Y = (m, h, I_o) about the frame origin
    (h, I_o: :func:`_origin_inertia` as DMs).

    Equal to pinocchio's (m(v − c × w), I_c w + c × f) but 12 multiplications cheaper.
    """
    return body.mass * v - ca.cross(h, w), ca.mtimes(Io, w) + ca.cross(h, v)


@dataclass(frozen=True)
class _BodyConstants:
    """A body's constants as CasADi DMs, converted once per model rather than on every pass
    (the same values, so the same graphs): placement rotation R_P, its transpose, translation
    p_P (None if zero), joint axis, first moment h and origin inertia I_o (:func:`_origin_inertia`)."""

    R_P: ca.DM
    R_Pt: ca.DM
    p_P: ca.DM | None
    axis: ca.DM
    h: ca.DM
    Io: ca.DM

    @classmethod
    def of(cls, b: Body) -> "_BodyConstants":
        R = ca.DM(b.placement_R)
        h, Io = _origin_inertia(b)
        return cls(R, R.T, ca.DM(b.placement_p) if np.any(b.placement_p) else None, ca.DM(b.axis),
                   ca.DM(h), ca.DM(Io))


@dataclass
class _JointTransform:
    """liMi(q) = P · J(q): constant placement P = (R_P, p_P), joint motion J = (R_J, p_J)."""

    R_P: object  # constant 3x3 (numeric or DM)
    p_P: object  # constant 3-vector or None
    R_J: object  # 3x3 CasADi rotation, or the numeric identity for a prismatic joint
    p_J: object  # joint translation (prismatic) or None
    R_Pt: object = None  # R_Pᵀ if known

    def motion_inv(self, v, w):
        """iMli m: the parent-frame motion m expressed in the joint frame."""
        v, w = _motion_act_inv(self.R_P, self.p_P, v, w, self.R_Pt)
        return _motion_act_inv(self.R_J, self.p_J, v, w)

    def force(self, f, n):
        """liMi f: a joint-frame force expressed in the parent frame."""
        f, n = _force_act(self.R_J, self.p_J, f, n)
        return _force_act(self.R_P, self.p_P, f, n)

    def compose(self, R, p):
        """(R, p) · liMi(q) for the frame-placement recursion oMi = oMli · liMi."""
        if self.p_P is not None:
            p = p + _lin(R, self.p_P)
        R = _lin(R, self.R_P)
        if self.p_J is not None:
            p = p + _lin(R, self.p_J)
        return _lin(R, self.R_J), p


class SymbolicDynamics:
    """RNEA, CRBA and frame kinematics of a pinocchio model on CasADi symbols (SX or MX).

    ``model`` is a ``pin.Model`` or anything with a ``.model`` attribute holding one (e.g.
    :class:`~opvc_codegen.model.RobotModel`). The model is read once; later edits to it are not seen.
    """

    def __init__(self, model, dtype=ca.SX) -> None:
        model = getattr(model, "model", model)
        if not isinstance(model, pin.Model):
            raise InputShapeError(f"expected a pinocchio Model, got {type(model).__name__}")
        if dtype not in (ca.SX, ca.MX):
            raise InputShapeError(f"dtype must be casadi.SX or casadi.MX, got {dtype!r}")
        self.model = model
        self.dtype = dtype
        self.nv = model.nv
        self.gravity_linear = np.asarray(model.gravity.linear, float).copy()
        self.gravity_angular = np.asarray(model.gravity.angular, float).copy()
        index = {0: -1}
        bodies = []
        for j in range(1, model.njoints):
            kind, axis, unbounded = _joint_kind(model, j)
            M = model.jointPlacements[j]
            Y = model.inertias[j]
            index[j] = len(bodies)
            bodies.append(Body(
                joint_id=j, name=model.names[j], parent=index[model.parents[j]], kind=kind,
                axis=axis, idx_v=model.joints[j].idx_v, idx_q=model.joints[j].idx_q,
                unbounded=unbounded, placement_R=_snap_rotation(M.rotation),
                placement_p=np.asarray(M.translation, float).copy(), mass=float(Y.mass),
                com=np.asarray(Y.lever, float).copy(),
                inertia_com=np.asarray(Y.inertia, float).copy()))
        self.bodies: tuple[Body, ...] = tuple(bodies)
        self._index = index

    @cached_property
    def _const(self) -> tuple[_BodyConstants, ...]:
        """Each body's DM constants (on first symbolic use: model_fingerprint needs none)."""
        return tuple(_BodyConstants.of(b) for b in self.bodies)

    # -- symbols ---------------------------------------------------------------------------
    def sym(self, name: str, n: int | None = None):
        return self.dtype.sym(name, self.nv if n is None else n)

    def _zeros3(self):
        return self.dtype.zeros(3, 1)

    def transforms(self, q) -> list[_JointTransform]:
        """liMi(q) of every body; build once and pass to several passes to share cos/sin."""
        out = []
        for b, k in zip(self.bodies, self._const):
            qi = q[b.idx_v]
            if b.kind == "revolute":
                out.append(_JointTransform(k.R_P, k.p_P, _rot_axis(b.axis, ca.cos(qi), ca.sin(qi)), None,
                                           k.R_Pt))
            else:
                out.append(_JointTransform(k.R_P, k.p_P, np.eye(3), k.axis * qi, k.R_Pt))
        return out

    def _subspace(self, b: Body, x):
        """S x: the joint's motion subspace times the scalar x, as (linear, angular)."""
        ax = self._const[self._index[b.joint_id]].axis * x
        z = self._zeros3()
        return (z, ax) if b.kind == "revolute" else (ax, z)

    # -- algorithms ------------------------------------------------------------------------
    def rnea(self, q, v, a, gravity: bool = True, X: list | None = None):
        """τ = B(q) a + C(q, v) v + G(q), eq. (1), by RNEA (Featherstone 2008, Table 5.1).

        Forward pass (base to tips):  v_i = iXλ v_λ + S_i q̇_i,
        a_i = iXλ a_λ + S_i q̈_i + v_i × S_i q̇_i with a_0 = −g (gravity as a base acceleration),
        f_i = I_i a_i + v_i ×* I_i v_i. Backward pass: τ_i = S_iᵀ f_i, f_λ += λXi* f_i.
        ``v`` or ``a`` may be None for zero (the graph then drops those terms); ``gravity=False``
        drops G, so ``rnea(q, None, x, gravity=False)`` is B(q) x.
        """
        X = self.transforms(q) if X is None else X
        z = self._zeros3()
        g_lin = -ca.DM(self.gravity_linear) if gravity else z
        g_ang = -ca.DM(self.gravity_angular) if gravity else z
        vel, acc, frc = [], [], []
        for b, Xi, k in zip(self.bodies, X, self._const):
            if b.parent < 0:
                vp, wp, ap, alp = z, z, g_lin, g_ang
            else:
                (vp, wp), (ap, alp) = vel[b.parent], acc[b.parent]
            vi, wi = Xi.motion_inv(vp, wp)
            ai, ali = Xi.motion_inv(ap, alp)
            if v is not None:
                sv, sw = self._subspace(b, v[b.idx_v])
                # v_i × S q̇ with v_i = iXλ v_λ + S q̇: the S q̇ × S q̇ term is zero, so drop it
                cv, cw = _motion_cross(vi, wi, sv, sw)
                vi, wi = vi + sv, wi + sw
                ai, ali = ai + cv, ali + cw
            if a is not None:
                sa, swa = self._subspace(b, a[b.idx_v])
                ai, ali = ai + sa, ali + swa
            f, n = _inertia_mul(b, ai, ali, k.h, k.Io)
            hf, hn = _inertia_mul(b, vi, wi, k.h, k.Io)
            cf, cn = _force_cross(vi, wi, hf, hn)
            vel.append((vi, wi))
            acc.append((ai, ali))
            frc.append([f + cf, n + cn])
        tau = [None] * self.nv
        for k in range(len(self.bodies) - 1, -1, -1):
            b = self.bodies[k]
            f, n = frc[k]
            tau[b.idx_v] = self._project(b, f, n)
            if b.parent >= 0:
                pf, pn = X[k].force(f, n)
                frc[b.parent][0] = frc[b.parent][0] + pf
                frc[b.parent][1] = frc[b.parent][1] + pn
        return ca.vertcat(*tau)

    def crba(self, q, X: list | None = None):
        """Joint-space mass matrix B(q) by CRBA (Featherstone 2008, Table 6.2), both triangles.

        Composite inertias are carried as (m, h = m c, I_o) about the body-frame origin so that
        summing them is addition; moving one to the parent frame by (R, p):
        h' = R h + m p, I_o' = R I_o Rᵀ − ([h_r]×[p]× + [p]×[h_r]×) − m [p]×² with h_r = R h.
        """
        X = self.transforms(q) if X is None else X
        comp = [[ca.DM(b.mass), k.h, k.Io] for b, k in zip(self.bodies, self._const)]
        for k in range(len(self.bodies) - 1, -1, -1):
            b = self.bodies[k]
            if b.parent < 0:
                continue
            m, h, Io = comp[k]
            Xi = X[k]
            for R, p in ((Xi.R_J, Xi.p_J), (Xi.R_P, Xi.p_P)):
                m, h, Io = _inertia_act(R, p, m, h, Io)
            pm, ph, pI = comp[b.parent]
            comp[b.parent] = [pm + m, ph + h, pI + Io]
        B = [[None] * self.nv for _ in range(self.nv)]
        for k, b in enumerate(self.bodies):
            m, h, Io = comp[k]
            sv, sw = self._subspace(b, 1.0)
            # F = I_c S_i for I_c = (m, h, I_o): (m v − h × w, I_o w + h × v)
            f = m * sv - ca.cross(h, sw)
            n = ca.mtimes(Io, sw) + ca.cross(h, sv)
            B[b.idx_v][b.idx_v] = self._project(b, f, n)
            j = k
            while self.bodies[j].parent >= 0:
                f, n = X[j].force(f, n)
                j = self.bodies[j].parent
                bj = self.bodies[j]
                B[bj.idx_v][b.idx_v] = B[b.idx_v][bj.idx_v] = self._project(bj, f, n)
        zero = self.dtype(0)
        return ca.vertcat(*[ca.horzcat(*[zero if e is None else e for e in row]) for row in B])

    def _project(self, b: Body, f, n):
        """S_bᵀ (f, n): the joint-axis component of a spatial force (a generalised force)."""
        return ca.dot(self._const[self._index[b.joint_id]].axis, n if b.kind == "revolute" else f)

    def frame_placement(self, q, frame_id: int, X: list | None = None):
        """oMf(q) of ``model.frames[frame_id]``: position (3,) and rotation (3, 3) in the base frame."""
        frame = self.model.frames[frame_id]
        chain = []
        j = frame.parentJoint
        while j > 0:
            chain.append(self._index[j])
            j = self.model.parents[j]
        X = self.transforms(q) if X is None else X
        R, p = ca.DM.eye(3), ca.DM.zeros(3, 1)
        for k in reversed(chain):
            R, p = X[k].compose(R, p)
        p = p + _lin(R, np.asarray(frame.placement.translation, float))
        R = _lin(R, _snap_rotation(frame.placement.rotation))
        return p, R


def _inertia_act(R, p, m, h, Io):
    """(m, h, I_o) of a body moved to the frame in which it sits at (R, p)."""
    Rm = _c(R)
    h = ca.mtimes(Rm, h)
    Io = ca.mtimes(Rm, ca.mtimes(Io, Rm.T))
    if p is None:
        return m, h, Io
    p = _c(p)
    hp = ca.dot(h, p)
    Io = Io - (ca.mtimes(p, h.T) + ca.mtimes(h, p.T) - 2 * hp * ca.DM.eye(3)) \
        - m * (ca.mtimes(p, p.T) - ca.dot(p, p) * ca.DM.eye(3))
    return m, h + m * p, Io


# --------------------------------------------------------------------------- CasADi functions


def _dyn(model, dtype) -> SymbolicDynamics:
    return model if isinstance(model, SymbolicDynamics) else SymbolicDynamics(model, dtype)


def _function(d: SymbolicDynamics, name, ins, outs, in_names, out_names) -> ca.Function:
    """A CasADi Function; SX graphs get common-subexpression elimination (CRBA: -10 % ops)."""
    opts = {"cse": True} if d.dtype is ca.SX else {}
    return ca.Function(name, ins, outs, in_names, out_names, opts)


def rnea_function(model, dtype=ca.SX, name: str = "rnea") -> ca.Function:
    """(q, v, a) -> τ = B(q) a + C(q, v) v + G(q), eq. (1) (= ``pin.rnea``)."""
    d = _dyn(model, dtype)
    q, v, a = d.sym("q"), d.sym("v"), d.sym("a")
    return _function(d, name, [q, v, a], [d.rnea(q, v, a)], ["q", "v", "a"], ["tau"])


def gravity_function(model, dtype=ca.SX, name: str = "gravity") -> ca.Function:
    """q -> G(q) (= ``pin.computeGeneralizedGravity``)."""
    d = _dyn(model, dtype)
    q = d.sym("q")
    return _function(d, name, [q], [d.rnea(q, None, None)], ["q"], ["G"])


def nonlinear_effects_function(model, dtype=ca.SX, name: str = "nle") -> ca.Function:
    """(q, v) -> C(q, v) v + G(q) (= ``pin.nonLinearEffects``)."""
    d = _dyn(model, dtype)
    q, v = d.sym("q"), d.sym("v")
    return _function(d, name, [q, v], [d.rnea(q, v, None)], ["q", "v"], ["nle"])


def coriolis_function(model, dtype=ca.SX, name: str = "coriolis") -> ca.Function:
    """(q, v) -> C(q, v) v, the Coriolis/centrifugal vector (quadratic in v), without gravity."""
    d = _dyn(model, dtype)
    q, v = d.sym("q"), d.sym("v")
    return _function(d, name, [q, v], [d.rnea(q, v, None, gravity=False)], ["q", "v"], ["C"])


def mass_matrix_function(model, dtype=ca.SX, name: str = "mass_matrix") -> ca.Function:
    """q -> B(q), dense and symmetric (= ``pin.crba`` symmetrised), by CRBA.

    CRBA because it is the cheapest of the three ways measured on the Panda (SX instructions after
    CSE): CRBA 667; the n columns B e_i by gravity-free RNEA with v = 0 (shared transforms) 1759;
    AD ``jacobian(rnea, a)`` 1758. CRBA forms each composite inertia once and one force per pair
    (i, j), while every RNEA column repeats the forward and backward passes. When only B(q) x is
    needed (B̂ f' of the online bounds), :func:`mass_matrix_times_function` is cheaper still (510).
    """
    d = _dyn(model, dtype)
    q = d.sym("q")
    return _function(d, name, [q], [d.crba(q)], ["q"], ["B"])


def mass_matrix_times_function(model, dtype=ca.SX, name: str = "mass_matrix_times") -> ca.Function:
    """(q, x) -> B(q) x by one gravity-free RNEA with v = 0 (no matrix is formed): B̂(q) f'."""
    d = _dyn(model, dtype)
    q, x = d.sym("q"), d.sym("x")
    return _function(d, name, [q, x], [d.rnea(q, None, x, gravity=False)], ["q", "x"], ["Bx"])


def online_bounds_terms_function(model, dtype=ca.SX, name: str = "beta") -> ca.Function:
    """(q, q̇, a0, f') -> (β1, β2) of the online bounds (6) and law (18): τ = β1 s̈ + β2.

    β1 = B̂(q) f' (gravity-free RNEA with v = 0) and β2 = rnea(q, q̇, a0) with a0 = f'' ṡ² + Δv;
    both passes share one set of joint transforms (one cos/sin per joint). β1 is formed directly
    (runtime/control/robust.py takes rnea(q, q̇, a0 + f') − β2): the two agree to rounding
    (2e-14 N·m on 200 random Panda states).
    """
    d = _dyn(model, dtype)
    q, dq, a0, f1 = d.sym("q"), d.sym("dq"), d.sym("a0"), d.sym("f1")
    X = d.transforms(q)
    beta1 = d.rnea(q, None, f1, gravity=False, X=X)
    beta2 = d.rnea(q, dq, a0, X=X)
    return _function(d, name, [q, dq, a0, f1], [beta1, beta2], ["q", "dq", "a0", "f1"],
                     ["beta1", "beta2"])


def path_dynamics_function(model, dtype=ca.SX, name: str = "path_dynamics") -> ca.Function:
    """(f, f', f'') -> (Γ1, Γ2, G) of eq. (21): Γ1 = B f', Γ2 = B f'' + C(f, f') f', G = G(f)."""
    d = _dyn(model, dtype)
    q, dq, ddq = d.sym("q"), d.sym("dq"), d.sym("ddq")
    X = d.transforms(q)
    g1 = d.rnea(q, None, dq, gravity=False, X=X)
    g2 = d.rnea(q, dq, ddq, gravity=False, X=X)
    G = d.rnea(q, None, None, X=X)
    return _function(d, name, [q, dq, ddq], [g1, g2, G], ["q", "dq", "ddq"],
                     ["Gamma1", "Gamma2", "G"])


def frame_placement_function(model, frame, dtype=ca.SX,
                             name: str = "frame_placement") -> ca.Function:
    """q -> (p, R): position and rotation of a frame (name or id) in the base frame (= ``oMf``)."""
    d = _dyn(model, dtype)
    pm = d.model
    if isinstance(frame, str):
        if not pm.existFrame(frame):
            raise InputShapeError(f"frame {frame!r} is not in the model; use one of its frame names")
        frame = pm.getFrameId(frame)
    q = d.sym("q")
    p, R = d.frame_placement(q, int(frame))
    return _function(d, name, [q], [p, R], ["q"], ["p", "R"])


# --------------------------------------------------------------------------- numeric helpers


def _coordinate_layout(model, x, size: str, what: str):
    """(pin.Model, x as a flat array, [(idx_v, idx_q, unbounded) per joint]) after checking the
    length of ``x`` (``size`` = "nq" or "nv") and that the dynamics support every joint."""
    model = getattr(model, "model", model)
    x = np.asarray(x, float).reshape(-1)
    n = getattr(model, size)
    if x.shape != (n,):
        raise InputShapeError(f"{what} must have {n} entries ({size} of the model), got {x.shape}")
    return model, x, [(model.joints[j].idx_v, model.joints[j].idx_q, _joint_kind(model, j)[2])
            for j in range(1, model.njoints)]


def pinocchio_configuration(model, q: np.ndarray) -> np.ndarray:
    """pinocchio's configuration (nq,) for one coordinate per DOF (nv,): θ -> (cos θ, sin θ) for
    unbounded revolute joints, the value itself otherwise."""
    model, q, layout = _coordinate_layout(model, q, "nv", "q")
    out = np.empty(model.nq)
    for iv, iq, unbounded in layout:
        if unbounded:
            out[iq:iq + 2] = (np.cos(q[iv]), np.sin(q[iv]))
        else:
            out[iq] = q[iv]
    return out


def coordinates_from_configuration(model, q_pin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pinocchio_configuration`: θ = atan2(sin, cos) in (−π, π] for unbounded
    revolute joints."""
    model, q_pin, layout = _coordinate_layout(model, q_pin, "nq", "q_pin")
    out = np.empty(model.nv)
    for iv, iq, unbounded in layout:
        out[iv] = np.arctan2(q_pin[iq + 1], q_pin[iq]) if unbounded else q_pin[iq]
    return out
