"""Online identification of the robot's dynamic parameters π from measured signals only.

Model: τ_k = Y(q_k, q̇_k, q̈_k) π (:func:`opvc_codegen.regressor.torque_regressor`: ten parameters
per link, one armature per joint). One sample per control step k: the measured (q_k, q̇_k), the
acceleration over the step q̈_k = (q̇_{k+1} − q̇_k)/dt (exact for the plant's semi-implicit Euler
step with the torque held over it; a finite difference of the measurement on a real robot) and the
torque applied over the step (the command after the controller's own clipping).

Estimator: recursive least squares from a Gaussian prior π ~ N(π0, diag σ²) at the nominal model
(:func:`prior_std`). A direction of π the motion does not excite keeps its nominal value, while
every excited combination — along a path the ones the TOPP coefficients Γ1, Γ2, G of (21) need
(:class:`opvc_codegen.regressor.PathRegressor`) — converges to the data's. No forgetting by
default: a mass error is constant over a run. The estimate π̂ need not be a rigid body per link
(the Panda's nominal link 2 has a pseudo-inertia eigenvalue of only 9e-7 kg m²): where it is
used as a robot (a mass matrix that must stay positive definite, the TOPP's model),
:meth:`JointTorqueIdentifier.consistent_pi` gives the most probable physically consistent π
(:func:`opvc_codegen.regressor.is_physically_consistent`).

Measurement noise is not handled here: the finite-difference q̈ carries the velocity noise /dt, and
the feedback puts the same noise into the applied torque, so least squares is biased (closed-loop
errors in variables). Measured on the cylinder, 1.5 s, true masses ×1.1 (relative errors of Γ1, Γ2,
G; the nominal model's 9.1e-2): noise-free 1.5e-6..2.9e-6; σ_q 1e-5, σ_q̇ 1e-3 under law (18)
4.1e-1, 8.1e-1, 1.8e-1. The same first-order low-pass on both sides of τ = Y π (exact for a
linear model) brings that to 4.7e-2, 1.1e-1, 1.9e-2 (pole 0.9 per step); instruments from the
reference's regressor Y(q_r, q̇_r, q̈_r) to 1.3e-2, 2.8e-2, 9.5e-4 (r = 1).

Nothing here reads the simulated plant or the true model: the tests compare the learned model with
the true one from outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag, cho_factor, cho_solve
from scipy.optimize import least_squares

from opvc_codegen.errors import InputShapeError, ParameterError
from opvc_codegen.regressor import (LINK_PARAMETERS, dynamic_parameters, is_physically_consistent,
                                    link_of_log_cholesky, log_cholesky_of_link, parameter_count,
                                    torque_regressor)


#: μ of :meth:`JointTorqueIdentifier.consistent_pi`: the weight of |θ − θ0|² against the
#: posterior's (π − π̂)ᵀ Λ (π − π̂), which counts 1 per prior σ or per torque noise r of error;
#: small, so it decides only along directions neither the data nor the prior fix (those that lead
#: to a singular pseudo-inertia).
THETA_WEIGHT = 1e-6
#: ftol = xtol of that least-squares problem: its cost counts posterior σ², so stopping once a
#: step gains < 1e-4 of it leaves π within a small fraction of one σ of the optimum (cylinder,
#: 1.5 s of data: 18 evaluations, cost 7.0e-5 against 6.9e-5 after 125 at 1e-10; Γ1, Γ2, G the same
#: to 2 digits)
CONSISTENT_TOL = 1e-4


@dataclass(frozen=True)
class IdentificationParams:
    """Settings of :class:`JointTorqueIdentifier`.

    prior_rel: σ of each parameter's prior relative to its kind's scale (:func:`prior_std`);
        0.5 admits ±50 % errors without fighting the data.
    torque_std: r, the torque equation's noise (N m): the weight of one sample against the prior.
    forgetting: λ of the RLS in [0.9, 1] (1: none).
    """

    prior_rel: float = 0.5
    torque_std: float = 0.05
    forgetting: float = 1.0

    def __post_init__(self) -> None:
        for name in ("prior_rel", "torque_std", "forgetting"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"identification: {name} must be a finite number, got {v!r}")
        for name in ("prior_rel", "torque_std"):
            if getattr(self, name) <= 0:
                raise ParameterError(f"identification: {name} must be > 0, got {getattr(self, name)!r}")
        if not 0.9 <= self.forgetting <= 1.0:
            raise ParameterError(f"identification: forgetting must be in [0.9, 1], got {self.forgetting!r}")


def prior_std(pi0: np.ndarray, n: int, rel: float) -> np.ndarray:
    """σ of the prior: ``rel`` times the scale of the parameter's kind, the largest nominal |value|
    of that kind over the links (mass; first moment m c; inertia), and for the armature the larger
    of the largest nominal armature and the inertia scale (a nominal armature of 0 is still
    learnable)."""
    links = np.abs(pi0[:LINK_PARAMETERS * n].reshape(n, LINK_PARAMETERS))
    scale = np.empty(LINK_PARAMETERS)
    for cols in (slice(0, 1), slice(1, 4), slice(4, LINK_PARAMETERS)):
        scale[cols] = links[:, cols].max()
    arm_scale = max(np.abs(pi0[LINK_PARAMETERS * n:]).max(), scale[4])
    sig = rel * np.concatenate([np.tile(scale, n), np.full(n, arm_scale)])
    return np.where(sig > 0, sig, rel)


class RecursiveLeastSquares:
    """π̂ of the linear model y = Y π + e, e ~ N(0, r² I), from vector samples (Y (m, p), y (m,)),
    started from the prior (π0, P0 = diag σ²), in information form (the posterior Λ = P⁻¹ and
    η = Σ Yᵀ(y − Y π0)/r², each sample a rank-m update of (p, m) work, no inverse per sample):

        Λ ← λ Λ + Yᵀ Y / r²,   η ← λ η + Yᵀ (y − Y π0) / r²,   π̂ = π0 + Λ⁻¹ η,

    π̂ solved when asked (Cholesky of Λ scaled by σ, whose prior part is then the identity). With
    λ = 1 π̂ is the batch posterior mean π0 + (P0⁻¹ + Σ YᵀY/r²)⁻¹ Σ Yᵀ(y − Y π0)/r²; with λ < 1
    old samples and the prior fade by λ per sample.
    """

    def __init__(self, pi0, sigma, noise_std: float, forgetting: float = 1.0) -> None:
        self.pi0 = np.array(pi0, float)
        self.sigma = np.array(sigma, float)
        if self.pi0.ndim != 1 or self.sigma.shape != self.pi0.shape or not (self.sigma > 0).all():
            raise InputShapeError(f"RLS: the prior σ must be positive with the shape of π0 {self.pi0.shape}, "
                                  f"got {self.sigma.shape}")
        self.information = np.diag(self.sigma ** -2.0)
        self.eta = np.zeros_like(self.pi0)
        self.weight = float(noise_std) ** -2.0
        self.lam = float(forgetting)
        self.samples = 0
        self._pi = self.pi0.copy()

    def update(self, Y: np.ndarray, y: np.ndarray) -> None:
        if self.lam != 1.0:
            self.information *= self.lam
            self.eta *= self.lam
        self.information += self.weight * (Y.T @ Y)
        self.eta += self.weight * (Y.T @ (y - Y @ self.pi0))
        self._pi = None
        self.samples += 1

    @property
    def pi(self) -> np.ndarray:
        """π̂ (the posterior mean; computed once per batch of samples)."""
        if self._pi is None:
            d = self.sigma
            factor = cho_factor(d[:, None] * self.information * d[None, :])
            self._pi = self.pi0 + d * cho_solve(factor, d * self.eta)
        return self._pi


class JointTorqueIdentifier:
    """π̂ learned from (q, q̇, q̈, τ) samples (module docstring).

    ``robot``: the nominal :class:`~opvc_codegen.model.RobotModel` (its kinematics, and the prior
    π0 = its parameters).
    """

    def __init__(self, robot, params: IdentificationParams | None = None) -> None:
        self.params = params or IdentificationParams()
        self.model = robot.model
        self.data = self.model.createData()
        self.n = self.model.nv
        self.pi0 = dynamic_parameters(self.model)
        if self.pi0.size != parameter_count(self.n):
            raise InputShapeError(f"identification needs one joint per DOF; the model has "
                                  f"{self.model.njoints - 1} joints for {self.n} DOF")
        p = self.params
        self.rls = RecursiveLeastSquares(self.pi0, prior_std(self.pi0, self.n, p.prior_rel),
                                         p.torque_std, p.forgetting)

    @property
    def pi(self) -> np.ndarray:
        """The current estimate π̂ (a copy)."""
        return self.rls.pi.copy()

    @property
    def samples(self) -> int:
        return self.rls.samples

    def regressor(self, q, dq, ddq) -> np.ndarray:
        """Y(q, q̇, q̈) (n, p) of the nominal kinematics; one-line error for a wrong shape or a
        non-finite entry."""
        args = [np.asarray(x, float) for x in (q, dq, ddq)]
        for name, x in zip(("q", "dq", "ddq"), args):
            if x.shape != (self.n,) or not np.isfinite(x).all():
                raise InputShapeError(f"identification: {name} must be {self.n} finite numbers, got {x!r}")
        return torque_regressor(self.model, self.data, *args)

    def update(self, q, dq, ddq, tau) -> None:
        """Add one sample: the torque ``tau`` applied at (q, q̇) that gave the acceleration ``ddq``."""
        tau = np.asarray(tau, float)
        if tau.shape != (self.n,) or not np.isfinite(tau).all():
            raise InputShapeError(f"identification: tau must be {self.n} finite numbers, got {tau!r}")
        self.rls.update(self.regressor(q, dq, ddq), tau)

    def consistent_pi(self) -> np.ndarray:
        """The most probable physically consistent π: π̂ itself when it is consistent, else
        argmin (π − π̂)ᵀ Λ (π − π̂) + μ |θ − θ0|² over the rigid bodies (each link by its
        log-Cholesky θ, :func:`opvc_codegen.regressor.link_of_log_cholesky`, θ0 the nominal's) and
        armatures >= 0: the posterior restricted to real robots, which moves π̂ least along the
        directions the data fixed. The small μ (:data:`THETA_WEIGHT`) keeps the result off the
        set's boundary (a link on it has a singular pseudo-inertia: all its mass on a plane).
        Solved by scipy's trust-region reflective least squares from θ0 to
        :data:`CONSISTENT_TOL`."""
        pi_hat = self.rls.pi
        if is_physically_consistent(self.model, pi_hat):
            return pi_hat.copy()
        n, L = self.n, LINK_PARAMETERS
        R = np.linalg.cholesky(self.rls.information).T  # Λ = Rᵀ R
        theta0 = np.array([log_cholesky_of_link(self.pi0[L * j:L * (j + 1)]) for j in range(n)]).ravel()
        w = math.sqrt(THETA_WEIGHT)

        def residual(x):
            links, _ = link_of_log_cholesky(x[:L * n].reshape(n, L))
            e = np.concatenate([links.ravel(), x[L * n:]]) - pi_hat
            return np.concatenate([R @ e, w * (x[:L * n] - theta0)])

        def jacobian(x):
            _, d = link_of_log_cholesky(x[:L * n].reshape(n, L))
            return np.vstack([R @ block_diag(*d, np.eye(n)),
                              np.hstack([w * np.eye(L * n), np.zeros((L * n, n))])])

        x0 = np.concatenate([theta0, np.maximum(pi_hat[L * n:], 0.0)])
        lower = np.concatenate([np.full(L * n, -np.inf), np.zeros(n)])
        sol = least_squares(residual, x0, jac=jacobian, bounds=(lower, np.inf), xtol=CONSISTENT_TOL,
                            ftol=CONSISTENT_TOL)
        links, _ = link_of_log_cholesky(sol.x[:L * n].reshape(n, L))
        return np.concatenate([links.ravel(), sol.x[L * n:]])

    def torque(self, q, dq, ddq) -> np.ndarray:
        """τ = Y(q, q̇, q̈) π̂ of the learned model."""
        return self.regressor(q, dq, ddq) @ self.rls.pi
