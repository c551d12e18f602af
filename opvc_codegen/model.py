"""Robot model: the Franka Panda of example-robot-data through pinocchio, eq. (1).

The two finger joints are locked (``buildReducedModel``), so the model has 7 DOF and the hand and
fingers fold into the inertia of link 7. ``mass_scale`` builds the paper's "true" robot (Sec. IV:
every link 10 % heavier): each body's mass *and* rotational inertia are scaled, the centre of mass
stays put, so the dynamics scale linearly. A point payload at the tool frame can be added on top.
"""

from __future__ import annotations

import importlib.util
import site
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import ScenarioError

N_JOINTS = 7
TIP_FRAME = "panda_hand_tcp"
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")

# Table I of the paper (N m), symmetric limits.
TORQUE_LIMIT_SETS: dict[str, np.ndarray] = {
    "cylindrical": np.array([54.0, 54.0, 54.0, 54.0, 12.0, 12.0, 12.0]),
    "zigzag": np.array([54.0, 54.0, 10.0, 54.0, 12.0, 12.0, 12.0]),
}
# Franka's published kinematic limits (rad/s, rad/s^2).
DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


def urdf_path() -> Path:
    """Locate ``panda.urdf`` inside the installed example-robot-data (a cmeel data-only wheel)."""
    rel = Path("cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf")
    roots: list[str] = []
    try:
        roots += site.getsitepackages()
    except AttributeError:  # virtualenvs without site.getsitepackages
        pass
    roots.append(site.getusersitepackages())
    spec = importlib.util.find_spec("pinocchio")
    if spec is not None and spec.origin:
        roots.append(str(Path(spec.origin).resolve().parents[1]))
    for root in roots:
        candidate = Path(root) / rel
        if candidate.is_file():
            return candidate
    raise ScenarioError(
        "panda.urdf not found: install example-robot-data (pip install example-robot-data)"
    )


def package_dir() -> Path:
    """The directory that ``package://example-robot-data/...`` mesh URIs resolve against."""
    return urdf_path().parents[4]


@dataclass(frozen=True)
class Limits:
    """Constraint data of eqs. (3)-(5), plus joint position limits (rad)."""

    tau_max: np.ndarray
    dq_max: np.ndarray = field(default_factory=lambda: DQ_MAX.copy())
    ddq_max: np.ndarray = field(default_factory=lambda: DDQ_MAX.copy())
    q_min: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, -np.inf))
    q_max: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, np.inf))

    @property
    def tau_min(self) -> np.ndarray:
        return -self.tau_max


def torque_limits(name) -> np.ndarray:
    """Torque limit set of Table I by name (``cylindrical`` or ``zigzag``), or 7 explicit values."""
    if not isinstance(name, str):
        arr = np.asarray(name, float).reshape(-1)
        if arr.shape != (N_JOINTS,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ScenarioError(f"torque limits must be {N_JOINTS} positive numbers, got {name!r}")
        return arr.copy()
    try:
        return TORQUE_LIMIT_SETS[name].copy()
    except KeyError:
        raise ScenarioError(
            f"unknown torque limit set {name!r}; choose one of {sorted(TORQUE_LIMIT_SETS)}"
        ) from None


@lru_cache(maxsize=1)
def _reduced_nominal() -> pin.Model:
    full = pin.buildModelFromUrdf(str(urdf_path()))
    lock = [full.getJointId(n) for n in FINGER_JOINTS]
    return pin.buildReducedModel(full, lock, pin.neutral(full))


@dataclass
class RobotModel:
    """A 7-DOF Panda model with its pinocchio data, tip frame and limits."""

    model: pin.Model
    limits: Limits
    mass_scale: float = 1.0
    payload_kg: float = 0.0
    tip_frame: str = TIP_FRAME

    def __post_init__(self) -> None:
        if not self.model.existFrame(self.tip_frame):
            raise ScenarioError(
                f"tip frame {self.tip_frame!r} is not in the URDF; use e.g. {TIP_FRAME!r}"
            )
        self.data = self.model.createData()
        self.tip_id = self.model.getFrameId(self.tip_frame)

    @property
    def nq(self) -> int:
        return self.model.nq

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Inverse dynamics B(q)a + C(q, v) + G(q), eq. (1)."""
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        B = pin.crba(self.model, self.data, q)
        return np.triu(B) + np.triu(B, 1).T

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal vector C(q, v) (quadratic in v)."""
        return pin.rnea(self.model, self.data, q, v, np.zeros(self.nq)) - self.gravity(q)

    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (m) and rotation matrix in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        M = self.data.oMf[self.tip_id]
        return M.translation.copy(), M.rotation.copy()


def scale_inertias(model: pin.Model, mass_scale: float) -> pin.Model:
    """Copy of ``model`` with every body's mass and rotational inertia times ``mass_scale``."""
    if not (np.isfinite(mass_scale) and mass_scale > 0):
        raise ScenarioError(f"mass_scale must be a positive number, got {mass_scale!r}")
    scaled = model.copy()
    for i in range(1, scaled.njoints):
        Y = scaled.inertias[i]
        scaled.inertias[i] = pin.Inertia(
            mass_scale * Y.mass, Y.lever.copy(), mass_scale * Y.inertia.copy()
        )
    return scaled


def add_tip_payload(
    model: pin.Model, mass_kg: float, com_in_tip: np.ndarray | None = None, tip_frame: str = TIP_FRAME
) -> pin.Model:
    """Copy of ``model`` with a point mass rigidly attached at the tool frame (plus offset)."""
    if not (np.isfinite(mass_kg) and mass_kg >= 0):
        raise ScenarioError(f"payload mass must be >= 0 kg, got {mass_kg!r}")
    out = model.copy()
    if mass_kg == 0:
        return out
    frame = out.frames[out.getFrameId(tip_frame)]
    offset = np.zeros(3) if com_in_tip is None else np.asarray(com_in_tip, float).reshape(3)
    com_in_joint = frame.placement.act(offset)
    point = pin.Inertia(mass_kg, com_in_joint, np.zeros((3, 3)))
    out.inertias[frame.parentJoint] = out.inertias[frame.parentJoint] + point
    return out


def load_panda(
    torque_set: str | np.ndarray = "cylindrical",
    mass_scale: float = 1.0,
    payload_kg: float = 0.0,
    payload_com: np.ndarray | None = None,
    tip_frame: str = TIP_FRAME,
) -> RobotModel:
    """The 7-DOF Panda with the Table I torque set; ``mass_scale``/payload build a "true" model."""
    model = _reduced_nominal()
    if mass_scale != 1.0:
        model = scale_inertias(model, mass_scale)
    else:
        model = model.copy()
    if payload_kg:
        model = add_tip_payload(model, payload_kg, payload_com, tip_frame)
    limits = Limits(
        tau_max=torque_limits(torque_set),
        q_min=model.lowerPositionLimit.copy(),
        q_max=model.upperPositionLimit.copy(),
    )
    return RobotModel(model=model, limits=limits, mass_scale=mass_scale, payload_kg=payload_kg,
                      tip_frame=tip_frame)

