"""What a step library is compiled for: the nominal rigid-body model of a robot and its fingerprint."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..casadi_dynamics import SymbolicDynamics
from .methods import BUILTIN_STEP_ROBOTS


@dataclass(frozen=True, eq=False)
class StepRobot:
    """What a step library is compiled for: the nominal rigid-body model (``model``, pinocchio)
    and its tip frame. ``key`` names the libraries: a built-in robot's name, or ``u<12 hex>`` of
    the model fingerprint for a user's URDF (:func:`robot_key`)."""

    key: str
    model: object
    tip_frame: str
    label: str
    fingerprint: str

    @property
    def nj(self) -> int:
        return int(self.model.nv)


_ROBOTS: dict[str, StepRobot] = {}


def step_robot(key: str = "panda") -> StepRobot:
    """The :class:`StepRobot` of ``key``: a built-in (:data:`BUILTIN_STEP_ROBOTS`, its nominal
    model from example-robot-data) or a user model registered by :func:`robot_key`."""
    if key not in _ROBOTS:
        if key not in BUILTIN_STEP_ROBOTS:
            raise KeyError(f"no step robot {key!r} (built in: {', '.join(BUILTIN_STEP_ROBOTS)}; a user "
                           "model is registered by robot_key)")
        from ..model import load_robot
        from ..robot_description import BUILTIN_ROBOTS, RobotSpec, describe_robot

        # limits do not enter the compiled dynamics; a robot without default accelerations gets ones
        spec = RobotSpec(key) if BUILTIN_ROBOTS[key].acceleration_limits else RobotSpec(
            key, acceleration_limits=(1.0,) * len(BUILTIN_ROBOTS[key].joints))
        desc = describe_robot(spec)
        model = load_robot(desc).model
        label = (f"the nominal {key} of example-robot-data ({desc.urdf_path.name}; "
                 f"{'other joints locked' if desc.locked else 'no locked joints'})")
        _ROBOTS[key] = StepRobot(key, model, desc.tip_frame, label, model_fingerprint(model))
    return _ROBOTS[key]


def robot_key(robot) -> str:
    """The step-library key of a controller model (a :class:`~opvc_codegen.model.RobotModel`):
    the built-in robot whose nominal model has the same fingerprint, else ``u<fingerprint[:12]>``
    (registered here, so :func:`step_robot` finds it; its libraries are generated on first use)."""
    fp = model_fingerprint(robot.model)
    desc = getattr(robot, "description", None)
    first = (desc.name,) if desc is not None and desc.name in BUILTIN_STEP_ROBOTS else ()
    for key in (*first, *(k for k in BUILTIN_STEP_ROBOTS if k not in first)):
        if step_robot(key).fingerprint == fp:
            return key
    key = "u" + fp[:12]
    if key not in _ROBOTS:
        name = getattr(desc, "urdf_path", None)
        _ROBOTS[key] = StepRobot(key, robot.model.copy(), robot.tip_frame,
                                 f"a user model ({getattr(name, 'name', 'URDF')}, {robot.model.nv} joints)", fp)
    return key


@lru_cache(maxsize=None)
def symbolic_dynamics(robot: str = "panda") -> SymbolicDynamics:
    return SymbolicDynamics(step_robot(robot).model, ca.SX)


def model_fingerprint(model) -> str:
    """sha256 of the rigid-body parameters the kernels compile in (placements, joint axes and kinds,
    inertias, gravity) of a pinocchio model (or a RobotModel): the loader compares it with the
    offline model's, so a kernel never runs with dynamics other than the controller's model."""
    d = model if isinstance(model, SymbolicDynamics) else SymbolicDynamics(model)
    h = hashlib.sha256()
    h.update(np.asarray(d.gravity_linear, float).tobytes())
    h.update(np.asarray(d.gravity_angular, float).tobytes())
    for b in d.bodies:
        h.update(f"{b.parent}:{b.kind}:{b.idx_v}:{b.unbounded};".encode())
        for arr in (b.axis, b.placement_R, b.placement_p, b.com, b.inertia_com):
            h.update(np.asarray(arr, float).tobytes())
        h.update(np.float64(b.mass).tobytes())
    return h.hexdigest()
