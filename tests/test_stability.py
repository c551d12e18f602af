"""The law's sampled feedback loop is checked on the true plant before any run
(opvc_runtime.simulation.stability): its prediction agrees with the closed loop itself, an unstable pair is one
line before any simulation (simulate, reproduce) and a ``rejected`` row in a sweep."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from opvc_codegen.errors import UnstableLoopError
from opvc_codegen.scenario import apply_overrides, load_scenario
from opvc_runtime.app.cli import main
from opvc_runtime.simulation.simulate import make_law, make_plant, simulate
from opvc_runtime.simulation.stability import MAX_RADIUS, check_loop, require_stable_loop

pytestmark = [pytest.mark.dart]


def _case(offline, **overrides):
    sc = apply_overrides(offline.scenario, overrides)
    off = dataclasses.replace(offline, scenario=sc)  # online keys only: the same offline case
    plant = make_plant(off)
    return off, plant, check_loop(off, plant, make_law(off))


def test_the_delay_bound_of_computed_torque_agrees_with_the_closed_loop(cylinder_offline):
    """(18) at ω0 = 40π: the check puts the boundary between 4 and 5 steps of delay; the closed
    loop holds the path with 4 (tip error 0.24 mm after 2 s, as after 0.3 s) and runs away with
    5 (the error grows more than tenfold from 0.3 s to 2 s)."""
    radius = {}
    emax = {}
    for d in (4, 5):
        off, plant, res = _case(cylinder_offline, **{"controller.delay_steps": d})
        radius[d] = res.radius
        emax[d] = [simulate(off, "pvc", plant=plant, t_max=t).emax_mm for t in (0.3, 2.0)]
    assert radius[4] < MAX_RADIUS < 1.0 < radius[5]
    assert emax[4][1] < 1.0 and emax[4][1] < 1.5 * emax[4][0], emax
    assert emax[5][1] > 10 * emax[5][0] and emax[5][1] > 5.0, emax


def test_experiment_law_without_armature_names_joint_7_and_fixes(cylinder_offline):
    """(37) with the paper's gains on this URDF without motor inertia: unstable on the wrist
    (joint 7, dt·D/m ≈ 2.5 > 2), as the closed loop shows (the tip leaves by > 10 cm within
    0.3 s); each fix the message proposes makes the check pass, and the built-in experiment's
    armature 0.1 keeps the tip within the law's millimetres."""
    off, plant, res = _case(cylinder_offline, **{"controller.law": "experiment"})
    assert not res.stable and res.joint == 7 and res.radius > 1.5
    assert "joint 7" in res.message and "\n" not in res.message
    arm = float(re.search(r"armature >= ([0-9.e-]+) kg", res.message).group(1))
    scale = float(re.search(r"kq and kd by <= ([0-9.e-]+)", res.message).group(1))
    assert simulate(off, "pvc", plant=plant, t_max=0.3).emax_mm > 100.0
    sc = apply_overrides(cylinder_offline.scenario, {"controller.law": "experiment",
                                                     "controller.kq": [0.95 * scale * k for k in
                                                                       (800, 800, 800, 800, 250, 150, 50)],
                                                     "controller.kd": [0.95 * scale * k for k in
                                                                       (60, 60, 60, 60, 30, 25, 15)]})
    off2 = dataclasses.replace(cylinder_offline, scenario=sc)
    assert check_loop(off2, make_plant(off2), make_law(off2)).stable
    # the armature fix: the plant's (the check reads only q0 and the nominal model from the
    # offline data, which the true model's armature does not change)
    sc3 = apply_overrides(cylinder_offline.scenario, {"controller.law": "experiment",
                                                      "true_model.armature": [1.05 * arm] * 7})
    off3 = dataclasses.replace(cylinder_offline, scenario=sc3)
    assert check_loop(off3, make_plant(off3), make_law(off3)).stable
    sc4 = apply_overrides(sc3, {"true_model.armature": [0.1] * 7})
    off4 = dataclasses.replace(cylinder_offline, scenario=sc4)
    plant4 = make_plant(off4)
    require_stable_loop(off4, plant4)
    assert simulate(off4, "pvc", plant=plant4, t_max=0.3).emax_mm < 20.0


def test_every_builtin_loop_is_stable(cylinder_offline):
    """The shipped settings pass (cylinder shown; the others are checked by every reproduce)."""
    res = _case(cylinder_offline)[2]
    assert res.stable and res.radius < 0.95


def test_unstable_pair_is_one_line_before_any_simulation(capsys, monkeypatch, tmp_path, cylinder_offline):
    import opvc_runtime.simulation.simulate as sim

    def tripwire(*a, **k):
        raise AssertionError("a simulation ran")

    monkeypatch.setattr(sim, "simulate", tripwire)
    for argv in (["simulate", "cylinder", "--method", "pvc", "--set", "controller.law=experiment"],
                 ["reproduce", "cylinder", "--quiet", "--set", "controller.law=experiment",
                  "--out", str(tmp_path / "r")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "joint 7" in err and "armature" in err, err
    assert not (tmp_path / "r" / "results.json").exists()


@pytest.mark.slow
def test_unstable_sweep_cell_is_rejected_and_the_sweep_goes_on(tmp_path):
    """A cell with law (37) and no armature: every row ``rejected`` with the line (the k_γ search's
    held seeds too); the other cell runs (settle_diverge's line on the x1.1 plant: stable)."""
    from opvc_runtime.app.sweep import sweep

    scen = Path(__file__).parent / "data" / "settle_diverge.toml"  # a 1 cm line: runs of 0.12 s
    res = sweep(str(scen), [("controller.law", ["computed_torque", "experiment"])], 2,
                ["pvc_least_violation", "adaptive_min_k_gamma"], tmp_path / "out", workers=1,
                sets={"true_model.mass_scale": 1.1}, progress=False, figures=False)
    rows = res["runs"]
    assert len(rows) == 8
    bad = [r for r in rows if r["controller.law"] == "experiment"]
    good = [r for r in rows if r["controller.law"] == "computed_torque"]
    assert all(r["status"] == "rejected" and "joint 7" in r["message"] for r in bad), bad
    assert all(r["status"] in ("finished", "overran_end") for r in good), good
    summ = {(e["cell"]["controller.law"], e["label"]): e for e in res["summary"]}
    assert summ["experiment", "pvc_least_violation"]["failed"] == 2
    assert "rejected 2" in (tmp_path / "out" / "summary.txt").read_text()


def test_require_raises_the_one_line_error(cylinder_offline):
    off, plant, _ = _case(cylinder_offline, **{"controller.law": "experiment"})
    with pytest.raises(UnstableLoopError, match=r"^cylinder: the feedback of law \(37\) is unstable"):
        require_stable_loop(off, plant)
