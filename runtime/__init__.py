"""opvc online side (import package ``opvc_runtime``): generated-solver loader, DART plant,
computed-torque controller, path-velocity reference generators, closed-loop simulation, CLI."""

from .qp_solver import OpvcSolver, ReferenceOpvcSolver  # noqa: E402,F401
