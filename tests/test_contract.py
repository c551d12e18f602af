"""The tolerance contract (tests/contract.py) is the only place that writes tolerances below
contract.LITERAL_FLOOR, and its helpers and whole-run tolerances do what its docstrings say."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import contract

TESTS = Path(__file__).resolve().parent
#: keyword arguments that carry a tolerance (pytest.approx, np.allclose, np.isclose,
#: np.testing.assert_allclose, math.isclose, scipy/numpy solvers' own tol keywords)
TOL_KEYWORDS = {"rel", "abs", "rtol", "atol", "rel_tol", "abs_tol", "tol"}


def _number(node) -> float | None:
    """The value of a literal number (``1e-12``, ``-1e-12``, ``2 * 1e-12``-free: literals only)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _number(node.operand)
        return None if v is None else abs(v)
    return None


def tight_literals(source: str, filename: str = "<string>") -> list[str]:
    """Every literal tolerance below contract.LITERAL_FLOOR (and above 0) in ``source``: a
    tolerance keyword argument of any call (``rel=1e-12``, ``atol=1e-10``), or a positional
    tolerance of ``pytest.approx(x, 1e-12)`` / ``np.allclose(a, b, 1e-12)`` /
    ``np.isclose``/``assert_allclose``/``math.isclose``; as "file:line: text"."""
    tree = ast.parse(source, filename)
    out = []
    positional = {"approx": 1, "allclose": 2, "isclose": 2, "assert_allclose": 2}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        cands = [kw.value for kw in node.keywords if kw.arg in TOL_KEYWORDS]
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
        if name in positional:
            cands += node.args[positional[name]:]
        for c in cands:
            v = _number(c)
            if v is not None and 0.0 < v < contract.LITERAL_FLOOR:
                out.append(f"{filename}:{c.lineno}: {ast.get_source_segment(source, c)}")
    return out


def test_no_literal_tolerance_below_the_floor_outside_the_contract():
    """Every file in tests/ but contract.py: no literal tolerance below 1e-8 (a tighter one is a
    named constant of the contract, with the measurement behind it)."""
    bad = []
    for f in sorted(TESTS.rglob("*.py")):
        if f.name == "contract.py":
            continue
        bad += tight_literals(f.read_text(encoding="utf-8"), str(f.relative_to(TESTS)))
    assert not bad, "literal tolerances below contract.LITERAL_FLOOR:\n" + "\n".join(bad)


@pytest.mark.parametrize("src", [
    "assert x == pytest.approx(y, rel=1e-12)",
    "assert x == pytest.approx(y, abs=1e-9)",
    "assert x == pytest.approx(y, 1e-10)",
    "assert np.allclose(a, b, rtol=1e-10, atol=1e-3)",
    "assert np.allclose(a, b, 1e-12)",
    "np.testing.assert_allclose(a, b, atol=-1e-11)",
    "assert np.isclose(a, b, atol=5e-9)",
    "assert math.isclose(a, b, rel_tol=1e-13)",
    "x = f(a, tol=1e-10)",
])
def test_tight_literal_is_caught(src):
    assert len(tight_literals(src)) == 1, src


@pytest.mark.parametrize("src", [
    "assert x == pytest.approx(y, rel=1e-8)",
    "assert x == pytest.approx(y, rel=contract.RUN_RTOL)",
    "assert np.allclose(a, b, rtol=1e-6, atol=0)",
    "assert np.allclose(a, b, atol=0.0)",
    "assert x == pytest.approx(y)",
    "y = 1e-12 * x",
])
def test_allowed_tolerance_passes(src):
    assert tight_literals(src) == [], src


def test_close_scaled_scales_by_the_magnitudes_involved():
    """A torque that is 12 Nm at a step where another joint's is 5e5 Nm is compared against the
    5e5 (vector_scale); NaN only matches NaN, inf only itself, shapes must match."""
    r = contract.STEP_RTOL
    a = np.array([12.0, 5e5])
    b = a + np.array([1.6e-8, 0.0])
    assert not contract.close_scaled(a[0], b[0], 1.0)  # against 12: too far apart
    assert contract.close_scaled(a, b, contract.vector_scale(a, b))  # against the step's 5e5
    assert contract.close_scaled(0.0, 0.5 * r, 1.0) and not contract.close_scaled(0.0, 2.0 * r, 1.0)
    assert contract.close_scaled([np.nan, np.inf], [np.nan, np.inf], 1.0)
    assert not contract.close_scaled([np.nan], [0.0], 1.0) and not contract.close_scaled([np.inf], [-np.inf], 1.0)
    assert not contract.close_scaled([1.0], [1.0, 1.0], 1.0)
    with pytest.raises(AssertionError, match="tau"):
        contract.assert_close_scaled(1.0, 1.0 + 1e-6, 1.0, what="tau")
    assert contract.vector_scale([np.nan, -3.0], [2.0]) == 3.0 and contract.vector_scale([0.1]) == 1.0


def test_close_run_value():
    assert contract.close_run_value(None, None) and not contract.close_run_value(None, 1.0)
    assert contract.close_run_value(5.0, 5.0 * (1 + 0.5 * contract.RUN_RTOL))
    assert not contract.close_run_value(5.0, 5.0 * (1 + 2 * contract.RUN_RTOL))
    assert contract.close_run_value(0.0, 0.5 * contract.RUN_ATOL)


@pytest.mark.dart
def test_run_tolerance_covers_the_measured_perturbation_spread(cylinder_offline):
    """The whole-run tolerance is justified by the conditioning it claims: OPVC on the cylinder
    (well conditioned: no inversion, no saturation) moves T, e_max and γ by less than RUN_RTOL
    under a PERTURBATION of q0 (measured: 2.2e-11, 4.2e-8, 8e-10; DESIGN.md records the same
    measurement for every whole-run test's run), while the perturbation itself is visible (the
    runs are not equal), and the perturbed runs pass the whole-run contract."""
    sp = contract.perturbation_spread(cylinder_offline, "opvc")
    a, b, c = sp["runs"]
    assert contract.well_conditioned(a, b, c)
    for k in ("T", "emax_mm", "settle_emax_mm", "gamma_min"):
        assert sp[k] < contract.RUN_RTOL, (k, sp[k])
    assert not np.array_equal(a.q, b.q)
    contract.assert_runs_agree(a, b)
