"""Every numeric copy of the model math equals the one symbolic source at random points."""

import numpy as np
import pytest

from omniform.compiled import predict_block
from omniform.estimation.blocks import Inputs, Trig
from omniform.estimation.ekf import MEASUREMENT_MATRIX
from omniform.estimation.pcrb import true_transition_jacobian
from omniform.estimation.pf import _propagate
from omniform.geometry import wrap_angle
from omniform.models import leader_follower as lf
from omniform.models.symbolic import lambdified


@pytest.fixture
def points(rng):
    n = 200
    rho = rng.uniform(0.1, 3.0, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    beta = rng.uniform(-np.pi, np.pi, n)
    u_f = rng.normal(0.0, 0.5, (n, 2))
    u_l = rng.normal(0.0, 0.5, (n, 2))
    d = rng.uniform(0.05, 0.3, n)
    dt = 0.01
    return np.stack([rho, psi, beta], -1), u_f, u_l, d, dt


def _sym(name, s, u_f, u_l, d, dt):
    f = lambdified()[name]
    out = [np.asarray(f(*(list(s[i]) + list(u_f[i]) + list(u_l[i]) + [d[i], dt])), dtype=float)
           for i in range(len(s))]
    return np.array(out).squeeze()


def test_numpy_model_equals_symbolic(points):
    s, u_f, u_l, d, dt = points
    np.testing.assert_allclose(lf.polar_rates(s, u_f, u_l, d), _sym("rates", *points), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lf.polar_rates_jacobian_state(s, u_f, u_l, d), _sym("rates_jacobian", *points),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lf.G_matrix(s, d), _sym("G", *points), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lf.discrete_transition(s, u_f, u_l, d, dt), _sym("transition", *points),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lf.discrete_transition_jacobian(s, u_f, u_l, d, dt),
                               _sym("transition_jacobian", *points), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lf.det_jbar(s, u_f, u_l, d), _sym("det_jbar", *points), rtol=1e-10, atol=1e-12)
    for H in _sym("measurement_jacobian", *points):
        np.testing.assert_array_equal(H, MEASUREMENT_MATRIX)


def test_compiled_prediction_equals_symbolic(points):
    s, u_f, u_l, d, dt = points
    Gam = _sym("transition", *points)
    A_sym = _sym("transition_jacobian", *points)
    for i in range(len(s)):
        r, p, b = s[i]
        vf, wf = u_f[i]
        vl, wl = u_l[i]
        out_s, out_P = np.empty(3), np.empty((3, 3))
        g = p + b
        predict_block((r, p, b), np.eye(3), Inputs(vf, wf, vl, wl, d[i], dt),
                      Trig(np.cos(g), np.sin(g), np.cos(p), np.sin(p)), np.zeros((3, 3)), out_s, out_P)
        np.testing.assert_allclose(out_s[0], Gam[i, 0], rtol=1e-12)
        np.testing.assert_allclose(wrap_angle(out_s[1:] - Gam[i, 1:]), 0, atol=1e-12)
        # with P = I and Qd = 0 the block forms out_P = A A^T (A itself: tests/test_blocks.py)
        np.testing.assert_allclose(out_P, A_sym[i] @ A_sym[i].T, rtol=1e-11, atol=1e-12)


def test_particle_kernel_equals_symbolic(points):
    s, u_f, u_l, d, dt = points
    out = np.empty((len(s), 1, 3))
    trig = np.stack([np.cos(s[:, 1]), np.sin(s[:, 1]), np.cos(s[:, 2]), np.sin(s[:, 2])], -1)[:, None, :]
    out_trig = np.empty((len(s), 1, 4))
    _propagate(s[:, None, :].copy(), trig, np.concatenate([u_f, u_l], -1), d, dt, np.zeros((0, 3, 3)),
               np.zeros((len(s), 1, 3)), out, out_trig)
    Gam = _sym("transition", *points)
    np.testing.assert_allclose(out[:, 0, 0], Gam[:, 0], rtol=1e-12)
    np.testing.assert_allclose(wrap_angle(out[:, 0, 1:] - Gam[:, 1:]), 0, atol=1e-12)
    # the trigonometry handed to the next step is that of the new angles
    np.testing.assert_allclose(out_trig[:, 0], np.stack([np.cos(out[:, 0, 1]), np.sin(out[:, 0, 1]),
                                                         np.cos(out[:, 0, 2]), np.sin(out[:, 0, 2])], -1),
                               atol=1e-15)


def test_true_transition_jacobian_tends_to_the_model_jacobian(points):
    """The truth moves exactly along arcs; its step Jacobian agrees with the Euler model's to
    O(T_c^2)."""
    s, u_f, u_l, d, _ = points
    s = s.copy()
    s[:, 0] += 0.5  # away from the marker-offset singularity
    pts = (s, u_f, u_l, d, 1e-3)
    J_true = true_transition_jacobian(s[:, None, :], u_f[:, None, :], u_l, d[:, None], 1e-3)[:, 0]
    np.testing.assert_allclose(J_true, _sym("transition_jacobian", *pts), atol=5e-5)
