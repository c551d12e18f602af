"""OPVC with re-planning on the learned model (``opvc_replan``, beyond the paper):
:class:`OPVCReplan`, opvc_robust whose reference profile is re-solved online."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from opvc_codegen.errors import ScenarioError
from opvc_codegen.topp_fast import SET_TOL, TridiagToppSolver, corrected_model
from opvc_codegen.topp_grid import traversal_time

from opvc_runtime.control.controller import ControlLaw
from opvc_runtime.control.observer import VelocityObserver, observer_gain
from opvc_runtime.control.params import StepParams
from opvc_runtime.control.robust import OPVCRobust


def start_node(s_nodes: np.ndarray, s: float, sd: float, sdd: float, latency: float) -> tuple[int, float]:
    """(i0, ṡ0) of a plan made at (s, ṡ, s̈) that takes effect ``latency`` seconds later: the path
    state then, predicted with s̈ held (eq. 7: s_L = s + ṡL + ½s̈L², or where ṡ reaches 0), lies in
    the interval of node i0 (the last node at or before s_L), and ṡ0 is the speed of the same
    constant-s̈ motion at s_{i0}: ṡ0² = max(ṡ² + 2 s̈ (s_{i0} − s), 0) (b is linear in s at
    constant s̈), so the plan passes through the robot's state instead of starting the node's
    interval at the robot's speed (which would put the reference ahead of it at the switch)."""
    if sdd < 0.0 and sd + sdd * latency < 0.0:
        s_L = s + sd * sd / (-2.0 * sdd)
    else:
        s_L = s + sd * latency + 0.5 * sdd * latency * latency
    i0 = max(int(np.searchsorted(s_nodes, s_L, side="right")) - 1, 0)
    if i0 >= s_nodes.size - 1:
        return i0, 0.0
    return i0, math.sqrt(max(sd * sd + 2.0 * sdd * (float(s_nodes[i0]) - s), 0.0))


#: the events of a run's plans, in the order the message names them: key -> what happened
PLAN_EVENTS = {"fallbacks": "fell back to maximum braking on the corrected model",
               "kept": "kept the profile in force",
               "reverts": "returned to the nominal profile (the learned model cannot hold the path)"}


def plan_notes(first: dict[str, tuple[int, float, float, str]]) -> str:
    """The row's message note of a run's plan events: per :data:`PLAN_EVENTS` key (count, t, s,
    why) of the first such event; '' when there is none. Both engines report through it."""
    notes = []
    for key, what in PLAN_EVENTS.items():
        n, t, s, why = first.get(key, (0, 0.0, 0.0, ""))
        if n:
            more = f" (and {n - 1} more)" if n > 1 else ""
            notes.append(f"opvc_replan {what} at t = {t:.3f} s, s = {s:.4f}{more}: {why}")
    return "; ".join(notes)


class OPVCReplan(OPVCRobust):
    """opvc_robust (:class:`~opvc_runtime.control.robust.OPVCRobust`: θ, r̂, σ̂, the QP with its
    braking row) whose reference profile ṡ_r(s) is replaced by the TOPP (23)-(27) re-solved over
    the remaining path on the corrected model (parameters :class:`OpvcReplanParams
    <opvc_codegen.scenario.OpvcReplanParams>`, R = ``replan_period``, L = ``replan_latency``).

    Every R steps from step ``replan_start``/dt on (θ learned), at the step's (s, ṡ):

    1. start node i0 and speed ṡ0 (:func:`start_node`): the path state when the plan takes effect
       (L later, s̈ held) lies in node i0's interval, and the plan passes through it; none within
       2 intervals of the end;
    2. model τ = (1 + θ)⊙(Γ1 s̈ + Γ2 ṡ² + G) + r̂ (:func:`~opvc_codegen.topp_fast.corrected_model`)
       with the limits shrunk by the noise margin m (at most β = ``margin_headroom`` of the half
       range; larger in the weighted critical regions, unless that leaves one unholdable), the
       acceleration and velocity limits of the offline grid, set on the intervals from i0 on
       (``set_model``: the rows a solve from i0 reads);
    3. the fast TOPP (:class:`~opvc_codegen.topp_fast.TridiagToppSolver`) from node i0 with
       ṡ(s_{i0}) = ṡ, warm from the run's previous plan (a cold solve if the warm one fails);
       the nodes before i0 keep the profile in force;
    4. if the start is infeasible (too fast to brake in time on this model), the plan is the
       solver's maximum-braking profile on it from (s_{i0}, ṡ) up to the first node j > i0
       from which its speed can be re-planned (inside the controllable set of the same backward
       pass: :meth:`first_replannable`), and the re-plan from there (to rest if none can):
       ``fallbacks``. If the model cannot hold the path at all (a
       set empty, the plain margin too): the nominal profile again, scaled by the QP as
       opvc_robust's (``reverts``); if the solver fails otherwise, the profile in force stays
       (``kept``). The
       run's message says both;
    5. the plan replaces the profile L steps later (``pending``); at the switch γ and x_prev
       restart at 1 (the plan starts at the measured speed). The QP and its braking row keep
       scaling against what the model misses between plans.

    The measured joint velocities reach all of it through the velocity observer ``observer``
    (:class:`~opvc_runtime.control.observer.VelocityObserver`, ``observer_time``; the step
    back-end applies it before the step when the step reads a measurement).

    State beyond opvc_robust's: ``profile`` (the one in force; ``nominal`` at reset), ``pending``
    ((step, profile) or None), ``replans``, ``fallbacks``, ``kept`` and ``reverts`` ((t, s, message) each),
    ``warm``, ``plan_times`` (s, wall clock: reported, never read by the step).
    """

    method = "opvc_replan"

    def __init__(self, robot, joint_path, profile, step_params: StepParams, *, solver=None,
                 weighting=None, critical_regions=None, law: ControlLaw | None = None) -> None:
        if profile.grid is None:
            raise ScenarioError("opvc_replan needs the offline profile's TOPP grid (profile.grid)")
        self.nominal = profile
        self.grid = profile.grid
        self.topp = TridiagToppSolver(self.grid.K, self.grid.n)
        self.topp.set_grid(self.grid)  # the grid and the acceleration rows; each plan sets the torque rows
        p = step_params.params
        self.observer = VelocityObserver(self.grid.n, observer_gain(p.observer_time, step_params.dt),
                                         step_params.dt, law is None or law.law == "computed_torque")
        super().__init__(robot, joint_path, profile, step_params, solver=solver, weighting=weighting,
                         critical_regions=critical_regions, law=law)
        #: the intervals in the weighted critical regions of w(s) (their plan margin is larger)
        self.critical = (np.asarray(weighting(self.grid.s_mid), float) > p.w_low if weighting is not None
                         else np.zeros(self.grid.K, bool))

    def reset(self) -> None:
        super().reset()
        self.profile = self.nominal
        self.pending: tuple[int, Any] | None = None
        self.replans = 0
        self.fallbacks: list[tuple[float, float, str]] = []
        self.kept: list[tuple[float, float, str]] = []
        self.reverts: list[tuple[float, float, str]] = []
        self.plan_times: list[float] = []
        self.warm = False
        self.t = 0.0

    def result_extra(self) -> dict[str, Any]:
        out = {**super().result_extra(), "replans": self.replans,
               "replan_fallbacks": len(self.fallbacks), "replan_kept": len(self.kept),
               "replan_reverts": len(self.reverts)}
        if self.plan_times:  # wall time of a whole plan (every solve of it, the model set)
            us = np.asarray(self.plan_times) * 1e6
            out["replan_time_us"] = {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
                                     "max": float(us.max()), "n": int(us.size)}
        note = plan_notes({key: (len(ev), *ev[0]) for key, ev in (("fallbacks", self.fallbacks),
                           ("kept", self.kept), ("reverts", self.reverts)) if ev})
        if note:
            out["message_note"] = note
        return out

    # -- the plan ---------------------------------------------------------------------------------
    def plan(self, s: float, sd: float, sdd: float):
        """The re-planned profile from the step's (s, ṡ, s̈) (class docstring, steps 1-4), or
        None: near the end, or kept."""
        sp, p, g = self.step_params, self.params, self.grid
        i0, sd0 = start_node(g.s, s, sd, sdd, sp.latency_steps * sp.dt)
        if i0 >= g.K - 2:
            return None
        self.topp.set_model(i0, self.plan_model(), g.tau_max, g.tau_min)
        res = self.solve(i0, sd0)
        if res.worst is not None and res.worst["kind"] == "path" and p.plan_margin_critical != 1.0:
            # the larger margin left a critical region unholdable: the plain margin there
            self.topp.set_model(i0, self.plan_model(critical_factor=1.0), g.tau_max, g.tau_min)
            res = self.solve(i0, sd0)
        if res.worst is not None and res.worst["kind"] == "path":
            # the learned model cannot hold the rest of the path: back to the nominal profile,
            # which the QP scales as opvc_robust's (a stale plan could brake to rest on the way)
            self.reverts.append((self.t, s, res.worst["message"]))
            return None if self.profile is self.nominal else self.nominal
        if res.status != "optimal" and not (res.worst and res.worst["kind"] == "start"):
            why = res.worst["message"] if res.worst else f"TOPP solver: {res.solver_status}"
            self.kept.append((self.t, s, why))
            return None
        b = self.profile.b.copy()
        b[i0:] = np.maximum(res.b[i0:], 0.0)
        if res.status != "optimal":  # b from i0: the solver's maximum-braking profile
            why = res.worst["message"] if res.worst else res.solver_status
            more = "; braking to rest"
            j = self.first_replannable(i0, b)
            if j is not None:
                again = self.solve(j, math.sqrt(b[j]))
                if again.status == "optimal":
                    b[j:] = np.maximum(again.b[j:], 0.0)
                    more = f"; braking to s = {g.s[j]:.4f}, re-planned from there"
            self.fallbacks.append((self.t, s, why + more))
        if not np.all(np.isfinite(b)):
            self.kept.append((self.t, s, "the re-planned profile is not finite"))
            return None
        a = np.diff(b) / (2.0 * np.diff(g.s))
        self.replans += 1
        with np.errstate(divide="ignore"):  # a braking plan that stops: T = inf
            T = traversal_time(g.s, b)
        return self.nominal.with_speeds(b, a, T, status=res.status,
                                        solve_time_s=res.solve_time_s)

    def first_replannable(self, i0: int, b: np.ndarray) -> int | None:
        """The first node j in (i0, K − 2) at which the braking profile ``b`` is inside the
        controllable set of the last solve's backward pass (from i0: the same sets), where a plan
        from (s_j, √b_j) is feasible; None if there is none before b reaches 0."""
        L, U = self.topp.controllable_sets()
        for j in range(i0 + 1, self.grid.K - 2):
            tol = SET_TOL * (U[j] + 1e-9)
            if L[j] - tol <= b[j] <= U[j] + tol:
                return j
            if b[j] <= 0.0:
                return None
        return None

    def plan_model(self, critical_factor: float | None = None):
        """The plan's torque model (m, c, g) (K, n): the corrected model τ = (1 + θ)⊙(Γ1 a + Γ2 b̄
        + G) + r̂ (:func:`~opvc_codegen.topp_fast.corrected_model`) on limits shrunk by the margin
        m_k = κ_k σ̂ (κ_k = ``margin_sigma``, times ``plan_margin_critical`` on the intervals in the
        weighted critical regions of w(s), and there at least ``plan_margin_floor`` of the half
        range h), at most β = ``margin_headroom`` of h;
        written as the nominal limits on the model scaled about their middle μ: τ' = μ + (τ − μ)
        h/(h − m_k). ``critical_factor``: another factor than ``plan_margin_critical``."""
        p, g = self.params, self.grid
        factor = p.plan_margin_critical if critical_factor is None else critical_factor
        h, mid = 0.5 * (g.tau_max - g.tau_min), 0.5 * (g.tau_max + g.tau_min)
        sigma = np.sqrt(self.var_r)
        kappa = p.margin_sigma * np.where(self.critical, factor, 1.0)[:, None]
        floor = np.where(self.critical, p.plan_margin_floor, 0.0)[:, None] * h[None, :]
        m = np.minimum(np.maximum(kappa * sigma[None, :], floor), p.margin_headroom * h[None, :])
        k = h / (h - m)
        M, C, G = corrected_model(g, self.theta, self.r_hat) if p.plan_learned else corrected_model(g)
        return k * M, k * C, mid + k * (G - mid)

    def solve(self, i0: int, sd: float):
        """The fast TOPP on the model set last from node i0 at ṡ = ``sd``: warm once the run has
        an optimal solve, cold if that fails (an infeasible start is not retried: the start test
        does not depend on the warm start)."""
        res = self.topp.solve_from(i0, sd, warm=self.warm)
        start = res.worst is not None and res.worst["kind"] == "start"
        if res.status != "optimal" and self.warm and not start:
            res = self.topp.solve_from(i0, sd, warm=False)
        self.warm = self.warm or res.status == "optimal"
        return res

    # -- the step -------------------------------------------------------------------------------
    def step(self, t: float, s: float, sd: float, q, dq, fb, f1, f2) -> float:
        sp = self.step_params
        self.t = t
        if self.pending is not None and self.n + 1 >= self.pending[0]:
            self.profile = self.pending[1]
            self.pending = None
            self.gamma = 1.0
            self.x_prev = 1.0
        sdd = super().step(t, s, sd, q, dq, fb, f1, f2)
        if (self.pending is None and self.n >= sp.replan_start_steps
                and (self.n - sp.replan_start_steps) % sp.replan_steps == 0
                and math.isfinite(sd) and math.isfinite(sdd)):
            t0 = time.perf_counter()
            prof = self.plan(s, sd, sdd)
            self.plan_times.append(time.perf_counter() - t0)
            if prof is not None:
                self.pending = (self.n + sp.latency_steps, prof)
        return sdd
