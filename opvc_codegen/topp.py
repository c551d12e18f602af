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

from .dynamics import path_dynamics
from .errors import ToppInfeasibleError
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


@dataclass
class ToppProfile:
    """Solution of (23)-(27) with Δv = 0 and cheap vectorised queries (tables on the grid).

    ``s`` (K+1,), ``b`` = ṡ² at the nodes, ``a`` = s̈ per interval (K,), b linear on each
    interval. The tables of Γ1, Γ2, G, B hold the nodes and midpoints (2K+1 points) and are
    interpolated linearly; queries accept scalars or arrays and return (..., 7) arrays.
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
    t_nodes: np.ndarray = field(init=False, repr=False)
    _tab_s: np.ndarray = field(init=False, repr=False)
    _tab_G1: np.ndarray = field(init=False, repr=False)
    _tab_G2: np.ndarray = field(init=False, repr=False)
    _tab_G: np.ndarray = field(init=False, repr=False)
    _tab_B: np.ndarray = field(init=False, repr=False)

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
        # scalar fast path (the 1 kHz loop): Python lists and bisection, no array creation
        self._s_list, self._b_list, self._a_list = self.s.tolist(), self.b.tolist(), self.a.tolist()
        self._horizon = None
        if self.robot is not None and self.joint_path is not None:
            tab_s = np.empty(2 * self.s.size - 1)
            tab_s[0::2] = self.s
            tab_s[1::2] = 0.5 * (self.s[:-1] + self.s[1:])
            d = path_dynamics(self.robot, self.joint_path, tab_s, with_mass_matrix=True)
            self._tab_s = tab_s
            self._tab_G1, self._tab_G2, self._tab_G, self._tab_B = d.Gamma1, d.Gamma2, d.G, d.B
            # slopes per table interval (value at i + w * slope)
            self._d_G1 = np.diff(d.Gamma1, axis=0)
            self._d_G2 = np.diff(d.Gamma2, axis=0)
            self._d_G = np.diff(d.G, axis=0)
            self._d_B = np.diff(d.B, axis=0)
            self._tables = ProfileTables(tab_s, d.Gamma1, d.Gamma2, d.G, d.B, self._d_G1, self._d_G2,
                                         self._d_G, self._d_B, self._s0, self._s1, self._uniform,
                                         self._inv_h)
        else:
            self._tables = None

    # -- locating s ----------------------------------------------------------------------
    @property
    def K(self) -> int:
        return self.s.size - 1

    @property
    def tables(self) -> ProfileTables | None:
        """The dynamics tables (None for a profile made without ``robot`` and ``joint_path``)."""
        return self._tables

    def locate(self, s):
        """(clamped s, profile interval k, table interval i, table weight w) of the points ``s``:
        s_k <= s < s_k+1 on the nodes, tables.s[i] <= s < tables.s[i+1] with the weight w of
        tables.s[i+1] (every query interpolates ``value[i] + w · slope[i]``)."""
        ss = np.minimum(np.maximum(np.asarray(s, float), self._s0), self._s1)
        K = self.s.size - 1
        if self._uniform:
            x = (ss - self._s0) * self._inv_h
            k = np.minimum(x.astype(np.intp), K - 1)
            x2 = 2.0 * x
            i = np.minimum(x2.astype(np.intp), 2 * K - 1)
            w = x2 - i
        else:
            k = np.clip(np.searchsorted(self.s, ss, side="right") - 1, 0, K - 1)
            i = np.clip(np.searchsorted(self._tab_s, ss, side="right") - 1, 0, 2 * K - 1) \
                if hasattr(self, "_tab_s") else k
            w = (ss - self._tab_s[i]) / (self._tab_s[i + 1] - self._tab_s[i]) \
                if hasattr(self, "_tab_s") else np.zeros_like(ss)
        return ss, k, i, w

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
        """(ṡ_r, s̈_r) at s in one call; a Python float gives two floats (fast scalar path)."""
        if type(s) is float:
            s = min(max(s, self._s0), self._s1)
            k = bisect.bisect_right(self._s_list, s) - 1
            k = min(max(k, 0), len(self._a_list) - 1)
            a = self._a_list[k]
            b = self._b_list[k] + 2.0 * a * (s - self._s_list[k])
            return (math.sqrt(b) if b > 0.0 else 0.0), a
        ss, k = self._interval(s)
        return np.sqrt(np.maximum(self.b[k] + 2 * self.a[k] * (ss - self.s[k]), 0.0)), self.a[k]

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
    @staticmethod
    def _lerp(tab, dtab, i, w):
        ww = np.reshape(w, np.shape(w) + (1,) * (tab.ndim - 1))
        return tab[i] + ww * dtab[i]

    def gamma1(self, s) -> np.ndarray:
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G1, self._d_G1, i, w)

    def gamma2(self, s) -> np.ndarray:
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G2, self._d_G2, i, w)

    def gravity(self, s) -> np.ndarray:
        """Ĝ(s) (…, 7)."""
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_G, self._d_G, i, w)

    def mass_matrix(self, s) -> np.ndarray:
        """B̂(s) (…, 7, 7)."""
        _, _, i, w = self.locate(s)
        return self._lerp(self._tab_B, self._d_B, i, w)

    def scalable_torque(self, s) -> np.ndarray:
        """Γ1 s̈_r + Γ2 ṡ_r² (eq. 28 with γ = 1), shape (..., 7)."""
        ss, k, i, w = self.locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        g1 = self._tab_G1[i] + ww * self._d_G1[i]
        g2 = self._tab_G2[i] + ww * self._d_G2[i]
        return g1 * a[..., None] + g2 * b[..., None]

    def tau(self, s) -> np.ndarray:
        """Nominal torque along the profile, Γ1 s̈_r + Γ2 ṡ_r² + G (tabulated)."""
        _, _, i, w = self.locate(s)
        return self.scalable_torque(s) + self._tab_G[i] + w[..., None] * self._d_G[i]

    def qp_data(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scalable torque (…,7), Ĝ (…,7), B̂ (…,7,7)) at s in one call — what (34) needs."""
        ss, k, i, w = self.locate(s)
        a = self.a[k]
        b = np.maximum(self.b[k] + 2 * a * (ss - self.s[k]), 0.0)
        ww = w[..., None]
        sc = (self._tab_G1[i] + ww * self._d_G1[i]) * a[..., None] \
            + (self._tab_G2[i] + ww * self._d_G2[i]) * b[..., None]
        G = self._tab_G[i] + ww * self._d_G[i]
        B = self._tab_B[i] + ww[..., None] * self._d_B[i]
        return sc, G, B

    def _build_horizon_tables(self) -> None:
        """Per-cell polynomial tables on the nodes + midpoints (the cells of the dynamics tables).

        Γ1, Γ2, Ĝ, B̂ are linear on every cell [t_j, t_j+1]; every cell lies in one profile
        interval k, where s̈_r = a_k and ṡ_r² is linear, so the scalable torque Γ1 a_k + Γ2 ṡ_r²
        is a quadratic A0 + A1 w + A2 w² in the cell coordinate w ∈ [0, 1]. One gather per step
        then gives all N horizon points of (34).
        """
        s, tab_s = self.s, self._tab_s
        G1, G2, G, B = self._tab_G1, self._tab_G2, self._tab_G, self._tab_B
        h = np.diff(tab_s)
        k = np.arange(h.size) // 2  # profile interval of cell j
        ak = self.a[k][:, None]
        beta0 = (self.b[k] + 2.0 * self.a[k] * (tab_s[:-1] - s[k]))[:, None]
        beta1 = (2.0 * self.a[k] * h)[:, None]
        A0 = ak * G1[:-1] + beta0 * G2[:-1]
        A1 = ak * self._d_G1 + beta1 * G2[:-1] + beta0 * self._d_G2
        A2 = beta1 * self._d_G2
        P = np.stack([A0, A1, A2, G[:-1], self._d_G], axis=1)  # (cells, 5, n)
        Bt = np.stack([B[:-1], self._d_B], axis=1)  # (cells, 2, n, n)
        uniform = bool(np.allclose(h, h[0], rtol=1e-9, atol=0.0))
        self._horizon = (P, Bt, h.size, uniform, float(tab_s[0]), 1.0 / float(h[0]))
        self._tab_s_list = tab_s.tolist()  # horizon_data's scalar cell location

    def horizon_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, Bt): per cell j of ``tables.s``, P[j] = (A0, A1, A2, Ĝ, dĜ) (5, n) with the scalable
        torque A0 + A1 w + A2 w² and Ĝ + w dĜ, and Bt[j] = (B̂, dB̂) (2, n, n), w the cell
        coordinate (built on first use, then shared with :meth:`horizon_data`)."""
        if self._horizon is None:
            self._build_horizon_tables()
        return self._horizon[0], self._horizon[1]

    def horizon_data(self, sk: np.ndarray, dv: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """a_k = Γ1 s̈_r + Γ2 ṡ_r² and c_k = Ĝ + B̂ Δv at the points ``sk`` (N,) — the data of (34),
        equal to ``scalable_torque(sk)`` and ``gravity(sk) + mass_matrix(sk) @ Δv`` to rounding.

        ``dv = None`` means Δv = 0 (law (37), opvc_robust): c_k = Ĝ without the product B̂ · 0.
        On a uniform grid the cells are located in Python floats (the N points of one step)."""
        if self._horizon is None:
            self._build_horizon_tables()
        P_all, Bt, ncell, uniform, t0_, inv_h = self._horizon
        if uniform and sk.ndim == 1:
            tl = self._tab_s_list
            js, ws = [], []
            try:
                for x in sk.tolist():
                    j = int((x - t0_) * inv_h)  # = astype(intp): truncation toward 0
                    if j > ncell - 1:
                        j = ncell - 1
                    elif j < 0:
                        j = 0
                    # rounding at a cell edge: t_j <= s < t_j+1 (the profile's right convention)
                    if x < tl[j]:
                        j -= 1  # (−1 below s_0 indexes the last cell, as numpy's ts[j] does)
                    if x >= tl[j + 1] and j < ncell - 1:
                        j += 1
                    t0 = tl[j]
                    js.append(j)
                    ws.append((x - t0) / (tl[j + 1] - t0))
            except (ValueError, OverflowError, ZeroDivisionError):  # NaN / inf s: numpy's semantics
                return self.horizon_data_reference(sk, np.zeros(Bt.shape[-1]) if dv is None else dv)
            w = np.array(ws)[:, None]
            ja = np.array(js, dtype=np.intp)
            P = P_all.take(ja, axis=0)  # (take: the same gather as P_all[j], less overhead)
            a = P[:, 0] + w * (P[:, 1] + w * P[:, 2])
            if dv is None:
                c = P[:, 3] + w * P[:, 4]
            else:
                Bd = Bt.take(ja, axis=0) @ dv  # (N, 2, n)
                c = P[:, 3] + w * P[:, 4] + Bd[:, 0] + w * Bd[:, 1]
            return a, c
        return self.horizon_data_reference(sk, np.zeros(Bt.shape[-1]) if dv is None else dv)

    def horizon_data_reference(self, sk: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`horizon_data` in array operations (the reference form; any grid and ``sk``)."""
        if self._horizon is None:
            self._build_horizon_tables()
        P_all, Bt, ncell, uniform, t0_, inv_h = self._horizon
        ts = self._tab_s
        if uniform:
            j = ((sk - t0_) * inv_h).astype(np.intp)
            np.minimum(j, ncell - 1, out=j)
            np.maximum(j, 0, out=j)
            # rounding at a cell edge: enforce t_j <= s < t_j+1 (the profile's right convention)
            j -= sk < ts[j]
            j += (sk >= ts[j + 1]) & (j < ncell - 1)
        else:
            j = np.searchsorted(ts, sk, side="right") - 1
            np.minimum(j, ncell - 1, out=j)
            np.maximum(j, 0, out=j)
        t0 = ts[j]
        w = ((sk - t0) / (ts[j + 1] - t0))[:, None]
        P = P_all[j]
        a = P[:, 0] + w * (P[:, 1] + w * P[:, 2])
        Bd = Bt[j] @ dv  # (N, 2, n)
        c = P[:, 3] + w * P[:, 4] + Bd[:, 0] + w * Bd[:, 1]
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


def solve_topp(robot, joint_path, K: int = DEFAULT_K, check: bool = True,
               backend: str | ToppSolver = "ipopt", tol_violation: float = VIOLATION_TOL,
               ipopt_options: dict | None = None, grid: ToppGrid | None = None) -> ToppProfile:
    """Solve (23)-(27) with Δv = 0 on a uniform K-interval grid (deterministic).

    ``backend``: ``"ipopt"`` (default), ``"fatrop"``, ``"generated"``, ``"tridiag"`` or a solver
    object with ``solve(grid, precheck=)`` (a :class:`ToppSolver`, a ``TridiagToppSolver``).
    ``grid``: ``make_grid(robot, joint_path, K)`` when the caller has made it already.
    Raises :class:`ToppInfeasibleError` if the problem is infeasible (named s and joint) or the
    solution violates a constraint by more than ``tol_violation`` (relative to the limit's
    half-range).
    """
    K = check_K(K)
    t0 = time.perf_counter()
    grid = make_grid(robot, joint_path, K) if grid is None else grid
    gravity_msg = check_feasibility(grid) if check else None
    if not isinstance(backend, str):
        solver = backend
    elif backend == "tridiag":
        solver = (toppsolver(K, backend, grid.n) if tol_violation == VIOLATION_TOL else
                  TridiagToppSolver(K, grid.n, tol=tol_violation))
    elif ipopt_options or tol_violation != VIOLATION_TOL:
        solver = ToppSolver(K, backend, tol=tol_violation, options=ipopt_options, n=grid.n)
    elif grid.n == N_JOINTS:
        solver = toppsolver(K, backend)      # the Panda's cached solver, as before
    else:
        solver = toppsolver(K, backend, grid.n)  # sized by the robot
    setup = time.perf_counter() - t0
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
