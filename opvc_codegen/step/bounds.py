"""The online bounds (6) of τ = β1 s̈ + β2, the inversion flag (11), the inversion policies (sat (12)
or least violation) and the exact Python-semantics helpers every kernel uses, on CasADi SX."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..defaults import BETA_EPS
from .layouts import NJ


# --------------------------------------------------------------------------- small exact helpers
# Python's max/min/sat semantics (runtime/control/bounds.py): max(a, b) is b only if b > a, etc.

def pmax(a, b):
    return ca.if_else(b > a, b, a)


def pmin(a, b):
    return ca.if_else(b < a, b, a)


def sat(u, lo, hi):
    """min(max(u, lo), hi) with Python's builtins (runtime/control/bounds.py saturate)."""
    return pmin(pmax(u, lo), hi)


def end_rule(u, s, sd, s_guard, terminal_stop):
    """ReferenceGenerator.end_rule (runtime/control/pvc.py): within 1/α of the end (s > s_guard,
    ṡ > 0) u_stop = −ṡ²/(2(1 − s)) itself when ``terminal_stop`` > 0, else u raised to u_stop
    (the guard); outside, u. (1 − s is replaced by 1 where the rule is off: no division by 0.)"""
    zone = ca.logic_and(s > s_guard, sd > 0.0)
    u_stop = -sd * sd / (2.0 * (1.0 - ca.if_else(zone, s, 0.0)))
    return ca.if_else(ca.logic_and(zone, ca.logic_or(terminal_stop > 0, u < u_stop)), u_stop, u)


def all_finite(v):
    """1 iff every entry of v is finite (sum of v·2⁻¹¹ is finite iff every entry is)."""
    return ca.fabs(ca.sum1(v * 2.0 ** -11)) < ca.inf


def _select(c, a, b):
    return ca.if_else(c, a, b)



def bounds6(beta1, beta2, tlo, thi):
    """s̈_min, s̈_max of τ = β1 s̈ + β2 within [τ_lo, τ_hi] (eq. 6) and the inverted flag (eq. 11),
    runtime/control/bounds.py sddot_bounds operation for operation."""
    lo, hi = ca.SX(-np.inf), ca.SX(np.inf)
    stuck = ca.SX(0)
    for j in range(beta1.numel()):
        b1 = beta1[j]
        flat = ca.logic_not(ca.logic_or(b1 > BETA_EPS, b1 < -BETA_EPS))
        bsafe = ca.if_else(flat, 1.0, b1)
        r1 = (tlo[j] - beta2[j]) / bsafe
        r2 = (thi[j] - beta2[j]) / bsafe
        lj = ca.if_else(r1 <= r2, r1, r2)
        hj = ca.if_else(r1 <= r2, r2, r1)
        lo = ca.if_else(ca.logic_and(ca.logic_not(flat), lj > lo), lj, lo)
        hi = ca.if_else(ca.logic_and(ca.logic_not(flat), hj < hi), hj, hi)
        stuck = ca.logic_or(stuck, ca.logic_and(flat, ca.logic_or(beta2[j] > thi[j], beta2[j] < tlo[j])))
    return lo, hi, ca.logic_or(lo > hi, stuck)



# --------------------------------------------------------------------------- least violation


@lru_cache(maxsize=None)
def least_violation_function(name: str = "opvc_step_least_violation", n: int = NJ) -> ca.Function:
    """runtime/control/bounds.py least_violation (exact 1-D minimax over the 14 violation lines), on SX.

    Inputs (u, lo, hi, β1, β2, τ_lo, τ_hi) -> s̈; lo, hi are the bounds (6) of the same data.
    The rising lines are l⁺_j = β1_j s̈ + β2_j − τ_hi_j for β1_j > eps and l⁻_j = −β1_j s̈ − β2_j
    + τ_lo_j for β1_j < −eps, the falling ones the other line of each joint, so the Python
    reference's rising × falling intersections are exactly the 7 × 7 joint pairs below (a flat
    joint, |β1_j| <= eps, has neither and enters only through the envelope and ``flat_max``).
    """
    NJ = n
    u, lo, hi = ca.SX.sym("u"), ca.SX.sym("lo"), ca.SX.sym("hi")
    b1, b2 = ca.SX.sym("beta1", NJ), ca.SX.sym("beta2", NJ)
    tlo, thi = ca.SX.sym("tau_lo", NJ), ca.SX.sym("tau_hi", NJ)
    lp_o = b2 - thi  # offset of l⁺_j (slope β1_j)
    lm_o = tlo - b2  # offset of l⁻_j (slope −β1_j)
    pos = [b1[j] > BETA_EPS for j in range(NJ)]
    neg = [b1[j] < -BETA_EPS for j in range(NJ)]
    flat = [ca.logic_not(ca.logic_or(pos[j], neg[j])) for j in range(NJ)]
    flat_max = ca.SX(-np.inf)
    any_up = ca.SX(0)
    for j in range(NJ):
        flat_max = pmax(flat_max, ca.if_else(flat[j], ca.fmax(lp_o[j], lm_o[j]), -np.inf))
        any_up = ca.logic_or(any_up, ca.logic_not(flat[j]))
    # rising line of joint j: slope su_j = |β1_j|-signed, offset ou_j; falling: slope sd_j, od_j
    su = [ca.if_else(pos[j], b1[j], -b1[j]) for j in range(NJ)]
    ou = [ca.if_else(pos[j], lp_o[j], lm_o[j]) for j in range(NJ)]
    sdn = [-su[j] for j in range(NJ)]
    od = [ca.if_else(pos[j], lm_o[j], lp_o[j]) for j in range(NJ)]
    vmin = ca.SX(np.inf)
    xs, vals, valid = [], [], []
    for p in range(NJ):
        for q in range(NJ):
            x = (od[q] - ou[p]) / (su[p] - sdn[q])
            v = ca.fmax(b1[0] * x + lp_o[0], -b1[0] * x + lm_o[0])
            for jj in range(1, NJ):
                v = ca.fmax(v, ca.fmax(b1[jj] * x + lp_o[jj], -b1[jj] * x + lm_o[jj]))
            v = ca.fmax(ca.fmax(v, flat_max), 0.0)
            ok = ca.logic_and(ca.logic_not(flat[p]), ca.logic_not(flat[q]))
            vmin = ca.if_else(ok, ca.fmin(vmin, v), vmin)
            xs.append(x)
            vals.append(v)
            valid.append(ok)
    tol = 1e-12 * ca.fmax(1.0, ca.fabs(vmin))
    tmin, tmax = ca.SX(np.inf), ca.SX(-np.inf)
    for x, v, ok in zip(xs, vals, valid):
        tie = ca.logic_and(ok, v <= vmin + tol)
        tmin = ca.if_else(tie, ca.fmin(tmin, x), tmin)
        tmax = ca.if_else(tie, ca.fmax(tmax, x), tmax)
    out = ca.if_else(ca.logic_and(any_up, vmin > 0.0), sat(u, tmin, tmax), sat(u, lo, hi))
    return ca.Function(name, [u, lo, hi, b1, b2, tlo, thi], [out],
                       ["u", "lo", "hi", "beta1", "beta2", "tau_lo", "tau_hi"], ["sdd"], {"cse": True})


@lru_cache(maxsize=None)
def saturate_function(name: str = "opvc_step_saturate", n: int = NJ) -> ca.Function:
    u, lo, hi = ca.SX.sym("u"), ca.SX.sym("lo"), ca.SX.sym("hi")
    b1, b2 = ca.SX.sym("beta1", n), ca.SX.sym("beta2", n)
    tlo, thi = ca.SX.sym("tau_lo", n), ca.SX.sym("tau_hi", n)
    return ca.Function(name, [u, lo, hi, b1, b2, tlo, thi], [sat(u, lo, hi)],
                       ["u", "lo", "hi", "beta1", "beta2", "tau_lo", "tau_hi"], ["sdd"])



@lru_cache(maxsize=None)
def policy_function(n: int = NJ) -> ca.Function:
    """sat (index 0) or least violation (index 1): a switch, so the latter runs only when chosen."""
    return ca.Function.conditional("opvc_step_policy", [saturate_function(n=n), least_violation_function(n=n)],
                                   saturate_function(n=n))

