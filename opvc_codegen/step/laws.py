"""The control laws (18) (computed torque) and (37) (the experiment's law) on CasADi symbols."""

from __future__ import annotations

import casadi as ca

from ..casadi_dynamics import SymbolicDynamics


# --------------------------------------------------------------------------- the control laws


class Law:
    """The two laws on CasADi symbols, mirroring runtime/control/controller.py operation for operation."""

    def __init__(self, d: SymbolicDynamics, law: str):
        self.d = d
        self.law = law

    def rnea(self, q, dq, a, J):
        # pinocchio's rnea adds armature·a (Model.armature of the nominal model, J = 0 normally)
        return self.d.rnea(q, dq, a) + J * a

    def bg(self, q, a, J):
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
            beta2 = self.rnea(q, dq, a0, J)
            beta1 = self.rnea(q, dq, a0 + f1, J) - beta2
            return beta1, beta2
        a0 = f2 * (sd * sd)
        bg0 = self.bg(q, a0, J)
        beta1 = self.bg(q, a0 + f1, J) - bg0
        beta2 = bg0 + fb
        beta2 = ca.if_else(P["fric_in_bounds"] > 0, beta2 + self.friction(P, dq), beta2)
        return beta1, beta2

    def opvc_terms(self, P, q, dq, fb):
        """(dv_k, τ_c) of the OPVC rows (34): (Δv, 0) for (18), (0, fb − Ĉ [+ F̂]) for (37)."""
        zero = ca.SX.zeros(self.d.nv)
        if self.law == "computed_torque":
            return fb, None
        J = P["armature"]
        coriolis = self.rnea(q, dq, zero, J) - self.bg(q, zero, J)
        tau_c = fb - coriolis
        tau_c = ca.if_else(P["fric_in_bounds"] > 0, tau_c + self.friction(P, dq), tau_c)
        return zero, tau_c

    def torque(self, P, q, dq, ddq_r, fb):
        J = P["armature"]
        if self.law == "computed_torque":
            return self.rnea(q, dq, ddq_r + fb, J)
        tau = self.bg(q, ddq_r, J) + fb
        return tau + self.friction(P, dq)  # F̂ is 0 when off (fric_on = 0)


