"""OPVC quadratic program (paper eqs. 33-36): symbolic formulation, exact explicit solver, reference.

The problem solved at every control instant i (decision ``x = gamma**2``, a scalar)::

    maximise    J(x) = x - (1/N) sum_k w_k (x_prev - x)**2                     (33)
    subject to  tau_min <= a_k x + c_k <= tau_max,   k = 0..N-1  (7N rows)      (34)-(35)
                0 <= x <= 1                                                    (36)

with ``a_k = (Gamma1 s''_r + Gamma2 s'_r**2)(s_k)`` the scalable torque and ``c_k = G_k + B_k dv``.

Semantics shared by the generated C solver and :class:`ReferenceOpvcSolver` (``solve`` returns
``(x, status)``):

* ``"optimal"``: the constraints admit some x in [0, 1]; x is the maximiser of J over them.
* ``"infeasible"``: no x in [0, 1] satisfies the rows; x maximises J among the minimisers over
  [0, 1] of the largest violation ``V(x) = max_{k,j} max(tau_min - tau, tau - tau_max, 0)``.
* ``"invalid_input"``: some input is NaN/inf, or some ``w_k < 0``; then ``x = 0``.

x is always finite and in [0, 1].

The explicit solver the generated C is built from: :mod:`opvc_codegen.qp_explicit`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .defaults import N_JOINTS  # noqa: F401  (the QPs' default row width)
from .defaults import OPVC_N as DEFAULT_N

STATUS_OPTIMAL = 0
STATUS_INFEASIBLE = 1
STATUS_INVALID = 2
STATUS_NAMES = {STATUS_OPTIMAL: "optimal", STATUS_INFEASIBLE: "infeasible", STATUS_INVALID: "invalid_input"}

#: names and shapes (Python/numpy view) of the parameters, in the argument order of ``solve``
#: and of the generated C function.
PARAM_NAMES = ("a", "c", "w", "x_prev", "tau_min", "tau_max")
#: the same for the options ``row_bounds=True, x_bound=True`` (the robust OPVC's QP,
#: :func:`formulation`): per-row bounds lb, ub (N, 7) and the extra bound x <= x_b.
ROW_PARAM_NAMES = ("a", "c", "w", "x_prev", "lb", "ub", "x_b")


def param_names(row_bounds: bool = False, x_bound: bool = False) -> tuple[str, ...]:
    names = ROW_PARAM_NAMES[:6] if row_bounds else PARAM_NAMES
    return names + (("x_b",) if x_bound else ())


def param_shapes(N: int, row_bounds: bool = False, x_bound: bool = False,
                 n: int = N_JOINTS) -> dict[str, tuple[int, ...]]:
    bshape = (N, n) if row_bounds else (n,)
    names = param_names(row_bounds, x_bound)
    shp = {"a": (N, n), "c": (N, n), "w": (N,), "x_prev": (), names[4]: bshape,
           names[5]: bshape}
    if x_bound:
        shp["x_b"] = ()
    return shp


@dataclass(frozen=True)
class OpvcQpFormulation:
    """The symbolic OPVC QP.  ``a`` and ``c`` are stored flat, row-major: ``a[7*k + j]`` is joint j at
    point k (the memory layout of a C ``double a[N][7]`` and of a C-ordered numpy (N, 7) array).
    Row ``7*k + j`` of ``g`` is ``a_k[j] x + c_k[j]`` with bounds ``lbg``/``ubg`` (expressions of
    tau_min/tau_max, or the per-row parameters lb/ub).  ``ubx`` is 1 or, with ``x_bound``, the
    expression ``max(0, min(1, x_b))``; ``x_b`` (if any) is the last parameter."""

    N: int
    x: ca.SX
    params: tuple[ca.SX, ...]  # (a, c, w, x_prev, tau_min, tau_max[, x_b]) or (a, c, w, x_prev, lb, ub[, x_b])
    J: ca.SX                   # objective to maximise (33)
    g: ca.SX                   # (7N,) constraint expressions (34)
    lbg: ca.SX                 # (7N,) lower bounds (35)
    ubg: ca.SX                 # (7N,) upper bounds (35)
    lbx: float = 0.0           # (36)
    ubx: float | ca.SX = 1.0   # (36), with x_bound also x <= x_b
    row_bounds: bool = False
    x_bound: bool = False
    n: int = N_JOINTS          # joints per horizon point (the robot's; rows are n wide)

    @property
    def names(self) -> tuple[str, ...]:
        return param_names(self.row_bounds, self.x_bound)

    @property
    def bound_vectors(self) -> tuple[ca.SX, ca.SX]:
        """The lower/upper bound parameters (tau_min, tau_max (7,) or lb, ub (7N,))."""
        return self.params[4], self.params[5]

    @property
    def x_b(self) -> ca.SX | None:
        return self.params[6] if self.x_bound else None

    def function(self) -> ca.Function:
        """(x, params...) -> (J, g, lbg, ubg[, ubx]): a canonical, serialisable view."""
        outs, onames = [self.J, self.g, self.lbg, self.ubg], ["J", "g", "lbg", "ubg"]
        if self.x_bound:
            outs, onames = outs + [self.ubx], onames + ["ubx"]
        return ca.Function("opvc_qp_formulation", [self.x, *self.params], outs, ["x", *self.names], onames)


def formulation(N: int = DEFAULT_N, row_bounds: bool = False, x_bound: bool = False,
                n: int = N_JOINTS) -> OpvcQpFormulation:
    """Build the symbolic problem (33)-(36) for a horizon of N points.

    Options (both off: the paper's QP; both on: the robust OPVC's, ``opvc_robust``):

    * ``row_bounds``: every row has its own bounds, parameters ``lb``, ``ub`` (N, 7), in place of
      tau_min, tau_max (7,) repeated over the horizon (35);
    * ``x_bound``: one more parameter ``x_b`` and the bound ``x <= x_b`` beside (36), i.e.
      ``0 <= x <= max(0, min(1, x_b))`` (x_b = +inf: no extra bound; NaN is invalid input).

    ``n``: the robot's joint count (every row vector is n wide; default the Panda's 7).
    """
    if int(N) != N or N < 1:
        raise ValueError(f"N must be a positive integer, got {N!r}")
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n (joints) must be a positive integer, got {n!r}")
    N = int(N)
    nj = int(n)
    x = ca.SX.sym("x")
    a = ca.SX.sym("a", nj * N)
    c = ca.SX.sym("c", nj * N)
    w = ca.SX.sym("w", N)
    x_prev = ca.SX.sym("x_prev")
    J = x - ca.sum1(w * (x_prev - x) ** 2) / N
    g = a * x + c
    if row_bounds:
        lo = ca.SX.sym("lb", nj * N)
        hi = ca.SX.sym("ub", nj * N)
        lbg, ubg = lo, hi
    else:
        lo = ca.SX.sym("tau_min", nj)
        hi = ca.SX.sym("tau_max", nj)
        lbg = ca.repmat(lo, N, 1)
        ubg = ca.repmat(hi, N, 1)
    params = (a, c, w, x_prev, lo, hi)
    ubx: float | ca.SX = 1.0
    if x_bound:
        x_b = ca.SX.sym("x_b")
        params += (x_b,)
        ubx = ca.fmax(0, ca.fmin(1, x_b))
    return OpvcQpFormulation(N, x, params, J, g, lbg, ubg, ubx=ubx, row_bounds=bool(row_bounds),
                             x_bound=bool(x_bound), n=nj)


def qp_name(N: int, row_bounds: bool = False, x_bound: bool = False, n: int = N_JOINTS) -> str:
    """``opvc_qp_N<N>`` (the paper's QP) or ``opvc_qp_rows_N<N>`` (per-row bounds and x <= x_b)
    for the Panda's 7 joints; ``opvc_qp_n<n>_N<N>`` / ``opvc_qp_rows_n<n>_N<N>`` for n joints."""
    nj = "" if n == N_JOINTS else f"n{n}_"
    if row_bounds and x_bound:
        return f"opvc_qp_rows_{nj}N{N}"
    if not row_bounds and not x_bound:
        return f"opvc_qp_{nj}N{N}"
    return f"opvc_qp_{'rows' if row_bounds else 'xb'}_{nj}N{N}"


# --------------------------------------------------------------------------- reference solver


class ReferenceOpvcSolver:
    """In-process reference: the same symbolic problem solved by CasADi QP/LP solvers.

    Stage 1 (HiGHS LP): ``min t`` over ``(x, t)`` subject to ``lbg - t <= g(x) <= ubg + t``,
    ``0 <= x <= 1``, ``t >= 0``.  If ``t* <= tol`` (``tol = 1e-10 * scale``, ``scale = max(1, |a|, |c|,
    |tau|)``, the simplex optimum is accurate to rounding level), the problem is feasible.
    Stage 2 (HiGHS QP; an LP when w = 0): maximise J subject to ``lbg - r <= g <= ubg + r``,
    ``0 <= x <= 1`` with ``r = 0`` when feasible and ``r = t* + 1e-14 * scale`` otherwise (the tiny
    margin keeps the relaxed set non-empty despite the rounding of t*; if HiGHS still reports failure
    the margin is raised to 1e-12, 1e-10, 1e-8 times scale).

    qpOASES is not used for stage 2: measured with CasADi 3.8.2, its hot start (used by the casadi
    plugin on every call after the first) returned wrong points flagged "Successful return" with 0
    iterations on about 1 in 1000 random instances.

    With the options of :func:`formulation` (``row_bounds``, ``x_bound``) the rows' bounds are the
    per-row parameters and the box of both stages is ``0 <= x <= max(0, min(1, x_b))``.

    Orders of magnitude slower than the generated C; for tests and benchmarks only."""

    def __init__(self, N: int = DEFAULT_N, row_bounds: bool = False, x_bound: bool = False,
                 n: int = N_JOINTS):
        self.N = int(N)
        F = formulation(self.N, row_bounds, x_bound, n)
        self._F = F
        p = ca.vertcat(*F.params)
        self._np = p.numel()
        t = ca.SX.sym("t")
        r = ca.SX.sym("r")
        z = ca.vertcat(F.x, t)
        lp = {"x": z, "p": p, "f": t, "g": ca.vertcat(F.g - F.lbg + t, F.ubg - F.g + t)}
        hopts = {"error_on_fail": False, "highs": {"output_flag": False, "qp_regularization_value": 0.0,
                                                   "dual_feasibility_tolerance": 1e-10,
                                                   "primal_feasibility_tolerance": 1e-10}}
        self._lp = ca.qpsol("opvc_ref_lp", "highs", lp, hopts)
        pr = ca.vertcat(p, r)
        qp = {"x": F.x, "p": pr, "f": -F.J, "g": ca.vertcat(F.g - F.lbg + r, F.ubg - F.g + r)}
        self._qp = ca.qpsol("opvc_ref_qp", "highs", qp, hopts)
        self._ng = 2 * F.g.numel()

    def solve(self, a, c, w, x_prev, tau_min, tau_max, x_b=None) -> tuple[float, str]:
        """``(a, c, w, x_prev, tau_min, tau_max)``, or with the options ``(a, c, w, x_prev, lb, ub, x_b)``
        (then tau_min, tau_max are the per-row lb, ub)."""
        F = self._F
        shapes = param_shapes(self.N, F.row_bounds, F.x_bound, F.n)
        vals = dict(zip(F.names, (a, c, w, x_prev, tau_min, tau_max, x_b)))
        arrs = {}
        for nm, shp in shapes.items():
            arr = np.asarray(vals[nm], dtype=float)
            if arr.shape != shp and not (shp == () and arr.shape == (1,)):
                from .errors import InputShapeError
                raise InputShapeError(f"{nm} must have shape {shp}, got {arr.shape}")
            arrs[nm] = arr.reshape(shp)
        a, c, w = arrs["a"], arrs["c"], arrs["w"]
        tau_min, tau_max = arrs[F.names[4]], arrs[F.names[5]]
        x_prev = float(arrs["x_prev"])
        allv = np.concatenate([a.ravel(), c.ravel(), w, [x_prev], tau_min.ravel(), tau_max.ravel()])
        ubx = 1.0
        if F.x_bound:
            xb = float(arrs["x_b"])
            if np.isnan(xb):
                return 0.0, "invalid_input"
            ubx = max(0.0, min(1.0, xb))
        if not np.all(np.isfinite(allv)) or np.any(w < 0):
            return 0.0, "invalid_input"
        p = allv if not F.x_bound else np.append(allv, ubx)  # order of vertcat(F.params), a, c row-major
        scale = max(1.0, float(np.max(np.abs(np.concatenate([a.ravel(), c.ravel(), tau_min.ravel(), tau_max.ravel()])))))
        ng = self._ng
        lp = self._lp(x0=[0.5 * ubx, 0.0], p=p, lbx=[0.0, 0.0], ubx=[ubx, np.inf], lbg=np.zeros(ng),
                      ubg=np.full(ng, np.inf))
        tstar = float(lp["x"][1])
        feasible = tstar <= 1e-10 * scale
        # relaxation of the rows for stage 2: none when feasible; otherwise t* plus the smallest of a few
        # margins for which HiGHS reports success (t* is exact to rounding, so the first one normally works)
        margins = (0.0, 1e-14, 1e-12, 1e-10) if feasible else (1e-14, 1e-12, 1e-10, 1e-8)
        x = 0.0
        for m in margins:
            r = (0.0 if feasible else tstar) + m * scale
            sol = self._qp(x0=0.5 * ubx, p=np.append(p, r), lbx=0.0, ubx=ubx, lbg=np.zeros(ng),
                           ubg=np.full(ng, np.inf))
            x = float(sol["x"][0])
            if self._qp.stats()["success"] and np.isfinite(x):
                break
        if not np.isfinite(x):
            x = 0.0
        x = min(max(x, 0.0), ubx)
        return x, ("optimal" if feasible else "infeasible")
