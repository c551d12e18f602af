"""opvc online side (import package ``opvc_runtime``): generated-solver loader, DART plant,
computed-torque controller, path-velocity reference generators, closed-loop simulation, CLI.

The generated solvers and their in-process references share call shapes::

    OpvcSolver(N=5).solve(a, c, w, x_prev, tau_min, tau_max) -> (x, status)          # eq. (33)-(36)
    ReferenceOpvcSolver(N=5).solve(...)                        -> (x, status)
    GeneratedToppSolver(K=1000).solve(grid) -> (result, status)                       # eq. (23)-(27)
    ReferenceToppSolver(K=1000).solve(grid) -> (result, status)

(the TOPP solvers are backends of ``opvc_codegen.topp.solve_topp(..., backend=...)``; every
library is built and loaded by ``opvc_codegen.artifacts``)
"""

# Imported on first use (PEP 562): `opvc scenario show` and the CLI's one-line errors start
# without loading CasADi and pinocchio.
_LAZY = {"OpvcSolver": "backend.qp_solver", "ReferenceOpvcSolver": "backend.qp_solver",
         "GeneratedToppSolver": "backend.topp_solver", "ReferenceToppSolver": "backend.topp_solver"}

__all__ = ["GeneratedToppSolver", "OpvcSolver", "ReferenceOpvcSolver", "ReferenceToppSolver"]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
