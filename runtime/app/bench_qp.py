"""``opvc bench``'s QP part: the generated OPVC QP solver timed in C, through ctypes, and against the
reference (:func:`bench_qp`).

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

from opvc_codegen.artifacts import CFLAGS, build, describe, find_compiler, sources
from opvc_codegen.errors import CodegenError
from opvc_codegen.defaults import N_JOINTS, OPVC_N
from opvc_codegen.qp import ReferenceOpvcSolver
from opvc_runtime.backend.qp_solver import OpvcSolver

#: timer and sort of the C benchmark programs (this one and :mod:`opvc_runtime.app.bench_step`'s)
BENCH_C_TIMER = r"""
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

_BENCH_C = BENCH_C_TIMER + r"""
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


def split_instance(row: np.ndarray, N: int):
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


def bench_qp(N: int = OPVC_N, n: int = 20000, n_reference: int | None = None, seed: int = 20260) -> dict:
    """Median/p99 solve times in microseconds: C, Python (ctypes) per call, reference; and ratios."""
    m = 1000
    inst = make_instances(N, m, seed)
    c = _c_bench(N, inst, n)

    solver = OpvcSolver(N)
    rows = [split_instance(r, N) for r in inst]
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
