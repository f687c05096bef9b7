"""The compiled model blocks (:mod:`omniform.blocks`) against the symbolic source
(:mod:`omniform.models.symbolic`) at random states and inputs, and the lane stages' use of them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omniform import blocks
from omniform.models.symbolic import lambdified


def _points(n=200, seed=5):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.05, 5.0, n)
    psi, beta = rng.uniform(-math.pi, math.pi, (2, n))
    vf, vl = rng.uniform(-1.5, 1.5, (2, n))
    wf, wl = rng.uniform(-3.0, 3.0, (2, n))
    d = rng.choice([0.0, 0.1, 0.35], n)
    dt = rng.choice([1e-3, 0.01, 0.1], n)
    return rho, psi, beta, vf, wf, vl, wl, d, dt


def _trig(psi, beta):
    return math.cos(beta + psi), math.sin(beta + psi), math.cos(psi), math.sin(psi)


def test_polar_rates_and_jacobian_equal_symbolic():
    sym = lambdified()
    for p in zip(*_points()):
        rho, psi, beta, vf, wf, vl, wl, d, dt = p
        cg, sg, cp, sp = _trig(psi, beta)
        want = np.ravel(sym["rates"](*p))
        got = blocks.polar_rates(rho, vf, wf, vl, wl, d, cg, sg, cp, sp)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        J = np.asarray(sym["rates_jacobian"](*p), dtype=float)
        j01, j02, j10, j11, j12 = blocks.polar_jacobian(rho, vf, wf, vl, d, cg, sg, cp, sp)
        np.testing.assert_allclose([J[0, 0], J[0, 1], J[0, 2], J[1, 0], J[1, 1], J[1, 2]],
                                   [0.0, j01, j02, j10, j11, j12], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(J[2], 0.0, atol=0)


def test_euler_transition_equals_symbolic():
    sym = lambdified()
    for p in zip(*_points(seed=6)):
        rho, psi, beta, vf, wf, vl, wl, d, dt = p
        cg, sg, cp, sp = _trig(psi, beta)
        out = blocks.euler_transition(rho, psi, beta, vf, wf, vl, wl, d, dt, cg, sg, cp, sp)
        np.testing.assert_allclose(out[:3], np.ravel(sym["transition"](*p)), rtol=1e-12, atol=1e-12)
        A = np.asarray(sym["transition_jacobian"](*p), dtype=float)
        np.testing.assert_allclose(out[3:], [A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2]],
                                   rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(np.diag(A)[[0, 2]], 1.0, atol=0)


def test_det_jbar_equals_symbolic_and_vanishes_where_unobservable():
    sym = lambdified()
    for p in zip(*_points(seed=7)):
        rho, psi, beta, vf, wf, vl, wl, d, dt = p
        cg, sg, cp, sp = _trig(psi, beta)
        want = float(sym["det_jbar"](*p))
        assert blocks.det_jbar(rho, vf, wf, vl, d, cg, sg, sp) == pytest.approx(want, rel=1e-11, abs=1e-11)
    # psi' + omega_L = 0 (the unobservable case of eq. 13): the follower's speed that cancels it
    rho, psi, beta, wf, vl, d = 1.3, 0.7, -0.4, 0.8, 0.5, 0.2
    cg, sg, cp, sp = _trig(psi, beta)
    vf = (d * wf * cg + vl * sp) / sg
    assert abs(blocks.det_jbar(rho, vf, wf, vl, d, cg, sg, sp)) < 1e-14


def test_lane_blocks_use_the_block_library():
    """The lane host's transition and det J_bar are the library's (same numbers from the
    headings' trigonometry as from the polar angles')."""
    from omniform.campaigns import soa

    for p in zip(*_points(n=50, seed=8)):
        rho, psi, beta, vf, wf, vl, wl, d, dt = p
        cg, sg, cp, sp = _trig(psi, beta)
        lth = 0.3
        fth = lth - beta
        got = soa.det_jbar_block(rho, cp, sp, math.cos(fth), math.sin(fth), math.cos(lth),
                                 math.sin(lth), vf, wf, vl, d)
        assert got == pytest.approx(blocks.det_jbar(rho, vf, wf, vl, d, cg, sg, sp), rel=1e-12, abs=1e-12)
