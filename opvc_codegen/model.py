"""Robot model of eq. (1) through pinocchio: a built-in arm of example-robot-data or a user's URDF.

A robot is a :class:`RobotSpec` — a built-in ``model`` (``"panda"``, ``"ur5"``, ``"xarm7"``, whose
URDFs are found in the *installed* example-robot-data, :func:`robots_dir`) or ``urdf = path`` —
plus the actuated chain ``joints`` (base to tip), the ``tip_frame`` (a URDF link) and the limits.
:func:`describe_robot` checks it against the URDF (one-line errors from
:mod:`opvc_codegen.errors`) and resolves it into a :class:`RobotDescription`; :func:`load_robot`
builds the pinocchio :class:`RobotModel` from it.

* **Locking.** Every movable joint that is not in ``joints`` is locked at 0 (its URDF zero
  position; pinocchio's ``buildReducedModel`` at ``neutral``; the DART plant turns it into a fixed
  joint at its origin, which is the same rigid body). The Panda's two finger joints are locked this
  way, so its model has 7 DOF and the hand and fingers fold into the inertia of link 7.
* **Joint types** of the actuated chain: revolute, prismatic (coordinates in m, limits in m, m/s,
  m/s², N) and continuous. A continuous joint is an unbounded revolute joint: it is loaded as a
  revolute joint (one angle coordinate, pinocchio ``nq = nv``) with position limits ±inf, the URDF
  text being rewritten ``type="continuous"`` → ``"revolute"`` before pinocchio and DART parse it,
  so all the toolchain's joint vectors have one entry per DOF. Floating, planar and mimic joints
  cannot be actuated (:class:`~opvc_codegen.errors.UnsupportedJointError`).
* **Limits.** Torque (3) and velocity (4) limits come from the URDF's ``<limit effort velocity>``
  unless ``torque_limits`` / ``velocity_limits`` override them; acceleration limits (5) have no
  URDF field: ``acceleration_limits`` is required unless the built-in robot has defaults. The
  Panda's defaults are not its URDF's (87 N·m): Table I's torque sets (``"cylindrical"`` default,
  ``"zigzag"``) and Franka's published velocity and acceleration limits. The UR5 and the xArm7
  take torque and velocity limits from their URDFs and have no acceleration defaults (neither
  vendor publishes joint acceleration limits), so their scenarios state them.

``mass_scale`` builds the paper's "true" robot (Sec. IV: every link 10 % heavier): each body's mass
*and* rotational inertia are scaled, the centre of mass stays put, so the dynamics scale linearly.
A point payload at the tool frame can be added on top.

Per-link model error (issue 8, ``[true_model] link_mass_error = e``, ``link_seed``): a
:class:`LinkPerturbation` changes the inertial parameters body by body *in the URDF text*
(:func:`perturbed_urdf_text`), and that same text is what both the pinocchio model
(``load_robot(spec, link_mass_error=e, link_seed=k)``) and the DART plant
(``RobotPlant(spec, link_mass_error=e, link_seed=k)``) are built from, so the two are identical by
construction. The bodies are :attr:`RobotDescription.bodies` (see :func:`perturbed_bodies`); for
the Panda they are :data:`PERTURBED_BODIES`.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import math
import re
import site
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import (
    ChainError,
    MissingLimitError,
    RobotFileError,
    ScenarioError,
    UnsupportedJointError,
)

#: The Panda's joint count. Nothing in this module sizes by it (sizes come from the model); it is
#: kept for callers that still default to the Panda (``runtime/simulation/sensors.py``).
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


@dataclass(frozen=True)
class BuiltinRobot:
    """A robot of the installed example-robot-data and its defaults.

    ``urdf`` is relative to :func:`robots_dir`. ``torque_sets`` (name -> N·m) with
    ``default_torque`` replace the URDF's effort limits when given; ``velocity_limits`` /
    ``acceleration_limits`` likewise (``None``: the URDF's velocity; no acceleration default).
    ``motion_weights``: W of the IK's least-motion posture objective (``None``: the identity;
    irrelevant for a non-redundant arm). ``q_home``: the IK's initial guess for q(0).
    """

    name: str
    urdf: str
    joints: tuple[str, ...]
    tip_frame: str
    q_home: tuple[float, ...]
    torque_sets: dict | None = None
    default_torque: str | None = None
    velocity_limits: tuple[float, ...] | None = None
    acceleration_limits: tuple[float, ...] | None = None
    motion_weights: tuple[float, ...] | None = None


#: The built-in robots. Panda: W = diag(1, ..., 1, 3) is the calibration described in
#: ``opvc_codegen/ik.py`` (the cylinder's two critical points). xArm7: W = I (uniform least joint
#: motion; no calibration target). UR5: 6 DOF, no redundancy, no W. Home postures put the tool's
#: z axis down in front of the robot.
BUILTIN_ROBOTS: dict[str, BuiltinRobot] = {
    "panda": BuiltinRobot(
        name="panda", urdf="panda_description/urdf/panda.urdf",
        joints=tuple(f"panda_joint{i}" for i in range(1, 8)), tip_frame=TIP_FRAME,
        q_home=(0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4),
        torque_sets=TORQUE_LIMIT_SETS, default_torque="cylindrical",
        velocity_limits=tuple(DQ_MAX), acceleration_limits=tuple(DDQ_MAX),
        motion_weights=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 3.0)),
    "ur5": BuiltinRobot(
        name="ur5", urdf="ur_description/urdf/ur5_robot.urdf",
        joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                "wrist_2_joint", "wrist_3_joint"), tip_frame="tool0",
        q_home=(0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)),
    "xarm7": BuiltinRobot(
        name="xarm7", urdf="xarm_description/urdf/xarm7.urdf",
        joints=tuple(f"joint{i}" for i in range(1, 8)), tip_frame="link_eef",
        q_home=(0.0, 0.0, 0.0, np.pi / 2, 0.0, np.pi / 2, 0.0),
        motion_weights=(1.0,) * 7),
}


# --------------------------------------------------------------------------- finding the URDFs
@lru_cache(maxsize=1)  # the install does not move within a process; a lookup reads ~1000 RECORD lines
def robots_dir() -> Path:
    """The ``robots`` directory of the installed example-robot-data (a cmeel data-only wheel).

    Found through the distribution's own file list (``importlib.metadata``), else under the
    site-packages roots; never a hard-coded absolute path.
    """
    rel = Path("cmeel.prefix/share/example-robot-data/robots")
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        for f in dist.files or ():
            if str(f).replace("\\", "/").endswith("share/example-robot-data/package.xml"):
                cand = Path(dist.locate_file(f)).parent / "robots"
                if cand.is_dir():
                    return cand
    except importlib.metadata.PackageNotFoundError:
        pass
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
        if (Path(root) / rel).is_dir():
            return Path(root) / rel
    raise RobotFileError(
        "example-robot-data not found: install it (pip install example-robot-data)")


def urdf_path(name: str = "panda") -> Path:
    """The URDF of built-in robot ``name`` inside the installed example-robot-data."""
    robot = _builtin(name)
    path = robots_dir() / robot.urdf
    if not path.is_file():
        raise RobotFileError(f"{path.name} not found in example-robot-data ({path}): reinstall "
                             "it (pip install --force-reinstall example-robot-data)")
    return path


def package_dir() -> Path:
    """The directory that ``package://example-robot-data/...`` mesh URIs resolve against."""
    return robots_dir().parents[1]


def _builtin(name: str) -> BuiltinRobot:
    try:
        return BUILTIN_ROBOTS[name]
    except (KeyError, TypeError):
        raise ScenarioError(f"unknown robot model {name!r}; built in: {', '.join(BUILTIN_ROBOTS)}, "
                            "or give urdf = \"path/to/robot.urdf\" with joints and tip_frame") from None


# --------------------------------------------------------------------------- spec and description
@dataclass(frozen=True)
class RobotSpec:
    """What a scenario's ``[robot]`` table says (all optional but the robot itself).

    ``model``: a built-in name, or ``None`` with ``urdf`` (a file path) — then ``joints`` (the
    actuated chain, base to tip) and ``tip_frame`` (a URDF link) are required. For a built-in they
    default to its own. ``torque_limits``: a set name of the robot (Panda: ``"cylindrical"``,
    ``"zigzag"``) or n numbers (N·m, symmetric); ``velocity_limits`` (rad/s),
    ``acceleration_limits`` (rad/s²): n numbers each. ``q_home``: IK initial guess (n numbers,
    default the built-in's, else zeros).
    """

    model: str | None = "panda"
    urdf: str | None = None
    joints: tuple[str, ...] | None = None
    tip_frame: str | None = None
    torque_limits: str | tuple[float, ...] | None = None
    velocity_limits: tuple[float, ...] | None = None
    acceleration_limits: tuple[float, ...] | None = None
    q_home: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        # lists (TOML arrays) become tuples, so a spec is hashable (describe_robot caches by it)
        for name in ("joints", "torque_limits", "velocity_limits", "acceleration_limits", "q_home"):
            value = getattr(self, name)
            if isinstance(value, (list, np.ndarray)):
                object.__setattr__(self, name, tuple(value.tolist() if isinstance(value, np.ndarray)
                                                     else value))
        if self.urdf is not None and not isinstance(self.urdf, str):
            object.__setattr__(self, "urdf", str(self.urdf))

    @classmethod
    def of(cls, spec) -> "RobotSpec":
        """A :class:`RobotSpec` from a spec, a built-in name, or a mapping of its fields."""
        if isinstance(spec, RobotSpec):
            return spec
        if isinstance(spec, str):
            return cls(model=spec)
        if isinstance(spec, dict):
            unknown = set(spec) - set(cls.__dataclass_fields__)
            if unknown:
                raise ScenarioError(f"unknown robot keys {sorted(unknown)}; use "
                                    f"{', '.join(cls.__dataclass_fields__)}")
            kw = dict(spec)
            if "urdf" in kw and "model" not in kw:
                kw["model"] = None
            return cls(**kw)
        raise ScenarioError(f"a robot is a model name or a RobotSpec, got {spec!r}")


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """A :class:`RobotSpec` checked against its URDF (:func:`describe_robot`).

    ``text`` is the URDF text the pinocchio model and the DART plant parse (continuous joints
    rewritten as revolute, see the module docstring; the Panda's file text unchanged); ``joints``
    the actuated chain (base to tip), ``kinds`` their types as written in the URDF, ``locked`` the
    other movable joints (locked at 0); ``bodies`` / ``body_parts`` what a
    :class:`LinkPerturbation` perturbs; ``massless`` the links with zero or no mass.
    """

    name: str
    urdf_path: Path
    text: str
    from_file: bool
    joints: tuple[str, ...]
    kinds: tuple[str, ...]
    locked: tuple[str, ...]
    tip_frame: str
    tau_max: np.ndarray
    torque_set: str | None
    dq_max: np.ndarray
    ddq_max: np.ndarray
    motion_weights: tuple[float, ...] | None
    q_home: np.ndarray
    bodies: tuple[str, ...]
    body_parts: dict
    massless: tuple[str, ...]

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def continuous(self) -> tuple[str, ...]:
        return tuple(j for j, k in zip(self.joints, self.kinds) if k == "continuous")


@dataclass(frozen=True)
class _UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    xyz: str
    rpy: str
    effort: str | None
    velocity: str | None
    mimic: bool


@dataclass(frozen=True)
class _UrdfTree:
    links: tuple[str, ...]                 # document order
    joints: dict                           # name -> _UrdfJoint (document order)
    parent_joint: dict                     # child link -> joint name
    mass: dict                             # link -> mass (0.0 when absent)


def _parse_tree(text: str, where: str) -> _UrdfTree:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotFileError(f"{where} does not parse as URDF/XML ({exc}); fix the file") from None
    if root.tag != "robot":
        raise RobotFileError(f"{where} is not a URDF (root element <{root.tag}>, expected <robot>)")
    links, mass = [], {}
    for el in root.findall("link"):
        name = el.get("name")
        links.append(name)
        m = el.find("inertial/mass")
        mass[name] = float(m.get("value", "0")) if m is not None else 0.0
    joints, parent_joint = {}, {}
    for el in root.findall("joint"):
        par, chi, org, lim = (el.find(t) for t in ("parent", "child", "origin", "limit"))
        if par is None or chi is None:
            raise RobotFileError(f"{where}: joint {el.get('name')!r} has no parent or child link")
        j = _UrdfJoint(name=el.get("name"), type=el.get("type", ""), parent=par.get("link"),
                       child=chi.get("link"),
                       xyz=org.get("xyz", "0 0 0") if org is not None else "0 0 0",
                       rpy=org.get("rpy", "0 0 0") if org is not None else "0 0 0",
                       effort=None if lim is None else lim.get("effort"),
                       velocity=None if lim is None else lim.get("velocity"),
                       mimic=el.find("mimic") is not None)
        joints[j.name] = j
        parent_joint[j.child] = j.name
    if not links:
        raise RobotFileError(f"{where} has no <link>; fix the file")
    return _UrdfTree(tuple(links), joints, parent_joint, mass)


_MOVABLE = ("revolute", "continuous", "prismatic", "floating", "planar")
_ACTUATABLE = ("revolute", "continuous", "prismatic")


def _tip_path(tree: _UrdfTree, tip: str) -> list[str]:
    """Joint names from the root to link ``tip`` (all types)."""
    out, link = [], tip
    while link in tree.parent_joint:
        j = tree.parent_joint[link]
        out.append(j)
        link = tree.joints[j].parent
        if len(out) > len(tree.joints):
            raise RobotFileError(f"the URDF's joints form a loop through link {tip!r}")
    return out[::-1]


def _check_chain(tree: _UrdfTree, joints: tuple[str, ...], tip: str, where: str) -> None:
    """The one-line errors of a joint list that does not form one chain to ``tip``."""
    movable = [n for n, j in tree.joints.items() if j.type in _MOVABLE]
    if tip not in tree.links:
        raise ChainError(f"tip_frame {tip!r} is not a link of {where}; links: "
                         f"{', '.join(tree.links)}")
    path = _tip_path(tree, tip)
    on_path = [j for j in path if tree.joints[j].type in _MOVABLE]
    if not joints:
        raise ChainError(f"joints is empty: list the actuated joints of {where}, base to tip "
                         f"(movable joints to {tip!r}: {', '.join(on_path)})")
    if len(set(joints)) != len(joints):
        dup = next(j for j in joints if joints.count(j) > 1)
        raise ChainError(f"joint {dup!r} is listed twice in joints")
    for name in joints:
        if name not in tree.joints:
            raise ChainError(f"joint {name!r} is not in {where}; its movable joints: "
                             f"{', '.join(movable)}")
        kind = tree.joints[name].type
        if kind == "fixed":
            raise ChainError(f"joint {name!r} of {where} is fixed and cannot be actuated; "
                             f"movable joints to {tip!r}: {', '.join(on_path)}")
        if name not in path:
            raise ChainError(f"joint {name!r} is not on the chain from the base to tip_frame "
                             f"{tip!r} in {where}; that chain's movable joints: "
                             f"{', '.join(on_path)}")
        if kind not in _ACTUATABLE:
            raise UnsupportedJointError(
                f"joint {name!r} of {where} is {kind}: only revolute, continuous and prismatic "
                "joints can be actuated (lock it by leaving it out of joints)")
        if tree.joints[name].mimic:
            raise UnsupportedJointError(
                f"joint {name!r} of {where} is a mimic joint, which cannot be actuated; "
                "leave it out of joints")
    order = sorted(joints, key=path.index)
    if list(joints) != order:
        raise ChainError(f"joints must be listed from the base to the tip: {order}")


def _rewrite_continuous(text: str, names) -> str:
    """``type="continuous"`` → ``"revolute"`` for ``names`` (limits filled in; ±inf set later)."""
    for name in names:
        pat = re.compile(rf'<joint\b[^>]*\bname="{re.escape(name)}"[^>]*>.*?</joint>', re.S)
        m = pat.search(text)
        if m is None:
            raise RobotFileError(f"joint {name!r} not found in the URDF text")
        block = re.sub(r'\btype="continuous"', 'type="revolute"', m.group(0), count=1)
        lim = re.search(r"<limit\b[^>]*?/?>", block)
        if lim is None:
            block = block.replace("</joint>", '<limit effort="0" velocity="0" lower="0" upper="0"/></joint>')
        else:
            tag = lim.group(0)
            for k in ("lower", "upper"):
                if not re.search(rf"\b{k}=", tag):
                    tag = re.sub(r"<limit\b", f'<limit {k}="0"', tag, count=1)
            block = block[:lim.start()] + tag + block[lim.end():]
        text = text[:m.start()] + block + text[m.end():]
    return text


def perturbed_bodies(tree: _UrdfTree, joints: tuple[str, ...]) -> tuple[tuple[str, ...], dict]:
    """The bodies a :class:`LinkPerturbation` perturbs, and the URDF links merged into each.

    Bodies, in order: the child link of every actuated joint (chain order), then every other link
    with mass > 0 attached by a *fixed* joint to a moving link (URDF order; on the Panda the hand,
    behind the massless ``panda_link8``). Links behind a *locked* joint are one rigid body with the
    link they hang from (the Panda's fingers ride on the hand): they are that body's parts.
    Massless links are not bodies; links that do not move (the base) have no dynamic effect.
    """
    children: dict[str, list[str]] = {}
    for j in tree.joints.values():
        children.setdefault(j.parent, []).append(j.name)
    heads = [tree.joints[j].child for j in joints]
    bodies, parts = list(heads), {h: [h] for h in heads}
    extra = []

    def walk(link: str, body: str) -> None:
        for jn in children.get(link, ()):
            j = tree.joints[jn]
            if jn in joints:
                continue                                  # a new head, walked on its own
            if j.type == "fixed" and tree.mass.get(j.child, 0.0) > 0:
                extra.append(j.child)
                parts[j.child] = [j.child]
                walk(j.child, j.child)
            elif j.type == "fixed":
                walk(j.child, body)                       # massless frame: look through it
            else:                                         # locked joint: rigid with `body`
                parts[body].append(j.child)
                walk(j.child, body)

    for h in heads:
        walk(h, h)
    order = {name: i for i, name in enumerate(tree.links)}
    bodies += sorted(extra, key=order.__getitem__)
    return tuple(bodies), {b: tuple(parts[b]) for b in bodies}


def _limit_vector(name: str, value, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ScenarioError(f"{name} must be {n} positive numbers ({what}), got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ScenarioError(f"{name} must be {n} positive numbers ({what}, one per joint), "
                            f"got {list(np.atleast_1d(value))!r}")
    return arr.copy()


def _urdf_limit(tree: _UrdfTree, joints, attr: str, key: str, where: str) -> np.ndarray:
    vals = []
    for name in joints:
        v = getattr(tree.joints[name], attr)
        x = float(v) if v is not None else 0.0
        if not (math.isfinite(x) and x > 0):
            raise MissingLimitError(
                f"joint {name!r} of {where} has no positive <limit {attr}>: give {key} "
                f"({len(joints)} numbers)")
        vals.append(x)
    return np.array(vals)


def describe_robot(spec) -> RobotDescription:
    """Check ``spec`` (a :class:`RobotSpec`, a built-in name or a mapping of its fields) against
    its URDF; see the module docstring for the rules and :mod:`opvc_codegen.errors` for the
    one-line errors. Cached per spec: a URDF file is read once per process."""
    return _describe(RobotSpec.of(spec))


@lru_cache(maxsize=32)
def _describe(spec: RobotSpec) -> RobotDescription:
    if spec.model is not None and spec.urdf is not None:
        raise ScenarioError("give either a built-in model or urdf = path, not both")
    if spec.model is not None:
        builtin = _builtin(spec.model)
        path = urdf_path(spec.model)
        name = builtin.name
    else:
        if spec.urdf is None:
            raise ScenarioError("a robot needs model = \"panda\" | \"ur5\" | \"xarm7\" or urdf = path")
        builtin = None
        path = Path(spec.urdf).expanduser()
        try:
            exists = path.is_file()
        except OSError as exc:  # e.g. a name longer than the file system allows
            raise RobotFileError(f"URDF {str(path)[:80]!r}… is not a usable path ({exc.strerror}); "
                                 "give the path to a .urdf file") from None
        if not exists:
            raise RobotFileError(f"URDF {str(path)!r} does not exist; give the path to a .urdf file")
        name = path.stem
        if spec.joints is None or spec.tip_frame is None:
            raise ScenarioError(f"robot {str(path)!r}: a URDF given by path needs joints = [...] "
                                "(the actuated chain, base to tip) and tip_frame = \"<link>\"")
    where = str(path)
    try:
        raw = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotFileError(f"cannot read URDF {where!r}: {exc}") from None
    # Comments may hold stale joints/links (the xArm7's does); the Panda's file is used as is.
    text = raw if name == "panda" and builtin is not None else re.sub(r"<!--.*?-->", "", raw, flags=re.S)
    tree = _parse_tree(text, where)
    joints = tuple(spec.joints) if spec.joints is not None else builtin.joints
    tip = spec.tip_frame if spec.tip_frame is not None else builtin.tip_frame
    _check_chain(tree, joints, tip, where)
    kinds = tuple(tree.joints[j].type for j in joints)
    cont = [j for j, k in zip(joints, kinds) if k == "continuous"]
    if cont:
        text = _rewrite_continuous(text, cont)
    locked = tuple(n for n, j in tree.joints.items() if j.type in _MOVABLE and n not in joints)
    n = len(joints)

    # limits
    tl = spec.torque_limits
    torque_set = None
    if isinstance(tl, str):
        sets = builtin.torque_sets if builtin is not None else None
        if not sets or tl not in sets:
            raise ScenarioError(f"unknown torque limit set {tl!r} for robot {name!r}; "
                                + (f"choose one of {sorted(sets)}" if sets else
                                   f"give {n} numbers (N m)"))
        tau, torque_set = np.asarray(sets[tl], float).copy(), tl
    elif tl is not None:
        tau = _limit_vector("torque_limits", tl, n, "N m")
    elif builtin is not None and builtin.torque_sets:
        tau = np.asarray(builtin.torque_sets[builtin.default_torque], float).copy()
        torque_set = builtin.default_torque
    else:
        tau = _urdf_limit(tree, joints, "effort", "torque_limits", where)
    def choose(key: str, unit: str, otherwise):
        """The spec's value, else the built-in's default, else ``otherwise()``."""
        given = getattr(spec, key)
        if given is not None:
            return _limit_vector(key, given, n, unit)
        default = getattr(builtin, key) if builtin is not None else None
        return np.array(default, float) if default is not None else otherwise()

    def no_acceleration_default():
        raise MissingLimitError(
            f"robot {name!r} has no default acceleration limits: set [robot] acceleration_limits "
            f"= [{n} numbers, rad/s²]")

    dq = choose("velocity_limits", "rad/s",
                lambda: _urdf_limit(tree, joints, "velocity", "velocity_limits", where))
    ddq = choose("acceleration_limits", "rad/s²", no_acceleration_default)
    if spec.q_home is not None:
        q_home = np.asarray(spec.q_home, float).reshape(-1)
        if q_home.shape != (n,) or not np.all(np.isfinite(q_home)):
            raise ScenarioError(f"q_home must be {n} finite numbers (rad), got {spec.q_home!r}")
    elif builtin is not None and builtin.joints == joints:
        q_home = np.array(builtin.q_home, float)
    else:
        q_home = np.zeros(n)
    weights = builtin.motion_weights if builtin is not None and builtin.joints == joints else None
    bodies, parts = perturbed_bodies(tree, joints)
    massless = tuple(link for link in tree.links if tree.mass.get(link, 0.0) <= 0)
    return RobotDescription(
        name=name, urdf_path=path, text=text, from_file=text == raw, joints=joints, kinds=kinds,
        locked=locked, tip_frame=tip, tau_max=tau, torque_set=torque_set, dq_max=dq, ddq_max=ddq,
        motion_weights=weights, q_home=q_home, bodies=bodies, body_parts=parts, massless=massless)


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


def _reduced_nominal() -> pin.Model:
    return _reduced_nominal_of(describe_robot("panda"))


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


# --------------------------------------------------------------------------- per-link model error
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
    """Joint friction (issue 8): F(q̇) = F_v q̇ + F_c σ(q̇), per joint; the plant's, or the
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
    """Per-body model error of the true robot (issue 8): u (nb,) on mass and inertia, v (nb, 3) on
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


def _reduced_from_xml(text: str, description=None) -> pin.Model:
    desc = describe_robot("panda") if description is None else description
    return _reduce(pin.buildModelFromXML(text), desc)
