"""Time-optimal path parameterization (23)-(27) with Δv = 0: :func:`solve_topp` and its solution,
the :class:`ToppProfile` the online side runs on.

The pieces, in the order data flows (toppra's constraint / algorithm / solver-wrapper split):
*what* — :mod:`opvc_codegen.topp_grid` (the grid and its coefficients, the residual check) and
:mod:`opvc_codegen.topp_nlp` (the convex NLP, CasADi); *how* — :mod:`opvc_codegen.mvc` (MVC (9),
critical points) and :mod:`opvc_codegen.topp_feasibility` (pre-check, initial guess); *backend* —
:mod:`opvc_codegen.topp_solvers` (IPOPT/fatrop in-process, the generated NLP),
:mod:`opvc_codegen.topp_fast` (the tridiagonal solver) and :mod:`opvc_codegen.topp_codegen` (the C).
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .defaults import TOPP_BACKEND, TOPP_FALLBACK
from .dynamics import path_dynamics
from .errors import InputShapeError, ScenarioError, ToppInfeasibleError
from .topp_fast import TridiagToppSolver
from .topp_feasibility import check_feasibility
from .topp_grid import DEFAULT_K, N_JOINTS, VIOLATION_TOL, ToppGrid, check_K, make_grid
from .topp_solvers import ToppSolver, toppsolver


# --------------------------------------------------------------------------------------------
# Profile
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ProfileTables:
    """The dynamics tables of a :class:`ToppProfile` and the facts of its node grid.

    ``s`` (2K+1,): the table points, the profile's nodes and interval midpoints; ``Gamma1``,
    ``Gamma2``, ``G`` (2K+1, n) and ``B`` (2K+1, n, n): Γ1, Γ2, Ĝ, B̂ there; ``dGamma1``,
    ``dGamma2``, ``dG``, ``dB``: their differences per table interval (value at i + w · slope,
    the linear interpolation every profile query uses). ``s0``, ``s1``: the first and last
    node; ``uniform``: equal node spacing h (to 1e-12 relative), ``inv_h`` = 1/h of the first
    interval (on a uniform grid :meth:`ToppProfile.locate` finds s by arithmetic with it).
    """

    s: np.ndarray
    Gamma1: np.ndarray
    Gamma2: np.ndarray
    G: np.ndarray
    B: np.ndarray
    dGamma1: np.ndarray
    dGamma2: np.ndarray
    dG: np.ndarray
    dB: np.ndarray
    s0: float
    s1: float
    uniform: bool
    inv_h: float

    def __post_init__(self) -> None:
        _read_only(self)


def _read_only(tables) -> None:
    """Every array field of ``tables`` read-only (the profile's tables are shared, never changed)."""
    for v in vars(tables).values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)


@dataclass(frozen=True, eq=False)
class HorizonTables:
    """Per cell j of :attr:`ProfileTables.s` (the table intervals [s_j, s_j+1], cell coordinate
    w ∈ [0, 1]) the data of the OPVC prediction (34) as polynomials in w: ``P`` (cells, 5, n) =
    (A0, A1, A2, Ĝ, dĜ) with the scalable torque Γ1 s̈_r + Γ2 ṡ_r² = A0 + A1 w + A2 w² and
    Ĝ + w dĜ; ``B`` (cells, 2, n, n) = (B̂, dB̂), B̂ + w dB̂. ``s``: the cell edges (cells + 1);
    ``uniform`` (equal cells to 1e-9 relative), ``s0`` = s[0] and ``inv_h`` = 1/(s[1] − s[0]):
    the arithmetic cell location of :meth:`ToppProfile.cell_of` (and of the generated C)."""

    P: np.ndarray
    B: np.ndarray
    s: np.ndarray
    uniform: bool
    s0: float
    inv_h: float

    def __post_init__(self) -> None:
        _read_only(self)

    @property
    def n_cells(self) -> int:
        return int(self.P.shape[0])


def _horizon_tables(s: np.ndarray, b: np.ndarray, a: np.ndarray, tb: ProfileTables) -> HorizonTables:
    """:class:`HorizonTables` of the profile (s, b, a) on its dynamics tables ``tb``.

    Γ1, Γ2, Ĝ, B̂ are linear on every cell; every cell lies in one profile interval k, where
    s̈_r = a_k and ṡ_r² is linear, so the scalable torque Γ1 a_k + Γ2 ṡ_r² is a quadratic in w."""
    h = np.diff(tb.s)
    k = np.arange(h.size) // 2  # profile interval of cell j
    ak = a[k][:, None]
    b0 = (b[k] + 2.0 * a[k] * (tb.s[:-1] - s[k]))[:, None]  # ṡ_r² at the cell's start
    b1 = (2.0 * a[k] * h)[:, None]                           # its rise over the cell
    A0 = ak * tb.Gamma1[:-1] + b0 * tb.Gamma2[:-1]
    A1 = ak * tb.dGamma1 + b1 * tb.Gamma2[:-1] + b0 * tb.dGamma2
    A2 = b1 * tb.dGamma2
    P = np.stack([A0, A1, A2, tb.G[:-1], tb.dG], axis=1)
    Bt = np.stack([tb.B[:-1], tb.dB], axis=1)
    uniform = bool(np.allclose(h, h[0], rtol=1e-9, atol=0.0))
    return HorizonTables(P, Bt, tb.s, uniform, float(tb.s[0]), 1.0 / float(h[0]))


@dataclass
class ToppProfile:
    """Solution of (23)-(27) with Δv = 0 and cheap vectorised queries (tables on the grid).

    ``s`` (K+1,), ``b`` = ṡ² at the nodes, ``a`` = s̈ per interval (K,), b linear on each
    interval. The tables of Γ1, Γ2, G, B (:attr:`tables`, :class:`ProfileTables`) hold the nodes
    and midpoints (2K+1 points) and are interpolated linearly; queries accept scalars or arrays and
    return (..., n) arrays. :meth:`locate` is the one table lookup; :meth:`horizon_tables` and
    :meth:`cell_of` are the horizon's per-cell form of the same tables (what the compiled step reads).
    """

    s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    T: float
    solve_time_s: float
    status: str
    robot: Any = None
    joint_path: Any = None
    grid: ToppGrid | None = None
    max_violation: float = 0.0
    iterations: int = 0
    setup_time_s: float = 0.0
    #: the dynamics tables of another profile on the same nodes (:meth:`with_speeds`)
    shared_tables: ProfileTables | None = field(default=None, repr=False, compare=False)
    t_nodes: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.s = np.asarray(self.s, float)
        self.b = np.maximum(np.asarray(self.b, float), 0.0)
        self.a = np.asarray(self.a, float)
        sq = np.sqrt(self.b)
        dt = 2 * np.diff(self.s) / np.maximum(sq[:-1] + sq[1:], 1e-300)
        self.t_nodes = np.concatenate([[0.0], np.cumsum(dt)])
        self._s0, self._s1 = float(self.s[0]), float(self.s[-1])
        h = np.diff(self.s)
        # uniform grid: locate an s by arithmetic instead of a binary search
        self._uniform = bool(np.allclose(h, h[0], rtol=1e-12, atol=0))
        self._inv_h = 1.0 / h[0]
        # scalar state(s) of the 1 kHz loop: Python lists and bisection, no array creation
        self._s_list, self._b_list, self._a_list = self.s.tolist(), self.b.tolist(), self.a.tolist()
        self._horizon: HorizonTables | None = None
        self._tables: ProfileTables | None = self.shared_tables
        if self._tables is not None and self._tables.s.size != 2 * self.s.size - 1:
            raise InputShapeError("shared_tables belong to a profile on another grid")
        if self._tables is None and self.robot is not None and self.joint_path is not None:
            tab_s = np.empty(2 * self.s.size - 1)
            tab_s[0::2] = self.s
            tab_s[1::2] = 0.5 * (self.s[:-1] + self.s[1:])
            d = path_dynamics(self.robot, self.joint_path, tab_s, with_mass_matrix=True)
            self._tables = ProfileTables(tab_s, d.Gamma1, d.Gamma2, d.G, d.B, np.diff(d.Gamma1, axis=0),
                                         np.diff(d.Gamma2, axis=0), np.diff(d.G, axis=0),
                                         np.diff(d.B, axis=0), self._s0, self._s1, self._uniform,
                                         self._inv_h)

    # -- locating s ----------------------------------------------------------------------
    @property
    def K(self) -> int:
        return self.s.size - 1

    @property
    def tables(self) -> ProfileTables | None:
        """The dynamics tables (None for a profile made without ``robot`` and ``joint_path``)."""
        return self._tables

    def _need_tables(self) -> ProfileTables:
        if self._tables is None:
            raise InputShapeError("this profile has no dynamics tables: make it with robot= and joint_path=")
        return self._tables

    def locate(self, s):
        """(clamped s, profile interval k, table interval i, table weight w) of the points ``s``:
        s_k <= s < s_k+1 on the nodes, tables.s[i] <= s < tables.s[i+1] with the weight w of
        tables.s[i+1] (every query interpolates ``value[i] + w · slope[i]``; without tables i = k
        and w = 0)."""
        ss = np.minimum(np.maximum(np.asarray(s, float), self._s0), self._s1)
        K = self.s.size - 1
        if self._uniform:
            x = (ss - self._s0) * self._inv_h
            k = np.minimum(x.astype(np.intp), K - 1)
            x2 = 2.0 * x
            i = np.minimum(x2.astype(np.intp), 2 * K - 1)
            return ss, k, i, x2 - i
        k = np.clip(np.searchsorted(self.s, ss, side="right") - 1, 0, K - 1)
        if self._tables is None:
            return ss, k, k, np.zeros_like(ss)
        ts = self._tables.s
        i = np.clip(np.searchsorted(ts, ss, side="right") - 1, 0, 2 * K - 1)
        return ss, k, i, (ss - ts[i]) / (ts[i + 1] - ts[i])

    def _interval(self, s):
        ss, k, _, _ = self.locate(s)
        return ss, k

    # -- profile queries ------------------------------------------------------------------
    def s_dot_sq(self, s) -> np.ndarray:
        """b(s) = ṡ²: linear interpolation of the nodes (exact for the discretised profile)."""
        ss, k = self._interval(s)
        return np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)

    def s_dot(self, s) -> np.ndarray:
        return np.sqrt(self.s_dot_sq(s))

    def s_ddot(self, s) -> np.ndarray:
        """s̈ (piecewise constant; at a node, the value of the interval to its right)."""
        _, k = self._interval(s)
        return self.a[k]

    def state(self, s) -> tuple[np.ndarray, np.ndarray]:
        """(ṡ_r, s̈_r) at s in one call; a Python float gives two floats (the 1 kHz loop's case,
        without arrays)."""
        if type(s) is float:
            s = min(max(s, self._s0), self._s1)
            k = bisect.bisect_right(self._s_list, s) - 1
            k = min(max(k, 0), len(self._a_list) - 1)
            a = self._a_list[k]
            b = self._b_list[k] + 2.0 * a * (s - self._s_list[k])
            return (math.sqrt(b) if b > 0.0 else 0.0), a
        return np.sqrt(self.s_dot_sq(s)), self.s_ddot(s)

    def t(self, s) -> np.ndarray:
        """Time at which the profile reaches s: t_k + 2(s − s_k)/(√b_k + √b(s)) (exact)."""
        ss, k = self._interval(s)
        bs = np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)
        den = np.sqrt(self.b[k]) + np.sqrt(bs)
        with np.errstate(divide="ignore", invalid="ignore"):
            part = np.where(ss > self.s[k], 2 * (ss - self.s[k]) / den, 0.0)
        return self.t_nodes[k] + part

    def s_of_t(self, t) -> np.ndarray:
        """Inverse of :meth:`t` (the path parameter reached at time t), vectorised."""
        tt = np.clip(np.asarray(t, float), 0.0, self.T)
        k = np.clip(np.searchsorted(self.t_nodes, tt, side="right") - 1, 0, self.K - 1)
        tau = tt - self.t_nodes[k]
        # s − s_k = √b_k τ + a_k τ²/2 on a constant-acceleration interval
        ds = np.sqrt(self.b[k]) * tau + 0.5 * self.a[k] * tau**2
        return np.clip(self.s[k] + ds, self.s[k], self.s[k + 1])

    # -- tabulated dynamics (nodes and midpoints, linear interpolation) -------------------
    def _lerp(self, name: str, s) -> np.ndarray:
        tb = self._need_tables()
        _, _, i, w = self.locate(s)
        tab, dtab = getattr(tb, name), getattr(tb, "d" + name)
        return tab[i] + np.reshape(w, np.shape(w) + (1,) * (tab.ndim - 1)) * dtab[i]

    def gamma1(self, s) -> np.ndarray:
        """Γ1(s) (…, n)."""
        return self._lerp("Gamma1", s)

    def gamma2(self, s) -> np.ndarray:
        """Γ2(s) (…, n)."""
        return self._lerp("Gamma2", s)

    def gravity(self, s) -> np.ndarray:
        """Ĝ(s) (…, n)."""
        return self._lerp("G", s)

    def mass_matrix(self, s) -> np.ndarray:
        """B̂(s) (…, n, n)."""
        return self._lerp("B", s)

    def scalable_torque(self, s) -> np.ndarray:
        """Γ1 s̈_r + Γ2 ṡ_r² (eq. 28 with γ = 1), shape (..., n)."""
        return self.gamma1(s) * self.s_ddot(s)[..., None] + self.gamma2(s) * self.s_dot_sq(s)[..., None]

    def tau(self, s) -> np.ndarray:
        """Nominal torque along the profile, Γ1 s̈_r + Γ2 ṡ_r² + G (tabulated)."""
        return self.scalable_torque(s) + self.gravity(s)

    def qp_data(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scalable torque (…, n), Ĝ (…, n), B̂ (…, n, n)) at s in one call — what (34) needs."""
        return self.scalable_torque(s), self.gravity(s), self.mass_matrix(s)

    # -- the horizon's per-cell tables (34) ------------------------------------------------
    def horizon_tables(self) -> HorizonTables:
        """The :class:`HorizonTables` of this profile (built on first use)."""
        if self._horizon is None:
            self._horizon = _horizon_tables(self.s, self.b, self.a, self._need_tables())
        return self._horizon

    def cell_of(self, sk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cell j, cell coordinate w) of the points ``sk``: s_j <= s < s_j+1 (the last cell
        includes its end; points outside the tables extrapolate the first or last cell)."""
        ht = self.horizon_tables()
        sk = np.asarray(sk, float)
        last = ht.n_cells - 1
        if ht.uniform:
            j = np.clip(((sk - ht.s0) * ht.inv_h).astype(np.intp), 0, last)
            # rounding at a cell edge: t_j <= s < t_j+1 (the profile's right convention)
            j = j - ((sk < ht.s[j]) & (j > 0))
            j = j + ((sk >= ht.s[j + 1]) & (j < last))
        else:
            j = np.clip(np.searchsorted(ht.s, sk, side="right") - 1, 0, last)
        t0 = ht.s[j]
        return j, (sk - t0) / (ht.s[j + 1] - t0)

    def horizon_data(self, sk: np.ndarray, dv: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """a_k = Γ1 s̈_r + Γ2 ṡ_r² and c_k = Ĝ + B̂ Δv at the points ``sk`` (N,) — the data of (34),
        equal to ``scalable_torque(sk)`` and ``gravity(sk) + mass_matrix(sk) @ Δv`` to rounding
        (``dv = None``: Δv = 0)."""
        ht = self.horizon_tables()
        j, w = self.cell_of(sk)
        w = w[:, None]
        P = ht.P[j]
        a = P[:, 0] + w * (P[:, 1] + w * P[:, 2])
        c = P[:, 3] + w * P[:, 4]
        if dv is not None:
            Bd = ht.B[j] @ dv  # (N, 2, n)
            c = c + Bd[:, 0] + w * Bd[:, 1]
        return a, c

    def torque_on(self, robot=None, joint_path=None, s=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact torque (RNEA) the profile needs on ``robot`` (default: its own) at ``s``.

        ``s`` defaults to the interval midpoints (where (26) is imposed). Returns (s, τ (n, 7)).
        Use it with a "true" model (e.g. ``load_panda(mass_scale=1.1)``) and the same joint path.
        """
        robot = self.robot if robot is None else robot
        joint_path = self.joint_path if joint_path is None else joint_path
        ss = 0.5 * (self.s[:-1] + self.s[1:]) if s is None else np.atleast_1d(np.asarray(s, float))
        d = path_dynamics(robot, joint_path, ss, with_mass_matrix=False)
        return ss, d.torque(self.s_ddot(ss), self.s_dot_sq(ss))

    def with_model(self, robot, joint_path=None) -> "ToppProfile":
        """The same (s, b, a) with the dynamics tables of another model (e.g. the ×1.1 "true"
        robot), so that ``tau``/``scalable_torque``/``gravity`` are cheap queries on it too."""
        return ToppProfile(s=self.s, b=self.b, a=self.a, T=self.T, solve_time_s=self.solve_time_s,
                           status=self.status, robot=robot,
                           joint_path=self.joint_path if joint_path is None else joint_path,
                           grid=self.grid, max_violation=self.max_violation,
                           iterations=self.iterations, setup_time_s=self.setup_time_s)

    def with_speeds(self, b, a, T: float, status: str = "optimal",
                    solve_time_s: float = 0.0) -> "ToppProfile":
        """Another (b, a) on the same nodes and dynamics tables (a re-planned profile: no path
        dynamics recomputed)."""
        return ToppProfile(s=self.s, b=b, a=a, T=T, solve_time_s=solve_time_s, status=status,
                           grid=self.grid, shared_tables=self.tables)

    def constraint_violation(self, robot=None, joint_path=None) -> dict[str, float]:
        """Max violation of torque, joint acceleration (midpoints) and velocity (nodes) limits."""
        robot = self.robot if robot is None else robot
        joint_path = self.joint_path if joint_path is None else joint_path
        lim = robot.limits
        sm, tau = self.torque_on(robot, joint_path)
        _, dqm, ddqm = joint_path.eval(sm)
        qdd = dqm * self.s_ddot(sm)[:, None] + ddqm * self.s_dot_sq(sm)[:, None]
        _, dqn, _ = joint_path.eval(self.s)
        qd = dqn * np.sqrt(self.b)[:, None]
        return {
            "torque": float(max(np.max(tau - lim.tau_max), np.max(lim.tau_min - tau), 0.0)),
            "acceleration": float(max(np.max(np.abs(qdd) - lim.ddq_max), 0.0)),
            "velocity": float(max(np.max(np.abs(qd) - lim.dq_max), 0.0)),
            "boundary": float(max(abs(self.b[0]), abs(self.b[-1]))),
        }


# --------------------------------------------------------------------------------------------
# Solve
# --------------------------------------------------------------------------------------------


def _solver(backend: str, K: int, n: int, tol_violation: float, ipopt_options: dict | None):
    """The (cached, at the default tolerance and options) solver of a backend name."""
    if backend == "tridiag":
        return (toppsolver(K, backend, n) if tol_violation == VIOLATION_TOL else
                TridiagToppSolver(K, n, tol=tol_violation))
    if ipopt_options or tol_violation != VIOLATION_TOL:
        return ToppSolver(K, backend, tol=tol_violation, options=ipopt_options, n=n)
    return toppsolver(K, backend) if n == N_JOINTS else toppsolver(K, backend, n)


def solve_topp(robot, joint_path, K: int = DEFAULT_K, check: bool = True,
               backend: str | ToppSolver = TOPP_BACKEND, tol_violation: float = VIOLATION_TOL,
               ipopt_options: dict | None = None, grid: ToppGrid | None = None) -> ToppProfile:
    """Solve (23)-(27) with Δv = 0 on a uniform K-interval grid (deterministic).

    ``backend``: ``"tridiag"`` (default: :data:`~opvc_codegen.defaults.TOPP_BACKEND`), ``"ipopt"``,
    ``"fatrop"``, ``"generated"`` or a solver object with ``solve(grid, precheck=)`` (a
    :class:`ToppSolver`, a ``TridiagToppSolver``); ``ipopt_options``: the NLP backends only. The
    ``"tridiag"`` name falls back to :data:`~opvc_codegen.defaults.TOPP_FALLBACK` (IPOPT) when it
    stops at its iteration limit without a verdict (a solver object never does).
    ``grid``: ``make_grid(robot, joint_path, K)`` when the caller has made it already.
    Raises :class:`ToppInfeasibleError` if the problem is infeasible (named s and joint) or the
    solution violates a constraint by more than ``tol_violation`` (relative to the limit's
    half-range).
    """
    K = check_K(K)
    t0 = time.perf_counter()
    grid = make_grid(robot, joint_path, K) if grid is None else grid
    gravity_msg = check_feasibility(grid) if check else None
    if ipopt_options and backend == "tridiag":  # not silently dropped now that tridiag is the default
        raise ScenarioError("solve_topp: ipopt_options apply to the NLP backends only; pass "
                            "backend=\"ipopt\" with them")
    solver = backend if not isinstance(backend, str) else _solver(backend, K, grid.n, tol_violation,
                                                                  ipopt_options)
    setup = time.perf_counter() - t0
    res, status = solver.solve(grid, precheck=False)
    if isinstance(backend, str) and backend == "tridiag" and res.solver_status == "max_iterations":
        # stopped without a verdict (feasible or not): the NLP decides (TOPP_FALLBACK's own status
        # word in the profile says so). Seen on the vertical circle's true model (K = 500), where
        # the interior point's Newton pivots break down near the optimum.
        solver = _solver(TOPP_FALLBACK, K, grid.n, tol_violation, None)
        res, status = solver.solve(grid, precheck=False)
    if status != "optimal":
        if gravity_msg is not None:
            raise ToppInfeasibleError(gravity_msg)
        raise ToppInfeasibleError(res.message() + "; check the limits and the path")
    return ToppProfile(s=grid.s, b=res.b, a=res.a, T=res.T, solve_time_s=res.solve_time_s,
                       # IPOPT's own word as before; fatrop/generated: the residual check's
                       status=res.solver_status if solver.backend == "ipopt" else res.status,
                       robot=robot, joint_path=joint_path, grid=grid,
                       max_violation=res.max_violation, iterations=res.iterations,
                       setup_time_s=setup)
