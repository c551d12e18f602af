"""The path dynamics (21) as linear functions of the robot's dynamic parameters π.

The inverse dynamics (1) are linear in the inertial parameters: τ = Y(q, q̇, q̈) π with
pinocchio's joint-torque regressor Y (n, 10 n) (``computeJointTorqueRegressor``; gravity is the
model's) and π the ten parameters of every link, ``model.inertias[j].toDynamicParameters()``:

    π_j = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz),

the rotational inertia taken about the joint frame's origin, plus one armature J_j per joint
(pinocchio's ``Model.armature``: τ_j += J_j q̈_j, which ``rnea`` includes and the regressor does
not, hence the extra columns diag(q̈)). Along q = f(s) the three coefficient tables of (21) follow
from three regressor evaluations, as :func:`opvc_codegen.dynamics.path_dynamics` does with RNEA:

* G(s)  = Y(f, 0, 0) π                     = Y_G π
* Γ1(s) = (Y(f, 0, f') − Y(f, 0, 0)) π     = Y_1 π
* Γ2(s) = (Y(f, f', f'') − Y(f, 0, 0)) π   = Y_2 π

so a model learned online (an estimate π̂, :mod:`opvc_runtime.control.identify`) gives the TOPP's
coefficients on a grid by one tensor product, with no new pass of RNEA
(:meth:`PathRegressor.coefficients`).

Physical consistency (Wensing, Kim, Slotine, RA-L 2018): π_j belongs to a rigid body iff its
pseudo-inertia J_j = [[½ tr(I) 1 − I, h], [hᵀ, m]] (h = m c) is positive definite, which implies
m > 0 and the triangle inequalities of the principal moments. The log-Cholesky parameters θ_j
(Rucker, Wensing, RA-L 2022) map R¹⁰ onto exactly these links: J_j = U Uᵀ with

    U = e^α [[e^d1, s12, s13, t1], [0, e^d2, s23, t2], [0, 0, e^d3, t3], [0, 0, 0, 1]],
    θ_j = (α, d1, d2, d3, s12, s23, s13, t1, t2, t3)

(:func:`link_of_log_cholesky`, :func:`log_cholesky_of_link`), so a search over θ never leaves the
set of rigid bodies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import InputShapeError

#: dynamic parameters per link (``Inertia.toDynamicParameters``' order)
LINK_PARAMETERS = 10


def parameter_count(n: int) -> int:
    """Length of π for an n-joint chain: ten per link, one armature per joint."""
    return (LINK_PARAMETERS + 1) * n


def dynamic_parameters(model: pin.Model) -> np.ndarray:
    """π of a pinocchio model: the links' ten parameters each, then the joints' armature."""
    links = [model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)]
    return np.concatenate(links + [np.asarray(model.armature, float)])


def _check_pi(model: pin.Model, pi) -> np.ndarray:
    pi = np.asarray(pi, float)
    n = model.njoints - 1
    if pi.shape != (parameter_count(n),) or not np.isfinite(pi).all():
        raise InputShapeError(f"π must be {parameter_count(n)} finite numbers for {n} joints, "
                              f"got shape {pi.shape}")
    return pi


def with_parameters(model: pin.Model, pi) -> pin.Model:
    """Copy of ``model`` whose links and armature carry the parameters ``pi`` (the inverse of
    :func:`dynamic_parameters`; every link's mass must be > 0)."""
    pi = _check_pi(model, pi)
    out = model.copy()
    n = model.njoints - 1
    for j in range(n):
        link = pi[LINK_PARAMETERS * j:LINK_PARAMETERS * (j + 1)]
        if not link[0] > 0:
            raise InputShapeError(f"π: link {j + 1} has mass {link[0]!r}; a link of the model needs m > 0")
        out.inertias[j + 1] = pin.Inertia.FromDynamicParameters(link)
    out.armature = pi[LINK_PARAMETERS * n:].copy()
    return out


def torque_regressor(model: pin.Model, data: pin.Data, q, dq, ddq) -> np.ndarray:
    """Y (n, 11 n) with τ = Y π for π of :func:`dynamic_parameters` (armature columns last)."""
    ddq = np.asarray(ddq, float)
    Y = pin.computeJointTorqueRegressor(model, data, np.asarray(q, float), np.asarray(dq, float), ddq)
    return np.hstack([Y, np.diag(ddq)])


def pseudo_inertia(link) -> np.ndarray:
    """J (4, 4) of one link's ten parameters (module docstring)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = np.asarray(link, float)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(I) * np.eye(3) - I
    J[:3, 3] = J[3, :3] = (hx, hy, hz)
    J[3, 3] = m
    return J


#: where θ_1..θ_9 of :func:`link_of_log_cholesky` sit in U (row, column); θ_0 = α scales all of U
_THETA_ENTRY = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3))


def _pseudo_inertia_map() -> np.ndarray:
    """A (10, 16) with π_j = A vec(J_j): m = J_33, h = J_{0:3,3}, I = tr(Σ) 1 − Σ (Σ = J_{0:3,0:3})."""
    A = np.zeros((LINK_PARAMETERS, 16))
    A[0, 15] = 1.0
    A[1:4, [3, 7, 11]] = np.eye(3)
    for row, (i, j) in zip(range(4, 10), ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))):
        if i == j:
            A[row, [0, 5, 10]] = 1.0
        A[row, 4 * i + j] -= 1.0
    return A


_J_TO_LINK = _pseudo_inertia_map()


def link_of_log_cholesky(theta) -> tuple[np.ndarray, np.ndarray]:
    """Links' ten parameters (..., 10) of their log-Cholesky parameters θ (..., 10) (module
    docstring), and the Jacobian ∂π/∂θ (..., 10, 10): π is linear in J = U Uᵀ and a θ_k that sets
    one entry U_ij = c adds c (e_i u_jᵀ + u_j e_iᵀ) to dJ (u_j: column j of U)."""
    theta = np.asarray(theta, float)
    scale = np.exp(theta[..., 0])[..., None, None]
    U = np.zeros(theta.shape[:-1] + (4, 4))
    U[..., 3, 3] = 1.0
    for k, (i, j) in enumerate(_THETA_ENTRY):
        U[..., i, j] = np.exp(theta[..., 1 + k]) if k < 3 else theta[..., 1 + k]
    U = U * scale
    J = U @ np.swapaxes(U, -1, -2)
    dJ = np.empty(theta.shape[:-1] + (LINK_PARAMETERS, 4, 4))
    dJ[..., 0, :, :] = 2.0 * J
    for k, (i, j) in enumerate(_THETA_ENTRY):
        c = U[..., i, j] if k < 3 else scale[..., 0, 0]
        d = np.zeros(theta.shape[:-1] + (4, 4))
        d[..., i, :] = c[..., None] * U[..., :, j]
        dJ[..., 1 + k, :, :] = d + np.swapaxes(d, -1, -2)
    pi = J.reshape(theta.shape[:-1] + (16,)) @ _J_TO_LINK.T
    jac = np.swapaxes(dJ.reshape(theta.shape[:-1] + (LINK_PARAMETERS, 16)) @ _J_TO_LINK.T, -1, -2)
    return pi, jac


def log_cholesky_of_link(link) -> np.ndarray:
    """θ of one physically consistent link (the inverse of :func:`link_of_log_cholesky`): the
    upper-triangular factor of J by the Cholesky factor of J with rows and columns reversed."""
    rev = slice(None, None, -1)
    U = np.linalg.cholesky(pseudo_inertia(link)[rev, rev])[rev, rev]
    U = U / U[3, 3]
    d = np.log(np.diag(U)[:3])
    return np.array([0.5 * np.log(link[0]), *d, U[0, 1], U[1, 2], U[0, 2], *U[:3, 3]])


def is_physically_consistent(model: pin.Model, pi) -> bool:
    """Every link's parameters are a rigid body's (positive-definite pseudo-inertia; a link whose
    ten parameters are all 0 is a massless frame and passes) and every armature is >= 0."""
    pi = _check_pi(model, pi)
    n = model.njoints - 1
    for j in range(n):
        link = pi[LINK_PARAMETERS * j:LINK_PARAMETERS * (j + 1)]
        if link.any() and np.linalg.eigvalsh(pseudo_inertia(link))[0] <= 0.0:
            return False
    return bool((pi[LINK_PARAMETERS * n:] >= 0.0).all())


@dataclass(frozen=True)
class PathRegressor:
    """Regressor tables of (21) at the path parameters ``s`` (m,): ``Y_G``, ``Y_1``, ``Y_2``
    (m, n, p) with G = Y_G π, Γ1 = Y_1 π, Γ2 = Y_2 π."""

    s: np.ndarray
    Y_G: np.ndarray
    Y_1: np.ndarray
    Y_2: np.ndarray

    @property
    def n_parameters(self) -> int:
        return self.Y_G.shape[2]

    def coefficients(self, pi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ1, Γ2, G) (m, n) of (21) for the dynamic parameters ``pi`` (p,)."""
        pi = np.asarray(pi, float)
        if pi.shape != (self.n_parameters,):
            raise InputShapeError(f"π must have shape ({self.n_parameters},), got {pi.shape}")
        return self.Y_1 @ pi, self.Y_2 @ pi, self.Y_G @ pi


def path_regressor(robot, joint_path, s) -> PathRegressor:
    """:class:`PathRegressor` of ``robot`` (a :class:`~opvc_codegen.model.RobotModel`; only its
    kinematics enter) along ``joint_path`` at ``s`` (a scalar or a 1-D array)."""
    ss = np.atleast_1d(np.asarray(s, float))
    if ss.ndim != 1 or not np.all(np.isfinite(ss)):
        raise InputShapeError(f"path_regressor: s must be a finite scalar or 1-D array, got shape {ss.shape}")
    q, dq, ddq = (np.atleast_2d(x) for x in joint_path.eval(ss))
    model = robot.model
    data = model.createData()
    n = model.nv
    if q.shape[1] != n:
        raise InputShapeError(f"path_regressor: joint path has {q.shape[1]} joints but the robot model has {n}")
    YG, Y1, Y2 = (np.empty((ss.size, n, parameter_count(n))) for _ in range(3))
    zero = np.zeros(n)
    for i in range(ss.size):
        YG[i] = torque_regressor(model, data, q[i], zero, zero)
        Y1[i] = torque_regressor(model, data, q[i], zero, dq[i]) - YG[i]
        Y2[i] = torque_regressor(model, data, q[i], dq[i], ddq[i]) - YG[i]
    return PathRegressor(s=ss, Y_G=YG, Y_1=Y1, Y_2=Y2)
