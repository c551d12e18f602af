"""Status vocabularies, one ``str`` enum each (a member compares equal to its string value, so
results.json and the generated solvers' strings need no translation)."""

from __future__ import annotations

from enum import StrEnum


class QpStatus(StrEnum):
    """Outcome of one OPVC QP (33)-(36) solve by the generated library."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    INVALID_INPUT = "invalid_input"


class ToppStatus(StrEnum):
    """Outcome of a TOPP (23)-(27) solve, whatever the backend (IPOPT, fatrop, generated)."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"


class RunStatus(StrEnum):
    """How a closed-loop run ended (:mod:`opvc_runtime.simulation.simulate`)."""

    FINISHED = "finished"          # reached s = 1 with end_speed <= END_SPEED_TOL
    OVERRAN_END = "overran_end"    # reached s = 1 still moving (end_speed > END_SPEED_TOL)
    DID_NOT_FINISH = "did_not_finish"  # t_max reached or stalled before s = 1
    DIVERGED = "diverged"          # non-finite state, torque or s̈ (path, settle window, any run)
    REJECTED = "rejected"          # not run: the law's sampled feedback loop is unstable on this
                                   # plant (opvc_runtime.simulation.stability), named before any simulation,
                                   # or the run's own plan cannot be made (conservative's τ/(1 + ε))


#: ṡ (1/s) at s = 1 up to which a run counts as having stopped at the end of the path.
END_SPEED_TOL = 1e-3
