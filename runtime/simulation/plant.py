"""The simulated "true" robot of the paper's Sec. IV (the Panda, or any arm of
:func:`opvc_codegen.robot_description.describe_robot`), integrated by DART.

The plant is the same URDF text the nominal pinocchio model (``opvc_codegen.model``) is built from
(:attr:`RobotDescription.text <opvc_codegen.robot_description.RobotDescription>`: continuous joints already
rewritten as revolute), loaded into DART with:

* a fixed base (the URDF root is welded to the world);
* every locked joint (movable but not actuated: the Panda's two finger joints) turned into a fixed
  joint, so the DOF are exactly the actuated chain and the locked links ride on their parent like
  pinocchio's ``buildReducedModel`` at the neutral (zero) position;
* every joint's viscous damping set to 0 (the URDF declares some; the nominal model has none);
* no visual or collision geometry (stripped from the URDF text before parsing), so the world has
  no collision work to do; joint position limits are not enforced (no constraint forces), the
  path planner keeps the reference inside them;
* every body's mass *and* rotational inertia multiplied by ``mass_scale`` (default 1.1: the paper's
  10 % heavier robot, hand included), the centre of mass unchanged - the DART counterpart of
  :func:`opvc_codegen.model.scale_inertias`;
* an optional point payload of ``payload_kg`` at the tip frame (``panda_hand_tcp``; plus an offset
  ``payload_com`` expressed in that frame), not scaled by ``mass_scale`` - the counterpart of
  :func:`opvc_codegen.model.add_tip_payload`, so ``RobotPlant(m, p, c, robot=spec)`` and
  ``load_robot(spec, mass_scale=m, payload_kg=p, payload_com=c)`` have the same inverse dynamics.

* optional per-link model error ``link_mass_error`` / ``link_seed``
  (:class:`opvc_codegen.model_error.LinkPerturbation`): the skeleton is parsed from the *same*
  perturbed URDF text as ``load_robot(spec, link_mass_error=e, link_seed=k)``, so plant and pinocchio
  model have identical inertial parameters (mass_scale and payload act on top, as above);
* optional joint friction, ``viscous_friction`` F_v (N m s/rad) and
  ``coulomb_friction`` F_c (N m), per joint, and optionally ``coulomb_velocity`` v_s (rad/s) that
  smooths sign(q̇) into tanh(q̇/v_s) (:class:`opvc_codegen.model_error.JointFriction`).

Friction is applied as an explicit joint torque τ_f = −F_v q̇_k − F_c sign(q̇_k) from the state at
the start of each step, added to the (clipped) motor torque and held over the step like it. DART's
own joint damping is integrated implicitly (its articulated inertia gets a dt·d term) and its
Coulomb friction is a velocity constraint solved by the LCP, so neither equals the formula above
in closed form; the explicit torque does, to rounding, which is what the tests check (one step
q̇_{k+1} = q̇_k + dt·ABA(q_k, q̇_k, τ + τ_f)). The price is the usual explicit-Coulomb chatter:
a joint that would stick instead oscillates about q̇ = 0 with amplitude ≈ dt (F_c + |τ|)/B_jj
(sign(0) = 0, so a joint exactly at rest feels no Coulomb torque): on the Panda's wrist,
(B⁻¹)_77 ≈ 150 kg⁻¹m⁻², F_c = 0.3 N m gives ≈ 0.04 rad/s of velocity chatter. The smooth form
with v_s > dt F_c (B⁻¹)_jj has none (Gaz et al.'s identified v_s = 2/φ2 ≈ 0.1-0.4 rad/s satisfies
it on every joint). :meth:`inverse_dynamics`
includes the friction: it returns the motor torque that produces q̈ at (q, q̇).

Motor inertia (``armature`` J, kg m², per joint; default 0): the rotor inertia reflected through
the gearbox, which the URDF does not model. It adds J to the diagonal of B(q) (pinocchio's
``Model.armature``, :func:`opvc_codegen.model.load_panda` ``armature=``). DART's Python binding
has no rotor inertia, so it is applied exactly through the joint force: with the motor and friction
torque τ, q̈ = (B + J)⁻¹(τ − C − G) is solved from DART's own B and C + G at the step's state and
DART is given τ − J q̈, whose forward dynamics return that same q̈. Why it matters: the
experiment's law (37) has D_q = 15 N m s/rad on joint 7, whose link-side inertia is only
1/(B⁻¹)_77 ≈ 0.005-0.007 kg m² on this URDF, so dt D (B⁻¹)_77 ≈ 2.3-3.1 > 2 and the 1 kHz loop is
unstable without the motor inertia a real joint has.

Actuation delay (``delay_steps`` d): the command given to :meth:`step` k reaches the joints in
step k + d (a FIFO of d commands). Before the first d commands have gone through, the plant
applies the torque it held before t = 0: ``reset(..., tau_hold=...)``, by default the first
command it is given (the controller ran before t = 0 holding the start state with the same law).
Clipping and the saturation count act on the torque actually applied.

Friction shape and error (``friction_model``, ``friction_offset``, ``friction_error``,
``friction_seed``): ``"gaz"`` is Gaz et al.'s whole identified sigmoid with its offset φ3 (asymmetric
about q̇ = 0), and the per-joint error scales F_c, F_v and v_s of the plant only; the controller's F̂
of (37) is its own model (:func:`opvc_codegen.scenario.controller_friction`), so plant and controller
may disagree in shape and size, as on the real robot.

Torque rate limit (``torque_rate_limit``, N m/s per joint): libfranka's ``limitRate`` with
``kMaxTorqueRate`` = 1000 N m/s, which a real Panda's interface applies to the torque the *user*
sends (franka::Torques: "without gravity and friction", which the robot adds itself). :meth:`step`
gets the whole command τ and ``tau_robot``, the part the robot adds (the control law's
:meth:`~opvc_runtime.control.controller.ControlLaw.robot_torque`: Ĝ(q) + F̂ for (37), Ĝ(q) for (18), at the
measurement the law used); the user torque u = τ − tau_robot may change by at most rate·dt per
step against the last u sent (libfranka: last + clip((u − last)/dt, ±rate)·dt; here a joint within
the bound keeps its u exactly), then τ = u + tau_robot goes on (delay, clipping). Steps on which any
joint was limited are counted in :attr:`rate_limited_steps`. Before t = 0 the last u is 0 (at rest
the robot holds itself). The limit acts before the delay FIFO (libfranka limits on the PC side).

Integration: ``World.step`` with time step ``dt`` / ``substeps`` (default 1 ms), gravity (0, 0, -9.81) m/s². DART's
scheme is semi-implicit (symplectic) Euler: from the applied torque it computes the forward
dynamics q̈_k = B(q_k)^-1 (τ_k - C(q_k, q̇_k) - G(q_k)), integrates the velocity first,
q̇_{k+1} = q̇_k + dt q̈_k, then the position with the *new* velocity, q_{k+1} = q_k + dt q̇_{k+1}.
The motor torque is held constant (zero-order hold) over the control step; with ``substeps``
k > 1 DART takes k steps of dt/k under it, friction and the armature solve evaluated at each
sub-step's state (the convergence of the 1 ms integration: tests/test_plant_features.py).

The actuators cannot exceed Table I: :meth:`PandaPlant.step` clips the command to ±``tau_max``,
reports whether any joint saturated and counts those steps in :attr:`PandaPlant.saturated_steps`.
Non-finite inputs or states raise :class:`~opvc_codegen.errors.InputShapeError` /
:class:`~opvc_codegen.errors.SimulationError` (DART itself would only print warnings).
"""

from __future__ import annotations

import math

import dartpy as dart
import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from opvc_codegen.errors import InputShapeError, ScenarioError, SimulationError
from opvc_codegen.defaults import CONTROL_DT, N_JOINTS
from opvc_codegen.model_error import JointFriction, LinkPerturbation, perturbed_urdf_text, validate_friction
from opvc_codegen.robot_description import RobotDescription, RobotSpec, describe_robot

from opvc_runtime.simulation.dart_model import add_point_mass, dart_load_messages, load_skeleton

GRAVITY = np.array([0.0, 0.0, -9.81])
#: The Panda's actuated joints (DOF order of its plant).
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, N_JOINTS + 1))


def _description(robot) -> RobotDescription:
    """The :class:`RobotDescription` of a spec, a built-in name, a description or a RobotModel."""
    if isinstance(robot, RobotDescription):
        return robot
    desc = getattr(robot, "description", None)
    if isinstance(desc, RobotDescription):
        return desc
    if getattr(robot, "model", None) is not None and not isinstance(robot, (str, RobotSpec, dict)):
        return describe_robot("panda")  # a hand-made RobotModel: the Panda (model.RobotModel doc)
    return describe_robot(RobotSpec.of(robot))


def _as_array(name: str, value, n: int = N_JOINTS) -> np.ndarray:
    """``value`` as a float array of shape (n,) (not checked for finiteness)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputShapeError(f"{name} must be a numeric array of shape ({n},), got {value!r}") from None
    if arr.shape != (n,):
        raise InputShapeError(f"{name} must have shape ({n},), got shape {arr.shape}")
    return arr


def _vector(name: str, value, n: int = N_JOINTS) -> np.ndarray:
    """``value`` as a finite float array of shape (n,), else a clear :class:`InputShapeError`."""
    arr = _as_array(name, value, n)
    if arr.shape != (n,):
        raise InputShapeError(f"{name} must have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputShapeError(f"{name} must be finite, got {arr}")
    return arr


def _rate_limit(value, n: int) -> np.ndarray | None:
    """``torque_rate_limit`` as n finite numbers >= 0 (N m/s; a number applies to every joint),
    None when off (None, or 0 on every joint); else a one-line :class:`ScenarioError`."""
    if value is None:
        return None
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    except (TypeError, ValueError):
        raise ScenarioError(f"torque_rate_limit must be a number or {n} numbers >= 0 (N m/s), "
                            f"got {value!r}") from None
    if not (np.all(np.isfinite(arr)) and np.all(arr >= 0)):
        raise ScenarioError(f"torque_rate_limit must be finite numbers >= 0 (N m/s), got {arr.tolist()}")
    if not arr.any():
        return None
    arr.setflags(write=False)
    return arr


class RobotPlant:
    """DART simulation of a robot with scaled masses, optional tip payload and torque clipping.

    Parameters
    ----------
    robot:
        Keyword only: a :class:`~opvc_codegen.robot_description.RobotSpec`, built-in name, description or
        :class:`~opvc_codegen.model.RobotModel` (default the Panda). n below is its joint count.
    mass_scale:
        Factor on every body's mass and rotational inertia (1.1 = the paper's true robot).
    payload_kg, payload_com:
        Point mass at the tip frame, ``payload_com`` (3,) offset in that frame.
    tau_max:
        Symmetric actuator limits (n,), default the robot's (the Panda: cylindrical set of Table I).
    dt:
        Integration step (s).
    link_mass_error, link_seed:
        Per-link model error e in [0, 1) and its seed (:class:`~opvc_codegen.model_error.LinkPerturbation`).
    viscous_friction, coulomb_friction, coulomb_velocity:
        F_v (N m s/rad), F_c (N m) and v_s (rad/s; 0 = ideal sign), n numbers >= 0 each, or None
        for zeros.
    delay_steps:
        Actuation delay d >= 0 in steps of ``dt``.
    armature:
        Reflected motor inertia J (kg m²) per joint, n numbers >= 0, or None for none.
    friction_model, friction_offset:
        The Coulomb term's shape, ``"tanh"`` (default) or ``"gaz"`` with the offsets φ3 (rad/s)
        (:class:`~opvc_codegen.model_error.JointFriction`).
    friction_error, friction_seed:
        Per-joint error e in [0, 1) on F_v, F_c and v_s (:meth:`JointFriction.scaled
        <opvc_codegen.model_error.JointFriction.scaled>`) and its seed.
    torque_rate_limit:
        libfranka's ``limitRate`` (N m/s per joint, a number or n numbers >= 0; 0 on a joint: no
        limit there; None: off) on the torque the user sends (module docstring).
    substeps:
        DART steps per control step ``dt`` (1 .. 100), the motor torque held over all of them.
    """

    def __init__(
        self,
        mass_scale: float = 1.1,
        payload_kg: float = 0.0,
        payload_com=None,
        tau_max: np.ndarray | None = None,
        dt: float = CONTROL_DT,
        link_mass_error: float = 0.0,
        link_seed: int = 0,
        viscous_friction=None,
        coulomb_friction=None,
        delay_steps: int = 0,
        coulomb_velocity=None,
        armature=None,
        *,
        robot="panda",
        friction_model: str = "tanh",
        friction_offset=None,
        friction_error: float = 0.0,
        friction_seed: int = 0,
        torque_rate_limit=None,
        substeps: int = 1,
    ) -> None:
        desc = _description(robot)
        self.description = desc
        self.n = desc.n_joints
        self._set_parameters(desc, mass_scale, payload_kg, payload_com, tau_max, dt, delay_steps,
                             torque_rate_limit, substeps)
        self._set_joint_dynamics(viscous_friction, coulomb_friction, coulomb_velocity, armature,
                                 friction_model, friction_offset, friction_error, friction_seed)
        self.perturbation = LinkPerturbation.draw(link_mass_error, link_seed, len(desc.bodies))
        self.link_mass_error = 0.0 if self.perturbation is None else self.perturbation.link_mass_error
        self.link_seed = int(link_seed)
        self._skel, self._tip = self._build_skeleton(desc)
        self._build_world(desc)
        self._allocate()
        self.reset(np.zeros(self.n))

    # ------------------------------------------------------------------ construction
    def _set_parameters(self, desc, mass_scale, payload_kg, payload_com, tau_max, dt, delay_steps,
                        torque_rate_limit, substeps) -> None:
        """Validate and store the scalar and per-joint parameters (one clear error each)."""
        n = self.n
        if not (isinstance(mass_scale, (int, float)) and math.isfinite(mass_scale) and mass_scale > 0):
            raise ScenarioError(f"mass_scale must be a positive number, got {mass_scale!r}")
        if not (isinstance(payload_kg, (int, float)) and math.isfinite(payload_kg) and payload_kg >= 0):
            raise ScenarioError(f"payload mass must be >= 0 kg, got {payload_kg!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ScenarioError(f"dt must be a positive number of seconds, got {dt!r}")
        tau_max = _vector("tau_max", desc.tau_max if tau_max is None else tau_max, n)
        if np.any(tau_max <= 0):
            raise ScenarioError(f"tau_max must be positive for every joint, got {tau_max}")
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, (int, np.integer)) or delay_steps < 0:
            raise ScenarioError(f"delay_steps must be an integer >= 0 (steps of dt), got {delay_steps!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or not 1 <= substeps <= 100:
            raise ScenarioError(f"substeps must be an integer in [1, 100] (DART steps per control step), "
                                f"got {substeps!r}")
        self.mass_scale = float(mass_scale)
        self.payload_kg = float(payload_kg)
        self.payload_com = np.zeros(3) if payload_com is None else _vector("payload_com", payload_com, 3).copy()
        self.tau_max = tau_max.copy()
        self.dt = float(dt)
        self.delay_steps = int(delay_steps)
        self.torque_rate_limit = _rate_limit(torque_rate_limit, n)
        self.substeps = int(substeps)

    def _set_joint_dynamics(self, viscous_friction, coulomb_friction, coulomb_velocity, armature,
                            friction_model, friction_offset, friction_error, friction_seed) -> None:
        """The plant's joint friction (with its shape and error) and motor inertia."""
        n = self.n
        self.friction = JointFriction.make(viscous_friction, coulomb_friction, coulomb_velocity, n,
                                           model=friction_model,
                                           offset=friction_offset).scaled(friction_error, friction_seed)
        self.viscous_friction = self.friction.viscous
        self.coulomb_friction = self.friction.coulomb
        self._friction = self.friction.active
        self.armature = validate_friction("armature", armature, n)
        self.armature.setflags(write=False)
        self._armature = bool(self.armature.any())

    def _build_skeleton(self, desc):
        """The DART skeleton (module docstring: locked joints fixed, no damping, spring or
        Coulomb term, no limit enforcement, masses scaled, payload at the tip) and its tip body."""
        pert = self.perturbation
        skel = load_skeleton(None if pert is None else perturbed_urdf_text(pert, desc.text, desc), desc)
        n = self.n
        if skel.getNumDofs() != n:
            raise SimulationError(f"DART {desc.name} has {skel.getNumDofs()} DOF, expected {n}")
        for i in range(skel.getNumJoints()):
            joint = skel.getJoint(i)
            joint.setLimitEnforcement(False)
            for k in range(joint.getNumDofs()):
                joint.setDampingCoefficient(k, 0.0)
                joint.setSpringStiffness(k, 0.0)
                joint.setCoulombFriction(k, 0.0)
        names = tuple(skel.getDof(i).getName() for i in range(n))
        if names != desc.joints:
            raise SimulationError(f"unexpected DART DOF order {names}, expected {desc.joints}")
        if self.mass_scale != 1.0:
            for i in range(skel.getNumBodyNodes()):
                body = skel.getBodyNode(i)
                inertia = body.getInertia()
                if inertia.getMass() == 0.0:  # massless frames (link8, tcp): nothing to scale
                    continue
                body.setInertia(dart.dynamics.Inertia(self.mass_scale * inertia.getMass(),
                                                      inertia.getLocalCOM(),
                                                      self.mass_scale * inertia.getMoment()))
        tip = skel.getBodyNode(desc.tip_frame)
        if tip is None:
            raise SimulationError(f"tip body {desc.tip_frame!r} is not in the DART {desc.name}")
        if self.payload_kg > 0:
            add_point_mass(tip, self.payload_kg, self.payload_com)
        return skel, tip

    def _build_world(self, desc) -> None:
        """The world (gravity, time step dt / substeps) and a clone of the skeleton for the
        dynamics queries, so that they never disturb the simulated state."""
        world = dart.simulation.World()
        world.setGravity(GRAVITY)
        world.setTimeStep(self.dt / self.substeps)
        world.addSkeleton(self._skel)
        self._world = world
        with dart_load_messages(desc.massless):
            self._id_skel = self._skel.clone()
        self._id_skel.setGravity(GRAVITY)
        # the ideal step's public calls, bound once (step_ideal)
        skel = self._skel
        self._h = float(world.getTimeStep())
        self._ideal_calls = (skel.setForces, skel.computeForwardDynamics, skel.integrateVelocities,
                             skel.integratePositions, skel.getPositions, skel.getVelocities)

    def _allocate(self) -> None:
        """Buffers of the step (allocated once)."""
        n = self.n
        self._tau = np.zeros(n)                 # clipped torque of the last step
        self._tau_f = np.zeros(n)               # friction torque of the last step
        self._fifo = np.zeros((self.delay_steps, n))  # ring buffer of delayed commands
        self._fifo_state = np.zeros(3, np.int64)  # [position, primed, tau_hold given]
        self._tau_hold = np.zeros(n)
        self._abs = np.zeros(n)                 # scratch
        self._force = np.zeros(n)               # motor + friction torque (scratch)
        self._diag = np.diag_indices(n)         # B + J: J on the diagonal
        self._neg_tau_max = -self.tau_max
        self._inv_tau_max = 1.0 / self.tau_max
        # the largest change of the user torque per step (inf: that joint unlimited)
        self._rate_step = (None if self.torque_rate_limit is None else
                           np.where(self.torque_rate_limit > 0, self.torque_rate_limit * self.dt, np.inf))
        self._user_last = np.zeros(n)           # the user torque sent last (rate limit)

    # ------------------------------------------------------------------ state
    def reset(self, q0, dq0=None, tau_hold=None) -> None:
        """Set the state (q0, dq0 default 0), :attr:`time` 0 and the counters :attr:`steps`,
        :attr:`saturated_steps` (steps whose command was clipped) and :attr:`rate_limited_steps` to 0.

        ``tau_hold`` (n,): with ``delay_steps`` d > 0, the torque applied during the first d steps
        (default: the first command given to :meth:`step`). The delay FIFO is emptied. With
        ``torque_rate_limit`` the last user torque is 0 (at rest the robot holds itself).
        """
        n = self.n
        q0 = _as_array("q0", q0, n)
        dq0 = np.zeros(n) if dq0 is None else _as_array("dq0", dq0, n)
        for name, v in (("q0", q0), ("dq0", dq0)):
            if not np.all(np.isfinite(v)):
                raise SimulationError(f"non-finite initial state at t = 0.000 s: {name} = {v}")
        self._world.reset()
        self._world.setTime(0.0)
        self.time = 0.0  # the plant's clock (s), summed as World.step sums it
        self._skel.setPositions(q0)
        self._skel.setVelocities(dq0)
        self._skel.resetAccelerations()
        self._skel.resetGeneralizedForces()
        self._tau.fill(0.0)
        self._tau_f.fill(0.0)
        self._fifo_state[:] = (0, 0, tau_hold is not None)
        if tau_hold is not None:
            self._tau_hold[:] = _vector("tau_hold", tau_hold, n)
        self._q = q0.copy()
        self._dq = dq0.copy()
        self._user_last.fill(0.0)
        self.saturated_steps = 0
        self.rate_limited_steps = 0
        self.steps = 0

    @property
    def needs_python_step(self) -> bool:
        """True when a feature only :meth:`step` (Python, dartpy) implements is on: the torque
        rate limit, sub-steps or the ``"gaz"`` friction shape; the compiled loop's ideal-plant fast
        path (:attr:`ideal`) declines then."""
        return (self.torque_rate_limit is not None or self.substeps > 1
                or self.friction.model != "tanh")

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def dq(self) -> np.ndarray:
        return self._dq.copy()

    @property
    def tau_applied(self) -> np.ndarray:
        """The (clipped) torque applied during the last step."""
        return self._tau.copy()

    @property
    def tau_friction(self) -> np.ndarray:
        """The friction torque −F_v q̇ − F_c sign(q̇) that acted during the last step."""
        return self._tau_f.copy()

    def friction_torque(self, dq) -> np.ndarray:
        """τ_f(q̇) = −F_v q̇ − F_c sign(q̇) (or tanh(q̇/v_s)), the joint friction torque at ``dq``."""
        return -self.friction.torque(dq)

    @property
    def ndof(self) -> int:
        return self._skel.getNumDofs()

    @property
    def skeleton(self) -> dart.dynamics.Skeleton:
        return self._skel

    @property
    def world(self) -> dart.simulation.World:
        """The DART world that holds :attr:`skeleton` (its time step is dt / substeps)."""
        return self._world

    @property
    def has_joint_dynamics(self) -> bool:
        """True when joint friction or armature act: :meth:`step` adds them to the motor torque."""
        return self._friction or self._armature

    @property
    def ideal(self) -> bool:
        """True when :meth:`step_ideal` is this plant's step: no friction, armature, delay, rate
        limit, sub-steps or friction shape other than tanh (all of which only :meth:`step` has)."""
        return not (self.has_joint_dynamics or self.delay_steps or self.needs_python_step)

    # ------------------------------------------------------------------ dynamics
    def step(self, tau_cmd, tau_robot=None) -> bool:
        """Clip ``tau_cmd`` to ±tau_max, apply it for one ``dt`` step; True if any joint saturated.

        With ``torque_rate_limit`` the user's part ``tau_cmd − tau_robot`` is rate-limited first
        (``tau_robot``: what the robot adds itself, gravity and its friction compensation; None:
        nothing, the whole command is the user's; module docstring). With ``delay_steps`` d > 0
        the torque applied is the command of d calls ago; with friction, τ_f(q̇) is added to the
        clipped torque (at every sub-step's q̇).

        Raises :class:`InputShapeError` for a wrong shape and :class:`SimulationError` for a
        non-finite command or a non-finite state after the step (naming the time).
        """
        try:
            tau = np.asarray(tau_cmd, dtype=float)
        except (TypeError, ValueError):
            raise InputShapeError(f"tau_cmd must be a numeric array of shape ({self.n},)") from None
        if tau.shape != (self.n,):
            raise InputShapeError(f"tau_cmd must have shape ({self.n},), got shape {tau.shape}")
        if self._rate_step is not None:
            tau = self._rate_limited(tau, tau_robot)
        if self.delay_steps:
            tau = self._delayed(tau)
        # Largest |tau_i| / tau_max_i in three ufunc calls; NaN propagates through maximum.
        ratio = self._abs
        np.abs(tau, out=ratio)
        np.multiply(ratio, self._inv_tau_max, out=ratio)
        r = float(np.maximum.reduce(ratio))
        saturated = False
        if not r <= 1.0:
            if not math.isfinite(r):
                raise SimulationError(f"non-finite torque command at t = {self.time:.3f} s: {tau}")
            saturated = True
            self.saturated_steps += 1
            np.minimum(tau, self.tau_max, out=self._tau)
            np.maximum(self._tau, self._neg_tau_max, out=self._tau)
        else:
            self._tau[:] = tau
        skel = self._skel
        dq = self._dq
        for _ in range(self.substeps):  # the motor torque held; friction and armature per sub-step
            if self._friction:
                # explicit friction at q̇ (see the module docstring for why not DART's own)
                self._tau_f[:] = self.friction.torque(dq)
                np.negative(self._tau_f, out=self._tau_f)
                force = np.add(self._tau, self._tau_f, out=self._force)
            else:
                force = self._tau
            if self._armature:
                # (B + J) q̈ = τ − C − G, then DART gets τ − J q̈ (module docstring)
                B = skel.getMassMatrix()
                B[self._diag] += self.armature
                # B + J is symmetric positive definite: LAPACK's Cholesky solve, without
                # numpy.linalg.solve's per-call overhead (a third of this step)
                _, ddq, info = _dposv(B, force - skel.getCoriolisAndGravityForces())
                if info:
                    raise SimulationError(f"B + J is not positive definite at t = {self.time:.3f} s "
                                          f"(LAPACK dposv info {info}): q = {self._q}")
                force = force - self.armature * ddq
            skel.setForces(force)
            self._world.step()
            self.time += self._h
            q = skel.getPositions()
            dq = skel.getVelocities()
        self.steps += 1
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            raise SimulationError(
                f"simulation diverged at t = {self.time:.3f} s: q = {q}, dq = {dq}"
            )
        self._q = q
        self._dq = dq
        return saturated

    def step_ideal(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """One ``dt`` step of an :attr:`ideal` plant under a torque already within ±tau_max (the
        compiled step clips and flags saturation itself): returns the new (q, q̇), this plant's
        own arrays (do not modify them).

        The steps of ``World.step`` for this world through dartpy's public API (``setForces``,
        forward dynamics, velocity then position integration, ``getPositions``/``getVelocities``):
        one skeleton, no contacts and no enforced limits leave its constraint solver nothing to
        do, and skipping it saves ~20 % of the DART time. No per-step validation: the caller
        counts saturated steps (:attr:`saturated_steps`) and checks the state for finiteness
        (the compiled step flags a non-finite state it is given).
        """
        set_forces, fwd, int_v, int_q, get_q, get_dq = self._ideal_calls
        h = self._h
        set_forces(tau)
        fwd()
        int_v(h)
        int_q(h)
        self.time += h  # World.step's own clock (mTime += dt)
        self.steps += 1
        q = self._q = get_q()
        dq = self._dq = get_dq()
        return q, dq

    def _rate_limited(self, tau: np.ndarray, tau_robot) -> np.ndarray:
        """libfranka's ``limitRate`` on the user torque u = ``tau`` − ``tau_robot``: where
        |u − u_last| > rate·dt, u = u_last ± rate·dt (a joint within the bound keeps its u
        exactly); returns u + ``tau_robot`` and counts the step if any joint was limited."""
        if not np.isfinite(tau).all():
            raise SimulationError(f"non-finite torque command at t = {self.time:.3f} s: {tau}")
        robot = (tau_robot if tau_robot is None or (isinstance(tau_robot, np.ndarray) and tau_robot.shape == tau.shape)
                 else _vector("tau_robot", tau_robot, self.n))
        user = tau if robot is None else tau - robot
        d = user - self._user_last
        over = np.abs(d) > self._rate_step
        if over.any():
            self.rate_limited_steps += 1
            user = np.where(over, self._user_last + np.copysign(self._rate_step, d), user)
            tau = np.where(over, user if robot is None else user + robot, tau)
        self._user_last[:] = user
        return tau

    def _delayed(self, tau: np.ndarray) -> np.ndarray:
        """Push ``tau`` into the d-step FIFO and return the command that is due now."""
        if not np.isfinite(tau).all():  # fail now, not d steps later
            raise SimulationError(f"non-finite torque command at t = {self.time:.3f} s: {tau}")
        fifo, state = self._fifo, self._fifo_state
        if not state[1]:
            fifo[:] = self._tau_hold if state[2] else tau
            state[1] = 1
        k = int(state[0])
        out = fifo[k].copy()
        fifo[k] = tau
        state[0] = (k + 1) % self.delay_steps
        return out

    def tip_position(self) -> np.ndarray:
        """Position (m) of the tip frame (the Panda's ``panda_hand_tcp``) in the base (world) frame."""
        return self._tip.getWorldTransform().translation()

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """DART's τ = (B(q) + J) q̈ + C(q, q̇) + G(q) − τ_f(q̇) of the plant: the motor torque that
        gives q̈ at (q, q̇), armature and friction included (on a copy; the state is untouched)."""
        q = _vector("q", q, self.n)
        dq = _vector("dq", dq, self.n)
        ddq = _vector("ddq", ddq, self.n)
        s = self._id_skel
        s.setPositions(q)
        s.setVelocities(dq)
        s.setAccelerations(ddq)
        s.computeInverseDynamics()
        tau = s.getForces()
        if self._armature:
            tau = tau + self.armature * ddq
        if self._friction:
            tau = tau - self.friction_torque(dq)
        return tau

    def mass_matrix(self, q) -> np.ndarray:
        """DART's joint-space mass matrix B(q) (+ J on the diagonal) of the plant (on a copy)."""
        s = self._id_skel
        s.setPositions(_vector("q", q, self.n))
        B = s.getMassMatrix()
        if self._armature:
            B[self._diag] += self.armature
        return B


#: The Panda plant: :class:`RobotPlant` with its default ``robot="panda"`` (same signature).
PandaPlant = RobotPlant
