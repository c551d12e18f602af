"""The whole 1 kHz control step as CasADi functions, generated into C (issue 10).

One kernel per (method, control law, robot): ``pvc``, ``adaptive``, ``opvc`` (N = 5 and N = 10,
the generated QP horizons) and ``opvc_robust`` (:func:`build_robust_kernel`) × computed torque
(18) / the experiment's law (37), in three libraries per robot (:func:`artifact_name`: ``_ct``,
``_exp``, ``robust``; committed for :data:`BUILTIN_STEP_ROBOTS`, a user's URDF on first use,
:func:`source_dir`). The inversion policy (``saturate`` / ``least_violation``) and every gain,
limit and method parameter are run-time data (``par``), so one library serves every scenario of
its robot's nominal model; every layout is sized by the joint count (:func:`layout`). The
rigid-body dynamics of the *nominal* model are compiled in (:mod:`opvc_codegen.casadi_dynamics`,
from the pinocchio model's own parameters); :func:`model_fingerprint` identifies them and the
loader refuses another model. The path and profile tables are data too: a small hand-written C lookup
(``templates/step_wrapper.c``) locates s on the joint path, the TOPP profile and the horizon cells
and hands the kernel pointers into the caller's tables (no copy), which is why the tables are not
embedded — one compiled library serves every path, and a path change needs no code generation.

What one kernel computes, in the order of the Python reference (``runtime/simulation/simulate.py``,
``runtime/control/reference.py``, ``runtime/control/controller.py``, ``runtime/simulation/sensors.py``), operation for
operation so that both agree to rounding:

1. hold last valid: the measurement (q_m, q̇_m) if every entry is finite, else the held (q, q̇)
   of the state (fault flag 1) — the measurement never reaches τ when it is lost;
2. q̇_r = f' ṡ; the law's feedback fb: (18) Δv = K_q (f − q) + D_q (q̇_r − q̇), (37)
   K_q Δq + D_q Δq̇ (diagonal gains);
3. the method's γ update (:data:`STEP_METHODS`): none (PVC), implicit Euler of (17) (adaptive),
   QP (33)-(36) + the low-pass on γ (OPVC; the QP is :func:`opvc_codegen.qp.build_explicit_solver`
   called as a sub-function, and its rows use the law's (dv_k, τ_c) split of (34));
4. u of (13)/(14) with the end-of-path rule (terminal stop or guard), the online bounds (6) from
   τ = β1 s̈ + β2 of the law in force, inverted flag (eq. 11), s̈ = sat(u) or the least-violation
   s̈ (a conditional sub-function, evaluated only on inverted steps with that policy);
5. q̈_r = f' s̈ + f'' ṡ², τ of the law; τ clipped to the plant limits (saturated flag);
6. the path state integrated with s̈ held over the step (forward motion, eq. 7) and the end
   events of ``simulate`` (reached s = 1, came to rest within end_tol, stall, non-finite).

With ``par[settle] = 1`` the same kernel runs the settle window after the end (q_r = f(1),
q̇_r = q̈_r = 0: s̈ forced to 0 at (s, ṡ) = (1, 0)). The output row also carries q_r, q̈_r and the
feedback fb, so a caller can drive a stand-in plant (generated/example/).

Adding a method (e.g. a robust OPVC): write its γ update as a function of :class:`StepSymbols`
(its own state in ``S["mstate"]``, parameters in ``P["mpar"]``), optionally an ``adjust`` of u and
of the torque model of the bounds, and register a :class:`StepMethod` in :data:`STEP_METHODS`
(horizon tables and the QP come with ``horizon=True``); the C template and the Python loader
need no change, and the agreement tests of tests/test_step.py take the new row.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Callable

import casadi as ca
import numpy as np

from . import qp as _qp
from .artifacts import Artifact, fill, sha256_text, template
from .casadi_dynamics import SymbolicDynamics

#: the step libraries of a robot ``r`` (:func:`artifact_name`): ``opvc_step_<r>_ct`` and
#: ``opvc_step_<r>_exp`` (PVC, adaptive and OPVC N = 5 under law (18) / (37): a control loop runs
#: one law, and a run compiles only the library it uses), ``..._ct_n10`` / ``..._exp_n10`` (OPVC
#: N = 10: half the paper methods' compile time, rarely run) and ``opvc_step_robust_<r>``
#: (opvc_robust, both laws: they share its look-ahead core, ≈ 0.4 MB of C). Each also exports the
#: tip FK.
LIBRARY_KINDS = ("ct", "exp", "ct_n10", "exp_n10", "robust")
#: the OPVC horizon of the main libraries (the paper's); every other generated N has its own
STEP_HORIZON = 5
#: the robots whose step libraries are committed in generated/ (a user's URDF: generated on first
#: use into the build cache, :func:`opvc_codegen.step_codegen.source_dir`)
BUILTIN_STEP_ROBOTS = ("panda", "ur5", "xarm7")
ARTIFACT = "opvc_step_panda_ct"
ROBUST_ARTIFACT = "opvc_step_robust_panda"
ROBUST_METHOD = "opvc_robust"
#: the compiled opvc_robust horizon N and look-ahead grid M (brake_N): the defaults of
#: OpvcRobustParams; another N or brake_N runs on the Python engine (compiled_support says so)
ROBUST_N = 5
ROBUST_M = 45
#: free internal parameters of a method (``mpar``; opvc_robust uses 18) and, for 7 joints, its
#: internal state (``mstate``, :func:`nmstate`)
NMSTATE = 32
NMPAR = 32
GENERATOR_VERSION = "step_codegen/2"
TEMPLATES = ("step_common.c", "step_wrapper.c", "step_tip.c", "step.h")
ROBUST_TEMPLATES = ("step_common.c", "step_robust.c", "step_wrapper.c", "step.h")
NJ = 7
LAWS = {"computed_torque": "ct", "experiment": "exp"}

#: event codes (kernel output ``event``; also the C function's return value)
EVENT_NONE = 0
EVENT_END = 1          # s⁺ >= 1 (T from the crossing time)
EVENT_REST = 2         # came to rest within end_tol of s = 1
EVENT_STALL = 3        # ṡ = 0 for n_stall consecutive steps
EVENT_DIVERGED = 4     # non-finite s̈ or τ (before the plant step)
EVENT_STATE = 5        # non-finite next path state (after the plant step)
EVENT_PLANT = 6        # non-finite plant state given to the step (template check)
EVENT_NAMES = {EVENT_NONE: "none", EVENT_END: "end", EVENT_REST: "rest", EVENT_STALL: "stall",
               EVENT_DIVERGED: "diverged", EVENT_STATE: "state", EVENT_PLANT: "plant"}

_BETA_EPS = 1e-12  # = opvc_runtime.control.reference._BETA_EPS (a joint with |β1| <= eps does not bound s̈)


def _layout(fields):
    off, out = 0, {}
    for name, size in fields:
        out[name] = (off, size)
        off += size
    return out, off


def _fields(nj: int) -> dict[str, tuple]:
    """The layouts' fields for a robot of ``nj`` joints (name -> ((field, size), ...))."""
    nm = nmstate(nj)
    return {
        #: state (in/out): path state, method state, stall counter, held measurement
        "STATE": (("s", 1), ("sd", 1), ("gamma", 1), ("x_prev", 1), ("zero_run", 1),
                  ("q_hold", nj), ("dq_hold", nj), ("fb_held", nj), ("gamma_hat", 1), ("x_opt", 1),
                  ("qp_status", 1), ("mstate", nm)),
        #: measurement block: the plant state (for the trace; also the measurement when
        #: meas_is_true) and the measurement proper
        "MEAS": (("q", nj), ("dq", nj), ("q_m", nj), ("dq_m", nj)),
        #: local path data gathered by the C lookup at s
        "LOCAL": (("f", nj), ("f1", nj), ("f2", nj), ("sd_r", 1), ("sdd_r", 1)),
        #: run-time parameters
        "PAR": (("kq", nj), ("kd", nj), ("armature", nj), ("tau_lo_b", nj), ("tau_hi_b", nj),
                ("tau_min", nj), ("tau_max", nj), ("tau_plant", nj), ("fric_v", nj), ("fric_c", nj),
                ("fric_vs", nj), ("fric_comp", 1), ("fric_on", 1), ("fric_in_bounds", 1),
                ("half_alpha", 1), ("s_guard", 1), ("terminal_stop", 1), ("dt", 1),
                ("least_violation", 1),
                ("k_gamma", 1), ("sdot_r_min", 1), ("gamma_min", 1), ("end_tol", 1), ("n_stall", 1),
                ("meas_is_true", 1), ("settle", 1), ("mpar", NMPAR)),
        #: one output row (the trace row of the Python loop)
        "OUT": (("tau", nj), ("tau_applied", nj), ("q", nj), ("s", 1), ("sd", 1), ("sdd", 1),
                ("u", 1), ("gamma", 1), ("gamma_hat", 1), ("x_opt", 1), ("qp_status", 1), ("lo", 1),
                ("hi", 1), ("inverted", 1), ("inverted_raw", 1), ("fault", 1), ("saturated", 1),
                ("s_next", 1), ("sd_next", 1), ("t_stop", 1), ("event", 1), ("q_r", nj), ("ddq_r", nj),
                ("fb", nj)),
        #: opvc_robust's state of :func:`robust_core_function` (``rstate``); all but γ and x_prev
        #: (the step's own) are ``mstate``
        "RSTATE": (("S_dt", nj), ("S_tt", nj), ("r_hat", nj), ("var_r", nj), ("sdd_prev", 1), ("n", 1),
                   ("start_end", 1), ("start_set", 1), ("gamma", 1), ("x_prev", 1)),
    }


def nmstate(nj: int) -> int:
    """Length of ``mstate`` for ``nj`` joints: opvc_robust's S_dτ, S_ττ, r̂, σ̂² (4·nj), s̈_{i−1}, n,
    start_end, start_set (32 for 7 joints)."""
    return 4 * nj + 4


@dataclass(frozen=True)
class StepLayout:
    """Every layout of a step library for ``nj`` joints: ``X`` (field -> (offset, size)) and
    ``NX`` (length) for X in STATE, MEAS, LOCAL, PAR, OUT, RSTATE; the cell-table widths."""

    nj: int
    fields: dict
    STATE: dict
    NSTATE: int
    MEAS: dict
    NMEAS: int
    LOCAL: dict
    NLOCAL: int
    PAR: dict
    NPAR: int
    OUT: dict
    NOUT: int
    RSTATE: dict
    NRSTATE: int
    NMSTATE: int
    NP_CELL: int   # per horizon cell: P (5, n) = A0, A1, A2, G, dG (ToppProfile)
    NB_CELL: int   # per horizon cell: B (2, n, n)
    NL_CELL: int   # per cell, opvc_robust's look-ahead: Γ1, dΓ1, Γ2, dΓ2 (4, n)


@lru_cache(maxsize=None)
def layout(nj: int = 7) -> StepLayout:
    """The :class:`StepLayout` of a robot with ``nj`` joints."""
    f = _fields(nj)
    kw = {}
    for k, v in f.items():
        kw[k], kw["N" + k] = _layout(v)
    return StepLayout(nj=nj, fields=f, NMSTATE=nmstate(nj), NP_CELL=5 * nj, NB_CELL=2 * nj * nj,
                      NL_CELL=4 * nj, **kw)


#: the layouts of the Panda's (7-joint) libraries, the module's defaults
_L7 = layout(NJ)
STATE_FIELDS, MEAS_FIELDS, LOCAL_FIELDS, PAR_FIELDS, OUT_FIELDS = (
    _L7.fields[k] for k in ("STATE", "MEAS", "LOCAL", "PAR", "OUT"))
STATE, NSTATE, MEAS, NMEAS, LOCAL, NLOCAL = _L7.STATE, _L7.NSTATE, _L7.MEAS, _L7.NMEAS, _L7.LOCAL, _L7.NLOCAL
PAR, NPAR, OUT, NOUT = _L7.PAR, _L7.NPAR, _L7.OUT, _L7.NOUT
NP_CELL, NB_CELL, NL_CELL = _L7.NP_CELL, _L7.NB_CELL, _L7.NL_CELL


def _split(v, layout):
    return {k: v[o:o + n] for k, (o, n) in layout.items()}


# --------------------------------------------------------------------------- small exact helpers
# Python's max/min/sat semantics (runtime/control/reference.py): max(a, b) is b only if b > a, etc.

def _pmax(a, b):
    return ca.if_else(b > a, b, a)


def _pmin(a, b):
    return ca.if_else(b < a, b, a)


def _sat(u, lo, hi):
    """min(max(u, lo), hi) with Python's builtins (reference.saturate)."""
    return _pmin(_pmax(u, lo), hi)


def _end_rule(u, s, sd, s_guard, terminal_stop):
    """ReferenceGenerator.end_rule (runtime/control/reference.py): within 1/α of the end (s > s_guard,
    ṡ > 0) u_stop = −ṡ²/(2(1 − s)) itself when ``terminal_stop`` > 0, else u raised to u_stop
    (the guard); outside, u. (1 − s is replaced by 1 where the rule is off: no division by 0.)"""
    zone = ca.logic_and(s > s_guard, sd > 0.0)
    u_stop = -sd * sd / (2.0 * (1.0 - ca.if_else(zone, s, 0.0)))
    return ca.if_else(ca.logic_and(zone, ca.logic_or(terminal_stop > 0, u < u_stop)), u_stop, u)


def _all_finite(v):
    """1 iff every entry of v is finite (sum of v·2⁻¹¹ is finite iff every entry is)."""
    return ca.fabs(ca.sum1(v * 2.0 ** -11)) < ca.inf


def _select(c, a, b):
    return ca.if_else(c, a, b)


# --------------------------------------------------------------------------- the control laws


class _Law:
    """The two laws on CasADi symbols, mirroring runtime/control/controller.py operation for operation."""

    def __init__(self, d: SymbolicDynamics, law: str):
        self.d = d
        self.law = law

    def _rnea(self, q, dq, a, J):
        # pinocchio's rnea adds armature·a (Model.armature of the nominal model, J = 0 normally)
        return self.d.rnea(q, dq, a) + J * a

    def _bg(self, q, a, J):
        return self.d.rnea(q, None, a) + J * a

    def feedback(self, P, q, dq, f, dq_r):
        return P["kq"] * (f - q) + P["kd"] * (dq_r - dq)

    def friction(self, P, dq):
        """F̂ = c (F_v q̇ + F_c σ(q̇)), σ = tanh(q̇/v_s) where v_s > 0 else sign (0 when off)."""
        vs = P["fric_vs"]
        sigma = ca.if_else(vs > 0, ca.tanh(dq / ca.if_else(vs > 0, vs, 1.0)), ca.sign(dq))
        fh = P["fric_comp"] * (P["fric_v"] * dq + P["fric_c"] * sigma)
        return ca.if_else(P["fric_on"] > 0, fh, 0)

    def beta(self, P, q, dq, f1, f2, sd, fb):
        J = P["armature"]
        if self.law == "computed_torque":
            a0 = f2 * (sd * sd) + fb
            beta2 = self._rnea(q, dq, a0, J)
            beta1 = self._rnea(q, dq, a0 + f1, J) - beta2
            return beta1, beta2
        a0 = f2 * (sd * sd)
        bg0 = self._bg(q, a0, J)
        beta1 = self._bg(q, a0 + f1, J) - bg0
        beta2 = bg0 + fb
        beta2 = ca.if_else(P["fric_in_bounds"] > 0, beta2 + self.friction(P, dq), beta2)
        return beta1, beta2

    def opvc_terms(self, P, q, dq, fb):
        """(dv_k, τ_c) of the OPVC rows (34): (Δv, 0) for (18), (0, fb − Ĉ [+ F̂]) for (37)."""
        zero = ca.SX.zeros(self.d.nv)
        if self.law == "computed_torque":
            return fb, None
        J = P["armature"]
        coriolis = self._rnea(q, dq, zero, J) - self._bg(q, zero, J)
        tau_c = fb - coriolis
        tau_c = ca.if_else(P["fric_in_bounds"] > 0, tau_c + self.friction(P, dq), tau_c)
        return zero, tau_c

    def torque(self, P, q, dq, ddq_r, fb):
        J = P["armature"]
        if self.law == "computed_torque":
            return self._rnea(q, dq, ddq_r + fb, J)
        tau = self._bg(q, ddq_r, J) + fb
        return tau + self.friction(P, dq)  # F̂ is 0 when off (fric_on = 0)


# --------------------------------------------------------------------------- methods (γ update)


@dataclass
class StepSymbols:
    """What a method's γ update sees (SX): state ``S`` (``S["mstate"]``: its own NMSTATE
    doubles), parameters ``P`` (``P["mpar"]``: its own NMPAR), local data ``L``, the held-or-measured
    (q, q̇), the law's feedback, and for ``horizon`` methods the QP result (x, status)."""

    S: dict
    P: dict
    L: dict
    q: object
    dq: object
    fb: object
    x_qp: object = None
    st_qp: object = None


@dataclass(frozen=True)
class StepMethod:
    """A method of the step generator.

    ``update(sym) -> (gamma, gamma_hat, x_opt, qp_status, x_prev_next[, mstate_next])``: the γ
    update (mstate_next: the next NMSTATE method-state doubles; default unchanged);
    ``adjust(sym, u, beta1, beta2) -> (u, beta1, beta2)``: optional, applied to u of (13)/(14)
    and the law's τ = β1 s̈ + β2 before the bounds (6) (e.g. a de-noised torque model);
    ``horizon``: the kernel gets the horizon tables and calls the QP (33)-(36) at N points;
    ``par``: names of the Python generator's attributes the engine copies into ``mpar``;
    ``mstate0``: the start value of ``mstate`` (default zeros).
    """

    name: str
    update: Callable[[StepSymbols], tuple]
    horizon: bool = False
    description: str = ""
    adjust: Callable | None = None
    par: tuple[str, ...] = ()
    mstate0: tuple[float, ...] = ()


def _pvc_update(y: StepSymbols):
    nan = ca.SX(np.nan)
    return y.S["gamma"], nan, nan, ca.SX(-1), y.S["x_prev"]


def _adaptive_update(y: StepSymbols):
    """AdaptivePVC.update_gamma: one implicit-Euler step of (17)."""
    S, P, L = y.S, y.P, y.L
    sd, sd_r, g = S["sd"], L["sd_r"], S["gamma"]
    active = sd_r >= P["sdot_r_min"]
    ghat = sd / ca.if_else(active, sd_r, 1.0)
    kd = P["dt"] * P["k_gamma"] * ghat
    g_new = (g + kd * sd) / (1.0 + kd * sd_r)
    g_new = _pmin(_pmax(g_new, P["gamma_min"]), 1.0)
    adapt = ca.logic_and(active, ca.logic_and(g * sd_r >= sd, P["k_gamma"] > 0.0))
    gamma = ca.if_else(adapt, g_new, g)
    return gamma, ca.if_else(active, ghat, np.nan), ca.SX(np.nan), ca.SX(-1), S["x_prev"]


def _opvc_update(y: StepSymbols):
    """OPVC.update_gamma: x* of the QP, γ̂ = √x*, the low-pass dγ/ds = k_γ(γ̂ − γ)."""
    S, P = y.S, y.P
    x = y.x_qp
    x = ca.if_else(ca.fabs(x) < ca.inf, _pmin(_pmax(x, 0.0), 1.0), S["x_prev"])
    ghat = ca.sqrt(x)
    step = P["k_gamma"] * S["sd"] * P["dt"]
    step = ca.if_else(step > 1.0, 1.0, step)
    g = S["gamma"] + step * (ghat - S["gamma"])
    gamma = _pmin(_pmax(g, P["gamma_min"]), 1.0)
    return gamma, ghat, x, y.st_qp, x


#: the methods of the step generator (name -> StepMethod); one more method is one more entry
STEP_METHODS: dict[str, StepMethod] = {
    "pvc": StepMethod("pvc", _pvc_update, description="PVC (12)-(13), γ ≡ 1"),
    "adaptive": StepMethod("adaptive", _adaptive_update, description="PVC + adaptive scaling (14)-(17)"),
    "opvc": StepMethod("opvc", _opvc_update, horizon=True, description="OPVC (31)-(36)"),
}


def artifact_name(robot: str = "panda", kind: str = "ct") -> str:
    """The step library of ``robot`` (a key of :func:`step_robot`) and ``kind`` (:data:`LIBRARY_KINDS`)."""
    if kind not in LIBRARY_KINDS:
        raise ValueError(f"step library kind {kind!r}; one of {LIBRARY_KINDS}")
    return f"opvc_step_robust_{robot}" if kind == "robust" else f"opvc_step_{robot}_{kind}"


def library_kind(method: str, law: str, N: int = 0) -> str:
    """Which library (:data:`LIBRARY_KINDS`) holds ``method`` under ``law`` (horizon N)."""
    if method == ROBUST_METHOD:
        return "robust"
    return LAWS[law] if N in (0, STEP_HORIZON) else f"{LAWS[law]}_n{N}"


def parse_artifact(artifact: str) -> tuple[str, str]:
    """(robot key, kind) of a step library name (inverse of :func:`artifact_name`)."""
    if artifact.startswith("opvc_step_robust_"):
        return artifact[len("opvc_step_robust_"):], "robust"
    rest = artifact[len("opvc_step_"):]
    for kind in sorted(LIBRARY_KINDS, key=len, reverse=True):
        if kind != "robust" and rest.endswith("_" + kind) and len(rest) > len(kind) + 1:
            if artifact.startswith("opvc_step_"):
                return rest[:-len(kind) - 1], kind
    raise ValueError(f"not a step library name: {artifact!r}")


def kernel_names(artifact: str = ARTIFACT) -> list[tuple[str, str, str, int]]:
    """[(kernel name, method, law, N)]: every kernel of the step library ``artifact`` (N = 0 for
    methods without QP)."""
    robot, kind = parse_artifact(artifact)
    if kind == "robust":
        return [(kernel_name(ROBUST_METHOD, law, ROBUST_N, robot), ROBUST_METHOD, law, ROBUST_N) for law in LAWS]
    tag, _, n = kind.partition("_n")
    law = next(k for k, v in LAWS.items() if v == tag)
    out = []
    for m in STEP_METHODS.values():
        for N in (qp_horizons() if m.horizon else (0,)):
            if library_kind(m.name, law, N) == kind:
                out.append((kernel_name(m.name, law, N, robot), m.name, law, N))
    return out


def qp_horizons():
    """The horizons N of the compiled OPVC steps (:data:`opvc_codegen.codegen.QP_HORIZONS`)."""
    from .codegen import QP_HORIZONS

    return QP_HORIZONS


def kernel_name(method: str, law: str, N: int = 0, robot: str = "panda") -> str:
    """``opvc_step_<robot>_<method>[N]_<law tag>`` (``opvc_step_robust_<robot>_opvc_robust5_<tag>``)."""
    tag = LAWS[law]
    if method == ROBUST_METHOD:
        return f"opvc_step_robust_{robot}_{method}{N or ROBUST_N}_{tag}"
    m = STEP_METHODS[method]
    return f"opvc_step_{robot}_{method}{N}_{tag}" if m.horizon else f"opvc_step_{robot}_{method}_{tag}"


def artifact_of(method: str, law: str = "computed_torque", robot: str = "panda", N: int = 0) -> str:
    """The step library that holds ``method``'s kernel under ``law`` (horizon N) for ``robot``."""
    return artifact_name(robot, library_kind(method, law, N))


def _bounds6(beta1, beta2, tlo, thi):
    """s̈_min, s̈_max of τ = β1 s̈ + β2 within [τ_lo, τ_hi] (eq. 6) and the inverted flag (eq. 11),
    reference._bounds_vec operation for operation."""
    lo, hi = ca.SX(-np.inf), ca.SX(np.inf)
    stuck = ca.SX(0)
    for j in range(beta1.numel()):
        b1 = beta1[j]
        flat = ca.logic_not(ca.logic_or(b1 > _BETA_EPS, b1 < -_BETA_EPS))
        bsafe = ca.if_else(flat, 1.0, b1)
        r1 = (tlo[j] - beta2[j]) / bsafe
        r2 = (thi[j] - beta2[j]) / bsafe
        lj = ca.if_else(r1 <= r2, r1, r2)
        hj = ca.if_else(r1 <= r2, r2, r1)
        lo = ca.if_else(ca.logic_and(ca.logic_not(flat), lj > lo), lj, lo)
        hi = ca.if_else(ca.logic_and(ca.logic_not(flat), hj < hi), hj, hi)
        stuck = ca.logic_or(stuck, ca.logic_and(flat, ca.logic_or(beta2[j] > thi[j], beta2[j] < tlo[j])))
    return lo, hi, ca.logic_or(lo > hi, stuck)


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
    lo, hi, inv = _bounds6(g1 * b1, g1 * b20 + r_hat, tlo, thi)
    return ca.Function(name, [b1, b20, theta, r_hat, tlo, thi], [lo, hi, inv],
                       ["beta1", "beta2_0", "theta", "r_hat", "tau_lo_b", "tau_hi_b"],
                       ["lo", "hi", "inverted"], {"cse": True})


# --------------------------------------------------------------------------- opvc_robust pieces
# Building blocks of the opvc_robust kernel (not yet in the generated library: compiled_support
# still sends opvc_robust to the Python reference). Each mirrors OPVCRobust in
# runtime/control/reference.py operation for operation; tests/test_step.py checks them against it to 1e-10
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
        xu = ca.if_else(A[i] > _BETA_EPS, (ub[i] - C[i]) / A[i],
                        ca.if_else(A[i] < -_BETA_EPS, (lb[i] - C[i]) / A[i], np.inf))
        xmin = ca.fmin(xmin, xu)
    X = ca.fmin(ca.fmax(xmin, 0.0), 1.0)
    P = g1 * G1_
    Q = g1 * G2_
    ok = ca.fabs(P) > _BETA_EPS
    Ps = ca.if_else(ok, P, 1.0)
    l1 = ca.if_else(ok, (lb - C) / Ps, -np.inf)
    l2 = ca.if_else(ok, (ub - C) / Ps, np.inf)
    cq = ca.if_else(ok, Q / Ps, 0.0)
    return ca.Function("opvc_step_robust_grid_point", [A_, G_, G1_, G2_, b, theta, r_hat, m, tmin, tmax, beta],
                       [X, X * b, ca.vertcat(l1, l2, cq)],
                       ["A", "G", "G1", "G2", "b", "theta", "r_hat", "margin", "tau_min", "tau_max", "beta"],
                       ["X", "blim", "rows"], {"cse": True})


@lru_cache(maxsize=None)
def _robust_brake_step_function(n: int = NJ) -> ca.Function:
    """One backward step j of the braking recursion with its corrector (SX)."""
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
    D = ca.if_else(D2 > 0.0, _pmin(D, D2), D)
    Bn = B + ds2 * D
    return ca.Function("opvc_step_robust_brake_step", [B, ds2, blim, rows], [_pmin(blim, Bn), Bn],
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
    point, bstep = _robust_grid_point_function(n), _robust_brake_step_function(n)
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

    Inputs: X_j (M+1), the grid offsets s_j − s (M+1, ``OPVCRobust._kf``), the window mask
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
    redo = ca.logic_or(unset, ca.logic_and(n <= warm, s < _pmax(start_end, 0.0) + 2 * step))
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
        nxt = ca.if_else(_pmin(end + 1, M) == j, kf[j], nxt)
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
ROBUST_STATE = _L7.fields["RSTATE"]
RSTATE, NRSTATE = _L7.RSTATE, _L7.NRSTATE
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
    bfun = ca.Function("opvc_step_bounds6", bsx, list(_bounds6(*bsx)), ["beta1", "beta2", "tau_lo", "tau_hi"],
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
    x = ca.if_else(ca.fabs(x) < np.inf, _pmin(_pmax(x, 0.0), 1.0), R["x_prev"])
    ghat = ca.sqrt(x)
    stp = Q["k_gamma"] * sd * Q["dt"]
    stp = ca.if_else(stp > 1.0, 1.0, stp)
    g = R["gamma"] + stp * (ghat - R["gamma"])
    g = ca.if_else(Q["gamma_min"] > g, Q["gamma_min"], g)
    gamma = ca.if_else(1.0 < g, 1.0, g)
    # 5. u of (14), the end-of-path rule of every method
    g2 = gamma * gamma
    u = _end_rule(g2 * sdd_r + Q["half_alpha"] * (g2 * sd_r * sd_r - sd * sd), s, sd, Q["s_guard"],
                  Q["terminal_stop"])
    # 6. brake now, then sat (12) with the bounds in force
    now = ca.logic_and(ca.logic_and(Q["brake_state"] > 0, Q["braking"] > 0),
                       ca.logic_and(sd * sd > B0, ca.fabs(lo) < np.inf))
    u = ca.if_else(ca.logic_and(now, lo < u), lo, u)
    which = ca.logic_and(Q["least_violation"] > 0, inv)
    sdd = _policy_function(n)(which, u, lo, hi, b1u, b2u, tlo, thi)
    rs_next = ca.vertcat(S_dt, S_tt, r_hat, var_r, sdd, n_new, se_next, set_next, gamma, x)
    ins = [rs, s, sd, sd_r, sdd_r, b1, b2, b20, a0, c0, sk, gb, *gt, mask, tlo, thi, tmin, tmax, rp]
    names = ["rstate", "s", "sd", "sd_r", "sdd_r", "beta1", "beta2", "beta2_0", "a", "c", "sk", "b", "A", "G",
             "G1", "G2", "mask", "tau_lo_b", "tau_hi_b", "tau_min", "tau_max", "rpar"]
    return ca.Function(name, ins, [sdd, u, lo, hi, inv_r, inv, gamma, ghat, x, st, x_b, B0, rs_next],
                       names, ["sdd", "u", "lo", "hi", "inverted_raw", "inverted", "gamma", "gamma_hat", "x_opt",
                               "qp_status", "x_b", "B0", "rstate_next"])


# --------------------------------------------------------------------------- least violation


@lru_cache(maxsize=None)
def _least_violation_function(name: str = "opvc_step_least_violation", n: int = NJ) -> ca.Function:
    """reference.least_violation (exact 1-D minimax over the 14 violation lines), on SX.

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
    pos = [b1[j] > _BETA_EPS for j in range(NJ)]
    neg = [b1[j] < -_BETA_EPS for j in range(NJ)]
    flat = [ca.logic_not(ca.logic_or(pos[j], neg[j])) for j in range(NJ)]
    flat_max = ca.SX(-np.inf)
    any_up = ca.SX(0)
    for j in range(NJ):
        flat_max = _pmax(flat_max, ca.if_else(flat[j], ca.fmax(lp_o[j], lm_o[j]), -np.inf))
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
    out = ca.if_else(ca.logic_and(any_up, vmin > 0.0), _sat(u, tmin, tmax), _sat(u, lo, hi))
    return ca.Function(name, [u, lo, hi, b1, b2, tlo, thi], [out],
                       ["u", "lo", "hi", "beta1", "beta2", "tau_lo", "tau_hi"], ["sdd"], {"cse": True})


@lru_cache(maxsize=None)
def _saturate_function(name: str = "opvc_step_saturate", n: int = NJ) -> ca.Function:
    u, lo, hi = ca.SX.sym("u"), ca.SX.sym("lo"), ca.SX.sym("hi")
    b1, b2 = ca.SX.sym("beta1", n), ca.SX.sym("beta2", n)
    tlo, thi = ca.SX.sym("tau_lo", n), ca.SX.sym("tau_hi", n)
    return ca.Function(name, [u, lo, hi, b1, b2, tlo, thi], [_sat(u, lo, hi)],
                       ["u", "lo", "hi", "beta1", "beta2", "tau_lo", "tau_hi"], ["sdd"])


# --------------------------------------------------------------------------- the kernel


@dataclass(frozen=True, eq=False)
class StepRobot:
    """What a step library is compiled for: the nominal rigid-body model (``model``, pinocchio)
    and its tip frame. ``key`` names the libraries: a built-in robot's name, or ``u<12 hex>`` of
    the model fingerprint for a user's URDF (:func:`robot_key`)."""

    key: str
    model: object
    tip_frame: str
    label: str
    fingerprint: str

    @property
    def nj(self) -> int:
        return int(self.model.nv)


_ROBOTS: dict[str, StepRobot] = {}


def step_robot(key: str = "panda") -> StepRobot:
    """The :class:`StepRobot` of ``key``: a built-in (:data:`BUILTIN_STEP_ROBOTS`, its nominal
    model from example-robot-data) or a user model registered by :func:`robot_key`."""
    if key not in _ROBOTS:
        if key not in BUILTIN_STEP_ROBOTS:
            raise KeyError(f"no step robot {key!r} (built in: {', '.join(BUILTIN_STEP_ROBOTS)}; a user "
                           "model is registered by robot_key)")
        from .model import load_robot
        from .robot_description import BUILTIN_ROBOTS, RobotSpec, describe_robot

        # limits do not enter the compiled dynamics; a robot without default accelerations gets ones
        spec = RobotSpec(key) if BUILTIN_ROBOTS[key].acceleration_limits else RobotSpec(
            key, acceleration_limits=(1.0,) * len(BUILTIN_ROBOTS[key].joints))
        desc = describe_robot(spec)
        model = load_robot(desc).model
        label = (f"the nominal {key} of example-robot-data ({desc.urdf_path.name}; "
                 f"{'other joints locked' if desc.locked else 'no locked joints'})")
        _ROBOTS[key] = StepRobot(key, model, desc.tip_frame, label, model_fingerprint(model))
    return _ROBOTS[key]


def robot_key(robot) -> str:
    """The step-library key of a controller model (a :class:`~opvc_codegen.model.RobotModel`):
    the built-in robot whose nominal model has the same fingerprint, else ``u<fingerprint[:12]>``
    (registered here, so :func:`step_robot` finds it; its libraries are generated on first use)."""
    fp = model_fingerprint(robot.model)
    desc = getattr(robot, "description", None)
    first = (desc.name,) if desc is not None and desc.name in BUILTIN_STEP_ROBOTS else ()
    for key in (*first, *(k for k in BUILTIN_STEP_ROBOTS if k not in first)):
        if step_robot(key).fingerprint == fp:
            return key
    key = "u" + fp[:12]
    if key not in _ROBOTS:
        name = getattr(desc, "urdf_path", None)
        _ROBOTS[key] = StepRobot(key, robot.model.copy(), robot.tip_frame,
                                 f"a user model ({getattr(name, 'name', 'URDF')}, {robot.model.nv} joints)", fp)
    return key


@lru_cache(maxsize=None)
def _dynamics(robot: str = "panda") -> SymbolicDynamics:
    return SymbolicDynamics(step_robot(robot).model, ca.SX)


def model_fingerprint(model) -> str:
    """sha256 of the rigid-body parameters the kernels compile in (placements, joint axes and kinds,
    inertias, gravity) of a pinocchio model (or a RobotModel): the loader compares it with the
    offline model's, so a kernel never runs with dynamics other than the controller's model."""
    d = model if isinstance(model, SymbolicDynamics) else SymbolicDynamics(model)
    h = hashlib.sha256()
    h.update(np.asarray(d.gravity_linear, float).tobytes())
    h.update(np.asarray(d.gravity_angular, float).tobytes())
    for b in d.bodies:
        h.update(f"{b.parent}:{b.kind}:{b.idx_v}:{b.unbounded};".encode())
        for arr in (b.axis, b.placement_R, b.placement_p, b.com, b.inertia_com):
            h.update(np.asarray(arr, float).tobytes())
        h.update(np.float64(b.mass).tobytes())
    return h.hexdigest()


def _kernel_inputs(lay: StepLayout):
    """The SX inputs state, meas, local, par of a kernel's stages and their splits."""
    xs = ca.SX.sym("state", lay.NSTATE)
    xm = ca.SX.sym("meas", lay.NMEAS)
    xl = ca.SX.sym("local", lay.NLOCAL)
    xp = ca.SX.sym("par", lay.NPAR)
    S, M, L, P = _split(xs, lay.STATE), _split(xm, lay.MEAS), _split(xl, lay.LOCAL), _split(xp, lay.PAR)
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
        self.lawm = _Law(_dynamics(robot), law)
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
        return _bounds6(*self.beta, self.P["tau_lo_b"], self.P["tau_hi_b"])

    @cached_property
    def opvc_terms(self):
        """(dv_k, τ_c) of the OPVC rows (34) (:meth:`_Law.opvc_terms`)."""
        return self.lawm.opvc_terms(self.P, self.q, self.dq, self.fb)

    @cached_property
    def beta20(self):
        """β2⁰ = rnea(q, q̇, f''ṡ²) (+ armature) of opvc_robust's estimate."""
        sd = self.S["sd"]
        return self.lawm._rnea(self.q, self.dq, self.L["f2"] * (sd * sd), self.P["armature"])

    @cached_property
    def post(self):
        """(inputs, outputs) of stage "post" (:func:`_post_function`)."""
        return _post_expressions(self.lawm, self.lay, self.sx_in, self.S, self.M, self.L, self.P)


@lru_cache(maxsize=None)
def _stages(robot: str, law: str) -> _Stages:
    return _Stages(robot, law)


def _measured(lawm: "_Law", S, M, L, P):
    """Steps 1-2 of the module docstring: (q, q̇, fb, fault flag)."""
    # 1. hold last valid (sensors.HoldLastValid); meas_is_true: the measurement is the plant state
    qm = ca.if_else(P["meas_is_true"] > 0, M["q"], M["q_m"])
    dqm = ca.if_else(P["meas_is_true"] > 0, M["dq"], M["dq_m"])
    valid = _all_finite(ca.vertcat(qm, dqm))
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


def _post_expressions(lawm: "_Law", lay: StepLayout, sx_in, S, M, L, P):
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
    pre_bad = ca.logic_not(_all_finite(ca.vertcat(ps, tau)))
    zero_run = ca.if_else(sd_new == 0.0, S["zero_run"] + 1, 0)
    ev = ca.if_else(pre_bad, EVENT_DIVERGED,
         ca.if_else(s_new >= 1.0, EVENT_END,
         ca.if_else(ca.logic_and(sd_new == 0.0, 1.0 - s_new <= P["end_tol"]), EVENT_REST,
         ca.if_else(ca.logic_not(_all_finite(ca.vertcat(s_new, sd_new))), EVENT_STATE,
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
    u = _end_rule(g2 * sdd_r + P["half_alpha"] * (g2 * sd_r * sd_r - sd * sd), s, sd, P["s_guard"],
                  P["terminal_stop"])
    beta1, beta2 = st.beta
    if m.adjust is not None:
        u, beta1, beta2 = m.adjust(sym, u, beta1, beta2)
        lo, hi, inverted = _bounds6(beta1, beta2, P["tau_lo_b"], P["tau_hi_b"])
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
    policy = _policy_function(NJ)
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
    """The ``opvc_robust`` step kernel under ``law`` (OPVCRobust.step, runtime/control/reference.py): the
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
def _policy_function(n: int = NJ) -> ca.Function:
    """sat (index 0) or least violation (index 1): a switch, so the latter runs only when chosen."""
    return ca.Function.conditional("opvc_step_policy", [_saturate_function(n=n), _least_violation_function(n=n)],
                                   _saturate_function(n=n))


@lru_cache(maxsize=None)
def _qp_function(N: int, n: int = NJ) -> ca.Function:
    """The generated QP (33)-(36) as a sub-function, one object per (N, n) (shared by the kernels)."""
    return _qp.build_explicit_solver(N, n=n)


@lru_cache(maxsize=None)
def _rows_qp_function(N: int, n: int = NJ) -> ca.Function:
    """opvc_robust's QP (per-row bounds, x <= x_b) as a sub-function, one object per (N, n)."""
    return _qp.build_explicit_solver(N, row_bounds=True, x_bound=True, n=n)


def sx_in_names(horizon: bool) -> list[str]:
    return ["state", "meas", "local", "par"] + (["x_qp", "st_qp"] if horizon else [])


# --------------------------------------------------------------------------- artifact


def _header_layout(lay: StepLayout) -> str:
    lines = []
    for title, prefix, lt, total in (("state (in/out)", "STATE", lay.STATE, lay.NSTATE),
                                     ("measurement block", "MEAS", lay.MEAS, lay.NMEAS),
                                     ("run-time parameters", "PAR", lay.PAR, lay.NPAR),
                                     ("output row", "OUT", lay.OUT, lay.NOUT)):
        lines.append(f"/* {title}: double[{total}] */")
        lines.append(f"#define OPVC_STEP_N{prefix} {total}")
        for k, (o, n) in lt.items():
            lines.append(f"#define OPVC_STEP_{prefix}_{k.upper()} {o}" + (f"  /* [{n}] */" if n > 1 else ""))
    for code, nm in EVENT_NAMES.items():
        lines.append(f"#define OPVC_STEP_EVENT_{nm.upper()} {code}")
    return "\n".join(lines)


def _functions(artifact: str = ARTIFACT):
    robot, _ = parse_artifact(artifact)
    return [(kn, build_kernel(meth, law, N, robot=robot), meth, law, N)
            for kn, meth, law, N in kernel_names(artifact)]


def tip_frame(robot: str = "panda") -> str:
    """The nominal model's tip frame whose forward kinematics the robot's libraries export."""
    return step_robot(robot).tip_frame


tip_frame_name = tip_frame


@lru_cache(maxsize=None)
def _tip_function(robot: str = "panda", name: str = ARTIFACT) -> ca.Function:
    """q -> p: the tip position (forward kinematics, :func:`casadi_dynamics.frame_placement_function`)."""
    d = _dynamics(robot)
    q = ca.SX.sym("q", d.nv)
    p, _ = d.frame_placement(q, d.model.getFrameId(tip_frame(robot)))
    return ca.Function(f"{name}_tip_kernel", [q], [p], ["q"], ["p"], {"cse": True})


_TIP_PROTO = """/* tip positions (forward kinematics of the nominal model's tip frame {frame}) of n joint
 * configurations: q double[n][NJ] -> p double[n][3]; returns 0 */
int {name}_tip_positions(const double* q, long long n, double* p);
"""


@lru_cache(maxsize=None)
def _generated(artifact: str = ARTIFACT) -> tuple[str, str, str, str]:
    """(C text, header text, formulation hash, README work-size rows) of a step library."""
    robot, kind = parse_artifact(artifact)
    rob = step_robot(robot)
    lay = layout(rob.nj)
    robust = kind == "robust"
    funs = _functions(artifact)
    fp = rob.fingerprint
    templates = ROBUST_TEMPLATES if robust else TEMPLATES
    tipf = _tip_function(robot, artifact)
    parts = [GENERATOR_VERSION, f"nj={rob.nj}", fp, repr(lay.fields), *(f.serialize() for _, f, *_ in funs),
             rob.tip_frame, tipf.serialize()]
    if robust:
        parts += [f"M={ROBUST_M}", repr(ROBUST_PAR), repr(ROBUST_MPAR)]
    parts += [template(t) for t in templates]
    hsh = sha256_text("\n".join(parts))
    cg = ca.CodeGenerator(artifact, {"with_header": False, "casadi_int": "long long int",
                                     "casadi_real": "double"})
    for _, f, *_ in funs:
        cg.add(f)
    cg.add(tipf)
    c_kernels = cg.dump()
    wrappers, protos, table = [], [], []
    for kn, f, meth, law, N in funs:
        wrappers.append(fill("step_wrapper.c", KERNEL=kn, N=N, HORIZON=int(N > 0), LOOKAHEAD=int(robust),
                             M=ROBUST_M, SZ_ARG=f.sz_arg(), SZ_RES=f.sz_res(), SZ_IW=f.sz_iw(), SZ_W=f.sz_w()))
        desc = ROBUST_DESCRIPTION if robust else STEP_METHODS[meth].description
        protos.append(f"/* {desc}, law {law}{f', N = {N}' if N else ''}; "
                      f"work: {f.sz_w()} doubles, {f.sz_iw()} ints, {f.sz_arg()}/{f.sz_res()} pointers "
                      f"on the stack */\n"
                      f"int {kn}(const opvc_step_data* d, double* state, const double* meas, double* out);\n"
                      f"int {kn}_row(const opvc_step_loop* L, long long i);")
        table.append(f"| `{kn}` | {meth} | {law} | {N or '-'} | {f.sz_w()} | {f.sz_iw()} | {f.sz_arg()} | {f.sz_res()} |")
    c_text = (f"/* {artifact}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
              + c_kernels.rstrip("\n") + "\n\n"
              + fill("step_common.c", NAME=artifact, HASH=hsh, FINGERPRINT=fp, NJ=rob.nj)
              + (template("step_robust.c") if robust else "")
              + "\n".join(wrappers)
              + fill("step_tip.c", NAME=artifact, TIP_FRAME=rob.tip_frame, SZ_ARG=tipf.sz_arg(),
                     SZ_RES=tipf.sz_res(), SZ_IW=tipf.sz_iw(), SZ_W=tipf.sz_w()))
    h_text = fill("step.h", NAME=artifact, GUARD=f"OPVC_{artifact.upper()}_H", HASH=hsh, MODEL=rob.label,
                  FINGERPRINT=fp, NJ=rob.nj, LAYOUT=_header_layout(lay), NLOCAL=lay.NLOCAL,
                  NP_CELL=lay.NP_CELL, NB_CELL=lay.NB_CELL, NL_CELL=lay.NL_CELL,
                  EXTRA_PROTOS=_TIP_PROTO.format(frame=rob.tip_frame, name=artifact),
                  PROTOS="\n".join(protos),
                  KERNEL_LIST=" \\\n".join(f"  X({kn}, {meth}, {law}, {N})" for kn, _, meth, law, N in funs)
                  + "\n")
    return c_text, h_text, hsh, "\n".join(table)


ROBUST_DESCRIPTION = "robust OPVC (opvc_robust, beyond the paper; M = %d look-ahead)" % ROBUST_M
#: the committed step libraries (generated/)
STEP_ARTIFACTS = tuple(artifact_name(r, k) for r in BUILTIN_STEP_ROBOTS for k in LIBRARY_KINDS)


def work_table(artifact: str | None = None) -> str:
    """Markdown rows of the kernels' work sizes (for generated/README.md): one library's, or
    (default) every committed step library's."""
    return "\n".join(_generated(a)[3] for a in ((artifact,) if artifact else STEP_ARTIFACTS))


def work_table_of_headers(folder) -> str:
    """:func:`work_table` read back from the step headers in ``folder`` (their prototypes' work
    comments), without symbolic work: equal to it whenever the headers are current (``opvc
    codegen --check``)."""
    import re
    from pathlib import Path

    rows = []
    for art in STEP_ARTIFACTS:
        text = Path(folder, f"{art}.h").read_text()
        for kn, meth, law, N in kernel_names(art):
            m = re.search(r"work: (\d+) doubles, (\d+) ints, (\d+)/(\d+) pointers on the stack \*/\n"
                          rf"int {kn}\(", text)
            if m is None:
                raise ValueError(f"{art}.h has no prototype of {kn}: {REGENERATE_HINT}")
            w, iw, arg, res = m.groups()
            rows.append(f"| `{kn}` | {meth} | {law} | {N or '-'} | {w} | {iw} | {arg} | {res} |")
    return "\n".join(rows)


REGENERATE_HINT = "regenerate with `opvc codegen`"


def step_files(artifact: str = ARTIFACT) -> dict[str, str]:
    c_text, h_text, _, _ = _generated(artifact)
    return {f"{artifact}.c": c_text, f"{artifact}.h": h_text}


def step_hash(artifact: str = ARTIFACT) -> str:
    return _generated(artifact)[2]


def exports(artifact: str = ARTIFACT) -> tuple[str, ...]:
    names = [kn for kn, *_ in kernel_names(artifact)]
    return (f"{artifact}_formulation_hash", f"{artifact}_model_fingerprint", f"{artifact}_layout",
            f"{artifact}_tip_positions", *names, *(kn + "_row" for kn in names))


def _description(artifact: str) -> str:
    robot, kind = parse_artifact(artifact)
    what = {"ct": "PVC, adaptive, OPVC N = 5; law (18)", "exp": "PVC, adaptive, OPVC N = 5; law (37)",
            "ct_n10": "OPVC N = 10; law (18)", "exp_n10": "OPVC N = 10; law (37)",
            "robust": f"opvc_robust, N = {ROBUST_N}, look-ahead M = {ROBUST_M}; laws (18), (37)"}[kind]
    return f"the 1 kHz control step ({what}), nominal {robot} dynamics"


def step_artifact(artifact: str = ARTIFACT) -> Artifact:
    """The :class:`Artifact` of a step library (not registered)."""
    return Artifact(artifact, c_file=f"{artifact}.c", links="libm", exports=exports(artifact),
                    produce=lambda: step_files(artifact), formulation=lambda: step_hash(artifact),
                    description=_description(artifact))


def register() -> None:
    """Register the committed step artifacts in :data:`opvc_codegen.codegen.ARTIFACTS` (idempotent)."""
    from . import codegen

    for a in STEP_ARTIFACTS:
        if a not in codegen.ARTIFACTS:
            codegen.register_artifact(step_artifact(a))


def _source_key(artifact: str) -> str:
    """What a generated-on-first-use library depends on, without symbolic work: the generator (this
    module, the dynamics, the QP, the templates), the casadi version and the model fingerprint."""
    import casadi
    from pathlib import Path

    robot, kind = parse_artifact(artifact)
    here = Path(__file__).resolve().parent
    parts = [GENERATOR_VERSION, artifact, step_robot(robot).fingerprint, step_robot(robot).tip_frame,
             casadi.__version__, *((here / f).read_text() for f in ("step_codegen.py", "casadi_dynamics.py", "qp.py")),
             *(template(t) for t in sorted(set(TEMPLATES + ROBUST_TEMPLATES)))]
    return sha256_text("\n".join(parts))[:16]


def source_dir(artifact: str):
    """Where the step library ``artifact`` is: ``None`` (the committed ``generated/``) for a
    built-in robot, else a folder of the build cache with its generated sources and manifest,
    written on first use (a progress line on stderr; code generation takes a few seconds, the
    compile that follows 10-30 s) and keyed by :func:`_source_key`."""
    robot, _ = parse_artifact(artifact)
    if robot in BUILTIN_STEP_ROBOTS:
        return None
    from pathlib import Path

    from .artifacts import MANIFEST, cache_root
    from .codegen import generate_on_first_use

    out = Path(cache_root()) / "generated" / f"{artifact}-{_source_key(artifact)}"
    if (out / MANIFEST).is_file():
        return out
    return generate_on_first_use(step_artifact(artifact), out,
                                 f"the compiled step {artifact} ({step_robot(robot).label})")


def write(out_dir=None, artifacts=STEP_ARTIFACTS) -> list[str]:
    """Write only the step artifacts' files and manifest entries into ``out_dir`` (default
    ``generated/``), leaving every other artifact's files and entries as they are (``opvc codegen``
    regenerates everything; this is for working on the step alone)."""
    import json
    from pathlib import Path

    from . import codegen

    register()
    out = Path(out_dir) if out_dir is not None else codegen.default_out_dir()
    written = []
    man_p = out / codegen.MANIFEST
    man = json.loads(man_p.read_text())
    for old in [a for a in man.get("artifacts", {}) if a.startswith("opvc_step_") and a not in codegen.ARTIFACTS]:
        del man["artifacts"][old]
    for art in artifacts:
        for fn, text in step_files(art).items():
            p = out / fn
            if not (p.exists() and p.read_bytes() == text.encode("utf-8")):
                codegen.write_atomic(p, text)
                written.append(fn)
        man.setdefault("artifacts", {})[art] = codegen.ARTIFACTS[art].manifest_entry(ca.__version__)
    text = json.dumps(man, indent=2, sort_keys=True) + "\n"
    if man_p.read_text() != text:
        codegen.write_atomic(man_p, text)
        written.append(codegen.MANIFEST)
    return written
