"""MVC (9) closed-form LP, critical points, uncertainty-sensitive regions, weighting w(s) (33)."""


import numpy as np
import pytest
from scipy.optimize import linprog

from opvc_codegen import mvc, topp, topp_grid
from opvc_codegen.model import load_panda
from synthetic import TIGHT, with_limits
import contract


@pytest.fixture(scope="module")
def synth(synthetic_topp):
    robot, jp, prof = synthetic_topp  # TIGHT limits, synthetic path, K = 1000 (conftest.py)
    heavy = with_limits(load_panda(mass_scale=1.1), TIGHT)
    return robot, heavy, jp, prof


def _linprog_bmax(P, Q, H):
    """max b s.t. P a + Q b ≤ H, b ≥ 0 with scipy (HiGHS); NaN if infeasible, inf if unbounded."""
    res = linprog(c=[0.0, -1.0], A_ub=np.column_stack([P, Q]), b_ub=H,
                  bounds=[(None, None), (0, None)], method="highs")
    if res.status == 2:
        return np.nan
    if res.status == 3:
        return np.inf
    assert res.status == 0, res.message
    return res.x[1]


def _lp_rows(G1, G2, G, tmax, dq=None, ddq=None, ddq_max=None, b_vel=None):
    """The constraints of (9) as rows P a + Q b ≤ H (a = s̈, b = ṡ²), written out here:
    |Γ1 a + Γ2 b + G| ≤ τ_max per joint (21); with ``dq`` also |f' a + f'' b| ≤ q̈_max per joint
    and b ≤ b_vel."""
    P, Q, H = [G1, -G1], [G2, -G2], [tmax - G, tmax + G]
    if dq is not None:
        P += [dq, -dq]
        Q += [ddq, -ddq]
        H += [np.broadcast_to(ddq_max, dq.shape)] * 2
        P.append(np.zeros((len(b_vel), 1)))
        Q.append(np.ones((len(b_vel), 1)))
        H.append(b_vel[:, None])
    return np.hstack(P), np.hstack(Q), np.hstack(H)


@pytest.mark.parametrize("combined", [False, True])
def test_closed_form_lp_matches_linprog(combined):
    rng = np.random.default_rng(1 if combined else 2)
    n = 400
    G1 = rng.normal(size=(n, 7)) * rng.choice([0.0, 1.0], p=[0.1, 0.9], size=(n, 7))
    G2 = rng.normal(size=(n, 7))
    G = rng.normal(scale=0.6, size=(n, 7))  # some points gravity-infeasible
    tmax = np.ones(7)
    kw = {}
    if combined:
        kw = dict(dq=rng.normal(size=(n, 7)), ddq=rng.normal(size=(n, 7)), ddq_max=np.full(7, 2.0),
                  b_vel=rng.uniform(0.5, 5.0, size=n))
    b = mvc.mvc_b(G1, G2, G, -tmax, tmax, **kw)
    P, Q, H = _lp_rows(G1, G2, G, tmax, **kw)
    n_inf = n_nan = 0
    for i in range(n):
        ref = _linprog_bmax(P[i], Q[i], H[i])
        if np.isnan(ref):
            n_nan += 1
            assert np.isnan(b[i]), i
        elif np.isinf(ref):
            n_inf += 1
            assert np.isinf(b[i]), i
        else:
            assert b[i] == pytest.approx(ref, rel=1e-7, abs=contract.FORMULA_TOL), i
    assert n_nan > 0 and n - n_nan - n_inf > 100  # both cases exercised


def test_accel_bounds_close_at_mvc(synth):
    robot, _, jp, _ = synth
    from opvc_codegen.dynamics import path_dynamics

    s = np.linspace(0.05, 0.95, 50)
    d = path_dynamics(robot, jp, s, with_mass_matrix=False)
    lim = robot.limits
    b = mvc.mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max)
    lo, hi = mvc.accel_bounds(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, b)
    assert np.all(np.abs(hi - lo) <= 1e-6 * (1 + np.abs(hi)))
    lo2, hi2 = mvc.accel_bounds(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, 0.5 * b)
    assert np.all(hi2 > lo2)


def test_profile_below_combined_mvc(synth):
    robot, _, jp, prof = synth
    sm = 0.5 * (prof.s[:-1] + prof.s[1:])
    m_mid = mvc.compute_mvc(robot, jp, sm)
    # torque + acceleration rows are imposed at the midpoints: exact there
    from opvc_codegen.dynamics import path_dynamics

    d = path_dynamics(robot, jp, sm, with_mass_matrix=False)
    lim = robot.limits
    b_ta = mvc.mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, dq=d.dq, ddq=d.ddq,
                     ddq_max=lim.ddq_max)
    assert np.all(prof.s_dot_sq(sm) <= b_ta * (1 + 1e-7) + 1e-9)
    # the combined MVC (with joint velocity) everywhere, up to the O(Δs²) discretisation
    assert np.all(prof.s_dot(sm) <= m_mid.s_dot_max * (1 + 1e-4))
    m_n = mvc.compute_mvc(robot, jp, prof.s)
    assert np.all(prof.s_dot(prof.s) <= m_n.s_dot_max * (1 + 1e-3))
    assert np.all(m_n.s_dot_max <= m_n.s_dot_max_torque + 1e-12)


def test_binding_and_critical_points(synth):
    robot, _, jp, prof = synth
    labels = mvc.binding_constraints(prof)
    assert len(labels) == prof.K
    kinds = {lab.split(" joint")[0] for lab in labels}
    assert {"velocity", "torque", "acceleration"} <= kinds
    summary = mvc.binding_summary(prof)
    assert summary[0][0] == 0.0 and summary[-1][1] == 1.0
    pts = mvc.critical_points(prof)
    assert pts and all(set(p) == {"s", "type", "constraint"} for p in pts)
    assert {p["type"] for p in pts} <= {"tangency", "critical", "arc_entry", "arc_exit", "switch"}
    entries = [p for p in pts if p["type"] == "arc_entry"]
    assert any("velocity" in p["constraint"] for p in entries)


def test_critical_regions_follow_the_torque_criterion(synth):
    robot, heavy, jp, prof = synth
    regions = mvc.critical_regions(prof, eps=0.1)
    assert regions
    ss, ratio = mvc.torque_ratio(prof)
    inside = np.zeros(ss.size, bool)
    for a, b in regions:
        inside |= (ss >= a) & (ss <= b)
    assert np.all(inside[ratio * 1.1 > 1])  # every flagged sample is covered
    # no region lies on a joint-velocity arc
    labels = np.array(mvc.binding_constraints(prof))
    sm = 0.5 * (prof.s[:-1] + prof.s[1:])
    vel = np.char.startswith(labels, "velocity")
    for a, b in regions:
        on = (sm >= a) & (sm <= b)
        assert vel[on].mean() < 0.5
    # ≡ the ×1.1 model: the nominal profile is infeasible on it exactly where it is flagged
    bad = mvc.infeasible_regions(prof, heavy, jp)
    assert bad
    for a, b in bad:
        assert any(r0 - 0.01 <= a and b <= r1 + 0.01 for r0, r1 in regions), (a, b, regions)
    # the MVC variant flags a subset of the torque criterion
    for a, b in mvc.critical_regions(prof, eps=0.1, criterion="mvc"):
        assert any(r0 <= a and b <= r1 for r0, r1 in regions), (a, b)
    assert mvc.critical_regions(prof, eps=0.0) == [] or all(
        b - a < 0.05 for a, b in mvc.critical_regions(prof, eps=0.0))


def test_weighting():
    regions = [(0.31, 0.33), (0.65, 0.67)]
    s = np.array([0.0, 0.28, 0.295, 0.32, 0.335, 0.345, 0.5, 0.66, 0.99])
    w = mvc.weighting(s, regions, 50.0, 1500.0)
    np.testing.assert_array_equal(w, [50, 50, 1500, 1500, 1500, 50, 50, 1500, 50])
    assert mvc.weighting(0.32, regions, 50.0, 1500.0) == 1500.0
    assert mvc.weighting(0.2, [], 50.0, 1500.0) == 50.0
    np.testing.assert_array_equal(mvc.weighting(s, regions, 1, 2, dilation=0.0),
                                  [1, 1, 1, 2, 1, 1, 1, 2, 1])


# ------------------------------------------------------------------------------------------
# the paper's cylinder (Sec. IV) through the real IK
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cylinder(cylinder_offline):
    """load_panda(), load_panda(mass_scale=1.1), the IK on 2001 nodes and solve_topp(K=1000): the
    built-in cylinder's offline result (conftest.py)."""
    off = cylinder_offline
    assert off.joint_path.q.shape[0] == 2001 and off.scenario.topp_intervals == 1000
    return off.robot, off.robot_true, off.joint_path, off.profile


def test_cylinder_profile_below_mvc(cylinder):
    robot, _, jp, prof = cylinder
    from opvc_codegen.dynamics import path_dynamics

    lim = robot.limits
    # exact at the discretisation points: torque + acceleration MVC at the midpoints ...
    sm = 0.5 * (prof.s[:-1] + prof.s[1:])
    d = path_dynamics(robot, jp, sm, with_mass_matrix=False)
    b_ta = mvc.mvc_b(d.Gamma1, d.Gamma2, d.G, lim.tau_min, lim.tau_max, dq=d.dq, ddq=d.ddq,
                     ddq_max=lim.ddq_max)
    assert np.all(prof.s_dot_sq(sm) <= b_ta * (1 + 1e-7) + 1e-9)
    # ... joint-velocity bound at the nodes
    bv = topp_grid.velocity_bound_b(jp.eval(prof.s)[1], lim.dq_max)
    assert np.all(prof.b <= bv * (1 + 1e-7))
    # in between, the combined MVC up to the discretisation: ≤ 1 % at the nodes next to the
    # sharp kinks of the acceleration-limited MVC (|f''| reaches ~400 near s = 0.49 on this path)
    m = mvc.compute_mvc(robot, jp, prof.s)
    assert np.all(prof.s_dot(prof.s) <= m.s_dot_max * 1.01)
    ratio = np.nanmax(prof.s_dot(prof.s[1:-1]) / m.s_dot_max_torque[1:-1])
    print(f"max ṡ_r / torque-only MVC = {ratio:.3f}")
    assert ratio < 1.0
    pts = mvc.critical_points(prof)
    assert any(p["type"] == "arc_entry" and "velocity" in p["constraint"] for p in pts)
    print([(round(p["s"], 3), p["type"], p["constraint"]) for p in pts])


def test_cylinder_regions(cylinder):
    robot, heavy, jp, prof = cylinder
    regions = mvc.critical_regions(prof, eps=0.1)
    bad = mvc.infeasible_regions(prof, heavy, jp)
    print("critical regions", regions, "infeasible on x1.1", bad)
    assert regions and bad
    # equivalence (dynamics linear in the masses): the nominal profile is infeasible on the x1.1
    # model where the torque criterion with ε = 0.1 flags it, and only there
    for a, b in bad:
        assert any(r0 - 0.002 <= a and b <= r1 + 0.002 for r0, r1 in regions), (a, b)
    for r0, r1 in regions:
        assert any(a - 0.002 <= r0 and r1 <= b + 0.002 for a, b in bad), (r0, r1)
    # nothing on the joint-velocity arcs
    labels = np.array(mvc.binding_constraints(prof))
    sm = 0.5 * (prof.s[:-1] + prof.s[1:])
    vel = np.char.startswith(labels, "velocity")
    for r0, r1 in regions:
        assert not np.any(vel[(sm >= r0) & (sm <= r1)]), (r0, r1)


def test_cylinder_regions_contain_paper_points(cylinder):
    """Paper Sec. IV: bound inversion at s ≈ 0.33 and 0.66 on the x1.1 robot.

    Depends on the IK joint path: with an earlier ik.py (other redundancy resolution) joint 2
    peaked at 0.90 τmax near 0.34, just below 1/1.1, and this test failed.
    """
    robot, heavy, jp, prof = cylinder
    regions = mvc.critical_regions(prof, eps=0.1)
    bad = mvc.infeasible_regions(prof, heavy, jp)
    for s_c in (0.33, 0.66):
        assert any(r0 - 0.02 <= s_c <= r1 + 0.02 for r0, r1 in regions)
        assert any(r0 - 0.02 <= s_c <= r1 + 0.02 for r0, r1 in bad)


def test_mvc_property_random_feasible_points():
    """Any (a, b) that satisfies all rows has b ≤ mvc_b, and at b = mvc_b some a is feasible."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=200, deadline=None)
    @given(st.integers(0, 2**31 - 1))
    def check(seed):
        rng = np.random.default_rng(seed)
        G1, G2 = rng.normal(size=(1, 7)), rng.normal(size=(1, 7))
        G = rng.normal(scale=0.3, size=(1, 7))
        tmax = np.ones(7)
        b_star = mvc.mvc_b(G1, G2, G, -tmax, tmax)[0]
        a_try, b_try = rng.normal(size=200) * 3, rng.uniform(0, 5, 200)
        tau = G1 * a_try[:, None] + G2 * b_try[:, None] + G
        ok = np.all(np.abs(tau) <= 1, axis=1)
        if np.isnan(b_star):
            assert not ok.any()
            return
        assert np.all(b_try[ok] <= b_star * (1 + 1e-9) + 1e-12)
        if np.isfinite(b_star):
            lo, hi = mvc.accel_bounds(G1, G2, G, -tmax, tmax, np.array([b_star]))
            assert lo[0] <= hi[0] + 1e-7 * (1 + abs(hi[0]))

    check()


def _touching_profile(robot, jp, s0, kappa, K=1000):
    """A hand-made profile b(s) below 0.9 ṡ_max² except a parabola tangent to the MVC at s0."""
    s = np.linspace(0.0, 1.0, K + 1)
    fine = mvc.compute_mvc(robot, jp, np.linspace(0.0, 1.0, 2 * K + 1)).s_dot_max ** 2
    bm = fine[0::2]
    low = np.minimum(np.minimum(fine[0:-1:2], fine[1::2]), fine[2::2])  # per interval
    cap = 0.8 * np.minimum(np.r_[low, np.inf], np.r_[np.inf, low])      # both intervals of a node
    k0 = int(round(s0 * K))
    slope = (bm[k0 + 1] - bm[k0 - 1]) / (s[k0 + 1] - s[k0 - 1])
    par = bm[k0] + slope * (s - s[k0]) - kappa * (s - s[k0]) ** 2
    b = np.clip(par, 0.5 * cap, cap)        # well below the curve except at the contact
    b[k0] = bm[k0]
    b[0] = b[-1] = 0.0
    a = np.diff(b) / (2 * np.diff(s))
    return topp.ToppProfile(s=s, b=b, a=a, T=float("nan"), solve_time_s=0.0, status="synthetic",
                            robot=robot, joint_path=jp)


def test_tangency_point_detected_where_a_profile_touches_the_smooth_mvc(synth):
    """A profile that touches the torque MVC (9) tangentially where the curve is smooth (one
    binding pair, torque joints 3 and 2) is a tangency point, located there, and the only
    contact; on the real TOPP profile every reported point meets the MVC and every contact is
    reported."""
    from opvc_codegen.model import Limits, RobotModel

    base = synth[0]
    # kinematic limits out of the way: the combined MVC is the torque MVC (9)
    robot = RobotModel(model=base.model.copy(), limits=Limits(
        tau_max=np.asarray(TIGHT, float), dq_max=np.full(7, 100.0), ddq_max=np.full(7, 1e4)),
        mass_scale=1.0)
    jp = synth[2]
    s = np.linspace(0.0, 1.0, 1001)
    m = mvc.compute_mvc(robot, jp, s)
    bm = m.s_dot_max ** 2
    np.testing.assert_allclose(bm, m.s_dot_max_torque ** 2)
    names = m.binding
    smooth = [k for k in range(100, 900) if len({names[j] for j in range(k - 50, k + 51)}) == 1
              and all(x.startswith("torque") for x in names[k])]
    assert smooth, "the synthetic path has no smooth stretch of the torque MVC"
    k0 = smooth[len(smooth) // 2]
    d2 = np.abs(np.diff(bm[k0 - 60:k0 + 61], 2)).max() / 1e-6      # max |b_mvc''| nearby
    pts = mvc.critical_points(_touching_profile(robot, jp, s[k0], d2 + 10 * bm[k0]))
    contacts = [p for p in pts if p["type"] in ("critical", "tangency")]
    assert len(contacts) == 1, pts
    assert contacts[0]["type"] == "tangency"
    assert contacts[0]["s"] == pytest.approx(s[k0], abs=2e-3)
    assert contacts[0]["constraint"].startswith("torque")
    robot, _, jp, prof = synth
    # every point the detector reports on the real TOPP profile really meets the MVC, and every
    # node where the profile reaches the MVC off an arc is reported (independent test: b/ṡ_max²)
    real = mvc.critical_points(prof)
    h = 1e-3
    for p in real:
        if p["type"] in ("critical", "tangency"):
            assert mvc.contact_ratio(prof, robot, jp, p["s"], 2 * h) >= 0.99, p
    m = mvc.compute_mvc(robot, jp, prof.s)
    r = prof.b / m.s_dot_max ** 2
    arcs = [(p["s"], q["s"]) for p, q in zip(real, real[1:]) if p["type"] == "arc_entry"
            and q["type"] == "arc_exit"]
    where = [p["s"] for p in real if p["type"] in ("critical", "tangency")]
    for k in range(2, prof.K - 1):
        peak = r[k] >= max(r[k - 1], r[k + 1]) and r[k] >= 0.999
        if peak and not any(a0 - 2 * h <= prof.s[k] <= a1 + 2 * h for a0, a1 in arcs):
            assert any(abs(prof.s[k] - x) <= 0.011 for x in where), (prof.s[k], real)
    assert mvc.contact_points(real) == where


def test_switch_below_the_mvc_is_not_a_contact(synth):
    """A deceleration -> acceleration switch at 60 % of ṡ_max² is a "switch", not a tangency."""
    robot, _, jp, _ = synth
    s = np.linspace(0.0, 1.0, 1001)
    bm = mvc.compute_mvc(robot, jp, s).s_dot_max ** 2
    b = 0.6 * np.min(bm[100:900]) * (1 + 4 * (s - 0.5) ** 2)   # a smooth valley at s = 0.5
    b[0] = b[-1] = 0.0
    a = np.diff(b) / (2 * np.diff(s))
    prof = topp.ToppProfile(s=s, b=b, a=a, T=float("nan"), solve_time_s=0.0, status="synthetic",
                            robot=robot, joint_path=jp)
    pts = mvc.critical_points(prof)
    assert mvc.contact_points(pts) == []
    assert any(p["type"] == "switch" and abs(p["s"] - 0.5) < 2e-3 for p in pts), pts
