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

Its backends (:mod:`opvc_codegen.topp_solvers`): ``"ipopt"`` and ``"fatrop"`` (in-process
``casadi.nlpsol``) and ``"generated"`` (the C library generated from the same NLP,
:mod:`opvc_codegen.topp_codegen`). The grid data is :class:`~opvc_codegen.topp_grid.ToppGrid`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from .errors import InputShapeError
from .topp_grid import DEFAULT_K, N_JOINTS, ToppGrid, check_K

N_STAGE_PARAMS_PER_JOINT = 5  # Γ1, Γ2, G, f', f'' at the midpoint
#: kinds of the constraint rows of one interval, in order (n rows each)
INTERVAL_KINDS = ("torque", "acceleration")


def stage_param_count(n: int) -> int:
    return 1 + N_STAGE_PARAMS_PER_JOINT * n + 1  # Δs_k, data, bmax at node k+1


def global_param_count(n: int) -> int:
    return 4 * n  # tau_max, tau_min, ddq_max, ddq_min


def artifact_name(K: int) -> str:
    """Name of the generated TOPP library for K intervals."""
    return f"opvc_topp_K{int(K)}"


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
