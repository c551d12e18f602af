"""opvc_replan (issue 19): the method in the registry, the compiled re-plan against the Python
reference, determinism, one-line parameter errors and a control layer without the plant."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import contract
import numpy as np
import pytest

from opvc_codegen.errors import ParameterError, ScenarioError
from opvc_codegen.scenario import OpvcReplanParams, method_params, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
T_SHORT = 1.2  # past the 3 T_θ warm-up: re-plans happen


def _short_run(offline, engine="c", **over):
    from opvc_runtime.simulation.simulate import simulate

    p = dataclasses.replace(offline.scenario.opvc_replan, **over)
    return simulate(offline, "opvc_replan", p, t_max=T_SHORT, engine=engine)


def test_registry_defaults_and_compiled_support(cylinder_offline):
    from opvc_runtime.control import step_engine as se
    from opvc_runtime.control.reference import GENERATORS, OPVCReplan

    p = method_params("opvc_replan")
    assert isinstance(p, OpvcReplanParams) and (p.replan_period, p.replan_latency, p.replan_start) == (50, 10, 600)
    assert cylinder_offline.scenario.opvc_replan == p
    assert GENERATORS["opvc_replan"] is OPVCReplan
    assert se.compiled_support(cylinder_offline, "opvc_replan", p) is None


def test_short_run_replans_and_is_deterministic(cylinder_offline):
    a = _short_run(cylinder_offline)
    b = _short_run(cylinder_offline)
    assert a.extra["engine"] == "c"
    assert a.extra["replans"] >= 5
    assert a.bound_inversions == 0
    assert np.array_equal(a.s, b.s) and np.array_equal(a.tau_cmd, b.tau_cmd)
    assert a.message == b.message


def test_compiled_replan_agrees_with_the_python_reference(cylinder_offline):
    """The generated re-plan (C, opvc_replan_row around the opvc_robust kernel) and OPVCReplan
    (Python, the same generated TOPP through its binding) on the cylinder's first 1.2 s: the same
    plans and switches, and path state and torques within the whole-run tolerance (a well
    conditioned run: its spread under a 1e-12 perturbation of q0 is 2.5e-10 in T, DESIGN.md)."""
    c = _short_run(cylinder_offline)
    p = _short_run(cylinder_offline, engine="python")
    assert p.extra["engine"] == "python"
    for k in ("replans", "replan_fallbacks", "replan_kept"):
        assert c.extra[k] == p.extra[k], k
    assert c.s.size == p.s.size and c.saturated_steps == p.saturated_steps == 0
    assert np.max(np.abs(c.s - p.s)) <= contract.RUN_RTOL
    assert np.max(np.abs(c.sd - p.sd)) <= contract.RUN_RTOL * np.max(p.sd)
    scale = np.max(np.abs(p.tau_cmd))
    assert np.max(np.abs(c.tau_cmd - p.tau_cmd)) <= contract.RUN_RTOL * scale


def test_replan_period_changes_the_run(cylinder_offline):
    a = _short_run(cylinder_offline, replan_period=200, replan_latency=5)
    # plans at steps 600, 800, 1000, 1200 (replan_start = 600 ms, T_SHORT = 1.2 s)
    assert a.extra["replans"] + a.extra["replan_kept"] == 4


def test_a_second_run_starts_from_the_nominal_profile(cylinder_offline):
    """The compiled step's profile tables are the run's own: reset restores the nominal ones and
    the offline profile is never written."""
    from opvc_runtime.simulation.simulate import start_run

    prof = cylinder_offline.profile
    b0 = prof.b.copy()
    plant, law, _, cs = start_run(cylinder_offline, "opvc_replan", reference=False)
    assert cs.replan is not None
    cs.tables["prof_b"][:] = 0.0  # as if a plan had switched
    cs.reset(plant.q, plant.dq)
    np.testing.assert_array_equal(cs.tables["prof_b"], prof.b)
    assert cs.replan.info().replans == 0
    _short_run(cylinder_offline)
    np.testing.assert_array_equal(prof.b, b0)


@pytest.mark.parametrize("over, word", [({"replan_period": 0}, "replan_period"),
                                        ({"replan_latency": 60, "replan_period": 50}, "replan_latency"),
                                        ({"replan_latency": -1}, "replan_latency")])
def test_bad_params_one_line(over, word):
    with pytest.raises(ParameterError) as e:
        method_params("opvc_replan", over)
    assert word in str(e.value) and "\n" not in str(e.value)


def test_toml_section_and_range():
    text = ('[scenario]\nname = "x"\n[path]\nbuiltin = "cylinder"\n'
            '[opvc_replan]\nreplan_period = 20\nreplan_latency = 4\n')
    sc = parse_scenario(text)
    assert (sc.opvc_replan.replan_period, sc.opvc_replan.replan_latency) == (20, 4)
    assert sc.opvc_robust == method_params("opvc_robust")  # its own section only
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text.replace("replan_period = 20", "replan_period = 2.5"))
    assert "replan_period" in str(e.value) and "\n" not in str(e.value)


def test_cli_bad_param_exit_2(tmp_path):
    out = subprocess.run([sys.executable, "-m", "opvc_runtime.app.cli", "simulate", "cylinder",
                          "--method", "opvc_replan", "--set", "opvc_replan.replan_period=0"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "replan_period" in out.stderr


def test_control_layer_imports_nothing_of_the_plant():
    """No plant module is loaded with the control layer, and replan.py's own imports are the
    nominal model's TOPP, the errors and the control layer (the true model lives in
    opvc_codegen.model_error, which it never names)."""
    code = ("import sys\n"
            "import opvc_runtime.control.replan, opvc_runtime.control.reference\n"
            "bad = sorted(k for k in sys.modules if k.startswith('opvc_runtime.simulation')\n"
            "             or k.split('.')[0] == 'dartpy' or k == 'opvc_codegen.pipeline')\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", out.stdout
    tree = ast.parse((ROOT / "runtime/control/replan.py").read_text())
    mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    allowed = {"__future__", "math", "time", "dataclasses", "typing", "numpy", "opvc_codegen.errors",
               "opvc_codegen.topp_fast", "opvc_codegen.topp_grid"}
    assert {m for m in mods if not m.startswith("opvc_runtime.control.")} <= allowed, mods


def test_with_speeds_shares_the_tables(cylinder_offline):
    prof = cylinder_offline.profile
    b = 0.5 * prof.b
    other = prof.with_speeds(b, np.diff(b) / (2.0 * np.diff(prof.s)), 2.0 * prof.T)
    assert other.tables is prof.tables and other.grid is prof.grid
    assert other.state(0.3)[0] == pytest.approx(prof.state(0.3)[0] / np.sqrt(2.0))


def _compiled_run(offline, threaded, t_max=T_SHORT, **over):
    """A compiled opvc_replan run through the closed loop with its plans on the library's thread
    or inside the step."""
    from opvc_runtime.control.step_engine import CompiledStep
    from opvc_runtime.simulation import loop
    from opvc_runtime.simulation.backends import CompiledBackend
    from opvc_runtime.simulation.simulate import make_law, make_plant, make_sensors, run_step_params

    p = dataclasses.replace(offline.scenario.opvc_replan, **over)
    law, plant, sensor = make_law(offline), make_plant(offline), make_sensors(offline)
    cs = CompiledStep(offline, run_step_params(offline, "opvc_replan", p), law, tau_plant=plant.tau_max,
                      meas_is_true=not sensor.active, replan_threaded=threaded)
    return loop.closed_loop(offline, CompiledBackend(cs, law, offline.robot), plant, sensor,
                            method="opvc_replan", params=p, t_max=t_max)


def test_plans_on_the_thread_give_the_same_run(cylinder_offline):
    """The plan thread only moves where the plan is computed: the step waits for it at the switch,
    L steps after the request, so the run is the one with the plan inside the step, bit for bit
    (determinism, one program)."""
    a = _compiled_run(cylinder_offline, threaded=True)
    b = _compiled_run(cylinder_offline, threaded=False)
    assert a.extra["replans"] == b.extra["replans"] >= 5
    assert np.array_equal(a.s, b.s) and np.array_equal(a.tau_cmd, b.tau_cmd)


def test_start_node_passes_through_the_predicted_state():
    """ṡ0² at the start node is that of the constant-s̈ motion through (s, ṡ), and node i0 holds
    the state L later (s̈ held), or where it stops."""
    from opvc_runtime.control.replan import start_node

    nodes = np.linspace(0.0, 1.0, 101)
    i0, sd0 = start_node(nodes, 0.5005, 0.4, 2.0, 0.01)  # s_L = 0.5005 + 0.004 + 1e-4 = 0.5046
    assert i0 == 50 and sd0 ** 2 == pytest.approx(0.16 + 2 * 2.0 * (0.5 - 0.5005))
    i0, sd0 = start_node(nodes, 0.5, 0.1, -20.0, 0.01)  # stops within L: at s + ṡ²/(2|s̈|) = 0.50025
    assert i0 == 50 and sd0 == pytest.approx(0.1)
    assert start_node(nodes, 0.2, 0.0, -1.0, 0.01) == (20, 0.0)


def test_plan_margin_is_larger_in_the_critical_regions(cylinder_offline):
    """plan_model: the corrected model on limits shrunk by m = min(max(κ σ̂, f h), β h) (κ times
    plan_margin_critical and the floor f = plan_margin_floor in the weighted critical regions, f = 0
    elsewhere), as the model scaled about the limits' middle by h/(h − m); with σ̂ = 0 the
    corrected model itself outside the critical regions; plan_learned = 0: the nominal model."""
    from opvc_codegen.topp_fast import corrected_model
    from opvc_runtime.simulation.simulate import make_reference, run_step_params

    off = cylinder_offline
    gen = make_reference(off, "opvc_replan", run_step_params(off, "opvc_replan", off.scenario.opvc_replan))
    g, p = gen.grid, gen.params
    crit = gen.critical
    assert crit.any() and not crit.all() and p.plan_margin_floor > 0
    h = 0.5 * (g.tau_max - g.tau_min)
    gen.theta, gen.r_hat = np.full(7, 0.1), np.full(7, 0.2)
    ref = corrected_model(g, gen.theta, gen.r_hat)[0]
    for sigma in (0.0, 0.5):
        gen.var_r = np.full(7, sigma ** 2)
        k = gen.plan_model()[0] / ref  # h/(h − m_k)
        m_out = p.margin_sigma * sigma
        m_in = np.maximum(p.plan_margin_critical * p.margin_sigma * sigma, p.plan_margin_floor * h)
        np.testing.assert_allclose(k[~crit], np.broadcast_to(h / (h - m_out), k[~crit].shape), rtol=contract.FORMULA_TOL)
        np.testing.assert_allclose(k[crit], np.broadcast_to(h / (h - m_in), k[crit].shape), rtol=contract.FORMULA_TOL)
    gen.var_r = np.zeros(7)
    gen.params = dataclasses.replace(p, plan_learned=0, plan_margin_floor=0.0)
    for got, want in zip(gen.plan_model(), corrected_model(g)):
        np.testing.assert_allclose(got, want, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)


def test_velocity_observer_filters_white_noise():
    """On a constant velocity with white noise σ the estimate's error has the standard deviation
    σ √(ℓ/(2 − ℓ)) (ℓ = 0.2: 0.33 σ; 20000 seeded samples: within 5 %), no bias; a lost sample
    (NaN) is the prediction alone."""
    from opvc_runtime.control.observer import VelocityObserver, observer_gain

    ell = observer_gain(5.0, 1e-3)
    assert ell == pytest.approx(0.2) and observer_gain(0.0, 1e-3) == 0.0 and observer_gain(0.5, 1e-3) == 1.0
    obs = VelocityObserver(2, ell, 1e-3, uses_feedback=True)
    q0 = np.array([0.2, 0.4])
    obs.reset(q0, np.array([0.3, -0.1]))
    rng = np.random.default_rng(7)
    est = []
    for k in range(20000):
        q_true = q0 + 1e-3 * (k + 1) * np.array([0.3, -0.1])
        est.append(obs.update(q_true + 1e-5 * rng.standard_normal(2),
                              np.array([0.3, -0.1]) + 1e-3 * rng.standard_normal(2))[1])
    err = np.array(est)[100:] - np.array([0.3, -0.1])
    assert np.all(np.abs(err.std(axis=0) / (1e-3 * np.sqrt(ell / (2 - ell))) - 1) < 0.05)
    assert np.all(np.abs(err.mean(axis=0)) < 1e-4)
    q_end = q0 + 20.0 * np.array([0.3, -0.1])
    assert np.all(np.abs(obs.q - q_end) < 1e-4)  # q̂ follows the motion
    obs.command(np.array([1.0, 0.0]), np.array([0.5, 0.0]))  # q̈_cmd = q̈_r + Δv
    q, v = obs.q.copy(), obs.v.copy()
    got_q, got_v = obs.update(np.array([np.nan, np.nan]), np.array([np.nan, np.nan]))
    np.testing.assert_array_equal(got_v, v + 1e-3 * np.array([1.5, 0.0]))
    np.testing.assert_array_equal(got_q, q + 1e-3 * v + 0.5e-6 * np.array([1.5, 0.0]))
    law37 = VelocityObserver(2, ell, 1e-3, uses_feedback=False)  # law (37): q as measured
    law37.reset(q0, np.zeros(2))
    np.testing.assert_array_equal(law37.update(q0 + 1e-3, np.zeros(2))[0], q0 + 1e-3)


def test_observer_runs_agree_between_engines(cylinder_offline):
    """Under encoder noise the observer runs in both engines (the compiled one in the re-plan's
    row entry): the first 0.3 s, before any plan, agree to the whole-run tolerance; without a
    sensor model it is off (the exact state is read)."""
    import contract as c
    from opvc_runtime.simulation.simulate import build_offline, simulate

    off = build_offline("cylinder", {"sensors.q_noise_std": 1e-5, "sensors.dq_noise_std": 1e-3})
    p = off.scenario.opvc_replan
    a = simulate(off, "opvc_replan", p, t_max=0.3)
    b = simulate(off, "opvc_replan", p, t_max=0.3, engine="python")
    assert np.max(np.abs(a.s - b.s)) <= c.RUN_RTOL
    assert np.max(np.abs(a.tau_cmd - b.tau_cmd)) <= c.RUN_RTOL * np.max(np.abs(b.tau_cmd))
    off_obs = simulate(off, "opvc_replan", dataclasses.replace(p, observer_time=0.0), t_max=0.3)
    assert not np.array_equal(off_obs.tau_cmd, a.tau_cmd)  # the observer changes the noisy run
    clean = simulate(cylinder_offline, "opvc_replan", dataclasses.replace(p, observer_time=0.0), t_max=0.3)
    same = simulate(cylinder_offline, "opvc_replan", p, t_max=0.3)
    assert np.array_equal(clean.tau_cmd, same.tau_cmd)  # nothing to filter on the exact state


def test_an_unholdable_path_returns_to_the_nominal_profile(cylinder_offline):
    """When the learned model cannot hold the rest of the path (a controllable set empty, here θ
    at its largest on every joint: the end pose's gravity beyond joint 2's limit), the plan is the
    nominal profile again (opvc_robust's reference), once, and the message says so."""
    from opvc_runtime.simulation.simulate import make_reference, run_step_params

    off = cylinder_offline
    gen = make_reference(off, "opvc_replan", run_step_params(off, "opvc_replan", off.scenario.opvc_replan))
    gen.reset()
    gen.theta = np.full(7, gen.params.theta_max)
    gen.profile = gen.nominal.with_speeds(0.9 * gen.nominal.b, 0.9 * gen.nominal.a, gen.nominal.T / np.sqrt(0.9))
    assert gen.plan(0.5, 0.3, 0.0) is gen.nominal
    gen.profile = gen.nominal
    assert gen.plan(0.5, 0.3, 0.0) is None  # already on it
    assert len(gen.reverts) == 2 and "returned to the nominal profile" in gen.result_extra()["message_note"]
