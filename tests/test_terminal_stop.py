"""The end-of-path rule shared by every method (``[pvc] terminal_stop``, opvc_runtime.control.reference).

Default on: within 1/α of the end u = −ṡ²/(2(1 − s)), then the method's saturation, so every
cylinder row whose bounds allow that deceleration is ``finished``; off: the paper's law (13)
with the guard, and the rows reach s = 1 still moving again. Nothing before s = 1 − 1/α changes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import contract

from opvc_codegen.errors import ParameterError, ScenarioError
from opvc_codegen.scenario import (METHODS, apply_overrides, method_params, parse_scenario,
                                   parse_set)
from opvc_codegen.status import END_SPEED_TOL, RunStatus

CYL = '[path]\nbuiltin = "cylinder"\n'
#: the paper methods' reproduce rows on the cylinder (adaptive at its smallest inversion-free k_γ)
PAPER = (("adaptive", {"k_gamma": 5.0}), ("opvc", {}))


# ------------------------------------------------------------------------------------------ the key


def test_one_key_in_pvc_sets_every_method():
    sc = parse_scenario(CYL)
    assert all(sc.params(m).terminal_stop is True for m in METHODS)
    off = parse_scenario(CYL + "[pvc]\nterminal_stop = false\n")
    assert all(off.params(m).terminal_stop is False for m in METHODS)
    # opvc_robust takes that one key from [pvc], nothing else ([pvc] alpha stays its own)
    off = parse_scenario(CYL + "[pvc]\nterminal_stop = false\nalpha = 50\n")
    assert off.opvc_robust == dataclasses.replace(sc.opvc_robust, terminal_stop=False)
    key, value = parse_set("pvc.terminal_stop=false")
    over = apply_overrides(sc, {key: value})
    assert all(over.params(m).terminal_stop is False for m in METHODS)
    assert method_params("opvc", {"terminal_stop": False}).terminal_stop is False


@pytest.mark.parametrize("text, words", [
    ("[opvc]\nterminal_stop = false\n", ("[opvc] terminal_stop", "[pvc]")),
    ("[opvc_robust]\nterminal_stop = false\n", ("[opvc_robust] terminal_stop", "[pvc]")),
    ("[pvc]\nterminal_stop = 0\n", ("[pvc] terminal_stop", "true or false")),
    ('[pvc]\nterminal_stop = "no"\n', ("[pvc] terminal_stop", "true or false")),
])
def test_bad_key_is_one_line(text, words):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(CYL + text)
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_bad_value_in_python_and_on_the_command_line(capsys):
    from opvc_runtime.app.cli import main

    with pytest.raises(ParameterError, match="terminal_stop must be true or false"):
        method_params("pvc", {"terminal_stop": 1})
    assert main(["simulate", "cylinder", "--method", "pvc", "--set", "pvc.terminal_stop=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "terminal_stop must be true or false" in err, err


def test_a_step_that_stops_at_s1_to_rounding_ends_at_its_stopping_time():
    """The terminal stop aims the stop at s = 1, so ṡ² + 2 s̈ (1 − s) is 0 up to rounding on the
    last step; when it rounds below 0 the crossing time is the stopping time ṡ/|s̈|, not dt."""
    from opvc_runtime.simulation.loop import end_of_path

    t, s, sd, dt = 1.0, 1.0 - 1.6e-7, 1.6e-3, 1e-3
    sdd = -sd * sd / (2.0 * (1.0 - s)) * (1.0 + 1e-12)
    assert sd * sd + 2.0 * sdd * (1.0 - s) < 0.0
    T, end_speed, status, _ = end_of_path(t, s, sd, sdd, dt)
    assert status == RunStatus.FINISHED and end_speed <= END_SPEED_TOL
    assert T == pytest.approx(t + sd / -sdd, rel=contract.FORMULA_TOL) and T - t < 0.5 * dt


# ------------------------------------------------------------------------------------------ runs


def _zone(r):
    """Samples inside the end rule's zone (s > 1 − 1/α, ṡ > 0)."""
    return (r.s > r.s_end_rule) & (r.sd > 0.0)


@pytest.mark.dart
def test_default_cylinder_rows_finish_where_the_bounds_allow_the_stop(cylinder_reproduce):
    _, res = cylinder_reproduce
    rows = {r["label"]: r for r in res["rows"]}
    runs = {r.label: r for r in res["results"]}
    for label in ("adaptive_min_k_gamma", "adaptive_paper_k_gamma", "opvc", "opvc_robust"):
        row = rows[label]
        assert row["params"]["terminal_stop"] is True, label
        assert row["status"] == RunStatus.FINISHED and row["end_speed"] <= END_SPEED_TOL, row
        r = runs[label]
        z = _zone(r)
        assert z.sum() > 10, label
        u_stop = -r.sd[z] ** 2 / (2.0 * (1.0 - r.s[z]))
        if label == "opvc_robust":  # then its brake-now: u := min(u, s̈_min)
            assert (r.u[z] <= u_stop + contract.FORMULA_TOL * np.abs(u_stop)).all()
        else:
            assert np.allclose(r.u[z], u_stop, rtol=contract.FORMULA_TOL, atol=0.0), label  # the rule's u itself
    # PVC (least violation) still overruns: its bounds are inverted on every step of the zone,
    # where the least-violation s̈ does not depend on u at all
    lv = runs["pvc_least_violation"]
    z = _zone(lv)
    assert rows["pvc_least_violation"]["status"] == RunStatus.OVERRAN_END
    assert z.any() and lv.inverted[z].all() and (lv.sdd[z] != lv.u[z]).all()
    assert lv.end_speed > 0.1


@pytest.mark.dart
@pytest.mark.parametrize("method, over", PAPER + (("opvc_robust", {}),),
                         ids=["adaptive", "opvc", "opvc_robust"])
def test_key_off_gives_the_paper_literal_end(cylinder_offline, cylinder_run, method, over):
    """terminal_stop = false: the paper's law (13) with the guard reaches s = 1 still moving
    (ṡ ≈ 0.004-0.02 1/s, α Δs = 0.1 over the last TOPP interval); RMSE, e_max and γ̄ over
    s <= 1 − 1/α are those of the default run, which pays for the stop with a little more T."""
    base = cylinder_offline.scenario.params(method)
    on = cylinder_run(method, method_params(method, base, **over))
    off = cylinder_run(method, method_params(method, base, terminal_stop=False, **over))
    assert on.status == RunStatus.FINISHED and on.end_speed <= END_SPEED_TOL, on.message
    assert off.status == RunStatus.OVERRAN_END and 2e-3 < off.end_speed < 0.05, off.message
    a, b = on.metrics(), off.metrics()
    assert a["params"]["terminal_stop"] is True and b["params"]["terminal_stop"] is False
    for k in ("rmse_pre_end_mm", "emax_pre_end_mm", "gamma_mean_pre_end", "bound_inversions"):
        assert a[k] == pytest.approx(b[k], rel=contract.STEP_RTOL), k
    assert 0.0 < on.T - off.T < 0.01 * off.T
    # the two runs are the same run up to the zone
    n = int(np.argmax(on.s > on.s_end_rule))
    assert n > 1000 and np.allclose(on.s[:n], off.s[:n], rtol=contract.FORMULA_TOL, atol=0.0)


def _close(a, b, rel=1e-8):
    return abs(a - b) <= rel * max(1.0, abs(a), abs(b))


@pytest.mark.dart
@pytest.mark.parametrize("terminal_stop", [True, False], ids=["stop", "guard"])
@pytest.mark.parametrize("method, over", PAPER + (("pvc", {"inversion_policy": "least_violation"}),),
                         ids=["adaptive", "opvc", "pvc_least_violation"])
def test_compiled_step_agrees_with_python_in_the_zone(cylinder_offline, method, over, terminal_stop):
    """Every step inside the zone: the compiled kernel and the Python loop body at the same state
    and measurement give the same u, bounds, γ and s̈ (1e-8 relative, scaled by max(1, |x|))."""
    from opvc_runtime.control import step_engine as se
    from opvc_runtime.simulation.backends import reference_step
    from opvc_runtime.simulation.sensors import HoldLastValid
    from opvc_runtime.simulation.simulate import start_run

    off = cylinder_offline
    p = method_params(method, off.scenario.params(method), terminal_stop=terminal_stop, **over)
    plant, law, gen, cs = start_run(off, method, p)
    lay, nj = cs.lay, cs.nj
    qs = {-1: "", 0: "optimal", 1: "infeasible", 2: "invalid_input"}
    (o_ev, _), (o_tau, _) = lay.OUT["event"], lay.OUT["tau"]
    checked = moving = stops = 0
    for i in range(20000):
        prev = cs.state.copy()
        S = {k: prev[o:o + n] if n > 1 else float(prev[o]) for k, (o, n) in lay.STATE.items()}
        q, dq = plant.q.copy(), plant.dq.copy()
        out = cs.step_row(q, dq)
        tau, event = out[o_tau:o_tau + nj].copy(), out[o_ev]
        if S["s"] > gen.s_guard:
            row = se.unpack(out, lay)
            gen.gamma, gen.gamma_hat, gen.x_opt = S["gamma"], S["gamma_hat"], S["x_opt"]
            gen.qp_status = qs[int(S["qp_status"])]
            if hasattr(gen, "x_prev"):
                gen.x_prev = S["x_prev"]
            guard = HoldLastValid(S["q_hold"], S["dq_hold"])
            s, sd = S["s"], S["sd"]
            sdd, _, _ = reference_step(gen, law, guard, s, sd, q, dq, S["fb_held"].copy(), t=i * 1e-3)
            for name, a, b in (("sdd", row["sdd"], sdd), ("u", row["u"], gen.u), ("lo", row["lo"], gen.lo),
                               ("hi", row["hi"], gen.hi), ("gamma", row["gamma"], gen.gamma)):
                assert _close(a, b), (i, name, a, b)
            assert row["inverted"] == float(gen.inverted), i
            checked += 1
            if sd > 0.0:
                moving += 1
                stops += _close(gen.u, -sd * sd / (2.0 * (1.0 - s)))
        if event:
            break
        plant.step(tau)
    assert checked > 10 and moving > 10
    # on: the rule's u on every zone step with ṡ > 0; off: only where the guard raised u
    assert (stops == moving) if terminal_stop else (stops < moving), (stops, moving)


@pytest.mark.dart
@pytest.mark.slow
def test_robust_key_off_runs_agree(cylinder_offline, cylinder_run):
    """opvc_robust with terminal_stop = false: the compiled kernel (the key read from the shared
    ``par``) and the Python engine end alike, at the guard's end speed."""
    from opvc_runtime.simulation.simulate import simulate

    p = method_params("opvc_robust", cylinder_offline.scenario.params("opvc_robust"), terminal_stop=False)
    c = cylinder_run("opvc_robust", p)
    py = simulate(cylinder_offline, "opvc_robust", p, engine="python")
    assert c.extra["engine"] == "c" and py.extra["engine"] == "python"
    assert c.status == py.status == RunStatus.OVERRAN_END
    assert c.bound_inversions == py.bound_inversions
    assert c.T == pytest.approx(py.T, rel=1e-6)
    assert c.end_speed == pytest.approx(py.end_speed, rel=1e-6)
    assert math.isfinite(c.metrics()["rmse_pre_end_mm"])
