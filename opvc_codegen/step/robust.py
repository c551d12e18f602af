"""The CasADi functions of the robust OPVC (opvc_robust, beyond the paper): the model-error estimate,
the de-noised bounds, the rows of its QP, the braking look-ahead, the online weights and the core
that chains them (:func:`robust_core_function`)."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .. import qp_explicit as _qpx
from .bounds import BETA_EPS, bounds6, end_rule, pmax, pmin, policy_function
from .layouts import DEFAULT_LAYOUT, NJ, PAR_FIELDS, layout


@lru_cache(maxsize=None)
def robust_qp_data_function(N: int, name: str | None = None, n: int = NJ) -> ca.Function:
    """OPVCRobust.qp_data's rows on SX (``prediction = "theta"``): from the nominal horizon data
    a_k, c_k (N·7, ToppProfile.horizon_data with Δv = 0), θ, r̂, m, τ_min, τ_max and β
    (margin_headroom): a' = (1+θ)⊙a, c' = (1+θ)⊙c + r̂ and the per-row lb, ub (N·7 each)."""
    name = name or f"opvc_step_robust_qp_data{N}"
    NJ = n
    a, c = ca.SX.sym("a", N * NJ), ca.SX.sym("c", N * NJ)
    theta, r_hat, m, tmin, tmax = (ca.SX.sym(k, NJ) for k in ("theta", "r_hat", "margin", "tau_min",
                                                               "tau_max"))
    beta = ca.SX.sym("beta")
    g1 = 1.0 + theta
    A, Cs, LB, UB = [], [], [], []
    for k in range(N):
        ak = g1 * a[k * NJ:(k + 1) * NJ]
        ck = g1 * c[k * NJ:(k + 1) * NJ] + r_hat
        lb, ub = _robust_row_bounds(ck, m, tmin, tmax, beta)
        A.append(ak); Cs.append(ck); LB.append(lb); UB.append(ub)  # noqa: E702
    return ca.Function(name, [a, c, theta, r_hat, m, tmin, tmax, beta],
                       [ca.vertcat(*A), ca.vertcat(*Cs), ca.vertcat(*LB), ca.vertcat(*UB)],
                       ["a", "c", "theta", "r_hat", "margin", "tau_min", "tau_max", "beta"],
                       ["a_r", "c_r", "lb", "ub"], {"cse": True})


@lru_cache(maxsize=None)
def robust_denoised_bounds_function(name: str = "opvc_step_robust_bounds", n: int = NJ) -> ca.Function:
    """OPVCRobust.step's de-noised bounds (step 3): eq. (6) for τ(s̈) = (1+θ)⊙(β1 s̈ + β2⁰) + r̂."""
    b1, b20, theta, r_hat, tlo, thi = (ca.SX.sym(k, n) for k in ("beta1", "beta2_0", "theta", "r_hat",
                                                                   "tau_lo_b", "tau_hi_b"))
    g1 = 1.0 + theta
    lo, hi, inv = bounds6(g1 * b1, g1 * b20 + r_hat, tlo, thi)
    return ca.Function(name, [b1, b20, theta, r_hat, tlo, thi], [lo, hi, inv],
                       ["beta1", "beta2_0", "theta", "r_hat", "tau_lo_b", "tau_hi_b"],
                       ["lo", "hi", "inverted"], {"cse": True})



# --------------------------------------------------------------------------- opvc_robust pieces
# Building blocks of the opvc_robust kernel (not yet in the generated library: compiled_support
# still sends opvc_robust to the Python reference). Each mirrors OPVCRobust in
# runtime/control/robust.py operation for operation; tests/test_step.py checks them against it to 1e-10
# on states of a cylinder run.


@lru_cache(maxsize=None)
def robust_estimate_function(name: str = "opvc_step_robust_estimate", n: int = NJ) -> ca.Function:
    """OPVCRobust.estimate on SX (model-error estimate θ, residual r̂, σ̂², margin m).

    Inputs: β1, β2 (the law's, eq. 6), β2⁰ = rnea(q, q̇, f''ṡ²), s̈_{i−1}, the state S_dτ, S_ττ,
    r̂, σ̂² (7 each), n (steps since reset, already counting this one) and the parameters λ, ρ²,
    λ_r, has_r (1: r̂ is updated), θ_min, θ_max, huber, κ_σ. Outputs the next S_dτ, S_ττ, θ, r̂,
    σ̂², m and d, τ̂_ff."""
    v = lambda nm: ca.SX.sym(nm, n)  # noqa: E731
    b1, b2, b20, S_dt, S_tt, r_hat, var_r = (v(k) for k in ("beta1", "beta2", "beta2_0", "S_dt", "S_tt",
                                                             "r_hat", "var_r"))
    sc_names = ("sdd_prev", "n", "lam", "reg2", "lam_r", "has_r", "theta_min", "theta_max", "huber",
                "margin_sigma")
    sdd_prev, n, lam, reg2, lam_r, has_r, th_min, th_max, huber, k_sig = (ca.SX.sym(k) for k in sc_names)
    d = b2 - b20
    tff = b20 + b1 * sdd_prev
    S_dt_n = lam * S_dt + (1.0 - lam) * d * tff
    S_tt_n = lam * S_tt + (1.0 - lam) * tff * tff
    th = S_dt_n / (S_tt_n + (1.0 - lam) * reg2 + 1e-300)
    theta = ca.fmin(ca.fmax(th, th_min), th_max)
    r_new = ca.if_else(has_r > 0, lam_r * r_hat + (1.0 - lam_r) * (d - theta * tff), r_hat)
    e = d - theta * tff - r_new
    lim = huber * ca.sqrt(var_r) + 1e-6
    e = ca.if_else(ca.logic_and(huber > 0, n > 200), ca.fmin(ca.fmax(e, -lim), lim), e)
    var_n = lam * var_r + (1.0 - lam) * e * e
    margin = k_sig * ca.sqrt(var_n)
    ins = [b1, b2, b20, S_dt, S_tt, r_hat, var_r, sdd_prev, n, lam, reg2, lam_r, has_r, th_min, th_max,
           huber, k_sig]
    in_names = ["beta1", "beta2", "beta2_0", "S_dt", "S_tt", "r_hat", "var_r", *sc_names]
    return ca.Function(name, ins, [S_dt_n, S_tt_n, theta, r_new, var_n, margin, d, tff], in_names,
                       ["S_dt_next", "S_tt_next", "theta", "r_hat_next", "var_r_next", "margin", "d", "tau_ff"],
                       {"cse": True})


def _robust_row_bounds(c, m, tau_min, tau_max, beta):
    """OPVCRobust.row_bounds: the limits shrunk by m, at most β of the headroom at x = 0."""
    ub = tau_max - ca.fmin(m, beta * ca.fmax(tau_max - c, 0.0))
    lb = tau_min + ca.fmin(m, beta * ca.fmax(c - tau_min, 0.0))
    return lb, ub


@lru_cache(maxsize=None)
def _robust_grid_point_function(n: int = NJ) -> ca.Function:
    """One grid point of the braking look-ahead: the corrected rows at s_j (SX)."""
    NJ = n
    A_, G_, G1_, G2_, theta, r_hat, m, tmin, tmax = (ca.SX.sym(k, NJ) for k in (
        "A", "G", "G1", "G2", "theta", "r_hat", "margin", "tau_min", "tau_max"))
    b, beta = ca.SX.sym("b"), ca.SX.sym("beta")
    g1 = 1.0 + theta
    A = g1 * A_
    C = g1 * G_ + r_hat
    lb, ub = _robust_row_bounds(C, m, tmin, tmax, beta)
    xmin = ca.SX(np.inf)
    for i in range(NJ):
        xu = ca.if_else(A[i] > BETA_EPS, (ub[i] - C[i]) / A[i],
                        ca.if_else(A[i] < -BETA_EPS, (lb[i] - C[i]) / A[i], np.inf))
        xmin = ca.fmin(xmin, xu)
    X = ca.fmin(ca.fmax(xmin, 0.0), 1.0)
    P = g1 * G1_
    Q = g1 * G2_
    ok = ca.fabs(P) > BETA_EPS
    Ps = ca.if_else(ok, P, 1.0)
    l1 = ca.if_else(ok, (lb - C) / Ps, -np.inf)
    l2 = ca.if_else(ok, (ub - C) / Ps, np.inf)
    cq = ca.if_else(ok, Q / Ps, 0.0)
    return ca.Function("opvc_step_robust_grid_point", [A_, G_, G1_, G2_, b, theta, r_hat, m, tmin, tmax, beta],
                       [X, X * b, ca.vertcat(l1, l2, cq)],
                       ["A", "G", "G1", "G2", "b", "theta", "r_hat", "margin", "tau_min", "tau_max", "beta"],
                       ["X", "blim", "rows"], {"cse": True})


@lru_cache(maxsize=None)
def robust_brake_step_function(n: int = NJ) -> ca.Function:
    """One backward step j of the braking recursion with its corrector (SX), what
    :func:`robust_braking_function` calls M times (the reference: runtime/control/robust.py
    ``brake_backward``)."""
    NJ = n
    B, ds2, blim = ca.SX.sym("B"), ca.SX.sym("ds2"), ca.SX.sym("blim")
    rows = ca.SX.sym("rows", 3 * NJ)
    l1, l2, cq = rows[:NJ], rows[NJ:2 * NJ], rows[2 * NJ:]

    def decel(Bq):  # −s̈_min of the rows at ṡ² = Bq, 0 if their interval is empty
        r1 = l1 - cq * Bq
        r2 = l2 - cq * Bq
        smin, smax = ca.SX(-np.inf), ca.SX(np.inf)
        for i in range(NJ):
            smin = ca.fmax(smin, ca.fmin(r1[i], r2[i]))
            smax = ca.fmin(smax, ca.fmax(r1[i], r2[i]))
        return ca.if_else(ca.logic_and(smin <= smax, smin < 0.0), -smin, 0.0)

    D = decel(B)
    D2 = decel(B + ds2 * D)
    D = ca.if_else(D2 > 0.0, pmin(D, D2), D)
    Bn = B + ds2 * D
    return ca.Function("opvc_step_robust_brake_step", [B, ds2, blim, rows], [pmin(blim, Bn), Bn],
                       ["B", "ds2", "blim", "rows"], ["B_next", "Bn"], {"cse": True})


@lru_cache(maxsize=None)
def robust_braking_function(M: int, name: str | None = None, n: int = NJ) -> ca.Function:
    """OPVCRobust.braking_bound for a grid of M + 1 points (brake_N = M), as an MX function that
    calls one grid-point function M + 1 times and one backward-step function M times (one copy
    of each in the generated C: the unrolled SX recursion is ≈ 22 000 instructions, 0.6 MB of C).

    Inputs: the grid s_j = min(s + j L/M, 1) (M+1), the profile there — ṡ_r² (M+1) and, (M+1, 7)
    row-major, Γ1 s̈_r + Γ2 ṡ_r², Ĝ, Γ1, Γ2 (ToppProfile.s_dot_sq, scalable_torque, gravity,
    gamma1, gamma2) — θ, r̂, m, τ_min, τ_max (7) and β (margin_headroom), κ_b (brake_kappa).
    Outputs x_b, B_0 and X_j (M+1) (the reference's return value, ``B0`` and ``X_grid``)."""
    name = name or f"opvc_step_robust_braking{M}"
    NJ = n
    n1 = M + 1
    sk, b = ca.MX.sym("sk", n1), ca.MX.sym("b", n1)
    tabs = [ca.MX.sym(k, n1 * NJ) for k in ("A", "G", "G1", "G2")]
    vec = [ca.MX.sym(k, NJ) for k in ("theta", "r_hat", "margin", "tau_min", "tau_max")]
    beta, kappa = ca.MX.sym("beta"), ca.MX.sym("kappa")
    point, bstep = _robust_grid_point_function(n), robust_brake_step_function(n)
    X, blim, rows = [], [], []
    for j in range(n1):
        Xj, bj, rj = point(*(tb[j * NJ:(j + 1) * NJ] for tb in tabs), b[j], *vec, beta)
        X.append(Xj); blim.append(bj); rows.append(rj)  # noqa: E702
    two_k = 2.0 * kappa
    B = blim[M]
    Bn = B
    for j in range(M - 1, -1, -1):
        B, Bn = bstep(B, two_k * (sk[j + 1] - sk[j]), blim[j], rows[j])
    b0 = b[0]
    x_b = ca.if_else(b0 > 1e-9, B / ca.if_else(b0 > 1e-9, b0, 1.0), np.inf)
    return ca.Function(name, [sk, b, *tabs, *vec, beta, kappa], [x_b, Bn, ca.vertcat(*X)],
                       ["sk", "b", "A", "G", "G1", "G2", "theta", "r_hat", "margin", "tau_min", "tau_max",
                        "beta", "kappa"], ["x_b", "B0", "X"])


@lru_cache(maxsize=None)
def robust_weights_function(M: int, N: int, name: str | None = None) -> ca.Function:
    """OPVCRobust.online_weights on SX (the online w(s) of the QP from the look-ahead's X_j).

    Inputs: X_j (M+1), the grid offsets s_j − s (M+1, ``StepParams.brake_offsets``), the window mask
    (N·(M+1), row k = 1 on the grid points [k'−1, k'+2] of horizon point k), s, n, the
    warm-up length 3 T_θ/dt, one grid step L/M, w_low, w_high and the state ``start_end`` with
    its flag ``start_set`` (0: the reference's None; a flag, not a NaN, since an SX select
    propagates a NaN of the branch not taken). Outputs w (N) and the next ``start_end``."""
    name = name or f"opvc_step_robust_weights{M}_{N}"
    n1 = M + 1
    X, kf, mask = ca.SX.sym("X", n1), ca.SX.sym("kf", n1), ca.SX.sym("mask", N * n1)
    s, n, warm, step, w_low, w_high, start_end, start_set = (ca.SX.sym(k) for k in (
        "s", "n", "warmup_steps", "step", "w_low", "w_high", "start_end", "start_set"))
    crit = [X[j] < 1.0 - 1e-9 for j in range(n1)]
    unset = ca.logic_not(start_set > 0)
    redo = ca.logic_or(unset, ca.logic_and(n <= warm, s < pmax(start_end, 0.0) + 2 * step))
    # the flagged run that starts within 2 grid steps: its last index (−1: none)
    started, alive, end = ca.SX(0), ca.SX(0), ca.SX(-1)
    for j in range(n1):
        first = ca.logic_and(ca.logic_not(started), crit[j]) if j < 3 else ca.SX(0)
        cont = ca.logic_and(ca.logic_and(started, alive), crit[j])
        end = ca.if_else(ca.logic_or(first, cont), j, end)
        alive = ca.if_else(first, 1, ca.if_else(started, cont, alive))
        started = ca.logic_or(started, first)
    nxt = ca.SX(0)
    for j in range(n1):
        nxt = ca.if_else(pmin(end + 1, M) == j, kf[j], nxt)
    se_new = ca.if_else(redo, ca.if_else(end >= 0, s + nxt, -1.0), start_end)
    use = se_new > 0
    critm = [ca.if_else(use, ca.logic_and(crit[j], s + kf[j] >= se_new), crit[j]) for j in range(n1)]
    w = []
    for k in range(N):
        cnt = ca.SX(0)
        for j in range(n1):
            cnt = cnt + mask[k * n1 + j] * critm[j]
        w.append(ca.if_else(cnt > 0, w_high, w_low))
    return ca.Function(name, [X, kf, mask, s, n, warm, step, w_low, w_high, start_end, start_set],
                       [ca.vertcat(*w), se_new],
                       ["X", "kf", "mask", "s", "n", "warmup_steps", "step", "w_low", "w_high", "start_end",
                        "start_set"],
                       ["w", "start_end_next"], {"cse": True})


def robust_window_mask(wlo, whi, M: int) -> np.ndarray:
    """The (N, M+1) 0/1 window of :func:`robust_weights_function` from OPVCRobust's [wlo, whi)."""
    j = np.arange(M + 1)
    return ((j >= np.asarray(wlo)[:, None]) & (j < np.asarray(whi)[:, None])).astype(float)


#: opvc_robust parameters of :func:`robust_core_function` (``rpar``), in this order
ROBUST_PAR = ("lam", "reg2", "lam_r", "has_r", "theta_min", "theta_max", "huber", "margin_sigma",
              "margin_headroom", "brake_kappa", "warmup_steps", "step", "w_low", "w_high", "braking",
              "brake_state", "terminal_stop", "denoised_bounds", "online", "half_alpha", "s_guard", "k_gamma",
              "dt", "gamma_min", "least_violation")
#: opvc_robust state of :func:`robust_core_function` (``rstate``): name -> size
ROBUST_STATE = DEFAULT_LAYOUT.fields["RSTATE"]
RSTATE, NRSTATE = DEFAULT_LAYOUT.RSTATE, DEFAULT_LAYOUT.NRSTATE
#: the opvc_robust kernel's ``mpar``: the entries of :data:`ROBUST_PAR` that :data:`PAR` lacks
ROBUST_MPAR = tuple(k for k in ROBUST_PAR if k not in dict(PAR_FIELDS))


@lru_cache(maxsize=None)
def robust_core_function(N: int, M: int, name: str | None = None, n: int = NJ) -> ca.Function:
    """OPVCRobust.step after the law's β's (steps 1-6 of its docstring) as one MX function: the
    core of an opvc_robust kernel (``prediction = "theta"``, ``weighting`` online or uniform).

    Inputs: ``rstate`` (:data:`ROBUST_STATE`), s, ṡ, ṡ_r, s̈_r, the law's raw β1, β2 and β2⁰ =
    rnea(q, q̇, f''ṡ²) (7 each), the nominal horizon a, c (N·7, Δv = 0), the look-ahead grid
    (sk, b (M+1), A, G, Γ1, Γ2 ((M+1)·7)), the online-w window mask (N·(M+1)), τ_lo_b, τ_hi_b,
    τ_min, τ_max and ``rpar`` (:data:`ROBUST_PAR`). Outputs s̈, u, the bounds sat(·) used (lo, hi),
    the raw and own inverted flags, γ, γ̂, x*, the QP status, x_b, B_0 and the next ``rstate``."""
    name = name or f"opvc_step_robust_core{N}_{M}"
    NJ = n
    lay = layout(n)
    n1 = M + 1
    rs = ca.MX.sym("rstate", lay.NRSTATE)
    R = {k: rs[o:o + m] for k, (o, m) in lay.RSTATE.items()}
    s, sd, sd_r, sdd_r = (ca.MX.sym(k) for k in ("s", "sd", "sd_r", "sdd_r"))
    b1, b2, b20 = (ca.MX.sym(k, NJ) for k in ("beta1", "beta2", "beta2_0"))
    a0, c0 = ca.MX.sym("a", N * NJ), ca.MX.sym("c", N * NJ)
    sk, gb = ca.MX.sym("sk", n1), ca.MX.sym("b", n1)
    gt = [ca.MX.sym(k, n1 * NJ) for k in ("A", "G", "G1", "G2")]
    mask = ca.MX.sym("mask", N * n1)
    tlo, thi, tmin, tmax = (ca.MX.sym(k, NJ) for k in ("tau_lo_b", "tau_hi_b", "tau_min", "tau_max"))
    rp = ca.MX.sym("rpar", len(ROBUST_PAR))
    Q = {k: rp[i] for i, k in enumerate(ROBUST_PAR)}
    # 1. raw bounds (6): the paper's inversions
    bsx = [ca.SX.sym(k, NJ) for k in ("beta1", "beta2", "tau_lo", "tau_hi")]
    bfun = ca.Function("opvc_step_bounds6", bsx, list(bounds6(*bsx)), ["beta1", "beta2", "tau_lo", "tau_hi"],
                       ["lo", "hi", "inverted"], {"cse": True})
    lo_r, hi_r, inv_r = bfun(b1, b2, tlo, thi)
    # 2. estimate (n already counts this step)
    n_new = R["n"] + 1
    S_dt, S_tt, theta, r_hat, var_r, margin, _, _ = robust_estimate_function(n=n)(
        b1, b2, b20, R["S_dt"], R["S_tt"], R["r_hat"], R["var_r"], R["sdd_prev"], n_new, Q["lam"], Q["reg2"],
        Q["lam_r"], Q["has_r"], Q["theta_min"], Q["theta_max"], Q["huber"], Q["margin_sigma"])
    # 3. de-noised bounds
    g1 = 1.0 + theta
    lo_d, hi_d, inv_d = robust_denoised_bounds_function(n=n)(b1, b20, theta, r_hat, tlo, thi)
    den = ca.logic_and(Q["denoised_bounds"] > 0, n_new > Q["warmup_steps"])
    lo = ca.if_else(den, lo_d, lo_r)
    hi = ca.if_else(den, hi_d, hi_r)
    inv = ca.if_else(den, inv_d, inv_r)
    b1u = ca.if_else(den, g1 * b1, b1)
    b2u = ca.if_else(den, g1 * b20 + r_hat, b2)
    # 4. QP data, look-ahead, w, the rows QP, the paper's filter on γ
    a_r, c_r, lb, ub = robust_qp_data_function(N, n=n)(a0, c0, theta, r_hat, margin, tmin, tmax,
                                                  Q["margin_headroom"])
    x_b, B0, X = robust_braking_function(M, n=n)(sk, gb, *gt, theta, r_hat, margin, tmin, tmax,
                                            Q["margin_headroom"], Q["brake_kappa"])
    x_b = ca.if_else(Q["braking"] > 0, x_b, np.inf)
    kf = ca.vertcat(*[float(j) * Q["step"] for j in range(n1)])
    w_on, se_next = robust_weights_function(M, N)(X, kf, mask, s, n_new, Q["warmup_steps"], Q["step"],
                                                  Q["w_low"], Q["w_high"], R["start_end"], R["start_set"])
    online = Q["online"] > 0
    w = ca.if_else(online, w_on, ca.repmat(Q["w_low"], N, 1))
    se_next = ca.if_else(online, se_next, R["start_end"])
    set_next = ca.if_else(online, 1.0, R["start_set"])
    x, st = _rows_qp_function(N, n)(a_r, c_r, w, R["x_prev"], lb, ub, x_b)
    x = ca.if_else(ca.fabs(x) < np.inf, pmin(pmax(x, 0.0), 1.0), R["x_prev"])
    ghat = ca.sqrt(x)
    stp = Q["k_gamma"] * sd * Q["dt"]
    stp = ca.if_else(stp > 1.0, 1.0, stp)
    g = R["gamma"] + stp * (ghat - R["gamma"])
    g = ca.if_else(Q["gamma_min"] > g, Q["gamma_min"], g)
    gamma = ca.if_else(1.0 < g, 1.0, g)
    # 5. u of (14), the end-of-path rule of every method
    g2 = gamma * gamma
    u = end_rule(g2 * sdd_r + Q["half_alpha"] * (g2 * sd_r * sd_r - sd * sd), s, sd, Q["s_guard"],
                  Q["terminal_stop"])
    # 6. brake now, then sat (12) with the bounds in force
    now = ca.logic_and(ca.logic_and(Q["brake_state"] > 0, Q["braking"] > 0),
                       ca.logic_and(sd * sd > B0, ca.fabs(lo) < np.inf))
    u = ca.if_else(ca.logic_and(now, lo < u), lo, u)
    which = ca.logic_and(Q["least_violation"] > 0, inv)
    sdd = policy_function(n)(which, u, lo, hi, b1u, b2u, tlo, thi)
    rs_next = ca.vertcat(S_dt, S_tt, r_hat, var_r, sdd, n_new, se_next, set_next, gamma, x)
    ins = [rs, s, sd, sd_r, sdd_r, b1, b2, b20, a0, c0, sk, gb, *gt, mask, tlo, thi, tmin, tmax, rp]
    names = ["rstate", "s", "sd", "sd_r", "sdd_r", "beta1", "beta2", "beta2_0", "a", "c", "sk", "b", "A", "G",
             "G1", "G2", "mask", "tau_lo_b", "tau_hi_b", "tau_min", "tau_max", "rpar"]
    return ca.Function(name, ins, [sdd, u, lo, hi, inv_r, inv, gamma, ghat, x, st, x_b, B0, rs_next],
                       names, ["sdd", "u", "lo", "hi", "inverted_raw", "inverted", "gamma", "gamma_hat", "x_opt",
                               "qp_status", "x_b", "B0", "rstate_next"])



@lru_cache(maxsize=None)
def _rows_qp_function(N: int, n: int = NJ) -> ca.Function:
    """opvc_robust's QP (per-row bounds, x <= x_b) as a sub-function, one object per (N, n)."""
    return _qpx.build_explicit_solver(N, row_bounds=True, x_bound=True, n=n)

