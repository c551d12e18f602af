"""The model errors of the "true" robot (Sec. IV and beyond): per-link inertial errors and joint
friction, validated once.

Per-link model error (``[true_model] link_mass_error = e``, ``link_seed``): a
:class:`LinkPerturbation` changes the inertial parameters body by body *in the URDF text*
(:func:`perturbed_urdf_text`), and that same text is what both the pinocchio model
(``load_robot(spec, link_mass_error=e, link_seed=k)``) and the DART plant
(``RobotPlant(spec, link_mass_error=e, link_seed=k)``) are built from, so the two are identical by
construction. The bodies are :attr:`~opvc_codegen.robot_description.RobotDescription.bodies`
(see :func:`~opvc_codegen.robot_description.perturbed_bodies`); for the Panda they are
:data:`PERTURBED_BODIES`. Joint friction of the plant (and the controller's model of it):
:class:`JointFriction`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .defaults import N_JOINTS
from .errors import ScenarioError
from .robot_description import urdf_path

#: The Panda's perturbed bodies (:func:`perturbed_bodies` of its description), in draw order: the
#: seven moving links and the hand. The hand is one rigid body *together with its two fingers*
#: (they are locked, eq. (1) has 7 DOF): the three URDF links ``panda_hand``,
#: ``panda_leftfinger``, ``panda_rightfinger`` get the hand's one (u, v). ``panda_link0`` (the
#: base, welded to the world) has no dynamic effect; ``panda_link8`` and ``panda_hand_tcp`` are
#: massless frames.
PERTURBED_BODIES = tuple(f"panda_link{i}" for i in range(1, 8)) + ("panda_hand",)
#: URDF links merged into a perturbed body of the Panda (the body's own link first).
BODY_PARTS: dict[str, tuple[str, ...]] = {
    **{b: (b,) for b in PERTURBED_BODIES[:-1]},
    "panda_hand": ("panda_hand",) + tuple(f"panda_{s}finger" for s in ("left", "right")),
}


def validate_link_mass_error(value) -> float:
    """``link_mass_error`` as a float in [0, 1), else a one-line :class:`ScenarioError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ScenarioError(f"link_mass_error must be a number in [0, 1), got {value!r}")
    e = float(value)
    if not (math.isfinite(e) and 0.0 <= e < 1.0):
        raise ScenarioError(
            f"link_mass_error must be in [0, 1) (a relative error; 1 would allow zero mass), got {value!r}"
        )
    return e


def validate_link_seed(value) -> int:
    """``link_seed`` as a non-negative int (a numpy seed), else a one-line :class:`ScenarioError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ScenarioError(f"link_seed must be a non-negative integer, got {value!r}")
    return int(value)


def validate_friction(name: str, value, n: int = N_JOINTS) -> np.ndarray:
    """A per-joint coefficient list (``n`` finite numbers >= 0, default the Panda's 7), else a
    one-line error.

    ``None`` means zeros. Used for ``viscous_friction`` (N m s/rad), ``coulomb_friction`` (N m),
    ``coulomb_velocity`` (rad/s) and ``armature`` (kg m²) of the true robot.
    """
    if value is None:
        return np.zeros(n)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{name} must be a list of {n} numbers >= 0, got {value!r}") from None
    if arr.shape != (n,):
        raise ScenarioError(
            f"{name} must be a list of {n} numbers (one per joint), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ScenarioError(f"{name} must be {n} finite numbers >= 0, got {arr.tolist()}")
    return arr.copy()


#: ``[true_model] friction_model``: the shape of the plant's Coulomb term (:class:`JointFriction`).
FRICTION_MODELS = ("tanh", "gaz")
#: Largest |φ3| (rad/s) of ``friction_offset``: Gaz et al.'s identified offsets are below 0.05 rad/s.
MAX_FRICTION_OFFSET = 1.0


def validate_friction_model(value) -> str:
    """``friction_model`` as one of :data:`FRICTION_MODELS`, else a one-line error."""
    if value not in FRICTION_MODELS:
        raise ScenarioError(f"friction_model must be one of {', '.join(map(repr, FRICTION_MODELS))}, "
                            f"got {value!r}")
    return str(value)


def validate_friction_offset(value, n: int = N_JOINTS) -> np.ndarray:
    """``friction_offset`` φ3 (rad/s): n finite numbers of either sign, |φ3| <=
    :data:`MAX_FRICTION_OFFSET`, ``None`` for zeros; else a one-line error."""
    if value is None:
        return np.zeros(n)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"friction_offset must be a list of {n} numbers (rad/s), got {value!r}") from None
    if arr.shape != (n,):
        raise ScenarioError(f"friction_offset must be a list of {n} numbers (one per joint), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > MAX_FRICTION_OFFSET):
        raise ScenarioError(f"friction_offset must be {n} finite numbers in [-{MAX_FRICTION_OFFSET:g}, "
                            f"{MAX_FRICTION_OFFSET:g}] rad/s, got {arr.tolist()}")
    return arr.copy()


def validate_friction_error(value) -> float:
    """``friction_error`` as a float in [0, 1) (a relative error), else a one-line error."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ScenarioError(f"friction_error must be a number in [0, 1), got {value!r}")
    e = float(value)
    if not (math.isfinite(e) and 0.0 <= e < 1.0):
        raise ScenarioError(f"friction_error must be in [0, 1) (a relative error; 1 would allow zero "
                            f"friction or v_s), got {value!r}")
    return e


@dataclass(frozen=True)
class JointFriction:
    """Joint friction: F(q̇) = F_v q̇ + F_c σ(q̇), per joint; the plant's, or the
    controller's own model of it (F̂ of (37)).

    ``model = "tanh"`` (default): σ(q̇) = sign(q̇) where ``coulomb_velocity`` v_s = 0 (ideal
    Coulomb friction), σ(q̇) = tanh(q̇ / v_s) where v_s > 0. This smooth form is exactly the
    symmetric part of the sigmoid model Gaz et al. (RA-L 2019) identified on the Panda,
    φ1 / (1 + exp(−φ2 q̇)) − φ1/2 = (φ1/2) tanh(φ2 q̇ / 2), i.e. F_c = φ1/2, v_s = 2/φ2.

    ``model = "gaz"``: their whole sigmoid, with the offset φ3 (``offset``, rad/s):
    F(q̇) = F_v q̇ + φ1/(1 + exp(−φ2 (q̇ + φ3))) − φ1/(1 + exp(−φ2 φ3))  (Gaz, Cognetti, Oliva,
    Robuffo Giordano, De Luca, "Dynamic identification of the Franka Emika Panda robot with
    retrieval of feasible parameters using penalty-based optimization", IEEE RA-L 4(4), 2019),
    computed as F_c [tanh((q̇ + φ3)/v_s) − tanh(φ3/v_s)] with φ1 = 2 F_c, φ2 = 2/v_s (the same
    function; 1/(1 + e^(−x)) = (1 + tanh(x/2))/2): asymmetric, F(0) = 0, and with φ3 = 0 the tanh
    model. It needs v_s > 0 wherever F_c > 0.

    The friction torque acting on the joints is −F(q̇); F(q̇) is what the motors must add to overcome it.
    """

    viscous: np.ndarray
    coulomb: np.ndarray
    coulomb_velocity: np.ndarray
    model: str = "tanh"
    offset: np.ndarray | None = None   # φ3 (rad/s) of model = "gaz"; None: zeros

    @classmethod
    def make(cls, viscous_friction=None, coulomb_friction=None, coulomb_velocity=None,
             n: int = N_JOINTS, *, model: str = "tanh", offset=None) -> "JointFriction":
        """Validated (one-line :class:`ScenarioError`); ``None`` entries mean zeros; n joints."""
        fv = validate_friction("viscous_friction", viscous_friction, n)
        fc = validate_friction("coulomb_friction", coulomb_friction, n)
        vs = validate_friction("coulomb_velocity", coulomb_velocity, n)
        model = validate_friction_model(model)
        phi3 = validate_friction_offset(offset, n)
        if model == "tanh" and phi3.any():
            raise ScenarioError('friction_offset is the φ3 of friction_model = "gaz"; remove it or set '
                                'friction_model = "gaz"')
        if model == "gaz" and np.any((fc > 0) & (vs <= 0)):
            bad = [j + 1 for j in np.flatnonzero((fc > 0) & (vs <= 0))]
            raise ScenarioError(f'friction_model = "gaz" needs coulomb_velocity > 0 (v_s = 2/φ2) on every '
                                f"joint with coulomb_friction > 0 (joints {bad})")
        for arr in (fv, fc, vs, phi3):
            arr.setflags(write=False)
        return cls(fv, fc, vs, model, phi3 if model == "gaz" else None)

    def scaled(self, friction_error: float, friction_seed: int = 0) -> "JointFriction":
        """This friction with a per-joint error: F_v, F_c × (1 + u_j), v_s × (1 + w_j), u, w
        uniform in ±``friction_error``; draw order ``rng = numpy.random.default_rng(friction_seed)``,
        ``u = rng.uniform(-e, e, n)``, then ``w = rng.uniform(-e, e, n)``. e = 0: ``self``."""
        e = validate_friction_error(friction_error)
        if isinstance(friction_seed, bool) or not isinstance(friction_seed, (int, np.integer)) or friction_seed < 0:
            raise ScenarioError(f"friction_seed must be a non-negative integer, got {friction_seed!r}")
        if e == 0.0:
            return self
        seed = int(friction_seed)
        rng = np.random.default_rng(seed)
        n = self.viscous.shape[0]
        u = rng.uniform(-e, e, n)
        w = rng.uniform(-e, e, n)
        out = [a * (1.0 + x) for a, x in ((self.viscous, u), (self.coulomb, u), (self.coulomb_velocity, w))]
        for arr in out:
            arr.setflags(write=False)
        return JointFriction(*out, self.model, self.offset)

    @property
    def active(self) -> bool:
        return bool(self.viscous.any() or self.coulomb.any())

    def __post_init__(self) -> None:
        # the gaz shape's constant parts, once (torque() runs at every plant step)
        if self.model == "gaz":
            div = np.where(self.coulomb_velocity > 0, self.coulomb_velocity, 1.0)
            phi3 = np.zeros_like(div) if self.offset is None else np.asarray(self.offset, float)
            object.__setattr__(self, "_gaz", (phi3 / div, 1.0 / div, np.tanh(phi3 / div)))

    def torque(self, dq) -> np.ndarray:
        """F(q̇) (N m), a fresh array (class docstring)."""
        dq = np.asarray(dq, dtype=float)
        vs = self.coulomb_velocity
        if self.model == "gaz":
            phi3_div, inv_div, tanh_phi3 = self._gaz
            return self.viscous * dq + self.coulomb * (np.tanh(dq * inv_div + phi3_div) - tanh_phi3)
        if vs.any():
            sigma = np.where(vs > 0, np.tanh(dq / np.where(vs > 0, vs, 1.0)), np.sign(dq))
        else:
            sigma = np.sign(dq)
        return self.viscous * dq + self.coulomb * sigma


@dataclass(frozen=True)
class LinkPerturbation:
    """Per-body model error of the true robot: u (nb,) on mass and inertia, v (nb, 3) on
    CoM, nb the number of bodies (the Panda: 8, :data:`PERTURBED_BODIES`).

    For body b of :attr:`RobotDescription.bodies` (row b of ``u``, ``v``):

    * mass m_b → (1 + u_b) m_b;
    * rotational inertia → (1 + u_b) I_b, where I_b is the inertia tensor *about the body's own
      centre of mass* (the URDF ``<inertia>``): the body keeps its shape and only its density
      changes, exactly like ``mass_scale``; the inertia about the joint axis then follows by the
      parallel-axis theorem from the new mass and CoM;
    * CoM c_b → (1 + v_b) ∘ c_b, componentwise in the body's link frame (a component that is 0
      stays 0).

    A body with several parts (the Panda's hand + fingers) is perturbed as one rigid body: all
    parts get mass and inertia × (1 + u), and all are translated by the same δ = v ∘ c_merged
    (body frame), which moves the merged CoM to (1 + v) ∘ c_merged and leaves the merged inertia
    about its CoM scaled by exactly (1 + u).

    Draw order (fixed): ``rng = numpy.random.default_rng(link_seed)``;
    ``u = rng.uniform(-e, e, nb)``, then ``v = rng.uniform(-e, e, (nb, 3))`` (rows in body
    order, columns x, y, z).
    """

    link_mass_error: float
    link_seed: int
    u: np.ndarray
    v: np.ndarray

    @classmethod
    def draw(cls, link_mass_error: float, link_seed: int = 0,
             n_bodies: int = len(PERTURBED_BODIES)) -> "LinkPerturbation | None":
        """The perturbation for (e, seed) of ``n_bodies`` bodies (default the Panda's 8);
        ``None`` when e = 0 (the nominal model, untouched)."""
        e = validate_link_mass_error(link_mass_error)
        seed = validate_link_seed(link_seed)
        if e == 0.0:
            return None
        rng = np.random.default_rng(seed)
        nb = int(n_bodies)
        u = rng.uniform(-e, e, nb)
        v = rng.uniform(-e, e, (nb, 3))
        u.setflags(write=False)
        v.setflags(write=False)
        return cls(e, seed, u, v)


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return pin.rpy.rpyToMatrix(*map(float, rpy))


def _floats(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split()])


def _fmt(x) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


_LINK_RE = r'(<link\b[^>]*?\bname="{name}"[^>]*?(?<!/)>)(.*?)(</link>)'
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _link_inertial(text: str, name: str) -> tuple[re.Match, float, np.ndarray] | None:
    """(match of the link's body, mass, CoM); ``None`` for a link without ``<inertial>``."""
    m = re.search(_LINK_RE.format(name=re.escape(name)), text, flags=re.S)
    if m is None:
        raise ScenarioError(f"link {name!r} not found in the URDF text")
    body = m.group(2)
    if "<inertial" not in body:
        return None
    mass = re.search(r'<mass\s+value="([^"]+)"', body)
    origin = re.search(r'<inertial>.*?<origin\b[^>]*\bxyz="([^"]+)"', body, flags=re.S)
    if mass is None:
        raise ScenarioError(f"link {name!r} of the URDF has an <inertial> without <mass>")
    return m, float(mass.group(1)), _floats(origin.group(1)) if origin else np.zeros(3)


def _joint_to(text: str, child: str) -> tuple[str, np.ndarray, np.ndarray]:
    """(parent link, origin xyz, rotation parent → child) of the joint whose child is ``child``."""
    for m in re.finditer(r"<joint\b.*?</joint>", text, flags=re.S):
        j = m.group(0)
        if re.search(rf'<child\s+link="{re.escape(child)}"', j):
            parent = re.search(r'<parent\s+link="([^"]+)"', j)
            origin = re.search(r"<origin\b[^>]*>", j)
            tag = origin.group(0) if origin else ""
            xyz = re.search(r'\bxyz="([^"]+)"', tag)
            rpy = re.search(r'\brpy="([^"]+)"', tag)
            return (parent.group(1) if parent else "",
                    _floats(xyz.group(1)) if xyz else np.zeros(3),
                    _rpy_matrix(_floats(rpy.group(1)) if rpy else np.zeros(3)))
    raise ScenarioError(f"no joint with child link {child!r} in the URDF text")


def _rewrite_inertial(body: str, scale: float, delta: np.ndarray) -> str:
    """One link's XML body with mass and inertia × ``scale`` and the CoM moved by ``delta``."""
    def mass(m):
        return f'{m.group(1)}"{_fmt(scale * float(m.group(2)))}"'

    def inertia(m):
        tag = m.group(0)
        for k in _INERTIA_KEYS:
            tag = re.sub(rf'(\b{k}=)"([^"]+)"', lambda a: f'{a.group(1)}"{_fmt(scale * float(a.group(2)))}"', tag)
        return tag

    def origin(m):
        tag = m.group(0)
        return re.sub(r'(\bxyz=)"([^"]+)"', lambda a: f'{a.group(1)}"{_fmt(_floats(a.group(2)) + delta)}"', tag)

    def inertial(m):
        blk = m.group(0)
        blk = re.sub(r'(<mass\s+value=)"([^"]+)"', mass, blk)
        blk = re.sub(r"<inertia\b[^>]*>", inertia, blk)
        blk = re.sub(r"<origin\b[^>]*>", origin, blk)
        return blk

    out, n = re.subn(r"<inertial>.*?</inertial>", inertial, body, flags=re.S)
    if n != 1:
        raise ScenarioError(f"expected one <inertial> per link in the URDF, found {n}")
    return out


def _part_transform(text: str, body: str, part: str) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, offset) of link ``part`` in the frame of ``body``, through the joints between
    them at q = 0 (the locked joints' zero position)."""
    hops = []
    link = part
    while link != body:
        parent, xyz, R = _joint_to(text, link)
        if not parent:
            raise ScenarioError(f"link {part!r} is not attached to {body!r} in the URDF")
        hops.append((xyz, R))
        link = parent
    R_acc, off = hops[-1][1], hops[-1][0]
    for xyz, R in reversed(hops[:-1]):
        off = off + R_acc @ xyz
        R_acc = R_acc @ R
    return R_acc, off


def perturbed_urdf_text(pert: "LinkPerturbation", text: str | None = None,
                        description=None) -> str:
    """The robot's URDF (or ``text``) with the inertial parameters of ``pert`` (its docstring).

    ``description`` (a :class:`RobotDescription`, default the Panda's) gives the bodies and their
    parts; ``text`` defaults to its URDF text. Numbers are written with ``repr`` (shortest exact
    round trip), so every parser reads the same doubles; pinocchio and DART built from this text
    have identical parameters. Bodies without ``<inertial>`` are left alone (nothing to scale).
    """
    if description is None:
        bodies, body_parts = PERTURBED_BODIES, BODY_PARTS
        text = urdf_path().read_text() if text is None else text
    else:
        bodies, body_parts = description.bodies, description.body_parts
        text = description.text if text is None else text
    if pert.u.shape != (len(bodies),):
        raise ScenarioError(f"the perturbation has {pert.u.shape[0]} bodies, the robot "
                            f"{len(bodies)}; draw it with n_bodies={len(bodies)}")
    for b, body in enumerate(bodies):
        parts = [p for p in body_parts[body] if _link_inertial(text, p) is not None]
        if not parts:
            continue
        found = [_link_inertial(text, p) for p in parts]
        # merged CoM of the rigid group in the body's frame: each further part hangs off the
        # body by fixed/locked joints (the locked ones at their zero position)
        rots, offsets = [np.eye(3)], [np.zeros(3)]
        for p in parts[1:]:
            R, xyz = _part_transform(text, parts[0], p)
            rots.append(R)
            offsets.append(xyz)
        masses = np.array([f[1] for f in found])
        if masses.sum() <= 0:
            continue
        coms = np.array([off + R @ f[2] for f, R, off in zip(found, rots, offsets)])
        c_merged = masses @ coms / masses.sum()
        delta = pert.v[b] * c_merged  # body frame: (1 + v) ∘ c − c
        scale = 1.0 + float(pert.u[b])
        for p, R in zip(parts, rots):
            m, _, _ = _link_inertial(text, p)
            new_body = _rewrite_inertial(m.group(2), scale, R.T @ delta)
            text = text[: m.start(2)] + new_body + text[m.end(2):]
    return text
