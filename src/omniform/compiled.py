"""Compiled building blocks of the loop (numba), shared by the campaign kernel and the on-robot
step.

Each block does for one follower what the batched numpy functions do for many:

* :func:`update_block` -- :func:`omniform.estimation.ekf_update` (masked components, wrapped
  innovations, Joseph form, optional NIS gate);
* :func:`control_block` -- :func:`omniform.control.formation_control` (eqs. 19-20);
* :func:`predict_block` -- :func:`omniform.estimation.ekf_predict` (Sec. III-E);
* :func:`estimator_update_block`, :func:`estimator_predict_block` -- the update (with the range
  floor and the covariance repair) and the prediction of the estimator chosen by its
  ``kernel_id`` (:mod:`omniform.estimation.base`): the EKF, or the EKF in inverse-range
  coordinates (:class:`omniform.estimation.mp_ekf.MPEKF`) which carries ``(1/rho, psi, beta)``
  between steps and hands the polar moments to the rest of the loop;
* :func:`node_step` -- :func:`omniform.simulation.closed_loop_update` followed by
  :func:`~omniform.simulation.closed_loop_predict` for the ``q`` followers of one leader,
  with the loop's health logic (range floor, covariance repair, lost-follower timeout,
  running-NIS alarm).

``tests/test_compiled.py`` and ``tests/test_campaigns.py`` check them against the numpy
reference.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["wrap", "update_block", "control_block", "predict_block", "node_step", "KernelParams",
           "pack_params", "estimator_update_block", "estimator_predict_block", "EST_EKF",
           "EST_MP_EKF", "EST_UKF", "ukf_update_block", "ukf_predict_block"]

#: ``kernel_id`` of the estimators with a compiled block.
EST_EKF, EST_MP_EKF, EST_UKF = 0, 1, 2

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_JIT = dict(cache=True, error_model="numpy")


class KernelParams:
    """Names of the float parameters packed into the kernels' ``fpar`` vector."""

    DT, RHO_MIN, V_MAX, OMEGA_MAX, SAT_V, SAT_W, SIG_XI, SIG_PSI, SIG_ETA, RHO_FLOOR, EIG_FLOOR = range(11)
    SIZE = 11


def pack_params(params, sigma=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The ``fpar`` vector of a :class:`~omniform.simulation.LoopParams` (and sensor noise)."""
    g = params.gains
    fpar = np.zeros(KernelParams.SIZE)
    fpar[KernelParams.DT] = params.dt
    fpar[KernelParams.RHO_MIN] = g.rho_min
    fpar[KernelParams.V_MAX] = g.v_max or 0.0
    fpar[KernelParams.OMEGA_MAX] = g.omega_max or 0.0
    fpar[KernelParams.SAT_V] = float(g.v_max is not None)
    fpar[KernelParams.SAT_W] = float(g.omega_max is not None)
    fpar[KernelParams.SIG_XI : KernelParams.SIG_ETA + 1] = sigma
    fpar[KernelParams.RHO_FLOOR] = params.rho_floor
    fpar[KernelParams.EIG_FLOOR] = params.eigenvalue_floor
    return fpar


@nb.njit(inline="always", **_JIT)
def unpack_params(fpar):
    """``(dt, rho_min, v_max, omega_max, saturate_v, saturate_omega, sigma_xi, sigma_psi,
    sigma_eta, rho_floor, eigenvalue_floor)`` from a :func:`pack_params` vector."""
    return (fpar[0], fpar[1], fpar[2], fpar[3], fpar[4] > 0.5, fpar[5] > 0.5,
            fpar[6], fpar[7], fpar[8], fpar[9], fpar[10])


@nb.njit(inline="always", **_JIT)
def wrap(a):
    """:func:`omniform.geometry.wrap_angle` for one angle (fast exit when already in range)."""
    if a > -_PI and a <= _PI:
        return a
    w = a - _TWO_PI * np.rint(a / _TWO_PI)
    if w <= -_PI:
        w += _TWO_PI
    return w


@nb.njit(inline="always", **_JIT)
def update_block(s, P, y0, y1, m0, m1, R, gate, force, T, A, Kg):
    """EKF update of one follower. ``P`` (3, 3) is overwritten with the posterior.

    Parameters: prior ``s`` (3,), prior ``P`` (3, 3), measurement ``(y0, y1)`` with presence
    ``(m0, m1)`` in {0, 1}, ``R`` (2, 2), ``gate`` (3,) thresholds by present components (empty:
    no gate), ``force`` bypasses the gate; ``T, A`` (3, 3) and ``Kg`` (3, 2) are scratch.

    Returns ``(s0, s1, s2, nis, rejected)``: the posterior state, the NIS and whether the
    gate refused the measurement (then the posterior is the wrapped prior and ``P`` the prior).
    """
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    R00 = R[0, 0] * m0 + (1.0 - m0)
    R01 = R[0, 1] * m0 * m1
    R10 = R[1, 0] * m0 * m1
    R11 = R[1, 1] * m1 + (1.0 - m1)
    S00 = m0 * P[1, 1] * m0 + R00
    S01 = m0 * P[1, 2] * m1 + R01
    S10 = m1 * P[2, 1] * m0 + R10
    S11 = m1 * P[2, 2] * m1 + R11
    det = S00 * S11 - S01 * S10
    i00 = S11 / det
    i01 = -S01 / det
    i10 = -S10 / det
    i11 = S00 / det
    nu0 = wrap((y0 if m0 > 0.0 else 0.0) - s1) * m0
    nu1 = wrap((y1 if m1 > 0.0 else 0.0) - s2) * m1
    nis = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i10 * nu0 + i11 * nu1)
    n_used = int(m0 + m1)
    if gate.shape[0] > 0 and n_used > 0 and not force and nis > gate[n_used]:
        return s0, wrap(s1), wrap(s2), nis, True
    for r in range(3):
        a0 = P[r, 1] * m0
        a1 = P[r, 2] * m1
        Kg[r, 0] = a0 * i00 + a1 * i10
        Kg[r, 1] = a0 * i01 + a1 * i11
    s0 = s0 + (Kg[0, 0] * nu0 + Kg[0, 1] * nu1)
    s1 = wrap(s1 + (Kg[1, 0] * nu0 + Kg[1, 1] * nu1))
    s2 = wrap(s2 + (Kg[2, 0] * nu0 + Kg[2, 1] * nu1))
    # Joseph form (I - K C) P (I - K C)^T + K R K^T with C selecting (psi, beta): only the
    # columns 1, 2 of K C are non-zero, which the products below exploit.
    k00 = Kg[0, 0] * m0
    k10 = Kg[1, 0] * m0
    k20 = Kg[2, 0] * m0
    k01 = Kg[0, 1] * m1
    k11 = Kg[1, 1] * m1
    k21 = Kg[2, 1] * m1
    for c in range(3):  # T = (I - K C) P
        p1 = P[1, c]
        p2 = P[2, c]
        T[0, c] = P[0, c] - k00 * p1 - k01 * p2
        T[1, c] = P[1, c] - k10 * p1 - k11 * p2
        T[2, c] = P[2, c] - k20 * p1 - k21 * p2
    for r in range(3):  # A = T (I - K C)^T + K R K^T, upper triangle
        t1 = T[r, 1]
        t2 = T[r, 2]
        kr0 = Kg[r, 0] * R00 + Kg[r, 1] * R10
        kr1 = Kg[r, 0] * R01 + Kg[r, 1] * R11
        for c in range(r, 3):
            kc0 = Kg[c, 0] * m0
            kc1 = Kg[c, 1] * m1
            A[r, c] = T[r, c] - t1 * kc0 - t2 * kc1 + kr0 * Kg[c, 0] + kr1 * Kg[c, 1]
    for r in range(3):
        P[r, r] = A[r, r]
        for c in range(r + 1, 3):
            P[r, c] = A[r, c]
            P[c, r] = A[r, c]
    return s0, s1, s2, nis, False


@nb.njit(inline="always", **_JIT)
def control_block(s0, s1, s2, rho_des, psi_des, k1, k2, d, vl, wl, rho_min, v_max, w_max, sat_v, sat_w):
    """Feedback-linearizing control (eqs. 19-20) of one follower on its estimate.

    Returns ``(v_F, omega_F, cos g, sin g, cos psi, sin psi)``; the trigonometric values are
    reused by the prediction.
    """
    rho_c = s0 if s0 > rho_min else rho_min
    g = s1 + s2
    cg = math.cos(g)
    sg = math.sin(g)
    cp = math.cos(s1)
    sp = math.sin(s1)
    e_rho = rho_c - rho_des
    e_psi = wrap(s1 - psi_des)
    w_rho = -k1 * e_rho + vl * cp
    w_psi = -k2 * e_psi - vl * sp / rho_c + wl
    vf = cg * w_rho - rho_c * sg * w_psi
    wf = (sg * w_rho + rho_c * cg * w_psi) / d
    if sat_v:
        vf = min(max(vf, -v_max), v_max)
    if sat_w:
        wf = min(max(wf, -w_max), w_max)
    return vf, wf, cg, sg, cp, sp


@nb.njit(inline="always", **_JIT)
def predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd, out_s, out_P, T, A):
    """EKF prediction of one follower through the Euler model; writes ``out_s``, ``out_P``."""
    a = -vf * sg + d * wf * cg
    bb = -vf * cg - d * wf * sg
    num = a + vl * sp
    rho_dot = vf * cg + d * wf * sg - vl * cp
    psi_dot = num / s0 - wl
    beta_dot = wl - wf
    # A = I + dt ds'/ds has rows (1, a01, a02), (a10, a11, a12), (0, 0, 1)
    a01 = dt * (a + vl * sp)
    a02 = dt * a
    a10 = dt * (-num / (s0 * s0))
    a11 = 1.0 + dt * ((bb + vl * cp) / s0)
    a12 = dt * (bb / s0)
    for c in range(3):  # T = A P
        p0 = P[0, c]
        p1 = P[1, c]
        p2 = P[2, c]
        T[0, c] = p0 + a01 * p1 + a02 * p2
        T[1, c] = a10 * p0 + a11 * p1 + a12 * p2
        T[2, c] = p2
    for r in range(3):  # out_P = T A^T + Qd, upper triangle mirrored
        n0 = T[r, 0] + a01 * T[r, 1] + a02 * T[r, 2]
        n1 = a10 * T[r, 0] + a11 * T[r, 1] + a12 * T[r, 2]
        n2 = T[r, 2]
        if r == 0:
            out_P[0, 0] = n0 + Qd[0, 0]
            out_P[0, 1] = n1 + 0.5 * (Qd[0, 1] + Qd[1, 0])
            out_P[0, 2] = n2 + 0.5 * (Qd[0, 2] + Qd[2, 0])
        elif r == 1:
            out_P[1, 1] = n1 + Qd[1, 1]
            out_P[1, 2] = n2 + 0.5 * (Qd[1, 2] + Qd[2, 1])
        else:
            out_P[2, 2] = n2 + Qd[2, 2]
    out_P[1, 0] = out_P[0, 1]
    out_P[2, 0] = out_P[0, 2]
    out_P[2, 1] = out_P[1, 2]
    out_s[0] = s0 + dt * rho_dot
    out_s[1] = wrap(s1 + dt * psi_dot)
    out_s[2] = wrap(s2 + dt * beta_dot)


@nb.njit(**_JIT)
def _repair(P, floor):
    """:func:`omniform.estimation.health.repair_covariance` for one block; returns repaired?"""
    finite = True
    for r in range(3):
        for c in range(3):
            if not math.isfinite(P[r, c]):
                finite = False
    if finite:
        m1 = P[0, 0]
        m2 = P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0]
        m3 = (P[0, 0] * (P[1, 1] * P[2, 2] - P[1, 2] * P[2, 1])
              - P[0, 1] * (P[1, 0] * P[2, 2] - P[1, 2] * P[2, 0])
              + P[0, 2] * (P[1, 0] * P[2, 1] - P[1, 1] * P[2, 0]))
        if m1 > floor and m2 > floor * floor and m3 > floor * floor * floor:
            return False
    for r in range(3):
        for c in range(3):
            v = P[r, c]
            if math.isnan(v):
                P[r, c] = floor
            elif math.isinf(v):
                P[r, c] = 1.0 / floor if v > 0 else 0.0
    w, V = np.linalg.eigh(P)
    for j in range(3):
        if w[j] < floor:
            w[j] = floor
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for j in range(3):
                acc += V[r, j] * w[j] * V[c, j]
            P[r, c] = acc
    return True



@nb.njit(inline="always", **_JIT)
def _ukf_sigmas(s0, s1, s2, P, lam, sig):
    """The 7 scaled sigma points ``s, s + L_k, s - L_k`` (``L L^T = (3 + lam) P``) into ``sig``."""
    c = 3.0 + lam
    l00 = math.sqrt(c * P[0, 0])
    l10 = c * P[1, 0] / l00
    l20 = c * P[2, 0] / l00
    l11 = math.sqrt(c * P[1, 1] - l10 * l10)
    l21 = (c * P[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(c * P[2, 2] - l20 * l20 - l21 * l21)
    sig[0, 0] = s0
    sig[0, 1] = s1
    sig[0, 2] = s2
    # columns of L: (l00, l10, l20), (0, l11, l21), (0, 0, l22)
    cols = ((l00, l10, l20), (0.0, l11, l21), (0.0, 0.0, l22))
    for k in range(3):
        a0, a1, a2 = cols[k]
        sig[1 + k, 0] = s0 + a0
        sig[1 + k, 1] = s1 + a1
        sig[1 + k, 2] = s2 + a2
        sig[4 + k, 0] = s0 - a0
        sig[4 + k, 1] = s1 - a1
        sig[4 + k, 2] = s2 - a2


@nb.njit(inline="always", **_JIT)
def ukf_update_block(s, P, y0, y1, m0, m1, R, gate, force, epar, sig):
    """:class:`omniform.estimation.ukf.UKF` update of one follower; ``P`` (3, 3) is overwritten
    with the posterior. ``epar`` = ``(lam, Wm0, Wc0, Wi)``; ``sig`` (7, 3) is scratch.
    Returns ``(s0, s1, s2, nis, rejected)``."""
    lam, wm0, wc0, wi = epar[0], epar[1], epar[2], epar[3]
    _ukf_sigmas(s[0], s[1], s[2], P, lam, sig)
    sn0 = wm0 * math.sin(sig[0, 1])
    cs0 = wm0 * math.cos(sig[0, 1])
    sn1 = wm0 * math.sin(sig[0, 2])
    cs1 = wm0 * math.cos(sig[0, 2])
    for j in range(1, 7):
        sn0 += wi * math.sin(sig[j, 1])
        cs0 += wi * math.cos(sig[j, 1])
        sn1 += wi * math.sin(sig[j, 2])
        cs1 += wi * math.cos(sig[j, 2])
    zp0 = math.atan2(sn0, cs0)
    zp1 = math.atan2(sn1, cs1)
    S00 = S01 = S11 = 0.0
    X00 = X01 = X10 = X11 = X20 = X21 = 0.0
    for j in range(7):
        w = wc0 if j == 0 else wi
        r0 = wrap(sig[j, 1] - zp0)
        r1 = wrap(sig[j, 2] - zp1)
        e0 = sig[j, 0] - s[0]
        e1 = wrap(sig[j, 1] - s[1])
        e2 = wrap(sig[j, 2] - s[2])
        S00 += w * r0 * r0
        S01 += w * r0 * r1
        S11 += w * r1 * r1
        X00 += w * e0 * r0
        X01 += w * e0 * r1
        X10 += w * e1 * r0
        X11 += w * e1 * r1
        X20 += w * e2 * r0
        X21 += w * e2 * r1
    S00 = (S00 + R[0, 0]) * m0 + (1.0 - m0)
    S11 = (S11 + R[1, 1]) * m1 + (1.0 - m1)
    S01m = (S01 + R[0, 1]) * m0 * m1
    S10m = (S01 + R[1, 0]) * m0 * m1
    det = S00 * S11 - S01m * S10m
    i00 = S11 / det
    i01 = -S01m / det
    i10 = -S10m / det
    i11 = S00 / det
    nu0 = wrap((y0 if m0 > 0.0 else 0.0) - zp0) * m0
    nu1 = wrap((y1 if m1 > 0.0 else 0.0) - zp1) * m1
    nis = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i10 * nu0 + i11 * nu1)
    n_used = int(m0 + m1)
    if gate.shape[0] > 0 and n_used > 0 and not force and nis > gate[n_used]:
        return s[0], wrap(s[1]), wrap(s[2]), nis, True
    X00 *= m0
    X10 *= m0
    X20 *= m0
    X01 *= m1
    X11 *= m1
    X21 *= m1
    K00 = X00 * i00 + X01 * i10
    K01 = X00 * i01 + X01 * i11
    K10 = X10 * i00 + X11 * i10
    K11 = X10 * i01 + X11 * i11
    K20 = X20 * i00 + X21 * i10
    K21 = X20 * i01 + X21 * i11
    o0 = s[0] + K00 * nu0 + K01 * nu1
    o1 = wrap(s[1] + K10 * nu0 + K11 * nu1)
    o2 = wrap(s[2] + K20 * nu0 + K21 * nu1)
    Kr = ((K00, K01), (K10, K11), (K20, K21))
    for r in range(3):
        a0, a1 = Kr[r]
        t0 = a0 * S00 + a1 * S10m
        t1 = a0 * S01m + a1 * S11
        for c in range(r, 3):
            b0, b1 = Kr[c]
            v = 0.5 * (P[r, c] + P[c, r]) - (t0 * b0 + t1 * b1)
            P[r, c] = v
            P[c, r] = v
    return o0, o1, o2, nis, False


@nb.njit(inline="always", **_JIT)
def ukf_predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, Qd, out_s, out_P, epar, sig):
    """:class:`omniform.estimation.ukf.UKF` prediction of one follower through the Euler model
    (eq. 2, Sec. III-E); writes ``out_s``, ``out_P``."""
    lam, wm0, wc0, wi = epar[0], epar[1], epar[2], epar[3]
    _ukf_sigmas(s0, s1, s2, P, lam, sig)
    r_m = 0.0
    sn1 = cs1 = sn2 = cs2 = 0.0
    for j in range(7):
        rho, psi, beta = sig[j, 0], sig[j, 1], sig[j, 2]
        g = beta + psi
        cg = math.cos(g)
        sg = math.sin(g)
        rho_n = rho + dt * (vf * cg + d * wf * sg - vl * math.cos(psi))
        psi_n = wrap(psi + dt * ((-vf * sg + d * wf * cg + vl * math.sin(psi)) / rho - wl))
        beta_n = wrap(beta + dt * (wl - wf))
        sig[j, 0] = rho_n
        sig[j, 1] = psi_n
        sig[j, 2] = beta_n
        w = wm0 if j == 0 else wi
        r_m += w * rho_n
        sn1 += w * math.sin(psi_n)
        cs1 += w * math.cos(psi_n)
        sn2 += w * math.sin(beta_n)
        cs2 += w * math.cos(beta_n)
    m1 = math.atan2(sn1, cs1)
    m2 = math.atan2(sn2, cs2)
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for j in range(7):
        w = wc0 if j == 0 else wi
        e0 = sig[j, 0] - r_m
        e1 = wrap(sig[j, 1] - m1)
        e2 = wrap(sig[j, 2] - m2)
        c00 += w * e0 * e0
        c01 += w * e0 * e1
        c02 += w * e0 * e2
        c11 += w * e1 * e1
        c12 += w * e1 * e2
        c22 += w * e2 * e2
    out_s[0] = r_m
    out_s[1] = m1
    out_s[2] = m2
    out_P[0, 0] = c00 + Qd[0, 0]
    out_P[1, 1] = c11 + Qd[1, 1]
    out_P[2, 2] = c22 + Qd[2, 2]
    out_P[0, 1] = out_P[1, 0] = c01 + 0.5 * (Qd[0, 1] + Qd[1, 0])
    out_P[0, 2] = out_P[2, 0] = c02 + 0.5 * (Qd[0, 2] + Qd[2, 0])
    out_P[1, 2] = out_P[2, 1] = c12 + 0.5 * (Qd[1, 2] + Qd[2, 1])


@nb.njit(inline="always", **_JIT)
def estimator_update_block(kind, epar, x, Px, y0, y1, m0, m1, R, gate, force, rho_floor, eig_floor,
                           Pp, T, A, Kg, sig):
    """Update of one follower by the estimator ``kind``, with the range floor and the repair.

    ``x`` (3,), ``Px`` (3, 3) are the estimator's prior as carried between steps (``kernel_state``
    of the estimator); ``Pp`` (3, 3) receives the polar posterior covariance. ``epar`` holds
    the estimator's ``kernel_params``; ``IKC``, ``T``, ``A`` (3, 3), ``Kg`` (3, 2) and ``sig``
    (7, 3) are scratch. Returns ``(rho, psi, beta, nis, rejected, repaired)``.
    """
    for r in range(3):
        for c in range(3):
            Pp[r, c] = Px[r, c]
    if kind == EST_UKF:
        x0, x1, x2, nis, rej = ukf_update_block(x, Pp, y0, y1, m0, m1, R, gate, force, epar, sig)
    else:
        x0, x1, x2, nis, rej = update_block(x, Pp, y0, y1, m0, m1, R, gate, force, T, A, Kg)
    if kind == EST_MP_EKF:
        # inverse range kept in [1/max_range, 1/rho_floor]; repair on P_m; back to polar
        r_inv = min(max(x0, 1.0 / epar[0]), 1.0 / rho_floor)
        repaired = _repair(Pp, eig_floor)
        a = -1.0 / (r_inv * r_inv)
        Pp[0, 0] = Pp[0, 0] * a * a
        for j in range(1, 3):
            Pp[0, j] = Pp[0, j] * a
            Pp[j, 0] = Pp[j, 0] * a
        return 1.0 / r_inv, x1, x2, nis, rej, repaired
    if x0 < rho_floor:
        x0 = rho_floor
    repaired = _repair(Pp, eig_floor)
    return x0, x1, x2, nis, rej, repaired


@nb.njit(inline="always", **_JIT)
def estimator_predict_block(kind, epar, s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd,
                            out_x, out_Px, T, A, sig):
    """Prediction of one follower by the estimator ``kind`` from its polar posterior ``(s, P)``;
    writes the prior it carries to the next step into ``out_x``, ``out_Px``."""
    if kind == EST_UKF:
        ukf_predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, Qd, out_x, out_Px, epar, sig)
        return
    predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd, out_x, out_Px, T, A)
    if kind == EST_MP_EKF:
        rho = out_x[0]
        a = -1.0 / (rho * rho)
        out_x[0] = 1.0 / rho
        out_Px[0, 0] = out_Px[0, 0] * a * a
        for j in range(1, 3):
            out_Px[0, j] = out_Px[0, j] * a
            out_Px[j, 0] = out_Px[j, 0] * a


@nb.njit(**_JIT)
def node_step(
    s_prior, P_prior, y, vl, wl, R, Qd, s_des, gains, d, fpar, gate,
    unseen, nis_ring, dof_ring, step, alarm, lost_timeout, stop_lost, kind, epar,
    s_post, P_post, u_f, nis, rejected, lost, diverging, repaired,
):
    """One on-robot step for ``q`` followers: update, health, control, prediction.

    ``s_prior`` (q, 3), ``P_prior`` (q, 3, 3), ``unseen`` (q,), ``nis_ring`` and ``dof_ring``
    (q, W) are updated in place (the prior becomes that of the next step); the posterior, the
    commands and the flags are written to ``s_post``, ``P_post``, ``u_f``, ``nis``,
    ``rejected``, ``lost``, ``diverging``, ``repaired``. ``fpar`` is the campaign kernel's
    parameter vector (:class:`KernelParams`); ``kind`` and ``epar`` the estimator's
    ``kernel_id`` and ``kernel_params`` (``s_prior``, ``P_prior`` hold its ``kernel_state``).
    """
    q = s_prior.shape[0]
    W = nis_ring.shape[1]
    dt, rho_min, v_max, w_max, sat_v, sat_w, _, _, _, rho_floor, eig_floor = unpack_params(fpar)
    SIG = np.empty((7, 3))
    T = np.empty((3, 3))
    A = np.empty((3, 3))
    Kg = np.empty((3, 2))
    slot = step % W
    for i in range(q):
        m0 = 0.0 if math.isnan(y[i, 0]) else 1.0
        m1 = 0.0 if math.isnan(y[i, 1]) else 1.0
        was_lost = unseen[i] * dt > lost_timeout
        Pi = P_post[i]
        s0, s1, s2, nis_i, rej, repaired[i] = estimator_update_block(
            kind, epar, s_prior[i], P_prior[i], y[i, 0], y[i, 1], m0, m1, R[i], gate, was_lost,
            rho_floor, eig_floor, Pi, T, A, Kg, SIG,
        )
        used = 0 if rej else int(m0 + m1)
        if used > 0:
            unseen[i] = 0
        else:
            unseen[i] += 1
        lost[i] = unseen[i] * dt > lost_timeout
        nis_ring[i, slot] = nis_i if used > 0 else 0.0
        dof_ring[i, slot] = used
        total = 0.0
        dof = 0
        for j in range(W):
            total += nis_ring[i, j]
            dof += dof_ring[i, j]
        diverging[i] = total > alarm[dof]
        nis[i] = nis_i
        rejected[i] = rej
        vf, wf, cg, sg, cp, sp = control_block(
            s0, s1, s2, s_des[i, 0], s_des[i, 1], gains[i, 0], gains[i, 1], d[i], vl, wl,
            rho_min, v_max, w_max, sat_v, sat_w,
        )
        if stop_lost and lost[i]:
            vf = 0.0
            wf = 0.0
        u_f[i, 0] = vf
        u_f[i, 1] = wf
        s_post[i, 0] = s0
        s_post[i, 1] = s1
        s_post[i, 2] = s2
        estimator_predict_block(kind, epar, s0, s1, s2, Pi, vf, wf, vl, wl, d[i], dt, cg, sg, cp,
                                sp, Qd[i], s_prior[i], P_prior[i], T, A, SIG)
