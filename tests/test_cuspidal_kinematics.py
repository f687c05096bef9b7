"""Jacobians against finite differences, IKP branches, a constructed parallel singularity."""

import numpy as np
import pytest

from cuspidal import kinematics as kin
from cuspidal.design import load_design

DESIGNS = ["ipc-3rpr", "rpr2prr-d1"]


def _pose_and_rho(design, rng, branch=(1, 1, 1)):
    while True:
        s = 10.0 if design.name == "ipc-3rpr" else 0.6
        X = np.array([rng.normal(0, s), rng.normal(0, s), rng.uniform(-np.pi, np.pi)])
        rho = kin.ikp(design, X, branch)
        if np.all(np.isfinite(rho)):
            return X, rho


@pytest.mark.parametrize("name", DESIGNS)
def test_jacobians_match_finite_differences(name):
    d = load_design(name)
    rng = np.random.default_rng(11)
    for _ in range(20):
        X, rho = _pose_and_rho(d, rng)
        h = 1e-6
        J = kin.j_dkp(d, X, rho)
        Jn = np.stack([(kin.constraints(d, X + h * e, rho) - kin.constraints(d, X - h * e, rho)) / (2 * h)
                       for e in np.eye(3)], -1)
        np.testing.assert_allclose(J, Jn, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))
        Ji = kin.j_ikp(d, X, rho)
        Jin = np.array([(kin.constraints(d, X, rho + h * e) - kin.constraints(d, X, rho - h * e))[i] / (2 * h)
                        for i, e in enumerate(np.eye(3))])
        np.testing.assert_allclose(Ji, Jin, rtol=1e-6, atol=1e-6 * np.max(np.abs(Ji)))
        f, J2 = kin.residual_and_jacobian(d, X, rho)
        np.testing.assert_allclose(J2, J)


def test_ikp_branches_solve_the_constraints():
    d = load_design("rpr2prr-d1")
    rng = np.random.default_rng(3)
    for br in [(1, 1, 1), (1, -1, 1), (1, 1, -1), (1, -1, -1)]:
        X, rho = _pose_and_rho(d, rng, br)
        np.testing.assert_allclose(kin.constraints(d, X, rho), 0, atol=1e-12)
        # the working mode is the sign of the PRR entries of J_IKP
        assert np.all(np.sign(kin.j_ikp(d, X, rho)[1:]) == np.array(br[1:]))


def test_det_j_dkp_vanishes_when_leg_lines_concur():
    """Put the three leg lines through one point and check det J_DKP = 0 (and != 0 nearby)."""
    d = load_design("ipc-3rpr")
    # platform pose chosen; the pivots of a modified base put on the lines through a common point
    X = np.array([3.0, 4.0, 0.4])
    B = kin.platform_points(d, X)
    O = np.array([7.0, 9.0])  # common point of the three lines
    base = B + 0.7 * (B - O) * np.array([[1.0], [1.3], [0.6]])  # pivots on the lines O-B_i
    from dataclasses import replace

    dc = replace(d, base=base)
    rho = np.linalg.norm(B - base, axis=-1)
    np.testing.assert_allclose(kin.constraints(dc, X, rho), 0, atol=1e-10)
    J = kin.j_dkp(dc, X, rho)
    assert abs(np.linalg.det(J)) < 1e-9 * np.prod(np.linalg.norm(J, axis=-1))
    Xo = X + np.array([0.0, 0.0, 0.3])
    Jo = kin.j_dkp(dc, Xo, kin.ikp(dc, Xo))
    assert abs(np.linalg.det(Jo)) > 1e-3 * np.prod(np.linalg.norm(Jo, axis=-1))


@pytest.mark.parametrize("name", DESIGNS)
def test_precomputed_circles_give_the_same_numbers(name):
    """The DKP solver evaluates many poses at one rho with the legs' circles computed once:
    every kinematic function gives, bit for bit, what it gives computing them itself, and
    really uses the circles it is given."""
    d = load_design(name)
    rng = np.random.default_rng(4)
    X0, rho = _pose_and_rho(d, rng)
    X = X0 + rng.normal(0, 1e-3, (7, 3))  # poses near an assembly mode of rho
    given = kin.circles(d, rho)
    # f from the platform points, independently of the shared leg geometry
    a, r = given
    d_i = kin.platform_points(d, X) - a
    np.testing.assert_allclose(kin.constraints(d, X, rho), np.sum(d_i**2, -1) - r**2,
                               rtol=1e-12, atol=1e-12 * np.max(r**2))
    for fn in (kin.constraints, kin.j_dkp, kin.j_ikp, kin.polish):
        np.testing.assert_array_equal(fn(d, X, rho, circles=given), fn(d, X, rho), err_msg=fn.__name__)
    f, J = kin.residual_and_jacobian(d, X, rho, circles=given)
    f0, J0 = kin.residual_and_jacobian(d, X, rho)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(J, J0)
    moved = (a + 0.5, r)  # other centres: other numbers
    assert not np.allclose(kin.constraints(d, X, rho, circles=moved), f)
    np.testing.assert_allclose(kin.constraints(d, kin.polish(d, X, rho, circles=given), rho), 0,
                               atol=1e-9 * (1 + np.max(r**2)))
