"""The compiled re-plan of ``opvc_replan`` (:mod:`opvc_codegen.replan_codegen`): its binding.

:class:`ReplanDriver` binds the generated ``opvc_replan`` library to a
:class:`~opvc_runtime.control.step_engine.CompiledStep` of the opvc_robust kernel: the step's
profile tables (ṡ_r², s̈_r and the horizon cells, the run's own copies) are rewritten in place at
every switch to a new plan, and the step of the closed loop is ``opvc_replan_row(driver, loop, i)``
(one foreign call per step, a re-plan included). The TOPP is the generated tridiagonal solver
(:class:`~opvc_codegen.topp_fast.TridiagToppSolver`, a workspace of the run's own with the grid
set once), called by the C code through its function pointers.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from opvc_codegen import artifacts, replan_codegen
from opvc_codegen.errors import CodegenError, ScenarioError
from opvc_codegen.topp_fast import TridiagToppSolver

from opvc_runtime.control.observer import observer_gain
from opvc_runtime.control.params import StepParams
from opvc_runtime.control.replan import plan_notes

_dbl_p = ctypes.POINTER(ctypes.c_double)
_ll = ctypes.c_longlong

#: the TOPP status codes of ``kept_code`` (templates/topp_tridiag.c; 5: a plan that is not finite)
KEPT_REASONS = {1: "start state outside the controllable set", 2: "no feasible profile (a set is empty)",
                3: "TOPP iteration limit", 4: "the TOPP rejected the corrected model",
                5: "the re-planned profile is not finite"}


class ReplanSpec(ctypes.Structure):
    """ctypes mirror of ``opvc_replan_spec`` (templates/replan.h)."""

    _fields_ = ([("K", _ll), ("nj", _ll), ("row", ctypes.c_void_p), ("topp", ctypes.c_void_p),
                 ("set_model", ctypes.c_void_p), ("solve", ctypes.c_void_p), ("sets", ctypes.c_void_p)]
                + [(k, _dbl_p) for k in ("s", "Gamma1", "Gamma2", "G", "tau_max", "tau_min", "critical", "cell_s",
                                         "cell_L", "nominal_b", "nominal_a", "prof_b", "prof_a", "cell_P", "par")]
                + [(k, _ll) for k in ("o_settle", "o_s", "o_sd", "o_gamma", "o_x_prev", "o_S_dt", "o_S_tt",
                                      "o_r_hat", "o_var_r", "nout", "o_out_sdd", "o_out_ddq_r", "o_out_fb", "o_meas_is_true")]
                + [("obs_gain", ctypes.c_double), ("obs_fb", _ll), ("plan_learned", _ll), ("threaded", _ll)]
                + [(k, _ll) for k in ("period", "latency", "start")]
                + [(k, ctypes.c_double) for k in ("dt", *replan_codegen.JOINT_PARAMS, "plan_margin_critical",
                                                  "plan_margin_floor")])


class ReplanInfo(ctypes.Structure):
    """ctypes mirror of ``opvc_replan_info``."""

    _fields_ = ([(k, _ll) for k in ("replans", "fallbacks", "kept", "switches", "last_planned")]
                + [(k, ctypes.c_double) for k in ("fallback_t", "fallback_s", "fallback_to")]
                + [("fallback_code", _ll), ("kept_t", ctypes.c_double), ("kept_s", ctypes.c_double),
                   ("kept_code", _ll), ("solve_iterations", ctypes.c_double), ("reverts", _ll),
                   ("revert_t", ctypes.c_double), ("revert_s", ctypes.c_double)])


@lru_cache(maxsize=1)
def load_library() -> artifacts.Loaded:
    """The generated ``opvc_replan`` library (generated and built on first use), once per process."""
    return artifacts.load(replan_codegen.NAME, replan_codegen.source_dir())


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_dbl_p)


class ReplanDriver:
    """The re-plan of one compiled run: ``cstep`` (the opvc_robust kernel's CompiledStep whose
    ``tables`` are the run's writable copies), the offline profile ``profile`` (its TOPP grid and
    its nominal ṡ_r², s̈_r, horizon cells), the run's :class:`StepParams` and ``critical`` (K,):
    the intervals in the weighted critical regions (:attr:`OPVCReplan.critical
    <opvc_runtime.control.replan.OPVCReplan.critical>`). ``threaded``: each plan runs on a thread of
    the library's own from the step that asks for it, and the step L steps later waits for it
    before the switch (a real controller's second thread; the numbers are those of a plan inside
    the step, ``threaded=False``)."""

    def __init__(self, cstep, profile, step_params: StepParams, critical: np.ndarray,
                 threaded: bool = True) -> None:
        g = profile.grid
        if g is None:
            raise ScenarioError("opvc_replan needs the offline profile's TOPP grid (profile.grid)")
        self.lib = lib = load_library().lib
        pre = replan_codegen.NAME
        self._create, self._reset, self._info, self._free = (lib[f"{pre}_{k}"] for k in ("create", "reset", "get_info", "free"))
        self._create.restype, self._create.argtypes = ctypes.c_void_p, [ctypes.POINTER(ReplanSpec)]
        self._reset.restype, self._reset.argtypes = None, [ctypes.c_void_p, _dbl_p, _dbl_p]
        self._info.restype, self._info.argtypes = None, [ctypes.c_void_p, ctypes.POINTER(ReplanInfo)]
        self._free.restype, self._free.argtypes = None, [ctypes.c_void_p]
        self.row = lib[f"{pre}_row"]
        self.row.restype, self.row.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_void_p, _ll]
        sp, p, lay, nj = step_params, step_params.params, cstep.lay, cstep.nj
        self.topp = TridiagToppSolver(g.K, g.n)
        self.topp.set_grid(g)  # the grid and the acceleration rows; each plan sets the torque rows
        tb = cstep.tables
        if g.n != nj or tb["prof_b"].size != g.K + 1 or tb["cell_s"].size != 2 * g.K + 1:
            raise CodegenError(f"opvc_replan: the profile ({tb['prof_b'].size - 1} intervals, "
                               f"{tb['cell_s'].size - 1} cells) is not on its TOPP grid (K = {g.K})")
        keep = {k: np.ascontiguousarray(v, float) for k, v in (
            ("s", g.s), ("Gamma1", g.Gamma1), ("Gamma2", g.Gamma2), ("G", g.G), ("tau_max", g.tau_max),
            ("tau_min", g.tau_min), ("critical", np.asarray(critical, float)),
            ("nominal_b", profile.b), ("nominal_a", profile.a))}
        self._keep = keep
        o_m = lay.STATE["mstate"][0]
        spec = ReplanSpec(K=g.K, nj=nj, row=ctypes.cast(cstep.fn_row, ctypes.c_void_p).value,
                          topp=self.topp.handle, set_model=self.topp.function_address("set_model"),
                          solve=self.topp.function_address("solve"), sets=self.topp.function_address("sets"),
                          cell_s=_ptr(tb["cell_s"]), cell_L=_ptr(tb["cell_L"]), prof_b=_ptr(tb["prof_b"]),
                          prof_a=_ptr(tb["prof_a"]), cell_P=_ptr(tb["cell_P"]), par=_ptr(cstep.par),
                          o_settle=lay.PAR["settle"][0], o_s=lay.STATE["s"][0], o_sd=lay.STATE["sd"][0],
                          o_gamma=lay.STATE["gamma"][0], o_x_prev=lay.STATE["x_prev"][0],
                          o_S_dt=o_m + lay.RSTATE["S_dt"][0], o_S_tt=o_m + lay.RSTATE["S_tt"][0],
                          o_r_hat=o_m + lay.RSTATE["r_hat"][0], o_var_r=o_m + lay.RSTATE["var_r"][0],
                          nout=lay.NOUT, o_out_sdd=lay.OUT["sdd"][0], o_out_ddq_r=lay.OUT["ddq_r"][0],
                          o_out_fb=lay.OUT["fb"][0], o_meas_is_true=lay.PAR["meas_is_true"][0],
                          obs_gain=observer_gain(p.observer_time, sp.dt),
                          obs_fb=int(cstep.law.law == "computed_torque"), plan_learned=int(p.plan_learned),
                          threaded=int(bool(threaded)),
                          period=sp.replan_steps, latency=sp.latency_steps, start=sp.replan_start_steps,
                          dt=sp.dt, lam=sp.lam, reg2=sp.reg2, theta_min=p.theta_min, theta_max=p.theta_max,
                          margin_sigma=p.margin_sigma, margin_headroom=p.margin_headroom,
                          plan_margin_critical=p.plan_margin_critical, plan_margin_floor=p.plan_margin_floor,
                          **{k: _ptr(v) for k, v in keep.items()})
        self.spec = spec
        self.ws = self._create(ctypes.byref(spec))
        if not self.ws:
            raise CodegenError("opvc_replan_create rejected the run's data (sizes or pointers)")

    def __del__(self):
        ws, free = getattr(self, "ws", None), getattr(self, "_free", None)
        if ws and free is not None:
            free(ws)
            self.ws = None

    def reset(self, q0, dq0) -> None:
        """No plan pending, counters at 0, cold solver, the observer at (q0, q̇0) (the caller
        restores the nominal tables)."""
        q0, dq0 = np.ascontiguousarray(q0, float), np.ascontiguousarray(dq0, float)
        self._reset(self.ws, _ptr(q0), _ptr(dq0))

    def info(self) -> ReplanInfo:
        out = ReplanInfo()
        self._info(self.ws, ctypes.byref(out))
        return out

    def extra(self) -> dict:
        """The run's re-plan extras, named as :meth:`OPVCReplan.result_extra
        <opvc_runtime.control.replan.OPVCReplan.result_extra>` names them."""
        i = self.info()
        out = {"replans": int(i.replans), "replan_fallbacks": int(i.fallbacks), "replan_kept": int(i.kept),
               "replan_reverts": int(i.reverts)}
        to = (f"braking to s = {i.fallback_to:.4f}, re-planned from there" if i.fallback_to >= 0
              else "braking to rest")
        note = plan_notes({
            "fallbacks": (int(i.fallbacks), i.fallback_t, i.fallback_s,
                          f"start state outside the controllable set; {to}"),
            "kept": (int(i.kept), i.kept_t, i.kept_s, KEPT_REASONS.get(int(i.kept_code), "solver failure")),
            "reverts": (int(i.reverts), i.revert_t, i.revert_s, KEPT_REASONS[2])})
        if note:
            out["message_note"] = note
        return out
