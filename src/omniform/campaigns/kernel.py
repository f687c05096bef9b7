"""Compiled closed loop for Monte Carlo campaigns (numba), trial by trial.

For a block of trials and a chunk of steps the kernel performs exactly the operations of the
reference loop :func:`omniform.simulation.simulate` with the noisy-angle sensor: view angles
(eq. 3) with the trial's measurement noise, the sensor faults of
:class:`omniform.sensing.faults.FaultInjector` from the trial's fault stream, then the loop's
step :func:`omniform.compiled.loop_step_block` -- the one step body it shares with the on-robot
step: the estimator's update (``ekf``, ``iekf``, ``ukf``, ``mp-ekf``) with the NIS gate, the
range floor and the covariance repair, the lost-follower timeout and stop, the running-NIS
alarm, the scenario's controller and safety filter, the estimator's prediction -- then the
exact unicycle step (eq. 1), the truth's process noise and the metrics. Nothing is allocated
per step. ``tests/test_campaigns.py`` and ``tests/test_campaign_conformance.py`` check that it
reproduces the reference path.

Inputs come in named bundles (:class:`RunConstants`, :class:`TrialState`, :class:`Noise`,
:class:`Accumulators`, :class:`Records`), built by :mod:`omniform.campaigns.engine`.

The blocks of :mod:`omniform.compiled` are called from here; the cache of the kernel is stamped
with every compiled source of the package (:mod:`omniform.jit`), so an edit of a block
recompiles it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..blocks import det_jbar
from ..estimation.blocks import nees_block
from ..compiled import (LoopConstants, NodeState, StepInputs, StepOutputs, loop_step_block,
                        loop_work, unpack_params)
from ..compiled import wrap as _wrap

__all__ = ["run_chunk", "RunConstants", "TrialState", "Noise", "Accumulators", "Records",
           "FAULT_PARAMS", "HEALTH_COUNTS"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi

#: Entries of :attr:`RunConstants.fault_par`, as in :class:`omniform.scenarios.config.Faults`.
FAULT_PARAMS = ("outlier_probability", "outlier_sigma", "spurious_probability", "drop_probability")
#: Columns of :attr:`Accumulators.health`: follower-steps with a refused measurement, a lost
#: follower, the running-NIS alarm and a repaired covariance (the flags of ``simulate``'s
#: ``health``).
HEALTH_COUNTS = ("rejected", "lost", "diverging", "repaired")


class RunConstants(NamedTuple):
    """What every batch of a run reads and never writes.

    Attributes
    ----------
    u_leader : ndarray, shape (K, 2)
        Leader input ``(v_L, omega_L)`` at every sample.
    seg_of_step : ndarray of int64, shape (K,)
        The leader's tract of every sample.
    loop : LoopConstants
        What the loop's step reads (:func:`omniform.compiled.loop_constants`, its ``fpar``
        with the sensor's noise).
    proc_chol : ndarray, shape (q, 3, 3) or (0, 3, 3)
        Cholesky factors of ``Qd`` when the truth has process noise, else empty.
    fault_par : ndarray, shape (4,) or (0,)
        :data:`FAULT_PARAMS` when faults are injected, else empty.
    blob : ndarray of uint8, shape (K, q)
        1 where a lost-blob window hides the follower from the leader.
    """

    u_leader: np.ndarray
    seg_of_step: np.ndarray
    loop: LoopConstants
    proc_chol: np.ndarray
    fault_par: np.ndarray
    blob: np.ndarray


class TrialState(NamedTuple):
    """Everything of a block of ``B`` trials that is carried from step to step (updated in
    place).

    Attributes
    ----------
    leader : (B, 3), followers : (B, q, 3)
        True poses.
    s_prior, P_prior : (B, q, n), (B, q, 3, m)
        The estimator's ``kernel_state`` for the next step.
    ctrl : (B, q, CTRL_STATE_DIM)
        The controller's state.
    u_prev : (B, q, 2)
        The last commands (for the command rates).
    unseen : int64 (B, q)
        Steps since each follower's last accepted measurement.
    nis_ring : (B, q, W), dof_ring : int64 (B, q, W)
        The last ``W`` NIS values and their degrees of freedom.
    """

    leader: np.ndarray
    followers: np.ndarray
    s_prior: np.ndarray
    P_prior: np.ndarray
    ctrl: np.ndarray
    u_prev: np.ndarray
    unseen: np.ndarray
    nis_ring: np.ndarray
    dof_ring: np.ndarray


class Noise(NamedTuple):
    """One chunk of ``C`` steps of the trials' exact streams, trials first.

    Attributes
    ----------
    meas : (B, C, q, 3)
        Standard normals of ``(xi, psi, eta)``.
    proc : (B, C, q, 3) or (0, 1, 1, 3)
        Standard normals of the truth's process noise, or empty.
    fault_u : (B, C, 4, q, 3) or empty
        The uniforms of :class:`~omniform.sensing.faults.FaultInjector` (outlier, spurious,
        spurious value, drop), or empty when no faults are injected.
    fault_n : (B, C, q, 3) or empty
        Its normals (the outliers' errors).
    """

    meas: np.ndarray
    proc: np.ndarray
    fault_u: np.ndarray
    fault_n: np.ndarray


class Accumulators(NamedTuple):
    """Per-trial sums, updated in place.

    Attributes
    ----------
    acc_rho, acc_form : (B, S)
        Sums over steps and followers of squared ``rho - rho_hat`` and ``rho - rho_des`` per
        tract.
    acc_loop : (B, S, 5)
        Sums of squared ``psi - psi_des``, ``v_F``, ``omega_F`` and of the rates of ``v_F``,
        ``omega_F`` (from the second step on).
    min_dist : (B, S)
        The smallest distance between two robots.
    acc_nees : (B,)
        Sum over steps of each trial's 3q-state NEES.
    final_sq : (B, 2)
        Sums over followers of the squared range and formation errors at the last step.
    nees_sum : (K,)
        Sum over the block of the 3q-state NEES at every step.
    det_j1 : (B, K)
        ``det J_bar`` of follower 1 on the true state.
    health : int64 (B, 4)
        Follower-steps counted by :data:`HEALTH_COUNTS`.
    """

    acc_rho: np.ndarray
    acc_form: np.ndarray
    acc_loop: np.ndarray
    min_dist: np.ndarray
    acc_nees: np.ndarray
    final_sq: np.ndarray
    nees_sum: np.ndarray
    det_j1: np.ndarray
    health: np.ndarray


class Records(NamedTuple):
    """Decimated time series: every ``every``-th step (``every > 0``) at index
    ``k // every``; arrays with a zero first axis when nothing is recorded.

    Attributes
    ----------
    every : int
    s_true, s_est : (B, Kr, q, 3); P : (B, Kr, q, 3, 3); u : (B, Kr, q, 2)
    leader : (B, Kr, 3); follower : (B, Kr, q, 3); nis : (B, Kr, q)
    """

    every: int
    s_true: np.ndarray
    s_est: np.ndarray
    P: np.ndarray
    u: np.ndarray
    leader: np.ndarray
    follower: np.ndarray
    nis: np.ndarray


@nb.njit(cache=True, error_model="numpy", forceinline=True, fastmath=False)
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


@nb.njit(cache=True, error_model="numpy", forceinline=True, fastmath=False)
def _fault_angle(a, u_out, n_out, u_sp, u_val, p_out, sig_out, p_sp):
    """An outlier, then a spurious blob, on one view angle (:class:`FaultInjector`'s order)."""
    if u_out < p_out:
        a = _wrap(a + sig_out * n_out)
    if u_sp < p_sp:
        a = _wrap(_TWO_PI * u_val - _PI)
    return a


@nb.njit(cache=True, error_model="numpy", fastmath=False)
def run_chunk(k0, const, state, noise, acc, rec):
    """Advance a block of trials by ``noise.meas.shape[1]`` steps starting at step ``k0``.

    ``const`` (:class:`RunConstants`) is read; ``state`` (:class:`TrialState`), ``acc``
    (:class:`Accumulators`) and ``rec`` (:class:`Records`) are updated in place; ``noise``
    (:class:`Noise`) holds the chunk's draws.
    """
    # every array taken out of its bundle once: an attribute read inside the loops would take
    # (and drop) a reference to the array each time
    leader = state.leader
    followers = state.followers
    u_prev = state.u_prev
    meas_noise = noise.meas
    fault_u = noise.fault_u
    fault_n = noise.fault_n
    proc_noise = noise.proc
    seg_of_step = const.seg_of_step
    blob = const.blob
    loop_const = const.loop
    proc_chol = const.proc_chol
    acc_rho = acc.acc_rho
    acc_form = acc.acc_form
    acc_loop = acc.acc_loop
    min_dist = acc.min_dist
    acc_nees = acc.acc_nees
    final_sq = acc.final_sq
    nees_sum = acc.nees_sum
    det_j1 = acc.det_j1
    health = acc.health
    rec_s_true = rec.s_true
    rec_s_est = rec.s_est
    rec_P = rec.P
    rec_u = rec.u
    rec_leader = rec.leader
    rec_follower = rec.follower
    rec_nis = rec.nis
    B = leader.shape[0]
    C = meas_noise.shape[1]
    q = followers.shape[1]
    u_leader = const.u_leader
    d = loop_const.d
    s_des = loop_const.s_des
    dt, _, _, _, _, _, sig_xi, sig_psi, sig_eta, _, _ = unpack_params(loop_const.fpar)
    K_total = u_leader.shape[0]
    has_proc = const.proc_chol.shape[0] > 0
    faults_on = const.fault_par.shape[0] > 0
    p_out = p_sp = p_drop = sig_out = 0.0
    if faults_on:
        p_out = const.fault_par[0]
        sig_out = const.fault_par[1]
        p_sp = const.fault_par[2]
        p_drop = const.fault_par[3]
    rec_every = rec.every
    work = loop_work(q)
    y = np.empty((q, 2))
    uf = np.empty((q, 2))
    csf = np.empty((q, 2))
    post = np.empty((q, 3))
    Ppost = np.empty((q, 3, 3))
    nis = np.empty(q)
    rejected = np.empty(q, dtype=np.bool_)
    lost = np.empty(q, dtype=np.bool_)
    diverging = np.empty(q, dtype=np.bool_)
    repaired = np.empty(q, dtype=np.bool_)
    safe = np.empty(q, dtype=np.bool_)
    truth = np.empty((q, 7))  # rho, psi, beta, cos psi, sin psi, cos beta, sin beta
    marker = np.empty((q, 2))
    ang = np.empty((q, 3))
    out = StepOutputs(post, Ppost, uf, nis, rejected, lost, diverging, repaired, safe)
    for b in range(B):
        trial = NodeState(state.s_prior[b], state.P_prior[b], state.ctrl[b], state.unseen[b],
                          state.nis_ring[b], state.dof_ring[b])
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
            rec_now = rec_every > 0 and k % rec_every == 0
            r_idx = k // rec_every if rec_every > 0 else 0
            # ---- sensor: true polar state, view angles with noise (sensing.AngleSensor) ----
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
                # The true psi is the bearing of P; the true eta follows from xi and the
                # headings: theta_F + eta = theta_L + xi + pi.
                xi_t = _wrap(math.atan2(fy - ly, fx - lx) - lth)
                eta_t = _wrap(xi_t + beta_t + _PI)
                ang[i, 0] = _wrap(xi_t + meas_noise[b, c, i, 0] * sig_xi)
                ang[i, 1] = _wrap(psi_t + meas_noise[b, c, i, 1] * sig_psi)
                ang[i, 2] = _wrap(eta_t + meas_noise[b, c, i, 2] * sig_eta)
            # ---- injected faults (sensing.faults.FaultInjector.apply) ----
            if faults_on:
                fu = fault_u
                fn = fault_n
                lead_gone = fu[b, c, 3, 0, 0] < p_drop
                for i in range(q):
                    for m in range(3):
                        ang[i, m] = _fault_angle(ang[i, m], fu[b, c, 0, i, m], fn[b, c, i, m],
                                                 fu[b, c, 1, i, m], fu[b, c, 2, i, m],
                                                 p_out, sig_out, p_sp)
                    if lead_gone or blob[k, i] != 0:
                        ang[i, 0] = np.nan
                        ang[i, 1] = np.nan
                    if fu[b, c, 3, i, 2] < p_drop:
                        ang[i, 2] = np.nan
            for i in range(q):
                y[i, 0] = ang[i, 1]
                y[i, 1] = _wrap(-ang[i, 0] + ang[i, 2] + _PI)
            # ---- the loop's step: update, health, control, safety, prediction ----
            loop_step_block(loop_const, trial, StepInputs(y, vl, wl, k, dt, 1.0), out, work)
            # ---- metrics and records ----
            nees_b = 0.0
            for i in range(q):
                # NEES of this block (consistency.nees)
                e0 = truth[i, 0] - post[i, 0]
                e1 = _wrap(truth[i, 1] - post[i, 1])
                e2 = _wrap(truth[i, 2] - post[i, 2])
                nees_b += nees_block(e0, e1, e2, (Ppost[i, 0, 0], Ppost[i, 0, 1], Ppost[i, 0, 2],
                                                  Ppost[i, 1, 1], Ppost[i, 1, 2], Ppost[i, 2, 2]))
                health[b, 0] += 1 if rejected[i] else 0
                health[b, 1] += 1 if lost[i] else 0
                health[b, 2] += 1 if diverging[i] else 0
                health[b, 3] += 1 if repaired[i] else 0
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
                rho_t = truth[i, 0]
                # det J_bar on the true state; sin/cos of psi_t and beta_t from the geometry
                cpt = truth[i, 3]
                spt = truth[i, 4]
                cbt = truth[i, 5]
                sbt = truth[i, 6]
                sgt = sbt * cpt + cbt * spt
                cgt = cbt * cpt - sbt * spt
                dj = det_jbar(rho_t, vf, wf, vl, di, cgt, sgt, spt)
                if i == 0:
                    det_j1[b, k] = dj
                er = rho_t - post[i, 0]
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
                if rec_now:
                    for r in range(3):
                        rec_s_true[b, r_idx, i, r] = truth[i, r]
                        rec_s_est[b, r_idx, i, r] = post[i, r]
                        rec_follower[b, r_idx, i, r] = followers[b, i, r]
                        for cc in range(3):
                            rec_P[b, r_idx, i, r, cc] = Ppost[i, r, cc]
                    rec_u[b, r_idx, i, 0] = vf
                    rec_u[b, r_idx, i, 1] = wf
                    rec_nis[b, r_idx, i] = nis[i]
            nees_sum[k] += nees_b
            acc_nees[b] += nees_b
            if rec_now:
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


@nb.njit(cache=True, error_model="numpy", fastmath=False)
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
