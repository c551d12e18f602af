"""Closed loop on the paper's cylinder (Sec. IV, Table II) with the real pieces: IK, TOPP, DART plant
with masses ×1.1, computed torque (18) and the generated OPVC solver."""

from __future__ import annotations

import json

import numpy as np
import pytest

from opvc_codegen.errors import ScenarioError, SimulationError
from opvc_codegen.status import END_SPEED_TOL, RunStatus
from opvc_runtime.simulation.simulate import OfflineResult, make_reference, simulate
import contract

pytestmark = pytest.mark.dart

#: Reached s = 1 (stopped there or not: the honest end reports which, see test_honest_end).
REACHED = (RunStatus.FINISHED, RunStatus.OVERRAN_END)


@pytest.fixture(scope="module")
def offline(cylinder_offline) -> OfflineResult:
    return cylinder_offline  # once per session (conftest.py)


@pytest.fixture(scope="module")
def plant(offline):
    from opvc_runtime.simulation.simulate import make_plant

    return make_plant(offline)


@pytest.fixture(scope="module")
def runs(cylinder_run):
    """simulate(offline, method, params, plant=plant) of each, once per session
    (conftest.cylinder_run)."""
    return {"opvc": cylinder_run("opvc"), "pvc": cylinder_run("pvc"),
            "adaptive": cylinder_run("adaptive", {"k_gamma": 5.0})}


def test_metrics_keys_and_json(runs):
    keys = {"label", "method", "params", "status", "rmse_mm", "emax_mm", "T", "dp_nom", "dp_true",
            "gamma_mean", "bound_inversions", "saturated_steps", "wall_time_s",
            "end_speed", "settle_emax_mm", "gamma_f", "sensor_faults", "rmse_pre_end_mm",
            "emax_pre_end_mm", "gamma_mean_pre_end", "rate_limited_steps"}
    for r in runs.values():
        m = r.metrics()
        assert keys <= set(m)
        json.loads(json.dumps(m, allow_nan=False))


def test_opvc_paper_parameters(runs):
    r = runs["opvc"]
    m = r.metrics()
    assert m["status"] in REACHED, m
    assert m["bound_inversions"] == 0, m
    assert m["emax_mm"] <= 1.0, m
    assert m["dp_true"] <= 0.03, m
    assert m["gamma_mean"] >= 0.9, m
    assert np.all(r.gamma > 0) and np.all(r.gamma <= 1.0)
    assert np.all(np.isfinite(r.x_opt[:-1])) and np.all((r.x_opt >= 0) & (r.x_opt <= 1))
    assert set(np.unique(r.qp_status)) <= {0, 1}
    # γ dips only somewhere, not everywhere: most of the path at γ ≈ 1
    assert np.mean(r.gamma > 0.99) > 0.5


def test_opvc_uses_generated_solver(offline):
    from opvc_runtime.backend.qp_solver import OpvcSolver

    gen = make_reference(offline, "opvc")
    from opvc_codegen.qp import ReferenceOpvcSolver

    assert type(gen.solver) is OpvcSolver and not isinstance(gen.solver, ReferenceOpvcSolver)
    assert gen.solver.library_path.exists()  # the compiled shared library of generated C


def test_pvc_inverts_near_critical_points(offline, runs):
    """Literal saturation: bound inversions where the nominal profile is infeasible on the true
    robot, the first around s ≈ 0.33 (Fig. 3a), and a path error >= 10× OPVC's."""
    r = runs["pvc"]
    m = r.metrics()
    assert m["bound_inversions"] > 0
    s_inv = np.array([s for _, s in r.inversions])
    first = s_inv[(s_inv > 0.1) & (s_inv < 0.5)]
    assert first.size and abs(np.median(first) - 0.33) < 0.04, r.inversion_clusters()
    regions = [(a - 0.03, b + 0.03) for a, b in offline.infeasible_regions]
    assert regions
    for a, b, _ in r.inversion_clusters():
        assert any(lo <= a and b <= hi for lo, hi in regions), (r.inversion_clusters(), regions)
    # a second critical region (s ≈ 0.66 on the paper's robot) is handled by the same mechanism:
    # where PVC inverts beyond s = 0.5 it is inside an infeasible region (checked above)
    assert m["emax_mm"] >= 10 * runs["opvc"].metrics()["emax_mm"], (m, runs["opvc"].metrics())


def test_pvc_least_violation(cylinder_run):
    r = cylinder_run("pvc", {"inversion_policy": "least_violation"})
    assert r.bound_inversions > 0 and r.params.inversion_policy == "least_violation"
    # on inverted steps the chosen s̈ differs from the literal saturation (the upper bound)
    inv = np.where(r.inverted[:-1])[0]
    assert np.any(np.abs(r.sdd[inv] - r.hi[inv]) > 1e-9)


def test_adaptive_small_gain(runs):
    m = runs["adaptive"].metrics()
    assert m["status"] in REACHED, m
    assert m["bound_inversions"] == 0, m
    assert m["emax_mm"] <= 1.0, m
    # OPVC's time loss is at most a quarter of the inversion-free adaptive law's
    assert runs["opvc"].metrics()["dp_true"] <= 0.25 * m["dp_true"], (runs["opvc"].metrics(), m)


def test_end_criterion(runs):
    for name in ("opvc", "adaptive"):
        r = runs[name]
        assert r.s[-1] == 1.0 and r.sd[-1] == 0.0
        assert np.all(np.diff(r.s) >= 0)
        assert r.T == pytest.approx(r.t[-1]) and r.t[-2] < r.T <= r.t[-2] + 1e-3 + 1e-12
        assert r.wall_time_s > 0  # measured, not asserted against a clock: see `opvc reproduce`


def test_deterministic(offline, plant, runs):
    a = runs["opvc"].metrics()
    b = simulate(offline, "opvc", plant=plant).metrics()
    a.pop("wall_time_s")
    b.pop("wall_time_s")
    assert a == b


def test_stall_is_did_not_finish(offline, plant):
    # the paper's law (13) with a tiny α stalls (with the terminal stop, whose zone 1 − 1/α < 0
    # is then the whole path, it creeps on towards s = 1 until t_max instead)
    r = simulate(offline, "pvc", {"alpha": 1e-3, "terminal_stop": False}, plant=plant)
    assert r.status == "did_not_finish", r.message
    assert r.T is None and r.metrics()["T"] is None
    assert r.t[-1] < 5.0  # the stall detector ends it long before t_max
    json.dumps(r.metrics(), allow_nan=False)


def test_nominal_plant_opvc_finishes_near_T_nominal(offline):
    r = simulate(offline, "opvc", mass_scale=1.0)
    m = r.metrics()
    assert m["status"] in REACHED
    assert abs(m["dp_nom"]) < 0.03, m
    assert m["emax_mm"] < 1.0


def test_divergence_reported_with_time_and_s(offline, plant):
    class Exploding:
        """Wraps the real plant and fails like a diverged DART state after 200 steps."""

        def __init__(self, inner):
            self.inner = inner
            self.n = 0

        def __getattr__(self, k):
            return getattr(self.inner, k)

        def reset(self, q0, dq0=None):
            self.n = 0
            self.inner.reset(q0, dq0)

        def step(self, tau):
            self.n += 1
            if self.n > 200:
                raise SimulationError("simulation diverged (test)")
            return self.inner.step(tau)

    r = simulate(offline, "pvc", plant=Exploding(plant))
    assert r.status == "diverged"
    assert "t = 0.200 s" in r.message and "s = " in r.message
    assert r.metrics()["T"] is None
    with pytest.raises(SimulationError, match="t = 0.200 s"):
        simulate(offline, "pvc", plant=Exploding(plant), raise_on_divergence=True)


def test_simulate_rejects_bad_parameters(offline):
    for method, params in (("foo", {}), ("opvc", {"N": 1}), ("opvc", {"delta_s": 0}),
                           ("pvc", {"alpha": -1}), ("pvc", {"inversion_policy": "x"})):
        with pytest.raises(ScenarioError):
            simulate(offline, method, params)


def test_opvc_horizon_tables_match_profile(offline):
    """The per-step QP data equal ToppProfile's scalable torque, Ĝ and B̂ Δv (eq. 34)."""
    gen = make_reference(offline, "opvc")
    prof = offline.profile
    rng = np.random.default_rng(0)
    starts = np.concatenate([[0.0, 0.5, 0.97, 1.0], prof.s[::97], rng.uniform(0, 1, 50)])
    for s0 in starts:
        sk = gen.horizon(float(s0))
        assert sk[0] == s0 and sk[-1] == min(s0 + 0.04, 1.0)
        dv = rng.normal(0, 30.0, 7)
        a, c, w = gen.qp_data(float(s0), dv)
        assert np.allclose(a, prof.scalable_torque(sk), rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
        assert np.allclose(c, prof.gravity(sk) + prof.mass_matrix(sk) @ dv, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
        assert np.array_equal(w, np.asarray(offline.weighting(sk, 50.0, 1.5e3)))


def test_creeping_end_finishes(offline, plant):
    """Regression: with a lower w_high, γ still rises in the final braking region and ṡ² approaches
    γ²ṡ_r² from below; without the terminal guard the reference came to rest 1e-5 before s = 1
    and stalled there."""
    r = simulate(offline, "opvc", {"w_high": 500.0}, plant=plant)
    assert r.status in REACHED, r.message
    assert r.s[-1] == 1.0 and r.bound_inversions == 0
    # the braking into s = 1 stays smooth: no acceleration jump in the last samples
    assert np.all(np.abs(np.diff(r.sdd[-50:-1])) < 1.0)


def test_adaptive_paper_gain_is_much_slower(offline, cylinder_run, runs):
    """k_γ = 1900 (Table II) reacts to the start-up lag and scales the whole path down (the
    21 s-long run of reproduce's adaptive_paper_k_gamma row)."""
    r = cylinder_run("adaptive", {"k_gamma": offline.scenario.k_gamma_paper})
    m = r.metrics()
    assert m["status"] in REACHED, r.message
    assert m["bound_inversions"] == 0
    assert m["T"] > 2 * offline.T_true and m["gamma_mean"] < runs["adaptive"].metrics()["gamma_mean"]
    assert np.all(np.diff(r.gamma) <= 1e-15)  # (17) never increases γ


def test_real_divergence_stops_with_time_and_s(offline):
    """A plant a million times lighter than the controller's model blows up within ms: the run
    stops as `diverged`, naming t and s, instead of flooding DART warnings."""
    r = simulate(offline, "pvc", {}, mass_scale=1e-6)
    assert r.status == "diverged"
    assert "t = " in r.message and "s = " in r.message
    assert r.t.size < 100


def test_honest_end(runs, offline, plant, cylinder_run):
    """The reference is never declared finished while moving: end_speed is ṡ at s = 1, status
    ``finished`` only at <= 1e-3 1/s; the 0.5 s hold at f(1) is measured but enters no other metric."""
    for name, r in runs.items():
        m = r.metrics()
        if r.status in REACHED:
            assert m["end_speed"] is not None and m["end_speed"] >= 0.0
            assert (m["status"] == "finished") == (m["end_speed"] <= END_SPEED_TOL), m
            assert m["settle_emax_mm"] is not None and m["settle_emax_mm"] >= 0.0
        else:
            assert m["end_speed"] is None and m["settle_emax_mm"] is None
        assert m["sensor_faults"] == 0
        assert m["gamma_f"] == (1.0 if name == "pvc" else pytest.approx(float(r.gamma[-1])))
        # the settle window is not in the traces: the last sample is at s = 1 at time T
        if r.T is not None:
            assert r.t[-1] == pytest.approx(r.T)
    # on the cylinder the paper's law (13) (terminal_stop = false) cannot follow ṡ_r² -> 0 over the
    # last TOPP interval (α Δs = 0.1): OPVC reaches s = 1 at ṡ ≈ 0.018 1/s and is reported as such
    assert runs["opvc"].status == RunStatus.FINISHED and runs["opvc"].end_speed <= END_SPEED_TOL
    op = cylinder_run("opvc", {"terminal_stop": False})
    assert op.status == RunStatus.OVERRAN_END and 1e-3 < op.end_speed < 0.05, op.message
    assert "still moving" in op.message
    # without the settle window the path metrics are the same (the window is extra plant steps)
    short = simulate(offline, "opvc", {"terminal_stop": False}, plant=plant, settle_time=0.0)
    a, b = op.metrics(), short.metrics()
    for k in ("T", "rmse_mm", "emax_mm", "saturated_steps", "bound_inversions", "end_speed"):
        assert a[k] == b[k], k
    assert b["settle_emax_mm"] <= a["settle_emax_mm"]
