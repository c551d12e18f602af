"""opvc_robust (issue 9): acceptance numbers on the clean cylinder, one noisy seed, the vertical
circle and two braking-critical paths; θ under both laws; [opvc_robust] parameters."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from opvc_codegen.errors import ParameterError, ScenarioError
from opvc_codegen.scenario import OpvcRobustParams, apply_overrides, load_scenario, method_params, parse_scenario
import contract

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def _run(offline, sets=None):
    from opvc_runtime.simulation.simulate import simulate

    off = offline if not sets else dataclasses.replace(offline, scenario=apply_overrides(offline.scenario, sets))
    return simulate(off, "opvc_robust", off.scenario.opvc_robust)


def _acceptance(r, dp_max, emax_mm=1.0):
    m = r.metrics()
    assert m["status"] == "finished", (m["status"], m["message"])
    assert m["end_speed"] <= 1e-3
    assert m["bound_inversions"] == 0 and m["own_inversions"] == 0
    assert m["emax_mm"] <= emax_mm
    assert 0.0 < m["dp_true"] <= dp_max, m["dp_true"]
    return m


def test_clean_cylinder_acceptance_and_theta_law18(cylinder_offline, cylinder_run):
    # the run of `opvc reproduce cylinder`'s opvc_robust row, once per session (conftest.cylinder_run)
    r = cylinder_run("opvc_robust", cylinder_offline.scenario.opvc_robust)
    # Δp_true 2.61 % on the tridiag (default) and the fatrop profile alike (T 6.21392 s, 1e-6
    # apart); 2.44 % on IPOPT's, whose b is 7.6e-5 of its scale off theirs
    _acceptance(r, 0.03)
    # θ: the true robot is the model × 1.1, so d = B̂Δv ≈ 0.1 τ̂_ff on every loaded joint
    theta = np.asarray(r.extra["theta"])
    assert np.all(np.abs(theta[:6] - 0.1) < 0.01), theta


@pytest.mark.parametrize("law_name", ["computed_torque", "experiment"])
def test_model_error_signal_follows_the_law_in_force(cylinder_offline, law_name):
    """d = β2 − rnea(q, q̇, f''ṡ²) is B̂(q)Δv under (18) and K_qΔq + D_qΔq̇ − Ĉ(q, q̇) under (37) —
    the τ_c of (37)'s OPVC prediction — and τ̂_ff = rnea(q, q̇, f' s̈_prev + f''ṡ²) under both."""
    import pinocchio as pin

    from opvc_runtime.control.controller import make_control_law
    from opvc_runtime.simulation.simulate import make_reference

    off = cylinder_offline
    law = make_control_law(off.robot, law_name)
    gen = make_reference(off, "opvc_robust", off.scenario.opvc_robust, law=law)
    rng = np.random.default_rng(4)
    s, sd = 0.3, 0.2
    f, f1, f2 = gen.path(s)
    model, data = off.robot.model, off.robot.model.createData()
    for _ in range(3):
        q = f + rng.normal(0, 1e-3, 7)
        dq = f1 * sd + rng.normal(0, 1e-2, 7)
        fb = law.feedback(q, dq, f, f1 * sd)
        sdd = gen.step(0.0, s, sd, q, dq, fb, f1, f2)
        if law_name == "computed_torque":
            want = law.feedback_torque(q, fb)
        else:
            want = law.opvc_terms(q, dq, fb)[1]
        assert np.allclose(gen.d, want, atol=contract.FORMULA_TOL)
        prev = gen.sdd_prev
        assert prev == sdd
    tff = pin.rnea(model, data, q, dq, f1 * gen.sdd_prev + f2 * sd * sd)
    gen.step(0.0, s, sd, q, dq, fb, f1, f2)
    assert np.allclose(gen.tau_ff, tff, atol=contract.FORMULA_TOL)


def test_noisy_cylinder_one_seed(cylinder_offline):
    """σ_q = 1e-5, σ_q̇ = 1e-3, law (18): finishes within 10 % of T_true (the paper's OPVC: 46-55 %),
    no inversion of its own bounds; the measured bounds (6) invert on a few single steps at the
    critical points (README, Robust OPVC: the trade-off)."""
    r = _run(cylinder_offline, {"sensors.q_noise_std": 1e-5, "sensors.dq_noise_std": 1e-3, "sensors.seed": 1})
    m = r.metrics()
    assert m["status"] == "finished" and m["own_inversions"] == 0
    assert m["dp_true"] <= 0.10 and m["emax_mm"] <= 1.0
    assert m["bound_inversions"] <= 10


@pytest.mark.parametrize("scenario", [ROOT / "examples" / "vertical_circle.toml", DATA / "brake1.toml",
                                      DATA / "brake3.toml"], ids=lambda p: p.stem)
def test_braking_critical_paths(scenario):
    """Paths where the paper's 4 % horizon fails (vertical circle: runs away; brake1: 67
    inversions; brake3: overran_end at ṡ = 0.18): opvc_robust finishes, no inversion, <= 10 %."""
    from opvc_runtime.simulation.simulate import build_offline

    off = build_offline(str(scenario))
    assert off.scenario.opvc.delta_s == 0.04  # the paper's horizon (no override in the file)
    _acceptance(_run(off), 0.10)


@pytest.mark.parametrize("scenario, kappa, fails", [
    ("brake1.toml", 1.0, "inverts"),       # measured: 29 inversions, Δp_true 28 %
    ("brake3.toml", 0.95, "overran_end"),  # measured: ṡ(1) = 0.003 > 1e-3
], ids=["brake1-kappa1.0", "brake3-kappa0.95"])
def test_brake_kappa_default_below_where_braking_paths_fail(scenario, kappa, fails):
    """Why brake_kappa is 0.85 and not the 1.0 that `cylinder_experiment`'s half-of-adaptive
    line would need (README, Robust OPVC: the κ_b × κ_σ trade-off): a look-ahead that trusts all
    of its deceleration capability brakes too late on these paths."""
    from opvc_runtime.simulation.simulate import build_offline

    assert OpvcRobustParams().brake_kappa < kappa
    m = _run(build_offline(str(DATA / scenario)), {"opvc_robust.brake_kappa": kappa}).metrics()
    if fails == "inverts":
        assert m["bound_inversions"] > 0, m
    else:
        assert m["status"] == "overran_end" and m["end_speed"] > 1e-3, m


# --------------------------------------------------------------------------------- parameters


def test_section_inherits_nothing_and_defaults_are_shared():
    sc = parse_scenario('[path]\nbuiltin = "cylinder"\n[pvc]\nalpha = 50\n[opvc]\ndelta_s = 0.2\nN = 10\n')
    assert sc.opvc.delta_s == 0.2 and sc.opvc.alpha == 50
    assert sc.opvc_robust == OpvcRobustParams()
    for name in ("cylinder", "zigzag", "cylinder_experiment", "zigzag_experiment"):
        assert load_scenario(name).opvc_robust == OpvcRobustParams()
    sc = parse_scenario('[path]\nbuiltin = "cylinder"\n[opvc_robust]\nmargin_sigma = 1.5\nweighting = "uniform"\n')
    assert sc.opvc_robust.margin_sigma == 1.5 and sc.opvc_robust.weighting == "uniform"


@pytest.mark.parametrize("body, words", [
    ("weighting = \"bogus\"", "unknown weighting 'bogus'"),
    ("prediction = \"x\"", "unknown prediction"),
    ("brake_N = 0", "brake_N must be >= 1"),
    ("brake_kappa = 1.5", "brake_kappa must be in (0, 1]"),
    ("margin_headroom = 1.0", "margin_headroom must be in [0, 1)"),
    ("theta_min = -1.0", "theta_min must be > -1"),
    ("braking = 2", "braking must be 0 or 1"),
    ("margin_sigma = -1", "margin_sigma must be >= 0"),
    ("w_high = -1", "w_high must be >= 0"),
    ("bogus = 1", "unknown key 'bogus' in [opvc_robust]"),
])
def test_bad_parameters_one_line(body, words):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(f'[path]\nbuiltin = "cylinder"\n[opvc_robust]\n{body}\n', origin="t.toml")
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and "[opvc_robust]" in msg
    with pytest.raises(ParameterError):
        method_params("opvc_robust", {"brake_state": 3})


def test_cli_bad_set_exit_2(capsys):
    # in process (the console script's own exit status: test_scenario.test_console_script_exit_status)
    from opvc_runtime.app.cli import main

    assert main(["simulate", "cylinder", "--method", "opvc_robust", "--set", "opvc_robust.weighting=bogus"]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "unknown weighting 'bogus'" in err


def test_table_and_tradeoff_figure(tmp_path):
    """table.md shows opvc_robust's own inversions beside those of (6); the trade-off figure is
    written from sweep rows (robust over margin_sigma, adaptive and OPVC on the same axes)."""
    from opvc_runtime.app.figures import plot_tradeoff
    from opvc_runtime.app.table import PAPER_TABLE_II, markdown_table

    row = {"label": "opvc_robust", "status": "finished", "bound_inversions": 3, "own_inversions": 0,
           "T": 6.2, "dp_true": 0.08, "emax_mm": 0.07, "params": {"margin_sigma": 0.75}}
    md = markdown_table([row], "t", PAPER_TABLE_II)
    assert "| OPVC (robust, beyond the paper) | finished | 3 (own 0) |" in md
    runs = [dict(row, params={"margin_sigma": k}, dp_true=0.05 + 0.02 * k, bound_inversions=int(4 - k))
            for k in (0.5, 1.0, 2.0)]
    runs += [{"label": "adaptive_min_k_gamma", "status": "overran_end", "bound_inversions": 0, "dp_true": 1.6,
              "emax_mm": 0.074, "params": {}},
             {"label": "opvc", "status": "did_not_finish", "bound_inversions": 9, "dp_true": None,
              "emax_mm": 0.4, "params": {}}]
    out = plot_tradeoff(runs, "margin_sigma", tmp_path / "t.png")
    assert out.stat().st_size > 10000


def _example_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("robust_tradeoff", ROOT / "examples" / "robust_tradeoff.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_kappa_tradeoff_script(tmp_path, capsys):
    """examples/robust_tradeoff.py kappa: a (κ_b, κ_σ) cell meets all only if cylinder_experiment
    is within half of adaptive's median Δp_true, 5 %, 1.5× its e_max, and both braking paths pass."""
    import json

    mod = _example_module()

    def run(label, k, m, dp, status="finished", inv=0, emax=9.6):
        return {"label": label, "status": status, "bound_inversions": inv, "dp_true": dp, "emax_mm": emax,
                "params": {"brake_kappa": k, "margin_sigma": m}}

    cells = {(0.85, 0.75): 0.030, (1.0, 0.0): 0.021, (0.9, 0.25): 0.020}
    grid = [run("opvc_robust", k, m, dp + 1e-4 * seed) for (k, m), dp in cells.items() for seed in range(2)]
    others = [run("adaptive_min_k_gamma", 0, 0, 0.043, "overran_end", emax=10.5) for _ in range(3)]
    others += [run("opvc", 0, 0, None, "did_not_finish", inv=130, emax=50.0)]
    brake1 = [run("opvc_robust", k, m, 0.005, inv=29 if k == 1.0 else 0) for (k, m) in cells]
    brake3 = [run("opvc_robust", k, m, 0.03, "overran_end" if k == 1.0 else "finished") for (k, m) in cells]
    paths = []
    for name, runs in (("g", grid), ("a", others), ("b1", brake1), ("b3", brake3)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "sweep.json").write_text(json.dumps({"runs": runs}))
        paths.append(str(tmp_path / name))
    out = tmp_path / "k.png"
    assert mod.main(["kappa", *paths, "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "half 2.15 %" in table
    rows = {line.split("|")[1].strip() + "/" + line.split("|")[2].strip(): line.rstrip().split("|")[-2].strip()
            for line in table.splitlines() if line.startswith("| 0.") or line.startswith("| 1 ")}
    assert rows == {"0.85/0.75": "no", "0.9/0.25": "yes", "1/0": "no"}, rows
    assert "29 inv." in table and "overran_end" in table
    assert out.stat().st_size > 20000
    # a missing sweep: one line on stderr, exit 2
    assert mod.main(["kappa", str(tmp_path / "nope"), *paths[1:], "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no sweep.json" in err


def test_time_lost_per_stretch_adds_up_to_dp_true(capsys):
    """examples/robust_tradeoff.py losses: the time lost against the true TOPP per stretch of s
    adds up to the run's Δp_true (README: where cylinder_experiment's time goes)."""
    import re

    mod = _example_module()
    assert mod.main(["losses", str(DATA / "brake3.toml"), "--seed", "0", "--kappa", "0.85"]) == 0
    line = capsys.readouterr().out.strip()
    dp = float(re.search(r"Δp_true (-?[0-9.]+) %", line).group(1))
    parts = [float(x) for x in re.findall(r"\] ([+-][0-9.]+) %", line)]
    assert len(parts) == 11 and abs(sum(parts) - dp) < 0.1, (dp, parts)
    assert mod.main(["losses", "cylinder", "--kappa", "0.85,x"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--kappa" in err
