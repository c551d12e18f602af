"""The parameters of a scenario as frozen dataclasses: the methods' (:class:`PvcParams`,
:class:`AdaptiveParams`, :class:`OpvcParams`, :class:`OpvcRobustParams`, :class:`OpvcReplanParams`,
:class:`ConservativeParams`; each validates in
``__post_init__`` and holds the one set of defaults), the whole :class:`Scenario`, and the
controller's constants. The TOML format and its loading: :mod:`opvc_codegen.scenario`; the key
schema and ranges: :mod:`opvc_codegen.scenario_keys`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar, Mapping

from .defaults import BRAKE_N, N_JOINTS, OPVC_N
from .errors import ParameterError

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
    """Robust OPVC (``opvc_robust``, beyond the paper; design in opvc_runtime.control.reference.OPVCRobust).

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


@dataclass(frozen=True)
class ConservativeParams(PvcParams):
    """The practitioner's baseline (``conservative``, beyond the paper): the nominal plan re-solved
    offline with the torque limits shrunk to τ_max/(1 + ε), τ_min/(1 + ε) (an assumed bound ε on
    the relative torque-model error), tracked by PVC (12)-(13) whose bounds (6) keep the real
    limits. The PVC fields are [pvc]'s unless [conservative] sets them.

    eps: ε (>= 0; 0 is PVC on the nominal plan). Its own key, not ``[critical] eps`` (that one
    places w(s) of (33)); its default 0.1 is the paper's mass error, where the plan is the true
    model's optimum.
    """

    method: ClassVar[str] = "conservative"
    eps: float = 0.1

    def _check(self, name: str) -> None:
        if self.eps < 0:
            raise ParameterError(f"{name}: eps must be >= 0 (the limits shrunk to τ/(1 + eps)), "
                                 f"got {self.eps!r}")


@dataclass(frozen=True)
class OpvcReplanParams(OpvcRobustParams):
    """OPVC with re-planning on the learned model (``opvc_replan``, beyond the paper; design in
    opvc_runtime.control.replan.OPVCReplan): opvc_robust whose reference profile is replaced by
    the fast TOPP re-solved over the remaining path on the corrected model (1 + θ)⊙(…) + r̂.

    Section ``[opvc_replan]`` only (like [opvc_robust]: it inherits no other section but [pvc]
    terminal_stop); every opvc_robust field is its own here, with the same defaults. Additional
    fields: replan_period R (ms, a re-plan every R steps of 1 ms),
    replan_latency L (ms, the new profile takes effect L ms after the state it was planned from:
    10 >= 2 × the p99 of one solve, ~1.3-4 ms, and ≈ 2 × that of a whole plan, ~4.5 ms, the
    model set and every solve of a fallback, measured in the runs on this shared 2-core
    machine), replan_start (ms, the first re-plan: 600 = 3 T_θ, θ settled; earlier plans on
    the cylinder's heavy start find the path unholdable or cost inversions), observer_time T_o
    (ms, the velocity observer of measured joint velocities, :class:`opvc_runtime.control.
    observer.VelocityObserver`; 0: off), plan_margin_critical (the plan's noise margin κ_σ σ̂
    times this in the weighted critical regions of w(s), where noise flips the bounds (6) of a
    profile at the MVC), plan_margin_floor (there the margin is at least this fraction of the
    half range even without noise: what θ and r̂ leave of the model error, and the tracking error
    at a switch, flip the bounds of a plan on the corrected MVC), plan_learned (1: plan on the learned model; 0: on the nominal one, the
    ablation "learning off": θ = r̂ = 0 in the plan, the QP still corrected).
    """

    method: ClassVar[str] = "opvc_replan"
    replan_period: int = 50
    replan_latency: int = 10
    replan_start: int = 600
    observer_time: float = 5.0
    plan_margin_critical: float = 2.0
    plan_margin_floor: float = 0.005
    plan_learned: int = 1

    def _check(self, name: str) -> None:
        super()._check(name)
        if self.replan_period < 1:
            raise ParameterError(f"{name}: replan_period must be >= 1 (ms), got {self.replan_period!r}")
        if not 0 <= self.replan_latency <= self.replan_period:
            raise ParameterError(f"{name}: replan_latency must be in [0, replan_period] (ms; one plan "
                                 f"in flight at a time), got {self.replan_latency!r}")
        if self.replan_start < 0:
            raise ParameterError(f"{name}: replan_start must be >= 0 (ms), got {self.replan_start!r}")
        if self.plan_learned not in (0, 1):
            raise ParameterError(f"{name}: plan_learned must be 0 or 1, got {self.plan_learned!r}")
        if not (isinstance(self.plan_margin_floor, (int, float)) and 0 <= self.plan_margin_floor < 1):
            raise ParameterError(f"{name}: plan_margin_floor must be in [0, 1), got {self.plan_margin_floor!r}")
        if not (isinstance(self.plan_margin_critical, (int, float)) and self.plan_margin_critical >= 0):
            raise ParameterError(f"{name}: plan_margin_critical must be >= 0, got {self.plan_margin_critical!r}")
        if not (isinstance(self.observer_time, (int, float)) and 0 <= self.observer_time < 1e6):
            raise ParameterError(f"{name}: observer_time must be a time in ms >= 0 (0: no observer), got "
                                 f"{self.observer_time!r}")


#: The parameter class of each method.
METHOD_PARAMS: dict[str, type[PvcParams]] = {"pvc": PvcParams, "adaptive": AdaptiveParams,
                                             "opvc": OpvcParams, "opvc_robust": OpvcRobustParams,
                                             "opvc_replan": OpvcReplanParams}
METHOD_PARAMS["conservative"] = ConservativeParams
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
    n_joints: int = N_JOINTS                       # the robot's joint count (every per-joint list)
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
    conservative: ConservativeParams = field(default_factory=ConservativeParams)
    opvc_replan: OpvcReplanParams = field(default_factory=OpvcReplanParams)
    k_gamma_paper: float = 1900.0
    # [true_model] beyond the mass scale; None lists mean zeros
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


def controller_friction(scenario: Scenario) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(F_v, F_c, v_s) of the controller's own friction model F̂ of (37): the scenario's
    ``[controller] friction_viscous/coulomb/velocity`` where given, else
    :data:`PANDA_CONTROLLER_FRICTION` on the Panda and zeros on any other robot. Never the plant's
    ``[true_model]`` friction: the controller knows only its own model."""
    n = scenario.n_joints
    panda = scenario.robot_model == "panda" and n == N_JOINTS
    out = []
    for key in PANDA_CONTROLLER_FRICTION:
        v = getattr(scenario, key)
        out.append(tuple(v) if v is not None else
                   (PANDA_CONTROLLER_FRICTION[key] if panda else (0.0,) * n))
    return out[0], out[1], out[2]
