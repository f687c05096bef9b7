"""Every estimator on the seam passes the same table: batched over (trials, followers) equals
a loop over blocks (over trials for the particle filter, whose draws are per trial), missing
components and the gate behave, and the polar moments are what downstream reads."""

import numpy as np
import pytest

from omniform.estimation.registry import registry
from omniform.estimation.ekf import EKF
from omniform.estimation.health import nis_gate_thresholds
from omniform.estimation.iekf import IEKF, IEKFParams
from omniform.estimation.pf import PFParams
from omniform.scenarios import load_scenario
from omniform.simulation.params import LoopParams

KINDS = sorted(registry())


def _make(kind):
    est = registry()[kind]()
    if kind == "pf":
        est = type(est)(PFParams(particles=64))
    return est


def _data(rng, N=3, q=2, K=6):
    sc = load_scenario("paper-sim")
    p = LoopParams.from_scenario(sc)
    s = np.broadcast_to(np.asarray(sc.followers.s0), (N, q, 3)).copy()
    s[..., 0] *= 1.3
    P = np.broadcast_to(np.diag([1e-2, 1.1e-2, 1.1e-2]), (N, q, 3, 3)).copy()
    y = np.asarray(sc.followers.s0)[:, 1:] + 0.01 * rng.standard_normal((K, N, q, 2))
    y[2, 1, 0, 1] = np.nan
    y[3, 0, 1, :] = np.nan
    y[4, 2, 1, 0] += 0.5  # an outlier for the gate
    u_f = 0.3 + 0.05 * rng.standard_normal((K, N, q, 2))
    u_l = np.broadcast_to([0.3, 0.2], (N, 1, 2))
    return p, s, P, y, u_f, u_l


def _run(est, p, s, P, y, u_f, u_l, rngs=None, j=None):
    R, d, Qd = (p.R, p.d, p.Qd) if j is None else (p.R[j], p.d[j], p.Qd[j])
    b = est.init(s, P, rngs)
    out = []
    gate = nis_gate_thresholds(0.999)
    for k in range(y.shape[0]):
        b, upd = est.update(b, y[k], R, gate=gate)
        out.append((b.s, b.P, upd.nis, upd.rejected))
        b = est.predict(b, u_f[k], u_l, d, p.dt, Qd)
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_batched_equals_loop(kind, rng):
    p, s, P, y, u_f, u_l = _data(rng)
    est = _make(kind)
    if est.stochastic:
        def gens():
            return [np.random.default_rng(100 + i) for i in range(3)]
        full = _run(est, p, s, P, y, u_f, u_l, gens())
        for i in range(3):
            one = _run(est, p, s[i:i + 1], P[i:i + 1], y[:, i:i + 1], u_f[:, i:i + 1], u_l[i:i + 1], [gens()[i]])
            for a, b in zip(full, one):
                for x, z in zip(a, b):
                    np.testing.assert_allclose(x[i], z[0], rtol=1e-10, atol=1e-12)
        return
    full = _run(est, p, s, P, y, u_f, u_l)
    for i in range(3):
        for j in range(2):
            one = _run(est, p, s[i, j], P[i, j], y[:, i, j], u_f[:, i, j], u_l[i, 0], j=j)
            for a, b in zip(full, one):
                for x, z in zip(a, b):
                    np.testing.assert_allclose(x[i, j], z, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_moments_are_finite_covariances_and_gate_refuses_the_outlier(kind, rng):
    p, s, P, y, u_f, u_l = _data(rng)
    est = _make(kind)
    rngs = [np.random.default_rng(i) for i in range(3)] if est.stochastic else None
    out = _run(est, p, s, P, y, u_f, u_l, rngs)
    for s_k, P_k, nis, rej in out:
        assert np.all(np.isfinite(s_k)) and np.all(np.linalg.eigvalsh(P_k) > 0)
        np.testing.assert_allclose(P_k, np.swapaxes(P_k, -1, -2), atol=1e-15)
        assert np.all(np.abs(s_k[..., 1:]) <= np.pi)
    assert out[4][3][2, 1]  # the outlier at step 4, trial 2, follower 2
    assert out[3][2][0, 1] == 0.0  # both components missing: no innovation


def test_iekf_with_one_iteration_is_the_ekf(rng):
    p, s, P, y, u_f, u_l = _data(rng)
    a = _run(IEKF(IEKFParams(iterations=1)), p, s, P, y, u_f, u_l)
    b = _run(EKF(), p, s, P, y, u_f, u_l)
    for x, z in zip(a, b):
        for u, v in zip(x, z):
            np.testing.assert_array_equal(u, v)
    c = _run(IEKF(IEKFParams(iterations=5)), p, s, P, y, u_f, u_l)
    assert np.abs(c[-1][0] - b[-1][0]).max() > 1e-8  # the relinearisation does something
