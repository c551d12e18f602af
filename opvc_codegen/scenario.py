"""Scenarios: one TOML file describes a whole experiment of the paper's Sec. IV.

Sections and keys: :mod:`opvc_codegen.scenario_keys` (every key optional except the path;
unknown keys are errors).

The method sections are derived from the frozen dataclasses of :mod:`opvc_codegen.scenario_params`
(:class:`PvcParams`, :class:`AdaptiveParams`, :class:`OpvcParams`, :class:`OpvcRobustParams`),
which hold the one set of defaults and validate in ``__post_init__``; the same names are used on
the command line, in Python and in results.json. Every key's type and range:
:mod:`opvc_codegen.scenario_keys` (``opvc scenario keys``).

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
from dataclasses import MISSING, fields
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from .errors import ParameterError, ScenarioError
# The parameter classes and the key schema are re-exported: ``opvc_codegen.scenario`` is the one
# import for scenario users; each name is defined once, in scenario_params or scenario_keys.
from .scenario_keys import (
    KEY_RANGES,
    METHOD_SECTIONS,
    PARAM_RANGES,
    PVC_ONLY_PARAMS,
    SCHEMA,
    KeyRange,
    check_range,
    check_types,
    key_listing,
    key_range,
    param_schema,
)
from .scenario_params import (
    CONTROL_LAWS,
    EXPERIMENT_KD,
    EXPERIMENT_KQ,
    INVERSION_POLICIES,
    MAX_SUBSTEPS,
    MAX_TORQUE_RATE,
    METHOD_PARAMS,
    METHODS,
    PANDA_CONTROLLER_FRICTION,
    ROBUST_PREDICTIONS,
    ROBUST_WEIGHTINGS,
    AdaptiveParams,
    ConservativeParams,
    OpvcParams,
    OpvcReplanParams,
    OpvcRobustParams,
    PathSpec,
    PvcParams,
    Scenario,
    controller_friction,
    method_params,
)

__all__ = [
    "AdaptiveParams", "BUILTIN_SCENARIOS", "CONTROL_LAWS", "ConservativeParams", "EXPERIMENT_KD", "EXPERIMENT_KQ",
    "INVERSION_POLICIES", "KEY_RANGES", "KeyRange", "MAX_SUBSTEPS", "MAX_TORQUE_RATE",
    "METHOD_PARAMS", "METHOD_SECTIONS", "METHODS", "OpvcParams", "OpvcReplanParams", "OpvcRobustParams",
    "PANDA_CONTROLLER_FRICTION", "PARAM_RANGES", "PVC_ONLY_PARAMS", "PathSpec", "PvcParams",
    "ROBUST_PREDICTIONS", "ROBUST_WEIGHTINGS", "SCHEMA", "Scenario", "apply_overrides",
    "builtin_scenario_text", "check_range", "check_types", "controller_friction", "key_listing",
    "key_range", "level_set", "load_scenario", "method_params", "param_schema", "parse_scenario", "parse_set",
]

BUILTIN_SCENARIOS = ("cylinder", "zigzag", "cylinder_experiment", "zigzag_experiment", "ur5_circle",
                     "xarm7_circle")

#: Default of each Scenario field (the one place the TOML defaults live, besides the Params).
_DEFAULT = {f.name: (f.default if f.default is not MISSING else f.default_factory())  # type: ignore[misc]
            for f in fields(Scenario) if f.default is not MISSING or f.default_factory is not MISSING}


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
    own = {k: v for k, v in body.items() if k in param_schema(cls)}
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
    check_types(data, origin)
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
    conservative = _section_params(ConservativeParams, data.get("conservative", {}), base, origin,
                                   "conservative")
    opvc_replan = _section_params(OpvcReplanParams, data.get("opvc_replan", {}),
                                  {"terminal_stop": pvc.terminal_stop}, origin, "opvc_replan")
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
        conservative=conservative,  # type: ignore[arg-type]
        opvc_replan=opvc_replan,  # type: ignore[arg-type]
        k_gamma_paper=_positive(origin, "[adaptive] k_gamma_paper",
                                ada_body.get("k_gamma_paper", D["k_gamma_paper"]), allow_zero=True),
        **_realism(data, origin, n, robot_name),
        source=text,
    )
    # last: each key's own check has named its problem first; this adds the documented bounds
    for section, body in data.items():
        for key, value in body.items():
            check_range(section, key, value, origin)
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
    check_types(nested, "--set")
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
