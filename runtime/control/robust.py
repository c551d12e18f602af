"""Robust OPVC (``opvc_robust``, beyond the paper): :class:`OPVCRobust`, its model-error estimate
(:func:`theta_estimate`) and its braking look-ahead (:meth:`OPVCRobust.braking_bound`,
:func:`brake_backward`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from opvc_codegen.errors import ScenarioError

from opvc_runtime.control.bounds import BETA_EPS, sddot_bounds
from opvc_runtime.control.controller import ControlLaw
from opvc_runtime.control.opvc import OPVC
from opvc_runtime.control.params import StepParams


def theta_estimate(S_dt: np.ndarray, S_tt: np.ndarray, step_params: StepParams) -> np.ndarray:
    """θ = clip(S_dτ / (S_ττ + (1−λ) ρ²), θ_min, θ_max) per joint (step 2 of :class:`OPVCRobust`)
    from the estimator's sums; the one formula of θ (the compiled engine reads its kernel's
    S_dτ, S_ττ through it)."""
    p = step_params.params
    th = S_dt / (S_tt + (1.0 - step_params.lam) * step_params.reg2 + 1e-300)
    return np.minimum(np.maximum(th, p.theta_min), p.theta_max)


def _decel(lo_s, hi_s, cq, Bq: float) -> float:
    """−s̈_min of one grid point's rows at ṡ² = Bq (per joint s̈ between lo_s − cq Bq and
    hi_s − cq Bq, lo_s <= hi_s), 0 if their s̈ interval is empty or s̈_min >= 0."""
    smin, smax = -math.inf, math.inf
    for a, b, c in zip(lo_s, hi_s, cq):
        lo, hi = a - c * Bq, b - c * Bq
        if lo > smin:
            smin = lo
        if hi < smax:
            smax = hi
    return -smin if (smin <= smax and smin < 0.0) else 0.0


def brake_backward(blim, l1, l2, cq, ds2) -> tuple[float, float]:
    """(B_0 after the min with b_lim,0, B'_0) of the look-ahead's backward recursion
    (:class:`OPVCRobust`): grid points j = 0..M with the cap ``blim`` (M+1,), the rows' s̈ ends
    ``l1``, ``l2`` and slopes ``cq`` in ṡ² ((M+1, n): s̈ ∈ [l1 − cq ṡ², l2 − cq ṡ²], a joint that
    does not constrain s̈ as (−inf, inf, 0)) and ``ds2`` = 2 κ_b (s_{j+1} − s_j) (M,). NaN in
    ``blim`` gives NaN."""
    blim = np.asarray(blim, float).tolist()
    if any(math.isnan(x) for x in blim):
        return math.nan, math.nan
    l1, l2 = np.asarray(l1, float), np.asarray(l2, float)
    # the ends' order does not depend on ṡ² (both move by −cq ṡ²): sort them once
    lo_s, hi_s, cq = (x.tolist() for x in (np.minimum(l1, l2), np.maximum(l1, l2), np.asarray(cq, float)))
    ds2 = np.asarray(ds2, float).tolist()
    B = Bn = blim[-1]
    for j in range(len(blim) - 2, -1, -1):
        D = _decel(lo_s[j], hi_s[j], cq[j], B)
        # the capability at the faster end of the interval too (it shrinks with ṡ²): one
        # corrector step with the smaller of the two (an empty interval there means B + ds2 D is
        # above the MVC at s_j, which b_lim,j already caps)
        D2 = _decel(lo_s[j], hi_s[j], cq[j], B + ds2[j] * D)
        if D2 > 0.0:
            D = min(D, D2)
        Bn = B + ds2[j] * D
        B = min(blim[j], Bn)
    return B, Bn


class OPVCRobust(OPVC):
    """Robust OPVC (``opvc_robust``, beyond the paper): the QP (33)-(36) with a corrected
    prediction, noise margins per row and a braking row x <= x_b, solved by the generated
    ``opvc_qp_rows_N5`` (:mod:`opvc_codegen.qp`, ``row_bounds=True, x_bound=True``).

    Notation: a_k = Γ1 s̈_r + Γ2 ṡ_r² and Ĝ_k on the horizon s_k (the nominal tables, Δv = 0), ⊙
    per joint, dt = 1 ms, λ = exp(−dt/T_θ) (``theta_time``), parameters :class:`OpvcRobustParams
    <opvc_codegen.scenario.OpvcRobustParams>`. Every step, in this order:

    1. **Raw bounds (6)** from the measured state and the law in force (``bounds``): their
       inversions are ``inversions`` (the paper's definition, the metric of every method).
    2. **Model-error estimate** (``estimate``). β2⁰ = rnea(q, q̇, f''ṡ²) is the nominal torque of the
       reference without the s̈ term and without feedback, τ̂_ff = β2⁰ + β1 s̈_{i−1} the nominal
       inverse dynamics of the last commanded q̈_r, and d = β2 − β2⁰ what the law in force adds to
       it. Under (18), d = B̂(q)Δv; under (37), β2 = B̂ f''ṡ² + Ĝ + K_qΔq + D_qΔq̇, so
       d = K_qΔq + D_qΔq̇ − Ĉ(q, q̇): the law's residual against the full model, the same τ_c that
       (37)'s OPVC prediction holds (:meth:`ControlLaw.opvc_terms`). On a true robot with inertial
       parameters (1 + ε)× the model's, d ≈ ε τ̂_ff under either law, so per joint j (EW least
       squares, white noise in d averages out)::

           S_dτ ← λ S_dτ + (1−λ) d⊙τ̂_ff,   S_ττ ← λ S_ττ + (1−λ) τ̂_ff²
           θ = clip(S_dτ / (S_ττ + (1−λ) ρ²), θ_min, θ_max)         (ρ = theta_reg)
           r̂ ← λ_r r̂ + (1−λ_r)(d − θ⊙τ̂_ff)                        (λ_r = exp(−dt/residual_time))
           e = d − θ⊙τ̂_ff − r̂ (clipped at huber·σ̂ after 200 steps),  σ̂² ← λ σ̂² + (1−λ) e²
           m = κ_σ σ̂                                               (κ_σ = margin_sigma)

    3. **De-noised bounds** (``denoised_bounds``, once n·dt > 3 T_θ): s̈_min, s̈_max of
       τ(s̈) = (1+θ)⊙(β1 s̈ + β2⁰) + r̂, which sat(·) then uses; their inversions are
       ``own_inversions``.
    4. **QP** (``qp_data``, ``braking_bound``): a'_k = (1+θ)⊙a_k, c'_k = (1+θ)⊙Ĝ_k + r̂
       (``prediction = "paper"``: the paper's a_k, c_k of the law in force), per-row bounds
       ub = τ_max − min(m, β(τ_max − c')⁺), lb = τ_min + min(m, β(c' − τ_min)⁺) (β =
       margin_headroom: the margin never removes more than β of the headroom at x = 0, so the
       rest state stays feasible), the braking row x <= x_b, and the online w (below). x* → γ by
       the paper's filter (OPVC's).
    5. u of (14), then the end-of-path rule of every method (``end_rule``, ``terminal_stop``:
       within 1/α of the end u = −ṡ²/(2(1 − s)), the constant deceleration that stops at s = 1).
    6. **Brake now** (``brake_state``): if ṡ² > B_0 (the state can no longer be braked in time,
       below) u := min(u, s̈_min). Then sat(·) (12).

    Braking look-ahead (``braking_bound``). Grid s_j = min(s + j L/M, 1), j = 0..M (L =
    ``brake_horizon``, M = ``brake_N``), corrected rows at ṡ² = x ṡ_r²(s_j): X_j = the largest
    x in [0, 1] they allow, b_lim,j = X_j ṡ_r²(s_j); backward (the TOPP's backward integration
    over the look-ahead only, :func:`brake_backward`), B_M = b_lim,M, for j = M−1..0::

        D_j = max(0, −s̈_min(s_j, ṡ² = B_{j+1}))  (0 if the rows' s̈ interval is empty)
        B'_j = B_{j+1} + 2 κ_b D_j (s_{j+1} − s_j)
        D_j := min(D_j, D(s_j, B'_j)) if that interval is not empty; B'_j again  (corrector)
        B_j = min(b_lim,j, B'_j)

    The corrector evaluates the deceleration capability at the faster end of the interval too:
    it shrinks with ṡ², and without it (explicit step, κ_b = 0.7) ``cylinder_experiment``'s
    final braking was judged feasible from too high a speed (13 inversions at s > 0.994, e_max
    34 mm, one seed did not finish); with it κ_b = 0.85. M = 45 (spacing 0.0067 at L = 0.3): with
    M = 30 the same final braking under (37) on a plant with armature was still judged feasible
    from too high a speed (15 inversions, stall at s = 0.996) (docs, robust OPVC).

    B_0 := B'_0 (the largest ṡ² at s from which every grid point can still be reached at or below
    its feasible speed), x_b = B_0 / ṡ_r²(s) after the min with b_lim,0 (∞ where ṡ_r(s) ≈ 0).

    Online weighting (``weighting = "online"``): w_k = w_high if X_j < 1 on a grid point j in
    [k'−1, k'+2], k' the grid index of s_k (the estimated model makes the unscaled nominal
    profile infeasible there), else w_low; during the first 3 T_θ the flagged run that starts
    within 2 grid steps of s is masked (the departure from rest, where joints rest on their
    limits, is not weighted — as the offline rule does). ``"regions"``: the offline critical
    regions; ``"uniform"``: w_low.

    State variables (reset to 0 unless said): S_dτ, S_ττ, θ, r̂, σ̂² (``var_r``), m (``margin``),
    and the step's d, τ̂_ff, β2⁰ (``d``, ``tau_ff``, ``beta2_0``) (n each); ``sdd_prev``
    (s̈_{i−1}); ``n`` (steps since reset); ``start_end`` (end of the masked departure run, None
    until set); ``x_prev`` (1), γ (1); ``x_b``, ``B0`` (∞).
    """

    method = "opvc_robust"

    def __init__(self, robot, joint_path, profile, step_params: StepParams, *, solver=None,
                 weighting=None, critical_regions=None, law: ControlLaw | None = None) -> None:
        p = step_params.params
        if weighting is None and critical_regions is None:
            if p.weighting == "regions":
                raise ScenarioError('opvc_robust weighting = "regions" needs the offline weighting w(s): '
                                    'pass weighting=... or critical_regions=[...]')
            critical_regions = []
        sp = step_params
        self.lam, self.reg2, self.lam_r = sp.lam, sp.reg2, sp.lam_r
        self.warmup_steps = sp.warmup_steps
        self.brake_offsets, self.brake_step = sp.brake_offsets, sp.brake_step  # s_j − s, L/M
        self.window_bounds = (sp.window_lo, sp.window_hi)  # online w of point k: lo[k] <= j < hi[k]
        j = np.arange(sp.brake_offsets.size)
        self.window_mask = (j >= sp.window_lo[:, None]) & (j < sp.window_hi[:, None])  # (N, M+1)
        super().__init__(robot, joint_path, profile, step_params, solver=solver, weighting=weighting,
                         critical_regions=critical_regions, law=law)

    def default_solver(self, robot):
        """The generated QP with per-row bounds and the braking row x <= x_b."""
        from opvc_runtime.backend.qp_rows_solver import OpvcRowsSolver

        return OpvcRowsSolver(self.N, n=robot.model.nv)

    def reset(self) -> None:
        super().reset()
        n = self.model.nv
        self.S_dt = np.zeros(n)
        self.S_tt = np.zeros(n)
        self.theta = np.zeros(n)
        self.r_hat = np.zeros(n)
        self.var_r = np.zeros(n)
        self.margin = np.zeros(n)
        self.beta2_0 = np.zeros(n)
        self.d = np.zeros(n)
        self.tau_ff = np.zeros(n)
        self.own_inversions: list[tuple[float, float]] = []
        self.sdd_prev = 0.0
        self.n = 0
        self.start_end: float | None = None
        self.x_b = math.inf
        self.B0 = math.inf
        self.X_grid = np.ones(0)

    def result_extra(self) -> dict[str, Any]:
        # own_inversions goes to results.json; θ at the end stays in SimResult.extra
        return {"own_inversions": len(self.own_inversions), "theta": self.theta.tolist()}

    # -- step 2: θ, r̂, σ̂ ---------------------------------------------------------------------
    def estimate(self, q, dq, f2, sd) -> None:
        p = self.params
        b20 = pin.rnea(self.model, self.data, q, dq, f2 * (sd * sd)).copy()
        self.beta2_0 = b20
        self.d = d = self.beta2 - b20
        self.tau_ff = tff = b20 + self.beta1 * self.sdd_prev
        lam = self.lam
        self.S_dt = lam * self.S_dt + (1.0 - lam) * d * tff
        self.S_tt = lam * self.S_tt + (1.0 - lam) * tff * tff
        self.theta = theta_estimate(self.S_dt, self.S_tt, self.step_params)
        dr = d - self.theta * tff
        if self.lam_r is not None:
            self.r_hat = self.lam_r * self.r_hat + (1.0 - self.lam_r) * dr
        e = dr - self.r_hat
        if p.huber > 0 and self.n > 200:
            lim = p.huber * np.sqrt(self.var_r) + 1e-6
            e = np.minimum(np.maximum(e, -lim), lim)
        self.var_r = lam * self.var_r + (1.0 - lam) * e * e
        self.margin = p.margin_sigma * np.sqrt(self.var_r)

    def row_bounds(self, c):
        """Per-row (lb, ub) of the corrected rows with constant part ``c`` (…, n): the limits
        shrunk by the noise margin m, at most ``margin_headroom`` of the headroom at x = 0."""
        beta = self.params.margin_headroom
        m, tmax, tmin = self.margin, self.tau_max, self.tau_min
        ub = tmax - np.minimum(m, beta * np.maximum(tmax - c, 0.0))
        lb = tmin + np.minimum(m, beta * np.maximum(c - tmin, 0.0))
        return lb, ub

    # -- step 4: the QP data --------------------------------------------------------------------
    def braking_bound(self, s: float) -> float:
        """x_b of the braking look-ahead (class docstring); sets ``X_grid`` and ``B0``."""
        fp = self.profile
        tb = fp.tables
        sk = np.minimum(s + self.brake_offsets, 1.0)
        g1 = 1.0 + self.theta
        ss, k, i, w = fp.locate(sk)  # (ToppProfile.s_dot_sq, s_ddot, gamma1, gamma2, gravity at sk)
        a = fp.a[k]
        b = np.maximum(fp.b[k] + 2 * a * (ss - fp.s[k]), 0.0)  # ṡ_r² at s_j
        W = w[:, None]
        G1 = tb.Gamma1[i] + W * tb.dGamma1[i]
        G2 = tb.Gamma2[i] + W * tb.dGamma2[i]
        G = tb.G[i] + W * tb.dG[i]
        # corrected rows at ṡ² = x ṡ_r²: A x + C, and in s̈ at ṡ² = B: P s̈ + Q B + C
        A = g1 * (G1 * a[:, None] + G2 * b[:, None])
        C = g1 * G + self.r_hat
        P, Q = g1 * G1, g1 * G2
        lb, ub = self.row_bounds(C)
        uC, lC = ub - C, lb - C
        # X_j: the largest x in [0, 1] every row allows (by its upper limit where A > 0, lower where A < 0)
        xu = np.full(A.shape, np.inf)
        np.divide(uC, A, out=xu, where=A > BETA_EPS)
        np.divide(lC, A, out=xu, where=A < -BETA_EPS)
        X = np.minimum(np.maximum(xu.min(axis=1), 0.0), 1.0)
        self.X_grid = X
        ok = np.abs(P) > BETA_EPS  # joints that constrain s̈ at s_j
        Ps = np.where(ok, P, 1.0)
        l1 = np.where(ok, lC / Ps, -np.inf)
        l2 = np.where(ok, uC / Ps, np.inf)
        cq = np.where(ok, Q / Ps, 0.0)
        ds2 = 2.0 * self.params.brake_kappa * np.diff(sk)
        B, self.B0 = brake_backward(X * b, l1, l2, cq, ds2)
        return B / b[0] if b[0] > 1e-9 else math.inf

    def online_weights(self, s: float) -> np.ndarray:
        """w_k of the online rule (class docstring) from ``X_grid``."""
        p = self.params
        crit = self.X_grid < 1.0 - 1e-9
        if self.start_end is None or (self.n <= self.warmup_steps
                                      and s < max(self.start_end, 0.0) + 2 * self.brake_step):
            end = -1
            if crit[:3].any():  # a flagged run starting within 2 grid steps: up to its first gap
                i0 = int(np.argmax(crit))
                gap = np.flatnonzero(~crit[i0:])
                end = i0 + (int(gap[0]) - 1 if gap.size else crit.size - 1 - i0)
            self.start_end = s + self.brake_offsets[min(end + 1, crit.size - 1)] if end >= 0 else -1.0
        if self.start_end > 0:
            crit = crit & ((s + self.brake_offsets) >= self.start_end)
        flagged = (self.window_mask & crit).any(axis=1)  # a flagged grid point in k's window
        return np.where(flagged, p.w_high, p.w_low)

    def qp_data(self, s: float, fb: np.ndarray, q=None, dq=None):
        """a', c' (N, n), w (N,), lb, ub (N, n) and x_b of the robust QP at s."""
        p = self.params
        if p.prediction == "theta":
            a, c = self.profile.horizon_data(self.horizon(s))  # the nominal tables, Δv = 0
            g1 = 1.0 + self.theta
            a = g1 * a
            c = g1 * c + self.r_hat
        else:  # ablation: the paper's prediction (34) of the law in force
            a, c, _ = super().qp_data(s, fb, q, dq)
        x_b = self.braking_bound(s)
        self.x_b = x_b if p.braking else math.inf
        if p.weighting == "online":
            w = self.online_weights(s)
        elif p.weighting == "uniform":
            w = np.full(self.N, p.w_low)
        else:
            w = np.asarray(self.weighting(self.horizon(s)), float)
        lb, ub = self.row_bounds(c)
        return a, c, w, lb, ub, self.x_b

    def solve_qp(self, s, fb):
        a, c, w, lb, ub, x_b = self.qp_data(s, fb)
        return self.solver.solve(a, c, w, self.x_prev, lb, ub, x_b)

    # -- the step ---------------------------------------------------------------------------------
    def step(self, t: float, s: float, sd: float, q, dq, fb, f1, f2) -> float:
        p = self.params
        self.q_m, self.dq_m = q, dq
        self.n += 1
        sd_r, sdd_r = self.profile.state(s)
        self.bounds(q, dq, fb, f1, f2, sd)           # 1. raw bounds (6): the paper's inversions
        if self.inverted:
            self.inversions.append((t, s))
        self.estimate(q, dq, f2, sd)                 # 2.
        if p.denoised_bounds and self.n > self.warmup_steps:   # 3.
            g1 = 1.0 + self.theta
            self.beta1 = g1 * self.beta1
            self.beta2 = g1 * self.beta2_0 + self.r_hat
            self.lo, self.hi, self.inverted = sddot_bounds(self.beta1, self.beta2, self.tau_lo_b, self.tau_hi_b)
        if self.inverted:
            self.own_inversions.append((t, s))
        self.update_gamma(t, s, sd, sd_r, sdd_r, fb)  # 4.
        g2 = self.gamma * self.gamma
        u = self.end_rule(g2 * sdd_r + self.half_alpha * (g2 * sd_r * sd_r - sd * sd), s, sd)  # 5.
        if p.brake_state and p.braking and sd * sd > self.B0 and math.isfinite(self.lo):  # 6.
            u = min(u, self.lo)
        self.u = u
        sdd = self.sat(u)
        self.sdd_prev = sdd
        return sdd
