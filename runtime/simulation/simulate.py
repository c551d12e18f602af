"""Closed-loop simulation at 1 ms: sensors → reference generator → control law → DART plant.

One control step i (t = i·dt, dt = 1 ms), from the path state (s, ṡ) and the plant's true (q, q̇):

0. measurement (``[sensors]``, :class:`~opvc_runtime.simulation.sensors.SensorModel`): (q_m, q̇_m) = true
   state + white noise, all-NaN on a lost step; then :class:`~opvc_runtime.simulation.sensors.HoldLastValid`:
   a measurement with a non-finite entry is replaced by the last valid one (the start state
   before the first) and counted in ``sensor_faults``, so a NaN never reaches s̈ or τ. Everything
   below uses (q_m, q̇_m) — with the default (no noise, no dropout) the true state itself;
1. f, f', f'' at s; q_r = f(s), q̇_r = f' ṡ; the feedback input fb = ``law.feedback(q_m, q̇_m,
   q_r, q̇_r)`` of the law in force (``[controller] law``, :mod:`opvc_runtime.control.controller`):
   Δv = K_q Δq + D_q Δq̇ for (18), the torque K_q Δq + D_q Δq̇ for (37); independent of s̈, so it
   is known before s̈ is chosen. On a held (lost) step fb is the last valid step's: the held q
   is one step old, and comparing it with the advanced q_r would inject a spurious spike
   K_q q̇ dt (≈ 16 rad/s² in Δv at ω0 = 40π) that OPVC's prediction (34) holds over its whole
   horizon (measured: dropout 0.01 made OPVC 14 % slower on the cylinder with the spike, within
   0.5 % without it; tests/test_closed_loop_realism.py);
2. s̈ from the reference generator (:mod:`opvc_runtime.control.reference`), which sees (s, ṡ), (q_m, q̇_m)
   and fb; its bounds (6) and OPVC's prediction (34) are those of the same law;
3. q̈_r = f' s̈ + f'' ṡ², τ = ``law.torque_from_feedback(q_m, q̇_m, q̈_r, fb)`` (nominal model;
   (37) adds its friction compensation F̂ at q̇_m);
4. the plant (:func:`make_plant`: mass scale, payload, per-link error, armature, friction, torque
   rate limit, sub-steps, delay ``[controller] delay_steps``) rate-limits the user's part of the
   command (τ minus ``law.robot_torque(q_m, q̇_m)``, what the robot adds itself), applies the
   command of d steps ago, clips it to Table I, adds its joint friction and integrates one step;
5. (s, ṡ) advance with s̈ held over the step: s⁺ = s + ṡ dt + ½ s̈ dt², ṡ⁺ = ṡ + s̈ dt.

The tip error metrics and the ``q`` trace are the *true* plant state (``plant.tip_position()``,
``plant.q``), never the measurement. Determinism: the noise and dropout streams are seeded by
``[sensors] seed`` and restarted every run, so the same scenario and seed give the same numbers.

Start: at rest on the path, plant reset to q = f(0), q̇ = 0, (s, ṡ) = (0, 0).

Forward motion (eq. 7): if ṡ⁺ would be negative the reference stops inside the step, at
s⁺ = s + ṡ²/(2|s̈|), ṡ⁺ = 0.

End criterion (so that T is well defined and no acceleration jump enters the error metrics): the path
ends on the step at which

* s⁺ >= 1: T = t + τ_f with τ_f ∈ (0, dt] the exact crossing time of s + ṡ τ + ½ s̈ τ² = 1; or
* the reference comes to rest (ṡ⁺ = 0, as above) within ``end_tol`` (default 1e-5) of the end,
  1 − s⁺ <= ``end_tol``: T = t + (stopping time within the step). This is the creeping approach:
  ṡ_r → 0 as s → 1, and when ṡ² approaches ṡ_r² from below ṡ reaches 0 a hair before s = 1, after
  which (13) would hold it there (u < 0 at ṡ = 0 within 1/α of the end). The generators'
  end-of-path rule (:mod:`opvc_runtime.control.reference`: within 1/α of the end u = −ṡ²/(2(1 − s)), the
  terminal stop, or with ``[pvc] terminal_stop = false`` the guard that never brakes harder than
  that) makes this case rare; the tolerance catches what the online bounds still cause.

Either way s is then clamped to 1 and ṡ to 0 and the reference stops: the final sample is the
plant state after that last step against p(1); no step of the path is taken with the clamped state.

Honest end (the reference is never declared finished while moving): ``end_speed`` is ṡ at the
instant s reaches 1 (ṡ + s̈ τ_f, or 0 when it came to rest). Status ``finished`` only if
end_speed <= :data:`~opvc_codegen.status.END_SPEED_TOL` (1e-3 1/s), otherwise ``overran_end``
(T is still the crossing time; the table flags it). With the terminal stop (the default) a run
reaches s = 1 at rest unless its bounds (6) forbid the stop's deceleration there; with the paper's
law alone ṡ² lags ṡ_r² → 0 and the run arrives at a small ṡ > 0. Then the loop keeps simulating
``settle_time`` (0.5 s) with q_r = f(1), q̇_r = q̈_r = 0 and records ``settle_emax_mm``, the largest
tip error against p(1) in that window (the overshoot of a reference that arrived moving); the window enters
neither T nor ``rmse_mm``/``emax_mm``, nor the traces. The settle steps use the same sensors, fault
handling, law and plant; ``sensor_faults`` counts the held steps of the path and of this window.

A run that does not finish within ``t_max`` (default 5·T_nominal + 10 s: long enough for the
paper's adaptive gain k_γ = 1900, which on this setup scales the path down to γ ≈ 0.25 and makes the
task about four times slower) ends with status ``did_not_finish`` (no settle window); so does a stall, detected early:
ṡ = 0 for ``stall_time`` (default 0.5 s) of consecutive steps away from the end (with ṡ = 0 the path
state, and with it u of (13)/(14) and γ, cannot change unless the online bounds force s̈ > 0). A non-finite state, torque or s̈ (or a plant
:class:`~opvc_codegen.errors.SimulationError`) stops the run with status ``diverged``; the message
names t and s (``raise_on_divergence=True`` raises :class:`SimulationError` instead). So does a
divergence in the settle window (:func:`settle_divergence`): a run never raises for it, so that a
job of many runs (reproduce, the k_γ search, a sweep) writes every other row.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from opvc_codegen.errors import InputShapeError, ScenarioError, SimulationError
from opvc_codegen.pipeline import OfflineResult
from opvc_codegen.scenario import AdaptiveParams, PvcParams
from opvc_codegen.status import END_SPEED_TOL, QpStatus, RunStatus

from opvc_runtime.simulation.metrics import SimResult
from opvc_runtime.control.params import DT, StepParams, run_step_params, validate_params
from opvc_runtime.control.reference import make_generator

#: ``engine`` of :func:`simulate`: the compiled step (opvc_runtime.control.step_engine, generated C) or this
#: module's Python implementation, the reference
ENGINES = ("c", "python")


#: The offline result as the online side reads it: one type (opvc_codegen.pipeline.OfflineResult).
OfflineData = OfflineResult


def scenario_params(scenario, method: str) -> PvcParams:
    """The parameters of ``method`` that a :class:`~opvc_codegen.scenario.Scenario` sets."""
    return scenario.params(method)


def make_plant(offline: OfflineResult, mass_scale: float | None = None):
    """The DART plant of the scenario's true robot: ``[true_model]`` (mass scale, payload,
    per-link error, friction with its shape and error, armature, torque rate limit, sub-steps)
    and ``[controller] delay_steps``, on the scenario's robot (the nominal model's description:
    same URDF, same locked joints)."""
    return scenario_plant(offline.scenario, offline.robot, mass_scale)


def scenario_plant(scenario, robot, mass_scale: float | None = None):
    """:func:`make_plant` from a :class:`~opvc_codegen.scenario.Scenario` and its nominal
    :class:`~opvc_codegen.model.RobotModel` (``pipeline.build_robots``), before any offline work."""
    from opvc_runtime.simulation.plant import RobotPlant

    sc = scenario
    desc = getattr(robot, "description", None)
    return RobotPlant(
        mass_scale=float(sc.mass_scale) if mass_scale is None else mass_scale,
        payload_kg=float(sc.payload_kg),
        payload_com=np.asarray(sc.payload_com, float),
        tau_max=np.asarray(robot.limits.tau_max, float),
        link_mass_error=sc.link_mass_error,
        link_seed=sc.link_seed,
        viscous_friction=sc.viscous_friction,
        coulomb_friction=sc.coulomb_friction,
        delay_steps=sc.delay_steps,
        coulomb_velocity=sc.coulomb_velocity,
        armature=sc.armature,
        robot="panda" if desc is None else desc,
        friction_model=sc.friction_model,
        friction_offset=sc.friction_offset,
        friction_error=sc.friction_error,
        friction_seed=sc.friction_seed,
        torque_rate_limit=sc.torque_rate_limit,
        substeps=sc.substeps,
    )


def make_law(offline: OfflineResult):
    """The control law of ``[controller]`` on the nominal model; (37)'s F̂ is the controller's own
    friction model (:func:`opvc_codegen.scenario.controller_friction`), never the plant's."""
    return scenario_law(offline.scenario, offline.robot)


def scenario_law(scenario, robot):
    """:func:`make_law` from a :class:`~opvc_codegen.scenario.Scenario` and its nominal
    :class:`~opvc_codegen.model.RobotModel`, before any offline work."""
    from opvc_codegen.scenario import controller_friction

    from opvc_runtime.control.controller import make_control_law

    sc = scenario
    fv, fc, vs = controller_friction(sc)
    return make_control_law(robot, sc.law, omega0=float(sc.omega0), kq=sc.kq, kd=sc.kd,
                            viscous_friction=fv, coulomb_friction=fc, coulomb_velocity=vs,
                            friction_compensation=sc.friction_compensation)


def make_sensors(offline: OfflineResult):
    """The ``[sensors]`` measurement model (seeded; restarted per run)."""
    from opvc_runtime.simulation.sensors import SensorModel

    sc = offline.scenario
    return SensorModel(sc.q_noise_std, sc.dq_noise_std, sc.sensor_seed, sc.dropout,
                       n=int(np.asarray(offline.tau_max).shape[0]))


def make_reference(offline: OfflineResult, method: str,
                   params: StepParams | PvcParams | Mapping[str, Any] | None = None,
                   *, solver=None, dt: float = DT, law=None):
    """The reference generator of ``method`` wired to ``offline`` (profile, limits, w(s)) and to
    the control law in force (``law``, default :func:`make_law`); ``params``: the run's
    :class:`StepParams` (:func:`run_step_params`), or the method's parameters with the period ``dt``."""
    sp = params if isinstance(params, StepParams) else run_step_params(offline, method, params, dt)
    kw: dict[str, Any] = {"law": make_law(offline) if law is None else law}
    if method in ("opvc", "opvc_robust"):
        kw["weighting"] = horizon_weighting(offline, sp.params.w_low, sp.params.w_high)
        if solver is not None:
            kw["solver"] = solver
    return make_generator(method, offline.robot, offline.joint_path, offline.profile, sp, **kw)


def horizon_weighting(offline: OfflineResult, w_low: float, w_high: float) -> Callable[[Any], np.ndarray]:
    """w(s) of eq. (33), ``offline.weighting(s, w_low, w_high)`` bit for bit, for the 1 kHz loop:
    the closed intervals where w = w_high (``offline.w_high_intervals``, the same a − before and
    b + after) are read once, and a 1-D s (the horizon s_k) is tested in Python floats."""
    wfun = offline.weighting
    if type(offline).weighting is not OfflineResult.weighting:  # a custom rule: as it is
        return lambda s_arr: wfun(s_arr, w_low, w_high)
    iv = offline.w_high_intervals
    w_low, w_high = float(w_low), float(w_high)

    def w(s_arr) -> np.ndarray:
        if type(s_arr) is not np.ndarray or s_arr.ndim != 1:
            return np.asarray(wfun(s_arr, w_low, w_high), float)
        out = []
        for x in s_arr.tolist():
            wk = w_low
            for a, b in iv:
                if a <= x <= b:
                    wk = w_high
                    break
            out.append(wk)
        return np.array(out)

    return w


def _crossing_time(s: float, sd: float, sdd: float, dt: float) -> float:
    """Smallest τ in (0, dt] with s + sd τ + ½ sdd τ² = 1 (exists when the step passes 1)."""
    rem = 1.0 - s
    if rem <= 0.0:
        return 0.0
    if abs(sdd) < 1e-12:
        return min(rem / sd, dt) if sd > 0 else dt
    disc = sd * sd + 2.0 * sdd * rem
    if disc < 0.0:  # (s̈ < 0) the step stops at s = 1 to rounding, the terminal stop's aim: its time
        return min(sd / -sdd, dt)
    # numerically stable root of ½ sdd τ² + sd τ − rem = 0
    tau = 2.0 * rem / (sd + math.sqrt(disc))
    return min(max(tau, 0.0), dt)


def end_of_path(t: float, s: float, sd: float, sdd: float, dt: float):
    """The step that passes s = 1: (T, end_speed, status, message) of the honest end.

    ``finished`` only if ṡ at the crossing is at most ``END_SPEED_TOL``, else ``overran_end``.
    """
    tau_c = _crossing_time(s, sd, sdd, dt)
    end_speed = max(sd + sdd * tau_c, 0.0)
    if end_speed <= END_SPEED_TOL:
        return t + tau_c, end_speed, RunStatus.FINISHED, "reached s = 1"
    return (t + tau_c, end_speed, RunStatus.OVERRAN_END,
            f"reached s = 1 still moving: ṡ = {end_speed:.4g} 1/s > {END_SPEED_TOL:g}")


def path_errors(offline: OfflineResult, s_tr: np.ndarray, tip: np.ndarray, diverged: bool):
    """(p_ref, tip error) of a trace: p(s) at its samples (n, 3) and |tip − p(s)| (m); for a
    diverged run the non-finite errors are dropped (the engines share this)."""
    n = s_tr.shape[0]
    if not n:
        return np.zeros((0, 3)), np.zeros(0)
    p_ref = np.asarray(offline.path.p(s_tr), float).reshape(n, 3)
    err = np.linalg.norm(tip - p_ref, axis=1)
    if diverged and not np.isfinite(err).all():
        err = err[np.isfinite(err)]
    return p_ref, err


def simulate(
    offline: OfflineResult,
    method: str,
    params: PvcParams | Mapping[str, Any] | None = None,
    *,
    label: str | None = None,
    plant=None,
    mass_scale: float | None = None,
    solver=None,
    t_max: float | None = None,
    stall_time: float = 0.5,
    end_tol: float = 1e-5,
    settle_time: float = 0.5,
    raise_on_divergence: bool = False,
    dt: float = DT,
    engine: str = "c",
) -> SimResult:
    """Run one closed-loop simulation; see the module docstring for the exact semantics.

    ``params``: the method's :class:`~opvc_codegen.scenario.PvcParams` (or a mapping of its
    fields, overlaid on the defaults);
    ``plant`` may be an existing :class:`~opvc_runtime.simulation.plant.PandaPlant` to reuse (it is reset);
    ``mass_scale`` overrides the offline data's plant mass scale when a new plant is built.
    The law, sensors and plant come from ``offline.scenario`` (:func:`make_law`,
    :func:`make_sensors`, :func:`make_plant`).

    ``engine``: ``"c"`` (default) runs the compiled step (:func:`opvc_runtime.control.step_engine.
    simulate_compiled`: the same semantics and result, agreement tested in tests/test_step.py);
    where it cannot (:func:`~opvc_runtime.control.step_engine.compiled_support`: a method without
    compiled kernel, a controller model other than the compiled Panda, a ``solver`` object) this
    Python implementation runs and ``extra["engine_note"]`` says why. ``"python"``: always this implementation, the reference.
    ``extra["engine"]`` records which ran.
    """
    if engine not in ENGINES:
        raise ScenarioError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    note = None
    if engine == "c":
        from opvc_runtime.control.step_engine import compiled_support, simulate_compiled

        note = compiled_support(offline, method, validate_params(method, params), solver)
        if note is None:
            return simulate_compiled(offline, method, params, label=label, plant=plant,
                                     mass_scale=mass_scale, t_max=t_max, stall_time=stall_time,
                                     end_tol=end_tol, settle_time=settle_time,
                                     raise_on_divergence=raise_on_divergence, dt=dt)
    from opvc_runtime.simulation.sensors import HoldLastValid

    params = validate_params(method, params)
    tau_max = np.asarray(offline.tau_max, float)
    if plant is None:
        plant = make_plant(offline, mass_scale)
    law = make_law(offline)
    gen = make_reference(offline, method, params, solver=solver, dt=dt, law=law)
    sensor = make_sensors(offline)
    if t_max is None:
        t_max = 5.0 * float(offline.T_nominal) + 10.0
    n_max = int(math.ceil(t_max / dt))
    n_stall = max(1, int(round(stall_time / dt)))
    nj = tau_max.shape[0]
    split = _rate_limited(plant)

    # ---- preallocated traces (n_max steps + final sample)
    m = n_max + 1
    T_t = np.zeros(m); T_s = np.zeros(m); T_sd = np.zeros(m); T_sdd = np.zeros(m)  # noqa: E702
    T_u = np.zeros(m); T_g = np.ones(m); T_gh = np.full(m, np.nan)  # noqa: E702
    T_x = np.full(m, np.nan); T_qs = np.full(m, -1, np.int8)  # noqa: E702
    T_lo = np.full(m, np.nan); T_hi = np.full(m, np.nan)  # noqa: E702
    T_inv = np.zeros(m, bool); T_sat = np.zeros(m, bool)  # noqa: E702
    T_tau = np.zeros((m, nj)); T_tap = np.zeros((m, nj)); T_q = np.zeros((m, nj))  # noqa: E702
    T_tip = np.zeros((m, 3))
    qs_code = {QpStatus.OPTIMAL: 0, QpStatus.INFEASIBLE: 1, QpStatus.INVALID_INPUT: 2}

    s = 0.0
    sd = 0.0
    f0, _, _ = gen.path(0.0)
    plant.reset(np.asarray(f0, float).copy())
    guard = HoldLastValid(plant.q, plant.dq, n=nj)  # the known start state: the first valid one
    fb_held = law.feedback(plant.q, plant.dq, np.asarray(f0, float), np.zeros(nj))
    status = RunStatus.DID_NOT_FINISH
    message = f"did not reach s = 1 within t_max = {t_max:.2f} s"
    T = None
    end_speed: float | None = None
    zero_run = 0
    i = 0
    n = 0  # samples written
    wall0 = time.perf_counter()
    try:
        for i in range(n_max):
            t = i * dt
            q_true = plant.q
            q, dq = guard(*sensor.measure(q_true, plant.dq))  # never NaN (held, counted)
            f, f1, f2 = gen.path(s)
            dq_r = f1 * sd
            if guard.fault:  # the held measurement's error signal, not a stale q against a new q_r
                fb = fb_held
            else:
                fb = fb_held = law.feedback(q, dq, f, dq_r)
            sdd = gen.step(t, s, sd, q, dq, fb, f1, f2)
            if not math.isfinite(sdd):
                raise SimulationError(f"non-finite path acceleration s̈ = {sdd}")
            ddq_r = f1 * sdd + f2 * (sd * sd)
            tau = law.torque_from_feedback(q, dq, ddq_r, fb)
            T_t[i] = t; T_s[i] = s; T_sd[i] = sd; T_sdd[i] = sdd; T_u[i] = gen.u  # noqa: E702
            T_g[i] = gen.gamma; T_gh[i] = gen.gamma_hat; T_x[i] = gen.x_opt  # noqa: E702
            if gen.qp_status:
                T_qs[i] = qs_code.get(gen.qp_status, 3)
            T_lo[i] = gen.lo; T_hi[i] = gen.hi; T_inv[i] = gen.inverted  # noqa: E702
            T_tau[i] = tau; T_q[i] = q_true  # noqa: E702
            T_tip[i] = plant.tip_position()
            n = i + 1
            T_sat[i] = plant.step(tau, law.robot_torque(q, dq)) if split else plant.step(tau)
            T_tap[i] = plant.tau_applied
            # ---- integrate the path state
            sd_new = sd + sdd * dt
            if sd_new < 0.0:
                t_stop = sd / -sdd  # in [0, dt)
                s_new = s + 0.5 * sd * t_stop
                sd_new = 0.0
            else:
                t_stop = dt
                s_new = s + sd * dt + 0.5 * sdd * dt * dt
            if s_new >= 1.0:
                T, end_speed, status, message = end_of_path(t, s, sd, sdd, dt)
                s, sd = 1.0, 0.0
                break
            if sd_new == 0.0 and 1.0 - s_new <= end_tol:
                T = t + t_stop
                end_speed = 0.0
                status = RunStatus.FINISHED
                message = f"came to rest {1.0 - s_new:.2e} before s = 1 (within end_tol)"
                s, sd = 1.0, 0.0
                break
            if not (math.isfinite(s_new) and math.isfinite(sd_new)):
                raise SimulationError(f"non-finite path state s = {s_new}, ṡ = {sd_new}")
            s, sd = s_new, sd_new
            if sd == 0.0:
                zero_run += 1
                if zero_run >= n_stall:
                    message = (f"stalled: ṡ = 0 for {stall_time:.2f} s at s = {s:.4f} "
                               f"(t = {t + dt:.3f} s)")
                    break
            else:
                zero_run = 0
        # final sample: state after the last step
        T_t[n] = T if T is not None else n * dt
        T_s[n] = s; T_sd[n] = sd  # noqa: E702
        T_sdd[n] = T_sdd[n - 1]; T_u[n] = T_u[n - 1]; T_g[n] = gen.gamma  # noqa: E702
        T_gh[n] = T_gh[n - 1]; T_x[n] = T_x[n - 1]; T_qs[n] = T_qs[n - 1]  # noqa: E702
        T_lo[n] = T_lo[n - 1]; T_hi[n] = T_hi[n - 1]; T_inv[n] = T_inv[n - 1]  # noqa: E702
        T_tau[n] = T_tau[n - 1]; T_tap[n] = T_tap[n - 1]; T_sat[n] = T_sat[n - 1]  # noqa: E702
        T_q[n] = plant.q
        T_tip[n] = plant.tip_position()
        n += 1
    except (SimulationError, InputShapeError, FloatingPointError, np.linalg.LinAlgError) as exc:
        t_fail = i * dt
        status = RunStatus.DIVERGED
        message = f"diverged at t = {t_fail:.3f} s, s = {s:.4f}: {exc}"
        if raise_on_divergence:
            raise SimulationError(message) from exc
        T = None  # the n samples written so far are complete and finite
        end_speed = None
    wall = time.perf_counter() - wall0
    saturated_steps = int(plant.saturated_steps)
    rate_limited_steps = int(getattr(plant, "rate_limited_steps", 0))
    steps = int(plant.steps)
    settle_emax_mm = None
    if end_speed is not None:  # the reference reached s = 1: hold q_r = f(1) and watch the tip
        try:
            settle_emax_mm = _settle(plant, law, gen, offline, settle_time, dt, sensor, guard)
        except (SimulationError, InputShapeError, FloatingPointError, np.linalg.LinAlgError) as exc:
            status, message = settle_divergence(message, plant.time, exc)
            if raise_on_divergence:
                raise SimulationError(message) from exc

    sl = slice(0, n)
    s_tr = T_s[sl].copy()
    tip = T_tip[sl].copy()
    p_ref, err = path_errors(offline, s_tr, tip, status == RunStatus.DIVERGED)
    return SimResult(
        label=label or method,
        method=method,
        params=params,
        status=status,
        message=message,
        T=T,
        T_nominal=float(offline.T_nominal),
        T_true=float(offline.T_true),
        wall_time_s=wall,
        inversions=list(gen.inversions),
        saturated_steps=saturated_steps,
        t=T_t[sl].copy(), s=s_tr, sd=T_sd[sl].copy(), sdd=T_sdd[sl].copy(), u=T_u[sl].copy(),
        gamma=T_g[sl].copy(), gamma_hat=T_gh[sl].copy(), x_opt=T_x[sl].copy(),
        qp_status=T_qs[sl].copy(), lo=T_lo[sl].copy(), hi=T_hi[sl].copy(),
        inverted=T_inv[sl].copy(), tau_cmd=T_tau[sl].copy(), tau_applied=T_tap[sl].copy(),
        saturated=T_sat[sl].copy(), q=T_q[sl].copy(), tip=tip, p_ref=p_ref, tip_error=err,
        tau_max=tau_max.copy(),
        end_speed=end_speed,
        settle_emax_mm=settle_emax_mm,
        sensor_faults=int(guard.sensor_faults),
        rate_limited_steps=rate_limited_steps,
        extra={"engine": "python", **({"engine_note": note} if note else {}), "steps": steps, **gen.result_extra()},
    )


def _rate_limited(plant) -> bool:
    """The plant rate-limits the user's torque: give it the part the robot adds itself
    (``law.robot_torque`` at the measurement the law used; :mod:`opvc_runtime.simulation.plant`)."""
    return getattr(plant, "torque_rate_limit", None) is not None


def settle_divergence(path_message: str, t: float, exc: BaseException) -> tuple[RunStatus, str]:
    """(status, message) of a run that reached s = 1 and then diverged in the settle window: the
    run is ``diverged`` (T, end ṡ and the path's samples stay in the result; the table blanks
    them as for every run that is not finished/overran_end), the message says both."""
    why = str(exc).removeprefix("settle window after the end: ")  # the compiled engine's wording
    return RunStatus.DIVERGED, (f"diverged in the settle window after the end (t = {t:.3f} s): "
                                f"{why}; the path itself: {path_message}")


def failed_result(offline: OfflineResult, method: str, params, label: str, status: str,
                  message: str) -> SimResult:
    """The result of a run that produced no samples (it raised before or outside the loop, or was
    not run): ``status`` (``diverged``, ``rejected``) and ``message``, empty traces, no metrics."""
    nj = int(np.asarray(offline.tau_max).shape[0])
    e1, e2 = np.zeros(0), np.zeros((0, nj))
    return SimResult(
        label=label, method=method, params=params, status=status, message=message, T=None,
        T_nominal=float(offline.T_nominal), T_true=float(offline.T_true), wall_time_s=0.0,
        inversions=[], saturated_steps=0, t=e1, s=e1, sd=e1, sdd=e1, u=e1, gamma=e1,
        gamma_hat=e1, x_opt=e1, qp_status=np.zeros(0, np.int8), lo=e1, hi=e1,
        inverted=np.zeros(0, bool), tau_cmd=e2, tau_applied=e2, saturated=np.zeros(0, bool),
        q=e2, tip=np.zeros((0, 3)), p_ref=np.zeros((0, 3)), tip_error=e1,
        tau_max=np.asarray(offline.tau_max, float).copy())


def _settle(plant, law, gen, offline, settle_time: float, dt: float, sensor, guard) -> float:
    """Max tip error (mm) against p(1) while holding q_r = f(1), q̇_r = q̈_r = 0 for ``settle_time``.

    The plant continues from its state at the end of the path (it overshoots if it arrived
    moving), measured and controlled as on the path (``sensor``, ``guard``, ``law``); the window
    enters no other metric (T, rmse_mm, emax_mm are those of the path). The error is the true tip's.
    """
    f_end, _, _ = gen.path(1.0)
    p_end = np.asarray(offline.path.p(np.array([1.0])), float).reshape(3)
    zero = np.zeros_like(f_end)
    emax = float(np.linalg.norm(plant.tip_position() - p_end))
    fb = law.feedback(guard.last_q, guard.last_dq, f_end, zero)
    split = _rate_limited(plant)
    for _ in range(int(round(settle_time / dt))):
        q, dq = guard(*sensor.measure(plant.q, plant.dq))
        if not guard.fault:  # a held step keeps the last valid error signal (module docstring)
            fb = law.feedback(q, dq, f_end, zero)
        tau = law.torque_from_feedback(q, dq, zero, fb)
        plant.step(tau, law.robot_torque(q, dq)) if split else plant.step(tau)
        emax = max(emax, float(np.linalg.norm(plant.tip_position() - p_end)))
    return emax * 1e3


def build_offline(scenario="cylinder", overrides: Mapping[str, Any] | None = None) -> OfflineResult:
    """Run the offline pipeline of a scenario (name, TOML path or Scenario), with optional
    ``{"section.key": value}`` overrides (:func:`~opvc_codegen.scenario.apply_overrides`); once per
    process and scenario (:func:`~opvc_codegen.pipeline.cached_offline`: do not mutate the result)."""
    from opvc_codegen.pipeline import cached_offline
    from opvc_codegen.scenario import Scenario, apply_overrides, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return cached_offline(apply_overrides(sc, overrides or {}))


def min_inversion_free_k_gamma(
    offline: OfflineResult,
    candidates: Sequence[float] = (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0,
                                   30.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 1900.0),
    params: AdaptiveParams | Mapping[str, Any] | None = None,
    plant=None,
    progress: Callable[[float, SimResult], None] | None = None,
    engine: str = "c",
) -> tuple[float | None, list[tuple[float, SimResult]]]:
    """The paper's tuning of the adaptive law: raise k_γ from 0 until no bound inversion occurs.

    Runs ``adaptive`` for each candidate in increasing order and stops at the first run that
    reaches s = 1 (``finished`` or ``overran_end``: the end speed is reported, not searched on)
    without inversions. Returns (that k_γ or None, [(k_γ, result), ...] of every run tried).
    """
    plant = plant if plant is not None else make_plant(offline)
    tried: list[tuple[float, SimResult]] = []
    base = validate_params("adaptive", params)
    for k in sorted(float(c) for c in candidates):
        p = replace(base, k_gamma=k)
        r = simulate(offline, "adaptive", p, plant=plant, label=f"adaptive_k{k:g}", engine=engine)
        tried.append((k, r))
        if progress is not None:
            progress(k, r)
        if r.reached_end and r.bound_inversions == 0:
            return k, tried
    return None, tried
