"""Compiled closed loop for Monte Carlo campaigns (numba).

The kernel performs, for a block of trials and a chunk of steps, exactly the operations of the
reference loop :func:`omniform.simulation.simulate` with the noisy-angle sensor — view angles
(eq. 3), the estimator's update with the range floor and the covariance repair (the blocks of
:mod:`omniform.compiled` for the estimators that declare a compiled path: ``ekf``, ``iekf``,
``ukf``, ``mp-ekf``, whose updates share ``masked_innovation``), the scenario's
controller (eqs. (19)-(20) by default) and safety filter, the estimator's prediction and the
exact unicycle step (eq. 1) — written
as scalar loops so that nothing is allocated per step. ``tests/test_campaigns.py`` checks that
it reproduces the reference path.

The blocks of :mod:`omniform.compiled` are inlined here; the cache of the kernel is stamped with
every compiled source of the package (:mod:`omniform.jit`), so an edit of a block recompiles it.
"""

from __future__ import annotations

import math

import numba as nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..compiled import controller_block, estimator_predict_block, estimator_update_block, safety_block
from ..compiled import unpack_params
from ..compiled import wrap as _wrap

__all__ = ["run_chunk"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@nb.njit(cache=True, error_model="numpy", inline="always")
def _cos_sin_sinc(h):
    """``cos h, sin h, sin(h)/h``; Taylor series for the small half-turns of one step (the
    truncation error is below 1e-17 for ``|h| < 0.05``), the library otherwise."""
    if abs(h) < 0.05:
        h2 = h * h
        sinc = 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0 * (1.0 - h2 / 72.0)))
        c = 1.0 - h2 / 2.0 * (1.0 - h2 / 12.0 * (1.0 - h2 / 30.0 * (1.0 - h2 / 56.0 * (1.0 - h2 / 90.0))))
        return c, h * sinc, sinc
    s = math.sin(h)
    return math.cos(h), s, s / h


@nb.njit(cache=True, error_model="numpy")
def run_chunk(
    k0,
    u_leader,
    seg_of_step,
    leader,
    followers,
    s_prior,
    P_prior,
    meas_noise,
    proc_chol,
    proc_noise,
    d,
    Qd,
    R,
    s_des,
    gains,
    fpar,
    acc_rho,
    acc_form,
    acc_nees,
    final_sq,
    nees_sum,
    det_j1,
    rec_every,
    rec_s_true,
    rec_s_est,
    rec_P,
    rec_u,
    rec_leader,
    rec_follower,
    rec_nis,
    est_kind,
    epar,
    ccode,
    cpar,
    ctrl_state,
    u_prev,
    acc_loop,
    min_dist,
):
    """Advance a block of trials by ``meas_noise.shape[1]`` steps starting at step ``k0``.

    State arrays are updated in place: ``leader`` (B, 3), ``followers`` (B, q, 3),
    ``s_prior`` (B, q, 3), ``P_prior`` (B, q, 3, 3) hold the world and the EKF prior of the next
    step, ``ctrl_state`` (B, q, CTRL_STATE_DIM) the controller's state and ``u_prev`` (B, q, 2)
    the last commands. ``meas_noise`` (B, C, q, 3) are standard normals of ``(xi, psi, eta)``;
    ``proc_noise`` (B, C, q, 3) those of the truth's process noise when ``proc_chol`` (q, 3, 3)
    is non-empty. ``(ccode, cpar)`` select the controller and the safety filter
    (:func:`omniform.compiled.pack_controller`). Accumulators per trial and tract: ``acc_rho``,
    ``acc_form`` (B, S) sums of squared ``rho - rho_hat`` and ``rho - rho_des``; ``acc_loop``
    (B, S, 5) sums of squared ``psi - psi_des``, ``v_F``, ``omega_F`` and of the rates of
    ``v_F``, ``omega_F`` (from the second step on); ``min_dist`` (B, S) the smallest distance
    between two robots; ``acc_nees`` (B,) the sum over steps of each trial's NEES;
    ``final_sq`` (B, 2) the sums over followers of the squared range and formation errors at
    the last step; ``nees_sum`` (K,) sum over the block of the 3q-state NEES; ``det_j1`` (B, K)
    ``det J_bar`` of follower 1. Every ``rec_every``-th step (``rec_every > 0``) the state is
    recorded into the ``rec_*`` arrays at index ``k // rec_every`` (``rec_nis``: the
    update's NIS). ``est_kind`` and ``epar``
    choose the estimator's block (its ``kernel_id`` and ``kernel_params``); ``s_prior`` and
    ``P_prior`` then hold its ``kernel_state``.
    """
    B = leader.shape[0]
    C = meas_noise.shape[1]
    q = followers.shape[1]
    dt, rho_min, v_max, w_max, sat_v, sat_w, sig_xi, sig_psi, sig_eta, rho_floor, eig_floor = unpack_params(fpar)
    K_total = u_leader.shape[0]
    has_proc = proc_chol.shape[0] > 0
    SIG = np.empty((7, 3))
    safety_on = cpar[6] > 0.5
    T = np.empty((3, 3))
    A = np.empty((3, 3))
    Kg = np.empty((3, 2))
    uf = np.empty((q, 2))
    csf = np.empty((q, 2))
    post = np.empty((q, 3))
    Ppost = np.empty((q, 3, 3))
    truth = np.empty((q, 7))  # rho, psi, beta, cos psi, sin psi, cos beta, sin beta
    marker = np.empty((q, 2))
    safe = np.empty(q, dtype=np.bool_)
    As = np.empty((q, 2))
    bs = np.empty(q)
    Cs = np.empty((1 + q + q * (q - 1) // 2, 2))
    no_gate = np.empty(0)
    for b in range(B):
        for c in range(C):
            k = k0 + c
            if k >= K_total:
                break
            vl = u_leader[k, 0]
            wl = u_leader[k, 1]
            lx = leader[b, 0]
            ly = leader[b, 1]
            lth = leader[b, 2]
            cl = math.cos(lth)
            sl = math.sin(lth)
            seg = seg_of_step[k]
            nees_b = 0.0
            rec = rec_every > 0 and k % rec_every == 0
            r_idx = k // rec_every if rec_every > 0 else 0
            for i in range(q):
                fx = followers[b, i, 0]
                fy = followers[b, i, 1]
                fth = followers[b, i, 2]
                cf = math.cos(fth)
                sf = math.sin(fth)
                csf[i, 0] = cf
                csf[i, 1] = sf
                di = d[i]
                px = fx + di * cf
                py = fy + di * sf
                marker[i, 0] = px
                marker[i, 1] = py
                # true polar state (geometry.polar_from_poses)
                ddx = px - lx
                ddy = py - ly
                bx = cl * ddx + sl * ddy
                by = -sl * ddx + cl * ddy
                rho_t = math.sqrt(bx * bx + by * by)
                psi_t = math.atan2(by, bx)
                beta_t = _wrap(lth - fth)
                truth[i, 0] = rho_t
                truth[i, 1] = psi_t
                truth[i, 2] = beta_t
                truth[i, 3] = bx / rho_t
                truth[i, 4] = by / rho_t
                truth[i, 5] = cl * cf + sl * sf
                truth[i, 6] = sl * cf - cl * sf
                # measured view angles (sensing.true_view_angles + noise). The true psi is the
                # bearing of P; the true eta follows from xi and the headings:
                # theta_F + eta = theta_L + xi + pi.
                xi_t = _wrap(math.atan2(fy - ly, fx - lx) - lth)
                eta_t = _wrap(xi_t + beta_t + _PI)
                xi = _wrap(xi_t + meas_noise[b, c, i, 0] * sig_xi)
                psi_m = _wrap(psi_t + meas_noise[b, c, i, 1] * sig_psi)
                eta = _wrap(eta_t + meas_noise[b, c, i, 2] * sig_eta)
                y0 = psi_m
                y1 = _wrap(-xi + eta + _PI)
                m0 = 1.0
                m1 = 1.0
                # ---- estimator update, range floor, covariance repair (simulation.step) ----
                Pp = Ppost[i]
                s0, s1, s2, _nis, _rej, _rep = estimator_update_block(
                    est_kind, epar, s_prior[b, i], P_prior[b, i], y0, y1, m0, m1, R[i], no_gate,
                    False, rho_floor, eig_floor, Pp, T, A, Kg, SIG,
                )
                post[i, 0] = s0
                post[i, 1] = s1
                post[i, 2] = s2
                if rec:
                    rec_nis[b, r_idx, i] = _nis
                # ---- NEES of this block (consistency.nees) ----
                e0 = rho_t - s0
                e1 = _wrap(psi_t - s1)
                e2 = _wrap(beta_t - s2)
                c00 = Pp[1, 1] * Pp[2, 2] - Pp[1, 2] * Pp[2, 1]
                c01 = -(Pp[1, 0] * Pp[2, 2] - Pp[1, 2] * Pp[2, 0])
                c02 = Pp[1, 0] * Pp[2, 1] - Pp[1, 1] * Pp[2, 0]
                c11 = Pp[0, 0] * Pp[2, 2] - Pp[0, 2] * Pp[2, 0]
                c12 = -(Pp[0, 0] * Pp[2, 1] - Pp[0, 1] * Pp[2, 0])
                c22 = Pp[0, 0] * Pp[1, 1] - Pp[0, 1] * Pp[1, 0]
                detP = Pp[0, 0] * c00 + Pp[0, 1] * c01 + Pp[0, 2] * c02
                quad = (c00 * e0 * e0 + c11 * e1 * e1 + c22 * e2 * e2
                        + 2.0 * (c01 * e0 * e1 + c02 * e0 * e2 + c12 * e1 * e2))
                nees_b += quad / detP
            # ---- control (control.Controller.control), then the safety filter ----
            for i in range(q):
                vf, wf = controller_block(
                    ccode, cpar, post[i, 0], post[i, 1], post[i, 2], Ppost[i, 0, 0],
                    ctrl_state[b, i], s_des[i, 0], s_des[i, 1], gains[i, 0], gains[i, 1], d[i],
                    vl, wl, dt, rho_min, v_max, w_max, sat_v, sat_w,
                )
                uf[i, 0] = vf
                uf[i, 1] = wf
            if safety_on:
                safety_block(post, uf, vl, d, cpar, safe, As, bs, Cs)
            # ---- metrics, records, EKF prediction ----
            dmin = np.inf
            for i in range(q):
                if truth[i, 0] < dmin:
                    dmin = truth[i, 0]
                for j in range(i + 1, q):
                    dd = math.hypot(marker[i, 0] - marker[j, 0], marker[i, 1] - marker[j, 1])
                    if dd < dmin:
                        dmin = dd
            if dmin < min_dist[b, seg]:
                min_dist[b, seg] = dmin
            for i in range(q):
                di = d[i]
                vf = uf[i, 0]
                wf = uf[i, 1]
                s0 = post[i, 0]
                s1 = post[i, 1]
                s2 = post[i, 2]
                Pp = Ppost[i]
                rho_t = truth[i, 0]
                # det J_bar on the true state; sin/cos of psi_t and beta_t from the geometry
                cpt = truth[i, 3]
                spt = truth[i, 4]
                cbt = truth[i, 5]
                sbt = truth[i, 6]
                sgt = sbt * cpt + cbt * spt
                cgt = cbt * cpt - sbt * spt
                dj = (-vf * sgt + di * wf * cgt + vl * spt) / (rho_t * rho_t)
                if i == 0:
                    det_j1[b, k] = dj
                er = rho_t - s0
                ef = rho_t - s_des[i, 0]
                ep = _wrap(truth[i, 1] - s_des[i, 1])
                acc_rho[b, seg] += er * er
                acc_form[b, seg] += ef * ef
                acc_loop[b, seg, 0] += ep * ep
                acc_loop[b, seg, 1] += vf * vf
                acc_loop[b, seg, 2] += wf * wf
                if k > 0:
                    dv = (vf - u_prev[b, i, 0]) / dt
                    dw = (wf - u_prev[b, i, 1]) / dt
                    acc_loop[b, seg, 3] += dv * dv
                    acc_loop[b, seg, 4] += dw * dw
                u_prev[b, i, 0] = vf
                u_prev[b, i, 1] = wf
                if k == K_total - 1:
                    final_sq[b, 0] += er * er
                    final_sq[b, 1] += ef * ef
                if rec:
                    rec_s_true[b, r_idx, i, 0] = rho_t
                    rec_s_true[b, r_idx, i, 1] = truth[i, 1]
                    rec_s_true[b, r_idx, i, 2] = truth[i, 2]
                    rec_s_est[b, r_idx, i, 0] = s0
                    rec_s_est[b, r_idx, i, 1] = s1
                    rec_s_est[b, r_idx, i, 2] = s2
                    for r in range(3):
                        for cc in range(3):
                            rec_P[b, r_idx, i, r, cc] = Pp[r, cc]
                    rec_u[b, r_idx, i, 0] = vf
                    rec_u[b, r_idx, i, 1] = wf
                    rec_follower[b, r_idx, i, 0] = followers[b, i, 0]
                    rec_follower[b, r_idx, i, 1] = followers[b, i, 1]
                    rec_follower[b, r_idx, i, 2] = followers[b, i, 2]
                # ---- estimator prediction ----
                if k + 1 < K_total:
                    g = s1 + s2
                    estimator_predict_block(est_kind, epar, s0, s1, s2, Pp, vf, wf, vl, wl, di, dt,
                                            math.cos(g), math.sin(g), math.cos(s1), math.sin(s1),
                                            Qd[i], s_prior[b, i], P_prior[b, i], T, A,
                                            SIG)
            nees_sum[k] += nees_b
            acc_nees[b] += nees_b
            if rec:
                rec_leader[b, r_idx, 0] = lx
                rec_leader[b, r_idx, 1] = ly
                rec_leader[b, r_idx, 2] = lth
            # ---- world step (models.unicycle_step) ----
            if k + 1 < K_total:
                dth = wl * dt
                h = 0.5 * dth
                chord = vl * dt * (math.sin(h) / h if h != 0.0 else 1.0)
                mid = lth + 0.5 * dth
                leader[b, 0] = lx + chord * math.cos(mid)
                leader[b, 1] = ly + chord * math.sin(mid)
                leader[b, 2] = _wrap(lth + dth)
                for i in range(q):
                    fth = followers[b, i, 2]
                    dth = uf[i, 1] * dt
                    h = 0.5 * dth
                    ch, sh, sinc = _cos_sin_sinc(h)
                    chord = uf[i, 0] * dt * sinc
                    # cos/sin of the mid heading fth + h by the addition formulas, with the
                    # cos/sin of fth computed for the marker at the start of the step
                    cf = csf[i, 0]
                    sf = csf[i, 1]
                    followers[b, i, 0] = followers[b, i, 0] + chord * (cf * ch - sf * sh)
                    followers[b, i, 1] = followers[b, i, 1] + chord * (sf * ch + cf * sh)
                    followers[b, i, 2] = _wrap(fth + dth)
                if has_proc:
                    _truth_process_noise(b, c, leader, followers, d, proc_chol, proc_noise)


@nb.njit(cache=True, error_model="numpy")
def _truth_process_noise(b, c, leader, followers, d, chol, noise):
    """Perturb the true polar state by ``chol @ w`` and rebuild the follower poses."""
    lx = leader[b, 0]
    ly = leader[b, 1]
    lth = leader[b, 2]
    cl = math.cos(lth)
    sl = math.sin(lth)
    for i in range(followers.shape[1]):
        fx = followers[b, i, 0]
        fy = followers[b, i, 1]
        fth = followers[b, i, 2]
        px = fx + d[i] * math.cos(fth) - lx
        py = fy + d[i] * math.sin(fth) - ly
        bx = cl * px + sl * py
        by = -sl * px + cl * py
        s = np.empty(3)
        s[0] = math.hypot(bx, by)
        s[1] = math.atan2(by, bx)
        s[2] = _wrap(lth - fth)
        for r in range(3):
            acc = 0.0
            for j in range(3):
                acc += chol[i, r, j] * noise[b, c, i, j]
            s[r] += acc
        thf = lth - s[2]
        mx = lx + s[0] * math.cos(lth + s[1])
        my = ly + s[0] * math.sin(lth + s[1])
        followers[b, i, 0] = mx - d[i] * math.cos(thf)
        followers[b, i, 1] = my - d[i] * math.sin(thf)
        followers[b, i, 2] = _wrap(thf)
