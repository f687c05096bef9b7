import numpy as np
import pytest

from omniform.control import ControlGains, F_matrix, H_matrix, formation_control, saturate
from omniform.geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from omniform.models import G_matrix, polar_rates, unicycle_step


def test_H_F_are_blocks_of_G_and_det_H(rng):
    s = np.column_stack([rng.uniform(0.1, 2, 20), rng.uniform(-3, 3, 20), rng.uniform(-3, 3, 20)])
    G = G_matrix(s, 0.15)
    np.testing.assert_array_equal(H_matrix(s, 0.15), G[:, :2, :2])
    np.testing.assert_array_equal(F_matrix(s), G[:, :2, 2:])
    np.testing.assert_allclose(np.linalg.det(H_matrix(s, 0.15)), 0.15 / s[:, 0], rtol=1e-12)


def test_control_linearizes_reduced_dynamics(rng):
    """With u_F of eq. (19), s_r' = p exactly (eq. 21)."""
    q = 5
    s = np.column_stack([rng.uniform(0.2, 2, q), rng.uniform(-3, 3, q), rng.uniform(-1, 1, q)])
    s_des = np.column_stack([rng.uniform(0.2, 1, q), rng.uniform(-3, 3, q)])
    k = rng.uniform(0.5, 5, (q, 2))
    d = rng.uniform(0.05, 0.3, q)
    ul = np.array([0.3, 0.2])
    gains = ControlGains(k=k, d=d)
    uf = formation_control(s, s_des, ul, gains)
    rates = polar_rates(s, uf, ul, d)
    p = -k * np.column_stack([s[:, 0] - s_des[:, 0], wrap_angle(s[:, 1] - s_des[:, 1])])
    np.testing.assert_allclose(rates[:, :2], p, atol=1e-12)


def test_errors_decay_exponentially_with_exact_state():
    """Eq. (21): with the exact state, rho and psi errors decay as exp(-k t)."""
    d = np.array([0.1, 0.2])
    k = np.array([[2.0, 1.0], [0.7, 3.0]])
    gains = ControlGains(k=k, d=d)
    s_des = np.array([[0.5, 3 * np.pi / 4], [0.6, -3 * np.pi / 4]])
    leader = np.array([0.0, 0.0, 0.0])
    s0 = np.array([[0.8, 2.0, 0.3], [0.4, -2.0, -0.2]])
    followers = follower_poses_from_polar(leader, s0, d)
    dt, T = 1e-3, 2.0
    e0 = np.column_stack([s0[:, 0] - s_des[:, 0], wrap_angle(s0[:, 1] - s_des[:, 1])])
    max_dev = 0.0
    for n in range(int(T / dt)):
        t = n * dt
        ul = np.array([0.3, np.pi / 8 if t > 0.7 else 0.0])
        s = polar_from_poses(leader, followers, d)
        e = np.column_stack([s[:, 0] - s_des[:, 0], wrap_angle(s[:, 1] - s_des[:, 1])])
        max_dev = max(max_dev, np.abs(e - e0 * np.exp(-k * t)).max())
        uf = formation_control(s, s_des, ul, gains)
        leader = unicycle_step(leader, ul[0], ul[1], dt)
        followers = unicycle_step(followers, uf[:, 0], uf[:, 1], dt)
    # zero-order hold of the control over dt gives an O(dt) deviation
    assert max_dev < 5 * dt * np.abs(e0).max() * k.max()


def test_psi_error_is_wrapped():
    gains = ControlGains(k=np.array([[1.0, 1.0]]), d=np.array([0.1]))
    s = np.array([[0.5, -np.pi + 0.01, 0.0]])
    s_des = np.array([[0.5, np.pi - 0.01]])
    uf = formation_control(s, s_des, np.array([0.0, 0.0]), gains)
    rates = polar_rates(s, uf, np.array([0.0, 0.0]), 0.1)
    assert abs(rates[0, 1] - (-0.02)) < 1e-12  # moves the short way round


@pytest.mark.parametrize("d", [0.0, -0.1, np.nan])
def test_rejects_nonpositive_d(d):
    with pytest.raises(ValueError, match="d > 0"):
        ControlGains(k=np.array([[1.0, 1.0]]), d=np.array([d]))


def test_rejects_nonpositive_gain():
    with pytest.raises(ValueError, match="positive"):
        ControlGains(k=np.array([[1.0, 0.0]]), d=np.array([0.1]))


def test_saturation_optional():
    s = np.array([[2.0, 2.0, 0.5]])
    s_des = np.array([[0.3, 2.4]])
    ul = np.array([0.3, 0.0])
    free = formation_control(s, s_des, ul, ControlGains(k=np.array([[6.0, 6.0]]), d=np.array([0.1])))
    sat = formation_control(
        s, s_des, ul, ControlGains(k=np.array([[6.0, 6.0]]), d=np.array([0.1]), v_max=0.5, omega_max=1.0)
    )
    assert np.abs(free).max() > 1.0  # the unsaturated command is large here
    assert abs(sat[0, 0]) <= 0.5 and abs(sat[0, 1]) <= 1.0
    np.testing.assert_array_equal(sat, saturate(free, 0.5, 1.0))
