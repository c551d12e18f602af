"""The TOPP solvers on the online side: the backends of :mod:`opvc_codegen.topp_solvers` under their
runtime names, and :func:`bench_topp`.

``GeneratedToppSolver(K=1000)`` is ``topp_solvers.ToppSolver(K, "generated")``: the C library generated
from the one TOPP formulation (:mod:`opvc_codegen.topp_codegen`), built and loaded by
:mod:`opvc_codegen.artifacts`. ``ReferenceToppSolver(K=1000, plugin="fatrop"|"ipopt")`` solves the
same NLP in-process. Both: ``result, status = solver.solve(grid)`` with ``grid`` a
``topp_grid.ToppGrid`` (or a mapping with its fields); ``status`` is ``"optimal"`` or ``"infeasible"``
(pre-check and residual check of :mod:`opvc_codegen.topp_feasibility`, :mod:`opvc_codegen.topp_grid`; ``result.worst`` names the culprit).
"""

from __future__ import annotations

import numpy as np

from opvc_codegen import topp as tp
from opvc_codegen import topp_grid, topp_nlp, topp_solvers
from opvc_codegen.artifacts import build, generated_dir  # noqa: F401
from opvc_codegen.errors import OpvcError
from opvc_codegen.topp_grid import DEFAULT_K


class GeneratedToppSolver(topp_solvers.ToppSolver):
    """The generated C TOPP solver (fatrop) for grids of K intervals, loaded with ctypes."""

    def __init__(self, K: int = DEFAULT_K, tol: float = topp_grid.VIOLATION_TOL, source_dir=None):
        super().__init__(K, "generated", tol=tol, source_dir=source_dir)


class ReferenceToppSolver(topp_solvers.ToppSolver):
    """The same NLP solved in-process with ``casadi.nlpsol`` (``plugin`` fatrop or ipopt)."""

    def __init__(self, K: int = DEFAULT_K, plugin: str = "fatrop", tol: float = topp_grid.VIOLATION_TOL):
        super().__init__(K, plugin, tol=tol)
        self.plugin = plugin


def build_topp_library(K: int = DEFAULT_K, source_dir=None):
    """(library path, compile seconds or 0 when cached) of the generated TOPP solver."""
    return build(topp_nlp.artifact_name(K), source_dir)


def solve_profile(robot, joint_path, K: int = DEFAULT_K, solver=None):
    """``topp.solve_topp`` with the generated backend (or ``solver``): a ``topp.ToppProfile``."""
    return tp.solve_topp(robot, joint_path, K, backend="generated" if solver is None else solver)


def toppra_solve(robot, joint_path, K: int = DEFAULT_K) -> tuple[float, float]:
    """(T, wall seconds) of toppra (seidel, collocation) with the same limits on K intervals
    (:func:`opvc_codegen.toppra_ref.toppra_T`; toppra is the optional ``test`` extra)."""
    from opvc_codegen.toppra_ref import toppra_T

    return toppra_T(robot, joint_path, K)


def cylinder_setup(K: int = DEFAULT_K, offline=None):
    """(robot, joint path, grid data) of the paper's cylinder scenario (nominal model). With
    ``offline``, an offline result of the built-in cylinder (``build_offline("cylinder")``), its
    nominal robot and joint path: the same model and IK, bit for bit, without solving the IK again."""
    if offline is not None:
        return offline.robot, offline.joint_path, topp_grid.make_grid(offline.robot, offline.joint_path, K)
    from opvc_codegen import ik, path
    from opvc_codegen.model import load_panda

    robot = load_panda("cylindrical")
    jp = ik.solve_ik(robot, path.builtin_path("cylinder"))
    return robot, jp, topp_grid.make_grid(robot, jp, K)


#: grid sizes of the scaling run (tridiag backend, cold solve per K)
SCALING_K = (250, 500, 1000, 2000, 4000, 8000)
#: solves per cold / warm median of the tridiag backend and toppra's solve-only time
FAST_REPEATS = 20
#: the warm re-solve: the remaining path from s = WARM_S0 after the torque model changes by
#: this relative amount (θ = WARM_THETA on every joint)
WARM_S0 = 0.5
WARM_THETA = 2e-3


def _median(xs) -> float:
    return float(np.median(np.asarray(xs, float)))


def _tridiag_times(grid, repeats: int) -> dict:
    """Cold solve-only (grid and coefficients set, workspace allocated), warm re-solve of the
    remaining path from s = WARM_S0 on a slightly changed torque model, both medians of
    ``repeats``; T and iterations of the cold solve."""
    from opvc_codegen import topp_fast as tf

    solver = tf.TridiagToppSolver(grid.K, grid.n)
    solver.set_grid(grid)
    cold = [solver.solve_from(0, 0.0) for _ in range(repeats)]
    i0 = solver.start_index(grid.s[0] + WARM_S0 * (grid.s[-1] - grid.s[0]))
    changed = tf.corrected_model(grid, theta=np.full(grid.n, WARM_THETA))
    warm = []
    for _ in range(repeats):
        solver.set_grid(grid)
        first = solver.solve_from(0, 0.0)
        solver.set_grid(grid, changed)
        warm.append(solver.solve_from(i0, float(np.sqrt(first.b[i0])), warm=True))
    c = cold[-1]
    return {"cold_s": _median([r.solve_time_s for r in cold]),
            "warm_s": _median([r.solve_time_s for r in warm]), "iterations": c.iterations,
            "warm_iterations": warm[-1].iterations, "T": c.T, "status": c.status,
            "warm_status": warm[-1].status}


def bench_topp(K: int = DEFAULT_K, repeats: int = 3, offline=None, fast_repeats: int | None = None,
               scaling_K=SCALING_K) -> dict:
    """Every TOPP backend on the cylinder at K, side by side, in one run: ``"backends"`` {name:
    cold_s (solve only: grid and coefficients given, solver made; median), warm_s (warm re-solve,
    None where the backend has none), end_to_end_s (grid building included), iterations, T}, for
    the generated fatrop C, the in-process fatrop (``reference``), the tridiag backend (medians
    of ``fast_repeats``, default :data:`FAST_REPEATS`) and toppra (solve-only: its two passes; end to end: with its constraint
    set-up); ``"scaling"``: the tridiag cold solve per K of ``scaling_K``. The flat keys
    (``generated_s``, ``T_reference``, ...) are the fatrop backends' best of ``repeats``, as
    before. ``offline``: as in :func:`cylinder_setup`."""
    import time

    fast_repeats = FAST_REPEATS if fast_repeats is None else int(fast_repeats)
    robot, jp, grid = cylinder_setup(K, offline)
    gen = topp_solvers.toppsolver(K, "generated")
    ref = topp_solvers.toppsolver(K, "fatrop")
    out: dict = {"K": K, "compile_s": gen.compile_time_s}
    backends: dict = {}
    for key, name, solver in (("generated", "generated", gen), ("reference", "fatrop", ref)):
        times = []
        for _ in range(repeats):
            res, status = solver.solve(grid)
            times.append(res.solve_time_s)
        t0 = time.perf_counter()
        tp.solve_topp(robot, jp, K, backend=solver)
        e2e = time.perf_counter() - t0
        out[f"{key}_s"] = min(times)
        out[f"T_{key}"] = res.T
        out[f"status_{key}"] = status
        backends[name] = {"cold_s": _median(times), "warm_s": None, "end_to_end_s": e2e,
                          "iterations": res.iterations or None, "T": res.T}
    fast = _tridiag_times(grid, fast_repeats)
    t0 = time.perf_counter()
    tp.solve_topp(robot, jp, K, backend="tridiag")
    backends["tridiag"] = {"cold_s": fast["cold_s"], "warm_s": fast["warm_s"],
                           "end_to_end_s": time.perf_counter() - t0,
                           "iterations": fast["iterations"], "T": fast["T"],
                           "warm_iterations": fast["warm_iterations"], "status": fast["status"]}
    try:
        from opvc_codegen.toppra_ref import toppra_times

        tt = [toppra_solve(robot, jp, K) for _ in range(repeats)]
        out["toppra_s"] = min(t[1] for t in tt)
        out["T_toppra"] = tt[-1][0]
        ra = toppra_times(robot, jp, K, repeats=fast_repeats)
        backends["toppra"] = {"cold_s": ra["solve_s"], "warm_s": None,
                              "end_to_end_s": ra["setup_s"] + ra["solve_s"], "iterations": None,
                              "T": ra["T"]}
    except OpvcError:  # toppra not installed (optional test extra) or failed
        out["toppra_s"] = float("nan")
        out["T_toppra"] = float("nan")
    out["rel_gen_vs_ref"] = abs(out["T_generated"] - out["T_reference"]) / out["T_reference"]
    out["rel_gen_vs_toppra"] = abs(out["T_generated"] - out["T_toppra"]) / out["T_toppra"]
    out["rel_tridiag_vs_ref"] = abs(fast["T"] - out["T_reference"]) / out["T_reference"]
    if "toppra" in backends:
        out["toppra_over_tridiag_cold"] = backends["toppra"]["cold_s"] / fast["cold_s"]
    out["backends"] = backends
    scaling = []
    for k in scaling_K:
        g = grid if k == K else topp_grid.make_grid(robot, jp, k)
        f = _tridiag_times(g, fast_repeats) if k != K else fast
        scaling.append({"K": int(k), "backend": "tridiag", "cold_s": f["cold_s"],
                        "iterations": f["iterations"], "per_interval_s": f["cold_s"] / k,
                        "T": f["T"]})
    per = [r["per_interval_s"] for r in scaling]
    out["scaling"] = scaling
    if per:
        out["scaling_per_interval_max_over_min"] = max(per) / min(per)
    return out
