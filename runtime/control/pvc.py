"""The generators' common interface (:class:`ReferenceGenerator`), PVC (12)-(13) and PVC with
adaptive scaling (14)-(17).

The closed loop holds the path state (s, ṡ); every step it evaluates f(s), f'(s), f''(s)
(:meth:`ReferenceGenerator.path`), forms q_r = f(s), q̇_r = f' ṡ, measures the law's feedback input
and asks the generator for s̈ (:meth:`ReferenceGenerator.step`); then q̈_r = f' s̈ + f'' ṡ² goes to the
control law and (s, ṡ) is integrated with s̈ held constant over the step.

Bounds (6) for the law in force (:mod:`opvc_runtime.control.bounds`), τ = β1 s̈ + β2 with (β1, β2)
from :meth:`ControlLaw.beta <opvc_runtime.control.controller.ControlLaw.beta>` at the measured state:

* computed torque (18), fb = Δv = K_q Δq + D_q Δq̇: β1 = B̂(q) f', β2 = rnea(q, q̇, f'' ṡ² + Δv);
* the experiment's law (37), fb = K_q Δq + D_q Δq̇ (a torque): β1 = B̂(q) f',
  β2 = B̂(q) f'' ṡ² + Ĝ(q) + fb — without F̂, as in the paper (FCI does not expose it).

The limits of (6) are shrunk by a relative 1e-9 (:data:`~opvc_runtime.control.params.TAU_MARGIN`).
The kinematic bound (8) is deliberately *not* part of the saturation: including it measurably
destabilises PVC on deceleration arcs. Every inversion (s̈_min > s̈_max, eq. 11) is recorded as (t, s).

Choice of α (eq. 13; the paper does not give it). The ṡ² tracking error e = ṡ² − γ²ṡ_r² obeys
de/ds = −α e, i.e. it decays like exp(−α s): α·Δs must be well above 1 for the error left behind by
a change of γ to decay within the horizon Δs = 0.04. Measured on the cylinder (masses ×1.1, Table II
OPVC parameters, final joint path; `opvc simulate cylinder --method opvc --alpha A`): α = 5 stalls
at ṡ = 0 on a deceleration arc near s ≈ 0.06 (did_not_finish), where u = γ²(s̈_r + (α/2)ṡ_r²) < 0
at ṡ = 0; α = 20 meets 517 inversions in the final braking (s ∈ [0.9915, 0.9961]) and stalls there
(did_not_finish); α = 50, 100, 200 have no inversion and Δp_true = 2.7 %, 2.2 %, 2.1 %
(`python examples/calibrations.py`; docs, calibrations). Hence the default α = 100, a factor
two above the smallest value that worked. The same rate explains the end speed of the paper's law:
ṡ_r² falls to 0 over the last TOPP interval (Δs = 1e-3, α Δs = 0.1), so (13) alone reaches s = 1
at a small ṡ > 0 (0.005-0.055 1/s on the built-in scenarios: ``overran_end``).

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
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from opvc_codegen.errors import ParameterError

from opvc_runtime.control.bounds import least_violation, saturate, sddot_bounds
from opvc_runtime.control.controller import ComputedTorque, ControlLaw
from opvc_runtime.control.params import StepParams


class ReferenceGenerator:
    """Common interface; use :func:`opvc_runtime.control.reference.make_generator` to build one.

    Per step the generator sets ``lo``, ``hi`` (online bounds (6)), ``inverted``, ``gamma``,
    ``gamma_hat``, ``u`` and, for OPVC, ``x_opt`` and ``qp_status``; every inversion is appended to
    ``inversions`` as ``(t, s)``.

    ``step_params``: the run's :class:`~opvc_runtime.control.params.StepParams` (its ``params`` are
    ``self.params``); ``law``: the :class:`~opvc_runtime.control.controller.ControlLaw` in force
    (default computed torque (18) on ``robot``); the bounds (6) and the OPVC prediction (34) follow
    from it. ``fb`` below is that law's feedback input (Δv for (18), a torque for (37)).
    """

    method = "base"

    def __init__(self, robot, joint_path, profile, step_params: StepParams, *,
                 law: ControlLaw | None = None) -> None:
        if step_params.method != self.method:
            raise ParameterError(f"{type(self).__name__} runs method {self.method!r}, the step "
                                 f"parameters are {step_params.method!r}'s")
        sp = self.step_params = step_params
        self.params = sp.params
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()  # own data: never disturbs the controller's
        self.law = ComputedTorque(robot) if law is None else law
        self.tau_min, self.tau_max = sp.tau_min, sp.tau_max
        self.tau_lo_b, self.tau_hi_b = sp.tau_lo_b, sp.tau_hi_b
        self.joint_path = joint_path
        self.profile = profile
        self.dt = sp.dt
        self.half_alpha = sp.half_alpha
        self.s_guard = sp.s_guard
        self.terminal_stop = sp.terminal_stop
        self.least = sp.least_violation
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        start = self.step_params.start_state()
        self.gamma = start["gamma"]
        self.gamma_hat = start["gamma_hat"]
        self.x_opt = start["x_opt"]
        self.inversions: list[tuple[float, float]] = []
        self.lo = -math.inf
        self.hi = math.inf
        self.inverted = False
        self.u = 0.0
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
        return self.joint_path.eval(s)

    # -- pieces -----------------------------------------------------------------------------
    def bounds(self, q, dq, fb, f1, f2, sd):
        """β1, β2 of the law in force (:meth:`ControlLaw.beta`) and s̈_min, s̈_max at the
        measured state; sets ``lo``, ``hi``, ``inverted``."""
        self.beta1, self.beta2 = self.law.beta(q, dq, f1, f2, sd, fb)
        self.lo, self.hi, self.inverted = sddot_bounds(self.beta1, self.beta2, self.tau_lo_b, self.tau_hi_b)
        return self.lo, self.hi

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
        """sat(·) of (12), or the least violation when the bounds are inverted (11) under that policy."""
        if self.least and self.inverted:
            return least_violation(u, self.beta1, self.beta2, self.tau_lo_b, self.tau_hi_b)
        return saturate(u, self.lo, self.hi)

    def update_gamma(self, t, s, sd, sd_r, sdd_r, fb) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, t: float, s: float, sd: float, q, dq, fb, f1, f2) -> float:
        """s̈ for the current path state (s, ṡ), measured (q, q̇) and the law's feedback input
        ``fb`` (Δv for (18)); f', f'' at s."""
        self.q_m, self.dq_m = q, dq
        sd_r, sdd_r = self.profile.state(s)
        self.update_gamma(t, s, sd, sd_r, sdd_r, fb)
        g2 = self.gamma * self.gamma
        self.u = self.end_rule(g2 * sdd_r + self.half_alpha * (g2 * sd_r * sd_r - sd * sd), s, sd)  # (13)/(14)
        self.bounds(q, dq, fb, f1, f2, sd)
        if self.inverted:
            self.inversions.append((t, s))
        return self.sat(self.u)


class PVC(ReferenceGenerator):
    """Path-velocity control, eqs. (12)-(13) (γ ≡ 1)."""

    method = "pvc"

    def update_gamma(self, t, s, sd, sd_r, sdd_r, fb) -> None:
        pass


class AdaptivePVC(ReferenceGenerator):
    """PVC with adaptive scaling, eq. (14) and the adaptive law (17) (module docstring)."""

    method = "adaptive"

    def update_gamma(self, t, s, sd, sd_r, sdd_r, fb) -> None:
        # One implicit-Euler step of (17) with the current measurement; the result is the γ used
        # in (14) at this step (same update-then-use order as the OPVC filter).
        sp = self.step_params
        if sd_r < sp.sdot_r_min:
            self.gamma_hat = math.nan
            return
        ghat = sd / sd_r
        self.gamma_hat = ghat
        g = self.gamma
        if g * sd_r >= sd and sp.k_gamma > 0.0:
            kd = self.dt * sp.k_gamma * ghat
            g = (g + kd * sd) / (1.0 + kd * sd_r)
            self.gamma = min(max(g, sp.gamma_min), 1.0)
