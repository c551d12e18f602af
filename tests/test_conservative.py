"""The practitioner's baseline ``conservative``: the nominal plan re-solved with τ/(1 + ε), tracked
by the PVC step (compiled) whose bounds (6) keep the real limits."""

from __future__ import annotations


import pytest
from contract import SOLUTION_RTOL, assert_runs_agree, close_run_value, well_conditioned

from opvc_codegen.errors import ParameterError, ToppInfeasibleError
from opvc_codegen.pipeline import conservative_profile
from opvc_codegen.scenario import method_params


def test_its_plan_is_the_true_optimum_under_a_uniform_mass_error(cylinder_offline):
    """Masses ×1.1 scale every torque of (21) by 1.1: the plan with τ/1.1 is the true model's TOPP."""
    off = cylinder_offline
    plan = conservative_profile(off, off.scenario.conservative.eps)
    assert off.scenario.mass_scale == 1.0 + off.scenario.conservative.eps
    assert abs(plan.T - off.T_true) <= SOLUTION_RTOL * off.T_true, (plan.T, off.T_true)
    assert conservative_profile(off, 0.0) is off.profile  # ε = 0: the nominal solve itself


def test_on_the_cylinder_it_tracks_its_plan_on_the_compiled_pvc_step(cylinder_run, cylinder_offline):
    r = cylinder_run("conservative")
    assert r.reached_end and r.extra["engine"] == "c", r.message
    assert r.T_nominal == cylinder_offline.T_nominal  # the row's Δp_nom is against the nominal plan
    assert abs(r.extra["T_plan"] - r.T_true) <= SOLUTION_RTOL * r.T_true
    # its plan sits on the true limits, so the tracking error of (18) on the heavier robot takes
    # the rest of (6)'s headroom: slower than its plan, and a few steps invert/saturate
    # (measured: T_true + 1.4 %, 1 inversion at s ≈ 0.31); still ahead of the online scaling
    assert r.T > r.extra["T_plan"] and r.metrics()["T_plan"] == r.extra["T_plan"]
    pvc = cylinder_run("pvc")  # PVC on the nominal plan: 607 inverted steps
    assert r.bound_inversions <= 0.01 * pvc.bound_inversions and r.saturated_steps <= 0.01 * pvc.saturated_steps
    assert r.T < cylinder_run("opvc").T


@pytest.fixture(scope="module")
def exact_model():
    """The cylinder with true masses ×1.0 (the nominal model is exact: ε = 0.1 is too large)."""
    from opvc_runtime.simulation.simulate import build_offline

    return build_offline("cylinder", {"true_model.mass_scale": 1.0})


def test_with_an_exact_model_it_costs_what_its_plan_costs(exact_model):
    from opvc_runtime.simulation.simulate import simulate

    off = exact_model
    pvc, cons = simulate(off, "pvc"), simulate(off, "conservative")
    assert well_conditioned(pvc, cons), (pvc.message, cons.message)
    plan = cons.extra["T_plan"] / off.T_nominal  # measured 1.086 (gravity does not scale with ṡ²)
    assert plan > 1.05
    # both track their plan with the same lag (0.15-0.2 % of T): the run's ratio is the plan's
    assert abs(cons.T / pvc.T - plan) <= 2e-3 * plan, (cons.T / pvc.T, plan)
    zero = simulate(off, "conservative", {"eps": 0.0})  # ε = 0: PVC on the nominal plan, bit for bit
    assert zero.T == pvc.T and zero.emax_mm == pvc.emax_mm


def test_the_python_reference_runs_the_same_plan(exact_model):
    from opvc_runtime.simulation.simulate import simulate

    c, py = simulate(exact_model, "conservative"), simulate(exact_model, "conservative", engine="python")
    assert py.extra["engine"] == "python" and close_run_value(c.extra["T_plan"], py.extra["T_plan"])
    assert_runs_agree(c, py)


def test_bad_eps_is_one_line(cylinder_offline, capsys):
    from opvc_runtime.app.cli import main

    with pytest.raises(ParameterError, match="eps must be >= 0"):
        method_params("conservative", eps=-0.1)
    assert main(["simulate", "cylinder", "--method", "conservative", "--set", "conservative.eps=2"]) == 2
    # past the gravity torque of joint 2 at rest (48.9 of 54 N m): no plan
    assert main(["simulate", "cylinder", "--method", "conservative", "--set", "conservative.eps=0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "[conservative] eps must be" in err[0], err
    assert "conservative: no plan meets the torque limits / (1 + eps)" in err[1], err
    with pytest.raises(ToppInfeasibleError):
        conservative_profile(cylinder_offline, 0.5)


def test_it_is_a_row_of_reproduce_and_sweep(cylinder_offline):
    from opvc_runtime.app.commands import ROWS, row_method
    from opvc_runtime.app.sweep import parse_methods

    method, params = row_method(cylinder_offline.scenario, "conservative")
    assert "conservative" in ROWS and parse_methods("opvc,conservative") == ["opvc", "conservative"]
    assert method == "conservative" and params.eps == 0.1 and params.alpha == cylinder_offline.scenario.pvc.alpha
