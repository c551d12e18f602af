"""toppra (Pham & Pham) on our joint path and limits: the independent reference for the TOPP.

toppra is an optional dependency (the ``test`` extra); importing this module without it raises
a clear error. Its constraints are imposed at the grid points (first order in Δs) where ours
are at interval midpoints (second order), so at equal K the two differ by ~0.05 %; refining
toppra's grid (K = 4000) brings it to ~0.01 %.
"""

from __future__ import annotations

import time

import numpy as np

from .errors import OpvcError

try:
    import toppra
    import toppra.algorithm
    import toppra.constraint
    from toppra.interpolator import AbstractGeometricPath
except ImportError as exc:  # pragma: no cover - exercised only without the test extra
    raise OpvcError("toppra is not installed: pip install 'opvc[test]' (or pip install toppra)") from exc

toppra.setup_logging("WARNING")


class ToppraPath(AbstractGeometricPath):
    """Our JointPath as a toppra geometric path (the same quintic Hermite f, f', f'')."""

    def __init__(self, joint_path):
        self.jp = joint_path

    def __call__(self, ss, order=0):
        return self.jp.eval(ss)[order]

    @property
    def dof(self):
        return self.jp.n_joints

    @property
    def path_interval(self):
        return np.array([self.jp.s[0], self.jp.s[-1]])


def toppra_T(robot, joint_path, K: int = 1000,
             scheme=toppra.constraint.DiscretizationType.Collocation) -> tuple[float, float]:
    """(T, wall time in s) of toppra with torque (3), velocity (4), acceleration (5) limits."""
    t0 = time.perf_counter()
    inst, grid = _instance(robot, joint_path, K, scheme)
    T = _solve(inst, grid)
    return T, time.perf_counter() - t0


def toppra_times(robot, joint_path, K: int = 1000, repeats: int = 1,
                 scheme=toppra.constraint.DiscretizationType.Collocation) -> dict[str, float]:
    """toppra's T, its set-up (constraint parameters on the grid: RNEA per point) and its solve
    alone (the two passes; median of ``repeats`` on the same instance), in seconds."""
    t0 = time.perf_counter()
    inst, grid = _instance(robot, joint_path, K, scheme)
    setup = time.perf_counter() - t0
    times = []
    for _ in range(max(1, repeats)):
        t1 = time.perf_counter()
        T = _solve(inst, grid)
        times.append(time.perf_counter() - t1)
    return {"T": T, "setup_s": setup, "solve_s": float(np.median(times))}


def _instance(robot, joint_path, K, scheme):
    lim = robot.limits
    cs = [
        toppra.constraint.JointVelocityConstraint(lim.dq_max),
        toppra.constraint.JointAccelerationConstraint(lim.ddq_max, discretization_scheme=scheme),
        toppra.constraint.JointTorqueConstraint(
            lambda q, v, a: robot.rnea(q, v, a), np.column_stack([lim.tau_min, lim.tau_max]),
            np.zeros(joint_path.n_joints), discretization_scheme=scheme),
    ]
    grid = np.linspace(joint_path.s[0], joint_path.s[-1], K + 1)
    inst = toppra.algorithm.TOPPRA(cs, ToppraPath(joint_path), gridpoints=grid,
                                   solver_wrapper="seidel")
    return inst, grid


def _solve(inst, grid) -> float:
    _, sd, _ = inst.compute_parameterization(0, 0)
    if sd is None:
        raise OpvcError("toppra found no feasible parameterization")
    return float(np.sum(2 * np.diff(grid) / (sd[:-1] + sd[1:])))
