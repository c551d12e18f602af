"""``opvc bench``: :func:`bench_all` runs the QP bench (:mod:`opvc_runtime.app.bench_qp`), the step
and whole-run benches (:mod:`opvc_runtime.app.bench_step`) and the TOPP solvers'
(:mod:`opvc_runtime.backend.topp_solver`); :func:`format_bench` prints the report.
"""

from __future__ import annotations

import json

from opvc_codegen.defaults import OPVC_N

from opvc_runtime.app.bench_qp import bench_qp, make_instances, split_instance
from opvc_runtime.app.bench_step import (
    EXPERIMENT_FULL_N,
    EXPERIMENT_SCENARIO,
    EXPERIMENT_SHORT_PYTHON_METHODS,
    PYTHON_RUN_METHODS,
    SHORT_PYTHON_RUN_METHODS,
    REPLAN_BENCH_METHODS,
    STEP_BENCH_METHODS,
    bench_experiment,
    bench_step,
)

__all__ = [
    "EXPERIMENT_FULL_N", "EXPERIMENT_SCENARIO", "EXPERIMENT_SHORT_PYTHON_METHODS",
    "PYTHON_RUN_METHODS", "REPLAN_BENCH_METHODS", "SHORT_PYTHON_RUN_METHODS", "STEP_BENCH_METHODS",
    "bench_all",
    "bench_experiment", "bench_qp", "bench_step", "format_bench", "make_instances", "split_instance",
]


def bench_all(n: int = 20000, N: int = OPVC_N, topp: bool = True, step: bool = True) -> dict:
    """``{"qp": bench_qp(N, n), "topp": bench_topp(), "step": ..., "sim": ..., "experiment": ...}``
    (the TOPP part if its solver module is installed; an :class:`~opvc_codegen.errors.OpvcError`
    there is reported as ``{"error": message}``; ``step``/``sim`` from :func:`bench_step` on the
    cylinder, ``experiment`` from :func:`bench_experiment`; below :data:`EXPERIMENT_FULL_N` a short
    bench: every whole run and TOPP solve timed once, one Python-engine cylinder run,
    the experiment section short)."""
    from opvc_runtime.simulation.simulate import build_offline

    out = {"qp": bench_qp(N=N, n=n)}
    off = None
    # a short bench (n below EXPERIMENT_FULL_N: a smoke run, e.g. the test suite's -n 200) times every
    # whole run and TOPP solve once (one Python-engine cylinder run); the full one the median of 3
    full = n >= EXPERIMENT_FULL_N
    repeats = 3 if full else 1
    if step:  # the cylinder's offline result, also the TOPP bench's robot and joint path
        off = build_offline("cylinder")
        out.update(bench_step(off, n=n, n_python=min(3000, n), sim_repeats=repeats,
                              python_methods=PYTHON_RUN_METHODS if full else SHORT_PYTHON_RUN_METHODS))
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
            if "replan_median_us" in v:
                lines.append(f"  {label:10s} {v['c_median_us']:12.3f} {v['c_p99_us']:10.3f} {'-':>17s} {'-':>7s}  "
                             f"(closed loop; max {v['c_max_us']:.1f}; the {v['n_replan']} steps with a "
                             f"re-plan: median {_fmt(v['replan_median_us'])}, p99 {_fmt(v['replan_p99_us'])}, "
                             f"max {_fmt(v['replan_max_us'])} us)")
                continue
            lines.append(f"  {label:10s} {v['c_median_us']:12.3f} {v['c_p99_us']:10.3f} "
                         f"{v['python_median_us']:17.2f} {v['python_over_c_median']:6.0f}x")
    if sim:
        lines.append("Whole cylinder runs (simulated time / wall time, DART plant included)")
        for label, v in sim.items():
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
