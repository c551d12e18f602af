"""The discretised TOPP (23)-(27), Δv = 0 — *what* is solved, shared by every algorithm and backend.

A grid s_0 = 0 < s_1 < ... < s_K = 1 of K intervals with, per interval midpoint, the path dynamics
Γ1, Γ2, G (eq. 21) and f', f'' (the torque (26) and joint-acceleration (27) rows of interval k are
linear in (b_k, b_{k+1}), b = ṡ²), the joint-velocity bound (4) of b at the nodes, and the limits
(:class:`ToppGrid`, :func:`make_grid`); the residual check of a profile b against those rows
(:func:`residuals`), the traversal time (23) of a piecewise-linear b (:func:`traversal_time`) and
the result type of every solver (:class:`ToppSolveResult`).

The modules above this one: :mod:`opvc_codegen.topp_nlp` (the convex NLP), :mod:`opvc_codegen.mvc`
(MVC (9), critical points), :mod:`opvc_codegen.topp_feasibility` (pre-check, initial guess),
:mod:`opvc_codegen.topp_solvers` (IPOPT/fatrop in-process, the generated NLP), :mod:`opvc_codegen.topp_fast`
(the tridiagonal solver), :mod:`opvc_codegen.topp` (``solve_topp`` and the profile).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .defaults import N_JOINTS, TOPP_K
from .dynamics import path_dynamics
from .errors import InputShapeError, ScenarioError

B_CAP = 1.0e6  # cap on the velocity bound of b where f' = 0 (no velocity limit)
MIN_INTERVALS = 10
DEFAULT_K = TOPP_K
VIOLATION_TOL = 1e-6  # relative to the half-range of each limit (torque, acceleration) / bmax


def check_K(K) -> int:
    if isinstance(K, bool) or not isinstance(K, (int, np.integer)):
        raise ScenarioError(f"TOPP grid size K must be an integer >= {MIN_INTERVALS}, got {K!r}")
    if K < MIN_INTERVALS:
        raise ScenarioError(
            f"TOPP grid size K={K} is too small; use K >= {MIN_INTERVALS} (e.g. 1000)"
        )
    return int(K)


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
