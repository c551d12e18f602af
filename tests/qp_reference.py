"""An independent reference for many OPVC QP (31)-(36) instances at once: HiGHS (through CasADi's
``conic`` interface) on one block-diagonal LP, then one block-diagonal QP, per chunk of instances.

The instances share no variable, so the stacked problems are separable: the optimum of the sum
is every instance's own optimum, exactly. Stage 1 (LP) ``min sum_i t_i`` subject to
``lb - t_i <= a_i x_i + c_i <= ub + t_i``, ``0 <= x_i <= ubx_i``, ``t_i >= 0``: instance i is
feasible iff ``t_i* <= 1e-10 scale_i``. Stage 2 (QP) maximise ``sum_i J_i`` (33) with the rows
relaxed by ``r_i = 0`` (feasible) or ``t_i* + 1e-14 scale_i`` (least violation) - the rules of
:class:`opvc_codegen.qp.ReferenceOpvcSolver`, which solves one instance per call (two HiGHS
calls of about 0.7 ms each). If HiGHS does not report success on a chunk (its QP: the rounding
of one t_i* left its relaxed set empty; 7 of the 100 chunks of test_qp's robust-QP 10^4), the
chunk's pieces of 10 instances go through the batch again, and a piece that fails too is solved
one instance at a time by ``ReferenceOpvcSolver``, whose margins grow until HiGHS succeeds.
The cases are stacked into arrays once (``_stack``): no per-instance Python in the stages.

Non-finite input, w < 0 and x_b = NaN are ``invalid_input`` before any solver, as there.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from opvc_codegen.qp import ReferenceOpvcSolver

_OPTS = {"error_on_fail": False, "highs": {"output_flag": False, "qp_regularization_value": 0.0,
                                           "dual_feasibility_tolerance": 1e-10,
                                           "primal_feasibility_tolerance": 1e-10}}
# stage 1 without HiGHS's presolve, which costs more than it saves on the block LP: measured on
# test_qp's 2 x 10^4 instances, 25 % less LP time, the same statuses, x within 7e-15
_LP_OPTS = {**_OPTS, "highs": {**_OPTS["highs"], "presolve": "off"}}
_PIECE = 10  # instances per piece of a chunk HiGHS failed on


class BatchReference:
    """``solve(cases) -> [(x, status), ...]`` for cases ``[a, c, w, x_prev, tau_min, tau_max]``
    (paper QP) or, with ``rows=True``, ``[a, c, w, x_prev, lb, ub, x_b]`` (opvc_robust's)."""

    def __init__(self, N: int, n: int, rows: bool = False, chunk: int = 100):
        self.N, self.n, self.rows, self.chunk = N, n, rows, chunk
        self.single = ReferenceOpvcSolver(N, row_bounds=rows, x_bound=rows, n=n)
        self.n_fallback = 0  # pieces solved one instance at a time
        self._memo: dict = {}

    def solve(self, cases) -> list[tuple[float, str]]:
        out: list[tuple[float, str]] = [(0.0, "invalid_input")] * len(cases)
        if not cases:
            return out
        data = self._stack(cases)
        valid = np.flatnonzero(~data["invalid"])
        for k in range(0, len(valid), self.chunk):
            idx = valid[k:k + self.chunk]
            block = {name: v[idx] for name, v in data.items()}
            for i, r in zip(idx, self._solve_block(block, [cases[i] for i in idx])):
                out[i] = r
        return out

    def _stack(self, cases) -> dict:
        """The cases as arrays, one row per instance (a, c, lo, hi (m, N n); W = mean(w), as
        J = x - W (x_prev - x)^2; x_prev; the box's upper end ubx; scale) and the ``invalid``
        mask, computed for all at once."""
        m, N, n = len(cases), self.N, self.n

        def rows(j):  # lo/hi: (n,) limits (paper QP) or (N, n) per-row bounds (rows=True)
            v = np.array([p[j] for p in cases], dtype=float)
            return np.broadcast_to(v.reshape(m, -1, n), (m, N, n)).reshape(m, N * n)

        a = np.array([p[0] for p in cases], dtype=float).reshape(m, N * n)
        c = np.array([p[1] for p in cases], dtype=float).reshape(m, N * n)
        w = np.array([p[2] for p in cases], dtype=float).reshape(m, N)
        xp = np.array([p[3] for p in cases], dtype=float).reshape(m)
        lo, hi = rows(4), rows(5)
        finite = np.all(np.isfinite(np.hstack([a, c, w, xp[:, None], lo, hi])), axis=1)
        invalid = ~finite | np.any(w < 0, axis=1)
        if self.rows:
            xb = np.array([p[6] for p in cases], dtype=float).reshape(m)
            invalid |= np.isnan(xb)
            ubx = np.maximum(0.0, np.minimum(1.0, xb))
        else:
            ubx = np.ones(m)
        with np.errstate(invalid="ignore"):  # (non-finite rows are invalid: never solved)
            scale = np.maximum(1.0, np.max(np.abs(np.hstack([a, c, lo, hi])), axis=1))
        return {"a": a, "c": c, "W": np.mean(w, axis=1), "xp": xp, "lo": lo, "hi": hi, "ubx": ubx,
                "scale": scale, "invalid": invalid}

    def _solvers(self, m: int):
        """The chunk's LP and QP (HiGHS) and the column layouts of their constraint matrices,
        built once per chunk size: only the numbers change between chunks."""
        if m not in self._memo:
            R = self.N * self.n
            col_x = np.arange(m + 1) * R          # x_i: the R rows of instance i
            rows_x = np.arange(m * R)
            # stage 1, z = (x, t): rows [a x + t >= lo - c; a x - t <= hi - c], each column twice
            colind1 = np.concatenate([np.arange(m) * 2 * R, 2 * m * R + np.arange(m + 1) * 2 * R])
            r2 = np.stack([rows_x.reshape(m, R), m * R + rows_x.reshape(m, R)], axis=1).ravel()
            sp1 = ca.Sparsity(2 * m * R, 2 * m, colind1.tolist(), np.concatenate([r2, r2]).tolist())
            sp2 = ca.Sparsity(m * R, m, col_x.tolist(), rows_x.tolist())
            lp = ca.conic("ref_lp", "highs", {"a": sp1}, _LP_OPTS)
            qp = ca.conic("ref_qp", "highs", {"h": ca.Sparsity.diag(m), "a": sp2}, _OPTS)
            t_data = np.tile(np.concatenate([np.ones(R), -np.ones(R)]), m)
            self._memo[m] = (lp, qp, sp1, sp2, t_data)
        return self._memo[m]

    def solve_chunk(self, cases) -> list[tuple[float, str]]:
        """One chunk of valid cases through both stages (the batch's own path)."""
        return self._solve_block(self._stack(cases), cases)

    def _solve_block(self, d: dict, cases) -> list[tuple[float, str]]:
        m, R = len(cases), self.N * self.n
        lp, qp, sp1, sp2, t_data = self._solvers(m)
        a, c, W, xp, lo, hi, ubx, scale = (d[k] for k in ("a", "c", "W", "xp", "lo", "hi", "ubx", "scale"))
        inf = np.full(m * R, np.inf)
        # stage 1: min sum t subject to a x + t >= lo - c, a x - t <= hi - c
        A1 = ca.DM(sp1, np.concatenate([np.hstack([a, a]).ravel(), t_data]))
        s1 = lp(g=np.concatenate([np.zeros(m), np.ones(m)]), a=A1,
                lba=np.concatenate([(lo - c).ravel(), -inf]), uba=np.concatenate([inf, (hi - c).ravel()]),
                lbx=np.zeros(2 * m), ubx=np.concatenate([ubx, np.full(m, np.inf)]))
        if not lp.stats()["success"]:
            return self._split(d, cases)
        tstar = np.asarray(s1["x"]).ravel()[m:]
        feasible = tstar <= 1e-10 * scale
        rr = np.repeat(np.where(feasible, 0.0, tstar + 1e-14 * scale), R)
        # stage 2: min sum_i W_i x_i^2 - (1 + 2 W_i x_prev_i) x_i  (= -J_i + const), rows relaxed by r_i
        s2 = qp(h=ca.DM(ca.Sparsity.diag(m), 2 * W), g=-(1 + 2 * W * xp), a=ca.DM(sp2, a.ravel()),
                lba=(lo - c).ravel() - rr, uba=(hi - c).ravel() + rr, lbx=np.zeros(m), ubx=ubx)
        x = np.asarray(s2["x"]).ravel()
        if not qp.stats()["success"] or not np.all(np.isfinite(x)):
            return self._split(d, cases)
        x = np.minimum(np.maximum(x, 0.0), ubx)
        return [(float(xi), "optimal" if f else "infeasible") for xi, f in zip(x, feasible)]

    def _split(self, d: dict, cases) -> list[tuple[float, str]]:
        """A chunk on which HiGHS did not report success: its pieces of ``_PIECE`` instances
        through the batch again (the failure is normally one instance's), a failing piece one
        instance at a time."""
        if len(cases) <= _PIECE:
            return self.one_by_one(cases)
        out = []
        for k in range(0, len(cases), _PIECE):
            sl = slice(k, k + _PIECE)
            piece = cases[sl]
            block = {name: v[sl] for name, v in d.items()}
            out += self._solve_block(block, piece)
        return out

    def one_by_one(self, cases) -> list[tuple[float, str]]:
        self.n_fallback += 1
        return [self.single.solve(*p) for p in cases]
