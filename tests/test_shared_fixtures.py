"""The test session's sharing (tests/conftest.py): a value made once across xdist workers, and
the pickled offline results and reproduce runs the workers exchange being the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import _dumps, _loads


def test_shared_makes_a_value_once(shared):
    calls = []

    def make():
        calls.append(1)
        return {"x": [1.5, None], "n": 3}

    assert shared("test_once", make) == {"x": [1.5, None], "n": 3}
    assert shared("test_once", make) == {"x": [1.5, None], "n": 3} and len(calls) <= 1
    assert shared("test_once_pickled", lambda: (np.arange(3.0), "a"), pickled=True)[1] == "a"


@pytest.mark.dart
def test_pickled_offline_runs_bit_for_bit(cylinder_offline):
    """An offline result after the round trip another worker sees: the same arrays, the same
    dynamics, the same closed loop to the last bit (compiled and Python engine)."""
    from opvc_runtime.simulation.simulate import simulate

    off = cylinder_offline
    copy = _loads(_dumps(off))
    assert np.array_equal(copy.profile.b, off.profile.b) and np.array_equal(copy.joint_path.q, off.joint_path.q)
    q = off.joint_path.q[123]
    assert np.array_equal(copy.robot_true.mass_matrix(q), off.robot_true.mass_matrix(q))
    for engine in ("c", "python"):
        a = simulate(off, "opvc", t_max=0.5, engine=engine)
        b = simulate(copy, "opvc", t_max=0.5, engine=engine)
        assert np.array_equal(a.tau_cmd, b.tau_cmd) and np.array_equal(a.gamma, b.gamma), engine


def test_shared_fixture_readers_are_grouped(request):
    """Every reader of the session's bench run is in xdist group "bench" and nothing else
    (pytest-xdist joins all xdist_group markers of a test into one name: a module-level group
    would move a reader to a group of its own, on a worker that then waits for the bench)."""
    readers = [item for item in request.session.items
               if {"bench_cli", "bench_run"} & set(getattr(item, "fixturenames", ()))]
    if not readers:
        pytest.skip("no reader of the bench run selected (-k, a file)")
    for item in readers:
        assert {m.args[0] for m in item.iter_markers("xdist_group")} == {"bench"}, item.nodeid
