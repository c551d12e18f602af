"""No scenario key value gives a traceback: every key of the schema (opvc_codegen.scenario.SCHEMA)
drawn from its documented range (KEY_RANGES / PARAM_RANGES), its bounds and just beyond them,
zero, negative, huge, non-finite, wrong types and wrong lengths. Each draw either validates and
builds its scenario, nominal and true models, plant and control law, or raises an OpvcError with
one line (what the CLI prints with exit status 2). A few validated draws of online keys also
simulate a short stretch (the committed libraries only: the method is PVC, whose step needs no
QP). The draws are seeded: the same ones every run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from opvc_codegen.errors import OpvcError
from opvc_codegen.pipeline import ONLINE_KEYS, ONLINE_SECTIONS, build_path, build_robots
from opvc_codegen.scenario import SCHEMA, apply_overrides, key_range, load_scenario

SEED = 20261222
DRAWS_PER_KEY = 7
#: Sections whose keys the plant or the law read (a draw elsewhere reuses the base's plant).
PLANT_SECTIONS = ("robot", "true_model", "controller")
#: Keys that are lists of names, not numbers (no range).
NAME_LISTS = {("robot", "joints")}
N_JOINTS = 7  # the base scenario's robot, the Panda


def _keys():
    return [(sec, key) for sec, body in SCHEMA.items() for key in body]


def test_every_numeric_key_has_a_documented_range():
    """A key that takes numbers (a scalar or a list) has its range and reason in scenario_keys.py;
    a new key without one fails here."""
    missing = [f"{sec}.{key}" for sec, key in _keys()
               if SCHEMA[sec][key] not in (str, bool) and (sec, key) not in NAME_LISTS
               and key_range(sec, key) is None]
    assert not missing, f"no KEY_RANGES/PARAM_RANGES entry for {missing}"
    for sec, key in _keys():
        rng = key_range(sec, key)
        if rng is not None:
            assert rng.lo < rng.hi and rng.why and rng.describe()


def _numbers_for(rng, rnd) -> list:
    """Scalar draws around ``rng``: inside, at and beyond the bounds, special values."""
    span = rng.hi - rng.lo
    inside = rng.lo + span * rnd.uniform(0.01, 0.99)
    if rng.integer:
        inside = int(round(inside))
    eps = max(abs(rng.hi), abs(rng.lo), 1.0) * 1e-6
    out = [inside, rng.lo, rng.hi, rng.lo - eps, rng.hi + eps, 0, -1, 1e300, -1e300,
           float("nan"), float("inf"), float("-inf"), 2**63 - 1, -(2**63)]
    if rng.integer:
        out += [1.5, int(rng.lo), int(rng.hi), int(rng.hi) + 1, int(rng.lo) - 1]
    return out


def _draw(sec: str, key: str, rnd) -> object:
    """One value for ``[sec] key``."""
    rng = key_range(sec, key)
    wrong = ["abc", "", True, {"a": 1}, [], [[1, 2]], 3, -2.5, float("nan")]
    if rng is None:  # a string key (or a list of names): valid-looking and wrong values
        choices = ["experiment", "computed_torque", "panda", "ur5", "cylinder", "margin",
                   "theta", "least_violation", "0.3 + 0.1*s", "s/0", "__import__('os')",
                   "x" * 300, ["panda_joint1"], ["nope"] * 7]
        return (choices + wrong)[rnd.integers(len(choices) + len(wrong))]
    nums = _numbers_for(rng, rnd)
    n = N_JOINTS if rng.length == "n" else rng.length
    if rnd.random() < 0.35:  # a value inside the range: the draw must build everything
        return nums[0] if rng.length is None else (
            [[nums[0]] * 3, [nums[0]] * 3] if key == "waypoints" else [nums[0]] * n)
    if rng.length is None:
        pool = nums + wrong
        return pool[rnd.integers(len(pool))]
    kind = rnd.integers(6)
    if kind == 0:  # a valid list
        return [nums[0]] * n
    if kind == 1:  # one entry from the scalar draws
        v = [nums[0]] * n
        v[rnd.integers(n)] = nums[rnd.integers(len(nums))]
        return v
    if kind == 2:  # wrong length
        return [nums[0]] * int(rnd.choice([0, 1, n - 1, n + 1, 3 if n != 3 else 7]))
    if kind == 3:  # wrong entry types
        return ["a"] * n if rnd.integers(2) else [[nums[0]]] * n
    if key == "waypoints" and kind == 4:  # a list of points
        return [[nums[0]] * 3, [nums[rnd.integers(len(nums))]] * 3]
    pool = nums + wrong
    return pool[rnd.integers(len(pool))]


def _build(sc, base_plant_key, cache):
    """The scenario's path (for a path draw), its models, plant and law; plants are cached by
    the fields they read."""
    from opvc_runtime.simulation.simulate import scenario_law, scenario_plant

    robot, _robot_true = build_robots(sc)
    key = (sc.robot_spec, sc.mass_scale, sc.payload_kg, sc.payload_com, sc.link_mass_error,
           sc.link_seed, sc.viscous_friction, sc.coulomb_friction, sc.coulomb_velocity,
           sc.armature, sc.delay_steps)
    if key not in cache:
        cache[key] = scenario_plant(sc, robot)
    plant = cache[key]
    law = scenario_law(sc, robot)
    return robot, plant, law


def _fuzz_draws():
    rnd = np.random.default_rng(SEED)
    return [(sec, key, _draw(sec, key, rnd)) for sec, key in _keys() for _ in range(DRAWS_PER_KEY)]


def test_schema_fuzz_validates_or_gives_one_line():
    base = load_scenario("cylinder")
    draws = _fuzz_draws()
    assert len(draws) >= 500
    cache: dict = {}
    ok = errors = 0
    for sec, key, value in draws:
        try:
            sc = apply_overrides(base, {f"{sec}.{key}": value})
            if sec == "path":
                build_path(sc)
            _build(sc, None, cache)
            ok += 1
        except OpvcError as exc:
            msg = str(exc)
            assert msg and "\n" not in msg, (sec, key, value, msg)
            errors += 1
        except Exception as exc:  # noqa: BLE001 - the property under test: nothing else escapes
            pytest.fail(f"[{sec}] {key} = {value!r}: {type(exc).__name__}: {exc}")
    # both outcomes occur in quantity: the draws reach inside and outside the ranges
    assert ok > 100 and errors > 100, (ok, errors)


def _online(sec: str, key: str) -> bool:
    return sec in ONLINE_SECTIONS or f"{sec}.{key}" in ONLINE_KEYS


def test_a_few_validated_online_draws_simulate_a_short_stretch(cylinder_offline):
    """Validated draws of online keys (the offline case is the cylinder's) are checked for the
    loop's stability and run for 50 ms with PVC: a run ends with a status (diverged included), a
    rejected loop is one line; never a traceback."""
    from opvc_codegen.errors import UnstableLoopError
    from opvc_runtime.simulation.simulate import make_plant, simulate
    from opvc_runtime.simulation.stability import require_stable_loop

    base = load_scenario("cylinder")
    picked = []
    for sec, key, value in _fuzz_draws():
        if not _online(sec, key) or sec in ("opvc", "opvc_robust", "adaptive"):
            continue  # opvc's N may need a QP that is not committed; adaptive runs like pvc here
        try:
            sc = apply_overrides(base, {f"{sec}.{key}": value})
        except OpvcError:
            continue
        if sc.delay_steps > 5:
            continue  # a long delay's rejection searches its fixes on an n(d + 2) matrix: seconds
        if sc != base and all(p[0] != (sec, key) for p in picked):
            picked.append(((sec, key), sc))
    rnd = np.random.default_rng(SEED)
    chosen = [picked[i] for i in sorted(rnd.choice(len(picked), size=min(6, len(picked)),
                                                   replace=False))]
    statuses = []
    for (sec, key), sc in chosen:
        off = dataclasses.replace(cylinder_offline, scenario=sc)
        plant = make_plant(off)
        try:
            require_stable_loop(off, plant)
        except UnstableLoopError as exc:
            assert "\n" not in str(exc) and "joint" in str(exc)
            statuses.append("rejected")
            continue
        r = simulate(off, "pvc", sc.params("pvc"), plant=plant, t_max=0.05)
        assert r.status in ("did_not_finish", "diverged"), (sec, key, r.status)
        assert r.t.size and math.isfinite(r.emax_mm) or r.status == "diverged"
        statuses.append(str(r.status))
    assert len(statuses) == len(chosen) >= 4


def test_the_issue_key_value_is_one_line_and_exit_2(capsys):
    """A 52 GiB ring buffer was a numpy traceback; now it is the key's range, before any work."""
    from opvc_runtime.app.cli import main

    assert main(["simulate", "cylinder", "--method", "opvc", "--set",
                 "controller.delay_steps=1000000000"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "delay_steps must be an integer in [0, 20]" in err, err


def test_scenario_keys_lists_every_key_with_its_range(capsys):
    from opvc_runtime.app.cli import main

    assert main(["scenario", "keys"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for sec, key in _keys():
        rng = key_range(sec, key)  # the key's line in its own section (eps: [critical], [conservative])
        line = next(x for x in lines[lines.index(f"[{sec}]") + 1:] if x.split()[:1] == [key])
        assert rng is None or rng.describe() in line, line
