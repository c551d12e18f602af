"""The compiled 1 kHz step (generated C, ``opvc_generated/opvc_step_<robot>_<kind>.c``): its binding.

:mod:`opvc_codegen.step` generates one C function per (method, law, robot); this module
picks the library of the run's controller model (:func:`robot_of`), loads it through the one
artifact pipeline (:func:`opvc_codegen.artifacts.load`) and binds it to an offline result
(:class:`CompiledStep`: tables by pointer, no copy; parameters, state and buffers allocated once).
The closed loop that runs it (one foreign call per step that writes its output row straight into
the preallocated trace, ``<kernel>_row`` through :class:`StepLoop`) is
:mod:`opvc_runtime.simulation.loop`, with :class:`opvc_runtime.simulation.backends.CompiledBackend`;
this module does not import the simulation. :func:`tip_positions` is the forward kinematics of
the joint trace after a run (in C).

Parameters come from the run's :class:`~opvc_runtime.control.params.StepParams` (the one object the
Python reference is built from too) and its :class:`~opvc_runtime.control.controller.ControlLaw`, so
both engines use the same numbers (α/2, 1 − 1/α, the bound limits with their 1e-9 margin, ...).
"""

from __future__ import annotations

import ctypes
import weakref
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from opvc_codegen import artifacts
from opvc_codegen import step as sc
from opvc_codegen.defaults import CONTROL_DT, END_TOL, STALL_TIME
from opvc_codegen.errors import CodegenError

from opvc_runtime.control.params import StepParams, validate_params
from opvc_runtime.control.robust import theta_estimate

NJ = sc.NJ  # the Panda's; a library's own joint count is StepLibrary.lay.nj
#: the method whose step is the opvc_robust kernel with the compiled re-plan around it
#: (:mod:`opvc_runtime.control.replan_step`)
REPLAN_METHOD = "opvc_replan"
_dbl_p = ctypes.POINTER(ctypes.c_double)


class StepData(ctypes.Structure):
    """ctypes mirror of ``opvc_step_data`` (generated headers ``opvc_step_*.h``)."""

    _fields_ = [("path_n", ctypes.c_longlong), ("path_s", _dbl_p), ("path_coef", _dbl_p),
                ("prof_n", ctypes.c_longlong), ("prof_s", _dbl_p), ("prof_b", _dbl_p),
                ("prof_a", _dbl_p), ("cell_n", ctypes.c_longlong), ("cell_s", _dbl_p),
                ("cell_P", _dbl_p), ("cell_B", _dbl_p), ("n_regions", ctypes.c_longlong),
                ("regions", _dbl_p), ("w_low", ctypes.c_double), ("w_high", ctypes.c_double),
                ("delta_step", ctypes.c_double), ("par", _dbl_p), ("cell_L", _dbl_p),
                ("prof_uniform", ctypes.c_longlong), ("prof_inv_h", ctypes.c_double),
                ("look_step", ctypes.c_double), ("mask", _dbl_p)]


@dataclass
class StepLibrary:
    """The loaded step library: ctypes handle, its path and the kernels by name."""

    lib: ctypes.CDLL
    path: object
    fingerprint: str
    artifact: str = sc.ARTIFACT
    lay: sc.StepLayout = sc.layout(sc.NJ)

    @property
    def header(self) -> str:
        """Its generated header (in ``generated/``), e.g. for ``-DOPVC_STEP_HEADER=...``."""
        return f"{self.artifact}.h"

    def kernel(self, name: str):
        fn = self.lib[name]
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 4
        return fn

    def row_kernel(self, name: str):
        fn = self.lib[name + "_row"]
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_longlong]
        return fn


class StepLoop(ctypes.Structure):
    """ctypes mirror of ``opvc_step_loop`` (the loop entries ``<kernel>_row``)."""

    _fields_ = [("d", ctypes.c_void_p), ("state", ctypes.c_void_p), ("meas", ctypes.c_void_p),
                ("trace", ctypes.c_void_p), ("cmd", ctypes.c_void_p)]


@lru_cache(maxsize=16)
def load_library(artifact: str = sc.ARTIFACT, source_dir: str | None = None) -> StepLibrary:
    """Build (or find in the cache) and load a step library (:func:`opvc_codegen.step.
    artifact_name`: default the Panda's law-(18) library); a user robot's (registered by
    :func:`robot_of`) is generated on first use (:func:`opvc_codegen.step.source_dir`).
    Checks the layout sizes."""
    robot, _ = sc.parse_artifact(artifact)
    lay_ = sc.layout(sc.step_robot(robot).nj)
    loaded = artifacts.load(artifact, sc.source_dir(artifact) if source_dir is None else source_dir)
    lib = loaded.lib
    sizes = (ctypes.c_longlong * 6)()
    lay = lib[f"{artifact}_layout"]
    lay.restype = None
    lay(sizes)
    want = (lay_.NSTATE, lay_.NMEAS, lay_.NPAR, lay_.NOUT, lay_.NLOCAL, lay_.nj)
    if tuple(sizes) != want:
        raise CodegenError(f"{loaded.path}: step layout {tuple(sizes)} != {want}: {artifacts.STALE}")
    fp = lib[f"{artifact}_model_fingerprint"]
    fp.restype = ctypes.c_char_p
    return StepLibrary(lib, loaded.path, fp().decode(), artifact, lay_)


#: model_fingerprint per controller model object (id -> (weak reference, fingerprint)): a run
#: asks up to four times (which library, does it hold this model), each ~2 ms; a RobotModel is
#: not changed after it is built
_FINGERPRINTS: dict[int, tuple[weakref.ref, str]] = {}


def controller_fingerprint(robot) -> str:
    """:func:`opvc_codegen.step.model_fingerprint` of a RobotModel's dynamics, once per object."""
    key = id(robot)
    hit = _FINGERPRINTS.get(key)
    if hit is not None and hit[0]() is robot:
        return hit[1]
    fp = sc.model_fingerprint(robot.model)
    _FINGERPRINTS[key] = (weakref.ref(robot, lambda _, k=key: _FINGERPRINTS.pop(k, None)), fp)
    return fp


def robot_of(offline) -> tuple[str | None, str]:
    """(step-library robot key, "") of ``offline``'s controller model, or (None, why not): a
    built-in robot runs its committed libraries when the controller model is its nominal one
    (else the Python engine: another model than the compiled one); a user's URDF gets its own
    libraries (:func:`opvc_codegen.step.robot_key`: those of a built-in with the same
    dynamics, else generated on first use)."""
    from opvc_codegen.robot_description import urdf_path

    desc = getattr(offline.robot, "description", None)
    name = "panda" if desc is None else desc.name
    builtin = desc is None or (name in sc.BUILTIN_STEP_ROBOTS and desc.urdf_path == urdf_path(name))
    if not builtin:
        return sc.robot_key(offline.robot), ""
    if controller_fingerprint(offline.robot) != sc.step_robot(name).fingerprint:
        return None, (f"the compiled step holds the nominal {name}'s dynamics; this scenario's "
                      "controller model differs")
    return name, ""


def supports(offline, artifact: str = sc.ARTIFACT) -> tuple[bool, str]:
    """(True, "") if the compiled step ``artifact`` can run ``offline``'s controller model, else
    (False, why)."""
    lib = load_library(artifact)
    if controller_fingerprint(offline.robot) != lib.fingerprint:
        robot, _ = sc.parse_artifact(artifact)
        return False, (f"the compiled step {artifact} holds the nominal {robot}'s dynamics; this "
                       "scenario's controller model differs")
    return True, ""


def weight_intervals(offline) -> np.ndarray:
    """(n, 2) intervals [a, b] of s where w(s) of (33) is w_high: the weighted critical regions
    dilated as :func:`opvc_codegen.mvc.weighting` does (the C lookup tests a <= s <= b):
    ``offline.w_high_intervals`` where the offline result provides it."""
    regs = getattr(offline, "w_high_intervals", None)
    if regs is None:
        from opvc_codegen.mvc import DEFAULT_DILATION

        before, after = DEFAULT_DILATION
        regs = [(float(a) - before, float(b) + after) for a, b in offline.weighted_regions]
    return np.array(regs, float).reshape(-1, 2)


def _weighting_matches(offline, w_low: float, w_high: float) -> bool:
    """The interval table reproduces ``offline.weighting`` exactly on a fine grid of s (and at
    the interval ends), so a change of the offline weighting rule cannot go unnoticed."""
    iv = weight_intervals(offline)
    s = np.concatenate([np.linspace(0.0, 1.0, 20001), iv.ravel(), np.nextafter(iv.ravel(), 2.0),
                        np.nextafter(iv.ravel(), -2.0)])
    s = s[(s >= 0.0) & (s <= 1.0)]
    hit = np.zeros(s.shape, bool)
    for a, b in iv:
        hit |= (s >= a) & (s <= b)
    mine = np.where(hit, w_high, w_low)
    return bool(np.array_equal(mine, np.asarray(offline.weighting(s, w_low, w_high), float)))


def _robust_support(params) -> str | None:
    """Why the compiled opvc_robust kernel cannot run these (validated) parameters (None: it can)."""
    if params.prediction != "theta":
        return f'the compiled opvc_robust step has prediction = "theta" only (given {params.prediction!r})'
    if params.weighting not in ("online", "uniform"):
        return (f'the compiled opvc_robust step has weighting = "online" or "uniform" only (given '
                f'{params.weighting!r})')
    if int(params.N) != sc.ROBUST_N or int(params.brake_N) != sc.ROBUST_M:
        return (f"no compiled opvc_robust step for N = {params.N}, brake_N = {params.brake_N} "
                f"(generated: N = {sc.ROBUST_N}, brake_N = {sc.ROBUST_M})")
    return None


def compiled_support(offline, method: str, params=None, solver=None) -> str | None:
    """Why the compiled step cannot run this simulation (None: it can). Reasons: a method without
    compiled kernel, an OPVC horizon N that is not generated (opvc_robust: N, brake_N, prediction
    or weighting other than the generated ones), a custom QP ``solver`` object, or a controller
    model other than the compiled nominal Panda."""
    if solver is not None:
        return "a QP solver object was given (the compiled step calls the generated QP itself)"
    robot, why = robot_of(offline)
    if robot is None:
        return why
    law = offline.scenario.law if getattr(offline, "scenario", None) is not None else "computed_torque"
    if method == REPLAN_METHOD and offline.profile.grid is None:
        return "opvc_replan re-plans on the offline profile's TOPP grid; this profile has none"
    if method in (sc.ROBUST_METHOD, REPLAN_METHOD):
        why = _robust_support(validate_params(method, params))
        if why is not None:
            return why
        ok, why = supports(offline, sc.artifact_of(sc.ROBUST_METHOD, law, robot))
        return None if ok else why
    if method not in sc.STEP_METHODS:
        return f"no compiled step for method {method!r}"
    N = 0
    if sc.STEP_METHODS[method].horizon:
        params = validate_params(method, params)
        N = int(params.N)
        if N not in sc.qp_horizons():
            return f"no compiled OPVC step for N = {N} (generated: {', '.join(map(str, sc.qp_horizons()))})"
        if not _weighting_matches(offline, float(params.w_low), float(params.w_high)):
            return "the offline weighting w(s) is not the dilated-regions rule the compiled step tabulates"
    ok, why = supports(offline, sc.artifact_of(method, law, robot, N))
    return None if ok else why


def _padded(values, n: int) -> np.ndarray:
    out = np.zeros(n)
    out[:len(values)] = values
    return out


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_dbl_p)


def law_par(law, nj: int) -> dict:
    """Gains and friction compensation of a ControlLaw as run-time parameters."""
    if law.law == "computed_torque":
        return {"kq": np.full(nj, law.kp), "kd": np.full(nj, law.kd), "fric_on": 0.0}
    fr = law.friction
    return {"kq": np.asarray(law.kq, float), "kd": np.asarray(law.kd, float),
            "fric_v": np.asarray(fr.viscous, float), "fric_c": np.asarray(fr.coulomb, float),
            "fric_vs": np.asarray(fr.coulomb_velocity, float),
            "fric_comp": float(law.friction_compensation), "fric_on": float(law.compensates_friction)}


class CompiledStep:
    """The compiled step of one run: tables, parameters, state and buffers.

    ``step_params``: the run's :class:`~opvc_runtime.control.params.StepParams` (method, validated
    parameters and what derives from them: the same object the Python reference is built from);
    ``law``: the :class:`~opvc_runtime.control.controller.ControlLaw`; ``tau_plant``: the plant's
    clipping limits. ``include_friction``: F̂ in the bounds (6) and the OPVC rows (law (37) only;
    the controller's ``include_friction``). ``replan_threaded`` (opvc_replan): its plans on a thread
    of their own (the same numbers; False: inside the step, to time a step with a re-plan).
    """

    def __init__(self, offline, step_params: StepParams, law, *, tau_plant=None, end_tol: float = END_TOL,
                 n_stall: int = round(STALL_TIME / CONTROL_DT), meas_is_true: bool = True,
                 include_friction: bool = False, library: StepLibrary | None = None,
                 replan_threaded: bool = True) -> None:
        sp = step_params
        method, p = sp.method, sp.params
        kmethod = sc.ROBUST_METHOD if method == REPLAN_METHOD else method  # the kernel's method
        robust = kmethod == sc.ROBUST_METHOD
        robot, why = robot_of(offline)
        if robot is None:
            raise CodegenError(f"{why}: use engine='python' (--engine python)")
        if robust:
            why = _robust_support(p)
            if why is not None:
                raise CodegenError(f"{why}; use engine='python'")
        elif kmethod not in sc.STEP_METHODS:
            raise CodegenError(f"no compiled step for method {method!r}; use engine='python'")
        N = sp.N
        if N and not robust and N not in sc.qp_horizons():
            raise CodegenError(f"no compiled OPVC step for N = {N} (generated: "
                               f"{', '.join(map(str, sc.qp_horizons()))}); use engine='python'")
        self.lib = library or load_library(sc.artifact_of(kmethod, law.law, robot, N))
        self.lay = lay = self.lib.lay
        self.nj = lay.nj
        ok, why = supports(offline, self.lib.artifact)
        if not ok:
            raise CodegenError(f"{why}: use engine='python' (--engine python)")
        self.method, self.kernel_method, self.N, self.law, self.step_params = method, kmethod, N, law, sp
        self.name = sc.kernel_name(kmethod, law.law, N, robot)
        self.fn = self.lib.kernel(self.name)
        self.fn_row = self.lib.row_kernel(self.name)
        jp, prof = offline.joint_path, offline.profile
        self.f0 = np.asarray(jp.eval(0.0)[0], float).copy()  # f(0): the start of the path
        tb, ht = prof.tables, prof.horizon_tables()
        keep = {}
        keep["path_s"] = np.ascontiguousarray(jp.s, float)
        keep["path_coef"] = np.ascontiguousarray(jp.monomial_coefficients, float)
        keep["prof_s"] = np.ascontiguousarray(prof.s, float)
        # the run's own copies of what a re-plan rewrites (the offline profile stays as it is)
        keep["prof_b"] = np.array(prof.b, float)
        keep["prof_a"] = np.array(prof.a, float)
        keep["cell_s"] = np.ascontiguousarray(ht.s, float)
        keep["cell_P"] = np.array(ht.P, float)
        keep["cell_B"] = np.ascontiguousarray(ht.B, float)
        keep["regions"] = np.ascontiguousarray(weight_intervals(offline))
        if robust:  # the look-ahead's cell table (Γ1, dΓ1, Γ2, dΓ2) and the online-w window
            keep["cell_L"] = np.ascontiguousarray(np.stack(
                [tb.Gamma1[:-1], tb.dGamma1, tb.Gamma2[:-1], tb.dGamma2], axis=1), float)
            keep["mask"] = np.ascontiguousarray(
                sc.robust_window_mask(sp.window_lo, sp.window_hi, sc.ROBUST_M).ravel())
        par = np.zeros(lay.NPAR)
        vals = {
            "armature": np.asarray(offline.robot.model.armature, float),
            "tau_lo_b": sp.tau_lo_b, "tau_hi_b": sp.tau_hi_b, "tau_min": sp.tau_min, "tau_max": sp.tau_max,
            "tau_plant": np.asarray(offline.tau_max if tau_plant is None else tau_plant, float),
            "fric_in_bounds": float(bool(include_friction)),
            "half_alpha": sp.half_alpha, "s_guard": sp.s_guard, "terminal_stop": float(sp.terminal_stop),
            "dt": sp.dt, "least_violation": float(sp.least_violation), "k_gamma": sp.k_gamma,
            "sdot_r_min": sp.sdot_r_min, "gamma_min": sp.gamma_min, "end_tol": float(end_tol),
            "n_stall": float(n_stall), "meas_is_true": float(bool(meas_is_true)),
            **law_par(law, self.nj),
        }
        if robust:
            rp = robust_rpar(sp)
            mpar = [rp[k] for k in sc.ROBUST_MPAR]
        else:  # the method's own parameters, by their StepParams names
            mpar = [float(getattr(sp, a)) for a in sc.STEP_METHODS[method].par]
        if len(mpar) > sc.NMPAR:
            raise CodegenError(f"method {method!r} has {len(mpar)} parameters, the step holds {sc.NMPAR}")
        vals["mpar"] = np.array(mpar + [0.0] * (sc.NMPAR - len(mpar)))
        for k, v in vals.items():
            o, n = lay.PAR[k]
            par[o:o + n] = v
        keep["par"] = par
        self.par = par  # the kernel reads it through the data structure's pointer
        self._keep = keep
        self._nominal = prof
        d = StepData()
        d.path_n = keep["path_s"].size
        d.path_s, d.path_coef = _ptr(keep["path_s"]), _ptr(keep["path_coef"])
        d.prof_n = keep["prof_s"].size
        d.prof_s, d.prof_b, d.prof_a = _ptr(keep["prof_s"]), _ptr(keep["prof_b"]), _ptr(keep["prof_a"])
        d.cell_n = ht.n_cells
        d.cell_s, d.cell_P, d.cell_B = _ptr(keep["cell_s"]), _ptr(keep["cell_P"]), _ptr(keep["cell_B"])
        d.n_regions = keep["regions"].shape[0]
        d.regions = _ptr(keep["regions"])
        if N:
            d.w_low, d.w_high = float(p.w_low), float(p.w_high)
            d.delta_step = float(sp.horizon_offsets[1])
        d.par = _ptr(par)
        if robust:
            d.cell_L, d.mask = _ptr(keep["cell_L"]), _ptr(keep["mask"])
            d.prof_uniform, d.prof_inv_h = int(bool(tb.uniform)), float(tb.inv_h)
            d.look_step = float(sp.brake_step)
        self.data = d
        self.state = np.zeros(lay.NSTATE)
        self.meas = np.zeros(lay.NMEAS)
        self.out = np.zeros(lay.NOUT)
        self.dptr = ctypes.addressof(d)
        self.sptr = self.state.ctypes.data
        self.mptr = self.meas.ctypes.data
        self.optr = self.out.ctypes.data
        self.replan = None
        if method == REPLAN_METHOD:
            from opvc_runtime.control.replan_step import ReplanDriver

            g = prof.grid
            critical = (np.asarray(offline.weighting(g.s_mid, p.w_low, p.w_high), float) > p.w_low
                        if g is not None else None)
            self.replan = ReplanDriver(self, prof, sp, critical, threaded=replan_threaded)

    @property
    def tables(self) -> dict[str, np.ndarray]:
        """The run's tables by ``opvc_step_data`` field (the kernel reads them by pointer; a
        re-plan rewrites ``prof_b``, ``prof_a`` and ``cell_P``)."""
        return self._keep

    # -- state -----------------------------------------------------------------------------
    def reset(self, q0, dq0=None) -> None:
        """Start state of a run from rest at q0 (the plant reset there): path state (0, 0), the
        method's start γ, γ̂, x*, x_prev (:meth:`StepParams.start_state`), no QP status yet, and the
        held measurement (q0, q̇0) with its feedback at s = 0 (what the Python reference starts from)."""
        q0 = np.asarray(q0, float)
        dq0 = np.zeros(self.nj) if dq0 is None else np.asarray(dq0, float)
        self.state[:] = 0.0
        if self.replan is not None:  # the nominal profile again, no plan pending
            k, prof = self._keep, self._nominal
            k["prof_b"][:], k["prof_a"][:], k["cell_P"][:] = prof.b, prof.a, prof.horizon_tables().P
            self.replan.reset(q0, dq0)
        self.set_state({**self.step_params.start_state(), "qp_status": -1.0, "q_hold": q0, "dq_hold": dq0,
                        "fb_held": self.law.feedback(q0, dq0, self.f0, np.zeros(self.nj)),
                        "mstate": _padded(getattr(sc.STEP_METHODS.get(self.kernel_method), "mstate0", ()),
                                          self.lay.NMSTATE)})

    def set_state(self, values: dict) -> None:
        for k, v in values.items():
            o, n = self.lay.STATE[k]
            self.state[o:o + n] = v

    def step(self, q, dq, q_m=None, dq_m=None) -> dict:
        """One step from the plant state (q, q̇) and the measurement (default: exact); returns the
        output row as a dict (fresh arrays) and advances the state. For tests and examples; the
        closed loop calls the row kernel directly."""
        return unpack(self.step_row(q, dq, q_m, dq_m), self.lay)

    def step_row(self, q, dq, q_m=None, dq_m=None) -> np.ndarray:
        """:meth:`step` without the dict: the output row itself (``lay.OUT`` offsets; this object's
        buffer, overwritten by the next step)."""
        m, NJ = self.meas, self.nj
        m[0:NJ] = q
        m[NJ:2 * NJ] = dq
        m[2 * NJ:3 * NJ] = q if q_m is None else q_m
        m[3 * NJ:4 * NJ] = dq if dq_m is None else dq_m
        if self.replan is not None:
            raise CodegenError(f"{self.method}: a re-planning step runs in the closed loop (its row "
                               "entry), not one step at a time")
        ev = self.fn(self.dptr, self.sptr, self.mptr, self.optr)
        if ev < 0:
            raise CodegenError(f"{self.name}: internal error {ev}")
        return self.out


def robust_rpar(step_params: StepParams) -> dict:
    """The run-time parameters of the opvc_robust kernel (:data:`~opvc_codegen.step.
    ROBUST_PAR`) from the run's :class:`~opvc_runtime.control.params.StepParams`."""
    sp = step_params
    p = sp.params
    v = {"lam": sp.lam, "reg2": sp.reg2, "lam_r": sp.lam_r or 0.0, "has_r": sp.lam_r is not None,
         "theta_min": p.theta_min, "theta_max": p.theta_max, "huber": p.huber, "margin_sigma": p.margin_sigma,
         "margin_headroom": p.margin_headroom, "brake_kappa": p.brake_kappa, "warmup_steps": sp.warmup_steps,
         "step": sp.brake_step, "w_low": p.w_low, "w_high": p.w_high, "braking": p.braking,
         "brake_state": p.brake_state, "terminal_stop": sp.terminal_stop,
         "denoised_bounds": p.denoised_bounds,
         "online": p.weighting == "online", "half_alpha": sp.half_alpha, "s_guard": sp.s_guard,
         "k_gamma": sp.k_gamma, "dt": sp.dt, "gamma_min": sp.gamma_min, "least_violation": sp.least_violation}
    return {k: float(v[k]) for k in sc.ROBUST_PAR}


def robust_extra(cstep: "CompiledStep", trace: np.ndarray, n: int) -> dict:
    """OPVCRobust.result_extra of a compiled run: the own (de-noised) inversions over the first
    ``n`` trace rows and θ (:func:`~opvc_runtime.control.robust.theta_estimate`) of the kernel's
    state after the path."""
    lay, nj = cstep.lay, cstep.nj
    o, m = lay.STATE["mstate"]
    rs = cstep.state[o:o + m]
    S_dt = rs[lay.RSTATE["S_dt"][0]:lay.RSTATE["S_dt"][0] + nj]
    S_tt = rs[lay.RSTATE["S_tt"][0]:lay.RSTATE["S_tt"][0] + nj]
    theta = theta_estimate(S_dt, S_tt, cstep.step_params)
    own = int((trace[:n, lay.OUT["inverted"][0]] > 0).sum())
    return {"own_inversions": own, "theta": theta.tolist()}


def unpack(row: np.ndarray, lay: sc.StepLayout = sc.layout(sc.NJ)) -> dict:
    """An output row as {field: float or array} (``lay``: the library's layout)."""
    out = {}
    for k, (o, n) in lay.OUT.items():
        out[k] = row[o:o + n].copy() if n > 1 else float(row[o])
    return out


def tip_positions(robot, q: np.ndarray, library: StepLibrary | None = None) -> np.ndarray:
    """Tip positions (m) of joint configurations q (n, nj): forward kinematics of the nominal model
    (the plant's geometry is the same URDF's; mass and payload errors move no frame), in C (the
    step library's ``<artifact>_tip_positions``; default the Panda's) when its tip frame and joint
    count are the robot's, else pinocchio."""
    q = np.ascontiguousarray(q, float)
    out = np.empty((q.shape[0], 3))
    lib = library if library is not None else (load_library() if robot.tip_frame == sc.tip_frame() else None)
    if lib is not None:
        rk, _ = sc.parse_artifact(lib.artifact)
        if robot.tip_frame == sc.tip_frame(rk) and q.shape[1] == lib.lay.nj:
            fn = lib.lib[f"{lib.artifact}_tip_positions"]
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_void_p]
            if fn(q.ctypes.data, q.shape[0], out.ctypes.data) == 0:
                return out
    import pinocchio as pin

    model, data, fid = robot.model, robot.model.createData(), robot.tip_id
    for k in range(q.shape[0]):
        pin.forwardKinematics(model, data, q[k])
        out[k] = pin.updateFramePlacement(model, data, fid).translation
    return out


def trace_columns(trace: np.ndarray, n: int, lay: sc.StepLayout = sc.layout(sc.NJ)) -> dict:
    """Columns of the first ``n`` rows of a trace (views; ``lay``: the library's layout)."""
    return {k: (trace[:n, o:o + m] if m > 1 else trace[:n, o]) for k, (o, m) in lay.OUT.items()}



#: magic of the table file written by :func:`export_tables` (read by generated/example/)
TABLES_MAGIC = b"OPVCSTP2"


def export_tables(cstep: CompiledStep, path) -> None:
    """Write everything a C program needs to run ``cstep``'s kernel into one binary file
    (little-endian; layout in generated/example/opvc_step_tables.h): the kernel name, the sizes,
    the joint path, profile, horizon-cell and weighting tables, ``par``, opvc_robust's look-ahead
    table and window (M > 0 only) and the start state."""
    k = cstep._keep
    d = cstep.data
    name = cstep.name.encode()
    if len(name) >= 64:
        raise CodegenError(f"kernel name {cstep.name!r} is too long for the table file")
    M = sc.ROBUST_M if "cell_L" in k else 0
    lay = cstep.lay
    head = np.array([d.path_n, d.prof_n, d.cell_n, d.n_regions, cstep.N, lay.NSTATE, lay.NPAR, lay.NOUT, M,
                     d.prof_uniform], dtype="<i8")
    with open(path, "wb") as fh:
        fh.write(TABLES_MAGIC)
        fh.write(head.tobytes())
        fh.write(name.ljust(64, b"\0"))
        fh.write(np.array([d.w_low, d.w_high, d.delta_step, d.prof_inv_h, d.look_step], "<f8").tobytes())
        for key in ("path_s", "path_coef", "prof_s", "prof_b", "prof_a", "cell_s", "cell_P", "cell_B",
                    "regions", "par") + (("cell_L", "mask") if M else ()):
            fh.write(np.ascontiguousarray(k[key], "<f8").tobytes())
        fh.write(np.ascontiguousarray(cstep.state, "<f8").tobytes())
