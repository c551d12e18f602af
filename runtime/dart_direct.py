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

The realistic plant (issue 8) runs in C too: :class:`DirectPlant` is the whole
:meth:`RobotPlant.step <opvc_runtime.plant.RobotPlant.step>` — the delay FIFO with its ``tau_hold``
priming, clipping and the saturation count, the explicit friction τ_f(q̇_k) with F_c tanh(q̇/v_s) or
sign, and the armature solve (B + J) q̈ = τ − C − G from DART's own ``Skeleton::getMassMatrix`` and
``getCoriolisAndGravityForces`` (Eigen objects read in place, their size checked and their values
compared with the binding's at binding) — and :meth:`DirectPlant.run` is step_engine.run's general
loop (measurement with noise and dropout from draws made ahead, the kernel, the plant). Bit for bit:
the tanh is numpy's own float64 loop (its SIMD tanh differs from libm's in the last bit on about a
quarter of the arguments), taken from the ``np.tanh`` ufunc object, and the solve is the LAPACK
``dgesv`` that ``np.linalg.solve`` calls (numpy's bundled OpenBLAS), both checked against numpy on
probe values at load; the C is compiled with -std=c99 (no FMA contraction), so every other
operation is numpy's IEEE one in numpy's order (tests/test_dart_direct.py: steps, and whole
experiment runs with noise and dropout, against the Python path on the dartpy calls).

The ``Skeleton*`` is read from the dartpy object (pybind11's simple instance layout: the value
pointer right after the object header, equal to the pointer its ``shared_ptr`` holder keeps).
Everything is checked before the first call into DART, and any mismatch (another dartpy build, a
symbol not exported, no C compiler) makes :func:`direct_skeleton` return None with the reason in
:func:`unavailable_reason`; the callers then use the dartpy calls (and :func:`direct_plant` returns
None where numpy's tanh loop or dgesv cannot be reached: the plant's Python step on the C skeleton).
"""

from __future__ import annotations

import contextlib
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
    "_ZNK4dart8dynamics8Skeleton13getMassMatrixEv",
    "_ZNK4dart8dynamics8Skeleton27getCoriolisAndGravityForcesEv",
)
MAXDOF = 64
_vp = ctypes.c_void_p


class _Dart(ctypes.Structure):
    """ctypes mirror of ``opvc_dart`` (checked against the C ``sizeof`` at load)."""

    _fields_ = [("skel", _vp), ("dof", _vp * MAXDOF), ("n", ctypes.c_longlong), ("h", ctypes.c_double),
                ("fwd", _vp), ("int_v", _vp), ("int_q", _vp), ("set_force", _vp), ("get_q", _vp),
                ("get_dq", _vp)]


class _Plant(ctypes.Structure):
    """ctypes mirror of ``opvc_plant`` (the realistic plant's parameters and buffers)."""

    #: the array pointers (set from :func:`direct_plant`'s arrays of the same names)
    BUFFERS = ("tau_max", "inv_tau_max", "fv", "fc", "vs_div", "vs_pos", "arm", "fifo", "fstate", "tau_hold",
               "tau", "tau_f", "due", "force", "B", "x", "th", "ipiv", "count")
    _fields_ = [(k, ctypes.c_longlong) for k in ("n", "delay", "friction", "tanh_on", "armature")] + [
        (k, _vp) for k in BUFFERS + ("mass", "cg", "gesv", "tanh_loop", "tanh_data")]


class _Sensor(ctypes.Structure):
    """ctypes mirror of ``opvc_sensor`` (a block of noise and dropout draws)."""

    _fields_ = [("active", ctypes.c_longlong), ("sq", ctypes.c_double), ("sdq", ctypes.c_double),
                ("drop", ctypes.c_double), ("zq", _vp), ("zdq", _vp), ("u", _vp),
                ("dropped", ctypes.c_longlong)]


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
        lib.opvc_plant_size.restype = ctypes.c_longlong
        lib.opvc_sensor_size.restype = ctypes.c_longlong
        if lib.opvc_plant_size() != ctypes.sizeof(_Plant) or lib.opvc_sensor_size() != ctypes.sizeof(_Sensor):
            raise OSError("opvc_plant / opvc_sensor layout mismatch")
        lib.opvc_plant_dyn.restype = ctypes.c_int
        lib.opvc_plant_dyn.argtypes = [_vp, _vp, _vp, _vp]
        lib.opvc_plant_tanh.restype = None
        lib.opvc_plant_tanh.argtypes = [_vp, _vp, _vp, ctypes.c_longlong]
        lib.opvc_plant_step.restype = ctypes.c_int
        lib.opvc_plant_step.argtypes = [_vp, _vp, _vp, _vp, _vp, _vp]
        lib.opvc_plant_run.restype = None
        lib.opvc_plant_run.argtypes = [_vp, _vp, _vp, _vp, ctypes.c_longlong, ctypes.c_longlong, _vp,
                                       ctypes.c_longlong, ctypes.c_longlong, ctypes.c_longlong,
                                       ctypes.c_longlong, _vp, _vp, _vp, _vp, _vp, _vp, _vp,
                                       ctypes.c_int, ctypes.c_int, _vp]
    except OSError as exc:
        _state["error"] = str(exc)
        return None
    _state["lib"], _state["fns"] = lib, fns
    return lib, fns


def _tanh_loop() -> tuple[int, int]:
    """(address, data) of the inner loop ``np.tanh`` runs on float64 (numpy's own SIMD tanh,
    which differs from libm's ``tanh`` in the last bit on about a quarter of the arguments), read
    from the ufunc object (numpy's ``PyUFuncObject``: header, nin, nout, nargs, identity,
    functions, data, ntypes, reserved, name, types); OSError if it does not look like that."""
    u = np.tanh
    base, head, p = id(u), object.__basicsize__, ctypes.sizeof(_vp)
    nin, nout, nargs, _ = (ctypes.c_int * 4).from_address(base + head)
    functions = _vp.from_address(base + head + 16).value
    data = _vp.from_address(base + head + 16 + p).value
    ntypes = ctypes.c_int.from_address(base + head + 16 + 2 * p).value
    name = ctypes.c_char_p.from_address(base + head + 24 + 2 * p).value
    types = _vp.from_address(base + head + 24 + 3 * p).value
    if (nin, nout, nargs, name) != (1, 1, 2, b"tanh") or not functions or not types or ntypes != len(u.types):
        raise OSError("numpy's tanh ufunc is not in the expected layout")
    num = np.dtype(np.float64).num
    codes = ctypes.string_at(types, 2 * ntypes)
    for i in range(ntypes):  # the first float64 loop: the one numpy's type resolution picks
        if codes[2 * i] == num and codes[2 * i + 1] == num:
            fn = _vp.from_address(functions + i * p).value
            dat = _vp.from_address(data + i * p).value if data else None
            if not fn:
                break
            return fn, dat or 0
    raise OSError("numpy's tanh ufunc has no float64 loop")


def _gesv() -> int:
    """Address of the LAPACK ``dgesv`` numpy.linalg.solve calls (numpy's bundled OpenBLAS,
    ILP64 with the ``scipy_`` prefix and ``64_`` suffix); OSError if not found."""
    import glob
    import os

    libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in sorted(glob.glob(os.path.join(libs, "libscipy_openblas64_*.so"))):
        dl = ctypes.CDLL(path)
        if hasattr(dl, "scipy_dgesv_64_"):
            return ctypes.cast(dl.scipy_dgesv_64_, _vp).value
    raise OSError("numpy's OpenBLAS (scipy_dgesv_64_) not found")


def _extras(lib) -> tuple[int, int, int] | None:
    """(tanh loop, its data, dgesv) for the realistic plant in C, each checked bit for bit against
    ``np.tanh`` / ``np.linalg.solve`` on probe values; None (reason in ``_state["extra_error"]``)."""
    if "extras" in _state:
        return _state["extras"]
    try:
        fn, dat = _tanh_loop()
        gesv = _gesv()
        p = _Plant()
        p.tanh_loop, p.tanh_data, p.gesv = fn, dat, gesv
        x = np.concatenate([np.linspace(-25.0, 25.0, 4001), np.random.default_rng(7).standard_normal(4001) * 3])
        y = np.empty_like(x)
        lib.opvc_plant_tanh(ctypes.addressof(p), x.ctypes.data, y.ctypes.data, x.size)
        if not np.array_equal(y, np.tanh(x)):
            raise OSError("numpy's tanh loop called from C differs from np.tanh")
        rng = np.random.default_rng(11)
        for n in (1, 3, 7, 9):
            A = rng.standard_normal((n, n)) + n * np.eye(n)
            b = rng.standard_normal(n)
            a_f, x_f = np.asfortranarray(A), b.copy()
            ipiv, info = np.zeros(n, np.int64), ctypes.c_longlong(0)
            nn, one = ctypes.c_longlong(n), ctypes.c_longlong(1)
            ctypes.CFUNCTYPE(None, *[_vp] * 8)(gesv)(
                ctypes.addressof(nn), ctypes.addressof(one), a_f.ctypes.data, ctypes.addressof(nn),
                ipiv.ctypes.data, x_f.ctypes.data, ctypes.addressof(nn), ctypes.addressof(info))
            if info.value != 0 or not np.array_equal(x_f, np.linalg.solve(A, b)):
                raise OSError("dgesv called from C differs from np.linalg.solve")
    except OSError as exc:
        _state["extra_error"] = str(exc)
        _state["extras"] = None
        return None
    _state["extras"] = (fn, dat, gesv)
    return _state["extras"]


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


@contextlib.contextmanager
def _probe_state(skel, n: int):
    """``skel`` at a distinctive state (q, q̇) (yielded) for comparing what C reads with what the
    binding returns; then the skeleton's own state is put back exactly."""
    q0, dq0 = skel.getPositions(), skel.getVelocities()
    probe_q, probe_dq = np.linspace(-0.9, 1.3, n), np.linspace(2.1, -0.7, n)
    try:
        skel.setPositions(probe_q)
        skel.setVelocities(probe_dq)
        yield probe_q, probe_dq
    finally:
        skel.setPositions(q0)
        skel.setVelocities(dq0)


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
    q, dq = np.empty(direct.n), np.empty(direct.n)
    with _probe_state(skel, direct.n) as (probe_q, probe_dq):
        direct.get(q, dq)
    if not (np.array_equal(q, probe_q) and np.array_equal(dq, probe_dq)):
        return None
    return direct


class DirectPlant:
    """:meth:`RobotPlant.step <opvc_runtime.plant.RobotPlant.step>` in C on a bound skeleton: the
    delay FIFO (primed with ``tau_hold`` or the first command), clipping to ±tau_max with the
    saturation count, the explicit friction torque τ_f(q̇_k) (tanh through numpy's own loop), the
    armature solve (B + J) q̈ = τ − C − G (DART's B and C + G, numpy's LAPACK dgesv) and the DART
    step: the same operations in the same order as the Python code, bit for bit
    (tests/test_dart_direct.py). Built by :func:`direct_plant` on the plant's own buffers, which
    the C code reads and writes in place (the plant's state is the same whichever side stepped).
    """

    def __init__(self, direct: DirectSkeleton, p: _Plant, keep: dict) -> None:
        self.direct, self._p, self._keep = direct, p, keep
        self._lib = direct._lib
        self.dptr, self.ptr = direct.ptr, ctypes.addressof(p)
        self._out = (ctypes.c_longlong * 4)()

    def step(self, cmd: np.ndarray, dq0: np.ndarray, q: np.ndarray, dq: np.ndarray) -> int:
        """One step under the command ``cmd`` from velocity ``dq0`` into ``q``, ``dq`` (float64
        (n,), C-contiguous, not checked): 1 saturated, 0 not, < 0 an error (``opvc_plant_step``:
        -1 non-finite command, -2 non-finite torque due, -3 non-finite state, -4 singular B + J,
        -5 DART's B or C + G of another size)."""
        return self._lib.opvc_plant_step(self.dptr, self.ptr, cmd.ctypes.data, dq0.ctypes.data,
                                         q.ctypes.data, dq.ctypes.data)

    def run(self, kernel, loop: int, i0: int, i1: int, trace: np.ndarray, cols: tuple[int, int, int],
            q: np.ndarray, dq: np.ndarray, qm: np.ndarray, dqm: np.ndarray, sensor: _Sensor,
            stop: tuple[int, int]) -> tuple[int, int, int, int]:
        """Steps i0 <= i < i1 of the closed loop with a compiled step ``kernel`` (``<kernel>_row``,
        ``loop`` its ``opvc_step_loop``), the trace's (tau, tau_applied, saturated) columns
        ``cols``, the kernel's measurement blocks q, dq (true) and qm, dqm (measured, from the
        ``sensor`` block, row i - i0): (steps taken, last i, last event, plant error or 0)."""
        k = ctypes.cast(kernel, _vp).value
        scratch = self._keep.setdefault("next", (np.empty(q.size), np.empty(q.size)))
        self._lib.opvc_plant_run(self.dptr, self.ptr, k, loop, int(i0), int(i1), trace.ctypes.data,
                                 trace.shape[1], *map(int, cols), q.ctypes.data, dq.ctypes.data,
                                 qm.ctypes.data, dqm.ctypes.data, scratch[0].ctypes.data,
                                 scratch[1].ctypes.data, ctypes.addressof(sensor), int(stop[0]),
                                 int(stop[1]), self._out)
        return tuple(int(v) for v in self._out)


def direct_plant(direct: DirectSkeleton | None, *, tau_max: np.ndarray, friction, armature: np.ndarray,
                 delay: int, buffers: dict) -> DirectPlant | None:
    """The plant step in C on ``direct`` (see :class:`DirectPlant`), or None where it is not
    possible (no direct skeleton; friction with v_s > 0 or armature without numpy's tanh loop /
    dgesv reachable, or DART's B / C + G not readable as Eigen objects of size n). ``friction``:
    the :class:`~opvc_codegen.model.JointFriction`; ``buffers``: the plant's arrays ``fifo``
    (delay, n), ``fstate`` int64 (3,), ``tau_hold``, ``tau``, ``tau_f`` (n,), ``count`` int64 (2,)."""
    if direct is None:
        return None
    lib, fns = _load()
    n = direct.n
    vs = np.asarray(friction.coulomb_velocity, float)
    tanh_on = bool(friction.active and vs.any())
    arm_on = bool(np.any(armature))
    p = _Plant()
    if tanh_on or arm_on:
        extras = _extras(lib)
        if extras is None:
            return None
        p.tanh_loop, p.tanh_data, p.gesv = extras
    keep = {
        "tau_max": np.ascontiguousarray(tau_max, float), "inv_tau_max": 1.0 / np.asarray(tau_max, float),
        "fv": np.ascontiguousarray(friction.viscous, float), "fc": np.ascontiguousarray(friction.coulomb, float),
        "vs_div": np.where(vs > 0, vs, 1.0), "vs_pos": (vs > 0).astype(float),
        "arm": np.ascontiguousarray(armature, float), "due": np.zeros(n), "force": np.zeros(n),
        "B": np.zeros(n * n), "x": np.zeros(n), "th": np.zeros(n), "ipiv": np.zeros(n, np.int64),
        **buffers,
    }
    for k, v in keep.items():
        want = np.dtype(np.int64 if k in ("fstate", "count", "ipiv") else np.float64)
        if v.dtype != want or not v.flags.c_contiguous:
            raise ValueError(f"direct_plant: buffer {k} must be a C-contiguous {want} array, got {v.dtype}")
    p.n, p.delay, p.friction = n, int(delay), int(bool(friction.active))
    p.tanh_on, p.armature = int(tanh_on), int(arm_on)
    for k in _Plant.BUFFERS:
        setattr(p, k, keep[k].ctypes.data)
    p.mass, p.cg = fns[8], fns[9]
    if arm_on:  # DART's B and C + G read as Eigen objects equal the binding's, on a distinctive state
        B, cg = np.zeros(n * n), np.zeros(n)
        skel = direct._skel
        with _probe_state(skel, n):
            rc = lib.opvc_plant_dyn(direct.ptr, ctypes.addressof(p), B.ctypes.data, cg.ctypes.data)
            ok = (rc == 0 and np.array_equal(B.reshape(n, n, order="F"), skel.getMassMatrix())
                  and np.array_equal(cg, skel.getCoriolisAndGravityForces()))
        if not ok:
            return None
    return DirectPlant(direct, p, keep)


def sensor_block(active: bool, sq: float, sdq: float, drop: float, zq: np.ndarray | None,
                 zdq: np.ndarray | None, u: np.ndarray | None) -> tuple[_Sensor, tuple]:
    """The ``opvc_sensor`` structure over a block of draws (None: that stream is not drawn), and
    the arrays it points to (keep them alive while it is used)."""
    s = _Sensor()
    s.active, s.sq, s.sdq, s.drop = int(bool(active)), float(sq), float(sdq), float(drop)
    arrays = tuple(np.ascontiguousarray(a, float) if a is not None else None for a in (zq, zdq, u))
    s.zq, s.zdq, s.u = (a.ctypes.data if a is not None else None for a in arrays)
    return s, arrays
