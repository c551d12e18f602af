"""``opvc bench``: the generated OPVC QP solver timed in C, through ctypes, and against the reference
(:func:`bench_qp`); the compiled 1 kHz step and whole closed-loop runs
(:mod:`opvc_runtime.app.bench_loop`); the TOPP solvers (:mod:`opvc_runtime.backend.topp_solver`);
all of them (:func:`bench_all`) and the report (:func:`format_bench`).

QP:

One run, one set of instances (deterministic seed) for all three:

* **C**: a small benchmark program (:data:`_BENCH_C`) compiled with the library's flags and linked
  against the generated solver's library (the one the controller loads); it reads the instances from
  a binary file, calls ``opvc_qp_N<N>_solve`` on each (cycling), timing every call with
  ``clock_gettime(CLOCK_MONOTONIC)``, and prints JSON.
* **Python**: ``OpvcSolver.solve`` per call (``time.perf_counter_ns``).
* **Reference**: ``ReferenceOpvcSolver.solve`` (CasADi + HiGHS) on a subset.

The instance mix resembles the controller's: torque limits of Table I, w in {50, 1500}, about 10 %
infeasible.  Times include the timer overhead (about 20-30 ns, reported as ``c_timer_overhead_us``).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from opvc_codegen.errors import CodegenError
from opvc_codegen.qp import N_JOINTS, ReferenceOpvcSolver

from opvc_codegen.artifacts import CFLAGS, build, describe, find_compiler, sources
from opvc_runtime.backend.qp_solver import OpvcSolver

#: timer and sort of both C benchmark programs
BENCH_C_COMMON = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}
static int cmp(const void* a, const void* b) {
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}
"""

_BENCH_C = BENCH_C_COMMON + r"""
#include "@NAME@.h"

int main(int argc, char** argv) {
  const int N = @N@, NJ = @NJ@, S = 2 * N * NJ + N + 1 + 2 * NJ;
  long m = atol(argv[2]), n = atol(argv[3]), i, n_inf = 0;
  double *buf = malloc(sizeof(double) * S * m), *t = malloc(sizeof(double) * n), *ti = malloc(sizeof(double) * n);
  double *tf = malloc(sizeof(double) * n), x, sum = 0, checksum = 0, t0, t1, ovh;
  long nf = 0, ni = 0;
  FILE* f = fopen(argv[1], "rb");
  if (!f || fread(buf, sizeof(double) * S, m, f) != (size_t)m) return 2;
  fclose(f);
  for (i = 0; i < 2000; ++i) {  /* warm up */
    const double* p = buf + S * (i % m);
    @NAME@_solve(p, p + N * NJ, p + 2 * N * NJ, p[2 * N * NJ + N], p + 2 * N * NJ + N + 1,
                 p + 2 * N * NJ + N + 1 + NJ, &x);
  }
  for (i = 0; i < n; ++i) {
    const double* p = buf + S * (i % m);
    int st;
    t0 = now_ns();
    st = @NAME@_solve(p, p + N * NJ, p + 2 * N * NJ, p[2 * N * NJ + N], p + 2 * N * NJ + N + 1,
                      p + 2 * N * NJ + N + 1 + NJ, &x);
    t1 = now_ns();
    t[i] = t1 - t0;
    if (st == 1) { ti[ni++] = t[i]; ++n_inf; } else { tf[nf++] = t[i]; }
    checksum += x;
    sum += t[i];
  }
  t0 = now_ns();
  for (i = 0; i < 100000; ++i) now_ns();
  ovh = (now_ns() - t0) / 100000.0;
  qsort(t, n, sizeof(double), cmp);
  qsort(tf, nf, sizeof(double), cmp);
  qsort(ti, ni, sizeof(double), cmp);
  printf("{\"n\": %ld, \"n_infeasible\": %ld, \"median_ns\": %.1f, \"p99_ns\": %.1f, \"mean_ns\": %.1f, "
         "\"max_ns\": %.1f, \"feasible_median_ns\": %.1f, \"infeasible_median_ns\": %.1f, "
         "\"timer_overhead_ns\": %.1f, \"checksum\": %.17g}\n",
         n, n_inf, t[n / 2], t[(long)(0.99 * (n - 1))], sum / n, t[n - 1], nf ? tf[nf / 2] : -1.0,
         ni ? ti[ni / 2] : -1.0, ovh, checksum);
  return 0;
}
"""


def make_instances(N: int, m: int, seed: int = 20260) -> np.ndarray:
    """(m, S) rows: a (7N), c (7N), w (N), x_prev, tau_min (7), tau_max (7), row-major."""
    rng = np.random.default_rng(seed)
    lim = np.array([54.0, 54, 54, 54, 12, 12, 12])
    a = rng.uniform(-1, 1, (m, N, N_JOINTS)) * lim * 0.9
    c = rng.uniform(-1, 1, (m, N, N_JOINTS)) * lim * 0.5
    infeasible = rng.random(m) < 0.1
    c[infeasible, 0, :] += 1.6 * lim  # pushes the first point's rows beyond the limits
    w = np.where(rng.random((m, N)) < 0.3, 1500.0, 50.0)
    x_prev = rng.uniform(0, 1, (m, 1))
    return np.hstack([a.reshape(m, -1), c.reshape(m, -1), w, x_prev, np.tile(-lim, (m, 1)), np.tile(lim, (m, 1))])


def _split(row: np.ndarray, N: int):
    k = N * N_JOINTS
    a = row[:k].reshape(N, N_JOINTS)
    c = row[k:2 * k].reshape(N, N_JOINTS)
    w = row[2 * k:2 * k + N]
    xp = float(row[2 * k + N])
    tmin = row[2 * k + N + 1:2 * k + N + 1 + N_JOINTS]
    tmax = row[2 * k + N + 1 + N_JOINTS:]
    return a, c, w, xp, tmin, tmax


def _c_bench(N: int, inst: np.ndarray, n: int) -> dict:
    """The C timings: :data:`_BENCH_C` linked against the QP library the controller loads
    (``artifacts.build``: the build cache's, compiled once by ``opvc build``), so only the small
    benchmark program is compiled here, not the generated solver again."""
    name = f"opvc_qp_N{N}"
    art = describe(name)
    lib, _ = build(name)
    cc = find_compiler()
    with tempfile.TemporaryDirectory(prefix="opvc-bench-") as td:
        header = f"{name}.h"
        Path(td, header).write_bytes(sources(art)[header])  # checked against the manifest
        src = _BENCH_C.replace("@NAME@", name).replace("@N@", str(N)).replace("@NJ@", str(N_JOINTS))
        Path(td, "bench.c").write_text(src)
        exe = Path(td, "bench")
        flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC")]
        cmd = [cc, *flags, "-I", td, "-o", str(exe), str(Path(td, "bench.c")), str(lib),
               f"-Wl,-rpath,{lib.parent}", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CodegenError(f"compiling the C benchmark failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
        data_file = Path(td, "inst.bin")
        np.ascontiguousarray(inst, dtype=np.float64).tofile(data_file)
        out = subprocess.run([str(exe), str(data_file), str(len(inst)), str(n)], capture_output=True, text=True,
                             env={**os.environ})
        if out.returncode != 0:
            raise CodegenError(f"C benchmark failed (exit {out.returncode}): {out.stderr[-2000:]}")
        return json.loads(out.stdout)


def bench_qp(N: int = 5, n: int = 20000, n_reference: int | None = None, seed: int = 20260) -> dict:
    """Median/p99 solve times in microseconds: C, Python (ctypes) per call, reference; and ratios."""
    m = 1000
    inst = make_instances(N, m, seed)
    c = _c_bench(N, inst, n)

    solver = OpvcSolver(N)
    rows = [_split(r, N) for r in inst]
    for r in rows[:200]:
        solver.solve(*r)
    tp = np.empty(n)
    pc = time.perf_counter_ns
    for i in range(n):
        r = rows[i % m]
        t0 = pc()
        solver.solve(*r)
        tp[i] = pc() - t0

    ref = ReferenceOpvcSolver(N)
    n_ref = n_reference if n_reference is not None else min(n, 1000)
    tr = np.empty(n_ref)
    for r in rows[:5]:
        ref.solve(*r)
    for i in range(n_ref):
        r = rows[i % m]
        t0 = pc()
        ref.solve(*r)
        tr[i] = pc() - t0

    us = 1e-3
    res = {
        "N": N,
        "n": n,
        "n_reference": n_ref,
        "infeasible_fraction": c["n_infeasible"] / c["n"],
        "c_median_us": c["median_ns"] * us,
        "c_p99_us": c["p99_ns"] * us,
        "c_max_us": c["max_ns"] * us,
        "c_feasible_median_us": c["feasible_median_ns"] * us,
        "c_infeasible_median_us": c["infeasible_median_ns"] * us,
        "c_timer_overhead_us": c["timer_overhead_ns"] * us,
        "c_checksum": c["checksum"],  # the sum of x over the n timed solves, in call order
        "python_call_median_us": float(np.median(tp)) * us,
        "python_call_p99_us": float(np.percentile(tp, 99)) * us,
        "reference_median_us": float(np.median(tr)) * us,
        "reference_p99_us": float(np.percentile(tr, 99)) * us,
    }
    res["python_over_c_median"] = res["python_call_median_us"] / res["c_median_us"]
    res["reference_over_c_median"] = res["reference_median_us"] / res["c_median_us"]
    res["reference_over_python_median"] = res["reference_median_us"] / res["python_call_median_us"]
    res["reference_over_c_p99"] = res["reference_p99_us"] / res["c_p99_us"]
    return res


def bench_all(n: int = 20000, N: int = 5, topp: bool = True, step: bool = True) -> dict:
    """``{"qp": bench_qp(N, n), "topp": bench_topp(), "step": ..., "sim": ..., "experiment": ...}``
    (the TOPP part if its solver module is installed; an :class:`~opvc_codegen.errors.OpvcError`
    there is reported as ``{"error": message}``; ``step``/``sim`` from :func:`bench_step` on the
    cylinder, ``experiment`` from :func:`bench_experiment`; below :data:`EXPERIMENT_FULL_N` a short
    bench: every whole run and TOPP solve timed once, the experiment section short)."""
    from opvc_runtime.app.bench_loop import (EXPERIMENT_FULL_N, EXPERIMENT_SHORT_PYTHON_METHODS,
                                             STEP_BENCH_METHODS, bench_experiment, bench_step)
    from opvc_runtime.simulation.simulate import build_offline

    out = {"qp": bench_qp(N=N, n=n)}
    off = None
    # a short bench (n below EXPERIMENT_FULL_N: a smoke run, e.g. the test suite's -n 200) times every
    # whole run and TOPP solve once; the full one takes the median of 3
    full = n >= EXPERIMENT_FULL_N
    repeats = 3 if full else 1
    if step:  # the cylinder's offline result, also the TOPP bench's robot and joint path
        off = build_offline("cylinder")
        out.update(bench_step(off, n=n, n_python=min(3000, n), sim_repeats=repeats))
        out["experiment"] = bench_experiment(repeats=repeats, python_methods=(
            tuple(STEP_BENCH_METHODS) if full else EXPERIMENT_SHORT_PYTHON_METHODS))
    if topp:
        try:
            from opvc_runtime.backend.topp_solver import bench_topp
        except ImportError:
            bench_topp = None
        if bench_topp is not None:
            from opvc_codegen.errors import OpvcError

            try:
                out["topp"] = bench_topp(repeats=repeats, offline=off,
                                         fast_repeats=None if full else 3)
            except OpvcError as exc:
                out["topp"] = {"error": str(exc)}
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_bench(result: dict) -> str:
    """Human-readable report of :func:`bench_all` (or of a single :func:`bench_qp` dict)."""
    qp = result.get("qp", result if "c_median_us" in result else None)
    lines = []
    if qp is not None:
        lines.append(f"OPVC QP (N = {qp['N']}, {qp['n']} solves, {qp['infeasible_fraction']:.1%} infeasible; "
                     f"reference on {qp['n_reference']})")
        lines.append(f"  {'':28s} {'median us':>12s} {'p99 us':>12s}")
        for label, key in (("generated C", "c"), ("Python call (ctypes)", "python_call"),
                           ("reference (CasADi+HiGHS)", "reference")):
            lines.append(f"  {label:28s} {qp[key + '_median_us']:12.3f} {qp[key + '_p99_us']:12.3f}")
        lines.append(f"  C feasible / infeasible median: {qp['c_feasible_median_us']:.3f} / "
                     f"{qp['c_infeasible_median_us']:.3f} us (timer overhead {qp['c_timer_overhead_us']:.3f} us)")
        lines.append(f"  reference / C: {qp['reference_over_c_median']:.0f}x (median), "
                     f"{qp['reference_over_c_p99']:.0f}x (p99); Python call / C: {qp['python_over_c_median']:.1f}x")
    st, sim = result.get("step"), result.get("sim")
    if st:
        lines.append("Compiled 1 kHz step (cylinder states; C per call vs the Python reference)")
        lines.append(f"  {'':10s} {'C median us':>12s} {'C p99 us':>10s} {'Python median us':>17s} {'ratio':>7s}")
        for label, v in st.items():
            if v["c_median_us"] is None:
                lines.append(f"  {label:10s} {'-':>12s} {'-':>10s} {v['python_median_us']:17.2f} "
                             f"{'-':>7s}  ({v['compiled']})")
                continue
            lines.append(f"  {label:10s} {v['c_median_us']:12.3f} {v['c_p99_us']:10.3f} "
                         f"{v['python_median_us']:17.2f} {v['python_over_c_median']:6.0f}x")
    if sim:
        lines.append("Whole cylinder runs (simulated time / wall time, DART plant included)")
        for label, v in sim.items():
            if "python_realtime_factor" not in v:
                lines.append(f"  {label:10s} engine {v['engine']} {v['realtime_factor']:6.1f}x real time "
                             f"({v['simulated_s']:.2f} s in {v['wall_s']:.3f} s; {v['engine_note']})")
                continue
            py = "-" if v["python_realtime_factor"] is None else f"{v['python_realtime_factor']:5.1f}x"
            lines.append(f"  {label:10s} engine c {v['realtime_factor']:6.1f}x real time "
                         f"({v['simulated_s']:.2f} s in {v['wall_s']:.3f} s), python {py}")
            b = v.get("per_step")
            if b:
                lines.append(f"  {'':10s} per step {b['loop_us']:.2f} us: DART {b['dart_us']:.2f}, "
                             f"step call {b['step_call_us']:.2f}, loop overhead {b['loop_overhead_us']:.2f}")
    ex = result.get("experiment")
    if ex:
        lines.append(f"Whole {ex['scenario']} runs (friction, armature, delay, encoder noise; simulated / wall "
                     f"time, median of {ex['repeats']})")
        lines.append(f"  {'':12s} {'compiled':>9s} {'loop only':>10s} {'Python engine':>14s} {'ratio':>7s}  "
                     "status (compiled, Python)")
        for label, v in ex["methods"].items():
            py = "-" if v["python_realtime_factor"] is None else f"{v['python_realtime_factor']:13.1f}x"
            ratio = "-" if v["c_over_python"] is None else f"{v['c_over_python']:6.1f}x"
            lines.append(f"  {label:12s} {v['c_realtime_factor']:8.1f}x {v['c_loop_realtime_factor']:9.1f}x "
                         f"{py:>14s} {ratio:>7s}  {v['c_status']}, {_fmt(v['python_status'])}")
    topp = result.get("topp")
    if topp is not None:
        lines.append("TOPP")
        for k, v in topp.items():
            if not isinstance(v, (dict, list)):
                lines.append(f"  {k:28s} {_fmt(v)}")
        be = topp.get("backends")
        if be:
            lines.append(f"  cylinder, K = {topp['K']}: {'cold ms':>10s} {'warm ms':>10s} "
                         f"{'end-to-end ms':>14s} {'iterations':>11s} {'T':>14s}")

            def ms(x):
                return "-" if x is None else f"{1e3 * x:.3f}"

            for name, v in be.items():
                it = "-" if v.get("iterations") is None else str(v["iterations"])
                lines.append(f"  {name:20s} {ms(v['cold_s']):>10s} {ms(v['warm_s']):>10s} "
                             f"{ms(v['end_to_end_s']):>14s} {it:>11s} {v['T']:14.9f}")
        sc = topp.get("scaling")
        if sc:
            lines.append(f"  scaling (cold solve): {'K':>6s} {'ms':>10s} {'us per interval':>16s} "
                         f"{'iterations':>11s}")
            for r in sc:
                lines.append(f"  {r['backend']:20s} {r['K']:6d} {1e3 * r['cold_s']:10.3f} "
                             f"{1e6 * r['cold_s'] / r['K']:16.3f} {r['iterations']:11d}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    r = bench_qp()
    print(json.dumps(r, indent=2))
    print(format_bench(r))
