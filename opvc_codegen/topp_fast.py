"""The TOPP (23)-(27), Δv = 0, of :mod:`opvc_codegen.topp_grid` solved by a generated tridiagonal
interior-point method (backend ``"tridiag"``), from any start state, on any torque model.

In b = ṡ² every torque and joint-acceleration row of interval k is linear in (b_k, b_{k+1})
(a = (b_{k+1} − b_k)/(2Δs), b̄ = (b_k + b_{k+1})/2, τ = m a + c b̄ + g, eq. 24-26) and the objective
T = Σ 2Δs_k/(√b_k + √b_{k+1}) (eq. 23) is a sum of stage terms: the Newton system of a primal-dual
interior-point method on b is tridiagonal, O(K·4n) per iteration. CasADi writes the per-stage
functions (the rows' coefficients, the stage term with its gradient and Hessian) as C; the solver
loop is the C template ``templates/topp_tridiag.c`` (backward pass over the controllable sets,
TOPP-RA style, for feasibility from the start state and the maximum-braking profile; interior start;
row screening; Mehrotra predictor-corrector). One library serves every K and n: the workspace is
allocated once per (K, n) by :class:`TridiagToppSolver`, a solve allocates nothing.

``solver = TridiagToppSolver(K, n)``; ``solver.set_grid(grid, model=None)`` (``model``: the torque
coefficients (m, c, g) per interval midpoint, e.g. :func:`corrected_model`); ``solver.solve_from(i0,
s_dot0, warm=True)`` → :class:`ToppSolveResult` (status ``"optimal"`` or ``"infeasible"``, with the
maximum-braking profile then). ``solver.solve(grid)`` is the :class:`opvc_codegen.topp_solvers.ToppSolver`
interface (from rest at s_0).
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import replace
from functools import lru_cache

import casadi as ca
import numpy as np

from .artifacts import Artifact, fill, sha256_text, template
from .errors import InputShapeError, ScenarioError
from .topp_grid import N_JOINTS, VIOLATION_TOL, ToppGrid, ToppSolveResult, check_K, traversal_time
from .topp_nlp import topp_layout

NAME = "opvc_topp_tridiag"
BACKEND = "tridiag"
GENERATOR_VERSION = "topp_fast/1"
TEMPLATES = ("topp_tridiag.c", "topp_tridiag.h")
#: the relative tolerance of the solver's start test L_i <= b0 <= U_i (templates/topp_tridiag.c)
SET_TOL = 1e-9
#: status codes of NAME_solve (templates/topp_tridiag.c)
STATUS = {0: "optimal", 1: "infeasible", 2: "infeasible", 3: "max_iterations", 4: "invalid_input"}
REASON = {1: "start state outside the controllable set", 2: "no feasible profile (a set is empty)",
          3: "iteration limit", 4: "invalid input"}


@lru_cache(maxsize=1)
def stage_functions() -> tuple[ca.Function, ca.Function]:
    """(rows, stage) as CasADi functions.

    ``rows(ds, p, q, r, lo, hi)`` → the two normalised rows α b_k + β b_{k+1} <= γ of one limit
    lo <= p a + q b̄ + r <= hi (torque: m, c, g; acceleration: f', f'', 0), upper then lower:
    (α_u, β_u, γ_u, α_l, β_l, γ_l). ``stage(1/(√x + √y), 1/√x, 1/√y, ds)`` → (f, f_x, f_y, f_xx, f_xy, f_yy) of
    f = 2Δs/(√x + √y) (eq. 23 on one interval), derivatives in x = b_k, y = b_{k+1}.
    """
    ds, p, q, r, lo, hi, x, y = (ca.SX.sym(nm) for nm in ("ds", "p", "q", "r", "lo", "hi", "x", "y"))
    a = (y - x) / (2 * ds)
    bbar = 0.5 * (x + y)
    mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
    g = (p * a + q * bbar + r - mid) / half  # in [-1, 1]
    al, be = ca.jacobian(g, x), ca.jacobian(g, y)
    g0 = ca.substitute(g, ca.vertcat(x, y), ca.DM.zeros(2))
    rows = ca.Function(f"{NAME}_rows", [ds, p, q, r, lo, hi],
                       [al, be, 1 - g0, -al, -be, 1 + g0],
                       ["ds", "p", "q", "r", "lo", "hi"], ["a_u", "b_u", "c_u", "a_l", "b_l", "c_l"])
    # in iS = 1/(√x + √y), iu = 1/√x, iv = 1/√y (the solver takes 1/√b once per node and iS once
    # per interval): closed forms without division (tests/test_topp_fast.py checks them against
    # CasADi's derivatives of 2Δs/(√x + √y)); with y = 0 fixed (b_K) the y terms are unused
    iS, iu, iv = (ca.SX.sym(nm) for nm in ("iS", "iu", "iv"))
    iS2 = iS * iS
    stage = ca.Function(f"{NAME}_stage", [iS, iu, iv, ds],
                        [2 * ds * iS, -ds * iS2 * iu, -ds * iS2 * iv,
                         ds * iS2 * iu * iu * (iS + 0.5 * iu), ds * iS2 * iS * iu * iv,
                         ds * iS2 * iv * iv * (iS + 0.5 * iv)],
                        ["iS", "iu", "iv", "ds"], ["f", "fx", "fy", "fxx", "fxy", "fyy"])
    return rows, stage


@lru_cache(maxsize=1)
def tridiag_formulation_hash() -> str:
    """sha256 of the per-stage functions and the templates."""
    rows, stage = stage_functions()
    return sha256_text("\n".join([GENERATOR_VERSION, rows.serialize(), stage.serialize(),
                                  *(template(t) for t in TEMPLATES)]))


def generate_tridiag_artifact() -> dict[str, str]:
    """filename → text of the generated solver (byte-identical on regeneration)."""
    rows, stage = stage_functions()
    hsh = tridiag_formulation_hash()
    cg = ca.CodeGenerator(f"{NAME}.c", {"with_header": False})
    cg.add(rows)
    cg.add(stage)
    kw = dict(NAME=NAME, HASH=hsh, ROWS=rows.name(), STAGE=stage.name(),
              ROWS_SZW=rows.sz_w(), ROWS_SZIW=rows.sz_iw(), STAGE_SZW=stage.sz_w(),
              STAGE_SZIW=stage.sz_iw(), GUARD=f"{NAME.upper()}_H")
    banner = f"/* {NAME}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
    return {f"{NAME}.c": banner + cg.dump() + fill("topp_tridiag.c", **kw),
            f"{NAME}.h": fill("topp_tridiag.h", **kw)}


def register() -> None:
    """Register the artifact in :data:`opvc_codegen.codegen.ARTIFACTS` (idempotent)."""
    from . import codegen

    if NAME not in codegen.ARTIFACTS:
        codegen.register_artifact(Artifact(
            NAME, c_file=f"{NAME}.c", links="libm",
            exports=(f"{NAME}_create", f"{NAME}_free", f"{NAME}_set_grid", f"{NAME}_set_model", f"{NAME}_sets", f"{NAME}_solve",
                     f"{NAME}_sizes", f"{NAME}_formulation_hash"),
            produce=generate_tridiag_artifact, formulation=tridiag_formulation_hash,
            description="convex TOPP (23)-(27) solver: tridiagonal interior point on b = ṡ², any "
                        "K, n, start state and torque model"))


# --------------------------------------------------------------------------------------------
# Binding
# --------------------------------------------------------------------------------------------

_dbl_p = ctypes.POINTER(ctypes.c_double)


@lru_cache(maxsize=2)
def _library(source_dir=None):
    from . import artifacts

    loaded = artifacts.load(NAME, source_dir)
    lib = loaded.lib
    getattr(lib, f"{NAME}_create").restype = ctypes.c_void_p
    getattr(lib, f"{NAME}_create").argtypes = [ctypes.c_int, ctypes.c_int]
    getattr(lib, f"{NAME}_free").restype = None
    getattr(lib, f"{NAME}_free").argtypes = [ctypes.c_void_p]
    getattr(lib, f"{NAME}_set_grid").restype = ctypes.c_int
    getattr(lib, f"{NAME}_set_grid").argtypes = [ctypes.c_void_p] + [_dbl_p] * 11
    getattr(lib, f"{NAME}_set_model").restype = ctypes.c_int
    getattr(lib, f"{NAME}_set_model").argtypes = [ctypes.c_void_p, ctypes.c_int] + [_dbl_p] * 5
    getattr(lib, f"{NAME}_sets").restype = ctypes.c_int
    getattr(lib, f"{NAME}_sets").argtypes = [ctypes.c_void_p, _dbl_p, _dbl_p]
    getattr(lib, f"{NAME}_solve").restype = ctypes.c_int
    getattr(lib, f"{NAME}_solve").argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int,
                                     _dbl_p, _dbl_p]
    return loaded


def corrected_model(grid, theta=None, r=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Torque coefficients (m, c, g) (K, n) of τ = (1 + θ)⊙(Γ1 a + Γ2 b̄ + G) + r (θ, r: (n,) or
    (K, n); None = 0): the nominal model of ``grid`` when both are None."""
    g = ToppGrid.of(grid)
    one = 1.0 + (0.0 if theta is None else np.asarray(theta, float))
    off = 0.0 if r is None else np.asarray(r, float)
    return g.Gamma1 * one, g.Gamma2 * one, g.G * one + off


def _vec(x, shape, name) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    if a.shape != shape:
        raise InputShapeError(f"TOPP torque model: {name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputShapeError(f"TOPP torque model: {name} has non-finite entries; pass finite "
                              "coefficients")
    return a


class TridiagToppSolver:
    """The generated tridiagonal TOPP solver with its workspace for K intervals and n joints.

    ``set_grid`` copies the grid data and the torque model into the workspace; ``solve_from``
    solves from node i0 (s_{i0}) with ṡ = ``s_dot0`` there and ṡ = 0 at s_K; ``warm=True`` starts
    from the previous optimal solution: its b and, when that solve started at i0 or earlier, its
    duals (a small change of the torque model: 2-4 iterations; a cold solve decides if it fails).
    No allocation in the C solve.
    """

    backend = BACKEND
    label = "generated C (tridiagonal IPM)"

    def __init__(self, K: int, n: int = N_JOINTS, tol: float = VIOLATION_TOL, source_dir=None):
        self.K, self.n, self.tol = check_K(K), int(n), tol
        loaded = _library(source_dir)
        self._lib = loaded.lib
        self.library_path, self.compile_time_s = loaded.path, loaded.compile_time_s
        self._ws = getattr(self._lib, f"{NAME}_create")(self.K, self.n)
        if not self._ws:
            raise MemoryError(f"{NAME}_create({self.K}, {self.n}) could not allocate its workspace")
        self._solve = getattr(self._lib, f"{NAME}_solve")
        self._free = getattr(self._lib, f"{NAME}_free")
        self._b = np.zeros(self.K + 1)
        self._info = np.zeros(8)
        self._bp, self._ip = self._b.ctypes.data_as(_dbl_p), self._info.ctypes.data_as(_dbl_p)
        self.grid: ToppGrid | None = None
        self.model: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __del__(self):
        ws, free = getattr(self, "_ws", None), getattr(self, "_free", None)
        if ws and free is not None:
            free(ws)
            self._ws = None

    @property
    def handle(self) -> int:
        """The address of the solver's workspace (for C code that calls the solver itself, with
        :meth:`function_address`)."""
        return int(self._ws)

    def function_address(self, name: str) -> int:
        """The address of the library's ``opvc_topp_tridiag_<name>`` (``set_grid``, ``solve``)."""
        return int(ctypes.cast(getattr(self._lib, f"{NAME}_{name}"), ctypes.c_void_p).value)

    def set_grid(self, grid, model=None) -> None:
        """Grid data (a :class:`ToppGrid`) and the torque model (m, c, g) per interval midpoint
        ((K, n) each; default the grid's nominal Γ1, Γ2, G)."""
        g = ToppGrid.of(grid)
        if g.K != self.K or g.n != self.n:
            raise InputShapeError(f"grid has K={g.K}, n={g.n}; this solver was made for K={self.K}, "
                                  f"n={self.n}: use a solver of that size")
        shape = (self.K, self.n)
        m, c, gg = (g.Gamma1, g.Gamma2, g.G) if model is None else model
        arrs = [_vec(g.s, (self.K + 1,), "s"), _vec(m, shape, "m"), _vec(c, shape, "c"),
                _vec(gg, shape, "g"), _vec(g.dq, shape, "dq"), _vec(g.ddq, shape, "ddq"),
                _vec(g.b_max_nodes, (self.K + 1,), "b_max_nodes"),
                *(_vec(getattr(g, k), (self.n,), k) for k in ("tau_max", "tau_min", "ddq_max", "ddq_min"))]
        rc = getattr(self._lib, f"{NAME}_set_grid")(self._ws, *(a.ctypes.data_as(_dbl_p) for a in arrs))
        if rc != 0:
            raise InputShapeError("TOPP grid data rejected by the solver (non-increasing s, negative "
                                  "velocity bound or a limit pair with upper <= lower)")
        self.grid, self.model = g, (arrs[1], arrs[2], arrs[3])

    def set_model(self, i0: int, model, tau_max, tau_min) -> None:
        """Another torque model (m, c, g) ((K, n) each; the rows before ``i0`` are not read) and
        torque limits (n,) on the intervals from ``i0`` on; the grid and the acceleration rows
        stay. For solves from ``i0`` or later: a re-plan of the remaining path costs the rows it
        uses only."""
        g = self._need_grid()
        if isinstance(i0, bool) or not isinstance(i0, (int, np.integer)) or not 0 <= i0 < self.K:
            raise InputShapeError(f"start node i0={i0!r} must be an integer in [0, {self.K})")
        shape = (self.K, self.n)
        arrs = [_vec(x, shape, k) for x, k in zip(model, ("m", "c", "g"))]
        arrs += [_vec(tau_max, (self.n,), "tau_max"), _vec(tau_min, (self.n,), "tau_min")]
        rc = getattr(self._lib, f"{NAME}_set_model")(self._ws, int(i0), *(a.ctypes.data_as(_dbl_p) for a in arrs))
        if rc != 0:
            raise InputShapeError("TOPP torque model rejected by the solver (a limit pair with upper <= "
                                  "lower, or non-finite coefficients)")
        self.grid = replace(g, tau_max=arrs[3], tau_min=arrs[4])  # the limits the residual checks
        self.model = (arrs[0], arrs[1], arrs[2])

    def controllable_sets(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, U) (K+1,): the controllable sets L_k <= b_k <= U_k of b = ṡ² from the last solve's
        start node on (its backward pass; entries before that node are not defined). A start b0
        at node i is feasible iff L_i <= b0 <= U_i (to :data:`SET_TOL` relative)."""
        L, U = np.zeros(self.K + 1), np.zeros(self.K + 1)
        getattr(self._lib, f"{NAME}_sets")(self._ws, L.ctypes.data_as(_dbl_p), U.ctypes.data_as(_dbl_p))
        return L, U

    def start_index(self, s0: float) -> int:
        """The grid node at s0 (s0 must be a node of the grid, in [s_0, s_K))."""
        g = self._need_grid()
        s0 = float(s0)
        if not math.isfinite(s0) or s0 < g.s[0] or s0 >= g.s[-1]:
            raise InputShapeError(f"start s0={s0!r} is outside [{g.s[0]:g}, {g.s[-1]:g}): pass a "
                                  "start point on the remaining path")
        i = int(np.argmin(np.abs(g.s - s0)))
        if abs(g.s[i] - s0) > 1e-9 * (g.s[-1] - g.s[0]) or i >= self.K:
            raise InputShapeError(f"start s0={s0!r} is not a node of the grid; use s0 = s[i] for a "
                                  "node i < K (or a grid that starts at s0)")
        return i

    def _need_grid(self) -> ToppGrid:
        if self.grid is None:
            raise ScenarioError("TOPP solver has no grid yet: call set_grid(grid) first")
        return self.grid

    def solve_from(self, i0: int = 0, s_dot0: float = 0.0, warm: bool = False) -> ToppSolveResult:
        """Solve from node ``i0`` with ṡ(s_{i0}) = ``s_dot0`` (b_K = 0). Infeasible starts give
        status ``"infeasible"`` and the maximum-braking profile in ``b``."""
        g = self._need_grid()
        if isinstance(i0, bool) or not isinstance(i0, (int, np.integer)) or not 0 <= i0 < self.K:
            raise InputShapeError(f"start node i0={i0!r} must be an integer in [0, {self.K})")
        s_dot0 = float(s_dot0)
        if not math.isfinite(s_dot0) or s_dot0 < 0:
            raise InputShapeError(f"start speed s_dot0={s_dot0!r} must be finite and >= 0")
        t0 = time.perf_counter()
        code = self._solve(self._ws, int(i0), s_dot0 * s_dot0, int(bool(warm)), self._bp, self._ip)
        dt = time.perf_counter() - t0
        return self._result(g, int(i0), code, dt)

    def _result(self, g: ToppGrid, i0: int, code: int, dt: float) -> ToppSolveResult:
        b = self._b.copy()
        info = self._info
        s_sub = g.s[i0:]
        bb = b[i0:]
        worst = None
        if code == 0:
            viol, worst = self.residual(g, i0, bb)
            status = "optimal" if viol <= self.tol else "infeasible"  # the residual check
            bb = np.maximum(bb, 0.0)
            T = traversal_time(s_sub, bb)
        else:
            status = "infeasible" if code in (1, 2) else STATUS.get(code, "failed")
            viol = float("inf")
            T = float(info[0])
            u = info[2]
            if code == 1:
                msg = (f"TOPP infeasible: start speed ṡ0={math.sqrt(max(bb[0], 0.0)):.4g} 1/s at "
                       f"s={s_sub[0]:.4f} is above the largest speed from which the path can be "
                       f"braked to rest in time ({math.sqrt(max(u, 0.0)):.4g} 1/s); the result is "
                       f"the maximum-braking profile")
            elif code == 2:
                msg = (f"TOPP infeasible: no feasible profile past s={g.s[int(info[6])]:.4f} (the "
                       "limits cannot hold the path there); the result is the maximum-braking "
                       "profile")
            else:
                msg = f"TOPP solver stopped: {REASON.get(code, 'unknown status')}"
            worst = {"kind": "start" if code == 1 else "path", "joint": None,
                     "s": float(s_sub[0] if code == 1 else g.s[int(info[6])] if info[6] >= 0 else s_sub[0]),
                     "violation": float("inf"), "relative": float("inf"), "message": msg,
                     "b_max_start": float(u)}
        a = np.diff(b) / (2 * g.ds)
        return ToppSolveResult(s=g.s.copy(), b=b, a=a, T=T, solve_time_s=dt, max_violation=viol,
                               status=status, worst=worst, solver=self.label,
                               solver_status=STATUS.get(code, str(code)), iterations=int(info[1]),
                               z=None)

    def residual(self, g: ToppGrid, i0: int, b: np.ndarray) -> tuple[float, dict]:
        """Largest relative violation of the torque (on this model), joint-acceleration and
        velocity limits by b (nodes i0..K) and the worst constraint (cf. topp_grid.residuals)."""
        m, c, gg = (x[i0:] for x in self.model)
        ds = g.ds[i0:]
        a = np.diff(b) / (2 * ds)
        bm = 0.5 * (b[:-1] + b[1:])
        cand = []
        for kind, val, lo, hi in (("torque", m * a[:, None] + c * bm[:, None] + gg, g.tau_min, g.tau_max),
                                  ("acceleration", g.dq[i0:] * a[:, None] + g.ddq[i0:] * bm[:, None],
                                   g.ddq_min, g.ddq_max)):
            rel = np.maximum(val - hi, lo - val) / (0.5 * (hi - lo))
            k, j = np.unravel_index(np.argmax(rel), rel.shape)
            cand.append((float(max(rel[k, j], 0.0)), {"kind": kind, "joint": int(j) + 1,
                         "s": float(g.s_mid[i0 + k]), "value": float(val[k, j])}))
        if b.size > 2:
            relv = b[1:-1] / g.b_max_nodes[i0 + 1:-1] - 1.0
            i = int(np.argmax(relv))
            cand.append((float(max(relv[i], 0.0)), {"kind": "velocity", "joint": None,
                         "s": float(g.s[i0 + 1 + i]), "value": float(b[1 + i])}))
        cand.append((float(max(-np.min(b), 0.0)), {"kind": "velocity_nonnegative", "joint": None,
                     "s": float(g.s[i0 + int(np.argmin(b))]), "value": float(np.min(b))}))
        viol, worst = max(cand, key=lambda c_: c_[0])
        worst["relative"] = viol
        return viol, worst

    # -- the ToppSolver interface ----------------------------------------------------------
    @property
    def layout(self):
        return topp_layout(self.K, self.n)

    def solve(self, grid, z0=None, precheck: bool = True) -> tuple[ToppSolveResult, str]:
        """From rest at s_0 to rest at s_K on ``grid``'s nominal model: (result, status)."""
        self.set_grid(grid)
        res = self.solve_from(0, 0.0, warm=False)
        if res.status == "optimal":
            res.z = self.layout.pack(res.b) if self.K >= 3 else None
        return res, res.status


@lru_cache(maxsize=8)
def tridiag_solver(K: int, n: int = N_JOINTS) -> TridiagToppSolver:
    """A cached solver (one workspace) per (K, n)."""
    return TridiagToppSolver(K, n)

