"""The one ctypes binding of CasADi's generated C API: :class:`CasadiFunction`, used by every loader of
a generated CasADi function (the QPs, the TOPP NLP); :meth:`opvc_codegen.artifacts.Loaded.function`
makes one from a loaded library.
"""

from __future__ import annotations

import ctypes
import os
import weakref

import numpy as np

from .errors import REGENERATE, CodegenError


class CasadiFunction:
    """A function of CasADi's generated C API in a loaded library, bound once to its own buffers.

    CasADi's code generator exports, for a function ``<name>``: ``<name>(arg, res, iw, w, mem)``,
    ``<name>_work`` (the sizes of ``arg``, ``res``, ``iw``, ``w``), ``<name>_n_in``/``_n_out``,
    ``<name>_sparsity_in``/``_out`` (compressed column nrow, ncol, colind[ncol+1], row[nnz], or
    nrow, ncol, 1 for a dense pattern),
    ``<name>_incref``/``_decref`` and ``<name>_checkout``/``_release`` (a memory slot). Every input
    and output must be dense; :attr:`inputs` and :attr:`outputs` are float64 buffers of their
    nonzeros (column-major), owned by this object and never reallocated, so :meth:`__call__` is one
    foreign call with pre-built arguments (ctypes releases the GIL). One instance per thread.

    Memory: by default the instance holds one reference and one memory slot for its lifetime
    (the QPs: stateless, the slot is 0). ``per_call_memory=True`` takes both around every call, as
    CasADi's own wrappers do: a function whose memory is a solver object (the TOPP's fatrop,
    ``CASADI_MAX_NUM_THREADS`` = 1 slot) then starts every call from a fresh one and holds no slot
    between calls."""

    def __init__(self, lib: ctypes.CDLL, name: str, path: os.PathLike | str | None = None, *,
                 per_call_memory: bool = False):
        self.name = name
        self._where = where = f"library {path}: {name}" if path is not None else name
        try:
            fn, work, checkout, incref = (lib[name], lib[f"{name}_work"], lib[f"{name}_checkout"],
                                          lib[f"{name}_incref"])
            release, decref = lib[f"{name}_release"], lib[f"{name}_decref"]
            self.in_shapes = _shapes(lib, name, "in", where)
            self.out_shapes = _shapes(lib, name, "out", where)
        except AttributeError as exc:
            raise CodegenError(f"{where} is not a generated CasADi function ({exc}; stale or foreign "
                               f"library): run `{REGENERATE}`") from None
        ll = ctypes.c_longlong
        work.restype = ctypes.c_int
        sz = [ll() for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sz)
        self.inputs = tuple(np.zeros(r * c) for r, c in self.in_shapes)
        self.outputs = tuple(np.zeros(r * c) for r, c in self.out_shapes)
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64)  # casadi_int: long long
        self._w = np.zeros(max(sz_w, 1))
        self._arg = (ctypes.c_void_p * max(sz_arg, len(self.inputs)))(*[b.ctypes.data for b in self.inputs])
        self._res = (ctypes.c_void_p * max(sz_res, len(self.outputs)))(*[b.ctypes.data for b in self.outputs])
        checkout.restype = ctypes.c_int
        incref.restype = release.restype = decref.restype = None
        release.argtypes = [ctypes.c_int]
        fn.restype = ctypes.c_int
        self._fn = fn
        buffers = (ctypes.c_void_p(ctypes.addressof(self._arg)), ctypes.c_void_p(ctypes.addressof(self._res)),
                   ctypes.c_void_p(self._iw.ctypes.data), ctypes.c_void_p(self._w.ctypes.data))
        if per_call_memory:
            self._memory = (checkout, release, incref, decref)
            self._buffers = buffers
            return
        self._memory = None
        mem = _checkout(checkout, incref, decref, where)
        # the slot is returned and the reference dropped when this object is collected
        self._done = weakref.finalize(self, _release, release, decref, mem)
        self._args = (*buffers, ctypes.c_int(mem))

    def check_inputs(self, sizes: tuple[int, ...]) -> None:
        """A one-line :class:`CodegenError` unless the inputs have these numbers of entries."""
        have = tuple(r * c for r, c in self.in_shapes)
        if have != tuple(sizes):
            raise CodegenError(f"{self.name} has input sizes {have}, expected {tuple(sizes)} (stale or "
                               f"foreign library): run `{REGENERATE}`")

    def __call__(self) -> int:
        """Evaluate with the inputs in :attr:`inputs`; the results land in :attr:`outputs`. Returns
        the C function's status (0: success)."""
        if self._memory is None:
            return self._fn(*self._args)
        checkout, release, incref, decref = self._memory
        mem = _checkout(checkout, incref, decref, self._where)
        try:
            return self._fn(*self._buffers, mem)
        finally:
            _release(release, decref, mem)


def _checkout(checkout, incref, decref, where: str) -> int:
    """A reference and a memory slot of the function (a one-line error when none is free)."""
    incref()
    mem = int(checkout())
    if mem < 0:
        decref()
        raise CodegenError(f"{where}: no free memory slot (all of CasADi's CASADI_MAX_NUM_THREADS "
                           "are in use)")
    return mem


def _release(release, decref, mem: int) -> None:
    release(mem)
    decref()


def _shapes(lib: ctypes.CDLL, name: str, side: str, where: str) -> tuple[tuple[int, int], ...]:
    """(nrow, ncol) of every input (``side`` "in") or output ("out"); only dense ones are bound."""
    ll = ctypes.c_longlong
    count = lib[f"{name}_n_{side}"]
    count.restype = ll
    sp = lib[f"{name}_sparsity_{side}"]
    sp.restype = ctypes.POINTER(ll)
    sp.argtypes = [ll]
    shapes = []
    for i in range(int(count())):
        s = sp(i)
        nrow, ncol = int(s[0]), int(s[1])
        # compact form of a dense pattern: (nrow, ncol, 1); else colind starts with 0
        if int(s[2]) != 1 and int(s[2 + ncol]) != nrow * ncol:
            raise CodegenError(f"{where} {side}put {i} is sparse ({nrow}x{ncol}); only dense "
                               "inputs and outputs are bound")
        shapes.append((nrow, ncol))
    return tuple(shapes)
