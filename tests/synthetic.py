"""Shared test data: a smooth synthetic joint path with exact f', f'' and tight torque limits."""

import numpy as np

from opvc_codegen.joint_path import JointPath
from opvc_codegen.model import Limits, RobotModel

Q0 = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
Q1 = np.array([1.0, 0.3, 0.5, -1.2, 0.4, 2.2, 0.0])
# tight torque limits so that torque (not only kinematics) binds on the synthetic path
TIGHT = np.array([54.0, 40.0, 20.0, 30.0, 5.0, 5.0, 5.0])


def synthetic_path(q0=Q0, q1=Q1, m=401, wiggle=0.2):
    """q(s) = q0 + (q1 − q0)(3s² − 2s³) + wiggle·sin(πs) with exact f', f''."""
    s = np.linspace(0.0, 1.0, m)
    phi, dphi, ddphi = 3 * s**2 - 2 * s**3, 6 * s - 6 * s**2, 6 - 12 * s
    d = q1 - q0
    one = np.ones_like(d)
    q = q0 + np.outer(phi, d) + wiggle * np.outer(np.sin(np.pi * s), one)
    dq = np.outer(dphi, d) + wiggle * np.pi * np.outer(np.cos(np.pi * s), one)
    ddq = np.outer(ddphi, d) - wiggle * np.pi**2 * np.outer(np.sin(np.pi * s), one)
    return JointPath(s, q, dq, ddq)


def with_limits(robot, tau_max):
    """Copy of ``robot`` with other (symmetric) torque limits."""
    return RobotModel(model=robot.model.copy(), limits=Limits(tau_max=np.asarray(tau_max, float)),
                      mass_scale=robot.mass_scale)
