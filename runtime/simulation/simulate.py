"""One closed-loop simulation of a scenario's method: :func:`simulate` wires the offline result, the
step back-end (the compiled step or the Python reference, :mod:`opvc_runtime.simulation.backends`),
the control law, the sensor model and the DART plant into the one loop of
:mod:`opvc_runtime.simulation.loop`, whose docstring gives the exact semantics (start, end
criterion, honest end and settle window, stall, divergence). Also the factories of those parts
and the paper's tuning of the adaptive law (:func:`min_inversion_free_k_gamma`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from opvc_codegen.defaults import CONTROL_DT, END_TOL, SETTLE_TIME, STALL_TIME
from opvc_codegen.errors import ScenarioError
from opvc_codegen.pipeline import OfflineResult
from opvc_codegen.scenario import AdaptiveParams, PvcParams

from opvc_runtime.control import step_engine as se
from opvc_runtime.control.params import StepParams, run_step_params, validate_params
from opvc_runtime.control.reference import make_generator
from opvc_runtime.simulation import loop
from opvc_runtime.simulation.backends import CompiledBackend, ReferenceBackend
from opvc_runtime.simulation.metrics import SimResult

#: ``engine`` of :func:`simulate`: the compiled step (generated C) or the Python reference
ENGINES = ("c", "python")


#: The offline result as the online side reads it: one type (opvc_codegen.pipeline.OfflineResult).
OfflineData = OfflineResult


def scenario_params(scenario, method: str) -> PvcParams:
    """The parameters of ``method`` that a :class:`~opvc_codegen.scenario.Scenario` sets."""
    return scenario.params(method)


#: Methods whose step is another method's on a plan of their own: method -> that step's method.
TRACKED_BY = {"conservative": "pvc"}


def step_inputs(offline: OfflineResult, method: str, params: PvcParams) -> tuple[OfflineResult, str, PvcParams]:
    """(offline data, method, validated parameters) the step of a run of ``method`` runs on:
    ``conservative`` is PVC (its [pvc] fields, the real limits in the bounds (6)) tracking its own
    plan (:func:`~opvc_codegen.pipeline.conservative_profile`); every other method its own, as given."""
    if method not in TRACKED_BY:
        return offline, method, params
    from opvc_codegen.pipeline import conservative_profile

    step_method = TRACKED_BY[method]
    plan = conservative_profile(offline, params.eps)
    base = {k: v for k, v in params.as_dict().items() if k in validate_params(step_method).as_dict()}
    return replace(offline, profile=plan), step_method, validate_params(step_method, base)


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
                   *, solver=None, dt: float = CONTROL_DT, law=None):
    """The reference generator of ``method`` wired to ``offline`` (profile, limits, w(s)) and to
    the control law in force (``law``, default :func:`make_law`); ``params``: the run's
    :class:`StepParams` (:func:`run_step_params`), or the method's parameters with the period ``dt``."""
    sp = params if isinstance(params, StepParams) else run_step_params(offline, method, params, dt)
    kw: dict[str, Any] = {"law": make_law(offline) if law is None else law}
    if method in ("opvc", "opvc_robust", "opvc_replan"):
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
    stall_time: float = STALL_TIME,
    end_tol: float = END_TOL,
    settle_time: float = SETTLE_TIME,
    raise_on_divergence: bool = False,
    dt: float = CONTROL_DT,
    engine: str = "c",
) -> SimResult:
    """Run one closed-loop simulation (:mod:`opvc_runtime.simulation.loop` for the semantics).

    ``params``: the method's :class:`~opvc_codegen.scenario.PvcParams` (or a mapping of its
    fields, overlaid on the defaults);
    ``plant`` may be an existing :class:`~opvc_runtime.simulation.plant.RobotPlant` to reuse (it is reset);
    ``mass_scale`` overrides the offline data's plant mass scale when a new plant is built.
    The law, sensors and plant come from ``offline.scenario`` (:func:`make_law`,
    :func:`make_sensors`, :func:`make_plant`).

    ``conservative`` runs PVC on its own plan (:func:`step_inputs`; ``extra["T_plan"]``).
    ``engine``: ``"c"`` (default) runs the compiled step; where it cannot
    (:func:`~opvc_runtime.control.step_engine.compiled_support`: a method without compiled
    kernel, a controller model other than the compiled one, a ``solver`` object) the Python
    reference runs and ``extra["engine_note"]`` says why. ``"python"``: always the Python
    reference. ``extra["engine"]`` records which ran.
    """
    if engine not in ENGINES:
        raise ScenarioError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    params = validate_params(method, params)
    run_off, step_method, step_p = step_inputs(offline, method, params)
    note = se.compiled_support(run_off, step_method, step_p, solver) if engine == "c" else None
    compiled = engine == "c" and note is None
    if plant is None:
        plant = make_plant(offline, mass_scale)
    sensor = make_sensors(offline)
    law = make_law(offline)
    sp = run_step_params(run_off, step_method, step_p, dt)
    n_stall = loop.stall_steps(stall_time, dt)
    if compiled:  # no Python reference: the compiled step derives from the same StepParams
        cs = se.CompiledStep(run_off, sp, law, tau_plant=plant.tau_max, end_tol=end_tol,
                             n_stall=n_stall, meas_is_true=not sensor.active)
        backend = CompiledBackend(cs, law, offline.robot)
        extra = {"engine": "c"}
    else:
        gen = make_reference(run_off, step_method, sp, solver=solver, law=law)
        backend = ReferenceBackend(gen, law, offline.robot, dt=dt, end_tol=end_tol, n_stall=n_stall)
        extra = {"engine": "python", **({"engine_note": note} if note else {})}
    if run_off is not offline:  # its own plan: the nominal one stays the row's T_nominal
        extra["T_plan"] = float(run_off.profile.T)
    return loop.closed_loop(offline, backend, plant, sensor, method=method, params=params, label=label,
                            t_max=t_max, stall_time=stall_time, settle_time=settle_time,
                            raise_on_divergence=raise_on_divergence, dt=dt, extra=extra)


def start_run(offline, method: str, params=None, plant=None, *, meas_is_true: bool = True,
              dt: float = CONTROL_DT, reference: bool = True, **kw):
    """(plant, law, gen, cstep) of one compiled run at rest at the start of the path, for
    driving the compiled step by hand (tests, the bench, the libraries' preload): the plant (new,
    or the given one) reset to q = f(0), the scenario's law, the Python reference of the run's
    :class:`~opvc_runtime.control.params.StepParams` (``gen``; None with ``reference=False``: the
    compiled step needs none) and the :class:`~opvc_runtime.control.step_engine.CompiledStep`
    built from the same object, reset (a :data:`TRACKED_BY` method: its step's, on its plan).
    ``kw`` go to the CompiledStep."""
    if plant is None:
        plant = make_plant(offline)
    offline, method, params = step_inputs(offline, method, validate_params(method, params))
    law = make_law(offline)
    sp = run_step_params(offline, method, params, dt)
    gen = make_reference(offline, method, sp, law=law) if reference else None
    cs = se.CompiledStep(offline, sp, law, tau_plant=plant.tau_max, meas_is_true=meas_is_true, **kw)
    plant.reset(cs.f0.copy())
    cs.reset(plant.q, plant.dq)
    return plant, law, gen, cs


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
