"""The scenario schema (section -> key -> accepted TOML types) and every numeric key's range, with
the checks the loader (:mod:`opvc_codegen.scenario`) runs on the TOML and on ``--set`` alike.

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
                 (joint friction of the DART plant, model.JointFriction), coulomb_velocity =
                 [n numbers] (rad/s; v_s > 0 smooths sign(q̇) into tanh(q̇/v_s), Gaz et al.
                 2019), armature = [n numbers] (kg m², reflected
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
    [conservative] eps = 0.1 (the plan re-solved with τ/(1 + eps), ConservativeParams) and the PVC
                 fields, inherited from [pvc] unless set here
    [opvc_replan] the fields of OpvcReplanParams (opvc_robust's, then replan_period R = 50 ms,
                 replan_latency L = 10 ms, replan_start = 600 ms, observer_time = 5 ms, plan_margin_critical = 2, plan_margin_floor = 0.005, plan_learned = 1;
                 inherits
                 like [opvc_robust])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from .errors import ScenarioError
from .scenario_params import (
    MAX_SUBSTEPS,
    MAX_TORQUE_RATE,
    METHOD_PARAMS,
    AdaptiveParams,
    ConservativeParams,
    OpvcParams,
    OpvcReplanParams,
    OpvcRobustParams,
    PvcParams,
)

_TOML_TYPES = {"float": (int, float), "int": int, "str": str, "bool": bool}


#: method parameters that only [pvc] sets, for every method at once
PVC_ONLY_PARAMS = ("terminal_stop",)


def param_schema(cls: type[PvcParams]) -> dict[str, type | tuple[type, ...]]:
    return {f.name: _TOML_TYPES[f.type] for f in fields(cls)  # type: ignore[index]
            if cls is PvcParams or f.name not in PVC_ONLY_PARAMS}


#: The schema (section -> key -> accepted TOML types), read-only: what the fuzz test enumerates.
SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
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
    "pvc": param_schema(PvcParams),
    "adaptive": {**param_schema(AdaptiveParams), "k_gamma_paper": (int, float)},
    "opvc": param_schema(OpvcParams),
    "opvc_robust": param_schema(OpvcRobustParams),
    "conservative": param_schema(ConservativeParams),
    "opvc_replan": param_schema(OpvcReplanParams),
}


# ---------------------------------------------------------------------------------------------
# Ranges: every numeric key of SCHEMA has one here, with the reason for its bounds. The one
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
    "braking": _SWITCH, "brake_state": _SWITCH, "denoised_bounds": _SWITCH, "plan_learned": _SWITCH,
    "eps": KeyRange(0, 1, "", "ε of the conservative plan, τ/(1 + ε): a relative torque-model error "
                    "bound (0: the nominal plan); 1 halves the limits"),
    "replan_period": KeyRange(1, 60000, "ms", "R, a re-plan every R steps", integer=True),
    "replan_latency": KeyRange(0, 60000, "ms", "L, the plan takes effect L steps after its state "
                               "(<= replan_period)", integer=True),
    "replan_start": KeyRange(0, 600000, "ms", "the first re-plan (θ learned by then)", integer=True),
    "observer_time": KeyRange(0, 1e6, "ms", "T_o of the velocity observer of measured q̇ (0: off; "
                              "at least one step, dt)"),
    "plan_margin_critical": KeyRange(0, 100, "", "the plan's noise-margin factor in the weighted critical "
                                     "regions (times margin_sigma)"),
    "plan_margin_floor": KeyRange(0, 1, "", "the plan's least margin in the weighted critical regions, a "
                                  "fraction of the half range", hi_open=True),
}

#: Method sections (their numeric keys take their range from PARAM_RANGES).
METHOD_SECTIONS = ("pvc", "adaptive", "opvc", "opvc_robust", "opvc_replan", "conservative")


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


def check_range(section: str, key: str, value: Any, origin: str) -> None:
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
    for section, keys in SCHEMA.items():
        lines.append(f"[{section}]")
        for key, want in keys.items():
            rng = key_range(section, key)
            names = want.__name__ if isinstance(want, type) else "/".join(t.__name__ for t in want)
            desc = f"{rng.describe()}: {rng.why}" if rng is not None else names
            lines.append(f"  {key:22s} {desc}")
    return "\n".join(lines) + "\n"


def check_types(data: dict[str, Any], origin: str) -> None:
    for section, body in data.items():
        if section not in SCHEMA:
            raise ScenarioError(
                f"{origin}: unknown section [{section}]; allowed: {', '.join(SCHEMA)}"
            )
        if not isinstance(body, dict):
            raise ScenarioError(f"{origin}: [{section}] must be a table")
        for key, value in body.items():
            allowed = SCHEMA[section]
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
