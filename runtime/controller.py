"""Computed-torque control, eq. (18) of the paper.

    τ = B̂(q)(q̈_r + Δv) + Ĉ(q, q̇) + Ĝ(q),   Δv = K_q Δq + D_q Δq̇,   Δq = q_r − q,

with K_q = ω0² I and D_q = 2ω0 I (critically damped error dynamics Δq̈ + 2ω0 Δq̇ + ω0² Δq = 0 when
the model is exact; the paper uses ω0 = 40π rad/s). The hatted terms are the *nominal* model
(:class:`opvc_codegen.model.RobotModel`, pinocchio) evaluated at the measured state (q, q̇), so the
whole expression is one recursive Newton-Euler call: τ = rnea(q, q̇, q̈_r + Δv).

:meth:`ComputedTorque.torque` also returns Δv, the measured feedback input that the OPVC QP uses
in its torque prediction τ_k = … + B̂_k Δv (eq. 34).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from opvc_codegen.errors import InputShapeError, ScenarioError
from opvc_codegen.model import RobotModel


class ComputedTorque:
    """Computed-torque controller (18) with diagonal gains K_q = ω0² I, D_q = 2ω0 I."""

    def __init__(self, robot: RobotModel, omega0: float = 40 * np.pi) -> None:
        if not (isinstance(omega0, (int, float)) and math.isfinite(omega0) and omega0 > 0):
            raise ScenarioError(f"omega0 must be a positive number (rad/s), got {omega0!r}")
        self.robot = robot
        self.omega0 = float(omega0)
        self.kp = self.omega0**2
        self.kd = 2.0 * self.omega0
        self.n = robot.nq
        self._model = robot.model
        self._data = robot.model.createData()  # own data: never shares caches with other users
        self._dv = np.empty(self.n)
        self._tmp = np.empty(self.n)
        self._a = np.empty(self.n)

    @property
    def K_q(self) -> np.ndarray:
        return self.kp * np.eye(self.n)

    @property
    def D_q(self) -> np.ndarray:
        return self.kd * np.eye(self.n)

    def _check(self, name: str, value) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InputShapeError(f"{name} must be a numeric array of shape ({self.n},)") from None
        if arr.shape != (self.n,):
            raise InputShapeError(f"{name} must have shape ({self.n},), got shape {arr.shape}")
        return arr

    def torque(self, q, dq, q_r, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        """Return (τ, Δv) of eq. (18) at the measured (q, q̇) for the reference (q_r, q̇_r, q̈_r).

        Both are fresh arrays of shape (7,). Raises :class:`InputShapeError` for a wrong shape or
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
