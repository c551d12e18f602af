"""The data layouts of a step library for n joints (state, measurement block, local path data,
run-time parameters, output row, opvc_robust's state) and the kernel's event codes; the C header
and the runtime's ctypes binding both read them from here."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from ..defaults import N_JOINTS

#: free internal parameters of a method (``mpar``; opvc_robust uses 18) and, for 7 joints, its
#: internal state (``mstate``, :func:`nmstate`)
NMSTATE = 32
NMPAR = 32
NJ = N_JOINTS  # the default robot's (the Panda); a library's own count is StepLayout.nj

#: event codes (kernel output ``event``; also the C function's return value)
EVENT_NONE = 0
EVENT_END = 1          # s⁺ >= 1 (T from the crossing time)
EVENT_REST = 2         # came to rest within end_tol of s = 1
EVENT_STALL = 3        # ṡ = 0 for n_stall consecutive steps
EVENT_DIVERGED = 4     # non-finite s̈ or τ (before the plant step)
EVENT_STATE = 5        # non-finite next path state (after the plant step)
EVENT_PLANT = 6        # non-finite plant state given to the step (template check)
EVENT_NAMES = {EVENT_NONE: "none", EVENT_END: "end", EVENT_REST: "rest", EVENT_STALL: "stall",
               EVENT_DIVERGED: "diverged", EVENT_STATE: "state", EVENT_PLANT: "plant"}


def _layout(fields):
    off, out = 0, {}
    for name, size in fields:
        out[name] = (off, size)
        off += size
    return out, off


def _fields(nj: int) -> dict[str, tuple]:
    """The layouts' fields for a robot of ``nj`` joints (name -> ((field, size), ...))."""
    nm = nmstate(nj)
    return {
        #: state (in/out): path state, method state, stall counter, held measurement
        "STATE": (("s", 1), ("sd", 1), ("gamma", 1), ("x_prev", 1), ("zero_run", 1),
                  ("q_hold", nj), ("dq_hold", nj), ("fb_held", nj), ("gamma_hat", 1), ("x_opt", 1),
                  ("qp_status", 1), ("mstate", nm)),
        #: measurement block: the plant state (for the trace; also the measurement when
        #: meas_is_true) and the measurement proper
        "MEAS": (("q", nj), ("dq", nj), ("q_m", nj), ("dq_m", nj)),
        #: local path data gathered by the C lookup at s
        "LOCAL": (("f", nj), ("f1", nj), ("f2", nj), ("sd_r", 1), ("sdd_r", 1)),
        #: run-time parameters
        "PAR": (("kq", nj), ("kd", nj), ("armature", nj), ("tau_lo_b", nj), ("tau_hi_b", nj),
                ("tau_min", nj), ("tau_max", nj), ("tau_plant", nj), ("fric_v", nj), ("fric_c", nj),
                ("fric_vs", nj), ("fric_comp", 1), ("fric_on", 1), ("fric_in_bounds", 1),
                ("half_alpha", 1), ("s_guard", 1), ("terminal_stop", 1), ("dt", 1),
                ("least_violation", 1),
                ("k_gamma", 1), ("sdot_r_min", 1), ("gamma_min", 1), ("end_tol", 1), ("n_stall", 1),
                ("meas_is_true", 1), ("settle", 1), ("mpar", NMPAR)),
        #: one output row (the trace row of the Python loop)
        "OUT": (("tau", nj), ("tau_applied", nj), ("q", nj), ("s", 1), ("sd", 1), ("sdd", 1),
                ("u", 1), ("gamma", 1), ("gamma_hat", 1), ("x_opt", 1), ("qp_status", 1), ("lo", 1),
                ("hi", 1), ("inverted", 1), ("inverted_raw", 1), ("fault", 1), ("saturated", 1),
                ("s_next", 1), ("sd_next", 1), ("t_stop", 1), ("event", 1), ("q_r", nj), ("ddq_r", nj),
                ("fb", nj)),
        #: opvc_robust's state of :func:`robust_core_function` (``rstate``); all but γ and x_prev
        #: (the step's own) are ``mstate``
        "RSTATE": (("S_dt", nj), ("S_tt", nj), ("r_hat", nj), ("var_r", nj), ("sdd_prev", 1), ("n", 1),
                   ("start_end", 1), ("start_set", 1), ("gamma", 1), ("x_prev", 1)),
    }


def nmstate(nj: int) -> int:
    """Length of ``mstate`` for ``nj`` joints: opvc_robust's S_dτ, S_ττ, r̂, σ̂² (4·nj), s̈_{i−1}, n,
    start_end, start_set (32 for 7 joints)."""
    return 4 * nj + 4


@dataclass(frozen=True)
class StepLayout:
    """Every layout of a step library for ``nj`` joints: ``X`` (field -> (offset, size)) and
    ``NX`` (length) for X in STATE, MEAS, LOCAL, PAR, OUT, RSTATE; the cell-table widths."""

    nj: int
    fields: dict
    STATE: dict
    NSTATE: int
    MEAS: dict
    NMEAS: int
    LOCAL: dict
    NLOCAL: int
    PAR: dict
    NPAR: int
    OUT: dict
    NOUT: int
    RSTATE: dict
    NRSTATE: int
    NMSTATE: int
    NP_CELL: int   # per horizon cell: P (5, n) = A0, A1, A2, G, dG (ToppProfile)
    NB_CELL: int   # per horizon cell: B (2, n, n)
    NL_CELL: int   # per cell, opvc_robust's look-ahead: Γ1, dΓ1, Γ2, dΓ2 (4, n)


@lru_cache(maxsize=None)
def layout(nj: int = NJ) -> StepLayout:
    """The :class:`StepLayout` of a robot with ``nj`` joints."""
    f = _fields(nj)
    kw = {}
    for k, v in f.items():
        kw[k], kw["N" + k] = _layout(v)
    return StepLayout(nj=nj, fields=f, NMSTATE=nmstate(nj), NP_CELL=5 * nj, NB_CELL=2 * nj * nj,
                      NL_CELL=4 * nj, **kw)


#: the layouts of the Panda's (7-joint) libraries, the package's defaults
DEFAULT_LAYOUT = layout(NJ)
STATE_FIELDS, MEAS_FIELDS, LOCAL_FIELDS, PAR_FIELDS, OUT_FIELDS = (
    DEFAULT_LAYOUT.fields[k] for k in ("STATE", "MEAS", "LOCAL", "PAR", "OUT"))
STATE, NSTATE, MEAS, NMEAS, LOCAL, NLOCAL = DEFAULT_LAYOUT.STATE, DEFAULT_LAYOUT.NSTATE, DEFAULT_LAYOUT.MEAS, DEFAULT_LAYOUT.NMEAS, DEFAULT_LAYOUT.LOCAL, DEFAULT_LAYOUT.NLOCAL
PAR, NPAR, OUT, NOUT = DEFAULT_LAYOUT.PAR, DEFAULT_LAYOUT.NPAR, DEFAULT_LAYOUT.OUT, DEFAULT_LAYOUT.NOUT
NP_CELL, NB_CELL, NL_CELL = DEFAULT_LAYOUT.NP_CELL, DEFAULT_LAYOUT.NB_CELL, DEFAULT_LAYOUT.NL_CELL


def split_fields(v, layout):
    return {k: v[o:o + n] for k, (o, n) in layout.items()}

