"""The tridiagonal TOPP backend (opvc_codegen.topp_fast, generated C) against the in-process
reference solvers of the same formulation (IPOPT / fatrop), an independent LP (HiGHS) for
feasibility from a start state, and toppra."""

import casadi as ca
import numpy as np
import pytest

import contract

from opvc_codegen import topp, topp_fast as tf, topp_grid, topp_solvers
from opvc_codegen.errors import InputShapeError, OpvcError, ScenarioError
from opvc_codegen.model import load_panda
from synthetic import TIGHT, with_limits

pytestmark = [pytest.mark.codegen, pytest.mark.xdist_group("topp_fast")]

BUILTINS = ("cylinder", "cylinder_experiment", "zigzag", "zigzag_experiment", "ur5_circle",
            "xarm7_circle")
N_RANDOM = 100


# ------------------------------------------------------------------------------ references

def rows_of(grid, model, i0):
    """Dense constraint data of the sub-problem from node i0: per interval k ≥ i0 the torque
    values τ = m a + c b̄ + g and q̈ = f' a + f'' b̄ as functions of b (numpy, for the LP)."""
    m, c, g = model
    K, n = grid.K, grid.n
    rows, lo, hi = [], [], []
    for k in range(i0, K):
        h = grid.ds[k]
        for (p, q, r, lim_lo, lim_hi) in ((m[k], c[k], g[k], grid.tau_min, grid.tau_max),
                                          (grid.dq[k], grid.ddq[k], np.zeros(n), grid.ddq_min,
                                           grid.ddq_max)):
            for j in range(n):
                row = np.zeros(K + 1)
                row[k] += -p[j] / (2 * h) + q[j] / 2
                row[k + 1] += p[j] / (2 * h) + q[j] / 2
                rows.append(row)
                lo.append(lim_lo[j] - r[j])
                hi.append(lim_hi[j] - r[j])
    return np.array(rows), np.array(lo), np.array(hi)


def lp_feasible(grid, model, i0, b0) -> bool:
    """Is there a b with b_{i0} = b0, b_K = 0, 0 <= b <= bmax and every row (HiGHS)?"""
    from scipy.optimize import linprog

    if b0 > grid.b_max_nodes[i0]:  # the start itself above the joint-velocity box
        return False
    A, lo, hi = rows_of(grid, model, i0)
    K = grid.K
    bounds = [(0.0, 0.0)] * (K + 1)
    for k in range(i0 + 1, K):
        bounds[k] = (0.0, grid.b_max_nodes[k])
    bounds[i0] = (b0, b0)
    res = linprog(np.zeros(K + 1), A_ub=np.vstack([A, -A]), b_ub=np.concatenate([hi, -lo]),
                  bounds=bounds, method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


def ipopt_reference(grid, model, i0, b0) -> tuple[float, np.ndarray]:
    """The same discretised TOPP from (s_{i0}, b0) by IPOPT in-process (dense CasADi NLP)."""
    A, lo, hi = rows_of(grid, model, i0)
    K = grid.K
    nv = K - 1 - i0
    x = ca.SX.sym("x", nv)
    b = ca.vertcat(b0, x, 0)
    ds = grid.ds[i0:]
    sq = ca.sqrt(b)
    f = ca.sum1(2 * ca.DM(ds) / (sq[:-1] + sq[1:]))
    from scipy.sparse import csc_matrix

    Asub = ca.DM(csc_matrix(A[:, i0:]))  # two nonzeros per row: a dense DM costs most of the set-up
    g = ca.mtimes(Asub, b)
    start = tf.TridiagToppSolver(K, grid.n)  # an interior start: half of the tridiag optimum
    start.set_grid(grid, model)
    x0 = 0.5 * start.solve_from(i0, np.sqrt(b0)).b[i0 + 1:K]
    solver = ca.nlpsol("ref", "ipopt", {"x": x, "f": f, "g": g},
                       {**topp_solvers.IPOPT_OPTIONS, "ipopt.max_iter": 1000,  # solve_topp's IPOPT settings,
                        "ipopt.tol": topp_solvers.IPOPT_OPTIONS["ipopt.tol"] / 100})  # 100x tighter
    sol = solver(x0=x0, lbx=np.zeros(nv), ubx=grid.b_max_nodes[i0 + 1:K], lbg=lo, ubg=hi)
    assert solver.stats()["success"], solver.stats()["return_status"]
    bb = np.concatenate([[b0], np.asarray(sol["x"]).ravel(), [0.0]])
    return float(sol["f"]), bb


# ------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def panda_tight():
    return with_limits(load_panda("cylindrical"), TIGHT)


def random_cartesian_path(robot, rng, tries: int = 8):
    """The joint path of a random smooth tip curve: an arc of a circle (centre in a box in front
    of the robot, radius 5-15 cm, 1-3 rad of it, a random start angle) with a drift and a
    ripple in z, tool down; a draw the IK cannot follow (out of reach, a joint limit) is drawn
    again."""
    from opvc_codegen import ik, path
    from opvc_codegen.errors import OpvcError

    for _ in range(tries):
        cx, cy, cz = rng.uniform([0.35, -0.15, 0.25], [0.55, 0.15, 0.45])
        r, a0, da = rng.uniform(0.05, 0.15), rng.uniform(0.0, 2 * np.pi), rng.uniform(1.0, 3.0)
        dz, ripple = rng.uniform(-0.1, 0.1), rng.uniform(0.0, 0.02)
        curve = path.parametric(f"{cx} + {r}*cos({a0} + {da}*s)", f"{cy} + {r}*sin({a0} + {da}*s)",
                                f"{cz} + {dz}*s + {ripple}*sin(6.283185307179586*s)", name="random")
        try:
            return ik.solve_ik(robot, curve, n_points=101)
        except OpvcError:
            continue
    raise AssertionError(f"no reachable random curve in {tries} draws")


@pytest.fixture(scope="module")
def random_cases(panda_tight):
    """N_RANDOM seeded cases at K ≤ 200 on ten random smooth Cartesian curves in the Panda's
    workspace (:func:`random_cartesian_path`, solved by the project's IK), each with a random
    torque-model correction (1 + θ)⊙(m a + c b̄ + g) + r and a random start (node, speed: a
    fraction of the largest feasible start speed, some above it)."""
    rng = np.random.default_rng(20261222)
    cases = []
    grids = {}
    for i in range(N_RANDOM):
        path_id = i % 10
        if path_id not in grids:
            K = int(rng.choice([20, 50, 120, 200]))
            grids[path_id] = topp_grid.make_grid(panda_tight, random_cartesian_path(panda_tight, rng), K)
        grid = grids[path_id]
        theta = rng.uniform(-0.1, 0.1, 7)
        r = rng.uniform(-0.5, 0.5, 7)
        model = tf.corrected_model(grid, theta, r)
        i0 = 0 if i % 4 == 0 else int(rng.integers(0, grid.K - 1))
        frac = float(rng.choice([0.0, rng.uniform(0.1, 0.95), rng.uniform(1.05, 1.6)]))
        cases.append((grid, model, i0, frac))
    return cases


def _solver(K, n=7):
    return tf.TridiagToppSolver(K, n)


def b_max_start(solver, i0):
    """The largest ṡ0² at node ``i0`` from which the path can be braked to rest in time: the bound
    the solver reports (``worst["b_max_start"]``) for a start far above it."""
    res = solver.solve_from(i0, 1e4)
    assert res.status == "infeasible" and res.worst["kind"] == "start"
    return res.worst["b_max_start"]


# ------------------------------------------------------------------------------ tests

def test_stage_function_matches_casadi_derivatives():
    _, stage = tf.stage_functions()
    x, y, ds = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("ds")
    f = 2 * ds / (ca.sqrt(x) + ca.sqrt(y))
    fx, fy = ca.jacobian(f, x), ca.jacobian(f, y)
    ref = ca.Function("r", [x, y, ds], [f, fx, fy, ca.jacobian(fx, x), ca.jacobian(fx, y),
                                        ca.jacobian(fy, y)])
    for (xx, yy, h) in ((1.0, 2.0, 1e-3), (0.01, 30.0, 0.5), (4.0, 4.0, 1.0)):
        got = np.array([float(v) for v in stage(1 / (np.sqrt(xx) + np.sqrt(yy)), 1 / np.sqrt(xx),
                                                1 / np.sqrt(yy), h)])
        want = np.array([float(v) for v in ref(xx, yy, h)])
        np.testing.assert_allclose(got, want, rtol=contract.FORMULA_TOL)  # closed forms vs AD: rounding only
    # y = 0 (b_K): the x terms stay finite
    with np.errstate(divide="ignore"):
        got = [float(v) for v in stage(1 / np.sqrt(2.0), 1 / np.sqrt(2.0), 1 / np.float64(0.0), 0.1)]
    assert np.isfinite([got[0], got[1], got[3]]).all()


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_scenarios_match_reference(name):
    """The nominal and the true-model TOPP of every built-in scenario: T within 1e-6 and b within
    1e-5 of its scale of the in-process fatrop reference on the same grid; the pipeline's profile
    is this solve (tridiag is its default backend: the same T, bit for bit). IPOPT against the
    pipeline: tests/test_topp_codegen.py test_solve_topp_backends_agree, and the random cases."""
    from opvc_runtime.simulation.simulate import build_offline

    off = build_offline(name)
    for prof in (off.profile, off.profile_true):
        grid = prof.grid
        res, status = topp_solvers.toppsolver(grid.K, "tridiag", grid.n).solve(grid)
        ref, ref_status = topp_solvers.toppsolver(grid.K, "fatrop", grid.n).solve(grid)
        assert status == ref_status == "optimal", res.message()
        assert res.T == pytest.approx(ref.T, rel=1e-6)
        assert res.T == prof.T and np.array_equal(res.b, prof.b)  # deterministic
        assert np.max(np.abs(res.b - ref.b)) <= 1e-5 * np.max(ref.b)
        assert res.max_violation <= topp_grid.VIOLATION_TOL


def test_solve_topp_tridiag_backend(cylinder_offline):
    off = cylinder_offline
    prof = topp.solve_topp(off.robot, off.joint_path, 1000, backend="tridiag", grid=off.profile.grid)
    assert prof.status == "optimal" and prof.iterations > 0
    assert prof.T == pytest.approx(off.profile.T, rel=1e-6)


def test_against_toppra(cylinder_offline, cylinder_toppra_1000):
    grid = cylinder_offline.profile.grid
    res, status = topp_solvers.toppsolver(grid.K, "tridiag", grid.n).solve(grid)
    assert status == "optimal"
    T_toppra = cylinder_toppra_1000("nominal")[0]
    assert res.T == pytest.approx(T_toppra, rel=1e-3)


def test_random_cases_match_references(random_cases):
    """≥ 100 seeded cases: feasibility from the start state as the LP decides; optimal cases
    within 1e-6 (T) and 1e-5 of the scale (b) of IPOPT; infeasible ones the braking profile."""
    n_inf = n_opt = 0
    for grid, model, i0, frac in random_cases:
        s = _solver(grid.K)
        s.set_grid(grid, model)
        probe = s.solve_from(i0, 0.0)
        if probe.status != "optimal":  # the corrected model leaves no feasible profile at all
            assert not lp_feasible(grid, model, i0, 0.0)
            n_inf += 1
            continue
        b0 = frac * b_max_start(s, i0)
        res = s.solve_from(i0, np.sqrt(b0))
        feas = lp_feasible(grid, model, i0, b0)
        if not feas:
            assert res.status == "infeasible", (i0, frac)
            assert res.b[i0] == pytest.approx(b0, rel=contract.FORMULA_TOL)
            assert "maximum-braking" in res.worst["message"]
            n_inf += 1
            continue
        assert res.status == "optimal", (i0, frac, res.message())
        T_ref, b_ref = ipopt_reference(grid, model, i0, b0)
        assert res.T == pytest.approx(T_ref, rel=1e-6), (i0, frac)
        assert np.max(np.abs(res.b[i0:] - b_ref)) <= 1e-5 * np.max(b_ref), (i0, frac)
        n_opt += 1
    assert n_opt + n_inf == N_RANDOM and n_inf >= 10 and n_opt >= 50


def test_infeasible_start_gives_braking_profile(cylinder_offline):
    grid = cylinder_offline.profile.grid
    s = _solver(grid.K)
    s.set_grid(grid)
    i0 = 500
    u = b_max_start(s, i0)
    res = s.solve_from(i0, 1.2 * np.sqrt(u))
    assert res.status == "infeasible" and res.status != "optimal"
    assert res.b[i0] == pytest.approx(1.2 * 1.2 * u)
    # the maximum-braking profile: finite, never above the start here, and it does not come to
    # rest at s = 1 within the limits (else the start would have been feasible)
    bb = res.b[i0:]
    assert np.all(np.isfinite(bb)) and np.all(bb >= 0) and np.all(bb <= bb[0] * (1 + 1e-9))
    assert bb[-1] > 0 or s.residual(grid, i0, bb)[0] > 1e-6


def test_warm_resolve_matches_cold(cylinder_offline):
    """The online use: remaining path from s = 0.5 on a slightly changed torque model, warm."""
    grid = cylinder_offline.profile.grid
    s = _solver(grid.K)
    s.set_grid(grid, tf.corrected_model(grid, theta=np.full(7, 0.01)))
    first = s.solve_from(0, 0.0)
    i0 = grid.K // 2
    model = tf.corrected_model(grid, theta=np.full(7, 0.012))
    s.set_grid(grid, model)  # keeps the previous solution for the warm start
    warm = s.solve_from(i0, np.sqrt(first.b[i0]), warm=True)
    cold = _solver(grid.K)
    cold.set_grid(grid, model)
    ref = cold.solve_from(i0, np.sqrt(first.b[i0]))
    assert warm.status == ref.status == "optimal"
    assert warm.T == pytest.approx(ref.T, rel=1e-8)
    assert np.max(np.abs(warm.b[i0:] - ref.b[i0:])) <= 1e-6 * np.max(ref.b)
    np.testing.assert_array_equal(warm.b[:i0], first.b[:i0])  # the travelled part: as before
    # the previous duals start it near the new optimum: fewer iterations than from scratch
    assert warm.iterations < ref.iterations


def test_warm_resolve_random_cases_match_cold(random_cases):
    """Warm after a 1 % change of the torque model equals a fresh cold solve (status; T within
    1e-6, b within 1e-5 of its scale) on the seeded cases, including starts that the change makes
    infeasible (then the braking profile) and starts before the previous one (primal warm start)."""
    n_inf = n_opt = 0
    for grid, model, i0, frac in random_cases[:60]:
        s = _solver(grid.K)
        s.set_grid(grid, model)
        if s.solve_from(i0, 0.0).status != "optimal":
            continue
        b0 = min(frac, 0.999) * b_max_start(s, i0)
        first = s.solve_from(i0, np.sqrt(b0))
        if first.status != "optimal":
            continue
        changed = tuple(x * 1.01 for x in model)
        for j0 in (i0, max(i0 - 3, 0)):
            s.set_grid(grid, model)
            s.solve_from(i0, np.sqrt(b0))
            s.set_grid(grid, changed)
            b0j = first.b[j0] if j0 < i0 else b0 * 1.02  # 2 % faster: near (or past) the edge
            warm = s.solve_from(j0, np.sqrt(b0j), warm=True)
            fresh = _solver(grid.K)
            fresh.set_grid(grid, changed)
            cold = fresh.solve_from(j0, np.sqrt(b0j))
            assert warm.status == cold.status, (i0, j0, frac)
            if cold.status != "optimal":
                assert "maximum-braking" in warm.worst["message"]
                np.testing.assert_allclose(warm.b[j0:], cold.b[j0:], rtol=1e-8, atol=0.0)
                n_inf += 1
                continue
            assert warm.T == pytest.approx(cold.T, rel=1e-6), (i0, j0, frac)
            assert np.max(np.abs(warm.b[j0:] - cold.b[j0:])) <= 1e-5 * np.max(cold.b), (i0, j0)
            n_opt += 1
    assert n_opt >= 30 and n_inf >= 1


def test_cold_solve_does_not_depend_on_history(cylinder_offline):
    grid = cylinder_offline.profile.grid
    s = _solver(grid.K)
    s.set_grid(grid)
    a = s.solve_from(0, 0.0)
    s.solve_from(300, 0.5)
    b = s.solve_from(0, 0.0)
    np.testing.assert_array_equal(a.b, b.b)
    assert a.T == b.T and a.iterations == b.iterations


def test_bad_input_is_one_line(cylinder_offline):
    grid = cylinder_offline.profile.grid
    with pytest.raises(ScenarioError):
        tf.TridiagToppSolver(1)
    s = _solver(grid.K)
    with pytest.raises(ScenarioError, match="set_grid"):
        s.solve_from(0, 0.0)
    s.set_grid(grid)
    for s0 in (-0.1, 1.0, 1.5, float("nan")):
        with pytest.raises(InputShapeError, match="outside"):
            s.start_index(s0)
    m, c, g = tf.corrected_model(grid)
    m = m.copy()
    m[3, 2] = np.nan
    with pytest.raises(InputShapeError, match="non-finite"):
        s.set_grid(grid, (m, c, g))
    with pytest.raises(InputShapeError, match="s_dot0"):
        s.solve_from(0, -1.0)
    for err in (ScenarioError, InputShapeError):
        assert issubclass(err, OpvcError)


def test_cli_topp_solver_tridiag(capsys, cylinder_offline, tmp_path):
    import json

    from opvc_runtime.app.cli import main

    assert main(["topp", "cylinder", "--solver", "tridiag", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["solver"] == "tridiag"
    assert out["T_nominal"] == pytest.approx(cylinder_offline.profile.T, rel=1e-6)
    assert out["T_true"] == pytest.approx(cylinder_offline.profile_true.T, rel=1e-6)
    # any K (the library is not sized by K); a bad name is one line, exit 2
    f = tmp_path / "k200.toml"
    f.write_text('[path]\nbuiltin = "cylinder"\n[grid]\ntopp_intervals = 200\n')
    assert main(["topp", str(f), "--solver", "tridiag", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["grid_points"] == 201
    with pytest.raises(SystemExit) as exc:
        main(["topp", "cylinder", "--solver", "nope"])
    assert exc.value.code == 2


@pytest.mark.parametrize("i0", [1, 333, 900, 999])
def test_replanning_on_the_same_model_keeps_the_remaining_optimum(cylinder_offline, i0):
    """Principle of optimality: from a state on the optimal profile (node i0, ṡ there) the
    remaining path's optimum is the rest of that profile (T to 1e-8, b to 1e-6 of its scale),
    cold and warm."""
    grid = cylinder_offline.profile.grid
    s = _solver(grid.K)
    s.set_grid(grid)
    full = s.solve_from(0, 0.0)
    tail = topp_grid.traversal_time(grid.s[i0:], full.b[i0:])
    for warm in (False, True):
        r = s.solve_from(i0, float(np.sqrt(full.b[i0])), warm=warm)
        assert r.status == "optimal"
        assert r.T == pytest.approx(tail, rel=1e-8)
        assert np.max(np.abs(r.b[i0:] - full.b[i0:])) <= 1e-6 * np.max(full.b)


def test_set_model_from_i0_is_set_grid_on_the_remaining_path(cylinder_offline):
    """set_model(i0, ...) changes the torque rows from i0 on only; a solve from i0 then equals the
    same solve on a grid set whole with that model and those limits (the same rows: T to the
    contract's SOLUTION_RTOL)."""
    from dataclasses import replace

    grid = cylinder_offline.profile.grid
    model = tf.corrected_model(grid, theta=np.full(7, 0.08), r=np.linspace(-0.5, 0.5, 7))
    tmax, tmin = grid.tau_max - 0.3, grid.tau_min + 0.3
    a = _solver(grid.K)
    a.set_grid(grid)
    i0 = 400
    sd0 = 0.9 * np.sqrt(cylinder_offline.profile.b[i0])
    a.set_model(i0, model, tmax, tmin)
    got = a.solve_from(i0, sd0)
    b = _solver(grid.K)
    b.set_grid(replace(grid, tau_max=tmax, tau_min=tmin), model)
    ref = b.solve_from(i0, sd0)
    assert got.status == ref.status == "optimal"
    assert got.T == pytest.approx(ref.T, rel=contract.SOLUTION_RTOL)
    with pytest.raises(InputShapeError):
        a.set_model(grid.K, model, tmax, tmin)


def test_controllable_sets_decide_the_start(cylinder_offline):
    """A start just inside U_i of the last backward pass is feasible, just outside it is not."""
    grid = cylinder_offline.profile.grid
    s = _solver(grid.K)
    s.set_grid(grid)
    i0 = 300
    s.solve_from(i0, 0.0)
    L, U = s.controllable_sets()
    assert np.all(L[i0:] <= U[i0:]) and U[i0] > 0
    j = 600
    assert s.solve_from(j, np.sqrt(U[j] * (1 - 1e-6))).status == "optimal"
    assert s.solve_from(j, np.sqrt(U[j] * (1 + 1e-6))).status == "infeasible"


def test_solve_topp_falls_back_to_ipopt_where_tridiag_stops():
    """The vertical circle's true model (examples/vertical_circle.toml, K = 500): the tridiagonal
    interior point stops at its iteration limit (its Newton pivots break down near the optimum),
    without a verdict; solve_topp's "tridiag" then re-solves with defaults.TOPP_FALLBACK (IPOPT:
    its own status word), whose T is fatrop's to 1e-6 as elsewhere. When the solver is fixed the
    first assertion fails: then this case is no longer the fallback's example."""
    from pathlib import Path

    from opvc_codegen.defaults import TOPP_FALLBACK
    from opvc_runtime.simulation.simulate import build_offline

    off = build_offline(str(Path(__file__).resolve().parents[1] / "examples" / "vertical_circle.toml"))
    grid = off.profile_true.grid
    res, status = topp_solvers.toppsolver(grid.K, "tridiag", grid.n).solve(grid)
    assert status == res.solver_status == "max_iterations"
    assert TOPP_FALLBACK == "ipopt" and off.profile_true.status == "Solve_Succeeded"
    ref, ref_status = topp_solvers.toppsolver(grid.K, "fatrop", grid.n).solve(grid)
    assert ref_status == "optimal" and off.profile_true.T == pytest.approx(ref.T, rel=1e-6)
    assert off.profile.status == "optimal"  # the nominal model: tridiag's own solve
    with pytest.raises(OpvcError, match="ipopt_options"):
        topp.solve_topp(off.robot, off.joint_path, grid.K, ipopt_options={"ipopt.max_iter": 5})
