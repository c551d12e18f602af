"""Convex TOPP (23)-(27): constraints, boundary conditions, timing law, parametric NLP, toppra."""

import casadi as ca
import numpy as np
import pytest
import toppra.constraint

from opvc_codegen import topp, topp_feasibility, topp_grid, topp_nlp, topp_solvers
from opvc_codegen.errors import ScenarioError, ToppInfeasibleError
from opvc_codegen.model import load_panda
from opvc_codegen.status import ToppStatus
from opvc_codegen.toppra_ref import toppra_T
from synthetic import Q1, TIGHT, synthetic_path, with_limits
import contract


@pytest.fixture(scope="module")
def setup(synthetic_topp):
    return synthetic_topp  # robot (TIGHT), synthetic path, solve_topp(K=1000): conftest.py


def check_profile(prof, robot, jp, tol=1e-6):
    v = prof.constraint_violation(robot, jp)
    assert v["torque"] <= tol and v["acceleration"] <= tol and v["velocity"] <= tol, v
    assert prof.b[0] == 0.0 and prof.b[-1] == 0.0
    assert np.all(prof.b[1:-1] > 0)
    # b_{k+1} - b_k = 2 a_k Δs
    np.testing.assert_allclose(np.diff(prof.b), 2 * prof.a * np.diff(prof.s), atol=contract.FORMULA_TOL)
    # T consistent with t(s): t(1) = T, t increasing, and T = ∫ ds/ṡ (fine quadrature)
    assert prof.t(prof.s[-1]) == pytest.approx(prof.T, rel=contract.SOLUTION_RTOL)
    tn = prof.t(prof.s)
    assert tn[0] == 0.0 and np.all(np.diff(tn) > 0)
    sm = np.linspace(prof.s[0], prof.s[-1], 200001)[1:-1]
    quad = np.trapezoid(1.0 / prof.s_dot(sm[1:-1]), sm[1:-1])
    assert quad == pytest.approx(prof.T, rel=2e-2)  # endpoint singularities left out
    # inverse timing law
    tt = np.linspace(0, prof.T, 57)
    np.testing.assert_allclose(prof.t(prof.s_of_t(tt)), tt, atol=contract.FORMULA_TOL)


def test_synthetic_profile_feasible_and_consistent(setup):
    robot, jp, prof = setup
    assert prof.status == ToppStatus.OPTIMAL  # the default backend's residual check (IPOPT: its own word)
    check_profile(prof, robot, jp)
    # torque actually binds somewhere (otherwise the torque rows are not exercised)
    _, tau = prof.torque_on()
    ratio = np.max(np.maximum(tau / robot.limits.tau_max, tau / robot.limits.tau_min), axis=1)
    assert ratio.max() > 1 - 1e-6


def test_matches_toppra(setup):
    robot, jp, prof = setup
    T_col, _ = toppra_T(robot, jp, 1000)
    T_int, _ = toppra_T(robot, jp, 1000, toppra.constraint.DiscretizationType.Interpolation)
    T_fine, _ = toppra_T(robot, jp, 4000)
    # toppra imposes the constraints at the grid points (first order in Δs, the two schemes err
    # on opposite sides); ours at the midpoints with the interval mean of b (second order). At
    # equal K = 1000 they differ by ~0.15 %, refined toppra (K = 4000) agrees within 0.1 %.
    assert prof.T == pytest.approx(T_fine, rel=1e-3)
    assert prof.T == pytest.approx(T_col, rel=2.5e-3)
    assert prof.T == pytest.approx(T_int, rel=2.5e-3)
    assert abs(prof.T - T_fine) < abs(prof.T - T_col)


def test_deterministic(setup):
    robot, jp, prof = setup
    again = topp.solve_topp(robot, jp, K=1000)
    np.testing.assert_array_equal(again.b, prof.b)
    assert again.T == prof.T


def test_single_thread_blas_gives_the_same_solution(setup):
    """topp_solvers.single_thread_casadi_blas: once the IPOPT plugin is loaded, CasADi's OpenBLAS runs on
    one thread; a solve on two threads gives the same numbers bit for bit (speed only)."""
    import ctypes

    robot, jp, _ = setup
    solver = topp_solvers.toppsolver(200, "ipopt")  # the plugin loaded, its BLAS set to one thread
    assert topp_solvers.single_thread_casadi_blas()
    with open("/proc/self/maps") as fh:  # every copy of CasADi's OpenBLAS loaded in this process
        paths = {ln.split(None, 5)[5].strip() for ln in fh
                 if "libcasadi-tp-openblas" in ln and len(ln.split(None, 5)) == 6}
    libs = [ctypes.CDLL(p) for p in sorted(paths)]
    assert libs
    assert [lib.openblas_get_num_threads() for lib in libs] == [1] * len(libs)
    one = topp.solve_topp(robot, jp, K=200, backend=solver)
    for lib in libs:
        lib.openblas_set_num_threads(2)
    try:
        two = topp.solve_topp(robot, jp, K=200, backend=solver)
    finally:
        for lib in libs:
            lib.openblas_set_num_threads(1)
    np.testing.assert_array_equal(two.b, one.b)
    assert two.T == one.T and two.iterations == one.iterations


def test_queries_tables(setup):
    robot, jp, prof = setup
    s = np.linspace(0, 1, 333)
    _, tau = prof.torque_on(robot, jp, s)
    np.testing.assert_allclose(prof.scalable_torque(s) + prof.gravity(s), tau, atol=1e-4)
    np.testing.assert_allclose(prof.tau(s), tau, atol=1e-4)
    q = jp.eval(0.4137)[0]
    np.testing.assert_allclose(prof.mass_matrix(0.4137), robot.mass_matrix(q), atol=1e-5)
    np.testing.assert_allclose(prof.gravity(0.4137), robot.gravity(q), atol=1e-5)
    assert prof.scalable_torque(np.zeros((2, 3))).shape == (2, 3, 7)
    assert prof.mass_matrix(np.zeros(5)).shape == (5, 7, 7)
    assert prof.s_dot(0.5).shape == () and prof.scalable_torque(0.5).shape == (7,)
    sc, G, B = prof.qp_data(s[:5])
    np.testing.assert_array_equal(sc, prof.scalable_torque(s[:5]))
    np.testing.assert_array_equal(G, prof.gravity(s[:5]))
    np.testing.assert_array_equal(B, prof.mass_matrix(s[:5]))
    sd, sdd = prof.state(s)
    np.testing.assert_array_equal(sd, prof.s_dot(s))
    np.testing.assert_array_equal(sdd, prof.s_ddot(s))
    # out-of-range s is clamped to the path ends
    np.testing.assert_array_equal(prof.tau(np.array([-0.5, 1.5])), prof.tau(np.array([0.0, 1.0])))
    # the scalar fast path (a Python float) gives floats equal to the array queries
    sd_f, sdd_f = prof.state(0.4137)
    assert type(sd_f) is float and type(sdd_f) is float
    assert sd_f == pytest.approx(float(prof.s_dot(0.4137)), abs=contract.FORMULA_TOL)
    assert sdd_f == float(prof.s_ddot(0.4137))
    # horizon data of (34): scalable torque and Ĝ + B̂ Δv at N points
    s5 = np.linspace(0.3, 0.34, 5)
    dv = np.linspace(-3.0, 2.0, 7)
    a5, c5 = prof.horizon_data(s5, dv)
    np.testing.assert_allclose(a5, prof.scalable_torque(s5), rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    np.testing.assert_allclose(c5, prof.gravity(s5) + prof.mass_matrix(s5) @ dv, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)


def test_parametric_nlp_serves_other_paths(setup):
    """One symbolic NLP (grid data as parameters) solves any path with the same K."""
    robot, _, _ = setup
    K = 60
    nlp, lay = topp_nlp.topp_nlp(K), topp_nlp.topp_layout(K)
    assert nlp.z.shape == (lay.nz, 1) and nlp.g.shape[0] == lay.ng == lay.ubg.size
    assert ca.depends_on(nlp.g, nlp.p) and ca.depends_on(nlp.f, nlp.p)
    solver = ca.nlpsol("t", "ipopt", nlp.as_dict(), dict(topp_solvers.IPOPT_OPTIONS))
    for q1 in (Q1, Q1 - 0.2):
        jp = synthetic_path(q1=q1)
        grid = topp_grid.make_grid(robot, jp, K)
        sol = solver(x0=lay.pack(topp_feasibility.initial_guess(grid)), p=topp_nlp.pack_parameters(grid),
                     lbx=lay.lbx, ubx=lay.ubx, lbg=lay.lbg, ubg=lay.ubg)
        ref = topp.solve_topp(robot, jp, K=K, backend="ipopt")  # the same NLP through solve_topp
        np.testing.assert_allclose(lay.unpack(sol["x"]), ref.b, atol=1e-7)
        assert float(sol["f"]) == pytest.approx(ref.T, rel=contract.SOLUTION_RTOL)


def test_with_model_tables(setup):
    robot, jp, prof = setup
    heavy = with_limits(load_panda(mass_scale=1.1), TIGHT)
    ph = prof.with_model(heavy)
    s = np.linspace(0, 1, 101)
    _, tau = prof.torque_on(heavy, jp, s)
    np.testing.assert_allclose(ph.tau(s), tau, atol=1e-4)
    np.testing.assert_allclose(ph.tau(s), 1.1 * prof.tau(s), atol=contract.FORMULA_TOL)
    assert ph.T == prof.T and np.array_equal(ph.b, prof.b)


def test_heavier_model_is_slower(setup):
    robot, jp, prof = setup
    heavy = with_limits(load_panda(mass_scale=1.1), TIGHT)
    p2 = topp.solve_topp(heavy, jp, K=1000)  # physics, not a backend: the default one
    check_profile(p2, heavy, jp)
    assert p2.T > prof.T
    # the nominal profile violates the heavy model's torque limits somewhere
    _, tau = prof.torque_on(heavy, jp)
    assert np.max(tau / heavy.limits.tau_max) > 1.0 or np.max(tau / heavy.limits.tau_min) > 1.0


def test_grid_size_validated():
    robot = load_panda()
    jp = synthetic_path()
    for K in (5, 9, 0, -3, 10.5, "100", True):
        with pytest.raises(ScenarioError, match="K"):
            topp.solve_topp(robot, jp, K=K)
    assert topp.solve_topp(robot, jp, K=10).status == ToppStatus.OPTIMAL


def test_gravity_infeasible_names_joint_and_s():
    robot = with_limits(load_panda(), np.full(7, 5.0))
    jp = synthetic_path()
    with pytest.raises(ToppInfeasibleError, match=r"gravity torque of joint 2 .* at s=\d\.\d{3}"):
        topp.solve_topp(robot, jp, K=100)
    # slightly beyond the limit on a short stretch only: every grid point admits some (s̈, ṡ²)
    # at speed, the solver fails and the error still names the gravity violation
    tight = TIGHT.copy()
    tight[1] = 41.0
    with pytest.raises(ToppInfeasibleError, match="gravity torque of joint 2"):
        topp.solve_topp(with_limits(load_panda(), tight), synthetic_path(q1=Q1 + 0.3), K=200)
    # the named s and joint are really where gravity is out of the limits
    try:
        topp.solve_topp(robot, jp, K=100)
    except ToppInfeasibleError as e:
        msg = str(e)
    s_named = float(msg.split("s=")[1].split(";")[0])
    g = robot.gravity(jp.eval(s_named)[0])
    assert abs(g[1]) > 5.0
    assert "raise the torque limits" in msg


# ------------------------------------------------------------------------------------------
# the paper's cylinder (Sec. IV) through the real IK
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cylinder(cylinder_offline):
    """The built-in cylinder's offline result (conftest.py): load_panda() and load_panda(mass_scale=
    1.1), the IK on 2001 nodes and solve_topp(..., K=1000) of each, as the pipeline makes them."""
    off = cylinder_offline
    assert off.joint_path.q.shape[0] == 2001 and off.scenario.topp_intervals == 1000
    assert off.scenario.mass_scale == 1.1 and off.scenario.torque_limits == "cylindrical"
    return off.robot, off.robot_true, off.joint_path, off.profile, off.profile_true


def test_cylinder_nominal_and_true(cylinder):
    robot, heavy, jp, prof, prof_true = cylinder
    check_profile(prof, robot, jp)
    check_profile(prof_true, heavy, jp)
    assert prof.status == prof_true.status == ToppStatus.OPTIMAL
    assert prof.solve_time_s > 0
    assert prof_true.T > prof.T
    # the nominal profile is not feasible on the heavier model
    _, tau = prof.torque_on(heavy, jp)
    assert np.max(np.abs(tau) / heavy.limits.tau_max) > 1.0
    print(f"cylinder T nominal {prof.T:.4f} s ({prof.solve_time_s * 1e3:.2f} ms), "
          f"x1.1 {prof_true.T:.4f} s ({prof_true.solve_time_s * 1e3:.2f} ms)")


@pytest.mark.parametrize("which", ["nominal", "true"])
def test_cylinder_matches_toppra(cylinder, cylinder_toppra_1000, cylinder_toppra_fine, which):
    *_, prof, prof_true = cylinder
    p = prof if which == "nominal" else prof_true
    T_col, t_col = cylinder_toppra_1000(which)  # toppra_T(robot or heavy, jp, 1000), once per session
    T_fine = cylinder_toppra_fine[which]  # toppra_T(robot or heavy, jp, 4000), once per session
    print(f"{which}: ours {p.T:.4f} s in {p.solve_time_s:.2f} s; toppra K=1000 {T_col:.4f} s in "
          f"{t_col:.3f} s, K=4000 {T_fine:.4f} s")
    # toppra's collocation is first order in Δs (0.09 % / 0.11 % above ours at K = 1000 for the
    # nominal / x1.1 model); refined to K = 4000 it is within 0.01 % of ours at K = 1000
    assert p.T == pytest.approx(T_col, rel=2.5e-3)
    assert p.T == pytest.approx(T_fine, rel=1e-3)
    assert abs(p.T - T_fine) < abs(p.T - T_col)
