import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from omniform.geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from omniform.models import (
    G_matrix,
    det_jbar,
    discrete_transition_jacobian,
    polar_rates,
    polar_rates_jacobian_state,
    unicycle_step,
)


def _num_jac(f, x, h=1e-6):
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros_like(x)
        e[..., j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@settings(max_examples=100)
@given(
    st.floats(0.1, 3), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi),
    st.floats(-1, 1), st.floats(-2, 2), st.floats(-1, 1), st.floats(-2, 2), st.floats(0.01, 0.5),
)
def test_state_jacobian_matches_finite_differences(rho, psi, beta, vf, wf, vl, wl, d):
    s = np.array([rho, psi, beta])
    uf, ul = np.array([vf, wf]), np.array([vl, wl])
    J = polar_rates_jacobian_state(s, uf, ul, d)
    Jn = _num_jac(lambda x: polar_rates(x, uf, ul, d), s)
    np.testing.assert_allclose(J, Jn, atol=1e-6 * (1 + np.abs(Jn).max()))


def test_G_times_u_equals_rates_and_input_jacobian(rng):
    s = np.column_stack([rng.uniform(0.1, 2, 50), rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50)])
    uf, ul, d = rng.normal(size=(50, 2)), rng.normal(size=(50, 2)), 0.13
    u = np.concatenate([uf, ul], axis=-1)
    G = G_matrix(s, d)
    np.testing.assert_allclose((G @ u[..., None])[..., 0], polar_rates(s, uf, ul, d), atol=1e-13)
    Jn = _num_jac(lambda uu: polar_rates(s, uu[..., :2], uu[..., 2:], d), u)
    np.testing.assert_allclose(G, Jn, atol=1e-7)


def test_discrete_jacobian(rng):
    s = np.array([0.4, 2.0, 0.7])
    uf, ul = np.array([0.2, 0.5]), np.array([0.3, 0.39])
    A = discrete_transition_jacobian(s, uf, ul, 0.1, 0.01)
    np.testing.assert_allclose(A, np.eye(3) + 0.01 * polar_rates_jacobian_state(s, uf, ul, 0.1), atol=0)


def test_unicycle_step_exact_against_fine_integration():
    pose = np.array([[0.2, -0.1, 0.4], [0.0, 0.0, -2.0], [1.0, 1.0, 3.0]])
    v = np.array([0.3, 0.5, -0.2])
    w = np.array([np.pi / 8, 0.0, -1.3])
    dt = 0.7
    exact = unicycle_step(pose, v, w, dt)
    # RK4 with many substeps
    x = pose.copy()
    n = 20000
    h = dt / n
    for _ in range(n // 100):
        for _ in range(100):
            def f(p):
                return np.stack([v * np.cos(p[:, 2]), v * np.sin(p[:, 2]), w], -1)
            k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(exact[:, :2], x[:, :2], atol=1e-10)
    np.testing.assert_allclose(wrap_angle(exact[:, 2] - x[:, 2]), 0, atol=1e-10)


def test_unicycle_straight_limit_is_continuous():
    pose = np.array([0.0, 0.0, 0.3])
    a = unicycle_step(pose, 0.5, 0.0, 0.1)
    b = unicycle_step(pose, 0.5, 1e-9, 0.1)
    np.testing.assert_allclose(a, b, atol=1e-10)
    np.testing.assert_allclose(a[:2], 0.05 * np.array([np.cos(0.3), np.sin(0.3)]), atol=1e-15)


def test_polar_state_of_world_follows_eq2():
    """s computed from exactly-integrated world poses evolves as eq. (2) predicts."""
    d = np.array([0.1, 0.25])
    leader = np.array([0.0, 0.0, 0.0])
    s0 = np.array([[0.6, 2.2, 0.4], [0.9, -2.0, -0.3]])
    followers = follower_poses_from_polar(leader, s0, d)
    dt, T = 1e-3, 3.0
    s_model = s0.copy()
    uf = np.array([[0.25, 0.2], [0.35, -0.1]])
    ul = np.array([0.3, np.pi / 8])
    for k in range(int(T / dt)):
        leader = unicycle_step(leader, ul[0], ul[1], dt)
        followers = unicycle_step(followers, uf[:, 0], uf[:, 1], dt)
        # RK4 on eq. (2): the inputs are constant, so RK4 is accurate to O(dt^4)
        f = lambda s: polar_rates(s, uf, ul, d)
        k1 = f(s_model); k2 = f(s_model + dt / 2 * k1); k3 = f(s_model + dt / 2 * k2); k4 = f(s_model + dt * k3)
        s_model = s_model + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    s_world = polar_from_poses(leader, followers, d)
    np.testing.assert_allclose(s_world[:, 0], s_model[:, 0], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(s_world[:, 1:] - s_model[:, 1:]), 0, atol=1e-9)


def test_det_jbar_closed_form(rng):
    s = np.column_stack([rng.uniform(0.1, 2, 30), rng.uniform(-3, 3, 30), rng.uniform(-3, 3, 30)])
    uf, ul, d = rng.normal(size=(30, 2)), rng.normal(size=(30, 2)), 0.2
    psi_dot = polar_rates(s, uf, ul, d)[..., 1]
    np.testing.assert_allclose(det_jbar(s, uf, ul, d), (psi_dot + ul[:, 1]) / s[:, 0], rtol=1e-12)
    # det of [d psi; d psi'; d beta] from the analytic Jacobian
    J = polar_rates_jacobian_state(s, uf, ul, d)
    Jbar = np.stack([np.broadcast_to([0.0, 1.0, 0.0], (30, 3)), J[:, 1], np.broadcast_to([0.0, 0.0, 1.0], (30, 3))], 1)
    np.testing.assert_allclose(np.linalg.det(Jbar), det_jbar(s, uf, ul, d), rtol=1e-10, atol=1e-12)
