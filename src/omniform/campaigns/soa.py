"""Structure-of-arrays campaign kernel: trials innermost, every angle-sensor feature compiled.

The reference loop :func:`omniform.simulation.simulate` with the noisy-angle sensor, written so
that a whole follower-step is one loop over trials that the compiler vectorises. Every state
is an array whose last axis is the trial ("lane"): poses ``(q, 3, B)``, estimates ``(q, 3, B)``,
covariances as their six symmetric entries ``(q, 6, B)`` (``00, 01, 02, 11, 12, 22``), health
bookkeeping ``(q, B)``. Wraps, clamps, the gate and the fault logic are selects, not branches;
``sin``, ``cos``, ``atan2`` and ``log`` are the polynomial versions of
:mod:`omniform.campaigns.vmath`.

The loop is composed of blocks, each an inlined function of one lane's scalars, so that another
sensor, estimator or controller is a new block, not a new kernel:

* :func:`angle_sensor_block` -- true polar state and view angles (eq. 3) plus noise;
* :func:`fault_block` -- :class:`omniform.sensing.faults.FaultInjector` (outliers, spurious
  blobs, dropped frames, lost blobs);
* :func:`ekf_update_block` -- masked EKF update, wrapped innovations, Joseph form, NIS gate
  (:func:`omniform.estimation.ekf_update`);
* :func:`health_block` -- range floor, lost-follower timeout, running-NIS alarm, covariance
  check (:func:`omniform.simulation.closed_loop_update`); the rare repair (an eigenvalue lift)
  runs after the loop on the lanes that need it;
* :func:`feedback_linearization_block` -- eqs. (19)-(20) with saturation;
* :func:`ekf_predict_block` -- Sec. III-E;
* :func:`unicycle_block`, :func:`truth_noise_block` -- the exact arc (eq. 1) and the truth's
  optional process noise.

:data:`BLOCKS` declares what the kernel implements; :func:`soa_refusal` says why a scenario
needs another kernel. Noise comes either from the trials' numpy streams (``rng="exact"``, the
numbers of ``simulate``) or in place from the counter-based generator of
:mod:`omniform.campaigns.rng` (``rng="counter"``, the default). Trial blocks run on numba's
threads; each trial's arithmetic is the same whatever the thread count or batch size.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from ..estimation.base import Capabilities
from . import rng as crng
from .vmath import vatan2, vsincos, vwrap

__all__ = ["BLOCKS", "soa_refusal", "run_soa_batch", "RNG_MODES", "LANES", "HEALTH_COUNTS"]

_JIT = dict(cache=True, error_model="numpy", inline="always")
_PI = math.pi
_TWO_PI = 2.0 * math.pi

#: What the kernel implements, by component: a scenario naming anything else runs elsewhere.
BLOCKS = {
    "sensor": ("angles",),
    "estimator": ("ekf",),
    "controller": ("paper",),
}
#: Loop features the kernel implements around its blocks (every one of
#: :class:`omniform.estimation.base.Capabilities`).
CAPABILITIES = Capabilities(gating=True, covariance_repair=True, lost_follower=True,
                            missing_measurements=True, range_floor=True)
#: Noise modes: counter-based numbers drawn in place, or the trials' numpy streams.
RNG_MODES = ("counter", "exact")
#: Trials per thread task (a multiple of the widest vector).
LANES = 64
#: Per-trial health counts (follower-steps) reported by the kernel.
HEALTH_COUNTS = ("rejected", "lost", "diverging", "repaired")

# indices of the health / fault parameter vector
_H_LOST_TIMEOUT, _H_STOP_LOST, _H_EIG_FLOOR, _H_P_OUT, _H_SIG_OUT, _H_P_SP, _H_P_DROP = range(7)
# scratch rows (per lane) between the two loops of a follower-step
(_X_RHO, _X_PSI, _X_BETA, _X_CPT, _X_SPT, _X_CGT, _X_SGT, _X_CF, _X_SF, _X_FX, _X_FY, _X_FTH,
 _X_S0, _X_S1, _X_S2, _X_P00, _X_P01, _X_P02, _X_P11, _X_P12, _X_P22, _X_BAD, _X_LOST,
 _X_VF, _X_WF, _X_DJ, _X_XI, _X_PSIM, _X_ETA, _X_M0, _X_M1, _X_SIZE) = range(32)


def soa_refusal(sc) -> str | None:
    """Why the structure-of-arrays kernel cannot run ``sc`` (``None`` if it can).

    Derived from declarations: the components the scenario names against :data:`BLOCKS`, then
    the loop features it turns on against :data:`CAPABILITIES`
    (:func:`omniform.estimation.base.refusal`).
    """
    from ..estimation.base import make_estimator, refusal

    named = {
        "sensor": sc.sensor.kind,
        "estimator": getattr(sc.estimator, "kind", "ekf"),
        "controller": sc.controller.kind,
    }
    for comp, kind in named.items():
        if kind not in BLOCKS[comp]:
            return (f"the vectorised kernel has no {comp} block {kind!r} "
                    f"(it has {', '.join(BLOCKS[comp])})")
    if sc.controller.safety_distance is not None:
        return "the vectorised kernel has no safety filter (controller.safety_distance)"
    est = make_estimator(sc.estimator)
    if est.compiled is None:
        return (f"estimator.kind={est.kind} has no compiled path for campaigns; "
                "use `omniform simulate --trials N`")
    return refusal(sc, CAPABILITIES, "the vectorised kernel")


# ---------------------------------------------------------------------------- blocks


@nb.njit(**_JIT)
def angle_sensor_block(fx, fy, fth, lx, ly, lth, cl, sl, d):
    """True polar state ``(rho, psi, beta)``, their trigonometric values and the true view
    angles ``(xi, psi, eta)`` of one follower (eq. 3; ``theta_F + eta = theta_L + xi + pi``).

    Returns ``rho, psi, beta, cos psi, sin psi, cf, sf, xi, eta``.
    """
    sf, cf = vsincos(fth)
    ddx = fx + d * cf - lx
    ddy = fy + d * sf - ly
    bx = cl * ddx + sl * ddy
    by = -sl * ddx + cl * ddy
    rho = math.sqrt(bx * bx + by * by)
    psi = vatan2(by, bx)
    beta = vwrap(lth - fth)
    xi = vwrap(vatan2(fy - ly, fx - lx) - lth)
    eta = vwrap(xi + beta + _PI)
    return rho, psi, beta, bx / rho, by / rho, cf, sf, xi, eta


@nb.njit(**_JIT)
def fault_block(ang, u_out, n_out, u_sp, u_sp_val, p_out, sig_out, p_sp):
    """Outlier then spurious-blob replacement of one view angle (as ``FaultInjector``)."""
    ang = vwrap(ang + sig_out * n_out) if u_out < p_out else ang
    return vwrap(_TWO_PI * u_sp_val - _PI) if u_sp < p_sp else ang


@nb.njit(**_JIT)
def ekf_update_block(s0, s1, s2, p00, p01, p02, p11, p12, p22, y0, y1, m0, m1,
                     R00, R01, R11, gate1, gate2, force):
    """Masked EKF update with ``y = (psi, beta) = C s + v`` (eq. 16), Joseph form.

    ``m0, m1`` in {0, 1} mark present components; ``gate1, gate2`` are the NIS thresholds for
    one and two components (``inf``: no gate); ``force`` bypasses the gate.

    Returns the posterior ``(s0, s1, s2, p00, p01, p02, p11, p12, p22)``, the NIS, the number of
    components used and whether the gate refused the measurement.
    """
    R00e = R00 * m0 + (1.0 - m0)
    R01e = R01 * m0 * m1
    R11e = R11 * m1 + (1.0 - m1)
    S00 = m0 * p11 * m0 + R00e
    S01 = m0 * p12 * m1 + R01e
    S11 = m1 * p22 * m1 + R11e
    det = S00 * S11 - S01 * S01
    i00 = S11 / det
    i01 = -S01 / det
    i11 = S00 / det
    nu0 = vwrap((y0 if m0 > 0.0 else 0.0) - s1) * m0
    nu1 = vwrap((y1 if m1 > 0.0 else 0.0) - s2) * m1
    nis = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i01 * nu0 + i11 * nu1)
    n_used = m0 + m1
    thr = gate2 if n_used > 1.5 else gate1
    rejected = (n_used > 0.5) & (nis > thr) & (not force)
    # K = P C^T S^-1, C selecting (psi, beta) of the present components
    a00 = p01 * m0
    a01 = p02 * m1
    a10 = p11 * m0
    a11 = p12 * m1
    a20 = p12 * m0
    a21 = p22 * m1
    K00 = a00 * i00 + a01 * i01
    K01 = a00 * i01 + a01 * i11
    K10 = a10 * i00 + a11 * i01
    K11 = a10 * i01 + a11 * i11
    K20 = a20 * i00 + a21 * i01
    K21 = a20 * i01 + a21 * i11
    n0 = s0 + (K00 * nu0 + K01 * nu1)
    n1 = vwrap(s1 + (K10 * nu0 + K11 * nu1))
    n2 = vwrap(s2 + (K20 * nu0 + K21 * nu1))
    # T = (I - K C) P, then (I - K C) P (I - K C)^T + K R K^T (upper triangle)
    k00 = K00 * m0
    k01 = K01 * m1
    k10 = K10 * m0
    k11 = K11 * m1
    k20 = K20 * m0
    k21 = K21 * m1
    T00 = p00 - k00 * p01 - k01 * p02
    T01 = p01 - k00 * p11 - k01 * p12
    T02 = p02 - k00 * p12 - k01 * p22
    T10 = p01 - k10 * p01 - k11 * p02
    T11 = p11 - k10 * p11 - k11 * p12
    T12 = p12 - k10 * p12 - k11 * p22
    T20 = p02 - k20 * p01 - k21 * p02
    T21 = p12 - k20 * p11 - k21 * p12
    T22 = p22 - k20 * p12 - k21 * p22
    r00 = K00 * R00e + K01 * R01e
    r01 = K00 * R01e + K01 * R11e
    r10 = K10 * R00e + K11 * R01e
    r11 = K10 * R01e + K11 * R11e
    r20 = K20 * R00e + K21 * R01e
    r21 = K20 * R01e + K21 * R11e
    q00 = T00 - T01 * k00 - T02 * k01 + r00 * K00 + r01 * K01
    q01 = T01 - T01 * k10 - T02 * k11 + r00 * K10 + r01 * K11
    q02 = T02 - T01 * k20 - T02 * k21 + r00 * K20 + r01 * K21
    q11 = T11 - T11 * k10 - T12 * k11 + r10 * K10 + r11 * K11
    q12 = T12 - T11 * k20 - T12 * k21 + r10 * K20 + r11 * K21
    q22 = T22 - T21 * k20 - T22 * k21 + r20 * K20 + r21 * K21
    # a refused measurement leaves the (wrapped) prior
    n0 = s0 if rejected else n0
    n1 = vwrap(s1) if rejected else n1
    n2 = vwrap(s2) if rejected else n2
    q00 = p00 if rejected else q00
    q01 = p01 if rejected else q01
    q02 = p02 if rejected else q02
    q11 = p11 if rejected else q11
    q12 = p12 if rejected else q12
    q22 = p22 if rejected else q22
    used = 0.0 if rejected else n_used
    return n0, n1, n2, q00, q01, q02, q11, q12, q22, nis, used, rejected


@nb.njit(**_JIT)
def covariance_ok(p00, p01, p02, p11, p12, p22, floor):
    """Sylvester's criterion with the floor's powers, and finiteness (no repair needed)."""
    m2 = p00 * p11 - p01 * p01
    m3 = p00 * (p11 * p22 - p12 * p12) - p01 * (p01 * p22 - p12 * p02) + p02 * (p01 * p12 - p11 * p02)
    fin = ((abs(p00) < np.inf) & (abs(p01) < np.inf) & (abs(p02) < np.inf)
           & (abs(p11) < np.inf) & (abs(p12) < np.inf) & (abs(p22) < np.inf))
    return fin & (p00 > floor) & (m2 > floor * floor) & (m3 > floor * floor * floor)


@nb.njit(**_JIT)
def feedback_linearization_block(s0, s1, s2, rho_des, psi_des, k1, k2, d, vl, wl,
                                 rho_min, v_max, w_max, sat_v, sat_w):
    """Feedback-linearizing control (eqs. 19-20) on the estimate, with saturation.

    Returns ``(v_F, omega_F, cos g, sin g, cos psi, sin psi)`` (reused by the prediction).
    """
    rho_c = s0 if s0 > rho_min else rho_min
    sg, cg = vsincos(s1 + s2)
    sp, cp = vsincos(s1)
    w_rho = -k1 * (rho_c - rho_des) + vl * cp
    w_psi = -k2 * vwrap(s1 - psi_des) - vl * sp / rho_c + wl
    vf = cg * w_rho - rho_c * sg * w_psi
    wf = (sg * w_rho + rho_c * cg * w_psi) / d
    vf = min(max(vf, -v_max), v_max) if sat_v else vf
    wf = min(max(wf, -w_max), w_max) if sat_w else wf
    return vf, wf, cg, sg, cp, sp


@nb.njit(**_JIT)
def ekf_predict_block(s0, s1, s2, p00, p01, p02, p11, p12, p22, vf, wf, vl, wl, d, dt,
                      cg, sg, cp, sp, Q00, Q01, Q02, Q11, Q12, Q22):
    """EKF prediction through the Euler model (Sec. III-E): ``s(k+1|k)`` and ``A P A^T + Qd``."""
    a = -vf * sg + d * wf * cg
    bb = -vf * cg - d * wf * sg
    num = a + vl * sp
    rho_dot = vf * cg + d * wf * sg - vl * cp
    psi_dot = num / s0 - wl
    a01 = dt * num
    a02 = dt * a
    a10 = dt * (-num / (s0 * s0))
    a11 = 1.0 + dt * ((bb + vl * cp) / s0)
    a12 = dt * (bb / s0)
    # T = A P (rows), then T A^T
    T00 = p00 + a01 * p01 + a02 * p02
    T01 = p01 + a01 * p11 + a02 * p12
    T02 = p02 + a01 * p12 + a02 * p22
    T10 = a10 * p00 + a11 * p01 + a12 * p02
    T11 = a10 * p01 + a11 * p11 + a12 * p12
    T12 = a10 * p02 + a11 * p12 + a12 * p22
    o00 = T00 + a01 * T01 + a02 * T02 + Q00
    o01 = a10 * T00 + a11 * T01 + a12 * T02 + Q01
    o02 = T02 + Q02
    o11 = a10 * T10 + a11 * T11 + a12 * T12 + Q11
    o12 = T12 + Q12
    o22 = p22 + Q22
    return (s0 + dt * rho_dot, vwrap(s1 + dt * psi_dot), vwrap(s2 + dt * (wl - wf)),
            o00, o01, o02, o11, o12, o22)


@nb.njit(**_JIT)
def unicycle_block(x, y, th, cth, sth, v, w, dt):
    """Exact arc of a unicycle over ``dt`` (eq. 1), from ``cos, sin`` of the heading."""
    dth = w * dt
    h = 0.5 * dth
    sh, ch = vsincos(h)
    chord = v * dt * (sh / h if h != 0.0 else 1.0)
    return x + chord * (cth * ch - sth * sh), y + chord * (sth * ch + cth * sh), vwrap(th + dth)


@nb.njit(**_JIT)
def truth_noise_block(fx, fy, fth, lx, ly, lth, cl, sl, d, w0, w1, w2):
    """Perturb the true polar state by ``w`` (already ``chol(Qd) @ n``), rebuild the pose."""
    sf, cf = vsincos(fth)
    px = fx + d * cf - lx
    py = fy + d * sf - ly
    bx = cl * px + sl * py
    by = -sl * px + cl * py
    r = math.sqrt(bx * bx + by * by) + w0
    p = vatan2(by, bx) + w1
    b = vwrap(lth - fth) + w2
    thf = lth - b
    sa, ca = vsincos(lth + p)
    st, ct = vsincos(thf)
    return lx + r * ca - d * ct, ly + r * sa - d * st, vwrap(thf)


# ---------------------------------------------------------------------------- kernel


@nb.njit(**_JIT)
def three_normals(noise, seed, trial, k, stream, i, c, b):
    """Standard normals of channels 0-2 of follower ``i`` at step ``k``: from ``noise``
    (C, q, 3, B) at chunk step ``c`` and lane ``b`` (exact mode), or drawn in place from the
    counter-based generator when ``noise`` is ``None``."""
    if noise is None:
        z0, z1 = crng.normal_pair(seed, trial, k, stream, i, 0)
        z2, _z3 = crng.normal_pair(seed, trial, k, stream, i, 1)
        return z0, z1, z2
    return noise[c, i, 0, b], noise[c, i, 1, b], noise[c, i, 2, b]


@nb.njit(cache=True, error_model="numpy")
def _repair_lane(X, b, floor):
    """Lift the eigenvalues of the posterior covariance of lane ``b`` of scratch ``X``."""
    P = np.empty((3, 3))
    idx = ((_X_P00, _X_P01, _X_P02), (_X_P01, _X_P11, _X_P12), (_X_P02, _X_P12, _X_P22))
    for r in range(3):
        for c in range(3):
            v = X[idx[r][c], b]
            if math.isnan(v):
                v = floor
            elif math.isinf(v):
                v = 1.0 / floor if v > 0 else 0.0
            P[r, c] = v
    w, V = np.linalg.eigh(P)
    for j in range(3):
        w[j] = max(w[j], floor)
    for r in range(3):
        for c in range(r, 3):
            acc = 0.0
            for j in range(3):
                acc += V[r, j] * w[j] * V[c, j]
            X[idx[r][c], b] = acc


@nb.njit(cache=True, error_model="numpy", nogil=True)
def soa_chunk(
    blk0, blk1, k0, C, K_total, seed, trials, u_leader, LT, seg_of_step,
    F, S, P, unseen, nis_ring, dof_ring, nis_run, dof_run,
    d, Qd, R, s_des, gains, fpar, hpar, gate, nis_alarm, blob,
    meas_noise, proc_chol, proc_noise, fault_u, fault_n, has_proc, faults_on,
    acc_rho, acc_form, acc_nees, final_sq, health, nees_lane, det_chunk, acc_loop, min_dist, u_prev,
    rec_every, rec_s_true, rec_s_est, rec_P, rec_u, rec_follower, scratch,
):
    """Advance the lane blocks ``blk0 .. blk1 - 1`` (:data:`LANES` lanes each; trials
    ``trials``) by steps ``k0 .. k0 + C - 1``. Blocks share nothing, so threads may run
    disjoint ranges of blocks at once (the function releases the GIL).

    State (updated in place, lanes last): follower poses ``F`` (q, 3, B); EKF prior ``S``
    (q, 3, B) and ``P`` (q, 6, B); health ``unseen``, ``nis_run``, ``dof_run`` (q, B) and the
    rings ``nis_ring``, ``dof_ring`` (q, W, B). ``LT`` (K, 5) is the leader's
    ``x, y, theta, cos theta, sin theta`` at every step (the same in every trial).

    Noise: ``meas_noise`` (C, q, 3, B) standard normals, or ``None`` to draw them in place
    from the counter-based generator keyed by ``seed`` and each lane's trial number; likewise
    ``proc_noise`` (with ``proc_chol`` (q, 3, 3), ``None`` for a noise-free truth) and
    ``fault_u`` (C, 4, q, 3, B), ``fault_n`` (C, q, 3, B) when ``faults_on``. The four noise inputs are all ``None`` (counter mode) or all
    arrays (exact mode; empty when the feature is off), so that the kernel compiles twice;
    ``has_proc`` and ``faults_on`` switch the truth's process noise and the faults. ``gate`` (3,) (``inf``: none); ``blob`` (K, q) marks lost-blob windows.

    Outputs, accumulated: ``acc_rho``, ``acc_form`` (S, B) squared range and formation errors
    per tract; ``acc_nees`` (B,); ``final_sq`` (2, B); ``health`` (4, B) counts of
    :data:`HEALTH_COUNTS`; written: ``nees_lane`` (C, B) each lane's 3q-state NEES and
    ``det_chunk`` (C, B) ``det J_bar`` of follower 1. Every ``rec_every``-th step (> 0) the
    state goes to the ``rec_*`` arrays (index ``k // rec_every``, lanes last).
    """
    q = F.shape[0]
    B = F.shape[2]
    W = nis_ring.shape[1]
    dt = fpar[0]
    rho_min = fpar[1]
    v_max = fpar[2]
    w_max = fpar[3]
    sat_v = fpar[4] > 0.5
    sat_w = fpar[5] > 0.5
    sig_xi = fpar[6]
    sig_psi = fpar[7]
    sig_eta = fpar[8]
    rho_floor = fpar[9]
    lost_timeout = hpar[_H_LOST_TIMEOUT]
    stop_lost = hpar[_H_STOP_LOST] > 0.5
    eig_floor = hpar[_H_EIG_FLOOR]
    p_out = hpar[_H_P_OUT]
    sig_out = hpar[_H_SIG_OUT]
    p_sp = hpar[_H_P_SP]
    p_drop = hpar[_H_P_DROP]
    gate1 = gate[1]
    gate2 = gate[2]
    q_ = F.shape[0]
    MK = np.empty((q_, 3, LANES))  # marker positions and true ranges of a step
    for blk in range(blk0, blk1):
        b0 = blk * LANES
        b1 = min(B, b0 + LANES)
        X = scratch[blk]
        for c in range(C):
            k = k0 + c
            if k >= K_total:
                break
            vl = u_leader[k, 0]
            wl = u_leader[k, 1]
            lx = LT[k, 0]
            ly = LT[k, 1]
            lth = LT[k, 2]
            cl = LT[k, 3]
            sl = LT[k, 4]
            kn = min(k + 1, K_total - 1)
            seg = seg_of_step[k]
            slot = k % W
            last = k == K_total - 1
            for b in range(b0, b1):
                nees_lane[c, b] = 0.0
            for i in range(q):
                di = d[i]
                R00 = R[i, 0, 0]
                R01 = 0.5 * (R[i, 0, 1] + R[i, 1, 0])
                R11 = R[i, 1, 1]
                lost_blob = blob[k, i] != 0
                # ---- loop A1: sensor and its noise ----
                for b in range(b0, b1):
                    j = b - b0
                    fx = F[i, 0, b]
                    fy = F[i, 1, b]
                    fth = F[i, 2, b]
                    rho_t, psi_t, beta_t, cpt, spt, cf, sf, xi_t, eta_t = angle_sensor_block(
                        fx, fy, fth, lx, ly, lth, cl, sl, di)
                    z0, z1, z2 = three_normals(meas_noise, seed, trials[b], k, crng.STREAM_MEASUREMENT, i, c, b)
                    X[_X_XI, j] = vwrap(xi_t + z0 * sig_xi)
                    X[_X_PSIM, j] = vwrap(psi_t + z1 * sig_psi)
                    X[_X_ETA, j] = vwrap(eta_t + z2 * sig_eta)
                    X[_X_M0, j] = 1.0
                    X[_X_M1, j] = 1.0
                    X[_X_RHO, j] = rho_t
                    X[_X_PSI, j] = psi_t
                    X[_X_BETA, j] = beta_t
                    X[_X_CPT, j] = cpt
                    X[_X_SPT, j] = spt
                    X[_X_CF, j] = cf
                    X[_X_SF, j] = sf
                    X[_X_FX, j] = fx
                    X[_X_FY, j] = fy
                    X[_X_FTH, j] = fth
                    MK[i, 0, j] = fx + di * cf
                    MK[i, 1, j] = fy + di * sf
                    MK[i, 2, j] = rho_t
                # ---- loop A2: injected sensor faults ----
                if faults_on:
                    for b in range(b0, b1):
                        j = b - b0
                        if fault_u is None:
                            tr = trials[b]
                            st = crng.STREAM_FAULT_UNIFORM
                            uo0, uo1 = crng.uniform_pair(seed, tr, k, st, i, 0)
                            uo2, us0 = crng.uniform_pair(seed, tr, k, st, i, 1)
                            us1, us2 = crng.uniform_pair(seed, tr, k, st, i, 2)
                            uv0, uv1 = crng.uniform_pair(seed, tr, k, st, i, 3)
                            uv2, _ud0 = crng.uniform_pair(seed, tr, k, st, i, 4)
                            _ud1, ud2 = crng.uniform_pair(seed, tr, k, st, i, 5)
                            ulead, _ux = crng.uniform_pair(seed, tr, k, st, 0, 4)
                            sn = crng.STREAM_FAULT_NORMAL
                            no0, no1 = crng.normal_pair(seed, tr, k, sn, i, 0)
                            no2, _no3 = crng.normal_pair(seed, tr, k, sn, i, 1)
                        else:
                            uo0 = fault_u[c, 0, i, 0, b]
                            uo1 = fault_u[c, 0, i, 1, b]
                            uo2 = fault_u[c, 0, i, 2, b]
                            us0 = fault_u[c, 1, i, 0, b]
                            us1 = fault_u[c, 1, i, 1, b]
                            us2 = fault_u[c, 1, i, 2, b]
                            uv0 = fault_u[c, 2, i, 0, b]
                            uv1 = fault_u[c, 2, i, 1, b]
                            uv2 = fault_u[c, 2, i, 2, b]
                            ud2 = fault_u[c, 3, i, 2, b]
                            ulead = fault_u[c, 3, 0, 0, b]
                            no0 = fault_n[c, i, 0, b]
                            no1 = fault_n[c, i, 1, b]
                            no2 = fault_n[c, i, 2, b]
                        X[_X_XI, j] = fault_block(X[_X_XI, j], uo0, no0, us0, uv0, p_out, sig_out, p_sp)
                        X[_X_PSIM, j] = fault_block(X[_X_PSIM, j], uo1, no1, us1, uv1, p_out, sig_out, p_sp)
                        X[_X_ETA, j] = fault_block(X[_X_ETA, j], uo2, no2, us2, uv2, p_out, sig_out, p_sp)
                        lead_gone = (ulead < p_drop) | lost_blob
                        X[_X_M0, j] = 0.0 if lead_gone else 1.0
                        X[_X_M1, j] = 0.0 if (lead_gone | (ud2 < p_drop)) else 1.0
                # ---- loop A3: EKF update and health ----
                for b in range(b0, b1):
                    j = b - b0
                    psi = X[_X_PSIM, j]
                    xi = X[_X_XI, j]
                    eta = X[_X_ETA, j]
                    m0 = X[_X_M0, j]
                    m1 = X[_X_M1, j]
                    y0 = psi
                    y1 = vwrap(-xi + eta + _PI)
                    un = unseen[i, b]
                    was_lost = un * dt > lost_timeout
                    s0, s1, s2, q00, q01, q02, q11, q12, q22, nis, used, rej = ekf_update_block(
                        S[i, 0, b], S[i, 1, b], S[i, 2, b], P[i, 0, b], P[i, 1, b], P[i, 2, b],
                        P[i, 3, b], P[i, 4, b], P[i, 5, b], y0, y1, m0, m1, R00, R01, R11,
                        gate1, gate2, was_lost)
                    # ---- health (closed_loop_update) ----
                    s0 = s0 if s0 > rho_floor else rho_floor
                    un = 0.0 if used > 0.5 else un + 1.0
                    unseen[i, b] = un
                    lost = un * dt > lost_timeout
                    new_nis = nis if used > 0.5 else 0.0
                    nr = nis_run[i, b] + (new_nis - nis_ring[i, slot, b])
                    dr = dof_run[i, b] + (used - dof_ring[i, slot, b])
                    nis_ring[i, slot, b] = new_nis
                    dof_ring[i, slot, b] = used
                    nis_run[i, b] = nr
                    dof_run[i, b] = dr
                    bad = not covariance_ok(q00, q01, q02, q11, q12, q22, eig_floor)
                    health[0, b] += 1.0 if rej else 0.0
                    health[1, b] += 1.0 if lost else 0.0
                    X[_X_S0, j] = s0
                    X[_X_S1, j] = s1
                    X[_X_S2, j] = s2
                    X[_X_P00, j] = q00
                    X[_X_P01, j] = q01
                    X[_X_P02, j] = q02
                    X[_X_P11, j] = q11
                    X[_X_P12, j] = q12
                    X[_X_P22, j] = q22
                    X[_X_BAD, j] = 1.0 if bad else 0.0
                    X[_X_LOST, j] = 1.0 if lost else 0.0
                # ---- running-NIS alarm (a table look-up) and the rare covariance repair ----
                for b in range(b0, b1):
                    if nis_run[i, b] > nis_alarm[int(dof_run[i, b] + 0.5)]:
                        health[2, b] += 1.0
                    if X[_X_BAD, b - b0] > 0.5:
                        _repair_lane(X, b - b0, eig_floor)
                        health[3, b] += 1.0
                # ---- loop B: NEES, control, metrics, prediction, world step ----
                rd = s_des[i, 0]
                pd = s_des[i, 1]
                g1 = gains[i, 0]
                g2 = gains[i, 1]
                Q00 = Qd[i, 0, 0]
                Q01 = 0.5 * (Qd[i, 0, 1] + Qd[i, 1, 0])
                Q02 = 0.5 * (Qd[i, 0, 2] + Qd[i, 2, 0])
                Q11 = Qd[i, 1, 1]
                Q12 = 0.5 * (Qd[i, 1, 2] + Qd[i, 2, 1])
                Q22 = Qd[i, 2, 2]
                lxn = LT[kn, 0]
                lyn = LT[kn, 1]
                lthn = LT[kn, 2]
                cln = LT[kn, 3]
                sln = LT[kn, 4]
                for b in range(b0, b1):
                    j = b - b0
                    rho_t = X[_X_RHO, j]
                    psi_t = X[_X_PSI, j]
                    beta_t = X[_X_BETA, j]
                    s0 = X[_X_S0, j]
                    s1 = X[_X_S1, j]
                    s2 = X[_X_S2, j]
                    p00 = X[_X_P00, j]
                    p01 = X[_X_P01, j]
                    p02 = X[_X_P02, j]
                    p11 = X[_X_P11, j]
                    p12 = X[_X_P12, j]
                    p22 = X[_X_P22, j]
                    # NEES of the block (consistency.nees) by cofactors
                    e0 = rho_t - s0
                    e1 = vwrap(psi_t - s1)
                    e2 = vwrap(beta_t - s2)
                    c00 = p11 * p22 - p12 * p12
                    c01 = p12 * p02 - p01 * p22
                    c02 = p01 * p12 - p11 * p02
                    c11 = p00 * p22 - p02 * p02
                    c12 = p01 * p02 - p00 * p12
                    c22 = p00 * p11 - p01 * p01
                    detP = p00 * c00 + p01 * c01 + p02 * c02
                    quad = (c00 * e0 * e0 + c11 * e1 * e1 + c22 * e2 * e2
                            + 2.0 * (c01 * e0 * e1 + c02 * e0 * e2 + c12 * e1 * e2))
                    nees_lane[c, b] += quad / detP
                    vf, wf, cg, sg, cp, sp = feedback_linearization_block(
                        s0, s1, s2, rd, pd, g1, g2, di, vl, wl, rho_min, v_max, w_max, sat_v, sat_w)
                    lost = X[_X_LOST, j] > 0.5
                    vf = 0.0 if (stop_lost & lost) else vf
                    wf = 0.0 if (stop_lost & lost) else wf
                    # det J_bar on the true state (models.det_jbar)
                    cpt = X[_X_CPT, j]
                    spt = X[_X_SPT, j]
                    cf = X[_X_CF, j]
                    sf = X[_X_SF, j]
                    cbt = cl * cf + sl * sf
                    sbt = sl * cf - cl * sf
                    sgt = sbt * cpt + cbt * spt
                    cgt = cbt * cpt - sbt * spt
                    X[_X_DJ, j] = (-vf * sgt + di * wf * cgt + vl * spt) / (rho_t * rho_t)
                    X[_X_VF, j] = vf
                    X[_X_WF, j] = wf
                    ef = rho_t - rd
                    ep = vwrap(psi_t - pd)
                    acc_loop[seg, 0, b] += ep * ep
                    acc_loop[seg, 1, b] += vf * vf
                    acc_loop[seg, 2, b] += wf * wf
                    dv = (vf - u_prev[i, 0, b]) / dt
                    dw = (wf - u_prev[i, 1, b]) / dt
                    acc_loop[seg, 3, b] += dv * dv if k > 0 else 0.0
                    acc_loop[seg, 4, b] += dw * dw if k > 0 else 0.0
                    u_prev[i, 0, b] = vf
                    u_prev[i, 1, b] = wf
                    acc_rho[seg, b] += e0 * e0
                    acc_form[seg, b] += ef * ef
                    final_sq[0, b] += e0 * e0 if last else 0.0
                    final_sq[1, b] += ef * ef if last else 0.0
                    (S[i, 0, b], S[i, 1, b], S[i, 2, b], P[i, 0, b], P[i, 1, b], P[i, 2, b],
                     P[i, 3, b], P[i, 4, b], P[i, 5, b]) = ekf_predict_block(
                        s0, s1, s2, p00, p01, p02, p11, p12, p22, vf, wf, vl, wl, di, dt,
                        cg, sg, cp, sp, Q00, Q01, Q02, Q11, Q12, Q22)
                    nx, ny, nth = unicycle_block(X[_X_FX, j], X[_X_FY, j], X[_X_FTH, j], cf, sf,
                                                 vf, wf, dt)
                    F[i, 0, b] = nx
                    F[i, 1, b] = ny
                    F[i, 2, b] = nth
                # ---- loop B2: process noise of the truth ----
                if has_proc:
                    for b in range(b0, b1):
                        w0, w1, w2 = three_normals(proc_noise, seed, trials[b], k, crng.STREAM_PROCESS, i, c, b)
                        x0 = proc_chol[i, 0, 0] * w0 + proc_chol[i, 0, 1] * w1 + proc_chol[i, 0, 2] * w2
                        x1 = proc_chol[i, 1, 0] * w0 + proc_chol[i, 1, 1] * w1 + proc_chol[i, 1, 2] * w2
                        x2 = proc_chol[i, 2, 0] * w0 + proc_chol[i, 2, 1] * w1 + proc_chol[i, 2, 2] * w2
                        F[i, 0, b], F[i, 1, b], F[i, 2, b] = truth_noise_block(
                            F[i, 0, b], F[i, 1, b], F[i, 2, b], lxn, lyn, lthn, cln, sln, di, x0, x1, x2)
                if i == 0:
                    for b in range(b0, b1):
                        det_chunk[c, b] = X[_X_DJ, b - b0]
                if rec_every > 0 and k % rec_every == 0:
                    r = k // rec_every
                    for b in range(b0, b1):
                        j = b - b0
                        rec_s_true[r, i, 0, b] = X[_X_RHO, j]
                        rec_s_true[r, i, 1, b] = X[_X_PSI, j]
                        rec_s_true[r, i, 2, b] = X[_X_BETA, j]
                        rec_s_est[r, i, 0, b] = X[_X_S0, j]
                        rec_s_est[r, i, 1, b] = X[_X_S1, j]
                        rec_s_est[r, i, 2, b] = X[_X_S2, j]
                        for e in range(6):
                            rec_P[r, i, e, b] = X[_X_P00 + e, j]
                        rec_u[r, i, 0, b] = X[_X_VF, j]
                        rec_u[r, i, 1, b] = X[_X_WF, j]
                        rec_follower[r, i, 0, b] = X[_X_FX, j]
                        rec_follower[r, i, 1, b] = X[_X_FY, j]
                        rec_follower[r, i, 2, b] = X[_X_FTH, j]
            for b in range(b0, b1):
                acc_nees[b] += nees_lane[c, b]
            # smallest distance between two robots (the leader and each marker, two markers)
            for b in range(b0, b1):
                j = b - b0
                dmin = np.inf
                for i in range(q):
                    dmin = min(dmin, MK[i, 2, j])
                    for i2 in range(i + 1, q):
                        dmin = min(dmin, math.hypot(MK[i, 0, j] - MK[i2, 0, j], MK[i, 1, j] - MK[i2, 1, j]))
                min_dist[seg, b] = min(min_dist[seg, b], dmin)


# ---------------------------------------------------------------------------- driver


def leader_table(sc, u_leader) -> np.ndarray:
    """The leader's pose and ``cos, sin`` of its heading at every step, ``(K, 5)``: the same
    numbers as ``simulate``'s (the leader's path does not depend on the trial)."""
    from ..models import unicycle_step

    K = u_leader.shape[0]
    LT = np.empty((K, 5))
    pose = np.asarray(sc.leader.initial_pose, dtype=float)[None, :]
    for k in range(K):
        LT[k, :3] = pose[0]
        if k + 1 < K:
            pose = unicycle_step(pose, u_leader[k : k + 1, 0], u_leader[k : k + 1, 1], sc.dt)
    LT[:, 3] = np.cos(LT[:, 2])
    LT[:, 4] = np.sin(LT[:, 2])
    return LT


def blob_table(sc, t, q) -> np.ndarray:
    """``(K, q)`` flags of the lost-blob windows ``t0 <= t < t0 + duration``."""
    blob = np.zeros((t.size, q), dtype=np.uint8)
    for follower, t0, dur in sc.faults.blob_loss:
        blob[(t0 <= t) & (t < t0 + dur), int(follower) - 1] = 1
    return blob


def health_params(sc, params) -> np.ndarray:
    """The kernel's health and fault parameter vector."""
    f = sc.faults
    return np.array([params.lost_timeout, float(params.on_lost == "stop"), params.eigenvalue_floor,
                     f.outlier_probability, f.outlier_sigma, f.spurious_probability,
                     f.drop_probability])


_EMPTY4 = np.zeros((0, 0, 0, 0))
_EMPTY5 = np.zeros((0, 0, 0, 0, 0))


class _ExactFaultDraws:
    """Fault draws of ``FaultInjector`` from the trials' own fault streams, lanes last."""

    def __init__(self, seed, idx, q):
        from ..simulation.closed_loop import STREAM_FAULTS, stream_generators

        self.gens = stream_generators(seed, idx, STREAM_FAULTS)
        self.q = q

    def chunk(self, steps):
        B, q = len(self.gens), self.q
        u = np.empty((steps, 4, q, 3, B))
        n = np.empty((steps, q, 3, B))
        for c in range(steps):
            for b, g in enumerate(self.gens):
                u[c, ..., b] = g.random((4, q, 3))
                n[c, ..., b] = g.standard_normal((q, 3))
        return u, n


def default_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_soa_batch(sc, params, static, seed, idx, record_every, rng="counter", chunk=256,
                  threads=None):
    """Run one batch of trials through :func:`soa_chunk`; returns what a batch file holds
    (the layout of the scalar kernel's batches, trials first, plus ``health`` (B, 4)).

    ``threads`` (default: :func:`default_threads`) run contiguous ranges of lane blocks.
    """
    from ..simulation.closed_loop import NoiseStreams, initial_state, trial_seed_sequence

    if rng not in RNG_MODES:
        raise ValueError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}")
    t, u_leader, segs, seg_of_step, fpar, chol, d, Qd, R, s_des, gains = static[:11]
    LT, hpar, gate, blob = static[-4:]
    q, K, S = params.q, sc.steps, len(segs)
    B = len(idx)
    W = params.nis_window
    leader, followers, prior = initial_state(sc, params, B)
    F = np.ascontiguousarray(np.moveaxis(followers, 0, -1))
    Sx = np.ascontiguousarray(np.moveaxis(prior.s, 0, -1))
    P6 = np.ascontiguousarray(np.moveaxis(prior.P.reshape(B, q, 9)[:, :, [0, 1, 2, 4, 5, 8]], 0, -1))
    unseen = np.zeros((q, B))
    nis_ring = np.zeros((q, W, B))
    dof_ring = np.zeros((q, W, B))
    nis_run = np.zeros((q, B))
    dof_run = np.zeros((q, B))
    acc_rho, acc_form = np.zeros((S, B)), np.zeros((S, B))
    acc_nees, final_sq, health = np.zeros(B), np.zeros((2, B)), np.zeros((4, B))
    acc_loop, min_dist, u_prev = np.zeros((S, 5, B)), np.full((S, B), np.inf), np.zeros((q, 2, B))
    C = min(chunk, K)
    nees_lane = np.zeros((C, B))
    det_chunk = np.zeros((C, B))
    nees_sum = np.zeros(K)
    nblk = (B + LANES - 1) // LANES
    scratch = np.zeros((nblk, _X_SIZE, LANES))
    trials = np.ascontiguousarray(idx, dtype=np.int64)
    Kr = (K - 1) // record_every + 1 if record_every > 0 else 0
    Br = B if record_every > 0 else 0
    rec = dict(s_true=np.zeros((Kr, q, 3, Br)), s_est=np.zeros((Kr, q, 3, Br)),
               P=np.zeros((Kr, q, 6, Br)), u=np.zeros((Kr, q, 2, Br)),
               follower=np.zeros((Kr, q, 3, Br)))
    # per-tract medians of |det J_bar| from one buffer as long as the longest tract
    seg_len = np.bincount(seg_of_step, minlength=S)
    seg_start = np.concatenate([[0], np.cumsum(seg_len)[:-1]])
    det_buf = np.zeros((int(seg_len.max()), B))
    det_med = np.zeros((S, B))
    exact = rng == "exact"
    has_proc = chol.shape[0] > 0
    faults_on = bool(sc.faults.active)
    streams = (NoiseStreams([trial_seed_sequence(seed, int(i)) for i in idx], q, [3, 3 if has_proc else 0])
               if exact else None)
    fdraws = _ExactFaultDraws(seed, idx, q) if exact and faults_on else None
    n_threads = max(1, min(int(threads or default_threads()), nblk))
    pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
    cuts = np.linspace(0, nblk, n_threads + 1).round().astype(int)
    parts = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    chol_k = np.ascontiguousarray(chol) if has_proc else np.zeros((q, 3, 3))
    try:
        for k0 in range(0, K, C):
            steps = min(C, K - k0)
            meas = proc = fu = fn = None
            if exact:
                m, p = streams.chunk(steps)
                meas = np.ascontiguousarray(np.moveaxis(m, 0, -1))
                proc = np.ascontiguousarray(np.moveaxis(p, 0, -1)) if has_proc else _EMPTY4
                fu, fn = fdraws.chunk(steps) if fdraws is not None else (_EMPTY5, _EMPTY4)
            args = (
                k0, steps, K, seed, trials, u_leader, LT, seg_of_step,
                F, Sx, P6, unseen, nis_ring, dof_ring, nis_run, dof_run,
                d, Qd, R, s_des, gains, fpar, hpar, gate, params.nis_alarm, blob,
                meas, chol_k, proc, fu, fn, has_proc, faults_on,
                acc_rho, acc_form, acc_nees, final_sq, health, nees_lane, det_chunk, acc_loop, min_dist,
                u_prev, record_every, rec["s_true"], rec["s_est"], rec["P"], rec["u"], rec["follower"], scratch,
            )
            if pool is None:
                soa_chunk(0, nblk, *args)
            else:
                for fut in [pool.submit(soa_chunk, lo, hi, *args) for lo, hi in parts]:
                    fut.result()
            nees_sum[k0 : k0 + steps] = nees_lane[:steps].sum(axis=1)
            for j in np.unique(seg_of_step[k0 : k0 + steps]):
                ks = np.flatnonzero(seg_of_step[k0 : k0 + steps] == j)
                pos = k0 + ks - seg_start[j]
                det_buf[pos] = np.abs(det_chunk[ks])
                if pos[-1] == seg_len[j] - 1:  # tract complete
                    det_med[j] = np.median(det_buf[: seg_len[j]], axis=0)
    finally:
        if pool is not None:
            pool.shutdown()
    out = dict(
        trial=trials.copy(), acc_rho=acc_rho.T.copy(), acc_form=acc_form.T.copy(),
        acc_nees=acc_nees, final_sq=final_sq.T.copy(), det_med=det_med.T.copy(),
        nees_sum=nees_sum, health=health.T.copy(), acc_loop=np.ascontiguousarray(np.moveaxis(acc_loop, -1, 0)),
        min_dist=min_dist.T.copy(),
    )
    if record_every > 0:
        P9 = rec["P"][:, :, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(Kr, q, 3, 3, B)
        out.update(
            rec_s_true=np.moveaxis(rec["s_true"], -1, 0), rec_s_est=np.moveaxis(rec["s_est"], -1, 0),
            rec_P=np.moveaxis(P9, -1, 0), rec_u_follower=np.moveaxis(rec["u"], -1, 0),
            rec_leader_pose=np.broadcast_to(LT[::record_every, :3], (B, Kr, 3)).copy(),
            rec_follower_pose=np.moveaxis(rec["follower"], -1, 0),
            # the vectorised kernel does not record the NIS: NaN says so
            rec_nis=np.full((B, Kr, q), np.nan),
        )
        out = {k: np.ascontiguousarray(v) for k, v in out.items()}
    return out


def soa_static(sc, params, u_leader, t):
    """The kernel's run-constant inputs beyond the scalar kernel's: leader table, health
    parameters, gate thresholds and lost-blob windows."""
    gate = params.gate if params.gate is not None else np.full(3, np.inf)
    return (leader_table(sc, u_leader), health_params(sc, params),
            np.ascontiguousarray(gate, dtype=float), blob_table(sc, t, params.q))
