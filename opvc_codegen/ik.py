"""Inverse kinematics: tip path p(s), constant orientation R0 -> joint path q_r = f(s) (Sec. II).

The joint path and its exact derivatives f', f'' (used in q̇_r = f' ṡ, q̈_r = f' s̈ + f'' ṡ² and
hence in Γ1, Γ2 of eq. (21)) come from closed-loop differential IK written as an ODE in s.

**Redundancy resolution.** The Panda has one redundant DOF (the elbow swivel). It is resolved by
descending, in the null space of the task, the joint-limit / posture potential

    h(q) = Σ_i w_i [ ½ d_i² - log(1 - d_i²) ],   d_i = (q_i - c_i) / (r_i / 2),

c_i, r_i the centre and width of joint i's range (w_i = 0 for an unbounded joint). Near the
centre h is quadratic (posture in the middle of the ranges); the log barrier diverges at the
limits. Joint 4 gets w_4 = 8 (others 1): its lower limit -3.0718 is the one the Panda meets when
the tip passes close to the base, as the cylinder does at s ≈ 1/6, 1/2, 5/6. With w_4 = 1 the
null-space motion starts too late and the cylinder still takes joint 4 below -3.0468 near
s = 0.49; with w_4 = 8 the elbow swivels out of the way (joints 1, 3, 5 move by ~1-2 rad around
s ≈ 0.15 and 0.45-0.5) and joint 4 keeps >= 0.04 rad from its limit. Larger w_4 also keeps the
cylinder feasible but turns the zig-zag into an elbow-sideways posture (q1 ≈ -2 rad).

1. **Start.** q(0) solves the NLP (CasADi + IPOPT, initial guess q_home)
   min h(q)  s.t.  p_tip(q) = p(0),  R_tip(q) = R0,  q_min + m <= q <= q_max - m
   (m = ``limit_margin``), then Newton steps polish the pose to ~1e-15. Minimising h itself
   (rather than ||q - q_home||²) starts the ODE at a stationary point of its null-space flow,
   so the joint path has no start-up transient; q_home only selects the elbow-up branch.
2. **ODE.** With the 6x7 geometric Jacobian J(q) of the CasADi FK (:mod:`.kinematics`) and
   J⁺ = Jᵀ(JJᵀ)⁻¹,

       q' = φ(q, s) = J⁺ [p'(s) + k_e e_p;  k_e e_o] - k_n (I - J⁺J) ∇h(q),

   e_p = p(s) - p_tip(q), e_o = vee(skew(R0 R_tipᵀ)) (first-order log/vee map of the error
   rotation, smooth for AD), so the task error obeys e' = -k_e e and stays at rounding level.
3. **Integration.** Fixed-step RK4 (deterministic), ``substeps`` steps per node interval,
   evaluated with CasADi ``mapaccum`` in chunks so failures are reported early. At the nodes
   f = q, f' = φ(q, s) and f'' = (∂φ/∂q) φ + ∂φ/∂s (exact by AD) are stored in a
   :class:`~opvc_codegen.joint_path.JointPath`, whose quintic Hermite interpolant tracks the
   path between the nodes as well (errors ~1e-12 m on the built-in paths).

Failures raise :class:`~opvc_codegen.errors.UnreachablePathError` (wrist point beyond the arm's
reach, near-singular Jacobian, tracking error above ``tol``, divergence) or
:class:`~opvc_codegen.errors.JointLimitError` (a joint within ``limit_margin / 2`` of a limit),
each naming the s where it happens.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import InputShapeError, JointLimitError, UnreachablePathError
from .joint_path import JointPath
from .kinematics import TipKinematics, robot_tip_kinematics, rotation_angle, rotation_error_vec
from .path import CartesianPath

#: Home configuration of the Panda (tool pointing down in front of the robot).
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclass(frozen=True)
class IkSettings:
    """Gains and tolerances of :func:`solve_ik`.

    k_e : task-error feedback gain (1/unit s); RK4 needs k_e * Δs_sub well below 2.8.
    k_n : null-space gain on -∇h (1/unit s).
    weights : w_i of the joint potential h; joint 4 (the elbow) is weighted most because its
        lower limit is the one the Panda meets when the tip comes close to the base.
    substeps : RK4 steps per node interval.
    tol : max tip position (m) / orientation (rad) error allowed at the nodes.
    sigma_min : smallest singular value of J below which the path counts as unreachable.
    chunk : node intervals integrated per CasADi call between failure checks.
    """

    k_e: float = 20.0
    k_n: float = 3.0
    weights: tuple[float, ...] = (1.0, 1.0, 1.0, 8.0, 1.0, 1.0, 1.0)
    substeps: int = 4
    tol: float = 1e-6
    sigma_min: float = 0.005
    chunk: int = 100


def joint_potential(q: ca.SX, q_min: np.ndarray, q_max: np.ndarray,
                    weights: tuple[float, ...]) -> ca.SX:
    """Joint-limit / posture potential h(q) = Σ w_i [½ d_i² - log(1 - d_i²)] (module docstring)."""
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    c = np.where(finite, 0.5 * (q_min + q_max), 0.0)
    half = np.where(finite, 0.5 * (q_max - q_min), 1.0)
    w = finite.astype(float) * np.broadcast_to(np.asarray(weights, float), c.shape)
    d = (q - ca.DM(c)) / ca.DM(half)
    return ca.dot(ca.DM(w), 0.5 * d**2 - ca.log(1 - d**2))


@dataclass(frozen=True)
class _IkFunctions:
    kin: TipKinematics
    phi: ca.Function        # (q, s) -> φ
    node: ca.Function       # (q, s) -> (φ, f'')
    step: ca.Function       # (q, s0) -> q after one node interval


def _build(kin: TipKinematics, path: CartesianPath, q_min: np.ndarray, q_max: np.ndarray,
           settings: IkSettings, ds: float) -> _IkFunctions:
    q, s = kin.q, path.s_sym
    e_p = path.p_expr - kin.p
    e_o = rotation_error_vec(ca.DM(path.R0), kin.R)
    v = ca.vertcat(path.dp_expr + settings.k_e * e_p, settings.k_e * e_o)
    g = -settings.k_n * ca.gradient(joint_potential(q, q_min, q_max, settings.weights), q)
    J = kin.J
    # φ = J⁺ v + (I - J⁺J) g = g + Jᵀ (JJᵀ)⁻¹ (v - J g): one 6x6 solve.
    phi = g + ca.mtimes(J.T, ca.solve(ca.mtimes(J, J.T), v - ca.mtimes(J, g)))
    ddq = ca.mtimes(ca.jacobian(phi, q), phi) + ca.jacobian(phi, s)
    phi_f = ca.Function("ik_phi", [q, s], [phi])
    node = ca.Function("ik_node", [q, s], [phi, ddq])
    # One node interval of `substeps` RK4 steps, expanded to SX for a fast VM.
    qm, sm = ca.MX.sym("q", q.shape[0]), ca.MX.sym("s")
    h = ds / settings.substeps
    x = qm
    for k in range(settings.substeps):
        sk = sm + k * h
        k1 = phi_f(x, sk)
        k2 = phi_f(x + 0.5 * h * k1, sk + 0.5 * h)
        k3 = phi_f(x + 0.5 * h * k2, sk + 0.5 * h)
        k4 = phi_f(x + h * k3, sk + h)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("ik_step", [qm, sm], [x]).expand()
    return _IkFunctions(kin=kin, phi=phi_f, node=node, step=step)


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
                         settings: IkSettings) -> np.ndarray:
    """q(0) by the NLP of step 1 (module docstring)."""
    q = kin.q
    e_p = kin.p - ca.DM(path.p(0.0))
    E = ca.mtimes(ca.DM(path.R0), kin.R.T)
    e_o = rotation_error_vec(ca.DM(path.R0), kin.R)
    # vee(skew) = 0 also holds for a half-turn error; tr(E) >= 1 (|angle| <= 90°) excludes it.
    g = ca.vertcat(e_p, e_o, ca.trace(E))
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-12, "ipopt.constr_viol_tol": 1e-12, "ipopt.max_iter": 500}

    def solve(lbx, ubx, f):
        solver = ca.nlpsol("ik_start", "ipopt", {"x": q, "f": f, "g": g}, opts)
        x0 = np.clip(Q_HOME, lbx, ubx)
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=[0.0] * 6 + [1.0], ubg=[0.0] * 6 + [np.inf])
        ok = solver.stats()["success"]
        return np.asarray(sol["x"]).ravel(), ok

    q0, ok = solve(lo, hi, joint_potential(q, q_min, q_max, settings.weights))
    if ok:
        q0 = _polish(kin, path, q0, 0.0)
        if np.all(np.isfinite(q0)) and np.all(q0 >= lo - 1e-9) and np.all(q0 <= hi + 1e-9):
            return q0
    # Distinguish "outside the joint box" from "outside the workspace" for the message.
    # (h is undefined outside the joint box, so this one minimises ||q - q_home||².)
    q_free, ok_free = solve(np.full(q.shape[0], -np.inf), np.full(q.shape[0], np.inf),
                            ca.sumsqr(q - ca.DM(Q_HOME)))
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
    chain = []
    j = frame.parentJoint
    while j > 0:
        chain.append(j)
        j = model.parents[j]
    chain.reverse()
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
        Joint-limit margin (rad) of the start configuration; along the path every joint must
        stay ``limit_margin / 2`` inside its limits.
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
    for key, what in (("p", "p(s)"), ("dp", "p'(s)"), ("ddp", "p''(s)")):
        vals = path._eval(key, s_grid)
        bad = ~np.all(np.isfinite(vals), axis=1)
        if bad.any():
            s_bad = s_grid[int(np.argmax(bad))]
            raise InputShapeError(f"path {path.name!r}: {what} is not finite (NaN/inf) at s={s_bad:.3f}")

    kin = robot_tip_kinematics(robot)
    # A wrist point out of reach is certain failure: before s = 0 no NLP is tried; later, the
    # integration runs up to it in case the arm fails (singular, joint limit) even earlier.
    far = _reach_check(robot, path, s_grid)
    if far is not None and far[0] == 0:
        raise far[1]
    lo, hi = q_min + limit_margin, q_max - limit_margin
    q0 = _start_configuration(kin, path, lo, hi, q_min, q_max, settings)

    ds = 1.0 / (n_points - 1)
    fns = _build(kin, path, q_min, q_max, settings, ds)
    lo_run, hi_run = q_min + 0.5 * limit_margin, q_max - 0.5 * limit_margin
    nq = q0.size
    Q = np.empty((n_points, nq))
    Q[0] = q0
    acc_cache: dict[int, ca.Function] = {}
    i0 = 0
    while True:
        # Check nodes [i0, i1], then integrate the next chunk; the checks on q0 come first.
        i1 = min(i0 + settings.chunk, n_points - 1)
        if i0 == 0:
            _check_nodes(fns, path, s_grid, Q, 0, 0, lo_run, hi_run, q_min, q_max,
                         settings, far)
        n = i1 - i0
        acc = acc_cache.get(n)
        if acc is None:
            acc = acc_cache[n] = fns.step.mapaccum("ik_acc", n)
        Q[i0 + 1:i1 + 1] = np.asarray(acc(Q[i0], s_grid[i0:i1].reshape(1, -1))).T
        _check_nodes(fns, path, s_grid, Q, i0 + 1, i1, lo_run, hi_run, q_min, q_max,
                     settings, far)
        i0 = i1
        if i0 >= n_points - 1:
            break

    node_map = fns.node.map(n_points)
    dq, ddq = node_map(Q.T, s_grid.reshape(1, -1))
    return JointPath(s=s_grid, q=Q, dq=np.asarray(dq).T, ddq=np.asarray(ddq).T)


def _check_nodes(fns: _IkFunctions, path: CartesianPath, s_grid: np.ndarray,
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
        sig = np.linalg.svd(J, compute_uv=False)[:, -1]
        sing = sig < settings.sigma_min
        if sing.any():
            k = int(np.argmax(sing))
            fails.append((k, 2, UnreachablePathError(
                f"tip path unreachable at s={s[k]:.3f}: the arm is near a singularity "
                f"(smallest Jacobian singular value {sig[k]:.2e} < {settings.sigma_min}); "
                "move the path closer to the base")))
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
