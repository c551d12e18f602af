"""The step parameters of one run: the method's validated :class:`~opvc_codegen.scenario.PvcParams`
and every number derived from them, once (:class:`StepParams`).

Both back-ends of a step derive from this one object: the Python reference generators
(:mod:`opvc_runtime.control.reference`) and the compiled step (:class:`~opvc_runtime.control.
step_engine.CompiledStep`, which copies these fields into the kernel's ``par``). The parameters are
validated once, when the object is made (:func:`step_params`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from opvc_codegen.defaults import CONTROL_DT
from opvc_codegen.errors import ParameterError
from opvc_codegen.scenario import (AdaptiveParams, OpvcParams, OpvcReplanParams, OpvcRobustParams, PvcParams,
                                   method_params)

#: relative shrink of the torque limits of the online bounds (6) (module docstring of
#: :mod:`opvc_runtime.control.pvc`): an s̈ exactly on a bound never commands a torque a rounding
#: error beyond the limit (which the plant would clip and count as a saturated step)
TAU_MARGIN = 1e-9
#: the closed loop's period (s), the paper's 1 kHz (opvc_codegen.defaults)
DT = CONTROL_DT


def validate_params(method: str, params: PvcParams | Mapping[str, Any] | None = None) -> PvcParams:
    """The frozen parameters of ``method`` (:func:`opvc_codegen.scenario.method_params`):
    defaults overlaid with ``params``, validated; raises :class:`ParameterError`."""
    return method_params(method, params)


def _frozen(a) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class StepParams:
    """Everything a step of ``method`` needs besides the tables and the state (read-only arrays).

    ``tau_min``, ``tau_max``: the limits of the QP rows (n,); ``tau_lo_b``, ``tau_hi_b``: the
    same shrunk by :data:`TAU_MARGIN` for the online bounds (6). ``half_alpha`` = α/2 and
    ``s_guard`` = 1 − 1/α of (13) and the end-of-path rule; ``least_violation``: the inversion
    policy (11). ``k_gamma``, ``sdot_r_min``, ``gamma_min``: (17) or OPVC's filter (0, 0 and
    the adaptive default where the method has none). ``N``, ``horizon_offsets`` = k Δs/(N−1):
    the OPVC horizon (34) (0 and empty without QP). opvc_robust (:class:`~opvc_runtime.control.
    robust.OPVCRobust`): ``lam`` = exp(−dt/T_θ), ``reg2`` = ρ², ``lam_r`` (None: no r̂),
    ``warmup_steps`` = 3 T_θ/dt, the look-ahead grid ``brake_offsets`` = j L/M with spacing
    ``brake_step``, and the online-w windows ``window_lo`` <= j < ``window_hi`` per horizon point.
    opvc_replan: ``replan_steps`` = R/dt, ``latency_steps`` = L/dt, ``replan_start_steps`` (0 for
    every other method).
    """

    method: str
    params: PvcParams
    dt: float
    tau_min: np.ndarray
    tau_max: np.ndarray
    tau_lo_b: np.ndarray
    tau_hi_b: np.ndarray
    half_alpha: float
    s_guard: float
    terminal_stop: bool
    least_violation: bool
    k_gamma: float
    sdot_r_min: float
    gamma_min: float
    N: int
    horizon_offsets: np.ndarray
    lam: float = 0.0
    reg2: float = 0.0
    lam_r: float | None = None
    warmup_steps: float = 0.0
    brake_offsets: np.ndarray | None = None
    brake_step: float = 0.0
    window_lo: np.ndarray | None = None
    window_hi: np.ndarray | None = None
    replan_steps: int = 0
    latency_steps: int = 0
    replan_start_steps: int = 0

    @property
    def n(self) -> int:
        """The joint count."""
        return int(self.tau_max.shape[0])

    def start_state(self) -> dict[str, float]:
        """γ, γ̂, x*, x_prev at the start of a run (before the first step): γ = 1, x_prev = 1;
        γ̂ = 1 for OPVC (√x_prev), undefined (NaN) otherwise; no x* yet."""
        horizon = self.N > 0
        return {"gamma": 1.0, "gamma_hat": 1.0 if horizon else math.nan, "x_opt": math.nan,
                "x_prev": 1.0}


def run_step_params(offline, method: str, params: PvcParams | Mapping[str, Any] | None = None,
                    dt: float = DT) -> StepParams:
    """The :class:`StepParams` of a run of ``method`` on ``offline`` (an
    :class:`~opvc_codegen.pipeline.OfflineResult`: the QP's limits are its ``tau_min``, ``tau_max``)."""
    return step_params(method, params, tau_min=offline.tau_min, tau_max=offline.tau_max, dt=dt)


def step_params(method: str, params: PvcParams | Mapping[str, Any] | None, *, tau_min, tau_max,
                dt: float = DT) -> StepParams:
    """The :class:`StepParams` of ``method`` with ``params`` (validated here, once) and the QP's
    torque limits ``tau_min``, ``tau_max`` (n,)."""
    p = validate_params(method, params)
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ParameterError(f"dt must be a positive number of seconds, got {dt!r}")
    dt = float(dt)
    tau_max = np.asarray(tau_max, float)
    tau_min = np.asarray(tau_min, float)
    mid = 0.5 * (tau_max + tau_min)
    half = 0.5 * (tau_max - tau_min) * (1.0 - TAU_MARGIN)
    scaling = isinstance(p, (AdaptiveParams, OpvcParams))
    kw: dict[str, Any] = {}
    N, ks = 0, np.zeros(0)
    if isinstance(p, OpvcParams):
        N = int(p.N)
        ks = np.arange(N) * (p.delta_s / (N - 1))
    if isinstance(p, OpvcRobustParams):
        M = int(p.brake_N)
        step = p.brake_horizon / M
        kk = np.rint(ks / step).astype(int)  # grid index k' of each horizon point
        kw = {"lam": math.exp(-dt / p.theta_time) if p.theta_time > 0 else 0.0,
              "reg2": p.theta_reg ** 2,
              "lam_r": math.exp(-dt / p.residual_time) if p.residual_time > 0 else None,
              "warmup_steps": 3.0 * p.theta_time / dt,
              "brake_offsets": _frozen(np.arange(M + 1) * step), "brake_step": step,
              "window_lo": _frozen(np.maximum(kk - 1, 0)), "window_hi": _frozen(np.minimum(kk + 2, M) + 1)}
    if isinstance(p, OpvcReplanParams):
        kw["replan_steps"] = max(int(round(p.replan_period * 1e-3 / dt)), 1)
        kw["latency_steps"] = int(round(p.replan_latency * 1e-3 / dt))
        kw["replan_start_steps"] = int(round(p.replan_start * 1e-3 / dt))
    return StepParams(
        method=method, params=p, dt=dt, tau_min=_frozen(tau_min), tau_max=_frozen(tau_max),
        tau_lo_b=_frozen(mid - half), tau_hi_b=_frozen(mid + half),
        half_alpha=0.5 * p.alpha, s_guard=1.0 - 1.0 / p.alpha, terminal_stop=bool(p.terminal_stop),
        least_violation=p.inversion_policy == "least_violation",
        k_gamma=float(p.k_gamma) if scaling else 0.0,
        sdot_r_min=float(p.sdot_r_min) if isinstance(p, AdaptiveParams) else 0.0,
        gamma_min=float(p.gamma_min) if scaling else AdaptiveParams.gamma_min,
        N=N, horizon_offsets=_frozen(ks), **kw)
