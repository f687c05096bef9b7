"""The replay runs the simulation's own EKF steps with the recorded commands."""

import numpy as np
import pytest
from dataclasses import replace

from omniform.estimation import ekf_predict, ekf_update, process_noise_per_step
from omniform.io import recording_from_result, replay, replay_batch
from omniform.robot import FormationNode
from omniform.scenarios import load_scenario
from omniform.simulation import LoopParams, simulate
from omniform.simulation.closed_loop import initial_state


@pytest.fixture(scope="module")
def sim():
    sc = load_scenario("paper-sim", ["duration=1.5"])
    return sc, simulate(sc, trials=3)


def _reference(sc, t, y, u_l, u_f):
    """The EKF written out step by step with the pure functions, follower by follower."""
    params = LoopParams.from_scenario(sc)
    _, _, prior = initial_state(sc, params, 1)
    K, q = y.shape[:2]
    s, P = prior.s[0].copy(), prior.P[0].copy()
    out_s, out_P = np.empty((K, q, 3)), np.empty((K, q, 3, 3))
    Q = np.stack([np.diag(r) for r in sc.per_follower(sc.estimator.Q_diag)])
    for k in range(K):
        for i in range(q):
            upd = ekf_update(s[i], P[i], y[k, i], params.R[i])
            out_s[k, i], out_P[k, i] = upd.s, upd.P
            if k + 1 < K:
                dt = t[k + 1] - t[k]
                Qd = process_noise_per_step(Q[i], dt, sc.estimator.process_noise_convention)
                s[i], P[i] = ekf_predict(upd.s, upd.P, u_f[k, i], u_l[k], params.d[i], dt, Qd)
    return out_s, out_P


def test_replay_uses_recorded_commands_not_recomputed_ones(sim):
    sc, res = sim
    rec = recording_from_result(res, 1)
    # Commands that the controller would not give: the replay must predict with these.
    rng = np.random.default_rng(3)
    u_f = rec.u_follower + 0.05 * rng.standard_normal(rec.u_follower.shape)
    rec2 = replace(rec, u_follower=u_f, s_est=None, P=None)
    out = replay(rec2, sc)
    ref_s, ref_P = _reference(sc, rec.t, rec.y, rec.u_leader, u_f)
    np.testing.assert_allclose(out.s_est, ref_s, atol=1e-12)
    np.testing.assert_allclose(out.P, ref_P, atol=1e-12)
    assert np.max(np.abs(out.u_follower_controller - u_f)) > 1e-3
    # and with the true commands it reproduces the online run
    np.testing.assert_allclose(replay(rec, sc).s_est, res.s_est[1], atol=1e-12)


def test_replay_matches_formation_node_on_our_own_loop(sim):
    sc, res = sim
    rec = recording_from_result(res, 0)
    node = FormationNode.from_scenario(sc)
    s_node = np.stack([node.step(rec.y[k], rec.u_leader[k]).s for k in range(rec.K)])
    np.testing.assert_allclose(replay(rec, sc).s_est, s_node, atol=1e-12)


def test_batched_replay_equals_one_at_a_time(sim):
    sc, res = sim
    recs = [recording_from_result(res, i) for i in range(3)]
    out = replay_batch(recs[0].t, np.stack([r.y for r in recs]), np.stack([r.u_leader for r in recs]),
                       np.stack([r.u_follower for r in recs]), sc)
    for i, r in enumerate(recs):
        np.testing.assert_allclose(out["s_est"][i], replay(r, sc).s_est, atol=1e-13)


def test_non_uniform_sampling_uses_each_interval(sim):
    sc, res = sim
    rec = recording_from_result(res, 0)
    rng = np.random.default_rng(0)
    t = np.concatenate([[0.0], np.cumsum(sc.dt * (1 + 0.3 * rng.uniform(-1, 1, rec.K - 1)))])
    rec2 = replace(rec, t=t)
    for conv in ("per-step", "of-z"):
        sc2 = load_scenario("paper-sim", ["duration=1.5", f"estimator.process_noise_convention={conv}"])
        out = replay(rec2, sc2)
        assert not out.uniform_dt
        ref_s, ref_P = _reference(sc2, t, rec.y, rec.u_leader, rec.u_follower)
        np.testing.assert_allclose(out.s_est, ref_s, atol=1e-12)
        np.testing.assert_allclose(out.P, ref_P, atol=1e-12)


def test_summary_tracts_follow_the_recorded_leader_input():
    sc = load_scenario("paper-sim", ["duration=10"])
    res = simulate(sc, trials=1)
    out = replay(recording_from_result(res, 0), sc)
    tracts = out.summary()["tracts"]
    assert [t["kind"] for t in tracts] == ["straight", "arc"]
    assert tracts[0]["t1"] == pytest.approx(6.0) and tracts[1]["t0"] == pytest.approx(6.01)
    # observability: |det J| on the arc well above the straight tract (omega_L / rho ~ 1.3)
    assert tracts[1]["det_j_median_abs"] > 5 * tracts[0]["det_j_median_abs"]
