"""`opvc reproduce cylinder`: the acceptance relations of the paper's Table II / Fig. 3, and the
online commands' bad-input handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from opvc_runtime.app.cli import main
from opvc_runtime.app.commands import ROWS

pytestmark = [pytest.mark.dart, pytest.mark.slow]

KEYS = ("label", "method", "params", "status", "rmse_mm", "emax_mm", "T", "dp_nom", "dp_true",
        "gamma_mean", "bound_inversions", "saturated_steps", "wall_time_s",
        "end_speed", "settle_emax_mm", "gamma_f", "sensor_faults", "rmse_pre_end_mm",
        "emax_pre_end_mm", "gamma_mean_pre_end", "rate_limited_steps")
REACHED = ("finished", "overran_end")


@pytest.fixture(scope="module")
def cylinder(cylinder_reproduce):
    return cylinder_reproduce  # (out dir, reproduce's dict), once per session (conftest.py)


def row(res, label):
    return next(r for r in res["rows"] if r["label"] == label)


def test_outputs_written(cylinder):
    out, res = cylinder
    rows = json.loads((out / "results.json").read_text())
    assert [r["label"] for r in rows] == list(ROWS)
    for r in rows:
        for k in KEYS:
            assert k in r, (r["label"], k)
    table = (out / "table.md").read_text()
    assert table.startswith("_Produced by `") and " at commit " in table.splitlines()[0]
    for name in ("Nominal", "True", "PVC", "OPVC", "(1.22)", "(6.23)", "1500 (1500)", "50 (50)"):
        assert name in table
    for png in ["fig2_tip_paths.png"] + [f"fig3_{label}.png" for label in ROWS]:
        assert (out / png).stat().st_size > 10_000, png


def test_closed_loop_clock_excludes_the_library_build(cylinder):
    """wall_s["rows"] (the "closed loop: ... after the offline step" line) is the closed loop
    alone: every library the rows use is loaded (compiled, on a cold cache) before its clock
    starts and reported apart as wall_s["build"]; every row with a compiled step ran it."""
    _, res = cylinder
    w = res["wall_s"]
    assert {"rows", "build", "figures"} <= set(w) and w["rows"] > 0 and w["build"] >= 0
    # but opvc_replan's, which has no compiled step yet (step_engine.compiled_support says so)
    assert [r.extra["engine"] for r in res["results"]] == [
        "python" if label == "opvc_replan" else "c" for label in ROWS]


def test_pvc_inverts_at_both_critical_points(cylinder):
    _, res = cylinder
    pvc, opvc = row(res, "pvc"), row(res, "opvc")
    assert pvc["params"]["inversion_policy"] == "saturate"
    regions = pvc["inversion_regions"]
    for s_star in (0.33, 0.66):
        assert any(a - 0.03 <= s_star <= b + 0.03 for a, b, _ in regions), regions
    assert pvc["emax_mm"] >= 10 * opvc["emax_mm"]


def test_adaptive_min_k_gamma(cylinder):
    _, res = cylinder
    ad = row(res, "adaptive_min_k_gamma")
    assert ad["status"] in REACHED and ad["k_gamma_search"] == "inversion-free"
    assert ad["bound_inversions"] == 0 and ad["emax_mm"] <= 1.0
    tried = ad["k_gamma_tried"]
    assert tried[-1][0] == ad["params"]["k_gamma"] and tried[-1][1] == 0
    assert all(n > 0 or st not in REACHED for _, n, st in tried[:-1])  # smallest inversion-free
    paper = row(res, "adaptive_paper_k_gamma")
    assert paper["params"]["k_gamma"] == 1900 and paper["T"] > 2 * ad["T"]


def test_opvc_relations(cylinder):
    _, res = cylinder
    op, ad = row(res, "opvc"), row(res, "adaptive_min_k_gamma")
    assert op["status"] in REACHED and op["bound_inversions"] == 0
    assert op["emax_mm"] <= 1.0
    assert op["dp_true"] <= 0.03
    assert op["dp_true"] <= 0.25 * ad["dp_true"]
    assert op["gamma_mean"] >= 0.9
    assert op["params"] == {**op["params"], "k_gamma": 200.0, "w_high": 1500.0, "w_low": 50.0,
                            "delta_s": 0.04, "N": 5}


def test_opvc_gamma_dips_only_near_critical_regions(cylinder):
    _, res = cylinder
    r = next(x for x in res["results"] if x.label == "opvc")
    regions = res["offline"]["critical_regions"]
    near = np.zeros(r.s.shape, bool)
    for a, b in regions:
        near |= (r.s >= a - 0.06) & (r.s <= b + 0.03)
    low = r.gamma < 0.97
    assert low.any() and not (low & ~near & (r.s > 0.05)).any()


def test_wall_time_reported(cylinder):
    # Measured and reported (results.json, table); no clock assertion on a shared machine.
    _, res = cylinder
    for r in res["rows"]:
        assert r["wall_time_s"] > 0 and r["steps"] > 0


def test_simulate_cli_json(capsys):
    assert main(["simulate", "cylinder", "--method", "opvc", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in KEYS:
        assert k in out
    assert out["method"] == "opvc" and out["params"]["N"] == 5


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--method", "mpc"], "invalid choice"),
        (["--method", "pvc", "--inversion-policy", "ignore"], "invalid choice"),
        (["--method", "opvc", "--N", "1"], "N must be >= 2"),
        (["--method", "opvc", "--delta-s", "0"], "delta_s must be in (0, 1]"),
        (["--method", "opvc", "--delta-s", "1.5"], "delta_s must be in (0, 1]"),
        (["--method", "adaptive", "--k-gamma", "-1"], "k_gamma must be >= 0"),
        (["--method", "opvc", "--w-high", "-5"], "must be >= 0"),
        (["--method", "pvc", "--alpha", "0"], "alpha must be > 0"),
    ],
)
def test_simulate_bad_parameters_exit_2(capsys, args, fragment):
    with pytest.raises(SystemExit) as exc:
        code = main(["simulate", "cylinder", *args])
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_zigzag_opvc_faster_than_adaptive_at_comparable_error(zigzag_reproduce):
    res = zigzag_reproduce
    op, ad = row(res, "opvc"), row(res, "adaptive_min_k_gamma")
    assert op["status"] in REACHED and ad["status"] in REACHED
    assert op["bound_inversions"] == ad["bound_inversions"] == 0
    assert op["T"] < ad["T"]
    assert op["emax_mm"] <= 1.5 * ad["emax_mm"] + 0.05
    assert row(res, "adaptive_paper_k_gamma")["params"]["k_gamma"] == 200  # Table IV
    pvc = row(res, "pvc_least_violation")
    assert pvc["bound_inversions"] > 0  # the nominal profile is infeasible on the true robot
    crit = [p["s"] for p in res["offline"]["critical_points"] if p["type"] == "critical"]
    assert sum(any(abs(c - k / 7) < 0.01 for c in crit) for k in range(1, 7)) == 6


def test_tune_prints_grid_and_best(capsys):
    assert main(["tune", "cylinder", "--w-low", "50", "--w-high", "1500", "5000", "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [ln.split() for ln in out if ln.strip() and ln.split()[0] == "50"]
    assert [r[1] for r in rows] == ["1500", "5000"]
    assert out[-1].startswith("best: w_low = 50, w_high = ")
    assert main(["tune", "cylinder", "--w-low", "-1"]) == 2


def test_payload_scenario_end_to_end(tmp_path, cylinder_offline):
    """A true robot with nominal link masses and an unmodelled 0.5 kg tool payload. (Its nominal
    TOPP is the cylinder's problem: with the session's cylinder offline result in this process,
    pipeline.cached_offline solves only the payload's true-model TOPP.)"""
    from opvc_runtime.simulation.simulate import build_offline, simulate

    f = tmp_path / "payload.toml"
    f.write_text('[path]\nbuiltin = "cylinder"\n[true_model]\nmass_scale = 1.0\npayload_kg = 0.5\n')
    off = build_offline(str(f))
    assert off.T_true > off.T_nominal
    r = simulate(off, "opvc", {})
    assert r.reached_end and r.bound_inversions == 0 and r.emax_mm < 1.0


def test_experiment_scenarios_use_the_table_iii_iv_layout():
    from opvc_codegen.scenario import load_scenario
    from opvc_runtime.app.table import (COLUMNS, EXPERIMENT_COLUMNS, PAPER_TABLE_II, PAPER_TABLE_III,
                                    PAPER_TABLE_IV, paper_table)

    assert paper_table(load_scenario("cylinder"))[1:] == (PAPER_TABLE_II, COLUMNS)
    assert paper_table(load_scenario("cylinder_experiment"))[1:] == (PAPER_TABLE_III, EXPERIMENT_COLUMNS)
    assert paper_table(load_scenario("zigzag_experiment"))[1:] == (PAPER_TABLE_IV, EXPERIMENT_COLUMNS)
    # Table III/IV: RMSE, e_max, T, Δp_nom, γ_f, γ̄ then the parameters, as in the paper
    assert [k for k, _ in EXPERIMENT_COLUMNS[:11]] == [
        "rmse_mm", "emax_mm", "T", "dp_nom", "gamma_f", "gamma_mean", "k_gamma", "w_high", "w_low",
        "delta_s", "N"]


def test_reproduce_zigzag_experiment_prints_table_iv(capsys, tmp_path, monkeypatch, zigzag_offline):
    """The experiment's law (37) with noise, friction, per-link error, armature and delay: every
    row runs, the printed table is Table IV's layout with the paper's values in brackets. (The
    CLI's reproduce without its figures, half of this command's time: the same plotting code is
    checked on the session's cylinder reproduce. Its nominal TOPP is the zig-zag's problem: with
    the session's zig-zag offline result in this process it is not solved again.)"""
    import functools

    from opvc_runtime.app import commands

    monkeypatch.setattr(commands, "reproduce", functools.partial(commands.reproduce, figures=False))
    # the k_γ search over three candidates, not nineteen (the whole search: the session's cylinder
    # reproduce, tests/test_reproduce.py::test_adaptive_min_k_gamma)
    search = commands.adaptive_min_k_gamma_row
    monkeypatch.setattr(commands, "adaptive_min_k_gamma_row",
                        lambda *a, **k: search(*a, **{**k, "candidates": (0.0, 50.0, 200.0)}))
    assert main(["reproduce", "zigzag_experiment", "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "Table IV (experiment, in simulation): zigzag_experiment" in out
    assert "| Nominal | - | - | - | - | " in out and "(1.47)" in out          # paper's T_nom 1.469
    assert "(0.682)" in out and "(0.999)" in out                               # γ_f of Table IV
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [r["label"] for r in rows] == list(ROWS)
    assert all(r["sensor_faults"] == 0 and r["status"] in
               ("finished", "overran_end", "did_not_finish", "diverged") for r in rows)
    opvc = row({"rows": rows}, "opvc")
    assert opvc["params"]["w_high"] == 5000 and opvc["params"]["delta_s"] == 0.06
    assert (tmp_path / "table.md").read_text().count("(5000)") == 1
