"""The compiled step on other robots (issue 11): the UR5's and the xArm7's committed libraries, a
user URDF's generated on first use; per step and whole runs against the Python reference under
the tolerance contract (tests/contract.py, the helpers of tests/test_step.py)."""

from __future__ import annotations

import pytest

from opvc_codegen import step as sc
from opvc_runtime.control import step_engine as se
from opvc_runtime.control.params import run_step_params
from opvc_runtime.simulation.simulate import make_law, make_plant, simulate
from test_step import method_params_of, per_step_agreement, whole_runs_agree


@pytest.fixture(scope="module", params=["ur5_circle", "xarm7_circle"])
def arm_offline(request):
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline(request.param)


def _reproduced_run(res, offline, method, params=None):
    """The SimResult of ``simulate(offline, method, params)`` (compiled engine, a fresh plant of the
    scenario): the row of the reproduce result ``res`` made with the same method and parameters
    (same call, same numbers), else simulated now."""
    from opvc_runtime.simulation.simulate import simulate, validate_params

    params = validate_params(method, params)
    for r in res["results"]:
        if (r.method, r.params) == (method, params):
            return r
    return simulate(offline, method, params)


@pytest.mark.dart
def test_other_arms_run_their_own_libraries(arm_offline, circle_reproduce_of):
    """The UR5 (6 joints) and the xArm7: their committed step libraries (their nominal dynamics,
    layouts sized by the joint count); OPVC per step under the contract (lost measurements
    included) and PVC and OPVC whole runs agreeing with the Python engine's (the compiled runs: the rows of the
    session's `opvc reproduce <arm>_circle`, the same call)."""
    off = arm_offline
    robot = off.scenario.name.removesuffix("_circle")
    p = method_params_of(off, "opvc", {})
    per_step_agreement(off, "opvc", p, off.scenario.name, every=61)
    _, res = circle_reproduce_of(off.scenario.name)
    plant = make_plant(off)
    for method in ("pvc", "opvc"):
        pm = method_params_of(off, method, {})
        c, py = _reproduced_run(res, off, method, pm), simulate(off, method, pm, plant=plant, engine="python")
        assert any(r is c for r in res["results"]), method  # the reproduce's row itself, not a rerun
        whole_runs_agree(py, c)
    cs = se.CompiledStep(off, run_step_params(off, "opvc"), make_law(off))
    assert cs.lib.artifact == sc.artifact_name(robot, "ct") and cs.nj == off.robot.model.nv
    assert cs.name == f"opvc_step_{robot}_opvc5_ct" and sc.artifact_name(robot, "ct") in sc.BUILTIN_STEP_ARTIFACTS


def _user_arm(folder, extra_mass: float):
    """A scenario on a copy of the UR5's URDF by path, its upper arm ``extra_mass`` kg heavier
    (0: the UR5's dynamics)."""
    import re

    from test_any_arm import user_scenario

    folder.mkdir(parents=True, exist_ok=True)
    text = user_scenario(folder, "acceleration_limits = [4, 4, 4, 4, 4, 4]\n")
    f = folder / "robots" / "my_arm.urdf"
    urdf = f.read_text()
    if extra_mass:
        urdf, n = re.subn(r'<mass value="8.393"/>', f'<mass value="{8.393 + extra_mass!r}"/>', urdf)
        assert n == 1
    f.write_text(urdf)
    (folder / "mine.toml").write_text(text)
    return folder / "mine.toml"


def test_user_urdf_step_source_generated_on_first_use(tmp_path, monkeypatch, capfd):
    """A user's URDF whose dynamics are no built-in's: its step library's sources are generated
    on first use into the build cache (a progress line; the second use finds them, silently),
    with a manifest the artifact pipeline builds from; a copy of a built-in uses the built-in's."""
    from opvc_codegen import artifacts
    from opvc_codegen.model import load_robot
    from opvc_codegen.scenario import load_scenario

    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path / "cache"))
    same = load_robot(load_scenario(str(_user_arm(tmp_path / "a", 0.0))).robot_spec)
    assert sc.robot_key(same) == "ur5"
    other = load_robot(load_scenario(str(_user_arm(tmp_path / "b", 0.1))).robot_spec)
    key = sc.robot_key(other)
    assert key.startswith("u") and key not in sc.BUILTIN_STEP_ROBOTS and sc.step_robot(key).nj == 6
    name = sc.artifact_name(key, "ct")
    where = sc.source_dir(name)
    assert f"generating the compiled step {name}" in capfd.readouterr().err
    assert str(where).startswith(str(tmp_path / "cache")) and name not in sc.BUILTIN_STEP_ARTIFACTS
    art = artifacts.describe(name, where)
    assert set(art.digests) == {f"{name}.c", f"{name}.h"} and f"{key}_opvc5_ct" in " ".join(art.exports)
    assert sc.source_dir(name) == where and "generating" not in capfd.readouterr().err


@pytest.mark.dart
def test_user_urdf_runs_on_its_generated_library(tmp_path):
    """simulate on that user URDF runs the compiled step (its library generated and compiled on
    first use into the session's build cache) and equals the Python engine."""
    from opvc_runtime.simulation.simulate import build_offline

    off = build_offline(str(_user_arm(tmp_path, 0.1)))
    p = method_params_of(off, "opvc", {})
    c, py = simulate(off, "opvc", p), simulate(off, "opvc", p, engine="python")
    assert c.extra["engine"] == "c", c.extra.get("engine_note")
    whole_runs_agree(py, c)
    assert c.reached_end
