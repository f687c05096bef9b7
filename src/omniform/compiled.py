"""Compiled building blocks of the loop (numba), shared by the campaign kernel and the on-robot
step.

Each block does for one follower what the batched numpy functions do for many:

* :func:`update_block` -- :func:`omniform.estimation.ekf_update` (masked components, wrapped
  innovations, Joseph form, optional NIS gate);
* :func:`control_block` -- :func:`omniform.control.formation_control` (eqs. 19-20);
* :func:`controller_block` -- every compiled ``controller.kind`` (:mod:`omniform.control`),
  dispatched on :data:`CONTROLLER_CODES`, and :func:`safety_block`, the CBF safety filter;
* :func:`predict_block` -- :func:`omniform.estimation.ekf_predict` (Sec. III-E), from
  :func:`transition_block` (the Euler step and its Jacobian) and
  :func:`covariance_predict_block`;
* :func:`estimator_update_block`, :func:`estimator_predict_block` -- the update (with the range
  floor and the covariance repair) and the prediction of the estimator chosen by its
  ``kernel_id`` (:mod:`omniform.estimation.base`): the EKF, or the EKF in inverse-range
  coordinates (:class:`omniform.estimation.mp_ekf.MPEKF`) which carries ``(1/rho, psi, beta)``
  between steps and hands the polar moments to the rest of the loop, the unscented filter,
  or the iterated EKF (:func:`iekf_update_block`, made of the EKF's blocks), which carries
  the posterior and inputs of its last prediction as well;
* :func:`loop_step_block` -- :func:`omniform.simulation.closed_loop_update` followed by
  :func:`~omniform.simulation.closed_loop_predict` for the ``q`` followers of one leader,
  with the loop's health logic (NIS gate, range floor, covariance repair, lost-follower
  timeout, running-NIS alarm, stop when lost): the one step body of the on-robot step
  :func:`node_step` and of the campaign kernel :func:`omniform.campaigns.kernel.run_chunk`.

``tests/test_compiled.py`` and ``tests/test_campaigns.py`` check them against the numpy
reference.
"""

from __future__ import annotations

import math

import numba as nb
from . import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from .blocks import euler_transition, polar_rates

__all__ = ["wrap", "update_block", "control_block", "predict_block", "node_step", "KernelParams",
           "pack_params", "ControlKernelParams", "CONTROLLER_CODES", "pack_controller",
           "controller_block", "safety_block", "CTRL_STATE_DIM", "node_predict",
           "initial_controller_state", "estimator_update_block", "estimator_predict_block",
           "EST_EKF", "EST_MP_EKF", "EST_UKF", "EST_IEKF", "ukf_update_block",
           "transition_block", "covariance_predict_block", "iekf_update_block",
           "IEKF_STATE_SIZE", "IEKF_COV_COLUMNS",
           "ukf_predict_block", "masked_innovation", "loop_step_block", "loop_work",
           "predict_followers_block", "LOOP_WORK"]

#: ``kernel_id`` of the estimators with a compiled block.
EST_EKF, EST_MP_EKF, EST_UKF, EST_IEKF = 0, 1, 2, 3

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_JIT = dict(cache=True, error_model="numpy")


class KernelParams:
    """Names of the float parameters packed into the kernels' ``fpar`` vector."""

    DT, RHO_MIN, V_MAX, OMEGA_MAX, SAT_V, SAT_W, SIG_XI, SIG_PSI, SIG_ETA, RHO_FLOOR, EIG_FLOOR = range(11)
    SIZE = 11


def pack_params(params, sigma=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The ``fpar`` vector of a :class:`~omniform.simulation.LoopParams` (and sensor noise)."""
    g = params.controller.base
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


@nb.njit(forceinline=True, **_JIT)
def unpack_params(fpar):
    """``(dt, rho_min, v_max, omega_max, saturate_v, saturate_omega, sigma_xi, sigma_psi,
    sigma_eta, rho_floor, eigenvalue_floor)`` from a :func:`pack_params` vector."""
    return (fpar[0], fpar[1], fpar[2], fpar[3], fpar[4] > 0.5, fpar[5] > 0.5,
            fpar[6], fpar[7], fpar[8], fpar[9], fpar[10])


@nb.njit(forceinline=True, **_JIT)
def wrap(a):
    """:func:`omniform.geometry.wrap_angle` for one angle (fast exit when already in range)."""
    if a > -_PI and a <= _PI:
        return a
    w = a - _TWO_PI * np.rint(a / _TWO_PI)
    if w <= -_PI:
        w += _TWO_PI
    return w


@nb.njit(forceinline=True, **_JIT)
def masked_innovation(S00, S01, S10, S11, y0, y1, z0, z1, m0, m1, gate, force):
    """Innovation, inverse innovation covariance, NIS and gate of a masked 2-component
    measurement, shared by every compiled update.

    ``S`` is the unmasked innovation covariance ``P_zz + R`` of the measurement
    ``(y0, y1)`` with predicted value ``(z0, z1)`` and presence ``(m0, m1)`` in {0, 1}. An
    absent component gets unit variance and no correlation, so its row of the inverse is the
    unit row and its innovation is zero: the update then acts through the present component
    only, as the numpy filters do by dropping it. ``gate`` (3,) holds the NIS thresholds by
    number of present components (empty: no gate); ``force`` bypasses it.

    Returns ``(nu0, nu1, Sm, Si, nis, rejected)``: the wrapped, masked innovation, the masked
    ``S`` and its inverse as ``(00, 01, 10, 11)`` tuples, the NIS ``nu^T S^-1 nu`` and whether
    the gate refused the measurement.
    """
    S00 = S00 * m0 + (1.0 - m0)
    S11 = S11 * m1 + (1.0 - m1)
    S01 = S01 * m0 * m1
    S10 = S10 * m0 * m1
    det = S00 * S11 - S01 * S10
    i00 = S11 / det
    i01 = -S01 / det
    i10 = -S10 / det
    i11 = S00 / det
    nu0 = wrap((y0 if m0 > 0.0 else 0.0) - z0) * m0
    nu1 = wrap((y1 if m1 > 0.0 else 0.0) - z1) * m1
    nis = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i10 * nu0 + i11 * nu1)
    n_used = int(m0 + m1)
    rejected = gate.shape[0] > 0 and n_used > 0 and not force and nis > gate[n_used]
    return nu0, nu1, (S00, S01, S10, S11), (i00, i01, i10, i11), nis, rejected


@nb.njit(forceinline=True, **_JIT)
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
    nu0, nu1, _, Si, nis, rejected = masked_innovation(
        P[1, 1] + R[0, 0], P[1, 2] + R[0, 1], P[2, 1] + R[1, 0], P[2, 2] + R[1, 1],
        y0, y1, s1, s2, m0, m1, gate, force)
    i00, i01, i10, i11 = Si
    if rejected:
        return s0, wrap(s1), wrap(s2), nis, True
    R00 = R[0, 0] * m0 + (1.0 - m0)  # the masked R of the Joseph form below
    R01 = R[0, 1] * m0 * m1
    R10 = R[1, 0] * m0 * m1
    R11 = R[1, 1] * m1 + (1.0 - m1)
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


@nb.njit(forceinline=True, **_JIT)
def control_block(s0, s1, s2, rho_des, psi_des, k1, k2, d, vl, wl, rho_min, v_max, w_max, sat_v, sat_w):
    """Feedback-linearizing control (eqs. 19-20) of one follower on its estimate, for a fixed
    formation (:func:`tracking_block` with zero reference rates).

    Returns ``(v_F, omega_F, cos g, sin g, cos psi, sin psi)``; the trigonometric values are
    reused by the prediction.
    """
    vf, wf = tracking_block(s0, s1, s2, rho_des, psi_des, 0.0, 0.0, k1, k2, d, vl, wl,
                            rho_min, v_max, w_max, sat_v, sat_w)
    g = s1 + s2
    return vf, wf, math.cos(g), math.sin(g), math.cos(s1), math.sin(s1)


class ControlKernelParams:
    """Names of the float parameters packed into the controller's ``cpar`` vector."""

    AMPLITUDE, FREQUENCY, SWITCH, SIGMA_TARGET, TIME_CONSTANT, V_MIN, SAFETY, SAFE_D, SAFE_RATE = range(9)
    SIZE = 9


#: ``controller.kind`` -> integer code of :func:`controller_block`.
CONTROLLER_CODES = {"paper": 0, "sinusoid": 1, "active": 2, "dynamic-extension": 3}

#: Width of the controller-state arrays of the compiled loops (the largest ``state_dim``).
CTRL_STATE_DIM = 2


def pack_controller(controller, safety=None):
    """``(code, cpar)`` of a :class:`~omniform.control.Controller` and optional
    :class:`~omniform.control.SafetyParams` for :func:`controller_block` / :func:`safety_block`.

    Raises ``ValueError`` for a controller without a compiled block (``capabilities.compiled``).
    """
    if not controller.capabilities.compiled or controller.kind not in CONTROLLER_CODES:
        raise ValueError(f"controller.kind {controller.kind!r} has no compiled block; "
                         "use `omniform simulate`")
    P = ControlKernelParams
    cpar = np.zeros(P.SIZE)
    o = controller.options
    if controller.kind == "sinusoid":
        cpar[P.AMPLITUDE], cpar[P.FREQUENCY], cpar[P.SWITCH] = o.amplitude, o.frequency, o.turn_rate_threshold
    elif controller.kind == "active":
        cpar[P.AMPLITUDE], cpar[P.FREQUENCY], cpar[P.SWITCH] = o.amplitude_max, o.frequency, o.det_j_target
        cpar[P.SIGMA_TARGET], cpar[P.TIME_CONSTANT] = o.sigma_rho_target, o.time_constant
    elif controller.kind == "dynamic-extension":
        cpar[P.V_MIN] = o.v_min
    if safety is not None:
        cpar[P.SAFETY], cpar[P.SAFE_D], cpar[P.SAFE_RATE] = 1.0, safety.distance + safety.margin, safety.rate
    return CONTROLLER_CODES[controller.kind], cpar


def initial_controller_state(controller, s_hat, u_l) -> np.ndarray:
    """The controller's initial state padded to :data:`CTRL_STATE_DIM` columns."""
    st = controller.initial_state(s_hat, u_l)
    out = np.zeros(st.shape[:-1] + (CTRL_STATE_DIM,))
    out[..., : st.shape[-1]] = st
    return np.ascontiguousarray(out)


@nb.njit(forceinline=True, **_JIT)
def tracking_block(s0, s1, s2, rho_ref, psi_ref, rho_ref_dot, psi_ref_dot, k1, k2, d, vl, wl,
                   rho_min, v_max, w_max, sat_v, sat_w):
    """:func:`control_block` tracking a moving reference with its rate fed forward."""
    rho_c = s0 if s0 > rho_min else rho_min
    g = s1 + s2
    cg = math.cos(g)
    sg = math.sin(g)
    cp = math.cos(s1)
    sp = math.sin(s1)
    w_rho = -k1 * (rho_c - rho_ref) + rho_ref_dot + vl * cp
    w_psi = -k2 * wrap(s1 - psi_ref) + psi_ref_dot - vl * sp / rho_c + wl
    vf = cg * w_rho - rho_c * sg * w_psi
    wf = (sg * w_rho + rho_c * cg * w_psi) / d
    if sat_v:
        vf = min(max(vf, -v_max), v_max)
    if sat_w:
        wf = min(max(wf, -w_max), w_max)
    return vf, wf


@nb.njit(forceinline=True, **_JIT)
def _wrap_phase(phi):
    return phi - _TWO_PI * math.floor(phi / _TWO_PI)


@nb.njit(**_JIT)
def controller_block(code, cpar, s0, s1, s2, P00, cst, rho_des, psi_des, k1, k2, d, vl, wl, dt,
                     rho_min, v_max, w_max, sat_v, sat_w):
    """One follower's command of the controller ``code`` (:data:`CONTROLLER_CODES`), as the
    ``control`` method of its class in :mod:`omniform.control` computes it; the controller
    state ``cst`` (:data:`CTRL_STATE_DIM`,) is advanced in place by ``dt``. Returns
    ``(v_F, omega_F)``."""
    if code == 0:
        return tracking_block(s0, s1, s2, rho_des, psi_des, 0.0, 0.0, k1, k2, d, vl, wl,
                              rho_min, v_max, w_max, sat_v, sat_w)
    if code == 1:  # sinusoid on straight tracts
        freq = cpar[1]
        if abs(wl) <= cpar[2]:
            phi = cst[0]
            a = cpar[0]
        else:
            phi = 0.0
            a = 0.0
        vf, wf = tracking_block(s0, s1, s2, rho_des, psi_des + a * math.sin(phi), 0.0,
                                a * freq * math.cos(phi), k1, k2, d, vl, wl,
                                rho_min, v_max, w_max, sat_v, sat_w)
        cst[0] = _wrap_phase(phi + freq * dt) if abs(wl) <= cpar[2] else 0.0
        cst[1] = a
        return vf, wf
    if code == 2:  # observability-aware excitation
        freq = cpar[1]
        tau = cpar[4]
        rho = s0 if s0 > 1e-3 else 1e-3
        deficit = cpar[2] * cpar[2] - (wl / rho) * (wl / rho)
        if deficit < 0.0:
            deficit = 0.0
        target = rho * math.sqrt(2.0 * deficit) / freq
        sig = math.sqrt(P00 if P00 > 0.0 else 0.0) / cpar[3]
        scale = sig * sig
        if scale > 1.0:
            scale = 1.0
        target = target * scale
        if target > cpar[0]:
            target = cpar[0]
        phi = cst[0]
        a = cst[1]
        a_dot = (target - a) / tau
        sp_ = math.sin(phi)
        vf, wf = tracking_block(s0, s1, s2, rho_des, psi_des + a * sp_, 0.0,
                                a_dot * sp_ + a * freq * math.cos(phi), k1, k2, d, vl, wl,
                                rho_min, v_max, w_max, sat_v, sat_w)
        cst[0] = _wrap_phase(phi + freq * dt)
        cst[1] = target + (a - target) * math.exp(-dt / tau)
        return vf, wf
    # code == 3: dynamic extension (d = 0)
    v = cst[0]
    if sat_v:
        v = min(max(v, -v_max), v_max)
    rho = s0 if s0 > rho_min else rho_min
    g = s1 + s2
    cg = math.cos(g)
    sg = math.sin(g)
    cp = math.cos(s1)
    sp = math.sin(s1)
    # eq. (2) with d = 0 and the follower at speed v: rho' and psi' = turn - omega_L
    rho_dot, psi_dot, _ = polar_rates(rho, v, 0.0, vl, wl, 0.0, cg, sg, cp, sp)
    turn = psi_dot + wl
    c_rho = -v * sg * turn + vl * sp * psi_dot
    c_psi = (-v * cg * turn + vl * cp * psi_dot - rho_dot * turn) / rho
    w_rho = -2.0 * k1 * rho_dot - k1 * k1 * (rho - rho_des) - c_rho
    w_psi = -2.0 * k2 * psi_dot - k2 * k2 * wrap(s1 - psi_des) - c_psi
    v_eff = max(abs(v), cpar[5])
    if v < 0.0:
        v_eff = -v_eff
    acc = cg * w_rho - rho * sg * w_psi
    wf = (sg * w_rho + rho * cg * w_psi) / v_eff
    if sat_w:
        wf = min(max(wf, -w_max), w_max)
    cst[0] = v + acc * dt
    return v, wf


@nb.njit(**_JIT)
def safety_block(s_post, u, vl, d, cpar, active, A, b, C):
    """:func:`omniform.control.safety_filter` for the ``q`` followers of one leader: ``u``
    (q, 2) is replaced in place by the filtered commands and ``active`` (q,) says which changed.
    ``A`` (q, 2), ``b`` (q,) and ``C`` (1 + q + q(q-1)/2, 2) are scratch."""
    q = s_post.shape[0]
    D2 = cpar[7] * cpar[7]
    alpha = cpar[8]
    for i in range(q):
        pix = s_post[i, 0] * math.cos(s_post[i, 1])
        piy = s_post[i, 0] * math.sin(s_post[i, 1])
        cb = math.cos(s_post[i, 2])
        sb = math.sin(s_post[i, 2])
        lat = d[i] * u[i, 1]
        v0x = cb * u[i, 0] + sb * lat
        v0y = -sb * u[i, 0] + cb * lat
        A[0, 0] = pix
        A[0, 1] = piy
        b[0] = pix * vl - 0.5 * alpha * (pix * pix + piy * piy - D2)
        col = 1
        for j in range(q):
            if j == i:
                continue
            dx = pix - s_post[j, 0] * math.cos(s_post[j, 1])
            dy = piy - s_post[j, 0] * math.sin(s_post[j, 1])
            A[col, 0] = dx
            A[col, 1] = dy
            b[col] = -0.25 * alpha * (dx * dx + dy * dy - D2)
            col += 1
        m = q
        n = 0
        C[n, 0] = v0x
        C[n, 1] = v0y
        n += 1
        for j in range(m):
            nrm2 = A[j, 0] * A[j, 0] + A[j, 1] * A[j, 1]
            if nrm2 < 1e-300:
                nrm2 = 1e-300
            sl = (b[j] - (A[j, 0] * v0x + A[j, 1] * v0y)) / nrm2
            C[n, 0] = v0x + sl * A[j, 0]
            C[n, 1] = v0y + sl * A[j, 1]
            n += 1
        for j in range(m):
            for l in range(j + 1, m):
                det = A[j, 0] * A[l, 1] - A[j, 1] * A[l, 0]
                if abs(det) > 1e-12:
                    C[n, 0] = (b[j] * A[l, 1] - A[j, 1] * b[l]) / det
                    C[n, 1] = (A[j, 0] * b[l] - b[j] * A[l, 0]) / det
                else:
                    C[n, 0] = np.nan
                    C[n, 1] = np.nan
                n += 1
        bmax = 0.0
        for j in range(m):
            if abs(b[j]) > bmax:
                bmax = abs(b[j])
        tol = 1e-12 * (1.0 + bmax)
        best = -1
        best_cost = np.inf
        least = 0
        least_viol = np.inf
        for c in range(n):
            if math.isnan(C[c, 0]):
                continue
            viol = -np.inf
            for j in range(m):
                vj = b[j] - (A[j, 0] * C[c, 0] + A[j, 1] * C[c, 1])
                if vj > viol:
                    viol = vj
            cost = (C[c, 0] - v0x) ** 2 + (C[c, 1] - v0y) ** 2
            if viol <= tol and cost < best_cost:
                best_cost = cost
                best = c
            if viol < least_viol:
                least_viol = viol
                least = c
        if best < 0:
            best = least
        active[i] = best != 0
        if best != 0:
            vx = C[best, 0]
            vy = C[best, 1]
            u[i, 0] = cb * vx - sb * vy
            u[i, 1] = (sb * vx + cb * vy) / d[i]


@nb.njit(forceinline=True, **_JIT)
def transition_block(s0, s1, s2, vf, wf, vl, wl, d, dt, cg, sg, cp, sp):
    """Euler step of the model (eq. 2, Sec. III-E) of one follower and its Jacobian.

    ``cg, sg, cp, sp`` are the cosine and sine of ``gamma = beta + psi`` and of ``psi``. Returns
    ``(rho', psi', beta', a01, a02, a10, a11, a12)``: the next state, angles not wrapped, and
    the entries of ``A = I + dt ds'/ds``, whose rows are ``(1, a01, a02)``,
    ``(a10, a11, a12)``, ``(0, 0, 1)`` (:func:`omniform.blocks.euler_transition`, the one
    spelling of eq. (2) in compiled code).
    """
    return euler_transition(s0, s1, s2, vf, wf, vl, wl, d, dt, cg, sg, cp, sp)


@nb.njit(forceinline=True, **_JIT)
def covariance_predict_block(P, a01, a02, a10, a11, a12, Qd, out_P, T):
    """``out_P = A P A^T + Qd`` (symmetric) for the Jacobian entries of
    :func:`transition_block`; ``T`` (3, 3) is scratch."""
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


@nb.njit(forceinline=True, **_JIT)
def predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd, out_s, out_P, T, A):
    """EKF prediction of one follower through the Euler model; writes ``out_s``, ``out_P``."""
    n0, n1, n2, a01, a02, a10, a11, a12 = transition_block(s0, s1, s2, vf, wf, vl, wl, d, dt,
                                                           cg, sg, cp, sp)
    covariance_predict_block(P, a01, a02, a10, a11, a12, Qd, out_P, T)
    out_s[0] = n0
    out_s[1] = wrap(n1)
    out_s[2] = wrap(n2)


#: Layout of the iterated EKF's kernel state: ``x`` holds the prediction ``s(k|k-1)``, the
#: posterior it started from ``s(k-1|k-1)``, the inputs ``(v_F, omega_F, v_L, omega_L)``, the
#: marker offset ``d``, the period ``dt`` and a flag (1: a prediction has been made);
#: ``Px`` (3, 9) holds ``P(k|k-1)``, ``P(k-1|k-1)`` and the prediction's ``Qd`` side by side.
IEKF_STATE_SIZE, IEKF_COV_COLUMNS = 13, 9


@nb.njit(forceinline=True, **_JIT)
def _iekf_linearize(x0, x, Px, xi0, xi1, xi2, s_pred, P_pred, T):
    """Prediction of the iterated EKF linearised about ``xi``: ``s_pred = Gamma(xi) +
    A (x0 - xi)`` and ``P_pred = A P0 A^T + Qd`` (:func:`transition_block`,
    :func:`covariance_predict_block`); returns the Jacobian entries of ``A``."""
    vf, wf, vl, wl, d, dt = x[6], x[7], x[8], x[9], x[10], x[11]
    g = xi1 + xi2
    n0, n1, n2, a01, a02, a10, a11, a12 = transition_block(
        xi0, xi1, xi2, vf, wf, vl, wl, d, dt, math.cos(g), math.sin(g), math.cos(xi1), math.sin(xi1))
    r0 = x0[0] - xi0
    r1 = wrap(x0[1] - xi1)
    r2 = wrap(x0[2] - xi2)
    s_pred[0] = n0 + r0 + a01 * r1 + a02 * r2
    s_pred[1] = wrap(n1 + a10 * r0 + a11 * r1 + a12 * r2)
    s_pred[2] = wrap(n2 + r2)
    covariance_predict_block(Px[:, 3:6], a01, a02, a10, a11, a12, Px[:, 6:9], P_pred, T)
    return a01, a02, a10, a11, a12


@nb.njit(forceinline=True, **_JIT)
def iekf_update_block(x, Px, y0, y1, m0, m1, R, gate, force, epar, Pp, T, A, Kg, sig):
    """:class:`omniform.estimation.iekf.IEKF` update of one follower: the EKF update
    (:func:`update_block`), then Gauss-Newton iterates that relinearise the transition about
    the smoothed ``s(k-1|k)`` and update again (:func:`transition_block`,
    :func:`covariance_predict_block`, :func:`update_block`).

    ``x`` (13,), ``Px`` (3, 9): the kernel state (:data:`IEKF_STATE_SIZE`); ``Pp`` (3, 3) holds
    ``P(k|k-1)`` on entry and receives the posterior. ``epar`` = ``(iterations, tolerance)``;
    ``T, A`` (3, 3), ``Kg`` (3, 2) and ``sig`` (7, 3) are scratch. Returns
    ``(s0, s1, s2, nis, rejected)`` (NIS and refusal of the first iterate, as the EKF's).
    """
    o0, o1, o2, nis, rej = update_block(x, Pp, y0, y1, m0, m1, R, gate, force, T, A, Kg)
    iterations = int(epar[0])
    tol = epar[1]
    if rej or x[12] < 0.5 or iterations <= 1:
        return o0, o1, o2, nis, rej
    x0 = x[3:6]
    P0 = Px[:, 3:6]
    s_pred = sig[0]
    P_pred = sig[4:7]
    for j in range(3):
        s_pred[j] = x[j]
        for c in range(3):
            P_pred[j, c] = Px[j, c]
    # iterate 1 (the EKF) is linearised about x0
    xi0, xi1, xi2 = x0[0], x0[1], x0[2]
    g = xi1 + xi2
    _, _, _, a01, a02, a10, a11, a12 = transition_block(
        xi0, xi1, xi2, x[6], x[7], x[8], x[9], x[10], x[11], math.cos(g), math.sin(g),
        math.cos(xi1), math.sin(xi1))
    no_gate = gate[:0]
    for _ in range(iterations - 1):
        # smooth back: s(k-1|k) = x0 + P0 A^T P_pred^-1 (s(k|k) - s_pred)
        r0 = o0 - s_pred[0]
        r1 = wrap(o1 - s_pred[1])
        r2 = wrap(o2 - s_pred[2])
        c00 = P_pred[1, 1] * P_pred[2, 2] - P_pred[1, 2] * P_pred[2, 1]
        c01 = P_pred[0, 2] * P_pred[2, 1] - P_pred[0, 1] * P_pred[2, 2]
        c02 = P_pred[0, 1] * P_pred[1, 2] - P_pred[0, 2] * P_pred[1, 1]
        c10 = P_pred[1, 2] * P_pred[2, 0] - P_pred[1, 0] * P_pred[2, 2]
        c11 = P_pred[0, 0] * P_pred[2, 2] - P_pred[0, 2] * P_pred[2, 0]
        c12 = P_pred[0, 2] * P_pred[1, 0] - P_pred[0, 0] * P_pred[1, 2]
        c20 = P_pred[1, 0] * P_pred[2, 1] - P_pred[1, 1] * P_pred[2, 0]
        c21 = P_pred[0, 1] * P_pred[2, 0] - P_pred[0, 0] * P_pred[2, 1]
        c22 = P_pred[0, 0] * P_pred[1, 1] - P_pred[0, 1] * P_pred[1, 0]
        det = P_pred[0, 0] * c00 + P_pred[0, 1] * c10 + P_pred[0, 2] * c20
        z0 = (c00 * r0 + c01 * r1 + c02 * r2) / det
        z1 = (c10 * r0 + c11 * r1 + c12 * r2) / det
        z2 = (c20 * r0 + c21 * r1 + c22 * r2) / det
        v0 = z0 + a10 * z1
        v1 = a01 * z0 + a11 * z1
        v2 = a02 * z0 + a12 * z1 + z2
        n0 = x0[0] + P0[0, 0] * v0 + P0[0, 1] * v1 + P0[0, 2] * v2
        n1 = wrap(x0[1] + P0[1, 0] * v0 + P0[1, 1] * v1 + P0[1, 2] * v2)
        n2 = wrap(x0[2] + P0[2, 0] * v0 + P0[2, 1] * v1 + P0[2, 2] * v2)
        change = max(abs(n0 - xi0), abs(wrap(n1 - xi1)), abs(wrap(n2 - xi2)))
        if change < tol:
            break
        xi0, xi1, xi2 = n0, n1, n2
        a01, a02, a10, a11, a12 = _iekf_linearize(x0, x, Px, xi0, xi1, xi2, s_pred, P_pred, T)
        for j in range(3):
            for c in range(3):
                Pp[j, c] = P_pred[j, c]
        o0, o1, o2, _, _ = update_block(s_pred, Pp, y0, y1, m0, m1, R, no_gate, False, T, A, Kg)
    return o0, o1, o2, nis, False


@nb.njit(**_JIT)
def _eigh3(P):
    """Eigenvalues and eigenvectors (columns) of a symmetric 3x3 matrix by cyclic Jacobi
    rotations, to machine precision — numba's ``np.linalg.eigh`` would need SciPy's LAPACK."""
    A = P.copy()
    V = np.eye(3)
    for _ in range(50):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        scale = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        if off <= 1e-36 * scale or off == 0.0:
            break
        for p, r in ((0, 1), (0, 2), (1, 2)):
            apr = A[p, r]
            if apr == 0.0:
                continue
            theta = (A[r, r] - A[p, p]) / (2.0 * apr)
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            sn = t * c
            for k in range(3):  # A <- A J
                akp, akr = A[k, p], A[k, r]
                A[k, p] = c * akp - sn * akr
                A[k, r] = sn * akp + c * akr
            for k in range(3):  # A <- J^T A
                apk, ark = A[p, k], A[r, k]
                A[p, k] = c * apk - sn * ark
                A[r, k] = sn * apk + c * ark
            for k in range(3):
                vkp, vkr = V[k, p], V[k, r]
                V[k, p] = c * vkp - sn * vkr
                V[k, r] = sn * vkp + c * vkr
    w = np.empty(3)
    for j in range(3):
        w[j] = A[j, j]
    return w, V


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
    w, V = _eigh3(P)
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



@nb.njit(forceinline=True, **_JIT)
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


@nb.njit(forceinline=True, **_JIT)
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
    nu0, nu1, Sm, Si, nis, rejected = masked_innovation(
        S00 + R[0, 0], S01 + R[0, 1], S01 + R[1, 0], S11 + R[1, 1],
        y0, y1, zp0, zp1, m0, m1, gate, force)
    S00, S01m, S10m, S11 = Sm
    i00, i01, i10, i11 = Si
    if rejected:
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


@nb.njit(forceinline=True, **_JIT)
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
        r_dot, p_dot, b_dot = polar_rates(rho, vf, wf, vl, wl, d, math.cos(g), math.sin(g),
                                          math.cos(psi), math.sin(psi))
        rho_n = rho + dt * r_dot
        psi_n = wrap(psi + dt * p_dot)
        beta_n = wrap(beta + dt * b_dot)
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


@nb.njit(forceinline=True, **_JIT)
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
    elif kind == EST_IEKF:
        x0, x1, x2, nis, rej = iekf_update_block(x, Px, y0, y1, m0, m1, R, gate, force, epar, Pp,
                                                 T, A, Kg, sig)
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


@nb.njit(forceinline=True, **_JIT)
def estimator_predict_block(kind, epar, s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd,
                            out_x, out_Px, T, A, sig):
    """Prediction of one follower by the estimator ``kind`` from its polar posterior ``(s, P)``;
    writes the prior it carries to the next step into ``out_x``, ``out_Px``."""
    if kind == EST_UKF:
        ukf_predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, Qd, out_x, out_Px, epar, sig)
        return
    predict_block(s0, s1, s2, P, vf, wf, vl, wl, d, dt, cg, sg, cp, sp, Qd, out_x, out_Px, T, A)
    if kind == EST_IEKF:
        # keep what the next update's iterates relinearise from
        out_x[3] = s0
        out_x[4] = s1
        out_x[5] = s2
        out_x[6] = vf
        out_x[7] = wf
        out_x[8] = vl
        out_x[9] = wl
        out_x[10] = d
        out_x[11] = dt
        out_x[12] = 1.0
        for r in range(3):
            for c in range(3):
                out_Px[r, 3 + c] = P[r, c]
                out_Px[r, 6 + c] = Qd[r, c]
        return
    if kind == EST_MP_EKF:
        rho = out_x[0]
        a = -1.0 / (rho * rho)
        out_x[0] = 1.0 / rho
        out_Px[0, 0] = out_Px[0, 0] * a * a
        for j in range(1, 3):
            out_Px[0, j] = out_Px[0, j] * a
            out_Px[j, 0] = out_Px[j, 0] * a


#: Scratch of :func:`loop_step_block` for ``q`` followers (:func:`loop_work`): ``T, A`` (3, 3),
#: ``Kg`` (3, 2), ``SIG`` (7, 3), the safety filter's ``As`` (q, 2), ``bs`` (q,) and ``Cs``
#: (1 + q + q(q-1)/2, 2), and ``Qs`` (3, 3), the scaled process noise of the prediction.
LOOP_WORK = ("T", "A", "Kg", "SIG", "As", "bs", "Cs", "Qs")


@nb.njit(**_JIT)
def loop_work(q):
    """The scratch arrays of :func:`loop_step_block` (:data:`LOOP_WORK`) for ``q`` followers,
    allocated once by a host that calls the block many times."""
    return (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 2)), np.empty((7, 3)),
            np.empty((q, 2)), np.empty(q), np.empty((1 + q + q * (q - 1) // 2, 2)),
            np.empty((3, 3)))


@nb.njit(forceinline=True, **_JIT)
def loop_step_block(
    s_prior, P_prior, y, vl, wl, R, Qd, s_des, gains, d, fpar, gate,
    unseen, nis_ring, dof_ring, step, alarm, lost_timeout, stop_lost, kind, epar,
    ccode, cpar, cst, dt_pred, q_scale,
    s_post, P_post, u_f, nis, rejected, lost, diverging, repaired, safe, work,
):
    """The loop's step for the ``q`` followers of one leader, the one body of the on-robot
    step (:func:`node_step`) and of the campaign kernel
    (:func:`omniform.campaigns.kernel.run_chunk`): :func:`omniform.simulation.closed_loop_update`
    (the estimator's update with the NIS gate, bypassed for a follower lost before the
    update, the range floor and the covariance repair; the lost-follower timeout; the
    running-NIS alarm; the controller and the safety filter; zero commands for a lost
    follower when ``stop_lost``) followed by :func:`~omniform.simulation.closed_loop_predict`.

    Arguments as :func:`node_step`'s; ``work`` is the scratch of :func:`loop_work`.
    """
    q = s_prior.shape[0]
    W = nis_ring.shape[1]
    dt, rho_min, v_max, w_max, sat_v, sat_w, _, _, _, rho_floor, eig_floor = unpack_params(fpar)
    T, A, Kg, SIG, As, bs, Cs, Qs = work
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
        s_post[i, 0] = s0
        s_post[i, 1] = s1
        s_post[i, 2] = s2
    for i in range(q):
        vf, wf = controller_block(
            ccode, cpar, s_post[i, 0], s_post[i, 1], s_post[i, 2], P_post[i, 0, 0], cst[i],
            s_des[i, 0], s_des[i, 1], gains[i, 0], gains[i, 1], d[i], vl, wl, dt,
            rho_min, v_max, w_max, sat_v, sat_w,
        )
        u_f[i, 0] = vf
        u_f[i, 1] = wf
        safe[i] = False
    if cpar[6] > 0.5:
        safety_block(s_post, u_f, vl, d, cpar, safe, As, bs, Cs)
    for i in range(q):
        if stop_lost and lost[i]:
            u_f[i, 0] = 0.0
            u_f[i, 1] = 0.0
    predict_followers_block(kind, epar, s_post, P_post, u_f, vl, wl, d, dt_pred, Qd, q_scale,
                            s_prior, P_prior, T, A, SIG, Qs)


@nb.njit(**_JIT)
def node_step(
    s_prior, P_prior, y, vl, wl, R, Qd, s_des, gains, d, fpar, gate,
    unseen, nis_ring, dof_ring, step, alarm, lost_timeout, stop_lost, kind, epar,
    ccode, cpar, cst, dt_pred, q_scale,
    s_post, P_post, u_f, nis, rejected, lost, diverging, repaired, safe,
):
    """One on-robot step for ``q`` followers: update, health, control, safety filter, prediction
    (:func:`loop_step_block`).

    ``s_prior`` (q, 3), ``P_prior`` (q, 3, 3), ``unseen`` (q,), ``nis_ring`` and ``dof_ring``
    (q, W) and the controller state ``cst`` (q, :data:`CTRL_STATE_DIM`) are updated in place
    (the prior becomes that of the next step, predicted over ``dt_pred`` seconds with the
    process noise ``q_scale Qd``); the posterior, the commands and the flags are written to
    ``s_post``, ``P_post``, ``u_f``, ``nis``, ``rejected``, ``lost``, ``diverging``,
    ``repaired``, ``safe`` (safety filter active). ``fpar`` is the campaign kernel's parameter
    vector (:class:`KernelParams`); ``kind`` and ``epar`` the estimator's ``kernel_id`` and
    ``kernel_params`` (``s_prior``, ``P_prior`` hold its ``kernel_state``); ``(ccode, cpar)``
    the controller's (:func:`pack_controller`).
    """
    loop_step_block(
        s_prior, P_prior, y, vl, wl, R, Qd, s_des, gains, d, fpar, gate,
        unseen, nis_ring, dof_ring, step, alarm, lost_timeout, stop_lost, kind, epar,
        ccode, cpar, cst, dt_pred, q_scale,
        s_post, P_post, u_f, nis, rejected, lost, diverging, repaired, safe,
        loop_work(s_prior.shape[0]),
    )


@nb.njit(**_JIT)
def predict_followers_block(kind, epar, s_post, P_post, u_f, vl, wl, d, dt, Qd, q_scale, out_x,
                            out_Px, T, A, SIG, Qs):
    """Prediction of ``q`` followers from the polar posterior ``(s_post, P_post)`` over ``dt``
    seconds with process noise ``q_scale Qd`` by the estimator ``kind``; writes its
    ``kernel_state`` into ``out_x``, ``out_Px``. ``T, A, Qs`` (3, 3) and ``SIG`` (7, 3) are
    scratch."""
    for i in range(s_post.shape[0]):
        for r in range(3):
            for c in range(3):
                Qs[r, c] = Qd[i, r, c] * q_scale
        s0 = s_post[i, 0]
        s1 = s_post[i, 1]
        s2 = s_post[i, 2]
        g = s1 + s2
        estimator_predict_block(kind, epar, s0, s1, s2, P_post[i], u_f[i, 0], u_f[i, 1], vl, wl,
                                d[i], dt, math.cos(g), math.sin(g), math.cos(s1), math.sin(s1), Qs,
                                out_x[i], out_Px[i], T, A, SIG)


@nb.njit(**_JIT)
def node_predict(kind, epar, s_post, P_post, u_f, vl, wl, d, dt, Qd, q_scale, out_x, out_Px):
    """Prediction of ``q`` followers from the polar posterior ``(s_post, P_post)`` over ``dt``
    seconds with process noise ``q_scale Qd`` by the estimator ``kind``; writes its
    ``kernel_state`` into ``out_x``, ``out_Px`` (:func:`omniform.simulation.closed_loop_predict`
    with a per-call ``dt``; :func:`predict_followers_block`)."""
    predict_followers_block(kind, epar, s_post, P_post, u_f, vl, wl, d, dt, Qd, q_scale, out_x,
                            out_Px, np.empty((3, 3)), np.empty((3, 3)), np.empty((7, 3)),
                            np.empty((3, 3)))
