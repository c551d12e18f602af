"""Generated and in-process solvers of the convex TOPP (23)-(27), same call shape.

``GeneratedToppSolver(K=1000)`` builds ``generated/opvc_topp_K<K>.c`` (CasADi-generated fatrop
``nlpsol`` + wrapper, :mod:`opvc_codegen.topp_codegen`) with the system C compiler into a cache
keyed by the source hash, linking the casadi wheel's ``libfatrop``/``libblasfeo`` with an rpath,
and calls it through ctypes. ``ReferenceToppSolver(K=1000)`` solves the same symbolic problem
in-process with ``casadi.nlpsol`` (fatrop by default, ``plugin="ipopt"`` as a cross-check).

Both: ``result, status = solver.solve(grid_data)`` with ``grid_data`` a ``topp.ToppGrid`` (or
:class:`opvc_codegen.topp_codegen.ToppGridData`, or a mapping with the same fields) on K
intervals; ``status`` is ``"optimal"`` or ``"infeasible"``. The status comes from the constraint
residual computed here (generated ipopt/fatrop code returns 0 even for infeasible problems); when
infeasible, ``result.worst`` names the worst constraint (kind, joint, s, violation).

:func:`solve_profile` returns a ``topp.ToppProfile``; :func:`bench_topp` times generated vs
in-process vs toppra on the cylinder path with T of each.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from opvc_runtime.build import cache_root, find_compiler
from opvc_codegen import topp_codegen as tc
from opvc_codegen.errors import CodegenError, OpvcError, ToppInfeasibleError

REGENERATE = "opvc codegen"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")  # no -ffast-math (IEEE inf in the bounds)


@dataclass
class ToppSolveResult:
    """Solution of one TOPP solve: b = ṡ² at the K+1 nodes, a = s̈ per interval, T."""

    s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    T: float
    solve_time_s: float
    max_violation: float  # relative (see topp_codegen.residuals)
    status: str
    worst: dict[str, Any] | None = None  # worst constraint (always filled; the culprit if infeasible)
    solver: str = ""
    solver_status: str = ""
    z: np.ndarray | None = field(default=None, repr=False)

    def message(self) -> str:
        w = self.worst or {}
        j = f" joint {w['joint']}" if w.get("joint") else ""
        msg = (f"TOPP {self.status}: worst constraint {w.get('kind')}{j} at s={w.get('s', float('nan')):.4f} "
               f"(violation {w.get('violation', float('nan')):.3g}, relative {self.max_violation:.3g})")
        if w.get("reason"):
            msg += f": {w['reason']}"
        return msg


def _finish(nlp: tc.StagewiseToppNLP, grid: tc.ToppGridData, z: np.ndarray, dt: float, solver: str,
            solver_status: str, tol: float) -> tuple[ToppSolveResult, str]:
    b = nlp.unpack(z)
    res = tc.residuals(grid, b)
    ok = np.all(np.isfinite(z)) and res["max_violation"] <= tol
    status = "optimal" if ok else "infeasible"
    bb = np.maximum(b, 0.0) if ok else b
    a = np.diff(bb) / (2 * grid.ds)
    T = tc.traversal_time(grid.s, bb) if np.all(np.isfinite(bb)) else float("nan")
    r = ToppSolveResult(s=grid.s.copy(), b=bb, a=a, T=T, solve_time_s=dt,
                        max_violation=res["max_violation"], status=status, worst=res["worst"],
                        solver=solver, solver_status=solver_status, z=np.asarray(z, float))
    return r, status


def _precheck(nlp: tc.StagewiseToppNLP, grid: tc.ToppGridData, solver: str):
    """(result, "infeasible") without running the solver when some midpoint is infeasible."""
    t0 = time.perf_counter()
    worst = tc.pointwise_infeasibility(grid)
    if worst is None:
        return None
    K = grid.K
    r = ToppSolveResult(s=grid.s.copy(), b=np.zeros(K + 1), a=np.zeros(K), T=float("inf"),
                        solve_time_s=time.perf_counter() - t0,
                        max_violation=worst["relative"] or float("inf"),
                        status="infeasible", worst=worst, solver=solver,
                        solver_status="not run: pointwise infeasible")
    return r, "infeasible"


def _check_grid(grid, K: int) -> tc.ToppGridData:
    g = tc.as_grid_data(grid)
    if g.K != K:
        raise tc.InputShapeError(f"grid_data has K={g.K} intervals but this solver was built for "
                                 f"K={K}; use a solver with K={g.K} or a grid of {K} intervals")
    if g.n != tc.N_JOINTS:
        raise tc.InputShapeError(f"grid_data has {g.n} joints, the solver {tc.N_JOINTS}")
    return g


class ReferenceToppSolver:
    """The mapped TOPP NLP solved in-process with ``casadi.nlpsol`` (``plugin`` fatrop or ipopt)."""

    def __init__(self, K: int = tc.DEFAULT_K, plugin: str = "fatrop", tol: float = tc.VIOLATION_TOL):
        self.K = tc.check_K(K)
        self.plugin = plugin
        self.tol = tol
        self.nlp = tc.stagewise_topp_nlp(self.K)
        self._solver = tc.make_nlpsol(self.K, plugin)

    def solve(self, grid_data, z0: np.ndarray | None = None) -> tuple[ToppSolveResult, str]:
        g = _check_grid(grid_data, self.K)
        pre = _precheck(self.nlp, g, f"casadi {self.plugin}")
        if pre is not None:
            return pre
        p = tc.pack_grid(g)
        z0 = self.nlp.pack(tc.initial_guess(g)) if z0 is None else np.asarray(z0, float)
        if z0.shape != (self.nlp.nz,):
            raise tc.InputShapeError(f"z0 must have shape ({self.nlp.nz},), got {z0.shape}")
        t0 = time.perf_counter()
        sol = self._solver(x0=z0, p=p, lbx=self.nlp.lbx, ubx=self.nlp.ubx,
                           lbg=self.nlp.lbg, ubg=self.nlp.ubg)
        dt = time.perf_counter() - t0
        st = self._solver.stats()
        return _finish(self.nlp, g, np.asarray(sol["x"]).ravel(), dt, f"casadi {self.plugin}",
                       str(st.get("return_status", "")), self.tol)


# --------------------------------------------------------------------------------------------
# Building the generated library
# --------------------------------------------------------------------------------------------


def generated_dir() -> Path:
    import opvc_generated

    return Path(opvc_generated.__file__).resolve().parent


def _embedded_hash(c_text: bytes, name: str) -> str | None:
    head = c_text[:300].decode("utf-8", "replace")
    marker = f"/* {name}: opvc formulation hash "
    if not head.startswith(marker):
        return None
    return head[len(marker):].split(" ", 1)[0]


def load_sources(K: int, source_dir: str | os.PathLike | None = None) -> dict[str, bytes]:
    """The generated files of the K-grid TOPP, checked against the current formulation."""
    name = tc.artifact_name(K)
    d = Path(source_dir) if source_dir is not None else generated_dir()
    files = {}
    for fn in (f"{name}.c", f"{name}.h"):
        p = d / fn
        if not p.is_file():
            raise CodegenError(f"generated TOPP source {p} is missing: run `{REGENERATE}` "
                               f"(the TOPP artifact {name} must be registered for K={K})")
        files[fn] = p.read_bytes()
    have = _embedded_hash(files[f"{name}.c"], name)
    want = tc.topp_formulation_hash(K)
    if have != want:
        raise CodegenError(f"generated TOPP source {d / (name + '.c')} is stale (formulation hash "
                           f"{(have or 'none')[:12]}… != current {want[:12]}…): run `{REGENERATE}`")
    # if codegen's manifest lists the artifact, its file hashes must match too
    try:
        import json

        man = json.loads((d / "manifest.json").read_text())
        entry = man.get("artifacts", {}).get(name)
    except (OSError, ValueError):
        entry = None
    if entry is not None:
        for fn, digest in entry.get("files", {}).items():
            if fn in files and hashlib.sha256(files[fn]).hexdigest() != digest:
                raise CodegenError(f"generated TOPP source {fn} does not match manifest.json "
                                   f"(modified or stale): run `{REGENERATE}`")
    return files


def build_topp_library(K: int = tc.DEFAULT_K, source_dir: str | os.PathLike | None = None,
                       verbose: bool = False) -> tuple[Path, float]:
    """Compile the generated TOPP solver into the cache; returns (library path, compile seconds,
    0 when it was cached). The cache key is the sha256 of sources, compiler, flags and link line."""
    name = tc.artifact_name(K)
    files = load_sources(K, source_dir)
    cc = find_compiler()
    cflags, ldflags = tc.link_flags()
    h = hashlib.sha256()
    for fn, data in sorted(files.items()):
        h.update(fn.encode() + b"\0" + data + b"\0")
    h.update("\0".join((cc, *CFLAGS, *cflags, *ldflags)).encode())
    key = h.hexdigest()[:24]
    out_dir = cache_root() / key
    lib = out_dir / f"lib{name}.so"
    if lib.is_file():
        return lib, 0.0
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".build-") as td:
        for fn, data in files.items():
            Path(td, fn).write_bytes(data)
        tmp_lib = Path(td, lib.name)
        cmd = [cc, *CFLAGS, *cflags, "-o", str(tmp_lib), str(Path(td, f"{name}.c")), *ldflags]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise CodegenError(f"could not run the C compiler {cc}: {exc}; install one, e.g. "
                               f"apt-get install gcc") from None
        if proc.returncode != 0:
            tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
            raise CodegenError(f"compiling {name}.c failed ({' '.join(cmd)}):\n{tail}")
        os.replace(tmp_lib, lib)
    return lib, time.perf_counter() - t0


_dbl_p = ctypes.POINTER(ctypes.c_double)


class GeneratedToppSolver:
    """The generated C TOPP solver (fatrop) for grids of K intervals, loaded with ctypes."""

    def __init__(self, K: int = tc.DEFAULT_K, tol: float = tc.VIOLATION_TOL,
                 source_dir: str | os.PathLike | None = None):
        self.K = tc.check_K(K)
        self.tol = tol
        self.name = tc.artifact_name(self.K)
        self.nlp = tc.stagewise_topp_nlp(self.K)
        self.library_path, self.compile_time_s = build_topp_library(self.K, source_dir)
        lib = ctypes.CDLL(str(self.library_path))
        fh = getattr(lib, f"{self.name}_formulation_hash")
        fh.restype = ctypes.c_char_p
        fh.argtypes = []
        lib_hash = fh().decode()
        if lib_hash != tc.topp_formulation_hash(self.K):
            raise CodegenError(f"TOPP library {self.library_path} is stale (built from formulation "
                               f"{lib_hash[:12]}…): run `{REGENERATE}` and delete the cache entry")
        sizes = getattr(lib, f"{self.name}_sizes")
        ll = ctypes.c_longlong
        sizes.argtypes = [ctypes.POINTER(ll)] * 5
        vals = [ll() for _ in range(5)]
        sizes(*[ctypes.byref(v) for v in vals])
        K_, n_, nz, np_, ng = (v.value for v in vals)
        if (K_, n_, nz, np_, ng) != (self.K, self.nlp.n, self.nlp.nz, self.nlp.n_p, self.nlp.ng):
            raise CodegenError(f"TOPP library {self.library_path} was built for K={K_}, n={n_} "
                               f"(sizes {nz}, {np_}, {ng}) but K={self.K} was requested: run `{REGENERATE}`")
        self._solve = getattr(lib, f"{self.name}_solve")
        self._solve.argtypes = [_dbl_p] * 5
        self._solve.restype = ctypes.c_int
        self._lib = lib

    def solve(self, grid_data, z0: np.ndarray | None = None) -> tuple[ToppSolveResult, str]:
        g = _check_grid(grid_data, self.K)
        pre = _precheck(self.nlp, g, "generated C (fatrop)")
        if pre is not None:
            return pre
        p = np.ascontiguousarray(tc.pack_grid(g), dtype=np.float64)
        z0 = self.nlp.pack(tc.initial_guess(g)) if z0 is None else np.asarray(z0, float)
        z0 = np.ascontiguousarray(z0, dtype=np.float64)
        if z0.shape != (self.nlp.nz,):
            raise tc.InputShapeError(f"z0 must have shape ({self.nlp.nz},), got {z0.shape}")
        z = np.empty(self.nlp.nz)
        f = np.empty(1)
        gg = np.empty(self.nlp.ng)
        t0 = time.perf_counter()
        flag = self._solve(*(a.ctypes.data_as(_dbl_p) for a in (p, z0, z, f, gg)))
        dt = time.perf_counter() - t0
        if flag == -1:
            raise MemoryError(f"{self.name}_solve could not allocate its work arrays")
        return _finish(self.nlp, g, z, dt, "generated C (fatrop)", str(flag), self.tol)


# --------------------------------------------------------------------------------------------
# Convenience: ToppProfile and benchmark
# --------------------------------------------------------------------------------------------


def solve_profile(robot, joint_path, K: int = tc.DEFAULT_K, solver=None):
    """Solve (23)-(27) for ``robot`` along ``joint_path`` with ``solver`` (default: a
    :class:`GeneratedToppSolver`) and return a ``topp.ToppProfile``.

    Raises :class:`ToppInfeasibleError` naming the worst constraint and its s when infeasible.
    """
    from opvc_codegen import topp

    solver = GeneratedToppSolver(K) if solver is None else solver
    grid = topp.make_grid(robot, joint_path, solver.K)
    res, status = solver.solve(grid)
    if status != "optimal":
        raise ToppInfeasibleError(res.message() + "; raise the limits or change the path")
    return topp.ToppProfile(s=res.s, b=res.b, a=res.a, T=res.T, solve_time_s=res.solve_time_s,
                            status=status, robot=robot, joint_path=joint_path, grid=grid,
                            max_violation=res.max_violation)


def toppra_solve(robot, joint_path, K: int = tc.DEFAULT_K) -> tuple[float, float]:
    """(T, wall seconds) of toppra (seidel, collocation) with the same limits on K intervals
    (:func:`opvc_codegen.toppra_ref.toppra_T`; toppra is the optional ``test`` extra)."""
    from opvc_codegen.toppra_ref import toppra_T

    return toppra_T(robot, joint_path, K)


def cylinder_setup(K: int = tc.DEFAULT_K):
    """(robot, joint path, grid data) of the paper's cylinder scenario (nominal model)."""
    from opvc_codegen import ik, path
    from opvc_codegen.model import load_panda

    robot = load_panda("cylindrical")
    jp = ik.solve_ik(robot, path.builtin_path("cylinder"))
    return robot, jp, tc.make_grid_data(robot, jp, K)


def bench_topp(K: int = tc.DEFAULT_K, repeats: int = 3) -> dict[str, float]:
    """Generated C vs in-process CasADi vs toppra on the cylinder at K, in one run (best of
    ``repeats`` solve times; toppra's time includes its constraint setup per solve)."""
    robot, jp, grid = cylinder_setup(K)
    gen = GeneratedToppSolver(K)
    ref = ReferenceToppSolver(K)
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
