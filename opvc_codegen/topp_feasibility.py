"""The feasibility pre-check and the interior start of the TOPP (23)-(27), both from the MVC (9)
of :mod:`opvc_codegen.mvc`; shared by every backend (:mod:`opvc_codegen.topp_solvers`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ToppInfeasibleError
from .mvc import mvc_b
from .topp_grid import B_CAP, ToppGrid


def initial_guess(grid) -> np.ndarray:
    """Deterministic interior start b (K+1,): a quarter of the combined MVC, ramped at the ends."""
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
