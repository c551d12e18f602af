"""Convex time-optimal path parameterization (Verscheure et al.), eqs. (23)-(27) with Δv = 0:
one formulation, several backends.

Discretisation on K intervals of a grid s_0 = 0 < s_1 < ... < s_K = 1:

* b_k = ṡ²(s_k) at the K+1 nodes, with b_0 = b_K = 0 (eq. 25) fixed, not decision variables;
* a_k = s̈ on interval k (constant), a_k = (b_{k+1} − b_k)/(2Δs_k)  ((ṡ²)' = 2 s̈, eq. 25),
  so b is linear in s on each interval;
* torque (3)/(26) and joint acceleration (5)/(27) at the interval midpoints, with
  b̄ = (b_k + b_{k+1})/2 and Γ1, Γ2, G, f', f'' evaluated at the midpoint;
* joint velocity (4) at the interior nodes: b_k ≤ bmax_k = min_j (q̇max_j / |f'_j(s_k)|)²;
* objective T = Σ_k 2Δs_k / (√b_k + √b_{k+1}), the exact traversal time of the piecewise-linear b.

The objective is convex in b, the constraints are linear: a convex NLP. It is written once
(:func:`topp_nlp`, CasADi MX), in a form that serves every backend:

* vectorised on the MX level: every operation acts on whole (2n × K) / (1 × K) matrices of grid
  data and variables (one MX node each), so generated C holds loops over the grid instead of K
  unrolled copies;
* stage-wise for fatrop: stage j = 0..K-2 is node k = j+1 with state x_j = b_k and control
  u_j = b_{k+1} (a copy, gap-closing constraint x_{j+1} − u_j = 0); the interval between node k
  and k+1 is a function of (x_j, u_j) only, so the Lagrangian Hessian is block diagonal. Stage 0
  also holds interval 0 (b_0 = 0 substituted), the last stage interval K-1 (b_K = 0 substituted),
  so only square roots of variables appear; below tiny floors √ and 1/· are continued by their
  tangents (fatrop's iterates may leave b ≥ 0: no NaN, still convex);
* every limit is a PARAMETER and enters the constraints normalised, (τ − mid)/half ∈ [−1, 1],
  q̈ likewise, b_k/bmax_k ≤ 1: lbg/ubg are constants and one solver (or one generated library)
  serves every path and every set of limits with the same K.

Backends (:class:`ToppSolver`, :func:`solve_topp`): ``"ipopt"`` and ``"fatrop"`` (in-process
``casadi.nlpsol``) and ``"generated"`` (the C library generated from the same NLP,
:mod:`opvc_codegen.topp_codegen`, built and loaded by :mod:`opvc_codegen.artifacts`). All share one
grid (:class:`ToppGrid`), one initial guess, one feasibility pre-check and one residual check.
"""

from __future__ import annotations

import bisect
import ctypes
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping

import casadi as ca
import numpy as np

from .dynamics import path_dynamics
from .errors import CodegenError, InputShapeError, ScenarioError, ToppInfeasibleError

N_STAGE_PARAMS_PER_JOINT = 5  # Γ1, Γ2, G, f', f'' at the midpoint
B_CAP = 1.0e6  # cap on the velocity bound of b where f' = 0 (no velocity limit)
MIN_INTERVALS = 10
DEFAULT_K = 1000
N_JOINTS = 7
VIOLATION_TOL = 1e-6  # relative to the half-range of each limit (torque, acceleration) / bmax
#: "tridiag": :mod:`opvc_codegen.topp_fast` (generated C, tridiagonal interior point on b)
BACKENDS = ("ipopt", "fatrop", "generated", "tridiag")
NLP_BACKENDS = ("ipopt", "fatrop", "generated")
#: kinds of the constraint rows of one interval, in order (n rows each)
INTERVAL_KINDS = ("torque", "acceleration")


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


def artifact_name(K: int) -> str:
    """Name of the generated TOPP library for K intervals."""
    return f"opvc_topp_K{int(K)}"


# --------------------------------------------------------------------------------------------
# Grid data
# --------------------------------------------------------------------------------------------

GRID_FIELDS = ("s", "Gamma1", "Gamma2", "G", "dq", "ddq", "b_max_nodes",
               "tau_max", "tau_min", "ddq_max", "ddq_min")


@dataclass(frozen=True)
class ToppGrid:
    """Numeric data of the discretised problem (all that enters the parameter vector).

    ``Gamma1_ends``/``G_ends`` (2, n) at s_0 and s_K are optional: the feasibility pre-check
    uses them (b = 0 exactly there) when present.
    """

    s: np.ndarray  # (K+1,) nodes
    Gamma1: np.ndarray  # (K, n) at the midpoints
    Gamma2: np.ndarray
    G: np.ndarray
    dq: np.ndarray  # f' at the midpoints
    ddq: np.ndarray  # f'' at the midpoints
    b_max_nodes: np.ndarray  # (K+1,) joint-velocity bound of b at the nodes (capped)
    tau_max: np.ndarray
    tau_min: np.ndarray
    ddq_max: np.ndarray
    ddq_min: np.ndarray
    Gamma1_ends: np.ndarray | None = None
    G_ends: np.ndarray | None = None

    @property
    def K(self) -> int:
        return self.s.size - 1

    @property
    def n(self) -> int:
        return self.Gamma1.shape[1]

    @property
    def ds(self) -> np.ndarray:
        return np.diff(self.s)

    @property
    def s_mid(self) -> np.ndarray:
        return 0.5 * (self.s[:-1] + self.s[1:])

    @classmethod
    def of(cls, grid) -> "ToppGrid":
        """Validate a grid (a :class:`ToppGrid` or a mapping/object with its fields)."""
        get = (lambda k: grid[k]) if isinstance(grid, Mapping) else (lambda k: getattr(grid, k))
        vals = {}
        for name in GRID_FIELDS:
            try:
                vals[name] = np.asarray(get(name), dtype=float)
            except (KeyError, AttributeError):
                raise InputShapeError(f"TOPP grid data: missing field {name!r} "
                                      f"(fields: {GRID_FIELDS})") from None
        s = vals["s"]
        if s.ndim != 1 or s.size < MIN_INTERVALS + 1 or not np.all(np.diff(s) > 0):
            raise InputShapeError(f"TOPP grid data: s must be strictly increasing, shape (K+1,) "
                                  f"with K >= {MIN_INTERVALS}; got shape {s.shape}")
        K = s.size - 1
        n = np.shape(vals["Gamma1"])[-1] if np.ndim(vals["Gamma1"]) == 2 else N_JOINTS
        for name in ("Gamma1", "Gamma2", "G", "dq", "ddq"):
            if vals[name].shape != (K, n):
                raise InputShapeError(f"TOPP grid data: {name} must have shape ({K}, {n}) (one "
                                      f"row per interval midpoint), got {vals[name].shape}")
        if vals["b_max_nodes"].shape != (K + 1,):
            raise InputShapeError(f"TOPP grid data: b_max_nodes must have shape ({K + 1},), "
                                  f"got {vals['b_max_nodes'].shape}")
        for name in ("tau_max", "tau_min", "ddq_max", "ddq_min"):
            if vals[name].shape != (n,):
                raise InputShapeError(f"TOPP grid data: {name} must have shape ({n},), "
                                      f"got {vals[name].shape}")
        for name, v in vals.items():
            if not np.all(np.isfinite(v)):
                raise InputShapeError(f"TOPP grid data: {name} has non-finite entries")
        if np.any(vals["tau_max"] <= vals["tau_min"]) or np.any(vals["ddq_max"] <= vals["ddq_min"]):
            raise InputShapeError("TOPP grid data: every upper limit must exceed its lower limit "
                                  "(tau_max > tau_min, ddq_max > ddq_min)")
        if np.any(vals["b_max_nodes"][1:-1] <= 0):
            raise InputShapeError("TOPP grid data: b_max_nodes must be > 0 at the interior nodes")
        return grid if isinstance(grid, cls) else cls(**vals)


def velocity_bound_b(dq: np.ndarray, dq_max: np.ndarray, dq_min: np.ndarray | None = None,
                     cap: float = B_CAP) -> np.ndarray:
    """min_j (q̇lim_j / |f'_j|)² per row of ``dq`` (n, n_j) (eq. 4 → bound on b = ṡ²), capped."""
    dq = np.atleast_2d(dq)
    dq_min = -dq_max if dq_min is None else dq_min
    lim = np.where(dq > 0, dq_max, np.where(dq < 0, -dq_min, np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(dq != 0, lim / np.abs(dq), np.inf)
    return np.minimum(np.min(r, axis=1) ** 2, cap)


def make_grid(robot, joint_path, K: int = DEFAULT_K) -> ToppGrid:
    """Uniform grid of K intervals on the joint path's s range with the data of (23)-(27)."""
    K = check_K(K)
    s0, s1 = float(joint_path.s[0]), float(joint_path.s[-1])
    s = np.linspace(s0, s1, K + 1)
    s_mid = 0.5 * (s[:-1] + s[1:])
    dyn = path_dynamics(robot, joint_path, s_mid, with_mass_matrix=False)
    d_end = path_dynamics(robot, joint_path, s[[0, -1]], with_mass_matrix=False)
    _, dq_nodes, _ = joint_path.eval(s)
    lim = robot.limits
    return ToppGrid(
        s=s, Gamma1=dyn.Gamma1, Gamma2=dyn.Gamma2, G=dyn.G, dq=dyn.dq, ddq=dyn.ddq,
        b_max_nodes=velocity_bound_b(dq_nodes, lim.dq_max), tau_max=np.asarray(lim.tau_max, float),
        tau_min=np.asarray(lim.tau_min, float), ddq_max=np.asarray(lim.ddq_max, float),
        ddq_min=-np.asarray(lim.ddq_max, float), Gamma1_ends=d_end.Gamma1, G_ends=d_end.G,
    )


def pack_parameters(grid) -> np.ndarray:
    """Grid data → parameter vector of :func:`topp_nlp` (stage-major, then the global limits).

    Stage k (k = 0..K-1) holds [Δs_k, Γ1(n), Γ2(n), G(n), f'(n), f''(n), bmax_{k+1}] of its
    midpoint (bmax_K is a dummy 0); then τmax, τmin, q̈max, q̈min (n each).
    """
    grid = ToppGrid.of(grid)
    K = grid.K
    bnext = np.append(grid.b_max_nodes[1:K], 0.0)
    stage = np.column_stack([grid.ds, grid.Gamma1, grid.Gamma2, grid.G, grid.dq, grid.ddq, bnext])
    glob = np.concatenate([grid.tau_max, grid.tau_min, grid.ddq_max, grid.ddq_min])
    p = np.concatenate([stage.ravel(), glob])
    if not np.all(np.isfinite(p)):
        raise InputShapeError("TOPP parameters have non-finite entries (check the joint path)")
    return p


# --------------------------------------------------------------------------------------------
# The NLP: layout (numeric) and formulation (symbolic)
# --------------------------------------------------------------------------------------------

#: below SQRT_FLOOR the square root, below INV_FLOOR the reciprocal are continued by their tangent
#: lines: the objective stays finite, C1 and convex for every b (fatrop treats bounds as slack
#: constraints, so iterates may have b < 0; a NaN there makes the solver loop forever). Exact
#: wherever √b_k ≥ 1e-5 and √b_k + √b_{k+1} ≥ 1e-6, i.e. at any practical optimum.
SQRT_FLOOR = 1e-10
INV_FLOOR = 1e-6


def _safe_sqrt(b):
    r = np.sqrt(SQRT_FLOOR)
    return ca.if_else(b >= SQRT_FLOOR, ca.sqrt(ca.fmax(b, SQRT_FLOOR)), r + (b - SQRT_FLOOR) / (2 * r))


def _safe_inv(d):
    e = INV_FLOOR
    return ca.if_else(d >= e, 1 / ca.fmax(d, e), (2 * e - d) / (e * e))


@dataclass(frozen=True)
class ToppLayout:
    """Sizes, bounds, row labels and packing of the stage-wise NLP (numeric; no CasADi graph).

    Decision vector z = [b_1, b_2', b_2, b_3', ..., b_{K-1}] (b_k' copies of b_k).
    """

    K: int
    n: int
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    structure: dict[str, Any]
    row_kind: np.ndarray = field(repr=False)  # per g row: "gap", "torque", "acceleration", "velocity"
    row_joint: np.ndarray = field(repr=False)  # 0-based joint, -1 if none
    row_index: np.ndarray = field(repr=False)  # interval index (torque/acc) or node index

    @property
    def nz(self) -> int:
        return 2 * self.K - 3

    @property
    def n_p(self) -> int:
        return stage_param_count(self.n) * self.K + global_param_count(self.n)

    @property
    def ng(self) -> int:
        return int(self.lbg.size)

    def unpack(self, z) -> np.ndarray:
        """Decision vector → b (K+1,) with b_0 = b_K = 0 (the copies b_k' are dropped)."""
        z = np.asarray(z, float).ravel()
        b = np.zeros(self.K + 1)
        b[1:-1] = z[0::2]
        return b

    def pack(self, b) -> np.ndarray:
        """b at the K+1 nodes → decision vector."""
        b = np.asarray(b, float).ravel()
        z = np.empty(self.nz)
        z[0::2] = b[1:-1]
        z[1::2] = b[2:-1]
        return z


@lru_cache(maxsize=8)
def topp_layout(K: int = DEFAULT_K, n: int = N_JOINTS) -> ToppLayout:
    """Row order per stage j (node k = j+1): [gap (j < K-2)], [interval 0 (j = 0)], interval j+1,
    velocity of node j+1 — the order in which :func:`topp_nlp` emits g."""
    K = check_K(K)
    nr, nst = 2 * n, K - 1
    kinds_iv = np.repeat(np.array(INTERVAL_KINDS, dtype=object), n)
    joints_iv = np.tile(np.arange(n), len(INTERVAL_KINDS))
    lbg, ubg, kind, joint, index = [], [], [], [], []

    def add_interval(k):
        lbg.append(-np.ones(nr)); ubg.append(np.ones(nr))  # noqa: E702
        kind.append(kinds_iv); joint.append(joints_iv); index.append(np.full(nr, k))  # noqa: E702

    def add_row(lo, hi, kd, jt, ix):
        lbg.append([lo]); ubg.append([hi]); kind.append(np.array([kd], dtype=object))  # noqa: E702
        joint.append([jt]); index.append([ix])  # noqa: E702

    for j in range(nst):
        node = j + 1
        if j < nst - 1:
            add_row(0.0, 0.0, "gap", -1, node + 1)
        if j == 0:
            add_interval(0)
        add_interval(node)
        add_row(-np.inf, 1.0, "velocity", -1, node)
    structure = {"N": nst - 1, "nx": [1] * nst, "nu": [1] * (nst - 1) + [0],
                 "ng": [2 * nr + 1] + [nr + 1] * (nst - 1)}
    return ToppLayout(
        K=K, n=n, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg), lbx=np.zeros(2 * K - 3),
        ubx=np.full(2 * K - 3, np.inf), structure=structure, row_kind=np.concatenate(kind),
        row_joint=np.concatenate(joint).astype(int), row_index=np.concatenate(index).astype(int))


@dataclass(frozen=True)
class ToppNLP:
    """The symbolic NLP  min f(z; p) s.t. lbg <= g(z; p) <= ubg, lbx <= z <= ubx (MX)."""

    layout: ToppLayout
    z: ca.MX
    p: ca.MX
    f: ca.MX
    g: ca.MX

    def as_dict(self) -> dict[str, ca.MX]:
        """The ``{'x', 'p', 'f', 'g'}`` dict for ``casadi.nlpsol``."""
        return {"x": self.z, "p": self.p, "f": self.f, "g": self.g}


@lru_cache(maxsize=4)
def topp_nlp(K: int = DEFAULT_K, n: int = N_JOINTS) -> ToppNLP:
    """The symbolic discretised TOPP (23)-(27), Δv = 0, for K intervals and n joints."""
    lay = topp_layout(K, n)
    K = lay.K
    nsp, ngp, nr = stage_param_count(n), global_param_count(n), 2 * n
    nst = K - 1  # stages: nodes 1..K-1
    z = ca.MX.sym("z", 2 * K - 3)
    p = ca.MX.sym("p", nsp * K + ngp)
    P = ca.reshape(p[: nsp * K], nsp, K)  # column k = interval k
    gp = p[nsp * K:]
    ZU = ca.reshape(z[: 2 * (nst - 1)], 2, nst - 1)
    X = ca.horzcat(ZU[0, :], z[2 * (nst - 1)])  # b_1 .. b_{K-1}
    U = ZU[1, :]  # copies of b_2 .. b_{K-1}
    ds = P[0, :]
    G1, G2, G, fp, fpp = (P[1 + i * n:1 + (i + 1) * n, :] for i in range(5))
    tmax, tmin, amax, amin = (gp[i * n:(i + 1) * n] for i in range(4))
    mid_t, half_t = ca.repmat(0.5 * (tmax + tmin), 1, K), ca.repmat(0.5 * (tmax - tmin), 1, K)
    mid_a, half_a = ca.repmat(0.5 * (amax + amin), 1, K), ca.repmat(0.5 * (amax - amin), 1, K)
    DS2 = ca.repmat(2 * ds, n, 1)
    # interval k: a = (b_hi − b_lo)/(2Δs) (eq. 25), b̄ = (b_lo + b_hi)/2, τ = Γ1 a + Γ2 b̄ + G
    # (eq. 24), q̈ = f′ a + f″ b̄; rows normalised: g = C_lo b_lo + C_hi b_hi + C_0 ∈ [−1, 1]
    C_lo = ca.vertcat((0.5 * G2 - G1 / DS2) / half_t, (0.5 * fpp - fp / DS2) / half_a)
    C_hi = ca.vertcat((0.5 * G2 + G1 / DS2) / half_t, (0.5 * fpp + fp / DS2) / half_a)
    C_0 = ca.vertcat((G - mid_t) / half_t, -mid_a / half_a)
    zero = ca.MX(1, 1)
    B_lo = ca.horzcat(zero, X)  # b_0 = 0, then x_j      (interval k = j+1 starts at node j+1)
    B_hi = ca.horzcat(X[0, 0], U, zero)  # b_1, u_j (= b_{j+2}), b_K = 0
    GI = C_lo * ca.repmat(B_lo, nr, 1) + C_hi * ca.repmat(B_hi, nr, 1) + C_0  # (2n, K)
    vel = X / P[nsp - 1, 0:nst]  # b_k / bmax_k, node k = j+1 (bmax_k sits in column k-1)
    gap = X[0, 1:] - U  # x_{j+1} − u_j = 0
    cols = ca.vertcat(gap, GI[:, 1:K - 1], vel[0, : nst - 1])  # stage j: gap, interval j+1, vel
    g0 = ca.vertcat(cols[0, 0], GI[:, 0], cols[1:, 0])  # stage 0 also holds interval 0
    g = ca.vertcat(g0, ca.vec(cols[:, 1:]), GI[:, K - 1], vel[0, nst - 1])
    # T = Σ 2Δs/(√b_k + √b_{k+1}); b_0 = b_K = 0 drop out of the first and last terms exactly
    dt_mid = 2 * ds[0, 1:K - 1] * _safe_inv(_safe_sqrt(X[0, : nst - 1]) + _safe_sqrt(U))
    f = (2 * ds[0, 0] * _safe_inv(_safe_sqrt(X[0, 0])) + ca.sum2(dt_mid)
         + 2 * ds[0, K - 1] * _safe_inv(_safe_sqrt(X[0, nst - 1])))
    assert lay.ng == g.shape[0]
    return ToppNLP(layout=lay, z=z, p=p, f=f, g=g)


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
FATROP_OPTIONS: dict[str, Any] = {"print_level": 0, "tol": 1e-10, "max_iter": 200}


def solver_options(K: int, plugin: str = "fatrop", n: int = N_JOINTS) -> dict[str, Any]:
    if plugin == "fatrop":
        return {"structure_detection": "manual", **topp_layout(K, n).structure,
                "fatrop": dict(FATROP_OPTIONS), "print_time": False}
    if plugin == "ipopt":
        return dict(IPOPT_OPTIONS)
    raise ScenarioError(f"TOPP solver plugin must be 'fatrop' or 'ipopt', got {plugin!r}")


_BLAS_SET: set[str] = set()


def single_thread_casadi_blas() -> bool:
    """Run CasADi's bundled OpenBLAS (MUMPS's BLAS under IPOPT) on one thread.

    MUMPS factors the TOPP's KKT system in small dense fronts (the stage-wise band structure):
    OpenBLAS's worker threads only spin on them. One thread takes ~half the CPU of the default
    (one per core) and is no slower, with bit-identical iterates (the threads split blocks, not
    sums). The copy set is the one loaded in this process (``/proc/self/maps``: the wheel ships
    several files of it, each its own library instance), so call it after the IPOPT plugin is
    loaded; numpy's OpenBLAS is another library and is left alone, as is a platform without
    /proc. True if a loaded copy is now on one thread.
    """
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split(None, 5)[5].strip() for line in fh
                     if "libcasadi-tp-openblas" in line and len(line.split(None, 5)) == 6}
    except OSError:
        return False
    for lib in sorted(paths - _BLAS_SET):
        try:
            ctypes.CDLL(lib).openblas_set_num_threads(1)  # the loaded instance (same file)
        except (OSError, AttributeError):  # not loadable / another BLAS: keep its default
            continue
        _BLAS_SET.add(lib)
    return bool(paths & _BLAS_SET)


@lru_cache(maxsize=4)
def make_nlpsol(K: int = DEFAULT_K, plugin: str = "fatrop", n: int = N_JOINTS) -> ca.Function:
    """The CasADi nlpsol of the NLP (the in-process backends and the code generator)."""
    return ca.nlpsol(f"opvc_topp_solver_K{K}", plugin, topp_nlp(K, n).as_dict(),
                     solver_options(K, plugin, n))


# --------------------------------------------------------------------------------------------
# Initial guess, feasibility pre-check, residual check (shared by every backend)
# --------------------------------------------------------------------------------------------


def initial_guess(grid) -> np.ndarray:
    """Deterministic interior start b (K+1,): a quarter of the combined MVC, ramped at the ends."""
    from .mvc import mvc_b  # local import: mvc imports this module's types

    g = ToppGrid.of(grid)
    b_t = mvc_b(g.Gamma1, g.Gamma2, g.G, g.tau_min, g.tau_max,
                dq=g.dq, ddq=g.ddq, ddq_min=g.ddq_min, ddq_max=g.ddq_max)
    b_t = np.where(np.isfinite(b_t) & (b_t > 0), b_t, 0.0)
    b_mid = np.minimum(b_t, B_CAP)
    b_nodes = np.minimum(np.concatenate([[b_mid[0]], np.minimum(b_mid[:-1], b_mid[1:]), [b_mid[-1]]]),
                         g.b_max_nodes)
    b0 = 0.25 * b_nodes
    # ramp limited by a modest path acceleration so the start is not too far from feasibility
    a_ref = 0.25 * max(np.median(b0), 1e-6)
    dist = np.minimum(g.s - g.s[0], g.s[-1] - g.s)
    b0 = np.minimum(b0, 2 * a_ref * dist / max(g.s[-1] - g.s[0], 1e-12) * 4)
    b0[0] = b0[-1] = 0.0
    b0[1:-1] = np.maximum(b0[1:-1], 1e-8)
    return b0


def _gravity_excess(G, s_all, tau_min, tau_max, idx) -> dict[str, Any] | None:
    """The worst static-gravity violation among rows ``idx`` (all if None), with its message."""
    idx = np.arange(G.shape[0]) if idx is None else idx
    over = np.maximum(G[idx] - tau_max, tau_min - G[idx])
    k_local, j = np.unravel_index(np.argmax(over), over.shape)
    if over[k_local, j] <= 0:
        return None
    i = idx[k_local]
    msg = (f"TOPP infeasible: gravity torque of joint {j + 1} is {G[i, j]:.1f} N·m, beyond the "
           f"limit ±{tau_max[j]:.3g} N·m at s={s_all[i]:.3f}; raise the torque limits or "
           f"move the path")
    return {"kind": "torque", "joint": int(j) + 1, "s": float(s_all[i]), "value": float(G[i, j]),
            "violation": float(over[k_local, j]), "relative": float("inf"), "message": msg}


def _rows_with_ends(g: "ToppGrid") -> tuple[np.ndarray, np.ndarray]:
    """(s, G) of the midpoints, plus both ends when the grid has them."""
    if g.G_ends is None:
        return g.s_mid, g.G
    return np.concatenate([g.s_mid, g.s[[0, -1]]]), np.vstack([g.G, g.G_ends])


def pointwise_infeasibility(grid) -> dict[str, Any] | None:
    """The feasibility pre-check: None if at every midpoint (and at both ends, if the grid has
    them) some (s̈, ṡ² ≥ 0) meets (26)-(27); else the worst point, with ``message``.

    An exact 2-variable LP per point (:func:`opvc_codegen.mvc.mvc_b`; at the ends b = 0 exactly,
    torque only). It is necessary for feasibility and catches the usual failures (torque limits
    below gravity) before a solver runs; the residual check after the solve catches the rest.
    """
    from .mvc import mvc_b

    g = ToppGrid.of(grid)
    bmax = mvc_b(g.Gamma1, g.Gamma2, g.G, g.tau_min, g.tau_max, dq=g.dq, ddq=g.ddq,
                 ddq_min=g.ddq_min, ddq_max=g.ddq_max)
    if g.G_ends is not None:
        b_end = mvc_b(g.Gamma1_ends, np.zeros_like(g.G_ends), g.G_ends, g.tau_min, g.tau_max)
        bmax = np.concatenate([bmax, b_end])
    s_all, G = _rows_with_ends(g)
    bad = ~(bmax >= 0)
    if not np.any(bad):
        return None
    idx = np.flatnonzero(bad)
    worst = _gravity_excess(G, s_all, g.tau_min, g.tau_max, idx)
    if worst is None:
        i = int(idx[0])
        worst = {"kind": "torque", "joint": None, "s": float(s_all[i]), "violation": float("inf"),
                 "relative": float("inf"),
                 "message": (f"TOPP infeasible: no path acceleration satisfies the torque limits at "
                             f"s={s_all[i]:.3f} (joints cannot hold the path at any speed); raise "
                             f"the torque limits or move the path")}
    worst["n_infeasible_points"] = int(idx.size)
    return worst


def check_feasibility(grid) -> str | None:
    """Raise :class:`ToppInfeasibleError` when :func:`pointwise_infeasibility` finds a point.

    If every point passes but static gravity exceeds a limit somewhere (the path could only be
    crossed at speed), the gravity message is returned (not raised) so that :func:`solve_topp`
    can name it if the solver then fails.
    """
    g = ToppGrid.of(grid)
    worst = pointwise_infeasibility(g)
    if worst is not None:
        raise ToppInfeasibleError(worst["message"])
    s_all, G = _rows_with_ends(g)
    excess = _gravity_excess(G, s_all, g.tau_min, g.tau_max, None)
    return None if excess is None else excess["message"]


def residuals(grid, b) -> dict[str, Any]:
    """The residual check: violations of (26), (27) and the velocity bound by b (K+1,) on ``grid``.

    Returns ``max_violation`` (relative: (τ − τmax)/half-range etc., b/bmax − 1), ``worst``
    (kind, joint 1-based or None, s, value, limit, violation in physical units) and the per-kind
    maxima. b_0 = b_K = 0 and (ṡ²)' = 2 s̈ hold by construction (a is derived from b).
    """
    g = ToppGrid.of(grid)
    b = np.asarray(b, float)
    if not np.all(np.isfinite(b)):
        return {"max_violation": float("inf"), "worst": {"kind": "non-finite solution", "joint": None,
                "s": float(g.s[int(np.argmax(~np.isfinite(b)))]), "violation": float("inf"),
                "relative": float("inf")}, "by_kind": {}}
    a = np.diff(b) / (2 * g.ds)
    bm = 0.5 * (b[:-1] + b[1:])
    tau = g.Gamma1 * a[:, None] + g.Gamma2 * bm[:, None] + g.G
    qdd = g.dq * a[:, None] + g.ddq * bm[:, None]
    cand = []
    for kind, val, lo, hi in (("torque", tau, g.tau_min, g.tau_max),
                              ("acceleration", qdd, g.ddq_min, g.ddq_max)):
        over = np.maximum(val - hi, lo - val)  # physical
        rel = over / (0.5 * (hi - lo))
        k, j = np.unravel_index(np.argmax(rel), rel.shape)
        cand.append({"kind": kind, "joint": int(j) + 1, "s": float(g.s_mid[k]),
                     "value": float(val[k, j]), "limit": float(hi[j] if val[k, j] > hi[j] else lo[j]),
                     "violation": float(max(over[k, j], 0.0)), "relative": float(max(rel[k, j], 0.0)),
                     "interval": int(k)})
    relv = b[1:-1] / g.b_max_nodes[1:-1] - 1.0
    i = int(np.argmax(relv))
    cand.append({"kind": "velocity", "joint": None, "s": float(g.s[i + 1]), "value": float(b[i + 1]),
                 "limit": float(g.b_max_nodes[i + 1]),
                 "violation": float(max(b[i + 1] - g.b_max_nodes[i + 1], 0.0)),
                 "relative": float(max(relv[i], 0.0)), "node": i + 1})
    neg = -np.min(b)
    cand.append({"kind": "velocity_nonnegative", "joint": None, "s": float(g.s[int(np.argmin(b))]),
                 "value": float(np.min(b)), "limit": 0.0, "violation": float(max(neg, 0.0)),
                 "relative": float(max(neg, 0.0)), "node": int(np.argmin(b))})
    worst = max(cand, key=lambda c: c["relative"])
    return {"max_violation": float(worst["relative"]), "worst": worst,
            "by_kind": {c["kind"]: c["relative"] for c in cand}}


def traversal_time(s, b) -> float:
    """T = Σ 2Δs/(√b_k + √b_{k+1}) (eq. 23 for the piecewise-linear b)."""
    sq = np.sqrt(np.maximum(np.asarray(b, float), 0.0))
    return float(np.sum(2 * np.diff(s) / (sq[:-1] + sq[1:])))


# --------------------------------------------------------------------------------------------
# Backends
# --------------------------------------------------------------------------------------------


@dataclass
class ToppSolveResult:
    """Solution of one TOPP solve: b = ṡ² at the K+1 nodes, a = s̈ per interval, T."""

    s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    T: float
    solve_time_s: float
    max_violation: float  # relative (see residuals)
    status: str  # "optimal" or "infeasible" (from the residual check)
    worst: dict[str, Any] | None = None  # worst constraint (always filled; the culprit if infeasible)
    solver: str = ""
    solver_status: str = ""
    iterations: int = 0
    z: np.ndarray | None = field(default=None, repr=False)

    def message(self) -> str:
        w = self.worst or {}
        if w.get("message"):
            return w["message"]
        j = f" joint {w['joint']}" if w.get("joint") else ""
        return (f"TOPP {self.status} ({self.solver}: {self.solver_status}): worst constraint "
                f"{w.get('kind')}{j} at s={w.get('s', float('nan')):.4f} (violation "
                f"{w.get('violation', float('nan')):.3g}, relative {self.max_violation:.3g})")


_dbl_p = ctypes.POINTER(ctypes.c_double)


class ToppSolver:
    """The NLP on K intervals with one backend: ``"ipopt"``/``"fatrop"`` (in-process nlpsol) or
    ``"generated"`` (the generated C library, built and loaded by :mod:`opvc_codegen.artifacts`).

    ``result, status = solver.solve(grid)``; ``status`` is ``"optimal"`` or ``"infeasible"`` by the
    pre-check and the residual check (generated fatrop code returns 0 even when infeasible).
    """

    def __init__(self, K: int = DEFAULT_K, backend: str = "ipopt", tol: float = VIOLATION_TOL,
                 source_dir=None, options: dict | None = None, n: int = N_JOINTS):
        if backend not in NLP_BACKENDS:
            raise ScenarioError(f"TOPP NLP backend must be one of {', '.join(NLP_BACKENDS)}, got "
                                f"{backend!r} (the tridiag backend: opvc_codegen.topp_fast)")
        self.K = check_K(K)
        self.backend = backend
        self.tol = tol
        self.layout = topp_layout(self.K, n)
        self.compile_time_s = 0.0
        self.library_path = None
        if backend == "generated":
            self.label = "generated C (fatrop)"
            self._load(source_dir)
        else:
            self.label = f"casadi {backend}"
            self._nlpsol = (make_nlpsol(self.K, backend, n) if not options else
                            ca.nlpsol(f"opvc_topp_solver_K{self.K}", backend, topp_nlp(self.K, n).as_dict(),
                                      {**solver_options(self.K, backend, n), **options}))
            single_thread_casadi_blas()  # after the plugin (and its BLAS) is loaded

    def _load(self, source_dir) -> None:
        from . import artifacts

        name = artifact_name(self.K)
        loaded = artifacts.load(name, source_dir)
        self.library_path, self.compile_time_s, lib = loaded.path, loaded.compile_time_s, loaded.lib
        sizes = getattr(lib, f"{name}_sizes")
        ll = ctypes.c_longlong
        sizes.argtypes = [ctypes.POINTER(ll)] * 5
        vals = [ll() for _ in range(5)]
        sizes(*[ctypes.byref(v) for v in vals])
        lay = self.layout
        got = tuple(v.value for v in vals)
        if got != (self.K, lay.n, lay.nz, lay.n_p, lay.ng):
            raise CodegenError(f"TOPP library {self.library_path} has sizes {got}, expected K={self.K} "
                               f"{(lay.n, lay.nz, lay.n_p, lay.ng)}: run `opvc codegen`")
        self._csolve = getattr(lib, f"{name}_solve")
        self._csolve.argtypes = [_dbl_p] * 5
        self._csolve.restype = ctypes.c_int
        self._lib = lib

    def _run(self, p: np.ndarray, z0: np.ndarray) -> tuple[np.ndarray, str, int, float]:
        """(z, solver status, iterations, seconds) of one backend call."""
        lay = self.layout
        if self.backend == "generated":
            p = np.ascontiguousarray(p, dtype=np.float64)
            z0 = np.ascontiguousarray(z0, dtype=np.float64)
            z, f, gg = np.empty(lay.nz), np.empty(1), np.empty(lay.ng)
            t0 = time.perf_counter()
            flag = self._csolve(*(x.ctypes.data_as(_dbl_p) for x in (p, z0, z, f, gg)))
            dt = time.perf_counter() - t0
            if flag == -1:
                raise MemoryError(f"{artifact_name(self.K)}_solve could not allocate its work arrays")
            return z, str(flag), 0, dt
        t0 = time.perf_counter()
        sol = self._nlpsol(x0=z0, p=p, lbx=lay.lbx, ubx=lay.ubx, lbg=lay.lbg, ubg=lay.ubg)
        dt = time.perf_counter() - t0
        st = self._nlpsol.stats()
        return (np.asarray(sol["x"]).ravel(), str(st.get("return_status", "")),
                int(st.get("iter_count", 0)), dt)

    def solve(self, grid, z0: np.ndarray | None = None,
              precheck: bool = True) -> tuple[ToppSolveResult, str]:
        g = ToppGrid.of(grid)
        if g.K != self.K:
            raise InputShapeError(f"grid_data has K={g.K} intervals but this solver was built for "
                                  f"K={self.K}; use a solver with K={g.K} or a grid of {self.K} intervals")
        if g.n != self.layout.n:
            raise InputShapeError(f"grid_data has {g.n} joints, the solver {self.layout.n}")
        if precheck:
            worst = pointwise_infeasibility(g)
            if worst is not None:
                return ToppSolveResult(s=g.s.copy(), b=np.zeros(g.K + 1), a=np.zeros(g.K),
                                       T=float("inf"), solve_time_s=0.0, max_violation=float("inf"),
                                       status="infeasible", worst=worst, solver=self.label,
                                       solver_status="not run: pointwise infeasible"), "infeasible"
        p = pack_parameters(g)
        z0 = self.layout.pack(initial_guess(g)) if z0 is None else np.asarray(z0, float)
        if z0.shape != (self.layout.nz,):
            raise InputShapeError(f"z0 must have shape ({self.layout.nz},), got {z0.shape}")
        z, solver_status, iters, dt = self._run(p, z0)
        return self.finish(g, z, dt, solver_status, iters)

    def finish(self, grid, z, dt: float = 0.0, solver_status: str = "",
               iterations: int = 0) -> tuple[ToppSolveResult, str]:
        """The residual check of a decision vector z → (result, status)."""
        b = self.layout.unpack(z)
        res = residuals(grid, b)
        ok = bool(np.all(np.isfinite(z))) and res["max_violation"] <= self.tol
        status = "optimal" if ok else "infeasible"
        bb = np.maximum(b, 0.0) if ok else b
        a = np.diff(bb) / (2 * grid.ds)
        T = traversal_time(grid.s, bb) if np.all(np.isfinite(bb)) else float("nan")
        return ToppSolveResult(s=grid.s.copy(), b=bb, a=a, T=T, solve_time_s=dt,
                               max_violation=res["max_violation"], status=status, worst=res["worst"],
                               solver=self.label, solver_status=solver_status, iterations=iterations,
                               z=np.asarray(z, float)), status


@lru_cache(maxsize=8)
def toppsolver(K: int = DEFAULT_K, backend: str = "ipopt", n: int = N_JOINTS):
    """A cached solver of ``backend`` (one nlpsol / one loaded library / one workspace per (K,
    backend, n joints)): a :class:`ToppSolver`, or for ``"tridiag"`` a
    :class:`opvc_codegen.topp_fast.TridiagToppSolver` (the same ``solve(grid)`` interface)."""
    if backend == "tridiag":
        from .topp_fast import TridiagToppSolver  # local import: topp_fast imports this module

        return TridiagToppSolver(K, n)
    if backend not in BACKENDS:
        raise ScenarioError(f"TOPP backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    return ToppSolver(K, backend, n=n)


# --------------------------------------------------------------------------------------------
# Profile
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ProfileTables:
    """The dynamics tables of a :class:`ToppProfile` and the facts of its node grid.

    ``s`` (2K+1,): the table points, the profile's nodes and interval midpoints; ``Gamma1``,
    ``Gamma2``, ``G`` (2K+1, n) and ``B`` (2K+1, n, n): Γ1, Γ2, Ĝ, B̂ there; ``dGamma1``,
    ``dGamma2``, ``dG``, ``dB``: their differences per table interval (value at i + w · slope,
    the linear interpolation every profile query uses). ``s0``, ``s1``: the first and last
    node; ``uniform``: equal node spacing h (to 1e-12 relative), ``inv_h`` = 1/h of the first
    interval (on a uniform grid :meth:`ToppProfile.locate` finds s by arithmetic with it).
    """

    s: np.ndarray
    Gamma1: np.ndarray
    Gamma2: np.ndarray
    G: np.ndarray
    B: np.ndarray
    dGamma1: np.ndarray
    dGamma2: np.ndarray
    dG: np.ndarray
    dB: np.ndarray
    s0: float
    s1: float
    uniform: bool
    inv_h: float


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
        # scalar fast path (the 1 kHz loop): Python lists and bisection, no array creation
        self._s_list, self._b_list, self._a_list = self.s.tolist(), self.b.tolist(), self.a.tolist()
        self._horizon = None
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
            self._tables = ProfileTables(tab_s, d.Gamma1, d.Gamma2, d.G, d.B, self._d_G1, self._d_G2,
                                         self._d_G, self._d_B, self._s0, self._s1, self._uniform,
                                         self._inv_h)
        else:
            self._tables = None

    # -- locating s ----------------------------------------------------------------------
    @property
    def K(self) -> int:
        return self.s.size - 1

    @property
    def tables(self) -> ProfileTables | None:
        """The dynamics tables (None for a profile made without ``robot`` and ``joint_path``)."""
        return self._tables

    def locate(self, s):
        """(clamped s, profile interval k, table interval i, table weight w) of the points ``s``:
        s_k <= s < s_k+1 on the nodes, tables.s[i] <= s < tables.s[i+1] with the weight w of
        tables.s[i+1] (every query interpolates ``value[i] + w · slope[i]``)."""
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
        ss, k, _, _ = self.locate(s)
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
        """(ṡ_r, s̈_r) at s in one call; a Python float gives two floats (fast scalar path)."""
        if type(s) is float:
            s = min(max(s, self._s0), self._s1)
            k = bisect.bisect_right(self._s_list, s) - 1
            k = min(max(k, 0), len(self._a_list) - 1)
            a = self._a_list[k]
            b = self._b_list[k] + 2.0 * a * (s - self._s_list[k])
            return (math.sqrt(b) if b > 0.0 else 0.0), a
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
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G1, self._d_G1, i, w)

    def gamma2(self, s) -> np.ndarray:
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G2, self._d_G2, i, w)

    def gravity(self, s) -> np.ndarray:
        """Ĝ(s) (…, 7)."""
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G, self._d_G, i, w)

    def mass_matrix(self, s) -> np.ndarray:
        """B̂(s) (…, 7, 7)."""
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_B, self._d_B, i, w)

    def scalable_torque(self, s) -> np.ndarray:
        """Γ1 s̈_r + Γ2 ṡ_r² (eq. 28 with γ = 1), shape (..., 7)."""
        ss, k, i, w = self.locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        g1 = self._tab_G1[i] + ww * self._d_G1[i]
        g2 = self._tab_G2[i] + ww * self._d_G2[i]
        return g1 * a[..., None] + g2 * b[..., None]

    def tau(self, s) -> np.ndarray:
        """Nominal torque along the profile, Γ1 s̈_r + Γ2 ṡ_r² + G (tabulated)."""
        _, _, i, w = self.locate(s)
        return self.scalable_torque(s) + self._tab_G[i] + w[..., None] * self._d_G[i]

    def qp_data(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scalable torque (…,7), Ĝ (…,7), B̂ (…,7,7)) at s in one call — what (34) needs."""
        ss, k, i, w = self.locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        sc = (self._tab_G1[i] + ww * self._d_G1[i]) * a[..., None] \
            + (self._tab_G2[i] + ww * self._d_G2[i]) * b[..., None]
        G = self._tab_G[i] + ww * self._d_G[i]
        B = self._tab_B[i] + ww[..., None] * self._d_B[i]
        return sc, G, B

    def _build_horizon_tables(self) -> None:
        """Per-cell polynomial tables on the nodes + midpoints (the cells of the dynamics tables).

        Γ1, Γ2, Ĝ, B̂ are linear on every cell [t_j, t_j+1]; every cell lies in one profile
        interval k, where s̈_r = a_k and ṡ_r² is linear, so the scalable torque Γ1 a_k + Γ2 ṡ_r²
        is a quadratic A0 + A1 w + A2 w² in the cell coordinate w ∈ [0, 1]. One gather per step
        then gives all N horizon points of (34).
        """
        s, tab_s = self.s, self._tab_s
        G1, G2, G, B = self._tab_G1, self._tab_G2, self._tab_G, self._tab_B
        h = np.diff(tab_s)
        k = np.arange(h.size) // 2  # profile interval of cell j
        ak = self.a[k][:, None]
        beta0 = (self.b[k] + 2.0 * self.a[k] * (tab_s[:-1] - s[k]))[:, None]
        beta1 = (2.0 * self.a[k] * h)[:, None]
        A0 = ak * G1[:-1] + beta0 * G2[:-1]
        A1 = ak * self._d_G1 + beta1 * G2[:-1] + beta0 * self._d_G2
        A2 = beta1 * self._d_G2
        P = np.stack([A0, A1, A2, G[:-1], self._d_G], axis=1)  # (cells, 5, n)
        Bt = np.stack([B[:-1], self._d_B], axis=1)  # (cells, 2, n, n)
        uniform = bool(np.allclose(h, h[0], rtol=1e-9, atol=0.0))
        self._horizon = (P, Bt, h.size, uniform, float(tab_s[0]), 1.0 / float(h[0]))
        self._tab_s_list = tab_s.tolist()  # horizon_data's scalar cell location

    def horizon_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, Bt): per cell j of ``tables.s``, P[j] = (A0, A1, A2, Ĝ, dĜ) (5, n) with the scalable
        torque A0 + A1 w + A2 w² and Ĝ + w dĜ, and Bt[j] = (B̂, dB̂) (2, n, n), w the cell
        coordinate (built on first use, then shared with :meth:`horizon_data`)."""
        if self._horizon is None:
            self._build_horizon_tables()
        return self._horizon[0], self._horizon[1]

    def horizon_data(self, sk: np.ndarray, dv: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """a_k = Γ1 s̈_r + Γ2 ṡ_r² and c_k = Ĝ + B̂ Δv at the points ``sk`` (N,) — the data of (34),
        equal to ``scalable_torque(sk)`` and ``gravity(sk) + mass_matrix(sk) @ Δv`` to rounding.

        ``dv = None`` means Δv = 0 (law (37), opvc_robust): c_k = Ĝ without the product B̂ · 0.
        On a uniform grid the cells are located in Python floats (the N points of one step)."""
        if self._horizon is None:
            self._build_horizon_tables()
        P_all, Bt, ncell, uniform, t0_, inv_h = self._horizon
        if uniform and sk.ndim == 1:
            tl = self._tab_s_list
            js, ws = [], []
            try:
                for x in sk.tolist():
                    j = int((x - t0_) * inv_h)  # = astype(intp): truncation toward 0
                    if j > ncell - 1:
                        j = ncell - 1
                    elif j < 0:
                        j = 0
                    # rounding at a cell edge: t_j <= s < t_j+1 (the profile's right convention)
                    if x < tl[j]:
                        j -= 1  # (−1 below s_0 indexes the last cell, as numpy's ts[j] does)
                    if x >= tl[j + 1] and j < ncell - 1:
                        j += 1
                    t0 = tl[j]
                    js.append(j)
                    ws.append((x - t0) / (tl[j + 1] - t0))
            except (ValueError, OverflowError, ZeroDivisionError):  # NaN / inf s: numpy's semantics
                return self.horizon_data_reference(sk, np.zeros(Bt.shape[-1]) if dv is None else dv)
            w = np.array(ws)[:, None]
            ja = np.array(js, dtype=np.intp)
            P = P_all.take(ja, axis=0)  # (take: the same gather as P_all[j], less overhead)
            a = P[:, 0] + w * (P[:, 1] + w * P[:, 2])
            if dv is None:
                c = P[:, 3] + w * P[:, 4]
            else:
                Bd = Bt.take(ja, axis=0) @ dv  # (N, 2, n)
                c = P[:, 3] + w * P[:, 4] + Bd[:, 0] + w * Bd[:, 1]
            return a, c
        return self.horizon_data_reference(sk, np.zeros(Bt.shape[-1]) if dv is None else dv)

    def horizon_data_reference(self, sk: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`horizon_data` in array operations (the reference form; any grid and ``sk``)."""
        if self._horizon is None:
            self._build_horizon_tables()
        P_all, Bt, ncell, uniform, t0_, inv_h = self._horizon
        ts = self._tab_s
        if uniform:
            j = ((sk - t0_) * inv_h).astype(np.intp)
            np.minimum(j, ncell - 1, out=j)
            np.maximum(j, 0, out=j)
            # rounding at a cell edge: enforce t_j <= s < t_j+1 (the profile's right convention)
            j -= sk < ts[j]
            j += (sk >= ts[j + 1]) & (j < ncell - 1)
        else:
            j = np.searchsorted(ts, sk, side="right") - 1
            np.minimum(j, ncell - 1, out=j)
            np.maximum(j, 0, out=j)
        t0 = ts[j]
        w = ((sk - t0) / (ts[j + 1] - t0))[:, None]
        P = P_all[j]
        a = P[:, 0] + w * (P[:, 1] + w * P[:, 2])
        Bd = Bt[j] @ dv  # (N, 2, n)
        c = P[:, 3] + w * P[:, 4] + Bd[:, 0] + w * Bd[:, 1]
        return a, c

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


def solve_topp(robot, joint_path, K: int = DEFAULT_K, check: bool = True,
               backend: str | ToppSolver = "ipopt", tol_violation: float = VIOLATION_TOL,
               ipopt_options: dict | None = None, grid: ToppGrid | None = None) -> ToppProfile:
    """Solve (23)-(27) with Δv = 0 on a uniform K-interval grid (deterministic).

    ``backend``: ``"ipopt"`` (default), ``"fatrop"``, ``"generated"``, ``"tridiag"`` or a solver
    object with ``solve(grid, precheck=)`` (a :class:`ToppSolver`, a ``TridiagToppSolver``).
    ``grid``: ``make_grid(robot, joint_path, K)`` when the caller has made it already.
    Raises :class:`ToppInfeasibleError` if the problem is infeasible (named s and joint) or the
    solution violates a constraint by more than ``tol_violation`` (relative to the limit's
    half-range).
    """
    K = check_K(K)
    t0 = time.perf_counter()
    grid = make_grid(robot, joint_path, K) if grid is None else grid
    gravity_msg = check_feasibility(grid) if check else None
    if not isinstance(backend, str):
        solver = backend
    elif backend == "tridiag":
        from .topp_fast import TridiagToppSolver

        solver = (toppsolver(K, backend, grid.n) if tol_violation == VIOLATION_TOL else
                  TridiagToppSolver(K, grid.n, tol=tol_violation))
    elif ipopt_options or tol_violation != VIOLATION_TOL:
        solver = ToppSolver(K, backend, tol=tol_violation, options=ipopt_options, n=grid.n)
    elif grid.n == N_JOINTS:
        solver = toppsolver(K, backend)      # the Panda's cached solver, as before
    else:
        solver = toppsolver(K, backend, grid.n)  # sized by the robot
    setup = time.perf_counter() - t0
    res, status = solver.solve(grid, precheck=False)
    if status != "optimal":
        if gravity_msg is not None:
            raise ToppInfeasibleError(gravity_msg)
        raise ToppInfeasibleError(res.message() + "; check the limits and the path")
    return ToppProfile(s=grid.s, b=res.b, a=res.a, T=res.T, solve_time_s=res.solve_time_s,
                       # IPOPT's own word as before; fatrop/generated: the residual check's
                       status=res.solver_status if solver.backend == "ipopt" else res.status,
                       robot=robot, joint_path=joint_path, grid=grid,
                       max_violation=res.max_violation, iterations=res.iterations,
                       setup_time_s=setup)
