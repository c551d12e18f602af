"""OPVCRobust's braking look-ahead recursion: the reference (runtime/control/robust.py
``brake_backward``) against the CasADi backward step the generated step runs
(opvc_codegen.step.robust, one step per grid interval) under the tolerance contract
(tests/contract.py ``close_lists``), on rows like the look-ahead's (7 joints, 46 grid points), with
capped and uncapped stretches and joints that do not constrain s̈ (−inf / +inf, 0)."""

from __future__ import annotations

import numpy as np
import pytest

import contract
from opvc_codegen.step import robust_brake_step_function
from opvc_runtime.control.robust import brake_backward


def _rows(rng, n_pts=46, nj=7, free=0.0):
    """(blim, l1, l2, cq, ds2): per joint an s̈ interval [l1, l2] (either order, as (lb − C)/P and
    (ub − C)/P are for P < 0) that moves with ṡ² by −cq ṡ²; ``free`` of the joints unconstrained."""
    lo = -rng.uniform(2.0, 40.0, (n_pts, nj))
    hi = rng.uniform(2.0, 40.0, (n_pts, nj))
    flip = rng.random((n_pts, nj)) < 0.4
    l1, l2 = np.where(flip, hi, lo), np.where(flip, lo, hi)
    cq = rng.normal(0.0, 1.0, (n_pts, nj))
    off = rng.random((n_pts, nj)) < free
    off[:, 0] = False  # every row keeps a constraining joint
    l1, l2, cq = np.where(off, -np.inf, l1), np.where(off, np.inf, l2), np.where(off, 0.0, cq)
    # a smooth ṡ² cap with 0-2 steep dips (the braking ahead of them leaves the cap: uncapped)
    j = np.arange(n_pts)
    blim = rng.uniform(0.5, 3.0) * (1.0 + 0.05 * np.sin(2 * np.pi * j / n_pts + rng.uniform(0, 6)))
    for c in rng.choice(np.arange(8, n_pts - 4, 9), rng.integers(0, 3), replace=False):
        blim[c - 1:c + 2] *= (0.4, 0.05 * rng.random(), 0.4)
    ds2 = np.full(n_pts - 1, 2.0 * 0.85 * 0.3 / (n_pts - 1))
    return blim, l1, l2, cq, ds2



def _formulation(blim, l1, l2, cq, ds2):
    """(B_0, B'_0) and the B_j (j = M−1, ..., 0) of the CasADi recursion (the generated step's)."""
    bstep = robust_brake_step_function(l1.shape[1])
    B = Bn = blim[-1]
    trace = []
    for j in range(blim.size - 2, -1, -1):
        B, Bn = (float(x) for x in bstep(B, ds2[j], blim[j], np.concatenate([l1[j], l2[j], cq[j]])))
        trace.append(B)
    return (B, Bn), trace


def _stretches(blim, trace) -> int:
    """Number of maximal runs of uncapped grid steps (B_j < b_lim,j), from the B_j of the
    recursion (``trace``: j = M−1, ..., 0, as the recursion runs backward)."""
    unc = [B < blim[j] for j, B in zip(range(blim.size - 2, -1, -1), trace)]
    unc.reverse()
    return sum(1 for j, u in enumerate(unc) if u and (j + 1 == len(unc) or not unc[j + 1]))


@pytest.mark.parametrize("free", [0.0, 0.3])
def test_recursion_agrees_with_the_formulation(free):
    rng = np.random.default_rng(11)
    kinds = {0: 0, 1: 0, 2: 0}  # no / one / several uncapped stretches
    for _ in range(80):
        blim, l1, l2, cq, ds2 = _rows(rng, free=free)
        want, trace = _formulation(blim, l1, l2, cq, ds2)
        assert contract.close_lists(brake_backward(blim, l1, l2, cq, ds2), want)
        kinds[min(_stretches(blim, trace), 2)] += 1
    # the data exercise the all-capped case and one or several uncapped stretches
    assert min(kinds.values()) >= 5, kinds


def test_recursion_on_a_rest_state_and_an_empty_interval():
    """b_lim = 0 everywhere (at rest on the MVC) and a row whose s̈ interval is empty."""
    rng = np.random.default_rng(3)
    blim, l1, l2, cq, ds2 = _rows(rng)
    blim[:] = 0.0
    l1[10], l2[10] = 5.0, 6.0          # s̈ ∈ [5, 6] ∩ ... and
    l1[10, 1], l2[10, 1] = -4.0, -3.0  # s̈ ∈ [−4, −3]: empty at ṡ² = 0
    want, _ = _formulation(blim, l1, l2, cq, ds2)
    assert contract.close_lists(brake_backward(blim, l1, l2, cq, ds2), want)
