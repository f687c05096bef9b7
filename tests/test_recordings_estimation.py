"""The estimators on a recording's clock: one model with a general clock, checked against the
fixed-period loop, the symbolic model, finite differences and Monte Carlo."""

import numpy as np
import pytest
import sympy as sp

from omniform.estimation.asynchronous import (AsyncOptions, chi2_quantiles, held_input_integral,
                                              input_process_noise, run_pairwise)
from omniform.estimation.registry import registry
from omniform.estimation.initialization import (SightingPrior, _spd_solve, _team_residuals, compose,
                                               mixture_moments)
from omniform.estimation.network import NetworkSteps, network_from_team, network_predict, network_update, polar_from_poses
from omniform.estimation.smoother import odometry_increment, odometry_increments
from omniform.geometry import wrap_angle
from omniform.io import recording_from_result, replay_batch
from omniform.models.bearings import bearing, bearing_jacobians, node_pose, node_pose_jacobian
from omniform.recordings import EventLog, InputStream, Sightings, synthetic_team
from omniform.scenarios import load_scenario
from omniform.simulation import LoopParams, simulate
from omniform.simulation.closed_loop import STREAM_ESTIMATOR, prior_covariance, stream_generators

KINDS = ["ekf", "iekf", "ukf", "mp-ekf", "pf"]


# ---------------------------------------------------------------------------- the model
def test_bearings_against_sympy():
    """node_pose/bearing and their Jacobians equal the symbolic geometry (leader frame)."""
    ra, pa, ba, rb, pb, bb = sp.symbols("ra pa ba rb pb bb", real=True)
    xa, ya, fa = ra * sp.cos(pa), ra * sp.sin(pa), -ba
    xb, yb = rb * sp.cos(pb), rb * sp.sin(pb)
    h = sp.atan2(yb - ya, xb - xa) - fa
    grad = [sp.diff(h, v) for v in (ra, pa, ba, rb, pb, bb)]
    f = sp.lambdify((ra, pa, ba, rb, pb, bb), [h] + grad)
    rng = np.random.default_rng(3)
    for _ in range(20):
        sa = np.array([rng.uniform(0.5, 4), rng.uniform(-3, 3), rng.uniform(-3, 3)])
        sb = np.array([rng.uniform(0.5, 4), rng.uniform(-3, 3), rng.uniform(-3, 3)])
        ref = f(*sa, *sb)
        Pa, Pb = node_pose(sa), node_pose(sb)
        assert abs(wrap_angle(bearing(Pa, Pb) - ref[0])) < 1e-12
        ga, gb = bearing_jacobians(Pa, Pb)
        np.testing.assert_allclose(ga @ node_pose_jacobian(sa), ref[1:4], atol=1e-10)
        np.testing.assert_allclose(gb @ node_pose_jacobian(sb), ref[4:7], atol=1e-10)


def test_team_solver_steps_solve_their_normal_equations():
    """The damped normal equations of the team's Levenberg-Marquardt solved by Cholesky's
    factorisation equal numpy's solve (random positive definite systems of 3 to 15 unknowns,
    badly conditioned ones too); a matrix without a positive pivot gives an all-NaN step."""
    rng = np.random.default_rng(5)
    for m in (3, 6, 9, 15):
        for cond in (1.0, 1e6):
            Q, _ = np.linalg.qr(rng.standard_normal((m, m)))
            M = Q @ np.diag(np.geomspace(1.0, 1.0 / cond, m)) @ Q.T
            r = rng.standard_normal(m)
            want = np.linalg.solve(M, r)
            got = _spd_solve(M.copy(), r)
            assert np.max(np.abs(got - want)) <= 1e-12 * cond * np.max(np.abs(want)), (m, cond)
    indefinite = np.diag([1.0, -1.0, 2.0])
    assert np.isnan(_spd_solve(indefinite, np.ones(3))).all()


def test_one_sided_rows_are_the_bearings():
    """The leader sees psi; the follower sees psi + beta + pi (d = 0)."""
    rng = np.random.default_rng(4)
    s = np.stack([rng.uniform(0.3, 5, 50), rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50)], -1)
    leader = np.zeros((50, 3))
    np.testing.assert_allclose(wrap_angle(bearing(leader, node_pose(s)) - s[:, 1]), 0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(bearing(node_pose(s), leader) - (s[:, 1] + s[:, 2] + np.pi)), 0, atol=1e-12)


def test_input_process_noise_is_G_sigma_G():
    from omniform.models.leader_follower import G_matrix

    s = np.array([1.3, 0.4, -0.8])
    Q = input_process_noise(s, 0.1, [0.02, 0.05], [0.03, 0.04], d=0.1)
    G = G_matrix(s, 0.1)
    np.testing.assert_allclose(Q, 0.1 * G @ np.diag([0.02**2, 0.05**2, 0.03**2, 0.04**2]) @ G.T, atol=1e-15)


def test_held_input_integral_exact():
    t = np.array([0.0, 1.0, 1.5, 4.0])
    v = np.array([1.0, 2.0, 0.5, 3.0])
    I = held_input_integral(t, v, -v, lag=0.25, scale=(2.0, 1.0))
    # from 0.25 on: 1 for 1 s, 2 for 0.5 s, 0.5 for 2.5 s, then 3
    q = np.array([0.0, 0.25, 1.25, 1.75, 4.25, 5.25])
    expect_v = 2.0 * np.array([0, 0, 1.0, 1.0 + 1.0, 1.0 + 1.0 + 1.25, 3.25 + 3.0])
    np.testing.assert_allclose(I(q)[:, 0], expect_v, atol=1e-12)
    np.testing.assert_allclose(I(q)[:, 1], -expect_v / 2.0, atol=1e-12)


def test_chi2_quantiles_closed_form():
    from scipy.stats import chi2

    for p in (0.5, 0.95, 0.999, 0.99999):
        q1, q2 = chi2_quantiles(p)
        assert abs(q1 - chi2.ppf(p, 1)) < 1e-9 and abs(q2 - chi2.ppf(p, 2)) < 1e-9
    with pytest.raises(ValueError):
        chi2_quantiles(1.0)


# ---------------------------------------------------------------------------- the general clock
def _loop_events(rec, sc):
    """The fixed-period loop's inputs and measurements as events: both robots' inputs at every
    sample, and at every sample the leader's view psi and the follower's psi + beta + pi."""
    q = rec.q
    inputs = {1: InputStream(rec.t, rec.u_leader[:, 0], rec.u_leader[:, 1])}
    rows = []
    for j in range(q):
        inputs[j + 2] = InputStream(rec.t, rec.u_follower[:, j, 0], rec.u_follower[:, j, 1])
        psi, beta = rec.y[:, j, 0], rec.y[:, j, 1]
        for k, tk in enumerate(rec.t):
            rows.append((tk, 0, 1, j + 2, psi[k]))
            rows.append((tk, 1, j + 2, 1, wrap_angle(psi[k] + beta[k] + np.pi)))
    rows.sort(key=lambda r: (r[0], r[3] if r[2] == 1 else r[2], r[1]))
    a = np.array(rows)
    sg = Sightings(a[:, 0], a[:, 2].astype(int), a[:, 3].astype(int), a[:, 4], np.full(len(a), np.nan))
    return EventLog(robots=tuple(range(1, q + 2)), inputs=inputs, sightings=sg)


# The particle filter with two followers is left out: the loop draws both followers' particles
# from the trial's one generator, the events one generator per pair, so the draws differ.
@pytest.mark.parametrize("kind, followers", [(k, 1) for k in KINDS] + [(k, 2) for k in KINDS if k != "pf"])
def test_fixed_period_events_equal_the_loop(kind, followers):
    """Events at the loop's period with both angles in every frame give the loop's estimates
    to 1e-9: the same model and estimator with a general clock."""
    sets = ["duration=1.0", f"estimator.kind={kind}"]
    if followers == 1:
        sets += ["followers.s0=[[0.261, 2.183, 1.047]]", "followers.s_des=[[0.3, 2.356]]"]
    sc = load_scenario("paper-sim", sets)
    res = simulate(sc, trials=1)
    rec = recording_from_result(res, 0)
    ref = replay_batch(rec.t, rec.y[None], rec.u_leader[None], rec.u_follower[None], sc)["s_est"][0]
    params = LoopParams.from_scenario(sc)
    s_hat = np.array(sc.followers.s0, dtype=float)
    s_hat[:, 0] *= sc.estimator.initial_range_scale  # the loop's prior s(0|-1), P(0|-1)
    P0 = np.broadcast_to(prior_covariance(sc), (rec.q, 3, 3))
    est = params.estimator
    log = _loop_events(rec, sc)
    T = np.array([[1.0, 0.0], [1.0, 1.0]])  # (psi, beta) -> (psi, psi + beta): the same measurement
    opts = AsyncOptions(step=sc.dt, record_every=sc.dt, d=float(params.d[0]), input_lag=0.0, gate_probability=None,
                        rho_floor=params.rho_floor, eigenvalue_floor=params.eigenvalue_floor)
    pairs = [(1, j + 2) for j in range(rec.q)]
    rngs = stream_generators(sc.seed, [0], STREAM_ESTIMATOR) if est.stochastic else None
    r = run_pairwise(log, pairs, est, opts, rngs=rngs,
                     prior={p: (s_hat[j], P0[j]) for j, p in enumerate(pairs)},
                     process_noise=(params.Qd[0], sc.dt), joint_R=T @ params.R[0] @ T.T)
    got = np.swapaxes(r.s, 0, 1)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)


def test_one_sided_rows_on_the_seam_equal_the_paper_output():
    """(psi, psi + beta) with the transformed R is the paper's (psi, beta) with R, for every estimator."""
    rng = np.random.default_rng(7)
    s = np.stack([rng.uniform(0.5, 3, 6), rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)], -1)[:, None]
    A = rng.normal(size=(6, 1, 3, 3)) * 0.1
    P = A @ np.swapaxes(A, -1, -2) + 0.01 * np.eye(3)
    R = np.diag([1e-3, 2e-3])
    y = wrap_angle(s[..., 1:] + rng.normal(0, 0.03, (6, 1, 2)))
    T = np.array([[1.0, 0.0], [1.0, 1.0]])
    yt = wrap_angle(y @ T.T)
    C = np.broadcast_to(T @ np.array([[0.0, 1, 0], [0, 0, 1]]), (6, 1, 2, 3))
    for kind in KINDS:
        est = registry()[kind]()
        rngs = [np.random.default_rng(i) for i in range(6)] if est.stochastic else None
        b1, u1 = est.update(est.init(s, P, rngs), y, R)
        rngs = [np.random.default_rng(i) for i in range(6)] if est.stochastic else None
        b2, u2 = est.update(est.init(s, P, rngs), yt, T @ R @ T.T, C=C)
        np.testing.assert_allclose(b1.s, b2.s, atol=1e-10, err_msg=kind)
        np.testing.assert_allclose(b1.P, b2.P, atol=1e-10, err_msg=kind)
        np.testing.assert_allclose(u1.nis, u2.nis, atol=1e-8, err_msg=kind)


def test_measurement_rows_may_not_involve_rho():
    est = registry()["ekf"]()
    b = est.init(np.array([[1.0, 0.2, 0.3]]), np.eye(3)[None] * 0.1)
    with pytest.raises(ValueError, match="rho"):
        est.update(b, np.array([[0.2, np.nan]]), np.eye(2) * 1e-3, C=np.array([[[1.0, 1, 0], [0, 0, 1]]]))


# ---------------------------------------------------------------------------- the network
def _random_network(rng, N=4, q=3):
    x = np.stack([rng.uniform(0.5, 4, (N, q)), rng.uniform(-3, 3, (N, q)), rng.uniform(-3, 3, (N, q))], -1)
    A = rng.normal(size=(N, 3 * q, 3 * q)) * 0.1
    P = A @ np.swapaxes(A, -1, -2) + 0.01 * np.eye(3 * q)
    active = rng.uniform(size=(N, q)) > 0.25
    m = np.repeat(active, 3, 1)
    return x, P * m[:, :, None] * m[:, None, :], active


def test_network_compiled_steps_equal_the_numpy_reference():
    rng = np.random.default_rng(11)
    x, P, active = _random_network(rng)
    N, q = active.shape
    uf, ul = rng.normal(0, 0.1, (N, q, 2)), rng.normal(0, 0.1, (N, 2))
    nf, nl = rng.uniform(0.01, 0.05, (N, q, 2)), rng.uniform(0.01, 0.05, (N, 2))
    xr, Pr = network_predict(x, P, active, uf, ul, 0.05, nf, nl)
    st = NetworkSteps(q)
    xk, Pk = x.copy(), P.copy()
    st.predict(xk, Pk, active, uf, ul, 0.05, nf, nl)
    np.testing.assert_allclose(xk, xr, atol=1e-13)
    np.testing.assert_allclose(Pk, Pr, atol=1e-13)
    for it in (1, 4):
        for a, b in ((-1, 0), (1, -1), (0, 2), (2, 1)):
            na, nb = np.full(N, a), np.full(N, b)
            use = np.ones(N, bool)
            for node in (a, b):
                if node >= 0:
                    use &= active[:, node]
            xr, Pr, nis_r, ref_r = network_update(x, P, na, nb, 0.3, 0.05, use, 10.8, it)
            xk, Pk = x.copy(), P.copy()
            nis_k, ref_k = st.update(xk, Pk, na, nb, 0.3, 0.05, use, 10.8, it)
            np.testing.assert_allclose(xk, xr, atol=1e-12)
            np.testing.assert_allclose(Pk, Pr, atol=1e-12)
            np.testing.assert_allclose(nis_k[use], nis_r[use], atol=1e-9)
            assert (ref_k == ref_r).all()


def test_network_predict_matches_monte_carlo():
    """The joint covariance (the leader's input noise shared by every block) against sampled inputs."""
    rng = np.random.default_rng(12)
    q = 2
    x = np.array([[[1.5, 0.7, 0.3], [2.0, -1.2, -0.5]]])
    P = np.zeros((1, 6, 6))
    active = np.ones((1, q), bool)
    uf, ul = np.array([[[0.1, 0.2], [0.08, -0.1]]]), np.array([[0.09, 0.05]])
    nf, nl = np.array([[[0.03, 0.06], [0.02, 0.05]]]), np.array([[0.04, 0.07]])
    dt = 0.05
    _, Pp = network_predict(x, P, active, uf, ul, dt, nf, nl)
    from omniform.models.leader_follower import discrete_transition

    M = 200_000
    e_f = rng.standard_normal((M, q, 2)) * nf[0] / np.sqrt(dt)
    e_l = rng.standard_normal((M, 2)) * nl[0] / np.sqrt(dt)
    xs = discrete_transition(x[0], uf[0] + e_f, (ul[0] + e_l)[:, None, :], 0.0, dt).reshape(M, 6)
    C = np.cov(xs.T)
    # sampling error of a covariance entry ~ sqrt((C_ii C_jj + C_ij^2) / M)
    tol = 5 * np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / M)
    assert np.all(np.abs(Pp[0] - C) <= tol + 1e-12)
    assert abs(Pp[0, 1, 4]) > 10 * tol[1, 4]  # the shared leader noise couples the blocks


def test_polar_from_poses_jacobians():
    rng = np.random.default_rng(13)
    Ti, Tj = rng.normal(size=3), rng.normal(size=3)
    s, Ji, Jj = polar_from_poses(Ti, Tj)
    e = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = e
        np.testing.assert_allclose(wrap_angle(polar_from_poses(Ti + d, Tj)[0] - polar_from_poses(Ti - d, Tj)[0]) / (2 * e),
                                   Ji[:, k], atol=1e-6)
        np.testing.assert_allclose(wrap_angle(polar_from_poses(Ti, Tj + d)[0] - polar_from_poses(Ti, Tj - d)[0]) / (2 * e),
                                   Jj[:, k], atol=1e-6)
    # the network of a team: the pair's covariance through both robots' (body-frame) errors
    poses = np.stack([Ti, Tj])
    cov = np.diag([0.01, 0.02, 0.003, 0.04, 0.01, 0.002])
    x, Pn = network_from_team(poses, cov, 0, [1])
    np.testing.assert_allclose(x[0], s)
    from omniform.estimation.team_poses import _body_to_world

    Bw = _body_to_world(poses)
    J = np.concatenate([Ji @ Bw[0], Jj @ Bw[1]], axis=1)
    np.testing.assert_allclose(Pn, J @ cov @ J.T, atol=1e-14)


def test_team_residual_jacobian_by_finite_differences():
    rng = np.random.default_rng(14)
    R, n = 4, 40
    T = rng.normal(size=(R, 3))
    a = rng.integers(0, R, n)
    b = (a + rng.integers(1, R, n)) % R
    Da, Db, z = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(-3, 3, n)
    f, J = np.empty(n), np.empty((n, 3 * R))
    _team_residuals(T, a, b, Da, Db, z, 0.02, f, J, True)
    Wa, _ = compose(T[a], Da)
    Wb, _ = compose(T[b], Db)
    ref = wrap_angle(z - (np.arctan2(Wb[:, 1] - Wa[:, 1], Wb[:, 0] - Wa[:, 0]) - Wa[:, 2])) / 0.02
    np.testing.assert_allclose(f, ref, atol=1e-9)
    e = 1e-7
    for c in range(3 * R):
        Tp, Tm = T.copy().ravel(), T.copy().ravel()
        Tp[c] += e
        Tm[c] -= e
        fp, fm = np.empty(n), np.empty(n)
        _team_residuals(Tp.reshape(R, 3), a, b, Da, Db, z, 0.02, fp, J.copy(), False)
        _team_residuals(Tm.reshape(R, 3), a, b, Da, Db, z, 0.02, fm, J.copy(), False)
        np.testing.assert_allclose(wrap_angle((fp - fm) * 0.02) / 0.02 / (2 * e), J[:, c], atol=1e-5 * np.abs(J).max())


# ---------------------------------------------------------------------------- odometry and priors
def test_odometry_increment_covariance_matches_monte_carlo():
    rng = np.random.default_rng(15)
    K, dt = 60, 0.05
    t = np.arange(K + 1) * dt
    u = np.stack([rng.uniform(0.05, 0.1, K), rng.uniform(-0.5, 0.5, K)], -1)
    nv, nw, nl = 0.03, 0.06, 0.01
    delta, cov = odometry_increment(t, u, nv, nw, nl)
    M = 40_000
    ev = rng.standard_normal((M, K)) * nv / np.sqrt(dt)
    ew = rng.standard_normal((M, K)) * nw / np.sqrt(dt)
    el = rng.standard_normal((M, K)) * nl / np.sqrt(dt)
    x = np.zeros((M, 3))
    for k in range(K):
        v, w = u[k, 0] + ev[:, k], u[k, 1] + ew[:, k]
        mid = x[:, 2] + 0.5 * w * dt
        x[:, 0] += dt * (v * np.cos(mid) - el[:, k] * np.sin(mid))
        x[:, 1] += dt * (v * np.sin(mid) + el[:, k] * np.cos(mid))
        x[:, 2] += dt * w
    # errors in the end pose's body frame
    ce, se = np.cos(delta[2]), np.sin(delta[2])
    d = x - delta
    body = np.stack([ce * d[:, 0] + se * d[:, 1], -se * d[:, 0] + ce * d[:, 1], d[:, 2]], -1)
    C = np.cov(body.T)
    np.testing.assert_allclose(cov, C, atol=0.05 * np.abs(C).max())
    # all segments at once equal one at a time
    nodes = np.array([0, 7, 8, 30, 60])
    D, Cs = odometry_increments(t, u, nodes, nv, nw, nl)
    for j in range(4):
        d1, c1 = odometry_increment(t[nodes[j]:nodes[j + 1] + 1], u[nodes[j]:nodes[j + 1]], nv, nw, nl)
        np.testing.assert_allclose(D[j], d1, atol=1e-12)
        np.testing.assert_allclose(Cs[j], c1, atol=1e-14)


def test_sighting_prior_covers_every_range_and_heading():
    """The bank's mixture holds any state consistent with the sighting within 3 sigma of some
    hypothesis; the particles spread over the same ranges and headings."""
    rng = np.random.default_rng(16)
    for leader_obs in (True, False):
        pr = SightingPrior(0.4, leader_obs, 0.02, 0.3, 8.0, 6, 8)
        s, P, lw = pr.gaussians()
        assert np.isclose(np.exp(lw).sum(), 1.0)
        for _ in range(200):
            rho, beta = np.exp(rng.uniform(np.log(0.3), np.log(8.0))), rng.uniform(-np.pi, np.pi)
            psi = 0.4 if leader_obs else wrap_angle(0.4 - np.pi - beta)
            d = np.array([rho, psi, beta]) - s
            d[:, 1:] = wrap_angle(d[:, 1:])
            m = np.einsum("hi,hij,hj->h", d, np.linalg.inv(P), d)
            assert m.min() < 11.3  # chi2(3) 0.99
        x = pr.sample(5000, rng)
        assert x[:, 0].min() >= 0.3 and x[:, 0].max() <= 8.0
        h = np.histogram(x[:, 2], bins=8, range=(-np.pi, np.pi))[0]
        assert h.min() > 500  # uniform headings: 625 expected per bin
        if leader_obs:
            assert np.all(np.abs(wrap_angle(x[:, 1] - 0.4)) < 0.1)
        else:
            assert np.all(np.abs(wrap_angle(x[:, 1] + x[:, 2] + np.pi - 0.4)) < 0.1)


def test_mixture_moments_by_hand_and_across_pi():
    s = np.array([[1.0, np.pi - 0.1, 0.0], [3.0, -np.pi + 0.1, 0.0]])
    P = np.stack([np.eye(3) * 0.01] * 2)
    m, C, w = mixture_moments(s, P, np.log([0.5, 0.5]))
    assert np.isclose(m[0], 2.0) and abs(abs(m[1]) - np.pi) < 1e-12
    assert np.isclose(C[0, 0], 0.01 + 1.0) and np.isclose(C[1, 1], 0.01 + 0.01)


# ---------------------------------------------------------------------------- start from the sightings
@pytest.mark.parametrize("kind", KINDS)
def test_every_estimator_starts_from_the_sightings_alone(kind):
    """On a synthetic team with exact inputs, each seam estimator, started at each pair's first
    sighting without truth, ends within 3 sigma of the truth with a range error below 0.5 m."""
    from omniform.recordings import polar_truth

    log = synthetic_team(3, 150, seed=5, t_ref=0.0)
    opts = AsyncOptions(input_lag=0.0)
    est = registry()[kind]() if kind != "pf" else registry()["pf"](registry()["pf"].Params(particles=1500))
    res = run_pairwise(log, [(1, 2), (2, 3)], est, opts)
    assert np.all(np.isfinite(res.started))
    for b, (i, j) in enumerate(res.pairs):
        tr, valid = polar_truth(log, i, j, res.t)
        ok = valid & np.isfinite(res.s[b, :, 0])
        e = res.s[b, ok, 0] - tr[ok, 0]
        sd = np.sqrt(res.P[b, ok, 0, 0])
        late = res.t[ok] > res.t[ok][-1] - 20
        assert np.all(np.isfinite(res.s[b, ok]))
        assert np.mean(np.abs(e[late]) <= 3 * sd[late]) > 0.9
        assert np.sqrt(np.mean(e[late] ** 2)) < 0.5


@pytest.mark.slow
def test_formation_filter_reacquires_a_robot_after_a_hole_in_its_inputs():
    """Robot 2's commands stop for 20 s while it keeps moving (the last one is held across the
    hole): its estimate goes wrong and the gate refuses its sightings; re-acquisition widens its
    covariance and the sightings pull it back, where without it the filter stays sure and wrong."""
    from dataclasses import replace

    from omniform.recordings import polar_truth
    from omniform.recordings.config import load_recording_config
    from omniform.recordings.localize import localize, resolve_pairs

    log = synthetic_team(4, 300, seed=3, t_ref=0.0)
    s = log.inputs[2]
    keep = (s.t < 100) | (s.t > 120)
    bad = replace(log, inputs={**log.inputs, 2: InputStream(s.t[keep], s.v[keep], s.omega[keep])})
    L, F = resolve_pairs(bad)
    result = {}
    for name, sets in (("on", []), ("off", ["gate.reacquire_after=0"])):
        run = localize(bad, L, F, load_recording_config(None, ["inputs.lag=0.0"] + sets))
        f = run.filtered
        cover = []
        for b, (i, j) in enumerate(f.pairs):
            if 2 in (i, j):
                tr, valid = polar_truth(bad, i, j, f.t)
                late = valid & (f.t > 150)
                e = f.s[b, late, 0] - tr[late, 0]
                cover.append(np.mean(np.abs(e) <= 3 * np.sqrt(f.P[b, late, 0, 0])))
                assert np.isfinite(f.s[b, late]).all()
        result[name] = (min(cover), sum(st["restarts"] for st in f.stats))
    assert result["on"][1] > 0 and result["off"][1] == 0
    assert result["on"][0] >= 0.95 > result["off"][0]


def test_formation_starts_with_the_robots_it_can_place():
    """A robot no camera ever sees is left out of the start; the others' formation runs and its
    pairs have no estimate (nothing tells where it is), never a made-up one."""
    from dataclasses import replace

    from omniform.recordings.config import RecordingConfig
    from omniform.recordings.localize import localize, resolve_pairs

    log = synthetic_team(4, 150, seed=1, t_ref=0.0)
    sg = log.sightings
    alone = replace(log, sightings=sg.select((sg.observer != 4) & (sg.target != 4)))
    L, F = resolve_pairs(alone)
    run = localize(alone, L, F, RecordingConfig())
    assert run.filtered.extra["team"] == [1, 2, 3]
    for m in run.metrics:
        if 4 in (m["leader"], m["follower"]):
            assert m["rho_error_rms"] is None and m["sightings"] == 0
        else:
            assert m["rho_error_rms"] is not None and m["rho_within_3sigma"] > 0.9


def test_scaled_network_steps_against_numpy_and_finite_differences():
    from omniform.estimation.network import _predict_kernel_scaled, _update_kernel, network_predict_scaled

    rng = np.random.default_rng(21)
    N, q = 3, 3
    m = 2 * (q + 1)
    n = 3 * q + m
    x, _, active = _random_network(rng, N, q)
    A = rng.normal(size=(N, n, n)) * 0.1
    P = A @ np.swapaxes(A, -1, -2) + 0.01 * np.eye(n)
    for nn in range(N):
        for k in range(q):
            if not active[nn, k]:
                P[nn, 3 * k:3 * k + 3, :] = 0
                P[nn, :, 3 * k:3 * k + 3] = 0
    c = 1 + 0.05 * rng.normal(size=(N, m))
    uf, ul = rng.normal(0, 0.1, (N, q, 2)), rng.normal(0, 0.1, (N, 2))
    nf, nl = rng.uniform(0.01, 0.05, (N, q, 2)), rng.uniform(0.01, 0.05, (N, 2))
    walk = np.array([0.001, 0.002])
    xr, cr, Pr = network_predict_scaled(x, c, P, active, uf, ul, 0.05, nf, nl, walk)
    st = NetworkSteps(q, m)
    xk, ck, Pk = x.copy(), c.copy(), P.copy()
    _predict_kernel_scaled(xk, ck, Pk, active, uf, ul, 0.05, nf, nl, walk, 0.05, st._F, st._M, st._T)
    np.testing.assert_allclose(xk, xr, atol=1e-13)
    np.testing.assert_allclose(Pk, Pr, atol=1e-13)
    # unit scales without their covariance: the blocks are the unscaled prediction
    P1 = P.copy()
    P1[:, 3 * q:, :] = 0
    P1[:, :, 3 * q:] = 0
    xs, _, Ps = network_predict_scaled(x, np.ones((N, m)), P1, active, uf, ul, 0.05, nf, nl, (0.0, 0.0))
    xu, Pu = network_predict(x, P1[:, :3 * q, :3 * q], active, uf, ul, 0.05, nf, nl)
    np.testing.assert_allclose(xs, xu, atol=1e-15)
    np.testing.assert_allclose(Ps[:, :3 * q, :3 * q], Pu, atol=1e-15)
    # the scale columns of the transition Jacobian by finite differences
    e = 1e-6
    for j in range(m):
        cp = c.copy()
        cp[0, j] += e
        x2, _, _ = network_predict_scaled(x, cp, P, active, uf, ul, 0.05, nf, nl, walk)
        E = np.zeros((N, n, n))
        E[0, 3 * q + j, 3 * q + j] = 1.0
        _, _, PE = network_predict_scaled(x, c, E, active, uf, ul, 0.05, nf, nl, (0.0, 0.0))
        np.testing.assert_allclose(PE[0, :3 * q, 3 * q + j], ((x2 - xr)[0]).reshape(-1) / e, atol=1e-8)
    # the update moves the scales through their correlations: the full-state EKF update
    na, nb = np.full(N, 0), np.full(N, -1)
    use = active[:, 0].copy()
    xk, ck, Pk = x.copy(), c.copy(), P.copy()
    nis, refused = np.zeros(N), np.zeros(N, dtype=bool)
    _update_kernel(xk, ck, Pk, na, nb, 0.4, 0.02**2, use, (np.inf, 1, 0.05), (nis, refused),
                   (st._H, st._PH, st._K, st._x0, st._xi, st._M, st._T))
    for nn in np.flatnonzero(use):
        from omniform.estimation.network import _measure

        h, Hb = _measure(x[nn:nn + 1], na[nn:nn + 1], nb[nn:nn + 1])
        Hf = np.concatenate([Hb[0], np.zeros(m)])
        S = Hf @ P[nn] @ Hf + 0.02**2
        K = P[nn] @ Hf / S
        full = np.concatenate([x[nn].ravel(), c[nn]]) + K * wrap_angle(0.4 - h[0])
        np.testing.assert_allclose(ck[nn], full[3 * q:], atol=1e-12)
        IKH = np.eye(n) - np.outer(K, Hf)
        np.testing.assert_allclose(Pk[nn], IKH @ P[nn] @ IKH.T + 0.02**2 * np.outer(K, K), atol=1e-12)


@pytest.mark.slow
def test_online_input_scales_recover_overstated_turn_rates():
    """Robots that turn 15 % less than commanded: the formation filter with the scales as states
    finds k_omega = 0.85 and keeps its covariance honest, where the filter without them does not."""
    from omniform.recordings.config import load_recording_config
    from omniform.recordings.localize import localize, resolve_pairs

    log = synthetic_team(4, 300, seed=4, t_ref=0.0, scale=(1.0, 0.85))
    L, F = resolve_pairs(log)
    plain = localize(log, L, F, load_recording_config(None, ["inputs.lag=0.0"]))
    est = localize(log, L, F, load_recording_config(None, ["inputs.lag=0.0", "network.estimate_scale=true"]))
    for r, (kv, kw) in est.filtered.extra["input_scale"].items():
        assert abs(kw - 0.85) < 0.03, (r, kw)
        assert abs(kv - 1.0) < 0.1, (r, kv)  # a common velocity scale is not observable: it stays near its prior
    cover = lambda run: min(m["rho_within_3sigma"] for m in run.metrics)  # noqa: E731
    assert cover(est) >= 0.95 > cover(plain)
