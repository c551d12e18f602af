"""The step kernel of one (method, law, robot) as a CasADi Function: :func:`build_kernel` and
:func:`build_robust_kernel` (the stages are described in :mod:`opvc_codegen.step`)."""

from __future__ import annotations

from functools import cached_property, lru_cache

import casadi as ca

from .. import qp_explicit as _qpx
from .bounds import all_finite, bounds6, end_rule, policy_function
from .laws import Law
from .layouts import (EVENT_DIVERGED, EVENT_END, EVENT_NONE, EVENT_REST, EVENT_STALL, EVENT_STATE, NJ,
                     StepLayout, layout, split_fields)
from .methods import ROBUST_M, ROBUST_METHOD, ROBUST_N, STEP_METHODS, StepSymbols, kernel_name
from .robots import symbolic_dynamics
from .robust import ROBUST_MPAR, ROBUST_PAR, robust_core_function


def _kernel_inputs(lay: StepLayout):
    """The SX inputs state, meas, local, par of a kernel's stages and their splits."""
    xs = ca.SX.sym("state", lay.NSTATE)
    xm = ca.SX.sym("meas", lay.NMEAS)
    xl = ca.SX.sym("local", lay.NLOCAL)
    xp = ca.SX.sym("par", lay.NPAR)
    S, M, L, P = split_fields(xs, lay.STATE), split_fields(xm, lay.MEAS), split_fields(xl, lay.LOCAL), split_fields(xp, lay.PAR)
    return [xs, xm, xl, xp], (S, M, L, P)


def _mx_inputs(lay: StepLayout):
    """The MX twins of :func:`_kernel_inputs` (a fresh list per kernel: the caller extends it)."""
    return ([ca.MX.sym("state", lay.NSTATE), ca.MX.sym("meas", lay.NMEAS), ca.MX.sym("local", lay.NLOCAL),
             ca.MX.sym("par", lay.NPAR)], ["state", "meas", "local", "par"])


class _Stages:
    """The SX pieces every kernel of one (robot, law) has in common, built once per process
    (:func:`_stages`): the stage inputs, the measured (q, q̇, fb) of steps 1-2, the law's β's and
    bounds (6), the OPVC rows' (Δv, τ_c) split of (34), β2⁰ = rnea(q, q̇, f''ṡ²) and the "post" stage.

    Ten kernels per robot used to rebuild these (108 RNEA graphs for the fifteen committed
    libraries, now 30). Each kernel's Functions still see, node for node, the graph a fresh build
    gives -- nothing is shared *inside* one Function that a fresh build would have duplicated --
    so the generated C and the serialised formulations are byte-identical; only object identity
    across Functions differs, which neither depends on.
    """

    def __init__(self, robot: str, law: str):
        self.lawm = Law(symbolic_dynamics(robot), law)
        self.lay = layout(self.lawm.d.nv)
        self.sx_in, (self.S, self.M, self.L, self.P) = _kernel_inputs(self.lay)
        self.q, self.dq, self.fb, self.fault = _measured(self.lawm, self.S, self.M, self.L, self.P)

    @cached_property
    def beta(self):
        """(β1, β2) of the law: τ = β1 s̈ + β2 (6)."""
        return self.lawm.beta(self.P, self.q, self.dq, self.L["f1"], self.L["f2"], self.S["sd"], self.fb)

    @cached_property
    def bounds(self):
        """(lo, hi, inverted) of the bounds (6) from :attr:`beta` (a method without ``adjust``)."""
        return bounds6(*self.beta, self.P["tau_lo_b"], self.P["tau_hi_b"])

    @cached_property
    def opvc_terms(self):
        """(dv_k, τ_c) of the OPVC rows (34) (:meth:`Law.opvc_terms`)."""
        return self.lawm.opvc_terms(self.P, self.q, self.dq, self.fb)

    @cached_property
    def beta20(self):
        """β2⁰ = rnea(q, q̇, f''ṡ²) (+ armature) of opvc_robust's estimate."""
        sd = self.S["sd"]
        return self.lawm.rnea(self.q, self.dq, self.L["f2"] * (sd * sd), self.P["armature"])

    @cached_property
    def post(self):
        """(inputs, outputs) of stage "post" (:func:`_post_function`)."""
        return _post_expressions(self.lawm, self.lay, self.sx_in, self.S, self.M, self.L, self.P)


@lru_cache(maxsize=None)
def _stages(robot: str, law: str) -> _Stages:
    return _Stages(robot, law)


def _measured(lawm: "Law", S, M, L, P):
    """Steps 1-2 of the module docstring: (q, q̇, fb, fault flag)."""
    # 1. hold last valid (sensors.HoldLastValid); meas_is_true: the measurement is the plant state
    qm = ca.if_else(P["meas_is_true"] > 0, M["q"], M["q_m"])
    dqm = ca.if_else(P["meas_is_true"] > 0, M["dq"], M["dq_m"])
    valid = all_finite(ca.vertcat(qm, dqm))
    q = ca.if_else(valid, qm, S["q_hold"])
    dq = ca.if_else(valid, dqm, S["dq_hold"])
    fault = ca.if_else(valid, 0, 1)
    # 2. reference and feedback; on a lost measurement the last valid step's fb is held (a stale
    #    q against the advanced q_r is a one-step spike, simulate.py)
    dq_r = L["f1"] * S["sd"]
    fb = ca.if_else(valid, lawm.feedback(P, q, dq, L["f"], dq_r), S["fb_held"])
    return q, dq, fb, fault


def _post_function(name: str, st: _Stages) -> ca.Function:
    """Stage "post" (SX): τ of the law, clipping, the path-state integration (eq. 7) and the end
    events, from s̈, the (held) q, q̇, fb, ``gam`` = (γ, γ̂, x*, QP status, x_prev, mstate) and
    ``misc`` = (u, lo, hi, inverted, fault, inverted_raw)."""
    ins, outs = st.post
    return ca.Function(f"{name}_post", ins, outs,
                       ["state", "meas", "local", "par", "sdd", "q", "dq", "fb", "gam", "misc"],
                       ["state_next", "out"], {"cse": True})


def _post_expressions(lawm: "Law", lay: StepLayout, sx_in, S, M, L, P):
    """The inputs and outputs (state_next, out) of :func:`_post_function`."""
    s, sd = S["s"], S["sd"]
    f1, f2 = L["f1"], L["f2"]
    NJ = lay.nj
    ps = ca.SX.sym("sdd")
    pq, pdq, pfb = ca.SX.sym("q", NJ), ca.SX.sym("dq", NJ), ca.SX.sym("fb", NJ)
    pgam = ca.SX.sym("gam", 5 + lay.NMSTATE)
    pmisc = ca.SX.sym("misc", 6)
    ddq_r = f1 * ps + f2 * (sd * sd)
    tau = lawm.torque(P, pq, pdq, ddq_r, pfb)
    tp = P["tau_plant"]
    ratio_ok = ca.SX(1)
    for j in range(NJ):
        ratio_ok = ca.logic_and(ratio_ok, ca.fabs(tau[j]) * (1.0 / tp[j]) <= 1.0)
    saturated = ca.logic_not(ratio_ok)
    tau_app = ca.if_else(saturated, ca.fmax(ca.fmin(tau, tp), -tp), tau)
    dt = P["dt"]
    sd_try = sd + ps * dt
    back = sd_try < 0.0
    t_stop_b = sd / -ca.if_else(back, ps, -1.0)
    s_new = ca.if_else(back, s + 0.5 * sd * t_stop_b, s + sd * dt + 0.5 * ps * dt * dt)
    sd_new = ca.if_else(back, 0.0, sd_try)
    t_stop = ca.if_else(back, t_stop_b, dt)
    pre_bad = ca.logic_not(all_finite(ca.vertcat(ps, tau)))
    zero_run = ca.if_else(sd_new == 0.0, S["zero_run"] + 1, 0)
    ev = ca.if_else(pre_bad, EVENT_DIVERGED,
         ca.if_else(s_new >= 1.0, EVENT_END,
         ca.if_else(ca.logic_and(sd_new == 0.0, 1.0 - s_new <= P["end_tol"]), EVENT_REST,
         ca.if_else(ca.logic_not(all_finite(ca.vertcat(s_new, sd_new))), EVENT_STATE,
         ca.if_else(zero_run >= P["n_stall"], EVENT_STALL, EVENT_NONE)))))
    ev = ca.if_else(P["settle"] > 0, ca.if_else(pre_bad, EVENT_DIVERGED, EVENT_NONE), ev)
    st_next = ca.vertcat(s_new, sd_new, pgam[0], pgam[4], zero_run, pq, pdq, pfb, pgam[1], pgam[2],
                         pgam[3], pgam[5:])
    out = ca.vertcat(tau, tau_app, M["q"], s, sd, ps, pmisc[0], pgam[0], pgam[1], pgam[2], pgam[3],
                     pmisc[1], pmisc[2], pmisc[3], pmisc[5], pmisc[4], saturated, s_new, sd_new, t_stop,
                     ev, L["f"], ddq_r, pfb)
    return [*sx_in, ps, pq, pdq, pfb, pgam, pmisc], [st_next, out]


def build_kernel(method: str, law: str, N: int = 0, name: str | None = None, robot: str = "panda") -> ca.Function:
    """The step kernel of ``method`` under ``law`` as a CasADi Function.

    Inputs: ``state`` (NSTATE), ``meas`` (NMEAS), ``local`` (NLOCAL), ``par`` (NPAR), and for a
    horizon method ``w`` (2N: the cell coordinates of the N horizon points, then w(s_k) of (33)),
    ``P0..P{N-1}`` (5·7 each: the horizon cell polynomials A0, A1, A2, Ĝ, dĜ of ToppProfile),
    ``B0..B{N-1}`` (2·7·7 each: B̂ and dB̂ of the cell, row-major). Outputs ``state_next``
    (NSTATE) and ``out`` (NOUT): see the module docstring and the generated header.
    ``opvc_robust`` has its own assembly (:func:`build_robust_kernel`). ``robot``: the key of
    :func:`step_robot` whose nominal dynamics are compiled in (sizes: its joint count).
    """
    if method == ROBUST_METHOD:
        return build_robust_kernel(law, N or ROBUST_N, ROBUST_M, name, robot)
    m = STEP_METHODS[method]
    name = name or kernel_name(method, law, N, robot) + "_kernel"
    st = _stages(robot, law)
    lay = st.lay
    NJ, STATE, PAR, NP_CELL, NB_CELL = lay.nj, lay.STATE, lay.PAR, lay.NP_CELL, lay.NB_CELL
    sx_in, S, L, P = st.sx_in, st.S, st.L, st.P
    mx_in, in_names = _mx_inputs(lay)
    s, sd = S["s"], S["sd"]
    q, dq, fb, fault = st.q, st.dq, st.fb, st.fault

    # ---- stage "pre" (SX): for a horizon method, the QP data (34) at the horizon points
    x_qp = st_qp = None
    if m.horizon:
        xw = ca.SX.sym("w", 2 * N)
        Ps = [ca.SX.sym(f"P{k}", NP_CELL) for k in range(N)]
        Bs = [ca.SX.sym(f"B{k}", NB_CELL) for k in range(N)]
        dv_k, tau_c = st.opvc_terms
        a_rows, c_rows = [], []
        for k in range(N):
            w = xw[k]
            Pk = ca.reshape(Ps[k], NJ, 5)  # column i = row i of the C (5, 7) table
            A0, A1, A2, G0, dG = (Pk[:, i] for i in range(5))
            Bk = ca.reshape(Bs[k][:NJ * NJ], NJ, NJ).T  # row-major (7, 7)
            dBk = ca.reshape(Bs[k][NJ * NJ:], NJ, NJ).T
            a_rows.append(A0 + w * (A1 + w * A2))
            c = G0 + w * dG + ca.mtimes(Bk, dv_k) + w * ca.mtimes(dBk, dv_k)
            if tau_c is not None:
                c = c + tau_c
            c_rows.append(c)
        pre = ca.Function(f"{name}_pre", [*sx_in, xw, *Ps, *Bs],
                          [ca.vertcat(*a_rows), ca.vertcat(*c_rows)],
                          [*in_names, "w", *[f"P{k}" for k in range(N)], *[f"B{k}" for k in range(N)]],
                          ["a", "c"], {"cse": True})
        mw = ca.MX.sym("w", 2 * N)
        mP = [ca.MX.sym(f"P{k}", NP_CELL) for k in range(N)]
        mB = [ca.MX.sym(f"B{k}", NB_CELL) for k in range(N)]
        mx_in += [mw, *mP, *mB]
        in_names += ["w", *[f"P{k}" for k in range(N)], *[f"B{k}" for k in range(N)]]
        a_mx, c_mx = pre(*mx_in)
        qpf = _qp_function(N, NJ)
        mp = mx_in[3]
        po, _ = PAR["tau_min"]
        x_mx, st_mx = qpf(a_mx, c_mx, mw[N:], mx_in[0][STATE["x_prev"][0]],
                          mp[po:po + NJ], mp[PAR["tau_max"][0]:PAR["tau_max"][0] + NJ])
        x_qp, st_qp = ca.SX.sym("x_qp"), ca.SX.sym("st_qp")

    # ---- stage "core" (SX): γ update, u, bounds (6); the inversion policy is a switch
    sym = StepSymbols(S, P, L, q, dq, fb, x_qp, st_qp)
    upd = tuple(m.update(sym))
    if len(upd) == 5:
        upd = upd + (S["mstate"],)
    gamma, ghat, x_opt, qst, x_prev_next, mstate_next = upd
    sd_r, sdd_r = L["sd_r"], L["sdd_r"]
    g2 = gamma * gamma
    u = end_rule(g2 * sdd_r + P["half_alpha"] * (g2 * sd_r * sd_r - sd * sd), s, sd, P["s_guard"],
                  P["terminal_stop"])
    beta1, beta2 = st.beta
    if m.adjust is not None:
        u, beta1, beta2 = m.adjust(sym, u, beta1, beta2)
        lo, hi, inverted = bounds6(beta1, beta2, P["tau_lo_b"], P["tau_hi_b"])
    else:
        lo, hi, inverted = st.bounds
    core_sx_in = sx_in + ([x_qp, st_qp] if m.horizon else [])
    core = ca.Function(f"{name}_core", core_sx_in,
                       [u, lo, hi, beta1, beta2, inverted, q, dq, fb, fault,
                        ca.vertcat(gamma, ghat, x_opt, qst, x_prev_next, mstate_next)],
                       [*sx_in_names(m.horizon)],
                       ["u", "lo", "hi", "beta1", "beta2", "inverted", "q", "dq", "fb", "fault", "gam"],
                       {"cse": True})
    core_args = mx_in[:4] + ([x_mx, st_mx] if m.horizon else [])
    (u_m, lo_m, hi_m, b1_m, b2_m, inv_m, q_m, dq_m, fb_m, fault_m, gam_m) = core(*core_args)
    mp = mx_in[3]
    policy = policy_function(NJ)
    which = ca.logic_and(mp[PAR["least_violation"][0]] > 0, inv_m)
    sdd_m = policy(which, u_m, lo_m, hi_m, b1_m, b2_m, _par_mx(mp, "tau_lo_b", lay), _par_mx(mp, "tau_hi_b", lay))
    # settle window after the end (simulate._settle): q_r = f(1), q̇_r = q̈_r = 0, i.e. s̈ = 0 at
    # (s, ṡ) = (1, 0); only a non-finite torque is an event there
    sdd_m = ca.if_else(mp[PAR["settle"][0]] > 0, 0.0, sdd_m)

    # ---- stage "post" (SX): τ, clipping, path-state integration, events
    post = _post_function(name, st)
    misc = ca.vertcat(u_m, lo_m, hi_m, inv_m, fault_m, inv_m)
    st_o, out_o = post(*mx_in[:4], sdd_m, q_m, dq_m, fb_m, gam_m, misc)
    return ca.Function(name, mx_in, [st_o, out_o], in_names, ["state_next", "out"])


def _par_mx(mp, key: str, lay: StepLayout):
    """The slice ``key`` of the MX parameter vector (``lay.PAR``)."""
    o, n = lay.PAR[key]
    return mp[o:o + n]


def build_robust_kernel(law: str, N: int | None = None, M: int | None = None, name: str | None = None,
                        robot: str = "panda") -> ca.Function:
    """The ``opvc_robust`` step kernel under ``law`` (OPVCRobust.step, runtime/control/robust.py): the
    stages of :func:`build_kernel` (hold last valid, the law's feedback; τ, clipping, integration,
    events) around :func:`robust_core_function` (estimate, raw and de-noised bounds (6),
    look-ahead, online w, the rows QP, the filter, the end rule, brake now, the inversion policy).

    Inputs: ``state``, ``meas``, ``local``, ``par`` as every kernel (the robust state is
    ``mstate[0:NRSTATE-2]``, :data:`ROBUST_STATE` without γ and x_prev, which are the step's own;
    its parameters ``mpar`` in the order of :data:`ROBUST_MPAR`), ``w`` and ``P0..P{N-1}`` of the
    horizon (the nominal rows with Δv = 0: only the cell coordinates, the first N entries of w,
    are read), then the look-ahead grid gathered by the C lookup (``sk``, ``b`` (M+1), ``A``,
    ``G``, ``G1``, ``G2`` ((M+1)·7): ṡ_r², Γ1 s̈_r + Γ2 ṡ_r², Ĝ, Γ1, Γ2 at s_j = min(s + j L/M, 1))
    and the online-w window ``mask`` (N·(M+1)). The output row's ``inverted_raw`` is the paper's
    inversion (raw bounds), ``inverted`` the bounds sat(·) used (de-noised after the warm-up).
    """
    N = ROBUST_N if N is None else N
    M = ROBUST_M if M is None else M
    n1 = M + 1
    name = name or kernel_name(ROBUST_METHOD, law, N, robot) + "_kernel"
    stg = _stages(robot, law)
    lay = stg.lay
    NJ, STATE, PAR, LOCAL, NP_CELL = lay.nj, lay.STATE, lay.PAR, lay.LOCAL, lay.NP_CELL
    sx_in = stg.sx_in
    mx_in, in_names = _mx_inputs(lay)
    q, dq, fb, fault = stg.q, stg.dq, stg.fb, stg.fault
    # ---- stage "pre" (SX): the law's β's, β2⁰ = rnea(q, q̇, f''ṡ²) and the nominal horizon rows
    xw = ca.SX.sym("w", 2 * N)
    Ps = [ca.SX.sym(f"P{k}", NP_CELL) for k in range(N)]
    beta1, beta2 = stg.beta
    beta20 = stg.beta20
    a_rows, c_rows = [], []
    for k in range(N):
        w = xw[k]
        Pk = ca.reshape(Ps[k], NJ, 5)
        A0, A1, A2, G0, dG = (Pk[:, i] for i in range(5))
        a_rows.append(A0 + w * (A1 + w * A2))
        c_rows.append(G0 + w * dG)  # ToppProfile.horizon_data with Δv = 0
    pnames = [f"P{k}" for k in range(N)]
    pre = ca.Function(f"{name}_pre", [*sx_in, xw, *Ps],
                      [q, dq, fb, fault, beta1, beta2, beta20, ca.vertcat(*a_rows), ca.vertcat(*c_rows)],
                      [*in_names, "w", *pnames],
                      ["q", "dq", "fb", "fault", "beta1", "beta2", "beta2_0", "a", "c"], {"cse": True})
    mw = ca.MX.sym("w", 2 * N)
    mP = [ca.MX.sym(k, NP_CELL) for k in pnames]
    look_names = ("sk", "b", "A", "G", "G1", "G2")
    mlook = [ca.MX.sym(k, n1 if k in ("sk", "b") else n1 * NJ) for k in look_names]
    mmask = ca.MX.sym("mask", N * n1)
    mx_in += [mw, *mP, *mlook, mmask]
    in_names += ["w", *pnames, *look_names, "mask"]
    q_m, dq_m, fb_m, fault_m, b1_m, b2_m, b20_m, a_m, c_m = pre(*mx_in[:5 + N])
    ms, mp = mx_in[0], mx_in[3]
    st = lambda key: ms[STATE[key][0]:STATE[key][0] + STATE[key][1]]  # noqa: E731
    mst = st("mstate")
    nr = lay.NRSTATE - 2
    rstate = ca.vertcat(mst[:nr], st("gamma"), st("x_prev"))
    mpar = _par_mx(mp, "mpar", lay)
    rpar = ca.vertcat(*[mpar[ROBUST_MPAR.index(k)] if k in ROBUST_MPAR else mp[PAR[k][0]] for k in ROBUST_PAR])
    core = robust_core_function(N, M, n=NJ)
    (sdd, u, lo, hi, inv_raw, inv, gamma, ghat, x, qst, _, _, rs_next) = core(
        rstate, st("s"), st("sd"), mx_in[2][LOCAL["sd_r"][0]], mx_in[2][LOCAL["sdd_r"][0]], b1_m, b2_m, b20_m,
        a_m, c_m, *mlook, mmask, *(_par_mx(mp, k, lay) for k in ("tau_lo_b", "tau_hi_b", "tau_min", "tau_max")),
        rpar)
    sdd = ca.if_else(mp[PAR["settle"][0]] > 0, 0.0, sdd)  # the settle window, as build_kernel
    mstate_next = ca.vertcat(rs_next[:nr], mst[nr:])
    gam = ca.vertcat(gamma, ghat, x, qst, rs_next[lay.NRSTATE - 1], mstate_next)
    post = _post_function(name, stg)
    misc = ca.vertcat(u, lo, hi, inv, fault_m, inv_raw)
    st_o, out_o = post(*mx_in[:4], sdd, q_m, dq_m, fb_m, gam, misc)
    return ca.Function(name, mx_in, [st_o, out_o], in_names, ["state_next", "out"])




@lru_cache(maxsize=None)
def _qp_function(N: int, n: int = NJ) -> ca.Function:
    """The generated QP (33)-(36) as a sub-function, one object per (N, n) (shared by the kernels)."""
    return _qpx.build_explicit_solver(N, n=n)




def sx_in_names(horizon: bool) -> list[str]:
    return ["state", "meas", "local", "par"] + (["x_qp", "st_qp"] if horizon else [])

