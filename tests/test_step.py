"""The compiled 1 kHz step (issue 10): generated C against the Python reference.

Under the tolerance contract (tests/contract.py, DESIGN.md). Per step: the C kernel and the
Python loop body (``backends.reference_step``: sensors' hold-last-valid, the law's feedback,
the reference generator, the law's torque) get the same state and measurement, sampled from a
cylinder run of every method under both laws (inverted steps and lost measurements included), and
agree to ``contract.STEP_RTOL`` against the magnitudes involved (a torque against the largest
torque of its step, s̈ and the bounds against the run's largest path acceleration). Whole runs:
the status and properties always; T, e_max, γ and the counts where both runs are well
conditioned (``contract.assert_runs_agree``). Real pieces throughout (IK, TOPP, DART, the
generated C compiled by the system compiler).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from opvc_codegen import step as sc
from opvc_codegen.scenario import apply_overrides, method_params
from opvc_runtime.control import step_engine as se
from opvc_runtime.control.params import run_step_params
from opvc_runtime.simulation.backends import reference_step
from opvc_runtime.simulation.sensors import HoldLastValid
from opvc_runtime.simulation.simulate import make_law, make_plant, make_reference, simulate, start_run
import contract

#: (label, method, parameter overrides): the reproduce rows, adaptive at the cylinder's k_γ = 5
ROWS = (("pvc", "pvc", {"inversion_policy": "saturate"}),
        ("pvc_least_violation", "pvc", {"inversion_policy": "least_violation"}),
        ("adaptive", "adaptive", {"k_gamma": 5.0}),
        ("opvc", "opvc", {}))
#: the two laws; (37) with plant friction, its own F̂ model (default F_c, v_s; a viscous term) and
#: 90 % compensation, so F̂ is exercised, and the
#: motor inertia its wrist damping needs at 1 kHz (runtime/simulation/plant.py); the plant then takes the
#: general path (RobotPlant.step per step)
LAWS = {"computed_torque": {},
        "experiment": {"controller.law": "experiment", "controller.friction_compensation": 0.9,
                       "true_model.coulomb_friction": [0.27, 0.44, 0.32, 0.64, 0.42, 0.15, 0.28],
                       "true_model.coulomb_velocity": [0.39, 0.22, 0.20, 0.36, 0.24, 0.12, 0.19],
                       "true_model.viscous_friction": [0.05] * 7,
                       "controller.friction_viscous": [0.05] * 7,
                       "true_model.armature": [0.1] * 7}}
QS = {-1: "", 0: "optimal", 1: "infeasible", 2: "invalid_input"}


def _offline(cylinder_offline, law):
    over = LAWS[law]
    if not over:
        return cylinder_offline
    return dataclasses.replace(cylinder_offline, scenario=apply_overrides(cylinder_offline.scenario, over))


def method_params_of(offline, method, over):
    return method_params(method, offline.scenario.params(method), **over)


def _sampled_states(offline, method, params, every=173, n_faults=12):
    """Drive the plant with the compiled step (a Python loop) and keep (state, q, q̇, q_m, q̇_m)
    of every ``every``-th step, of the first inverted steps and of lost measurements (NaN)."""
    plant, law, gen, cs = start_run(offline, method, params, meas_is_true=False)
    out, inverted, faults = [], 0, 0
    rng = np.random.default_rng(7)
    nj = cs.nj
    o_inv, o_ev = cs.lay.OUT["inverted"][0], cs.lay.OUT["event"][0]
    o_tau = cs.lay.OUT["tau"][0]
    for i in range(20000):
        q, dq = plant.q, plant.dq
        qm, dqm = q, dq
        lose = i % 211 == 100 and faults < n_faults
        if lose:
            qm = np.full(nj, np.nan) if rng.random() < 0.5 else q
            dqm = np.full(nj, np.nan) if qm is q else dq
            faults += 1
        keep = lose or i % every == 0
        prev = cs.state.copy()
        row = cs.step_row(q, dq, qm, dqm)  # (the fields this loop reads, no dict per step)
        if row[o_inv] and inverted < 25:
            inverted += 1
            keep = True
        if keep:
            out.append((prev, q, dq, qm, dqm, i))
        if row[o_ev]:
            break
        plant.step(row[o_tau:o_tau + nj].copy())
    return out, cs, gen, law


def _close(a, b, scale=1.0):
    """One step's two computations of a scalar agree under the contract (``scale``: the
    quantity's typical magnitude in the run; 1 for γ, x*, s and the estimator's states)."""
    return contract.close_scaled(float(a), float(b), scale)


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("label,method,over", ROWS, ids=[r[0] for r in ROWS])
def test_step_agrees_with_python_per_step(cylinder_offline, law, label, method, over):
    off = _offline(cylinder_offline, law)
    kinds = per_step_agreement(off, method, method_params_of(off, method, over), f"{label}/{law}")
    if label.startswith("pvc") and law == "computed_torque":
        assert kinds["inverted"] > 0  # the inversion policy was exercised


def per_step_agreement(off, method, params, label, every=173):
    """The compiled kernel and the Python loop body at the same sampled states agree under the
    contract; returns how many sampled steps were held (lost measurement) and inverted, and the
    worst scaled difference seen ("worst")."""
    samples, cs, gen, lw = _sampled_states(off, method, params, every)
    assert len(samples) > 30
    kinds = {"fault": 0, "inverted": 0, "worst": 0.0}
    dt = 1e-3
    lay = cs.lay
    # the run's typical magnitudes: path acceleration (s̈, u and the bounds (6)), speed, torque
    sdd_scale = float(np.max(np.abs(off.profile.a)))
    sd_scale = float(np.sqrt(np.max(off.profile.b)))
    tau_scale = float(np.max(off.tau_max))
    for state, q, dq, qm, dqm, i in samples:
        S = {k: state[o:o + n] if n > 1 else float(state[o]) for k, (o, n) in lay.STATE.items()}
        # Python reference at the same state
        gen.gamma, gen.gamma_hat, gen.x_opt = S["gamma"], S["gamma_hat"], S["x_opt"]
        gen.qp_status = QS[int(S["qp_status"])]
        if hasattr(gen, "x_prev"):
            gen.x_prev = S["x_prev"]
        guard = HoldLastValid(S["q_hold"], S["dq_hold"])
        s, sd = S["s"], S["sd"]
        sdd, tau, fb = reference_step(gen, lw, guard, s, sd, qm, dqm, S["fb_held"].copy(), t=i * dt)
        # C at the same state
        cs.state[:] = state
        row = cs.step(q, dq, qm, dqm)
        ctx = f"{label} step {i}"
        assert row["fault"] == float(guard.fault), ctx
        assert row["inverted"] == float(gen.inverted) == row["inverted_raw"], ctx
        for name, a, b, scale in (("sdd", row["sdd"], sdd, sdd_scale), ("u", row["u"], gen.u, sdd_scale),
                                  ("lo", row["lo"], gen.lo, sdd_scale), ("hi", row["hi"], gen.hi, sdd_scale),
                                  ("gamma", row["gamma"], gen.gamma, 1.0),
                                  ("gamma_hat", row["gamma_hat"], gen.gamma_hat, 1.0),
                                  ("x_opt", row["x_opt"], gen.x_opt, 1.0)):
            contract.assert_close_scaled(a, b, scale, what=f"{ctx} {name}")
            kinds["worst"] = max(kinds["worst"], contract.scaled_difference(a, b, scale))
        assert QS[int(row["qp_status"])] == str(gen.qp_status), ctx
        t_scale = contract.vector_scale(row["tau"], tau, floor=tau_scale)
        contract.assert_close_scaled(row["tau"], tau, t_scale, what=f"{ctx} tau")
        kinds["worst"] = max(kinds["worst"], contract.scaled_difference(row["tau"], tau, t_scale))
        # path state after the step (simulate's integration, eq. 7)
        sd_new = sd + sdd * dt
        if sd_new < 0.0:
            s_new, sd_new = s + 0.5 * sd * (sd / -sdd), 0.0
        else:
            s_new = s + sd * dt + 0.5 * sdd * dt * dt
        assert _close(row["s_next"], s_new) and _close(row["sd_next"], sd_new, sd_scale), ctx
        kinds["fault"] += int(guard.fault)
        kinds["inverted"] += int(gen.inverted)
    assert kinds["fault"] > 0
    return kinds


@pytest.fixture(scope="module")
def both_engines(cylinder_offline, cylinder_run):
    """(Python-engine run, compiled run) per row and law; the compiled runs of the cylinder's own
    law are the session's (conftest.cylinder_run: the same call, same numbers)."""
    out = {}
    for law in LAWS:
        off = _offline(cylinder_offline, law)
        plant = make_plant(off)
        for label, method, over in ROWS:
            if (label, law) not in WHOLE_RUNS:
                continue
            p = method_params_of(off, method, over)
            out[label, law] = (simulate(off, method, p, plant=plant, engine="python"),
                               cylinder_run(method, p) if off is cylinder_offline
                               else simulate(off, method, p, plant=plant))
    return out


#: the whole runs compared across engines: every row under (18); under (37) (the general path: the
#: plant's friction and armature, F̂, RobotPlant.step per step) the paper's OPVC, the row that
#: exercises the most of the step —
#: the other rows' (37) steps are held to the Python reference state by state
#: (test_step_agrees_with_python_per_step), which costs a fraction of a whole Python-engine run
WHOLE_RUNS = [(r[0], "computed_torque") for r in ROWS] + [("opvc", "experiment")]


@pytest.mark.xdist_group("both_engines")  # one worker builds both_engines
@pytest.mark.parametrize("label, law", WHOLE_RUNS)
def test_whole_runs_agree(both_engines, label, law):
    py, c = both_engines[label, law]
    whole_runs_agree(py, c)


def whole_runs_agree(py, c):
    """The whole-run contract (status and properties; the numbers where well conditioned)."""
    assert c.extra["engine"] == "c"
    contract.assert_runs_agree(c, py)


@pytest.mark.parametrize("sensors", [{"sensors.dropout": 0.01},
                                     {"sensors.q_noise_std": 1e-5, "sensors.dq_noise_std": 1e-3}],
                         ids=["dropout", "noise"])
def test_sensor_runs_agree(cylinder_offline, sensors):
    """Lost measurements and noise through the general path (the sensor model per step, same
    seeded streams in both engines): same faults; the whole-run contract (the dropout runs are
    well conditioned: T and e_max compared; the noise moves the run onto one saturated,
    inverted step: status and properties)."""
    off = dataclasses.replace(cylinder_offline, scenario=apply_overrides(cylinder_offline.scenario, sensors))
    p = method_params_of(off, "opvc", {})
    py = simulate(off, "opvc", p, engine="python")
    c = simulate(off, "opvc", p, engine="c")
    assert c.sensor_faults == py.sensor_faults and (py.sensor_faults > 0) == ("sensors.dropout" in sensors)
    assert contract.well_conditioned(c, py) == ("sensors.dropout" in sensors)
    whole_runs_agree(py, c)


def test_c_example_loop(cylinder_offline, tmp_path):
    """generated/example/opvc_step_example.c: exported tables, compiled against the step library,
    run; its stand-in loop ends like the same loop driven from Python through ctypes (the same
    step count and inversions; s and q under the contract)."""
    import os
    import subprocess

    from opvc_codegen.artifacts import find_compiler, generated_dir

    off = cylinder_offline
    law = make_law(off)
    gen = make_reference(off, "opvc", law=law)
    cs = se.CompiledStep(off, gen.step_params, law)
    q0 = np.asarray(gen.path(0.0)[0], float)
    cs.reset(q0)
    tables = tmp_path / "tables.bin"
    se.export_tables(cs, tables)
    gen_dir = generated_dir()
    lib = se.load_library().path
    exe = tmp_path / "opvc_step_example"
    cmd = [find_compiler(), "-O2", "-std=c99", f"-I{gen_dir}", f"-I{gen_dir / 'example'}",
           str(gen_dir / "example" / "opvc_step_example.c"), str(lib), f"-Wl,-rpath,{os.path.dirname(lib)}",
           "-lm", "-o", str(exe)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe), str(tables)], capture_output=True, text=True, check=True).stdout
    lines = out.splitlines()
    head = dict(kv.split("=") for kv in lines[0].split())
    # the same stand-in loop from Python
    q, dq, dt, inv = q0.copy(), np.zeros(7), 1e-3, 0
    (o_inv, _), (o_ev, _), (o_dd, n), (o_fb, _) = (cs.lay.OUT[k] for k in ("inverted", "event", "ddq_r", "fb"))
    for i in range(60000):
        row = cs.step_row(q, dq)
        inv += row[o_inv] != 0
        dq = dq + dt * (row[o_dd:o_dd + n] + row[o_fb:o_fb + n])
        q = q + dt * dq
        if row[o_ev]:
            break
    assert head["event"] == "end" and int(head["steps"]) == i + 1
    assert int(head["inversions"]) == inv == 0
    assert abs(float(head["t"]) - off.T_nominal) < 0.05 * off.T_nominal  # the nominal motion
    s_final, q_final = lines[1].split(" q_final=")
    assert _close(float(s_final.split("=")[1]), cs.state[sc.STATE["s"][0]])
    contract.assert_close_scaled([float(x) for x in q_final.split()], q, 1.0, what="q_final")
    assert lines[2] == f"formulation {_hash()}"


def _hash():
    import ctypes

    fn = se.load_library().lib[f"{sc.ARTIFACT}_formulation_hash"]
    fn.restype = ctypes.c_char_p
    return fn().decode()


def test_readme_work_sizes_are_current():
    """generated/README.md quotes the kernels' work sizes; they must be those of the committed
    headers (which tests/test_codegen.py holds equal to what the formulations generate), read
    back without regenerating them; one library's regenerated table agrees."""
    from opvc_codegen.artifacts import generated_dir

    table = sc.work_table_of_headers(generated_dir())
    assert table in (generated_dir() / "README.md").read_text()
    assert sc.work_table(sc.artifact_name("panda", "exp")) in table


def test_engine_switch_and_fallback(cylinder_offline):
    """simulate(engine=...) runs the compiled step by default and the Python reference on request;
    where the compiled step cannot run (a QP solver object, a controller model other than the
    compiled one) the Python implementation runs and says why; an unknown engine is an error."""
    from opvc_codegen.errors import ScenarioError
    from opvc_runtime.backend.qp_solver import OpvcSolver

    off = cylinder_offline
    t_max = 0.3  # a short prefix is enough to see which engine ran
    c = simulate(off, "pvc", t_max=t_max)
    py = simulate(off, "pvc", t_max=t_max, engine="python")
    assert c.extra["engine"] == "c" and py.extra["engine"] == "python"
    assert np.allclose(c.tau_cmd, py.tau_cmd, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    r = simulate(off, "opvc", t_max=t_max, solver=OpvcSolver(5))
    assert r.extra["engine"] == "python" and "solver" in r.extra["engine_note"]
    from opvc_codegen.model import load_panda

    other = dataclasses.replace(off, robot=load_panda(mass_scale=1.05))  # not the compiled model
    r = simulate(other, "pvc", t_max=t_max)
    assert r.extra["engine"] == "python" and "model" in r.extra["engine_note"]
    with pytest.raises(ScenarioError, match="unknown engine"):
        simulate(off, "pvc", engine="fortran")


def _robust_rpar(gen) -> list[float]:
    rp = se.robust_rpar(gen.step_params)
    return [rp[k] for k in sc.ROBUST_PAR]


@pytest.mark.parametrize("law_name,noise", [("computed_torque", 0.0), ("computed_torque", 1.0),
                                            ("experiment", 0.0)], ids=["ct-clean", "ct-noise", "exp-clean"])
def test_robust_step_agrees_with_python(cylinder_offline, law_name, noise):
    """The opvc_robust step on CasADi against OPVCRobust along a cylinder run (Python reference,
    law (18) clean and with measurement noise σ_q 1e-5, σ_q̇ 1e-3; law (37) with friction and
    armature, clean), every output under the contract (``_close``, STEP_RTOL): the
    pieces (estimator, braking look-ahead, online w, QP rows, de-noised bounds) against the
    reference's own attributes and solver inputs, sc.robust_core_function (the whole step
    after the law's β's) against OPVCRobust.step, and the compiled kernel (generated C, the
    library opvc_step_robust_panda) at the same state and measurement against the Python loop
    body (hold last valid, feedback, OPVCRobust.step, the law's torque); with noise also on lost
    measurements (NaN, held)."""
    off = _offline(cylinder_offline, law_name)
    params = method_params_of(off, "opvc_robust", {})
    plant = make_plant(off)
    law = make_law(off)
    gen = make_reference(off, "opvc_robust", params, law=law, dt=1e-3)
    p = gen.params
    est = sc.robust_estimate_function()
    brk = sc.robust_braking_function(params.brake_N)
    wts = sc.robust_weights_function(params.brake_N, params.N)
    qpd = sc.robust_qp_data_function(params.N)
    den = sc.robust_denoised_bounds_function()
    core = sc.robust_core_function(params.N, params.brake_N)
    fp = gen.profile
    mask = sc.robust_window_mask(*gen.window_bounds, params.brake_N).ravel()
    rpar = _robust_rpar(gen)
    qs = {"optimal": 0, "infeasible": 1, "invalid_input": 2}
    # spies (the real methods run): the online w and the QP inputs of the step
    online = gen.online_weights
    gen.online_weights = lambda s_: setattr(gen, "online_weights_last", online(s_)) or gen.online_weights_last
    solve = gen.solver.solve
    gen.solver.solve = lambda *args: setattr(gen, "qp_args_last", args) or solve(*args)
    f0 = np.asarray(gen.path(0.0)[0], float).copy()
    plant.reset(f0)
    guard = HoldLastValid(plant.q, plant.dq, n=7)
    fb = law.feedback(plant.q, plant.dq, f0, np.zeros(7))
    rng = np.random.default_rng(3)
    cs = se.CompiledStep(off, gen.step_params, law, tau_plant=plant.tau_max, meas_is_true=False)
    assert cs.name == sc.kernel_name("opvc_robust", law_name) and cs.lib.artifact == sc.ROBUST_ARTIFACT
    cs.reset(plant.q, plant.dq)
    s = sd = 0.0
    checked = n_high = n_denoised = n_c = n_fault = 0
    # (18) clean: the whole run (the end: terminal stop, brake now); the others: past the warm-up
    for i in range(7000 if (noise == 0.0 and law_name == "computed_torque") else 1500):
        qm = plant.q + noise * 1e-5 * rng.standard_normal(7)
        dqm = plant.dq + noise * 1e-3 * rng.standard_normal(7)
        lost = noise > 0 and i % 97 == 40
        if lost:
            qm = np.full(7, np.nan)
        keep = i % 53 == 0 or (i > 5200 and i % 17 == 0)
        c_keep = keep or lost or i % 11 == 0
        if c_keep:  # the compiled step's state before the step: the Python loop's
            cs.set_state({"s": s, "sd": sd, "gamma": gen.gamma, "x_prev": gen.x_prev, "q_hold": guard.last_q,
                          "dq_hold": guard.last_dq, "fb_held": fb, "zero_run": 0.0,
                          "mstate": np.concatenate([gen.S_dt, gen.S_tt, gen.r_hat, gen.var_r,
                                                    [gen.sdd_prev, gen.n, gen.start_end or 0.0,
                                                     gen.start_end is not None]])})
            n_inv_c = len(gen.inversions)
            q_true, dq_true = plant.q.copy(), plant.dq.copy()
        keep = keep and not lost
        if keep:  # the state before the step
            st = [np.array(v, float).copy() for v in (gen.S_dt, gen.S_tt, gen.r_hat, gen.var_r)]
            sdd_prev, start_end, n_inv = gen.sdd_prev, gen.start_end, len(gen.inversions)
            rs = np.concatenate([*st, [sdd_prev, gen.n, 0.0 if start_end is None else start_end,
                                       start_end is not None, gen.gamma, gen.x_prev]])
        sdd, tau, fb = reference_step(gen, law, guard, s, sd, qm, dqm, fb, t=i * 1e-3)
        if c_keep:
            row = cs.step(q_true, dq_true, qm, dqm)
            ctx = (law_name, noise, i)
            assert row["fault"] == float(lost), ctx
            assert row["inverted_raw"] == float(len(gen.inversions) > n_inv_c), ctx
            assert row["inverted"] == float(gen.inverted), ctx
            for nm, want in (("sdd", sdd), ("u", gen.u), ("lo", gen.lo), ("hi", gen.hi), ("gamma", gen.gamma),
                             ("gamma_hat", gen.gamma_hat), ("x_opt", gen.x_opt),
                             ("qp_status", qs[gen.qp_status])):
                assert _close(row[nm], want), (ctx, nm, row[nm], want)
            assert all(_close(a, b) for a, b in zip(row["tau"], tau)), (ctx, row["tau"], tau)
            o, m = sc.STATE["mstate"]
            want = np.concatenate([gen.S_dt, gen.S_tt, gen.r_hat, gen.var_r, [gen.sdd_prev, gen.n, gen.start_end,
                                                                              1.0]])
            assert all(_close(a, b) for a, b in zip(cs.state[o:o + want.size], want)), ctx
            assert _close(cs.state[sc.STATE["x_prev"][0]], gen.x_prev), ctx
            n_c += 1
            n_fault += int(lost)
        if keep:
            _, f1, f2 = gen.path(s)
            b1, b2 = law.beta(qm, dqm, f1, f2, sd, fb)  # the raw β's of this step (finite: no guard)
            o = est(b1, b2, gen.beta2_0, *st, sdd_prev, gen.n, gen.lam, gen.reg2, gen.lam_r or 0.0,
                    gen.lam_r is not None, p.theta_min, p.theta_max, p.huber, p.margin_sigma)
            for got, ref in zip(o, (gen.S_dt, gen.S_tt, gen.theta, gen.r_hat, gen.var_r, gen.margin,
                                    gen.d, gen.tau_ff)):
                got = np.asarray(got).ravel()
                assert all(_close(a, b) for a, b in zip(got, ref)), (i, got, ref)
            sk = np.minimum(s + gen.brake_offsets, 1.0)
            grid = (sk, fp.s_dot_sq(sk), fp.scalable_torque(sk).ravel(), fp.gravity(sk).ravel(),
                    fp.gamma1(sk).ravel(), fp.gamma2(sk).ravel())
            x_b, B0, X = brk(*grid, gen.theta, gen.r_hat, gen.margin, gen.tau_min, gen.tau_max,
                             p.margin_headroom, p.brake_kappa)
            assert _close(x_b, gen.x_b) and _close(B0, gen.B0), (i, float(x_b), gen.x_b, float(B0), gen.B0)
            assert all(_close(a, b) for a, b in zip(np.asarray(X).ravel(), gen.X_grid)), i
            w, se_next = wts(gen.X_grid, gen.brake_offsets, mask, s, gen.n, gen.warmup_steps, gen.brake_step, p.w_low,
                             p.w_high, 0.0 if start_end is None else start_end, start_end is not None)
            assert np.array_equal(np.asarray(w).ravel(), gen.online_weights_last), i
            assert _close(se_next, gen.start_end), (i, float(se_next), gen.start_end)
            n_high += int(np.any(gen.online_weights_last == p.w_high))
            a0, c0 = fp.horizon_data(gen.horizon(s), np.zeros(7))
            ga, gc, gw, _, glb, gub, gxb = gen.qp_args_last
            for got, ref in zip(qpd(a0.ravel(), c0.ravel(), gen.theta, gen.r_hat, gen.margin, gen.tau_min,
                                    gen.tau_max, p.margin_headroom), (ga, gc, glb, gub)):
                assert all(_close(x, y) for x, y in zip(np.asarray(got).ravel(), np.ravel(ref))), i
            assert np.array_equal(gw, gen.online_weights_last) and _close(gxb, x_b), i
            if gen.n > gen.warmup_steps:
                lo, hi, inv = den(b1, gen.beta2_0, gen.theta, gen.r_hat, gen.tau_lo_b, gen.tau_hi_b)
                assert _close(lo, gen.lo) and _close(hi, gen.hi) and bool(inv) == gen.inverted, i
                n_denoised += 1
            # the whole step
            sd_r, sdd_r = fp.state(s)
            o = core(rs, s, sd, sd_r, sdd_r, b1, b2, gen.beta2_0, a0.ravel(), c0.ravel(), *grid, mask,
                     gen.tau_lo_b, gen.tau_hi_b, gen.tau_min, gen.tau_max, rpar)
            ref = (sdd, gen.u, gen.lo, gen.hi, len(gen.inversions) > n_inv, gen.inverted, gen.gamma,
                   gen.gamma_hat, gen.x_opt, qs[gen.qp_status], gen.x_b, gen.B0)
            for k, (got, want) in enumerate(zip(o[:12], ref)):
                assert _close(got, float(want)), (i, k, float(got), want)
            want = np.concatenate([gen.S_dt, gen.S_tt, gen.r_hat, gen.var_r,
                                   [gen.sdd_prev, gen.n, gen.start_end, 1.0, gen.gamma, gen.x_prev]])
            assert all(_close(x, y) for x, y in zip(np.asarray(o[12]).ravel(), want)), i
            checked += 1
        plant.step(tau)
        sd_new = sd + sdd * 1e-3
        if sd_new < 0.0:
            s, sd = s + 0.5 * sd * (sd / -sdd), 0.0
        else:
            s, sd = s + sd * 1e-3 + 0.5 * sdd * 1e-6, sd_new
        if s >= 1.0:
            break
    assert checked >= 25 and n_denoised >= 10 and (n_high > 0 or i < 6000)  # full run: w_high reached
    assert n_c >= 100 and (n_fault > 0) == (noise > 0)


def _robust_runs_agree(c, py):
    """The whole-run contract; where well conditioned also the estimator's θ after the path
    and the own (de-noised) inversion count."""
    assert c.extra["engine"] == "c" and py.extra["engine"] == "python"
    contract.assert_runs_agree(c, py)
    if contract.well_conditioned(c, py):
        assert c.extra["own_inversions"] == py.extra["own_inversions"]
        assert contract.close_lists([c.extra["theta"]], [py.extra["theta"]], contract.RUN_RTOL)


def test_robust_whole_run_cylinder(cylinder_offline, cylinder_run):
    """opvc_robust on the cylinder: the compiled run (reproduce cylinder's row) agrees with the
    Python engine's; a well-conditioned run (no inversion, no saturation), so T, e_max, γ, θ and
    the counts are compared."""
    p = method_params_of(cylinder_offline, "opvc_robust", {})
    c = cylinder_run("opvc_robust", p)
    py = simulate(cylinder_offline, "opvc_robust", p, engine="python")
    assert contract.well_conditioned(c, py)
    _robust_runs_agree(c, py)
    assert c.status == "finished"


def test_robust_whole_run_braking_path():
    """opvc_robust on the braking-critical vertical circle (tests/data/brake1.toml): a chaotic
    run (the braking row decides step by step: rounding-level differences move T by ~1e-3), so
    both engines are compared by status and properties (contract.assert_run_properties), with
    the defaults and with inverted bounds under the least-violation policy."""
    from pathlib import Path

    from opvc_runtime.simulation.simulate import build_offline

    off = build_offline(str(Path(__file__).parent / "data" / "brake1.toml"))
    p = method_params_of(off, "opvc_robust", {})
    c, py = simulate(off, "opvc_robust", p), simulate(off, "opvc_robust", p, engine="python")
    contract.assert_run_properties(c, py)
    assert c.reached_end and c.extra["engine"] == "c"
    # without the braking row and margins the bounds invert: the least-violation policy runs
    p = method_params_of(off, "opvc_robust", {"inversion_policy": "least_violation", "braking": 0, "margin_sigma": 0.0})
    c, py = simulate(off, "opvc_robust", p), simulate(off, "opvc_robust", p, engine="python")
    contract.assert_run_properties(c, py)
    assert c.bound_inversions > 0 and c.extra["own_inversions"] > 0
    assert py.bound_inversions > 0 and py.extra["own_inversions"] > 0


def test_opvc_n10_runs_its_own_library(cylinder_offline):
    """OPVC with N = 10 runs the compiled step from its own library (opvc_step_panda_ct_n10: the
    main libraries hold N = 5 only) and equals the Python engine on a prefix of the run."""
    off = cylinder_offline
    p = method_params_of(off, "opvc", {"N": 10})
    cs = se.CompiledStep(off, run_step_params(off, "opvc", p), make_law(off))
    assert cs.lib.artifact == sc.artifact_of("opvc", "computed_torque", "panda", 10) == "opvc_step_panda_ct_n10"
    c, py = simulate(off, "opvc", p, t_max=0.8), simulate(off, "opvc", p, t_max=0.8, engine="python")
    assert c.extra["engine"] == "c" and py.extra["engine"] == "python"
    assert np.allclose(c.tau_cmd, py.tau_cmd, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL) and np.allclose(c.x_opt, py.x_opt, atol=contract.FORMULA_TOL)


def test_python_engine_fast_paths_equal_their_reference_forms(cylinder_offline):
    """The Python engine's 1 kHz shortcuts agree with the forms they replace (contract): OPVC's
    w(s) (``simulate.horizon_weighting``) against ``offline.weighting`` on every horizon of a fine
    grid (and at the interval ends), and (37)'s F̂ against c · ``JointFriction.torque`` for tanh,
    sign and mixed joints. (The bounds (6) against the formulation: tests/test_reference.py.)"""
    from opvc_codegen.model_error import JointFriction
    from opvc_runtime.control.controller import ExperimentLaw
    from opvc_runtime.simulation.simulate import horizon_weighting

    rng = np.random.default_rng(11)
    off = cylinder_offline
    w = horizon_weighting(off, 1.0, 1000.0)
    ends = [x for ab in off.w_high_intervals for x in ab]
    starts = np.concatenate([np.linspace(0.0, 1.0, 4001), ends, np.nextafter(ends, 0), np.nextafter(ends, 2)])
    for s in starts:
        sk = np.minimum(s + np.arange(5) * 0.01, 1.0)
        assert np.array_equal(w(sk), np.asarray(off.weighting(sk, 1.0, 1000.0), float)), s
    grid = np.linspace(0, 1, 12).reshape(3, 4)  # any other shape: offline.weighting itself
    assert np.array_equal(w(grid), off.weighting(grid, 1.0, 1000.0)) and float(w(0.3)) == off.weighting(0.3, 1.0, 1000.0)

    fv, fc = rng.uniform(0, 0.1, 7), rng.uniform(0.1, 0.7, 7)
    for vs in (rng.uniform(0.1, 0.4, 7), np.zeros(7), np.where(np.arange(7) % 2 == 0, 0.2, 0.0)):
        law = ExperimentLaw(off.robot, viscous_friction=fv, coulomb_friction=fc, coulomb_velocity=vs,
                            friction_compensation=0.9)
        fr = JointFriction.make(fv, fc, vs, 7)
        for dq in (rng.uniform(-2, 2, 7), np.zeros(7), np.array([0.0, -0.0, 1e-9, -1e-9, 3.0, -3.0, 0.5])):
            assert contract.close_lists([law.friction_compensation_torque(dq)], [0.9 * fr.torque(dq)]), (vs, dq)
