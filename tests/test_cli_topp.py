"""`opvc topp` end to end: the acceptance checks of the offline pipeline, and its bad inputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from opvc_codegen import mvc
from opvc_codegen.defaults import TOPP_BACKEND
from opvc_codegen.pipeline import cached_offline, run_offline
from opvc_codegen.scenario import apply_overrides, load_scenario
from opvc_runtime.app.cli import main


def run_json(capsys, *args) -> dict:
    assert main(["topp", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def cylinder(cylinder_offline):
    return cylinder_offline  # once per session (conftest.py); `opvc topp cylinder` reuses it


def test_cylinder_json_acceptance(capsys, cylinder, cylinder_toppra_fine):
    out = run_json(capsys, "cylinder")
    for key in ("T_nominal", "T_true", "solve_time_s", "grid_points", "critical_points",
                "infeasible_regions"):
        assert key in out
    assert out["grid_points"] == 1001
    # toppra on the same joint path and limits, refined grid (first-order scheme): < 0.1 %
    T_nom, T_true = cylinder_toppra_fine["nominal"], cylinder_toppra_fine["true"]
    assert out["T_nominal"] == pytest.approx(T_nom, rel=1e-3)
    assert out["T_true"] == pytest.approx(T_true, rel=1e-3)
    assert out["T_true"] > out["T_nominal"]
    regions = out["infeasible_regions"]
    for s_star in (0.33, 0.66):
        assert any(a - 0.02 <= s_star <= b + 0.02 for a, b in regions), (s_star, regions)
    # nothing flagged on the joint-velocity arcs (mass errors do not move them)
    labels = mvc.binding_constraints(cylinder.profile)
    s_mid = 0.5 * (cylinder.profile.s[:-1] + cylinder.profile.s[1:])
    for a, b in regions:
        inside = [lab for lab, sm in zip(labels, s_mid) if a <= sm <= b]
        assert not any(lab.startswith("velocity") for lab in inside), (a, b)
    # the classical critical points at the two torque-critical segments
    crit = [p["s"] for p in out["critical_points"] if p["type"] == "critical"]
    assert any(abs(c - 0.333) < 0.01 for c in crit) and any(abs(c - 0.667) < 0.01 for c in crit)


def test_zigzag_plot_shows_critical_points(capsys, tmp_path):
    png = tmp_path / "z.png"
    out = run_json(capsys, "zigzag", "--plot", str(png))
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"
    pts = [p["s"] for p in out["critical_points"] if p["type"] in ("critical", "tangency")]
    # the six reversals of the zig-zag, x = 0.64 + 0.04 asin(ρ cos 7πs)/asin ρ, at s = k/7
    for k in range(1, 7):
        assert any(abs(p - k / 7) < 0.005 for p in pts), (k, pts)
    assert out["torque_limits"] == "zigzag"


def test_hand_written_parametric_scenario(capsys, tmp_path):
    f = tmp_path / "circle.toml"
    f.write_text(
        '[scenario]\nname = "vertical circle"\n'
        '[path]\nx = "0.5 + 0.08*sin(2*pi*s)"\ny = "0.05"\nz = "0.4 + 0.08*cos(2*pi*s) - 0.08"\n'
        "[grid]\ntopp_intervals = 300\nik_points = 601\n"
    )
    out = run_json(capsys, str(f))
    assert out["scenario"] == "vertical circle"
    assert out["grid_points"] == 301
    assert 0.3 < out["T_nominal"] <= out["T_true"] * (1 + 1e-9) < 10
    assert main(["topp", str(f)]) == 0
    text = capsys.readouterr().out
    assert "T nominal" in text and "infeasible on true" in text


@pytest.mark.parametrize(
    "body, fragment",
    [
        ('[path]\nx = "__import__(\'os\').getcwd()"\ny = "0"\nz = "0.3"\n', "__import__"),
        ('[path]\nx = "1.5"\ny = "0.1*s"\nz = "0.4"\n', "unreachable at s="),
        ('[path]\nx = "0.5*cos(4*s)"\ny = "0.5*sin(4*s)"\nz = "0.3"\n', "limit"),
        ('[robot]\ntorque_limits = [5, 5, 5, 5, 5, 5, 5]\n[path]\nbuiltin = "cylinder"\n',
         "TOPP infeasible"),
        ('[path]\nbuiltin = "cylinder"\n[grid]\ntopp_intervals = 5\n', "topp_intervals must be >= 10"),
        ('[path]\nbuiltin = "moon"\n', "moon"),
    ],
)
def test_bad_input_one_line_exit_2(capsys, tmp_path, body, fragment):
    f = tmp_path / "bad.toml"
    f.write_text(body + "[grid]\nik_points = 401\n" if "[grid]" not in body else body)
    assert main(["topp", str(f), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and fragment in captured.err, captured.err


def test_gravity_infeasible_names_s_and_joint(capsys, tmp_path):
    f = tmp_path / "weak.toml"
    f.write_text('[robot]\ntorque_limits = [54, 30, 54, 54, 12, 12, 12]\n'
                 '[path]\nbuiltin = "cylinder"\n[grid]\nik_points = 401\n')
    assert main(["topp", str(f)]) == 2
    err = capsys.readouterr().err
    assert "joint 2" in err and "s=" in err


def test_offline_is_deterministic(cylinder):
    """A second, uncached run_offline gives the same numbers; online keys (one per online
    section: pipeline.ONLINE_FIELDS, which the offline cache ignores) do not move them."""
    from opvc_codegen.pipeline import ONLINE_FIELDS

    online = {"opvc.w_high": 2000.0, "pvc.alpha": 90.0, "sensors.dropout": 0.01,
              "controller.friction_compensation": 0.5, "true_model.viscous_friction": [0.1] * 7,
              "critical.criterion": "points", "adaptive.k_gamma_paper": 100.0}
    sc = apply_overrides(load_scenario("cylinder"), online)
    changed = [f.name for f in dataclasses.fields(sc) if getattr(sc, f.name) != getattr(cylinder.scenario, f.name)]
    assert changed and set(changed) <= set(ONLINE_FIELDS), changed
    again = run_offline(sc)
    assert again.T_nominal == cylinder.T_nominal and again.T_true == cylinder.T_true
    np.testing.assert_array_equal(again.profile.b, cylinder.profile.b)
    np.testing.assert_array_equal(again.profile_true.b, cylinder.profile_true.b)
    np.testing.assert_array_equal(again.joint_path.q, cylinder.joint_path.q)
    assert again.critical_regions == cylinder.critical_regions
    assert again.critical_points == cylinder.critical_points
    assert again.infeasible_regions == cylinder.infeasible_regions


def test_waypoint_scenario_end_to_end(capsys, tmp_path):
    f = tmp_path / "wp.toml"
    f.write_text("[path]\nwaypoints = [[0.45, -0.15, 0.35], [0.55, -0.05, 0.30], "
                 "[0.50, 0.05, 0.40], [0.45, 0.15, 0.35]]\n"
                 "[grid]\ntopp_intervals = 200\nik_points = 401\n")
    out = run_json(capsys, str(f))
    assert out["grid_points"] == 201 and 0.1 < out["T_nominal"] <= out["T_true"] * (1 + 1e-9)


def test_zigzag_critical_regions_sit_at_reversals(capsys):
    out = run_json(capsys, "zigzag")
    crit = [p["s"] for p in out["critical_points"] if p["type"] == "critical"]
    inner = [r for r in out["critical_regions"] if 0.05 < r[0] and r[1] < 0.95]
    assert len(inner) >= 2
    for a, b in inner:  # each torque-critical region surrounds a reversal (a critical point)
        assert any(a - 0.02 <= c <= b + 0.02 for c in crit), (a, b, crit)
    assert out["weighted_regions"] == [r for r in out["critical_regions"] if r[0] > 0]


def test_generated_topp_solver_in_the_pipeline(capsys, tmp_path):
    default = run_json(capsys, "cylinder")
    gen = run_json(capsys, "cylinder", "--solver", "generated")
    assert gen["solver"] == "generated" and default["solver"] == TOPP_BACKEND
    assert gen["T_nominal"] == pytest.approx(default["T_nominal"], rel=1e-6)
    assert gen["T_true"] == pytest.approx(default["T_true"], rel=1e-6)
    assert gen["infeasible_regions"] == default["infeasible_regions"]
    f = tmp_path / "k200.toml"
    f.write_text('[path]\nbuiltin = "cylinder"\n[grid]\ntopp_intervals = 200\n')
    assert main(["topp", str(f), "--solver", "generated"]) == 2
    assert "built for K = 1000" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# [critical] criterion: where w(s) of eq. (33) is w_high
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, n_points", [("cylinder", 4), ("zigzag", 6)])
def test_points_rule_puts_w_high_around_the_detected_points(capsys, name, n_points):
    """criterion = "points": w = w_high exactly within ± halfwidth of every critical/tangency
    point (the zig-zag's six reversals, the cylinder's four contacts), w_low elsewhere."""
    out = run_json(capsys, name, "--set", "critical.criterion=points",
                   "--set", "critical.halfwidth=0.015")
    pts = [p["s"] for p in out["critical_points"] if p["type"] in ("critical", "tangency")]
    assert len(pts) == n_points, out["critical_points"]
    assert out["weighting"]["criterion"] == "points"
    want = [[round(max(p - 0.015, 0.0), 4), round(min(p + 0.015, 1.0), 4)] for p in pts]
    assert out["weighted_regions"] == want == out["weighting"]["w_high_intervals"]
    # the same scenario as the command's: its offline result, from the process's cache
    off = cached_offline(apply_overrides(load_scenario(name), {"critical.criterion": "points",
                                                               "critical.halfwidth": 0.015}))
    s = np.linspace(0.0, 1.0, 20001)
    near = np.min(np.abs(s[:, None] - np.asarray(pts)[None, :]), axis=1)
    w = off.weighting(s, 50.0, 1500.0)
    np.testing.assert_array_equal(w[near < 0.015 - 1e-9], 1500.0)
    np.testing.assert_array_equal(w[near > 0.015 + 1e-9], 50.0)


def test_default_criterion_is_margin_and_unchanged(capsys, cylinder):
    """No [critical] criterion: the infeasibility-margin rule, the critical regions but the
    start, dilated by mvc.DEFAULT_DILATION, as before (opvc's numbers do not move)."""
    out = run_json(capsys, "cylinder")
    assert out["weighting"]["criterion"] == "margin" == cylinder.weighting_criterion
    assert out["weighted_regions"] == [r for r in out["critical_regions"] if r[0] > 0]
    assert cylinder.weighting_dilation == mvc.DEFAULT_DILATION
    s = np.linspace(0.0, 1.0, 5001)
    np.testing.assert_array_equal(
        cylinder.weighting(s, 50.0, 1500.0),
        mvc.weighting(s, mvc.weighting_regions(cylinder.critical_regions), 50.0, 1500.0))
    assert load_scenario("cylinder").critical_halfwidth == mvc.DEFAULT_HALFWIDTH


@pytest.mark.parametrize("sets, fragment", [
    (["critical.criterion=nearby"], "unknown criterion 'nearby'; choose one of margin, points"),
    (["critical.criterion=points", "critical.halfwidth=0"], "halfwidth must be in (0, 0.5)"),
    (["critical.criterion=points", "critical.halfwidth=-0.1"], "halfwidth must be in (0, 0.5)"),
    (["critical.criterion=points", "critical.halfwidth=0.5"], "halfwidth must be in (0, 0.5)"),
    (["critical.criterion=points", 'critical.halfwidth="wide"'], "halfwidth must be int/float"),
    (["critical.criterion=3"], "criterion must be str"),
    (["critical.halfwidth=0.02"], 'halfwidth belongs to criterion = "points"'),
])
def test_bad_weighting_rule_one_line_exit_2(capsys, sets, fragment):
    args = ["topp", "cylinder", "--json"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and fragment in captured.err, captured.err


def test_weighting_rule_from_toml(tmp_path, capsys):
    """The [critical] keys in a TOML file: typed fields of the scenario; a bad one, one line."""
    from opvc_codegen.scenario import parse_scenario

    sc = parse_scenario('[path]\nbuiltin = "cylinder"\n[critical]\ncriterion = "points"\n'
                        'halfwidth = 0.03\n')
    assert (sc.critical_criterion, sc.critical_halfwidth) == ("points", 0.03)
    assert parse_scenario('[path]\nbuiltin = "cylinder"\n').critical_criterion == "margin"
    f = tmp_path / "bad.toml"
    f.write_text('[path]\nbuiltin = "cylinder"\n[critical]\ncriterion = "points"\nhalfwidth = 0.7\n')
    assert main(["topp", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[critical] halfwidth must be in (0, 0.5)" in err, err


def test_cached_offline_once_per_offline_case():
    """pipeline.cached_offline: one computation per offline case; online keys get it with their
    own scenario, an offline key (here ε) is a new case - with the same IK and TOPP problems,
    solved once (pipeline._IK_MEMO, _TOPP_MEMO); another grid is another IK problem."""
    from opvc_codegen.pipeline import cached_offline
    from opvc_codegen.scenario import parse_scenario

    sc = parse_scenario('[scenario]\nname = "small arc"\n[path]\nx = "0.5 + 0.05*cos(pi*s)"\n'
                        'y = "0.05*sin(pi*s)"\nz = "0.35"\n[grid]\ntopp_intervals = 50\nik_points = 101\n')
    a = cached_offline(sc)
    assert a.scenario == sc and cached_offline(sc).profile is a.profile
    online = apply_overrides(sc, {"opvc.w_high": 900.0, "critical.criterion": "points"})
    b = cached_offline(online)
    assert b.scenario == online and b.weighting_criterion == "points"
    assert b.joint_path is a.joint_path and b.profile is a.profile  # not computed again
    c = cached_offline(apply_overrides(sc, {"critical.eps": 0.2}))
    assert c is not a and c.scenario.eps == 0.2  # a new case: computed again ...
    assert c.joint_path is a.joint_path  # ... but the same IK problem ...
    assert c.profile is a.profile and c.profile_true is a.profile_true  # ... and TOPP problems
    e = cached_offline(apply_overrides(sc, {"robot.torque_limits": [80.0] * 4 + [20.0] * 3}))
    assert e.joint_path is a.joint_path and e.T_nominal < a.T_nominal  # torque limits: TOPP only
    d = cached_offline(apply_overrides(sc, {"grid.ik_points": 201}))
    assert d.joint_path is not a.joint_path and d.joint_path.q.shape == (201, 7)  # IK: a new problem
    f = cached_offline(sc, "fatrop")
    assert f.profile is not a.profile and f.T_nominal == pytest.approx(a.T_nominal, rel=1e-6)  # backend: key


def test_cached_offline_solves_each_topp_problem_once(monkeypatch):
    """A case that changes only the true model (payload) reuses its base case's nominal TOPP solve
    (pipeline._TOPP_MEMO, keyed by the grid data): one solve_topp call for the new true model."""
    from opvc_codegen import pipeline, topp
    from opvc_codegen.scenario import parse_scenario

    sc = parse_scenario('[scenario]\nname = "memo arc"\n[path]\nx = "0.5 + 0.05*cos(pi*s)"\n'
                        'y = "0.05*sin(pi*s)"\nz = "0.37"\n[grid]\ntopp_intervals = 40\nik_points = 81\n')
    calls = []
    solve = topp.solve_topp
    monkeypatch.setattr(topp, "solve_topp", lambda *a, **k: calls.append(a[0]) or solve(*a, **k))
    a = pipeline.cached_offline(sc)
    assert len(calls) == 2 and a.profile is not a.profile_true  # nominal and true differ (mass scale)
    heavy = apply_overrides(sc, {"true_model.payload_kg": 0.5})
    b = pipeline.cached_offline(heavy)
    assert len(calls) == 3 and calls[-1] is b.robot_true  # the payload's true model only
    assert b.profile is a.profile and b.profile_true is not a.profile_true
    assert b.joint_path is a.joint_path  # the same IK problem too (pipeline._IK_MEMO)
    again = pipeline.run_offline(heavy)  # uncached: the IK and both TOPPs again, same numbers
    assert len(calls) == 5 and again.joint_path is not b.joint_path
    for f in ("q", "dq", "ddq"):
        np.testing.assert_array_equal(getattr(again.joint_path, f), getattr(b.joint_path, f))
    np.testing.assert_array_equal(again.profile.b, b.profile.b)
    np.testing.assert_array_equal(again.profile_true.b, b.profile_true.b)
