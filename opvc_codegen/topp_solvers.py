"""The backends of the TOPP NLP (:mod:`opvc_codegen.topp_nlp`): ``"ipopt"`` and ``"fatrop"``
in-process (``casadi.nlpsol``) and ``"generated"`` (its C library, :mod:`opvc_codegen.topp_codegen`,
built and loaded by :mod:`opvc_codegen.artifacts`) in :class:`ToppSolver`; ``"tridiag"``
(:class:`opvc_codegen.topp_fast.TridiagToppSolver`) through the same ``solve(grid)`` interface
(:func:`toppsolver`). All share one initial guess, one feasibility pre-check
(:mod:`opvc_codegen.topp_feasibility`) and one residual check (:func:`opvc_codegen.topp_grid.residuals`).
"""

from __future__ import annotations

import ctypes
import time
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from .defaults import TOPP_BACKEND
from .errors import InputShapeError, ScenarioError
from .topp_fast import TridiagToppSolver
from .topp_feasibility import initial_guess, pointwise_infeasibility
from .topp_grid import DEFAULT_K, N_JOINTS, VIOLATION_TOL, ToppGrid, ToppSolveResult, check_K, residuals, traversal_time
from .topp_nlp import artifact_name, pack_parameters, topp_layout, topp_nlp

#: "tridiag": :mod:`opvc_codegen.topp_fast` (generated C, tridiagonal interior point on b)
BACKENDS = ("ipopt", "fatrop", "generated", "tridiag")
NLP_BACKENDS = ("ipopt", "fatrop", "generated")


IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-10,
    "ipopt.constr_viol_tol": 1e-9,
    "ipopt.max_iter": 500,
    "ipopt.mu_strategy": "monotone",  # adaptive costs ~1.5x more here (extra solves per iteration)
    "ipopt.linear_solver": "mumps",
    # keep the interior b_k strictly positive (fraction-to-boundary rule): √b_k in the objective
    # is then always evaluated at b_k > 0; IPOPT's default relaxes bounds by 1e-8.
    "ipopt.bound_relax_factor": 0.0,
}
FATROP_OPTIONS: dict[str, Any] = {"print_level": 0, "tol": 1e-10, "max_iter": 200}


def solver_options(K: int, plugin: str = "fatrop", n: int = N_JOINTS) -> dict[str, Any]:
    if plugin == "fatrop":
        return {"structure_detection": "manual", **topp_layout(K, n).structure,
                "fatrop": dict(FATROP_OPTIONS), "print_time": False}
    if plugin == "ipopt":
        return dict(IPOPT_OPTIONS)
    raise ScenarioError(f"TOPP solver plugin must be 'fatrop' or 'ipopt', got {plugin!r}")


_BLAS_SET: set[str] = set()


def single_thread_casadi_blas() -> bool:
    """Run CasADi's bundled OpenBLAS (MUMPS's BLAS under IPOPT) on one thread.

    MUMPS factors the TOPP's KKT system in small dense fronts (the stage-wise band structure):
    OpenBLAS's worker threads only spin on them. One thread takes ~half the CPU of the default
    (one per core) and is no slower, with bit-identical iterates (the threads split blocks, not
    sums). The copy set is the one loaded in this process (``/proc/self/maps``: the wheel ships
    several files of it, each its own library instance), so call it after the IPOPT plugin is
    loaded; numpy's OpenBLAS is another library and is left alone, as is a platform without
    /proc. True if a loaded copy is now on one thread.
    """
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split(None, 5)[5].strip() for line in fh
                     if "libcasadi-tp-openblas" in line and len(line.split(None, 5)) == 6}
    except OSError:
        return False
    for lib in sorted(paths - _BLAS_SET):
        try:
            ctypes.CDLL(lib).openblas_set_num_threads(1)  # the loaded instance (same file)
        except (OSError, AttributeError):  # not loadable / another BLAS: keep its default
            continue
        _BLAS_SET.add(lib)
    return bool(paths & _BLAS_SET)


@lru_cache(maxsize=4)
def nlpsol_name(K: int) -> str:
    """Name of the NLP's nlpsol: the CasADi function the generated library exports."""
    return f"opvc_topp_solver_K{int(K)}"


def make_nlpsol(K: int = DEFAULT_K, plugin: str = "fatrop", n: int = N_JOINTS) -> ca.Function:
    """The CasADi nlpsol of the NLP (the in-process backends and the code generator)."""
    return ca.nlpsol(nlpsol_name(K), plugin, topp_nlp(K, n).as_dict(),
                     solver_options(K, plugin, n))


class ToppSolver:
    """The NLP on K intervals with one backend: ``"ipopt"``/``"fatrop"`` (in-process nlpsol) or
    ``"generated"`` (the generated C library, built and loaded by :mod:`opvc_codegen.artifacts`).

    ``result, status = solver.solve(grid)``; ``status`` is ``"optimal"`` or ``"infeasible"`` by the
    pre-check and the residual check (generated fatrop code returns 0 even when infeasible).
    """

    def __init__(self, K: int, backend: str, tol: float = VIOLATION_TOL,
                 source_dir=None, options: dict | None = None, n: int = N_JOINTS):
        if backend not in NLP_BACKENDS:
            raise ScenarioError(f"TOPP NLP backend must be one of {', '.join(NLP_BACKENDS)}, got "
                                f"{backend!r} (the tridiag backend: opvc_codegen.topp_fast)")
        self.K = check_K(K)
        self.backend = backend
        self.tol = tol
        self.layout = topp_layout(self.K, n)
        self.compile_time_s = 0.0
        self.library_path = None
        if backend == "generated":
            self.label = "generated C (fatrop)"
            self._load(source_dir)
        else:
            self.label = f"casadi {backend}"
            self._nlpsol = (make_nlpsol(self.K, backend, n) if not options else
                            ca.nlpsol(nlpsol_name(self.K), backend, topp_nlp(self.K, n).as_dict(),
                                      {**solver_options(self.K, backend, n), **options}))
            single_thread_casadi_blas()  # after the plugin (and its BLAS) is loaded

    def _load(self, source_dir) -> None:
        """The library's nlpsol through the one CasADi binding, with a fresh solver memory per
        call (as the library's own ``_solve`` entry point for C users does)."""
        from . import artifacts

        loaded = artifacts.load(artifact_name(self.K), source_dir)
        self.library_path, self.compile_time_s = loaded.path, loaded.compile_time_s
        f = loaded.function(nlpsol_name(self.K), per_call_memory=True)
        lay = self.layout
        # (x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0): a library of another K or joint count fails
        f.check_inputs((lay.nz, lay.n_p, lay.nz, lay.nz, lay.ng, lay.ng, lay.nz, lay.ng))
        x0, p, lbx, ubx, lbg, ubg, _, _ = f.inputs
        lbx[:], ubx[:], lbg[:], ubg[:] = lay.lbx, lay.ubx, lay.lbg, lay.ubg  # constants of the NLP
        self._nlp_c, self._x0, self._p = f, x0, p

    def _run(self, p: np.ndarray, z0: np.ndarray) -> tuple[np.ndarray, str, int, float]:
        """(z, solver status, iterations, seconds) of one backend call."""
        lay = self.layout
        if self.backend == "generated":
            self._p[:], self._x0[:] = p, z0
            t0 = time.perf_counter()
            flag = self._nlp_c()
            dt = time.perf_counter() - t0
            return self._nlp_c.outputs[0].copy(), str(flag), 0, dt
        t0 = time.perf_counter()
        sol = self._nlpsol(x0=z0, p=p, lbx=lay.lbx, ubx=lay.ubx, lbg=lay.lbg, ubg=lay.ubg)
        dt = time.perf_counter() - t0
        st = self._nlpsol.stats()
        return (np.asarray(sol["x"]).ravel(), str(st.get("return_status", "")),
                int(st.get("iter_count", 0)), dt)

    def solve(self, grid, z0: np.ndarray | None = None,
              precheck: bool = True) -> tuple[ToppSolveResult, str]:
        g = ToppGrid.of(grid)
        if g.K != self.K:
            raise InputShapeError(f"grid_data has K={g.K} intervals but this solver was built for "
                                  f"K={self.K}; use a solver with K={g.K} or a grid of {self.K} intervals")
        if g.n != self.layout.n:
            raise InputShapeError(f"grid_data has {g.n} joints, the solver {self.layout.n}")
        if precheck:
            worst = pointwise_infeasibility(g)
            if worst is not None:
                return ToppSolveResult(s=g.s.copy(), b=np.zeros(g.K + 1), a=np.zeros(g.K),
                                       T=float("inf"), solve_time_s=0.0, max_violation=float("inf"),
                                       status="infeasible", worst=worst, solver=self.label,
                                       solver_status="not run: pointwise infeasible"), "infeasible"
        p = pack_parameters(g)
        z0 = self.layout.pack(initial_guess(g)) if z0 is None else np.asarray(z0, float)
        if z0.shape != (self.layout.nz,):
            raise InputShapeError(f"z0 must have shape ({self.layout.nz},), got {z0.shape}")
        z, solver_status, iters, dt = self._run(p, z0)
        return self.finish(g, z, dt, solver_status, iters)

    def finish(self, grid, z, dt: float = 0.0, solver_status: str = "",
               iterations: int = 0) -> tuple[ToppSolveResult, str]:
        """The residual check of a decision vector z → (result, status)."""
        b = self.layout.unpack(z)
        res = residuals(grid, b)
        ok = bool(np.all(np.isfinite(z))) and res["max_violation"] <= self.tol
        status = "optimal" if ok else "infeasible"
        bb = np.maximum(b, 0.0) if ok else b
        a = np.diff(bb) / (2 * grid.ds)
        T = traversal_time(grid.s, bb) if np.all(np.isfinite(bb)) else float("nan")
        return ToppSolveResult(s=grid.s.copy(), b=bb, a=a, T=T, solve_time_s=dt,
                               max_violation=res["max_violation"], status=status, worst=res["worst"],
                               solver=self.label, solver_status=solver_status, iterations=iterations,
                               z=np.asarray(z, float)), status


@lru_cache(maxsize=8)
def toppsolver(K: int = DEFAULT_K, backend: str = TOPP_BACKEND, n: int = N_JOINTS):
    """A cached solver of ``backend`` (one nlpsol / one loaded library / one workspace per (K,
    backend, n joints)): a :class:`ToppSolver`, or for ``"tridiag"`` a
    :class:`opvc_codegen.topp_fast.TridiagToppSolver` (the same ``solve(grid)`` interface)."""
    if backend == "tridiag":
        return TridiagToppSolver(K, n)
    if backend not in BACKENDS:
        raise ScenarioError(f"TOPP backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    return ToppSolver(K, backend, n=n)
