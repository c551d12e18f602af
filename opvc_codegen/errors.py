"""Typed exceptions of opvc. The CLI maps every :class:`OpvcError` to one line and exit status 2."""

from __future__ import annotations


#: the command that regenerates generated/, named by every message about a stale or missing source
REGENERATE = "opvc codegen"


class OpvcError(ValueError):
    """Base class: a user-facing problem with a message that names the cause and the fix."""


class ScenarioError(OpvcError):
    """Unknown scenario, malformed TOML, unknown key or out-of-range parameter."""


class ParameterError(ScenarioError):
    """A method parameter (PvcParams, AdaptiveParams, OpvcParams) is unknown or out of range."""


class PathExpressionError(OpvcError):
    """A parametric path expression uses something other than ``s``, numbers and elementary functions."""


class DegeneratePathError(OpvcError):
    """The tip path has (nearly) zero length, or its speed |p'(s)| vanishes on an interval of s."""


class UnreachablePathError(OpvcError):
    """The tip path leaves the workspace, or inverse kinematics cannot follow it (names the s)."""


class JointLimitError(UnreachablePathError):
    """Following the path forces a joint past its position limit (names the s and the joint)."""


class ToppInfeasibleError(OpvcError):
    """The time-optimal path parameterization has no feasible solution (names the s and the constraint)."""


class CodegenError(OpvcError):
    """Generated code is missing or stale, or could not be compiled (names the command that fixes it)."""


class InputShapeError(OpvcError):
    """An array argument has the wrong shape, dtype, or non-finite entries."""


class SimulationError(OpvcError):
    """The closed loop diverged (non-finite state): names the time and s."""


class DependencyError(OpvcError):
    """A library the command needs (e.g. dartpy for the simulation) does not import."""


class OutputPathError(OpvcError):
    """An output path (--out, --plot) cannot be created or written."""


class RobotFileError(ScenarioError):
    """The robot's URDF does not exist, cannot be read, or does not parse (names the file)."""


class ChainError(ScenarioError):
    """The actuated joint list names a joint that is not in the URDF, or does not form one chain
    from the base to the tip frame (names the joint and the chain)."""


class UnsupportedJointError(ScenarioError):
    """A joint of the actuated chain has a type the toolchain does not handle (names it)."""


class MissingLimitError(ScenarioError):
    """A limit the robot has no default for (e.g. acceleration limits) was not given (names the key)."""


class UnstableLoopError(ScenarioError):
    """The control law's sampled feedback loop is unstable on the true plant at the start pose
    (names the joint and the fix: armature, lower gains); found before any simulation."""
