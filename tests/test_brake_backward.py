"""OPVCRobust's braking look-ahead recursion (runtime/control/reference.py): the fast form (speculation on
capped grid steps + a Python-float walk, ``_brake_backward``) against the numpy reference form
(``_brake_backward_np``) under the tolerance contract (tests/contract.py ``close_lists``), on rows like the look-ahead's (7 joints, 46 grid points),
with capped and uncapped stretches and joints that do not constrain s̈ (−inf / +inf, 0)."""

from __future__ import annotations

import numpy as np
import pytest

import contract
from opvc_runtime.control.reference import _brake_backward, _brake_backward_np


def _rows(rng, n_pts=46, nj=7, free=0.0):
    """(blim, l1, l2, cq, ds2): per joint an s̈ interval [l1, l2] (either order, as (lb − C)/P and
    (ub − C)/P are for P < 0) that moves with ṡ² by −cq ṡ²; ``free`` of the joints unconstrained."""
    lo = -rng.uniform(2.0, 40.0, (n_pts, nj))
    hi = rng.uniform(2.0, 40.0, (n_pts, nj))
    flip = rng.random((n_pts, nj)) < 0.4
    l1, l2 = np.where(flip, hi, lo), np.where(flip, lo, hi)
    cq = rng.normal(0.0, 1.0, (n_pts, nj))
    off = rng.random((n_pts, nj)) < free
    off[:, 0] = False  # every row keeps a constraining joint (the fast form's domain)
    l1, l2, cq = np.where(off, -np.inf, l1), np.where(off, np.inf, l2), np.where(off, 0.0, cq)
    # a smooth ṡ² cap with 0-2 steep dips (the braking ahead of them leaves the cap: uncapped)
    j = np.arange(n_pts)
    blim = rng.uniform(0.5, 3.0) * (1.0 + 0.05 * np.sin(2 * np.pi * j / n_pts + rng.uniform(0, 6)))
    for c in rng.choice(np.arange(8, n_pts - 4, 9), rng.integers(0, 3), replace=False):
        blim[c - 1:c + 2] *= (0.4, 0.05 * rng.random(), 0.4)
    ds2 = np.full(n_pts - 1, 2.0 * 0.85 * 0.3 / (n_pts - 1))
    return blim, l1, l2, cq, ds2



def _stretches(blim, trace) -> int:
    """Number of maximal runs of uncapped grid steps (B_j < b_lim,j), from the reference form's
    own B_j (``trace``: j = M−1, ..., 0, as the recursion runs backward)."""
    unc = [B < blim[j] for j, B in zip(range(blim.size - 2, -1, -1), trace)]
    unc.reverse()
    return sum(1 for j, u in enumerate(unc) if u and (j + 1 == len(unc) or not unc[j + 1]))


@pytest.mark.parametrize("free", [0.0, 0.3])
def test_fast_recursion_agrees_with_the_reference(free):
    rng = np.random.default_rng(11)
    kinds = {0: 0, 1: 0, 2: 0}  # no / one / several uncapped stretches
    for _ in range(80):
        blim, l1, l2, cq, ds2 = _rows(rng, free=free)
        trace: list = []
        ref = _brake_backward_np(blim, l1, l2, cq, ds2, trace)
        fast = _brake_backward(blim, np.minimum(l1, l2), np.maximum(l1, l2), cq, ds2)
        assert contract.close_lists(fast, ref)
        assert len(trace) == blim.size - 1 and contract.close_lists([trace[-1]], [ref[0]])
        kinds[min(_stretches(blim, trace), 2)] += 1
    # the data exercise the all-capped return, the walk, and its jumps over capped stretches
    assert min(kinds.values()) >= 5, kinds


def test_fast_recursion_on_a_rest_state_and_an_empty_interval():
    """b_lim = 0 everywhere (at rest on the MVC) and a row whose s̈ interval is empty."""
    rng = np.random.default_rng(3)
    blim, l1, l2, cq, ds2 = _rows(rng)
    blim[:] = 0.0
    l1[10], l2[10] = 5.0, 6.0          # s̈ ∈ [5, 6] ∩ ... and
    l1[10, 1], l2[10, 1] = -4.0, -3.0  # s̈ ∈ [−4, −3]: empty at ṡ² = 0
    ref = _brake_backward_np(blim, l1, l2, cq, ds2)
    fast = _brake_backward(blim, np.minimum(l1, l2), np.maximum(l1, l2), cq, ds2)
    assert contract.close_lists(fast, ref)
