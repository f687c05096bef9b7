import numpy as np
import pytest
from scipy.linalg import block_diag

from omniform.estimation import (
    MEASUREMENT_MATRIX,
    ekf_predict,
    ekf_update,
    linearized_predict,
    nees_band,
    process_noise_per_step,
)
from omniform.geometry import wrap_angle
from omniform.models import discrete_transition, discrete_transition_jacobian
from omniform.simulation import simulate


def _kalman_filter(x0, P0, A, Q, C, R, ys):
    """Textbook Kalman filter (covariance form, P - K S K^T), one sequence."""
    x, P, out = x0.copy(), P0.copy(), []
    for y in ys:
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x)
        P = P - K @ S @ K.T
        out.append((x.copy(), P.copy()))
        x, P = A @ x, A @ P @ A.T + Q
    return out


def test_linear_model_ekf_equals_kalman_filter(rng):
    A = np.array([[1.0, 0.01, 0.0], [0.0, 0.99, 0.02], [0.0, -0.01, 1.0]])
    Q = np.diag([1e-4, 2e-4, 3e-4])
    R = np.diag([1e-3, 2e-3])
    C = MEASUREMENT_MATRIX
    x = np.array([1.0, 0.1, -0.2])
    ys = []
    for _ in range(200):
        ys.append(C @ x + rng.normal(0, 0.03, 2))
        x = A @ x + rng.multivariate_normal(np.zeros(3), Q)
    ref = _kalman_filter(np.array([0.8, 0.0, 0.0]), 0.1 * np.eye(3), A, Q, C, R, ys)
    s, P = np.array([0.8, 0.0, 0.0]), 0.1 * np.eye(3)
    for y, (x_ref, P_ref) in zip(ys, ref):
        upd = ekf_update(s, P, y, R)
        np.testing.assert_allclose(upd.s, x_ref, atol=1e-12)
        np.testing.assert_allclose(upd.P, P_ref, atol=1e-12)
        s, P = linearized_predict(A @ upd.s, A, upd.P, Q)


def _full_ekf(s0, P0, d, dt, Qd, R, ys, ufs, uls):
    """The paper's 3q-state EKF written with full (3q x 3q) matrices."""
    q = s0.shape[0]
    C = block_diag(*[MEASUREMENT_MATRIX] * q)
    Rf = block_diag(*R)
    Qf = block_diag(*Qd)
    x, P, out = s0.reshape(-1).copy(), block_diag(*P0), []
    angle_idx = np.array([i for i in range(3 * q) if i % 3 != 0])
    for y, uf, ul in zip(ys, ufs, uls):
        nu = wrap_angle(y.reshape(-1) - C @ x)
        S = C @ P @ C.T + Rf
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ nu
        x[angle_idx] = wrap_angle(x[angle_idx])
        I = np.eye(3 * q)
        P = (I - K @ C) @ P @ (I - K @ C).T + K @ Rf @ K.T
        out.append((x.copy(), P.copy()))
        xs = x.reshape(q, 3)
        A = block_diag(*discrete_transition_jacobian(xs, uf, ul, d, dt))
        x = discrete_transition(xs, uf, ul, d, dt).reshape(-1)
        x[angle_idx] = wrap_angle(x[angle_idx])
        P = A @ P @ A.T + Qf
    return out


def test_block_filter_equals_full_3q_filter(paper):
    sc = paper.model_copy(update={"duration": 3.0})
    res = simulate(sc, trials=1, seed=3)
    from omniform.simulation import LoopParams
    from omniform.simulation.closed_loop import initial_state

    params = LoopParams.from_scenario(sc)
    _, _, prior = initial_state(sc, params, 1)
    ref = _full_ekf(
        prior.s[0], prior.P[0], params.d, sc.dt, params.Qd, params.R,
        res.y[0], res.u_follower[0], np.repeat(res.u_leader[:, None, :], 2, axis=1),
    )
    for k, (x_ref, P_ref) in enumerate(ref):
        np.testing.assert_allclose(res.s_est[0, k].reshape(-1), x_ref, atol=1e-10)
        np.testing.assert_allclose(block_diag(*res.P[0, k]), P_ref, atol=1e-10)


def test_missing_measurement_is_predict_only(rng):
    s = np.array([[0.5, 2.0, 1.0], [0.4, -2.0, 0.3]])
    P = np.stack([np.diag([0.01, 0.02, 0.03])] * 2)
    R = np.stack([np.diag([1e-4, 1e-4])] * 2)
    y = np.array([[np.nan, np.nan], [-1.9, 0.35]])
    upd = ekf_update(s, P, y, R)
    np.testing.assert_array_equal(upd.s[0], s[0])
    np.testing.assert_allclose(upd.P[0], P[0], atol=1e-15)
    assert upd.nis[0] == 0 and not upd.used[0].any()
    assert not np.allclose(upd.s[1], s[1])


def test_partial_measurement_equals_reduced_update(rng):
    s = np.array([0.5, 2.0, 1.0])
    L = rng.normal(size=(3, 3))
    P = L @ L.T + 0.1 * np.eye(3)
    R = np.array([[1e-3, 2e-4], [2e-4, 2e-3]])
    y = np.array([2.1, np.nan])
    upd = ekf_update(s, P, y, R)
    c = np.array([[0.0, 1.0, 0.0]])
    S = c @ P @ c.T + R[:1, :1]
    K = P @ c.T / S
    np.testing.assert_allclose(upd.s, s + (K * (2.1 - 2.0))[:, 0], atol=1e-14)
    np.testing.assert_allclose(upd.P, P - K @ S @ K.T, atol=1e-14)


def test_wrapped_innovation():
    s = np.array([0.5, np.pi - 0.01, 0.0])
    P = np.diag([0.01, 0.01, 0.01])
    upd = ekf_update(s, P, np.array([-np.pi + 0.01, 0.0]), np.diag([0.01, 0.01]))
    assert abs(upd.innovation[0] - 0.02) < 1e-12
    # the estimate moves across +pi, not all the way round
    assert abs(wrap_angle(upd.s[1] - (np.pi - 0.01)) - 0.01) < 1e-12


def test_joseph_update_keeps_covariance_spd(rng):
    s = np.tile([0.5, 1.0, 0.2], (1000, 1))
    L = rng.normal(size=(1000, 3, 3))
    P = L @ np.swapaxes(L, -1, -2) + 1e-9 * np.eye(3)
    R = np.broadcast_to(np.diag([1e-10, 1e-10]), (1000, 2, 2))
    upd = ekf_update(s, P, rng.normal(size=(1000, 2)), R)
    np.testing.assert_array_equal(upd.P, np.swapaxes(upd.P, -1, -2))
    assert np.linalg.eigvalsh(upd.P).min() > -1e-12


def test_predict_matches_model():
    s = np.array([0.5, 2.0, 1.0])
    P = np.eye(3) * 0.01
    uf, ul = np.array([0.2, 0.1]), np.array([0.3, 0.4])
    sp, Pp = ekf_predict(s, P, uf, ul, 0.1, 0.01, np.eye(3) * 1e-5)
    np.testing.assert_allclose(sp, discrete_transition(s, uf, ul, 0.1, 0.01))
    A = discrete_transition_jacobian(s, uf, ul, 0.1, 0.01)
    np.testing.assert_allclose(Pp, A @ P @ A.T + np.eye(3) * 1e-5)


def test_process_noise_conventions():
    Q = np.diag([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(process_noise_per_step(Q, 0.1, "per-step"), Q)
    np.testing.assert_allclose(process_noise_per_step(Q, 0.1, "of-z"), 0.01 * Q)
    with pytest.raises(ValueError, match="per-step"):
        process_noise_per_step(Q, 0.1, "continuous")


def test_nees_band_paper_values():
    lo, hi = nees_band(15, 6)
    # the paper prints [4.38, 7.87] (upper bound truncated): chi2(90) quantiles / 15
    assert abs(lo - 4.3764) < 1e-4 and abs(hi - 7.8757) < 1e-4
