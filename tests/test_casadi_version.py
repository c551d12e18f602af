"""Generated code must not break when casadi moves (issue 7 item 3).

A fresh process pretends another casadi is installed (``casadi.__version__`` patched before opvc
is imported). The self-contained QP must still compile (cold cache), load and solve without any
symbolic work; the casadi-linked TOPP library must refuse with a one-line error naming the
version it needs; ``opvc codegen --check`` must warn, not fail.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from opvc_codegen import artifacts, codegen

pytestmark = pytest.mark.codegen

OTHER = "3.9.7"

_SCRIPT = r"""
import json, sys
import casadi
casadi.__version__ = sys.argv[1]            # "another casadi is installed"
import numpy as np
import opvc_codegen.qp as qp

def boom(*a, **k):
    raise AssertionError("the symbolic QP formulation was rebuilt at load")

qp.formulation = boom                      # loading must not touch the formulation
qp.build_explicit_solver = boom
from opvc_codegen import artifacts, codegen, topp
from opvc_runtime import OpvcSolver

out = {}
s = OpvcSolver(5, n=6)                     # the smallest committed QP (the cold compile: about 1 s)
a = np.ones((5, 6))
out["qp"] = list(s.solve(a, np.zeros((5, 6)), np.zeros(5), 0.5, -np.ones(6), np.ones(6)))
out["qp_infeasible"] = list(s.solve(a, np.full((5, 6), 5.0), np.ones(5), 0.5, -np.ones(6), np.ones(6)))
out["qp_library_in_cache"] = str(s.library_path).startswith(sys.argv[2])
try:
    topp.ToppSolver(1000, "generated")
    out["topp"] = "loaded"
except artifacts.CasadiVersionError as e:
    out["topp"] = str(e)
warnings = []
out["check_problems"] = codegen.check(warnings=warnings)
out["check_warnings"] = warnings
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def other_casadi(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cold_cache")
    env = {**os.environ, "OPVC_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, OTHER, str(cache)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_qp_builds_loads_and_solves_under_another_casadi(other_casadi):
    assert other_casadi["qp"] == [1.0, "optimal"]
    assert other_casadi["qp_infeasible"][1] == "infeasible"
    assert other_casadi["qp_library_in_cache"]  # compiled from scratch in the cold cache


def test_topp_library_names_the_casadi_it_needs(other_casadi):
    pinned = codegen.read_manifest()["artifacts"]["opvc_topp_K1000"]["casadi"]
    msg = other_casadi["topp"]
    assert "\n" not in msg
    assert msg == (f"the generated TOPP solver (opvc_topp_K1000) needs casadi=={pinned} (installed: "
                   f"{OTHER}); pip install casadi=={pinned} or regenerate with opvc codegen")


def test_codegen_check_warns_instead_of_failing(other_casadi):
    assert other_casadi["check_problems"] == []
    assert len(other_casadi["check_warnings"]) == 1
    assert codegen.CASADI_WARNING in other_casadi["check_warnings"][0]


def test_pyproject_pins_the_casadi_of_the_manifest():
    import tomllib
    from pathlib import Path

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    pinned = codegen.read_manifest()["artifacts"]["opvc_topp_K1000"]["casadi"]
    assert f"casadi=={pinned}" in pyproject["project"]["dependencies"]


def test_qp_formulation_hash_ignores_the_casadi_version(monkeypatch):
    import casadi

    want = codegen.read_manifest()["artifacts"]["opvc_qp_N5"]["formulation_hash"]
    monkeypatch.setattr(casadi, "__version__", OTHER)
    assert codegen._qp_hash(5) == want
    assert artifacts.describe("opvc_qp_N5").casadi is None  # no casadi requirement recorded
