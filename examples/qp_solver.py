"""The generated OPVC QP solver (eqs. 33-36) from Python, next to the in-process reference.

    python examples/qp_solver.py
"""

import numpy as np

from opvc_runtime import OpvcSolver
from opvc_runtime import ReferenceOpvcSolver

N = 5
rng = np.random.default_rng(0)
tau_max = np.array([54.0, 54.0, 54.0, 54.0, 12.0, 12.0, 12.0])
w = np.full(N, 50.0)                        # w(s_k), eq. (33)

generated = OpvcSolver(N=N)                 # compiled from generated/ on first use, then cached
reference = ReferenceOpvcSolver(N=N)        # the same symbolic problem, CasADi QP solver
for spread in (5.0, 60.0):                  # a feasible and an infeasible instance
    a = rng.normal(0.0, spread, (N, 7))     # scalable torque (Γ1 s̈_r + Γ2 ṡ_r²)(s_k), eq. (34)
    c = rng.normal(0.0, spread, (N, 7))     # Ĝ_k + B̂_k Δv
    for solver in (generated, reference):
        x, status = solver.solve(a, c, w, 0.9, -tau_max, tau_max)
        print(f"{type(solver).__name__:20s} x = γ² = {x:.12f}  status = {status}")
