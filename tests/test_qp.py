"""The generated explicit OPVC QP solver (C via ctypes) against the CasADi/HiGHS reference, properties,
threads, input validation."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from opvc_codegen.errors import CodegenError, InputShapeError
from opvc_codegen.qp import N_JOINTS, STATUS_NAMES, ReferenceOpvcSolver
from opvc_codegen.qp_explicit import build_explicit_solver
from opvc_runtime import OpvcSolver
import contract
from qp_reference import BatchReference
import contract

N = 5
NJ = N_JOINTS
LIM = np.array([54.0, 54, 54, 54, 12, 12, 12])  # Table I, cylindrical
ARGS = ("a", "c", "w", "x_prev", "tau_min", "tau_max")


@pytest.fixture(scope="module")
def gen():
    return OpvcSolver(N)


@pytest.fixture(scope="module")
def ref():
    return ReferenceOpvcSolver(N)


# --------------------------------------------------------------------------- instance generator


def _base(rng, n=N):
    a = rng.uniform(-1, 1, (n, NJ)) * LIM * 0.9
    c = rng.uniform(-0.5, 0.5, (n, NJ)) * LIM
    w = np.where(rng.random(n) < 0.3, 1500.0, 50.0) if rng.random() < 0.5 else rng.uniform(0, 2000, n)
    return [a, c, w, float(rng.uniform(0, 1)), -LIM.copy(), LIM.copy()]


def make_case(rng, kind, n=N):
    """One instance [a, c, w, x_prev, tau_min, tau_max] of the given kind."""
    p = _base(rng, n)
    a, c, w = p[0], p[1], p[2]
    if kind == "feasible":
        pass
    elif kind == "infeasible":
        k = rng.integers(n)
        js = rng.choice(NJ, size=rng.integers(1, 4), replace=False)
        c[k, js] += rng.choice([-1, 1], size=len(js)) * LIM[js] * rng.uniform(1.05, 3.0, len(js))
    elif kind == "mixed":  # wide c: a natural mix of feasible / infeasible
        c[:] = rng.uniform(-1.2, 1.2, (n, NJ)) * LIM
    elif kind == "w0":
        w[:] = 0.0
        if rng.random() < 0.3:
            c[rng.integers(n), rng.integers(NJ)] += 2 * LIM.max()
    elif kind == "w_partial0":
        w[rng.random(n) < 0.5] = 0.0
    elif kind == "zero_rows":
        m = rng.random((n, NJ)) < 0.3
        a[m] = rng.choice([0.0, -0.0], size=m.sum())
        sel = rng.integers(5)
        idx = np.argwhere(m)
        for k, j in idx[: rng.integers(1, 4)]:
            if sel == 0:  # out of limits
                c[k, j] = rng.choice([-1, 1]) * LIM[j] * rng.uniform(1.01, 2)
            elif sel == 1:  # exactly at a limit
                c[k, j] = rng.choice([-1, 1]) * LIM[j]
            elif sel == 2:
                w[:] = 0.0
            # else: in limits (already)
        if rng.random() < 0.2:
            a[:] = 0.0
    elif kind == "bounds01":  # integer data: row bounds exactly 0, 1, or touching rows
        a[:] = rng.integers(-20, 21, (n, NJ)).astype(float)
        c[:] = rng.integers(-3, 4, (n, NJ)).astype(float)
        ub, lb = p[5], p[4]
        for _ in range(rng.integers(1, 4)):
            k, j = rng.integers(n), rng.integers(NJ)
            A = float(rng.integers(1, 21)) * rng.choice([-1.0, 1.0])
            a[k, j] = A
            mode = rng.integers(5)
            if mode == 0:  # upper limit reached exactly at x = 1
                c[k, j] = (ub[j] - A) if A > 0 else (lb[j] - A)
            elif mode == 1:  # upper limit reached exactly at x = 0
                c[k, j] = ub[j] if A > 0 else lb[j]
            elif mode == 2:  # lower limit reached at x = 0 (x >= 0 from the row)
                c[k, j] = lb[j] if A > 0 else ub[j]
            elif mode == 3:  # lower limit reached at x = 1: only x = 1 feasible
                c[k, j] = (lb[j] - A) if A > 0 else (ub[j] - A)
            else:  # two rows touching at x = 1/2: x = 1/2 is the only feasible point
                k2 = (k + 1) % n
                a[k, j] = a[k2, j] = 2.0
                c[k, j] = ub[j] - 1.0
                c[k2, j] = lb[j] - 1.0
    elif kind == "xprev_out":
        p[3] = float(rng.choice([rng.uniform(-3, -1e-3), rng.uniform(1 + 1e-3, 4)]))
    elif kind == "tau_inverted":
        j = rng.integers(NJ)
        p[4][j], p[5][j] = 5.0, -5.0
    elif kind == "scaled":
        s = 10.0 ** rng.uniform(-3, 3)
        p[0] *= s
        p[1] *= s
        p[4] *= s
        p[5] *= s
        p[1][rng.integers(n)] += rng.choice([0, 1]) * 1.5 * s * LIM
    elif kind == "tiny_w":
        w[:] = rng.uniform(0, 1e-6, n)
    elif kind == "invalid":
        i = rng.integers(6)
        bad = rng.choice([np.nan, np.inf, -np.inf])
        if i == 3:
            p[3] = float(bad)
        else:
            arr = p[i]
            arr.reshape(-1)[rng.integers(arr.size)] = bad
    elif kind == "w_negative":
        w[rng.integers(n)] = -rng.uniform(1e-12, 10)
    else:
        raise ValueError(kind)
    return p


KINDS = {  # kind -> number of instances (>= 10 000 in total)
    "feasible": 2200, "infeasible": 1500, "mixed": 1500, "w0": 700, "w_partial0": 400, "zero_rows": 1000,
    "bounds01": 900, "xprev_out": 500, "tau_inverted": 150, "scaled": 500, "tiny_w": 200, "invalid": 400,
    "w_negative": 100,
}


def _violation(x, a, c, tmin, tmax):
    tau = a * x + c
    return float(max(np.max(tmin - tau), np.max(tau - tmax), 0.0))


def _J(x, w, xp):
    return x - np.mean(w) * (xp - np.asarray(x)) ** 2


def test_generated_matches_reference_10k(gen):
    """>= 10^4 instances (every kind above: infeasible, zero rows, NaN/inf, ...) against HiGHS
    (tests/qp_reference.py: the reference's two stages on block-diagonal problems, exact by
    separability)."""
    rng = np.random.default_rng(12345)
    cases = [(kind, i, make_case(rng, kind)) for kind, count in KINDS.items() for i in range(count)]
    refs = BatchReference(N, NJ).solve([p for _, _, p in cases])
    failures = []
    seen = {s: 0 for s in STATUS_NAMES.values()}
    for (kind, i, p), (xr, sr) in zip(cases, refs):
        xg, sg = gen.solve(*p)
        seen[sg] += 1
        assert np.isfinite(xg) and 0.0 <= xg <= 1.0
        if sg != sr or abs(xg - xr) > 1e-9:
            failures.append((kind, i, xg, sg, xr, sr))
        if kind in ("invalid", "w_negative"):
            assert (xg, sg) == (0.0, "invalid_input")
        if kind == "tau_inverted":
            assert sg == "infeasible"
    assert len(cases) >= 10000
    assert not failures, f"{len(failures)} mismatches, first: {failures[:5]}"
    assert min(seen.values()) >= 500, seen  # every status is well represented


def test_batch_reference_equals_the_one_instance_reference():
    """The block-diagonal batch (tests/qp_reference.py) gives ReferenceOpvcSolver's status and x
    on every kind of instance, for both QPs; so does its one-at-a-time path (taken when HiGHS
    fails on a chunk)."""
    rng = np.random.default_rng(777)
    for rows, make in ((False, make_case), (True, make_rows_case)):
        cases = [make(rng, kind) for kind in KINDS for _ in range(8)]
        batch = BatchReference(N, NJ, rows=rows, chunk=16)
        got = batch.solve(cases)
        for p, (xb, sb) in zip(cases, got):
            xr, sr = batch.single.solve(*p)  # ReferenceOpvcSolver(N, rows, rows)
            assert sb == sr and abs(xb - xr) <= 1e-9, (p, xb, sb, xr, sr)
        valid = [p for p, (_, st) in zip(cases, got) if st != "invalid_input"][:16]
        one, block = batch.one_by_one(valid), batch.solve_chunk(valid)
        assert all(sa == sb and abs(xa - xb) <= 1e-9 for (xa, sa), (xb, sb) in zip(one, block))


def _casadi_eval(f, args):
    """CasADi's own evaluation of ``f`` on every instance's arguments: ``Function.map`` runs f once
    per column, the operations of one call each (bit for bit the values of one call per instance),
    without a Python call per instance. Returns (n_instances, n_outputs) floats."""
    cols = [np.column_stack([np.ravel(np.asarray(v, dtype=float)) for v in arg]) for arg in zip(*args)]
    return np.column_stack([np.asarray(o, dtype=float).ravel() for o in f.map(len(args))(*cols)])


def test_generated_agrees_with_casadi_function(gen):
    """The C code and CasADi's own evaluation of the same Function agree under the tolerance
    contract (x to STEP_RTOL, the status exactly)."""
    f = build_explicit_solver(N)
    rng = np.random.default_rng(7)
    kinds = [list(KINDS)[i % len(KINDS)] for i in range(600)]
    cases = [make_case(rng, kind) for kind in kinds]
    ref = _casadi_eval(f, [(p[0].ravel(), p[1].ravel(), p[2], p[3], p[4], p[5]) for p in cases])
    for i, (kind, p, r) in enumerate(zip(kinds, cases, ref)):
        x, s = gen.solve(*p)
        assert contract.close_scaled(x, float(r[0]), 1.0) and s == STATUS_NAMES[int(r[1])], (kind, i)


def test_fast_path_certifies_the_common_case_and_equals_the_exact_solver():
    """The fast path (branch-free, feasible case) decides exactly the valid, feasible instances without
    zero rows, and then returns the exact solver's x bit for bit; everything else goes to the exact
    solver (flag 1)."""
    import casadi as ca

    from opvc_codegen import qp, qp_explicit

    F = qp.formulation(N)
    x_u, A, C, lb, ub = qp_explicit.derived(F)
    x_f, flag, _ = qp_explicit.fast_decision(F, x_u, qp_explicit.fast_rows(A, C, lb, ub))
    fast = ca.Function("fast", list(F.params), [x_f, flag])
    exact = qp_explicit.exact_solver(N)
    rng = np.random.default_rng(11)
    n_fast = 0
    kinds = [list(KINDS)[i % len(KINDS)] for i in range(1300)]
    cases = [make_case(rng, kind) for kind in kinds]
    args = [(p[0].ravel(), p[1].ravel(), p[2], p[3], p[4], p[5]) for p in cases]
    for i, (kind, p, (xf, fl), (xe, se)) in enumerate(zip(kinds, cases, _casadi_eval(fast, args),
                                                           _casadi_eval(exact, args))):
        assert fl in (0.0, 1.0)
        if fl == 0.0:
            n_fast += 1
            assert se == qp.STATUS_OPTIMAL and xf == xe, (kind, i)
        if kind == "feasible":
            assert fl == 0.0, i
        if kind in ("invalid", "w_negative", "tau_inverted") or (p[0] == 0).any() or se != qp.STATUS_OPTIMAL:
            assert fl == 1.0, (kind, i)
    assert n_fast >= 400


def test_n10_matches_reference():
    """N = 10 against HiGHS (the batch reference, as above: ReferenceOpvcSolver's rules)."""
    g10 = OpvcSolver(10)
    rng = np.random.default_rng(99)
    kinds = [("feasible", "infeasible", "mixed", "zero_rows", "w0", "invalid")[i % 6] for i in range(300)]
    cases = [make_case(rng, kind, n=10) for kind in kinds]
    for i, (kind, p, (xr, sr)) in enumerate(zip(kinds, cases, BatchReference(10, NJ).solve(cases))):
        xg, sg = g10.solve(*p)
        assert sg == sr and abs(xg - xr) <= 1e-9, (kind, i, xg, sg, xr, sr)


# --------------------------------------------------------------------------- explicit edge cases


def test_nan_inf_in_every_argument(gen, ref):
    rng = np.random.default_rng(3)
    for i, name in enumerate(ARGS):
        for bad in (np.nan, np.inf, -np.inf):
            for pos in range(3):
                p = make_case(rng, "feasible")
                if i == 3:
                    p[3] = bad
                else:
                    p[i].reshape(-1)[pos * (p[i].size - 1) // 2] = bad
                assert gen.solve(*p) == (0.0, "invalid_input"), (name, bad, pos)
                assert ref.solve(*p) == (0.0, "invalid_input"), (name, bad, pos)


def test_simple_known_answers(gen):
    a = np.ones((N, NJ))
    c = np.zeros((N, NJ))
    w = np.zeros(N)
    tmin, tmax = -LIM, LIM
    assert gen.solve(a, c, w, 0.3, tmin, tmax) == (1.0, "optimal")  # w = 0, loose: x = 1
    a2 = a.copy()
    a2[2, 4] = 24.0  # 24 x <= 12 -> x <= 0.5 exactly
    assert gen.solve(a2, c, w, 0.3, tmin, tmax) == (0.5, "optimal")
    w2 = np.full(N, 10.0)  # x_u = x_prev + N / (2 sum w) = 0.3 + 0.05
    x, s = gen.solve(a, c, w2, 0.3, tmin, tmax)
    assert s == "optimal" and x == pytest.approx(0.35, abs=contract.FORMULA_TOL)
    c3 = c.copy()
    c3[0, 0] = 60.0  # zero-slope-independent violation by 6 Nm at every x... with a = 1: best x = 0
    x, s = gen.solve(a, c3, w, 0.3, tmin, tmax)
    assert (x, s) == (0.0, "infeasible")
    a4 = np.zeros((N, NJ))
    c4 = np.zeros((N, NJ))
    c4[1, 6] = 13.0  # zero row 1 Nm out: every x is a minimiser of the violation; maximise J
    assert gen.solve(a4, c4, w, 0.3, tmin, tmax) == (1.0, "infeasible")
    assert gen.solve(a4, c4, w2, 0.3, tmin, tmax)[1] == "infeasible"
    assert gen.solve(a4, c4, w2, 0.3, tmin, tmax)[0] == pytest.approx(0.35, abs=contract.FORMULA_TOL)
    c4[1, 6] = 12.0  # exactly at the limit: feasible
    assert gen.solve(a4, c4, w, 0.3, tmin, tmax) == (1.0, "optimal")
    a5 = a4.copy()
    a5[1, 6] = -0.0
    assert gen.solve(a5, c4, w, 0.3, tmin, tmax) == (1.0, "optimal")


def test_ill_conditioned_infeasible_rows(gen, ref):
    """Found by hypothesis: rows with |A| = 6e-81 make the rounded V* invert the relaxed interval with
    ends 0 and 1 far apart; the end with the smaller violation (x = 1, V = 8) must be chosen."""
    a = np.full((N, NJ), 6.44703573e-81)
    a[0, 0] = -1.0
    c = np.full((N, NJ), 8.0)
    c[0, 0] = 9.0
    z = np.zeros(NJ)
    x, s = gen.solve(a, c, np.zeros(N), 0.0, z, z)
    assert (x, s) == (1.0, "infeasible")
    assert _violation(x, a, c, z, z) == 8.0


def test_huge_and_subnormal_weights(gen):
    a = np.ones((N, NJ))
    c = np.zeros((N, NJ))
    for w, xp, expect in ((np.full(N, 1e308), 0.4, 0.4), (np.full(N, 1e-320), 0.4, 1.0),
                          (np.full(N, 1e308), -2.0, 0.0), (np.full(N, 1e308), 0.0, 0.0)):
        x, s = gen.solve(a, c, w, xp, -LIM, LIM)
        assert s == "optimal" and x == pytest.approx(expect, abs=contract.FORMULA_TOL), (w[0], xp, x)


# --------------------------------------------------------------------------- properties (hypothesis)

# no subnormals: the grid check evaluates a*x + c in floating point, where a subnormal a underflows
_f = st.floats(-60, 60, allow_nan=False, allow_infinity=False, allow_subnormal=False, width=64)
_a = hnp.arrays(np.float64, (N, NJ), elements=st.one_of(_f, st.just(0.0)))
_c = hnp.arrays(np.float64, (N, NJ), elements=_f)
_w = hnp.arrays(np.float64, (N,), elements=st.one_of(st.floats(0, 3000), st.just(0.0)))
_xp = st.floats(-2, 3)
_lim = hnp.arrays(np.float64, (NJ,), elements=st.floats(0, 60))
_SET = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
GRID = np.linspace(0.0, 1.0, 2001)


def _grid_viol(a, c, tmin, tmax):
    tau = a.reshape(1, -1) * GRID[:, None] + c.reshape(1, -1)
    lo = np.tile(tmin, N)
    hi = np.tile(tmax, N)
    return np.maximum(np.maximum(lo - tau, tau - hi).max(axis=1), 0.0)


@_SET
@given(a=_a, c=_c, w=_w, xp=_xp, lim=_lim, shift=_lim)
def test_property_optimality_and_infeasibility(gen, a, c, w, xp, lim, shift):
    tmin, tmax = -lim, lim + shift * 0.1
    x, s = gen.solve(a, c, w, xp, tmin, tmax)
    assert np.isfinite(x) and 0.0 <= x <= 1.0
    scale = max(1.0, np.abs(a).max(), np.abs(c).max(), np.abs(tmax).max(), np.abs(tmin).max())
    vg = _grid_viol(a, c, tmin, tmax)
    vx = _violation(x, a, c, tmin, tmax)
    if s == "optimal":
        assert vx <= 1e-9 * scale
        feas = vg == 0.0
        if feas.any():
            assert _J(GRID[feas], w, xp).max() <= _J(x, w, xp) + 1e-12 * (1 + abs(_J(x, w, xp)))
    else:
        assert s == "infeasible"
        assert (vg > 0).all()  # no grid point is feasible
        assert vx <= vg.min() + 1e-9 * scale  # x minimises the violation


@_SET
@given(a=_a, c=_c, w=_w, xp=_xp, lim=_lim, dxp=st.floats(0, 2))
def test_property_monotone_in_x_prev(gen, a, c, w, xp, lim, dxp):
    """x = clamp(x_prev + N / (2 sum w), interval) with an interval independent of x_prev, to
    rounding (contract.FORMULA_TOL: an infeasible case's least-violation x, which x_prev does not
    move, came out one ulp lower under hypothesis 6.30's examples)."""
    x1, s1 = gen.solve(a, c, w, xp, -lim, lim)
    x2, s2 = gen.solve(a, c, w, xp + dxp, -lim, lim)
    assert s1 == s2 and x2 >= x1 - contract.FORMULA_TOL * max(1.0, abs(x1))


@_SET
@given(a=_a, c=_c, w=_w, xp=_xp, lim=_lim, k=st.floats(1, 100))
def test_property_heavier_weights_do_not_increase_x(gen, a, c, w, xp, lim, k):
    x1, s1 = gen.solve(a, c, w, xp, -lim, lim)
    x2, s2 = gen.solve(a, c, w * k, xp, -lim, lim)
    assert s1 == s2 and x2 <= x1 + 1e-15


@_SET
@given(a=_a, c=_c, w=_w, xp=_xp, lim=_lim, d=st.floats(0, 20))
def test_property_relaxing_limits_keeps_feasibility_and_objective(gen, a, c, w, xp, lim, d):
    lim = lim + 60.0  # |c| <= 60: x = 0 is feasible
    x1, s1 = gen.solve(a, c, w, xp, -lim, lim)
    assert s1 == "optimal"
    x2, s2 = gen.solve(a, c, w, xp, -lim - d, lim + d)
    assert s2 == "optimal"
    assert _J(x2, w, xp) >= _J(x1, w, xp) - 1e-12 * (1 + abs(_J(x1, w, xp)))


@settings(max_examples=300, deadline=None)
@given(vals=hnp.arrays(np.float64, (2 * N * NJ + N + 1 + 2 * NJ,),
                       elements=st.floats(allow_nan=True, allow_infinity=True, width=64)))
def test_property_any_input_gives_finite_x(gen, vals):
    k = N * NJ
    a, c = vals[:k].reshape(N, NJ), vals[k:2 * k].reshape(N, NJ)
    w, xp = vals[2 * k:2 * k + N], vals[2 * k + N]
    tmin, tmax = vals[2 * k + N + 1:2 * k + N + 1 + NJ], vals[2 * k + N + 1 + NJ:]
    x, s = gen.solve(a, c, w, xp, tmin, tmax)
    assert np.isfinite(x) and 0.0 <= x <= 1.0
    invalid = not np.isfinite(vals).all() or (w < 0).any()
    assert (s == "invalid_input") == invalid
    if invalid:
        assert x == 0.0


# --------------------------------------------------------------------------- threads


def test_multithreaded_matches_single_threaded():
    rng = np.random.default_rng(2024)
    kinds = list(KINDS)
    cases = [make_case(rng, kinds[i % len(kinds)]) for i in range(3000)]
    single = OpvcSolver(N)
    expected = [single.solve(*p) for p in cases]
    results = {}
    errors = []

    def worker(tid):
        try:
            s = OpvcSolver(N)
            out = []
            for rep in range(3):
                order = range(len(cases)) if (tid + rep) % 2 == 0 else reversed(range(len(cases)))
                for i in order:
                    out.append((i, s.solve(*cases[i])))
            results[tid] = out
        except Exception as exc:  # pragma: no cover
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for tid, out in results.items():
        assert len(out) == 3 * len(cases)
        for i, r in out:
            assert r == expected[i], (tid, i)


# --------------------------------------------------------------------------- input validation


def test_shape_errors(gen):
    p = make_case(np.random.default_rng(0), "feasible")
    bad = {"a": np.zeros((4, NJ)), "c": np.zeros((N, 6)), "w": np.zeros(N + 1), "tau_min": np.zeros(6),
           "tau_max": np.zeros((NJ, 1))}
    for name, arr in bad.items():
        q = list(p)
        q[ARGS.index(name)] = arr
        with pytest.raises(InputShapeError, match=rf"^{name} must have shape \(") as ei:
            gen.solve(*q)
        assert str(arr.shape) in str(ei.value)
    q = list(p)
    q[0] = np.zeros((4, NJ))
    with pytest.raises(InputShapeError, match=r"a must have shape \(5, 7\), got \(4, 7\)"):
        gen.solve(*q)
    q = list(p)
    q[3] = np.zeros(2)
    with pytest.raises(InputShapeError, match="x_prev must be a real scalar"):
        gen.solve(*q)
    q = list(p)
    q[1] = p[1].astype(complex)
    with pytest.raises(InputShapeError, match="c must be a real numeric array"):
        gen.solve(*q)
    q = list(p)
    q[2] = np.array(["x"] * N)
    with pytest.raises(InputShapeError, match="w must be a real numeric array"):
        gen.solve(*q)
    assert isinstance(InputShapeError("x"), ValueError)


def test_accepts_lists_ints_and_numpy_scalars(gen):
    p = make_case(np.random.default_rng(1), "feasible")
    ref = gen.solve(*p)
    as_lists = [p[0].tolist(), p[1].tolist(), p[2].tolist(), np.float64(p[3]), list(p[4]), tuple(p[5])]
    assert gen.solve(*as_lists) == ref
    ai = np.round(p[0]).astype(np.int32)
    assert gen.solve(ai, *p[1:]) == gen.solve(ai.astype(float), *p[1:])
    assert gen.solve(p[0], p[1], p[2], np.array([p[3]]), p[4], p[5]) == ref


def test_wrong_n_errors(gen):
    with pytest.raises(CodegenError, match=r"no generated OPVC QP solver for N=7.*opvc codegen"):
        OpvcSolver(7)
    lib10 = OpvcSolver(10).library_path
    with pytest.raises(CodegenError, match=r"lacks opvc_qp_N5"):
        OpvcSolver(5, library=lib10)
    with pytest.raises(InputShapeError):
        OpvcSolver(0)


# --------------------------------------------------------------------------- robust OPVC's QP (opvc_robust)
# formulation(N, row_bounds=True, x_bound=True): per-row bounds lb, ub (N, 7) and x <= x_b.


@pytest.fixture(scope="module")
def gen_rows():
    from opvc_runtime.backend.qp_rows_solver import OpvcRowsSolver

    return OpvcRowsSolver(N)


def make_rows_case(rng, kind):
    """[a, c, w, x_prev, lb, ub, x_b] from a paper-QP instance of ``kind``: per-row margins taken
    off the limits (as opvc_robust's noise margins) and an extra bound x_b of several kinds."""
    a, c, w, xp, tmin, tmax = make_case(rng, kind)
    lb = np.tile(tmin, (N, 1))
    ub = np.tile(tmax, (N, 1))
    if kind not in ("tau_inverted", "invalid", "scaled"):  # (non-finite limits stay as they are)
        m = rng.uniform(0, 0.3, (N, NJ)) * np.abs(ub - lb) * (rng.random((N, NJ)) < 0.7)
        lb = lb + m * rng.random((N, NJ))
        ub = ub - m * rng.random((N, NJ))
    r = rng.random()
    x_b = (float(rng.uniform(0, 1)) if r < 0.4 else float(rng.uniform(1, 3)) if r < 0.6 else np.inf if r < 0.8
           else float(rng.uniform(-1, 0)) if r < 0.85 else 0.0 if r < 0.9 else float(rng.uniform(0, 1e-9)))
    if kind == "invalid" and rng.random() < 0.3:
        x_b = np.nan
    return [a, c, w, xp, lb, ub, x_b]


def test_rows_generated_matches_reference_10k(gen_rows):
    """>= 10^4 instances (infeasible, zero rows, NaN/inf, x_b NaN/inf/negative) against HiGHS
    (the batch reference, as above)."""
    rng = np.random.default_rng(2468)
    cases = [(kind, i, make_rows_case(rng, kind)) for kind, count in KINDS.items() for i in range(count)]
    refs = BatchReference(N, NJ, rows=True).solve([p for _, _, p in cases])
    failures = []
    seen = {s: 0 for s in STATUS_NAMES.values()}
    n_xb_active = 0
    for (kind, i, p), (xr, sr) in zip(cases, refs):
        xg, sg = gen_rows.solve(*p)
        seen[sg] += 1
        ubx = max(0.0, min(1.0, p[6])) if not np.isnan(p[6]) else 1.0
        assert np.isfinite(xg) and 0.0 <= xg <= ubx
        n_xb_active += sg == "optimal" and p[6] < 1 and xg == ubx
        if sg != sr or abs(xg - xr) > 1e-9:
            failures.append((kind, i, xg, sg, xr, sr))
        if kind in ("invalid", "w_negative") or np.isnan(p[6]):
            assert (xg, sg) == (0.0, "invalid_input")
    assert len(cases) >= 10000
    assert not failures, f"{len(failures)} mismatches, first: {failures[:5]}"
    assert min(seen.values()) >= 500, seen
    assert n_xb_active >= 500  # the extra bound x <= x_b is exercised


def test_rows_generated_agrees_with_casadi_function_and_fast_path(gen_rows):
    """C and CasADi's evaluation agree under the contract; the fast path decides the certified
    feasible cases."""
    import casadi as ca

    from opvc_codegen import qp, qp_explicit

    f = build_explicit_solver(N, row_bounds=True, x_bound=True)
    F = qp.formulation(N, True, True)
    x_u, A, C, lb, ub = qp_explicit.derived(F)
    x_f, flag, _ = qp_explicit.fast_decision(F, x_u, qp_explicit.fast_rows(A, C, lb, ub))
    fast = ca.Function("fast", list(F.params), [x_f, flag])
    rng = np.random.default_rng(8)
    n_fast = 0
    kinds = [list(KINDS)[i % len(KINDS)] for i in range(600)]
    cases = [make_rows_case(rng, kind) for kind in kinds]
    args = [(p[0].ravel(), p[1].ravel(), p[2], p[3], p[4].ravel(), p[5].ravel(), p[6]) for p in cases]
    for i, (kind, p, r, (xf, fl)) in enumerate(zip(kinds, cases, _casadi_eval(f, args), _casadi_eval(fast, args))):
        x, s = gen_rows.solve(*p)
        assert contract.close_scaled(x, float(r[0]), 1.0) and s == STATUS_NAMES[int(r[1])], (kind, i)
        if fl == 0.0:
            n_fast += 1
            assert s == "optimal" and contract.close_scaled(xf, x, 1.0), (kind, i)
    assert n_fast >= 150


def test_rows_known_answers_and_default_equivalence(gen_rows, gen):
    """x <= x_b caps the paper's optimum; with lb/ub = the limits and x_b = inf it is the paper's QP."""
    rng = np.random.default_rng(5)
    for i in range(300):
        a, c, w, xp, tmin, tmax = make_case(rng, ("feasible", "infeasible", "mixed")[i % 3])
        lb, ub = np.tile(tmin, (N, 1)), np.tile(tmax, (N, 1))
        (xr, sr), (xq, sq) = gen_rows.solve(a, c, w, xp, lb, ub, np.inf), gen.solve(a, c, w, xp, tmin, tmax)
        assert sr == sq and contract.close_scaled(xr, xq, 1.0), i
        x0, s0 = gen.solve(a, c, w, xp, tmin, tmax)
        if s0 == "optimal":
            xb = 0.5 * x0
            x1, s1 = gen_rows.solve(a, c, w, xp, lb, ub, xb)
            lo_ok = _violation(xb, a, c, tmin, tmax) == 0.0
            if lo_ok:
                assert s1 == "optimal" and x1 == pytest.approx(min(x0, xb), abs=contract.FORMULA_TOL)
    a = np.zeros((N, NJ)); a[0, 0] = 10.0  # noqa: E702
    lb, ub = -np.ones((N, NJ)), np.ones((N, NJ))
    c = np.zeros((N, NJ))
    assert gen_rows.solve(a, c, np.zeros(N), 0.0, lb, ub, 0.05) == (0.05, "optimal")
    assert gen_rows.solve(a, c, np.zeros(N), 0.0, lb, ub, -1.0) == (0.0, "optimal")
    assert gen_rows.solve(a, c, np.zeros(N), 0.0, lb, ub, np.nan) == (0.0, "invalid_input")
    a[:] = 5.0  # no zero row: the fast path must not certify NaN x_b either
    assert gen_rows.solve(a, c, np.zeros(N), 0.0, lb, ub, np.nan) == (0.0, "invalid_input")
    with pytest.raises(InputShapeError):
        gen_rows.solve(a, c, np.zeros(N), 0.0, lb[0], ub, 1.0)
