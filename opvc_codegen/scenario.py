"""Scenarios: one TOML file describes a whole experiment of the paper's Sec. IV.

Sections and keys (every key optional except the path; unknown keys are errors)::

    [scenario]   name, description, levels (a level set the scenario starts from: "experiment",
                 scenarios/experiment_levels.toml; its own keys override it)
    [robot]      model = "panda" | "ur5" | "xarm7" (built in, example-robot-data), or
                 urdf = "path/to/robot.urdf" (relative: to the scenario file's folder) with
                 joints = ["j1", ...] (the actuated chain, base to tip; other joints locked at 0)
                 and tip_frame = "<link>"; for a built-in both default to the robot's own.
                 torque_limits = "cylindrical" | "zigzag" (Table I, Panda only) | [n numbers, N m,
                 symmetric] (default: the Panda's "cylindrical", else the URDF's <limit effort>),
                 velocity_limits = [n numbers, rad/s] (default: Franka's / the URDF's),
                 acceleration_limits = [n numbers, rad/s²] (required but for the Panda: a URDF
                 has none), q_home = [n numbers, rad] (the IK's initial guess at s = 0).
                 n is the robot's joint count; every per-joint list below has n entries.
                 (opvc_codegen.robot_description.RobotSpec / describe_robot: the checks and their errors.)
    [path]       exactly one of: builtin = "cylinder" | "zigzag"
                                 x, y, z = expressions in s (numbers, s, pi, e, elementary functions)
                                 waypoints = [[x, y, z], ...]   (a smooth C2 path is fitted)
                 and tool_rpy = [roll, pitch, yaw] (rad, URDF convention: the constant tool
                 orientation R0 = Rz Ry Rx, kinematics.tool_rotation; default the tool's z axis
                 pointing down, R0 = diag(1, -1, -1) = [pi, 0, 0])
    [true_model] mass_scale = 1.1, payload_kg = 0.0, payload_com = [0, 0, 0] (m, in the tool frame),
                 link_mass_error = 0.0 (per body b: mass and rotational inertia × (1 + u_b), CoM
                 × (1 + v_b) componentwise, u_b, v_b uniform in ±value, on top of mass_scale/payload;
                 model.LinkPerturbation), link_seed = 0,
                 viscous_friction = [n numbers] (N m s/rad), coulomb_friction = [n numbers] (N m)
                 (joint friction of the DART plant, model.JointFriction), and two additions to
                 issue 8's list: coulomb_velocity = [n numbers] (rad/s; v_s > 0 smooths sign(q̇)
                 into tanh(q̇/v_s), Gaz et al. 2019), armature = [n numbers] (kg m², reflected
                 motor inertia added to the diagonal of B(q)). Unset lists mean zeros.
                 friction_model = "tanh" (F_c tanh(q̇/v_s), or sign with v_s = 0) | "gaz" (Gaz et
                 al.'s sigmoid with the offset friction_offset = [n numbers] φ3 in [-1, 1] rad/s;
                 model.JointFriction), friction_error = 0.0 in [0, 1) with friction_seed = 0
                 (per joint F_c, F_v × (1 + u_j), v_s × (1 + w_j), u, w uniform in ±value),
                 torque_rate_limit = N m/s, a number or [n numbers] in [0, 1e6] (libfranka's
                 limitRate on the torque the user sends, gravity and F̂ excluded; libfranka's
                 kMaxTorqueRate = 1000; default off), substeps = 1 (DART steps per 1 ms control
                 step, 1..100, the torque held).
    [sensors]    q_noise_std = 0.0 (rad), dq_noise_std = 0.0 (rad/s): white Gaussian noise on each
                 measured joint position / velocity; seed = 0; dropout = 0.0 (probability in
                 [0, 1) per step that the measurement is lost: NaN delivered, the last valid one held)
    [grid]       topp_intervals = 1000 (K of the TOPP), ik_points = 2001
    [ik]         motion_weights = [1, 1, 1, 1, 1, 1, 3] (W of the posture objective, ik.IkSettings)
    [controller] law = "computed_torque" (eq. 18) | "experiment" (eq. 37),
                 omega0 = 40 pi (rad/s, the gains of (18)),
                 kq = [n], kd = [n] (K_q, D_q diagonals of (37), only with law = "experiment";
                 default the paper's EXPERIMENT_KQ / EXPERIMENT_KD, which are the Panda's: any
                 other robot must give both, there is no scaling rule for another arm's gains),
                 friction_compensation = 1.0 (the scale c of the F̂ (37) adds),
                 friction_viscous, friction_coulomb, friction_velocity = [n numbers] (the
                 controller's own friction model F̂ = c (F_v q̇ + F_c tanh(q̇/v_s)), never the
                 plant's; law = "experiment" only; default PANDA_CONTROLLER_FRICTION on the Panda,
                 zeros on another robot: controller_friction),
                 delay_steps = 0 (the commanded torque reaches the plant this many 1 ms steps late)
    [critical]   eps = 0.1   (relative torque margin of the critical-region criterion, see mvc.py)
                 criterion = "margin" | "points" (where w(s) of eq. 33 is w_high: the critical
                 regions, dilated, or the paper's ± halfwidth around every critical/tangency
                 point; mvc.WEIGHTING_CRITERIA), halfwidth = 0.02 (in s, only with "points";
                 mvc.DEFAULT_HALFWIDTH gives the reason)
    [pvc]        alpha = 100 (eq. 13), inversion_policy = "saturate" | "least_violation"
                 (the base of every method: [adaptive] and [opvc] inherit them unless they set them),
                 terminal_stop = true (the end-of-path rule of every method, [opvc_robust] included,
                 set here only: opvc_runtime.control.reference; false = the paper's law (13) with the guard)
    [adaptive]   the fields of AdaptiveParams (k_gamma = 5, smallest inversion-free on this setup),
                 k_gamma_paper = 1900
    [opvc]       the fields of OpvcParams (k_gamma = 200, w_high = 1500, w_low = 50, delta_s = 0.04,
                 N = 5: Table II)
    [opvc_robust] the fields of OpvcRobustParams (robust OPVC, beyond the paper; inherits neither
                 [opvc] nor [pvc], but for [pvc] terminal_stop: the same defaults for every scenario)

The method sections are derived from the frozen dataclasses :class:`PvcParams`,
:class:`AdaptiveParams` and :class:`OpvcParams`, which hold the one set of defaults and validate in
``__post_init__``; the same names are used on the command line, in Python and in results.json.

Which robot the true-model TOPP (T_true) uses: the plant's rigid bodies as a whole — mass_scale,
payload, the per-link perturbation and the armature (a plant property the nominal model does not
know, but the true robot's torque needs it: J q̈). Joint friction, sensor noise, dropout and delay
are not in it: the TOPP (23)-(27) has no velocity-dependent term and T_true is a planning bound.

Built-in scenarios (``cylinder``, ``zigzag``, ``cylinder_experiment``, ``zigzag_experiment``,
``ur5_circle``, ``xarm7_circle``) ship as package data; ``opvc scenario show NAME``
prints one to copy and edit.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import MISSING, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Mapping

from .defaults import BRAKE_N, N_JOINTS, OPVC_N
from .errors import ParameterError, ScenarioError

BUILTIN_SCENARIOS = ("cylinder", "zigzag", "cylinder_experiment", "zigzag_experiment", "ur5_circle",
                     "xarm7_circle")

#: ``[controller] law`` values: computed torque (18) and the experiment's law (37).
CONTROL_LAWS = ("computed_torque", "experiment")
#: Gains of the experiment's law (37), Sec. V of the paper (N m/rad, N m s/rad): the defaults of
#: ``[controller] kq``, ``kd`` (opvc_runtime.control.controller uses these, one definition).
EXPERIMENT_KQ = (800.0, 800.0, 800.0, 800.0, 250.0, 150.0, 50.0)
EXPERIMENT_KD = (60.0, 60.0, 60.0, 60.0, 30.0, 25.0, 15.0)
#: The controller's own friction model F̂ of (37) (FCI's internal compensation; the paper gives no
#: values): the defaults of ``[controller] friction_viscous`` (N m s/rad), ``friction_coulomb``
#: (N m), ``friction_velocity`` (rad/s) on the Panda: Gaz et al. (RA-L 2019)'s identified sigmoid
#: without its offset φ3, F_c = φ1/2 and v_s = 2/φ2 rounded to 0.01 (the values the experiment
#: scenarios cite), F_v = 0 (their model has none). On any other robot the default is zeros (no
#: identified model): :func:`controller_friction`.
PANDA_CONTROLLER_FRICTION = {
    "friction_viscous": (0.0,) * 7,
    "friction_coulomb": (0.27, 0.44, 0.32, 0.64, 0.42, 0.15, 0.28),
    "friction_velocity": (0.39, 0.22, 0.20, 0.36, 0.24, 0.12, 0.19),
}
#: ``[true_model] torque_rate_limit``'s bound (N m/s): far above libfranka's kMaxTorqueRate
#: (1000 N m/s); larger is a typo, not an interface.
MAX_TORQUE_RATE = 1e6
#: ``[true_model] substeps``: DART steps per 1 ms control step (the torque held), 1 ..
MAX_SUBSTEPS = 100

@dataclass(frozen=True)
class PathSpec:
    """Which tip path: a built-in name, parametric expressions, or waypoints."""

    builtin: str | None = None
    expressions: tuple[str, str, str] | None = None
    waypoints: tuple[tuple[float, float, float], ...] | None = None


INVERSION_POLICIES = ("saturate", "least_violation")


def _number(cls_name: str, name: str, value: Any, *, integer: bool = False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise ParameterError(f"{cls_name}: {name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{cls_name}: {name} must be finite, got {value!r}")
    if integer:
        if not x.is_integer():
            raise ParameterError(f"{cls_name}: {name} must be an integer, got {value!r}")
        return int(x)
    return x


@dataclass(frozen=True)
class PvcParams:
    """PVC, eqs. (12)-(13); also the base of the scaling methods.

    alpha: α of eq. (13) (> 0; why 100: :mod:`opvc_runtime.control.reference`).
    inversion_policy: what sat(·) does when the online bounds invert (eq. 11): ``saturate``
    (the paper's sat taken literally) or ``least_violation``.
    terminal_stop: beyond the paper, the same for every method: within 1/α of the end (s > 1 − 1/α,
    ṡ > 0) u = −ṡ²/(2(1 − s)), the constant deceleration that stops exactly at s = 1, before
    the method's saturation; ``False``: the paper's u of (13)/(14), only raised to at least that
    value (the terminal guard of :mod:`opvc_runtime.control.reference`). In a scenario only ``[pvc]``
    sets it, for every method at once. (With α <= 1 the zone is the whole path.)
    """

    method: ClassVar[str] = "pvc"
    alpha: float = 100.0
    inversion_policy: str = "saturate"
    terminal_stop: bool = True

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):  # coerce numbers once: float fields are floats, int fields ints
            v = getattr(self, f.name)
            if f.type in ("float", "int"):
                object.__setattr__(self, f.name, _number(name, f.name, v, integer=f.type == "int"))
            elif f.type == "bool" and not isinstance(v, bool):
                raise ParameterError(f"{name}: {f.name} must be true or false, got {v!r}")
        if self.inversion_policy not in INVERSION_POLICIES:
            raise ParameterError(f"{name}: unknown inversion_policy {self.inversion_policy!r}; "
                                 f"choose one of {', '.join(INVERSION_POLICIES)}")
        if self.alpha <= 0:
            raise ParameterError(f"{name}: alpha must be > 0 (eq. 13), got {self.alpha!r}")
        self._check(name)

    def _check(self, name: str) -> None:
        pass

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class AdaptiveParams(PvcParams):
    """PVC with adaptive scaling, eqs. (14)-(17).

    k_gamma: k_γ of the adaptive law (17) (>= 0). sdot_r_min: below this ṡ_r (1/s) γ̂ = ṡ/ṡ_r is
    undefined and γ is not adapted. gamma_min: floor of γ, in (0, 1].
    """

    method: ClassVar[str] = "adaptive"
    k_gamma: float = 5.0
    sdot_r_min: float = 1e-3
    gamma_min: float = 0.01

    def _check(self, name: str) -> None:
        if self.k_gamma < 0:
            raise ParameterError(f"{name}: k_gamma must be >= 0, got {self.k_gamma!r}")
        if self.sdot_r_min < 0:
            raise ParameterError(f"{name}: sdot_r_min must be >= 0, got {self.sdot_r_min!r}")
        if not 0 < self.gamma_min <= 1:
            raise ParameterError(f"{name}: gamma_min must be in (0, 1], got {self.gamma_min!r}")


@dataclass(frozen=True)
class OpvcParams(PvcParams):
    """OPVC, QP (33)-(36) and the low-pass filter of γ (Table II values).

    k_gamma: gain of the filter dγ/ds = k_γ(γ̂_opt − γ). w_high, w_low: w(s) of eq. (33) inside /
    outside the critical regions (the paper's w_h, w_l). delta_s: horizon Δs (fraction of s,
    (0, 1]). N: horizon points (>= 2). gamma_min: floor of γ.
    """

    method: ClassVar[str] = "opvc"
    k_gamma: float = 200.0
    w_high: float = 1.5e3
    w_low: float = 50.0
    delta_s: float = 0.04
    N: int = OPVC_N
    gamma_min: float = 0.01

    def _check(self, name: str) -> None:
        if self.k_gamma < 0:
            raise ParameterError(f"{name}: k_gamma must be >= 0, got {self.k_gamma!r}")
        for w in ("w_high", "w_low"):
            if getattr(self, w) < 0:
                raise ParameterError(f"{name}: {w} must be >= 0 (eq. 33), got {getattr(self, w)!r}")
        if not 0 < self.delta_s <= 1:
            raise ParameterError(f"{name}: delta_s must be in (0, 1], got {self.delta_s!r}")
        if self.N < 2:
            raise ParameterError(f"{name}: N must be >= 2 (horizon points), got {self.N!r}")
        if not 0 < self.gamma_min <= 1:
            raise ParameterError(f"{name}: gamma_min must be in (0, 1], got {self.gamma_min!r}")


#: ``[opvc_robust] weighting`` values (see :class:`OpvcRobustParams`).
ROBUST_WEIGHTINGS = ("online", "regions", "uniform")
#: ``[opvc_robust] prediction`` values: the corrected model (1+θ)(a x + Ĝ) + r̂, or the paper's (34).
ROBUST_PREDICTIONS = ("theta", "paper")


@dataclass(frozen=True)
class OpvcRobustParams(OpvcParams):
    """Robust OPVC (``opvc_robust``, beyond the paper; design in opvc_runtime.control.robust.OPVCRobust).

    The OPVC fields (the paper's QP (33)-(36), filter, horizon) are OpvcParams' — the Python
    class shares their definitions and checks — but the TOML section is ``[opvc_robust]`` only:
    it inherits neither [opvc] nor [pvc] (but for the shared ``[pvc] terminal_stop``), so every
    scenario runs it with these same defaults unless [opvc_robust] itself sets a key. Additional
    fields:

    θ estimator (per-joint relative model error): theta_time T_θ (s, EW least-squares time
    constant), theta_reg ρ (N m, regulariser), theta_min/theta_max (clip), residual_time (s,
    low-pass of the additive residual r̂; 0: no r̂), huber (residual clip in σ̂ for the variance;
    0: off). Noise margin: margin_sigma κ_σ (rows shrunk by κ_σ σ̂; 0: off), margin_headroom β
    (the margin is at most β × the row's headroom at x = 0). Braking look-ahead: brake_horizon L
    (fraction of s), brake_N M (grid intervals, >= 1), brake_kappa κ_b (fraction of the
    deceleration capability used; 0.85 because 0.95 overruns the end of tests/data/brake3.toml
    and 1.0 inverts on brake1.toml, which cylinder_experiment's 2.1 % would need: README, Robust
    OPVC, the κ_b × κ_σ trade-off). Ablation switches: braking (1: the QP row x <= x_b of the
    look-ahead; 0: off, the grid still serves the online w), prediction ("theta" | "paper"), weighting
    ("online" | "regions" = the offline critical regions | "uniform" = w_low), brake_state (1: if
    ṡ² is above what can still be braked, command s̈_min), denoised_bounds (1: saturate with the
    de-noised bounds once θ has settled). The end of the path is every method's ``terminal_stop``
    (set in [pvc], which [opvc_robust] takes that one key from).
    """

    method: ClassVar[str] = "opvc_robust"
    theta_time: float = 0.2
    theta_reg: float = 1.0
    theta_min: float = -0.5
    theta_max: float = 1.0
    residual_time: float = 0.02
    huber: float = 4.0
    margin_sigma: float = 0.75
    margin_headroom: float = 0.5
    brake_horizon: float = 0.3
    brake_N: int = BRAKE_N
    brake_kappa: float = 0.85
    braking: int = 1
    prediction: str = "theta"
    weighting: str = "online"
    brake_state: int = 1
    denoised_bounds: int = 1

    def _check(self, name: str) -> None:
        super()._check(name)
        for f in ("theta_time", "theta_reg", "residual_time", "huber", "margin_sigma"):
            if getattr(self, f) < 0:
                raise ParameterError(f"{name}: {f} must be >= 0, got {getattr(self, f)!r}")
        if not self.theta_min <= 0 <= self.theta_max:
            raise ParameterError(f"{name}: need theta_min <= 0 <= theta_max, got {self.theta_min!r}, "
                                 f"{self.theta_max!r}")
        if self.theta_min <= -1:
            raise ParameterError(f"{name}: theta_min must be > -1 (1 + θ scales the model), got "
                                 f"{self.theta_min!r}")
        if not 0 <= self.margin_headroom < 1:
            raise ParameterError(f"{name}: margin_headroom must be in [0, 1), got {self.margin_headroom!r}")
        if self.brake_N < 1:
            raise ParameterError(f"{name}: brake_N must be >= 1 (intervals of the look-ahead grid), "
                                 f"got {self.brake_N!r}")
        if self.brake_horizon <= 0 or self.brake_horizon > 1:
            raise ParameterError(f"{name}: brake_horizon must be in (0, 1] (a fraction of s), got "
                                 f"{self.brake_horizon!r}")
        if not 0 < self.brake_kappa <= 1:
            raise ParameterError(f"{name}: brake_kappa must be in (0, 1], got {self.brake_kappa!r}")
        for f, allowed in (("prediction", ROBUST_PREDICTIONS), ("weighting", ROBUST_WEIGHTINGS)):
            if getattr(self, f) not in allowed:
                raise ParameterError(f"{name}: unknown {f} {getattr(self, f)!r}; choose one of "
                                     f"{', '.join(allowed)}")
        for f in ("braking", "brake_state", "denoised_bounds"):
            if getattr(self, f) not in (0, 1):
                raise ParameterError(f"{name}: {f} must be 0 or 1 (a switch), got {getattr(self, f)!r}")


#: The parameter class of each method.
METHOD_PARAMS: dict[str, type[PvcParams]] = {"pvc": PvcParams, "adaptive": AdaptiveParams,
                                             "opvc": OpvcParams, "opvc_robust": OpvcRobustParams}
METHODS = tuple(METHOD_PARAMS)


def method_params(method: str, params: PvcParams | Mapping[str, Any] | None = None,
                  **overrides: Any) -> PvcParams:
    """The parameters of ``method``: its defaults, or ``params`` (a dataclass or a mapping of
    field names), with ``overrides`` applied by :func:`dataclasses.replace`; validated.

    Raises :class:`ParameterError` naming an unknown key and the allowed ones.
    """
    if method not in METHOD_PARAMS:
        raise ParameterError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    cls = METHOD_PARAMS[method]
    allowed = [f.name for f in fields(cls)]
    if isinstance(params, PvcParams):
        if type(params) is not cls:
            raise ParameterError(f"method {method!r} needs {cls.__name__}, got {type(params).__name__}")
        base, given = params, dict(overrides)
    else:
        base, given = cls(), {**dict(params or {}), **overrides}
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ParameterError(f"unknown parameter(s) {', '.join(map(repr, unknown))} for method "
                             f"{method!r}; allowed: {', '.join(allowed)}")
    return replace(base, **given) if given else base


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario; its field defaults are the defaults of the TOML keys."""

    name: str
    path: PathSpec
    description: str = ""
    robot_model: str | None = "panda"             # None: robot given by urdf
    tip_frame: str = "panda_hand_tcp"             # resolved: the robot's own when not given
    torque_limits: str | tuple[float, ...] | None = "cylindrical"   # None: the URDF's effort
    urdf: str | None = None                       # absolute path (resolved against the file's folder)
    joints: tuple[str, ...] | None = None         # None: the built-in robot's chain
    velocity_limits: tuple[float, ...] | None = None
    acceleration_limits: tuple[float, ...] | None = None
    q_home: tuple[float, ...] | None = None
    n_joints: int = N_JOINTS                      # the robot's joint count (every per-joint list)
    tool_rpy: tuple[float, float, float] | None = None   # [path] tool_rpy; None: tool z down
    mass_scale: float = 1.1
    payload_kg: float = 0.0
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    topp_intervals: int = 1000
    ik_points: int = 2001
    motion_weights: tuple[float, ...] | None = None   # None: ik.IkSettings' W
    omega0: float = 40 * math.pi
    eps: float = 0.1
    critical_criterion: str = "margin"   # [critical] criterion (mvc.WEIGHTING_CRITERIA)
    critical_halfwidth: float = 0.02     # [critical] halfwidth = mvc.DEFAULT_HALFWIDTH
    pvc: PvcParams = field(default_factory=PvcParams)
    adaptive: AdaptiveParams = field(default_factory=AdaptiveParams)
    opvc: OpvcParams = field(default_factory=OpvcParams)
    opvc_robust: OpvcRobustParams = field(default_factory=OpvcRobustParams)
    k_gamma_paper: float = 1900.0
    # [true_model] beyond the mass scale (issue 8); None lists mean zeros
    link_mass_error: float = 0.0
    link_seed: int = 0
    viscous_friction: tuple[float, ...] | None = None
    coulomb_friction: tuple[float, ...] | None = None
    coulomb_velocity: tuple[float, ...] | None = None
    armature: tuple[float, ...] | None = None
    friction_model: str = "tanh"                       # model.FRICTION_MODELS
    friction_offset: tuple[float, ...] | None = None   # φ3 of "gaz" (rad/s); None: zeros
    friction_error: float = 0.0                        # per-joint ± error on F_c, F_v and v_s
    friction_seed: int = 0
    torque_rate_limit: tuple[float, ...] | None = None  # N m/s per joint; None: off
    substeps: int = 1                                  # DART steps per control step
    # [sensors]
    q_noise_std: float = 0.0
    dq_noise_std: float = 0.0
    sensor_seed: int = 0
    dropout: float = 0.0
    # [controller] beyond omega0
    law: str = "computed_torque"
    kq: tuple[float, ...] | None = None      # None: EXPERIMENT_KQ (law = "experiment")
    kd: tuple[float, ...] | None = None
    friction_compensation: float = 1.0
    friction_viscous: tuple[float, ...] | None = None   # F̂'s own model; None: controller_friction
    friction_coulomb: tuple[float, ...] | None = None
    friction_velocity: tuple[float, ...] | None = None
    delay_steps: int = 0
    source: str = ""

    def params(self, method: str) -> PvcParams:
        """The scenario's parameters of ``method`` (``pvc``, ``adaptive``, ``opvc``)."""
        method_params(method)  # names the allowed methods
        return getattr(self, method)

    @property
    def robot_spec(self):
        """The ``[robot]`` table as an :class:`opvc_codegen.robot_description.RobotSpec` (``load_robot``,
        ``RobotPlant(robot=...)``)."""
        from .robot_description import RobotSpec

        return RobotSpec(model=self.robot_model, urdf=self.urdf, joints=self.joints,
                         tip_frame=self.tip_frame, torque_limits=self.torque_limits,
                         velocity_limits=self.velocity_limits,
                         acceleration_limits=self.acceleration_limits, q_home=self.q_home)


#: Default of each Scenario field (the one place the TOML defaults live, besides the Params).
_DEFAULT = {f.name: (f.default if f.default is not MISSING else f.default_factory())  # type: ignore[misc]
            for f in fields(Scenario) if f.default is not MISSING or f.default_factory is not MISSING}

_TOML_TYPES = {"float": (int, float), "int": int, "str": str, "bool": bool}


#: method parameters that only [pvc] sets, for every method at once
PVC_ONLY_PARAMS = ("terminal_stop",)


def _param_schema(cls: type[PvcParams]) -> dict[str, type | tuple[type, ...]]:
    return {f.name: _TOML_TYPES[f.type] for f in fields(cls)  # type: ignore[index]
            if cls is PvcParams or f.name not in PVC_ONLY_PARAMS}


_SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
    "scenario": {"name": str, "description": str, "levels": str},
    "robot": {"model": str, "urdf": str, "joints": list, "tip_frame": str,
              "torque_limits": (str, list), "velocity_limits": list, "acceleration_limits": list,
              "q_home": list},
    "path": {"builtin": str, "x": (str, int, float), "y": (str, int, float),
             "z": (str, int, float), "waypoints": list, "tool_rpy": list},
    "true_model": {"mass_scale": (int, float), "payload_kg": (int, float), "payload_com": list,
                   "link_mass_error": (int, float), "link_seed": int, "viscous_friction": list,
                   "coulomb_friction": list, "coulomb_velocity": list, "armature": list,
                   "friction_model": str, "friction_offset": list, "friction_error": (int, float),
                   "friction_seed": int, "torque_rate_limit": (int, float, list), "substeps": int},
    "sensors": {"q_noise_std": (int, float), "dq_noise_std": (int, float), "seed": int,
                "dropout": (int, float)},
    "grid": {"topp_intervals": int, "ik_points": int},
    "ik": {"motion_weights": list},
    "controller": {"omega0": (int, float), "law": str, "kq": list, "kd": list,
                   "friction_compensation": (int, float), "delay_steps": int,
                   "friction_viscous": list, "friction_coulomb": list, "friction_velocity": list},
    "critical": {"eps": (int, float), "criterion": str, "halfwidth": (int, float)},
    "pvc": _param_schema(PvcParams),
    "adaptive": {**_param_schema(AdaptiveParams), "k_gamma_paper": (int, float)},
    "opvc": _param_schema(OpvcParams),
    "opvc_robust": _param_schema(OpvcRobustParams),
}


# ---------------------------------------------------------------------------------------------
# Ranges: every numeric key of _SCHEMA has one here, with the reason for its bounds. The one
# place they live: _from_data enforces them (after each key's own check) for the TOML and --set
# alike, ``opvc scenario keys`` prints them, and tests/test_scenario_fuzz.py draws every key of the schema from them
# (a numeric key without a range fails that test).


@dataclass(frozen=True)
class KeyRange:
    """The accepted values of one numeric key: lo <= x <= hi (``lo_open``/``hi_open``: strict),
    an integer if ``integer``; ``length`` None for a scalar, ``"n"`` for one entry per joint
    (checked against the robot once it is known), an int for a fixed-length list; ``unit`` and
    ``why`` (the reason for the bounds) are printed by ``opvc scenario keys``."""

    lo: float
    hi: float
    unit: str
    why: str
    integer: bool = False
    length: int | str | None = None
    lo_open: bool = False
    hi_open: bool = False

    def describe(self) -> str:
        def num(x: float) -> str:
            return str(int(x)) if self.integer else f"{x:g}"

        interval = (("(" if self.lo_open else "[") + f"{num(self.lo)}, {num(self.hi)}"
                    + (")" if self.hi_open else "]"))
        kind = "an integer" if self.integer else "a number"
        shape = ("" if self.length is None else
                 " each, one per joint" if self.length == "n" else f" each, {self.length} of them")
        return f"{kind} in {interval}{' ' + self.unit if self.unit else ''}{shape}"

    def contains(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.integer and not float(x).is_integer():
            return False
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below


#: The schema (section -> key -> accepted TOML types), read-only: what the fuzz test enumerates.
SCHEMA = _SCHEMA

_SEED = KeyRange(0, 2**32 - 1, "", "a numpy seed (32 bits)", integer=True)
_SWITCH = KeyRange(0, 1, "", "a switch: 0 off, 1 on", integer=True)
_LENGTH_M = KeyRange(-5.0, 5.0, "m", "a position within 5 m of the base: no arm modelled here reaches farther")

#: ``section.key`` -> its range (every numeric key of the non-method sections).
KEY_RANGES: dict[str, KeyRange] = {
    "robot.torque_limits": KeyRange(0, 1e5, "N m", "symmetric limits, > 0; 1e5 N m is beyond any "
                                    "arm's actuator", length="n", lo_open=True),
    "robot.velocity_limits": KeyRange(0, 1e3, "rad/s", "> 0; 1e3 rad/s is beyond any joint",
                                      length="n", lo_open=True),
    "robot.acceleration_limits": KeyRange(0, 1e5, "rad/s²", "> 0; 1e5 rad/s² is beyond any joint",
                                          length="n", lo_open=True),
    "robot.q_home": KeyRange(-2 * math.pi, 2 * math.pi, "rad", "one turn either way", length="n"),
    "path.x": _LENGTH_M, "path.y": _LENGTH_M, "path.z": _LENGTH_M,
    "path.waypoints": KeyRange(-5.0, 5.0, "m", "[x, y, z] points within 5 m of the base", length=3),
    "path.tool_rpy": KeyRange(-2 * math.pi, 2 * math.pi, "rad", "roll, pitch, yaw: one turn either "
                              "way", length=3),
    "true_model.mass_scale": KeyRange(0, 100, "", "> 0; a true robot over 100x its model is not a "
                                      "model error", lo_open=True),
    "true_model.payload_kg": KeyRange(0, 100, "kg", "the Panda carries 3 kg; 100 kg bounds every "
                                      "arm here"),
    "true_model.payload_com": KeyRange(-2.0, 2.0, "m", "within 2 m of the tip frame", length=3),
    "true_model.link_mass_error": KeyRange(0, 1, "", "a relative error; 1 would allow zero mass "
                                           "(model.validate_link_mass_error)", hi_open=True),
    "true_model.link_seed": _SEED,
    "true_model.viscous_friction": KeyRange(0, 1e3, "N m s/rad", "Gaz et al. identify < 1 on the "
                                            "Panda; 1e3 bounds any joint", length="n"),
    "true_model.coulomb_friction": KeyRange(0, 1e3, "N m", "Gaz et al. identify < 1 on the Panda; "
                                            "1e3 bounds any joint", length="n"),
    "true_model.coulomb_velocity": KeyRange(0, 100, "rad/s", "the tanh smoothing v_s (0: sign); "
                                            "Gaz et al. identify 0.1-0.4", length="n"),
    "true_model.armature": KeyRange(0, 100, "kg m²", "reflected motor inertia (the Panda's is "
                                    "about 0.1); 100 bounds any joint", length="n"),
    "true_model.friction_offset": KeyRange(-1, 1, "rad/s", "φ3 of Gaz et al.'s sigmoid (identified "
                                           "|φ3| < 0.1 on the Panda)", length="n"),
    "true_model.friction_error": KeyRange(0, 1, "", "a relative per-joint error; 1 would allow zero "
                                          "friction parameters", hi_open=True),
    "true_model.friction_seed": _SEED,
    "true_model.torque_rate_limit": KeyRange(0, MAX_TORQUE_RATE, "N m/s", "0 is off; libfranka's "
                                             "kMaxTorqueRate is 1000", length="n"),
    "true_model.substeps": KeyRange(1, MAX_SUBSTEPS, "", "DART steps per 1 ms control step",
                                    integer=True),
    "sensors.q_noise_std": KeyRange(0, 1, "rad", "a standard deviation; 1 rad is no measurement"),
    "sensors.dq_noise_std": KeyRange(0, 100, "rad/s", "a standard deviation; 100 rad/s is no "
                                     "measurement"),
    "sensors.seed": _SEED,
    "sensors.dropout": KeyRange(0, 1, "", "a probability per step; 1 would lose every measurement",
                                hi_open=True),
    "grid.topp_intervals": KeyRange(10, 20000, "", "K of the TOPP; 20000 (20x the default) bounds "
                                    "the NLP's memory and time", integer=True),
    "grid.ik_points": KeyRange(11, 100001, "", "IK nodes; 100001 (50x the default) bounds the IK's "
                               "time", integer=True),
    "ik.motion_weights": KeyRange(0, 1e6, "", "W of the posture objective, > 0", length="n",
                                  lo_open=True),
    "controller.omega0": KeyRange(0, 1e4, "rad/s", "> 0; the 1 kHz loop's Nyquist rate is "
                                  "3142 rad/s, 1e4 is beyond any gain it can carry", lo_open=True),
    "controller.kq": KeyRange(0, 1e5, "N m/rad", "K_q of (37) (the paper's: 50-800)", length="n"),
    "controller.kd": KeyRange(0, 1e4, "N m s/rad", "D_q of (37) (the paper's: 15-60)", length="n"),
    "controller.friction_viscous": KeyRange(0, 1e3, "N m s/rad", "F̂'s own model (Gaz et al.: < 1 "
                                            "on the Panda)", length="n"),
    "controller.friction_coulomb": KeyRange(0, 1e3, "N m", "F̂'s own model (Gaz et al.: < 1 on the "
                                            "Panda)", length="n"),
    "controller.friction_velocity": KeyRange(0, 100, "rad/s", "F̂'s tanh smoothing v_s (0: sign)",
                                             length="n"),
    "controller.friction_compensation": KeyRange(0, 2, "", "a fraction of the plant's friction; "
                                                 "2 is twice over-compensated"),
    "controller.delay_steps": KeyRange(0, 20, "steps of 1 ms", "20 ms is 20x the experiment's "
                                       "1 ms, and the laws here are unstable far below it (beyond "
                                       "4 steps for (18) at omega0 = 40 pi; opvc_runtime.simulation.stability, "
                                       "whose loop matrix has n(d + 2) rows)", integer=True),
    "critical.eps": KeyRange(0, 1, "", "a relative torque margin of the critical-region criterion",
                             lo_open=True),
    "critical.halfwidth": KeyRange(0, 0.5, "", "a half-length in s (mvc.check_weighting_rule)",
                                   lo_open=True, hi_open=True),
    "adaptive.k_gamma_paper": KeyRange(0, 1e6, "", "k_γ of (17); the paper's is 1900"),
}

#: Method-section field -> its range, for every section that has the field ([pvc], [adaptive],
#: [opvc], [opvc_robust]; PvcParams and subclasses).
PARAM_RANGES: dict[str, KeyRange] = {
    "alpha": KeyRange(0, 1e6, "1/s", "α of (13), > 0 (the paper's: 100)", lo_open=True),
    "k_gamma": KeyRange(0, 1e6, "", "k_γ of (17) or of OPVC's filter (the paper's: 200-1900)"),
    "sdot_r_min": KeyRange(0, 1, "1/s", "below it γ is not adapted"),
    "gamma_min": KeyRange(0, 1, "", "the floor of γ", lo_open=True),
    "w_high": KeyRange(0, 1e9, "", "w_h of (33) (the paper's: 1.5e3-5e3)"),
    "w_low": KeyRange(0, 1e9, "", "w_l of (33) (the paper's: 50)"),
    "delta_s": KeyRange(0, 1, "", "the horizon Δs, a fraction of s", lo_open=True),
    "N": KeyRange(2, 50, "", "horizon points; each N is its own generated QP", integer=True),
    "theta_time": KeyRange(0, 100, "s", "EW least-squares time constant of θ"),
    "theta_reg": KeyRange(0, 1e6, "N m", "regulariser of θ"),
    "theta_min": KeyRange(-1, 0, "", "clip of θ; 1 + θ scales the model", lo_open=True),
    "theta_max": KeyRange(0, 100, "", "clip of θ"),
    "residual_time": KeyRange(0, 100, "s", "low-pass of r̂ (0: no r̂)"),
    "huber": KeyRange(0, 1e3, "", "residual clip in σ̂ (0: off)"),
    "margin_sigma": KeyRange(0, 100, "", "κ_σ, rows shrunk by κ_σ σ̂"),
    "margin_headroom": KeyRange(0, 1, "", "the margin's share of a row's headroom", hi_open=True),
    "brake_horizon": KeyRange(0, 1, "", "the look-ahead, a fraction of s", lo_open=True),
    "brake_N": KeyRange(1, 1000, "", "intervals of the look-ahead grid (its recursion runs every "
                        "step)", integer=True),
    "brake_kappa": KeyRange(0, 1, "", "fraction of the deceleration capability", lo_open=True),
    "braking": _SWITCH, "brake_state": _SWITCH, "denoised_bounds": _SWITCH,
}

#: Method sections (their numeric keys take their range from PARAM_RANGES).
METHOD_SECTIONS = ("pvc", "adaptive", "opvc", "opvc_robust")


def key_range(section: str, key: str) -> KeyRange | None:
    """The range of ``[section] key``, or None for a key that is not numeric."""
    if section in METHOD_SECTIONS and key in PARAM_RANGES:
        return PARAM_RANGES[key]
    return KEY_RANGES.get(f"{section}.{key}")


def _numbers(value: Any) -> list[Any] | None:
    """The numbers of a scalar or a (nested) list value; None if something else is inside."""
    items = value if isinstance(value, list) else [value]
    out: list[Any] = []
    for v in items:
        if isinstance(v, list):
            inner = _numbers(v)
            if inner is None:
                return None
            out.extend(inner)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(v)
        else:
            return None
    return out


def _check_range(section: str, key: str, value: Any, origin: str) -> None:
    """One line naming the key, its range and the reason when a number of ``value`` is outside
    it. Shapes (lengths, [x, y, z] points), a string where a number may also stand (``path.x``
    expressions, a ``torque_limits`` set name) and non-numbers inside a list are left to the
    key's own check; per-joint lengths are checked once the robot is known."""
    rng = key_range(section, key)
    if rng is None or isinstance(value, str):
        return
    nums = _numbers(value)
    if nums is None:
        return
    bad = [x for x in nums if not rng.contains(float(x))]
    if bad:
        raise ScenarioError(f"{origin}: [{section}] {key} must be {rng.describe()} ({rng.why}), "
                            f"got {bad[0]!r}")


def key_listing() -> str:
    """Every key of the schema with its type and, for a numeric key, its range and reason (``opvc
    scenario keys``)."""
    lines = []
    for section, keys in _SCHEMA.items():
        lines.append(f"[{section}]")
        for key, want in keys.items():
            rng = key_range(section, key)
            names = want.__name__ if isinstance(want, type) else "/".join(t.__name__ for t in want)
            desc = f"{rng.describe()}: {rng.why}" if rng is not None else names
            lines.append(f"  {key:22s} {desc}")
    return "\n".join(lines) + "\n"


def _check_types(data: dict[str, Any], origin: str) -> None:
    for section, body in data.items():
        if section not in _SCHEMA:
            raise ScenarioError(
                f"{origin}: unknown section [{section}]; allowed: {', '.join(_SCHEMA)}"
            )
        if not isinstance(body, dict):
            raise ScenarioError(f"{origin}: [{section}] must be a table")
        for key, value in body.items():
            allowed = _SCHEMA[section]
            if key in PVC_ONLY_PARAMS and section in METHOD_PARAMS and key not in allowed:
                raise ScenarioError(f"{origin}: [{section}] {key} is shared by every method: set it "
                                    f"in [pvc] (pvc.{key})")
            if key not in allowed:
                raise ScenarioError(
                    f"{origin}: unknown key {key!r} in [{section}]; allowed: {', '.join(allowed)}"
                )
            want = allowed[key]
            if isinstance(value, bool) is not (want is bool) or not isinstance(value, want):
                names = ("true or false" if want is bool else want.__name__ if isinstance(want, type)
                         else "/".join(t.__name__ for t in want))
                raise ScenarioError(
                    f"{origin}: [{section}] {key} must be {names}, got {value!r}"
                )


def _positive(origin: str, what: str, value: float, *, allow_zero: bool = False) -> float:
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ScenarioError(f"{origin}: {what} must be {bound}, got {value!r}")
    return float(value)


def _path_spec(body: dict[str, Any], origin: str) -> PathSpec:
    has_expr = any(k in body for k in ("x", "y", "z"))
    kinds = [k for k, present in (("builtin", "builtin" in body), ("x/y/z", has_expr),
                                  ("waypoints", "waypoints" in body)) if present]
    if len(kinds) != 1:
        raise ScenarioError(
            f"{origin}: [path] needs exactly one of builtin, x/y/z expressions or waypoints"
            f" (got {', '.join(kinds) or 'none'})"
        )
    if "builtin" in body:
        return PathSpec(builtin=body["builtin"])
    if has_expr:
        missing = [k for k in ("x", "y", "z") if k not in body]
        if missing:
            raise ScenarioError(f"{origin}: [path] expression for {', '.join(missing)} missing")
        return PathSpec(expressions=tuple(str(body[k]) for k in ("x", "y", "z")))  # type: ignore[arg-type]
    pts = body["waypoints"]
    try:
        wps = tuple(tuple(float(v) for v in p) for p in pts)
    except (TypeError, ValueError):
        raise ScenarioError(f"{origin}: [path] waypoints must be a list of [x, y, z] numbers") from None
    if len(wps) < 2 or any(len(p) != 3 for p in wps):
        raise ScenarioError(f"{origin}: [path] waypoints must be >= 2 points of [x, y, z]")
    return PathSpec(waypoints=wps)  # type: ignore[arg-type]


def parse_scenario(text: str, origin: str = "<scenario>", *, name: str | None = None,
                   base_dir: str | Path | None = None) -> Scenario:
    """Parse and validate scenario TOML text (``name`` defaults to [scenario] name, else the origin;
    a relative ``[robot] urdf`` is resolved against ``base_dir``, default the working directory)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: malformed TOML: {exc}") from None
    return _from_data(data, text, origin, name, base_dir)


def _robot(rob: Mapping[str, Any], origin: str, base_dir: str | Path | None) -> dict[str, Any]:
    """The [robot] table as Scenario fields, checked against its URDF (model.describe_robot: the
    chain, the joint types, the limits and their lengths; errors prefixed with the origin)."""
    from .robot_description import RobotSpec, describe_robot

    if "model" in rob and "urdf" in rob:
        raise ScenarioError(f"{origin}: [robot] give either model (a built-in robot) or urdf "
                            "(a file), not both")
    urdf = rob.get("urdf")
    if urdf is not None:
        p = Path(urdf).expanduser()
        if not p.is_absolute():  # relative to the scenario file, not to the working directory
            p = Path(base_dir if base_dir is not None else ".") / p
        urdf = os.path.abspath(p)
    joints = rob.get("joints")
    if joints is not None and not all(isinstance(j, str) for j in joints):
        raise ScenarioError(f"{origin}: [robot] joints must be a list of joint names (strings), "
                            f"got {joints!r}")
    kw = {"model": None if urdf is not None else rob.get("model", "panda"), "urdf": urdf,
          "joints": None if joints is None else tuple(joints), "tip_frame": rob.get("tip_frame")}
    for key in ("torque_limits", "velocity_limits", "acceleration_limits", "q_home"):
        v = rob.get(key)
        kw[key] = tuple(v) if isinstance(v, list) else v
    for key in ("torque_limits", "velocity_limits", "acceleration_limits", "q_home"):
        v = kw[key]
        if isinstance(v, tuple) and not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                            for x in v):
            raise ScenarioError(f"{origin}: [robot] {key} must be a list of numbers, got {list(v)!r}")
    try:
        desc = describe_robot(RobotSpec(**kw))
    except ScenarioError as exc:
        raise type(exc)(f"{origin}: [robot] {exc}") from None
    given = kw["torque_limits"]
    return {
        "robot_model": kw["model"], "urdf": urdf, "joints": kw["joints"],
        "tip_frame": desc.tip_frame,
        # a set name stays a name (Table I), numbers stay numbers, absent: the robot's default set
        # (the Panda's "cylindrical") or None (the URDF's effort)
        "torque_limits": (tuple(float(x) for x in given) if isinstance(given, tuple)
                          else given if given is not None else desc.torque_set),
        "velocity_limits": None if kw["velocity_limits"] is None else tuple(map(float, kw["velocity_limits"])),
        "acceleration_limits": (None if kw["acceleration_limits"] is None
                                else tuple(map(float, kw["acceleration_limits"]))),
        "q_home": None if kw["q_home"] is None else tuple(map(float, kw["q_home"])),
        "n_joints": desc.n_joints,
    }


def _tool_rpy(body: Mapping[str, Any], origin: str) -> tuple[float, float, float] | None:
    """[path] tool_rpy: 3 finite numbers (rad), or None (tool z axis down)."""
    rpy = body.get("tool_rpy")
    if rpy is None:
        return None
    if len(rpy) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                and math.isfinite(v) for v in rpy):
        raise ScenarioError(f"{origin}: [path] tool_rpy must be 3 finite numbers [roll, pitch, yaw] "
                            f"(rad), got {rpy!r}")
    return tuple(float(v) for v in rpy)  # type: ignore[return-value]


def _section_params(cls: type[PvcParams], body: Mapping[str, Any], base: Mapping[str, Any],
                    origin: str, section: str) -> PvcParams:
    own = {k: v for k, v in body.items() if k in _param_schema(cls)}
    try:
        return cls(**{**base, **own})
    except ParameterError as exc:
        raise ScenarioError(f"{origin}: [{section}] {str(exc).split(': ', 1)[1]}") from None


def _joint_list(origin: str, section: str, key: str, value: Any, n: int) -> tuple[float, ...]:
    """n finite numbers >= 0 (``model.validate_friction``, one definition), prefixed errors."""
    from .model_error import validate_friction

    try:
        return tuple(float(v) for v in validate_friction(key, value, n))
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [{section}] {exc}") from None


def _realism(data: dict[str, Any], origin: str, n: int, robot: str = "panda") -> dict[str, Any]:
    """The issue-8 keys of [true_model], [sensors] and [controller] as Scenario fields, validated
    (defaults: the Scenario field defaults, which reproduce the idealised setup bit for bit)."""
    from .model_error import validate_link_mass_error, validate_link_seed

    tm, sen, ctl = data.get("true_model", {}), data.get("sensors", {}), data.get("controller", {})
    D = _DEFAULT
    out: dict[str, Any] = {}
    try:
        out["link_mass_error"] = validate_link_mass_error(tm.get("link_mass_error", D["link_mass_error"]))
        out["link_seed"] = validate_link_seed(tm.get("link_seed", D["link_seed"]))
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [true_model] {exc}") from None
    for key in ("viscous_friction", "coulomb_friction", "coulomb_velocity", "armature"):
        out[key] = _joint_list(origin, "true_model", key, tm[key], n) if key in tm else None
    out.update(_plant_keys(tm, origin, n, out))
    for key, field_name in (("q_noise_std", "q_noise_std"), ("dq_noise_std", "dq_noise_std")):
        out[field_name] = _positive(origin, f"[sensors] {key} (a standard deviation)",
                                    sen.get(key, D[field_name]), allow_zero=True)
    seed = sen.get("seed", D["sensor_seed"])
    if seed < 0:
        raise ScenarioError(f"{origin}: [sensors] seed must be a non-negative integer, got {seed!r}")
    out["sensor_seed"] = int(seed)
    dropout = float(sen.get("dropout", D["dropout"]))
    if not (math.isfinite(dropout) and 0.0 <= dropout < 1.0):
        raise ScenarioError(f"{origin}: [sensors] dropout must be a probability in [0, 1) "
                            f"(1 would lose every measurement), got {sen['dropout']!r}")
    out["dropout"] = dropout
    law = ctl.get("law", D["law"])
    if law not in CONTROL_LAWS:
        raise ScenarioError(f"{origin}: [controller] unknown law {law!r}; choose one of "
                            f"{', '.join(CONTROL_LAWS)}")
    out["law"] = law
    gains = [k for k in ("kq", "kd") if k in ctl]
    if gains and law != "experiment":
        raise ScenarioError(f'{origin}: [controller] {"/".join(gains)} are the gains of law = '
                            f'"experiment"; law = "{law}" uses omega0 (remove them or set law = '
                            f'"experiment")')
    missing = [k for k in ("kq", "kd") if k not in ctl]
    if law == "experiment" and robot != "panda" and missing:
        raise ScenarioError(f'{origin}: [controller] law = "experiment" on robot {robot!r} needs '
                            f'kq and kd ({n} numbers each, N m/rad and N m s/rad): the default '
                            f'gains of (37) are the Panda\'s; set {" and ".join(missing)}')
    for key in ("kq", "kd"):
        out[key] = _joint_list(origin, "controller", key, ctl[key], n) if key in ctl else None
    out["friction_compensation"] = _positive(
        origin, "[controller] friction_compensation (the scale of F̂)",
        ctl.get("friction_compensation", D["friction_compensation"]), allow_zero=True)
    fkeys = [k for k in PANDA_CONTROLLER_FRICTION if k in ctl]
    if fkeys and law != "experiment":
        raise ScenarioError(f'{origin}: [controller] {"/".join(fkeys)} are the friction model of law = '
                            f'"experiment" (its F̂); law = "{law}" has none (remove them or set law = '
                            f'"experiment")')
    for key in PANDA_CONTROLLER_FRICTION:
        out[key] = _joint_list(origin, "controller", key, ctl[key], n) if key in ctl else None
    delay = ctl.get("delay_steps", D["delay_steps"])
    if delay < 0:
        raise ScenarioError(f"{origin}: [controller] delay_steps must be an integer >= 0 "
                            f"(steps of 1 ms), got {delay!r}")
    out["delay_steps"] = int(delay)
    return out


def _plant_keys(tm: Mapping[str, Any], origin: str, n: int, friction: Mapping[str, Any]) -> dict[str, Any]:
    """[true_model] friction_model, friction_offset, friction_error, friction_seed,
    torque_rate_limit and substeps as Scenario fields, validated (model.JointFriction's checks,
    one definition); the defaults (tanh, no offset, no error, no rate limit, 1 sub-step) are
    today's plant."""
    from .model_error import JointFriction, validate_friction_error

    D = _DEFAULT
    out: dict[str, Any] = {}
    try:
        model = tm.get("friction_model", D["friction_model"])
        offset = tm.get("friction_offset")
        JointFriction.make(friction["viscous_friction"], friction["coulomb_friction"],
                           friction["coulomb_velocity"], n, model=model, offset=offset)
        out["friction_model"] = model
        out["friction_offset"] = None if offset is None else tuple(float(v) for v in offset)
        out["friction_error"] = validate_friction_error(tm.get("friction_error", D["friction_error"]))
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [true_model] {exc}") from None
    seed = tm.get("friction_seed", D["friction_seed"])
    if seed < 0:
        raise ScenarioError(f"{origin}: [true_model] friction_seed must be a non-negative integer, got {seed!r}")
    out["friction_seed"] = int(seed)
    rate = tm.get("torque_rate_limit")
    if rate is not None:
        vals = [rate] * n if isinstance(rate, (int, float)) else rate
        if len(vals) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                     and math.isfinite(v) and 0 <= v <= MAX_TORQUE_RATE for v in vals):
            raise ScenarioError(f"{origin}: [true_model] torque_rate_limit must be a number or {n} numbers "
                                f"in [0, {MAX_TORQUE_RATE:g}] N m/s (0: no limit on that joint; libfranka: "
                                f"1000), got {rate!r}")
        rate = tuple(float(v) for v in vals)
        out["torque_rate_limit"] = rate if any(rate) else None
    else:
        out["torque_rate_limit"] = None
    sub = tm.get("substeps", D["substeps"])
    if not 1 <= sub <= MAX_SUBSTEPS:
        raise ScenarioError(f"{origin}: [true_model] substeps must be an integer in [1, {MAX_SUBSTEPS}] "
                            f"(DART steps per 1 ms control step), got {sub!r}")
    out["substeps"] = int(sub)
    return out


def controller_friction(scenario: Scenario) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(F_v, F_c, v_s) of the controller's own friction model F̂ of (37): the scenario's
    ``[controller] friction_viscous/coulomb/velocity`` where given, else
    :data:`PANDA_CONTROLLER_FRICTION` on the Panda and zeros on any other robot. Never the plant's
    ``[true_model]`` friction: the controller knows only its own model."""
    n = scenario.n_joints
    panda = scenario.robot_model == "panda" and n == 7
    out = []
    for key in PANDA_CONTROLLER_FRICTION:
        v = getattr(scenario, key)
        out.append(tuple(v) if v is not None else
                   (PANDA_CONTROLLER_FRICTION[key] if panda else (0.0,) * n))
    return out[0], out[1], out[2]


def _weighting_rule(crit: Mapping[str, Any], origin: str) -> dict[str, Any]:
    """[critical] criterion / halfwidth as Scenario fields, validated (mvc.check_weighting_rule)."""
    from .mvc import check_weighting_rule

    criterion = crit.get("criterion", _DEFAULT["critical_criterion"])
    halfwidth = float(crit.get("halfwidth", _DEFAULT["critical_halfwidth"]))
    try:
        check_weighting_rule(criterion, halfwidth)
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [critical] {exc}") from None
    if "halfwidth" in crit and criterion != "points":
        raise ScenarioError(f'{origin}: [critical] halfwidth belongs to criterion = "points"; '
                            f'criterion = "{criterion}" uses eps (remove it or set criterion = '
                            f'"points")')
    return {"critical_criterion": criterion, "critical_halfwidth": halfwidth}


#: ``[scenario] levels``: named sets of realism levels a scenario starts from (its own keys
#: override them), each a partial scenario ``scenarios/<name>_levels.toml`` with their basis
LEVEL_SETS = ("experiment",)


def level_set(name: str) -> dict[str, dict[str, Any]]:
    """The sections and keys of the level set ``name`` (:data:`LEVEL_SETS`), as parsed TOML."""
    if name not in LEVEL_SETS:
        raise ScenarioError(f"unknown levels {name!r}; choose one of {', '.join(LEVEL_SETS)}")
    return tomllib.loads(resources.files("opvc_codegen.scenarios").joinpath(f"{name}_levels.toml").read_text())


def _with_levels(data: dict[str, Any], origin: str) -> dict[str, Any]:
    """``data`` on top of the level set its ``[scenario] levels`` names (none: ``data`` itself)."""
    name = data.get("scenario", {}).get("levels")
    if name is None:
        return data
    try:
        base = level_set(name)
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: [scenario] {exc}") from None
    return {**base, **{sec: {**base.get(sec, {}), **body} for sec, body in data.items()}}


def _from_data(data: dict[str, Any], text: str, origin: str, name: str | None,
               base_dir: str | Path | None = None) -> Scenario:
    _check_types(data, origin)
    data = _with_levels(data, origin)
    if "path" not in data:
        raise ScenarioError(f"{origin}: missing [path] section")
    sc = data.get("scenario", {})
    rob = data.get("robot", {})
    tm = data.get("true_model", {})
    grid = data.get("grid", {})
    ikt = data.get("ik", {})
    ctl = data.get("controller", {})
    crit = data.get("critical", {})
    D = _DEFAULT

    path_spec = _path_spec(data["path"], origin)  # before the robot: a bad path needs no URDF
    robot = _robot(rob, origin, base_dir)
    n = robot["n_joints"]
    robot_name = robot["robot_model"] or Path(robot["urdf"]).stem
    com = tm.get("payload_com", list(D["payload_com"]))
    if len(com) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in com):
        raise ScenarioError(f"{origin}: [true_model] payload_com must be [x, y, z] in metres")
    K = grid.get("topp_intervals", D["topp_intervals"])
    if K < 10:
        raise ScenarioError(f"{origin}: [grid] topp_intervals must be >= 10, got {K}")
    M = grid.get("ik_points", D["ik_points"])
    if M < 11:
        raise ScenarioError(f"{origin}: [grid] ik_points must be >= 11, got {M}")
    weights = ikt.get("motion_weights")
    if weights is not None:
        if len(weights) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0
            for v in weights
        ):
            raise ScenarioError(f"{origin}: [ik] motion_weights must be {n} positive numbers (one "
                                f"per joint of {robot_name})")
        weights = tuple(float(v) for v in weights)
    # [pvc] is the base of every method; [adaptive] / [opvc] override what they set.
    pvc = _section_params(PvcParams, data.get("pvc", {}), {}, origin, "pvc")
    base = pvc.as_dict()
    ada_body = data.get("adaptive", {})
    adaptive = _section_params(AdaptiveParams, ada_body, base, origin, "adaptive")
    opvc = _section_params(OpvcParams, data.get("opvc", {}), base, origin, "opvc")
    # [opvc_robust] inherits nothing from [pvc] but the shared end rule: the same defaults in
    # every scenario
    opvc_robust = _section_params(OpvcRobustParams, data.get("opvc_robust", {}),
                                  {"terminal_stop": pvc.terminal_stop}, origin, "opvc_robust")
    scenario = Scenario(
        name=sc.get("name", name or (Path(origin).stem if origin.endswith(".toml") else origin)),
        description=sc.get("description", D["description"]),
        path=path_spec,
        **robot,
        tool_rpy=_tool_rpy(data["path"], origin),
        mass_scale=_positive(origin, "[true_model] mass_scale", tm.get("mass_scale", D["mass_scale"])),
        payload_kg=_positive(origin, "[true_model] payload_kg", tm.get("payload_kg", D["payload_kg"]),
                             allow_zero=True),
        payload_com=tuple(float(v) for v in com),  # type: ignore[arg-type]
        topp_intervals=K,
        ik_points=M,
        motion_weights=weights,
        omega0=_positive(origin, "[controller] omega0", ctl.get("omega0", D["omega0"])),
        eps=_positive(origin, "[critical] eps", crit.get("eps", D["eps"])),
        **_weighting_rule(crit, origin),
        pvc=pvc,
        adaptive=adaptive,  # type: ignore[arg-type]
        opvc=opvc,  # type: ignore[arg-type]
        opvc_robust=opvc_robust,  # type: ignore[arg-type]
        k_gamma_paper=_positive(origin, "[adaptive] k_gamma_paper",
                                ada_body.get("k_gamma_paper", D["k_gamma_paper"]), allow_zero=True),
        **_realism(data, origin, n, robot_name),
        source=text,
    )
    # last: each key's own check has named its problem first; this adds the documented bounds
    for section, body in data.items():
        for key, value in body.items():
            _check_range(section, key, value, origin)
    return scenario


def builtin_scenario_text(name: str) -> str:
    """The TOML text of a built-in scenario."""
    if name not in BUILTIN_SCENARIOS:
        raise ScenarioError(
            f"unknown scenario {name!r}: use one of {', '.join(BUILTIN_SCENARIOS)} or a path to a .toml file"
        )
    return resources.files("opvc_codegen.scenarios").joinpath(f"{name}.toml").read_text()


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    key = str(name_or_path)
    if key in BUILTIN_SCENARIOS:
        return parse_scenario(builtin_scenario_text(key), origin=key)
    p = Path(key)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file {key!r} not found")
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"cannot read scenario file {key!r}: {exc}") from None
        return parse_scenario(text, origin=str(p), base_dir=p.parent)
    raise ScenarioError(
        f"unknown scenario {key!r}: use one of {', '.join(BUILTIN_SCENARIOS)} or a path to a .toml file"
    )


# ---------------------------------------------------------------------------------------------
# --set section.key=value overrides: merged into the parsed TOML and validated by the same code.


def parse_set(text: str) -> tuple[str, Any]:
    """``"section.key=value"`` -> ``("section.key", value)``.

    ``value`` is read as a TOML literal (``1e-3``, ``[1, 2]``, ``"x"``); anything that is not one
    is taken as a bare string (``controller.law=experiment``).
    """
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    section, dot, name = key.partition(".")
    if not sep or not dot or not section or not name or "." in name or not raw:
        raise ScenarioError(
            f"--set {text!r}: expected section.key=value, e.g. --set opvc.w_high=2000"
        )
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def apply_overrides(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """``scenario`` with ``{"section.key": value}`` overrides, validated exactly like its TOML.

    The overrides are merged into the scenario's parsed TOML and the result is parsed again, so
    there is one validation path. Any ``path.*`` override replaces the whole [path] table (a
    path is one of builtin / x,y,z / waypoints, never a mix).
    """
    if not overrides:
        return scenario
    nested: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        section, dot, name = key.partition(".")
        if not dot or not section or not name or "." in name:
            raise ScenarioError(f"--set {key!r}: expected section.key, e.g. opvc.w_high")
        nested.setdefault(section, {})[name] = value
    _check_types(nested, "--set")
    try:
        data = tomllib.loads(scenario.source) if scenario.source else {}
    except tomllib.TOMLDecodeError as exc:  # a Scenario built by parse_scenario always parses
        raise ScenarioError(f"{scenario.name}: malformed TOML source: {exc}") from None
    if not data.get("path") and "path" not in nested:
        data["path"] = _path_table(scenario.path)
    if scenario.urdf is not None and "urdf" in data.get("robot", {}):
        data["robot"]["urdf"] = scenario.urdf  # resolved against the scenario's own folder
    for section, body in nested.items():
        if section == "path" and set(body) <= {"tool_rpy"}:
            data["path"].update(body)  # the orientation alone: the path itself stays
        elif section == "path":
            kept = {"tool_rpy": data["path"]["tool_rpy"]} if "tool_rpy" in data.get("path", {}) else {}
            data["path"] = {**kept, **body}
        else:
            data.setdefault(section, {}).update(body)
    return _from_data(data, _dump_toml(data), f"{scenario.name} (with --set)", scenario.name)


def _path_table(spec: PathSpec) -> dict[str, Any]:
    if spec.builtin is not None:
        return {"builtin": spec.builtin}
    if spec.expressions is not None:
        return dict(zip("xyz", spec.expressions))
    return {"waypoints": [list(p) for p in spec.waypoints or ()]}


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else
                                                          ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ScenarioError(f"cannot write {value!r} to TOML")


def _dump_toml(data: Mapping[str, Mapping[str, Any]]) -> str:
    """The scenario tables as TOML text (``Scenario.source`` of an overridden scenario)."""
    lines: list[str] = []
    for section, body in data.items():
        lines.append(f"[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
        lines.append("")
    return "\n".join(lines)
