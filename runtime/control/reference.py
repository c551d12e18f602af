"""The Python reference of every method: PVC (12)-(13), PVC + adaptive scaling (14)-(17), OPVC
(31)-(36) and the robust OPVC beyond the paper (``opvc_robust``), one plain form each, the paper's
equations as written. They are the oracle of the compiled step's tests and the ``--engine python``
of the closed loop; the product's step is the CasADi formulation (:mod:`opvc_codegen.step`).

One module per concept:

* :mod:`~opvc_runtime.control.params`: :class:`~opvc_runtime.control.params.StepParams`, the
  validated parameters and every number derived from them, shared with the compiled step;
* :mod:`~opvc_runtime.control.bounds`: the bounds (6), inversion (11), sat(·) and least violation;
* :mod:`~opvc_runtime.control.pvc`: the common interface, PVC and the adaptive law, the choice of
  α and the end-of-path rule;
* :mod:`~opvc_runtime.control.opvc`: OPVC's QP over the horizon and the filter of γ;
* :mod:`~opvc_runtime.control.robust`: the robust OPVC, its model-error estimate θ and braking
  look-ahead.

This module builds a generator for a method name (:func:`make_generator`) and re-exports the
pieces' public names (one import for the reference as a whole).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np

from opvc_codegen.errors import ParameterError
from opvc_codegen.scenario import PvcParams

from opvc_runtime.control.bounds import BETA_EPS, least_violation, max_violation, saturate, sddot_bounds
from opvc_runtime.control.controller import ControlLaw
from opvc_runtime.control.opvc import OPVC, region_weighting
from opvc_runtime.control.params import DT, TAU_MARGIN, StepParams, step_params, validate_params
from opvc_runtime.control.pvc import PVC, AdaptivePVC, ReferenceGenerator
from opvc_runtime.control.replan import OPVCReplan
from opvc_runtime.control.robust import OPVCRobust, brake_backward, theta_estimate

__all__ = ["BETA_EPS", "DT", "GENERATORS", "OPVC", "PVC", "TAU_MARGIN", "AdaptivePVC", "OPVCReplan", "OPVCRobust",
           "ReferenceGenerator", "StepParams", "brake_backward", "least_violation", "make_generator",
           "max_violation", "region_weighting", "saturate", "sddot_bounds", "step_params",
           "theta_estimate", "validate_params"]

#: the generator class of each method
GENERATORS: dict[str, type[ReferenceGenerator]] = {
    "pvc": PVC, "adaptive": AdaptivePVC, "opvc": OPVC, "opvc_robust": OPVCRobust,
    "opvc_replan": OPVCReplan}


def make_generator(method: str, robot, joint_path, profile,
                   params: StepParams | PvcParams | Mapping[str, Any] | None = None,
                   tau_min=None, tau_max=None, *, law: ControlLaw | None = None, solver=None,
                   weighting: Callable[[np.ndarray], np.ndarray] | None = None,
                   critical_regions: Sequence[tuple[float, float]] | None = None,
                   dt: float = DT) -> ReferenceGenerator:
    """The generator of ``method`` (``pvc``, ``adaptive``, ``opvc``, ``opvc_robust`` or
    ``opvc_replan``) on
    ``robot``, ``joint_path`` and ``profile``. ``params``: the run's :class:`StepParams`, or the
    method's parameters (validated here) with the QP's limits ``tau_min``, ``tau_max`` (default
    the robot's, symmetric) and the period ``dt``. ``law``: the control law in force (default
    computed torque); ``solver``, ``weighting``, ``critical_regions``: OPVC's (ignored by PVC)."""
    if isinstance(params, StepParams):
        sp = params
        if sp.method != method:
            raise ParameterError(f"step parameters of {sp.method!r} given for method {method!r}")
    else:
        tmax = np.asarray(robot.limits.tau_max if tau_max is None else tau_max, float)
        tmin = -tmax if tau_min is None else tau_min
        sp = step_params(method, params, tau_min=tmin, tau_max=tmax, dt=dt)
    cls = GENERATORS[method]
    if not issubclass(cls, OPVC):
        return cls(robot, joint_path, profile, sp, law=law)
    return cls(robot, joint_path, profile, sp, law=law, solver=solver, weighting=weighting,
               critical_regions=critical_regions)
