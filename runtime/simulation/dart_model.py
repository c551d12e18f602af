"""The plant's DART model from the robot's URDF text (:mod:`opvc_runtime.simulation.plant`'s
module docstring says what is changed and why): the text without geometry, mimic tags and with
the locked joints fixed, the skeleton parsed from it, and a point payload added to a body."""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile

import dartpy as dart
import numpy as np

from opvc_codegen.errors import ScenarioError, SimulationError
from opvc_codegen.robot_description import TIP_FRAME, RobotDescription, describe_robot, package_dir


def plant_urdf_text(text: str | None = None, description: RobotDescription | None = None) -> str:
    """The robot's URDF text (or ``text``) with its locked joints fixed (the Panda's fingers), no
    mimic tag, no geometry."""
    desc = describe_robot("panda") if description is None else description
    text = desc.text if text is None else text
    text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.S)
    text = re.sub(r"<collision\b.*?</collision>", "", text, flags=re.S)
    text = re.sub(r"<mimic\b[^>]*/>", "", text)
    # A link without <inertial> is massless for pinocchio, but DART gives it 1 kg: say 0 (the
    # xArm7's link_eef, the UR5's world; the Panda has none).
    zero = ('<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/>'
            '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>')
    text = re.sub(r"<link\b([^>]*?)/>", lambda m: f"<link{m.group(1)}>{zero}</link>", text)
    text = re.sub(r"(<link\b[^>]*>)((?:(?!</link>).)*?)(</link>)",
                  lambda m: m.group(0) if "<inertial" in m.group(2)
                  else m.group(1) + zero + m.group(2) + m.group(3), text, flags=re.S)
    for name in desc.locked:
        tag = re.compile(rf'<joint\b[^>]*\bname="{re.escape(name)}"[^>]*>')
        m = tag.search(text)
        if m is None:
            raise ScenarioError(f"locked joint {name!r} not found in {desc.urdf_path}")
        new = re.sub(r'\btype="[^"]*"', 'type="fixed"', m.group(0), count=1)
        text = text[:m.start()] + new + text[m.end():]
    return text


@contextlib.contextmanager
def dart_load_messages(massless=("panda_link8", TIP_FRAME)):
    """Drop DART's warnings about the URDF's massless frames (the Panda's panda_link8 and
    panda_hand_tcp), which DART prints to the C stderr on every load; anything else is passed
    through."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            for line in tmp.read().decode(errors="replace").splitlines(keepends=True):
                if "negative or zero mass [0]" in line and any(f"[{n}]" in line for n in massless):
                    continue
                sys.stderr.write(line)
            sys.stderr.flush()


def load_skeleton(urdf_text: str | None = None,
                   description: RobotDescription | None = None) -> dart.dynamics.Skeleton:
    desc = describe_robot("panda") if description is None else description
    loader = dart.utils.DartLoader()
    # package://example-robot-data/... URIs; no mesh is loaded (geometry is stripped), but keep
    # the loader able to resolve them.
    loader.addPackageDirectory("example-robot-data", str(package_dir() / "example-robot-data"))
    options = dart.utils.DartLoader.Options()
    options.mDefaultRootJointType = dart.utils.DartLoader.RootJointType.FIXED
    loader.setOptions(options)
    path = desc.urdf_path
    with dart_load_messages(desc.massless):
        skel = loader.parseSkeletonString(plant_urdf_text(urdf_text, desc),
                                          dart.common.Uri.createFromPath(str(path)))
    if skel is None:
        raise SimulationError(f"DART could not parse the URDF {path}")
    return skel


def add_point_mass(body, mass: float, com: np.ndarray) -> None:
    """Add a point mass ``mass`` at ``com`` (body frame) to ``body``'s inertia (parallel-axis
    theorem: the Panda's tcp body has no mass in the URDF, but combine in case it ever has)."""
    old = body.getInertia()
    m0, c0, I0 = old.getMass(), old.getLocalCOM(), old.getMoment()
    m = m0 + mass
    c = (m0 * c0 + mass * com) / m
    d0, d1 = c0 - c, com - c
    I = (I0 + m0 * (d0 @ d0 * np.eye(3) - np.outer(d0, d0))
         + mass * (d1 @ d1 * np.eye(3) - np.outer(d1, d1)))
    body.setInertia(dart.dynamics.Inertia(m, c, I))
