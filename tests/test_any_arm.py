"""Any arm end to end (issue 11): the scenario's [robot] / [path] tool_rpy keys, lists sized by the
robot, the OPVC QPs sized by the joint count, `opvc topp` / `opvc simulate` on a user's URDF given
by a relative path, and `opvc reproduce ur5_circle` / `xarm7_circle` (Table II layout, the acceptance relations).
The robot layer itself (IK, TOPP vs toppra, DART vs pinocchio) is tests/test_robots.py."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from opvc_codegen import codegen
from opvc_codegen.errors import ScenarioError
from opvc_codegen.robot_description import urdf_path
from opvc_codegen.qp import ReferenceOpvcSolver
from opvc_codegen.scenario import apply_overrides, load_scenario, parse_scenario
from opvc_runtime.app.cli import main
from opvc_runtime.backend.qp_rows_solver import OpvcRowsSolver
from opvc_runtime.backend.qp_solver import OpvcSolver

UR5_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint"]
CIRCLE = '[path]\nx = "0.4 + 0.15*cos(4*pi*s)"\ny = "0.15*sin(4*pi*s)"\nz = "0.2"\n'
SMALL = "[grid]\ntopp_intervals = 200\nik_points = 401\n"


def user_scenario(folder, robot_extra: str = "", rest: str = "") -> str:
    """A scenario naming ``my_arm.urdf`` (the UR5's URDF, copied without geometry) relatively."""
    text = re.sub(r"<(visual|collision)\b.*?</\1>", "", urdf_path("ur5").read_text(), flags=re.S)
    (folder / "robots").mkdir(exist_ok=True)
    (folder / "robots" / "my_arm.urdf").write_text(text)
    return ('[robot]\nurdf = "robots/my_arm.urdf"\njoints = ' + json.dumps(UR5_JOINTS)
            + '\ntip_frame = "tool0"\ntorque_limits = [30, 30, 30, 5.6, 5.6, 5.6]\n'
            # the IK's start guess: the UR5's home posture (a file by path has no built-in one)
            + 'q_home = [0, -1.5707963, 1.5707963, -1.5707963, -1.5707963, 0]\n'
            + robot_extra + CIRCLE + SMALL + "[true_model]\nmass_scale = 1.1\n" + rest)


# --------------------------------------------------------------------------- scenario keys
def test_builtin_circles_parse_sized_by_their_robot():
    ur5, xarm = load_scenario("ur5_circle"), load_scenario("xarm7_circle")
    assert (ur5.robot_model, ur5.n_joints, ur5.tip_frame) == ("ur5", 6, "tool0")
    assert (xarm.robot_model, xarm.n_joints, xarm.tip_frame) == ("xarm7", 7, "link_eef")
    assert ur5.acceleration_limits == (4.0,) * 6 and len(xarm.torque_limits) == 7
    cyl = load_scenario("cylinder")  # the Panda: today's fields
    assert (cyl.robot_model, cyl.n_joints, cyl.torque_limits, cyl.tool_rpy) == ("panda", 7, "cylindrical", None)
    assert cyl.robot_spec.tip_frame == "panda_hand_tcp"


def test_relative_urdf_is_resolved_against_the_scenario_folder(tmp_path, monkeypatch):
    (tmp_path / "exp").mkdir()
    f = tmp_path / "exp" / "mine.toml"
    f.write_text(user_scenario(tmp_path / "exp", "acceleration_limits = [4, 4, 4, 4, 4, 4]\n"))
    monkeypatch.chdir(tmp_path)  # not the scenario's folder
    sc = load_scenario(str(f))
    assert sc.urdf == str(tmp_path / "exp" / "robots" / "my_arm.urdf")
    assert sc.robot_model is None and sc.n_joints == 6 and sc.joints == tuple(UR5_JOINTS)
    # --set keeps the resolved file and validates the lists against 6 joints
    over = apply_overrides(sc, {"true_model.armature": [0.1] * 6, "path.tool_rpy": [3.14159, 0, 0.5]})
    assert over.urdf == sc.urdf and over.armature == (0.1,) * 6
    assert over.tool_rpy == (3.14159, 0.0, 0.5) and over.path == sc.path  # tool_rpy alone keeps the path


def test_tool_rpy_sets_R0_of_the_path():
    from opvc_codegen.kinematics import tool_rotation
    from opvc_codegen.pipeline import build_path

    sc = load_scenario("ur5_circle")
    assert np.array_equal(build_path(sc).R0, np.diag([1.0, -1.0, -1.0]))  # default: tool z down
    tilted = apply_overrides(sc, {"path.tool_rpy": [np.pi, 0.2, 0.3]})
    assert np.array_equal(build_path(tilted).R0, tool_rotation([np.pi, 0.2, 0.3]))
    cyl = apply_overrides(load_scenario("cylinder"), {"path.tool_rpy": [np.pi, 0.0, 0.0]})
    assert cyl.path.builtin == "cylinder" and np.array_equal(build_path(cyl).R0, np.diag([1.0, -1.0, -1.0]))


@pytest.mark.parametrize("extra, rest, fragment", [
    ("", "", "has no default acceleration limits: set [robot] acceleration_limits = [6 numbers"),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4, 4]\n", "", "acceleration_limits must be 6 positive numbers"),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4]\n", "armature = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n",
     "armature must be a list of 6 numbers"),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4]\n",
     "[controller]\nlaw = \"experiment\"\n", 'law = "experiment" on robot \'my_arm\' needs kq and kd (6 numbers'),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4]\n",
     "[controller]\nlaw = \"experiment\"\nkq = [1, 1, 1, 1, 1, 1]\nkd = [1, 1, 1, 1, 1, 1, 1]\n",
     "kd must be a list of 6 numbers"),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4]\n", "[ik]\nmotion_weights = [1, 1, 1, 1, 1, 1, 3]\n",
     "motion_weights must be 6 positive numbers"),
    ("acceleration_limits = [4, 4, 4, 4, 4, 4]\nmodel = \"ur5\"\n", "", "either model"),
])
def test_bad_robot_input_is_one_line_exit_2(tmp_path, capsys, extra, rest, fragment):
    text = user_scenario(tmp_path, extra, "")
    # [true_model] armature belongs in the existing [true_model] table
    text = text.replace("mass_scale = 1.1\n", "mass_scale = 1.1\n" + rest) if rest.startswith("armature") else text + rest
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["topp", str(f), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err, err
    assert f"{f}: [" in err, err  # names the file and the section


def test_missing_urdf_and_tool_rpy_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[robot\] URDF .*nowhere.urdf' does not exist"):
        parse_scenario('[robot]\nurdf = "nowhere.urdf"\njoints = ["a"]\ntip_frame = "t"\n' + CIRCLE,
                       origin="x.toml", base_dir=tmp_path)
    with pytest.raises(ScenarioError, match=r"tool_rpy must be 3 finite numbers"):
        parse_scenario('[path]\nbuiltin = "cylinder"\ntool_rpy = [0, 1]\n')
    with pytest.raises(ScenarioError, match=r"torque_limits must be 6 positive numbers"):
        apply_overrides(load_scenario("ur5_circle"), {"robot.torque_limits": [1.0] * 7})


# --------------------------------------------------------------------------- CLI on a user URDF
@pytest.mark.dart
def test_user_urdf_by_relative_path_runs_topp_and_simulate(tmp_path, capsys, monkeypatch):
    f = tmp_path / "mine.toml"
    f.write_text(user_scenario(tmp_path, "acceleration_limits = [4, 4, 4, 4, 4, 4]\n"))
    monkeypatch.chdir(tmp_path / "robots")  # the path is the scenario's, not the working directory's
    assert main(["topp", str(f), "--json"]) == 0
    topp = json.loads(capsys.readouterr().out)
    assert topp["T_true"] > topp["T_nominal"] > 0 and topp["infeasible_regions"], topp
    assert main(["simulate", str(f), "--method", "opvc", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    row = row[0] if isinstance(row, list) else row
    assert row["status"] in ("finished", "overran_end") and row["bound_inversions"] == 0, row
    assert row["T"] >= topp["T_true"] * 0.99 and row["emax_mm"] < 1.0, row


# --------------------------------------------------------------------------- QPs sized by n
def _cases(rng, n, N=5, count=300):
    """Feasible, infeasible, zero-row and invalid instances of the QP (33)-(36) with n joints."""
    lim = rng.uniform(5, 60, n)
    for i in range(count):
        a = rng.uniform(-1, 1, (N, n)) * lim
        c = rng.uniform(-0.5, 0.5, (N, n)) * lim
        w = rng.uniform(0, 2000, N)
        kind = i % 4
        if kind == 1:  # infeasible: a row out of its limits for every x
            c[rng.integers(N), rng.integers(n)] += rng.choice([-1, 1]) * 3 * lim.max()
        elif kind == 2:  # zero rows
            a[rng.random((N, n)) < 0.3] = 0.0
        elif kind == 3 and i % 8 == 3:  # invalid input
            c[0, 0] = np.nan
        yield a, c, w, float(rng.uniform(0, 1)), -lim, lim


def test_builtin_qps_keep_their_names_and_only_the_papers_is_committed():
    assert list(n for n in codegen.ARTIFACTS if n.startswith("opvc_qp")) == ["opvc_qp_N5"]  # under --check
    for name in ("opvc_qp_N10", "opvc_qp_rows_N5", "opvc_qp_n6_N5", "opvc_qp_n6_N10", "opvc_qp_rows_n6_N5"):
        assert name in codegen.ON_DEMAND  # built by `opvc build`, generated on first use
    assert codegen.locate_qp(5) == ("opvc_qp_N5", None)
    name, folder = codegen.locate_qp(5, False, 6)
    assert name == "opvc_qp_n6_N5" and folder.parent.name == "generated" and folder.name.startswith(name + "-")


@pytest.mark.codegen
def test_n6_qp_matches_the_highs_reference():
    gen, ref = OpvcSolver(5, n=6), ReferenceOpvcSolver(5, n=6)
    seen = set()
    for p in _cases(np.random.default_rng(606), 6):
        xg, sg = gen.solve(*p)
        xr, sr = ref.solve(*p)
        seen.add(sg)
        assert sg == sr and abs(xg - xr) <= 1e-9, (xg, sg, xr, sr)
    assert seen == {"optimal", "infeasible", "invalid_input"}
    with pytest.raises(Exception, match=r"a must have shape \(5, 6\)"):
        gen.solve(np.zeros((5, 7)), np.zeros((5, 7)), np.ones(5), 0.5, -np.ones(7), np.ones(7))


@pytest.mark.codegen
def test_n6_rows_qp_matches_the_highs_reference():
    gen, ref = OpvcRowsSolver(5, n=6), ReferenceOpvcSolver(5, row_bounds=True, x_bound=True, n=6)
    rng = np.random.default_rng(66)
    for a, c, w, xp, lo, hi in _cases(rng, 6, count=200):
        lb, ub = np.tile(lo, (5, 1)) * rng.uniform(0.7, 1, (5, 6)), np.tile(hi, (5, 1)) * rng.uniform(0.7, 1, (5, 6))
        x_b = float(rng.choice([np.inf, rng.uniform(0, 1)]))
        xg, sg = gen.solve(a, c, w, xp, lb, ub, x_b)
        xr, sr = ref.solve(a, c, w, xp, lb, ub, x_b)
        assert sg == sr and abs(xg - xr) <= 1e-9, (xg, sg, xr, sr)


@pytest.mark.codegen
def test_other_joint_count_is_generated_on_first_use_into_the_cache(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path))
    gen = OpvcSolver(5, n=3)
    assert "generating the OPVC QP solver opvc_qp_n3_N5 (n = 3 joints" in capfd.readouterr().err
    assert str(gen.library_path).startswith(str(tmp_path)) and "opvc_qp_n3_N5" not in codegen.ARTIFACTS
    ref = ReferenceOpvcSolver(5, n=3)
    for p in _cases(np.random.default_rng(3), 3, count=80):
        xg, sg = gen.solve(*p)
        xr, sr = ref.solve(*p)
        assert sg == sr and abs(xg - xr) <= 1e-9
    OpvcSolver(5, n=3)  # second use: from the cache, no message
    assert "generating" not in capfd.readouterr().err


# --------------------------------------------------------------------------- reproduce ur5_circle
@pytest.fixture(scope="module", params=["ur5_circle", "xarm7_circle"])
def circle_reproduce(request, circle_reproduce_of):
    # once per session (conftest.circle_reproduce_of): test_step's other-arm tests read its runs
    return (request.param, *circle_reproduce_of(request.param))


@pytest.mark.slow
@pytest.mark.dart
def test_reproduce_circles_table_ii_layout_and_acceptance(circle_reproduce):
    """Issue 11's acceptance: OPVC has no inversion where PVC has some and beats the adaptive
    law (smallest inversion-free k_γ, else the largest tried) on Δp_true."""
    from opvc_runtime.app.commands import ROWS

    name, out, res = circle_reproduce
    rows = {r["label"]: r for r in json.loads((out / "results.json").read_text())}
    assert list(rows) == list(ROWS)
    table = (out / "table.md").read_text()
    robot = name.removesuffix("_circle")
    assert f"Table II layout ({robot}" in table and "(3.47)" not in table  # no Panda values beside it
    pvc, ad, op = rows["pvc"], rows["adaptive_min_k_gamma"], rows["opvc"]
    assert pvc["bound_inversions"] > 0 and rows["pvc_least_violation"]["bound_inversions"] > 0
    assert op["status"] in ("finished", "overran_end") and op["bound_inversions"] == 0
    assert ad["status"] in ("finished", "overran_end")
    assert op["dp_true"] < ad["dp_true"], (op["dp_true"], ad["dp_true"])
    assert op["emax_mm"] < 1.0
