"""Path-velocity reference generators: PVC (12)-(13), PVC+adaptive (14)-(17), OPVC (31)-(36), and
the robust OPVC beyond the paper (:class:`OPVCRobust`, method ``opvc_robust``).

All three share one interface (:class:`ReferenceGenerator`). The closed loop (``simulate.py``) holds
the path state (s, ṡ); every 1 ms it evaluates f(s), f'(s), f''(s) (:meth:`ReferenceGenerator.path`),
forms q_r = f(s), q̇_r = f' ṡ, measures Δv = K_q Δq + D_q Δq̇ and asks the generator for s̈
(:meth:`ReferenceGenerator.step`); then q̈_r = f' s̈ + f'' ṡ² goes to the computed-torque controller
and (s, ṡ) is integrated with s̈ held constant over the step.

Online dynamic bounds (6), for the control law in force (:mod:`opvc_runtime.control.controller`,
``[controller] law``). Every law used here is affine in the reference acceleration
q̈_r = f' s̈ + f'' ṡ² once its feedback input fb is fixed (fb is measured before s̈ is chosen), so
the command is τ = β1 s̈ + β2 and :meth:`ControlLaw.beta <opvc_runtime.control.controller.ControlLaw.beta>`
gives (β1, β2) at the measured state:

* computed torque (18), fb = Δv = K_q Δq + D_q Δq̇:
  τ = B̂(q)(f' s̈ + f'' ṡ² + Δv) + Ĉ(q, q̇) + Ĝ(q), so β1 = B̂(q) f', β2 = rnea(q, q̇, f'' ṡ² + Δv)
  (β1 as rnea(q, q̇, f''ṡ² + Δv + f') − β2: RNEA is affine in the acceleration, so this is
  B̂(q) f' to rounding, with no mass-matrix assembly);
* the experiment's law (37), fb = K_q Δq + D_q Δq̇ (a torque):
  τ = B̂(q)(f' s̈ + f'' ṡ²) + Ĝ(q) + fb + F̂, so β1 = B̂(q) f', β2 = B̂(q) f'' ṡ² + Ĝ(q) + fb —
  without F̂, as in the paper (FCI does not expose it; ``include_friction=False``).

τ_min <= τ <= τ_max is then, per joint, an interval of s̈; s̈_min / s̈_max are the largest lower
and the smallest upper end. The kinematic bound (8) is
deliberately *not* part of the saturation: including it measurably destabilises PVC on deceleration
arcs. When s̈_min > s̈_max (bound inversion, eq. 11) the step is recorded as ``(t, s)``.

Inversion policy (what ``sat`` does when the bounds invert):

* ``saturate`` (default): the paper's sat(·) taken literally, ``min(max(u, s̈_min), s̈_max)``; when
  inverted this returns s̈_max.
* ``least_violation``: the s̈ minimising V(s̈) = max_j max(0, β1_j s̈ + β2_j − τ_max_j,
  τ_min_j − β1_j s̈ − β2_j), the largest torque-limit violation (N m). V is convex piecewise linear;
  its minimum lies at an intersection of a rising and a falling line, which is found exactly by
  enumerating those (at most 7 × 7) intersections. When the bounds are not inverted the minimisers are
  exactly [s̈_min, s̈_max] and the result equals ``saturate``; in general u is projected onto the set
  of minimisers.

Choice of α (eq. 13; the paper does not give it). The ṡ² tracking error e = ṡ² − γ²ṡ_r² obeys
de/ds = −α e, i.e. it decays like exp(−α s): α·Δs must be well above 1 for the error left behind by
a change of γ to decay within the horizon Δs = 0.04. Measured on the cylinder (masses ×1.1, Table II
OPVC parameters, final joint path; `opvc simulate cylinder --method opvc --alpha A`): α = 5 stalls
at ṡ = 0 on a deceleration arc near s ≈ 0.06 (did_not_finish), where u = γ²(s̈_r + (α/2)ṡ_r²) < 0
at ṡ = 0; α = 20 meets 517 inversions in the final braking (s ∈ [0.9915, 0.9961]) and stalls there
(did_not_finish); α = 50, 100, 200 have no inversion and Δp_true = 2.7 %, 2.2 %, 2.1 %
(`python examples/calibrations.py`; README "Calibrations"). Hence the default α = 100, a factor
two above the smallest value that worked. The same rate explains the end speed of the paper's law:
ṡ_r² falls to 0 over the last TOPP interval (Δs = 1e-3, α Δs = 0.1), so (13) alone reaches s = 1
at a small ṡ > 0 (0.005-0.055 1/s on the built-in scenarios: ``overran_end``,
:mod:`opvc_runtime.simulation.simulate`).

End of the path (beyond the paper; one rule for every method, :meth:`ReferenceGenerator.end_rule`,
the key ``[pvc] terminal_stop``). With u_stop = −ṡ²/(2(1 − s)), the constant deceleration that
comes to rest exactly at s = 1, for s > 1 − 1/α and ṡ > 0:

* terminal stop (``terminal_stop = True``, the default): u = u_stop. The method's saturation (12)
  (or least violation) still applies after it, and opvc_robust's brake-now, so a run whose bounds
  forbid that deceleration still reaches s = 1 moving (``overran_end``). Before s = 1 − 1/α
  nothing changes.
* terminal guard (``terminal_stop = False``: the paper's law (13)/(14) otherwise literal): u is only
  raised to at least u_stop. ṡ_r → 0 as s → 1 and s̈_r < 0 there, so at ṡ = 0 within 1/α of the
  end u = γ²(s̈_r + (α/2) ṡ_r²) < 0: if ṡ² tracks γ²ṡ_r² from below (e.g. while γ is still rising,
  a term (14) does not feed forward) the reference comes to rest a hair before s = 1 and (13) then
  holds it there for ever (the creeping approach). Where ṡ² is on or above γ²ṡ_r² the guard is
  inactive (it is the braking the law already asks for), so it only removes the premature stop.

Adaptive law (17), discretised. γ̇ = k_γ (ṡ − γ ṡ_r) γ̂ when γ ṡ_r >= ṡ, else 0, with γ̂ = ṡ / ṡ_r.
Where ṡ_r < ``sdot_r_min`` (default 1e-3 1/s: only at the very start and end of the path, where
ṡ_r → 0) γ̂ is undefined and there is no adaptation. The law is linear in γ for fixed (ṡ, ṡ_r, γ̂),
so it is integrated with implicit Euler, γ⁺ = (γ + dt k_γ γ̂ ṡ) / (1 + dt k_γ γ̂ ṡ_r), which is
unconditionally stable (k_γ = 1900 included) and never undershoots its fixed point γ = ṡ/ṡ_r.
γ is kept in [``gamma_min``, 1] (default floor 0.01).

OPVC. Every step the QP (33)-(36) over s_k = min(s + k Δs/(N−1), 1), k = 0..N−1 is solved by the
compiled generated library (``OpvcSolver``, no Python-side QP solver in the loop) with
a_k = Γ1 s̈_r + Γ2 ṡ_r² at s_k (``ToppProfile.scalable_torque``), c_k = Ĝ(s_k) + B̂(s_k) dv_k + τ_c
from the nominal tables, with (dv_k, τ_c) = :meth:`ControlLaw.opvc_terms
<opvc_runtime.control.controller.ControlLaw.opvc_terms>` of the law in force: (Δv, 0) for (18), the paper's
c_k = Ĝ_k + B̂_k Δv; (0, K_q Δq + D_q Δq̇ − Ĉ(q, q̇)) for (37) (the measured residual of (37)
against τ_ff, held constant over the horizon; see the controller module), w_k = w(s_k) (eq. 33: w_high inside the critical regions, w_low elsewhere) and x_prev the
previous optimum (1.0 at the start). γ̂_opt = √x*, then the low-pass filter dγ/ds = k_γ(γ̂_opt − γ)
discretised with ds = ṡ dt, γ += min(k_γ ds, 1)(γ̂_opt − γ) (the step is clamped so it never
overshoots), and finally (12) with (14). If the solver does not report ``optimal`` the returned x is
used when it is finite (clamped to [0, 1]), otherwise the previous optimum is kept; the status is
recorded either way.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pinocchio as pin

from opvc_codegen.errors import ScenarioError
from opvc_codegen.scenario import INVERSION_POLICIES, METHODS, PvcParams, method_params

from opvc_runtime.control.controller import ComputedTorque, ControlLaw

_BETA_EPS = 1e-12
_TAU_MARGIN = 1e-9


def validate_params(method: str, params: PvcParams | Mapping[str, Any] | None = None) -> PvcParams:
    """The frozen parameters of ``method`` (:func:`opvc_codegen.scenario.method_params`):
    defaults overlaid with ``params``, validated; raises :class:`ParameterError`."""
    return method_params(method, params)


# ----------------------------------------------------------------------------------------------
# Bounds (6) and the two inversion policies
# ----------------------------------------------------------------------------------------------


def sddot_bounds(
    beta1: np.ndarray, beta2: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray
) -> tuple[float, float]:
    """s̈_min, s̈_max of (6) from τ_min <= β1 s̈ + β2 <= τ_max (per joint an interval of s̈).

    Joints with |β1| <= 1e-12 do not constrain s̈ and are skipped (a generator flags such a joint that
    is already outside its limit as an inversion). Returns (-inf, inf) when nothing constrains s̈.
    """
    lo = -math.inf
    hi = math.inf
    for j in range(beta1.shape[0]):
        b1 = float(beta1[j])
        if b1 > _BETA_EPS:
            l = (tau_min[j] - beta2[j]) / b1
            h = (tau_max[j] - beta2[j]) / b1
        elif b1 < -_BETA_EPS:
            l = (tau_max[j] - beta2[j]) / b1
            h = (tau_min[j] - beta2[j]) / b1
        else:
            continue
        if l > lo:
            lo = l
        if h < hi:
            hi = h
    return float(lo), float(hi)


def _bounds_vec(beta1, beta2, tau_min, tau_max):
    """:func:`sddot_bounds` plus a flag for joints violated independently of s̈.

    ``tau_min``, ``tau_max``: sequences of floats (the generators pass lists: per joint the same
    IEEE operations as numpy's elementwise ones, without the small-array overhead of a 1 kHz loop).
    """
    b1s = beta1.tolist()
    b2s = beta2.tolist()
    lo = -math.inf
    hi = math.inf
    usual = True  # every joint constrains s̈ (|β1| > 1e-12) and the data are finite
    for b1, b2, tl, th in zip(b1s, b2s, tau_min, tau_max):
        if not abs(b1) > _BETA_EPS:
            usual = False
            break
        r1 = (tl - b2) / b1
        r2 = (th - b2) / b1
        if r1 > r2:
            r1, r2 = r2, r1
        if r1 > lo:
            lo = r1
        if r2 < hi:
            hi = r2
    if usual and math.isfinite(sum(b1s) + sum(b2s)):  # (NaN: numpy's semantics below)
        return lo, hi, False
    return _bounds_vec_np(beta1, beta2, np.asarray(tau_min, float), np.asarray(tau_max, float))


def _bounds_vec_np(beta1, beta2, tau_min, tau_max):
    """:func:`_bounds_vec` on arrays, for any data (a flat joint, NaN and inf as numpy has them)."""
    if np.abs(beta1).min() > _BETA_EPS:  # every joint constrains s̈
        r1 = (tau_min - beta2) / beta1
        r2 = (tau_max - beta2) / beta1
        return float(np.minimum(r1, r2).max()), float(np.maximum(r1, r2).min()), False
    lo, hi = sddot_bounds(beta1, beta2, tau_min, tau_max)
    flat = np.abs(beta1) <= _BETA_EPS
    stuck = bool(np.any(flat & ((beta2 > tau_max) | (beta2 < tau_min))))
    return lo, hi, stuck


def saturate(u: float, lo: float, hi: float) -> float:
    """The paper's sat(·; lo, hi) taken literally: clamp to the lower, then to the upper bound."""
    return min(max(u, lo), hi)


def max_violation(
    sdd: np.ndarray | float, beta1, beta2, tau_min, tau_max
) -> np.ndarray | float:
    """V(s̈) = largest torque-limit violation (N m, >= 0) of τ = β1 s̈ + β2."""
    x = np.asarray(sdd, float)[..., None]
    tau = beta1 * x + beta2
    v = np.maximum(tau - tau_max, tau_min - tau).max(axis=-1)
    out = np.maximum(v, 0.0)
    return float(out) if np.ndim(sdd) == 0 else out


def least_violation(u: float, beta1, beta2, tau_min, tau_max) -> float:
    """Exact 1-D minimax: u projected onto argmin V(s̈) (see the module docstring).

    The 14 lines are l⁺_j = β1_j s̈ + β2_j − τ_max_j and l⁻_j = −β1_j s̈ − β2_j + τ_min_j. V is the
    upper envelope of them and of 0; its minimum is at an intersection of a rising and a falling line
    (or V is monotone / constant, handled by the candidates ±inf → the extreme intersections).
    """
    beta1 = np.asarray(beta1, float)
    beta2 = np.asarray(beta2, float)
    slopes = np.concatenate([beta1, -beta1])
    offs = np.concatenate([beta2 - tau_max, tau_min - beta2])
    up = slopes > _BETA_EPS
    dn = slopes < -_BETA_EPS
    flat_max = float(offs[~(up | dn)].max()) if np.any(~(up | dn)) else -math.inf
    if not up.any() or not dn.any():
        # Monotone envelope: no finite minimiser in general; fall back to the plain bounds.
        lo, hi = sddot_bounds(beta1, beta2, tau_min, tau_max)
        return saturate(u, lo, hi) if lo <= hi else (hi if up.any() else lo)
    su, ou = slopes[up], offs[up]
    sd, od = slopes[dn], offs[dn]
    # intersections x = (od - ou) / (su - sd) for every rising/falling pair
    xs = ((od[None, :] - ou[:, None]) / (su[:, None] - sd[None, :])).ravel()
    vals = np.maximum((slopes[None, :] * xs[:, None] + offs[None, :]).max(axis=1), flat_max)
    vals = np.maximum(vals, 0.0)
    vmin = vals.min()
    tol = 1e-12 * max(1.0, abs(vmin))
    if vmin <= 0.0:
        # Feasible: argmin V is exactly [s̈_min, s̈_max].
        lo, hi = sddot_bounds(beta1, beta2, tau_min, tau_max)
        return saturate(u, lo, hi)
    tied = xs[vals <= vmin + tol]
    return saturate(u, float(tied.min()), float(tied.max()))


# ----------------------------------------------------------------------------------------------
# Weighting function w(s) of eq. (33)
# ----------------------------------------------------------------------------------------------


def region_weighting(regions: Sequence[tuple[float, float]], w_low: float, w_high: float
                     ) -> Callable[[np.ndarray], np.ndarray]:
    """Vectorised w(s) = w_high inside any critical region [lo, hi], w_low elsewhere (eq. 33)."""
    regs = np.asarray([(float(a), float(b)) for a, b in regions], float).reshape(-1, 2)

    def w(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, float)
        inside = np.zeros(s.shape, bool)
        for a, b in regs:
            inside |= (s >= a) & (s <= b)
        return np.where(inside, w_high, w_low)

    return w


# ----------------------------------------------------------------------------------------------
# Generators
# ----------------------------------------------------------------------------------------------


class ReferenceGenerator:
    """Common interface; use :func:`make_generator` (or the subclasses) to build one.

    Per step the generator sets ``lo``, ``hi`` (online bounds (6)), ``inverted``, ``gamma``,
    ``gamma_hat``, ``u`` and, for OPVC, ``x_opt`` and ``qp_status``; every inversion is appended to
    ``inversions`` as ``(t, s)``.

    ``law``: the :class:`~opvc_runtime.control.controller.ControlLaw` in force (default computed torque
    (18) on ``robot``); the bounds (6) and the OPVC prediction (34) follow from it (module
    docstring). ``fb`` below is that law's feedback input (Δv for (18), a torque for (37)).
    """

    method = "base"

    def __init__(self, robot, joint_path, profile, params: PvcParams | Mapping[str, Any] | None = None,
                 tau_min: np.ndarray | None = None, tau_max: np.ndarray | None = None, *,
                 law: ControlLaw | None = None) -> None:
        self.params = validate_params(self.method, params)
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()  # own data: never disturbs the controller's
        # β1, β2 from the law's own pinocchio data (computed torque: the same two RNEA calls)
        self.law = ComputedTorque(robot) if law is None else law
        self._law_ct = isinstance(self.law, ComputedTorque)
        self.tau_max = np.asarray(robot.limits.tau_max if tau_max is None else tau_max, float).copy()
        self.tau_min = np.asarray(-self.tau_max if tau_min is None else tau_min, float).copy()
        # Limits used for the online bounds (6): shrunk by a relative 1e-9 (~5e-8 N m) so that an
        # s̈ exactly on a bound never produces a torque a rounding error beyond the limit (which
        # the plant would clip and count as a saturated step).
        mid = 0.5 * (self.tau_max + self.tau_min)
        half = 0.5 * (self.tau_max - self.tau_min) * (1.0 - _TAU_MARGIN)
        self.tau_lo_b = mid - half
        self.tau_hi_b = mid + half
        self._tau_b = (self.tau_lo_b.tolist(), self.tau_hi_b.tolist())  # for _bounds_vec
        self._tau_max_col, self._tau_min_col = self.tau_max[:, None], self.tau_min[:, None]
        self.fpath = joint_path  # JointPath.eval(float): the scalar fast path
        self.profile = profile
        self.fprof = profile  # ToppProfile.state(float) / .horizon_data: the fast lookups
        self.alpha = self.params.alpha
        self.half_alpha = 0.5 * self.alpha
        self.s_guard = 1.0 - 1.0 / self.alpha
        self.terminal_stop = self.params.terminal_stop
        self.policy = self.params.inversion_policy
        self.least = self.policy == "least_violation"
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        self.gamma = 1.0
        self.gamma_hat = math.nan
        self.inversions: list[tuple[float, float]] = []
        self.lo = -math.inf
        self.hi = math.inf
        self.inverted = False
        self.u = 0.0
        self.x_opt = math.nan
        self.qp_status = ""
        self.beta1 = np.zeros(self.model.nv)
        self.beta2 = np.zeros(self.model.nv)
        self.q_m = None   # the measured (q, q̇) of the current step (set by step())
        self.dq_m = None

    def result_extra(self) -> dict[str, Any]:
        """Method-specific keys for the run's results (``SimResult.extra``)."""
        return {}

    def path(self, s: float):
        """f(s), f'(s), f''(s)."""
        return self.fpath.eval(s)

    # -- pieces -----------------------------------------------------------------------------
    def bounds(self, q, dq, fb, f1, f2, sd):
        """β1, β2 of the law in force (:meth:`ControlLaw.beta`) and s̈_min, s̈_max at the
        measured state; sets ``lo``, ``hi``, ``inverted``."""
        beta1, beta2 = self.law.beta(q, dq, f1, f2, sd, fb)
        lo, hi, stuck = _bounds_vec(beta1, beta2, *self._tau_b)
        self.beta1 = beta1
        self.beta2 = beta2
        self.lo = lo
        self.hi = hi
        self.inverted = lo > hi or stuck
        return lo, hi

    def end_rule(self, u: float, s: float, sd: float) -> float:
        """u of (13)/(14) after the end-of-path rule of every method (module docstring): within
        1/α of the end (s > 1 − 1/α, ṡ > 0) u_stop = −ṡ²/(2(1 − s)) itself (``terminal_stop``)
        or u raised to at least u_stop (the guard); the saturation comes after."""
        if s > self.s_guard and sd > 0.0:
            u_stop = -sd * sd / (2.0 * (1.0 - s))
            if self.terminal_stop or u < u_stop:
                return u_stop
        return u

    def sat(self, u: float) -> float:
        if self.least and self.inverted:
            return least_violation(u, self.beta1, self.beta2, self.tau_lo_b, self.tau_hi_b)
        return min(max(u, self.lo), self.hi)

    def update_gamma(self, t, s, sd, sd_r, sdd_r, dv) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, t: float, s: float, sd: float, q, dq, fb, f1, f2) -> float:
        """s̈ for the current path state (s, ṡ), measured (q, q̇) and the law's feedback input
        ``fb`` (Δv for (18)); f', f'' at s."""
        self.q_m, self.dq_m = q, dq
        sd_r, sdd_r = self.fprof.state(s)
        self.update_gamma(t, s, sd, sd_r, sdd_r, fb)
        g2 = self.gamma * self.gamma
        u = self.end_rule(g2 * sdd_r + self.half_alpha * (g2 * sd_r * sd_r - sd * sd), s, sd)
        self.u = u
        self.bounds(q, dq, fb, f1, f2, sd)
        if self.inverted:
            self.inversions.append((t, s))
        return self.sat(u)


class PVC(ReferenceGenerator):
    """Path-velocity control, eqs. (12)-(13) (γ ≡ 1)."""

    method = "pvc"

    def update_gamma(self, t, s, sd, sd_r, sdd_r, dv) -> None:
        pass


class AdaptivePVC(ReferenceGenerator):
    """PVC with adaptive scaling, eq. (14) and the adaptive law (17) (see module docstring)."""

    method = "adaptive"

    def __init__(self, *args, dt: float = 1e-3, **kw) -> None:
        self.dt = dt
        super().__init__(*args, **kw)
        self.k_gamma = self.params.k_gamma
        self.sdot_r_min = self.params.sdot_r_min
        self.gamma_min = self.params.gamma_min

    def update_gamma(self, t, s, sd, sd_r, sdd_r, dv) -> None:
        # One implicit-Euler step of (17) with the current measurement; the result is the γ used
        # in (14) at this step (same update-then-use order as the OPVC filter).
        if sd_r < self.sdot_r_min:
            self.gamma_hat = math.nan
            return
        ghat = sd / sd_r
        self.gamma_hat = ghat
        g = self.gamma
        if g * sd_r >= sd and self.k_gamma > 0.0:
            kd = self.dt * self.k_gamma * ghat
            g = (g + kd * sd) / (1.0 + kd * sd_r)
            self.gamma = min(max(g, self.gamma_min), 1.0)


class OPVC(ReferenceGenerator):
    """Optimization-based PVC, QP (33)-(36) solved by the generated C library every step."""

    method = "opvc"

    def __init__(self, robot, joint_path, profile, params=None, tau_min=None, tau_max=None, *,
                 solver=None, weighting: Callable[[np.ndarray], np.ndarray] | None = None,
                 critical_regions: Sequence[tuple[float, float]] | None = None,
                 dt: float = 1e-3, law: ControlLaw | None = None) -> None:
        self.dt = dt
        super().__init__(robot, joint_path, profile, params, tau_min, tau_max, law=law)
        p = self.params
        self.N = p.N
        self.delta_s = p.delta_s
        self.k_gamma = p.k_gamma
        self.gamma_min = p.gamma_min
        if weighting is None:
            if critical_regions is None:
                raise ScenarioError(
                    "OPVC needs the weighting w(s) of eq. (33): pass weighting=... or "
                    "critical_regions=[(s0, s1), ...] (an empty list means w = w_low everywhere)"
                )
            weighting = region_weighting(critical_regions, p.w_low, p.w_high)
        self.weighting = weighting
        if solver is None:
            from opvc_runtime.backend.qp_solver import OpvcSolver

            solver = OpvcSolver(self.N, n=robot.model.nv)  # rows as wide as the robot
        self.solver = solver
        self._ks = np.arange(self.N) * (self.delta_s / (self.N - 1))
        self.x_prev = 1.0

    def reset(self) -> None:
        super().reset()
        self.x_prev = 1.0
        self.gamma_hat = 1.0

    @property
    def horizon_offsets(self) -> np.ndarray:
        """(N,) the offsets k Δs/(N−1), k = 0..N−1, of the horizon points s_k from s (34)."""
        return self._ks

    def horizon(self, s: float) -> np.ndarray:
        """s_k = min(s + k Δs/(N−1), 1)."""
        return np.minimum(s + self._ks, 1.0)

    def qp_data(self, s: float, fb: np.ndarray, q=None, dq=None):
        """a (N,7), c (N,7), w (N,) of the QP (33)-(35) at the horizon from s, for the law's
        feedback input ``fb`` at the measured (q, q̇) (default: those of the current step):
        c_k = Ĝ(s_k) + B̂(s_k) dv_k + τ_c with (dv_k, τ_c) = ``law.opvc_terms(q, q̇, fb)``."""
        sk = self.horizon(s)
        if self._law_ct:  # (18): dv_k = Δv, τ_c = 0 (the paper's c_k, no addition of zeros)
            a, c = self.fprof.horizon_data(sk, fb)
        else:
            dv_k, tau_c = self.law.opvc_terms(self.q_m if q is None else q,
                                              self.dq_m if dq is None else dq, fb)
            # (37): dv_k = 0, so c_k = Ĝ without B̂ · 0 (horizon_data's Δv = 0 path)
            a, c = self.fprof.horizon_data(sk, dv_k if dv_k.any() else None)
            c = c + tau_c
        w = np.asarray(self.weighting(sk), float)
        return a, c, w

    def solve_qp(self, s, dv):
        """(x, status) of the QP (33)-(36) at s (the generated solver)."""
        a, c, w = self.qp_data(s, dv)
        return self.solver.solve(a, c, w, self.x_prev, self.tau_min, self.tau_max)

    def update_gamma(self, t, s, sd, sd_r, sdd_r, dv) -> None:
        x, status = self.solve_qp(s, dv)
        if type(x) is not float:  # (the generated solvers return a float)
            x = float(np.asarray(x).reshape(-1)[0]) if np.ndim(x) else float(x)
        self.qp_status = status
        if math.isfinite(x):
            x = min(max(x, 0.0), 1.0)
        else:
            x = self.x_prev
        self.x_opt = x
        self.x_prev = x
        ghat = math.sqrt(x)
        self.gamma_hat = ghat
        step = self.k_gamma * sd * self.dt
        if step > 1.0:
            step = 1.0
        g = self.gamma + step * (ghat - self.gamma)
        self.gamma = min(max(g, self.gamma_min), 1.0)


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
    over the look-ahead only), B_M = b_lim,M, for j = M−1..0::

        D_j = max(0, −s̈_min(s_j, ṡ² = B_{j+1}))  (0 if the rows' s̈ interval is empty)
        B'_j = B_{j+1} + 2 κ_b D_j (s_{j+1} − s_j)
        D_j := min(D_j, D(s_j, B'_j)) if that interval is not empty; B'_j again  (corrector)
        B_j = min(b_lim,j, B'_j)

    The corrector evaluates the deceleration capability at the faster end of the interval too:
    it shrinks with ṡ², and without it (explicit step, κ_b = 0.7) ``cylinder_experiment``'s
    final braking was judged feasible from too high a speed (13 inversions at s > 0.994, e_max
    34 mm, one seed did not finish); with it κ_b = 0.85. M = 45 (spacing 0.0067 at L = 0.3): with
    M = 30 the same final braking under (37) on a plant with armature was still judged feasible
    from too high a speed (15 inversions, stall at s = 0.996) (README, Robust OPVC).

    B_0 := B'_0 (the largest ṡ² at s from which every grid point can still be reached at or below
    its feasible speed), x_b = B_0 / ṡ_r²(s) after the min with b_lim,0 (∞ where ṡ_r(s) ≈ 0).
    A fixed loop of M steps, vectorised over the joints: no data-dependent control flow but the
    empty-interval select.

    Online weighting (``weighting = "online"``): w_k = w_high if X_j < 1 on a grid point j in
    [k'−1, k'+2], k' the grid index of s_k (the estimated model makes the unscaled nominal
    profile infeasible there), else w_low; during the first 3 T_θ the flagged run that starts
    within 2 grid steps of s is masked (the departure from rest, where joints rest on their
    limits, is not weighted — as the offline rule does). ``"regions"``: the offline critical
    regions; ``"uniform"``: w_low.

    State variables (reset to 0 unless said): S_dτ, S_ττ, θ, r̂, σ̂² (``var_r``), m (``margin``),
    and the step's d, τ̂_ff, β2⁰ (``d``, ``tau_ff``, ``beta2_0``) (7 each); ``sdd_prev`` (s̈_{i−1}); ``n`` (steps since reset); ``start_end`` (end of the masked
    departure run, None until set); ``x_prev`` (1), γ (1); ``x_b``, ``B0`` (∞).
    """

    method = "opvc_robust"

    def __init__(self, robot, joint_path, profile, params=None, tau_min=None, tau_max=None, *,
                 solver=None, weighting=None, critical_regions=None, dt: float = 1e-3,
                 law: ControlLaw | None = None) -> None:
        p = validate_params(self.method, params)
        if weighting is None and critical_regions is None:
            if p.weighting == "regions":
                raise ScenarioError('opvc_robust weighting = "regions" needs the offline weighting w(s): '
                                    'pass weighting=... or critical_regions=[...]')
            critical_regions = []
        if solver is None:
            from opvc_runtime.backend.qp_rows_solver import OpvcRowsSolver

            solver = OpvcRowsSolver(p.N, n=robot.model.nv)
        super().__init__(robot, joint_path, profile, p, tau_min, tau_max, solver=solver,
                         weighting=weighting, critical_regions=critical_regions, dt=dt, law=law)
        self.lam = math.exp(-dt / p.theta_time) if p.theta_time > 0 else 0.0
        self.reg2 = p.theta_reg ** 2
        self.lam_r = math.exp(-dt / p.residual_time) if p.residual_time > 0 else None
        self._kf = np.arange(p.brake_N + 1) * (p.brake_horizon / p.brake_N)  # grid offsets s_j − s
        self._step = p.brake_horizon / p.brake_N
        # grid index k' of each horizon point, and the window [k'−1, k'+2] of the online w
        kk = np.rint(self._ks / self._step).astype(int)
        self._wlo = np.maximum(kk - 1, 0)
        self._whi = np.minimum(kk + 2, p.brake_N) + 1
        j = np.arange(p.brake_N + 1)
        self._wmask = (j >= self._wlo[:, None]) & (j < self._whi[:, None])  # (N, M+1) windows
        self.warmup_steps = 3.0 * p.theta_time / dt

    @property
    def brake_offsets(self) -> np.ndarray:
        """(M+1,) the offsets j L/M of the braking look-ahead's grid s_j from s (class docstring)."""
        return self._kf

    @property
    def brake_step(self) -> float:
        """L/M, the spacing of the braking look-ahead's grid."""
        return self._step

    @property
    def window_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), (N,) each: the online w of horizon point k looks at the grid points
        lo[k] <= j < hi[k], the window [k'−1, k'+2] around its grid index k' (class docstring)."""
        return self._wlo, self._whi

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
        self._gtab_of = None  # the profile whose tables _gtab holds
        self._btab_of = None  # the profile whose tables _btab holds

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
        th = self.S_dt / (self.S_tt + (1.0 - lam) * self.reg2 + 1e-300)
        self.theta = np.minimum(np.maximum(th, p.theta_min), p.theta_max)
        dr = d - self.theta * tff  # (one array for r̂ and e: the same operations)
        if self.lam_r is not None:
            self.r_hat = self.lam_r * self.r_hat + (1.0 - self.lam_r) * dr
        e = dr - self.r_hat
        if p.huber > 0 and self.n > 200:
            lim = p.huber * np.sqrt(self.var_r) + 1e-6
            e = np.minimum(np.maximum(e, -lim), lim)
        self.var_r = lam * self.var_r + (1.0 - lam) * e * e
        self.margin = p.margin_sigma * np.sqrt(self.var_r)

    def row_bounds(self, c, joint_major: bool = False):
        """Per-row (lb, ub) of the corrected rows with constant part ``c`` (…, 7), or (7, …) when
        ``joint_major``: the limits shrunk by the noise margin m, at most ``margin_headroom`` of
        the headroom at x = 0."""
        beta = self.params.margin_headroom
        if joint_major:
            m, tmax, tmin = self.margin[:, None], self._tau_max_col, self._tau_min_col
        else:
            m, tmax, tmin = self.margin, self.tau_max, self.tau_min
        ub = tmax - np.minimum(m, beta * np.maximum(tmax - c, 0.0))
        lb = tmin + np.minimum(m, beta * np.maximum(c - tmin, 0.0))
        return lb, ub

    # -- step 4: the QP data --------------------------------------------------------------------
    def braking_bound(self, s: float) -> float:
        """x_b of the braking look-ahead (class docstring); sets ``X_grid`` and ``B0``.

        :meth:`braking_bound_reference` bit for bit, on a uniform profile grid with s in it (the
        run's case; else that form runs): the clamp of s_j to the profile is the identity there,
        the table interval i gives the profile interval k = i // 2 (⌊2x⌋ // 2 = ⌊x⌋, 2x exact),
        so one gather of a per-interval table [Γ1, Γ2, Ĝ, their slopes, a_k, 2a_k, b_k, s_k]
        replaces five; the rows are held joint-major, (7, M+1), so that the minima and maxima
        over the joints are reductions over the outer axis (order-free: the same values)."""
        fp = self.fprof
        tb = fp.tables
        if not (tb.uniform and s >= tb.s0 and tb.s1 >= 1.0):
            return self.braking_bound_reference(s)
        if self._btab_of is not fp:
            self._btab = self._braking_table(fp)
            self._btab_of = fp
        sk = np.minimum(s + self._kf, 1.0)
        g1 = (1.0 + self.theta)[:, None]
        x2 = 2.0 * ((sk - tb.s0) * tb.inv_h)  # ToppProfile.locate, uniform grid
        i = x2.astype(np.intp)
        np.minimum(i, self._btab.shape[2] - 1, out=i)
        w = x2 - i
        T = self._btab[:, :, i]                                  # (10, 7, M+1)
        G = T[0:3] + w * T[3:6]                                  # Γ1, Γ2, Ĝ
        b = T[8, 0] + T[7, 0] * (sk - T[9, 0])                   # ṡ_r² = b_k + 2a_k (s − s_k)
        np.maximum(b, 0.0, out=b)
        PQ = g1 * G[:2]
        A = g1 * (G[0] * T[6, 0] + G[1] * b)                    # (7, M+1) rows at x: A x + C
        C = g1 * G[2] + self.r_hat[:, None]
        lb, ub = self.row_bounds(C, joint_major=True)
        uC, lC = ub - C, lb - C
        X = _x_max(A, uC, lC, axis=0)
        self.X_grid = X
        blim = X * b
        P, Q = PQ[0], PQ[1]
        if not np.abs(P).min() > _BETA_EPS:  # a joint that does not constrain s̈ (or NaN)
            return self.braking_bound_reference(s)
        ds2 = 2.0 * self.params.brake_kappa * (sk[1:] - sk[:-1])
        l1, l2, cq = lC / P, uC / P, Q / P
        if not math.isfinite(blim.sum() + ds2.sum() + (l1 + l2 + cq).sum()):
            return self.braking_bound_reference(s)  # non-finite data: numpy's NaN/inf semantics
        B, Bn = _brake_backward(blim, np.minimum(l1, l2).T, np.maximum(l1, l2).T, cq.T, ds2)
        self.B0 = Bn
        b0 = b[0]
        return B / b0 if b0 > 1e-9 else math.inf

    @staticmethod
    def _braking_table(fp) -> np.ndarray:
        """Per table interval i of ``fp``: Γ1, Γ2, Ĝ, their slopes, a_k, 2a_k, b_k, s_k (k = i // 2;
        the scalars repeated per joint), joint-major (10, n, 2K), for :meth:`braking_bound`."""
        tb = fp.tables
        k = np.arange(tb.dG.shape[0]) // 2
        one = np.ones(tb.dG.shape[1])
        tab = np.stack([tb.Gamma1[:-1], tb.Gamma2[:-1], tb.G[:-1], tb.dGamma1, tb.dGamma2,
                        tb.dG, fp.a[k][:, None] * one, (2 * fp.a[k])[:, None] * one,
                        fp.b[k][:, None] * one, fp.s[k][:, None] * one])
        return np.ascontiguousarray(tab.transpose(0, 2, 1))

    def braking_bound_reference(self, s: float) -> float:
        """:meth:`braking_bound` in its reference form (any profile grid, any data)."""
        fp = self.fprof
        sk = np.minimum(s + self._kf, 1.0)
        g1 = 1.0 + self.theta
        # one table location for the whole grid; the same expressions as ToppProfile.s_dot_sq,
        # scalable_torque, gravity, gamma1, gamma2 (same bits, one locate instead of five)
        ss, k, i, w = fp.locate(sk)
        if self._gtab_of is not fp:  # per profile: Γ1, Γ2, Ĝ and their slopes, one gather per step
            tb = fp.tables
            self._gtab = np.stack([tb.Gamma1[:-1], tb.dGamma1, tb.Gamma2[:-1], tb.dGamma2,
                                   tb.G[:-1], tb.dG], axis=1)
            self._gtab_of = fp
        T = self._gtab[i]
        ak = fp.a[k]
        b = np.maximum(fp.b[k] + 2 * ak * (ss - fp.s[k]), 0.0)
        # Γ1, Γ2, Ĝ at the grid: table + w · slope (ToppProfile._lerp), the three in one operation
        G = T[:, 0::2] + w[:, None, None] * T[:, 1::2]
        G1, G2 = G[:, 0], G[:, 1]
        A = g1 * (G1 * ak[:, None] + G2 * b[:, None])          # (M+1, 7) rows at x: A x + C
        C = g1 * G[:, 2] + self.r_hat
        lb, ub = self.row_bounds(C)
        uC, lC = ub - C, lb - C
        X = _x_max(A, uC, lC, axis=1)
        self.X_grid = X
        blim = X * b
        # rows in s̈ at ṡ² = B: lb <= P s̈ + C + Q B <= ub
        PQ = g1 * G[:, :2]
        P, Q = PQ[:, 0], PQ[:, 1]
        ok = np.abs(P) > _BETA_EPS
        ds2 = 2.0 * self.params.brake_kappa * (sk[1:] - sk[:-1])
        if ok.all():  # the usual case: every joint constrains s̈ on every row
            l1, l2, cq = lC / P, uC / P, Q / P
            fin = math.isfinite(blim.sum() + ds2.sum() + (l1 + l2 + cq).sum())
        else:
            Ps = np.where(ok, P, 1.0)
            l1 = np.where(ok, lC / Ps, -np.inf)
            l2 = np.where(ok, uC / Ps, np.inf)
            cq = np.where(ok, Q / Ps, 0.0)
            with np.errstate(invalid="ignore"):  # (−inf + inf of the unconstrained joints: masked)
                fin = (math.isfinite(blim.sum() + ds2.sum() + np.where(ok, l1 + l2 + cq, 0.0).sum())
                       and ok.any(axis=1).all())
        if fin:
            B, Bn = _brake_backward(blim, np.minimum(l1, l2), np.maximum(l1, l2), cq, ds2)
        else:  # non-finite data or a row with no constraining joint: numpy's NaN/inf semantics
            B, Bn = _brake_backward_np(blim, l1, l2, cq, ds2)
        self.B0 = Bn
        b0 = b[0]
        return B / b0 if b0 > 1e-9 else math.inf

    def online_weights(self, s: float) -> np.ndarray:
        """w_k of the online rule (class docstring) from ``X_grid``."""
        p = self.params
        crit = self.X_grid < 1.0 - 1e-9
        if self.start_end is None or (self.n <= self.warmup_steps
                                      and s < max(self.start_end, 0.0) + 2 * self._step):
            end = -1
            if crit[:3].any():  # a flagged run starting within 2 grid steps: up to its first gap
                i0 = int(np.argmax(crit))
                gap = np.flatnonzero(~crit[i0:])
                end = i0 + (int(gap[0]) - 1 if gap.size else crit.size - 1 - i0)
            self.start_end = s + self._kf[min(end + 1, crit.size - 1)] if end >= 0 else -1.0
        if self.start_end > 0:
            crit = crit & ((s + self._kf) >= self.start_end)
        flagged = (self._wmask & crit).any(axis=1)  # a flagged grid point in k's window
        return np.where(flagged, p.w_high, p.w_low)

    def qp_data(self, s: float, fb: np.ndarray, q=None, dq=None):
        """a', c' (N, 7), w (N,), lb, ub (N, 7) and x_b of the robust QP at s."""
        p = self.params
        if p.prediction == "theta":
            sk = self.horizon(s)
            a, c = self.fprof.horizon_data(sk)  # the nominal tables, Δv = 0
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

    def solve_qp(self, s, dv):
        a, c, w, lb, ub, x_b = self.qp_data(s, dv)
        return self.solver.solve(a, c, w, self.x_prev, lb, ub, x_b)

    # -- the step ---------------------------------------------------------------------------------
    def step(self, t: float, s: float, sd: float, q, dq, fb, f1, f2) -> float:
        p = self.params
        self.q_m, self.dq_m = q, dq
        self.n += 1
        sd_r, sdd_r = self.fprof.state(s)
        self.bounds(q, dq, fb, f1, f2, sd)           # 1. raw bounds (6): the paper's inversions
        if self.inverted:
            self.inversions.append((t, s))
        self.estimate(q, dq, f2, sd)                 # 2.
        if p.denoised_bounds and self.n > self.warmup_steps:   # 3.
            g1 = 1.0 + self.theta
            b1 = g1 * self.beta1
            b2 = g1 * self.beta2_0 + self.r_hat
            lo, hi, stuck = _bounds_vec(b1, b2, *self._tau_b)
            self.beta1, self.beta2, self.lo, self.hi = b1, b2, lo, hi
            self.inverted = lo > hi or stuck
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


def _x_max(A, uC, lC, axis: int) -> np.ndarray:
    """X of the braking look-ahead: per grid point the largest x in [0, 1] its rows A x + C allow,
    each row by its upper (A > 0: (ub − C)/A) or lower (A < 0: (lb − C)/A) limit, ∞ where A ≈ 0;
    ``axis``: the joints' axis."""
    xu = np.full(A.shape, np.inf)
    np.divide(uC, A, out=xu, where=A > _BETA_EPS)
    np.divide(lC, A, out=xu, where=A < -_BETA_EPS)
    return np.minimum(np.maximum(xu.min(axis=axis), 0.0), 1.0)


# ----------------------------------------------------------------------------------------------
# The backward recursion of OPVCRobust's braking look-ahead (class docstring)
# ----------------------------------------------------------------------------------------------


def _brake_backward_np(blim, l1, l2, cq, ds2, trace: list | None = None):
    """(B_0 after the min with b_lim,0, B'_0) of the recursion, on the (M+1, 7) row arrays: the
    reference form, for any data (NaN and inf propagate as numpy's min/max do). ``trace``: a list
    that receives B_j for j = M−1, ..., 0 (tests/test_brake_backward.py)."""
    B = blim[-1]
    Bn = B

    def decel(j, Bq):  # −s̈_min of the rows at (s_j, ṡ² = Bq), 0 if their interval is empty
        r1 = l1[j] - cq[j] * Bq
        r2 = l2[j] - cq[j] * Bq
        smin = np.minimum(r1, r2).max()
        smax = np.maximum(r1, r2).min()
        return -smin if (smin <= smax and smin < 0.0) else 0.0

    for j in range(blim.size - 2, -1, -1):
        D = decel(j, B)
        Bn = B + ds2[j] * D
        # the capability at the faster end of the interval too (it shrinks with ṡ²): one
        # corrector step with the smaller of the two (an empty interval there means Bn is
        # above the MVC at s_j, which b_lim,j already caps)
        D2 = decel(j, Bn)
        if D2 > 0.0:
            D = min(D, D2)
        Bn = B + ds2[j] * D
        B = min(blim[j], Bn)
        if trace is not None:
            trace.append(B)
    return B, Bn


def _brake_backward(blim, lmin, lmax, cq, ds2):
    """:func:`_brake_backward_np`, bit for bit, for finite data with a constraining joint in every
    row (``lmin``, ``lmax`` = min, max of its l1, l2: min(l1 − cB, l2 − cB) = min(l1, l2) − cB
    exactly, rounding being monotone; an unconstrained joint's −inf / +inf never wins).

    Speculation: with B_{j+1} = b_lim,j+1 (the MVC caps the recursion there: 98 % of the grid
    points on the cylinder, 92 % on brake1) step j does not depend on the rest, so all such steps
    are computed at once in numpy, elementwise the very operations of ``decel``. The backward walk
    then takes them wherever B_{j+1} really was b_lim,j+1, and steps through the others in Python
    floats (~10× faster than numpy on 7-element rows)."""
    Bs = blim[1:]
    # joint-major (7, M): the min / max over the joints reduce the outer axis (fast when the
    # caller's rows are transposed views of joint-major arrays, as braking_bound's are)
    lm, lM, cc = lmin[:-1].T, lmax[:-1].T, cq[:-1].T

    def decel_all(Bq):
        cb = cc * Bq
        smin = (lm - cb).max(axis=0)
        smax = (lM - cb).min(axis=0)
        return np.where((smin <= smax) & (smin < 0.0), -smin, 0.0)

    D = decel_all(Bs)
    D2 = decel_all(Bs + ds2 * D)
    D = np.where(D2 > 0.0, np.minimum(D, D2), D)
    Bn_capped = Bs + ds2 * D
    unc = np.flatnonzero(Bn_capped < blim[:-1])  # steps whose B = min(b_lim, Bn) is Bn
    if unc.size == 0:  # capped all the way down
        return blim[0], Bn_capped[0]

    def decel(row, Bq):  # decel of _brake_backward_np at one row, in Python floats
        smin = -math.inf
        smax = math.inf
        for a, h, c in row:
            cb = c * Bq
            r = a - cb
            if r > smin:
                smin = r
            r = h - cb
            if r < smax:
                smax = r
        return -smin if (smin <= smax and smin < 0.0) else 0.0

    # A speculated step is exact wherever the step above it ended capped; the highest uncapped
    # one (only capped ones above it) starts the walk. From a capped state the walk jumps to
    # the next speculated-uncapped step (the ones between end capped, as speculated).
    bl = blim.tolist()
    Bn_capped = Bn_capped.tolist()
    unc = unc.tolist()
    j = unc.pop()
    B = Bn = Bn_capped[j]
    while j > 0:
        j -= 1
        row = list(zip(lmin[j].tolist(), lmax[j].tolist(), cq[j].tolist()))
        d = ds2[j]
        D = decel(row, B)
        D2 = decel(row, B + d * D)
        if D2 > 0.0:
            D = min(D, D2)
        Bn = B + d * D
        if not Bn < bl[j]:  # B = min(b_lim,j, Bn) as the builtin picks it: capped
            while unc and unc[-1] >= j:  # (speculated for a state that did not occur)
                unc.pop()
            if not unc:
                return (bl[0], Bn_capped[0]) if j > 0 else (bl[0], Bn)
            j = unc.pop()
            Bn = Bn_capped[j]
        B = Bn
    return B, Bn


_CLASSES = {"pvc": PVC, "adaptive": AdaptivePVC, "opvc": OPVC, "opvc_robust": OPVCRobust}


def make_generator(method: str, robot, joint_path, profile,
                   params: PvcParams | Mapping[str, Any] | None = None,
                   tau_min=None, tau_max=None, **kw) -> ReferenceGenerator:
    """Build the generator of ``method`` (``pvc``, ``adaptive``, ``opvc`` or ``opvc_robust``);
    validates ``params``."""
    params = validate_params(method, params)
    cls = _CLASSES[method]
    if method == "pvc":
        kw.pop("solver", None)
        kw.pop("weighting", None)
        kw.pop("critical_regions", None)
        kw.pop("dt", None)
    elif method == "adaptive":
        kw.pop("solver", None)
        kw.pop("weighting", None)
        kw.pop("critical_regions", None)
    return cls(robot, joint_path, profile, params, tau_min, tau_max, **kw)
