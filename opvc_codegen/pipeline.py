"""The offline pipeline of a scenario: model -> path -> joint path -> TOPP -> critical regions.

Everything the online controllers need, computed once before the 1 kHz loop starts.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import ik, mvc, path, topp, topp_grid
from .defaults import TOPP_BACKEND
from .joint_path import JointPath
from .kinematics import tool_rotation
from .model import RobotModel, load_robot
from .path import CartesianPath
from .scenario import Scenario
from .topp import ToppProfile


@dataclass
class OfflineResult:
    """Nominal and true models, the joint path, both TOPP profiles and the critical regions.

    Everything the online controllers need, computed once before the 1 kHz loop; the online side
    uses this type as it is (``opvc_runtime.simulation.simulate.build_offline`` returns one).
    """

    scenario: Scenario
    robot: RobotModel
    robot_true: RobotModel
    path: CartesianPath
    joint_path: JointPath
    profile: ToppProfile
    profile_true: ToppProfile
    critical_regions: list[tuple[float, float]]
    critical_points: list[dict]
    infeasible_regions: list[list[float]]
    timings: dict[str, float] = field(default_factory=dict)
    #: the TOPP solve both profiles came from (``ToppSolve``; None: :func:`topp.solve_topp`)
    topp_solve: Callable | None = field(default=None, repr=False)

    # -- what the online side reads (opvc_runtime.simulation.simulate): one type for both sides
    @property
    def tau_max(self) -> np.ndarray:
        """Torque limits of Table I (N m), symmetric: τ_min = −τ_max."""
        return np.asarray(self.robot.limits.tau_max, float)

    @property
    def tau_min(self) -> np.ndarray:
        return -self.tau_max

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def mass_scale(self) -> float:
        return float(self.scenario.mass_scale)

    @property
    def payload_kg(self) -> float:
        return float(self.scenario.payload_kg)

    @property
    def payload_com(self) -> tuple[float, float, float]:
        return tuple(float(x) for x in self.scenario.payload_com)  # type: ignore[return-value]

    @property
    def omega0(self) -> float:
        """ω0 of the computed-torque law (18), rad/s."""
        return float(self.scenario.omega0)

    @property
    def T_nominal(self) -> float:
        return float(self.profile.T)

    @property
    def T_true(self) -> float:
        return float(self.profile_true.T)

    @property
    def weighting_criterion(self) -> str:
        """``[critical] criterion``: which rule places w_high (:data:`opvc_codegen.mvc.WEIGHTING_CRITERIA`)."""
        return str(getattr(self.scenario, "critical_criterion", "margin"))

    @property
    def weighted_regions(self) -> list[tuple[float, float]]:
        """The regions w(s) of eq. (33) weights, before :attr:`weighting_dilation`.

        ``"margin"`` (default): the critical regions but one at s = 0
        (:func:`opvc_codegen.mvc.weighting_regions`). ``"points"`` (the paper's rule):
        [p − halfwidth, p + halfwidth] around every critical and tangency point of the nominal
        profile (:func:`opvc_codegen.mvc.point_regions`; the halfwidth is the whole extent, no
        dilation).
        """
        if self.weighting_criterion == "points":
            return mvc.point_regions(mvc.contact_points(self.critical_points),
                                     float(self.scenario.critical_halfwidth))
        return mvc.weighting_regions(self.critical_regions)

    @property
    def weighting_dilation(self) -> tuple[float, float]:
        """(before, after) in s added to :attr:`weighted_regions`: :data:`~opvc_codegen.mvc.DEFAULT_DILATION`
        for ``"margin"``, (0, 0) for ``"points"``."""
        return (0.0, 0.0) if self.weighting_criterion == "points" else mvc.DEFAULT_DILATION

    @property
    def w_high_intervals(self) -> list[tuple[float, float]]:
        """The closed intervals of s where w(s) = w_high (:attr:`weighted_regions` dilated), as
        :meth:`weighting` tests them (a ≤ s ≤ b)."""
        before, after = self.weighting_dilation
        return [(float(a) - before, float(b) + after) for a, b in self.weighted_regions]

    def weighting(self, s, w_low: float, w_high: float) -> np.ndarray:
        """w(s) of eq. (33): w_high on the weighted regions (dilated), w_low elsewhere
        (vectorised over ``s``)."""
        return mvc.weighting(s, self.weighted_regions, w_low, w_high, self.weighting_dilation)


def build_path(scenario: Scenario) -> CartesianPath:
    """The tip path p(s) of ``[path]`` with the constant tool orientation R0 of ``tool_rpy``
    (:func:`~opvc_codegen.kinematics.tool_rotation`; absent: the tool's z axis down, the built-in
    paths' own R0)."""
    spec = scenario.path
    rpy = getattr(scenario, "tool_rpy", None)
    R0 = None if rpy is None else tool_rotation(rpy)
    if spec.builtin is not None:
        p = path.builtin_path(spec.builtin)
        return p if R0 is None else path.CartesianPath(p.name, p.s_sym, p.p_expr, R0)
    if spec.expressions is not None:
        x, y, z = spec.expressions
        return path.parametric(x, y, z, name=scenario.name, R0=R0)
    return path.waypoints(np.asarray(spec.waypoints, float), name=scenario.name, R0=R0)


def build_robots(scenario: Scenario) -> tuple[RobotModel, RobotModel]:
    """Nominal (controller) model and true (plant) model of the scenario's robot
    (:attr:`Scenario.robot_spec`; the Panda's models are :func:`~opvc_codegen.model.load_panda`'s)."""
    spec = scenario.robot_spec
    nominal = load_robot(spec)
    true = load_robot(
        spec,
        mass_scale=scenario.mass_scale,
        payload_kg=scenario.payload_kg,
        payload_com=np.asarray(scenario.payload_com, float),
        # the true robot's rigid bodies: per-link error and motor inertia too (scenario.py docstring)
        link_mass_error=scenario.link_mass_error,
        link_seed=scenario.link_seed,
        armature=scenario.armature,
    )
    return nominal, true


def ik_settings(scenario: Scenario) -> ik.IkSettings:
    """The IK settings of the scenario: :class:`~opvc_codegen.ik.IkSettings` defaults, with the
    motion weights W of ``[ik] motion_weights`` when given."""
    if scenario.motion_weights is None:
        return ik.IkSettings()
    return ik.IkSettings(motion_weights=tuple(scenario.motion_weights))


ToppSolve = Callable[[RobotModel, JointPath, int], ToppProfile]


def run_offline(scenario: Scenario, solve: ToppSolve | None = None) -> OfflineResult:
    """Solve the offline side of ``scenario``: IK, nominal and true TOPP, regions.

    ``solve(robot, joint_path, K) -> ToppProfile`` solves (23)-(27); default
    :func:`opvc_codegen.topp.solve_topp` with its default backend
    (:data:`~opvc_codegen.defaults.TOPP_BACKEND`; the online side offers the generated fatrop C
    solver, ``opvc_runtime.backend.topp_solver.solve_profile``, with the same signature).
    """
    return _run_offline(scenario, solve)


def _run_offline(scenario: Scenario, solve: ToppSolve | None = None,
                 joint_path: Callable[[Callable[[], JointPath]], JointPath] | None = None
                 ) -> OfflineResult:
    """:func:`run_offline`; ``joint_path(solve_ik) -> JointPath`` (default: calls it) may answer
    the IK from elsewhere (``solve_ik()``: :func:`~opvc_codegen.ik.solve_ik` of the scenario's
    robot, path and grid)."""
    solve = topp.solve_topp if solve is None else solve
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    robot, robot_true = build_robots(scenario)
    cart = build_path(scenario)

    def solve_ik() -> JointPath:
        return ik.solve_ik(robot, cart, n_points=scenario.ik_points, settings=ik_settings(scenario))

    jp = solve_ik() if joint_path is None else joint_path(solve_ik)
    timings["ik_s"] = time.perf_counter() - t0
    profile = solve(robot, jp, scenario.topp_intervals)
    profile_true = solve(robot_true, jp, scenario.topp_intervals)
    regions = mvc.critical_regions(profile, eps=scenario.eps)
    points = mvc.critical_points(profile)
    infeasible = mvc.infeasible_regions(profile, robot_true, jp)
    timings["total_s"] = time.perf_counter() - t0
    return OfflineResult(
        scenario=scenario,
        robot=robot,
        robot_true=robot_true,
        path=cart,
        joint_path=jp,
        profile=profile,
        profile_true=profile_true,
        critical_regions=regions,
        critical_points=points,
        infeasible_regions=infeasible,
        timings=timings,
        topp_solve=solve,
    )


def conservative_profile(offline: OfflineResult, eps: float) -> ToppProfile:
    """The practitioner's plan (method ``conservative``): the nominal TOPP (23)-(27) re-solved with
    the torque limits shrunk to τ_max/(1 + ε), τ_min/(1 + ε), on the nominal model, the same joint
    path and grid and with the TOPP solve of ``offline.profile`` (cached like it: ε = 0 gives the
    nominal profile itself). Raises :class:`~opvc_codegen.errors.ToppInfeasibleError` when no
    profile meets the shrunk limits."""
    from .errors import ToppInfeasibleError

    robot = offline.robot
    lim = robot.limits
    shrunk = dataclasses.replace(robot, limits=dataclasses.replace(
        lim, tau_max=np.asarray(lim.tau_max, float) / (1.0 + float(eps))))
    solve = topp.solve_topp if offline.topp_solve is None else offline.topp_solve
    try:
        return solve(shrunk, offline.joint_path, offline.scenario.topp_intervals)
    except ToppInfeasibleError as exc:
        raise ToppInfeasibleError(f"conservative: no plan meets the torque limits / (1 + eps) with "
                                  f"eps = {float(eps):g}: {exc}") from None


#: The one definition of what :func:`run_offline` never reads (method parameters, law, sensors,
#: friction on the plant, the w(s) rule read by OfflineResult.weighting), by scenario TOML section:
#: the sections none of whose keys it reads -> the Scenario fields they fill (``[scenario] name``
#: is a label, no field here) ...
ONLINE_SECTIONS: dict[str, tuple[str, ...]] = {
    "scenario": ("description",),
    "sensors": ("q_noise_std", "dq_noise_std", "sensor_seed", "dropout"),
    "controller": ("omega0", "law", "kq", "kd", "friction_compensation", "delay_steps",
                   "friction_viscous", "friction_coulomb", "friction_velocity"),
    "pvc": ("pvc",),
    "adaptive": ("adaptive", "k_gamma_paper"),
    "opvc": ("opvc",),
    "opvc_robust": ("opvc_robust",),
    "conservative": ("conservative",),  # its plan: conservative_profile, after the pipeline
    "opvc_replan": ("opvc_replan",),
}
#: ... and the single keys of the other sections (``section.key`` -> field): friction acts only on
#: the DART plant; the w(s) rule is read from the run's scenario (OfflineResult.weighted_regions),
#: the critical points it uses are computed offline whatever the rule.
ONLINE_KEYS: dict[str, str] = {
    "true_model.viscous_friction": "viscous_friction",
    "true_model.coulomb_friction": "coulomb_friction",
    "true_model.coulomb_velocity": "coulomb_velocity",
    "true_model.friction_model": "friction_model",
    "true_model.friction_offset": "friction_offset",
    "true_model.friction_error": "friction_error",
    "true_model.friction_seed": "friction_seed",
    "true_model.torque_rate_limit": "torque_rate_limit",
    "true_model.substeps": "substeps",
    "critical.criterion": "critical_criterion",
    "critical.halfwidth": "critical_halfwidth",
}
#: Scenario fields :func:`run_offline` never reads (the two tables above and the TOML text):
#: scenarios that differ only in these share one cached computation. A field not listed is part
#: of the cache key (safe default); ``opvc sweep`` groups its offline cases by the same tables.
ONLINE_FIELDS = (*(f for fs in ONLINE_SECTIONS.values() for f in fs), *ONLINE_KEYS.values(), "source")


def cached_offline(scenario: Scenario, backend: str = TOPP_BACKEND) -> OfflineResult:
    """:func:`run_offline` of ``scenario`` with the TOPP ``backend`` of
    :func:`~opvc_codegen.topp.solve_topp`, once per process and offline case: the pipeline is
    deterministic, so commands run in one process (the CLI's in-process calls, a test session, a
    notebook) share one computation; a scenario differing only in :data:`ONLINE_FIELDS` gets it
    with its own ``scenario``. Never mutate the result; derive variants with
    ``dataclasses.replace``."""
    try:
        hash(scenario)
    except TypeError:  # an unhashable Scenario built in code: no cache
        return _offline_with(scenario, backend)
    defaults = Scenario(name=scenario.name, path=scenario.path)
    key = dataclasses.replace(scenario, **{f: getattr(defaults, f) for f in ONLINE_FIELDS})
    off = _cached_offline(key, backend)
    return off if off.scenario == scenario else dataclasses.replace(off, scenario=scenario)


def _offline_with(scenario: Scenario, backend: str) -> OfflineResult:
    return _run_offline(scenario, functools.partial(_shared_topp, backend=backend),
                        functools.partial(_shared_ik, _ik_key(scenario)))


#: Scenario fields the IK (the nominal robot's kinematics, joint-position limits and posture
#: weights, the tip path, the grid, the IK settings) never reads: the torque, velocity and
#: acceleration limits, the true model, the TOPP's grid and ε, and the online fields. Any other
#: field is part of the IK key (safe default), the name too unless the path is a built-in (whose
#: name is its own).
IK_IGNORED_FIELDS = (*ONLINE_FIELDS, "torque_limits", "velocity_limits", "acceleration_limits",
                     "mass_scale", "payload_kg", "payload_com", "link_mass_error", "link_seed",
                     "armature", "topp_intervals", "eps")

#: Joint paths of the cached offline cases by :func:`_ik_key`, at most _IK_MEMO_SIZE: offline
#: cases that pose the same IK problem (another true model, TOPP backend, ε, an experiment
#: variant of a built-in) solve it once per process; the IK is deterministic, so bit for bit.
_IK_MEMO: dict[Scenario, JointPath] = {}
_IK_MEMO_SIZE = 32


def _ik_key(scenario: Scenario) -> Scenario | None:
    """The scenario with :data:`IK_IGNORED_FIELDS` at their defaults; None if unhashable."""
    defaults = Scenario(name=scenario.name, path=scenario.path)
    reset = {f: getattr(defaults, f) for f in IK_IGNORED_FIELDS}
    if scenario.path.builtin is not None:
        reset["name"] = scenario.path.builtin
    key = dataclasses.replace(scenario, **reset)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _shared_ik(key: Scenario | None, solve_ik: Callable[[], JointPath]) -> JointPath:
    """``solve_ik()`` once per process and IK problem (:data:`_IK_MEMO`). Never mutate it."""
    if key is not None and key in _IK_MEMO:
        return _IK_MEMO[key]
    jp = solve_ik()
    if key is not None:
        if len(_IK_MEMO) >= _IK_MEMO_SIZE:
            _IK_MEMO.pop(next(iter(_IK_MEMO)))  # the oldest
        _IK_MEMO[key] = jp
    return jp


@functools.lru_cache(maxsize=32)  # a few MB each; a test session uses about 20 cases
def _cached_offline(scenario: Scenario, backend: str) -> OfflineResult:
    off = _offline_with(scenario, backend)
    for robot, profile in ((off.robot, off.profile), (off.robot_true, off.profile_true)):
        grid = profile.grid if profile.grid is not None else _topp_grid(robot, off.joint_path,
                                                                         scenario.topp_intervals)
        key = _topp_key(grid, scenario.topp_intervals, backend)
        if key is not None:  # (a result made elsewhere, e.g. unpickled: its solves count too)
            _remember_topp(key, profile)
    _shared_ik(_ik_key(scenario), lambda: off.joint_path)  # (likewise its IK, if not memoised yet)
    return off


#: TOPP profiles of the cached offline cases by (problem data, backend), at most _TOPP_MEMO_SIZE:
#: offline cases that pose the same TOPP problem solve it once per process (a payload or mass
#: error changes only the true model, so such a scenario's nominal solve is its base's; a true
#: model equal to the nominal one). Keyed by the grid data, which is all the solve reads.
_TOPP_MEMO: dict[tuple[str, int, str], ToppProfile] = {}
_TOPP_MEMO_SIZE = 64


def _topp_grid(robot: RobotModel, jp: JointPath, K: int) -> topp_grid.ToppGrid | None:
    """:func:`~opvc_codegen.topp_grid.make_grid`, None if it raises (solve_topp raises it again, with
    its own message)."""
    try:
        return topp_grid.make_grid(robot, jp, K)
    except Exception:
        return None


def _topp_key(grid: topp_grid.ToppGrid | None, K: int, backend: str) -> tuple[str, int, str] | None:
    """sha256 of the problem's :class:`~opvc_codegen.topp_grid.ToppGrid` (every array, bit for bit),
    K and the backend; None without a grid."""
    if grid is None:
        return None
    h = hashlib.sha256()
    for f in dataclasses.fields(grid):
        v = getattr(grid, f.name)
        h.update(f.name.encode())
        if v is not None:
            v = np.ascontiguousarray(v, dtype=float)
            h.update(repr(v.shape).encode() + v.tobytes())
    return h.hexdigest(), int(K), str(backend)


def _remember_topp(key: tuple[str, int, str], profile: ToppProfile) -> None:
    if key not in _TOPP_MEMO and len(_TOPP_MEMO) >= _TOPP_MEMO_SIZE:
        _TOPP_MEMO.pop(next(iter(_TOPP_MEMO)))  # the oldest
    _TOPP_MEMO.setdefault(key, profile)


def _shared_topp(robot: RobotModel, jp: JointPath, K: int, backend: str) -> ToppProfile:
    """:func:`~opvc_codegen.topp.solve_topp` with ``backend``, once per process and problem
    (:data:`_TOPP_MEMO`; the deterministic solve gives the same profile again). Never mutate it."""
    grid = _topp_grid(robot, jp, K)
    key = _topp_key(grid, K, backend)
    if key is not None and key in _TOPP_MEMO:
        return _TOPP_MEMO[key]
    profile = topp.solve_topp(robot, jp, K, backend=backend, grid=grid)
    if key is not None:
        _remember_topp(key, profile)
    return profile
