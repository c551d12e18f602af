"""The two step back-ends of the closed loop (:mod:`opvc_runtime.simulation.loop`).

A back-end is one method's 1 kHz step with its own state (path state (s, ṡ), γ and the method's
state, the held measurement): :class:`StepBackend` is the protocol the loop uses. Each step reads
the plant state and the measurement from the back-end's buffers (``q``, ``dq``, ``q_m``,
``dq_m``; the loop fills them), writes one output row of the step layout
(:func:`opvc_codegen.step.layout` ``OUT``: τ, the path state before and after the step,
u, γ, the bounds, the flags, the event) into the loop's trace and returns the row's event code
(:data:`opvc_codegen.step.EVENT_NAMES`). The loop owns what the events mean.

* :class:`CompiledBackend`: the generated C step (:class:`~opvc_runtime.control.step_engine.
  CompiledStep`), one foreign call per step that writes the row in place and the clipped
  command; the product.
* :class:`ReferenceBackend`: the Python reference (the generator of
  :mod:`opvc_runtime.control.reference`, the law of :mod:`opvc_runtime.control.controller`,
  :class:`~opvc_runtime.simulation.sensors.HoldLastValid`), the paper's equations as written;
  the oracle of the agreement tests and ``--engine python``.

The Python reference of one step (the order of the compiled step,
:mod:`opvc_codegen.step`): hold last valid (a measurement with a non-finite entry is
replaced by the last valid one and counted, so a NaN never reaches s̈ or τ); f, f', f'' at s,
q̇_r = f' ṡ and the feedback fb of the law, independent of s̈ (on a held step fb is the last valid
step's: the held q is one step old, and comparing it with the advanced q_r would inject a spurious
spike K_q q̇ dt that OPVC's prediction (34) holds over its whole horizon,
tests/test_closed_loop_realism.py); s̈ from the generator; q̈_r = f' s̈ + f'' ṡ², τ of the law
(:func:`reference_step`); then the path state advances with s̈ held over the step (eq. 7,
:func:`advance_path`) and the events are classified (:func:`path_event`).
"""

from __future__ import annotations

import ctypes
import functools
import math
from typing import Callable, Protocol

import numpy as np

from opvc_codegen import step as sc
from opvc_codegen.status import QpStatus

from opvc_runtime.control import step_engine as se
from opvc_runtime.simulation.sensors import HoldLastValid

#: the QP status codes of the trace's ``qp_status`` column (-1: no QP this step, 3: another)
QP_STATUS_CODES = {QpStatus.OPTIMAL: 0, QpStatus.INFEASIBLE: 1, QpStatus.INVALID_INPUT: 2}


class StepBackend(Protocol):
    """What the closed loop needs of a step back-end."""

    lay: sc.StepLayout  #: the output row's layout (``lay.OUT``) and the joint count ``lay.nj``
    clips: bool         #: ``cmd`` is the command clipped to the plant's limits (ideal-plant path)
    q: np.ndarray       #: (nj,) the plant's true state given to the next step
    dq: np.ndarray
    q_m: np.ndarray     #: (nj,) the measurement of the next step (used when ``measured``)
    dq_m: np.ndarray
    cmd: np.ndarray     #: (nj,) the clipped command of the last step (``clips`` only)

    def start_configuration(self) -> np.ndarray:
        """f(0): the plant starts at rest there."""

    def start(self, q0: np.ndarray, dq0: np.ndarray, measured: bool) -> None:
        """The start state at rest at the plant's (q0, q̇0 = 0): (s, ṡ) = (0, 0), the method's
        initial state, the held measurement (q0, q̇0) and its feedback at s = 0; ``measured``:
        the step reads ``q_m``/``dq_m`` (else the true state)."""

    def bind(self, trace: np.ndarray) -> Callable[[int], int]:
        """The step function writing row i of ``trace`` and returning the row's event."""

    def robot_torque(self) -> np.ndarray:
        """What the robot adds itself (``law.robot_torque``) at the measurement the last step's
        law used (the torque rate limit's split)."""

    def settle(self, on: bool) -> None:
        """Switch to (or from) the settle window: q_r = f(1), q̇_r = q̈_r = 0 at (s, ṡ) = (1, 0)."""

    def result_extra(self, trace: np.ndarray, n: int) -> dict:
        """The method's extras of ``SimResult.extra`` from the state after the path's n rows."""

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        """Tip positions (n, 3) of joint configurations q (n, nj) (forward kinematics)."""


def advance_path(s: float, sd: float, sdd: float, dt: float) -> tuple[float, float, float]:
    """(s⁺, ṡ⁺, stop time) of one step with s̈ held (eq. 7, forward motion only): s⁺ = s + ṡ dt
    + ½ s̈ dt², ṡ⁺ = ṡ + s̈ dt, unless ṡ⁺ would be negative: then the reference stops inside the
    step, at s⁺ = s + ṡ²/(2|s̈|), ṡ⁺ = 0, after the stop time ṡ/|s̈| (else dt)."""
    sd_new = sd + sdd * dt
    if sd_new < 0.0:
        t_stop = sd / -sdd  # in [0, dt)
        return s + 0.5 * sd * t_stop, 0.0, t_stop
    return s + sd * dt + 0.5 * sdd * dt * dt, sd_new, dt


def path_event(s_new: float, sd_new: float, zero_run: int, end_tol: float, n_stall: int) -> int:
    """The event of a step that ends at (s⁺, ṡ⁺) after ``zero_run`` consecutive steps at ṡ = 0:
    passed s = 1, came to rest within ``end_tol`` of it, a non-finite state, a stall (the
    compiled step's events, in its order)."""
    if s_new >= 1.0:
        return sc.EVENT_END
    if sd_new == 0.0 and 1.0 - s_new <= end_tol:
        return sc.EVENT_REST
    if not (math.isfinite(s_new) and math.isfinite(sd_new)):
        return sc.EVENT_STATE
    if zero_run >= n_stall:
        return sc.EVENT_STALL
    return sc.EVENT_NONE


def _reference_core(gen, law, guard, s, sd, q_m, dq_m, fb_held, t, settle=False):
    """(s̈, τ, fb, f, q̈_r) of one reference step; ``gen`` and ``guard`` advance their state."""
    q, dq = guard(q_m, dq_m)
    f, f1, f2 = gen.path(s)
    dq_r = f1 * sd
    fb = fb_held if guard.fault else law.feedback(q, dq, f, dq_r)
    sdd = 0.0 if settle else gen.step(t, s, sd, q, dq, fb, f1, f2)
    ddq_r = f1 * sdd + f2 * (sd * sd)
    tau = law.torque_from_feedback(q, dq, ddq_r, fb)
    return sdd, tau, fb, f, ddq_r


def reference_step(gen, law, guard, s: float, sd: float, q_m, dq_m, fb_held, t: float = 0.0):
    """One step of the Python reference without the plant (the module docstring): (s̈, τ, fb)
    from the path state, the measurement and the held feedback; ``gen`` and ``guard`` advance
    their state. :class:`ReferenceBackend` runs it; the agreement tests and ``opvc bench`` call
    it on sampled states."""
    sdd, tau, fb, _, _ = _reference_core(gen, law, guard, s, sd, q_m, dq_m, fb_held, t)
    return sdd, tau, fb


#: the scalar columns a reference step writes, in :meth:`ReferenceBackend.step`'s order
_REFERENCE_SCALARS = ("s", "sd", "sdd", "u", "gamma", "gamma_hat", "x_opt", "qp_status", "lo", "hi", "inverted",
                      "inverted_raw", "fault", "s_next", "sd_next", "t_stop", "event")


class ReferenceBackend:
    """The Python reference step (:class:`StepBackend`): generator ``gen``, law ``law``, the
    robot (for the tip's forward kinematics), time step ``dt``, end tolerance and stall steps."""

    clips = False

    def __init__(self, gen, law, robot, *, dt: float, end_tol: float, n_stall: int) -> None:
        self.gen, self.law, self.robot = gen, law, robot
        self.dt, self.end_tol, self.n_stall = float(dt), float(end_tol), int(n_stall)
        nj = int(np.asarray(gen.path(0.0)[0]).shape[0])
        self.lay = sc.layout(nj)
        self.q, self.dq, self.q_m, self.dq_m = (np.zeros(nj) for _ in range(4))
        self.cmd = np.zeros(nj)
        self.guard = HoldLastValid(np.zeros(nj), n=nj)
        self.observer = None  # the generator's velocity observer, when the step reads a measurement
        self._settle = False
        O = self.lay.OUT
        self._vec = tuple(slice(O[k][0], O[k][0] + nj) for k in ("tau", "q", "q_r", "ddq_r", "fb"))
        self._scalars = np.array([O[k][0] for k in _REFERENCE_SCALARS])

    def start_configuration(self) -> np.ndarray:
        return np.asarray(self.gen.path(0.0)[0], float).copy()

    def start(self, q0, dq0, measured: bool) -> None:
        q0, dq0 = np.array(q0, float), np.array(dq0, float)
        self.s = self.sd = 0.0
        self.zero_run = 0
        self.measured = bool(measured)
        self.guard.reset(q0, dq0)  # the known start state: the first valid measurement
        self.observer = getattr(self.gen, "observer", None) if self.measured else None
        if self.observer is not None and self.observer.gain <= 0.0:
            self.observer = None
        if self.observer is not None:
            self.observer.reset(q0, dq0)
        f0 = self.start_configuration()
        self.fb_held = self.law.feedback(q0, dq0, f0, np.zeros_like(f0))
        self._settle = False
        self._q_used = q0
        self._dq_used = dq0

    def bind(self, trace: np.ndarray) -> Callable[[int], int]:
        self.trace = trace
        return self.step

    def step(self, i: int) -> int:
        """Row ``i`` of the trace (the module docstring's step, then eq. 7 and the events)."""
        gen, guard, row, (tau_s, q_s, qr_s, ddqr_s, fb_s) = self.gen, self.guard, self.trace[i], self._vec
        s, sd, dt = self.s, self.sd, self.dt
        q_m, dq_m = (self.q_m, self.dq_m) if self.measured else (self.q, self.dq)
        q_m, dq_m = (q_m.copy(), dq_m.copy()) if self.observer is None else self.observer.update(q_m, dq_m)
        n_inv = len(gen.inversions)
        sdd, tau, fb, f, ddq_r = _reference_core(gen, self.law, guard, s, sd, q_m, dq_m,
                                                 self.fb_held, i * dt, self._settle)
        if self.observer is not None:
            self.observer.command(ddq_r, fb)
        self.fb_held = fb
        self._q_used, self._dq_used = guard.last_q, guard.last_dq
        row[tau_s], row[q_s], row[qr_s], row[ddqr_s], row[fb_s] = tau, self.q, f, ddq_r, fb
        if not (math.isfinite(sdd) and np.isfinite(tau).all()):
            ev, s_new, sd_new, t_stop = sc.EVENT_DIVERGED, s, sd, dt
        elif self._settle:
            ev, s_new, sd_new, t_stop = sc.EVENT_NONE, s, sd, dt
        else:
            s_new, sd_new, t_stop = advance_path(s, sd, sdd, dt)
            self.zero_run = self.zero_run + 1 if sd_new == 0.0 else 0
            ev = path_event(s_new, sd_new, self.zero_run, self.end_tol, self.n_stall)
            self.s, self.sd = s_new, sd_new
        qs = QP_STATUS_CODES.get(gen.qp_status, 3) if gen.qp_status else -1
        row[self._scalars] = (s, sd, sdd, gen.u, gen.gamma, gen.gamma_hat, gen.x_opt, qs, gen.lo, gen.hi,
                              float(gen.inverted), float(len(gen.inversions) > n_inv), float(guard.fault),
                              s_new, sd_new, t_stop, ev)
        return ev

    def robot_torque(self) -> np.ndarray:
        return self.law.robot_torque(self._q_used, self._dq_used)

    def settle(self, on: bool) -> None:
        self._settle = bool(on)
        if on:
            self.s, self.sd = 1.0, 0.0

    def result_extra(self, trace: np.ndarray, n: int) -> dict:
        return self.gen.result_extra()

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        return se.tip_positions(self.robot, q)


class CompiledBackend:
    """The compiled step (:class:`StepBackend`): a :class:`~opvc_runtime.control.step_engine.
    CompiledStep` bound to the run, with the law it was built from (the robot torque of the
    rate limit's split) and the robot (the tips' forward kinematics)."""

    clips = True

    def __init__(self, cstep: se.CompiledStep, law, robot) -> None:
        self.cstep, self.law, self.robot = cstep, law, robot
        self.lay = lay = cstep.lay
        nj = lay.nj
        m = cstep.meas
        self.q, self.dq, self.q_m, self.dq_m = m[0:nj], m[nj:2 * nj], m[2 * nj:3 * nj], m[3 * nj:4 * nj]
        self.cmd = np.zeros(nj)
        (oq, _), (odq, _) = lay.STATE["q_hold"], lay.STATE["dq_hold"]
        self._q_used, self._dq_used = cstep.state[oq:oq + nj], cstep.state[odq:odq + nj]
        self._o_settle = lay.PAR["settle"][0]

    def start_configuration(self) -> np.ndarray:
        return self.cstep.f0.copy()

    def start(self, q0, dq0, measured: bool) -> None:
        self.cstep.reset(q0, dq0)
        self.cstep.par[self._o_settle] = 0.0
        self.cstep.par[self.lay.PAR["meas_is_true"][0]] = 0.0 if measured else 1.0

    def bind(self, trace: np.ndarray) -> Callable[[int], int]:
        cs = self.cstep
        self._loop = se.StepLoop(cs.dptr, cs.sptr, cs.mptr, trace.ctypes.data, self.cmd.ctypes.data)
        if cs.replan is not None:  # the re-plan around the kernel, in the same foreign call
            return functools.partial(cs.replan.row, cs.replan.ws, ctypes.addressof(self._loop))
        return functools.partial(cs.fn_row, ctypes.addressof(self._loop))

    def robot_torque(self) -> np.ndarray:
        return self.law.robot_torque(self._q_used, self._dq_used)

    def settle(self, on: bool) -> None:
        if on:
            self.cstep.set_state({"s": 1.0, "sd": 0.0})
        self.cstep.par[self._o_settle] = 1.0 if on else 0.0

    def result_extra(self, trace: np.ndarray, n: int) -> dict:
        """opvc_robust's extras from the kernel's state and opvc_replan's from its re-plan (no
        other method has any)."""
        out = {}
        if self.cstep.kernel_method == sc.ROBUST_METHOD:
            out = se.robust_extra(self.cstep, trace, n)
        if self.cstep.replan is not None:
            out.update(self.cstep.replan.extra())
        return out

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        return se.tip_positions(self.robot, q, self.cstep.lib)
