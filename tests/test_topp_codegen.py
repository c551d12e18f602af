"""The TOPP backends (generated C, in-process fatrop and ipopt) of the one formulation, and toppra."""

import dataclasses
import shutil

import numpy as np
import pytest

from opvc_codegen import artifacts, topp, topp_codegen as tc, topp_feasibility, topp_grid, topp_nlp, topp_solvers
from opvc_codegen.defaults import TOPP_BACKEND
from opvc_codegen.errors import CodegenError, InputShapeError, ScenarioError, ToppInfeasibleError
from opvc_codegen.model import Limits, RobotModel
from opvc_runtime.backend import topp_solver as ts
from synthetic import TIGHT
import contract

# one worker: the module's fixtures solve the cylinder TOPP with both solvers
pytestmark = [pytest.mark.codegen, pytest.mark.xdist_group("topp_codegen")]

K = 1000


@pytest.fixture(scope="module")
def cylinder(cylinder_offline):
    """(robot, joint path, grid data) of ts.cylinder_setup(K), from the session's cylinder (its
    pipeline made the same IK call: the built-in path, default IkSettings, 2001 nodes)."""
    sc = cylinder_offline.scenario
    assert (sc.path.builtin, sc.ik_points, sc.motion_weights) == ("cylinder", 2001, None)
    return ts.cylinder_setup(K, cylinder_offline)


@pytest.fixture(scope="module")
def gen():
    return ts.GeneratedToppSolver(K)


@pytest.fixture(scope="module")
def ref():
    return ts.ReferenceToppSolver(K)


@pytest.fixture(scope="module")
def fatrop_profile(cylinder):
    """topp.solve_topp(robot, jp, K, backend="fatrop") on the cylinder: the in-process fatrop
    reference (topp_solvers.ToppSolver(K, "fatrop"), the NLP and nlpsol ReferenceToppSolver(K) solves) on
    this grid. test_solve_topp_backends_agree[fatrop] checks the profile; cyl_solutions compares
    the generated solver with it."""
    robot, jp, _ = cylinder
    return topp.solve_topp(robot, jp, K, backend="fatrop")


@pytest.fixture(scope="module")
def cyl_solutions(cylinder, gen, fatrop_profile):
    """((result, status) of the generated solver, (the fatrop reference's profile, its status))
    on the cylinder grid; the profile has the result's T, b and status ("optimal": solve_topp
    raises otherwise)."""
    _, _, grid = cylinder
    return gen.solve(grid), (fatrop_profile, fatrop_profile.status)


def test_generated_matches_reference_on_cylinder(cylinder, cyl_solutions):
    _, _, grid = cylinder
    (rg, sg), (rr, sr) = cyl_solutions
    assert sg == sr == "optimal"
    assert rg.T == pytest.approx(rr.T, rel=1e-6)
    np.testing.assert_allclose(rg.b, rr.b, rtol=1e-6, atol=contract.FORMULA_TOL)
    assert rg.b.shape == (K + 1,) and rg.a.shape == (K,)
    assert rg.b[0] == rg.b[-1] == 0.0 and np.all(rg.b[1:-1] > 0)
    np.testing.assert_allclose(np.diff(rg.b), 2 * rg.a * grid.ds, atol=contract.FORMULA_TOL)
    assert rg.max_violation <= topp_grid.VIOLATION_TOL
    assert rg.solve_time_s > 0 and np.isfinite(rg.T)
    # time-optimal: some limit binds (the profile is on the boundary of the feasible set)
    assert max(_load(grid, rg.b).values()) > 1 - 1e-5


def _load(grid, b):
    """Largest |constraint|/limit per kind (1 = on a limit)."""
    a = np.diff(b) / (2 * grid.ds)
    bm = 0.5 * (b[:-1] + b[1:])
    tau = grid.Gamma1 * a[:, None] + grid.Gamma2 * bm[:, None] + grid.G
    qdd = grid.dq * a[:, None] + grid.ddq * bm[:, None]
    return {"torque": float(np.max(np.maximum(tau / grid.tau_max, tau / grid.tau_min))),
            "acceleration": float(np.max(np.maximum(qdd / grid.ddq_max, qdd / grid.ddq_min))),
            "velocity": float(np.max(b[1:-1] / grid.b_max_nodes[1:-1]))}


def test_same_optimum_as_the_pipeline(cylinder, cyl_solutions, cylinder_offline):
    """The generated solver's optimum is the pipeline's. That solve is the session cylinder's own:
    the pipeline's solve_topp(robot, jp, K=1000) ran the default backend (defaults.TOPP_BACKEND,
    the tridiagonal interior point) on this very grid and passed the residual check (solve_topp
    raises otherwise): it is not solved again here (IPOPT's: test_solve_topp_backends_agree)."""
    _, _, grid = cylinder
    (rg, _), _ = cyl_solutions
    prof = cylinder_offline.profile  # topp.solve_topp(robot, jp, K=1000): the pipeline's own solve
    assert cylinder_offline.scenario.topp_intervals == K
    assert rg.T == pytest.approx(prof.T, rel=1e-6)
    np.testing.assert_allclose(rg.b, prof.b, rtol=1e-4, atol=1e-6)
    for f in dataclasses.fields(grid):  # the pipeline solved this grid, bit for bit
        assert np.array_equal(getattr(prof.grid, f.name), getattr(grid, f.name)), f.name
    assert prof.status == "optimal" and prof.max_violation <= topp_grid.VIOLATION_TOL


def test_within_0p1_percent_of_toppra(cyl_solutions, cylinder_toppra_1000):
    """Both backends within 0.1 % of toppra at the same K (ts.toppra_solve(robot, jp, K) on the
    session's cylinder: its nominal robot and joint path, the session's one solve of it)."""
    (rg, _), (rr, _) = cyl_solutions
    T_toppra, _ = cylinder_toppra_1000("nominal")
    assert rg.T == pytest.approx(T_toppra, rel=1e-3)
    assert rr.T == pytest.approx(T_toppra, rel=1e-3)


def test_one_generated_solver_serves_other_paths_and_limits(gen, ref, synthetic_topp):
    """The grid data and limits are parameters: same library, another path and torque set (the
    session's synthetic_topp: the Panda with TIGHT torque limits, its default-backend solve at K=1000)."""
    robot, jp, prof = synthetic_topp
    assert np.array_equal(robot.limits.tau_max, TIGHT)
    grid = topp_grid.make_grid(robot, jp, K)
    (rg, sg), (rr, sr) = gen.solve(grid), ref.solve(grid)
    assert sg == sr == "optimal"
    assert rg.T == pytest.approx(rr.T, rel=1e-6)
    assert rg.T == pytest.approx(prof.T, rel=1e-6)
    assert _load(grid, rg.b)["torque"] > 1 - 1e-5  # the torque rows (26) bind here


def test_infeasible_torque_limits_name_joint_and_s(cylinder, gen, ref):
    _, _, grid = cylinder
    tiny = dataclasses.replace(grid, tau_max=0.05 * grid.tau_max, tau_min=0.05 * grid.tau_min)
    for solver in (gen, ref):
        res, status = solver.solve(tiny)
        assert status == "infeasible"
        w = res.worst
        assert w["kind"] == "torque" and 1 <= w["joint"] <= 7
        assert grid.s[0] <= w["s"] <= grid.s[-1] and w["violation"] > 0
        assert f"joint {w['joint']}" in res.message() and "s=" in res.message()
        assert not np.isfinite(res.T)


def test_residual_check_flags_infeasible_solution(cylinder, gen, cyl_solutions):
    """The generated code returns 0 for any outcome: the status comes from the residual."""
    _, _, grid = cylinder
    (rg, _), _ = cyl_solutions
    lay = topp_nlp.topp_layout(K)
    res, status = gen.finish(grid, lay.pack(1.3 * rg.b))
    assert status == "infeasible"
    assert res.worst["kind"] in ("torque", "acceleration", "velocity")
    assert res.worst["violation"] > 0 and 0 <= res.worst["s"] <= 1
    res, status = gen.finish(grid, np.full(lay.nz, np.nan))
    assert status == "infeasible"


def test_pointwise_feasible_but_too_small_limits_via_solver(cylinder, gen, ref):
    """Limits just above gravity: pointwise feasible, solvable; status from the residual."""
    _, _, grid = cylinder
    g2 = dataclasses.replace(grid, tau_max=0.92 * grid.tau_max, tau_min=0.92 * grid.tau_min)
    if topp_feasibility.pointwise_infeasibility(g2) is not None:
        pytest.skip("0.92 τ already pointwise infeasible on this path")
    (rg, sg), (rr, sr) = gen.solve(g2), ref.solve(g2)
    assert sg == sr
    if sg == "optimal":
        assert rg.T == pytest.approx(rr.T, rel=1e-6)


def test_grid_shape_errors(gen, cylinder):
    _, _, grid = cylinder
    with pytest.raises(InputShapeError, match="K=1000"):
        gen.solve(dataclasses.replace(grid, s=np.linspace(0, 1, 501), Gamma1=grid.Gamma1[:500],
                                      Gamma2=grid.Gamma2[:500], G=grid.G[:500], dq=grid.dq[:500],
                                      ddq=grid.ddq[:500], b_max_nodes=grid.b_max_nodes[:501]))
    with pytest.raises(InputShapeError, match="Gamma2"):
        gen.solve(dataclasses.replace(grid, Gamma2=grid.Gamma2[:, :6]))
    with pytest.raises(InputShapeError, match="missing field"):
        gen.solve({"s": grid.s})
    bad = grid.G.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InputShapeError, match="non-finite"):
        gen.solve(dataclasses.replace(grid, G=bad))


def test_missing_and_stale_generated_sources(tmp_path):
    name = topp_nlp.artifact_name(K)
    with pytest.raises(CodegenError, match="missing.*opvc codegen"):
        ts.GeneratedToppSolver(K, source_dir=tmp_path)
    src = ts.generated_dir()
    for fn in (f"{name}.c", f"{name}.h", "manifest.json"):
        shutil.copy(src / fn, tmp_path / fn)
    c = (tmp_path / f"{name}.c").read_text()
    h = tc.topp_formulation_hash(K)
    (tmp_path / f"{name}.c").write_text(c.replace(h, "0" * 64, 1))
    with pytest.raises(CodegenError, match="stale.*opvc codegen"):
        ts.GeneratedToppSolver(K, source_dir=tmp_path)


def test_generated_files_up_to_date_and_deterministic():
    files = tc.generate_topp_artifact(K)
    assert files == tc.generate_topp_artifact(K)
    d = ts.generated_dir()
    for fn, text in files.items():
        assert (d / fn).read_text() == text, f"{fn} is stale: run `opvc codegen`"
        assert "/work/" not in text and "/tmp/" not in text and "/root/" not in text
    h = files[f"{topp_nlp.artifact_name(K)}.h"]
    assert tc.topp_formulation_hash(K) in h and "_solve(" in h


def test_solve_profile_returns_topp_profile(cylinder, gen, cyl_solutions):
    robot, jp, _ = cylinder
    (rg, _), _ = cyl_solutions
    prof = ts.solve_profile(robot, jp, K, solver=gen)
    assert isinstance(prof, topp.ToppProfile)
    assert prof.T == pytest.approx(rg.T, rel=contract.FORMULA_TOL) and prof.status == "optimal"
    assert prof.t(prof.s[-1]) == pytest.approx(prof.T, rel=contract.SOLUTION_RTOL)
    weak = RobotModel(model=robot.model.copy(), limits=Limits(tau_max=0.05 * robot.limits.tau_max))
    with pytest.raises(ToppInfeasibleError, match="joint"):
        ts.solve_profile(weak, jp, K, solver=gen)


def test_header_matches_library(gen, tmp_path):
    """A C program that includes the generated header links against the built library."""
    import subprocess

    name = topp_nlp.artifact_name(K)
    cflags, ldflags = artifacts.describe(name).flags()
    prog = tmp_path / "main.c"
    prog.write_text(f"""#include <stdio.h>
#include <string.h>
#include "{name}.h"
int main(void) {{
  long long k, n, nz, np_, ng;
  {name}_sizes(&k, &n, &nz, &np_, &ng);
  if (k != {name.upper()}_K || nz != {name.upper()}_NZ || np_ != {name.upper()}_NP) return 1;
  if (strcmp({name}_formulation_hash(), {name.upper()}_HASH) != 0) return 2;
  printf("%lld %lld %lld\\n", k, nz, ng);
  return 0;
}}
""")
    lib = gen.library_path
    exe = tmp_path / "main"
    cmd = ["cc", "-std=c99", f"-I{ts.generated_dir()}", *cflags, str(prog), "-o", str(exe),
           f"-L{lib.parent}", f"-l:{lib.name}", f"-Wl,-rpath,{lib.parent}", *ldflags]
    subprocess.run(cmd, check=True, capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    lay = topp_nlp.topp_layout(K)
    assert out == [str(K), str(lay.nz), str(lay.ng)]


def test_missing_compiler_says_how_to_install(monkeypatch, tmp_path):
    monkeypatch.setenv("OPVC_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(CodegenError, match="no C compiler.*install"):
        ts.GeneratedToppSolver(K)


@pytest.mark.parametrize("backend", topp_solvers.BACKENDS)
def test_solve_topp_backends_agree(cylinder, cylinder_offline, fatrop_profile, backend):
    """solve_topp(..., backend=...) gives the same ToppProfile type and T from every backend
    (tridiag, the default: the session's cylinder offline made exactly this call; generated: the
    cylinder's offline case with that backend made it, solve_topp(robot, jp, K, backend=
    "generated", grid=make_grid(robot, jp, K)), the case `opvc topp cylinder --solver generated`
    reads in tests/test_cli_topp.py: pipeline.cached_offline, once per session; fatrop: the
    module's fatrop_profile; ipopt: solved here on the pipeline's grid). T agrees with the
    default's to 1e-6, the solvers' tolerance on this problem (fatrop and tridiag 3.4e-9 apart,
    docs/performance.md; IPOPT stops earliest, its T the highest: tests/test_topp_fast.py)."""
    from opvc_codegen.pipeline import cached_offline

    robot, jp, grid = cylinder
    if backend == TOPP_BACKEND:
        prof = cylinder_offline.profile
    elif backend == "ipopt":
        prof = topp.solve_topp(robot, jp, K, backend="ipopt", grid=grid)
    elif backend == "generated":
        off = cached_offline(cylinder_offline.scenario, "generated")
        assert np.array_equal(off.joint_path.q, jp.q) and np.array_equal(off.robot.limits.tau_max,
                                                                          robot.limits.tau_max)
        prof = off.profile
    else:
        assert backend == "fatrop"
        prof = fatrop_profile  # solve_topp(robot, jp, K, backend="fatrop")
    assert isinstance(prof, topp.ToppProfile)
    assert prof.T == pytest.approx(5.5764, abs=1e-4)  # the cylinder's nominal T (README, Table II)
    assert prof.T == pytest.approx(cylinder_offline.profile.T, rel=1e-6)
    assert prof.max_violation <= topp_grid.VIOLATION_TOL
    assert prof.status == ("Solve_Succeeded" if backend == "ipopt" else "optimal")


def test_unknown_backend_is_one_line_error(cylinder):
    robot, jp, _ = cylinder
    with pytest.raises(ScenarioError, match="backend must be one of ipopt, fatrop, generated"):
        topp.solve_topp(robot, jp, K, backend="cplex")
