"""``OpvcSolver``: the generated explicit OPVC QP solver (33)-(36) called through ctypes.

All buffers (inputs, outputs, casadi ``arg``/``res`` pointer arrays and work arrays sized by the
generated ``opvc_qp_N<N>_work``) are allocated once in the constructor; ``solve`` validates shapes,
copies the inputs into the buffers and makes one foreign call (ctypes releases the GIL).  One
instance must not be shared between threads (its buffers are); the C function itself is reentrant,
so one instance per thread runs truly in parallel.

NaN/inf inputs and negative weights are not Python errors: they reach the C code, which returns
``(0.0, "invalid_input")``, exactly like :class:`ReferenceOpvcSolver`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from opvc_codegen.errors import CodegenError, InputShapeError
from opvc_codegen.defaults import N_JOINTS, OPVC_N
from opvc_codegen.qp import STATUS_NAMES, ReferenceOpvcSolver


__all__ = ["OpvcSolver", "ReferenceOpvcSolver"]

_STATUS = tuple(STATUS_NAMES[i] for i in range(3))
_ND = np.ndarray
_F64 = np.dtype(np.float64)
_OK_KINDS = "fiu"


class OpvcSolver:
    """``OpvcSolver(N=5, n=7).solve(a, c, w, x_prev, tau_min, tau_max) -> (x, status)``.

    ``a``, ``c``: (N, n); ``w``: (N,); ``x_prev``: scalar; ``tau_min``, ``tau_max``: (n,); real numeric
    arrays (or nested sequences).  ``status`` in {"optimal", "infeasible", "invalid_input"}.
    ``n``: the robot's joint count (the QP of n = 7, N = 5 is committed in ``generated/``; any other
    is generated on first use into the build cache, :func:`opvc_codegen.codegen.qp_source_dir`).
    ``library`` overrides the shared library (default: built from ``opvc_generated`` on first use)."""

    def __init__(self, N: int = OPVC_N, library: str | Path | None = None, n: int = N_JOINTS):
        from opvc_codegen import codegen

        if isinstance(N, bool) or int(N) != N or N < 1:
            raise InputShapeError(f"N must be a positive integer, got {N!r}")
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise InputShapeError(f"n (joints) must be a positive integer, got {n!r}")
        self.N = N = int(N)
        self.n = nj = int(n)
        # the one loader: builds into the cache, checks the exported symbols and the library's
        # formulation hash against manifest.json (no symbolic work, no casadi)
        loaded = codegen.load_qp(N, False, nj, library)
        self.library_path = loaded.path
        self._f = f = loaded.function()
        f.check_inputs((nj * N, nj * N, N, 1, nj, nj))
        self._shapes = {"a": (N, nj), "c": (N, nj), "w": (N,), "tau_min": (nj,), "tau_max": (nj,)}
        # row-major (N, n) views of the flat inputs: entry (k, j) is a[k·n + j], the QP's layout
        a, c, self._w, self._xp, self._tmin, self._tmax = f.inputs
        self._a, self._c = a.reshape(N, nj), c.reshape(N, nj)
        self._x, self._st = f.outputs

    def _put(self, dst: np.ndarray, src, name: str) -> None:
        if type(src) is not np.ndarray:
            try:
                src = np.asarray(src)
            except (TypeError, ValueError) as exc:
                raise InputShapeError(f"{name} must be a real array of shape {dst.shape}: {exc}") from None
        if src.shape != dst.shape:
            raise InputShapeError(f"{name} must have shape {dst.shape}, got {src.shape}")
        if src.dtype.kind not in _OK_KINDS:
            raise InputShapeError(f"{name} must be a real numeric array (float or int), got dtype {src.dtype}")
        dst[...] = src

    def solve(self, a, c, w, x_prev, tau_min, tau_max) -> tuple[float, str]:
        """Solve (33)-(36); see :mod:`opvc_codegen.qp` for the exact semantics."""
        sa, sw, sj = self._a.shape, self._w.shape, self._tmin.shape
        if (type(a) is _ND and type(c) is _ND and type(w) is _ND and type(tau_min) is _ND and type(tau_max) is _ND
                and a.dtype is _F64 and c.dtype is _F64 and w.dtype is _F64 and tau_min.dtype is _F64
                and tau_max.dtype is _F64 and a.shape == sa and c.shape == sa and w.shape == sw
                and tau_min.shape == sj and tau_max.shape == sj):
            # fast path: float64 arrays of the right shapes
            self._a[...] = a
            self._c[...] = c
            self._w[...] = w
            self._tmin[...] = tau_min
            self._tmax[...] = tau_max
        else:
            put = self._put
            put(self._a, a, "a")
            put(self._c, c, "c")
            put(self._w, w, "w")
            put(self._tmin, tau_min, "tau_min")
            put(self._tmax, tau_max, "tau_max")
        if type(x_prev) is float or type(x_prev) is int:
            self._xp[0] = x_prev
        else:
            xp = np.asarray(x_prev)
            if xp.shape not in ((), (1,)) or xp.dtype.kind not in _OK_KINDS:
                raise InputShapeError(f"x_prev must be a real scalar, got shape {xp.shape} dtype {xp.dtype}")
            self._xp[0] = xp.reshape(())
        rc = self._f()
        if rc != 0:  # cannot happen for this function; be explicit rather than return garbage
            raise CodegenError(f"generated OPVC QP solver returned error code {rc}")
        return float(self._x[0]), _STATUS[int(self._st[0])]
