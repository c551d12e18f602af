"""The two control laws of the paper, behind one interface (:class:`ControlLaw`).

Computed-torque control, eq. (18) (Sec. III-A, the simulation of Sec. IV):

    τ = B̂(q)(q̈_r + Δv) + Ĉ(q, q̇) + Ĝ(q),   Δv = K_q Δq + D_q Δq̇,   Δq = q_r − q,

with K_q = ω0² I and D_q = 2ω0 I (critically damped error dynamics Δq̈ + 2ω0 Δq̇ + ω0² Δq = 0 when
the model is exact; the paper uses ω0 = 40π rad/s). The hatted terms are the *nominal* model
(:class:`opvc_codegen.model.RobotModel`, pinocchio) evaluated at the measured state (q, q̇), so the
whole expression is one recursive Newton-Euler call: τ = rnea(q, q̇, q̈_r + Δv).

The experiment's law, eq. (37) (Sec. IV-B, FCI on the real Panda):

    τ = B̂(q) q̈_r + Ĝ(q) + F̂ + K_q Δq + D_q Δq̇,
    K_q = diag(800, 800, 800, 800, 250, 150, 50),  D_q = diag(60, 60, 60, 60, 30, 25, 15),

no Coriolis term and no B̂ on the feedback. F̂ is FCI's internal friction compensation; here
F̂ = c (F_v q̇ + F_c tanh(q̇/v_s)) (sign(q̇) where v_s = 0) at the *measured* q̇, c =
``friction_compensation`` times the controller's *own* friction model
(:class:`opvc_codegen.model_error.JointFriction`; ``[controller] friction_viscous/coulomb/velocity``,
default the identified values :func:`opvc_codegen.scenario.controller_friction`), never the
plant's: like FCI, the controller knows only its model of the friction. The paper does not use F̂ in the
limits (6) because FCI does not expose it; :meth:`ControlLaw.beta` and :meth:`ControlLaw.opvc_terms`
follow it by default (``include_friction=False``) and give the exact decomposition with ``True``.

Common interface (the 1 kHz loop's order: feedback first, then s̈, then τ):

* ``fb = law.feedback(q, q̇, q_r, q̇_r)``: the measured feedback input — Δv (rad/s²) for (18), the
  feedback torque K_q Δq + D_q Δq̇ (N m) for (37);
* ``β1, β2 = law.beta(q, q̇, f', f'', ṡ, fb)``: the law written as τ = β1 s̈ + β2 (eq. 2) with
  q̈_r = f' s̈ + f'' ṡ², for the online bounds (6):
  (18) β1 = B̂(q) f', β2 = rnea(q, q̇, f'' ṡ² + Δv) = B̂(q)(f'' ṡ² + Δv) + Ĉ(q, q̇) + Ĝ(q);
  (37) β1 = B̂(q) f', β2 = B̂(q) f'' ṡ² + Ĝ(q) + K_q Δq + D_q Δq̇ [+ F̂];
* ``τ = law.torque_from_feedback(q, q̇, q̈_r, fb)``: the command (F̂ included);
* ``dv_k, τ_c = law.opvc_terms(q, q̇, fb)``: the non-scalable part of the OPVC torque prediction
  (34), c_k = Ĝ(s_k) + B̂(s_k) dv_k + τ_c (see below);
* ``law.feedback_torque(q, fb)``: the feedback torque actually in the command (B̂(q)Δv for (18));
* ``law.robot_torque(q, q̇)``: the part of the command a Panda adds itself (libfranka's torque
  command is "without gravity and friction"): Ĝ(q) + F̂ for (37), Ĝ(q) for (18) (a user of FCI
  sends τ − Ĝ). The plant's torque rate limit acts on the rest (:mod:`opvc_runtime.simulation.plant`).

OPVC prediction (34) under each law. Sec. III writes the controller near the reference as
τ ≈ τ_ff(q_r, q̇_r, q̈_r) + τ_fb with τ_ff = Γ1 s̈ + Γ2 ṡ² + Ĝ (21) and Γ2 = B̂ f'' + Ĉ(f, f'), the
offline tables a_k = Γ1 s̈_r + Γ2 ṡ_r² (``ToppProfile.scalable_torque``) being the scalable part.
(18) is exactly τ_ff(q, q̇, q̈_r) + B̂(q)Δv, hence the paper's c_k = Ĝ_k + B̂_k Δv: dv_k = Δv, τ_c = 0.
(37) is τ_ff(q, q̇, q̈_r) + r with the residual r = K_q Δq + D_q Δq̇ [+ F̂] − Ĉ(q, q̇): the law
omits the Coriolis term that a_k contains, and on the real robot the feedback torque itself carries
the Coriolis (and every other model error) the plant needs. So for (37) dv_k = 0 and
τ_c = r, i.e. c_k = Ĝ_k + K_q Δq + D_q Δq̇ − Ĉ(q, q̇): at k = 0 and on the scaled reference
(ṡ² = x ṡ_r², q = q_r) the prediction a_0 x + c_0 equals the command (37) exactly, and along the
horizon the Coriolis part scales with x like the rest of τ_ff instead of being frozen in the
measured feedback (which would count it twice, once in a_k and once in K_q Δq + D_q Δq̇).
The measured residual is held constant over the horizon, as Δv is for (18).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from opvc_codegen.defaults import N_JOINTS
from opvc_codegen.errors import InputShapeError, ScenarioError
from opvc_codegen.model import RobotModel
from opvc_codegen.model_error import JointFriction, validate_friction
from opvc_codegen.scenario import CONTROL_LAWS
from opvc_codegen.scenario import EXPERIMENT_KD as _KD
from opvc_codegen.scenario import EXPERIMENT_KQ as _KQ

#: Gains of the experiment's law (37), Sec. V of the paper (N m/rad, N m s/rad); defined once in
#: :mod:`opvc_codegen.scenario` (the ``[controller] kq``/``kd`` defaults).
EXPERIMENT_KQ = np.array(_KQ)
EXPERIMENT_KD = np.array(_KD)


def _gain_vector(name: str, value, default: np.ndarray, n: int = N_JOINTS) -> np.ndarray:
    """A diagonal gain as n finite numbers >= 0 (``None``: ``default``, which must have n
    entries: the paper's gains are the Panda's), else a one-line error."""
    if value is None:
        if default.shape != (n,):
            raise ScenarioError(f"{name}: the default gains of (37) are the Panda's "
                                f"{default.shape[0]}; give {name} ({n} numbers) for this robot")
        return default.copy()
    return validate_friction(name, value, n)


class ControlLaw:
    """Interface shared by (18) and (37); see the module docstring for the exact formulas."""

    law: str = ""

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.n = robot.nq
        self._model = robot.model
        self._data = robot.model.createData()  # own data: never shares caches with other users
        self._zero = np.zeros(self.n)

    def _check(self, name: str, value) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InputShapeError(f"{name} must be a numeric array of shape ({self.n},)") from None
        if arr.shape != (self.n,):
            raise InputShapeError(f"{name} must have shape ({self.n},), got shape {arr.shape}")
        return arr

    # The 1 kHz loop's arrays: no input checks below (torque() checks).
    def feedback(self, q, dq, q_r, dq_r) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def torque_from_feedback(self, q, dq, ddq_r, fb) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def beta(self, q, dq, f1, f2, sd, fb, include_friction=False):  # pragma: no cover - abstract
        raise NotImplementedError

    def opvc_terms(self, q, dq, fb, include_friction=False):  # pragma: no cover - abstract
        raise NotImplementedError

    def feedback_torque(self, q, fb) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def friction_compensation_torque(self, dq) -> np.ndarray:
        """F̂ at the measured velocity (0 for a law without friction compensation)."""
        return np.zeros(self.n)

    def robot_torque(self, q, dq) -> np.ndarray:
        """Ĝ(q) + F̂(q̇): the part of the command the robot adds itself (module docstring)."""
        tau = pin.computeGeneralizedGravity(self._model, self._data, q).copy()
        f = self.friction_compensation_torque(dq)
        return tau + f if f.any() else tau

    def torque(self, q, dq, q_r, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        """Return (τ, fb) at the measured (q, q̇) for the reference (q_r, q̇_r, q̈_r).

        Both are fresh arrays of shape (n,). Raises :class:`InputShapeError` for a wrong shape or
        a non-finite entry (naming which argument).
        """
        args = {"q": q, "dq": dq, "q_r": q_r, "dq_r": dq_r, "ddq_r": ddq_r}
        q, dq, q_r, dq_r, ddq_r = (self._check(k, v) for k, v in args.items())
        for name, v in zip(args, (q, dq, q_r, dq_r, ddq_r)):
            if not np.all(np.isfinite(v)):
                raise InputShapeError(f"{name} must be finite, got {v}")
        fb = self.feedback(q, dq, q_r, dq_r)
        return self.torque_from_feedback(q, dq, ddq_r, fb), np.array(fb, dtype=float)


class ComputedTorque(ControlLaw):
    """Computed-torque controller (18) with diagonal gains K_q = ω0² I, D_q = 2ω0 I."""

    law = "computed_torque"

    def __init__(self, robot: RobotModel, omega0: float = 40 * np.pi) -> None:
        if not (isinstance(omega0, (int, float)) and math.isfinite(omega0) and omega0 > 0):
            raise ScenarioError(f"omega0 must be a positive number (rad/s), got {omega0!r}")
        super().__init__(robot)
        self.omega0 = float(omega0)
        self.kp = self.omega0**2
        self.kd = 2.0 * self.omega0
        self._dv = np.empty(self.n)
        self._tmp = np.empty(self.n)
        self._a = np.empty(self.n)

    @property
    def K_q(self) -> np.ndarray:
        return self.kp * np.eye(self.n)

    @property
    def D_q(self) -> np.ndarray:
        return self.kd * np.eye(self.n)

    def torque(self, q, dq, q_r, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        """Return (τ, Δv) of eq. (18) at the measured (q, q̇) for the reference (q_r, q̇_r, q̈_r).

        Both are fresh arrays of shape (n,). Raises :class:`InputShapeError` for a wrong shape or
        a non-finite entry (naming which argument).
        """
        q = self._check("q", q)
        dq = self._check("dq", dq)
        q_r = self._check("q_r", q_r)
        dq_r = self._check("dq_r", dq_r)
        ddq_r = self._check("ddq_r", ddq_r)
        dv, tmp, a = self._dv, self._tmp, self._a
        # Δv = ω0² (q_r − q) + 2ω0 (q̇_r − q̇), in place.
        np.subtract(q_r, q, out=dv)
        np.multiply(dv, self.kp, out=dv)
        np.subtract(dq_r, dq, out=tmp)
        np.multiply(tmp, self.kd, out=tmp)
        np.add(dv, tmp, out=dv)
        np.add(ddq_r, dv, out=a)
        tau = pin.rnea(self._model, self._data, q, dq, a)
        # One finiteness test for every input: NaN/inf in q, q̇ or the reference reaches τ or Δv.
        if not (np.isfinite(tau).all() and np.isfinite(dv).all()):
            for name, v in (("q", q), ("dq", dq), ("q_r", q_r), ("dq_r", dq_r), ("ddq_r", ddq_r)):
                if not np.all(np.isfinite(v)):
                    raise InputShapeError(f"{name} must be finite, got {v}")
            raise InputShapeError(f"computed torque is not finite: tau = {tau}, dv = {dv}")
        return tau.copy(), dv.copy()

    def delta_v(self, q: np.ndarray, dq: np.ndarray, q_r: np.ndarray, dq_r: np.ndarray) -> np.ndarray:
        """Δv = K_q (q_r − q) + D_q (q̇_r − q̇), the feedback input of (18) (no input checks: the
        1 kHz loop's own arrays)."""
        return self.kp * (q_r - q) + self.kd * (dq_r - dq)

    def torque_from_dv(self, q: np.ndarray, dq: np.ndarray, ddq_r: np.ndarray,
                       dv: np.ndarray) -> np.ndarray:
        """τ of (18) for an already computed Δv (the closed loop needs Δv before it picks s̈)."""
        tau = pin.rnea(self._model, self._data, q, dq, ddq_r + dv)
        if not np.isfinite(tau).all():
            raise InputShapeError(f"computed torque is not finite: tau = {tau}, dv = {dv}")
        return tau.copy()

    # ---- ControlLaw interface (fb = Δv)
    def feedback(self, q, dq, q_r, dq_r) -> np.ndarray:
        """Δv of (18)."""
        return self.delta_v(q, dq, q_r, dq_r)

    def torque_from_feedback(self, q, dq, ddq_r, fb) -> np.ndarray:
        return self.torque_from_dv(q, dq, ddq_r, fb)

    def beta(self, q, dq, f1, f2, sd, fb, include_friction=False):
        """(β1, β2) of τ = β1 s̈ + β2: β2 = rnea(q, q̇, f''ṡ² + Δv), β1 = B̂(q) f' as
        rnea(q, q̇, f''ṡ² + Δv + f') − β2 (RNEA is affine in the acceleration; no mass matrix).
        (18) has no friction term; ``include_friction`` is accepted for the common interface."""
        a0 = f2 * (sd * sd) + fb
        beta2 = pin.rnea(self._model, self._data, q, dq, a0).copy()
        beta1 = pin.rnea(self._model, self._data, q, dq, a0 + f1) - beta2
        return beta1, beta2

    def opvc_terms(self, q, dq, fb, include_friction=False):
        """(dv_k, τ_c) = (Δv, 0): the paper's c_k = Ĝ(s_k) + B̂(s_k) Δv (34)."""
        return np.asarray(fb, dtype=float), np.zeros(self.n)

    def feedback_torque(self, q, fb) -> np.ndarray:
        """B̂(q) Δv, the feedback part of the command (18)."""
        return pin.rnea(self._model, self._data, q, self._zero, fb) - pin.rnea(
            self._model, self._data, q, self._zero, self._zero)


class ExperimentLaw(ControlLaw):
    """The experiment's controller (37): τ = B̂(q) q̈_r + Ĝ(q) + F̂ + K_q Δq + D_q Δq̇.

    Parameters
    ----------
    robot:
        The nominal model (B̂, Ĝ; Ĉ only in :meth:`opvc_terms`).
    kq, kd:
        Diagonals of K_q (N m/rad), D_q (N m s/rad); default the paper's (37) values
        :data:`EXPERIMENT_KQ`, :data:`EXPERIMENT_KD`.
    viscous_friction, coulomb_friction, coulomb_velocity:
        The controller's own friction model F_v, F_c, v_s (n numbers >= 0, or None for 0).
    friction_compensation:
        c >= 0: F̂ = c (F_v q̇ + F_c tanh(q̇/v_s)) at the measured q̇ (1: the whole model).
    """

    law = "experiment"

    def __init__(self, robot: RobotModel, kq=None, kd=None, *, viscous_friction=None,
                 coulomb_friction=None, friction_compensation: float = 1.0,
                 coulomb_velocity=None) -> None:
        c = friction_compensation
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
            raise ScenarioError(f"friction_compensation must be a number >= 0 (the scale of F̂), "
                                f"got {friction_compensation!r}")
        super().__init__(robot)
        self.kq = _gain_vector("kq", kq, EXPERIMENT_KQ, self.n)
        self.kd = _gain_vector("kd", kd, EXPERIMENT_KD, self.n)
        self.friction_compensation = float(c)
        self.friction = JointFriction.make(viscous_friction, coulomb_friction, coulomb_velocity, self.n)
        self._has_friction = self.friction.active and self.friction_compensation > 0
        # F̂'s σ(q̇) per joint, decided once (JointFriction.torque's selection, same operations)
        vs = self.friction.coulomb_velocity
        self._vs_pos = vs > 0
        self._vs_div = np.where(self._vs_pos, vs, 1.0)
        self._sigma = "tanh" if self._vs_pos.all() else ("mixed" if vs.any() else "sign")

    @property
    def K_q(self) -> np.ndarray:
        return np.diag(self.kq)

    @property
    def D_q(self) -> np.ndarray:
        return np.diag(self.kd)

    @property
    def compensates_friction(self) -> bool:
        """True when the law adds F̂ (a friction model with a compensation factor c > 0)."""
        return self._has_friction

    def feedback(self, q, dq, q_r, dq_r) -> np.ndarray:
        """The feedback torque K_q Δq + D_q Δq̇ (N m)."""
        return self.kq * (q_r - q) + self.kd * (dq_r - dq)

    def friction_compensation_torque(self, dq) -> np.ndarray:
        """F̂ = c (F_v q̇ + F_c sign(q̇)) (tanh(q̇/v_s) where v_s > 0)."""
        if not self._has_friction:
            return np.zeros(self.n)
        # c · JointFriction.torque(q̇) bit for bit, without re-deciding tanh/sign every 1 ms step
        dq = np.asarray(dq, dtype=float)
        if self._sigma == "tanh":
            sigma = np.tanh(dq / self._vs_div)
        elif self._sigma == "mixed":
            sigma = np.where(self._vs_pos, np.tanh(dq / self._vs_div), np.sign(dq))
        else:
            sigma = np.sign(dq)
        fr = self.friction
        return self.friction_compensation * (fr.viscous * dq + fr.coulomb * sigma)

    def _bg(self, q, a) -> np.ndarray:
        """B̂(q) a + Ĝ(q): RNEA at zero velocity has no Coriolis term."""
        return pin.rnea(self._model, self._data, q, self._zero, a)

    def torque_from_feedback(self, q, dq, ddq_r, fb) -> np.ndarray:
        tau = self._bg(q, ddq_r) + fb
        if self._has_friction:
            tau += self.friction_compensation_torque(dq)
        if not np.isfinite(tau).all():
            raise InputShapeError(f"experiment-law torque is not finite: tau = {tau}, fb = {fb}")
        return tau

    def beta(self, q, dq, f1, f2, sd, fb, include_friction=False):
        """(β1, β2) = (B̂(q) f', B̂(q) f'' ṡ² + Ĝ(q) + K_q Δq + D_q Δq̇ [+ F̂])."""
        a0 = f2 * (sd * sd)
        bg0 = self._bg(q, a0).copy()
        beta1 = self._bg(q, a0 + f1) - bg0
        beta2 = bg0 + fb
        if include_friction and self._has_friction:
            beta2 += self.friction_compensation_torque(dq)
        return beta1, beta2

    def opvc_terms(self, q, dq, fb, include_friction=False):
        """(dv_k, τ_c) = (0, K_q Δq + D_q Δq̇ [+ F̂] − Ĉ(q, q̇)) (module docstring)."""
        coriolis = pin.rnea(self._model, self._data, q, dq, self._zero) - self._bg(q, self._zero)
        tau_c = fb - coriolis
        if include_friction and self._has_friction:
            tau_c += self.friction_compensation_torque(dq)
        return np.zeros(self.n), tau_c

    def feedback_torque(self, q, fb) -> np.ndarray:
        return np.array(fb, dtype=float)


def make_control_law(robot: RobotModel, law: str = "computed_torque", *, omega0: float = 40 * np.pi,
                     kq=None, kd=None, viscous_friction=None, coulomb_friction=None,
                     friction_compensation: float = 1.0, coulomb_velocity=None) -> ControlLaw:
    """The law named by ``[controller] law``; one-line :class:`ScenarioError` on bad input.

    ``kq``/``kd`` belong to ``law = "experiment"`` only (the computed-torque gains come from
    ω0); the friction arguments are the controller's own model, used only by (37)'s F̂.
    """
    if law not in CONTROL_LAWS:
        raise ScenarioError(f"unknown controller law {law!r}; choose one of {', '.join(CONTROL_LAWS)}")
    if law == "computed_torque":
        if kq is not None or kd is not None:
            raise ScenarioError('kq/kd are the gains of law = "experiment"; computed_torque uses omega0 '
                                '(remove kq/kd or set law = "experiment")')
        return ComputedTorque(robot, omega0)
    return ExperimentLaw(robot, kq, kd, viscous_friction=viscous_friction,
                         coulomb_friction=coulomb_friction, friction_compensation=friction_compensation,
                         coulomb_velocity=coulomb_velocity)
