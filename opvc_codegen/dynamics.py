"""Path dynamics along a joint path, eq. (21): τ = Γ1(s) s̈ + Γ2(s) ṡ² + G(s).

With q = f(s), q̇ = f' ṡ and q̈ = f' s̈ + f'' ṡ², the inverse dynamics (1) become
B f' s̈ + (B f'' + C(f, f')) ṡ² + G, because C(q, v) is quadratic in v. Every term is computed with
pinocchio's RNEA, so no Christoffel symbols are formed:

* G(s)  = rnea(f, 0, 0)
* Γ1(s) = B f'               = rnea(f, 0, f')  − G
* Γ2(s) = B f'' + C(f, f')   = rnea(f, f', f'') − G
* B(s)  = crba(f) (symmetrised)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import InputShapeError


@dataclass(frozen=True)
class PathDynamics:
    """Coefficients of eq. (21) sampled at ``s`` (n,); arrays (n, 7) and ``B`` (n, 7, 7)."""

    s: np.ndarray
    Gamma1: np.ndarray
    Gamma2: np.ndarray
    G: np.ndarray
    B: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    def torque(self, s_ddot, s_dot_sq) -> np.ndarray:
        """τ = Γ1 s̈ + Γ2 ṡ² + G for per-sample s̈ and ṡ² (broadcast against (n,)); shape (n, 7)."""
        a = np.asarray(s_ddot, float)
        b = np.asarray(s_dot_sq, float)
        return self.Gamma1 * a[..., None] + self.Gamma2 * b[..., None] + self.G


def path_dynamics(robot, joint_path, s, with_mass_matrix: bool = True) -> PathDynamics:
    """Γ1, Γ2, G (and B) of eq. (21) for ``robot`` along ``joint_path`` at the path parameters ``s``.

    ``s`` is a scalar or a 1-D array (values outside [s_0, s_end] are clamped by the joint path).
    The result always holds 1-D/2-D arrays (a scalar ``s`` gives n = 1).
    """
    ss = np.atleast_1d(np.asarray(s, float))
    if ss.ndim != 1:
        raise InputShapeError(f"path_dynamics: s must be a scalar or a 1-D array, got shape {ss.shape}")
    if not np.all(np.isfinite(ss)):
        raise InputShapeError("path_dynamics: s has non-finite entries")
    q, dq, ddq = joint_path.eval(ss)
    q = np.atleast_2d(q)
    dq = np.atleast_2d(dq)
    ddq = np.atleast_2d(ddq)
    model = robot.model
    data = model.createData()
    n, nv = ss.size, model.nv
    if q.shape[1] != nv:
        raise InputShapeError(
            f"path_dynamics: joint path has {q.shape[1]} joints but the robot model has {nv}"
        )
    G = np.empty((n, nv))
    G1 = np.empty((n, nv))
    G2 = np.empty((n, nv))
    B = np.empty((n, nv, nv)) if with_mass_matrix else np.empty((n, 0, 0))
    zero = np.zeros(nv)
    rnea = pin.rnea
    for i in range(n):
        qi = q[i]
        g = rnea(model, data, qi, zero, zero).copy()
        G[i] = g
        G1[i] = rnea(model, data, qi, zero, dq[i]) - g
        G2[i] = rnea(model, data, qi, dq[i], ddq[i]) - g
        if with_mass_matrix:
            B[i] = pin.crba(model, data, qi)  # its upper triangle
    if with_mass_matrix:  # mirrored for every sample at once (np.triu per matrix cost ~60 %)
        B = np.triu(B) + np.swapaxes(np.triu(B, 1), -1, -2)
    return PathDynamics(s=ss, Gamma1=G1, Gamma2=G2, G=G, B=B, q=q, dq=dq, ddq=ddq)
