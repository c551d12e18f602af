"""Discrete-time stability of the control law's feedback on the true plant, checked before a run.

A law whose gains the sampled loop cannot carry makes every method diverge identically from the
first steps (the reference generators cannot help: the instability is the joint loop's). So the
commands check, before any simulation, the loop linearised at the start pose q0 = f(0) at rest
with the reference held there (q_r = q0, q̇_r = q̈_r = 0), in deviations e = q − q0, v = q̇:

* plant (the true robot, DART's semi-implicit Euler at dt = 1 ms, :mod:`opvc_runtime.simulation.plant`):
  M a_k = τ_k − G_q e_k − F v_k,  v_{k+1} = v_k + dt a_k,  e_{k+1} = e_k + dt v_{k+1},
  with M = B(q0) + J (``plant.mass_matrix``: the true bodies and the armature), G_q = ∂G/∂q of
  the true gravity (central differences of ``plant.inverse_dynamics(q, 0, 0)``), F the friction's
  slope at q̇ = 0 (F_v + F_c/v_s where the Coulomb term is tanh-smoothed; a sign(q̇) term has no
  slope and is left out);
* law, linearised the same way (:mod:`opvc_runtime.control.controller`), τ_cmd,k = L_e e_k + L_v v_k:
  (18) τ = B̂(q)(q̈_r + Δv) + Ĉ + Ĝ(q) → L_e = −B̂(q0) ω0² + Ĝ_q, L_v = −B̂(q0) 2ω0;
  (37) τ = B̂ q̈_r + Ĝ(q) + F̂ + K_qΔq + D_qΔq̇ → L_e = −K_q + Ĝ_q, L_v = −D_q + c F;
* actuation delay d (``[controller] delay_steps``): τ_k = τ_cmd,k−d, so the state is
  [e, v, τ_cmd,k−1, …, τ_cmd,k−d] (n(d + 2) entries) and the loop matrix A is block-companion.

The loop is accepted when the spectral radius ρ(A) <= :data:`MAX_RADIUS`. Without delay and
coupling the joint-j loop is the scalar one with dt·D_j/M_j and dt²·K_j/M_j; the familiar bound
dt·D/M < 2 (a pure damper's discrete pole 1 − dt D/M inside the unit circle) holds only for d = 0:
one step of delay lowers it to 1 (the pole pair z² − z + dt D/M). Constant terms (the gravity
model error, the held feed-forward) move the equilibrium, not the eigenvalues; Coriolis terms are
quadratic in v and vanish at rest; torque clipping is not linear (a loop that is unstable in the
linear range ends in a saturated limit cycle, the e_max ≈ 1 m of an unstable run).

When the check fails the message names the joint (the largest velocity entry of the eigenvector
of the dominant eigenvalue) and two fixes, each found by bisection on the same loop matrix: the
smallest armature J added on every joint that makes the loop stable, and the largest factor on
the law's feedback gains (ω0 for (18); K_q and D_q for (37)) that does, or that none in the
searched range does. The check costs one eigen-decomposition of the n(d + 2) square matrix
(milliseconds for d <= 10; the fixes' searches at most 38 more, only when it fails).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from opvc_codegen.defaults import CONTROL_DT
from opvc_codegen.errors import UnstableLoopError

#: Loop time step (s), the 1 kHz of the closed loop
DT = CONTROL_DT
#: Largest accepted spectral radius of the sampled loop: exp(−dt / 100 s), i.e. every mode must
#: decay at least with a 100 s time constant. A mode slower than that (or a marginal one, ρ = 1:
#: no damping at all) does not hold the arm on a task of seconds; a real instability is far above
#: (ρ ≈ 1.3-2 for the unstable wrist of (37) without armature).
SLOWEST_MODE_S = 100.0
MAX_RADIUS = math.exp(-DT / SLOWEST_MODE_S)
#: Finite-difference step (rad) of the gravity Jacobians: central differences, error O(h²)
#: relative to the gravity's curvature, far below the eigenvalue margins at stake.
GRAVITY_STEP = 1e-6
#: The fixes' searches (only when the loop is unstable): armature added on every joint (kg m²)
#: and the factor on the feedback gains, each scanned on SCAN_POINTS geometric points and refined
#: by BISECTION_STEPS geometric halvings (a relative resolution far below the 2 digits printed).
ARMATURE_SEARCH = (1e-5, 10.0)
GAIN_SEARCH_MIN = 1e-3
SCAN_POINTS = 13
BISECTION_STEPS = 6


@dataclass(frozen=True)
class LoopModel:
    """The linearised loop at q0 (module docstring): plant inertia M, gravity stiffness G_q,
    friction slope F, the law's L_e, L_v and its feedback-gain part (for the gain fix), delay d."""

    law: str
    M: np.ndarray
    G_q: np.ndarray
    F: np.ndarray
    Ghat_q: np.ndarray
    fb_e: np.ndarray          # the feedback-gain part of L_e (−B̂ω0² or −K_q)
    fb_v: np.ndarray          # the feedback-gain part of L_v (−B̂ 2ω0 or −D_q)
    comp_v: np.ndarray        # (37)'s friction compensation c F (0 for (18))
    delay: int
    dt: float = DT

    def matrix(self, added_armature: float = 0.0, gain_scale: float = 1.0) -> np.ndarray:
        """The loop matrix A (n(d+2) square), with ``added_armature`` on M's diagonal and the
        feedback gains scaled by ``gain_scale`` (for (18) K = ω0² and D = 2ω0 scale by σ² and σ:
        ω0 → σ ω0; for (37) both by σ)."""
        n, d, dt = self.M.shape[0], self.delay, self.dt
        M = self.M + added_armature * np.eye(n)
        Minv = np.linalg.inv(M)
        if self.law == "computed_torque":
            L_e = gain_scale**2 * self.fb_e + self.Ghat_q
            L_v = gain_scale * self.fb_v + self.comp_v
        else:
            L_e = gain_scale * self.fb_e + self.Ghat_q
            L_v = gain_scale * self.fb_v + self.comp_v
        P, Q = -Minv @ self.G_q, -Minv @ self.F
        eye = np.eye(n)
        size = n * (2 + d)
        A = np.zeros((size, size))
        if d == 0:  # τ_k = L_e e_k + L_v v_k acts in the same step
            P, Q = P + Minv @ L_e, Q + Minv @ L_v
        # v+ = dt P e + (I + dt Q) v [+ dt M⁻¹ τ_cmd,k−d];  e+ = e + dt v+
        A[n:2 * n, 0:n] = dt * P
        A[n:2 * n, n:2 * n] = eye + dt * Q
        if d:
            A[n:2 * n, n * (1 + d):n * (2 + d)] = dt * Minv
            A[2 * n:3 * n, 0:n] = L_e            # the new command enters the delay line
            A[2 * n:3 * n, n:2 * n] = L_v
            for j in range(1, d):                # and shifts by one step
                A[n * (2 + j):n * (3 + j), n * (1 + j):n * (2 + j)] = eye
        A[0:n, :] = dt * A[n:2 * n, :]
        A[0:n, 0:n] += eye
        return A

    def radius(self, added_armature: float = 0.0, gain_scale: float = 1.0) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.matrix(added_armature, gain_scale)))))


@dataclass(frozen=True)
class LoopStability:
    """Result of :func:`check_loop`: ``radius`` ρ(A), ``stable`` (ρ <= MAX_RADIUS), the
    dominant ``joint`` (1-based) and the one-line ``message`` (empty when stable)."""

    radius: float
    stable: bool
    joint: int
    message: str


def _jacobian(fun, q: np.ndarray, h: float = GRAVITY_STEP) -> np.ndarray:
    n = q.shape[0]
    J = np.zeros((n, n))
    for k in range(n):
        dq = np.zeros(n)
        dq[k] = h
        J[:, k] = (np.asarray(fun(q + dq), float) - np.asarray(fun(q - dq), float)) / (2 * h)
    return J


def _friction_slope(friction) -> np.ndarray:
    """dτ_f/dq̇ at q̇ = 0 of :class:`opvc_codegen.model_error.JointFriction` (tanh-smoothed Coulomb:
    F_c/v_s; a sign(q̇) Coulomb term has no slope)."""
    vs = np.asarray(friction.coulomb_velocity, float)
    slope = np.where(vs > 0, np.asarray(friction.coulomb, float) / np.where(vs > 0, vs, 1.0), 0.0)
    return np.diag(np.asarray(friction.viscous, float) + slope)


def loop_model(offline, plant, law, dt: float = DT) -> LoopModel:
    """The linearised loop of ``law`` (a :class:`~opvc_runtime.control.controller.ControlLaw`) on
    ``plant`` (a :class:`~opvc_runtime.simulation.plant.RobotPlant`) at the start pose of ``offline``."""
    q0 = np.asarray(offline.joint_path.eval(0.0)[0], float).reshape(-1)
    n = q0.shape[0]
    zero = np.zeros(n)
    M = np.asarray(plant.mass_matrix(q0), float)
    G_q = _jacobian(lambda q: plant.inverse_dynamics(q, zero, zero), q0)
    Ghat_q = _jacobian(offline.robot.gravity, q0)
    F = _friction_slope(plant.friction)
    if law.law == "computed_torque":
        Bhat = np.asarray(offline.robot.mass_matrix(q0), float)
        fb_e, fb_v, comp_v = -Bhat @ law.K_q, -Bhat @ law.D_q, np.zeros((n, n))
    else:
        fb_e, fb_v = -law.K_q, -law.D_q
        comp_v = law.friction_compensation * _friction_slope(law.friction)
    return LoopModel(law.law, M, G_q, F, Ghat_q, fb_e, fb_v, comp_v, int(plant.delay_steps), dt)


def _boundary(stable, grid) -> float | None:
    """The first value of ``grid`` (geometric, ordered from the given setting outwards) at which
    ``stable`` holds, refined by geometric bisection against the grid point before it; None if
    none does. A scan rather than a bisection over the whole range: the stable set need not be
    one interval reaching the range's end (very low gains leave the gravity model error
    unopposed)."""
    prev = None
    for x in grid:
        if stable(x):
            if prev is None:
                return float(x)
            lo, hi = prev, float(x)  # unstable, stable
            for _ in range(BISECTION_STEPS):
                mid = math.sqrt(lo * hi)
                lo, hi = (lo, mid) if stable(mid) else (mid, hi)
            return hi
        prev = float(x)
    return None


def check_loop(offline, plant, law, dt: float = DT) -> LoopStability:
    """ρ of the sampled loop at the start pose, and when it is not stable the message naming the
    joint and the fixes (module docstring)."""
    model = loop_model(offline, plant, law, dt)
    A = model.matrix()
    lam, vec = np.linalg.eig(A)
    k = int(np.argmax(np.abs(lam)))
    rho = float(abs(lam[k]))
    n = model.M.shape[0]
    joint = int(np.argmax(np.abs(vec[n:2 * n, k]))) + 1
    if rho <= MAX_RADIUS:
        return LoopStability(rho, True, joint, "")

    def ok_arm(j: float) -> bool:
        return model.radius(added_armature=j) <= MAX_RADIUS

    def ok_gain(g: float) -> bool:
        return model.radius(gain_scale=g) <= MAX_RADIUS

    lo, hi = ARMATURE_SEARCH
    j_min = _boundary(ok_arm, np.geomspace(lo, hi, SCAN_POINTS))
    arm = (f"add armature >= {j_min:.2g} kg m² on every joint ([true_model] armature; the built-in "
           "experiments use 0.1)" if j_min is not None
           else f"no armature up to {hi:g} kg m² on every joint makes it stable")
    g_max = _boundary(ok_gain, np.geomspace(1.0, GAIN_SEARCH_MIN, SCAN_POINTS))
    if g_max is None:
        gain = f"no scaling of the gains down to {GAIN_SEARCH_MIN:g} makes it stable"
    elif law.law == "computed_torque":
        gain = f"lower [controller] omega0 to <= {g_max * law.omega0:.3g} rad/s"
    else:
        gain = f"scale [controller] kq and kd by <= {g_max:.2g}"
    j = joint - 1
    M_eff = 1.0 / np.linalg.inv(model.M)[j, j]
    d_j = -model.fb_v[j, j]  # the velocity gain on that joint: D_q,jj for (37), (B̂ 2ω0)_jj for (18)
    name = "(18)" if law.law == "computed_torque" else "(37)"
    msg = (f"the feedback of law {name} is unstable at 1 kHz on this plant at the start pose: "
           f"spectral radius {rho:.4g} > 1 of the sampled loop (delay {model.delay} steps), "
           f"joint {joint} (dt·D/m = {dt * d_j / M_eff:.2g} with its velocity gain D = {d_j:.3g} N m s/rad"
           f" and effective inertia m = 1/((B + J)⁻¹)_jj = {M_eff:.2g} kg m²); fix: {arm}, or {gain}")
    return LoopStability(rho, False, joint, msg)


def require_stable_loop(offline, plant, law=None, dt: float = DT) -> LoopStability:
    """:func:`check_loop`, raising :class:`~opvc_codegen.errors.UnstableLoopError` (one line, exit
    status 2) when the loop is not stable; ``law`` defaults to the scenario's
    (:func:`opvc_runtime.simulation.simulate.make_law`)."""
    if law is None:
        from opvc_runtime.simulation.simulate import make_law

        law = make_law(offline)
    res = check_loop(offline, plant, law, dt)
    if not res.stable:
        raise UnstableLoopError(f"{offline.scenario.name}: {res.message}")
    return res
