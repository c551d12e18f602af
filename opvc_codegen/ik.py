"""Inverse kinematics: tip path p(s), constant orientation R0 -> joint path q_r = f(s) (Sec. II).

The joint path and its exact derivatives f', f'' (used in q̇_r = f' ṡ, q̈_r = f' s̈ + f'' ṡ² and
hence in Γ1, Γ2 of eq. (21)) come from closed-loop differential IK written as an ODE in s.

**Any arm.** Sizes come from the robot (n = its joint count; n >= 6, the tool pose has six
coordinates). A non-redundant arm (n = 6, the UR5) has no posture to choose: step 3 below is
skipped and the joint path is the continuation of the IK branch picked at s = 0 by step 1; two
failures are specific to it, each a one-line :class:`UnreachablePathError` naming s: the path
comes near a singularity (Yoshikawa manipulability √det(JJᵀ) below
``IkSettings.manipulability_min``, or σ_min(J) below ``sigma_min``), or the continuation switches
IK branch between two nodes (det J changes sign: it went through a singular configuration).
A redundant arm (n > 6) gets the least-motion posture optimisation of step 3 with W = the robot's
motion weights (``RobotDescription.motion_weights``: the Panda diag(1, …, 1, 3), below; the xArm7
the identity) unless :class:`IkSettings` gives them; q(0)'s initial guess is the robot's home
posture (``RobotDescription.q_home``).

**Redundancy resolution** (the Panda has one redundant DOF, the elbow swivel). Where it lies
matters: on the paper's cylinder the tip passes close to the base at s ≈ 1/6, 1/2, 5/6, and the
minimum-joint-motion solution (plain pseudo-inverse) takes joint 4 about 0.015 rad *past* its
lower limit -3.0718 near s = 0.5; a posture potential that pulls every joint to the middle of its
range everywhere keeps the limits but swings the elbow by ~1 rad, which changes the dynamics and
the time-optimal profile a lot (no torque limit binds any more at s ≈ 0.33, 0.66). So the
redundancy is resolved *globally and minimally*:

1. **Start.** q(0) solves a small NLP (CasADi + IPOPT, from q_home): a joint-centring potential
   subject to the exact tip pose at s = 0 and the joint bounds with ``limit_margin``.
2. **Minimum-motion pass.** Closed-loop differential IK with the plain pseudo-inverse (no
   null-space term) over a coarse grid, limits not enforced: the warm start of step 3. Reach and
   singularity failures are reported here, naming s.
3. **Posture optimisation over the grid** (CasADi + IPOPT): minimise
   ∫ q'ᵀ W q' ds + λ ∫ |q''|² ds over the coarse grid subject to the exact tip pose at every
   node and q_min + 0.6 m <= q <= q_max - 0.6 m (m = ``limit_margin``). This is the least
   (weighted) joint motion that respects the limits: it departs from step 2 only where, and as
   much as, a limit forces it. W = diag(1, 1, 1, 1, 1, 1, 3) weights the flange rotation
   (joint 7) three times; the choice is a calibration: the posture decides how close the
   nominal profile comes to the true model's MVC, and with this W the cylinder reproduces the
   paper's observation (Fig. 1, eq. 10) at *both* critical points (ṡ_r^nom exceeds the ×1.1
   model's torque MVC by ~10 % near s ≈ 0.31 and ~3 % near s ≈ 0.65), whereas with W = I the
   second excursion stays 0.5 % below it (T_nom 5.58 s vs 5.54 s). If the problem is infeasible
   a joint limit cannot be respected: :class:`JointLimitError` names the joint and the s where
   step 2 crosses it.
4. **Exact joint path.** The optimal grid q*(s_j) is interpolated by a quintic spline (C4, so
   f''' stays continuous), and the ODE

       q' = φ(q, s) = J⁺ [p'(s) + k_e e_p;  k_e e_o] + (I - J⁺J) (q*'(s) - k_n (q - q*(s)))

   follows it in the null space (J⁺ = Jᵀ(JJᵀ)⁻¹; e_p = p(s) - p_tip(q), e_o = vee(skew(R0 R_tipᵀ)),
   so the task error obeys e' = -k_e e and stays at rounding level). φ is a CasADi expression,
   so f'' = (∂φ/∂q) φ + ∂φ/∂s is exact by AD. Fixed-step RK4 (deterministic), ``substeps`` per
   node interval, via CasADi ``mapaccum`` in chunks so failures are reported early. At the nodes
   f = q, f' = φ, f'' are stored in a :class:`~opvc_codegen.joint_path.JointPath`, whose quintic
   Hermite interpolant tracks the path between the nodes as well (~1e-12 m on the built-ins).

Failures raise :class:`~opvc_codegen.errors.UnreachablePathError` (wrist point beyond the arm's
reach, near-singular Jacobian, tracking error above ``tol``, divergence) or
:class:`~opvc_codegen.errors.JointLimitError` (a joint within ``limit_margin / 2`` of a limit),
each naming the s where it happens.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import PPoly, make_interp_spline

from .errors import InputShapeError, JointLimitError, UnreachablePathError
from .joint_path import JointPath
from .kinematics import (
    TipKinematics,
    joint_chain,
    robot_tip_kinematics,
    rotation_angle,
    rotation_error_vec,
)
from .path import CartesianPath

#: Home configuration of the Panda (tool pointing down in front of the robot).
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: The Panda's W (calibration: module docstring).
PANDA_MOTION_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 3.0)


@dataclass(frozen=True)
class IkSettings:
    """Gains and tolerances of :func:`solve_ik`.

    k_e : task-error feedback gain (1/unit s); RK4 needs k_e * Δs_sub well below 2.8.
    k_n : null-space gain pulling q to the optimised posture q*(s) (1/unit s).
    weights : w_i of the joint-centring potential that picks the start configuration
        (``None``: all 1).
    coarse_intervals : intervals of the posture-optimisation grid (step 3).
    motion_weights : W of the posture objective ∫ q'ᵀ W q' ds + λ ∫ |q''|² ds (diagonal);
        ``None``: the robot's (:func:`motion_weights`; the Panda diag(1, 1, 1, 1, 1, 1, 3)).
    smooth : λ of the posture objective.
    substeps : RK4 steps per node interval.
    tol : max tip position (m) / orientation (rad) error allowed at the nodes.
    sigma_min : smallest singular value of J below which the path counts as unreachable.
    manipulability_min : √det(JJᵀ) below which the path counts as singular (non-redundant arms:
        on the UR5 circle it stays above 0.02; at a wrist or elbow singularity it goes to 0).
    chunk : node intervals integrated per CasADi call between failure checks.
    """

    k_e: float = 20.0
    k_n: float = 20.0
    weights: tuple[float, ...] | None = None
    coarse_intervals: int = 200
    motion_weights: tuple[float, ...] | None = None
    smooth: float = 1e-3
    substeps: int = 4
    tol: float = 1e-6
    sigma_min: float = 0.005
    manipulability_min: float = 1e-3
    chunk: int = 100


def motion_weights(robot, settings: IkSettings | None = None) -> np.ndarray:
    """W (diagonal, n,) of the posture objective: ``settings.motion_weights`` when given, else the
    robot's own (``RobotDescription.motion_weights``; the Panda diag(1, …, 1, 3)), else all 1."""
    n = robot.model.nv
    w = None if settings is None else settings.motion_weights
    if w is None:
        desc = getattr(robot, "description", None)
        w = desc.motion_weights if desc is not None and desc.motion_weights is not None else (
            PANDA_MOTION_WEIGHTS if desc is None and n == 7 else (1.0,) * n)
    arr = np.asarray(w, float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputShapeError(f"motion_weights must be {n} positive numbers (one per joint), got "
                              f"{list(np.atleast_1d(w))!r}")
    return arr


def home_posture(robot) -> np.ndarray:
    """Initial guess of q(0): the robot's ``RobotDescription.q_home`` (the Panda :data:`Q_HOME`)."""
    desc = getattr(robot, "description", None)
    if desc is None:  # a hand-made RobotModel: the Panda's home if it has 7 joints, else zeros
        return Q_HOME.copy() if robot.model.nv == Q_HOME.size else np.zeros(robot.model.nv)
    return np.asarray(desc.q_home, float).copy()


def joint_potential(q: ca.SX, q_min: np.ndarray, q_max: np.ndarray,
                    weights: tuple[float, ...]) -> ca.SX:
    """Joint-centring potential Σ w_i [½ d_i² - log(1 - d_i²)], d_i the offset from the middle
    of joint i's range in half-ranges (log barrier at the limits); picks q(0)."""
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    lo, hi = np.where(finite, q_min, 0.0), np.where(finite, q_max, 0.0)  # an unlimited joint: no term
    c = np.where(finite, 0.5 * (lo + hi), 0.0)
    half = np.where(finite, 0.5 * (hi - lo), 1.0)
    w = finite.astype(float) * np.broadcast_to(np.asarray(weights, float), c.shape)
    d = (q - ca.DM(c)) / ca.DM(half)
    return ca.dot(ca.DM(w), 0.5 * d**2 - ca.log(1 - d**2))


@dataclass(frozen=True)
class IkFunctions:
    kin: TipKinematics
    node: ca.Function       # (q, s, spline piece) -> (φ, f'')
    step: ca.Function       # (q, s0, spline piece) -> q after one node interval


# A posture spline piece: the knot s_j and the quintic coefficients, q*(s) = Σ_m c_m (s - s_j)^m.
_DEG = 5


def ik_functions(kin: TipKinematics, path: CartesianPath, settings: IkSettings, ds: float,
           k_n: float) -> IkFunctions:
    q, s = kin.q, path.s_sym
    nq = q.shape[0]
    piece = ca.SX.sym("piece", 1 + (_DEG + 1) * nq)
    tau = s - piece[0]
    C = ca.reshape(piece[1:], nq, _DEG + 1)
    q_star = sum(C[:, m] * tau**m for m in range(_DEG + 1))
    dq_star = sum(m * C[:, m] * tau**(m - 1) for m in range(1, _DEG + 1))
    e_p = path.p_expr - kin.p
    e_o = rotation_error_vec(ca.DM(path.R0), kin.R)
    v = ca.vertcat(path.dp_expr + settings.k_e * e_p, settings.k_e * e_o)
    g = dq_star - k_n * (q - q_star)
    J = kin.J
    # φ = J⁺ v + (I - J⁺J) g = g + Jᵀ (JJᵀ)⁻¹ (v - J g): one 6x6 solve.
    phi = g + ca.mtimes(J.T, ca.solve(ca.mtimes(J, J.T), v - ca.mtimes(J, g)))
    ddq = ca.mtimes(ca.jacobian(phi, q), phi) + ca.jacobian(phi, s)
    phi_f = ca.Function("ik_phi", [q, s, piece], [phi])
    node = ca.Function("ik_node", [q, s, piece], [phi, ddq])
    # One node interval of `substeps` RK4 steps, expanded to SX for a fast VM.
    qm, sm, pm = ca.MX.sym("q", nq), ca.MX.sym("s"), ca.MX.sym("piece", 1 + (_DEG + 1) * nq)
    h = ds / settings.substeps
    x = qm
    for k in range(settings.substeps):
        sk = sm + k * h
        k1 = phi_f(x, sk, pm)
        k2 = phi_f(x + 0.5 * h * k1, sk + 0.5 * h, pm)
        k3 = phi_f(x + 0.5 * h * k2, sk + 0.5 * h, pm)
        k4 = phi_f(x + h * k3, sk + h, pm)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("ik_step", [qm, sm, pm], [x]).expand()
    return IkFunctions(kin=kin, node=node, step=step)


def _pieces(spline: PPoly | None, s_nodes: np.ndarray, nq: int) -> np.ndarray:
    """Spline pieces (columns, shape (1 + 6 nq, len)) in force on [s_i, s_i+1) for each s_i."""
    out = np.zeros((1 + (_DEG + 1) * nq, s_nodes.size))
    if spline is None:  # no posture reference: g = 0 (plain pseudo-inverse)
        out[0] = s_nodes
        return out
    x = spline.x
    j = np.clip(np.searchsorted(x, s_nodes + 1e-12, side="right") - 1, 0, x.size - 2)
    out[0] = x[j]
    c = spline.c[:, j, :]                      # (6, len, nq), highest power first
    for m in range(_DEG + 1):
        out[1 + m * nq:1 + (m + 1) * nq] = c[_DEG - m].T
    return out


def _quintic_spline(s: np.ndarray, Q: np.ndarray) -> PPoly:
    """C4 quintic interpolating spline of the columns of Q over s, as one piecewise polynomial."""
    polys = [PPoly.from_spline(make_interp_spline(s, Q[:, j], k=_DEG)) for j in range(Q.shape[1])]
    x = polys[0].x
    keep = np.flatnonzero(np.diff(x) > 0)          # drop the repeated end knots
    c = np.stack([p.c[:, keep] for p in polys], axis=2)
    return PPoly(c, np.append(x[keep], x[keep[-1] + 1]))


def integrate_path(fns: IkFunctions, path: CartesianPath, s_grid: np.ndarray, q0: np.ndarray,
               spline: PPoly | None, lo: np.ndarray, hi: np.ndarray, q_min: np.ndarray,
               q_max: np.ndarray, settings: IkSettings, far) -> tuple[np.ndarray, np.ndarray]:
    """RK4 over ``s_grid`` from q0 with failure checks per chunk; returns (Q, pieces)."""
    n_points = s_grid.size
    mids = 0.5 * (s_grid[:-1] + s_grid[1:])
    P_int = _pieces(spline, mids, q0.size)       # piece of each node interval (by its midpoint)
    Q = np.empty((n_points, q0.size))
    Q[0] = q0
    acc_cache: dict[int, ca.Function] = {}
    _check_nodes(fns, path, s_grid, Q, 0, 0, lo, hi, q_min, q_max, settings, far)
    i0 = 0
    while i0 < n_points - 1:
        i1 = min(i0 + settings.chunk, n_points - 1)
        n = i1 - i0
        acc = acc_cache.get(n)
        if acc is None:
            acc = acc_cache[n] = fns.step.mapaccum("ik_acc", n)
        Q[i0 + 1:i1 + 1] = np.asarray(
            acc(Q[i0], s_grid[i0:i1].reshape(1, -1), P_int[:, i0:i1])).T
        _check_nodes(fns, path, s_grid, Q, i0 + 1, i1, lo, hi, q_min, q_max, settings, far)
        i0 = i1
    return Q


def _optimise_posture(kin: TipKinematics, path: CartesianPath, s_c: np.ndarray, Q0: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                      settings: IkSettings, weights: np.ndarray) -> np.ndarray:
    """Step 3 of the module docstring: least joint motion through the exact poses within limits."""
    M, nq = Q0.shape
    q, s = kin.q, path.s_sym
    res = ca.Function("pose_res", [q, s],
                      [ca.vertcat(kin.p - path.p_expr, rotation_error_vec(ca.DM(path.R0), kin.R))])
    Q = ca.MX.sym("Q", nq, M)
    h = float(s_c[1] - s_c[0])                  # uniform coarse grid
    d1 = (Q[:, 1:] - Q[:, :-1]) / h
    d2 = (d1[:, 1:] - d1[:, :-1]) / h
    W = ca.DM(np.sqrt(np.broadcast_to(np.asarray(weights, float), (nq,))))
    f = h * ca.sumsqr(ca.diag(W) @ d1) + settings.smooth * h * ca.sumsqr(d2)
    g = ca.vec(res.map(M)(Q, ca.DM(s_c).T))
    solver = ca.nlpsol("ik_posture", "ipopt", {"x": ca.vec(Q), "f": f, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.tol": 1e-10, "ipopt.constr_viol_tol": 1e-12,
                        "ipopt.max_iter": 300})
    LO = np.tile(lo[:, None], (1, M))
    HI = np.tile(hi[:, None], (1, M))
    x0 = np.clip(Q0.T, LO, HI)
    sol = solver(x0=ca.vec(ca.DM(x0)), lbx=ca.vec(ca.DM(LO)), ubx=ca.vec(ca.DM(HI)),
                 lbg=0.0, ubg=0.0)
    Qs = np.asarray(sol["x"]).reshape(nq, M, order="F").T
    resid = np.abs(np.asarray(sol["g"])).max()
    if not solver.stats()["success"] or not np.all(np.isfinite(Qs)) or resid > 1e-8:
        below, above = Q0 < lo, Q0 > hi
        viol = np.where(below, lo - Q0, 0.0) + np.where(above, Q0 - hi, 0.0)
        k_worst, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
        k = int(np.argmax(viol[:, j] > 0))      # where the least-motion path first crosses
        side, lim = ("lower", q_min[j]) if below[k_worst, j] else ("upper", q_max[j])
        raise JointLimitError(
            f"following path {path.name!r}, joint {j + 1} reaches its {side} limit {lim:.4g} rad "
            f"at s={s_c[k]:.3f}: no redundancy resolution keeps it inside with the margin (the "
            f"least-motion solution goes to q{j + 1}={Q0[k_worst, j]:.4f} rad at "
            f"s={s_c[k_worst]:.3f}); move or re-orient the path")
    return Qs


def _polish(kin: TipKinematics, path: CartesianPath, q: np.ndarray, s: float,
            iters: int = 20) -> np.ndarray:
    """Newton steps q <- q + J⁺ [e_p; e_o] at fixed s (pose error to rounding level)."""
    p_d = path.p(s)
    for _ in range(iters):
        p, R = kin.fk(q)
        e = np.concatenate([p_d - np.asarray(p).ravel(),
                            rotation_error_vec(path.R0, np.asarray(R))])
        if np.abs(e).max() < 1e-15:
            break
        J = np.asarray(kin.jac(q))
        q = q + np.linalg.lstsq(J, e, rcond=None)[0]
    return q


def _start_configuration(kin: TipKinematics, path: CartesianPath, lo: np.ndarray,
                         hi: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                         settings: IkSettings, q_home: np.ndarray) -> np.ndarray:
    """q(0) by the NLP of step 1 (module docstring)."""
    q = kin.q
    e_p = kin.p - ca.DM(path.p(0.0))
    E = ca.mtimes(ca.DM(path.R0), kin.R.T)
    e_o = rotation_error_vec(ca.DM(path.R0), kin.R)
    # vee(skew) = 0 also holds for a half-turn error; tr(E) >= 1 (|angle| <= 90°) excludes it.
    g = ca.vertcat(e_p, e_o, ca.trace(E))
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-12, "ipopt.constr_viol_tol": 1e-12, "ipopt.max_iter": 500}

    def solve(lbx, ubx, f, guess=q_home):
        solver = ca.nlpsol("ik_start", "ipopt", {"x": q, "f": f, "g": g}, opts)
        x0 = np.clip(guess, lbx, ubx)
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=[0.0] * 6 + [1.0], ubg=[0.0] * 6 + [np.inf])
        ok = solver.stats()["success"]
        return np.asarray(sol["x"]).ravel(), ok

    w_c = (1.0,) * q.shape[0] if settings.weights is None else settings.weights
    # q_home first (the built-ins' tool-down paths start there); a tool turned about its own
    # axis (tool_rpy yaw) is reached from the home posture with the last joint turned.
    for turn in (0.0, np.pi / 2, -np.pi / 2, np.pi):
        guess = q_home.copy()
        guess[-1] += turn
        q0, ok = solve(lo, hi, joint_potential(q, q_min, q_max, w_c), guess)
        if ok:
            q0 = _polish(kin, path, q0, 0.0)
            if np.all(np.isfinite(q0)) and np.all(q0 >= lo - 1e-9) and np.all(q0 <= hi + 1e-9):
                return q0
    # Distinguish "outside the joint box" from "outside the workspace" for the message.
    # (h is undefined outside the joint box, so this one minimises ||q - q_home||².)
    q_free, ok_free = solve(np.full(q.shape[0], -np.inf), np.full(q.shape[0], np.inf),
                            ca.sumsqr(q - ca.DM(q_home)))
    p0 = np.array2string(path.p(0.0), precision=3)
    if ok_free:
        bad = [i for i in range(q.shape[0]) if not lo[i] <= q_free[i] <= hi[i]]
        if bad:
            i = bad[0]
            side, lim = ("lower", q_min[i]) if q_free[i] < lo[i] else ("upper", q_max[i])
            raise JointLimitError(
                f"tip pose at s=0.000 (p={p0} m) needs joint {i + 1} beyond its {side} limit "
                f"{lim:.4g} rad (less the margin {q_max[i] - hi[i]:.3g} rad); move or rotate the "
                "path start")
    raise UnreachablePathError(
        f"tip path unreachable at s=0.000: no joint configuration reaches p={p0} m with the tool "
        "orientation R0; move the path closer to the base"
    )


def _reach_check(robot, path: CartesianPath,
                 s_grid: np.ndarray) -> tuple[int, UnreachablePathError] | None:
    """First node where the wrist point (origin of the tip's parent joint) leaves the reach sphere.

    The wrist point is fixed by p(s) and R0; the sum of the joint-to-joint offsets after the
    shoulder bounds its distance from the shoulder (triangle inequality), a necessary condition.
    """
    model = robot.model
    frame = model.frames[robot.tip_id]
    chain = joint_chain(model, robot.tip_id)
    kinds = [model.joints[j].shortname() for j in chain]
    if len(chain) < 3 or any(k.startswith("JointModelP") for k in kinds):
        return None
    shoulder = np.asarray(model.jointPlacements[chain[0]].translation
                          + model.jointPlacements[chain[0]].rotation
                          @ model.jointPlacements[chain[1]].translation)
    reach = sum(np.linalg.norm(model.jointPlacements[j].translation) for j in chain[2:])
    Rf, tf = frame.placement.rotation, frame.placement.translation
    wrist = path.p(s_grid) - (path.R0 @ Rf.T @ tf)[None, :]
    dist = np.linalg.norm(wrist - shoulder, axis=1)
    far = dist > reach
    if far.any():
        i = int(np.argmax(far))
        return i, UnreachablePathError(
            f"tip path unreachable at s={s_grid[i]:.3f}: the wrist point is {dist[i]:.3f} m from "
            f"the shoulder, beyond the arm's reach {reach:.3f} m; move the path closer to the base"
        )
    return None


def solve_ik(robot, path: CartesianPath, n_points: int = 2001, limit_margin: float = 0.05,
             settings: IkSettings | None = None) -> JointPath:
    """Joint path f(s) on ``n_points`` nodes uniform in s ∈ [0, 1] that puts the tip on ``path``.

    Parameters
    ----------
    robot : RobotModel
    path : CartesianPath
    n_points : int
        Number of nodes (>= 3).
    limit_margin : float
        Joint-limit margin (rad) of the start configuration and of the posture optimisation;
        along the final path every joint must stay ``limit_margin / 2`` inside its limits.
    settings : IkSettings, optional

    Returns
    -------
    JointPath with f, f', f'' at the nodes (module docstring).

    Raises
    ------
    InputShapeError, UnreachablePathError, JointLimitError
    """
    settings = settings or IkSettings()
    if int(settings.substeps) != settings.substeps or settings.substeps < 1:
        raise InputShapeError(f"IkSettings.substeps must be an integer >= 1, got {settings.substeps!r}")
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 3:
        raise InputShapeError(f"n_points must be an integer >= 3, got {n_points!r}")
    if not (np.isfinite(limit_margin) and limit_margin >= 0):
        raise InputShapeError(
            f"limit_margin must be a finite number >= 0 rad, got {limit_margin!r}")
    n_points = int(n_points)
    q_min = np.asarray(robot.limits.q_min, float)
    q_max = np.asarray(robot.limits.q_max, float)
    if np.any(q_max - q_min <= 2 * limit_margin):
        raise InputShapeError(f"limit_margin {limit_margin} rad leaves an empty joint range")
    s_grid = np.linspace(0.0, 1.0, n_points)
    for fn, what in ((path.p, "p(s)"), (path.dp, "p'(s)"), (path.ddp, "p''(s)")):
        vals = fn(s_grid)
        bad = ~np.all(np.isfinite(vals), axis=1)
        if bad.any():
            s_bad = s_grid[int(np.argmax(bad))]
            raise InputShapeError(f"path {path.name!r}: {what} is not finite (NaN/inf) at s={s_bad:.3f}")

    n = robot.model.nv
    if n < 6:
        raise InputShapeError(
            f"the robot has {n} actuated joints; a path with a constant tool orientation fixes 6 "
            "coordinates of the tool pose and needs at least 6 joints")
    W = motion_weights(robot, settings) if n > 6 else None
    kin = robot_tip_kinematics(robot)
    # A wrist point out of reach is certain failure: before s = 0 no NLP is tried; later, the
    # integration runs up to it in case the arm fails (singular, joint limit) even earlier.
    far = _reach_check(robot, path, s_grid)
    if far is not None and far[0] == 0:
        raise far[1]
    lo, hi = q_min + limit_margin, q_max - limit_margin
    q0 = _start_configuration(kin, path, lo, hi, q_min, q_max, settings, home_posture(robot))

    # Step 2: minimum-motion pass on the coarse grid (limits not enforced yet).
    n_c = max(2, min(int(settings.coarse_intervals), n_points - 1))
    s_c = np.linspace(0.0, 1.0, n_c + 1)
    far_c = _reach_check(robot, path, s_c)
    free = np.full(q0.size, np.inf)
    plain = ik_functions(kin, path, settings, 1.0 / n_c, k_n=0.0)
    Q0 = integrate_path(plain, path, s_c, q0, None, -free, free, q_min, q_max, settings, far_c)
    if n == 6:
        # Non-redundant: no posture to choose; the branch of q(0) is continued (step 4 checks
        # the limits on the fine grid). A sign change of det J is a branch switch.
        check_branch(kin, path, s_c, Q0)
        Q_star = Q0
    else:
        # Step 3: least-motion posture within the limits; step 4: exact joint path following
        # it. The posture keeps 0.6 of the margin, leaving 0.1 for step 4's deviation from it.
        lo_opt, hi_opt = q_min + 0.6 * limit_margin, q_max - 0.6 * limit_margin
        Q_star = _optimise_posture(kin, path, s_c, Q0, lo_opt, hi_opt, q_min, q_max, settings, W)
    spline = _quintic_spline(s_c, Q_star)
    fns = ik_functions(kin, path, settings, 1.0 / (n_points - 1), k_n=settings.k_n)
    lo_run, hi_run = q_min + 0.5 * limit_margin, q_max - 0.5 * limit_margin
    Q = integrate_path(fns, path, s_grid, Q_star[0], spline, lo_run, hi_run, q_min, q_max,
                   settings, far)
    if n == 6:
        check_branch(kin, path, s_grid, Q)
    P_nodes = _pieces(spline, s_grid, q0.size)
    dq, ddq = fns.node.map(n_points)(Q.T, s_grid.reshape(1, -1), P_nodes)
    return JointPath(s=s_grid, q=Q, dq=np.asarray(dq).T, ddq=np.asarray(ddq).T)


def _check_nodes(fns: IkFunctions, path: CartesianPath, s_grid: np.ndarray,
                 Q: np.ndarray, i0: int, i1: int, lo: np.ndarray, hi: np.ndarray,
                 q_min: np.ndarray, q_max: np.ndarray, settings: IkSettings,
                 far: tuple[int, UnreachablePathError] | None) -> None:
    """Raise the typed error of the first failing node in [i0, i1] (see module docstring)."""
    idx = np.arange(i0, i1 + 1)
    q = Q[idx]
    s = s_grid[idx]
    fails: list[tuple[int, int, Exception]] = []  # (node, priority, error)
    if far is not None and far[0] <= i1:
        fails.append((far[0] - i0, -1, far[1]))

    nonfinite = ~np.all(np.isfinite(q), axis=1)
    if nonfinite.any():
        k = int(np.argmax(nonfinite))
        fails.append((k, 0, UnreachablePathError(
            f"tip path unreachable at s={s[k]:.3f}: the differential IK diverged (non-finite "
            "joints); move the path closer to the base or slow its curvature")))
        q = q[:k]
        idx, s = idx[:k], s[:k]
    if q.shape[0]:
        below, above = q < lo, q > hi
        viol = below | above
        if viol.any():
            k = int(np.argmax(viol.any(axis=1)))
            j = int(np.argmax(viol[k]))
            side, lim = ("lower", q_min[j]) if below[k, j] else ("upper", q_max[j])
            fails.append((k, 1, JointLimitError(
                f"following path {path.name!r}, joint {j + 1} reaches its {side} limit "
                f"{lim:.4g} rad at s={s[k]:.3f} (q{j + 1}={q[k, j]:.4f} rad, allowed "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] with margin); move or re-orient the path")))
        J = np.asarray(fns.kin.jac.map(q.shape[0])(q.T)).reshape(6, q.shape[0], -1)
        J = np.moveaxis(J, 1, 0)
        svals = np.linalg.svd(J, compute_uv=False)
        sig = svals[:, -1]
        manip = np.prod(svals, axis=1)                  # √det(JJᵀ) = Π σ_i
        sing = sig < settings.sigma_min
        if J.shape[2] == 6:
            sing |= manip < settings.manipulability_min
        if sing.any():
            k = int(np.argmax(sing))
            fails.append((k, 2, UnreachablePathError(
                f"tip path unreachable at s={s[k]:.3f}: the arm is near a singularity "
                f"(manipulability √det(JJᵀ) {manip[k]:.2e}, smallest Jacobian singular value "
                f"{sig[k]:.2e}; limits {settings.manipulability_min:g}, {settings.sigma_min:g}); "
                "move the path away from it")))
        p, R = fns.kin.fk.map(q.shape[0])(q.T)
        p = np.asarray(p).T
        R = np.asarray(R).reshape(3, q.shape[0], 3).transpose(1, 0, 2)
        ep = np.linalg.norm(path.p(s) - p, axis=1)
        eo = rotation_angle(path.R0[None], R)
        err = (ep > settings.tol) | (eo > settings.tol)
        if err.any():
            k = int(np.argmax(err))
            fails.append((k, 3, UnreachablePathError(
                f"tip path unreachable at s={s[k]:.3f}: the tracking error does not converge "
                f"(position {ep[k]:.2e} m, orientation {eo[k]:.2e} rad > {settings.tol:g}); move "
                "the path closer to the base or use more n_points")))
    if fails:
        raise min(fails, key=lambda f: (f[0], f[1]))[2]


def manipulability(kin: TipKinematics, Q: np.ndarray) -> np.ndarray:
    """Yoshikawa manipulability √det(J Jᵀ) at each row of ``Q`` (m·rad units mixed)."""
    J = np.moveaxis(np.asarray(kin.jac.map(Q.shape[0])(Q.T)).reshape(6, Q.shape[0], -1), 1, 0)
    return np.prod(np.linalg.svd(J, compute_uv=False), axis=1)


def check_branch(kin: TipKinematics, path: CartesianPath, s: np.ndarray, Q: np.ndarray) -> None:
    """A non-redundant arm's det J keeps its sign along one IK branch; a change between two nodes
    means the continuation crossed a singular configuration into another branch."""
    J = np.moveaxis(np.asarray(kin.jac.map(Q.shape[0])(Q.T)).reshape(6, Q.shape[0], -1), 1, 0)
    sign = np.sign(np.linalg.det(J))
    flip = np.flatnonzero(sign[1:] != sign[:-1])
    if flip.size:
        k = int(flip[0])
        raise UnreachablePathError(
            f"path {path.name!r}: the inverse kinematics switches branch between s={s[k]:.3f} and "
            f"s={s[k + 1]:.3f} (det J changes sign: the arm passes a singular configuration); "
            "move the path away from it or change the tool orientation")


def tracking_errors(robot, path: CartesianPath, joint_path: JointPath,
                    s) -> tuple[np.ndarray, np.ndarray]:
    """Tip position error (m) and orientation error (rad) of ``joint_path`` at ``s`` (array)."""
    kin = robot_tip_kinematics(robot)
    s = np.atleast_1d(np.asarray(s, float))
    q, _, _ = joint_path.eval(s)
    p, R = kin.fk.map(s.size)(q.T)
    p = np.asarray(p).T
    R = np.asarray(R).reshape(3, s.size, 3).transpose(1, 0, 2)
    return np.linalg.norm(path.p(s) - p, axis=1), rotation_angle(path.R0[None], R)
