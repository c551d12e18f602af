"""An honest end of path (issue 8): never declared finished while moving.

The waypoint S-path at low height (tests/data/s_curve.toml, Table I zig-zag limits, masses ×1.1)
is where a run used to "finish" faster than the true-model optimum: PVC reaches s = 1 at
ṡ ≈ 0.09 1/s and is then stopped at once. Now that is ``overran_end`` and the overshoot is
measured in the 0.5 s hold at f(1). The terminal stop (``[pvc] terminal_stop``, on) does not
change it: the stop's deceleration is beyond PVC's torque bounds there, and s̈ stays on them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import contract

import numpy as np

from opvc_codegen.status import END_SPEED_TOL, RunStatus
from opvc_runtime.app.commands import ROWS, reproduce
from opvc_runtime.app.table import row_flags

# one xdist worker runs this module's tests: its reproduce (the s_curve fixture) is made once
pytestmark = [pytest.mark.dart, pytest.mark.slow, pytest.mark.xdist_group("s_curve")]

S_CURVE = Path(__file__).with_name("data") / "s_curve.toml"


@pytest.fixture(scope="module")
def s_curve():
    return reproduce(str(S_CURVE), None, progress=False, figures=False)


def test_no_row_finished_while_moving(s_curve):
    rows = {r["label"]: r for r in s_curve["rows"]}
    assert list(rows) == list(ROWS)
    for r in rows.values():
        for k in ("end_speed", "settle_emax_mm", "gamma_f", "sensor_faults"):
            assert k in r
        if r["status"] == RunStatus.FINISHED:
            assert r["end_speed"] <= END_SPEED_TOL, r
        if r["end_speed"] is not None and r["end_speed"] > END_SPEED_TOL:
            assert r["status"] == RunStatus.OVERRAN_END, r


def test_time_below_the_optimum_is_flagged_and_its_overshoot_measured(s_curve):
    pvc = next(r for r in s_curve["rows"] if r["label"] == "pvc")
    T_true = s_curve["offline"]["T_true"]
    assert pvc["T"] < T_true and pvc["status"] == RunStatus.OVERRAN_END
    assert pvc["end_speed"] > 0.05
    assert pvc["settle_emax_mm"] > 1.0 > pvc["emax_mm"]  # the overshoot is after s = 1
    flags = row_flags(pvc)
    assert "T < T_true" in flags and any(f.startswith("overran the end") for f in flags)
    op = next(r for r in s_curve["rows"] if r["label"] == "opvc")
    assert op["settle_emax_mm"] < pvc["settle_emax_mm"]


def test_bounds_that_forbid_the_stop_leave_the_run_overran_end(s_curve):
    """PVC on the S-path with the terminal stop on: within 1/α of the end u is the stop's
    −ṡ²/(2(1 − s)) on every step, but that is below s̈_min of the bounds (6) from the first of
    them, so the saturation holds s̈ = s̈_min (> u) and the run reaches s = 1 at ṡ ≈ 0.09 1/s."""
    pvc = next(r for r in s_curve["results"] if r.label == "pvc")
    assert pvc.params.terminal_stop is True and pvc.status == RunStatus.OVERRAN_END
    z = (pvc.s > pvc.s_end_rule) & (pvc.sd > 0.0)
    assert z.sum() > 10
    assert np.allclose(pvc.u[z], -pvc.sd[z] ** 2 / (2.0 * (1.0 - pvc.s[z])), rtol=contract.FORMULA_TOL, atol=0.0)
    assert (pvc.sdd[z] > pvc.u[z]).all() and (pvc.sdd[z] == pvc.lo[z]).all() and not pvc.inverted[z].any()
    assert pvc.end_speed > 0.05
