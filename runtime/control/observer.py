"""The joint-state observer of opvc_replan (beyond the paper): measured joint positions and
velocities filtered with the commanded joint acceleration as the prediction.

Per joint, every step, with ℓ = min(dt/T_o, 1) (T_o = ``observer_time``):

    q⁻ = q̂ + dt v̂ + ½ dt² q̈_cmd,   q̂ = q⁻ + ℓ (q_m − q⁻)   (a non-finite q_m: q̂ = q⁻)
    v⁻ = v̂ + dt · q̈_cmd,            v̂ = v⁻ + ℓ (q̇_m − v⁻)   (a non-finite q̇_m: v̂ = v⁻)

q̈_cmd is what the last step commanded: q̈_r + Δv under the computed-torque law (18), whose torque
M̂(q̈_r + Δv) + ĥ has exactly that acceleration on the nominal model; q̈_r under law (37), which
commands torque by PD gains (its acceleration depends on the true robot), so under (37) only q̇ is
filtered and q_m passes as measured: the lag of a filtered q inside the PD loop, with the
experiments' one-step delay, made 2 of 5 zigzag_experiment runs unstable. The estimates replace
q_m and q̇_m in everything the step does (the law's feedback, the bounds (6), the estimator of θ).
On white velocity noise σ the stationary error of v̂ is σ √(ℓ/(2 − ℓ)) (ℓ = 0.2: 0.33 σ), and
about the same for q̂ on position noise; the price is a lag of the prediction error: the model
error e of q̈ shifts v̂ by e·dt/ℓ (10 % of a 2 rad/s² acceleration: 1e-3 rad/s at ℓ = 0.2). Without a sensor model (the step reads the exact state)
there is nothing to filter and the observer is off. The compiled step runs the same filter in C
(templates/replan.c).
"""

from __future__ import annotations

import numpy as np


def observer_gain(observer_time_ms: float, dt: float) -> float:
    """ℓ = min(dt/T_o, 1), 0 for T_o = 0 (off)."""
    if observer_time_ms <= 0:
        return 0.0
    return min(dt / (observer_time_ms * 1e-3), 1.0)


class VelocityObserver:
    """The filter of the module docstring for ``n`` joints: gain ``gain`` (ℓ), time step ``dt``,
    ``uses_feedback`` (law (18): q̈_cmd = q̈_r + Δv, else q̈_r)."""

    def __init__(self, n: int, gain: float, dt: float, uses_feedback: bool) -> None:
        self.gain, self.dt, self.uses_feedback = float(gain), float(dt), bool(uses_feedback)
        self.q = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)

    def reset(self, q0, dq0) -> None:
        """At the start state (at rest, known): q̂ = q0, v̂ = q̇0, no commanded acceleration yet."""
        self.q = np.array(q0, float)
        self.v = np.array(dq0, float)
        self.a[:] = 0.0

    def command(self, ddq_r, fb) -> None:
        """The step's commanded acceleration, the prediction of the next."""
        self.a = np.asarray(ddq_r, float) + (np.asarray(fb, float) if self.uses_feedback else 0.0)

    def update(self, q_m, dq_m) -> tuple[np.ndarray, np.ndarray]:
        """(q̂, v̂) from the measurement (q_m, q̇_m) (module docstring)."""
        dt, ell = self.dt, self.gain
        q = self.q + dt * self.v + (0.5 * dt * dt) * self.a
        v = self.v + dt * self.a
        q_m, dq_m = np.asarray(q_m, float), np.asarray(dq_m, float)
        ok_q, ok_v = np.isfinite(q_m), np.isfinite(dq_m)
        q = np.where(ok_q, q + ell * (np.where(ok_q, q_m, 0.0) - q), q) if self.uses_feedback else q_m.copy()
        v = np.where(ok_v, v + ell * (np.where(ok_v, dq_m, 0.0) - v), v)
        self.q, self.v = q, v
        return q.copy(), v.copy()
