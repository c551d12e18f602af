"""Maximum-velocity curve (9), critical/tangency points, uncertainty-sensitive regions, w(s) (33).

MVC as an exact 2-variable LP
-----------------------------
At a fixed s every constraint of (3)-(5) is linear in (a, b) = (s̈, ṡ²):
torque  τmin ≤ Γ1 a + Γ2 b + G ≤ τmax, acceleration q̈min ≤ f' a + f'' b ≤ q̈max, velocity
b ≤ min_j (q̇max_j/|f'_j|)², and b ≥ 0. Writing them as rows p_r a + q_r b ≤ h_r, the largest
feasible b (the MVC ṡ_max², eq. 9) is found in closed form by Fourier–Motzkin elimination of a:
every pair of rows with p_i > 0 > p_j ("a ≤ …" against "a ≥ …") intersects in one bound on b,
rows with p = 0 bound b directly. The minimum of the upper bounds is the exact LP optimum (the
vertex where the two binding rows intersect); an empty [lower, upper] range means no (a, b ≥ 0)
exists. Fully vectorised over the sample points (n, R, R) with R ≤ 29 rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import path_dynamics
from .errors import ScenarioError
from .topp_grid import velocity_bound_b

# --------------------------------------------------------------------------------------------
# rows and the closed-form LP
# --------------------------------------------------------------------------------------------


def _rows(G1, G2, G, tau_min, tau_max, dq=None, ddq=None, ddq_min=None, ddq_max=None, b_vel=None):
    """Stack the constraints as rows p a + q b ≤ h, shapes (n, R), with their labels."""
    G1 = np.atleast_2d(np.asarray(G1, float))
    G2 = np.atleast_2d(np.asarray(G2, float))
    G = np.atleast_2d(np.asarray(G, float))
    n, nj = G1.shape
    tmax = np.broadcast_to(np.asarray(tau_max, float), (n, nj))
    tmin = np.broadcast_to(np.asarray(tau_min, float), (n, nj))
    P = [G1, -G1]
    Q = [G2, -G2]
    H = [tmax - G, G - tmin]
    labels = [f"torque joint {j + 1}" for j in range(nj)] * 2
    if dq is not None:
        dq = np.atleast_2d(np.asarray(dq, float))
        ddq = np.atleast_2d(np.asarray(ddq, float))
        amax = np.broadcast_to(np.asarray(ddq_max, float), (n, nj))
        amin = np.broadcast_to(np.asarray(-np.asarray(ddq_max) if ddq_min is None else ddq_min,
                                          float), (n, nj))
        P += [dq, -dq]
        Q += [ddq, -ddq]
        H += [amax, -amin]
        labels += [f"acceleration joint {j + 1}" for j in range(nj)] * 2
    if b_vel is not None:
        bv = np.broadcast_to(np.asarray(b_vel, float), (n,))[:, None]
        P.append(np.zeros((n, 1)))
        Q.append(np.ones((n, 1)))
        H.append(bv)
        labels.append("velocity")
    return np.hstack(P), np.hstack(Q), np.hstack(H), labels


def _fm_b_range(P, Q, H):
    """Fourier–Motzkin on rows P a + Q b ≤ H (n, R) plus b ≥ 0.

    Returns (b_lo, b_hi, arg) with b_hi = np.inf if unbounded, NaN in both if infeasible, and
    ``arg`` (n, 2) the row indices of the binding pair of b_hi (j = -1 for a single row, -1, -1
    when unbounded).
    """
    n, R = P.shape
    pos = P > 0
    neg = P < 0
    zer = ~(pos | neg)
    # Only pairs (i: p_i > 0, j: p_j < 0) bound b: per row, the p > 0 columns and the p < 0
    # columns, each in increasing order (so the first minimum is the first pair in (i, j) order),
    # padded to the widest row. The ± rows of each limit make that ~R/2 x R/2 pairs, not R x R.
    rows = np.arange(n)[:, None]
    n_pos, n_neg = pos.sum(axis=1), neg.sum(axis=1)
    mp, mn = max(int(n_pos.max(initial=0)), 1), max(int(n_neg.max(initial=0)), 1)
    Ip = np.argsort(~pos, axis=1, kind="stable")[:, :mp]
    In = np.argsort(~neg, axis=1, kind="stable")[:, :mn]
    Pi, Qi, Hi = P[rows, Ip], Q[rows, Ip], H[rows, Ip]
    Pj, Qj, Hj = P[rows, In], Q[rows, In], H[rows, In]
    # pair (i, j): b (p_i q_j − p_j q_i) ≤ p_i h_j − p_j h_i
    c = Pi[:, :, None] * Qj[:, None, :] - Pj[:, None, :] * Qi[:, :, None]
    d = Pi[:, :, None] * Hj[:, None, :] - Pj[:, None, :] * Hi[:, :, None]
    pair = (np.arange(mp) < n_pos[:, None])[:, :, None] & (np.arange(mn) < n_neg[:, None])[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = d / c
    up = np.where(pair & (c > 0), ratio, np.inf).reshape(n, mp * mn)
    lo = np.where(pair & (c < 0), ratio, -np.inf).reshape(n, mp * mn)
    bad = np.any(pair & (c == 0) & (d < 0), axis=(1, 2))
    # single rows with p = 0: q b ≤ h
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = H / Q
    up1 = np.where(zer & (Q > 0), r1, np.inf)
    lo1 = np.where(zer & (Q < 0), r1, -np.inf)
    bad |= np.any(zer & (Q == 0) & (H < 0), axis=1)
    kp = np.argmin(up, axis=1)
    i1 = np.argmin(up1, axis=1)
    up_p = up[np.arange(n), kp]
    up_1 = up1[np.arange(n), i1]
    b_hi = np.minimum(up_p, up_1)
    b_lo = np.maximum(np.maximum(lo.max(axis=1), lo1.max(axis=1)), 0.0)
    ip, jp = Ip[np.arange(n), kp // mn], In[np.arange(n), kp % mn]
    arg = np.where((up_p <= up_1)[:, None], np.stack([ip, jp], 1),
                   np.stack([i1, np.full(n, -1)], 1))
    arg[~np.isfinite(b_hi)] = -1
    infeasible = bad | (b_lo > b_hi * (1 + 1e-12) + 1e-12)
    b_hi = np.where(infeasible, np.nan, b_hi)
    b_lo = np.where(infeasible, np.nan, b_lo)
    return b_lo, b_hi, arg


def mvc_b(G1, G2, G, tau_min, tau_max, dq=None, ddq=None, ddq_min=None, ddq_max=None,
          b_vel=None, return_binding: bool = False):
    """Maximum feasible b = ṡ² (the squared MVC) per row; NaN where no (a, b ≥ 0) is feasible.

    Torque only by default (eq. 9); pass ``dq``, ``ddq`` (f', f'') and ``ddq_max`` to add the
    acceleration rows (8) and ``b_vel`` for the velocity bound (7). With ``return_binding`` also
    the labels of the two rows that intersect at the optimum.
    """
    P, Q, H, labels = _rows(G1, G2, G, tau_min, tau_max, dq, ddq, ddq_min, ddq_max, b_vel)
    _, b_hi, arg = _fm_b_range(P, Q, H)
    if not return_binding:
        return b_hi
    names = [(labels[i] if i >= 0 else "", labels[j] if j >= 0 else "") for i, j in arg]
    return b_hi, names


def accel_bounds(G1, G2, G, tau_min, tau_max, b, dq=None, ddq=None, ddq_min=None, ddq_max=None):
    """Admissible s̈ interval [s̈_min, s̈_max] (eq. 6, plus (8) if f', f'' given) at ṡ² = b."""
    P, Q, H, _ = _rows(G1, G2, G, tau_min, tau_max, dq, ddq, ddq_min, ddq_max)
    rhs = H - Q * np.asarray(b, float).reshape(-1, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = rhs / P
    a_max = np.where(P > 0, r, np.inf).min(axis=1)
    a_min = np.where(P < 0, r, -np.inf).max(axis=1)
    return a_min, a_max


# --------------------------------------------------------------------------------------------
# MVC along a joint path
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MVC:
    """ṡ_max(s) on the samples ``s``: torque-only (9) and combined with (7), (8)."""

    s: np.ndarray
    s_dot_max_torque: np.ndarray
    s_dot_max: np.ndarray
    binding_torque: list
    binding: list


def compute_mvc(robot, joint_path, s) -> MVC:
    """Torque-only MVC (9) and the combined one (with (7) and (8)) at the samples ``s``."""
    ss = np.atleast_1d(np.asarray(s, float))
    d = path_dynamics(robot, joint_path, ss, with_mass_matrix=False)
    lim = robot.limits
    bt, nt = mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, return_binding=True)
    bv = velocity_bound_b(d.dq, lim.dq_max, cap=np.inf)
    bc, nc = mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, dq=d.dq, ddq=d.ddq,
                   ddq_max=lim.ddq_max, b_vel=bv, return_binding=True)
    vel_joint = np.argmin(np.where(d.dq != 0, lim.dq_max / np.abs(np.where(d.dq != 0, d.dq, 1)),
                                   np.inf), axis=1)
    nc = [tuple(f"velocity joint {vel_joint[i] + 1}" if x == "velocity" else x for x in pr)
          for i, pr in enumerate(nc)]
    with np.errstate(invalid="ignore"):
        return MVC(s=ss, s_dot_max_torque=np.sqrt(bt), s_dot_max=np.sqrt(bc),
                   binding_torque=nt, binding=nc)


def torque_mvc(robot, joint_path, s) -> np.ndarray:
    """Torque-only ṡ_max(s) of eq. (9) (NaN where infeasible, inf where unbounded)."""
    return compute_mvc(robot, joint_path, s).s_dot_max_torque


def combined_mvc(robot, joint_path, s) -> np.ndarray:
    """ṡ_max(s) with torque (3), joint velocity (4)/(7) and joint acceleration (5)/(8) limits."""
    return compute_mvc(robot, joint_path, s).s_dot_max


# --------------------------------------------------------------------------------------------
# binding constraints and critical / tangency points of a profile
# --------------------------------------------------------------------------------------------


def binding_constraints(profile, robot=None, joint_path=None, rtol: float = 1e-4) -> list[str]:
    """Per grid interval k, the constraint of the profile that binds there (for reporting).

    ``"velocity joint j"`` if b reaches the joint-velocity bound at a node of the interval, else
    the tightest of ``"torque joint j"`` / ``"acceleration joint j"`` at the midpoint if its
    normalised slack is below ``rtol``, else ``"none"``.
    """
    robot = profile.robot if robot is None else robot
    joint_path = profile.joint_path if joint_path is None else joint_path
    lim = robot.limits
    sm, tau = profile.torque_on(robot, joint_path)
    _, dqm, ddqm = joint_path.eval(sm)
    qdd = dqm * profile.a[:, None] + ddqm * profile.s_dot_sq(sm)[:, None]
    st = np.minimum(lim.tau_max - tau, tau - lim.tau_min) / lim.tau_max
    sa = (lim.ddq_max - np.abs(qdd)) / lim.ddq_max
    _, dqn, _ = joint_path.eval(profile.s)
    with np.errstate(divide="ignore", invalid="ignore"):
        vel_ratio = np.abs(dqn) * np.sqrt(profile.b)[:, None] / lim.dq_max  # 1 on the bound
    vj = np.argmax(vel_ratio, axis=1)
    vmax = vel_ratio.max(axis=1)
    out = []
    for k in range(profile.K):
        node = k if vmax[k] >= vmax[k + 1] else k + 1
        if vmax[node] >= 1 - rtol:
            out.append(f"velocity joint {vj[node] + 1}")
            continue
        jt, ja = int(np.argmin(st[k])), int(np.argmin(sa[k]))
        if min(st[k, jt], sa[k, ja]) > rtol:
            out.append("none")
        elif st[k, jt] <= sa[k, ja]:
            out.append(f"torque joint {jt + 1}")
        else:
            out.append(f"acceleration joint {ja + 1}")
    return out


def binding_summary(profile, robot=None, joint_path=None, rtol: float = 1e-4) -> list[tuple]:
    """Runs of equal :func:`binding_constraints` labels as (s0, s1, label)."""
    labels = binding_constraints(profile, robot, joint_path, rtol)
    out = []
    k0 = 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[k0]:
            out.append((float(profile.s[k0]), float(profile.s[k]), labels[k0]))
            k0 = k
    return out


def contact_ratio(profile, robot, joint_path, s0: float, half: float, n: int = 41) -> float:
    """max b_r(s)/ṡ_max²(s) over [s0 − half, s0 + half] (combined MVC): 1 where the profile
    touches the MVC.

    Sampled at ``n`` points, then again at ``n`` points across the two samples beside the best
    one: at a sharp MVC corner (the zig-zag's reversals) the vertex falls between the TOPP nodes
    and the ratio at the nodes beside it is as low as 0.65 although the profile meets the curve.
    """
    def ratio(ss):
        ss = np.clip(ss, 0.0, 1.0)
        bm = compute_mvc(robot, joint_path, ss).s_dot_max ** 2
        b = profile.s_dot_sq(ss)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(bm > 0, b / bm, np.where(b > 0, np.inf, 0.0))
        return ss, np.nan_to_num(r, nan=0.0)

    ss, r = ratio(np.linspace(s0 - half, s0 + half, n))
    step = 2 * half / (n - 1)
    c = ss[int(np.argmax(r))]
    _, r2 = ratio(np.linspace(c - step, c + step, n))
    return float(max(r.max(), r2.max()))


def critical_points(profile, robot=None, joint_path=None, rtol: float = 2e-3,
                    min_arc: float = 0.01, cluster: float = 0.01,
                    delta: float = 0.002, contact_rtol: float = 0.01) -> list[dict]:
    """Critical and tangency points of the profile (classical sense: Bobrow, Pfeiffer–Johanni).

    These are the points where the profile touches the MVC (the combined one: (9) with (7),
    (8) — the curve the TOPP respects; on the built-in Panda the cylinder's contacts are with
    its acceleration part, torque at 94 % of the limit there) in isolation. Candidates:
    (i) the deceleration → acceleration switches (s̈_r changes sign from − to +): a
    time-optimal profile leaves a maximum-deceleration arc for a maximum-acceleration arc only on
    the MVC; (ii) local maxima of b_r/ṡ_max² at the nodes within ``contact_rtol`` of 1, which
    catches a profile that brushes a corner of the MVC while decelerating on both sides (no sign
    change). Candidates closer than ``cluster`` are one point, located at the node nearest the
    MVC. A candidate is a point only if the profile really meets the MVC:
    :func:`contact_ratio` over ± two grid intervals ≥ 1 − ``contact_rtol``; a switch below the
    MVC (e.g. ṡ passing through a minimum while s̈_max crosses 0 on a torque arc) is reported as
    ``"switch"`` instead. A point is ``"critical"`` where the combined MVC has a corner there (its
    slope jumps from falling to rising by more than 2 % of ṡ_max² over ``delta`` — a
    singular/discontinuity point where the binding constraint changes), ``"tangency"`` where the
    MVC is smooth and the profile touches it tangentially. Switches inside an MVC arc longer than
    ``min_arc`` (the profile rides the curve there, typically b = (q̇max/|f'|)²: not an isolated
    contact) are not points of this kind; the arc's ends are reported (``"arc_entry"``,
    ``"arc_exit"``), and acceleration → deceleration ``"switch"`` points below the MVC. Each
    entry is {"s", "type", "constraint"} (the MVC's binding rows there).
    """
    robot = profile.robot if robot is None else robot
    joint_path = profile.joint_path if joint_path is None else joint_path
    s, b, a, K = profile.s, profile.b, profile.a, profile.K
    m = compute_mvc(robot, joint_path, s)
    bm = m.s_dot_max ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        touch = (b >= (1 - rtol) * bm) & (b > 0)
        ratio_all = np.where(bm > 0, b / bm, 0.0)
    ratio_all = np.nan_to_num(ratio_all, nan=0.0)
    touch[0] = touch[-1] = False
    on_arc = np.zeros(K + 1, bool)
    pts: list[dict] = []

    def binding(k: int) -> str:
        return " & ".join(x for x in m.binding[k] if x)

    k = 1
    while k < K:                      # runs of nodes on the MVC: arcs
        if not touch[k]:
            k += 1
            continue
        k0 = k
        while k + 1 < K and touch[k + 1]:
            k += 1
        if s[k] - s[k0] > min_arc:
            on_arc[k0:k + 1] = True
            mid = binding(k0 + (k - k0) // 2)
            pts.append({"s": float(s[k0]), "type": "arc_entry", "constraint": mid})
            pts.append({"s": float(s[k]), "type": "arc_exit", "constraint": mid})
        k += 1

    sw = set(int(k) for k in np.flatnonzero((a[:-1] < 0) & (a[1:] >= 0)) + 1)  # decel -> accel
    r = ratio_all
    peaks = np.flatnonzero((r[1:-1] >= r[:-2]) & (r[1:-1] >= r[2:])
                           & (r[1:-1] >= 1 - contact_rtol)) + 1          # brushing the MVC
    cand = sorted(k for k in sw.union(int(k) for k in peaks) if 0 < k < K and not on_arc[k])
    groups: list[list[int]] = []
    for k in cand:
        if groups and s[k] - s[groups[-1][-1]] <= cluster:
            groups[-1].append(k)
        else:
            groups.append([k])
    h = float(np.max(np.diff(s)))
    for g in groups:
        kk = int(g[int(np.argmax(r[g]))])
        sk = float(s[kk])
        if contact_ratio(profile, robot, joint_path, sk, 2 * h) < 1 - contact_rtol:
            if any(k in sw for k in g):
                pts.append({"s": sk, "type": "switch", "constraint": ""})
            continue
        probe = np.clip(sk + delta * np.array([-2.0, -1.0, 1.0, 2.0]), 0.0, 1.0)
        bp = compute_mvc(robot, joint_path, probe).s_dot_max ** 2
        slope_l, slope_r = (bp[1] - bp[0]) / delta, (bp[3] - bp[2]) / delta
        corner = slope_l < 0 < slope_r and (slope_r - slope_l) * delta > 0.02 * max(bm[kk], b[kk])
        pts.append({"s": sk, "type": "critical" if corner else "tangency",
                    "constraint": binding(kk)})
    up = np.flatnonzero((a[:-1] > 0) & (a[1:] < 0)) + 1          # accel -> decel below the MVC
    contacts = np.array([p["s"] for p in pts if p["type"] in ("critical", "tangency", "switch")])
    for k in up:
        near = contacts.size and np.abs(contacts - s[k]).min() <= cluster
        if not (near or touch[k] or touch[k - 1] or touch[min(k + 1, K)]):
            pts.append({"s": float(s[k]), "type": "switch", "constraint": ""})
    pts.sort(key=lambda p: p["s"])
    return pts


def contact_points(points) -> list[float]:
    """The s of the critical and tangency points among :func:`critical_points`' entries."""
    return [float(p["s"]) for p in points if p["type"] in ("critical", "tangency")]


# --------------------------------------------------------------------------------------------
# uncertainty-sensitive regions and the weighting function
# --------------------------------------------------------------------------------------------


def _runs(s: np.ndarray, flag: np.ndarray, merge_gap: float) -> list[list[float]]:
    """Contiguous runs of True in ``flag`` over samples ``s`` as [s0, s1], merging small gaps."""
    out: list[list[float]] = []
    idx = np.flatnonzero(flag)
    if idx.size == 0:
        return out
    start = prev = idx[0]
    for i in idx[1:]:
        if i != prev + 1 and s[i] - s[prev] > merge_gap:
            out.append([float(s[start]), float(s[prev])])
            start = i
        prev = i
    out.append([float(s[start]), float(s[prev])])
    return out


def _profile_samples(profile) -> np.ndarray:
    ss = np.empty(2 * profile.s.size - 1)
    ss[0::2] = profile.s
    ss[1::2] = 0.5 * (profile.s[:-1] + profile.s[1:])
    return ss


def torque_ratio(profile, robot=None, joint_path=None, s=None) -> tuple[np.ndarray, np.ndarray]:
    """(s, max_j τ_j/τlim_j) of the profile's torque on ``robot`` (1 = on a torque limit)."""
    robot = profile.robot if robot is None else robot
    joint_path = profile.joint_path if joint_path is None else joint_path
    ss = _profile_samples(profile) if s is None else np.asarray(s, float)
    _, tau = profile.torque_on(robot, joint_path, ss)
    lim = robot.limits
    r = np.maximum(tau / lim.tau_max, tau / lim.tau_min)
    return ss, r.max(axis=1)


def critical_regions(profile, robot=None, joint_path=None, eps: float = 0.1,
                     merge_gap: float = 0.005, criterion: str = "torque",
                     margin: float = 0.0) -> list[tuple[float, float]]:
    """Mass-uncertainty-sensitive path segments of the nominal profile, as (s0, s1).

    Criterion (default ``"torque"``): s is flagged where the nominal profile violates the limits
    of a model whose masses are ×(1+ε) — equivalently (the dynamics are linear in the inertial
    parameters, so every term of τ = Γ1 s̈ + Γ2 ṡ² + G scales by 1+ε) where its nominal torque
    exceeds the limits divided by (1+ε): τ_j(s) > τmax_j/(1+ε) or τ_j(s) < τmin_j/(1+ε) for some
    joint j. ``"mvc"``: the weaker test ṡ_r(s) > ṡ_max(s) of the torque-only MVC (9) computed with
    the limits divided by (1+ε) (no s̈ at all would do there; the "torque" test also flags points
    where only the profile's own s̈ is infeasible). Joint-velocity arcs, where the torque has
    margin, are not flagged: mass errors do not move velocity limits. Evaluated exactly (RNEA) at
    the grid nodes and midpoints; runs closer than ``merge_gap`` are merged.

    ``margin`` (default 0) additionally reserves a fraction of the limits for the feedback term
    B̂Δv of (22): the limits are multiplied by (1 − margin) before the test.
    """
    if not (np.isfinite(eps) and eps >= 0):
        raise ScenarioError(f"eps must be a finite number >= 0, got {eps!r}")
    if not (np.isfinite(margin) and 0 <= margin < 1):
        raise ScenarioError(f"margin must be in [0, 1), got {margin!r}")
    scale = (1 + eps) / (1 - margin)
    robot = profile.robot if robot is None else robot
    joint_path = profile.joint_path if joint_path is None else joint_path
    if criterion == "torque":
        ss, r = torque_ratio(profile, robot, joint_path)
        flag = r * scale > 1
    elif criterion == "mvc":
        ss = _profile_samples(profile)
        d = path_dynamics(robot, joint_path, ss, with_mass_matrix=False)
        lim = robot.limits
        bt = mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min / scale, lim.tau_max / scale)
        with np.errstate(invalid="ignore"):
            flag = ~(profile.s_dot_sq(ss) <= bt)
    else:
        raise ScenarioError(f"criterion must be 'torque' or 'mvc', got {criterion!r}")
    return [(a, b) for a, b in _runs(ss, flag, merge_gap)]


def infeasible_regions(profile, true_robot, joint_path=None, merge_gap: float = 0.005,
                       tol: float = 1e-9) -> list[list[float]]:
    """Where the nominal profile is infeasible on ``true_robot``: its torque on that model leaves
    the limits, or ṡ_r exceeds that model's torque-only MVC (9). Returns [[s0, s1], ...]."""
    joint_path = profile.joint_path if joint_path is None else joint_path
    ss, r = torque_ratio(profile, true_robot, joint_path)
    m = compute_mvc(true_robot, joint_path, ss)
    b_r = profile.s_dot_sq(ss)
    bt = m.s_dot_max_torque ** 2
    with np.errstate(invalid="ignore"):
        over_mvc = ~(b_r <= bt * (1 + tol))  # NaN (no feasible point) counts as infeasible
    return _runs(ss, (r > 1 + tol) | over_mvc, merge_gap)


def weighting_regions(regions) -> list[tuple[float, float]]:
    """The critical regions that w(s) of eq. (33) weights: all but one that begins at s = 0.

    Such a region is the departure from rest on a torque limit (the boundary condition
    ṡ(0) = 0 of (25)), neither a critical nor a tangency point, and with ṡ ≈ 0 there is no risk
    of a bound inversion. Measured on the cylinder (masses ×1.1, Table II parameters):
    weighting it keeps γ̂_opt from recovering after the start-up transient and costs Δp_true
    3.9 % instead of 2.2 %, with no inversion either way; the other regions, the final braking
    included, are needed (without the last one inversions appear at s > 0.98).
    """
    return [(float(a), float(b)) for a, b in regions if a > 0.0]


DEFAULT_DILATION = (0.02, 0.01)


def weighting(s, regions, w_low: float, w_high: float, dilation=DEFAULT_DILATION) -> np.ndarray:
    """w(s) ∈ {w_l, w_h} of eq. (33): w_h on the regions dilated by ``dilation``, w_l elsewhere.

    ``dilation`` = (before, after) or a scalar for both. Default (0.02, 0.01): the OPVC horizon
    is Δs = 0.04 sampled at N = 5 points δs = 0.01 apart and (33) averages w over them; starting
    w_h 0.02 (half a horizon) before a region makes the horizon-average weight reach 3/5·w_h as
    soon as the region itself enters the horizon and w_h before the controller reaches it, and
    every w_h segment is then longer than δs (the paper's remark under Table II). 0.01 after
    keeps γ from springing back while the last horizon points are still in the region.
    Vectorised: a scalar or an array of s; cheap (one comparison per region).
    """
    before, after = (dilation, dilation) if np.ndim(dilation) == 0 else dilation
    ss = np.asarray(s, float)
    hit = np.zeros(ss.shape, bool)
    for r0, r1 in regions:
        hit |= (ss >= r0 - before) & (ss <= r1 + after)
    out = np.where(hit, w_high, w_low)
    return out if out.ndim else float(out)


# --------------------------------------------------------------------------------------------
# which rule places w_high: the infeasibility margin (default) or the paper's points
# --------------------------------------------------------------------------------------------

#: ``[critical] criterion`` values. ``"margin"``: w_high on the critical regions of
#: :func:`critical_regions` (where the nominal profile leaves the limits divided by 1 + ε),
#: dilated by :data:`DEFAULT_DILATION` — this project's rule and the default. ``"points"``: the
#: paper's rule (Sec. III, under eq. (36)): w_h "when near the critical and tangency points",
#: i.e. within ± ``halfwidth`` in s of every point :func:`contact_points` finds.
WEIGHTING_CRITERIA = ("margin", "points")

#: Default ``[critical] halfwidth`` of the "points" rule (in s). 0.02 = Δs/2 of Table II
#: (Δs = 4 %, N = 5, δs = 0.01): the w_h segment, 0.04 long, is four times δs, which the paper
#: asks for ("δs should be smaller than the segment length where w_h is applied, to ensure that
#: the average weighting remains high when a critical point is within the horizon"); when the
#: point enters the horizon 3 of its 5 samples are already in the segment (the same 3/5·w_h as the
#: margin rule's 0.02 ahead, :data:`DEFAULT_DILATION`) and the average stays ≥ 2/5·w_h while the
#: point is anywhere in it. With Table IV's Δs = 6 % (δs = 0.015) the segment is still 2.7 δs.
DEFAULT_HALFWIDTH = 0.02


def check_weighting_rule(criterion: str, halfwidth: float) -> None:
    """Raise :class:`ScenarioError` for an unknown criterion or a halfwidth outside (0, 0.5)."""
    if criterion not in WEIGHTING_CRITERIA:
        raise ScenarioError(f"unknown criterion {criterion!r}; choose one of "
                            f"{', '.join(WEIGHTING_CRITERIA)}")
    if not (np.isfinite(halfwidth) and 0.0 < halfwidth < 0.5):
        raise ScenarioError(f"halfwidth must be in (0, 0.5) (a half-length in s), got {halfwidth!r}")


def point_regions(points_s, halfwidth: float = DEFAULT_HALFWIDTH) -> list[tuple[float, float]]:
    """[p − halfwidth, p + halfwidth] ∩ [0, 1] around every point, overlapping ones merged: where
    the paper's rule puts w_h (eq. 33). An empty list if there is no point."""
    check_weighting_rule("points", halfwidth)
    out: list[list[float]] = []
    for p in sorted(float(x) for x in points_s):
        lo, hi = max(p - halfwidth, 0.0), min(p + halfwidth, 1.0)
        if out and lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]
