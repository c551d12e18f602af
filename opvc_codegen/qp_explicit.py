"""The OPVC QP (33)-(36) of :mod:`opvc_codegen.qp` solved exactly by a branch-free CasADi expression
graph: :func:`build_explicit_solver`, the function every generated QP (and every step library that
embeds one) is code-generated from.

Explicit solution (:func:`build_explicit_solver`).  Because x is a scalar the QP is solved exactly
by a fixed, branch-free expression graph; the coefficients are *derived* from the symbolic problem
(``casadi.hessian``/``jacobian``/``substitute``), never retyped:

* ``H = d2J/dx2`` (= -2 mean(w)); unconstrained maximiser ``x_u = x_prev - J'(x_prev)/H`` if
  ``H < 0`` else ``+inf``.  (A Newton step from ``x_prev``; for a quadratic this equals
  ``-J'(0)/H`` exactly in real arithmetic but is better conditioned in floating point: for huge w
  it tends to ``x_prev`` instead of ``0/0``.)
* Rows ``g(x) = A x + C`` with ``A = dg/dx``, ``C = g(0)``.  A row with ``A != 0`` allows x between
  ``r1 = (lb - C)/A`` and ``r2 = (ub - C)/A``, i.e. ``[fmin(r1, r2), fmax(r1, r2)]`` for either sign
  of A provided ``lb <= ub`` (checked once per joint).  A row with ``A == 0`` (+0 or -0) is
  satisfied iff ``lb <= C <= ub`` (checked separately) and contributes no bound: its numerators are
  masked to 0 so both bounds are NaN = 0/0, which C99 ``fmin``/``fmax`` ignore in the reductions.
  ``[lo, hi]`` = intersection of all rows and of [0, 1].
* Feasible (every ``tau_min <= tau_max``, every zero row satisfied and ``lo <= hi``, all tested
  exactly in floating point, no tolerance): ``x = clamp(x_u, lo, hi)`` (w = 0 gives ``x_u = inf`` so
  ``x = hi``).
* Otherwise (a separate casadi Function selected by a ``Function.conditional`` switch, so the
  generated C evaluates it only when needed): ``V* = min_{x in [0,1]} V(x)``.  Every row yields an
  increasing violation line and a decreasing one (slopes ``+|A|`` and ``-|A|``; constant for zero
  rows).  The sublevel sets ``{x in [0,1]: f(x) <= t}`` are intervals, so by Helly's theorem in 1-D
  they all intersect iff every pair does; two intervals of lines with the same monotonicity always
  share an end point of [0, 1]; hence ``V* = max(0, max over (increasing p, decreasing q) of
  min_{x in [0,1]} max(f_p, f_q))``.  Then ``[lo', hi']`` = feasible interval of the rows relaxed by ``V*`` (zero rows are implied by
  ``V*``) and ``x = clamp(x_u, lo', hi')``.  If rounding of ``V*`` inverts the interval (unique
  minimiser, ``lo' ~= hi'``; far apart only for ill-conditioned rows with tiny ``|A|``), x is the end
  (clamped to [0, 1]) with the smaller violation ``V``, ties to the larger J.  The pair minimum is
  computed as ``max(f_p(0), f_q(1), (a_p b_q + a_q b_p) / (a_p + a_q))`` (the crossing value, with
  the end-point terms pulled out of the double max), one division per pair.  The status is ``infeasible`` iff the computed ``V* > 0``; a
  degenerate instance that is feasible in exact arithmetic but whose interval is inverted by
  rounding (tangent rows) yields ``V* = 0`` or a rounding-level ``V*`` and x at the tangency point.
* Validation inside the graph: ``s = sum(v * 2**-11)`` over all inputs is NaN or +-inf iff some
  input is (the scaling rules out overflow of finite sums), and ``min(w) >= 0``; invalid input gives
  ``x = 0``, status 2.  Status codes: 0 optimal, 1 infeasible, 2 invalid_input.  The output x is
  finally clamped with fmin/fmax to [0, 1] (C99 fmin/fmax drop NaN), so it is always finite.

Fast path (the common case; :func:`build_explicit_solver`).  A branch-free SX function computes,
for every row, ``lo_i = (A > 0 ? lb - C : ub - C) / A`` and ``hi_i = (A > 0 ? ub - C : lb - C) / A``
(for A != 0 and lb <= ub these equal ``fmin(r1, r2)``/``fmax(r1, r2)`` above: division by A > 0 is
monotone in floating point, by A < 0 antitone) and ``lo``/``hi`` by balanced trees of exact
arithmetic selects (``u x + (1 - u) y`` with u in {0, 1} from a sign bit).  These selects turn any
non-finite operand into a non-finite result, so ``lo <= hi`` certifies at once that every row bound
is finite, hence every A != 0 and every c, tau finite; the remaining inputs are certified by
``w >= 0``, ``tau_min <= tau_max`` and a finite sum of a, w, x_prev.  A certified instance is valid
and feasible with the same lo, hi, x_u as the exact solver, so ``x = clamp(clamp(x_u, lo, hi), 0, 1)``
is its x, bit for bit.  Anything else (infeasible, invalid, zero rows, overflow) goes through a
``Function.conditional`` switch to the exact solver (:func:`_exact_solver`: the explicit solution as
described above), which the generated C evaluates only then.

Floating-point notes: the explicit solver needs IEEE inf/NaN semantics (never build with
``-ffast-math``).  It uses no tolerance: every decision (feasible or not, which bound is active)
is taken on the floating-point values, which are exact up to two roundings per row bound
(``ub - C``, then ``/ A``), so a returned optimal x satisfies the rows to about
``2 eps (|tau| + |c|)`` and agrees with an exact solver to ``~eps * |c| / |a|``.  Only instances that
are degenerate at rounding level (rows touching within a few ulp) can get a status different from
exact arithmetic; then x is still the (near-)tangency point, so x is continuous across the boundary.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .qp import (
    DEFAULT_N,
    N_JOINTS,
    STATUS_INFEASIBLE,
    STATUS_INVALID,
    STATUS_OPTIMAL,
    OpvcQpFormulation,
    formulation,
    qp_name,
)

#: use C99 fmin/fmax (libm calls) rather than compare-and-select in the feasible pre-stage / the
#: infeasible stage (measured A/B with gcc 12 -O2; see build_explicit_solver)
PRE_LIBM = True
INF_LIBM = False


def derived(F: OpvcQpFormulation):
    """Coefficients of the explicit solution derived from the symbolic problem."""
    x = F.x
    x_prev = F.params[3]
    H, grad = ca.hessian(F.J, x)            # H = d2J/dx2 (constant), grad = dJ/dx
    H = ca.simplify(H)
    if ca.depends_on(H, x):
        raise AssertionError("OPVC objective is not quadratic in x")
    g_at_prev = ca.substitute(grad, x, x_prev)  # J'(x_prev)
    x_u = ca.if_else(H < 0, x_prev - g_at_prev / H, ca.inf)
    A = ca.jacobian(F.g, x)                  # (7N, 1)
    if ca.depends_on(A, x):
        raise AssertionError("OPVC constraints are not affine in x")
    C = ca.substitute(F.g, x, 0)
    return x_u, A, C, F.lbg, F.ubg


def _row_interval(A, C, lb, ub, libm=False):
    """Per-row bounds on x: a row with ``A != 0`` allows ``[min(r1, r2), max(r1, r2)]`` with
    ``r = (bound - C) / A`` (correct for either sign of A when ``lb <= ub``, which the caller checks);
    a row with ``A == 0`` (either sign of zero) yields NaN = 0/0 for both bounds, which the
    reductions :func:`_redmax`/:func:`_redmin` ignore.  Zero rows are checked separately (:func:`_zero_rows_ok`)."""
    nz = A != 0
    r1 = ca.if_else(nz, lb - C, 0) / A
    r2 = ca.if_else(nz, ub - C, 0) / A
    if libm:
        return ca.fmin(r1, r2), ca.fmax(r1, r2)
    r1_low = r1 <= r2  # false for NaN
    return ca.if_else(r1_low, r1, r2), ca.if_else(r1_low, r2, r1)


def _zero_rows_ok(A, C, lb, ub, libm=False):
    """1 iff every row with A == 0 satisfies lb <= C <= ub."""
    bad = ca.if_else(A == 0, (lb - C > 0) + (C - ub > 0), 0)  # 0/1/2 per row: exact count
    return ca.sum1(bad) == 0


def _valid(F: OpvcQpFormulation):
    """1 iff every input is finite and every w >= 0.

    ``s = sum(v * 2**-11)`` is NaN or +-inf iff some input is (scaling by 2**-11 rules out overflow
    of a sum of finite values for fewer than 2047 inputs); ``min(w) >= 0`` (NaN already caught)."""
    allp = ca.vertcat(*F.params[:6])
    if allp.numel() >= 2047:
        raise ValueError("too many inputs for the overflow-free finiteness test")
    s = ca.sum1(allp * 2.0 ** -11)
    w = F.params[2]
    ok = ca.logic_and(ca.fabs(s) < ca.inf, _redmin(w, 0, PRE_LIBM) >= 0)
    if F.x_bound:  # x_b may be +-inf (no bound / empty box), not NaN (casadi folds x == x to 1)
        ok = ca.logic_and(ok, F.x_b <= ca.inf)
    return ok


def _max2(acc, v):
    """max(acc, v) as a comparison and select (inlined by any C compiler, whereas C99 fmax is a libm
    call without -ffinite-math-only).  NaN in ``v`` is ignored; ``acc`` must not be NaN."""
    return ca.if_else(acc < v, v, acc)


def _min2(acc, v):
    """min(acc, v); NaN in ``v`` is ignored; ``acc`` must not be NaN."""
    return ca.if_else(v < acc, v, acc)


def _redmax(v, init, libm=False):
    """max(init, v_0, v_1, ...) ignoring NaN entries of v (init must not be NaN).  ``libm``: with C99
    fmax (NaN-ignoring as well) instead of selects."""
    if libm:
        return ca.fmax(init, ca.mmax(v) if v.numel() > 1 else v)
    acc = init
    for i in range(v.numel()):
        acc = _max2(acc, v[i])
    return acc


def _redmin(v, init, libm=False):
    """min(init, v_0, v_1, ...) ignoring NaN entries of v (init must not be NaN)."""
    if libm:
        return ca.fmin(init, ca.mmin(v) if v.numel() > 1 else v)
    acc = init
    for i in range(v.numel()):
        acc = _min2(acc, v[i])
    return acc


def exact_solver(N: int = DEFAULT_N, name: str | None = None, extra_first: bool = False,
                  row_bounds: bool = False, x_bound: bool = False, n: int = N_JOINTS) -> ca.Function:
    """The exact solver for every input, ``(a, c, w, x_prev, tau_min, tau_max) -> (x, status)``
    (``(x0, a, ...)`` with an ignored x0 when ``extra_first``: the signature of the fast path's switch).

    An MX function calling an SX pre-stage (validation, feasible interval, feasible solution) and a
    ``Function.conditional`` switch whose branch 1 holds the O((7N)^2) infeasible-case stage.
    :func:`build_explicit_solver` calls it only when its fast path cannot decide.  Options as in
    :func:`formulation`; with ``x_bound`` the domain [0, 1] of the infeasible stage is
    [0, ubx] (the same Helly argument holds on any interval)."""
    name = name or qp_name(N, row_bounds, x_bound, n)
    F = formulation(N, row_bounds, x_bound, n)
    names = list(F.names)
    x_u, A, C, lb, ub = derived(F)
    L = PRE_LIBM
    lo_i, hi_i = _row_interval(A, C, lb, ub, L)
    tau_min, tau_max = F.bound_vectors
    ordered = _redmin(tau_max - tau_min, 0, L) >= 0  # every tau_min <= tau_max (exact for finite values)
    rows_ok = ca.logic_and(ordered, _zero_rows_ok(A, C, lb, ub, L))
    lo = _redmax(lo_i, F.lbx, L)
    hi = _redmin(hi_i, F.ubx, L)
    valid = _valid(F)
    feasible = ca.logic_and(rows_ok, lo <= hi)
    x_feas = ca.fmin(ca.fmax(x_u, lo), hi) if L else _min2(_max2(x_u, lo), hi)
    flag = ca.if_else(valid, ca.if_else(feasible, STATUS_OPTIMAL, STATUS_INFEASIBLE), STATUS_INVALID)
    x_pre = ca.if_else(ca.logic_and(valid, feasible), x_feas, 0)
    pre = ca.Function(f"{name}_pre", list(F.params), [x_pre, flag], names, ["x", "flag"])

    # ---- infeasible stage: V* by Helly pairs, then maximise J over the relaxed rows
    absA = ca.fabs(A)
    # increasing line of each row: slope |A|, intercept = violation of the bound approached as x
    # grows; decreasing line: slope -|A|.  Zero rows give two constant lines (C - ub, lb - C).
    inc_b = ca.if_else(A < 0, lb - C, C - ub)
    dec_b = ca.if_else(A < 0, C - ub, lb - C)
    n = A.numel()
    lines = ca.Function(f"{name}_lines", list(F.params), [absA, inc_b, dec_b], names,
                        ["abs_a", "inc_b", "dec_b"])
    # For increasing f_p = ap x + bp and decreasing f_q = bq - aq x (ap, aq >= 0):
    #   min_{x in [0,1]} max(f_p, f_q) = max(f_p(0), f_q(1), v_pq),  v_pq = (ap bq + aq bp) / (ap + aq)
    # (the unconstrained minimum, at the crossing; if the crossing is outside [0, 1] the end-point
    # term dominates).  Pulling the end-point terms out of the max over pairs:
    #   V* = max(0, max_p bp, max_q (bq - aq), max_{p,q} v_pq)   (v_pq = NaN = 0/0 if ap = aq = 0: ignored)
    ap, bp = ca.SX.sym("ap"), ca.SX.sym("bp")
    aq, bq = ca.SX.sym("aq", n), ca.SX.sym("bq", n)
    vpq = (ap * bq + aq * bp) / (ap + aq)
    pairmax = ca.Function(f"{name}_pairmax", [ap, bp, aq, bq], [_redmax(vpq, bp, INF_LIBM)])
    if F.x_bound:  # f_q at the upper end ubx of the domain
        u_end = ca.SX.sym("ubx")
        ends = ca.Function(f"{name}_ends", [aq, bq, u_end], [_redmax(bq - aq * u_end, 0, INF_LIBM)])
    else:
        ends = ca.Function(f"{name}_ends", [aq, bq], [_redmax(bq - aq, 0, INF_LIBM)])
    # one call of pairmax per increasing line, all sharing the decreasing-line vectors: O(n) code
    # and O(n) work (casadi's Map with reduce_in would repmat them: O(n^2) work), O(n^2) flops
    relax_v = ca.SX.sym("v")
    # zero rows are implied by V*; lb - V* <= ub + V* holds as V* >= (lb - ub) / 2
    lo_r, hi_r = _row_interval(A, C, lb - relax_v, ub + relax_v, INF_LIBM)
    lo2 = _redmax(lo_r, F.lbx, INF_LIBM)
    hi2 = _redmin(hi_r, F.ubx, INF_LIBM)
    inverted = lo2 > hi2
    # Rounding of V* can invert the relaxed interval when the minimiser is unique (lo' ~ hi'); with
    # ill-conditioned rows (tiny |A|) the two ends can even be far apart.  Then take the end (clamped
    # to [0, 1]) with the smaller violation V (evaluated from the symbolic rows), ties to larger J.
    c1 = _min2(_max2(lo2, F.lbx), F.ubx)
    c2 = _min2(_max2(hi2, F.lbx), F.ubx)

    def _V(xx):
        gx = ca.substitute(F.g, F.x, xx)
        return _redmax(ca.vertcat(lb - gx, gx - ub), 0, INF_LIBM)

    V1, V2 = _V(c1), _V(c2)
    J1, J2 = ca.substitute(F.J, F.x, c1), ca.substitute(F.J, F.x, c2)
    pick1 = ca.logic_or(V1 < V2, ca.logic_and(V1 == V2, J1 >= J2))
    x_inv = ca.if_else(pick1, c1, c2)
    x_inf = ca.if_else(inverted, x_inv, _min2(_max2(x_u, lo2), hi2))
    st_inf = ca.if_else(relax_v > 0, STATUS_INFEASIBLE, STATUS_OPTIMAL)
    relaxed = ca.Function(f"{name}_relaxed", [*F.params, relax_v], [x_inf, st_inf], [*names, "v"],
                          ["x", "status"])
    mi = [ca.MX.sym(nm, p.sparsity()) for nm, p in zip(names, F.params)]
    l_abs, l_inc, l_dec = lines(*mi)
    # V* = fmax(0, max(vals)) with the max taken sequentially in the order of casadi's mmax (the same
    # fmax operations, so the same value) but without keeping all the pair values alive at once
    acc = ca.MX(-ca.inf)
    for p in range(n):
        acc = ca.fmax(acc, pairmax(l_abs[p], l_inc[p], l_abs, l_dec))
    if F.x_bound:
        ubx_f = ca.Function(f"{name}_ubx", list(F.params), [F.ubx], names, ["ubx"])
        e_end = ends(l_abs, l_dec, ubx_f(*mi))
    else:
        e_end = ends(l_abs, l_dec)
    Vstar = ca.fmax(0, ca.fmax(acc, e_end))
    xi_, si_ = relaxed(*mi, Vstar)
    inf_stage = ca.Function(f"{name}_infeasible", mi, [xi_, si_], names, ["x", "status"])
    skip = ca.Function(f"{name}_skip", list(F.params), [ca.SX(1, 1), ca.SX(1, 1)], names,
                       ["x", "status"])
    sw = ca.Function.conditional(f"{name}_switch", [skip, inf_stage], skip)

    # ---- outer MX function
    mx_in = [ca.MX.sym(nm, p.sparsity()) for nm, p in zip(names, F.params)]
    x0, fl = pre(*mx_in)
    xi, si = sw(fl, *mx_in)
    is_inf = fl == STATUS_INFEASIBLE
    x_out = ca.if_else(is_inf, xi, x0)
    x_out = ca.fmin(ca.fmax(x_out, 0), 1)
    st_out = ca.if_else(is_inf, si, fl)
    if extra_first:  # same signature as the fast path's pass-through branch (x0 is ignored)
        x0 = ca.MX.sym("x0")
        return ca.Function(name, [x0, *mx_in], [x_out, st_out], ["x0", *names], ["x", "status"])
    return ca.Function(name, mx_in, [x_out, st_out], names, ["x", "status"])


# --------------------------------------------------------------------------- fast path (feasible case)


def _unit(d):
    """1 if the sign bit of d is clear, 0 if set: ``0.5 + copysign(0.5, d)``.  Branch-free in C, and the
    compiler cannot tell the result is 0 or 1 (a comparison result would be turned into branches,
    mispredicted on random signs)."""
    return 0.5 + ca.copysign(0.5, d)


def _select(u, x, y):
    """``x`` if u = 1, ``y`` if u = 0, as ``u x + (1 - u) y``: exact for finite x, y (``1 x + 0 y = x``);
    any non-finite x or y gives a non-finite result (``0 * inf = NaN``)."""
    return u * x + (1 - u) * y


def _smax(x, y):
    """max(x, y), branch-free and exact for finite values; non-finite in, non-finite out."""
    return _select(_unit(x - y), x, y)


def _smin(x, y):
    """min(x, y), branch-free and exact for finite values; non-finite in, non-finite out."""
    return _select(_unit(y - x), x, y)


def _tree_levels(v: list, op) -> list[list]:
    """op-reduction of the list v as a balanced tree (depth log2 n instead of a chain of n): the list
    of its levels, leaves first, root last (``[-1][0]``)."""
    levels = [v]
    while len(v) > 1:
        v = [op(v[i], v[i + 1]) for i in range(0, len(v) - 1, 2)] + ([v[-1]] if len(v) % 2 else [])
        levels.append(v)
    return levels


def _tree(v: list, op):
    return _tree_levels(v, op)[-1][0]


def fast_rows(A, C, lb, ub) -> ca.SX:
    """Row intervals ``(lo_0, hi_0, lo_1, hi_1, ...)`` with ``lo_i = (A > 0 ? lb - C : ub - C) / A`` and
    ``hi_i = (A > 0 ? ub - C : lb - C) / A``.  For A != 0 and ``lb <= ub`` these are exactly the
    exact solver's ``fmin(r1, r2)``/``fmax(r1, r2)`` (division by A > 0 is monotone in floating point,
    by A < 0 antitone).  A = 0 gives non-finite values (x/0), which send the instance to the exact
    solver."""
    dl, du = lb - C, ub - C
    out = []
    for i in range(A.numel()):
        u = _unit(A[i])
        out += [_select(u, dl[i], du[i]) / A[i], _select(u, du[i], dl[i]) / A[i]]
    return ca.vertcat(*out)


def fast_decision(F: OpvcQpFormulation, x_u, rows):
    """(x, flag, order): flag 0 when the fast path proves the instance valid and feasible, and then x
    is the exact solver's x; flag 1 otherwise (then the exact solver decides).  ``order``: the first
    level of the lo and hi trees, interleaved (see :func:`build_explicit_solver`)."""
    n = rows.numel() // 2
    lo_levels = _tree_levels([rows[2 * i] for i in range(n)] + [ca.SX(F.lbx)], _smax)
    hi_levels = _tree_levels([rows[2 * i + 1] for i in range(n)] + [ca.SX(F.ubx)], _smin)
    lo, hi = lo_levels[-1][0], hi_levels[-1][0]
    order = ca.vertcat(*[z for pair in zip(lo_levels[1], hi_levels[1]) for z in pair])
    a, w, x_prev = F.params[0], F.params[2], F.params[3]
    tau_min, tau_max = F.bound_vectors
    # lo <= hi implies every row bound finite (non-finite values propagate through _smax/_smin, and
    # lo <= hi is false for NaN or lo = +inf or hi = -inf), hence every c, tau_min, tau_max finite and
    # every A != 0; A = +-inf (bounds 0) and w, x_prev are covered by the finiteness of a sum
    # (an overflowing sum of finite values only costs the exact solver).
    s = _tree([a[i] for i in range(a.numel())] + [w[i] for i in range(w.numel())] + [x_prev], lambda p, q: p + q)
    ok = lo <= hi
    for j in range(tau_min.numel()):
        ok = ca.logic_and(ok, tau_min[j] <= tau_max[j])
    for k in range(w.numel()):
        ok = ca.logic_and(ok, w[k] >= 0)
    ok = ca.logic_and(ok, ca.fabs(s) < ca.inf)
    if F.x_bound:  # x_b NaN would be dropped by fmin in ubx: invalid, decided by the exact solver
        ok = ca.logic_and(ok, F.x_b <= ca.inf)
    # the exact solver's feasible result, same operations: clamp(x_u, lo, hi), then clamp to [0, 1]
    x = ca.fmin(ca.fmax(ca.fmin(ca.fmax(x_u, lo), hi), F.lbx), F.ubx)
    return x, 1 - ok, order


def build_explicit_solver(N: int = DEFAULT_N, name: str | None = None, row_bounds: bool = False,
                          x_bound: bool = False, n: int = N_JOINTS) -> ca.Function:
    """The exact explicit solver as a casadi Function ``(a, c, w, x_prev, tau_min, tau_max) -> (x, status)``
    (with the options of :func:`formulation`: ``(a, c, w, x_prev, lb, ub, x_b) -> (x, status)``).

    An MX function: the fast path (one SX function) either proves the instance valid and feasible and
    returns x, or hands the instance to the exact solver (:func:`exact_solver`) through a
    ``Function.conditional`` switch, so the generated C evaluates the latter only when needed.

    Built once per process and arguments (a casadi Function is immutable): ``opvc codegen`` needs
    each QP for its own library and again inside the step libraries that embed it."""
    return _explicit_solver(int(N), name or qp_name(N, row_bounds, x_bound, n), bool(row_bounds),
                            bool(x_bound), int(n))


@lru_cache(maxsize=None)
def _explicit_solver(N: int, name: str, row_bounds: bool, x_bound: bool, n: int) -> ca.Function:
    F = formulation(N, row_bounds, x_bound, n)
    names = list(F.names)
    x_u, A, C, lb, ub = derived(F)
    x_f, flag, order = fast_decision(F, x_u, fast_rows(A, C, lb, ub))
    # The (unused) first output fixes the evaluation order of the generated C (casadi sorts depth
    # first from the outputs): rows pairwise, the lo and hi nodes of a pair together, so that few
    # values are alive at once (measured: 7 % fewer instructions than the lo tree before the hi tree).
    fast = ca.Function(f"{name}_fast", list(F.params), [order, x_f, flag], names,
                       ["order", "x", "flag"])
    exact = exact_solver(N, f"{name}_exact", extra_first=True, row_bounds=row_bounds, x_bound=x_bound, n=n)
    x0 = ca.SX.sym("x0")
    done = ca.Function(f"{name}_done", [x0, *F.params], [x0, ca.SX(STATUS_OPTIMAL)], ["x0", *names],
                       ["x", "status"])
    sw = ca.Function.conditional(f"{name}_slow", [done, exact], done)
    mx_in = [ca.MX.sym(nm, p.sparsity()) for nm, p in zip(names, F.params)]
    _, x_fast, fl = fast(*mx_in)
    x_out, st_out = sw(fl, x_fast, *mx_in)
    return ca.Function(name, mx_in, [x_out, st_out], names, ["x", "status"])


def clear_built_solvers() -> None:
    """Forget the solvers :func:`build_explicit_solver` built in this process (to rebuild them, e.g.
    under another casadi version)."""
    _explicit_solver.cache_clear()
