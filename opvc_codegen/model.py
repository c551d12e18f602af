"""Robot model of eq. (1) through pinocchio: a built-in arm of example-robot-data or a user's URDF.

:func:`load_robot` builds the pinocchio :class:`RobotModel` from a checked
:class:`~opvc_codegen.robot_description.RobotDescription` (:func:`~opvc_codegen.robot_description.describe_robot`):
every movable joint that is not actuated is locked at 0 (pinocchio's ``buildReducedModel`` at
``neutral``), continuous joints get position limits ±inf.

``mass_scale`` builds the paper's "true" robot (Sec. IV: every link 10 % heavier): each body's mass
*and* rotational inertia are scaled, the centre of mass stays put, so the dynamics scale linearly.
A point payload at the tool frame can be added on top; per-link errors and the armature:
:mod:`opvc_codegen.model_error`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import pinocchio as pin

from .defaults import N_JOINTS
from .errors import ChainError, RobotFileError, ScenarioError
from .model_error import LinkPerturbation, perturbed_urdf_text, validate_friction
from .robot_description import DDQ_MAX, DQ_MAX, TIP_FRAME, TORQUE_LIMIT_SETS, RobotDescription, RobotSpec, describe_robot


@dataclass(frozen=True)
class Limits:
    """Constraint data of eqs. (3)-(5), plus joint position limits (rad), sized by ``tau_max``.

    ``dq_max`` / ``ddq_max`` default to the Panda's (Franka's) limits — a convenience for Panda
    tests; :func:`load_robot` always sets them. ``q_min`` / ``q_max`` default to ±inf.
    """

    tau_max: np.ndarray
    dq_max: np.ndarray = field(default_factory=lambda: DQ_MAX.copy())
    ddq_max: np.ndarray = field(default_factory=lambda: DDQ_MAX.copy())
    q_min: np.ndarray | None = None
    q_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.tau_max)[0]
        if self.q_min is None:
            object.__setattr__(self, "q_min", np.full(n, -np.inf))
        if self.q_max is None:
            object.__setattr__(self, "q_max", np.full(n, np.inf))

    @property
    def tau_min(self) -> np.ndarray:
        return -self.tau_max


def torque_limits(name, n: int = N_JOINTS) -> np.ndarray:
    """Torque limit set of Table I by name (``cylindrical`` or ``zigzag``), or ``n`` explicit values."""
    if not isinstance(name, str):
        arr = np.asarray(name, float).reshape(-1)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ScenarioError(f"torque limits must be {n} positive numbers, got {name!r}")
        return arr.copy()
    try:
        return TORQUE_LIMIT_SETS[name].copy()
    except KeyError:
        raise ScenarioError(
            f"unknown torque limit set {name!r}; choose one of {sorted(TORQUE_LIMIT_SETS)}"
        ) from None


def _reduce(full: pin.Model, desc: RobotDescription) -> pin.Model:
    """Lock every joint of ``desc.locked`` at its neutral (0) position; continuous joints ±inf."""
    lock = [full.getJointId(n) for n in desc.locked if full.existJointName(n)]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    for name in desc.continuous:
        idx = model.joints[model.getJointId(name)].idx_q
        model.lowerPositionLimit[idx] = -np.inf
        model.upperPositionLimit[idx] = np.inf
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if names != desc.joints:
        raise ChainError(f"after locking, the model's joints are {names}, expected {desc.joints}")
    return model


@lru_cache(maxsize=8)
def _reduced_nominal_of(desc: RobotDescription) -> pin.Model:
    # The file itself when the text is unchanged (the Panda: today's model, bit for bit).
    return _reduce(_build_full(desc, None if desc.from_file else desc.text), desc)


def _build_full(desc: RobotDescription, text: str | None) -> pin.Model:
    """pinocchio's model of the URDF file (``text`` None) or of ``text``; urdfdom's refusal
    (e.g. a <limit> without effort) is a one-line :class:`RobotFileError`."""
    try:
        return (pin.buildModelFromUrdf(str(desc.urdf_path)) if text is None
                else pin.buildModelFromXML(text))
    except (ValueError, RuntimeError) as exc:
        raise RobotFileError(
            f"pinocchio cannot build a model from {desc.urdf_path} ({str(exc).strip()}; urdfdom "
            "printed the cause above, e.g. a <limit> without effort/velocity); fix the file") from None


@dataclass
class RobotModel:
    """A robot model (pinocchio model and data, tip frame, limits) of eq. (1).

    ``description`` is the :class:`RobotDescription` it was built from (``None`` for a model
    assembled by hand: the Panda is then assumed by the DART plant).
    """

    model: pin.Model
    limits: Limits
    mass_scale: float = 1.0
    payload_kg: float = 0.0
    tip_frame: str = TIP_FRAME
    link_mass_error: float = 0.0
    link_seed: int = 0
    description: RobotDescription | None = None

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

    @property
    def n_joints(self) -> int:
        return self.model.nv

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.names[i] for i in range(1, self.model.njoints))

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


def load_robot(
    spec="panda",
    mass_scale: float = 1.0,
    payload_kg: float = 0.0,
    payload_com: np.ndarray | None = None,
    link_mass_error: float = 0.0,
    link_seed: int = 0,
    armature=None,
) -> RobotModel:
    """The robot of ``spec`` (:class:`RobotSpec`, a built-in name, or a mapping of its fields).

    ``mass_scale``/payload build a "true" model; ``link_mass_error`` e > 0 first perturbs every
    body of :attr:`RobotDescription.bodies` by :meth:`LinkPerturbation.draw` (e, ``link_seed``),
    ``mass_scale`` and the payload then act on the perturbed model exactly as on the nominal one
    (e = 0 is the nominal model, bit for bit). ``armature`` (n numbers >= 0, kg m²) sets
    pinocchio's ``Model.armature``, the reflected motor inertia added to the diagonal of B(q).
    """
    desc = spec if isinstance(spec, RobotDescription) else describe_robot(RobotSpec.of(spec))
    n = desc.n_joints
    pert = LinkPerturbation.draw(link_mass_error, link_seed, len(desc.bodies))
    if pert is None:
        model = _reduced_nominal_of(desc)
    else:
        model = _reduce(_build_full(desc, perturbed_urdf_text(pert, desc.text, desc)), desc)
    if mass_scale != 1.0:
        model = scale_inertias(model, mass_scale)
    else:
        model = model.copy()
    if payload_kg:
        model = add_tip_payload(model, payload_kg, payload_com, desc.tip_frame)
    if armature is not None:
        model.armature = validate_friction("armature", armature, n)
    limits = Limits(
        tau_max=desc.tau_max.copy(), dq_max=desc.dq_max.copy(), ddq_max=desc.ddq_max.copy(),
        q_min=model.lowerPositionLimit.copy(),
        q_max=model.upperPositionLimit.copy(),
    )
    return RobotModel(model=model, limits=limits, mass_scale=mass_scale, payload_kg=payload_kg,
                      tip_frame=desc.tip_frame, link_mass_error=float(link_mass_error),
                      link_seed=int(link_seed), description=desc)


def load_panda(
    torque_set: str | np.ndarray = "cylindrical",
    mass_scale: float = 1.0,
    payload_kg: float = 0.0,
    payload_com: np.ndarray | None = None,
    tip_frame: str = TIP_FRAME,
    link_mass_error: float = 0.0,
    link_seed: int = 0,
    armature=None,
) -> RobotModel:
    """The 7-DOF Panda with the Table I torque set (or 7 numbers): :func:`load_robot` of
    ``RobotSpec("panda", torque_limits=torque_set, tip_frame=tip_frame)``.

    ``link_mass_error`` e > 0 first perturbs every body of :data:`PERTURBED_BODIES` by the draw of
    :meth:`LinkPerturbation.draw` (e, ``link_seed``); ``mass_scale`` and the payload then act on
    the perturbed model exactly as on the nominal one. e = 0 is today's model, bit for bit.
    ``armature`` (7 numbers >= 0, kg m²) sets pinocchio's ``Model.armature``, the reflected motor
    inertia added to the diagonal of B(q) (the plant's ``PandaPlant(armature=...)``).
    """
    tl = torque_set if isinstance(torque_set, str) else tuple(torque_limits(torque_set))
    spec = RobotSpec("panda", tip_frame=tip_frame, torque_limits=tl)
    return load_robot(spec, mass_scale=mass_scale, payload_kg=payload_kg, payload_com=payload_com,
                      link_mass_error=link_mass_error, link_seed=link_seed, armature=armature)
