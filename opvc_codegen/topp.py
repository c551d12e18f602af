"""Convex time-optimal path parameterization (Verscheure et al.), eqs. (23)-(27) with Δv = 0.

Discretisation on K intervals of a grid s_0 = 0 < s_1 < ... < s_K = 1:

* b_k = ṡ²(s_k) at the K+1 nodes, with b_0 = b_K = 0 (eq. 25) fixed, not decision variables;
* a_k = s̈ on interval k (constant), b_{k+1} − b_k = 2 a_k Δs_k  ((ṡ²)' = 2 s̈, eq. 25),
  so b is linear in s on each interval;
* torque (3)/(26) and joint acceleration (5)/(27) at the interval midpoints, with
  b = (b_k + b_{k+1})/2 and Γ1, Γ2, G, f', f'' evaluated at the midpoint;
* joint velocity (4) at the interior nodes: b_k ≤ min_j (q̇max_j / |f'_j(s_k)|)²;
* objective Σ_k 2Δs_k / (√b_k + √b_{k+1}), the exact traversal time of the piecewise-linear b.

The objective is convex in b (1/(concave positive)), the constraints are linear: a convex NLP.
Because b_0 = b_K = 0 are constants, the only square roots of decision variables are of interior
b_k, which IPOPT keeps strictly positive (simple bound b_k ≥ 0 handled by the barrier), so every
function evaluated by the solver is smooth at its iterates.

The NLP is built symbolically in CasADi with all grid data in the parameter vector
(:func:`topp_nlp`, :func:`pack_parameters`), so a single solver (or generated C) serves every path
with the same K. Decision vector, stage-wise: x = [a_0, b_1, a_1, b_2, ..., b_{K-1}, a_{K-1}].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from .dynamics import PathDynamics, path_dynamics
from .errors import InputShapeError, ScenarioError, ToppInfeasibleError

N_STAGE_PARAMS_PER_JOINT = 5  # Γ1, Γ2, G, f', f'' at the midpoint
B_CAP = 1.0e6  # cap on the velocity bound of b where f' = 0 (no velocity limit)
MIN_INTERVALS = 10


def stage_param_count(n: int) -> int:
    return 1 + N_STAGE_PARAMS_PER_JOINT * n + 1  # Δs_k, data, bmax at node k+1


def global_param_count(n: int) -> int:
    return 4 * n  # tau_max, tau_min, ddq_max, ddq_min


def check_K(K) -> int:
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)):
        raise ScenarioError(f"TOPP grid size K must be an integer >= {MIN_INTERVALS}, got {K!r}")
    if K < MIN_INTERVALS:
        raise ScenarioError(
            f"TOPP grid size K={K} is too small; use K >= {MIN_INTERVALS} (e.g. 1000)"
        )
    return int(K)


# --------------------------------------------------------------------------------------------
# Grid data and symbolic NLP
# --------------------------------------------------------------------------------------------


class GridShape:
    """K, n and Δs of a grid with nodes ``s`` (K+1,) and midpoint data ``Gamma1`` (K, n)."""

    s: np.ndarray
    Gamma1: np.ndarray

    @property
    def K(self) -> int:
        return self.s.size - 1

    @property
    def n(self) -> int:
        return self.Gamma1.shape[1]

    @property
    def ds(self) -> np.ndarray:
        return np.diff(self.s)


@dataclass(frozen=True)
class ToppGrid(GridShape):
    """Numeric data of the discretised problem (all that enters the parameter vector)."""

    s: np.ndarray  # (K+1,) nodes
    s_mid: np.ndarray  # (K,) midpoints
    Gamma1: np.ndarray  # (K, n) at midpoints
    Gamma2: np.ndarray
    G: np.ndarray
    dq: np.ndarray  # f' at midpoints
    ddq: np.ndarray  # f'' at midpoints
    b_max_nodes: np.ndarray  # (K+1,) joint-velocity bound of b at the nodes (capped)
    tau_max: np.ndarray
    tau_min: np.ndarray
    ddq_max: np.ndarray
    ddq_min: np.ndarray
    dyn_mid: PathDynamics | None = None
    dq_nodes: np.ndarray | None = None


def velocity_bound_b(dq: np.ndarray, dq_max: np.ndarray, dq_min: np.ndarray | None = None,
                     cap: float = B_CAP) -> np.ndarray:
    """min_j (q̇lim_j / |f'_j|)² per row of ``dq`` (n, n_j) (eq. 4 → bound on b = ṡ²), capped."""
    dq = np.atleast_2d(dq)
    dq_min = -dq_max if dq_min is None else dq_min
    lim = np.where(dq > 0, dq_max, np.where(dq < 0, -dq_min, np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(dq != 0, lim / np.abs(dq), np.inf)
    return np.minimum(np.min(r, axis=1) ** 2, cap)


def make_grid(robot, joint_path, K: int = 1000) -> ToppGrid:
    """Uniform grid of K intervals on the joint path's s range with the data of (23)-(27)."""
    K = check_K(K)
    s0, s1 = float(joint_path.s[0]), float(joint_path.s[-1])
    s = np.linspace(s0, s1, K + 1)
    s_mid = 0.5 * (s[:-1] + s[1:])
    dyn = path_dynamics(robot, joint_path, s_mid, with_mass_matrix=False)
    _, dq_nodes, _ = joint_path.eval(s)
    lim = robot.limits
    bmax = velocity_bound_b(dq_nodes, lim.dq_max)
    return ToppGrid(
        s=s, s_mid=s_mid, Gamma1=dyn.Gamma1, Gamma2=dyn.Gamma2, G=dyn.G, dq=dyn.dq, ddq=dyn.ddq,
        b_max_nodes=bmax, tau_max=np.asarray(lim.tau_max, float),
        tau_min=np.asarray(lim.tau_min, float), ddq_max=np.asarray(lim.ddq_max, float),
        ddq_min=-np.asarray(lim.ddq_max, float), dyn_mid=dyn, dq_nodes=dq_nodes,
    )


def pack_parameters(grid: ToppGrid) -> np.ndarray:
    """Grid data → parameter vector of :func:`topp_nlp` (stage-major, then the global limits).

    Stage k (k = 0..K-1) holds [Δs_k, Γ1(7), Γ2(7), G(7), f'(7), f''(7), bmax_{k+1}] of its
    midpoint (bmax_K is a dummy 0); then τmax, τmin, q̈max, q̈min (7 each).
    """
    K, n = grid.K, grid.n
    bnext = np.append(grid.b_max_nodes[1:K], 0.0)
    stage = np.column_stack([grid.ds, grid.Gamma1, grid.Gamma2, grid.G, grid.dq, grid.ddq, bnext])
    assert stage.shape == (K, stage_param_count(n))
    glob = np.concatenate([grid.tau_max, grid.tau_min, grid.ddq_max, grid.ddq_min])
    p = np.concatenate([stage.ravel(), glob])
    if not np.all(np.isfinite(p)):
        raise InputShapeError("TOPP parameters have non-finite entries (check the joint path)")
    return p


@dataclass
class ToppNLP:
    """Symbolic NLP  min f(x; p)  s.t. lbg <= g(x; p) <= ubg, lbx <= x <= ubx."""

    K: int
    n: int
    x: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    g_labels: list[str] = field(default_factory=list)
    n_g_per_stage: int = 0

    def as_dict(self) -> dict[str, ca.SX]:
        """The ``{'x', 'p', 'f', 'g'}`` dict for ``casadi.nlpsol``."""
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    def pack_x(self, b: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(b at K+1 nodes, a on K intervals) → decision vector."""
        x = np.empty(2 * self.K - 1)
        x[0::2] = a
        x[1::2] = np.asarray(b)[1:-1]
        return x

    def unpack_x(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Decision vector → (b (K+1,) with b_0 = b_K = 0, a (K,))."""
        x = np.asarray(x, float).ravel()
        b = np.zeros(self.K + 1)
        b[1:-1] = x[1::2]
        return b, x[0::2].copy()


@lru_cache(maxsize=8)
def topp_nlp(K: int, n: int = 7) -> ToppNLP:
    """The symbolic discretised TOPP (23)-(27), Δv = 0, for K intervals and n joints.

    Constraints per stage k, with constant bounds (all data are in p):
    [b_{k+1} − b_k − 2Δs_k a_k = 0,
     −1 ≤ (τ − τc)/τr ≤ 1 (n),  −1 ≤ (q̈ − q̈c)/q̈r ≤ 1 (n),
     b_{k+1} − bmax_{k+1} ≤ 0 (omitted for the last stage)]
    with τ = Γ1 a_k + Γ2 b̄ + G, q̈ = f' a_k + f'' b̄, b̄ = (b_k + b_{k+1})/2 at the midpoint and
    τc, τr (q̈c, q̈r) the centre and half-range of the limits. Simple bounds: b_k ≥ 0.
    """
    K = check_K(K)
    nsp = stage_param_count(n)
    x = ca.SX.sym("x", 2 * K - 1)
    p = ca.SX.sym("p", nsp * K + global_param_count(n))
    a = x[0::2].T  # 1 x K
    b_int = x[1::2].T  # 1 x (K-1)
    zero = ca.SX.zeros(1, 1)
    b_lo = ca.horzcat(zero, b_int)  # b_k, k = 0..K-1
    b_hi = ca.horzcat(b_int, zero)  # b_{k+1}
    P = ca.reshape(p[: nsp * K], nsp, K)  # column k = stage k
    ds = P[0, :]
    off = 1
    blocks = []
    for _ in range(N_STAGE_PARAMS_PER_JOINT):
        blocks.append(P[off:off + n, :])
        off += n
    G1, G2, Gg, dq, ddq = blocks
    bmax_next = P[off, :]
    gp = p[nsp * K:]
    tau_max, tau_min = gp[0:n], gp[n:2 * n]
    ddq_max, ddq_min = gp[2 * n:3 * n], gp[3 * n:4 * n]
    bm = 0.5 * (b_lo + b_hi)
    A = ca.repmat(a, n, 1)
    Bm = ca.repmat(bm, n, 1)
    tau = G1 * A + G2 * Bm + Gg
    qdd = dq * A + ddq * Bm
    dyn = b_hi - b_lo - 2 * ds * a
    # two-sided rows normalised to [-1, 1]: one IPOPT slack per row and O(1) scaling
    tc, tr = 0.5 * (tau_max + tau_min), 0.5 * (tau_max - tau_min)
    ac, ar = 0.5 * (ddq_max + ddq_min), 0.5 * (ddq_max - ddq_min)
    rows = ca.vertcat(
        dyn,
        (tau - ca.repmat(tc, 1, K)) / ca.repmat(tr, 1, K),
        (qdd - ca.repmat(ac, 1, K)) / ca.repmat(ar, 1, K),
        b_hi - bmax_next,
    )
    n_rows = rows.shape[0]
    g = ca.vec(rows)[:-1]  # drop the velocity row of the last stage (b_K = 0 is fixed)
    # Objective: exact time of the piecewise-linear b; the k = 0 and k = K-1 terms only take the
    # square root of an interior node.
    sq = ca.sqrt(b_int)
    denom = ca.horzcat(zero, sq) + ca.horzcat(sq, zero)
    f = ca.sum2(2 * ds / denom)
    lbg_stage = np.concatenate([[0.0], np.full(2 * n, -1.0), [-np.inf]])
    ubg_stage = np.concatenate([[0.0], np.full(2 * n, 1.0), [0.0]])
    lbg = np.tile(lbg_stage, K)[:-1]
    ubg = np.tile(ubg_stage, K)[:-1]
    lbx = np.tile([-np.inf, 0.0], K)[:-1]
    ubx = np.full(2 * K - 1, np.inf)
    labels_stage = (["dynamics"]
                    + [f"torque joint {j + 1}" for j in range(n)]
                    + [f"acceleration joint {j + 1}" for j in range(n)]
                    + ["velocity (next node)"])
    labels = [f"stage {k}: {lab}" for k in range(K) for lab in labels_stage][:-1]
    return ToppNLP(K=K, n=n, x=x, p=p, f=f, g=g, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx,
                   g_labels=labels, n_g_per_stage=n_rows)


IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-10,
    "ipopt.constr_viol_tol": 1e-9,
    "ipopt.max_iter": 500,
    "ipopt.mu_strategy": "monotone",  # adaptive costs ~1.5x more here (extra solves per iteration)
    "ipopt.linear_solver": "mumps",
    # keep the interior b_k strictly positive (fraction-to-boundary rule): √b_k in the objective
    # is then always evaluated at b_k > 0; IPOPT's default relaxes bounds by 1e-8.
    "ipopt.bound_relax_factor": 0.0,
}


@lru_cache(maxsize=4)
def _ipopt_solver(K: int, n: int) -> ca.Function:
    nlp = topp_nlp(K, n)
    return ca.nlpsol(f"topp_K{K}", "ipopt", nlp.as_dict(), dict(IPOPT_OPTIONS))


# --------------------------------------------------------------------------------------------
# Profile
# --------------------------------------------------------------------------------------------


@dataclass
class ToppProfile:
    """Solution of (23)-(27) with Δv = 0 and cheap vectorised queries (tables on the grid).

    ``s`` (K+1,), ``b`` = ṡ² at the nodes, ``a`` = s̈ per interval (K,), b linear on each
    interval. The tables of Γ1, Γ2, G, B hold the nodes and midpoints (2K+1 points) and are
    interpolated linearly; queries accept scalars or arrays and return (..., 7) arrays.
    """

    s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    T: float
    solve_time_s: float
    status: str
    robot: Any = None
    joint_path: Any = None
    grid: ToppGrid | None = None
    max_violation: float = 0.0
    iterations: int = 0
    setup_time_s: float = 0.0
    t_nodes: np.ndarray = field(init=False, repr=False)
    _tab_s: np.ndarray = field(init=False, repr=False)
    _tab_G1: np.ndarray = field(init=False, repr=False)
    _tab_G2: np.ndarray = field(init=False, repr=False)
    _tab_G: np.ndarray = field(init=False, repr=False)
    _tab_B: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.s = np.asarray(self.s, float)
        self.b = np.maximum(np.asarray(self.b, float), 0.0)
        self.a = np.asarray(self.a, float)
        sq = np.sqrt(self.b)
        dt = 2 * np.diff(self.s) / np.maximum(sq[:-1] + sq[1:], 1e-300)
        self.t_nodes = np.concatenate([[0.0], np.cumsum(dt)])
        self._s0, self._s1 = float(self.s[0]), float(self.s[-1])
        h = np.diff(self.s)
        # uniform grid: locate an s by arithmetic instead of a binary search
        self._uniform = bool(np.allclose(h, h[0], rtol=1e-12, atol=0))
        self._inv_h = 1.0 / h[0]
        if self.robot is not None and self.joint_path is not None:
            tab_s = np.empty(2 * self.s.size - 1)
            tab_s[0::2] = self.s
            tab_s[1::2] = 0.5 * (self.s[:-1] + self.s[1:])
            d = path_dynamics(self.robot, self.joint_path, tab_s, with_mass_matrix=True)
            self._tab_s = tab_s
            self._tab_G1, self._tab_G2, self._tab_G, self._tab_B = d.Gamma1, d.Gamma2, d.G, d.B
            # slopes per table interval (value at i + w * slope)
            self._d_G1 = np.diff(d.Gamma1, axis=0)
            self._d_G2 = np.diff(d.Gamma2, axis=0)
            self._d_G = np.diff(d.G, axis=0)
            self._d_B = np.diff(d.B, axis=0)

    # -- locating s ----------------------------------------------------------------------
    @property
    def K(self) -> int:
        return self.s.size - 1

    def _locate(self, s):
        """(clamped s, profile interval k, table interval i, table weight w)."""
        ss = np.minimum(np.maximum(np.asarray(s, float), self._s0), self._s1)
        K = self.s.size - 1
        if self._uniform:
            x = (ss - self._s0) * self._inv_h
            k = np.minimum(x.astype(np.intp), K - 1)
            x2 = 2.0 * x
            i = np.minimum(x2.astype(np.intp), 2 * K - 1)
            w = x2 - i
        else:
            k = np.clip(np.searchsorted(self.s, ss, side="right") - 1, 0, K - 1)
            i = np.clip(np.searchsorted(self._tab_s, ss, side="right") - 1, 0, 2 * K - 1) \
                if hasattr(self, "_tab_s") else k
            w = (ss - self._tab_s[i]) / (self._tab_s[i + 1] - self._tab_s[i]) \
                if hasattr(self, "_tab_s") else np.zeros_like(ss)
        return ss, k, i, w

    def _interval(self, s):
        ss, k, _, _ = self._locate(s)
        return ss, k

    # -- profile queries ------------------------------------------------------------------
    def s_dot_sq(self, s) -> np.ndarray:
        """b(s) = ṡ²: linear interpolation of the nodes (exact for the discretised profile)."""
        ss, k = self._interval(s)
        return np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)

    def s_dot(self, s) -> np.ndarray:
        return np.sqrt(self.s_dot_sq(s))

    def s_ddot(self, s) -> np.ndarray:
        """s̈ (piecewise constant; at a node, the value of the interval to its right)."""
        _, k = self._interval(s)
        return self.a[k]

    def state(self, s) -> tuple[np.ndarray, np.ndarray]:
        """(ṡ_r, s̈_r) at s in one call."""
        ss, k = self._interval(s)
        return np.sqrt(np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)), self.a[k]

    def t(self, s) -> np.ndarray:
        """Time at which the profile reaches s: t_k + 2(s − s_k)/(√b_k + √b(s)) (exact)."""
        ss, k = self._interval(s)
        bs = np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)
        den = np.sqrt(self.b[k]) + np.sqrt(bs)
        with np.errstate(divide="ignore", invalid="ignore"):
            part = np.where(ss > self.s[k], 2 * (ss - self.s[k]) / den, 0.0)
        return self.t_nodes[k] + part

    def s_of_t(self, t) -> np.ndarray:
        """Inverse of :meth:`t` (the path parameter reached at time t), vectorised."""
        tt = np.clip(np.asarray(t, float), 0.0, self.T)
        k = np.clip(np.searchsorted(self.t_nodes, tt, side="right") - 1, 0, self.K - 1)
        tau = tt - self.t_nodes[k]
        # s − s_k = √b_k τ + a_k τ²/2 on a constant-acceleration interval
        ds = np.sqrt(self.b[k]) * tau + 0.5 * self.a[k] * tau**2
        return np.clip(self.s[k] + ds, self.s[k], self.s[k + 1])

    # -- tabulated dynamics (nodes and midpoints, linear interpolation) -------------------
    @staticmethod
    def _lerp(tab, dtab, i, w):
        ww = np.reshape(w, np.shape(w) + (1,) * (tab.ndim - 1))
        return tab[i] + ww * dtab[i]

    def gamma1(self, s) -> np.ndarray:
        _, _, i, w = self._locate(s)
        return self._lerp(self._tab_G1, self._d_G1, i, w)

    def gamma2(self, s) -> np.ndarray:
        _, _, i, w = self._locate(s)
        return self._lerp(self._tab_G2, self._d_G2, i, w)

    def gravity(self, s) -> np.ndarray:
        """Ĝ(s) (…, 7)."""
        _, _, i, w = self._locate(s)
        return self._lerp(self._tab_G, self._d_G, i, w)

    def mass_matrix(self, s) -> np.ndarray:
        """B̂(s) (…, 7, 7)."""
        _, _, i, w = self._locate(s)
        return self._lerp(self._tab_B, self._d_B, i, w)

    def scalable_torque(self, s) -> np.ndarray:
        """Γ1 s̈_r + Γ2 ṡ_r² (eq. 28 with γ = 1), shape (..., 7)."""
        ss, k, i, w = self._locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        g1 = self._tab_G1[i] + ww * self._d_G1[i]
        g2 = self._tab_G2[i] + ww * self._d_G2[i]
        return g1 * a[..., None] + g2 * b[..., None]

    def tau(self, s) -> np.ndarray:
        """Nominal torque along the profile, Γ1 s̈_r + Γ2 ṡ_r² + G (tabulated)."""
        _, _, i, w = self._locate(s)
        return self.scalable_torque(s) + self._tab_G[i] + w[..., None] * self._d_G[i]

    def qp_data(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scalable torque (…,7), Ĝ (…,7), B̂ (…,7,7)) at s in one call — what (34) needs."""
        ss, k, i, w = self._locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        sc = (self._tab_G1[i] + ww * self._d_G1[i]) * a[..., None] \
            + (self._tab_G2[i] + ww * self._d_G2[i]) * b[..., None]
        G = self._tab_G[i] + ww * self._d_G[i]
        B = self._tab_B[i] + ww[..., None] * self._d_B[i]
        return sc, G, B

    def torque_on(self, robot=None, joint_path=None, s=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact torque (RNEA) the profile needs on ``robot`` (default: its own) at ``s``.

        ``s`` defaults to the interval midpoints (where (26) is imposed). Returns (s, τ (n, 7)).
        Use it with a "true" model (e.g. ``load_panda(mass_scale=1.1)``) and the same joint path.
        """
        robot = self.robot if robot is None else robot
        joint_path = self.joint_path if joint_path is None else joint_path
        ss = 0.5 * (self.s[:-1] + self.s[1:]) if s is None else np.atleast_1d(np.asarray(s, float))
        d = path_dynamics(robot, joint_path, ss, with_mass_matrix=False)
        return ss, d.torque(self.s_ddot(ss), self.s_dot_sq(ss))

    def with_model(self, robot, joint_path=None) -> "ToppProfile":
        """The same (s, b, a) with the dynamics tables of another model (e.g. the ×1.1 "true"
        robot), so that ``tau``/``scalable_torque``/``gravity`` are cheap queries on it too."""
        return ToppProfile(s=self.s, b=self.b, a=self.a, T=self.T, solve_time_s=self.solve_time_s,
                           status=self.status, robot=robot,
                           joint_path=self.joint_path if joint_path is None else joint_path,
                           grid=self.grid, max_violation=self.max_violation,
                           iterations=self.iterations, setup_time_s=self.setup_time_s)

    def constraint_violation(self, robot=None, joint_path=None) -> dict[str, float]:
        """Max violation of torque, joint acceleration (midpoints) and velocity (nodes) limits."""
        robot = self.robot if robot is None else robot
        joint_path = self.joint_path if joint_path is None else joint_path
        lim = robot.limits
        sm, tau = self.torque_on(robot, joint_path)
        _, dqm, ddqm = joint_path.eval(sm)
        qdd = dqm * self.s_ddot(sm)[:, None] + ddqm * self.s_dot_sq(sm)[:, None]
        _, dqn, _ = joint_path.eval(self.s)
        qd = dqn * np.sqrt(self.b)[:, None]
        return {
            "torque": float(max(np.max(tau - lim.tau_max), np.max(lim.tau_min - tau), 0.0)),
            "acceleration": float(max(np.max(np.abs(qdd) - lim.ddq_max), 0.0)),
            "velocity": float(max(np.max(np.abs(qd) - lim.dq_max), 0.0)),
            "boundary": float(max(abs(self.b[0]), abs(self.b[-1]))),
        }


# --------------------------------------------------------------------------------------------
# Solve
# --------------------------------------------------------------------------------------------


def _gravity_message(G, s_all, lim, idx) -> str | None:
    """Message naming the worst static-gravity violation among rows ``idx`` (all if None)."""
    idx = np.arange(G.shape[0]) if idx is None else idx
    over = np.maximum(G[idx] - lim.tau_max, lim.tau_min - G[idx])
    k_local, j = np.unravel_index(np.argmax(over), over.shape)
    if over[k_local, j] <= 0:
        return None
    i = idx[k_local]
    return (f"TOPP infeasible: gravity torque of joint {j + 1} is {G[i, j]:.1f} N·m, beyond the "
            f"limit ±{lim.tau_max[j]:.3g} N·m at s={s_all[i]:.3f}; raise the torque limits or "
            f"move the path")


def check_feasibility(robot, joint_path, grid: ToppGrid | None = None,
                      K: int = 1000) -> str | None:
    """Cheap infeasibility detection before the solve; raises :class:`ToppInfeasibleError`.

    At every midpoint (and at both ends) some (s̈, ṡ² ≥ 0) must satisfy the torque limits — an
    exact 2-variable LP (:func:`opvc_codegen.mvc.mvc_b`). The error names the joint and s, with
    the static gravity torque when that is what fails. |G_j| < τmax_j everywhere is sufficient
    (b ≈ 0 is then feasible everywhere). If every point passes but static gravity exceeds a limit
    somewhere (the path could only be crossed at speed), the gravity message is returned (not
    raised) so that :func:`solve_topp` can name it if the solver then fails.
    """
    from .mvc import mvc_b  # local import: mvc imports this module's types

    grid = make_grid(robot, joint_path, K) if grid is None else grid
    lim = robot.limits
    # the path ends (b = 0 exactly): only |Γ1 a + G| ≤ τmax with a free
    d_end = path_dynamics(robot, joint_path, grid.s[[0, -1]], with_mass_matrix=False)
    s_all = np.concatenate([grid.s_mid, grid.s[[0, -1]]])
    G = np.vstack([grid.G, d_end.G])
    G1 = np.vstack([grid.Gamma1, d_end.Gamma1])
    G2 = np.vstack([grid.Gamma2, np.zeros_like(d_end.Gamma2)])
    bmax = mvc_b(G1, G2, G, lim.tau_min, lim.tau_max)
    bad = ~(bmax >= 0)
    if not np.any(bad):
        return _gravity_message(G, s_all, lim, None)
    msg = _gravity_message(G, s_all, lim, np.flatnonzero(bad))
    if msg is not None:
        raise ToppInfeasibleError(msg)
    i = int(np.flatnonzero(bad)[0])
    raise ToppInfeasibleError(
        f"TOPP infeasible: no path acceleration satisfies the torque limits at s={s_all[i]:.3f} "
        f"(joints cannot hold the path at any speed); raise the torque limits or move the path"
    )


def initial_guess(grid: ToppGrid, robot) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic interior start: a fraction of the combined MVC, ramped at the ends."""
    from .mvc import mvc_b

    lim = robot.limits
    b_t = mvc_b(grid.Gamma1, grid.Gamma2, grid.G, lim.tau_min, lim.tau_max,
                dq=grid.dq, ddq=grid.ddq, ddq_min=grid.ddq_min, ddq_max=grid.ddq_max)
    b_t = np.where(np.isfinite(b_t) & (b_t > 0), b_t, 0.0)
    b_mid = np.minimum(b_t, B_CAP)
    b_nodes = np.minimum(np.concatenate([[b_mid[0]], np.minimum(b_mid[:-1], b_mid[1:]), [b_mid[-1]]]),
                         grid.b_max_nodes)
    b0 = 0.25 * b_nodes
    # ramp limited by a modest path acceleration so the start is not too far from feasibility
    a_ref = 0.25 * max(np.median(b0), 1e-6)
    dist = np.minimum(grid.s - grid.s[0], grid.s[-1] - grid.s)
    b0 = np.minimum(b0, 2 * a_ref * dist / max(grid.s[-1] - grid.s[0], 1e-12) * 4)
    b0[0] = b0[-1] = 0.0
    b0[1:-1] = np.maximum(b0[1:-1], 1e-8)
    a0 = np.diff(b0) / (2 * grid.ds)
    return b0, a0


def solve_topp(robot, joint_path, K: int = 1000, check: bool = True,
               tol_violation: float = 1e-6, ipopt_options: dict | None = None) -> ToppProfile:
    """Solve (23)-(27) with Δv = 0 on a uniform K-interval grid with IPOPT (deterministic).

    Raises :class:`ToppInfeasibleError` if the problem is infeasible (named s and joint) or the
    solver does not reach an optimal point satisfying the constraints to ``tol_violation``
    (absolute, N·m, rad/s, rad/s²).
    """
    K = check_K(K)
    t0 = time.perf_counter()
    grid = make_grid(robot, joint_path, K)
    gravity_msg = check_feasibility(robot, joint_path, grid) if check else None
    nlp = topp_nlp(K, grid.n)
    if ipopt_options:
        opts = dict(IPOPT_OPTIONS)
        opts.update(ipopt_options)
        solver = ca.nlpsol(f"topp_K{K}", "ipopt", nlp.as_dict(), opts)
    else:
        solver = _ipopt_solver(K, grid.n)
    p = pack_parameters(grid)
    b0, a0 = initial_guess(grid, robot)
    x0 = nlp.pack_x(b0, a0)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver(x0=x0, p=p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
    solve_time = time.perf_counter() - t1
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    b, a = nlp.unpack_x(sol["x"])
    g = np.asarray(sol["g"]).ravel()
    viol = np.maximum(np.maximum(nlp.lbg - g, g - nlp.ubg), 0.0)  # normalised units
    ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and np.all(np.isfinite(b))
    if ok:
        # the equality b_{k+1} - b_k = 2 a Δs holds to ~1e-10; make it exact for the profile
        bb = np.maximum(b, 0.0)
        a = np.diff(bb) / (2 * grid.ds)
        sq = np.sqrt(bb)
        T = float(np.sum(2 * grid.ds / (sq[:-1] + sq[1:])))
        prof = ToppProfile(s=grid.s, b=bb, a=a, T=T, solve_time_s=solve_time, status=status,
                           robot=robot, joint_path=joint_path, grid=grid,
                           iterations=int(stats.get("iter_count", 0)), setup_time_s=setup)
        # physical check (N·m, rad/s, rad/s²) with exact RNEA at the constraint points
        prof.max_violation = max(prof.constraint_violation().values())
        ok = prof.max_violation <= tol_violation
    if not ok:
        if gravity_msg is not None:
            raise ToppInfeasibleError(gravity_msg)
        i = int(np.argmax(viol))
        k = i // nlp.n_g_per_stage
        raise ToppInfeasibleError(
            f"TOPP solver failed ({status}); worst constraint {nlp.g_labels[i]!r} violated "
            f"(normalised) by {viol[i]:.3g} at s={grid.s_mid[min(k, K - 1)]:.3f}; check the "
            f"limits and the path"
        )
    return prof
