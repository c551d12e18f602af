"""``opvc bench``'s step part: the compiled 1 kHz step in C per call against the Python reference
step on the same states, whole cylinder runs with their per-step breakdown (:func:`bench_step`),
whole runs on the realistic plant, the compiled step against the Python engine
(:func:`bench_experiment`).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from opvc_codegen.artifacts import CFLAGS, find_compiler
from opvc_codegen.defaults import CONTROL_DT, SETTLE_TIME
from opvc_codegen.errors import CodegenError
from opvc_runtime.app.bench_qp import BENCH_C_TIMER

_BENCH_STEP_C = BENCH_C_TIMER + r"""
#include "opvc_step_tables.h"

int main(int argc, char** argv) {
  opvc_step_tables T;
  opvc_step_fn step;
  long m = atol(argv[3]), n = atol(argv[4]), i, k;
  double state[OPVC_STEP_NSTATE], out[OPVC_STEP_NOUT], t0, t1, ovh, sum = 0, chk = 0;
  double *S = malloc(sizeof(double) * OPVC_STEP_NSTATE * m), *M = malloc(sizeof(double) * OPVC_STEP_NMEAS * m);
  double* t = malloc(sizeof(double) * n);
  FILE* f;
  if (opvc_step_tables_read(argv[1], &T)) return 2;
  step = opvc_step_find(T.kernel);
  if (!step) return 3;
  f = fopen(argv[2], "rb");
  if (!f) return 4;
  for (k = 0; k < m; ++k)
    if (fread(S + k * OPVC_STEP_NSTATE, sizeof(double), OPVC_STEP_NSTATE, f) != OPVC_STEP_NSTATE ||
        fread(M + k * OPVC_STEP_NMEAS, sizeof(double), OPVC_STEP_NMEAS, f) != OPVC_STEP_NMEAS) return 5;
  fclose(f);
  for (i = 0; i < 2000; ++i) {  /* warm up */
    k = i % m;
    memcpy(state, S + k * OPVC_STEP_NSTATE, sizeof(state));
    step(&T.d, state, M + k * OPVC_STEP_NMEAS, out);
  }
  for (i = 0; i < n; ++i) {
    k = i % m;
    memcpy(state, S + k * OPVC_STEP_NSTATE, sizeof(state));
    t0 = now_ns();
    step(&T.d, state, M + k * OPVC_STEP_NMEAS, out);
    t1 = now_ns();
    t[i] = t1 - t0;
    sum += t[i];
    chk += out[OPVC_STEP_OUT_SDD];
  }
  t0 = now_ns();
  for (i = 0; i < 100000; ++i) now_ns();
  ovh = (now_ns() - t0) / 100000.0;
  qsort(t, n, sizeof(double), cmp);
  printf("{\"n\": %ld, \"median_ns\": %.1f, \"p99_ns\": %.1f, \"mean_ns\": %.1f, \"max_ns\": %.1f, "
         "\"timer_overhead_ns\": %.1f, \"checksum\": %.17g}\n",
         n, t[n / 2], t[(long)(0.99 * (n - 1))], sum / n, t[n - 1], ovh, chk);
  opvc_step_tables_free(&T);
  return 0;
}
"""

#: the bench's methods: label -> (method, parameter overrides); the adaptive law at the scenario's
#: k_γ, PVC with the inversion policy that reaches the end
STEP_BENCH_METHODS = {"pvc": ("pvc", {"inversion_policy": "least_violation"}),
                      "adaptive": ("adaptive", {}), "opvc": ("opvc", {}), "opvc_robust": ("opvc_robust", {})}
#: the methods whose whole cylinder run the bench also times on the Python engine
#: (``python_realtime_factor``, ``python_T``, ``python_status``): not opvc_robust, whose Python reference run
#: costs more than the rest of the step bench (its look-ahead in Python); its agreement with the
#: compiled run is tests/test_step.py::test_robust_whole_run_cylinder's, its Python step time is in
#: ``step``. The others' ``python_*`` keys are None.
PYTHON_RUN_METHODS = ("pvc", "adaptive", "opvc")
#: the short bench's (a smoke run): one Python-engine cylinder run
SHORT_PYTHON_RUN_METHODS = ("opvc",)
#: methods whose compiled step re-plans (the opvc_robust kernel inside the re-plan's row entry):
#: their step times are taken in the closed loop, split into steps without and with a re-plan
REPLAN_BENCH_METHODS: dict = {
    "opvc_replan": ("opvc_replan", {}),
}


def _record_states(offline, method, params, cap: int = 8000):
    """(states (m, NSTATE), measurements (m, NMEAS), the CompiledStep, generator, law): every
    step of a run of the compiled step on the plant (a Python loop), up to ``cap`` steps, as the
    C and Python timings' inputs."""
    from opvc_codegen import step as sc

    from opvc_runtime.simulation.simulate import start_run

    plant, law, gen, cs = start_run(offline, method, params, meas_is_true=False)
    S, M = [], []
    for _ in range(cap):
        q, dq = plant.q, plant.dq
        S.append(cs.state.copy())
        row = cs.step(q, dq)
        M.append(cs.meas.copy())
        if row["event"]:
            break
        plant.step(row["tau"])
    return np.array(S).reshape(-1, sc.NSTATE), np.array(M).reshape(-1, sc.NMEAS), cs, gen, law


def _step_bench_exe(cs, td: str, exes: dict) -> Path:
    """The C step benchmark program for ``cs``'s library, compiled into ``td`` once per library
    and header (``exes``): the kernel is chosen at run time from the tables (``opvc_step_find``),
    so the methods of one library share one program."""
    from opvc_codegen import step as sc
    from opvc_codegen.artifacts import generated_dir

    lib = cs.lib.path
    key = (str(lib), cs.lib.header)
    if key not in exes:
        gen_dir = generated_dir()
        # the library's header: in generated/, or beside its sources generated on first use
        src_dir = sc.source_dir(cs.lib.artifact) or gen_dir
        src = Path(td, "bench_step.c")
        src.write_text(_BENCH_STEP_C)
        exe = Path(td, f"bench_step_{len(exes)}")
        flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC")]
        cmd = [find_compiler(), *flags, f"-I{src_dir}", f"-I{gen_dir}", f"-I{gen_dir / 'example'}",
               f'-DOPVC_STEP_HEADER="{cs.lib.header}"', "-o", str(exe),
               str(src), str(lib), f"-Wl,-rpath,{os.path.dirname(lib)}", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CodegenError(f"compiling the C step benchmark failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
        exes[key] = exe
    return exes[key]


def _c_bench_step(cs, S: np.ndarray, M: np.ndarray, n: int, td: str, exes: dict) -> dict:
    from opvc_runtime.control import step_engine as se

    exe = _step_bench_exe(cs, td, exes)
    tables = Path(td, "tables.bin")
    se.export_tables(cs, tables)
    states = Path(td, "states.bin")
    np.ascontiguousarray(np.hstack([S, M]), "<f8").tofile(states)
    out = subprocess.run([str(exe), str(tables), str(states), str(len(S)), str(n)], capture_output=True,
                         text=True)
    if out.returncode != 0:
        raise CodegenError(f"C step benchmark failed (exit {out.returncode}): {out.stderr[-2000:]}")
    return json.loads(out.stdout)


def _python_bench_step(gen, law, S: np.ndarray, M: np.ndarray, n: int) -> np.ndarray:
    """Per-call times (ns) of the Python reference step (backends.reference_step) on the same
    states: the generator's state is set before each call, outside the timed region."""
    from opvc_codegen import step as sc

    from opvc_runtime.simulation.backends import reference_step
    from opvc_runtime.simulation.sensors import HoldLastValid

    qs = {-1: "", 0: "optimal", 1: "infeasible", 2: "invalid_input"}
    st = {k: (o, m) for k, (o, m) in sc.STATE.items()}
    nj = sc.NJ
    out = np.empty(n)
    pc = time.perf_counter_ns
    guard = HoldLastValid(np.zeros(nj))
    for i in range(n):
        k = i % len(S)
        x, mm = S[k], M[k]
        gen.gamma = float(x[st["gamma"][0]])
        gen.gamma_hat = float(x[st["gamma_hat"][0]])
        gen.x_opt = float(x[st["x_opt"][0]])
        gen.qp_status = qs[int(x[st["qp_status"][0]])]
        if hasattr(gen, "x_prev"):
            gen.x_prev = float(x[st["x_prev"][0]])
        o = st["q_hold"][0]
        guard.reset(x[o:o + nj], x[st["dq_hold"][0]:st["dq_hold"][0] + nj])
        s, sd = float(x[st["s"][0]]), float(x[st["sd"][0]])
        qm, dqm = mm[2 * nj:3 * nj], mm[3 * nj:4 * nj]
        fb = x[st["fb_held"][0]:st["fb_held"][0] + nj]
        t0 = pc()
        reference_step(gen, law, guard, s, sd, qm, dqm, fb)
        out[i] = pc() - t0
    return out


def simulated_time(r) -> float:
    """Simulated seconds of a run: its path steps plus the settle window when it has one."""
    return (r.extra["steps"] + (round(SETTLE_TIME / CONTROL_DT) if r.settle_emax_mm is not None else 0)) * CONTROL_DT


def _median_compiled_run(off, method, params, plant, repeats: int):
    """(realtime factor, wall s, simulated s, SimResult) of the median of ``repeats`` (at least
    one) ``simulate(..., engine="c")`` calls on ``plant``: simulated = path steps plus the 0.5 s
    settle window when the run has one; wall = the whole call's."""
    from opvc_runtime.simulation.simulate import simulate

    runs = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        r = simulate(off, method, params, plant=plant, engine="c")
        wall = time.perf_counter() - t0
        simulated = simulated_time(r)
        runs.append((simulated / wall, wall, simulated, r))
    runs.sort(key=lambda x: x[0])
    return runs[len(runs) // 2]


def loop_breakdown(off, method, params, plant, run, repeats: int = 3) -> dict | None:
    """Where a step of the compiled ``run`` (a :class:`SimResult` of ``method`` on the ideal
    ``plant``) goes, in µs per path step: ``dart_us`` (the plant's step, ``RobotPlant.step_ideal``:
    setForces, forward dynamics, integration, getPositions, getVelocities), ``step_call_us`` (the
    compiled step through ctypes, writing its row), ``loop_overhead_us`` (the rest: copies, event
    tests) and their sum ``loop_us``. Measured on a replay of the run's steps in the loop's order
    (:func:`opvc_runtime.simulation.loop.run_segment`, ideal plant) with a clock read around each
    part, the clock's own cost taken out of the overhead; each the least of ``repeats`` replays
    (the machine's other load only adds). ``replayed``: the replay gave the run's torques. None
    for a plant that is not ideal (:attr:`RobotPlant.ideal`) or a run without steps."""
    from opvc_runtime.simulation.backends import CompiledBackend
    from opvc_runtime.simulation.simulate import start_run

    n = int(run.extra["steps"])
    if not plant.ideal or n == 0:
        return None
    pc = time.perf_counter
    t0 = pc()
    for _ in range(n):
        pc(), pc(), pc()
    clock = (pc() - t0) / n  # three clock reads per step
    best = None
    for _ in range(max(1, repeats)):
        plant, law, gen, cs = start_run(off, method, params, plant, reference=False)
        backend = CompiledBackend(cs, law, off.robot)
        backend.start(plant.q, plant.dq, measured=False)
        trace = np.zeros((n + 1, cs.lay.NOUT))
        step, step_ideal, cmd = backend.bind(trace), plant.step_ideal, backend.cmd
        qv, dqv = backend.q, backend.dq
        qv[:] = plant.q
        dqv[:] = plant.dq
        t_step = t_dart = 0.0
        start = pc()
        for i in range(n):
            a = pc()
            step(i)
            b = pc()
            q, dq = step_ideal(cmd)
            c = pc()
            qv[:] = q
            dqv[:] = dq
            t_step += b - a
            t_dart += c - b
        total = pc() - start - clock * n
        parts = (total, t_dart, t_step)
        best = parts if best is None else tuple(map(min, best, parts))
    o, nj = cs.lay.OUT["tau_applied"][0], cs.lay.nj
    us = 1e6 / n
    total, t_dart, t_step = best
    return {"dart_us": t_dart * us, "step_call_us": t_step * us,
            "loop_overhead_us": max(total - t_dart - t_step, 0.0) * us, "loop_us": total * us,
            "replayed": bool(np.array_equal(trace[:n, o:o + nj], run.tau_applied[:n]))}


def bench_step(offline=None, n: int = 20000, n_python: int = 3000, sim_repeats: int = 3,
               python_methods: tuple[str, ...] = PYTHON_RUN_METHODS) -> dict:
    """The compiled step alone (C, per call) against the Python reference on the same states, and
    whole cylinder runs: ``{"step": {label: {c_median_us, c_p99_us, python_median_us, ...}},
    "sim": {label: {realtime_factor, ...}}}`` for :data:`STEP_BENCH_METHODS`. The step timings
    cycle through the states of the method's compiled cylinder run (``states``: its first
    ``max(n, n_python)`` steps, the whole run when shorter).

    ``realtime_factor`` = simulated time (path steps plus the 0.5 s settle window) / wall time of
    the whole ``simulate(..., engine="c")`` call on a plant built beforehand (DART stepping, C
    step, traces, tip FK, settle; the median of ``sim_repeats`` runs); ``python_realtime_factor`` the
    same for ``engine="python"`` (one run; ``python_methods`` only, by default
    :data:`PYTHON_RUN_METHODS`, else None); ``per_step`` the median run's :func:`loop_breakdown` (the least of ``sim_repeats``
    replays). :data:`REPLAN_BENCH_METHODS`: ``step`` has the closed-loop step times without and with
    a re-plan (:func:`replan_step_times`), ``sim`` as above without the Python engine.
    """
    from opvc_codegen.scenario import method_params

    from opvc_runtime.simulation.simulate import build_offline, make_plant, simulate

    off = build_offline("cylinder") if offline is None else offline
    step, sim = {}, {}
    us = 1e-3
    exes: dict = {}  # one C step benchmark program per step library
    with tempfile.TemporaryDirectory(prefix="opvc-bench-step-") as td:
        for label, (method, over) in STEP_BENCH_METHODS.items():
            params = method_params(method, off.scenario.params(method), **over)
            # the timings cycle through the first max(n, n_python) states: record no more of the run
            S, M, cs, gen, law = _record_states(off, method, params, cap=min(8000, max(n, n_python)))
            c = _c_bench_step(cs, S, M, n, td, exes)
            tp = (_python_run_step_times(off, method, params, n_python)[0] if method == "opvc_robust"
                  else _python_bench_step(gen, law, S, M, n_python))  # OPVCRobust's state is its own
            step[label] = {"kernel": cs.name, "states": int(len(S)), "n": int(c["n"]),
                           "c_median_us": c["median_ns"] * us, "c_p99_us": c["p99_ns"] * us,
                           "c_max_us": c["max_ns"] * us, "c_timer_overhead_us": c["timer_overhead_ns"] * us,
                           "python_median_us": float(np.median(tp)) * us,
                           "python_p99_us": float(np.percentile(tp, 99)) * us}
            step[label]["python_over_c_median"] = step[label]["python_median_us"] / step[label]["c_median_us"]
            plant = make_plant(off)
            rf, wall, simulated, r = _median_compiled_run(off, method, params, plant, sim_repeats)
            sim[label] = {"realtime_factor": rf, "wall_s": wall, "simulated_s": simulated,
                          "per_step": loop_breakdown(off, method, params, plant, r, repeats=sim_repeats),
                          "loop_realtime_factor": r.extra["steps"] * CONTROL_DT / r.wall_time_s,
                          "status": str(r.status), "T": r.T,
                          "python_realtime_factor": None, "python_wall_s": None, "python_T": None,
                          "python_status": None}
            if label in python_methods:
                t0 = time.perf_counter()
                rp = simulate(off, method, params, plant=plant, engine="python")
                wall_p = time.perf_counter() - t0
                sim[label].update(python_realtime_factor=simulated / wall_p, python_wall_s=wall_p,
                                  python_T=rp.T, python_status=str(rp.status))
    for label, (method, over) in REPLAN_BENCH_METHODS.items():
        params = method_params(method, off.scenario.params(method), **over)
        plant = make_plant(off)
        rf, wall, simulated, r = _median_compiled_run(off, method, params, plant, sim_repeats)
        step[label] = replan_step_times(off, method, params, plant, int(r.extra["steps"]))
        sim[label] = {"realtime_factor": rf, "wall_s": wall, "simulated_s": simulated,
                      "per_step": loop_breakdown(off, method, params, plant, r, repeats=sim_repeats),
                      "loop_realtime_factor": r.extra["steps"] * CONTROL_DT / r.wall_time_s,
                      "status": str(r.status), "T": r.T, "replans": r.extra.get("replans"),
                      "python_realtime_factor": None, "python_wall_s": None, "python_T": None,
                      "python_status": None}
    return {"step": step, "sim": sim}


def replan_step_times(off, method, params, plant, n: int) -> dict:
    """Per-step times of a re-planning compiled step in the closed loop (ideal ``plant``, the
    run's first ``n`` steps replayed as :func:`loop_breakdown` does, the plan inside the step:
    ``replan_threaded=False``), each step call timed alone through ctypes (its ~0.1 µs call
    overhead included): ``c_*_us`` over the steps without a re-plan, ``replan_*_us`` over those
    with one (median, p99, max), and their counts."""
    from opvc_runtime.simulation.backends import CompiledBackend
    from opvc_runtime.simulation.simulate import start_run

    plant, law, _, cs = start_run(off, method, params, plant, reference=False, replan_threaded=False)
    backend = CompiledBackend(cs, law, off.robot)
    backend.start(plant.q, plant.dq, measured=False)
    trace = np.zeros((n + 1, cs.lay.NOUT))
    step, step_ideal, cmd, qv, dqv = backend.bind(trace), plant.step_ideal, backend.cmd, backend.q, backend.dq
    qv[:], dqv[:] = plant.q, plant.dq
    times, planned = np.empty(n), np.zeros(n, bool)
    pc, info = time.perf_counter_ns, cs.replan.info
    for i in range(n):
        a = pc()
        step(i)
        times[i] = pc() - a
        planned[i] = info().last_planned == i
        qv[:], dqv[:] = step_ideal(cmd)
    us = 1e-3
    out = {"kernel": f"opvc_replan_row({cs.name})", "states": n, "n": int((~planned).sum()),
           "n_replan": int(planned.sum())}
    for key, sel in (("c", ~planned), ("replan", planned)):
        x = times[sel] * us
        out.update({f"{key}_median_us": float(np.median(x)) if x.size else None,
                    f"{key}_p99_us": float(np.percentile(x, 99)) if x.size else None,
                    f"{key}_max_us": float(x.max()) if x.size else None})
    return out


def _python_run_step_times(offline, method, params, n: int) -> tuple[np.ndarray, int]:
    """Per-call times (ns) of the Python reference step (backends.reference_step) along the
    method's own closed-loop cylinder run (for a method without compiled step, whose internal
    state cannot be set from a compiled state vector): the first ``n`` steps of the run, the plant
    step and the path-state integration (simulate's, eq. 7) outside the timed region; also the
    number of steps timed."""
    from opvc_runtime.simulation.backends import advance_path, reference_step
    from opvc_runtime.simulation.sensors import HoldLastValid
    from opvc_runtime.simulation.simulate import make_law, make_plant, make_reference

    plant = make_plant(offline)
    law = make_law(offline)
    gen = make_reference(offline, method, params, law=law, dt=CONTROL_DT)
    f0 = np.asarray(gen.path(0.0)[0], float).copy()
    plant.reset(f0)
    guard = HoldLastValid(plant.q, plant.dq, n=f0.size)
    fb = law.feedback(plant.q, plant.dq, f0, np.zeros(f0.size))
    s = sd = 0.0
    dt = CONTROL_DT
    out = np.empty(n)
    pc = time.perf_counter_ns
    k = 0
    for k in range(n):
        t0 = pc()
        sdd, tau, fb = reference_step(gen, law, guard, s, sd, plant.q, plant.dq, fb, t=k * dt)
        out[k] = pc() - t0
        plant.step(tau)
        s, sd, _ = advance_path(s, sd, sdd, dt)
        if s >= 1.0:
            k += 1
            break
    else:
        k = n
    return out[:k], k


#: the realistic plant the experiment section runs: law (37), Coulomb friction, armature, a
#: one-step delay, encoder noise (the paper's Table III conditions in simulation)
EXPERIMENT_SCENARIO = "cylinder_experiment"
#: a short bench (``n`` below this, e.g. the test suite's ``-n 200``) times the experiment runs
#: once and the Python engine on :data:`EXPERIMENT_SHORT_PYTHON_METHODS` only (its runs cost
#: 0.65 s to 2.4 s each, opvc_robust the most; adaptive's is the cheapest and reaches s = 1, so
#: its T is compared); the full bench: median of 3, the Python engine on all
EXPERIMENT_FULL_N = 20000
EXPERIMENT_SHORT_PYTHON_METHODS = ("adaptive",)


def bench_experiment(offline=None, repeats: int = 3, python_methods=tuple(STEP_BENCH_METHODS)) -> dict:
    """Whole runs of :data:`EXPERIMENT_SCENARIO` (the realistic plant: friction, armature, delay,
    encoder noise) per :data:`STEP_BENCH_METHODS` label, two engines side by side:

    * ``c``: the compiled step (``simulate(..., engine="c")``: ``SensorModel.measure``, the kernel
      through ctypes, ``RobotPlant.step``);
    * ``python``: the Python engine (``simulate(..., engine="python")``), for ``python_methods``
      only (else None).

    ``*_realtime_factor`` as in :func:`bench_step` (simulated time incl. the settle window / wall
    time of the whole call, on a plant built beforehand; compiled: the median of ``repeats``),
    ``c_loop_realtime_factor`` the closed loop alone (steps / the loop's wall time),
    ``c_over_python`` their ratio; ``c_T``/``python_T`` and the statuses as they came (the
    agreement is judged by the tests, under their tolerance contract)."""
    from opvc_codegen.scenario import method_params

    from opvc_runtime.simulation.simulate import build_offline, make_plant, simulate

    off = build_offline(EXPERIMENT_SCENARIO) if offline is None else offline
    out = {}
    for label, (method, over) in STEP_BENCH_METHODS.items():
        params = method_params(method, off.scenario.params(method), **over)
        plant = make_plant(off)
        rf, wall, simulated, r = _median_compiled_run(off, method, params, plant, repeats)
        e = {"c_realtime_factor": rf, "c_wall_s": wall,
             "c_loop_realtime_factor": r.extra["steps"] * CONTROL_DT / r.wall_time_s,
             "c_T": r.T, "c_status": str(r.status), "simulated_s": simulated,
             "python_realtime_factor": None, "python_wall_s": None, "python_T": None, "python_status": None,
             "c_over_python": None}
        if label in python_methods:
            t0 = time.perf_counter()
            rp = simulate(off, method, params, plant=plant, engine="python")
            wall_p = time.perf_counter() - t0
            e.update(python_realtime_factor=simulated / wall_p, python_wall_s=wall_p, python_T=rp.T,
                     python_status=str(rp.status), c_over_python=rf * wall_p / simulated)
        out[label] = e
    return {"scenario": off.scenario.name, "repeats": max(1, repeats), "methods": out}
