"""CartesianPath: built-ins, exact derivatives, the safe expression parser, waypoint splines."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from opvc_codegen import path as P
from opvc_codegen.errors import InputShapeError, PathExpressionError, ScenarioError
import contract

WAYPOINTS = np.array([[0.40, 0.00, 0.30], [0.50, 0.10, 0.35], [0.55, -0.10, 0.30],
                      [0.45, 0.00, 0.40], [0.42, 0.15, 0.33]])


def _fd_check(path: P.CartesianPath, s: np.ndarray, h: float = 1e-5) -> None:
    """p' and p'' against central differences of p and p' (relative to their scale)."""
    fd1 = (path.p(s + h) - path.p(s - h)) / (2 * h)
    fd2 = (path.dp(s + h) - path.dp(s - h)) / (2 * h)
    d1, d2 = path.dp(s), path.ddp(s)
    assert np.abs(fd1 - d1).max() <= 1e-6 * max(1.0, np.abs(d1).max())
    assert np.abs(fd2 - d2).max() <= 1e-6 * max(1.0, np.abs(d2).max())
    # And p'' against a second difference of p itself (independent of p').
    fd2b = (path.p(s + 1e-4) - 2 * path.p(s) + path.p(s - 1e-4)) / 1e-8
    assert np.abs(fd2b - d2).max() <= 1e-4 * max(1.0, np.abs(d2).max())


def test_cylinder_is_the_papers_path():
    cyl = P.builtin_path("cylinder")
    s = np.linspace(0, 1, 37)
    th = 6 * np.pi * s
    expected = np.stack([0.484 + 0.2 * np.cos(th), 0.2 * np.sin(th), 0.25 * s], axis=1)
    np.testing.assert_allclose(cyl.p(s), expected, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(cyl.R0, np.diag([1.0, -1.0, -1.0]))
    assert cyl.p(0.3).shape == (3,) and cyl.dp(s).shape == (37, 3) and cyl.ddp(s).shape == (37, 3)
    assert isinstance(cyl.s_sym, ca.SX) and cyl.p_expr.shape == (3, 1)
    assert cyl.name == "cylinder"


def test_zigzag_definition():
    zz = P.zigzag()
    s = np.linspace(0, 1, 4001)
    p = zz.p(s)
    rho = P.ZIGZAG_RHO
    x = 0.64 + 0.04 * np.arcsin(rho * np.cos(7 * np.pi * s)) / math.asin(rho)
    np.testing.assert_allclose(p[:, 0], x, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(p[:, 1], 0.20 * (s - 0.5), atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(p[:, 2], 0.20, atol=contract.FORMULA_TOL)
    # Starts at the far corner (x = 0.68), ends at a near one (x = 0.60).
    np.testing.assert_allclose(zz.p(0.0), [0.68, -0.10, 0.20], atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(zz.p(1.0), [0.60, 0.10, 0.20], atol=contract.FORMULA_TOL)
    # Six reversals of x in between, at s = k / 7, where x' = 0 and |x - 0.64| = 0.04.
    dx = zz.dp(s[1:-1])[:, 0]
    assert np.count_nonzero(np.diff(np.sign(dx)) != 0) == 6
    rev = np.arange(1, 7) / 7
    np.testing.assert_allclose(zz.dp(rev)[:, 0], 0.0, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(np.abs(zz.p(rev)[:, 0] - 0.64), 0.04, atol=contract.FORMULA_TOL)
    # Sharp but smooth: the straight strokes are fast, the reversals curve hard but finitely.
    assert np.abs(zz.ddp(rev)[:, 0]).min() > 40 and np.all(np.isfinite(zz.ddp(s)))


def test_builtin_unknown_name():
    with pytest.raises(ScenarioError, match="cylinder"):
        P.builtin_path("helix")


@pytest.mark.parametrize("make", [
    lambda: P.builtin_path("cylinder"),
    lambda: P.builtin_path("zigzag"),
    lambda: P.parametric("0.5 + 0.1*cos(2*pi*s)", "0.2*sin(2*pi*s)*exp(-s)", "0.3 + 0.05*s**2"),
    lambda: P.waypoints(WAYPOINTS),
])
def test_derivatives_match_finite_differences(make):
    path = make()
    s = np.linspace(0.0013, 0.9987, 97)
    _fd_check(path, s)


def test_parser_accepts_elementary_functions():
    pth = P.parametric("0.5 + 0.1*cos(2*pi*s)", "-s + abs(s - 0.5) + atan2(s, 1) + sqrt(1 + s)",
                       "e**(-s) + log(2 + s) + tanh(s) + sinh(s) - cosh(s) + tan(s) + asin(s/2)"
                       " + acos(s/2) + atan(s) + sin(s)")
    s = 0.37
    x = 0.5 + 0.1 * math.cos(2 * math.pi * s)
    y = -s + abs(s - 0.5) + math.atan2(s, 1) + math.sqrt(1 + s)
    z = (math.e ** (-s) + math.log(2 + s) + math.tanh(s) + math.sinh(s) - math.cosh(s)
         + math.tan(s) + math.asin(s / 2) + math.acos(s / 2) + math.atan(s) + math.sin(s))
    np.testing.assert_allclose(pth.p(s), [x, y, z], rtol=contract.FORMULA_TOL)


@pytest.mark.parametrize("expr, token", [
    ("__import__('os')", "__import__"),
    ("s.real", "s.real"),
    ("x", "'x'"),
    ("lambda s: s", "lambda"),
    ("(1).__class__", "__class__"),
    ("s[0]", "s[0]"),
    ("[s, s]", "List"),
    ("open('f')", "open"),
    ("s if s > 0 else 0", "IfExp"),
    ("s > 0", "Compare"),
    ("s % 2", "Mod"),
    ("s // 2", "FloorDiv"),
    ("'abc'", "'abc'"),
    ("True", "True"),
    ("1j", "1j"),
    ("sin(s, s)", "sin"),
    ("atan2(s)", "atan2"),
    ("sin(x=s)", "keyword"),
    ("math.sin(s)", "math.sin"),
    ("s; 1", "not a valid expression"),
    ("(s := 1)", "NamedExpr"),
])
def test_parser_rejects(expr, token):
    with pytest.raises(PathExpressionError) as info:
        P.parametric(expr, "0", "0.3")
    msg = str(info.value)
    assert token in msg
    assert "allowed" in msg


def test_parametric_must_be_finite_on_unit_interval():
    with pytest.raises(PathExpressionError, match=r"s=0\.000"):
        P.parametric("0.5", "log(s)", "0.3")
    with pytest.raises(PathExpressionError, match=r"first derivative is not finite at s=1\.000"):
        P.parametric("0.5", "0.1*acos(s)", "0.3")  # p' = -0.1/sqrt(1 - s²)


def test_waypoints_interpolate_with_chord_length_and_are_c2():
    wp = P.waypoints(WAYPOINTS, name="wp")
    chord = np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
    np.testing.assert_allclose(wp.p(knots), WAYPOINTS, atol=contract.FORMULA_TOL)
    # Across each interior knot (where the polynomial piece switches) value, slope and curvature
    # are continuous: the jump over ±eps is what the next derivative predicts.
    eps = 1e-7
    for k in knots[1:-1]:
        assert np.abs(wp.p(k + eps) - wp.p(k - eps) - 2 * eps * wp.dp(k)).max() < 1e-12
        assert np.abs(wp.dp(k + eps) - wp.dp(k - eps) - 2 * eps * wp.ddp(k)).max() < 1e-10
        assert np.abs(wp.ddp(k + eps) - wp.ddp(k - eps)).max() < 1e-4
    # Natural end conditions.
    np.testing.assert_allclose(wp.ddp(np.array([0.0, 1.0])), 0.0, atol=contract.FORMULA_TOL)
    assert wp.name == "wp"


def test_two_waypoints_give_a_straight_segment():
    a, b = np.array([0.4, -0.1, 0.3]), np.array([0.5, 0.2, 0.35])
    seg = P.waypoints(np.stack([a, b]))
    s = np.linspace(0, 1, 11)
    np.testing.assert_allclose(seg.p(s), a + s[:, None] * (b - a), atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(seg.ddp(s), 0.0, atol=contract.FORMULA_TOL)


@pytest.mark.parametrize("pts, match", [
    ([[0.4, 0.0, 0.3]], "n >= 2"),
    ([[0.4, 0.0], [0.5, 0.1]], r"shape \(n, 3\)"),
    ([[0.4, 0.0, 0.3], [np.nan, 0.1, 0.3]], "not finite"),
    ([[0.4, 0.0, 0.3], [0.4, 0.0, 0.3], [0.5, 0.0, 0.3]], "coincide"),
    ("abc", r"\(n, 3\)"),
])
def test_waypoints_validation(pts, match):
    with pytest.raises(InputShapeError, match=match):
        P.waypoints(pts)


def test_cartesian_path_validation():
    s = ca.SX.sym("s")
    with pytest.raises(InputShapeError):
        P.CartesianPath("bad", s, ca.vertcat(s, s))
    with pytest.raises(InputShapeError):
        P.CartesianPath("bad", s, ca.vertcat(s, s, s), R0=np.diag([1.0, 1.0, -1.0]))
    t = ca.SX.sym("t")
    with pytest.raises(InputShapeError):
        P.CartesianPath("bad", s, ca.vertcat(s, t, s))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-0.3, 0.3)] * 3), min_size=2, max_size=7))
def test_waypoints_property(points):
    pts = np.array(points) + np.array([0.5, 0.0, 0.4])
    if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-3):
        return  # near-duplicate consecutive points are rejected by design
    wp = P.waypoints(pts)
    chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
    np.testing.assert_allclose(wp.p(knots), pts, atol=contract.FORMULA_TOL)
    s = np.linspace(0.0, 1.0, 41)
    h = 1e-6
    sp, sm = np.clip(s + h, 0, 1), np.clip(s - h, 0, 1)
    fd = (wp.p(sp) - wp.p(sm)) / (sp - sm)[:, None]
    assert np.abs(fd - wp.dp(s)).max() <= 1e-4 * max(1.0, np.abs(wp.dp(s)).max())
