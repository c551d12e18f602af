"""The tolerance contract: how two different computations of the same quantity are compared.

Every agreement test (C against numpy, one integrator or solver against another, the compiled
engine against the Python engine) takes its tolerance from here; DESIGN.md "Tolerance contract"
explains the rules and records the measurements behind the numbers. tests/test_contract.py
rejects a literal tolerance below :data:`LITERAL_FLOOR` anywhere else in tests/.

Three regimes:

* **one step** (the same formulas evaluated in a different order): :func:`assert_close_scaled`,
  |a − b| <= rtol · max(|a|, |b|, scale) with ``scale`` the typical magnitude of that quantity
  in the run (a torque compared against the torques of its step, not against 1);
* **a well-conditioned whole run** (:func:`well_conditioned`: no bound inversion, no saturated
  step, both runs at s = 1): T, e_max and γ within :data:`RUN_RTOL`, which covers the measured
  spread of the same run under a :data:`PERTURBATION` of the initial state
  (:func:`perturbation_spread`);
* **any other whole run** (inverted bounds, saturation, braking-critical paths): rounding-level
  differences grow along the run, so only the status and properties are compared
  (:func:`assert_run_properties`), never the numbers.

Bit equality is for determinism only: the same code and seed run twice.
"""

from __future__ import annotations

import math

import numpy as np

#: The smallest literal tolerance a test may write outside this module (tests/test_contract.py).
LITERAL_FLOOR = 1e-8

#: Two evaluations of one closed-form formula, no iteration and no feedback (CasADi's generated
#: code, pinocchio, DART, numpy, a closed form written out in the test), as rtol and as the atol
#: of order-one quantities (rad, m, s, kg, kg m², tens of Nm). Each side is a few hundred
#: floating-point operations: rounding differs by ~1e-13 of the magnitudes (the tests that use
#: it passed with literals of 1e-15..1e-10 on this machine, casadi 3.8.2, pinocchio 4.1.0,
#: dartpy 6.20.0, numpy 2.4.6). 1e-9 leaves margin for other BLAS/compilers and is still seven
#: orders below the modelling effects the tests separate (a 1 % mass error, a 1e-3 m tip error).
FORMULA_TOL = 1e-9

#: A quantity of one solver's solution recomputed from the solution's nodes against the
#: solver's own value (the TOPP time T = Σ 2Δs/(√b_k + √b_k+1) of the profile against the NLP's
#: objective): the nodes satisfy the constraints to the solver's tolerance, and b near the rest
#: points s = 0, 1 enters through 1/√b. Measured: 6.4e-11 relative on the cylinder (K = 1000,
#: casadi 3.8.2 fatrop); 1e-8 covers it 150x over.
SOLUTION_RTOL = 1e-8

#: Per-step relative tolerance of two implementations of one step, against the magnitudes involved
#: (:func:`assert_close_scaled`). The C kernels (CasADi's generated code: common subexpressions,
#: its own operation order) and numpy evaluate the same formulas; each output goes through
#: O(10^3) floating-point operations, so their rounding differs by ~10^3 · 2.2e-16 ≈ 2e-13 of the
#: largest term involved. Measured (DESIGN.md): at most 2.6e-11 over every sampled step of
#: tests/test_step.py's per-step tests (PVC, law (18), at an inverted step). 1e-9 leaves a
#: factor 40 for ill-conditioned divisions (the bounds (6) divide by β1, which passes near 0).
STEP_RTOL = 1e-9

#: Relative size of the initial-state perturbation that defines a run's conditioning
#: (:func:`perturbation_spread`): q0 → q0 · (1 + δ) joint-wise, about 1e4 ulps of q0.
PERTURBATION = 1e-12

#: Whole-run relative tolerance on T, e_max (and the settle window's), γ's extremes, for a
#: well-conditioned run (:func:`well_conditioned`). Measured (DESIGN.md table): under a
#: PERTURBATION of q0 the well-conditioned runs move T by <= 1.7e-10, γ by <= 1e-9 and e_max (a
#: few µm, moved absolutely) by <= 5e-7; the two engines, whose per-step differences are
#: rounding, differ by <= 2e-13 (T) and 3e-10 (e_max). 1e-6 covers the perturbation spread and
#: is far below any physical effect a test looks for (a Table II difference is >= 1e-3).
RUN_RTOL = 1e-6

#: Absolute floor of RUN_RTOL comparisons of quantities that may be 0 (the end speed ṡ(T), 1/s;
#: e_max in mm): below it a difference is rounding of a number that should be zero.
RUN_ATOL = 1e-8


def close_scaled(a, b, scale: float, rtol: float = STEP_RTOL) -> bool:
    """``|a - b| <= rtol * max(|a|, |b|, scale)``, elementwise over arrays and True only if it
    holds everywhere; NaN only matches NaN, an infinity only itself. ``scale``: the typical
    magnitude of the quantity in the run (> 0), so a value that passes near 0 is compared
    against its usual size, not against itself."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return False
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        return False
    inf = np.isinf(a) | np.isinf(b)
    if not np.array_equal(a[inf], b[inf]):
        return False
    ok = ~(nan_a | inf)
    x, y = a[ok], b[ok]
    bound = rtol * np.maximum(np.maximum(np.abs(x), np.abs(y)), scale)
    return bool(np.all(np.abs(x - y) <= bound))


def assert_close_scaled(a, b, scale: float, rtol: float = STEP_RTOL, what="") -> None:
    """:func:`close_scaled` or an AssertionError naming ``what``, both values and the worst
    scaled difference."""
    if not close_scaled(a, b, scale, rtol):
        a_, b_ = np.asarray(a, float), np.asarray(b, float)
        worst = scaled_difference(a_, b_, scale) if a_.shape == b_.shape else math.inf
        raise AssertionError(f"{what}: {a_} vs {b_} (scaled difference {worst:.3g} > rtol {rtol:g}, "
                             f"scale {scale:g})")


def scaled_difference(a, b, scale: float) -> float:
    """max |a - b| / max(|a|, |b|, scale) over the finite entries (0.0 if none)."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return 0.0
    x, y = a[ok], b[ok]
    return float(np.max(np.abs(x - y) / np.maximum(np.maximum(np.abs(x), np.abs(y)), scale)))


def vector_scale(*vectors, floor: float = 1.0) -> float:
    """The magnitude a vector quantity of one step is compared against: the largest |entry| of
    the vectors (a torque's rounding follows the largest torque of its step), at least ``floor``."""
    m = floor
    for v in vectors:
        v = np.asarray(v, float)
        fin = v[np.isfinite(v)]
        if fin.size:
            m = max(m, float(np.max(np.abs(fin))))
    return m


def close_lists(got, want, rtol: float = FORMULA_TOL) -> bool:
    """Two sequences of results of two forms of one computation (a fast path and the reference
    form beside it): the same length and each pair :func:`close_scaled` against its own
    magnitude (:func:`vector_scale`)."""
    got, want = list(got), list(want)
    return len(got) == len(want) and all(
        close_scaled(x, y, vector_scale(x, y), rtol) for x, y in zip(got, want))


def close_run_value(a, b, rtol: float = RUN_RTOL, atol: float = RUN_ATOL) -> bool:
    """Two whole-run scalars (T, e_max, ...): both None, or within ``rtol`` relative / ``atol``."""
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= max(rtol * max(abs(a), abs(b)), atol)


def well_conditioned(*runs) -> bool:
    """The runs are in the regime where two computations give the same numbers to
    :data:`RUN_RTOL`: every run reached s = 1 without a bound inversion (eq. 11: the branch taken
    flips with rounding) and without a saturated step (clipping switches with rounding).
    Necessary, not sufficient: a braking-critical path (opvc_robust's braking row deciding step
    by step, tests/data/brake1.toml) is chaotic without either, and its test names it so
    (:func:`assert_run_properties`)."""
    return all(r.reached_end and r.bound_inversions == 0 and r.saturated_steps == 0 for r in runs)


def assert_run_properties(a, b) -> None:
    """What two computations of a chaotic run (inversions, saturation, braking-critical paths)
    must share: the status, whether s = 1 was reached, finite results, γ inside [0, 1] when the
    method has it, the applied torques inside ±τ_max, a path state that never runs backwards."""
    assert a.status == b.status, (a.message, b.message)
    assert a.reached_end == b.reached_end, (a.message, b.message)
    for r in (a, b):
        assert (r.T is None) == (a.T is None), (a.T, b.T)
        if r.T is not None:
            assert math.isfinite(r.T) and r.T > 0, r.T
        n = r.s.size
        assert np.isfinite(r.s).all() and np.isfinite(r.sd).all(), r.message
        assert np.all(np.diff(r.s) >= 0.0) and np.all(r.sd >= 0.0), r.message
        assert np.all(np.abs(r.tau_applied[:n]) <= r.tau_max * (1.0 + 1e-12)), r.message
        g = r.gamma[np.isfinite(r.gamma)]
        assert np.all((g >= 0.0) & (g <= 1.0 + 1e-12)), r.message


def assert_runs_agree(a, b) -> None:
    """The whole-run contract: :func:`assert_run_properties` always; when both runs are
    :func:`well_conditioned`, also T, e_max, the end speed, the settle window's e_max and γ's
    extremes within :data:`RUN_RTOL`, and the inversion, saturation and sensor-fault counts
    equal."""
    assert_run_properties(a, b)
    if not well_conditioned(a, b):
        return
    ma, mb = a.metrics(), b.metrics()
    for k in ("T", "emax_mm", "end_speed", "settle_emax_mm"):
        assert close_run_value(ma[k], mb[k]), (k, ma[k], mb[k])
    for f in (np.nanmin, np.nanmax):
        ga, gb = a.gamma[np.isfinite(a.gamma)], b.gamma[np.isfinite(b.gamma)]
        if ga.size and gb.size:
            assert close_run_value(float(f(ga)), float(f(gb))), ("gamma", f.__name__)
    assert a.bound_inversions == b.bound_inversions
    assert a.saturated_steps == b.saturated_steps and a.sensor_faults == b.sensor_faults


def perturbation_spread(offline, method, params=None, delta: float = PERTURBATION,
                        engine: str = "c") -> dict:
    """The spread of one run under a ``delta`` relative perturbation of the initial joint state:
    the run from q0 and from q0 · (1 ± δ) (a plant whose ``reset`` perturbs q0; everything else as
    ``simulate``). Returns {"T", "emax_mm", "settle_emax_mm", "gamma_min"}: the largest relative
    difference to the unperturbed run (inf when one of them has no value), and "runs": the three
    SimResults."""
    from opvc_runtime.simulation.plant import RobotPlant
    from opvc_runtime.simulation.simulate import make_plant, simulate

    runs = []
    for sign in (0.0, 1.0, -1.0):
        plant = make_plant(offline)

        def reset(q0, dq0=None, tau_hold=None, _p=plant, _k=1.0 + sign * delta):
            RobotPlant.reset(_p, np.asarray(q0, float) * _k, dq0, tau_hold)

        plant.reset = reset
        runs.append(simulate(offline, method, params, plant=plant, engine=engine))

    def rel(x, y):
        if x is None or y is None:
            return 0.0 if x is None and y is None else math.inf
        return abs(x - y) / max(abs(x), abs(y), 1e-300)

    out = {"runs": runs}
    for k in ("T", "emax_mm", "settle_emax_mm"):
        vals = [r.metrics()[k] for r in runs]
        out[k] = max(rel(vals[0], v) for v in vals[1:])
    gmin = [float(np.nanmin(r.gamma)) if np.isfinite(r.gamma).any() else None for r in runs]
    out["gamma_min"] = max(rel(gmin[0], v) for v in gmin[1:])
    return out
