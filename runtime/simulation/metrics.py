"""Result of one closed-loop run and the paper's Table II metrics.

Definitions (Sec. IV):

* tip error e(t) = ‖p_tip(q(t)) − p(s(t))‖₂: the actual tip of the plant (``PandaPlant.tip_position``)
  against the Cartesian path at the *current* path coordinate s(t), sampled every 1 ms control step
  (the sample before each plant step, plus the final state);
* ``rmse_mm`` = √(mean over samples of e²) and ``emax_mm`` = max e, in millimetres;
* ``T``: the task time (end criterion in :mod:`opvc_runtime.simulation.simulate`), ``None`` if the run did not
  finish;
* ``dp_nom`` = (T − T_nom)/T_nom, ``dp_true`` = (T − T_true)/T_true (fractions, not per cent);
* ``gamma_mean`` = ∫₀¹ γ ds (trapezoid over the s samples; 1 for ``pvc``). For a run that did not
  reach s = 1 it is the mean over the part covered, ∫₀^{s_end} γ ds / s_end;
* ``rmse_pre_end_mm``, ``emax_pre_end_mm``, ``gamma_mean_pre_end``: the same over the samples with
  s <= 1 − 1/α only, before the end-of-path rule of :mod:`opvc_runtime.control.reference` can act (so the
  rule's setting, ``[pvc] terminal_stop``, leaves them unchanged);
* ``bound_inversions``: number of control steps with s̈_min > s̈_max (eq. 11);
* ``saturated_steps``: plant steps on which some commanded torque exceeded Table I and was clipped;
* ``rate_limited_steps``: plant steps of the path on which the torque rate limit (``[true_model]
  torque_rate_limit``, libfranka's limitRate) changed the user torque of some joint (0 when off);
* ``wall_time_s``: wall-clock time of the closed loop (excluding the offline side).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from opvc_codegen.status import RunStatus

STATUSES = tuple(RunStatus)


def _f(x) -> float | None:
    """JSON-friendly float: None for None/NaN/inf."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _jsonable(v: Any) -> Any:
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _f(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    return str(v)


def inversion_clusters(s_values, gap: float = 0.02) -> list[tuple[float, float, int]]:
    """Group inversion path coordinates into (s_first, s_last, count) clusters split at gaps > gap."""
    s = np.sort(np.asarray(s_values, float))
    out: list[tuple[float, float, int]] = []
    if s.size == 0:
        return out
    start = 0
    for i in range(1, s.size + 1):
        if i == s.size or s[i] - s[i - 1] > gap:
            out.append((float(s[start]), float(s[i - 1]), i - start))
            start = i
    return out


def _mean_over_s(s: np.ndarray, g: np.ndarray) -> float:
    """∫ g ds / span of s (trapezoid over the samples); g[0] on a zero span."""
    span = float(s[-1] - s[0]) if s.size else 0.0
    if span <= 0:
        return float(g[0]) if g.size else math.nan
    integral = float(np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(s)))
    return integral / span


@dataclass
class SimResult:
    """Traces of one run (arrays of length ``n`` = number of samples) and its metrics.

    Per-sample traces: ``t``, ``s``, ``sd`` (ṡ), ``sdd`` (s̈ chosen for the step), ``u`` (the
    unsaturated command of (13)/(14)), ``gamma`` (γ used), ``gamma_hat`` (γ̂_opt = √x* for OPVC,
    ṡ/ṡ_r for adaptive), ``x_opt`` (QP optimum, OPVC), ``qp_status`` (0 optimal, 1 infeasible,
    2 invalid_input, -1 none), ``lo``/``hi`` (online s̈_min/s̈_max), ``inverted`` (bool),
    ``tau_cmd`` and ``tau_applied`` (n, joints), ``saturated`` (bool), ``q`` (n, joints), ``tip`` (n, 3) and
    ``p_ref`` (n, 3), ``tip_error`` (n,) in metres. The last sample is the final state (its
    s̈, τ ... are those of the previous step).
    """

    label: str
    method: str
    params: Any                      # the method's PvcParams / AdaptiveParams / OpvcParams
    status: str
    message: str
    T: float | None
    T_nominal: float
    T_true: float
    wall_time_s: float
    inversions: list[tuple[float, float]]
    saturated_steps: int
    t: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    u: np.ndarray
    gamma: np.ndarray
    gamma_hat: np.ndarray
    x_opt: np.ndarray
    qp_status: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    inverted: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    saturated: np.ndarray
    q: np.ndarray
    tip: np.ndarray
    p_ref: np.ndarray
    tip_error: np.ndarray
    tau_max: np.ndarray
    end_speed: float | None = None        # ṡ (1/s) when s reached 1; None if it never did
    settle_emax_mm: float | None = None   # tip error against p(1) in the settle window
    sensor_faults: int = 0                # control steps that held the last valid measurement
    rate_limited_steps: int = 0           # path steps on which the torque rate limit acted
    extra: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ derived quantities
    @property
    def finished(self) -> bool:
        """Reached s = 1 and stopped there (end_speed <= END_SPEED_TOL)."""
        return self.status == RunStatus.FINISHED

    @property
    def reached_end(self) -> bool:
        """Reached s = 1, stopped or not (``finished`` or ``overran_end``)."""
        return self.status in (RunStatus.FINISHED, RunStatus.OVERRAN_END)

    @property
    def rmse_mm(self) -> float:
        e = self.tip_error
        return float(np.sqrt(np.mean(e * e)) * 1e3) if e.size else math.nan

    @property
    def emax_mm(self) -> float:
        return float(np.max(self.tip_error) * 1e3) if self.tip_error.size else math.nan

    @property
    def gamma_mean(self) -> float:
        return 1.0 if self.method == "pvc" else _mean_over_s(self.s, self.gamma)

    @property
    def s_end_rule(self) -> float:
        """1 − 1/α: beyond it the end-of-path rule acts (opvc_runtime.control.reference)."""
        return 1.0 - 1.0 / float(self.params.alpha)

    def _pre_end(self) -> np.ndarray:
        """Samples with s <= 1 − 1/α (s never decreases: the first ones)."""
        return self.s <= self.s_end_rule

    @property
    def rmse_pre_end_mm(self) -> float:
        e = self.tip_error[self._pre_end()[:self.tip_error.size]]
        return float(np.sqrt(np.mean(e * e)) * 1e3) if e.size else math.nan

    @property
    def emax_pre_end_mm(self) -> float:
        e = self.tip_error[self._pre_end()[:self.tip_error.size]]
        return float(np.max(e) * 1e3) if e.size else math.nan

    @property
    def gamma_mean_pre_end(self) -> float:
        """:attr:`gamma_mean` over the samples with s <= 1 − 1/α."""
        if self.method == "pvc":
            return 1.0
        k = self._pre_end()
        return _mean_over_s(self.s[k], self.gamma[k])

    @property
    def gamma_f(self) -> float | None:
        """γ at the end of the run (Tables III/IV); 1 for ``pvc``."""
        if self.method == "pvc":
            return 1.0
        return float(self.gamma[-1]) if self.gamma.size else None

    @property
    def dp_nom(self) -> float | None:
        return None if self.T is None else (self.T - self.T_nominal) / self.T_nominal

    @property
    def dp_true(self) -> float | None:
        return None if self.T is None else (self.T - self.T_true) / self.T_true

    @property
    def bound_inversions(self) -> int:
        return len(self.inversions)

    def inversion_clusters(self, gap: float = 0.02) -> list[tuple[float, float, int]]:
        return inversion_clusters([s for _, s in self.inversions], gap)

    def metrics(self) -> dict[str, Any]:
        """Table II row as a JSON-serialisable dict."""
        return {
            "label": self.label,
            "method": self.method,
            "params": _jsonable(self.params),
            "status": str(self.status),
            "message": self.message,
            "rmse_mm": _f(self.rmse_mm),
            "emax_mm": _f(self.emax_mm),
            "T": _f(self.T),
            "T_nominal": _f(self.T_nominal),
            "T_true": _f(self.T_true),
            "dp_nom": _f(self.dp_nom),
            "dp_true": _f(self.dp_true),
            "gamma_mean": _f(self.gamma_mean),
            "rmse_pre_end_mm": _f(self.rmse_pre_end_mm),
            "emax_pre_end_mm": _f(self.emax_pre_end_mm),
            "gamma_mean_pre_end": _f(self.gamma_mean_pre_end),
            "bound_inversions": int(self.bound_inversions),
            "inversion_regions": [[round(a, 4), round(b, 4), n] for a, b, n in self.inversion_clusters()],
            "saturated_steps": int(self.saturated_steps),
            "steps": int(max(self.t.size - 1, 0)),
            "s_end": _f(self.s[-1]) if self.s.size else None,
            "end_speed": _f(self.end_speed),
            "settle_emax_mm": _f(self.settle_emax_mm),
            "gamma_f": _f(self.gamma_f),
            "sensor_faults": int(self.sensor_faults),
            "rate_limited_steps": int(self.rate_limited_steps),
            "wall_time_s": _f(self.wall_time_s),
            # the k_γ search of the adaptive_min_k_gamma row (opvc_runtime.app.commands); opvc_robust's
            # inversions of its own de-noised bounds (ReferenceGenerator.result_extra); conservative's
            # plan time (simulate.step_inputs); opvc_replan's plan counts
            **{k: _jsonable(self.extra[k]) for k in ("k_gamma_search", "k_gamma_tried", "own_inversions",
                                                      "T_plan", "replans", "replan_fallbacks", "replan_kept")
               if k in self.extra},
        }
