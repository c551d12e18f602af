"""``OpvcRowsSolver``: the generated robust-OPVC QP (per-row bounds, x <= x_b) through ctypes.

The problem (:func:`opvc_codegen.qp.formulation` with ``row_bounds=True, x_bound=True``)::

    maximise  x - (1/N) sum_k w_k (x_prev - x)**2                              (33)
    s.t.      lb_kj <= a_kj x + c_kj <= ub_kj,   0 <= x <= max(0, min(1, x_b))   (34)-(36)

with the semantics of :mod:`opvc_codegen.qp` (``optimal`` / ``infeasible`` = least violation over
the box / ``invalid_input``). Buffers are allocated once, as in :class:`~opvc_runtime.backend.qp_solver.
OpvcSolver`; one instance per thread.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from opvc_codegen.errors import CodegenError, InputShapeError
from opvc_codegen.defaults import N_JOINTS, OPVC_N
from opvc_codegen.qp import STATUS_NAMES, ReferenceOpvcSolver

__all__ = ["OpvcRowsSolver", "ReferenceOpvcRowsSolver"]

_STATUS = tuple(STATUS_NAMES[i] for i in range(3))


def ReferenceOpvcRowsSolver(N: int = OPVC_N) -> ReferenceOpvcSolver:
    """The independent HiGHS reference of the same problem (:class:`ReferenceOpvcSolver` with
    both options): ``.solve(a, c, w, x_prev, lb, ub, x_b)``."""
    return ReferenceOpvcSolver(N, row_bounds=True, x_bound=True)


class OpvcRowsSolver:
    """``OpvcRowsSolver(N=5).solve(a, c, w, x_prev, lb, ub, x_b) -> (x, status)``; a, c, lb, ub
    (N, 7), w (N,), x_prev and x_b scalars (x_b = inf: no extra bound)."""

    def __init__(self, N: int = OPVC_N, library: str | Path | None = None, n: int = N_JOINTS):
        from opvc_codegen import codegen

        if isinstance(N, bool) or int(N) != N or N < 1:
            raise InputShapeError(f"N must be a positive integer, got {N!r}")
        self.N = N = int(N)
        nj = int(n)  # the robot's joint count
        loaded = codegen.load_qp(N, True, nj, library)
        self.library_path = loaded.path
        self._f = f = loaded.function()
        f.check_inputs((N * nj, N * nj, N, 1, N * nj, N * nj, 1))
        shapes = {"a": (N, nj), "c": (N, nj), "w": (N,), "x_prev": (1,), "lb": (N, nj), "ub": (N, nj),
                  "x_b": (1,)}  # row-major views of the flat inputs (entry (k, j) is k·n + j)
        self._bufs = {k: b.reshape(shapes[k]) for k, b in zip(shapes, f.inputs)}
        self._x, self._st = f.outputs

    def solve(self, a, c, w, x_prev, lb, ub, x_b) -> tuple[float, str]:
        for nm, v in (("a", a), ("c", c), ("w", w), ("x_prev", x_prev), ("lb", lb), ("ub", ub), ("x_b", x_b)):
            dst = self._bufs[nm]
            src = np.asarray(v)
            if src.dtype.kind not in "fiu":
                raise InputShapeError(f"{nm} must be a real numeric array, got dtype {src.dtype}")
            if src.shape != dst.shape and not (dst.shape == (1,) and src.shape == ()):
                raise InputShapeError(f"{nm} must have shape {dst.shape if dst.size > 1 else ()}, got {src.shape}")
            dst[...] = src
        if self._f() != 0:
            raise CodegenError("generated robust-OPVC QP solver returned an error code")
        return float(self._x[0]), _STATUS[int(self._st[0])]
