"""Generated C solver for the convex TOPP (23)-(27), Δv = 0: a vectorised, stage-wise CasADi NLP.

The problem is the one of :mod:`opvc_codegen.topp` (Verscheure et al.): b_k = ṡ² at the K+1 nodes
with b_0 = b_K = 0, constant s̈ = a_k = (b_{k+1} − b_k)/(2Δs_k) per interval (eq. 25), torque (26)
and joint acceleration (27) at the interval midpoints with b̄ = (b_k + b_{k+1})/2, the joint
velocity bound b_k ≤ bmax_k at the interior nodes, objective Σ 2Δs_k/(√b_k + √b_{k+1}) = T.

For code generation it is written differently (same feasible set, same optimum):

* vectorised on the MX level: every operation acts on whole (2n × K) / (1 × K) matrices of grid
  data and variables (one MX node each), so the generated C holds loops over the grid instead of
  K unrolled copies (~2 MB of C that compiles in seconds; about 3x faster to evaluate and to
  differentiate than a ``Function.map`` over a per-interval SX function);
* stage-wise for fatrop: stage j = 0..K-2 is node k = j+1 with state x_j = b_k and control
  u_j = b_{k+1} (a copy, the gap-closing constraint is x_{j+1} − u_j = 0); the interval between
  node k and k+1 is a function of (x_j, u_j) only, so the Lagrangian Hessian is block diagonal.
  Stage 0 also holds interval 0 (b_0 = 0 substituted), the last stage interval K-1 (b_K = 0
  substituted), so only square roots of variables appear; below tiny floors √ and 1/· are
  continued by their tangents (fatrop's iterates may leave b ≥ 0: no NaN, still convex);
* every limit is a PARAMETER and enters the constraints normalised, (τ − mid)/half ∈ [−1, 1],
  q̈ likewise, b_k/bmax_k ≤ 1: the bounds lbg/ubg are constants, and one generated solver serves
  every path (and every set of limits) with the same K.

The parameter vector is the one of :func:`opvc_codegen.topp.pack_parameters`: stage k
(k = 0..K-1) holds [Δs_k, Γ1(n), Γ2(n), G(n), f′(n), f″(n) at the midpoint, bmax_{k+1}]
(bmax_K a dummy), then τmax, τmin, q̈max, q̈min (n each); :func:`pack_grid` builds it here.

Generated files (``generate_topp_artifact``): ``opvc_topp_K<K>.c`` (CasADi's code for the fatrop
``nlpsol`` plus a small wrapper ``opvc_topp_K<K>_solve``) and ``opvc_topp_K<K>.h`` (sizes and the
wrapper's prototype). The C links the casadi wheel's ``libfatrop``/``libblasfeo``. Like every
generated ipopt/fatrop solver it returns 0 even when the problem is infeasible: the caller checks
the constraint residual (``opvc_runtime.topp_solver`` does, and names the worst constraint).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping

import casadi as ca
import numpy as np

from .errors import InputShapeError, ScenarioError
from .topp import (
    B_CAP,
    GridShape,
    MIN_INTERVALS,
    check_K,
    global_param_count,
    make_grid,
    pack_parameters,
    stage_param_count,
)

N_JOINTS = 7
DEFAULT_K = 1000
GENERATOR_VERSION = "topp_codegen/2"

FATROP_OPTIONS: dict[str, Any] = {"print_level": 0, "tol": 1e-10, "max_iter": 200}
IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
    "ipopt.constr_viol_tol": 1e-9, "ipopt.max_iter": 500, "ipopt.mu_strategy": "adaptive",
}

#: kinds of the constraint rows of one interval, in order (n rows each)
INTERVAL_KINDS = ("torque", "acceleration")


def artifact_name(K: int) -> str:
    return f"opvc_topp_K{int(K)}"


# --------------------------------------------------------------------------------------------
# Grid data
# --------------------------------------------------------------------------------------------

GRID_FIELDS = ("s", "Gamma1", "Gamma2", "G", "dq", "ddq", "b_max_nodes",
               "tau_max", "tau_min", "ddq_max", "ddq_min")


@dataclass(frozen=True)
class ToppGridData(GridShape):
    """The numeric data of the discretised problem (same fields as ``topp.ToppGrid``)."""

    s: np.ndarray  # (K+1,) nodes
    Gamma1: np.ndarray  # (K, n) at the midpoints
    Gamma2: np.ndarray
    G: np.ndarray
    dq: np.ndarray  # f' at the midpoints
    ddq: np.ndarray  # f'' at the midpoints
    b_max_nodes: np.ndarray  # (K+1,) joint-velocity bound of b at the nodes
    tau_max: np.ndarray
    tau_min: np.ndarray
    ddq_max: np.ndarray
    ddq_min: np.ndarray

    @property
    def s_mid(self) -> np.ndarray:
        return 0.5 * (self.s[:-1] + self.s[1:])


def as_grid_data(grid) -> ToppGridData:
    """Validate a grid (``topp.ToppGrid``, :class:`ToppGridData` or a mapping with its fields)."""
    get = (lambda k: grid[k]) if isinstance(grid, Mapping) else (lambda k: getattr(grid, k))
    vals = {}
    for name in GRID_FIELDS:
        try:
            vals[name] = np.asarray(get(name), dtype=float)
        except (KeyError, AttributeError):
            raise InputShapeError(f"TOPP grid data: missing field {name!r} (fields: {GRID_FIELDS})") from None
    s = vals["s"]
    if s.ndim != 1 or s.size < MIN_INTERVALS + 1 or not np.all(np.diff(s) > 0):
        raise InputShapeError(f"TOPP grid data: s must be strictly increasing, shape (K+1,) with "
                              f"K >= {MIN_INTERVALS}; got shape {s.shape}")
    K = s.size - 1
    n = np.shape(vals["Gamma1"])[-1] if np.ndim(vals["Gamma1"]) == 2 else N_JOINTS
    for name in ("Gamma1", "Gamma2", "G", "dq", "ddq"):
        if vals[name].shape != (K, n):
            raise InputShapeError(f"TOPP grid data: {name} must have shape ({K}, {n}) (one row per "
                                  f"interval midpoint), got {vals[name].shape}")
    if vals["b_max_nodes"].shape != (K + 1,):
        raise InputShapeError(f"TOPP grid data: b_max_nodes must have shape ({K + 1},), "
                              f"got {vals['b_max_nodes'].shape}")
    for name in ("tau_max", "tau_min", "ddq_max", "ddq_min"):
        if vals[name].shape != (n,):
            raise InputShapeError(f"TOPP grid data: {name} must have shape ({n},), got {vals[name].shape}")
    for name, v in vals.items():
        if not np.all(np.isfinite(v)):
            raise InputShapeError(f"TOPP grid data: {name} has non-finite entries")
    if np.any(vals["tau_max"] <= vals["tau_min"]) or np.any(vals["ddq_max"] <= vals["ddq_min"]):
        raise InputShapeError("TOPP grid data: every upper limit must exceed its lower limit "
                              "(tau_max > tau_min, ddq_max > ddq_min)")
    if np.any(vals["b_max_nodes"][1:-1] <= 0):
        raise InputShapeError("TOPP grid data: b_max_nodes must be > 0 at the interior nodes")
    return ToppGridData(**vals)


def make_grid_data(robot, joint_path, K: int = DEFAULT_K) -> ToppGridData:
    """Uniform K-interval grid data of (23)-(27): the offline TOPP's own grid (identical data)."""
    return as_grid_data(make_grid(robot, joint_path, check_K(K)))


def pack_grid(grid) -> np.ndarray:
    """Grid data → parameter vector (the layout of ``topp.pack_parameters``)."""
    return pack_parameters(as_grid_data(grid))


# --------------------------------------------------------------------------------------------
# Symbolic NLP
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


@dataclass
class StagewiseToppNLP:
    """The stage-wise NLP  min f(z; p) s.t. lbg <= g(z; p) <= ubg, lbx <= z <= ubx (MX)."""

    K: int
    n: int
    z: ca.MX
    p: ca.MX
    f: ca.MX
    g: ca.MX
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

    def as_dict(self) -> dict[str, ca.MX]:
        return {"x": self.z, "p": self.p, "f": self.f, "g": self.g}

    def unpack(self, z) -> np.ndarray:
        """Decision vector → b (K+1,) with b_0 = b_K = 0 (the copies b_k' are dropped)."""
        z = np.asarray(z, float).ravel()
        b = np.zeros(self.K + 1)
        b[1:-1] = z[0::2]
        return b

    def pack(self, b) -> np.ndarray:
        """b at the K+1 nodes → decision vector [b_1, b_2, b_2, b_3, ..., b_{K-1}]."""
        b = np.asarray(b, float).ravel()
        z = np.empty(self.nz)
        z[0::2] = b[1:-1]
        z[1::2] = b[2:-1]
        return z


@lru_cache(maxsize=4)
def stagewise_topp_nlp(K: int = DEFAULT_K, n: int = N_JOINTS) -> StagewiseToppNLP:
    """Build the stage-wise NLP for K intervals and n joints (see the module docstring)."""
    K = check_K(K)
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

    # bounds and labels, in the same row order
    kinds_iv = np.repeat(np.array(INTERVAL_KINDS, dtype=object), n)
    joints_iv = np.tile(np.arange(n), len(INTERVAL_KINDS))
    lbg, ubg, kind, joint, index = [], [], [], [], []

    def add_interval(k):
        lbg.append(-np.ones(nr)); ubg.append(np.ones(nr))
        kind.append(kinds_iv); joint.append(joints_iv); index.append(np.full(nr, k))

    def add_row(lo, hi, kd, jt, ix):
        lbg.append([lo]); ubg.append([hi]); kind.append(np.array([kd], dtype=object))
        joint.append([jt]); index.append([ix])

    for j in range(nst):
        node = j + 1
        if j < nst - 1:
            add_row(0.0, 0.0, "gap", -1, node + 1)
        if j == 0:
            add_interval(0)
        add_interval(node)
        add_row(-np.inf, 1.0, "velocity", -1, node)
    lbg, ubg = np.concatenate(lbg), np.concatenate(ubg)
    assert lbg.size == g.shape[0]
    structure = {
        "N": nst - 1,
        "nx": [1] * nst,
        "nu": [1] * (nst - 1) + [0],
        "ng": [2 * nr + 1] + [nr + 1] * (nst - 1),
    }
    return StagewiseToppNLP(
        K=K, n=n, z=z, p=p, f=f, g=g, lbg=lbg, ubg=ubg,
        lbx=np.zeros(2 * K - 3), ubx=np.full(2 * K - 3, np.inf), structure=structure,
        row_kind=np.concatenate(kind), row_joint=np.concatenate(joint).astype(int),
        row_index=np.concatenate(index).astype(int))


def solver_options(K: int, plugin: str = "fatrop", n: int = N_JOINTS) -> dict[str, Any]:
    if plugin == "fatrop":
        nlp = stagewise_topp_nlp(K, n)
        return {"structure_detection": "manual", **nlp.structure,
                "fatrop": dict(FATROP_OPTIONS), "print_time": False}
    if plugin == "ipopt":
        return {**IPOPT_OPTIONS, "print_time": False}
    raise ScenarioError(f"TOPP solver plugin must be 'fatrop' or 'ipopt', got {plugin!r}")


@lru_cache(maxsize=4)
def make_nlpsol(K: int = DEFAULT_K, plugin: str = "fatrop", n: int = N_JOINTS) -> ca.Function:
    """The CasADi nlpsol of the stage-wise NLP (the in-process reference and the code generator)."""
    nlp = stagewise_topp_nlp(K, n)
    return ca.nlpsol(f"opvc_topp_solver_K{K}", plugin, nlp.as_dict(),
                     solver_options(K, plugin, n))


def initial_guess(grid) -> np.ndarray:
    """Deterministic interior start b (K+1,): a quarter of a crude velocity cap, ramped at ends.

    The cap per node is min(bmax, quasi-static torque/acceleration bound at a = 0); the ramp
    keeps |s̈| moderate near s_0 and s_K. Only positivity matters (the solvers start infeasible).
    """
    g = as_grid_data(grid)
    mid_t = 0.5 * (g.tau_max + g.tau_min)
    half_t = 0.5 * (g.tau_max - g.tau_min)
    mid_a = 0.5 * (g.ddq_max + g.ddq_min)
    half_a = 0.5 * (g.ddq_max - g.ddq_min)
    with np.errstate(divide="ignore", invalid="ignore"):
        # |Γ2 b + G − mid| <= half with a = 0  ->  b <= (half − |G − mid|)/|Γ2|
        rt = np.where(np.abs(g.Gamma2) > 0, (half_t - np.abs(g.G - mid_t)) / np.abs(g.Gamma2), np.inf)
        ra = np.where(np.abs(g.ddq) > 0, (half_a - np.abs(mid_a)) / np.abs(g.ddq), np.inf)
    cap_mid = np.minimum(np.min(rt, axis=1), np.min(ra, axis=1))
    cap_mid = np.where(np.isfinite(cap_mid) & (cap_mid > 0), cap_mid, 1e-2)
    cap_mid = np.minimum(cap_mid, B_CAP)
    cap = np.concatenate([[cap_mid[0]], np.minimum(cap_mid[:-1], cap_mid[1:]), [cap_mid[-1]]])
    cap = np.minimum(cap, g.b_max_nodes)
    b = 0.25 * cap
    L = g.s[-1] - g.s[0]
    dist = np.minimum(g.s - g.s[0], g.s[-1] - g.s) / L
    b = np.minimum(b, np.median(b) * np.minimum(1.0, 20 * dist))
    b[0] = b[-1] = 0.0
    b[1:-1] = np.maximum(b[1:-1], 1e-6)
    return b


# --------------------------------------------------------------------------------------------
# Residual check (the generated code returns 0 even when infeasible)
# --------------------------------------------------------------------------------------------

VIOLATION_TOL = 1e-6  # relative to the half-range of each limit (torque, acceleration) / bmax


def residuals(grid, b) -> dict[str, Any]:
    """Violations of (26), (27) and the velocity bound by the profile b (K+1,) on ``grid``.

    Returns ``max_violation`` (relative: (τ − τmax)/half-range etc., b/bmax − 1), ``worst``
    (kind, joint 1-based or None, s, value, limit, violation in physical units) and the per-kind
    maxima. b_0 = b_K = 0 and (ṡ²)' = 2 s̈ hold by construction (a is derived from b).
    """
    g = as_grid_data(grid)
    b = np.asarray(b, float)
    a = np.diff(b) / (2 * g.ds)
    bm = 0.5 * (b[:-1] + b[1:])
    tau = g.Gamma1 * a[:, None] + g.Gamma2 * bm[:, None] + g.G
    qdd = g.dq * a[:, None] + g.ddq * bm[:, None]
    half_t = 0.5 * (g.tau_max - g.tau_min)
    half_a = 0.5 * (g.ddq_max - g.ddq_min)
    cand = []
    for kind, val, lo, hi, half in (("torque", tau, g.tau_min, g.tau_max, half_t),
                                    ("acceleration", qdd, g.ddq_min, g.ddq_max, half_a)):
        over = np.maximum(val - hi, lo - val)  # physical
        rel = over / half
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
    if not np.all(np.isfinite(b)):
        return {"max_violation": float("inf"), "worst": {"kind": "non-finite solution", "joint": None,
                "s": float(g.s[int(np.argmax(~np.isfinite(b)))]), "violation": float("inf"),
                "relative": float("inf")}, "by_kind": {}}
    worst = max(cand, key=lambda c: c["relative"])
    return {"max_violation": float(worst["relative"]), "worst": worst,
            "by_kind": {c["kind"]: c["relative"] for c in cand}}


def pointwise_infeasibility(grid) -> dict[str, Any] | None:
    """None if at every midpoint some (s̈, ṡ² ≥ 0) meets (26)-(27); else the worst constraint there.

    An exact 2-variable LP per midpoint (:func:`opvc_codegen.mvc.mvc_b`). It is necessary for
    feasibility and catches the usual failures (torque limits below gravity) before the solver
    runs; the residual check after the solve catches the rest.
    """
    from .mvc import mvc_b

    g = as_grid_data(grid)
    bmax = mvc_b(g.Gamma1, g.Gamma2, g.G, g.tau_min, g.tau_max, dq=g.dq, ddq=g.ddq,
                 ddq_min=g.ddq_min, ddq_max=g.ddq_max)
    bad = ~(bmax >= 0)
    if not np.any(bad):
        return None
    idx = np.flatnonzero(bad)
    half = 0.5 * (g.tau_max - g.tau_min)
    over = np.maximum(g.G[idx] - g.tau_max, g.tau_min - g.G[idx])  # static (gravity) excess
    rel = over / half
    k_local, j = np.unravel_index(np.argmax(rel), rel.shape)
    k = int(idx[k_local])
    G = float(g.G[k, j])
    limit = float(g.tau_max[j] if G > g.tau_max[j] else g.tau_min[j])
    if rel[k_local, j] > 0:
        reason = (f"gravity torque of joint {j + 1} is {G:.4g} N·m, beyond its limit {limit:.4g} N·m, "
                  f"and no s̈, ṡ² ≥ 0 compensates it")
    else:
        reason = "no s̈, ṡ² ≥ 0 satisfies the torque and acceleration limits together"
    return {"kind": "torque", "joint": int(j) + 1, "s": float(g.s_mid[k]), "value": G,
            "limit": limit, "violation": float(max(over[k_local, j], 0.0)),
            "relative": float(max(rel[k_local, j], 0.0)), "interval": k, "reason": reason,
            "n_infeasible_points": int(idx.size)}


def traversal_time(s, b) -> float:
    """T = Σ 2Δs/(√b_k + √b_{k+1}) (eq. 23 for the piecewise-linear b)."""
    sq = np.sqrt(np.maximum(np.asarray(b, float), 0.0))
    return float(np.sum(2 * np.diff(s) / (sq[:-1] + sq[1:])))


# --------------------------------------------------------------------------------------------
# Code generation
# --------------------------------------------------------------------------------------------


def _formulation_text(K: int, n: int, plugin: str) -> str:
    """A canonical text of the formulation: the NLP's expression graph, bounds, structure, options."""
    nlp = stagewise_topp_nlp(K, n)
    fun = ca.Function("nlp", [nlp.z, nlp.p], [nlp.f, nlp.g], ["z", "p"], ["f", "g"])
    h = hashlib.sha256()
    h.update(GENERATOR_VERSION.encode())
    h.update(f"K={K};n={n};plugin={plugin};casadi={ca.__version__}".encode())
    h.update(repr(sorted(solver_options(K, plugin, n).items())).encode())
    h.update(fun.serialize().encode())
    h.update(nlp.lbg.tobytes())
    h.update(nlp.ubg.tobytes())
    h.update((_WRAPPER_C + _HEADER_H).encode())  # the hand-written parts of the emitted files
    return h.hexdigest()


@lru_cache(maxsize=8)
def topp_formulation_hash(K: int = DEFAULT_K, n: int = N_JOINTS, plugin: str = "fatrop") -> str:
    """sha256 of the symbolic formulation the generated TOPP solver comes from."""
    return _formulation_text(check_K(K), n, plugin)


_WRAPPER_C = r"""
/* ---- opvc wrapper (generated by opvc_codegen.topp_codegen) ---------------------------------
 * The NLP of opvc_codegen.topp_codegen.stagewise_topp_nlp(K=@K@): bounds are constants of the
 * formulation and are filled here; every grid datum and limit is in the parameter vector p.
 */
#include <stdlib.h>

const char* @NAME@_formulation_hash(void) { return "@HASH@"; }
int @NAME@_sizes(long long* K, long long* n, long long* nz, long long* np_, long long* ng) {
  *K = @K@; *n = @N@; *nz = @NZ@; *np_ = @NP@; *ng = @NG@;
  return 0;
}

static void @NAME@_bounds(casadi_real* lbx, casadi_real* ubx, casadi_real* lbg, casadi_real* ubg) {
  casadi_int i, j, r = 0;
  const casadi_int nst = @K@ - 1, nr = 2 * @N@;
  for (i = 0; i < @NZ@; ++i) { lbx[i] = 0.0; ubx[i] = INFINITY; }
  for (j = 0; j < nst; ++j) {
    if (j < nst - 1) { lbg[r] = 0.0; ubg[r] = 0.0; ++r; }                 /* gap */
    if (j == 0) for (i = 0; i < nr; ++i) { lbg[r] = -1.0; ubg[r] = 1.0; ++r; } /* interval 0 */
    for (i = 0; i < nr; ++i) { lbg[r] = -1.0; ubg[r] = 1.0; ++r; }        /* interval j+1 */
    lbg[r] = -INFINITY; ubg[r] = 1.0; ++r;                                 /* velocity */
  }
}

/* Solve the TOPP: p (@NP@) parameters, z0 (@NZ@) initial guess, outputs z (@NZ@), f (1, = T),
 * g (@NG@, may be NULL). Returns 0 when the solver ran (NOT a proof of feasibility: check the
 * constraint residual), -1 on allocation failure, otherwise the nlpsol's return value. */
int @NAME@_solve(const casadi_real* p, const casadi_real* z0, casadi_real* z, casadi_real* f,
                 casadi_real* g) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  casadi_real *bx, *bg, *gbuf;
  int mem, flag, i;
  @FUN@_incref();
  @FUN@_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg < 8) sz_arg = 8;
  if (sz_res < 6) sz_res = 6;
  arg = (const casadi_real**) malloc(sizeof(casadi_real*) * sz_arg);
  res = (casadi_real**) malloc(sizeof(casadi_real*) * sz_res);
  iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  w = (casadi_real*) malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  bx = (casadi_real*) malloc(sizeof(casadi_real) * 2 * @NZ@);
  bg = (casadi_real*) malloc(sizeof(casadi_real) * 2 * @NG@);
  gbuf = g ? 0 : (casadi_real*) malloc(sizeof(casadi_real) * @NG@);
  if (!arg || !res || !iw || !w || !bx || !bg || (!g && !gbuf)) {
    free(arg); free(res); free(iw); free(w); free(bx); free(bg); free(gbuf);
    @FUN@_decref();
    return -1;
  }
  @NAME@_bounds(bx, bx + @NZ@, bg, bg + @NG@);
  for (i = 0; i < 8; ++i) arg[i] = 0;
  for (i = 0; i < 6; ++i) res[i] = 0;
  arg[0] = z0; arg[1] = p; arg[2] = bx; arg[3] = bx + @NZ@; arg[4] = bg; arg[5] = bg + @NG@;
  res[0] = z; res[1] = f; res[2] = g ? g : gbuf;
  mem = @FUN@_checkout();
  flag = @FUN@(arg, res, iw, w, mem);
  @FUN@_release(mem);
  free(arg); free(res); free(iw); free(w); free(bx); free(bg); free(gbuf);
  @FUN@_decref();
  return flag;
}
"""

_HEADER_H = r"""/* @NAME@: generated convex TOPP solver (eqs. (23)-(27) of the OPVC paper, Δv = 0), K = @K@.
 * Generated by opvc_codegen.topp_codegen from the symbolic formulation with hash
 *   @HASH@
 * Do not edit: regenerate with `opvc codegen`.
 *
 * Problem: stage-wise NLP in z = [b_1, b_2', b_2, b_3', ..., b_{K-1}] (b = ṡ² at the nodes,
 * b_k' copies), solved by fatrop (CasADi's generated nlpsol, links the casadi wheel's libfatrop
 * and libblasfeo). Parameters p: stage k = 0..K-1 holds [Δs_k, Γ1(n), Γ2(n), G(n), f'(n),
 * f''(n) at the midpoint, bmax_{k+1}] (bmax_K unused), then τmax, τmin, q̈max, q̈min (n each).
 * The solver returns 0 even when the problem is infeasible: check the residual yourself.
 *
 * Solution: b_0 = b_K = 0, b_k = z[2(k-1)] (k = 1..K-1), a_k = (b_{k+1} - b_k)/(2 Δs_k),
 * T = f = sum_k 2 Δs_k/(sqrt(b_k) + sqrt(b_{k+1})). Constraint rows g are normalised:
 * torque and joint acceleration (τ - mid)/half in [-1, 1], velocity b_k/bmax_k <= 1.
 * Start z0 anywhere with b > 0 (e.g. a quarter of the velocity cap, ramped to the ends).
 * Memory: each call mallocs and frees its work arrays; offline use (not for a 1 kHz loop).
 *
 * Build (the casadi wheel directory D = python -c "import casadi,os;print(os.path.dirname(casadi.__file__))"):
 *   cc -O2 -fPIC -shared -std=c99 -I$D/include @NAME@.c -o lib@NAME@.so \
 *      -L$D -lfatrop -lblasfeo -Wl,-rpath,$D -lm
 * From Python: opvc_runtime.topp_solver.GeneratedToppSolver(K=@K@) builds, caches and calls it.
 *
 *   double p[@UNAME@_NP], z0[@UNAME@_NZ], z[@UNAME@_NZ], T;
 *   ... fill p and z0 ...
 *   @NAME@_solve(p, z0, z, &T, NULL);
 */
#ifndef @GUARD@
#define @GUARD@

#ifdef __cplusplus
extern "C" {
#endif

#define @UNAME@_K @K@
#define @UNAME@_N_JOINTS @N@
#define @UNAME@_NZ @NZ@
#define @UNAME@_NP @NP@
#define @UNAME@_NG @NG@
#define @UNAME@_HASH "@HASH@"

const char* @NAME@_formulation_hash(void);
int @NAME@_sizes(long long* K, long long* n, long long* nz, long long* np_, long long* ng);
int @NAME@_solve(const double* p, const double* z0, double* z, double* f, double* g);

#ifdef __cplusplus
}
#endif
#endif
"""


def _fill(template: str, **kw) -> str:
    for k, v in kw.items():
        template = template.replace(f"@{k}@", str(v))
    return template


def generate_topp_artifact(K: int = DEFAULT_K, n: int = N_JOINTS, plugin: str = "fatrop") -> dict[str, str]:
    """filename → text of the generated TOPP solver (byte-identical on regeneration)."""
    K = check_K(K)
    name = artifact_name(K)
    nlp = stagewise_topp_nlp(K, n)
    solver = make_nlpsol(K, plugin, n)
    hsh = topp_formulation_hash(K, n, plugin)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    cg.add(solver)
    code = cg.dump()
    fun = solver.name()
    kw = dict(NAME=name, UNAME=name.upper(), GUARD=f"{name.upper()}_H", K=K, N=n, NZ=nlp.nz,
              NP=nlp.n_p, NG=nlp.ng, HASH=hsh, FUN=fun)
    banner = f"/* {name}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
    c_text = banner + code + _fill(_WRAPPER_C, **kw)
    return {f"{name}.c": c_text, f"{name}.h": _fill(_HEADER_H, **kw)}


def write_topp_artifact(out_dir, K: int = DEFAULT_K) -> list[str]:
    """Write the generated TOPP files into ``out_dir`` (normally ``opvc codegen`` does this)."""
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for fn, text in generate_topp_artifact(K).items():
        p = out / fn
        if p.exists() and p.read_bytes() == text.encode("utf-8"):
            continue
        p.write_text(text, encoding="utf-8", newline="\n")
        written.append(fn)
    return written


def link_flags() -> tuple[list[str], list[str]]:
    """(compile flags, link flags) for the generated TOPP C against the casadi wheel."""
    import os

    d = os.path.dirname(ca.__file__)
    return ([f"-I{os.path.join(d, 'include')}"],
            [f"-L{d}", "-lfatrop", "-lblasfeo", f"-Wl,-rpath,{d}", "-lm"])


# --------------------------------------------------------------------------------------------
# Registration with the artifact framework (opvc_codegen.codegen)
# --------------------------------------------------------------------------------------------

#: grid sizes for which the TOPP solver is generated (K = 1000 is the scenarios' default)
TOPP_GRID_SIZES = (DEFAULT_K,)


def register() -> None:
    """Register the TOPP artifact(s) in :data:`opvc_codegen.codegen.ARTIFACTS` (idempotent).

    Not done at import: ``codegen`` calls it, so that ``opvc codegen`` / ``--check`` and the
    manifest always see the same set of artifacts.
    """
    from . import codegen

    for K in TOPP_GRID_SIZES:
        name = artifact_name(K)
        if name not in codegen.ARTIFACTS:
            codegen.register_artifact(codegen.Artifact(
                name, produce=(lambda K=K: generate_topp_artifact(K)),
                formulation_hash=(lambda K=K: topp_formulation_hash(K)),
                description=f"convex TOPP (23)-(27) solver (fatrop), K = {K}"))
