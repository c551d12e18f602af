"""The closed loop at 1 kHz: one skeleton for both engines, a step back-end and a DART plant.

One control step i (t = i·dt, dt = 1 ms), from the path state (s, ṡ) and the plant's true (q, q̇):

0. measurement (``[sensors]``, :class:`~opvc_runtime.simulation.sensors.SensorModel`, when
   active): (q_m, q̇_m) = true state + white noise, all-NaN on a lost step; otherwise the
   measurement is the true state;
1. the step back-end (:mod:`opvc_runtime.simulation.backends`: the compiled step or the Python
   reference) holds the last valid measurement, computes the law's feedback, s̈ of the method,
   τ of the law and the path state after the step (eq. 7), writes its row of the trace and
   reports an event;
2. the plant (:class:`~opvc_runtime.simulation.plant.RobotPlant`) takes the command: an
   :attr:`~opvc_runtime.simulation.plant.RobotPlant.ideal` plant with an exact measurement and
   a back-end that clips (the compiled step) through
   :meth:`~opvc_runtime.simulation.plant.RobotPlant.step_ideal`, every other through
   :meth:`~opvc_runtime.simulation.plant.RobotPlant.step` under the unclipped command (its own
   rate limit, delay, clipping, friction, armature and saturation count).

The tip error metrics and the ``q`` trace are the *true* plant state, never the measurement; the
tips are computed after the run from the joint trace by forward kinematics (the plant's geometry
is the nominal model's URDF: mass errors and payload move no frame). Determinism: the sensor
streams are seeded by ``[sensors] seed`` and restarted every run.

Start: at rest on the path, plant reset to q = f(0), q̇ = 0, (s, ṡ) = (0, 0).

End (so that T is well defined and no acceleration jump enters the error metrics): the path ends
on the step at which

* s⁺ >= 1: T = t + τ_f with τ_f ∈ (0, dt] the exact crossing time of s + ṡ τ + ½ s̈ τ² = 1; or
* the reference comes to rest (ṡ⁺ = 0) within ``end_tol`` (1e-5) of the end: T = t + (stopping
  time within the step). This is the creeping approach: ṡ_r → 0 as s → 1, and when ṡ² approaches
  ṡ_r² from below ṡ reaches 0 a hair before s = 1, after which (13) would hold it there. The
  generators' end-of-path rule (the terminal stop, or with ``[pvc] terminal_stop = false`` the
  guard that never brakes harder than u = −ṡ²/(2(1 − s))) makes this case rare.

Either way s is then clamped to 1 and ṡ to 0: the final sample is the plant state after that last
step against p(1); no step of the path is taken with the clamped state.

Honest end: ``end_speed`` is ṡ at the instant s reaches 1 (ṡ + s̈ τ_f, or 0 when it came to rest).
Status ``finished`` only if end_speed <= :data:`~opvc_codegen.status.END_SPEED_TOL` (1e-3 1/s),
otherwise ``overran_end`` (T is still the crossing time; the table flags it). After the end the
loop keeps simulating ``settle_time`` (0.5 s) with q_r = f(1), q̇_r = q̈_r = 0 and records
``settle_emax_mm``, the largest tip error against p(1) in that window (the overshoot of a
reference that arrived moving); the window enters neither T nor ``rmse_mm``/``emax_mm``, nor the
traces. The settle steps use the same sensors, fault handling, law and plant; ``sensor_faults``
counts the held steps of the path and of this window.

A run that does not finish within ``t_max`` (default 5·T_nominal + 10 s: long enough for the
paper's adaptive gain k_γ = 1900, which on this setup makes the task about four times slower)
ends with status ``did_not_finish`` (no settle window); so does a stall: ṡ = 0 for
``stall_time`` (0.5 s) of consecutive steps away from the end. A non-finite s̈, torque or state
(or a plant :class:`~opvc_codegen.errors.SimulationError`) stops the run with status
``diverged``, naming t and s (``raise_on_divergence=True`` raises instead); so does a divergence
in the settle window: a run never raises for it otherwise, so that a job of many runs
(reproduce, the k_γ search, a sweep) writes every other row.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from opvc_codegen import step as sc
from opvc_codegen.defaults import CONTROL_DT, SETTLE_TIME, STALL_TIME
from opvc_codegen.errors import InputShapeError, SimulationError
from opvc_codegen.status import END_SPEED_TOL, RunStatus

from opvc_runtime.control import step_engine as se
from opvc_runtime.simulation.backends import StepBackend
from opvc_runtime.simulation.metrics import SimResult
from opvc_runtime.simulation.sensors import SensorModel

#: the exceptions of a step or the plant that mean the run diverged
DIVERGENCE_ERRORS = (SimulationError, InputShapeError, FloatingPointError, np.linalg.LinAlgError)
#: events of a step that stop the run before its plant step
_STOP_BEFORE_PLANT = (sc.EVENT_DIVERGED, sc.EVENT_PLANT)


class Plant(Protocol):
    """What the closed loop needs of a plant (:class:`~opvc_runtime.simulation.plant.RobotPlant`)."""

    ideal: bool                     #: :meth:`step_ideal` is its step (no joint dynamics, delay ...)
    torque_rate_limit: np.ndarray | None  #: set: :meth:`step` also takes what the robot adds
    time: float                     #: its clock (s)
    steps: int                      #: steps since :meth:`reset`
    saturated_steps: int            #: of those, steps whose command was clipped
    rate_limited_steps: int         #: of those, steps the rate limit changed

    @property
    def q(self) -> np.ndarray: ...

    @property
    def dq(self) -> np.ndarray: ...

    @property
    def tau_applied(self) -> np.ndarray: ...

    def reset(self, q0, dq0=None) -> None: ...

    def step(self, tau_cmd, tau_robot=None) -> bool:
        """Clip, apply for one dt; True if saturated."""

    def step_ideal(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """One dt under a torque already within the limits: the new (q, q̇)."""


def default_t_max(T_nominal: float) -> float:
    """The run's time limit: 5·T_nominal + 10 s (module docstring)."""
    return 5.0 * float(T_nominal) + 10.0


def stall_steps(stall_time: float, dt: float = CONTROL_DT) -> int:
    """The stall time in steps (at least one)."""
    return max(1, int(round(stall_time / dt)))


@dataclass
class Segment:
    """The steps of one :func:`run_segment`: the trace (row n left for the final sample), the
    rows taken with their plant step (``n``), the last step attempted (``i``), its event and the
    divergence message (None: none)."""

    trace: np.ndarray
    n: int
    i: int
    event: int
    diverged: str | None


def _event_message(ev: int, row: np.ndarray, lay) -> str | None:
    if ev == sc.EVENT_DIVERGED:
        return "non-finite path acceleration or torque"
    if ev == sc.EVENT_PLANT:
        return "non-finite plant state"
    if ev == sc.EVENT_STATE:
        return f"non-finite path state s = {row[lay.OUT['s_next'][0]]}, ṡ = {row[lay.OUT['sd_next'][0]]}"
    return None


def run_segment(backend: StepBackend, plant: Plant, sensor: SensorModel | None, n_max: int) -> Segment:
    """At most ``n_max`` steps of ``backend`` on ``plant`` from its state (module docstring);
    stops on the first event. ``sensor``: the measurement model (None or inactive: exact)."""
    lay, nj = backend.lay, backend.lay.nj
    trace = np.zeros((n_max + 1, lay.NOUT))
    step = backend.bind(trace)
    qv, dqv = backend.q, backend.dq
    qv[:] = plant.q
    dqv[:] = plant.dq
    o_tau, o_app, o_sat = lay.OUT["tau"][0], lay.OUT["tau_applied"][0], lay.OUT["saturated"][0]
    measured = sensor is not None and sensor.active
    ev, i, n, diverged = 0, -1, 0, None
    try:
        if backend.clips and plant.ideal and not measured:
            cmd, step_ideal = backend.cmd, plant.step_ideal
            for i in range(n_max):
                ev = step(i)
                if ev and ev in _STOP_BEFORE_PLANT:
                    break
                q, dq = step_ideal(cmd)
                qv[:] = q
                dqv[:] = dq
                n = i + 1
                if ev:
                    break
            plant.saturated_steps += int(trace[:n, o_sat].sum())
            if n and not (np.isfinite(qv).all() and np.isfinite(dqv).all()):
                raise SimulationError(f"simulation diverged at t = {plant.time:.3f} s: q = {qv}, dq = {dqv}")
        else:
            tau_cmd = trace[:, o_tau:o_tau + nj]
            qm, dqm = backend.q_m, backend.dq_m
            split = plant.torque_rate_limit is not None  # the plant limits the user's part
            robot_torque, plant_step = backend.robot_torque, plant.step
            for i in range(n_max):
                if measured:
                    a, b = sensor.measure(qv, dqv)
                    qm[:] = a
                    dqm[:] = b
                ev = step(i)
                if ev and ev in _STOP_BEFORE_PLANT:
                    break
                n = i + 1  # the row is a sample even if the plant step fails
                trace[i, o_app:o_app + nj] = 0.0
                trace[i, o_sat] = plant_step(tau_cmd[i], robot_torque()) if split else plant_step(tau_cmd[i])
                trace[i, o_app:o_app + nj] = plant.tau_applied
                qv[:] = plant.q
                dqv[:] = plant.dq
                if ev:
                    break
    except DIVERGENCE_ERRORS as exc:
        diverged = str(exc)
    if diverged is None:
        diverged = _event_message(ev, trace[max(i, 0)], lay)
    return Segment(trace, n, i, ev, diverged)


def crossing_time(s: float, sd: float, sdd: float, dt: float) -> float:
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
    tau_c = crossing_time(s, sd, sdd, dt)
    end_speed = max(sd + sdd * tau_c, 0.0)
    if end_speed <= END_SPEED_TOL:
        return t + tau_c, end_speed, RunStatus.FINISHED, "reached s = 1"
    return (t + tau_c, end_speed, RunStatus.OVERRAN_END,
            f"reached s = 1 still moving: ṡ = {end_speed:.4g} 1/s > {END_SPEED_TOL:g}")


def settle_divergence(path_message: str, t: float, why: str) -> tuple[RunStatus, str]:
    """(status, message) of a run that reached s = 1 and then diverged in the settle window: the
    run is ``diverged`` (T, end ṡ and the path's samples stay in the result; the table blanks
    them as for every run that is not finished/overran_end), the message says both."""
    return RunStatus.DIVERGED, (f"diverged in the settle window after the end (t = {t:.3f} s): "
                                f"{why}; the path itself: {path_message}")


def path_errors(offline, s_tr: np.ndarray, tip: np.ndarray, diverged: bool):
    """(p_ref, tip error) of a trace: p(s) at its samples (n, 3) and |tip − p(s)| (m); for a
    diverged run the non-finite errors are dropped."""
    n = s_tr.shape[0]
    if not n:
        return np.zeros((0, 3)), np.zeros(0)
    p_ref = np.asarray(offline.path.p(s_tr), float).reshape(n, 3)
    err = np.linalg.norm(tip - p_ref, axis=1)
    if diverged and not np.isfinite(err).all():
        err = err[np.isfinite(err)]
    return p_ref, err


def _settle(backend: StepBackend, plant: Plant, sensor: SensorModel | None, offline, settle_time: float,
            dt: float) -> tuple[float, int, str | None]:
    """(largest tip error against p(1) in mm, lost measurements, divergence message or None) of
    the settle window: q_r = f(1), q̇_r = q̈_r = 0 for ``settle_time`` from the plant's state at
    the end of the path; the error is the true tip's, from the joint trace."""
    backend.settle(True)
    try:
        seg = run_segment(backend, plant, sensor, int(round(settle_time / dt)))
    finally:
        backend.settle(False)
    O, nj, n = backend.lay.OUT, backend.lay.nj, seg.n
    faults = int(seg.trace[:n, O["fault"][0]].sum())
    if seg.diverged is not None:
        return math.nan, faults, seg.diverged
    qs = np.vstack([seg.trace[:n, O["q"][0]:O["q"][0] + nj], backend.q[None, :]])
    p_end = np.asarray(offline.path.p(np.array([1.0])), float).reshape(3)
    err = np.linalg.norm(backend.tip_positions(qs) - p_end, axis=1)
    return float(err.max()) * 1e3, faults, None


def closed_loop(offline, backend: StepBackend, plant: Plant, sensor: SensorModel | None, *, method: str,
                params, label: str | None = None, t_max: float | None = None, stall_time: float = STALL_TIME,
                settle_time: float = SETTLE_TIME, raise_on_divergence: bool = False, dt: float = CONTROL_DT,
                extra: dict | None = None) -> SimResult:
    """One closed-loop run of ``backend`` on ``plant`` (module docstring): start, path, end or
    stall or divergence, final sample, settle window, the :class:`SimResult`. The back-end's end
    tolerance and stall steps are its own (it classifies the events); ``stall_time`` is for the
    message. ``extra`` goes into ``SimResult.extra`` (the engine)."""
    t_max = default_t_max(offline.T_nominal) if t_max is None else t_max
    n_max = int(math.ceil(t_max / dt))
    plant.reset(backend.start_configuration())
    backend.start(plant.q, plant.dq, measured=sensor is not None and sensor.active)
    if sensor is not None:
        sensor.reset()
    wall0 = time.perf_counter()
    seg = run_segment(backend, plant, sensor, n_max)
    wall = time.perf_counter() - wall0
    lay, nj = backend.lay, backend.lay.nj
    O = lay.OUT
    tr, n, i, ev = seg.trace, seg.n, seg.i, seg.event
    n_path = n
    T = end_speed = None
    status = RunStatus.DID_NOT_FINISH
    message = f"did not reach s = 1 within t_max = {t_max:.2f} s"
    if seg.diverged is not None:
        status = RunStatus.DIVERGED
        s_i = float(tr[i, O["s"][0]]) if i >= 0 else 0.0
        message = f"diverged at t = {i * dt:.3f} s, s = {s_i:.4f}: {seg.diverged}"
        if raise_on_divergence:
            raise SimulationError(message)
    elif n:
        k = n - 1
        row = tr[k]
        t = k * dt
        s, sd, sdd = (float(row[O[c][0]]) for c in ("s", "sd", "sdd"))
        s_f, sd_f = float(row[O["s_next"][0]]), float(row[O["sd_next"][0]])
        if ev == sc.EVENT_END:
            T, end_speed, status, message = end_of_path(t, s, sd, sdd, dt)
            s_f, sd_f = 1.0, 0.0
        elif ev == sc.EVENT_REST:
            T = t + float(row[O["t_stop"][0]])
            end_speed = 0.0
            status = RunStatus.FINISHED
            message = f"came to rest {1.0 - s_f:.2e} before s = 1 (within end_tol)"
            s_f, sd_f = 1.0, 0.0
        elif ev == sc.EVENT_STALL:
            message = f"stalled: ṡ = 0 for {stall_time:.2f} s at s = {s_f:.4f} (t = {t + dt:.3f} s)"
        # the final sample: the state after the last step (its s̈, τ ... those of that step)
        tr[n] = tr[n - 1]
        tr[n, O["s"][0]] = s_f
        tr[n, O["sd"][0]] = sd_f
        tr[n, O["q"][0]:O["q"][0] + nj] = backend.q
        n += 1
    col = se.trace_columns(tr, n, lay)
    faults = int(col["fault"][:n_path].sum())
    saturated_steps, steps = int(plant.saturated_steps), int(plant.steps)
    rate_limited_steps = int(getattr(plant, "rate_limited_steps", 0))
    method_extra = backend.result_extra(tr, n_path)  # the state after the path
    note = method_extra.pop("message_note", None)  # a method's word on the run (opvc_replan's fallback)
    if note:
        message = f"{message}; {note}" if message else note
    settle_emax_mm = None
    if end_speed is not None:  # the reference reached s = 1: hold q_r = f(1) and watch the tip
        settle_emax_mm, more, why = _settle(backend, plant, sensor, offline, settle_time, dt)
        faults += more
        if why is not None:
            settle_emax_mm = None
            status, message = settle_divergence(message, plant.time, why)
            if raise_on_divergence:
                raise SimulationError(message)
    t_tr = np.arange(n) * dt
    if n and status != RunStatus.DIVERGED:
        t_tr[n - 1] = T if T is not None else (n - 1) * dt
    q_tr = col["q"].copy()
    tip = backend.tip_positions(q_tr) if n else np.zeros((0, 3))
    s_tr = col["s"].copy()
    p_ref, err = path_errors(offline, s_tr, tip, status == RunStatus.DIVERGED)
    inversions = [(float(k * dt), float(s_tr[k])) for k in np.flatnonzero(col["inverted_raw"][:n_path] > 0)]
    return SimResult(
        label=label or method, method=method, params=params, status=status, message=message, T=T,
        T_nominal=float(offline.T_nominal), T_true=float(offline.T_true), wall_time_s=wall,
        inversions=inversions, saturated_steps=saturated_steps,
        t=t_tr, s=s_tr, sd=col["sd"].copy(), sdd=col["sdd"].copy(), u=col["u"].copy(),
        gamma=col["gamma"].copy(), gamma_hat=col["gamma_hat"].copy(), x_opt=col["x_opt"].copy(),
        qp_status=col["qp_status"].astype(np.int8), lo=col["lo"].copy(), hi=col["hi"].copy(),
        inverted=col["inverted"] > 0, tau_cmd=col["tau"].copy(), tau_applied=col["tau_applied"].copy(),
        saturated=col["saturated"] > 0, q=q_tr, tip=tip, p_ref=p_ref, tip_error=err,
        tau_max=np.asarray(offline.tau_max, float).copy(), end_speed=end_speed,
        settle_emax_mm=settle_emax_mm, sensor_faults=faults, rate_limited_steps=rate_limited_steps,
        extra={"steps": steps, **method_extra, **(extra or {})})

