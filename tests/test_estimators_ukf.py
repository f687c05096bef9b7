"""The UKF equals filterpy's UnscentedKalmanFilter on the same model and data."""

import numpy as np
import pytest

from omniform.estimation.ukf import UKF, UKFParams
from omniform.geometry import wrap_angle
from omniform.models.leader_follower import discrete_transition
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

filterpy = pytest.importorskip("filterpy.kalman")


def _residual_x(a, b):
    r = np.asarray(a, dtype=float) - b
    r[1:] = wrap_angle(r[1:])
    return r


def _residual_z(a, b):
    return wrap_angle(np.asarray(a, dtype=float) - b)


def _circ(angles, W):
    return np.arctan2(W @ np.sin(angles), W @ np.cos(angles))


def _x_mean(sigmas, W):
    return np.array([W @ sigmas[:, 0], _circ(sigmas[:, 1], W), _circ(sigmas[:, 2], W)])


def _z_mean(sigmas, W):
    return np.array([_circ(sigmas[:, 0], W), _circ(sigmas[:, 1], W)])


def _state_add(x, dx):
    y = x + dx
    y[1:] = wrap_angle(y[1:])
    return y


@pytest.mark.parametrize("params", [UKFParams(), UKFParams(alpha=0.5, beta=2.0, kappa=1.0)])
def test_ukf_equals_filterpy(params):
    sc = load_scenario("paper-sim", ["duration=6"])
    res = simulate(sc, trials=1, seed=7, bound=False)
    d, dt = 0.1, sc.dt
    Qd = np.diag(sc.estimator.Q_diag[0])
    R = np.diag(sc.estimator.R_diag[0])
    s0 = res.s_est[0, 0, 0]
    P0 = np.diag(sc.estimator.P0_diag[0])

    def fx(x, dt, u_f, u_l):
        y = discrete_transition(x, u_f, u_l, d, dt)
        y[1:] = wrap_angle(y[1:])
        return y

    pts = filterpy.MerweScaledSigmaPoints(3, alpha=params.alpha, beta=params.beta, kappa=params.kappa)
    ref = filterpy.UnscentedKalmanFilter(
        dim_x=3, dim_z=2, dt=dt, hx=lambda x: x[1:3].copy(), fx=fx, points=pts, x_mean_fn=_x_mean,
        z_mean_fn=_z_mean, residual_x=_residual_x, residual_z=_residual_z, state_add=_state_add)
    ref.x, ref.P, ref.Q, ref.R = s0.copy(), P0.copy(), Qd, R
    est = UKF(params)
    belief = est.init(s0, P0)
    for k in range(1, res.t.size):
        u_f, u_l, y = res.u_follower[0, k - 1, 0], res.u_leader[k - 1], res.y[0, k, 0]
        ref.predict(u_f=u_f, u_l=u_l)
        belief = est.predict(belief, u_f, u_l, d, dt, Qd)
        np.testing.assert_allclose(belief.s, ref.x, atol=1e-9)
        np.testing.assert_allclose(belief.P, ref.P, atol=1e-9)
        ref.update(y)
        belief, upd = est.update(belief, y, R)
        np.testing.assert_allclose(wrap_angle(belief.s - ref.x), 0, atol=1e-9)
        np.testing.assert_allclose(belief.P, ref.P, atol=1e-9)
        np.testing.assert_allclose(upd.S, ref.S, atol=1e-9)
