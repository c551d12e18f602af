"""The one ctypes binding of a generated CasADi function (opvc_codegen.casadi_binding.CasadiFunction):
its buffers follow the function's own sparsity, one call evaluates it, and a symbol that is not a
generated CasADi function is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest

from opvc_codegen import codegen
from opvc_codegen.errors import CodegenError
from opvc_runtime.backend.qp_solver import OpvcSolver

N, NJ = 5, 7


@pytest.fixture(scope="module")
def loaded():
    return codegen.load_qp(N)


def test_buffers_are_the_functions_inputs_and_outputs(loaded):
    f = loaded.function()
    assert f.in_shapes == ((N * NJ, 1), (N * NJ, 1), (N, 1), (1, 1), (NJ, 1), (NJ, 1))
    assert f.out_shapes == ((1, 1), (1, 1))
    assert [b.shape for b in f.inputs] == [(N * NJ,), (N * NJ,), (N,), (1,), (NJ,), (NJ,)]


def test_one_call_evaluates_the_qp_as_its_solver_does(loaded):
    rng = np.random.default_rng(3)
    a, c = rng.uniform(-1, 1, (N, NJ)), rng.uniform(-0.5, 0.5, (N, NJ))
    w, x_prev, lim = np.full(N, 50.0), 0.4, np.ones(NJ)
    f = loaded.function()
    for buf, v in zip(f.inputs, (a.ravel(), c.ravel(), w, [x_prev], -lim, lim)):
        buf[:] = v  # a, c row-major: entry (k, j) is k·n + j, the QP's layout
    assert f() == 0
    x, status = OpvcSolver(N).solve(a, c, w, x_prev, -lim, lim)
    assert float(f.outputs[0][0]) == x and {0: "optimal", 1: "infeasible"}[int(f.outputs[1][0])] == status


def test_foreign_symbol_and_wrong_sizes_are_one_line_errors(loaded):
    with pytest.raises(CodegenError) as exc:
        loaded.function("opvc_qp_N5_solve")  # the C convenience entry point, not a CasADi function
    assert "\n" not in str(exc.value) and "not a generated CasADi function" in str(exc.value)
    with pytest.raises(CodegenError) as exc:
        loaded.function().check_inputs((1, 2, 3))
    assert "\n" not in str(exc.value) and "expected (1, 2, 3)" in str(exc.value)
