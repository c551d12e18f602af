"""opvc offline side: model -> path -> joint path -> path dynamics -> TOPP -> code generation.

Nothing here imports :mod:`opvc_runtime` (the online side).
"""

from .errors import (
    CodegenError,
    InputShapeError,
    JointLimitError,
    OpvcError,
    PathExpressionError,
    ScenarioError,
    SimulationError,
    ToppInfeasibleError,
    UnreachablePathError,
)

__all__ = [
    "CodegenError",
    "InputShapeError",
    "JointLimitError",
    "OpvcError",
    "PathExpressionError",
    "ScenarioError",
    "SimulationError",
    "ToppInfeasibleError",
    "UnreachablePathError",
]
