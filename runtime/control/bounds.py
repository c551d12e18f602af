"""The online dynamic bounds (6), bound inversion (11), the saturation sat(·) of (12) and the
least-violation policy.

Every control law used here is affine in s̈ once its feedback input is fixed, τ = β1 s̈ + β2
(:meth:`ControlLaw.beta <opvc_runtime.control.controller.ControlLaw.beta>`), so τ_min <= τ <= τ_max
is, per joint, an interval of s̈; s̈_min / s̈_max are the largest lower and the smallest upper end.
When s̈_min > s̈_max the bounds are inverted (eq. 11).

Inversion policy (what sat(·) does when the bounds invert):

* ``saturate`` (default): the paper's sat(·) taken literally, ``min(max(u, s̈_min), s̈_max)``; when
  inverted this returns s̈_max.
* ``least_violation``: the s̈ minimising V(s̈) = max_j max(0, β1_j s̈ + β2_j − τ_max_j,
  τ_min_j − β1_j s̈ − β2_j), the largest torque-limit violation (N m). V is convex piecewise linear;
  its minimum lies at an intersection of a rising and a falling line, which is found exactly by
  enumerating those (at most n × n) intersections. When the bounds are not inverted the minimisers
  are exactly [s̈_min, s̈_max] and the result equals ``saturate``; in general u is projected onto
  the set of minimisers.
"""

from __future__ import annotations

import math

import numpy as np

from opvc_codegen.defaults import BETA_EPS


def sddot_bounds(beta1, beta2, tau_min, tau_max) -> tuple[float, float, bool]:
    """(s̈_min, s̈_max, inverted) of (6) from τ_min <= β1 s̈ + β2 <= τ_max, per joint an interval.

    A joint with |β1| <= :data:`BETA_EPS` does not constrain s̈; one that is outside its limits
    regardless of s̈ counts as an inversion (11) too. (-inf, inf) when nothing constrains s̈; NaN
    data give NaN bounds (not inverted: the step's torque is then NaN and the run diverges).
    """
    lo, hi, stuck = -math.inf, math.inf, False
    for b1, b2, t_lo, t_hi in zip(np.asarray(beta1, float).tolist(), np.asarray(beta2, float).tolist(),
                                  np.asarray(tau_min, float).tolist(), np.asarray(tau_max, float).tolist()):
        if abs(b1) <= BETA_EPS:
            stuck = stuck or b2 > t_hi or b2 < t_lo
            continue
        l = (t_lo - b2) / b1
        h = (t_hi - b2) / b1
        if l > h:  # β1 < 0: the limits swap
            l, h = h, l
        if math.isnan(l) or math.isnan(h):
            return math.nan, math.nan, False
        lo = max(lo, l)
        hi = min(hi, h)
    return lo, hi, lo > hi or stuck


def saturate(u: float, lo: float, hi: float) -> float:
    """The paper's sat(·; lo, hi) taken literally: clamp to the lower, then to the upper bound."""
    return min(max(u, lo), hi)


def max_violation(sdd, beta1, beta2, tau_min, tau_max):
    """V(s̈) = largest torque-limit violation (N m, >= 0) of τ = β1 s̈ + β2 (s̈ a float or an array)."""
    x = np.asarray(sdd, float)[..., None]
    tau = beta1 * x + beta2
    v = np.maximum(tau - tau_max, tau_min - tau).max(axis=-1)
    out = np.maximum(v, 0.0)
    return float(out) if np.ndim(sdd) == 0 else out


def least_violation(u: float, beta1, beta2, tau_min, tau_max) -> float:
    """Exact 1-D minimax: u projected onto argmin V(s̈) (module docstring).

    The 2n lines are l⁺_j = β1_j s̈ + β2_j − τ_max_j and l⁻_j = −β1_j s̈ − β2_j + τ_min_j. V is the
    upper envelope of them and of 0; its minimum is at an intersection of a rising and a falling line
    (or V is monotone / constant: then the plain bounds).
    """
    beta1 = np.asarray(beta1, float)
    beta2 = np.asarray(beta2, float)
    tau_min = np.asarray(tau_min, float)
    tau_max = np.asarray(tau_max, float)
    slopes = np.concatenate([beta1, -beta1])
    offs = np.concatenate([beta2 - tau_max, tau_min - beta2])
    up = slopes > BETA_EPS
    dn = slopes < -BETA_EPS
    flat_max = float(offs[~(up | dn)].max()) if np.any(~(up | dn)) else -math.inf
    lo, hi, _ = sddot_bounds(beta1, beta2, tau_min, tau_max)
    if not up.any() or not dn.any():
        # monotone envelope: no finite minimiser in general; the plain bounds
        return saturate(u, lo, hi) if lo <= hi else (hi if up.any() else lo)
    su, ou = slopes[up], offs[up]
    sd, od = slopes[dn], offs[dn]
    # intersections x = (od - ou) / (su - sd) for every rising/falling pair
    xs = ((od[None, :] - ou[:, None]) / (su[:, None] - sd[None, :])).ravel()
    vals = np.maximum((slopes[None, :] * xs[:, None] + offs[None, :]).max(axis=1), flat_max)
    vals = np.maximum(vals, 0.0)
    vmin = vals.min()
    if vmin <= 0.0:  # feasible: argmin V is exactly [s̈_min, s̈_max]
        return saturate(u, lo, hi)
    tied = xs[vals <= vmin + 1e-12 * max(1.0, abs(vmin))]
    return saturate(u, float(tied.min()), float(tied.max()))
