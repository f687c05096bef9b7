"""Compiled building blocks of the loop (numba), shared by the campaign kernel and the on-robot
step: the scalar host of the estimator blocks of :mod:`omniform.estimation.blocks`.

Each block does for one follower what the batched numpy functions do for many:

* :func:`controller_block` -- every compiled ``controller.kind`` (:mod:`omniform.control`) on
  the law of eqs. (19)-(20) written once in :mod:`omniform.control.blocks`, chosen by the class
  of its parameter bundle (:data:`CONTROLLER_BUNDLES`) when the host compiles, and
  :func:`safety_block`, the CBF safety filter (:func:`safety_stage`: a switch of its bundle,
  compiled with every loop);
* :func:`estimator_update_block`, :func:`estimator_predict_block` -- the update (with the range
  floor and the covariance repair, :func:`repair`) and the prediction of the estimator chosen
  by the class of its parameter bundle when the host compiles
  (:func:`omniform.estimation.blocks.estimator_params`, so that a loop compiles its own
  estimator's blocks only): the EKF, or the EKF in
  inverse-range coordinates (:class:`omniform.estimation.mp_ekf.MPEKF`) which carries
  ``(1/rho, psi, beta)`` between steps and hands the polar moments to the rest of the loop,
  the unscented filter, or the iterated EKF (:func:`iekf_update`, made of the EKF's blocks),
  which carries the posterior and inputs of its last prediction as well. They are adaptors:
  each loads the follower's arrays into scalars, calls the shared block of
  :mod:`omniform.estimation.blocks` (the same the vectorised kernel
  :mod:`omniform.campaigns.soa` inlines into its loop over trials) and stores the result;
  :func:`update_block` and :func:`predict_block` are the EKF's alone;
* :func:`loop_step_block` -- :func:`omniform.simulation.closed_loop_update` followed by
  :func:`~omniform.simulation.closed_loop_predict` for the ``q`` followers of one leader,
  with the loop's health logic (NIS gate, range floor, covariance repair, lost-follower
  timeout, running-NIS alarm, stop when lost): the one step body of the on-robot step
  :func:`node_step` and of the campaign kernel :func:`omniform.campaigns.kernel.run_chunk`.

``tests/test_compiled.py`` and ``tests/test_campaigns.py`` check them against the numpy
reference, ``tests/test_blocks.py`` the shared blocks.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
from numba.extending import overload
from . import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from .blocks import euler_transition, polar_rates
from .control.blocks import Limits, feedback_linearization_block
from .estimation.blocks import (EST_EKF, EST_IEKF, EST_MP_EKF, EST_UKF, EkfParams, Gate, Gaussian,
                                estimator_params,
                                IekfParams, Inputs, Measurement, MeasurementCovariance, MpEkfParams,
                                ProcessCovariance, Trig, UkfParams, UkfWeights, clamp, covariance_ok,
                                ekf_predict_block, ekf_update_block, iekf_linearize_block,
                                iekf_smooth_block, inverse_range_block, lift_eigenvalues,
                                params_class, ukf_predict_block, ukf_update_block)
from .vmath import vsincos, vwrap, wrap  # wrap: the scalar hosts' (re-exported)

__all__ = ["wrap", "update_block", "predict_block", "node_step", "KernelParams",
           "pack_params", "CONTROLLER_BUNDLES", "PaperControl", "SinusoidControl", "ActiveControl",
           "DynamicExtensionControl", "SafetyFilter", "safety_stage", "pack_controller",
           "controller_block", "safety_block", "CTRL_STATE_DIM", "node_predict",
           "initial_controller_state", "estimator_update_block", "estimator_predict_block",
           "EST_EKF", "EST_MP_EKF", "EST_UKF", "EST_IEKF", "transition_block", "iekf_update",
           "IEKF_STATE_SIZE", "IEKF_COV_COLUMNS", "repair", "loop_step_block", "loop_work",
           "LOOP_WORK", "gate_thresholds", "load_covariance",
           "store_covariance", "Formation", "Limits", "window_sum", "LoopConstants", "NodeState",
           "StepInputs", "StepOutputs", "loop_constants"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
# the scalar host states no floating-point licence of its own (its functions unfused; the
# blocks it inlines state omniform.vmath.FASTMATH): stated, so that no caller lends it one
_JIT = dict(cache=True, error_model="numpy", fastmath=False)
#: The compiled hooks (overloaded on the class of a parameter bundle): each is one call of a
#: block, inlined at numba's level into its caller (so no compiled copy of a hook is ever
#: called, and LLVM options for it would be moot); the blocks are inlined by LLVM.
_OVERLOAD = dict(jit_options=_JIT, inline="always")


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


# ---------------------------------------------------------------------------- controllers
#
# The controller is chosen by the class of its parameter bundle when a host compiles
# (:func:`pack_controller`): :func:`controller_block` is overloaded on it, so a loop compiles
# its own controller only. The safety filter, a loop feature like the faults, is a switch of
# its bundle (:class:`SafetyFilter` ``on``): it compiles with every loop, and a scenario with a
# filter loads the same machine code as one without.


class PaperControl(NamedTuple):
    """The paper's feedback-linearizing controller (eqs. 19-20; no parameters of its own)."""


class SinusoidControl(NamedTuple):
    """The sinusoidal excitation on straight tracts (``controller.sinusoid``)."""

    amplitude: float
    frequency: float
    turn_rate_threshold: float


class ActiveControl(NamedTuple):
    """The observability-aware excitation (``controller.active``)."""

    amplitude_max: float
    frequency: float
    det_j_target: float
    sigma_rho_target: float
    time_constant: float


class DynamicExtensionControl(NamedTuple):
    """The dynamic extension for ``d = 0`` (``controller.dynamic_extension``)."""

    v_min: float


class SafetyFilter(NamedTuple):
    """The CBF safety filter, applied when ``on``: the distance it keeps (``safety.distance +
    safety.margin``, m) and its rate ``alpha`` (1/s)."""

    on: bool
    distance: float
    rate: float


#: ``controller.kind`` -> the class of its parameter bundle (the controllers with a compiled block).
CONTROLLER_BUNDLES = {"paper": PaperControl, "sinusoid": SinusoidControl, "active": ActiveControl,
                      "dynamic-extension": DynamicExtensionControl}

#: Width of the controller-state arrays of the compiled loops (the largest ``state_dim``).
CTRL_STATE_DIM = 2


def pack_controller(controller, safety=None):
    """``(ctrl, safe)``: the parameter bundles of a :class:`~omniform.control.Controller` and of
    an optional :class:`~omniform.control.SafetyParams` for :func:`controller_block` and
    :func:`safety_stage` (the controller's class chooses the compiled code; the filter is a
    :class:`SafetyFilter` switched off when ``safety`` is ``None``).

    Raises ``ValueError`` for a controller without a compiled block (``capabilities.compiled``).
    """
    if not controller.capabilities.compiled or controller.kind not in CONTROLLER_BUNDLES:
        raise ValueError(f"controller.kind {controller.kind!r} has no compiled block; "
                         "use `omniform simulate`")
    o = controller.options
    if controller.kind == "sinusoid":
        ctrl = SinusoidControl(float(o.amplitude), float(o.frequency), float(o.turn_rate_threshold))
    elif controller.kind == "active":
        ctrl = ActiveControl(float(o.amplitude_max), float(o.frequency), float(o.det_j_target),
                             float(o.sigma_rho_target), float(o.time_constant))
    elif controller.kind == "dynamic-extension":
        ctrl = DynamicExtensionControl(float(o.v_min))
    else:
        ctrl = PaperControl()
    safe = (SafetyFilter(False, 0.0, 0.0) if safety is None else
            SafetyFilter(True, float(safety.distance + safety.margin), float(safety.rate)))
    return ctrl, safe


def initial_controller_state(controller, s_hat, u_l) -> np.ndarray:
    """The controller's initial state padded to :data:`CTRL_STATE_DIM` columns."""
    st = controller.initial_state(s_hat, u_l)
    out = np.zeros(st.shape[:-1] + (CTRL_STATE_DIM,))
    out[..., : st.shape[-1]] = st
    return np.ascontiguousarray(out)


@nb.njit(forceinline=True, **_JIT)
def _wrap_phase(phi):
    return phi - _TWO_PI * math.floor(phi / _TWO_PI)


class Formation(NamedTuple):
    """One follower's place in the formation and gains (eq. 20): desired ``(rho, psi)``, the
    gains ``k1, k2`` and its marker offset ``d``."""

    rho_des: float
    psi_des: float
    k1: float
    k2: float
    d: float


def controller_block(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
    """Follower ``i``'s command of the controller of the parameter bundle ``ctrl``
    (:func:`pack_controller`), as the ``control`` method of its class in
    :mod:`omniform.control` computes it; the controller state ``cst[i]``
    (:data:`CTRL_STATE_DIM`,) is advanced in place by ``dt`` (compiled hook: the bundle's class
    chooses the controller when the caller compiles).

    ``(s0, s1, s2)`` is the estimate, ``P00`` its range variance, ``trig`` ``(cos, sin)`` of
    ``gamma = psi + beta`` and of ``psi`` (``cg, sg, cp, sp``), ``form`` the follower's
    :class:`Formation`, ``lim`` the :class:`Limits`. Returns ``(v_F, omega_F)``.
    """
    raise NotImplementedError("a compiled hook: called from compiled code only")


@overload(controller_block, **_OVERLOAD)
def _ov_controller_block(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
    cls = params_class(ctrl)
    if cls is PaperControl:
        def impl(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
            return feedback_linearization_block(s0, s1, (form.rho_des, form.psi_des, 0.0, 0.0), form.k1,
                                                form.k2, form.d, vl, wl, lim, trig)
    elif cls is SinusoidControl:
        def impl(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
            return _sinusoid_control(ctrl, cst, i, s0, s1, trig, form, vl, wl, dt, lim)
    elif cls is ActiveControl:
        def impl(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
            return _active_control(ctrl, cst, i, s0, s1, P00, trig, form, vl, wl, dt, lim)
    elif cls is DynamicExtensionControl:
        def impl(ctrl, cst, i, s0, s1, s2, P00, trig, form, vl, wl, dt, lim):
            return _dynamic_extension_control(ctrl, cst, i, s0, s1, trig, form, vl, wl, dt, lim)
    else:
        return None
    return impl


@nb.njit(forceinline=True, **_JIT)
def _sinusoid_control(ctrl, cst, i, s0, s1, trig, form, vl, wl, dt, lim):
    """:class:`omniform.control.SinusoidController`: the paper's law about a reference that
    oscillates in ``psi`` on straight tracts."""
    freq = ctrl.frequency
    straight = abs(wl) <= ctrl.turn_rate_threshold
    if straight:
        phi = cst[i, 0]
        a = ctrl.amplitude
    else:
        phi = 0.0
        a = 0.0
    vf, wf = feedback_linearization_block(
        s0, s1, (form.rho_des, form.psi_des + a * math.sin(phi), 0.0, a * freq * math.cos(phi)),
        form.k1, form.k2, form.d, vl, wl, lim, trig)
    cst[i, 0] = _wrap_phase(phi + freq * dt) if straight else 0.0
    cst[i, 1] = a
    return vf, wf


@nb.njit(forceinline=True, **_JIT)
def _active_control(ctrl, cst, i, s0, s1, P00, trig, form, vl, wl, dt, lim):
    """:class:`omniform.control.ActiveController`: the observability-aware excitation."""
    freq = ctrl.frequency
    tau = ctrl.time_constant
    rho = s0 if s0 > 1e-3 else 1e-3
    deficit = ctrl.det_j_target * ctrl.det_j_target - (wl / rho) * (wl / rho)
    if deficit < 0.0:
        deficit = 0.0
    target = rho * math.sqrt(2.0 * deficit) / freq
    sig = math.sqrt(P00 if P00 > 0.0 else 0.0) / ctrl.sigma_rho_target
    scale = sig * sig
    if scale > 1.0:
        scale = 1.0
    target = target * scale
    if target > ctrl.amplitude_max:
        target = ctrl.amplitude_max
    phi = cst[i, 0]
    a = cst[i, 1]
    a_dot = (target - a) / tau
    sp_ = math.sin(phi)
    vf, wf = feedback_linearization_block(
        s0, s1, (form.rho_des, form.psi_des + a * sp_, 0.0, a_dot * sp_ + a * freq * math.cos(phi)),
        form.k1, form.k2, form.d, vl, wl, lim, trig)
    cst[i, 0] = _wrap_phase(phi + freq * dt)
    cst[i, 1] = target + (a - target) * math.exp(-dt / tau)
    return vf, wf


@nb.njit(forceinline=True, **_JIT)
def _dynamic_extension_control(ctrl, cst, i, s0, s1, trig, form, vl, wl, dt, lim):
    """:class:`omniform.control.DynamicExtensionController` (``d = 0``): the follower's speed is
    a state, its acceleration the input."""
    cg, sg, cp, sp = trig
    rho_min, v_max, w_max, sat_v, sat_w = lim
    k1, k2 = form.k1, form.k2
    v = cst[i, 0]
    if sat_v:
        v = min(max(v, -v_max), v_max)
    rho = s0 if s0 > rho_min else rho_min
    # eq. (2) with d = 0 and the follower at speed v: rho' and psi' = turn - omega_L
    rho_dot, psi_dot, _ = polar_rates(rho, v, 0.0, vl, wl, 0.0, cg, sg, cp, sp)
    turn = psi_dot + wl
    c_rho = -v * sg * turn + vl * sp * psi_dot
    c_psi = (-v * cg * turn + vl * cp * psi_dot - rho_dot * turn) / rho
    w_rho = -2.0 * k1 * rho_dot - k1 * k1 * (rho - form.rho_des) - c_rho
    w_psi = -2.0 * k2 * psi_dot - k2 * k2 * wrap(s1 - form.psi_des) - c_psi
    v_eff = max(abs(v), ctrl.v_min)
    if v < 0.0:
        v_eff = -v_eff
    acc = cg * w_rho - rho * sg * w_psi
    wf = (sg * w_rho + rho * cg * w_psi) / v_eff
    if sat_w:
        wf = min(max(wf, -w_max), w_max)
    cst[i, 0] = v + acc * dt
    return v, wf


@nb.njit(forceinline=True, **_JIT)
def safety_stage(safe, s_post, u, vl, d, active, A, b, C):
    """The safety filter of the bundle ``safe`` (:func:`pack_controller`) on the commands ``u``
    (q, 2) of the ``q`` followers: :func:`safety_block` when ``safe.on``, nothing otherwise."""
    if safe.on:
        safety_block(s_post, u, vl, d, safe.distance, safe.rate, active, A, b, C)


@nb.njit(**_JIT)
def safety_block(s_post, u, vl, d, distance, alpha, active, A, b, C):
    """:func:`omniform.control.safety_filter` for the ``q`` followers of one leader, keeping
    ``distance`` (m) at the rate ``alpha`` (1/s): ``u`` (q, 2) is replaced in place by the
    filtered commands and ``active`` (q,) says which changed. ``A`` (q, 2), ``b`` (q,) and ``C``
    (1 + q + q(q-1)/2, 2) are scratch."""
    q = s_post.shape[0]
    D2 = distance * distance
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


# ---------------------------------------------------------------------------- estimator adaptors
#
# The estimator math is :mod:`omniform.estimation.blocks` (scalars in, tuples out), shared with
# the vectorised kernel; what follows loads a follower's arrays into scalars, calls a block and
# stores the result.


@nb.njit(forceinline=True, **_JIT)
def transition_block(s0, s1, s2, vf, wf, vl, wl, d, dt, cg, sg, cp, sp):
    """Euler step of the model (eq. 2, Sec. III-E) of one follower and its Jacobian:
    :func:`omniform.blocks.euler_transition`, the one spelling of eq. (2) in compiled code.

    ``cg, sg, cp, sp`` are the cosine and sine of ``gamma = beta + psi`` and of ``psi``. Returns
    ``(rho', psi', beta', a01, a02, a10, a11, a12)``: the next state, angles not wrapped, and
    the entries of ``A = I + dt ds'/ds``, whose rows are ``(1, a01, a02)``,
    ``(a10, a11, a12)``, ``(0, 0, 1)``.
    """
    return euler_transition(s0, s1, s2, vf, wf, vl, wl, d, dt, cg, sg, cp, sp)


@nb.njit(forceinline=True, **_JIT)
def gate_thresholds(gate):
    """The NIS thresholds ``(one component, two components)`` of a gate vector (3,) indexed by
    the number of present components; ``inf`` for an empty one (no gate)."""
    if gate.shape[0] > 0:
        return gate[1], gate[2]
    return np.inf, np.inf


@nb.njit(forceinline=True, **_JIT)
def load_covariance(P, i, c0):
    """The six entries ``(p00, p01, p02, p11, p12, p22)`` of follower ``i``'s symmetric (3, 3)
    block of ``P`` (q, 3, m) that starts at column ``c0`` (its upper triangle). Indexed, not
    sliced: a per-follower view costs reference-count updates in the loop."""
    return (P[i, 0, c0], P[i, 0, c0 + 1], P[i, 0, c0 + 2], P[i, 1, c0 + 1], P[i, 1, c0 + 2],
            P[i, 2, c0 + 2])


@nb.njit(forceinline=True, **_JIT)
def store_covariance(P, i, c0, p00, p01, p02, p11, p12, p22):
    """Write follower ``i``'s symmetric (3, 3) block of ``P`` (q, 3, m) that starts at column
    ``c0``."""
    P[i, 0, c0] = p00
    P[i, 1, c0 + 1] = p11
    P[i, 2, c0 + 2] = p22
    P[i, 0, c0 + 1] = P[i, 1, c0] = p01
    P[i, 0, c0 + 2] = P[i, 2, c0] = p02
    P[i, 1, c0 + 2] = P[i, 2, c0 + 1] = p12


@nb.njit(forceinline=True, **_JIT)
def update_block(s, P, y0, y1, m0, m1, R, gate, force):
    """EKF update of one follower (:func:`omniform.estimation.blocks.ekf_update_block`;
    :func:`omniform.estimation.ekf_update`); ``P`` (3, 3) is overwritten with the posterior.

    Prior ``s`` (3,), ``P`` (3, 3), measurement ``(y0, y1)`` with presence ``(m0, m1)`` in
    {0, 1}, ``R`` (2, 2), ``gate`` (3,) thresholds by present components (empty: no gate),
    ``force`` bypasses the gate. Returns ``(s0, s1, s2, nis, rejected)`` (refused: the wrapped
    prior, ``P`` unchanged).
    """
    g1, g2 = gate_thresholds(gate)
    P3 = P.reshape((1, 3, 3))
    p00, p01, p02, p11, p12, p22 = load_covariance(P3, 0, 0)
    o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, _, rej = ekf_update_block(
        Gaussian(s[0], s[1], s[2], p00, p01, p02, p11, p12, p22), Measurement(y0, y1, m0, m1),
        MeasurementCovariance(R[0, 0], R[0, 1], R[1, 1]), Gate(g1, g2, force))
    store_covariance(P3, 0, 0, q00, q01, q02, q11, q12, q22)
    return o0, o1, o2, nis, rej


@nb.njit(forceinline=True, **_JIT)
def predict_block(s, P, inp, trig, Qd, out_s, out_P):
    """EKF prediction of one follower through the Euler model (Sec. III-E;
    :func:`omniform.estimation.blocks.ekf_predict_block`): writes ``out_s`` (3,) and
    ``out_P`` (3, 3) from the posterior ``s = (s0, s1, s2)``, ``P`` (3, 3), the
    :class:`~omniform.estimation.blocks.Inputs` ``inp``, the posterior's
    :class:`~omniform.estimation.blocks.Trig` and ``Qd`` (3, 3)."""
    p00, p01, p02, p11, p12, p22 = load_covariance(P.reshape((1, 3, 3)), 0, 0)
    n0, n1, n2, o00, o01, o02, o11, o12, o22 = ekf_predict_block(
        Gaussian(s[0], s[1], s[2], p00, p01, p02, p11, p12, p22), inp, trig,
        ProcessCovariance(Qd[0, 0], 0.5 * (Qd[0, 1] + Qd[1, 0]), 0.5 * (Qd[0, 2] + Qd[2, 0]),
                          Qd[1, 1], 0.5 * (Qd[1, 2] + Qd[2, 1]), Qd[2, 2]))
    out_s[0] = n0
    out_s[1] = n1
    out_s[2] = n2
    store_covariance(out_P.reshape((1, 3, 3)), 0, 0, o00, o01, o02, o11, o12, o22)


#: Layout of the iterated EKF's kernel state: ``x`` holds the prediction ``s(k|k-1)``, the
#: posterior it started from ``s(k-1|k-1)``, the inputs ``(v_F, omega_F, v_L, omega_L)``, the
#: marker offset ``d``, the period ``dt`` and a flag (1: a prediction has been made);
#: ``Px`` (3, 9) holds ``P(k|k-1)``, ``P(k-1|k-1)`` and the prediction's ``Qd`` side by side.
IEKF_STATE_SIZE, IEKF_COV_COLUMNS = 13, 9


@nb.njit(forceinline=True, **_JIT)
def iekf_update(x, Px, i, meas, R, gate, iterations, tol):
    """:class:`omniform.estimation.iekf.IEKF` update of follower ``i`` from its kernel state
    ``x[i]`` (13,), ``Px[i]`` (3, 9) (:data:`IEKF_STATE_SIZE`): the EKF update, then Gauss-Newton
    iterates (:func:`omniform.estimation.blocks.iekf_smooth_block`, ``iekf_linearize_block``,
    ``ekf_update_block`` without the gate) until the smoothed ``s(k-1|k)`` moves by less than
    ``tol`` or ``iterations`` updates are made. ``meas``, ``R`` and ``gate`` as
    :func:`~omniform.estimation.blocks.ekf_update_block`'s.

    Returns as :func:`omniform.estimation.blocks.ekf_update_block` (NIS, components used and
    refusal of the first iterate, as the EKF's).
    """
    t0, t1, t2 = x[i, 0], x[i, 1], x[i, 2]
    c00, c01, c02, c11, c12, c22 = load_covariance(Px, i, 0)
    o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, used, rej = ekf_update_block(
        Gaussian(t0, t1, t2, c00, c01, c02, c11, c12, c22), meas, R, gate)
    if rej or x[i, 12] < 0.5 or iterations <= 1:
        return o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, used, rej
    x0, x1, x2 = x[i, 3], x[i, 4], x[i, 5]
    vf, wf, vl, wl, d, dt = x[i, 6], x[i, 7], x[i, 8], x[i, 9], x[i, 10], x[i, 11]
    b00, b01, b02, b11, b12, b22 = load_covariance(Px, i, 3)
    start = Gaussian(x0, x1, x2, b00, b01, b02, b11, b12, b22)
    inp = Inputs(vf, wf, vl, wl, d, dt)
    Q = ProcessCovariance(*load_covariance(Px, i, 6))
    no_gate = Gate(np.inf, np.inf, False)
    # iterate 1 (the EKF) is linearised about x0
    xi0, xi1, xi2 = x0, x1, x2
    sg, cg = vsincos(x1 + x2)
    sp, cp = vsincos(x1)
    _, _, _, a01, a02, a10, a11, a12 = euler_transition(x0, x1, x2, vf, wf, vl, wl, d, dt,
                                                        cg, sg, cp, sp)
    for _ in range(iterations - 1):
        n0, n1, n2 = iekf_smooth_block((o0, o1, o2),
                                       Gaussian(t0, t1, t2, c00, c01, c02, c11, c12, c22), start,
                                       (a01, a02, a10, a11, a12))
        change = max(abs(n0 - xi0), abs(vwrap(n1 - xi1)), abs(vwrap(n2 - xi2)))
        if change < tol:
            break
        xi0, xi1, xi2 = n0, n1, n2
        t0, t1, t2, c00, c01, c02, c11, c12, c22, a01, a02, a10, a11, a12 = iekf_linearize_block(
            (xi0, xi1, xi2), start, inp, Q)
        o0, o1, o2, q00, q01, q02, q11, q12, q22, _, _, _ = ekf_update_block(
            Gaussian(t0, t1, t2, c00, c01, c02, c11, c12, c22), meas, R, no_gate)
    return o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, used, False


@nb.njit(**_JIT)
def repair(P, floor):
    """:func:`omniform.estimation.health.repair_covariance` for one covariance ``P`` (3, 3), in
    place (:func:`omniform.estimation.blocks.covariance_ok`, ``lift_eigenvalues``); returns
    whether it was repaired."""
    if covariance_ok(P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2], floor):
        return False
    lift_eigenvalues(P, floor)
    return True


# The estimator is chosen by the class of its parameter bundle
# (:data:`omniform.estimation.blocks.ESTIMATOR_PARAMS`) when a host compiles: the hooks below
# are overloaded on that type, so a loop types and compiles its own estimator's blocks only.


def _update_moments(est, x, Px, i, meas, R, gate):
    """The estimator's update of follower ``i`` in its own coordinates: the return of
    :func:`~omniform.estimation.blocks.ekf_update_block` (compiled hook)."""
    raise NotImplementedError("a compiled hook: called from compiled code only")


@overload(_update_moments, **_OVERLOAD)
def _ov_update_moments(est, x, Px, i, meas, R, gate):
    cls = params_class(est)
    if cls is IekfParams:
        def impl(est, x, Px, i, meas, R, gate):
            return iekf_update(x, Px, i, meas, R, gate, est.iterations, est.tol)
    elif cls is UkfParams:
        def impl(est, x, Px, i, meas, R, gate):
            return ukf_update_block(_gaussian(x, Px, i), meas, R, gate,
                                    UkfWeights(est.lam, est.wm0, est.wc0, est.wi))
    elif cls is EkfParams or cls is MpEkfParams:  # the inverse-range EKF: the EKF on (1/rho, psi, beta)
        def impl(est, x, Px, i, meas, R, gate):
            return ekf_update_block(_gaussian(x, Px, i), meas, R, gate)
    else:
        return None
    return impl


def _to_polar(est, o0, o1, o2, q, i, rho_floor, eig_floor, Pp):
    """The posterior's range limit, covariance repair and polar moments (compiled hook):
    writes ``Pp[i]``, returns ``(rho, psi, beta, repaired)``."""
    raise NotImplementedError("a compiled hook: called from compiled code only")


@overload(_to_polar, **_OVERLOAD)
def _ov_to_polar(est, o0, o1, o2, q, i, rho_floor, eig_floor, Pp):
    cls = params_class(est)
    if cls is MpEkfParams:
        def impl(est, o0, o1, o2, q, i, rho_floor, eig_floor, Pp):
            # inverse range kept in [1/max_range, 1/rho_floor]; repair on P_m; back to polar
            o0 = clamp(o0, 1.0 / est.max_range, 1.0 / rho_floor)
            repaired = _store_repaired(Pp, i, q[0], q[1], q[2], q[3], q[4], q[5], eig_floor)
            o0, p00, p01, p02 = inverse_range_block(o0, Pp[i, 0, 0], Pp[i, 0, 1], Pp[i, 0, 2])
            Pp[i, 0, 0] = p00
            Pp[i, 0, 1] = Pp[i, 1, 0] = p01
            Pp[i, 0, 2] = Pp[i, 2, 0] = p02
            return o0, o1, o2, repaired
    elif cls is EkfParams or cls is UkfParams or cls is IekfParams:
        def impl(est, o0, o1, o2, q, i, rho_floor, eig_floor, Pp):
            if o0 < rho_floor:
                o0 = rho_floor
            repaired = _store_repaired(Pp, i, q[0], q[1], q[2], q[3], q[4], q[5], eig_floor)
            return o0, o1, o2, repaired
    else:
        return None
    return impl


@nb.njit(forceinline=True, **_JIT)
def _gaussian(x, Px, i):
    """Follower ``i``'s :class:`~omniform.estimation.blocks.Gaussian` from ``x[i]``, ``Px[i]``."""
    p00, p01, p02, p11, p12, p22 = load_covariance(Px, i, 0)
    return Gaussian(x[i, 0], x[i, 1], x[i, 2], p00, p01, p02, p11, p12, p22)


@nb.njit(forceinline=True, **_JIT)
def estimator_update_block(est, x, Px, i, meas, R, gate, rho_floor, eig_floor, Pp):
    """Update of follower ``i`` by the estimator of the parameter bundle ``est``
    (:func:`~omniform.estimation.blocks.estimator_params`), with the range floor and the repair.

    ``x[i]``, ``Px[i]`` are the estimator's prior as carried between steps (its
    ``kernel_state``); ``Pp[i]`` (3, 3) receives the polar posterior covariance; ``meas``,
    ``R`` and ``gate`` as :func:`~omniform.estimation.blocks.ekf_update_block`'s (the NIS
    thresholds from :func:`gate_thresholds`). The bundle's class chooses the blocks when the
    caller compiles: the EKF's, the unscented filter's (its weights), the iterated EKF's (its
    iteration count and tolerance) or the EKF's in inverse-range coordinates (its largest
    range). Returns ``(rho, psi, beta, nis, rejected, repaired)``.
    """
    o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, _, rej = _update_moments(est, x, Px, i, meas, R, gate)
    o0, o1, o2, repaired = _to_polar(est, o0, o1, o2, (q00, q01, q02, q11, q12, q22), i, rho_floor,
                                     eig_floor, Pp)
    return o0, o1, o2, nis, rej, repaired


@nb.njit(forceinline=True, **_JIT)
def _store_repaired(P, i, p00, p01, p02, p11, p12, p22, floor):
    """Store follower ``i``'s posterior covariance, repaired (:func:`repair`, the rare path
    called on its own) where :func:`~omniform.estimation.blocks.covariance_ok` fails; returns
    whether it was."""
    store_covariance(P, i, 0, p00, p01, p02, p11, p12, p22)
    if covariance_ok(p00, p01, p02, p11, p12, p22, floor):
        return False
    return repair(P[i], floor)


def _predict_moments(est, g, inp, trig, Q):
    """The estimator's prediction of one follower's polar posterior ``g`` in its own
    coordinates: the return of :func:`~omniform.estimation.blocks.ekf_predict_block`
    (compiled hook)."""
    raise NotImplementedError("a compiled hook: called from compiled code only")


@overload(_predict_moments, **_OVERLOAD)
def _ov_predict_moments(est, g, inp, trig, Q):
    cls = params_class(est)
    if cls is UkfParams:
        def impl(est, g, inp, trig, Q):
            return ukf_predict_block(g, inp, Q, UkfWeights(est.lam, est.wm0, est.wc0, est.wi))
    elif cls is MpEkfParams:
        def impl(est, g, inp, trig, Q):
            n0, n1, n2, o00, o01, o02, o11, o12, o22 = ekf_predict_block(g, inp, trig, Q)
            n0, o00, o01, o02 = inverse_range_block(n0, o00, o01, o02)
            return n0, n1, n2, o00, o01, o02, o11, o12, o22
    elif cls is EkfParams or cls is IekfParams:
        def impl(est, g, inp, trig, Q):
            return ekf_predict_block(g, inp, trig, Q)
    else:
        return None
    return impl


def _keep_linearisation(est, i, g, inp, Q, out_x, out_Px):
    """What the estimator keeps of the prediction for its next update (compiled hook): the
    iterated EKF the posterior, inputs and noise it relinearises from; the others nothing."""
    raise NotImplementedError("a compiled hook: called from compiled code only")


@overload(_keep_linearisation, **_OVERLOAD)
def _ov_keep_linearisation(est, i, g, inp, Q, out_x, out_Px):
    cls = params_class(est)
    if cls is IekfParams:
        def impl(est, i, g, inp, Q, out_x, out_Px):
            out_x[i, 3] = g.s0
            out_x[i, 4] = g.s1
            out_x[i, 5] = g.s2
            out_x[i, 6] = inp.vf
            out_x[i, 7] = inp.wf
            out_x[i, 8] = inp.vl
            out_x[i, 9] = inp.wl
            out_x[i, 10] = inp.d
            out_x[i, 11] = inp.dt
            out_x[i, 12] = 1.0
            store_covariance(out_Px, i, 3, g.p00, g.p01, g.p02, g.p11, g.p12, g.p22)
            store_covariance(out_Px, i, 6, Q.q00, Q.q01, Q.q02, Q.q11, Q.q12, Q.q22)
    elif cls is EkfParams or cls is UkfParams or cls is MpEkfParams:
        def impl(est, i, g, inp, Q, out_x, out_Px):
            pass
    else:
        return None
    return impl


@nb.njit(forceinline=True, **_JIT)
def estimator_predict_block(est, i, s, P, inp, trig, Qd, q_scale, out_x, out_Px):
    """Prediction of follower ``i`` by the estimator of the parameter bundle ``est`` from its
    polar posterior ``s = (s0, s1, s2)``, ``P[i]`` with the
    :class:`~omniform.estimation.blocks.Inputs` ``inp`` and process noise ``q_scale Qd[i]``;
    writes the prior it carries to the next step (its ``kernel_state``) into ``out_x[i]``,
    ``out_Px[i]``. ``trig`` the posterior's :class:`~omniform.estimation.blocks.Trig`."""
    s0, s1, s2 = s
    p00, p01, p02, p11, p12, p22 = load_covariance(P, i, 0)
    g = Gaussian(s0, s1, s2, p00, p01, p02, p11, p12, p22)
    Q = ProcessCovariance(Qd[i, 0, 0] * q_scale, 0.5 * (Qd[i, 0, 1] + Qd[i, 1, 0]) * q_scale,
                          0.5 * (Qd[i, 0, 2] + Qd[i, 2, 0]) * q_scale, Qd[i, 1, 1] * q_scale,
                          0.5 * (Qd[i, 1, 2] + Qd[i, 2, 1]) * q_scale, Qd[i, 2, 2] * q_scale)
    n0, n1, n2, o00, o01, o02, o11, o12, o22 = _predict_moments(est, g, inp, trig, Q)
    out_x[i, 0] = n0
    out_x[i, 1] = n1
    out_x[i, 2] = n2
    store_covariance(out_Px, i, 0, o00, o01, o02, o11, o12, o22)
    _keep_linearisation(est, i, g, inp, Q, out_x, out_Px)

@nb.njit(forceinline=True, **_JIT)
def window_sum(ring, i, lo, n):
    """``ring[i, lo:lo + n].sum()`` with numpy's own pairwise summation (eight partial sums
    over blocks of up to 128 values, halves beyond), so that the running NIS and its alarm
    flags are bit for bit those of :func:`omniform.simulation.closed_loop_update`
    (``nis_ring.sum(axis=-1)``); the eight independent sums are also faster than one."""
    if n > 128:
        return _window_sum_halves(ring, i, lo, n)
    return _block_sum(ring, i, lo, n)


@nb.njit(forceinline=True, **_JIT)
def _block_sum(ring, i, lo, n):
    """numpy's pairwise sum of ``n <= 128`` values of row ``i``: eight partial sums."""
    if n < 8:
        res = 0.0
        for j in range(lo, lo + n):
            res += ring[i, j]
        return res
    r0 = ring[i, lo]
    r1 = ring[i, lo + 1]
    r2 = ring[i, lo + 2]
    r3 = ring[i, lo + 3]
    r4 = ring[i, lo + 4]
    r5 = ring[i, lo + 5]
    r6 = ring[i, lo + 6]
    r7 = ring[i, lo + 7]
    m = n - n % 8
    for j in range(lo + 8, lo + m, 8):
        r0 += ring[i, j]
        r1 += ring[i, j + 1]
        r2 += ring[i, j + 2]
        r3 += ring[i, j + 3]
        r4 += ring[i, j + 4]
        r5 += ring[i, j + 5]
        r6 += ring[i, j + 6]
        r7 += ring[i, j + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for j in range(lo + m, lo + n):
        res += ring[i, j]
    return res


@nb.njit(**_JIT)
def _window_sum_halves(ring, i, lo, n):
    """:func:`window_sum` of more than 128 values: numpy's recursive split into two halves
    (the first a multiple of 8) down to blocks of at most 128, evaluated with an explicit
    stack (numba's cache cannot link a recursive function)."""
    los = np.empty(64, np.int64)
    ns = np.empty(64, np.int64)
    phase = np.empty(64, np.int64)  # 0 new, 1 left half pending, 2 right half pending, 3 done
    acc = np.empty(64)
    top = 0
    los[0] = lo
    ns[0] = n
    phase[0] = 0
    while True:
        if ns[top] > 128 and phase[top] == 0:
            n2 = ns[top] // 2
            n2 -= n2 % 8
            phase[top] = 1
            los[top + 1] = los[top]
            ns[top + 1] = n2
            phase[top + 1] = 0
            top += 1
            continue
        v = _block_sum(ring, i, los[top], ns[top]) if ns[top] <= 128 else acc[top]
        top -= 1
        if top < 0:
            return v
        if phase[top] == 1:
            acc[top] = v
            phase[top] = 2
            n2 = ns[top] // 2
            n2 -= n2 % 8
            los[top + 1] = los[top] + n2
            ns[top + 1] = ns[top] - n2
            phase[top + 1] = 0
            top += 1
        else:
            acc[top] = acc[top] + v
            phase[top] = 3


#: Scratch of :func:`loop_step_block` for ``q`` followers (:func:`loop_work`): the safety
#: filter's ``As`` (q, 2), ``bs`` (q,) and ``Cs`` (1 + q + q(q-1)/2, 2), and ``trig`` (q, 4),
#: the posterior's ``cos, sin`` of ``gamma`` and ``psi`` (the controller's, then the
#: prediction's).
LOOP_WORK = ("As", "bs", "Cs", "trig")


@nb.njit(**_JIT)
def loop_work(q):
    """The scratch arrays of :func:`loop_step_block` (:data:`LOOP_WORK`) for ``q`` followers,
    allocated once by a host that calls the block many times."""
    return np.empty((q, 2)), np.empty(q), np.empty((1 + q + q * (q - 1) // 2, 2)), np.empty((q, 4))


class LoopConstants(NamedTuple):
    """What every step of :func:`loop_step_block` reads and never writes.

    Attributes
    ----------
    R, Qd : ndarray, shapes (q, 2, 2), (q, 3, 3)
        Measurement and per-step process noise of each follower.
    s_des, gains : ndarray, shape (q, 2)
        Desired ``(rho, psi)`` and base gains ``(k1, k2)`` (eq. 20).
    d : ndarray, shape (q,)
        Marker offsets, m.
    fpar : ndarray
        The loop's parameter vector (:func:`pack_params`, :class:`KernelParams`).
    gate : ndarray, shape (3,) or (0,)
        NIS gate thresholds by number of present components; empty: no gate.
    alarm : ndarray, shape (2 W + 1,)
        Running-NIS alarm thresholds by degrees of freedom.
    lost_timeout : float
        Seconds without an accepted measurement after which a follower is lost.
    stop_lost : bool
        Zero commands for a lost follower.
    est : NamedTuple
        The estimator's parameter bundle
        (:func:`~omniform.estimation.blocks.estimator_params`): its class chooses the
        estimator's blocks when the step compiles.
    ctrl, safe : NamedTuple
        The controller's and the safety filter's parameter bundles (:func:`pack_controller`):
        their classes choose the compiled code when the step compiles.
    """

    R: np.ndarray
    Qd: np.ndarray
    s_des: np.ndarray
    gains: np.ndarray
    d: np.ndarray
    fpar: np.ndarray
    gate: np.ndarray
    alarm: np.ndarray
    lost_timeout: float
    stop_lost: bool
    est: tuple
    ctrl: tuple
    safe: tuple


def loop_constants(params, fpar=None) -> LoopConstants:
    """The :class:`LoopConstants` of a :class:`~omniform.simulation.LoopParams`, the arrays
    contiguous, the estimator, controller and safety filter packed as their bundles
    (:func:`~omniform.estimation.blocks.estimator_params`, :func:`pack_controller`); ``fpar``
    the loop's parameter vector (default :func:`pack_params` without sensor noise; a campaign
    kernel that draws the noise passes its own)."""
    c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    ctrl, safe = pack_controller(params.controller, params.safety)
    return LoopConstants(
        R=c(params.R), Qd=c(params.Qd), s_des=c(params.s_r_des), gains=c(params.controller.base.k),
        d=c(params.d), fpar=pack_params(params) if fpar is None else fpar,
        gate=np.zeros(0) if params.gate is None else c(params.gate), alarm=c(params.nis_alarm),
        lost_timeout=float(params.lost_timeout), stop_lost=bool(params.on_lost == "stop"),
        est=estimator_params(params.estimator), ctrl=ctrl, safe=safe)


class NodeState(NamedTuple):
    """What :func:`loop_step_block` carries from step to step, updated in place: the
    estimator's ``kernel_state`` ``s_prior`` (q, n), ``P_prior`` (q, 3, m) (the prior of the
    next step once the step is done), the controller state ``cst`` (q,
    :data:`CTRL_STATE_DIM`), ``unseen`` (q,) steps since each follower's last accepted
    measurement, and the last ``W`` NIS values ``nis_ring`` and their degrees of freedom
    ``dof_ring`` (q, W)."""

    s_prior: np.ndarray
    P_prior: np.ndarray
    cst: np.ndarray
    unseen: np.ndarray
    nis_ring: np.ndarray
    dof_ring: np.ndarray


class StepInputs(NamedTuple):
    """One step's inputs: the measurements ``y`` (q, 2) (NaN where missing), the leader's
    ``(v_L, omega_L)``, the step index ``step`` (the NIS ring's slot is ``step % W``), and the
    prediction's period ``dt_pred`` (s) and process-noise scale ``q_scale``."""

    y: np.ndarray
    vl: float
    wl: float
    step: int
    dt_pred: float
    q_scale: float


class StepOutputs(NamedTuple):
    """What :func:`loop_step_block` writes for each follower: the posterior ``s_post`` (q, 3),
    ``P_post`` (q, 3, 3), the commands ``u_f`` (q, 2), the NIS ``nis`` and the flags
    ``rejected``, ``lost``, ``diverging``, ``repaired`` and ``safe`` (safety filter active),
    (q,) each."""

    s_post: np.ndarray
    P_post: np.ndarray
    u_f: np.ndarray
    nis: np.ndarray
    rejected: np.ndarray
    lost: np.ndarray
    diverging: np.ndarray
    repaired: np.ndarray
    safe: np.ndarray


@nb.njit(forceinline=True, **_JIT)
def loop_step_block(const, state, inp, out, work):
    """The loop's step for the ``q`` followers of one leader, the one body of the on-robot
    step (:func:`node_step`) and of the campaign kernel
    (:func:`omniform.campaigns.kernel.run_chunk`): :func:`omniform.simulation.closed_loop_update`
    (the estimator's update with the NIS gate, bypassed for a follower lost before the
    update, the range floor and the covariance repair; the lost-follower timeout; the
    running-NIS alarm; the controller and the safety filter; zero commands for a lost
    follower when ``stop_lost``) followed by :func:`~omniform.simulation.closed_loop_predict`.

    ``const`` (:class:`LoopConstants`) is read, ``state`` (:class:`NodeState`) updated in
    place, ``inp`` (:class:`StepInputs`) the step's inputs, ``out`` (:class:`StepOutputs`)
    written; ``work`` is the scratch of :func:`loop_work`.
    """
    # every array taken out of its bundle once (an attribute read in a loop would take and
    # drop a reference each time)
    R, Qd, s_des, gains, d = const.R, const.Qd, const.s_des, const.gains, const.d
    fpar, gate, alarm, est, ctrl, safe_par = const.fpar, const.gate, const.alarm, const.est, const.ctrl, const.safe
    lost_timeout, stop_lost = const.lost_timeout, const.stop_lost
    s_prior, P_prior, cst = state.s_prior, state.P_prior, state.cst
    unseen, nis_ring, dof_ring = state.unseen, state.nis_ring, state.dof_ring
    y, vl, wl, step, dt_pred, q_scale = inp.y, inp.vl, inp.wl, inp.step, inp.dt_pred, inp.q_scale
    s_post, P_post, u_f, nis = out.s_post, out.P_post, out.u_f, out.nis
    rejected, lost, diverging, repaired, safe = (out.rejected, out.lost, out.diverging,
                                                 out.repaired, out.safe)
    q = s_prior.shape[0]
    W = nis_ring.shape[1]
    dt, rho_min, v_max, w_max, sat_v, sat_w, _, _, _, rho_floor, eig_floor = unpack_params(fpar)
    lim = Limits(rho_min, v_max, w_max, sat_v, sat_w)
    g1, g2 = gate_thresholds(gate)
    As, bs, Cs, trig = work
    slot = step % W
    for i in range(q):
        m0 = 0.0 if math.isnan(y[i, 0]) else 1.0
        m1 = 0.0 if math.isnan(y[i, 1]) else 1.0
        was_lost = unseen[i] * dt > lost_timeout
        s0, s1, s2, nis_i, rej, repaired[i] = estimator_update_block(
            est, s_prior, P_prior, i, Measurement(y[i, 0], y[i, 1], m0, m1),
            MeasurementCovariance(R[i, 0, 0], R[i, 0, 1], R[i, 1, 1]), Gate(g1, g2, was_lost),
            rho_floor, eig_floor, P_post,
        )
        used = 0 if rej else int(m0 + m1)
        if used > 0:
            unseen[i] = 0
        else:
            unseen[i] += 1
        lost[i] = unseen[i] * dt > lost_timeout
        nis_ring[i, slot] = nis_i if used > 0 else 0.0
        dof_ring[i, slot] = used
        dof = 0
        for j in range(W):
            dof += dof_ring[i, j]
        diverging[i] = window_sum(nis_ring, i, 0, W) > alarm[dof]
        nis[i] = nis_i
        rejected[i] = rej
        s_post[i, 0] = s0
        s_post[i, 1] = s1
        s_post[i, 2] = s2
        # the controller on the posterior; its trigonometry serves the prediction as well
        g = s1 + s2
        cg = math.cos(g)
        sg = math.sin(g)
        cp = math.cos(s1)
        sp = math.sin(s1)
        trig[i, 0] = cg
        trig[i, 1] = sg
        trig[i, 2] = cp
        trig[i, 3] = sp
        vf, wf = controller_block(
            ctrl, cst, i, s0, s1, s2, P_post[i, 0, 0], (cg, sg, cp, sp),
            Formation(s_des[i, 0], s_des[i, 1], gains[i, 0], gains[i, 1], d[i]), vl, wl, dt, lim,
        )
        u_f[i, 0] = vf
        u_f[i, 1] = wf
        safe[i] = False
    safety_stage(safe_par, s_post, u_f, vl, d, safe, As, bs, Cs)
    for i in range(q):
        if stop_lost and lost[i]:
            u_f[i, 0] = 0.0
            u_f[i, 1] = 0.0
        estimator_predict_block(est, i, (s_post[i, 0], s_post[i, 1], s_post[i, 2]), P_post,
                                Inputs(u_f[i, 0], u_f[i, 1], vl, wl, d[i], dt_pred),
                                Trig(trig[i, 0], trig[i, 1], trig[i, 2], trig[i, 3]), Qd, q_scale,
                                s_prior, P_prior)


@nb.njit(**_JIT)
def node_step(const, state, inp, out):
    """One on-robot step for ``q`` followers: update, health, control, safety filter, prediction
    (:func:`loop_step_block`).

    ``const`` (:class:`LoopConstants`) holds the followers' constants and the packed loop,
    estimator and controller parameters; ``state`` (:class:`NodeState`) the estimator's
    ``kernel_state``, the controller state and the health bookkeeping, updated in place (the
    prior becomes that of the next step, predicted over ``inp.dt_pred`` seconds with the
    process noise ``inp.q_scale Qd``); ``inp`` (:class:`StepInputs`) the step's measurements
    and leader input; the posterior, the commands and the flags are written to ``out``
    (:class:`StepOutputs`).
    """
    loop_step_block(const, state, inp, out, loop_work(state.s_prior.shape[0]))


@nb.njit(**_JIT)
def node_predict(est, s_post, P_post, u_f, vl, wl, d, dt, Qd, q_scale, out_x, out_Px):
    """Prediction of ``q`` followers from the polar posterior ``(s_post, P_post)`` over ``dt``
    seconds with process noise ``q_scale Qd`` by the estimator of the parameter bundle ``est``
    (:func:`estimator_predict_block` per follower); writes its ``kernel_state`` into ``out_x``,
    ``out_Px`` (:func:`omniform.simulation.closed_loop_predict` with a per-call ``dt``)."""
    for i in range(s_post.shape[0]):
        s0 = s_post[i, 0]
        s1 = s_post[i, 1]
        s2 = s_post[i, 2]
        g = s1 + s2
        estimator_predict_block(est, i, (s0, s1, s2), P_post,
                                Inputs(u_f[i, 0], u_f[i, 1], vl, wl, d[i], dt),
                                Trig(math.cos(g), math.sin(g), math.cos(s1), math.sin(s1)),
                                Qd, q_scale, out_x, out_Px)
