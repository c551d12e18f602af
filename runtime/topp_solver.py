"""The TOPP solvers on the online side: the backends of :mod:`opvc_codegen.topp` under their
runtime names, and :func:`bench_topp`.

``GeneratedToppSolver(K=1000)`` is ``topp.ToppSolver(K, "generated")``: the C library generated
from the one TOPP formulation (:mod:`opvc_codegen.topp_codegen`), built and loaded by
:mod:`opvc_codegen.artifacts`. ``ReferenceToppSolver(K=1000, plugin="fatrop"|"ipopt")`` solves the
same NLP in-process. Both: ``result, status = solver.solve(grid)`` with ``grid`` a
``topp.ToppGrid`` (or a mapping with its fields); ``status`` is ``"optimal"`` or ``"infeasible"``
(pre-check and residual check of :mod:`opvc_codegen.topp`; ``result.worst`` names the culprit).
"""

from __future__ import annotations

from opvc_codegen import topp as tp
from opvc_codegen.artifacts import build, generated_dir  # noqa: F401
from opvc_codegen.errors import OpvcError
from opvc_codegen.topp import DEFAULT_K, ToppSolveResult  # noqa: F401


class GeneratedToppSolver(tp.ToppSolver):
    """The generated C TOPP solver (fatrop) for grids of K intervals, loaded with ctypes."""

    def __init__(self, K: int = DEFAULT_K, tol: float = tp.VIOLATION_TOL, source_dir=None):
        super().__init__(K, "generated", tol=tol, source_dir=source_dir)


class ReferenceToppSolver(tp.ToppSolver):
    """The same NLP solved in-process with ``casadi.nlpsol`` (``plugin`` fatrop or ipopt)."""

    def __init__(self, K: int = DEFAULT_K, plugin: str = "fatrop", tol: float = tp.VIOLATION_TOL):
        super().__init__(K, plugin, tol=tol)
        self.plugin = plugin


def build_topp_library(K: int = DEFAULT_K, source_dir=None):
    """(library path, compile seconds or 0 when cached) of the generated TOPP solver."""
    return build(tp.artifact_name(K), source_dir)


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
        return offline.robot, offline.joint_path, tp.make_grid(offline.robot, offline.joint_path, K)
    from opvc_codegen import ik, path
    from opvc_codegen.model import load_panda

    robot = load_panda("cylindrical")
    jp = ik.solve_ik(robot, path.builtin_path("cylinder"))
    return robot, jp, tp.make_grid(robot, jp, K)


def bench_topp(K: int = DEFAULT_K, repeats: int = 3, offline=None) -> dict[str, float]:
    """Generated C vs in-process CasADi (fatrop) vs toppra on the cylinder at K, in one run (best
    of ``repeats`` solve times; toppra's time includes its constraint setup per solve). The
    solvers are the process's cached ones (``topp.toppsolver``: one nlpsol, one loaded library);
    ``offline``: as in :func:`cylinder_setup`."""
    robot, jp, grid = cylinder_setup(K, offline)
    gen = tp.toppsolver(K, "generated")
    ref = tp.toppsolver(K, "fatrop")
    out: dict[str, float] = {"K": K, "compile_s": gen.compile_time_s}
    for key, solver in (("generated", gen), ("reference", ref)):
        times = []
        for _ in range(repeats):
            res, status = solver.solve(grid)
            times.append(res.solve_time_s)
        out[f"{key}_s"] = min(times)
        out[f"T_{key}"] = res.T
        out[f"status_{key}"] = status
    try:
        tt = [toppra_solve(robot, jp, K) for _ in range(repeats)]
        out["toppra_s"] = min(t[1] for t in tt)
        out["T_toppra"] = tt[-1][0]
    except OpvcError:  # toppra not installed (optional test extra) or failed
        out["toppra_s"] = float("nan")
        out["T_toppra"] = float("nan")
    out["rel_gen_vs_ref"] = abs(out["T_generated"] - out["T_reference"]) / out["T_reference"]
    out["rel_gen_vs_toppra"] = abs(out["T_generated"] - out["T_toppra"]) / out["T_toppra"]
    return out
