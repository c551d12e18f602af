"""Generated code must not break when casadi moves (issue 7 item 3).

Two fresh processes pretend another casadi is installed (``casadi.__version__`` patched before opvc
is imported; conftest.py ``two_processes_another_casadi``, started together on one cold
build cache, the runs test_codegen.py's concurrent-build test reads too). The self-contained QP must
still compile (cold cache), load and solve without any symbolic work; the casadi-linked TOPP library
must refuse with a one-line error naming the version it needs; ``opvc codegen --check`` must warn,
not fail. Each process must report all of it.
"""

from __future__ import annotations

import pytest

from conftest import OTHER_CASADI as OTHER
from opvc_codegen import artifacts, codegen

pytestmark = pytest.mark.codegen


@pytest.fixture(scope="module")
def other_casadi(two_processes_another_casadi):
    """The two processes' reports (a JSON dict each)."""
    runs = two_processes_another_casadi
    assert runs["returncodes"] == [0, 0], runs["stderr"]
    assert len(runs["outputs"]) == 2
    return runs["outputs"]


def test_qp_builds_loads_and_solves_under_another_casadi(other_casadi):
    for out in other_casadi:
        assert out["qp"] == [1.0, "optimal"]
        assert out["qp_infeasible"][1] == "infeasible"
        assert out["qp_library_in_cache"]  # compiled from scratch in the cold cache (by one of the two)


def test_topp_library_names_the_casadi_it_needs(other_casadi):
    pinned = codegen.read_manifest()["artifacts"]["opvc_topp_K1000"]["casadi"]
    for out in other_casadi:
        msg = out["topp"]
        assert "\n" not in msg
        assert msg == (f"the generated TOPP solver (opvc_topp_K1000) needs casadi=={pinned} (installed: "
                       f"{OTHER}); pip install casadi=={pinned} or regenerate with opvc codegen")


def test_codegen_check_warns_instead_of_failing(other_casadi):
    for out in other_casadi:
        assert out["check_problems"] == []
        assert len(out["check_warnings"]) == 1
        assert codegen.CASADI_WARNING in out["check_warnings"][0]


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
    # (the fresh processes build the explicit solver under the other version too: their
    # codegen.check finds no stale formulation, test_codegen_check_warns_instead_of_failing)
    assert codegen.qp_artifact(5).formulation() == want
    assert artifacts.describe("opvc_qp_N5").casadi is None  # no casadi requirement recorded
