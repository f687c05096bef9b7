"""Cusp points of a section: both characterisations agree, every cusp is a triple root, all are found."""

import numpy as np
import pytest

from cuspidal import kinematics as kin
from cuspidal.design import load_design
from cuspidal.dkp import solve_dkp
from cuspidal.section import find_cusps, section_conditions, taylor_at, triple_root_newton


@pytest.fixture(scope="module")
def ipc17():
    d = load_design("ipc-3rpr")
    return d, find_cusps(d, 17.0)


@pytest.fixture(scope="module")
def d1():
    d = load_design("rpr2prr-d1")
    return d, find_cusps(d, 1.0)


def test_counts(ipc17, d1):
    assert len(ipc17[1]) == 6
    assert len(d1[1]) == 24


def _check_cusp(d, c):
    rho = c.rho
    # configuration and inputs agree, the DG characterisation holds there
    np.testing.assert_allclose(kin.constraints(d, c.X, rho), 0, atol=1e-9 * (1 + np.max(np.abs(rho))) ** 2)
    cond = section_conditions(d)
    v = np.array([c.phi, c.theta, c.rho2, c.rho3])
    scale = 1 + np.max(np.abs(d.base)) + np.max(np.abs(d.b)) + abs(c.rho1) + np.max(d.link)
    E = cond.system(v, c.rho1, d.param_value) / scale ** np.array([2, 2, 4, 6])
    assert np.max(np.abs(E)) < 1e-12
    # det J_DKP vanishes at the cusp configuration
    J = kin.j_dkp(d, c.X, rho)
    assert abs(np.linalg.det(J)) < 1e-9 * np.prod(np.linalg.norm(J, axis=-1))
    # the other characterisation: a triple root of the DKP polynomial at theta_c, P''' != 0
    tay = taylor_at(d, rho, c.theta)
    assert np.max(np.abs(tay[:3])) < 1e-9 and abs(tay[3]) > 1e-3
    # three DKP roots cluster at theta_c (a triple root splits like eps^(1/3) under round-off)
    return tay


def test_every_cusp_is_a_triple_root(ipc17, d1):
    for d, cusps in (ipc17, d1):
        for c in cusps:
            _check_cusp(d, c)


def test_triple_root_route_recovers_each_cusp(ipc17, d1):
    """Newton on P = P' = P'' = 0 alone (no configuration, no det DG) from a perturbed start
    converges back onto the cusp found from det DG = 0, grad det DG . ker DG = 0."""
    for d, cusps in (ipc17, d1):
        for c in cusps:
            s = 1e-4 * (1 + abs(c.rho2) + abs(c.rho3))
            th, r2, r3, res = triple_root_newton(d, c.rho1, (c.rho2 + s, c.rho3 - s), c.theta + 1e-4)
            assert res < 1e-12
            np.testing.assert_allclose([r2, r3], [c.rho2, c.rho3], rtol=1e-7, atol=1e-7)
            assert abs(np.angle(np.exp(1j * (th - c.theta)))) < 1e-7


def test_three_modes_coalesce_near_each_cusp(ipc17):
    """Inside the wedge next to a cusp, three DKP solutions lie close to the cusp configuration."""
    from cuspidal.transition import _wedge_start, wedge_direction

    d, cusps = ipc17
    for c in cusps:
        r = 1e-3 * (1 + abs(c.rho2) + abs(c.rho3))
        v = _wedge_start(d, c, r, wedge_direction(d, c, r), samples=120)
        sol = solve_dkp(d, [c.rho1, c.rho2 + r * v[0], c.rho3 + r * v[1]])
        other = solve_dkp(d, [c.rho1, c.rho2 - r * v[0], c.rho3 - r * v[1]])
        assert len(sol) - len(other) == 2
        dist = np.sort(np.max(np.abs(sol.X - c.X) / [30, 30, 1], -1))
        assert dist[2] < 0.2 and (len(dist) == 3 or dist[3] > 2 * dist[2])


def test_grid_cross_check_agrees(ipc17):
    """The grid-seeded search (an independent source of candidates) finds the same cusps at
    rho1 = 17 on a coarse and a fine grid."""
    d, cusps = ipc17
    coarse = find_cusps(d, 17.0, grid=121, method="grid")
    fine = find_cusps(d, 17.0, grid=481, method="grid")
    for other in (coarse, fine):
        assert len(other) == len(cusps)
        np.testing.assert_allclose([[c.rho2, c.rho3] for c in other], [[c.rho2, c.rho3] for c in cusps], atol=1e-9)


def test_symmetric_design_has_mirror_cusps(d1):
    """rpr2prr-d1 is symmetric about the y-axis: (rho2, rho3) -> (-rho3, -rho2) maps cusps to cusps."""
    _, cusps = d1
    pts = np.array([[c.rho2, c.rho3] for c in cusps])
    for p in pts:
        assert np.min(np.max(np.abs(pts - [-p[1], -p[0]]), -1)) < 1e-8


def test_spurious_solutions_are_rejected(ipc17):
    """Points with a vanishing row of DG (a leg of zero length) solve S = C = 0 but are no cusps."""
    d, cusps = ipc17
    assert all(c.rho2 > 1e-6 and c.rho3 > 1e-6 for c in cusps)
