"""Scenario TOML parsing and validation, and the CLI's handling of bad scenarios."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import pytest

from opvc_codegen.errors import ScenarioError
from opvc_codegen.scenario import (
    BUILTIN_SCENARIOS,
    apply_overrides,
    builtin_scenario_text,
    load_scenario,
    parse_scenario,
    parse_set,
)
from opvc_runtime.app.cli import main


@pytest.mark.parametrize("name", [n for n in BUILTIN_SCENARIOS if not n.endswith("_circle")])  # Panda's
def test_builtins_parse_with_paper_parameters(name):
    sc = load_scenario(name)
    path = name.removesuffix("_experiment")
    assert sc.name == name
    assert sc.path.builtin == path
    assert sc.mass_scale == pytest.approx(1.1)
    assert sc.omega0 == pytest.approx(40 * math.pi)
    assert sc.opvc.N == 5 and sc.opvc.k_gamma == 200
    assert sc.torque_limits == ("cylindrical" if path == "cylinder" else "zigzag")
    assert sc.law == ("experiment" if name.endswith("_experiment") else "computed_torque")


def test_cylinder_matches_table_ii():
    op = load_scenario("cylinder").opvc
    assert (op.w_high, op.w_low, op.delta_s) == (1.5e3, 50.0, 0.04)


def test_round_trip_of_shown_text():
    text = builtin_scenario_text("cylinder")
    assert parse_scenario(text).opvc == load_scenario("cylinder").opvc


def test_parametric_and_waypoint_paths(tmp_path):
    sc = parse_scenario('[path]\nx = "0.5"\ny = "0.1*sin(2*pi*s)"\nz = "0.4 + 0.1*cos(2*pi*s)"\n')
    assert sc.path.expressions == ("0.5", "0.1*sin(2*pi*s)", "0.4 + 0.1*cos(2*pi*s)")
    sc = parse_scenario("[path]\nwaypoints = [[0.5, 0, 0.3], [0.5, 0.1, 0.3], [0.4, 0.1, 0.35]]\n")
    assert len(sc.path.waypoints) == 3
    f = tmp_path / "mine.toml"
    f.write_text('[path]\nbuiltin = "cylinder"\n[opvc]\nN = 7\n')
    assert load_scenario(f).opvc.N == 7
    assert load_scenario(str(f)).name == "mine"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[path\nbuiltin='cylinder'", "malformed TOML"),
        ("[path]\nbuiltin = 'cylinder'\nspeed = 3", "unknown key 'speed' in [path]"),
        ("[paths]\nbuiltin = 'cylinder'", "unknown section [paths]"),
        ("[robot]\ntorque_limits = 'cylindrical'", "missing [path]"),
        ("[path]\nbuiltin = 'cylinder'\nx = 's'", "exactly one of"),
        ("[path]\nx = 's'\ny = '0'", "expression for z missing"),
        ("[path]\nwaypoints = [[0, 0, 0]]", ">= 2 points"),
        ("[path]\nwaypoints = [[0, 0], [1, 1]]", ">= 2 points"),
        ("[path]\nbuiltin = 'cylinder'\n[grid]\ntopp_intervals = 9", "topp_intervals must be >= 10"),
        ("[path]\nbuiltin = 'cylinder'\n[grid]\ntopp_intervals = 'many'", "topp_intervals must be int"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nN = 1", "N must be >= 2"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\ndelta_s = 0", "delta_s must be in (0, 1]"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\ndelta_s = 1.5", "delta_s must be in (0, 1]"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nw_high = -1", "w_high must be >= 0"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nk_gamma = -1", "k_gamma must be >= 0"),
        ("[path]\nbuiltin = 'cylinder'\n[pvc]\nalpha = 0", "[pvc] alpha must be > 0"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nalpha = -1", "[opvc] alpha must be > 0"),
        ("[path]\nbuiltin = 'cylinder'\n[controller]\nalpha = 1", "unknown key 'alpha' in [controller]"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nw_h = 1", "unknown key 'w_h' in [opvc]; allowed: alpha"),
        ("[path]\nbuiltin = 'cylinder'\n[ik]\nmotion_weights = [1, 1]", "motion_weights must be 7"),
        ("[path]\nbuiltin = 'cylinder'\n[true_model]\nmass_scale = nan", "mass_scale must be > 0"),
        ("[path]\nbuiltin = 'cylinder'\n[pvc]\ninversion_policy = 'ignore'", "inversion_policy 'ignore'"),
        ("[path]\nbuiltin = 'cylinder'\n[robot]\nmodel = 'moon'", "unknown robot model 'moon'"),
        ("[path]\nbuiltin = 'cylinder'\n[true_model]\npayload_com = [0, 0]", "payload_com"),
        ("[path]\nbuiltin = 'cylinder'\n[opvc]\nN = true", "N must be int"),
    ],
)
def test_bad_scenarios_name_the_problem(text, fragment):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text)
    assert fragment in str(exc.value)


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="unknown scenario 'moon'.*cylinder, zigzag"):
        load_scenario("moon")
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("/nonexistent/x.toml")


def test_cli_scenario_show_and_errors(capsys, tmp_path):
    assert main(["scenario", "show", "cylinder"]) == 0
    assert "[opvc]" in capsys.readouterr().out
    assert main(["scenario", "show", "moon"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown scenario 'moon'" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[path]\nbuiltin = 'cylinder'\ncolour = 'red'\n")
    assert main(["topp", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'colour'" in err


def test_console_script_exit_status():
    out = subprocess.run(
        [sys.executable, "-m", "opvc_runtime.app.cli", "scenario", "show", "nope"],
        capture_output=True, text=True,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and "unknown scenario" in out.stderr


def test_parse_set_reads_toml_literals_and_bare_strings():
    assert parse_set("opvc.w_high=2000") == ("opvc.w_high", 2000)
    assert parse_set("critical.eps = 0.05") == ("critical.eps", 0.05)
    assert parse_set("pvc.inversion_policy=least_violation") == ("pvc.inversion_policy", "least_violation")
    assert parse_set('path.waypoints=[[0.5, 0, 0.3], [0.6, 0.1, 0.3]]')[1] == [[0.5, 0, 0.3], [0.6, 0.1, 0.3]]


@pytest.mark.parametrize("text", ["opvc", "opvc=1", "w_high=1", "opvc.w_high=", "a.b.c=1", ".x=1"])
def test_parse_set_bad_syntax_is_one_line(text):
    with pytest.raises(ScenarioError, match="section.key=value") as exc:
        parse_set(text)
    assert "\n" not in str(exc.value)


def test_apply_overrides_validates_like_the_toml():
    sc = load_scenario("cylinder")
    assert apply_overrides(sc, {}) is sc
    out = apply_overrides(sc, {"opvc.w_high": 2000, "critical.eps": 0.05})
    assert out.opvc.w_high == 2000.0 and out.eps == 0.05 and out.name == "cylinder"
    assert out.opvc.w_low == sc.opvc.w_low and out.path == sc.path
    # the overridden scenario's source parses back to the same scenario
    assert parse_scenario(out.source, name="cylinder") == out
    # a path override replaces the [path] table
    zero = apply_overrides(sc, {"path.x": "0.5 + 0.1*s", "path.y": "0", "path.z": "0.3"})
    assert zero.path.expressions == ("0.5 + 0.1*s", "0", "0.3")
    for bad, fragment in [({"opvc.w_hgh": 1}, "unknown key 'w_hgh' in [opvc]; allowed: "),
                          ({"opvc.w_high": "x"}, "w_high must be"),
                          ({"sensorz.seed": 1}, "unknown section [sensorz]"),
                          ({"opvc.N": 1}, "N must be >= 2")]:
        with pytest.raises(ScenarioError, match=re.escape(fragment)):
            apply_overrides(sc, bad)


def test_method_sections_are_the_dataclasses():
    from dataclasses import fields

    from opvc_codegen.scenario import PVC_ONLY_PARAMS, SCHEMA, AdaptiveParams, OpvcParams, PvcParams

    def own(cls):  # the shared end rule is set in [pvc] only
        return [f.name for f in fields(cls) if f.name not in PVC_ONLY_PARAMS]

    assert list(SCHEMA["pvc"]) == [f.name for f in fields(PvcParams)]
    assert list(SCHEMA["opvc"]) == own(OpvcParams)
    assert list(SCHEMA["adaptive"]) == own(AdaptiveParams) + ["k_gamma_paper"]
    # [pvc] is the base; a method section overrides only what it sets
    sc = parse_scenario("[path]\nbuiltin = 'cylinder'\n[pvc]\nalpha = 50\n[opvc]\ninversion_policy = "
                        "'least_violation'")
    assert sc.pvc.alpha == sc.adaptive.alpha == sc.opvc.alpha == 50.0
    assert sc.opvc.inversion_policy == "least_violation" and sc.adaptive.inversion_policy == "saturate"
    # an empty scenario has the dataclasses' defaults: one place for them
    bare = parse_scenario("[path]\nbuiltin = 'cylinder'")
    assert (bare.pvc, bare.adaptive, bare.opvc) == (PvcParams(), AdaptiveParams(), OpvcParams())
    assert bare.opvc == load_scenario("cylinder").opvc  # the built-in cylinder is Table II


def test_ik_motion_weights_key_reaches_the_ik_settings():
    from opvc_codegen.ik import IkSettings
    from opvc_codegen.pipeline import ik_settings

    sc = load_scenario("cylinder")
    assert sc.motion_weights is None and ik_settings(sc) == IkSettings()
    from opvc_codegen.ik import motion_weights
    from opvc_codegen.model import load_panda
    # IkSettings() leaves W to the robot: the Panda's is the calibrated diag(1, ..., 1, 3)
    assert motion_weights(load_panda(), IkSettings()).tolist() == [1, 1, 1, 1, 1, 1, 3]
    eye = apply_overrides(sc, {"ik.motion_weights": [1, 1, 1, 1, 1, 1, 1]})
    assert ik_settings(eye).motion_weights == (1.0,) * 7
    assert ik_settings(eye).k_e == IkSettings().k_e  # nothing else changes


# ------------------------------------------------------------------ issue 8: realistic conditions
REALISM_DEFAULTS = {
    "link_mass_error": 0.0, "link_seed": 0, "viscous_friction": None, "coulomb_friction": None,
    "coulomb_velocity": None, "armature": None, "q_noise_std": 0.0, "dq_noise_std": 0.0,
    "sensor_seed": 0, "dropout": 0.0, "law": "computed_torque", "kq": None, "kd": None,
    "friction_compensation": 1.0, "delay_steps": 0,
}


@pytest.mark.parametrize("name", ["cylinder", "zigzag"])
def test_realism_keys_default_to_the_idealised_setup(name):
    sc = load_scenario(name)
    assert {k: getattr(sc, k) for k in REALISM_DEFAULTS} == REALISM_DEFAULTS


def test_realism_keys_parse():
    sc = parse_scenario(
        "[path]\nbuiltin = 'cylinder'\n"
        "[sensors]\nq_noise_std = 1e-5\ndq_noise_std = 0.001\nseed = 3\ndropout = 0.01\n"
        "[true_model]\nlink_mass_error = 0.1\nlink_seed = 2\nviscous_friction = [0.1, 0, 0, 0, 0, 0, 1]\n"
        "coulomb_friction = [1, 1, 1, 1, 1, 1, 1]\ncoulomb_velocity = [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]\n"
        "armature = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n"
        "[controller]\nlaw = 'experiment'\nkq = [1, 2, 3, 4, 5, 6, 7]\nfriction_compensation = 0.5\n"
        "delay_steps = 2\n")
    assert (sc.q_noise_std, sc.dq_noise_std, sc.sensor_seed, sc.dropout) == (1e-5, 1e-3, 3, 0.01)
    assert (sc.link_mass_error, sc.link_seed) == (0.1, 2)
    assert sc.viscous_friction == (0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert sc.armature == (0.1,) * 7 and sc.coulomb_velocity == (0.2,) * 7
    assert (sc.law, sc.kq, sc.kd, sc.friction_compensation, sc.delay_steps) == (
        "experiment", (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0), None, 0.5, 2)


def test_experiment_gains_have_one_definition():
    from opvc_codegen.scenario import CONTROL_LAWS, EXPERIMENT_KD, EXPERIMENT_KQ
    from opvc_runtime.control import controller

    assert controller.CONTROL_LAWS is CONTROL_LAWS
    assert tuple(controller.EXPERIMENT_KQ) == EXPERIMENT_KQ == (800, 800, 800, 800, 250, 150, 50)
    assert tuple(controller.EXPERIMENT_KD) == EXPERIMENT_KD == (60, 60, 60, 60, 30, 25, 15)


@pytest.mark.parametrize("key, value, fragment", [
    ("sensors.q_noise_std", -1e-5, "[sensors] q_noise_std (a standard deviation) must be >= 0"),
    ("sensors.dq_noise_std", -1, "[sensors] dq_noise_std"),
    ("true_model.viscous_friction", [0, 0, 0, 0, 0, 0, -1], "viscous_friction must be 7 finite numbers >= 0"),
    ("true_model.coulomb_friction", [-0.1] * 7, "coulomb_friction must be 7 finite numbers >= 0"),
    ("sensors.dropout", 1.0, "dropout must be a probability in [0, 1)"),
    ("sensors.dropout", -0.1, "dropout must be a probability in [0, 1)"),
    ("true_model.coulomb_friction", [0.1, 0.2], "coulomb_friction must be a list of 7 numbers"),
    ("true_model.armature", [0.1] * 8, "armature must be a list of 7 numbers"),
    ("true_model.link_mass_error", 1.0, "link_mass_error must be in [0, 1)"),
    ("true_model.link_mass_error", 1.5, "link_mass_error must be in [0, 1)"),
    ("true_model.link_seed", -1, "link_seed must be a non-negative integer"),
    ("controller.law", "pid", "unknown law 'pid'; choose one of computed_torque, experiment"),
    ("controller.kq", [800] * 7, 'kq are the gains of law = "experiment"'),
    ("controller.kd", [60] * 7, 'kd are the gains of law = "experiment"'),
    ("controller.delay_steps", -1, "delay_steps must be an integer >= 0"),
    ("controller.delay_steps", 1.5, "delay_steps must be int"),
    ("controller.friction_compensation", -0.5, "friction_compensation"),
    ("sensors.seed", "abc", "[sensors] seed must be int, got 'abc'"),
    ("sensors.seed", -2, "seed must be a non-negative integer"),
    ("sensors.noise", 0.1, "unknown key 'noise' in [sensors]; allowed: q_noise_std, dq_noise_std, seed, dropout"),
    ("true_model.friction", 0.1, "unknown key 'friction' in [true_model]"),
])
def test_bad_realism_input_is_one_line(key, value, fragment):
    with pytest.raises(ScenarioError) as e:
        apply_overrides(load_scenario("cylinder"), {key: value})
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_experiment_gains_with_the_experiment_law_and_in_toml():
    sc = apply_overrides(load_scenario("cylinder"), {"controller.law": "experiment",
                                                      "controller.kd": [1, 1, 1, 1, 1, 1, 1]})
    assert sc.kd == (1.0,) * 7 and sc.kq is None
    with pytest.raises(ScenarioError, match="kq are the gains"):
        parse_scenario("[path]\nbuiltin = 'cylinder'\n[controller]\nkq = [1, 1, 1, 1, 1, 1, 1]\n")


@pytest.mark.parametrize("set_arg, fragment", [
    ("sensors.dropout=1", "dropout must be a probability in [0, 1)"),
    ("controller.law=pid", "unknown law 'pid'"),
    ("sensors.q_noise_std=abc", "q_noise_std must be int/float"),
    ("sensors.sigma=1", "unknown key 'sigma' in [sensors]"),
    ("controller.kq=[1,1,1,1,1,1,1]", "kq are the gains"),
])
def test_cli_bad_realism_set_exits_2(capsys, set_arg, fragment):
    # in process (the console script's own exit status: test_console_script_exit_status)
    assert main(["simulate", "cylinder", "--method", "pvc", "--set", set_arg]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("name", ["cylinder_experiment", "zigzag_experiment"])
def test_experiment_scenarios_use_the_stated_levels(name):
    """The built-in experiment scenarios carry exactly sensors.EXPERIMENT_LEVELS, law (37) with
    the paper's gains and the Tables III/IV method parameters."""
    from opvc_runtime.simulation.sensors import EXPERIMENT_LEVELS as L

    sc = load_scenario(name)
    assert (sc.q_noise_std, sc.dq_noise_std, sc.dropout) == (L["q_noise_std"], L["dq_noise_std"],
                                                              L["dropout"])
    assert sc.link_mass_error == L["link_mass_error"]
    for key in ("coulomb_friction", "coulomb_velocity", "viscous_friction", "armature", "friction_offset"):
        assert list(getattr(sc, key)) == list(L[key]), key
    assert (sc.friction_model, sc.friction_error) == (L["friction_model"], L["friction_error"])
    assert sc.torque_rate_limit == (L["torque_rate_limit"],) * 7
    # the controller's F̂: its own default model (Gaz et al.'s, rounded, without φ3)
    assert (sc.friction_viscous, sc.friction_coulomb, sc.friction_velocity) == (None, None, None)
    assert (sc.friction_compensation, sc.delay_steps) == (L["friction_compensation"], L["delay_steps"])
    assert sc.law == "experiment" and sc.kq is None and sc.kd is None  # the paper's (37) gains
    assert sc.k_gamma_paper == 200 and sc.opvc.k_gamma == 200 and sc.opvc.w_high == 5e3
    assert (sc.opvc.w_low, sc.opvc.delta_s) == ((50.0, 0.04) if name.startswith("cyl") else (100.0, 0.06))


def test_level_sets_are_defaults_under_the_scenarios_own_keys():
    """``[scenario] levels``: the named level set's keys, each overridden by the scenario's own
    (TOML or --set); an unknown set is a one-line error."""
    from opvc_codegen.scenario import level_set

    text = 'levels = "experiment"\n'
    base = '[scenario]\n{}[path]\nbuiltin = "cylinder"\n[sensors]\nq_noise_std = 2e-5\n'
    sc = parse_scenario(base.format(text))
    lv = level_set("experiment")
    assert sc.q_noise_std == 2e-5 and sc.dq_noise_std == lv["sensors"]["dq_noise_std"]
    assert sc.delay_steps == lv["controller"]["delay_steps"] and sc.friction_model == "gaz"
    assert apply_overrides(sc, {"sensors.dropout": 0.01}).armature == tuple(lv["true_model"]["armature"])
    plain = parse_scenario(base.format(""))
    assert plain.delay_steps == 0 and plain.q_noise_std == 2e-5
    with pytest.raises(ScenarioError, match="unknown levels 'lab'"):
        parse_scenario(base.format('levels = "lab"\n'))


def test_true_model_topp_robot_has_the_true_bodies():
    """T_true is planned on the true robot's bodies: per-link error and armature included."""
    import numpy as np

    from opvc_codegen.pipeline import build_robots

    base = load_scenario("cylinder")
    nominal, true0 = build_robots(base)
    _, true1 = build_robots(apply_overrides(base, {"true_model.link_mass_error": 0.1,
                                                   "true_model.armature": [0.1] * 7}))
    assert np.array_equal(true0.model.armature, np.zeros(7))
    assert np.array_equal(true1.model.armature, np.full(7, 0.1))
    assert true1.link_mass_error == 0.1
    m0 = [true0.model.inertias[i].mass for i in range(1, true0.model.njoints)]
    m1 = [true1.model.inertias[i].mass for i in range(1, true1.model.njoints)]
    assert m0 != m1
    assert np.array_equal(nominal.model.armature, np.zeros(7))  # the controller does not know it
