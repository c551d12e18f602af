"""DART's skeleton stepped from C: the plant's per-step calls without the Python binding in between.

One 1 kHz plant step through dartpy is six binding calls (``setForces``, ``computeForwardDynamics``,
``integrateVelocities``, ``integratePositions``, ``getPositions``, ``getVelocities``): about 6 µs
of argument conversion and array allocation around DART's own ≈ 8 µs of forward dynamics. The
dartpy module exports DART's C++ symbols, so a small C helper (the template
``opvc_codegen/templates/dart_direct.c``, compiled into the build cache by ``opvc build`` or on
first use, through the artifact pipeline) calls the very same member functions directly: ``DegreeOfFreedom::setForce`` per DOF (what ``MetaSkeleton::setForces`` loops over),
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
from pathlib import Path

import numpy as np

#: The C helper (a template file, built by the artifact pipeline: one compile function and cache-key
#: rule for every library). Member functions are called through plain C function pointers with
#: ``this`` as the first argument (Itanium C++ ABI, x86-64 and aarch64 Linux).
TEMPLATE = "dart_direct.c"
LIBRARY = "opvc_dart_direct"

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


def build_library() -> tuple[Path, float]:
    """(the helper's shared library in the build cache, compile seconds or 0 when cached):
    :func:`opvc_codegen.artifacts.build_template` of :data:`TEMPLATE` (needs no dartpy).
    Raises :class:`~opvc_codegen.errors.CodegenError` (no compiler, compile error)."""
    from opvc_codegen.artifacts import build_template

    return build_template(LIBRARY, TEMPLATE)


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
            lib = ctypes.CDLL(str(build_library()[0]))
        except CodegenError as exc:  # no compiler, or it failed: the dartpy calls instead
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
