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


# ---------------------------------------------------------------------------- estimator blocks
#
# The shared estimator blocks (omniform.estimation.blocks, called by both compiled hosts)
# against the numpy filters, the readable reference, at random Gaussians, measurements (with
# missing components and gate refusals) and inputs.

from omniform import compiled  # noqa: E402
from omniform.estimation import blocks as eb  # noqa: E402
from omniform.estimation.ekf import ekf_predict, ekf_update  # noqa: E402
from omniform.estimation.health import nis_gate_thresholds, repair_covariance  # noqa: E402
from omniform.estimation.iekf import IEKF, IEKFParams  # noqa: E402
from omniform.estimation.mp_ekf import MPEKF, MPEKFParams, from_modified_polar, to_modified_polar  # noqa: E402
from omniform.estimation.ukf import UKF, UKFParams  # noqa: E402
from omniform.geometry import wrap_angle  # noqa: E402

_UT = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _upper(P):
    return tuple(float(P[r, c]) for r, c in _UT)


def _full(p):
    P = np.empty((3, 3))
    for (r, c), v in zip(_UT, p):
        P[r, c] = P[c, r] = v
    return P


def _gaussians(n=60, seed=11):
    """Random priors: states, SPD covariances (correlated, scales from 1e-4 to 1), measurements
    near the prediction (some far, for the gate), masks with every pattern, R, Qd and inputs."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        s = np.array([rng.uniform(0.3, 4.0), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)])
        L = rng.normal(size=(3, 3)) * rng.choice([1e-2, 0.1, 0.3])
        P = L @ L.T + 1e-4 * np.eye(3)
        Lr = rng.normal(size=(2, 2)) * 0.05
        R = Lr @ Lr.T + 1e-4 * np.eye(2)
        far = rng.uniform() < 0.2
        y = wrap_angle(s[1:] + rng.normal(size=2) * (1.5 if far else 0.05))
        mask = [(1, 1), (1, 0), (0, 1), (0, 0)][k % 4] if k % 3 == 0 else (1, 1)
        y = np.where(np.array(mask) > 0, y, np.nan)
        Lq = rng.normal(size=(3, 3)) * 1e-2
        Qd = Lq @ Lq.T
        u_f = rng.uniform(-1.0, 1.0, 2)
        u_l = rng.uniform(-1.0, 1.0, 2)
        d = float(rng.choice([0.1, 0.35]))
        force = bool(rng.uniform() < 0.2)
        out.append((s, P, y, R, Qd, u_f, u_l, d, force))
    return out


def _mask(y):
    return (0.0 if math.isnan(y[0]) else 1.0), (0.0 if math.isnan(y[1]) else 1.0)


GATE = nis_gate_thresholds(0.99)


def _R(R):
    return eb.MeasurementCovariance(float(R[0, 0]), float(R[0, 1]), float(R[1, 1]))


def _assert_update(got, upd, s_ref, P_ref, rtol=1e-9, atol=1e-12):
    n0, n1, n2, *p, nis, used, rej = got
    assert bool(rej) == bool(upd.rejected)
    assert used == (0 if upd.rejected else int(upd.used.sum()))
    np.testing.assert_allclose(nis, upd.nis, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose([n0, *wrap_angle(np.array([n1, n2]) - s_ref[1:])], [s_ref[0], 0.0, 0.0],
                               rtol=rtol, atol=atol)
    np.testing.assert_allclose(_full(p), P_ref, rtol=rtol, atol=atol)


def test_ekf_update_block_equals_numpy():
    rejected = 0
    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians():
        m0, m1 = _mask(y)
        upd = ekf_update(s, P, y, R, gate=GATE, force=np.array(force))
        got = eb.ekf_update_block(eb.Gaussian(*s, *_upper(P)), eb.Measurement(y[0], y[1], m0, m1),
                                  _R(R), eb.Gate(GATE[1], GATE[2], force))
        _assert_update(got, upd, upd.s, upd.P)
        rejected += bool(upd.rejected)
        # the scalar host's adaptor: the same numbers through its arrays
        Pa = P.copy()
        o = compiled.update_block(s, Pa, y[0], y[1], m0, m1, R, GATE, force)
        np.testing.assert_allclose(o[0], upd.s[0], rtol=1e-9)
        np.testing.assert_allclose(Pa, upd.P, rtol=1e-9, atol=1e-12)
    assert rejected > 0  # the gate was exercised


def test_ekf_predict_block_equals_numpy():
    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians(seed=12):
        dt = 0.05
        s_ref, P_ref = ekf_predict(s, P, u_f, u_l, d, dt, Qd)
        g = s[1] + s[2]
        out = eb.ekf_predict_block(eb.Gaussian(*s, *_upper(P)), eb.Inputs(*u_f, *u_l, d, dt),
                                   eb.Trig(math.cos(g), math.sin(g), math.cos(s[1]), math.sin(s[1])),
                                   eb.ProcessCovariance(*_upper(Qd)))
        np.testing.assert_allclose(out[:3], s_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(_full(out[3:]), P_ref, rtol=1e-11, atol=1e-14)


def test_ukf_blocks_equal_numpy():
    ukf = UKF(UKFParams(alpha=0.8, beta=2.0, kappa=0.5))
    lam, wm0, wc0, wi = ukf.kernel_params()
    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians(seed=13):
        m0, m1 = _mask(y)
        b, upd = ukf.update(ukf.init(s, P), y, R, gate=GATE, force=np.array(force))
        w = eb.UkfWeights(lam, wm0, wc0, wi)
        got = eb.ukf_update_block(eb.Gaussian(*s, *_upper(P)), eb.Measurement(y[0], y[1], m0, m1),
                                  _R(R), eb.Gate(GATE[1], GATE[2], force), w)
        _assert_update(got, upd, b.s, b.P)
        p = ukf.predict(ukf.init(s, P), u_f, u_l, d, 0.05, Qd)
        out = eb.ukf_predict_block(eb.Gaussian(*s, *_upper(P)), eb.Inputs(*u_f, *u_l, d, 0.05),
                                   eb.ProcessCovariance(*_upper(Qd)), w)
        np.testing.assert_allclose(out[0], p.s[0], rtol=1e-11)
        np.testing.assert_allclose(wrap_angle(np.array(out[1:3]) - p.s[1:]), 0.0, atol=1e-11)
        np.testing.assert_allclose(_full(out[3:]), p.P, rtol=1e-9, atol=1e-13)


def test_iekf_blocks_equal_numpy_and_symbolic():
    """The iterate's pieces against their matrix formulas and the symbolic Jacobian, and the
    scalar host's iterated update (made of them) against :class:`IEKF` after a prediction."""
    sym = lambdified()
    iekf = IEKF(IEKFParams(iterations=6, tolerance=1e-12))
    iters = 0
    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians(seed=14):
        dt = 0.1
        xi = s + np.array([0.05, -0.03, 0.02])
        x0 = s
        t0, t1, t2, *rest = eb.iekf_linearize_block(tuple(xi), eb.Gaussian(*x0, *_upper(P)),
                                                    eb.Inputs(*u_f, *u_l, d, dt), eb.ProcessCovariance(*_upper(Qd)))
        c, a = rest[:6], rest[6:]
        args = (xi[0], xi[1], xi[2], u_f[0], u_f[1], u_l[0], u_l[1], d, dt)
        F = np.asarray(sym["transition_jacobian"](*args), dtype=float)
        np.testing.assert_allclose(a, [F[0, 1], F[0, 2], F[1, 0], F[1, 1], F[1, 2]], rtol=1e-11, atol=1e-12)
        r = x0 - xi
        r[1:] = wrap_angle(r[1:])
        want = np.ravel(sym["transition"](*args)) + F @ r
        np.testing.assert_allclose([t0, *wrap_angle(np.array([t1, t2]) - want[1:])], [want[0], 0, 0], atol=1e-12)
        np.testing.assert_allclose(_full(c), F @ P @ F.T + Qd, rtol=1e-11, atol=1e-14)
        # smoothing back: x0 + P0 F^T P_pred^-1 (o - t)
        o = np.array([t0, t1, t2]) + np.array([0.01, 0.02, -0.01])
        Pp = _full(c)
        sm = eb.iekf_smooth_block(tuple(o), eb.Gaussian(t0, t1, t2, *_upper(Pp)), eb.Gaussian(*x0, *_upper(P)),
                                  tuple(a))
        res = o - np.array([t0, t1, t2])
        res[1:] = wrap_angle(res[1:])
        want = x0 + P @ F.T @ np.linalg.solve(Pp, res)
        np.testing.assert_allclose([sm[0], *wrap_angle(np.array(sm[1:]) - want[1:])], [want[0], 0, 0],
                                   rtol=1e-10, atol=1e-12)
        # the whole update from the kernel state of a prediction
        m0, m1 = _mask(y)
        bel = iekf.predict(iekf.init(s, P), u_f, u_l, d, dt, Qd)
        ref, upd = iekf.update(bel, y, R, gate=GATE, force=np.array(force))
        x, Px = iekf.kernel_state(bel)
        got = compiled.iekf_update(x[None], Px[None], 0, eb.Measurement(y[0], y[1], m0, m1), _R(R),
                                   eb.Gate(GATE[1], GATE[2], force), 6, 1e-12)
        _assert_update(got, upd, ref.s, ref.P, rtol=1e-8, atol=1e-11)
        iters += not upd.rejected and (m0 + m1) > 0
    assert iters > 10


def test_inverse_range_block_equals_numpy_and_the_mp_ekf_update():
    mp = MPEKF(MPEKFParams(max_range=20.0))
    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians(seed=15):
        m, Pm = to_modified_polar(s, P)
        x, p00, p01, p02 = eb.inverse_range_block(s[0], P[0, 0], P[0, 1], P[0, 2])
        np.testing.assert_allclose([x, p00, p01, p02], [m[0], Pm[0, 0], Pm[0, 1], Pm[0, 2]], rtol=1e-14)
        back = eb.inverse_range_block(x, p00, p01, p02)
        s2, P2 = from_modified_polar(m, Pm)
        np.testing.assert_allclose(back, [s2[0], P2[0, 0], P2[0, 1], P2[0, 2]], rtol=1e-14)
        # the scalar host's mp-ekf update: EKF on m, clamp, repair on P_m, back to polar
        m0, m1 = _mask(y)
        bel, upd = mp.update(mp.init(s, P), y, R, gate=GATE, force=np.array(force))
        bel = mp.floor_range(bel, 0.05)
        bel, _ = mp.repair(bel, 1e-12)
        Pp = np.empty((1, 3, 3))
        o = compiled.estimator_update_block(eb.estimator_params(mp), m[None], Pm[None], 0,
                                            eb.Measurement(y[0], y[1], m0, m1), _R(R),
                                            eb.Gate(GATE[1], GATE[2], force), 0.05, 1e-12, Pp)
        Pp = Pp[0]
        assert o[4] == bool(upd.rejected)
        np.testing.assert_allclose(o[0], bel.s[0], rtol=1e-9)
        np.testing.assert_allclose(wrap_angle(np.array(o[1:3]) - bel.s[1:]), 0, atol=1e-11)
        np.testing.assert_allclose(Pp, bel.P, rtol=1e-8, atol=1e-12)


def test_health_blocks_equal_numpy_repair():
    rng = np.random.default_rng(16)
    L = rng.normal(size=(30, 3, 3))
    P = L @ np.swapaxes(L, -1, -2)
    P[3] = np.diag([1.0, -1e-3, 2.0])
    P[7] = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    P[11, 1, 1] = np.inf
    P[12, 0, 0] = 1e-13
    ref, bad = repair_covariance(P, 1e-9)
    assert bad.sum() >= 3
    for i in range(len(P)):
        ok = eb.covariance_ok(*_upper(P[i]), 1e-9)
        assert ok == (not bad[i])
        Q = P[i].copy()
        if not ok:
            eb.lift_eigenvalues(Q, 1e-9)
        # two eigendecompositions agree to a few ulp of the matrix's norm (an infinite entry
        # becomes 1/floor = 1e9 beside entries of order one)
        np.testing.assert_allclose(Q, ref[i], rtol=1e-10, atol=1e-14 * np.abs(ref[i]).max())


@pytest.mark.parametrize("W", [1, 5, 8, 50, 51, 128, 129, 300, 1000])
def test_window_sum_is_numpys_sum(W):
    """The running NIS of the scalar host sums its ring as numpy does (``simulate``'s
    ``nis_ring.sum(axis=-1)``), bit for bit, so the alarm flags are the same."""
    rng = np.random.default_rng(W)
    ring = rng.chisquare(2, size=(40, W)) * rng.choice([1e-3, 1.0, 1e3], size=(40, W))
    ring[rng.uniform(size=ring.shape) < 0.2] = 0.0
    want = ring.sum(axis=-1)
    got = np.array([compiled.window_sum(ring, i, 0, W) for i in range(40)])
    np.testing.assert_array_equal(got, want)
    # a sequential sum differs somewhere: the test can tell the two apart
    if W >= 50:
        seq = np.array([math.fsum([0.0]) + sum(float(v) for v in row) for row in ring])
        assert (seq != want).any()


# ---------------------------------------------------------------------------- control block


@pytest.mark.parametrize("saturated", [False, True])
def test_feedback_linearization_block_equals_numpy(saturated):
    """The compiled law of eqs. (19)-(20) (:mod:`omniform.control.blocks`, called by both hosts)
    against :func:`omniform.control.formation_control`, with and without the reference's rates
    and the saturation, at random estimates (ranges below the floor included)."""
    from omniform.control import ControlGains, formation_control
    from omniform.control.blocks import Limits, feedback_linearization_block

    rng = np.random.default_rng(19)
    v_max, w_max = (0.4, 1.2) if saturated else (None, None)
    for _ in range(200):
        s = np.array([rng.uniform(0.0, 4.0), rng.uniform(-4.0, 4.0), rng.uniform(-4.0, 4.0)])
        des = rng.uniform([0.3, -3.0], [3.0, 3.0])
        des_dot = rng.uniform(-0.5, 0.5, 2) if rng.random() < 0.5 else np.zeros(2)
        k = rng.uniform(0.2, 3.0, 2)
        d = rng.uniform(0.05, 0.5)
        u_l = rng.uniform([-1.0, -2.0], [1.0, 2.0])
        gains = ControlGains(k=k[None], d=np.array([d]), v_max=v_max, omega_max=w_max, rho_min=0.5)
        want = formation_control(s[None], des[None], u_l, gains, s_r_des_dot=des_dot[None])[0]
        g = s[1] + s[2]
        got = feedback_linearization_block(
            s[0], s[1], (des[0], des[1], des_dot[0], des_dot[1]), k[0], k[1], d, u_l[0], u_l[1],
            Limits(0.5, v_max or 0.0, w_max or 0.0, saturated, saturated),
            eb.Trig(math.cos(g), math.sin(g), math.cos(s[1]), math.sin(s[1])))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_nees_and_adjugate_blocks_equal_numpy():
    """The one cofactor block (NEES of both kernels, the IEKF's smoothing) against numpy's
    inverse and :func:`omniform.estimation.consistency.nees`."""
    from omniform.estimation.consistency import nees

    for s, P, y, R, Qd, u_f, u_l, d, force in _gaussians(seed=21):
        *C, det = eb.adjugate3(_upper(P))
        np.testing.assert_allclose(_full(C) / det, np.linalg.inv(P), rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(det, np.linalg.det(P), rtol=1e-10)
        e = np.array([0.1, 0.02, -0.03]) * (1.0 + s[0])
        np.testing.assert_allclose(eb.nees_block(*e, _upper(P)), nees(e, np.zeros(3), P), rtol=1e-9)
