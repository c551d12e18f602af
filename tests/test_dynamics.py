"""path_dynamics: Γ1, Γ2, G, B of eq. (21) against direct pinocchio RNEA/CRBA."""


import numpy as np
import pinocchio as pin
import pytest

from opvc_codegen.dynamics import path_dynamics
from opvc_codegen.errors import InputShapeError
from opvc_codegen.model import load_panda
from synthetic import synthetic_path
import contract


@pytest.fixture(scope="module")
def robot():
    return load_panda()


def test_coefficients_match_direct_rnea(robot):
    jp = synthetic_path()
    s = np.linspace(0, 1, 37)
    d = path_dynamics(robot, jp, s)
    rng = np.random.default_rng(0)
    for i, si in enumerate(s):
        q, dq, ddq = jp.eval(si)
        np.testing.assert_allclose(d.G[i], robot.gravity(q), atol=contract.FORMULA_TOL)
        B = robot.mass_matrix(q)
        np.testing.assert_allclose(d.B[i], B, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(d.B[i], d.B[i].T, atol=0)
        np.testing.assert_allclose(d.Gamma1[i], B @ dq, atol=contract.FORMULA_TOL)
        np.testing.assert_allclose(d.Gamma2[i], B @ ddq + robot.coriolis(q, dq), atol=contract.FORMULA_TOL)
        # τ = Γ1 s̈ + Γ2 ṡ² + G equals the inverse dynamics along q̇ = f'ṡ, q̈ = f's̈ + f''ṡ²
        sd, sdd = rng.uniform(0.1, 2.0), rng.uniform(-3, 3)
        tau = pin.rnea(robot.model, robot.data, q, dq * sd, dq * sdd + ddq * sd**2)
        np.testing.assert_allclose(d.torque(np.full(s.size, sdd), np.full(s.size, sd**2))[i], tau,
                                   atol=contract.FORMULA_TOL)


def test_shapes_scalar_and_outputs(robot):
    jp = synthetic_path()
    d = path_dynamics(robot, jp, 0.3)
    assert d.Gamma1.shape == (1, 7) and d.B.shape == (1, 7, 7) and d.s.shape == (1,)
    d2 = path_dynamics(robot, jp, np.array([0.1, 0.2]), with_mass_matrix=False)
    assert d2.G.shape == (2, 7) and d2.dq.shape == (2, 7)


def test_mass_scaling_is_linear(robot):
    jp = synthetic_path()
    heavy = load_panda(mass_scale=1.1)
    s = np.linspace(0, 1, 11)
    d0, d1 = path_dynamics(robot, jp, s), path_dynamics(heavy, jp, s)
    for name in ("Gamma1", "Gamma2", "G", "B"):
        np.testing.assert_allclose(getattr(d1, name), 1.1 * getattr(d0, name), atol=contract.FORMULA_TOL)


def test_bad_input(robot):
    jp = synthetic_path()
    with pytest.raises(InputShapeError):
        path_dynamics(robot, jp, np.ones((2, 2)))
    with pytest.raises(InputShapeError):
        path_dynamics(robot, jp, [0.1, np.nan])
