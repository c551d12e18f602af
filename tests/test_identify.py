"""Identification of the robot's dynamic parameters (the foundation of issue 19's re-planning):
opvc_codegen.regressor against pinocchio's RNEA, opvc_runtime.control.identify on a real DART plant
with the true mass mismatch and on noise-free synthetic data, and the physical-consistency test."""

import ast
from pathlib import Path

import numpy as np
import pytest

import contract
from opvc_codegen.dynamics import path_dynamics
from opvc_codegen.errors import InputShapeError, ParameterError
from opvc_codegen.model import RobotModel, load_panda
from opvc_codegen.regressor import (LINK_PARAMETERS, dynamic_parameters, is_physically_consistent,
                                    link_of_log_cholesky, log_cholesky_of_link, path_regressor,
                                    torque_regressor, with_parameters)
from opvc_runtime.control.controller import ComputedTorque
from opvc_runtime.control.identify import IdentificationParams, JointTorqueIdentifier, prior_std

ROOT = Path(__file__).resolve().parents[1]
#: the re-plan's model must be far better than the issue's 1 % target on Δp_true: a relative error
#: ε of Γ1, Γ2, G moves the torque bounds (6), hence the TOPP's T, by about ε; 1e-4 keeps two
#: orders to that target while the nominal model is 9.1e-2 off (true masses ×1.1)
GAMMA_RTOL = 1e-4


def _rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


def test_regressor_reproduces_path_dynamics(cylinder_offline):
    """(21) from Y π equals RNEA's Γ1, Γ2, G for the nominal and the true model (π_true = 1.1 π0):
    the same sums in another order, so to rounding of the largest term Σ|Y||π| (FORMULA_TOL;
    measured 1.5e-15)."""
    off = cylinder_offline
    s = np.linspace(0.0, 1.0, 201)
    reg = path_regressor(off.robot, off.joint_path, s)
    for robot in (off.robot, off.robot_true):
        pi = dynamic_parameters(robot.model)
        ref = path_dynamics(robot, off.joint_path, s, with_mass_matrix=False)
        for name, Y, got, want in zip(("Gamma1", "Gamma2", "G"), (reg.Y_1, reg.Y_2, reg.Y_G),
                                      reg.coefficients(pi), (ref.Gamma1, ref.Gamma2, ref.G)):
            scale = float((np.abs(Y) @ np.abs(pi)).max())
            contract.assert_close_scaled(got, want, scale, contract.FORMULA_TOL,
                                         f"{name} x{robot.mass_scale}")
    np.testing.assert_allclose(dynamic_parameters(off.robot_true.model),
                               off.robot_true.mass_scale * dynamic_parameters(off.robot.model),
                               rtol=contract.FORMULA_TOL)


def test_torque_regressor_with_armature_and_round_trips():
    """τ = Y π with the armature columns equals pinocchio's rnea (which adds J q̈); π ↔ model and
    π ↔ log-Cholesky θ are inverse maps, each to rounding."""
    robot = load_panda(mass_scale=1.1, armature=[0.05, 0.1, 0.02, 0.08, 0.01, 0.03, 0.04])
    model, data = robot.model, robot.model.createData()
    pi = dynamic_parameters(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v, a = rng.uniform(-2, 2, (3, 7))
        tau = robot.rnea(q, v, a)
        contract.assert_close_scaled(torque_regressor(model, data, q, v, a) @ pi, tau,
                                     contract.vector_scale(tau), contract.FORMULA_TOL, "Y pi")
    np.testing.assert_allclose(dynamic_parameters(with_parameters(model, pi)), pi,
                               rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)
    links = pi[:7 * LINK_PARAMETERS].reshape(7, LINK_PARAMETERS)
    back, _ = link_of_log_cholesky(np.array([log_cholesky_of_link(x) for x in links]))
    np.testing.assert_allclose(back, links, rtol=contract.FORMULA_TOL, atol=contract.FORMULA_TOL)


def test_physical_consistency():
    """The nominal and true Panda are rigid bodies; a negative mass, a violated triangle
    inequality or a negative armature is not; a massless frame (all ten zero) is."""
    nominal, true = load_panda(), load_panda(mass_scale=1.1)
    model = nominal.model
    pi = dynamic_parameters(model)
    assert is_physically_consistent(model, pi)
    assert is_physically_consistent(model, dynamic_parameters(true.model))
    bad_mass = pi.copy()
    bad_mass[0] = -1.0
    triangle = pi.copy()
    triangle[LINK_PARAMETERS + 9] = 10.0  # link 2's I_zz above I_xx + I_yy
    bad_armature = pi.copy()
    bad_armature[-1] = -1e-3
    for bad in (bad_mass, triangle, bad_armature):
        assert not is_physically_consistent(model, bad)
    frame = pi.copy()
    frame[:LINK_PARAMETERS] = 0.0
    assert is_physically_consistent(model, frame)


@pytest.fixture(scope="module")
def identified(cylinder_offline):
    """The true DART plant (masses ×1.1) tracking the nominal TOPP profile along the cylinder for
    1.5 s under computed torque (18) on the nominal model; the identifier sees only what the
    controller has: q_k, q̇_k, (q̇_{k+1} − q̇_k)/dt and its own command clipped to τ_max."""
    from opvc_runtime.simulation.simulate import make_plant

    off = cylinder_offline
    prof, jp = off.profile, off.joint_path
    plant = make_plant(off)
    law = ComputedTorque(off.robot)
    ident = JointTorqueIdentifier(off.robot)
    tau_max = off.robot.limits.tau_max
    plant.reset(jp.eval(0.0)[0])
    W, y, s, clipped = [], [], 0.0, 0
    for k in range(1500):
        s = float(prof.s_of_t(k * plant.dt))
        sd, sdd = float(prof.s_dot(s)), float(prof.s_ddot(s))
        f, f1, f2 = jp.eval(s)
        q, v = plant.q, plant.dq
        tau, _ = law.torque(q, v, f, f1 * sd, f1 * sdd + f2 * sd * sd)
        clipped += bool((np.abs(tau) > tau_max).any())
        tau = np.clip(tau, -tau_max, tau_max)
        plant.step(tau)
        assert np.array_equal(tau, plant.tau_applied)  # the ideal plant applies the clipped command
        a = (plant.dq - v) / plant.dt
        ident.update(q, v, a, tau)
        W.append(ident.regressor(q, v, a))
        y.append(tau)
    return {"ident": ident, "W": np.vstack(W), "y": np.concatenate(y), "s_end": s,
            "clipped": clipped, "pi_c": ident.consistent_pi()}


@pytest.mark.dart
@pytest.mark.xdist_group("identify")  # one worker runs the closed loop of ``identified``
def test_learned_torque_on_the_data_within_the_prior_bound(identified, cylinder_offline):
    """On noise-free data the posterior mean's residual obeys ‖W (π̂ − π)‖ <= (r/2) ‖P0^-½ (π − π0)‖
    (whitened, A = W P0^½ / r: ‖A (I + AᵀA)⁻¹ z‖ <= max s/(1 + s²) ‖z‖ = ‖z‖/2), plus rounding of
    the data (FORMULA_TOL of ‖τ‖). Measured: 8.5e-8 relative, the nominal model 9.1e-2."""
    ident, W, y = identified["ident"], identified["W"], identified["y"]
    assert identified["clipped"] > 0  # the nominal profile is too fast for the true robot
    pi_true = dynamic_parameters(cylinder_offline.robot_true.model)
    sigma = prior_std(ident.pi0, ident.n, ident.params.prior_rel)
    bound = 0.5 * ident.params.torque_std * np.linalg.norm((pi_true - ident.pi0) / sigma)
    err = np.linalg.norm(W @ ident.pi - y)
    assert err <= bound + contract.FORMULA_TOL * np.linalg.norm(y), (err, bound)
    assert err / np.linalg.norm(y) < 1e-3 * _rel(W @ ident.pi0, y)


@pytest.mark.dart
@pytest.mark.xdist_group("identify")  # one worker runs the closed loop of ``identified``
def test_learned_path_dynamics_match_the_true_model(identified, cylinder_offline):
    """Γ1, Γ2, G of the learned model against the true model's (21), on the stretch the 1.5 s
    covered and on the rest of the path, for π̂ and its physically consistent projection (which
    then is a robot: a pinocchio model whose RNEA gives the same tables). Measured (π̂ /
    consistent): covered 4.4e-7..7.7e-7 / 2.4e-7..1.3e-6, the rest 1.6e-6..3.3e-6 / 1.9e-6..1.5e-5."""
    off, ident, s_end = cylinder_offline, identified["ident"], identified["s_end"]
    assert 0.2 < s_end < 0.5
    pi_hat = ident.pi
    assert not is_physically_consistent(off.robot.model, pi_hat)  # the case consistent_pi is for
    pi_c = identified["pi_c"]
    assert is_physically_consistent(off.robot.model, pi_c)
    for lo, hi in ((0.0, s_end), (s_end, 1.0)):
        s = np.linspace(lo, hi, 60)
        reg = path_regressor(off.robot, off.joint_path, s)
        true = path_dynamics(off.robot_true, off.joint_path, s, with_mass_matrix=False)
        want = (true.Gamma1, true.Gamma2, true.G)
        for pi in (pi_hat, pi_c):
            errs = [_rel(g, w) for g, w in zip(reg.coefficients(pi), want)]
            assert max(errs) < GAMMA_RTOL, (lo, hi, errs)
        nominal = [_rel(g, w) for g, w in zip(reg.coefficients(ident.pi0), want)]
        assert min(nominal) > 0.09
    learned = RobotModel(model=with_parameters(off.robot.model, pi_c), limits=off.robot.limits,
                         tip_frame=off.robot.tip_frame)
    s = np.linspace(0.0, 1.0, 21)
    ref = path_dynamics(learned, off.joint_path, s, with_mass_matrix=True)
    got = path_regressor(off.robot, off.joint_path, s).coefficients(pi_c)
    for g, w in zip(got, (ref.Gamma1, ref.Gamma2, ref.G)):
        contract.assert_close_scaled(g, w, float(np.abs(w).max()), contract.FORMULA_TOL, "learned model")
    assert min(np.linalg.eigvalsh(B)[0] for B in ref.B) > 0.0


@pytest.mark.dart
@pytest.mark.xdist_group("identify")
def test_topp_on_the_learned_model_takes_the_true_time(identified, cylinder_offline):
    """The TOPP (23)-(27) on the learned (consistent) model against the true model's, K = 200 both:
    T within GAMMA_RTOL (measured 1.5e-7; the nominal model's T is 7.9 % short)."""
    from opvc_codegen.topp import solve_topp

    off = cylinder_offline
    learned = RobotModel(model=with_parameters(off.robot.model, identified["pi_c"]),
                         limits=off.robot.limits, tip_frame=off.robot.tip_frame,
                         description=off.robot.description)
    T = {name: solve_topp(robot, off.joint_path, 200).T
         for name, robot in (("learned", learned), ("true", off.robot_true), ("nominal", off.robot))}
    assert abs(T["learned"] / T["true"] - 1) < GAMMA_RTOL, T
    assert T["nominal"] / T["true"] < 0.95, T


def _synthetic(n_samples: int, seed: int):
    """Noise-free samples τ = Y π_true at random states of the Panda (masses ×1.1, armature)."""
    true = load_panda(mass_scale=1.1, armature=[0.05] * 7)
    data = true.model.createData()
    pi_true = dynamic_parameters(true.model)
    rng = np.random.default_rng(seed)
    lo, hi = true.limits.q_min, true.limits.q_max
    out = []
    for _ in range(n_samples):
        q, v, a = rng.uniform(lo, hi), rng.normal(0.0, 1.0, 7), rng.normal(0.0, 3.0, 7)
        Y = torque_regressor(true.model, data, q, v, a)
        out.append((q, v, a, Y, Y @ pi_true))
    return pi_true, out


def test_rls_on_noise_free_data_recovers_the_identifiable_parameters():
    """RLS equals the batch posterior mean (closed form by SVD): its torques on the data to
    FORMULA_TOL, its whitened parameters z = (π − π0)/σ to a Cholesky solve's backward error
    κ ε |z|, κ = 1 + s_max² the condition of the whitened information I + AᵀA (measured 4.0e-6
    against 6.4e-5). The learned model predicts held-out random states to within the prior's
    remaining pull on the identifiable directions, ‖z‖ / (1 + s_min²) (s_min: the smallest
    singular value of A above its numerical rank threshold; measured 3.0e-11 relative against a
    9.2e-2 nominal error)."""
    nominal = load_panda()
    ident = JointTorqueIdentifier(nominal, IdentificationParams(torque_std=1e-3))
    pi_true, train = _synthetic(300, seed=0)
    for q, v, a, _, tau in train:
        ident.update(q, v, a, tau)
    W = np.vstack([x[3] for x in train])
    y = np.concatenate([x[4] for x in train])
    sigma = prior_std(ident.pi0, 7, ident.params.prior_rel)
    A = W * sigma / ident.params.torque_std
    z = (pi_true - ident.pi0) / sigma
    _, S, Vt = np.linalg.svd(A, full_matrices=False)
    z_batch = Vt.T @ (S**2 / (1 + S**2) * (Vt @ z))
    z_hat = (ident.pi - ident.pi0) / sigma
    contract.assert_close_scaled(W @ ident.pi, W @ (ident.pi0 + sigma * z_batch), float(np.abs(y).max()),
                                 contract.FORMULA_TOL, "RLS vs batch torques")
    kappa = 1 + S.max() ** 2
    assert np.linalg.norm(z_hat - z_batch) <= kappa * np.finfo(float).eps * np.linalg.norm(z)
    s_min = S[S > S.max() * max(A.shape) * np.finfo(float).eps].min()
    _, test = _synthetic(100, seed=1)
    Wt = np.vstack([x[3] for x in test])
    yt = np.concatenate([x[4] for x in test])
    bound = (np.linalg.norm(Wt * sigma, 2) * np.linalg.norm(z) / (1 + s_min**2) / np.linalg.norm(yt)
             + contract.FORMULA_TOL)
    assert bound < 1e-6
    assert _rel(Wt @ ident.pi, yt) <= bound
    assert _rel(Wt @ ident.pi0, yt) > 0.09


@pytest.mark.parametrize("kwargs, words", [
    ({"prior_rel": 0.0}, "prior_rel must be > 0"),
    ({"torque_std": -1.0}, "torque_std must be > 0"),
    ({"torque_std": float("nan")}, "torque_std must be a finite number"),
    ({"prior_rel": True}, "prior_rel must be a finite number"),
    ({"forgetting": 0.5}, r"forgetting must be in \[0.9, 1\]"),
])
def test_bad_parameters_one_line(kwargs, words):
    with pytest.raises(ParameterError, match=words) as exc:
        IdentificationParams(**kwargs)
    assert "\n" not in str(exc.value)


def test_bad_samples_one_line():
    ident = JointTorqueIdentifier(load_panda())
    z = np.zeros(7)
    for args, words in (((z, z, z, np.zeros(6)), "tau must be 7 finite numbers"),
                        ((np.full(7, np.nan), z, z, z), "q must be 7 finite numbers"),
                        ((z, z[:3], z, z), "dq must be 7 finite numbers")):
        with pytest.raises(InputShapeError, match=words) as exc:
            ident.update(*args)
        assert "\n" not in str(exc.value)
    with pytest.raises(InputShapeError, match="π must be 77 finite numbers"):
        is_physically_consistent(ident.model, np.zeros(70))


def test_identification_imports_nothing_of_the_plant():
    """Issue 19's rule: the learned model comes from measured signals and the nominal model only."""
    allowed = {"__future__", "math", "dataclasses", "numpy", "scipy.linalg", "scipy.optimize",
               "pinocchio", "opvc_codegen.errors", "opvc_codegen.regressor", ".errors"}
    for path in (ROOT / "runtime/control/identify.py", ROOT / "opvc_codegen/regressor.py"):
        tree = ast.parse(path.read_text())
        names = {("." * node.level + (node.module or "")) if isinstance(node, ast.ImportFrom) else a.name
                 for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                 for a in node.names}
        assert names <= allowed, (path.name, names - allowed)
