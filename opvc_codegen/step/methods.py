"""The methods of the step generator (their γ updates) and the names of libraries and kernels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from ..defaults import BRAKE_N, OPVC_N
from .bounds import pmax, pmin

#: the step libraries of a robot ``r`` (:func:`artifact_name`): ``opvc_step_<r>_ct`` and
#: ``opvc_step_<r>_exp`` (PVC, adaptive and OPVC N = 5 under law (18) / (37): a control loop runs
#: one law, and a run compiles only the library it uses), ``..._ct_n10`` / ``..._exp_n10`` (OPVC
#: N = 10: half the paper methods' compile time, rarely run) and ``opvc_step_robust_<r>``
#: (opvc_robust, both laws: they share its look-ahead core, ≈ 0.4 MB of C). Each also exports the
#: tip FK.
LIBRARY_KINDS = ("ct", "exp", "ct_n10", "exp_n10", "robust")
#: the OPVC horizon of the main libraries (the paper's); every other generated N has its own
STEP_HORIZON = OPVC_N
#: the robots with built-in step libraries (the Panda's ``_ct``/``_exp`` committed in generated/,
#: the others and a user's URDF's generated on first use, :func:`opvc_codegen.step.source_dir`)
BUILTIN_STEP_ROBOTS = ("panda", "ur5", "xarm7")
ARTIFACT = "opvc_step_panda_ct"
ROBUST_ARTIFACT = "opvc_step_robust_panda"
ROBUST_METHOD = "opvc_robust"
#: the compiled opvc_robust horizon N and look-ahead grid M (brake_N): the defaults of
#: OpvcRobustParams; another N or brake_N runs on the Python engine (compiled_support says so)
ROBUST_N = OPVC_N
ROBUST_M = BRAKE_N
LAWS = {"computed_torque": "ct", "experiment": "exp"}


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
    g_new = pmin(pmax(g_new, P["gamma_min"]), 1.0)
    adapt = ca.logic_and(active, ca.logic_and(g * sd_r >= sd, P["k_gamma"] > 0.0))
    gamma = ca.if_else(adapt, g_new, g)
    return gamma, ca.if_else(active, ghat, np.nan), ca.SX(np.nan), ca.SX(-1), S["x_prev"]


def _opvc_update(y: StepSymbols):
    """OPVC.update_gamma: x* of the QP, γ̂ = √x*, the low-pass dγ/ds = k_γ(γ̂ − γ)."""
    S, P = y.S, y.P
    x = y.x_qp
    x = ca.if_else(ca.fabs(x) < ca.inf, pmin(pmax(x, 0.0), 1.0), S["x_prev"])
    ghat = ca.sqrt(x)
    step = P["k_gamma"] * S["sd"] * P["dt"]
    step = ca.if_else(step > 1.0, 1.0, step)
    g = S["gamma"] + step * (ghat - S["gamma"])
    gamma = pmin(pmax(g, P["gamma_min"]), 1.0)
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
    from ..codegen import QP_HORIZONS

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

