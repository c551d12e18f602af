"""The robot description: a built-in arm of example-robot-data or a user's URDF, checked.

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

The pinocchio model built from a description is :mod:`opvc_codegen.model`; the per-link and
friction model errors of the "true" robot are :mod:`opvc_codegen.model_error`.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import math
import re
import site
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import (
    ChainError,
    MissingLimitError,
    RobotFileError,
    ScenarioError,
    UnsupportedJointError,
)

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
    :class:`~opvc_codegen.model_error.LinkPerturbation` perturbs; ``massless`` the links with zero or no mass.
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
    """The bodies a :class:`~opvc_codegen.model_error.LinkPerturbation` perturbs, and the URDF links merged into each.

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
