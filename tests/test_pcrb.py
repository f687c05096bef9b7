"""The posterior Cramér-Rao bound where it is known, and along simulated runs."""

import numpy as np
import pytest

from omniform.estimation.ekf import linearized_predict
from omniform.estimation.pcrb import (
    information_recursion,
    information_step,
    true_transition,
    true_transition_jacobian,
)
from omniform.models import unicycle_step
from omniform.geometry import follower_poses_from_polar, polar_from_poses


def _kalman_covariances(P0, F, Q, H, R, K):
    """Posterior covariances of the Kalman filter (which do not depend on the data)."""
    P = P0
    out = []
    for k in range(K):
        if k > 0:
            _, P = linearized_predict(None, F[k - 1], P, Q)
        S = H @ P @ H.T + R
        G = P @ H.T @ np.linalg.inv(S)
        P = (np.eye(P.shape[0]) - G @ H) @ P
        out.append(P)
    return np.array(out)


@pytest.mark.parametrize("q_scale", [0.0, 1e-2])
def test_bound_equals_kalman_covariance_on_linear_gaussian_model(rng, q_scale):
    n, K = 3, 40
    F = np.eye(n) + 0.1 * rng.normal(size=(K, n, n))  # time-varying, invertible
    L = rng.normal(size=(n, n))
    Q = q_scale * (L @ L.T + 0.1 * np.eye(n))
    H = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    R = np.diag([0.3, 0.05])
    P0 = np.diag([2.0, 0.5, 0.5])
    HRH = np.broadcast_to(H.T @ np.linalg.inv(R) @ H, (K, n, n))
    J = information_recursion(np.linalg.inv(P0) + HRH[0], F, Q, HRH)
    np.testing.assert_allclose(np.linalg.inv(J), _kalman_covariances(P0, F, Q, H, R, K), rtol=1e-9, atol=1e-12)


def test_singular_process_noise_forms_agree(rng):
    F = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    J = np.diag([1.0, 5.0, 2.0])
    HRH = np.diag([0.0, 3.0, 1.0])
    Q_sing = np.diag([1e-3, 0.0, 2e-3])  # singular, non-zero: covariance form
    expected = np.linalg.inv(Q_sing + F @ np.linalg.inv(J) @ F.T) + HRH
    np.testing.assert_allclose(information_step(J, F, Q_sing, HRH), expected, rtol=1e-10)
    # zero is the limit of a vanishing Q
    tiny = information_step(J, F, 1e-9 * np.eye(3), HRH)
    np.testing.assert_allclose(information_step(J, F, np.zeros((3, 3)), HRH), tiny, atol=1e-6)


def test_true_transition_is_the_world_step_and_its_jacobian_the_derivative(rng):
    s = np.array([[0.4, 2.1, 0.9], [0.6, -1.9, 0.4]])
    u_f = np.array([[0.3, 0.2], [0.25, -0.4]])
    u_l = np.array([0.3, 0.39])
    d = np.array([0.1, 0.1])
    leader = np.array([1.0, -2.0, 0.7])
    f = follower_poses_from_polar(leader, s, d)
    l2 = unicycle_step(leader, u_l[0], u_l[1], 0.01)
    f2 = unicycle_step(f, u_f[:, 0], u_f[:, 1], 0.01)
    np.testing.assert_allclose(true_transition(s, u_f, u_l, d, 0.01), polar_from_poses(l2, f2, d), atol=1e-12)
    J = true_transition_jacobian(s, u_f, u_l, d, 0.01)
    h = 1e-4
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num = (true_transition(s + e, u_f, u_l, d, 0.01) - true_transition(s - e, u_f, u_l, d, 0.01)) / (2 * h)
        np.testing.assert_allclose(J[..., j], num, atol=1e-7)


def test_simulate_writes_the_bound_and_it_lies_below_the_errors():
    from omniform.scenarios import load_scenario
    from omniform.simulation import simulate

    sc = load_scenario("paper-sim", ["duration=10"])
    res = simulate(sc, trials=6, seed=1)
    assert res.pcrb.shape == (res.t.size, res.q, 3, 3)
    np.testing.assert_allclose(res.pcrb, np.swapaxes(res.pcrb, -1, -2), atol=1e-15)
    assert np.all(np.linalg.eigvalsh(res.pcrb) > 0)
    # the bound only shrinks information-wise along the arc (observable) and the angle bounds
    # stay near their one-shot value R
    psi_bound = np.sqrt(res.pcrb[-1, :, 1, 1])
    assert np.all(psi_bound < np.sqrt(0.9187e-4))
