"""OPVC, eqs. (31)-(36): the QP over the horizon, solved by the generated library every step.

Every step the QP (33)-(36) over s_k = min(s + k Δs/(N−1), 1), k = 0..N−1 is solved by the
compiled generated library (``OpvcSolver``, no Python-side QP solver in the loop) with
a_k = Γ1 s̈_r + Γ2 ṡ_r² at s_k and c_k = Ĝ(s_k) + B̂(s_k) dv_k + τ_c from the nominal tables
(:meth:`ToppProfile.horizon_data <opvc_codegen.topp.ToppProfile.horizon_data>`), with
(dv_k, τ_c) = :meth:`ControlLaw.opvc_terms <opvc_runtime.control.controller.ControlLaw.opvc_terms>`
of the law in force: (Δv, 0) for (18), the paper's c_k = Ĝ_k + B̂_k Δv; (0, K_q Δq + D_q Δq̇ − Ĉ(q, q̇))
for (37) (the measured residual of (37) against τ_ff, held constant over the horizon; see the
controller module), w_k = w(s_k) (eq. 33: w_high inside the critical regions, w_low elsewhere) and
x_prev the previous optimum (1.0 at the start). γ̂_opt = √x*, then the low-pass filter
dγ/ds = k_γ(γ̂_opt − γ) discretised with ds = ṡ dt, γ += min(k_γ ds, 1)(γ̂_opt − γ) (the step is
clamped so it never overshoots), and finally (12) with (14). If the solver does not report
``optimal`` the returned x is used when it is finite (clamped to [0, 1]), otherwise the previous
optimum is kept; the status is recorded either way.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from opvc_codegen.errors import ScenarioError

from opvc_runtime.control.controller import ControlLaw
from opvc_runtime.control.params import StepParams
from opvc_runtime.control.pvc import ReferenceGenerator


def region_weighting(regions: Sequence[tuple[float, float]], w_low: float, w_high: float
                     ) -> Callable[[np.ndarray], np.ndarray]:
    """w(s) = w_high inside any critical region [lo, hi], w_low elsewhere (eq. 33), for arrays of s."""
    regs = np.asarray([(float(a), float(b)) for a, b in regions], float).reshape(-1, 2)

    def w(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, float)
        inside = np.zeros(s.shape, bool)
        for a, b in regs:
            inside |= (s >= a) & (s <= b)
        return np.where(inside, w_high, w_low)

    return w


class OPVC(ReferenceGenerator):
    """Optimization-based PVC, QP (33)-(36) solved by the generated C library every step.

    ``weighting``: w(s) of (33) (or ``critical_regions`` to build it from); ``solver``: the QP
    solver (default the generated ``OpvcSolver`` of the horizon N, rows as wide as the robot)."""

    method = "opvc"

    def __init__(self, robot, joint_path, profile, step_params: StepParams, *, solver=None,
                 weighting: Callable[[np.ndarray], np.ndarray] | None = None,
                 critical_regions: Sequence[tuple[float, float]] | None = None,
                 law: ControlLaw | None = None) -> None:
        super().__init__(robot, joint_path, profile, step_params, law=law)
        p = self.params
        self.N = step_params.N
        self.horizon_offsets = step_params.horizon_offsets  # k Δs/(N−1), k = 0..N−1 (34)
        if weighting is None:
            if critical_regions is None:
                raise ScenarioError(
                    "OPVC needs the weighting w(s) of eq. (33): pass weighting=... or "
                    "critical_regions=[(s0, s1), ...] (an empty list means w = w_low everywhere)"
                )
            weighting = region_weighting(critical_regions, p.w_low, p.w_high)
        self.weighting = weighting
        if solver is None:
            solver = self.default_solver(robot)
        self.solver = solver

    def default_solver(self, robot):
        """The generated QP (33)-(36) of the horizon N."""
        from opvc_runtime.backend.qp_solver import OpvcSolver

        return OpvcSolver(self.N, n=robot.model.nv)

    def reset(self) -> None:
        super().reset()
        self.x_prev = self.step_params.start_state()["x_prev"]

    def horizon(self, s: float) -> np.ndarray:
        """s_k = min(s + k Δs/(N−1), 1)."""
        return np.minimum(s + self.horizon_offsets, 1.0)

    def qp_data(self, s: float, fb: np.ndarray, q=None, dq=None):
        """a (N, n), c (N, n), w (N,) of the QP (33)-(35) at the horizon from s, for the law's
        feedback input ``fb`` at the measured (q, q̇) (default: those of the current step):
        c_k = Ĝ(s_k) + B̂(s_k) dv_k + τ_c with (dv_k, τ_c) = ``law.opvc_terms(q, q̇, fb)``."""
        sk = self.horizon(s)
        dv_k, tau_c = self.law.opvc_terms(self.q_m if q is None else q, self.dq_m if dq is None else dq, fb)
        a, c = self.profile.horizon_data(sk, dv_k)
        return a, c + tau_c, np.asarray(self.weighting(sk), float)

    def solve_qp(self, s, fb):
        """(x, status) of the QP (33)-(36) at s (the generated solver)."""
        a, c, w = self.qp_data(s, fb)
        return self.solver.solve(a, c, w, self.x_prev, self.tau_min, self.tau_max)

    def update_gamma(self, t, s, sd, sd_r, sdd_r, fb) -> None:
        x, status = self.solve_qp(s, fb)
        x = float(np.asarray(x, float).reshape(-1)[0])
        self.qp_status = status
        x = min(max(x, 0.0), 1.0) if math.isfinite(x) else self.x_prev
        self.x_opt = x
        self.x_prev = x
        ghat = math.sqrt(x)
        self.gamma_hat = ghat
        sp = self.step_params
        step = min(sp.k_gamma * sd * self.dt, 1.0)
        self.gamma = min(max(self.gamma + step * (ghat - self.gamma), sp.gamma_min), 1.0)
