"""The Python reference (runtime/control/: bounds, pvc, opvc, robust, params): parameter validation,
online bounds (6), inversion policies, adaptive law, and the reference as the oracle of the CasADi
formulation the generated C runs (opvc_codegen.step), on sampled data under the tolerance
contract. Uses the real pinocchio model, JointPath, ToppProfile and controller."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from opvc_codegen.errors import OpvcError, ParameterError, ScenarioError
from opvc_codegen.joint_path import JointPath
from opvc_codegen.scenario import AdaptiveParams, OpvcParams
from opvc_codegen.model import load_panda
from opvc_codegen.topp import ToppProfile
from opvc_runtime.control import reference as ref
from opvc_runtime.control.controller import ComputedTorque
import contract


@pytest.fixture(scope="module")
def robot():
    return load_panda("cylindrical")


def _joint_path(n_nodes: int = 41) -> JointPath:
    s = np.linspace(0.0, 1.0, n_nodes)
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    amp = np.array([0.8, 0.4, 0.5, 0.5, 0.9, 0.6, 1.0])
    w = 2 * np.pi * np.array([1.0, 1.5, 0.5, 1.0, 2.0, 1.0, 0.7])
    q = q0 + amp * np.sin(np.outer(s, w))
    dq = amp * w * np.cos(np.outer(s, w))
    ddq = -amp * w**2 * np.sin(np.outer(s, w))
    return JointPath(s=s, q=q, dq=dq, ddq=ddq)


def _profile(K: int = 100) -> ToppProfile:
    s = np.linspace(0.0, 1.0, K + 1)
    b = 0.04 * np.sin(np.pi * s) ** 2
    b[0] = b[-1] = 0.0
    a = 0.5 * np.diff(b) / np.diff(s)
    return ToppProfile(s=s, b=b, a=a, T=float("nan"), solve_time_s=0.0, status="test")


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "method,params,match",
    [
        ("mpc", {}, "unknown method"),
        ("pvc", {"inversion_policy": "clip"}, "unknown inversion_policy"),
        ("opvc", {"N": 1}, "N must be >= 2"),
        ("opvc", {"N": 2.5}, "N must be an integer"),
        ("opvc", {"delta_s": 0.0}, "delta_s"),
        ("opvc", {"delta_s": -0.1}, "delta_s"),
        ("opvc", {"delta_s": 1.5}, "delta_s"),
        ("opvc", {"k_gamma": -1.0}, "k_gamma"),
        ("adaptive", {"k_gamma": -0.5}, "k_gamma"),
        ("opvc", {"w_high": -1.0}, "w_high"),
        ("opvc", {"w_low": -1.0}, "w_low"),
        ("opvc", {"w_h": 1.0}, "unknown parameter.*allowed: .*w_high"),
        ("pvc", {"alpha": 0.0}, "alpha"),
        ("adaptive", {"alpha": -3.0}, "alpha"),
        ("opvc", {"alpha": float("nan")}, "alpha"),
        ("pvc", {"k_gamma": 3.0}, "unknown parameter"),
        ("opvc", {"N": True}, "N must be a number"),
    ],
)
def test_parameter_validation(method, params, match):
    with pytest.raises(ScenarioError, match=match) as exc:
        ref.validate_params(method, params)
    assert isinstance(exc.value, (OpvcError, ValueError))


def test_defaults_are_the_dataclasses():
    p = ref.validate_params("opvc", {"w_high": 5e3, "w_low": 100, "N": 10.0})
    assert isinstance(p, OpvcParams)
    assert p.w_high == 5e3 and p.w_low == 100 and p.N == 10 and isinstance(p.N, int)
    assert p.alpha == 100.0 and p.k_gamma == 200.0 and p.delta_s == 0.04
    assert ref.validate_params("adaptive") == AdaptiveParams() and AdaptiveParams().k_gamma == 5.0
    assert ref.validate_params("pvc").inversion_policy == "saturate"
    # frozen; overrides by dataclasses.replace, validated again
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.w_high = 1.0  # type: ignore[misc]
    with pytest.raises(ParameterError, match="w_low must be >= 0"):
        dataclasses.replace(p, w_low=-1.0)
    assert ref.validate_params("opvc", p) is p


def test_make_generator_rejects_bad_method(robot):
    with pytest.raises(ScenarioError):
        ref.make_generator("nope", robot, _joint_path(), _profile())


# ---------------------------------------------------------------------------- fast evaluators
def test_scalar_joint_path_matches_array_path():
    jp = _joint_path()
    for s in np.concatenate([np.linspace(0, 1, 97), jp.s, [0.0, 1.0, 1e-9, 1 - 1e-9]]):
        f, f1, f2 = (x[0] for x in jp.eval(np.array([s])))
        g, g1, g2 = jp.eval(float(s))
        assert np.allclose(f, g, atol=contract.FORMULA_TOL) and np.allclose(f1, g1, atol=contract.FORMULA_TOL)
        assert np.allclose(f2, g2, atol=1e-8 * max(1, np.abs(f2).max()))


def test_scalar_profile_state_matches_array_queries():
    prof = _profile()
    for s in np.linspace(0, 1, 333):
        sd, sdd = prof.state(float(s))
        assert type(sd) is float and type(sdd) is float
        assert sd == pytest.approx(float(prof.s_dot(s)), abs=contract.FORMULA_TOL)
        assert sdd == pytest.approx(float(prof.s_ddot(s)), abs=contract.FORMULA_TOL)


# ---------------------------------------------------------------------------- bounds (6)
def _random_state(rng, jp):
    s = float(rng.uniform(0.05, 0.95))
    f, f1, f2 = jp.eval(s)
    q = f + rng.normal(0, 0.01, 7)
    dq = rng.normal(0, 0.5, 7)
    dv = rng.normal(0, 20.0, 7)
    sd = float(rng.uniform(0.0, 0.6))
    return s, q, dq, dv, f1, f2, sd


def test_online_bounds_match_brute_force(robot):
    """s̈_min/s̈_max equal the extreme s̈ for which the real controller's torque is in the limits."""
    jp = _joint_path()
    gen = ref.make_generator("pvc", robot, jp, _profile())
    ctrl = ComputedTorque(robot)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        s, q, dq, dv, f1, f2, sd = _random_state(rng, jp)
        lo, hi = gen.bounds(q, dq, dv, f1, f2, sd)
        # reference q_r, q̇_r reproducing this Δv exactly: q_r = q + dv/kp, q̇_r = q̇
        q_r = q + dv / ctrl.kp
        dq_r = dq.copy()

        def tau_at(x):
            return ctrl.torque(q, dq, q_r, dq_r, f1 * x + f2 * sd * sd)[0]

        # β1 s̈ + β2 is the controller's torque
        for x in (-3.0, 0.0, 2.0):
            assert np.allclose(gen.beta1 * x + gen.beta2, tau_at(x), atol=contract.FORMULA_TOL)
        grid = np.linspace(-200, 200, 40001)
        taus = gen.beta1[None, :] * grid[:, None] + gen.beta2[None, :]
        ok = np.all((taus >= robot.limits.tau_min - 1e-12) & (taus <= robot.limits.tau_max + 1e-12),
                    axis=1)
        if lo > hi:
            assert gen.inverted and not ok.any()
            continue
        if not (-190 < lo and hi < 190):
            continue
        checked += 1
        step = grid[1] - grid[0]
        assert grid[ok].min() == pytest.approx(lo, abs=step)
        assert grid[ok].max() == pytest.approx(hi, abs=step)
        # the chosen s̈ (saturate policy) keeps the real controller torque within the limits
        for u in (lo - 5.0, 0.5 * (lo + hi), hi + 5.0):
            gen.u = u
            x = gen.sat(u)
            assert lo - 1e-12 <= x <= hi + 1e-12
            tau = tau_at(x)
            assert np.all(tau <= robot.limits.tau_max + 1e-9)
            assert np.all(tau >= robot.limits.tau_min - 1e-9)
    assert checked >= 10


def test_saturate_is_literal_clamp_lower_then_upper():
    assert ref.saturate(5.0, 1.0, 2.0) == 2.0
    assert ref.saturate(-5.0, 1.0, 2.0) == 1.0
    assert ref.saturate(1.5, 1.0, 2.0) == 1.5
    # inverted bounds (lo > hi): min(max(u, lo), hi) = hi whatever u is
    for u in (-10.0, 2.5, 10.0):
        assert ref.saturate(u, 3.0, 2.0) == 2.0


# ---------------------------------------------------------------------------- least violation
def _inverted_case(rng):
    while True:
        b1 = rng.normal(0, 5.0, 7)
        b2 = rng.normal(0, 40.0, 7)
        tmax = np.array([54.0, 54, 54, 54, 12, 12, 12])
        lo, hi, _ = ref.sddot_bounds(b1, b2, -tmax, tmax)
        if lo > hi:
            return b1, b2, -tmax, tmax


def test_least_violation_is_exact_minimax():
    rng = np.random.default_rng(11)
    for _ in range(60):
        b1, b2, tmin, tmax = _inverted_case(rng)
        lo, hi, _ = ref.sddot_bounds(b1, b2, tmin, tmax)
        x = ref.least_violation(0.0, b1, b2, tmin, tmax)
        v = ref.max_violation(x, b1, b2, tmin, tmax)
        # brute force around the bounds: the violation is a max of affine functions (convex), so
        # its minimum lies between the neighbours of a coarse grid's best point; a fine grid
        # there is 20x finer than the 400001-point grid over the whole span this replaced
        span = max(abs(lo), abs(hi), 1.0) * 4
        coarse = np.linspace(-span, span, 4001)
        k = int(np.argmin(ref.max_violation(coarse, b1, b2, tmin, tmax)))
        grid = np.linspace(coarse[max(k - 1, 0)], coarse[min(k + 1, coarse.size - 1)], 4001)
        vg = np.minimum(ref.max_violation(grid, b1, b2, tmin, tmax).min(),
                        ref.max_violation(coarse, b1, b2, tmin, tmax).min())
        assert v <= vg + 1e-9
        slope = np.abs(b1).max()
        assert v >= vg - slope * (grid[1] - grid[0])
        assert v > 0  # inverted: no s̈ satisfies every limit


def test_least_violation_equals_saturate_when_feasible():
    rng = np.random.default_rng(5)
    n = 0
    while n < 20:
        b1 = rng.normal(0, 5.0, 7)
        b2 = rng.normal(0, 3.0, 7)
        tmax = np.full(7, 54.0)
        lo, hi, _ = ref.sddot_bounds(b1, b2, -tmax, tmax)
        if lo > hi:
            continue
        n += 1
        for u in (lo - 1, 0.5 * (lo + hi), hi + 1):
            assert ref.least_violation(u, b1, b2, -tmax, tmax) == pytest.approx(ref.saturate(u, lo, hi))


def test_least_violation_policy_used_only_when_inverted(robot):
    jp = _joint_path()
    gen = ref.make_generator("pvc", robot, jp, _profile(), {"inversion_policy": "least_violation"})
    gen.beta1, gen.beta2 = _inverted_case(np.random.default_rng(2))[:2]
    gen.lo, gen.hi, _ = ref.sddot_bounds(gen.beta1, gen.beta2, gen.tau_min, gen.tau_max)
    gen.inverted = True
    x = gen.sat(0.0)
    assert x == pytest.approx(ref.least_violation(0.0, gen.beta1, gen.beta2, gen.tau_lo_b, gen.tau_hi_b))
    assert x != ref.saturate(0.0, gen.lo, gen.hi)


# ---------------------------------------------------------------------------- adaptive law (17)
def test_adaptive_law_sign_and_fixed_point(robot):
    gen = ref.make_generator("adaptive", robot, _joint_path(), _profile(), {"k_gamma": 50.0})
    # lagging: γ ṡ_r >= ṡ → γ decreases, towards ṡ/ṡ_r, never below it
    gen.gamma = 1.0
    gamma_traj = []
    for _ in range(2000):
        gen.update_gamma(0.0, 0.5, 0.1, 0.2, 0.0, None)
        gamma_traj.append(gen.gamma)
    g = np.array(gamma_traj)
    assert np.all(np.diff(g) <= 0) and g[0] < 1.0
    assert g[-1] == pytest.approx(0.5, abs=1e-3) and g.min() >= 0.5 - 1e-12
    assert gen.gamma_hat == pytest.approx(0.5)
    # leading: γ ṡ_r < ṡ → no change (17 second case)
    gen.gamma = 0.6
    gen.update_gamma(0.0, 0.5, 0.15, 0.2, 0.0, None)
    assert gen.gamma == 0.6
    # ṡ_r ≈ 0 → γ̂ undefined, no adaptation
    gen.update_gamma(0.0, 0.0, 0.0, 1e-6, 0.0, None)
    assert gen.gamma == 0.6 and math.isnan(gen.gamma_hat)


def test_adaptive_gamma_floor_and_zero_gain(robot):
    gen = ref.make_generator("adaptive", robot, _joint_path(), _profile(),
                             {"k_gamma": 1e9, "gamma_min": 0.05})
    gen.gamma = 1.0
    gen.update_gamma(0.0, 0.5, 0.0, 0.2, 0.0, None)  # ṡ = 0: γ̂ = 0, so γ̇ = 0 in (17)
    assert gen.gamma == 1.0
    gen.update_gamma(0.0, 0.5, 0.001, 0.2, 0.0, None)  # fixed point ṡ/ṡ_r = 0.005 → floor
    assert gen.gamma == 0.05
    gen0 = ref.make_generator("adaptive", robot, _joint_path(), _profile(), {"k_gamma": 0.0})
    gen0.update_gamma(0.0, 0.5, 0.01, 0.2, 0.0, None)
    assert gen0.gamma == 1.0


def test_generators_step_interface(robot):
    """step() returns s̈ = sat(u) with u of (13)/(14) and records inversions with (t, s)."""
    jp = _joint_path()
    prof = _profile()
    for method in ("pvc", "adaptive"):
        gen = ref.make_generator(method, robot, jp, prof)
        s, sd = 0.4, 0.15
        f, f1, f2 = gen.path(s)
        x = gen.step(0.123, s, sd, f, f1 * sd, np.zeros(7), f1, f2)
        sd_r, sdd_r = prof.state(s)
        g2 = gen.gamma**2  # γ used at this step (updated first, then used)
        assert gen.u == pytest.approx(g2 * sdd_r + 50.0 * (g2 * sd_r**2 - sd**2))
        assert x == pytest.approx(ref.saturate(gen.u, gen.lo, gen.hi))
        if gen.inverted:
            assert gen.inversions[-1] == (0.123, s)


def test_opvc_needs_weighting_and_uses_generated_solver(robot):
    from opvc_runtime.backend.qp_solver import OpvcSolver

    jp, prof = _joint_path(), _profile()
    with pytest.raises(ScenarioError, match="weighting"):
        ref.make_generator("opvc", robot, jp, prof)
    gen = ref.make_generator("opvc", robot, jp, prof, critical_regions=[(0.3, 0.4)])
    assert type(gen.solver) is OpvcSolver and gen.solver.N == 5
    w = gen.weighting(gen.horizon(0.28))
    assert list(w) == [50.0, 50.0, 1500.0, 1500.0, 1500.0]
    assert list(gen.horizon(0.99)) == pytest.approx([0.99, 1.0, 1.0, 1.0, 1.0])
    # N = 10 uses the N = 10 library
    gen10 = ref.make_generator("opvc", robot, jp, prof, {"N": 10}, critical_regions=[])
    assert gen10.solver.N == 10 and gen10.horizon(0.0).size == 10


# ---------------------------------------------------------------------------- the oracle of the formulation

def _sampled_betas(rng, n_cases=3000):
    """(β1, β2, limits) of (6): β1 over 16 decades, a flat joint (β1 = 0) every 7th case, NaN or
    ±inf every 11th, s̈ = 0 feasible every 3rd."""
    lim = rng.uniform(5, 90, 7)
    for i in range(n_cases):
        b1 = rng.uniform(-3, 3, 7) * 10.0 ** rng.integers(-14, 2, 7)
        b2 = rng.uniform(-0.5, 0.5, 7) * lim if i % 3 == 0 else rng.uniform(-120, 120, 7)
        if i % 7 == 3:
            b1[rng.integers(7)] = 0.0
        if i % 11 == 5:
            (b1 if i % 2 else b2)[rng.integers(7)] = rng.choice([np.nan, np.inf, -np.inf])
        yield b1, b2, -lim, lim


def test_bounds_and_policies_agree_with_the_formulation():
    """The bounds (6), the inversion flag (11), sat(·) and the least violation: the reference
    (bounds.py) against the CasADi functions of the generated step (opvc_codegen.step.bounds), on
    sampled β's (flat joints, NaN and inf included), under the contract."""
    import casadi as ca

    from opvc_codegen.step import bounds as sb

    b1s, b2s = ca.SX.sym("b1", 7), ca.SX.sym("b2", 7)
    tlo, thi = ca.SX.sym("tlo", 7), ca.SX.sym("thi", 7)
    bounds6 = ca.Function("b6", [b1s, b2s, tlo, thi], list(sb.bounds6(b1s, b2s, tlo, thi)))
    lv = sb.least_violation_function()
    rng = np.random.default_rng(11)
    kinds = set()
    n_lv = 0
    for b1, b2, tmin, tmax in _sampled_betas(rng):
        lo, hi, inv = ref.sddot_bounds(b1, b2, tmin, tmax)
        clo, chi, cinv = (float(x) for x in bounds6(b1, b2, tmin, tmax))
        finite = bool(np.isfinite(b1).all() and np.isfinite(b2).all())
        if finite:
            assert contract.close_lists([lo, hi], [clo, chi]) and inv == bool(cinv), (b1, b2, lo, hi, clo, chi)
        else:  # non-finite data: the same bounds, or the reference's are unusable (NaN: the step
            # diverges; the compiled step's guard stops the run before its bounds matter)
            assert contract.close_lists([lo, hi], [clo, chi]) or math.isnan(lo) or math.isnan(hi), (b1, b2)
        kinds.add((finite, inv))
        if finite and inv and n_lv < 300:
            u = float(rng.uniform(-50, 50))
            got = ref.least_violation(u, b1, b2, tmin, tmax)
            want = float(lv(u, clo, chi, b1, b2, tmin, tmax))
            scale = max(1.0, abs(want), *(abs(x) for x in (lo, hi) if math.isfinite(x)))
            assert contract.close_scaled(got, want, scale), (u, b1, b2, got, want)
            n_lv += 1
        u = float(rng.uniform(-50, 50))
        assert ref.saturate(u, lo, hi) == float(sb.saturate_function()(u, lo, hi, b1, b2, tmin, tmax)) or not finite
    assert {(True, False), (True, True)} <= kinds and n_lv >= 100


def _tabled_profile(robot, jp, K=60):
    base = _profile(K)
    return ToppProfile(s=base.s, b=16.0 * base.b, a=16.0 * base.a, T=float("nan"), solve_time_s=0.0,
                       status="test", robot=robot, joint_path=jp)


def test_horizon_data_is_the_profile_tables(robot):
    """The OPVC prediction's data (34) from the per-cell tables (what the compiled step reads)
    against the profile's own queries Γ1 s̈_r + Γ2 ṡ_r², Ĝ + B̂ Δv, at random s, the table nodes
    and their neighbours, under the contract (s̈_r jumps at a profile node: there a point's
    interval is a matter of rounding, so a is compared off the nodes); NaN s gives NaN."""
    jp = _joint_path()
    prof = _tabled_profile(robot, jp)
    ht = prof.horizon_tables()
    assert not (prof.tables.Gamma1.flags.writeable or ht.P.flags.writeable or ht.B.flags.writeable)
    rng = np.random.default_rng(5)
    ts = prof.tables.s
    s_all = np.concatenate([rng.uniform(0.0, 1.0, 300), ts, np.nextafter(ts, -1.0)[1:],
                            np.nextafter(ts, 2.0)[:-1], [1.0]])
    ks = np.arange(5) * (0.04 / 4)
    for s in s_all:
        sk = np.minimum(s + ks, 1.0)
        dv = rng.normal(0.0, 20.0, 7)
        off = np.abs(sk[:, None] - prof.s[None, :]).min(axis=1) > 1e-9
        a, c = prof.horizon_data(sk, dv)
        assert contract.close_lists([a[off], c], [prof.scalable_torque(sk)[off], prof.gravity(sk)
                                                  + prof.mass_matrix(sk) @ dv]), s
        a0, c0 = prof.horizon_data(sk)
        assert contract.close_lists([a0[off], c0], [prof.scalable_torque(sk)[off], prof.gravity(sk)]), s
    with np.errstate(invalid="ignore"):  # (the cast of NaN to a cell index)
        a, c = prof.horizon_data(np.array([0.2, np.nan]))
    assert np.isfinite(a[0]).all() and not np.isfinite(a[1]).all()


def test_a_profile_without_tables_says_so():
    """A profile made without robot and joint_path has no dynamics tables: their queries raise
    the one-line InputShapeError, the speed queries work."""
    from opvc_codegen.errors import InputShapeError

    prof = _profile()
    assert prof.tables is None and prof.s_dot_sq(np.array([0.5])).shape == (1,)
    for query in (prof.gravity, prof.gamma1, prof.horizon_data):
        with pytest.raises(InputShapeError, match="no dynamics tables"):
            query(np.array([0.5]))


def test_braking_look_ahead_agrees_with_the_formulation(robot):
    """opvc_robust's braking look-ahead (robust.py: the corrected rows on the grid, X_j, the
    backward recursion, x_b, B_0) against the CasADi function of the generated step
    (opvc_codegen.step.robust_braking_function), at random θ, r̂, m and s, with limits at 35 % so
    that the rows cap the grid on part of it, under the contract."""
    from opvc_codegen import step as sc

    jp = _joint_path()
    prof = _tabled_profile(robot, jp)
    rng = np.random.default_rng(7)
    tau_max = 0.35 * robot.limits.tau_max
    gen = ref.make_generator("opvc_robust", robot, jp, prof, tau_min=-tau_max, tau_max=tau_max)
    p = gen.params
    brk = sc.robust_braking_function(p.brake_N)
    kinds = {"capped": 0, "free": 0, "finite_xb": 0}
    for s in np.concatenate([rng.uniform(0.0, 1.0, 150), [0.0, 0.75, 0.99, 1.0]]):
        gen.theta = rng.uniform(-0.3, 0.5, 7)
        gen.r_hat = rng.normal(0.0, 1.0, 7)
        gen.margin = rng.uniform(0.0, 2.0, 7)
        x_b = gen.braking_bound(float(s))
        sk = np.minimum(s + gen.brake_offsets, 1.0)
        grid = (sk, prof.s_dot_sq(sk), prof.scalable_torque(sk).ravel(), prof.gravity(sk).ravel(),
                prof.gamma1(sk).ravel(), prof.gamma2(sk).ravel())
        cx_b, cB0, cX = brk(*grid, gen.theta, gen.r_hat, gen.margin, gen.tau_min, gen.tau_max,
                            p.margin_headroom, p.brake_kappa)
        assert contract.close_lists([x_b, gen.B0], [float(cx_b), float(cB0)]), s
        assert contract.close_lists([gen.X_grid], [np.asarray(cX).ravel()]), s
        kinds["capped" if (gen.X_grid < 1.0).any() else "free"] += 1
        kinds["finite_xb"] += math.isfinite(x_b)
    assert min(kinds.values()) >= 10, kinds


def test_theta_is_one_formula(robot):
    """θ of the estimator (OPVCRobust.estimate) is theta_estimate of its sums, which the compiled
    engine reads its kernel's state through."""
    gen = ref.make_generator("opvc_robust", robot, _joint_path(), _profile(), critical_regions=[])
    rng = np.random.default_rng(2)
    S_dt, S_tt = rng.normal(0, 1, 7), rng.uniform(0, 2, 7)
    th = ref.theta_estimate(S_dt, S_tt, gen.step_params)
    p = gen.params
    want = np.clip(S_dt / (S_tt + (1 - gen.lam) * gen.reg2), p.theta_min, p.theta_max)
    assert contract.close_lists([th], [want])


def test_step_params_are_validated_once_and_shared(robot):
    """StepParams: validated when made, frozen, shared by the generator (the compiled step is
    built from the same object, tests/test_step.py)."""
    sp = ref.step_params("opvc", {"N": 10}, tau_min=-robot.limits.tau_max, tau_max=robot.limits.tau_max)
    assert sp.N == 10 and sp.horizon_offsets.size == 10 and not sp.horizon_offsets.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        sp.N = 5  # type: ignore[misc]
    gen = ref.make_generator("opvc", robot, _joint_path(), _profile(), sp, critical_regions=[])
    assert gen.step_params is sp and gen.params is sp.params
    with pytest.raises(ParameterError, match="step parameters of 'opvc'"):
        ref.make_generator("pvc", robot, _joint_path(), _profile(), sp)
    with pytest.raises(ParameterError, match="dt"):
        ref.step_params("pvc", None, tau_min=-robot.limits.tau_max, tau_max=robot.limits.tau_max, dt=0.0)


def test_scalar_paths_of_the_loop(robot):
    """JointPath.eval(float) against the array form; HoldLastValid's finiteness test."""
    from opvc_runtime.simulation.sensors import HoldLastValid

    jp = _joint_path()
    rng = np.random.default_rng(5)
    for s in rng.uniform(0.0, 1.0, 200):
        got, want = jp.eval(float(s)), jp.eval(np.float64(s))  # the dispatch, not the array form
        assert contract.close_lists(got, want)

    guard = HoldLastValid(np.zeros(7))
    for bad in (np.nan, np.inf, -np.inf, None):
        for big in (1e308, -0.0, 5e-324):
            q = np.full(7, big)
            dq = np.ones(7)
            if bad is not None:
                dq[int(rng.integers(7))] = bad
            n0 = guard.sensor_faults
            guard(q, dq)
            assert guard.fault == (bad is not None) == (guard.sensor_faults == n0 + 1)
    both = np.ones(7)
    both[2], both[5] = np.inf, -np.inf
    with np.errstate(invalid="ignore"):
        guard(np.ones(7), both)
    assert guard.fault
