"""DART's skeleton stepped from C: the plant's per-step calls without the Python binding in between.

One 1 kHz plant step through dartpy is six binding calls (``setForces``, ``computeForwardDynamics``,
``integrateVelocities``, ``integratePositions``, ``getPositions``, ``getVelocities``): about 6 µs
of argument conversion and array allocation around DART's own ≈ 8 µs of forward dynamics. The
dartpy module exports DART's C++ symbols, so a small C helper (:data:`C_SOURCE`, compiled with the
system compiler into the build cache on first use) calls the very same member functions
directly: ``DegreeOfFreedom::setForce`` per DOF (what ``MetaSkeleton::setForces`` loops over),
``Skeleton::computeForwardDynamics``, ``Skeleton::integrateVelocities``,
``Skeleton::integratePositions``, ``DegreeOfFreedom::getPosition`` / ``getVelocity`` (what
``getPositions`` / ``getVelocities`` loop over). Same code, same order, same numbers, bit for bit
(tests/test_dart_direct.py). :meth:`DirectSkeleton.run` also runs a compiled step kernel
(``<kernel>_row`` of the generated step library) and the plant in one C loop, so a whole closed-loop
run is one foreign call.

The ``Skeleton*`` is read from the dartpy object (pybind11's simple instance layout: the value
pointer right after the object header, equal to the pointer its ``shared_ptr`` holder keeps).
Everything is checked before the first call into DART, and any mismatch (another dartpy build, a
symbol not exported, no C compiler) makes :func:`direct_skeleton` return None with the reason in
:func:`unavailable_reason`; the callers then use the dartpy calls.
"""

from __future__ import annotations

import ctypes
import os
import tempfile
from pathlib import Path

import numpy as np

#: The C helper. Member functions are called through plain C function pointers with ``this`` as
#: the first argument (Itanium C++ ABI, x86-64 and aarch64 Linux).
C_SOURCE = r"""
/* opvc_dart_direct: DART's skeleton stepped from C (runtime/dart_direct.py). */
typedef void (*opvc_fv)(void *);
typedef void (*opvc_fvd)(void *, double);
typedef double (*opvc_gd)(const void *);
typedef void *(*opvc_getdof)(void *, unsigned long);
typedef unsigned long (*opvc_ndofs)(const void *);
typedef int (*opvc_row)(void *, long long);
#define OPVC_DART_MAXDOF 64

typedef struct {
    void *skel;
    void *dof[OPVC_DART_MAXDOF];
    long long n;
    double h;
    opvc_fv fwd;
    opvc_fvd int_v, int_q, set_force;
    opvc_gd get_q, get_dq;
} opvc_dart;

long long opvc_dart_size(void) { return (long long)sizeof(opvc_dart); }

/* fns: computeForwardDynamics, integrateVelocities, integratePositions, DegreeOfFreedom::setForce,
   ::getPosition, ::getVelocity, Skeleton::getDof(size_t), Skeleton::getNumDofs. 0 or < 0. */
int opvc_dart_bind(opvc_dart *d, void *skel, void *const *fns, long long n, double h) {
    long long k;
    if (n < 1 || n > OPVC_DART_MAXDOF) return -1;
    if ((long long)((opvc_ndofs)fns[7])(skel) != n) return -2;
    d->skel = skel;
    d->n = n;
    d->h = h;
    d->fwd = (opvc_fv)fns[0];
    d->int_v = (opvc_fvd)fns[1];
    d->int_q = (opvc_fvd)fns[2];
    d->set_force = (opvc_fvd)fns[3];
    d->get_q = (opvc_gd)fns[4];
    d->get_dq = (opvc_gd)fns[5];
    for (k = 0; k < n; ++k) {
        d->dof[k] = ((opvc_getdof)fns[6])(skel, (unsigned long)k);
        if (!d->dof[k]) return -3;
    }
    return 0;
}

void opvc_dart_get(const opvc_dart *d, double *q, double *dq) {
    long long k;
    for (k = 0; k < d->n; ++k) {
        q[k] = d->get_q(d->dof[k]);
        dq[k] = d->get_dq(d->dof[k]);
    }
}

/* one step of length h under the joint forces tau, then the new state into q, dq */
void opvc_dart_step(const opvc_dart *d, const double *tau, double *q, double *dq) {
    long long k;
    for (k = 0; k < d->n; ++k) d->set_force(d->dof[k], tau[k]);
    d->fwd(d->skel);
    d->int_v(d->skel, d->h);
    d->int_q(d->skel, d->h);
    opvc_dart_get(d, q, dq);
}

/* The closed loop of step_engine.run's direct path: for i < n_max, ev = kernel(loop, i); stop
   before the plant on stop1/stop2; the plant steps under cmd and writes q, dq (the kernel's
   measurement block); stop after it on any other nonzero event. out = [steps, i, ev]. */
void opvc_dart_run(const opvc_dart *d, opvc_row kernel, void *loop, long long n_max, const double *cmd,
                   double *q, double *dq, int stop1, int stop2, long long *out) {
    long long i, n = 0;
    int ev = 0;
    for (i = 0; i < n_max; ++i) {
        ev = kernel(loop, i);
        if (ev && (ev == stop1 || ev == stop2)) break;
        opvc_dart_step(d, cmd, q, dq);
        n = i + 1;
        if (ev) break;
    }
    if (i == n_max) i = n_max - 1; /* Python's for-loop index after a full loop (-1 if none) */
    out[0] = n;
    out[1] = i;
    out[2] = ev;
}
"""

#: DART symbols, in the order of ``opvc_dart_bind``'s ``fns``.
SYMBOLS = (
    "_ZN4dart8dynamics8Skeleton22computeForwardDynamicsEv",
    "_ZN4dart8dynamics8Skeleton19integrateVelocitiesEd",
    "_ZN4dart8dynamics8Skeleton18integratePositionsEd",
    "_ZN4dart8dynamics15DegreeOfFreedom8setForceEd",
    "_ZNK4dart8dynamics15DegreeOfFreedom11getPositionEv",
    "_ZNK4dart8dynamics15DegreeOfFreedom11getVelocityEv",
    "_ZN4dart8dynamics8Skeleton6getDofEm",
    "_ZNK4dart8dynamics8Skeleton10getNumDofsEv",
)
MAXDOF = 64
_vp = ctypes.c_void_p


class _Dart(ctypes.Structure):
    """ctypes mirror of ``opvc_dart`` (checked against the C ``sizeof`` at load)."""

    _fields_ = [("skel", _vp), ("dof", _vp * MAXDOF), ("n", ctypes.c_longlong), ("h", ctypes.c_double),
                ("fwd", _vp), ("int_v", _vp), ("int_q", _vp), ("set_force", _vp), ("get_q", _vp),
                ("get_dq", _vp)]


_state: dict = {}  # "lib", "fns" once loaded, or "error": why not


def _build() -> Path:
    """The helper's shared library in the build cache (the artifacts' cache-key rule)."""
    import subprocess

    from opvc_codegen.artifacts import CFLAGS, cache_key, cache_root, compiler_identity, find_compiler

    cc = find_compiler()
    files = {"opvc_dart_direct.c": C_SOURCE.encode()}
    out_dir = cache_root() / cache_key(files, list(CFLAGS), compiler_identity(cc))
    lib = out_dir / "libopvc_dart_direct.so"
    if lib.is_file():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".build-") as td:
        src = Path(td, "opvc_dart_direct.c")
        src.write_text(C_SOURCE)
        tmp = Path(td, lib.name)
        proc = subprocess.run([cc, *CFLAGS, "-o", str(tmp), str(src)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise OSError(f"compiling the DART helper failed: {proc.stderr.strip()[-500:]}")
        os.replace(tmp, lib)  # complete or absent, also with parallel builders
    return lib


def _load() -> tuple[ctypes.CDLL, tuple[int, ...]] | None:
    """(helper library, DART function addresses), or None (reason in ``_state["error"]``)."""
    if "lib" in _state:
        return _state["lib"], _state["fns"]
    if "error" in _state:
        return None
    try:
        import dartpy

        from opvc_codegen.errors import CodegenError

        dl = ctypes.CDLL(dartpy.__file__)  # the loaded module itself (same handle)
        missing = [s for s in SYMBOLS if not hasattr(dl, s)]
        if missing:
            raise OSError(f"dartpy does not export {missing[0]}")
        fns = tuple(ctypes.cast(dl[s], _vp).value for s in SYMBOLS)
        try:
            lib = ctypes.CDLL(str(_build()))
        except CodegenError as exc:  # no compiler
            raise OSError(str(exc)) from None
        lib.opvc_dart_size.restype = ctypes.c_longlong
        if lib.opvc_dart_size() != ctypes.sizeof(_Dart):
            raise OSError("opvc_dart layout mismatch")
        lib.opvc_dart_bind.restype = ctypes.c_int
        lib.opvc_dart_bind.argtypes = [_vp, _vp, _vp, ctypes.c_longlong, ctypes.c_double]
        lib.opvc_dart_get.restype = None
        lib.opvc_dart_get.argtypes = [_vp, _vp, _vp]
        lib.opvc_dart_step.restype = None
        lib.opvc_dart_step.argtypes = [_vp, _vp, _vp, _vp]
        lib.opvc_dart_run.restype = None
        lib.opvc_dart_run.argtypes = [_vp, _vp, _vp, ctypes.c_longlong, _vp, _vp, _vp, ctypes.c_int,
                                      ctypes.c_int, _vp]
    except OSError as exc:
        _state["error"] = str(exc)
        return None
    _state["lib"], _state["fns"] = lib, fns
    return lib, fns


def _skeleton_address(skel) -> int | None:
    """The C++ ``Skeleton*`` of a dartpy Skeleton, or None if its layout is not pybind11's simple
    one: [PyObject header | value pointer | shared_ptr (pointer, control block) | weakrefs |
    flags], value pointer == holder pointer, the simple-layout flag set."""
    import dartpy as dart

    if not isinstance(skel, dart.dynamics.Skeleton):
        return None
    p = ctypes.sizeof(_vp)
    head = object.__basicsize__  # PyObject_HEAD
    if type(skel).__basicsize__ != head + 5 * p:
        return None
    base = id(skel)
    value = _vp.from_address(base + head).value
    held = _vp.from_address(base + head + p).value
    ctrl = _vp.from_address(base + head + 2 * p).value
    flags = ctypes.c_uint8.from_address(base + head + 4 * p).value
    if not value or value != held or not ctrl or not flags & 0b10:  # bit 1: simple_layout
        return None
    return value


def unavailable_reason() -> str | None:
    """Why DART cannot be stepped from C in this process (None: it can)."""
    return None if _load() is not None else _state.get("error", "unknown")


class DirectSkeleton:
    """A dartpy Skeleton stepped from C with time step ``h`` (see the module docstring).
    Keeps a reference to ``skel``; the DOF pointers are fixed at binding (the structure of a
    skeleton never changes after the plant is built)."""

    def __init__(self, lib: ctypes.CDLL, skel, address: int, fns, h: float) -> None:
        self._lib, self._skel = lib, skel
        self.n = int(skel.getNumDofs())
        self.h = float(h)
        self._fns = (_vp * len(fns))(*fns)
        self._d = _Dart()
        rc = lib.opvc_dart_bind(ctypes.byref(self._d), address, self._fns, self.n, self.h)
        if rc != 0:
            raise OSError(f"binding the DART skeleton failed ({rc})")
        self.ptr = ctypes.addressof(self._d)
        self._out = (ctypes.c_longlong * 3)()

    def get(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Positions and velocities into ``q``, ``dq`` (float64 (n,), C-contiguous)."""
        self._lib.opvc_dart_get(self.ptr, q.ctypes.data, dq.ctypes.data)

    def step(self, tau: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
        """``setForces(tau)``, ``computeForwardDynamics``, ``integrateVelocities(h)``,
        ``integratePositions(h)``, then the new state into ``q``, ``dq`` (float64 (n,), C-contiguous;
        the caller's, not checked: the plant passes its own buffers). The world clock is the
        caller's."""
        self._lib.opvc_dart_step(self.ptr, tau.ctypes.data, q.ctypes.data, dq.ctypes.data)

    def run(self, kernel, loop: int, n_max: int, cmd: np.ndarray, q: np.ndarray, dq: np.ndarray,
            stop: tuple[int, int]) -> tuple[int, int, int]:
        """The closed loop with a compiled step ``kernel`` (a ctypes ``<kernel>_row`` function,
        ``loop`` the address of its ``opvc_step_loop``; ``cmd`` the command it writes, ``q``, ``dq``
        its measurement block): (steps taken, index of the last step attempted, last event)."""
        k = ctypes.cast(kernel, _vp).value
        self._lib.opvc_dart_run(self.ptr, k, loop, int(n_max), cmd.ctypes.data, q.ctypes.data,
                                dq.ctypes.data, int(stop[0]), int(stop[1]), self._out)
        n, i, ev = self._out
        return int(n), int(i), int(ev)


def direct_skeleton(skel, h: float) -> DirectSkeleton | None:
    """``skel`` (a dartpy Skeleton) bound for stepping from C, or None when that is not possible
    here (:func:`unavailable_reason`, or the object is not in the expected layout)."""
    loaded = _load()
    if loaded is None:
        return None
    address = _skeleton_address(skel)
    if address is None:
        return None
    lib, fns = loaded
    try:
        direct = DirectSkeleton(lib, skel, address, fns, h)
    except OSError:
        return None
    # the state read through the pointers is the binding's, bit for bit, on a distinctive state
    # (then the skeleton's own state is put back exactly)
    q0, dq0 = skel.getPositions(), skel.getVelocities()
    n = direct.n
    probe_q, probe_dq = np.linspace(-0.9, 1.3, n), np.linspace(2.1, -0.7, n)
    q, dq = np.empty(n), np.empty(n)
    try:
        skel.setPositions(probe_q)
        skel.setVelocities(probe_dq)
        direct.get(q, dq)
    finally:
        skel.setPositions(q0)
        skel.setVelocities(dq0)
    if not (np.array_equal(q, probe_q) and np.array_equal(dq, probe_dq)):
        return None
    return direct
