"""The random vertical circles (opvc_codegen.random_circles) and ``opvc circles``' reporting and
bad input; the study itself (minutes) is docs/results/random_vertical_circles.md, not run here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from opvc_codegen import random_circles as rc
from opvc_runtime.app.circles import circle_row, markdown
from opvc_runtime.app.cli import main


def test_same_seed_same_circles_and_a_prefix_for_fewer():
    a, b = rc.random_vertical_circles(10, seed=3), rc.random_vertical_circles(10, seed=3)
    assert a == b and [c.toml() for c in a] == [c.toml() for c in b]
    assert rc.random_vertical_circles(4, seed=3) == a[:4]
    assert rc.random_vertical_circles(10, seed=4) != a


def test_n_distinct_circles_inside_the_stated_ranges():
    circles = rc.random_vertical_circles(10, seed=0)
    assert [c.index for c in circles] == list(range(10))
    assert len({(c.rho, c.h, c.r, c.psi_deg) for c in circles}) == 10
    for c in circles:
        for v, (lo, hi) in ((c.rho, rc.CENTRE_DISTANCE_M), (c.h, rc.CENTRE_HEIGHT_M),
                            (c.r, rc.RADIUS_M), (c.psi_deg, rc.PLANE_ANGLE_DEG)):
            assert lo <= v <= hi
        x, y, z = c.centre
        assert math.hypot(x, y) == pytest.approx(c.rho, abs=1e-4) and z == c.h
        assert math.degrees(math.atan2(y, x)) == pytest.approx(c.psi_deg, abs=0.05)


def test_the_scenarios_validate_and_trace_the_drawn_circle():
    """Each scenario parses like a user's file (the example's limits, grid and true model), and
    its path is the circle: in the vertical plane at ψ, radius r about the centre, top at s = 0."""
    from opvc_codegen.pipeline import build_path

    for c in rc.random_vertical_circles(3, seed=0):
        sc = c.scenario()
        assert (sc.name, sc.mass_scale, sc.topp_intervals, sc.ik_points) == (c.name, 1.1, 500, 1001)
        assert sc.torque_limits == "cylindrical"
        p = build_path(sc).p(np.linspace(0.0, 1.0, 41))
        d = p - np.array(c.centre)
        assert np.allclose(np.linalg.norm(d, axis=1), c.r, atol=1e-4)
        normal = np.array([-math.sin(math.radians(c.psi_deg)), math.cos(math.radians(c.psi_deg)), 0.0])
        assert np.allclose(d @ normal, 0.0, atol=1e-4)
        assert np.allclose(p[0], np.array(c.centre) + [0, 0, c.r], atol=1e-4)


def test_a_draw_the_ik_cannot_follow_is_reported_not_dropped():
    far = rc.VerticalCircle(index=7, rho=0.95, h=0.3, r=0.1, psi_deg=0.0)
    row = circle_row(far, ["opvc"])
    assert (row["circle"], row["offline"], row["runs"]) == ("circle_07", "unreachable", [])
    assert "unreachable" in row["message"]
    res = {"n": 1, "seed": 0, "methods": ["opvc"], "distribution": rc.DISTRIBUTION, "circles": [row]}
    line = [ln for ln in markdown(res).splitlines() if ln.startswith("| circle_07")]
    assert line and "unreachable" in line[0] and "not run" in line[0]


@pytest.mark.parametrize("args, words", [
    (["--n", "0"], ["--n", "[1, 1000]"]),
    (["--seed", "-1"], ["--seed", ">= 0"]),
    (["--methods", "opvc,fastest"], ["--methods", "fastest"]),
    (["--methods", "opvc,opvc"], ["--methods", "twice"]),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, words):
    assert main(["circles", "--quiet", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words)
    assert not (tmp_path / "o" / "results.json").exists()


def test_unwritable_out_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["circles", "--quiet", "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "writable" in err
