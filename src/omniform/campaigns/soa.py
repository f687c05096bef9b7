"""Structure-of-arrays campaign kernel: trials innermost, every angle-sensor feature compiled.

The reference loop :func:`omniform.simulation.simulate` with the noisy-angle sensor, written so
that a whole follower-step is one loop over trials that the compiler vectorises. Every state
is an array whose last axis is the trial ("lane"): poses ``(q, 3, B)``, estimates ``(q, 3, B)``,
covariances as their six symmetric entries ``(q, 6, B)`` (``00, 01, 02, 11, 12, 22``), health
bookkeeping ``(q, B)``. Wraps, clamps, the gate and the fault logic are selects, not branches;
``sin``, ``cos``, ``atan2`` and ``log`` are the polynomial versions of
:mod:`omniform.vmath`.

The loop is composed of blocks, each an inlined function of one lane's scalars, so that another
sensor, estimator or controller is a new block, not a new kernel:

* :func:`angle_sensor_block` -- true polar state and view angles (eq. 3) plus noise;
* :func:`fault_block` -- :class:`omniform.sensing.faults.FaultInjector` (outliers, spurious
  blobs, dropped frames, lost blobs);
* the estimator blocks of :mod:`omniform.estimation.blocks`, which the scalar host
  (:mod:`omniform.compiled`) calls as well, each equal to its numpy reference:

  - ``ekf`` -- :func:`~omniform.estimation.blocks.ekf_update_block` (masked update, wrapped
    innovations, Joseph form, NIS gate, on ``masked_innovation_block`` and
    ``keep_prior_block``, which every update block shares) and
    :func:`~omniform.estimation.blocks.ekf_predict_block`;
  - ``ukf`` -- ``ukf_update_block``, ``ukf_predict_block``: the seven scaled sigma points,
    circular means, ``P - K S K^T``;
  - ``iekf`` -- the EKF update, then Gauss-Newton iterates (``iekf_smooth_block``,
    ``iekf_linearize_block`` on :func:`omniform.blocks.euler_transition` and the EKF
    prediction's covariance block, and the EKF update without the gate). A lane stops
    iterating when its smoothed ``s(k-1|k)`` moves by less than the tolerance, and keeps its
    iterate; a block of lanes stops when its last lane has, so the cost is that of the
    slowest of :data:`LANES` trials;
  - ``mp-ekf`` -- the EKF update on ``m = (1/rho, psi, beta)``, the inverse range clamped,
    health and repair on ``P_m``, and the change of coordinates to polar and back around the
    EKF prediction (:func:`mp_polar_stage`, on ``inverse_range_block``);
* :func:`_update_health` -- lost-follower timeout, running NIS, covariance check
  (:func:`omniform.simulation.closed_loop_update`; the range floor is each estimator's); the
  running-NIS alarm and the rare repair (an eigenvalue lift) run in a loop of their own
  (:func:`alarm_repair_stage`) on the lanes that need it;
* :func:`~omniform.estimation.blocks.nees_block`, :func:`det_jbar_block` -- the NEES and ``det J_bar`` (eq. 13) of the
  loop's metrics;
* :func:`omniform.control.blocks.feedback_linearization_block` -- eqs. (19)-(20) with saturation;
* :func:`ekf_predict_block` -- Sec. III-E;
* :func:`unicycle_block`, :func:`truth_noise_block` -- the exact arc (eq. 1) and the truth's
  optional process noise.

Blocks are functions of one lane's scalars; the stages hold the loads and stores of ``Z``.
Two patterns were found to keep LLVM from vectorising a stage, each costing the kernel about
2x: a per-lane helper of the control stage that took the state array (LLVM reported a call in
the loop: the array's reference-count updates), and an index whose sign LLVM cannot know
(``slot * n + j`` with ``slot = k % W``: a wrap-around select per access). See the "Scale"
section of ``benchmarks/README.md``, and ``benchmarks/profile_soa.py``, which counts each
stage's packed instructions.

:data:`BLOCKS` and :data:`CAPABILITIES` declare what the kernel implements (the campaign
engine's ``PATHS`` refuses from them what it does not). The estimator is chosen by the class of
its parameter bundle when the loop compiles
(:data:`~omniform.estimation.blocks.ESTIMATOR_PARAMS`); the stages of the estimators other
than the EKF are compiled once as functions of their own, so that they neither lengthen the
EKF's compilation nor compile again for each noise mode. Noise comes either from the trials' numpy streams (``rng="exact"``, the
numbers of ``simulate``) or in place from the counter-based generator of
:mod:`omniform.campaigns.rng` (``rng="counter"``, the default). Trial blocks run on numba's
threads; each trial's arithmetic is the same whatever the thread count or batch size.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba as nb
from numba.extending import overload
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..blocks import det_jbar, euler_transition
from ..control.blocks import Limits, feedback_linearization_block
from ..estimation.base import Capabilities
from ..estimation.blocks import (EkfParams, Gate, Gaussian, IekfParams, Inputs, Measurement,
                                 MeasurementCovariance, MpEkfParams, ProcessCovariance, Trig,
                                 UkfParams, UkfWeights, clamp, covariance_ok, estimator_params,
                                 params_class,
                                 ekf_predict_block, ekf_update_block, iekf_linearize_block, nees_block,
                                 iekf_smooth_block, inverse_range_block, lift_eigenvalues,
                                 ukf_predict_block, ukf_update_block)
from . import rng as crng
from ..vmath import FASTMATH, vatan2, vsincos, vwrap

__all__ = ["BLOCKS", "CAPABILITIES", "run_soa_batch", "RNG_MODES", "LANES", "HEALTH_COUNTS"]

#: Floating-point licence of the kernel, its stages and the blocks they inline: fused
#: multiply-adds only (:data:`omniform.vmath.FASTMATH`).
_FASTMATH = FASTMATH
_JIT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=_FASTMATH)
#: The stages of the estimators other than the EKF are compiled on their own and called (not
#: inlined) from :func:`soa_chunk`: each is compiled once for both noise modes, and the
#: kernel's compile time stays that of the EKF's (a call per follower and block of lanes costs
#: nothing beside the loop over the lanes).
_OWN_STAGE = dict(cache=True, error_model="numpy", nogil=True, fastmath=_FASTMATH)
_PI = math.pi
_TWO_PI = 2.0 * math.pi

#: What the kernel implements, by component: a scenario naming anything else runs elsewhere.
BLOCKS = {
    "sensor": ("angles",),
    "estimator": ("ekf", "iekf", "ukf", "mp-ekf"),
    "controller": ("paper",),
}
#: Loop features the kernel implements around its blocks (every one of
#: :class:`omniform.estimation.base.Capabilities`).
CAPABILITIES = Capabilities(gating=True, covariance_repair=True, lost_follower=True,
                            missing_measurements=True, range_floor=True)
#: Noise modes: counter-based numbers drawn in place, or the trials' numpy streams.
RNG_MODES = ("counter", "exact")
#: Trials per thread task (a multiple of the widest vector).
LANES = 32
#: Per-trial health counts (follower-steps) reported by the kernel.
HEALTH_COUNTS = ("rejected", "lost", "diverging", "repaired")



# ---------------------------------------------------------------------------- bundles
#
# What the compiled loop receives, as typed named tuples rather than positional lists. The
# scalar bundles (:class:`Consts`, :class:`Step`, :class:`Follower`) are what the stages read;
# they hold no arrays, so passing them costs nothing (no reference counts) and, the stages
# being inlined, their fields are registers.
#
# What numba compiles the loop for is the estimator, a bundle of its own class, and the noise
# source (the trials' normals, or ``None`` to draw them in place): the stages of the estimators
# a scenario does not use are neither typed nor compiled. The loop's optional features -- the
# truth's process noise, the faults, the recorded series -- are switches of their bundles
# (an empty ``chol``, ``on``, ``every``), read once per follower and step: their stages are small, always
# compiled, and a campaign with faults or records loads the same machine code as one without
# (one specialisation per estimator and noise source, not per combination of features).


class Consts(NamedTuple):
    """The run's scalar constants (:class:`omniform.simulation.LoopParams`, the sensor's noise,
    the gate's thresholds)."""

    dt: float
    rho_min: float
    v_max: float
    w_max: float
    sat_v: bool
    sat_w: bool
    sig_xi: float
    sig_psi: float
    sig_eta: float
    rho_floor: float
    eig_floor: float
    lost_timeout: float
    stop_lost: bool
    gate1: float
    gate2: float
    seed: int
    steps: int


class Step(NamedTuple):
    """One step's scalars: index ``k`` (chunk step ``c``), the NIS ring's slot, whether it is
    the first and the last, the leader's inputs (now and of the last prediction) and pose."""

    k: int
    c: int
    slot: int
    first: bool
    last: bool
    vl: float
    wl: float
    vl_prev: float
    wl_prev: float
    lx: float
    ly: float
    lth: float
    cl: float
    sl: float


class Follower(NamedTuple):
    """One follower's constants: camera offset ``d``, ``R`` and ``Qd`` (symmetric entries),
    desired ``(rho, psi)`` and gains."""

    d: float
    R00: float
    R01: float
    R11: float
    Q00: float
    Q01: float
    Q02: float
    Q11: float
    Q12: float
    Q22: float
    rho_des: float
    psi_des: float
    k1: float
    k2: float


#: Columns of the followers' constant table (:func:`follower_table`), one row a follower.
FOLLOWER_FIELDS = Follower._fields


class Tables(NamedTuple):
    """Run-constant arrays: the leader's inputs ``u_leader`` (K, 2) and pose table ``LT``
    (K, 5) (:func:`leader_table`), each step's tract ``seg_of_step`` (K,) and each tract's
    first step ``seg_start`` (S,), the followers' constants ``followers`` (q,
    len(:data:`FOLLOWER_FIELDS`)), the running-NIS alarm's thresholds by degrees of freedom."""

    u_leader: np.ndarray
    LT: np.ndarray
    seg_of_step: np.ndarray
    seg_start: np.ndarray
    followers: np.ndarray
    nis_alarm: np.ndarray


class Lanes(NamedTuple):
    """The lane state, updated in place: ``Z`` (blocks, q, nz LANES) every lane variable of
    every follower (see the lane layout), ``ring`` (blocks, q, W, 2 LANES) the NIS and degrees
    of freedom of the last ``W`` steps, ``dmin_run`` (blocks, LANES) the smallest robot distance
    of the current tract, and the lanes' trial numbers ``trials`` (blocks, LANES)."""

    Z: np.ndarray
    ring: np.ndarray
    dmin_run: np.ndarray
    trials: np.ndarray


class Accumulators(NamedTuple):
    """The outputs summed over each tract (lanes split, ``(S, ..., blocks, LANES)``):
    ``rho`` and ``form`` errors, the loop's five metrics ``loop``, the smallest distance
    ``min_dist``; the run's NEES ``nees`` and each step's ``nees_lane`` (C, ...); the
    ``|det J_bar|`` of follower 1 per step of a tract ``det_buf`` (L, ...) and its median
    ``det_med`` (S, ...)."""

    rho: np.ndarray
    form: np.ndarray
    loop: np.ndarray
    min_dist: np.ndarray
    nees: np.ndarray
    nees_lane: np.ndarray
    det_buf: np.ndarray
    det_med: np.ndarray


class Records(NamedTuple):
    """The series recorded every ``every``-th step (lanes split); none when ``every`` is 0
    (then the arrays are empty)."""

    every: int
    s_true: np.ndarray
    s_est: np.ndarray
    P: np.ndarray
    u: np.ndarray
    follower: np.ndarray
    nis: np.ndarray


class ProcessNoise(NamedTuple):
    """The truth's process noise: ``chol`` (q, 3, 3) of ``Qd``, empty (0, 3, 3) when the truth
    has none, and the trials' normals ``normals`` (C, q, 3, blocks, LANES; empty when off), or
    ``None`` to draw them in place (counter mode)."""

    chol: np.ndarray
    normals: object


class Faults(NamedTuple):
    """The injected faults (:class:`omniform.sensing.faults.FaultInjector`), applied when
    ``on``: probabilities and size, the lost-blob table ``blob`` (K, q), and the draws ``u``
    (C, 4, q, 3, ...) and ``n`` (C, q, 3, ...) from the trials' streams (empty when off), or
    ``None`` to draw them in place."""

    on: bool
    p_out: float
    sig_out: float
    p_sp: float
    p_drop: float
    blob: np.ndarray
    u: object
    n: object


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
    ir = 1.0 / rho
    psi = vatan2(by, bx)
    beta = vwrap(lth - fth)
    xi = vwrap(vatan2(fy - ly, fx - lx) - lth)
    eta = vwrap(xi + beta + _PI)
    return rho, psi, beta, bx * ir, by * ir, cf, sf, xi, eta


@nb.njit(**_JIT)
def fault_block(ang, u_out, n_out, u_sp, u_sp_val, p_out, sig_out, p_sp):
    """Outlier then spurious-blob replacement of one view angle (as ``FaultInjector``)."""
    ang = vwrap(ang + sig_out * n_out) if u_out < p_out else ang
    return vwrap(_TWO_PI * u_sp_val - _PI) if u_sp < p_sp else ang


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


# ---------------------------------------------------------------------------- lane layout
#
# Every lane variable of a follower lives in one contiguous row ``Z[block, follower]`` at
# offset ``v * LANES`` (``v`` a compile-time constant below), so that inside a stage's loop over
# the lanes ``j`` every load and store is ``Z[block, follower, const + j]``: the compiler sees
# the distances between them and vectorises the loop (rows of a 2-D scratch with a run-time stride defeat its
# dependence analysis). Loops run over all :data:`LANES` lanes of a block, a compile-time trip
# count; a last, partial block is padded with copies of a real trial and its lanes dropped.

(_VF0, _VF1, _VF2, _VS0, _VS1, _VS2, _VP00, _VP01, _VP02, _VP11, _VP12, _VP22,  # pose, prior
 _VUN, _VNR, _VDR, _VUPV, _VUPW,  # health and the previous input
 _VRHO, _VPSI, _VBETA, _VCPT, _VSPT, _VCF, _VSF, _VXI, _VPSIM, _VETA, _VM0, _VM1,  # sensor
 _VMKX, _VMKY, _VBAD, _VLOST, _VVF, _VWF, _VDJ, _VNEES,  # step values
 _VARHO, _VAFORM, _VAL0, _VAL1, _VAL2, _VAL3, _VAL4,  # running sums of the current tract
 _VH0, _VH1, _VH2, _VH3, _VFS0, _VFS1,  # run-long counts, final squared errors
 _VNIS,  # the update's NIS (recorded)
 NZ) = range(52)
#: Offsets of the lane variables in a follower's row.
(_F0, _F1, _F2, _S0, _S1, _S2, _P00, _P01, _P02, _P11, _P12, _P22, _UN, _NR, _DR, _UPV, _UPW,
 _RHO, _PSI, _BETA, _CPT, _SPT, _CF, _SF, _XI, _PSIM, _ETA, _M0, _M1, _MKX, _MKY, _BAD, _LOST,
 _VF, _WF, _DJ, _NEES, _ARHO, _AFORM, _AL0, _AL1, _AL2, _AL3, _AL4, _H0, _H1, _H2, _H3,
 _FS0, _FS1, _NIS) = (v * LANES for v in range(NZ))
_L2 = 2 * LANES


# ---------------------------------------------------------------------------- stages
#
# A stage is one loop over the lanes of a block for one follower; it calls the blocks above
# (inlined) and reads and writes the follower's row ``Z[blk, i]`` (and, where named, a
# read-only input). The arrays are indexed whole, never sliced into views inside the loop: a
# view costs two atomic reference-count updates, and threads updating the count of one array
# contend for its cache line.


@nb.njit(**_JIT)
def three_normals(noise, seed, trial, k, stream, i, c, blk, j):
    """Standard normals of channels 0-2 of follower ``i`` at step ``k``: from ``noise``
    (C, q, 3, blocks, LANES) at chunk step ``c``, block ``blk``, lane ``j`` (exact mode), or
    drawn in place from the counter-based generator when ``noise`` is ``None``."""
    if noise is None:
        z0, z1, z2, _z3 = crng.normal4(seed, trial, k, stream, i, 0)
        return z0, z1, z2
    return noise[c, i, 0, blk, j], noise[c, i, 1, blk, j], noise[c, i, 2, blk, j]


@nb.njit(**_JIT)
def sensor_stage(Z, meas, trials, blk, i, cst, st, d):
    """True polar state and the noisy view angles of follower ``i`` (:func:`angle_sensor_block`).

    Noise from ``meas[c, i, :, blk]`` (exact mode) or drawn in place for the trials
    ``trials[blk]`` (counter mode, ``meas`` is ``None``)."""
    seed, k, c = cst.seed, st.k, st.c
    lx, ly, lth, cl, sl = st.lx, st.ly, st.lth, st.cl, st.sl
    sig_xi, sig_psi, sig_eta = cst.sig_xi, cst.sig_psi, cst.sig_eta
    for j in range(LANES):
        fx = Z[blk, i, _F0 + j]
        fy = Z[blk, i, _F1 + j]
        fth = Z[blk, i, _F2 + j]
        rho, psi, beta, cpt, spt, cf, sf, xi, eta = angle_sensor_block(
            fx, fy, fth, lx, ly, lth, cl, sl, d)
        z0, z1, z2 = three_normals(meas, seed, trials[blk, j], k, crng.STREAM_MEASUREMENT, i, c, blk, j)
        Z[blk, i, _XI + j] = vwrap(xi + z0 * sig_xi)
        Z[blk, i, _PSIM + j] = vwrap(psi + z1 * sig_psi)
        Z[blk, i, _ETA + j] = vwrap(eta + z2 * sig_eta)
        Z[blk, i, _M0 + j] = 1.0
        Z[blk, i, _M1 + j] = 1.0
        Z[blk, i, _RHO + j] = rho
        Z[blk, i, _PSI + j] = psi
        Z[blk, i, _BETA + j] = beta
        Z[blk, i, _CPT + j] = cpt
        Z[blk, i, _SPT + j] = spt
        Z[blk, i, _CF + j] = cf
        Z[blk, i, _SF + j] = sf
        Z[blk, i, _MKX + j] = fx + d * cf
        Z[blk, i, _MKY + j] = fy + d * sf


@nb.njit(**_JIT)
def fault_stage(Z, fault_u, fault_n, trials, blk, i, cst, st, faults):
    """Injected faults on the view angles and the masks of follower ``i`` (:func:`fault_block`),
    the draws from ``fault_u``, ``fault_n`` (exact mode) or in place (both ``None``)."""
    seed, k, c = cst.seed, st.k, st.c
    lost_blob = faults.blob[k, i] != 0
    p_out, sig_out, p_sp, p_drop = faults.p_out, faults.sig_out, faults.p_sp, faults.p_drop
    for j in range(LANES):
        if fault_u is None:
            t = trials[blk, j]
            st = crng.STREAM_FAULT_UNIFORM
            # channels a * 3 + component of the draws (a: outlier, spurious, value, drop)
            uo0, uo1, uo2, us0 = crng.uniform4(seed, t, k, st, i, 0)
            us1, us2, uv0, uv1 = crng.uniform4(seed, t, k, st, i, 1)
            uv2, _ud0, _ud1, ud2 = crng.uniform4(seed, t, k, st, i, 2)
            _l0, ulead, _l1, _l2 = crng.uniform4(seed, t, k, st, 0, 2)  # the leader's drop
            no0, no1, no2, _no3 = crng.normal4(seed, t, k, crng.STREAM_FAULT_NORMAL, i, 0)
        else:
            uo0 = fault_u[c, 0, i, 0, blk, j]
            uo1 = fault_u[c, 0, i, 1, blk, j]
            uo2 = fault_u[c, 0, i, 2, blk, j]
            us0 = fault_u[c, 1, i, 0, blk, j]
            us1 = fault_u[c, 1, i, 1, blk, j]
            us2 = fault_u[c, 1, i, 2, blk, j]
            uv0 = fault_u[c, 2, i, 0, blk, j]
            uv1 = fault_u[c, 2, i, 1, blk, j]
            uv2 = fault_u[c, 2, i, 2, blk, j]
            ud2 = fault_u[c, 3, i, 2, blk, j]
            ulead = fault_u[c, 3, 0, 0, blk, j]
            no0 = fault_n[c, i, 0, blk, j]
            no1 = fault_n[c, i, 1, blk, j]
            no2 = fault_n[c, i, 2, blk, j]
        Z[blk, i, _XI + j] = fault_block(Z[blk, i, _XI + j], uo0, no0, us0, uv0, p_out, sig_out, p_sp)
        Z[blk, i, _PSIM + j] = fault_block(Z[blk, i, _PSIM + j], uo1, no1, us1, uv1, p_out, sig_out, p_sp)
        Z[blk, i, _ETA + j] = fault_block(Z[blk, i, _ETA + j], uo2, no2, us2, uv2, p_out, sig_out, p_sp)
        lead_gone = (ulead < p_drop) | lost_blob
        Z[blk, i, _M0 + j] = 0.0 if lead_gone else 1.0
        Z[blk, i, _M1 + j] = 0.0 if (lead_gone | (ud2 < p_drop)) else 1.0


@nb.njit(**_JIT)
def _update_health(Z, ring, blk, i, j, slot, cst, post, nis, used, rej):
    """Health of lane ``j`` after its update (``closed_loop_update``) and its range floor
    (the estimator's): lost-follower timeout, running NIS over the ring (slot ``slot``),
    covariance check; the posterior ``post = (s0, s1, s2, P00, P01, P02, P11, P12, P22)``
    replaces the prior in ``Z``."""
    s0, s1, s2, q00, q01, q02, q11, q12, q22 = post
    dt, lost_timeout, eig_floor = cst.dt, cst.lost_timeout, cst.eig_floor
    un = Z[blk, i, _UN + j]
    un = 0.0 if used > 0.5 else un + 1.0
    lost = un * dt > lost_timeout
    new_nis = nis if used > 0.5 else 0.0
    nr = Z[blk, i, _NR + j] + (new_nis - ring[blk, i, slot, j])
    dr = Z[blk, i, _DR + j] + (used - ring[blk, i, slot, LANES + j])
    ring[blk, i, slot, j] = new_nis
    ring[blk, i, slot, LANES + j] = used
    bad = not covariance_ok(q00, q01, q02, q11, q12, q22, eig_floor)
    Z[blk, i, _UN + j] = un
    Z[blk, i, _NR + j] = nr
    Z[blk, i, _DR + j] = dr
    Z[blk, i, _H0 + j] += 1.0 if rej else 0.0
    Z[blk, i, _H1 + j] += 1.0 if lost else 0.0
    Z[blk, i, _S0 + j] = s0
    Z[blk, i, _S1 + j] = s1
    Z[blk, i, _S2 + j] = s2
    Z[blk, i, _P00 + j] = q00
    Z[blk, i, _P01 + j] = q01
    Z[blk, i, _P02 + j] = q02
    Z[blk, i, _P11 + j] = q11
    Z[blk, i, _P12 + j] = q12
    Z[blk, i, _P22 + j] = q22
    Z[blk, i, _BAD + j] = 1.0 if bad else 0.0
    Z[blk, i, _LOST + j] = 1.0 if lost else 0.0
    Z[blk, i, _NIS + j] = nis


@nb.njit(**_JIT)
def measurement_block(psim, xi, eta, m0, m1, unseen, dt, lost_timeout):
    """A lane's measurement ``(psi, beta)`` (``beta = -xi + eta + pi``) from its view angles,
    its masks, and whether the follower was lost before the update (``unseen`` steps without
    a used measurement; the gate is then bypassed)."""
    return psim, vwrap(-xi + eta + _PI), m0, m1, unseen * dt > lost_timeout


@nb.njit(**_JIT)
def update_stage(Z, ring, blk, i, slot, cst, fol):
    """EKF update (:func:`ekf_update_block`) and health (:func:`_update_health`) of follower
    ``i``. The posterior replaces the prior in ``Z``."""
    dt, lost_timeout, rho_floor = cst.dt, cst.lost_timeout, cst.rho_floor
    gate1, gate2 = cst.gate1, cst.gate2
    R = MeasurementCovariance(fol.R00, fol.R01, fol.R11)
    for j in range(LANES):
        y0, y1, m0, m1, was_lost = measurement_block(
            Z[blk, i, _PSIM + j], Z[blk, i, _XI + j], Z[blk, i, _ETA + j], Z[blk, i, _M0 + j],
            Z[blk, i, _M1 + j], Z[blk, i, _UN + j], dt, lost_timeout)
        s0, s1, s2, q00, q01, q02, q11, q12, q22, nis, used, rej = ekf_update_block(
            Gaussian(Z[blk, i, _S0 + j], Z[blk, i, _S1 + j], Z[blk, i, _S2 + j],
                     Z[blk, i, _P00 + j], Z[blk, i, _P01 + j], Z[blk, i, _P02 + j],
                     Z[blk, i, _P11 + j], Z[blk, i, _P12 + j], Z[blk, i, _P22 + j]),
            Measurement(y0, y1, m0, m1), R, Gate(gate1, gate2, was_lost))
        s0 = s0 if s0 > rho_floor else rho_floor
        _update_health(Z, ring, blk, i, j, slot, cst, (s0, s1, s2, q00, q01, q02, q11, q12, q22),
                       nis, used, rej)


@nb.njit(**_OWN_STAGE)
def ukf_update_stage(Z, ring, blk, i, slot, cst, fol, est):
    """:func:`update_stage` with the unscented update (:func:`ukf_update_block`); ``est`` the
    :class:`UkfParams` weights."""
    dt, lost_timeout, rho_floor = cst.dt, cst.lost_timeout, cst.rho_floor
    gate1, gate2 = cst.gate1, cst.gate2
    R = MeasurementCovariance(fol.R00, fol.R01, fol.R11)
    w = UkfWeights(est.lam, est.wm0, est.wc0, est.wi)
    for j in range(LANES):
        y0, y1, m0, m1, was_lost = measurement_block(
            Z[blk, i, _PSIM + j], Z[blk, i, _XI + j], Z[blk, i, _ETA + j], Z[blk, i, _M0 + j],
            Z[blk, i, _M1 + j], Z[blk, i, _UN + j], dt, lost_timeout)
        s0, s1, s2, q00, q01, q02, q11, q12, q22, nis, used, rej = ukf_update_block(
            Gaussian(Z[blk, i, _S0 + j], Z[blk, i, _S1 + j], Z[blk, i, _S2 + j],
                     Z[blk, i, _P00 + j], Z[blk, i, _P01 + j], Z[blk, i, _P02 + j],
                     Z[blk, i, _P11 + j], Z[blk, i, _P12 + j], Z[blk, i, _P22 + j]),
            Measurement(y0, y1, m0, m1), R, Gate(gate1, gate2, was_lost), w)
        s0 = s0 if s0 > rho_floor else rho_floor
        _update_health(Z, ring, blk, i, j, slot, cst, (s0, s1, s2, q00, q01, q02, q11, q12, q22),
                       nis, used, rej)


@nb.njit(**_OWN_STAGE)
def mp_update_stage(Z, ring, blk, i, slot, cst, fol, est):
    """:func:`update_stage` of the EKF in inverse-range coordinates
    (:class:`omniform.estimation.mp_ekf.MPEKF`): the EKF update on ``m = (1/rho, psi, beta)``
    (``C`` is the same), the inverse range kept in ``[1/max_range, 1/rho_floor]``; the health
    checks and the repair then act on ``P_m``, and :func:`mp_polar_stage` converts.
    ``est`` is the :class:`MpEkfParams` bundle."""
    dt, lost_timeout, rho_floor = cst.dt, cst.lost_timeout, cst.rho_floor
    gate1, gate2 = cst.gate1, cst.gate2
    R = MeasurementCovariance(fol.R00, fol.R01, fol.R11)
    r_lo = 1.0 / est.max_range
    r_hi = 1.0 / rho_floor
    for j in range(LANES):
        y0, y1, m0, m1, was_lost = measurement_block(
            Z[blk, i, _PSIM + j], Z[blk, i, _XI + j], Z[blk, i, _ETA + j], Z[blk, i, _M0 + j],
            Z[blk, i, _M1 + j], Z[blk, i, _UN + j], dt, lost_timeout)
        r, s1, s2, q00, q01, q02, q11, q12, q22, nis, used, rej = ekf_update_block(
            Gaussian(Z[blk, i, _S0 + j], Z[blk, i, _S1 + j], Z[blk, i, _S2 + j],
                     Z[blk, i, _P00 + j], Z[blk, i, _P01 + j], Z[blk, i, _P02 + j],
                     Z[blk, i, _P11 + j], Z[blk, i, _P12 + j], Z[blk, i, _P22 + j]),
            Measurement(y0, y1, m0, m1), R, Gate(gate1, gate2, was_lost))
        _update_health(Z, ring, blk, i, j, slot, cst,
                       (clamp(r, r_lo, r_hi), s1, s2, q00, q01, q02, q11, q12, q22), nis, used, rej)


@nb.njit(**_OWN_STAGE)
def mp_polar_stage(Z, blk, i):
    """Change of the range coordinate of follower ``i``'s moments in ``Z``: from ``m = (r,
    psi, beta)`` to polar ``s = (1/r, psi, beta)``, ``P = J P_m J^T`` with ``J = diag(-1/r^2,
    1, 1)`` (:func:`omniform.estimation.mp_ekf.from_modified_polar`), and the same arithmetic
    back from polar to ``m`` (``to_modified_polar``, ``J = diag(-1/rho^2, 1, 1)``)."""
    for j in range(LANES):
        x, p00, p01, p02 = inverse_range_block(Z[blk, i, _S0 + j], Z[blk, i, _P00 + j],
                                               Z[blk, i, _P01 + j], Z[blk, i, _P02 + j])
        Z[blk, i, _S0 + j] = x
        Z[blk, i, _P00 + j] = p00
        Z[blk, i, _P01 + j] = p01
        Z[blk, i, _P02 + j] = p02


# The iterated EKF's lane variables, after the others in a follower's row of ``Z`` (which is
# that much longer for this estimator only): the posterior ``x0, P0`` its prediction started
# from, and the iterate's posterior, linearisation point, Jacobian entries and flags. Its
# prediction and covariance live in the prior's places. One row for all (not an array of
# their own) keeps every access at a constant distance from the others, which is what lets
# the compiler vectorise the stages without run-time alias checks.
(_VX0, _VX1, _VX2, _VB00, _VB01, _VB02, _VB11, _VB12, _VB22,
 _VO0, _VO1, _VO2, _VQ00, _VQ01, _VQ02, _VQ11, _VQ12, _VQ22,
 _VXI0, _VXI1, _VXI2, _VA01, _VA02, _VA10, _VA11, _VA12, _VACT, _VUSED, _VREJ, _VY1,
 NE) = range(31)
(_X0, _X1, _X2, _B00, _B01, _B02, _B11, _B12, _B22, _O0, _O1, _O2, _Q00, _Q01, _Q02, _Q11,
 _Q12, _Q22, _XI0, _XI1, _XI2, _A01, _A02, _A10, _A11, _A12, _ACT, _USED, _REJ, _Y1) = (
    (NZ + v) * LANES for v in range(NE))


@nb.njit(**_OWN_STAGE)
def iekf_first_stage(Z, blk, i, cst, st, fol):
    """The iterated EKF's first iterate, the EKF update (:func:`ekf_update_block`), into
    ``E``; the lanes with a previous prediction (``has_prev``) and an accepted measurement
    go on iterating, linearised about ``x0`` with the inputs of the last prediction
    (``v_F, omega_F`` of ``Z``, the leader's ``vl_prev, wl_prev``, ``d``)."""
    dt, lost_timeout, gate1, gate2 = cst.dt, cst.lost_timeout, cst.gate1, cst.gate2
    R, d = MeasurementCovariance(fol.R00, fol.R01, fol.R11), fol.d
    has_prev = st.k > 0
    vl, wl = st.vl_prev, st.wl_prev
    for j in range(LANES):
        y0, y1, m0, m1, was_lost = measurement_block(
            Z[blk, i, _PSIM + j], Z[blk, i, _XI + j], Z[blk, i, _ETA + j], Z[blk, i, _M0 + j],
            Z[blk, i, _M1 + j], Z[blk, i, _UN + j], dt, lost_timeout)
        o0, o1, o2, q00, q01, q02, q11, q12, q22, nis, used, rej = ekf_update_block(
            Gaussian(Z[blk, i, _S0 + j], Z[blk, i, _S1 + j], Z[blk, i, _S2 + j],
                     Z[blk, i, _P00 + j], Z[blk, i, _P01 + j], Z[blk, i, _P02 + j],
                     Z[blk, i, _P11 + j], Z[blk, i, _P12 + j], Z[blk, i, _P22 + j]),
            Measurement(y0, y1, m0, m1), R, Gate(gate1, gate2, was_lost))
        x0 = Z[blk, i, _X0 + j]
        x1 = Z[blk, i, _X1 + j]
        x2 = Z[blk, i, _X2 + j]
        sg, cg = vsincos(x1 + x2)
        sp, cp = vsincos(x1)
        _, _, _, a01, a02, a10, a11, a12 = euler_transition(
            x0, x1, x2, Z[blk, i, _VF + j], Z[blk, i, _WF + j], vl, wl, d, dt, cg, sg, cp, sp)
        Z[blk, i, _O0 + j] = o0
        Z[blk, i, _O1 + j] = o1
        Z[blk, i, _O2 + j] = o2
        Z[blk, i, _Q00 + j] = q00
        Z[blk, i, _Q01 + j] = q01
        Z[blk, i, _Q02 + j] = q02
        Z[blk, i, _Q11 + j] = q11
        Z[blk, i, _Q12 + j] = q12
        Z[blk, i, _Q22 + j] = q22
        Z[blk, i, _XI0 + j] = x0
        Z[blk, i, _XI1 + j] = x1
        Z[blk, i, _XI2 + j] = x2
        Z[blk, i, _A01 + j] = a01
        Z[blk, i, _A02 + j] = a02
        Z[blk, i, _A10 + j] = a10
        Z[blk, i, _A11 + j] = a11
        Z[blk, i, _A12 + j] = a12
        Z[blk, i, _ACT + j] = 1.0 if (has_prev & (not rej)) else 0.0
        Z[blk, i, _USED + j] = used
        Z[blk, i, _REJ + j] = 1.0 if rej else 0.0
        Z[blk, i, _Y1 + j] = y1
        Z[blk, i, _NIS + j] = nis


@nb.njit(**_OWN_STAGE)
def iekf_iterate_stage(Z, blk, i, cst, st, fol, tol):
    """One Gauss-Newton iterate of the iterated EKF on the lanes still iterating
    (:func:`omniform.compiled.iekf_update`): smooth back (:func:`iekf_smooth_block`);
    a lane whose smoothed ``s(k-1|k)`` moved by less than ``tol`` stops, the others
    relinearise about it (:func:`iekf_linearize_block`) and update again without the gate.
    Returns whether a lane is still iterating."""
    dt, d, vl, wl = cst.dt, fol.d, st.vl_prev, st.wl_prev
    R = MeasurementCovariance(fol.R00, fol.R01, fol.R11)
    Q = ProcessCovariance(fol.Q00, fol.Q01, fol.Q02, fol.Q11, fol.Q12, fol.Q22)
    no_gate = Gate(np.inf, np.inf, False)
    for j in range(LANES):
        act = Z[blk, i, _ACT + j] > 0.5
        t0 = Z[blk, i, _S0 + j]
        t1 = Z[blk, i, _S1 + j]
        t2 = Z[blk, i, _S2 + j]
        c00 = Z[blk, i, _P00 + j]
        c01 = Z[blk, i, _P01 + j]
        c02 = Z[blk, i, _P02 + j]
        c11 = Z[blk, i, _P11 + j]
        c12 = Z[blk, i, _P12 + j]
        c22 = Z[blk, i, _P22 + j]
        x0 = Z[blk, i, _X0 + j]
        x1 = Z[blk, i, _X1 + j]
        x2 = Z[blk, i, _X2 + j]
        b00 = Z[blk, i, _B00 + j]
        b01 = Z[blk, i, _B01 + j]
        b02 = Z[blk, i, _B02 + j]
        b11 = Z[blk, i, _B11 + j]
        b12 = Z[blk, i, _B12 + j]
        b22 = Z[blk, i, _B22 + j]
        xi0 = Z[blk, i, _XI0 + j]
        xi1 = Z[blk, i, _XI1 + j]
        xi2 = Z[blk, i, _XI2 + j]
        start = Gaussian(x0, x1, x2, b00, b01, b02, b11, b12, b22)
        n0, n1, n2 = iekf_smooth_block(
            (Z[blk, i, _O0 + j], Z[blk, i, _O1 + j], Z[blk, i, _O2 + j]),
            Gaussian(t0, t1, t2, c00, c01, c02, c11, c12, c22), start,
            (Z[blk, i, _A01 + j], Z[blk, i, _A02 + j], Z[blk, i, _A10 + j],
             Z[blk, i, _A11 + j], Z[blk, i, _A12 + j]))
        c0 = abs(n0 - xi0)
        c1 = abs(vwrap(n1 - xi1))
        c2 = abs(vwrap(n2 - xi2))
        change = c0 if c0 > c1 else c1
        change = change if change > c2 else c2
        act = act & (change >= tol)
        u0, u1, u2, e00, e01, e02, e11, e12, e22, a01, a02, a10, a11, a12 = iekf_linearize_block(
            (n0, n1, n2), start, Inputs(Z[blk, i, _VF + j], Z[blk, i, _WF + j], vl, wl, d, dt), Q)
        o0, o1, o2, q00, q01, q02, q11, q12, q22, _, _, _ = ekf_update_block(
            Gaussian(u0, u1, u2, e00, e01, e02, e11, e12, e22),
            Measurement(Z[blk, i, _PSIM + j], Z[blk, i, _Y1 + j], Z[blk, i, _M0 + j],
                        Z[blk, i, _M1 + j]), R, no_gate)
        Z[blk, i, _S0 + j] = u0 if act else t0
        Z[blk, i, _S1 + j] = u1 if act else t1
        Z[blk, i, _S2 + j] = u2 if act else t2
        Z[blk, i, _P00 + j] = e00 if act else c00
        Z[blk, i, _P01 + j] = e01 if act else c01
        Z[blk, i, _P02 + j] = e02 if act else c02
        Z[blk, i, _P11 + j] = e11 if act else c11
        Z[blk, i, _P12 + j] = e12 if act else c12
        Z[blk, i, _P22 + j] = e22 if act else c22
        Z[blk, i, _XI0 + j] = n0 if act else xi0
        Z[blk, i, _XI1 + j] = n1 if act else xi1
        Z[blk, i, _XI2 + j] = n2 if act else xi2
        Z[blk, i, _A01 + j] = a01 if act else Z[blk, i, _A01 + j]
        Z[blk, i, _A02 + j] = a02 if act else Z[blk, i, _A02 + j]
        Z[blk, i, _A10 + j] = a10 if act else Z[blk, i, _A10 + j]
        Z[blk, i, _A11 + j] = a11 if act else Z[blk, i, _A11 + j]
        Z[blk, i, _A12 + j] = a12 if act else Z[blk, i, _A12 + j]
        Z[blk, i, _O0 + j] = o0 if act else Z[blk, i, _O0 + j]
        Z[blk, i, _O1 + j] = o1 if act else Z[blk, i, _O1 + j]
        Z[blk, i, _O2 + j] = o2 if act else Z[blk, i, _O2 + j]
        Z[blk, i, _Q00 + j] = q00 if act else Z[blk, i, _Q00 + j]
        Z[blk, i, _Q01 + j] = q01 if act else Z[blk, i, _Q01 + j]
        Z[blk, i, _Q02 + j] = q02 if act else Z[blk, i, _Q02 + j]
        Z[blk, i, _Q11 + j] = q11 if act else Z[blk, i, _Q11 + j]
        Z[blk, i, _Q12 + j] = q12 if act else Z[blk, i, _Q12 + j]
        Z[blk, i, _Q22 + j] = q22 if act else Z[blk, i, _Q22 + j]
        Z[blk, i, _ACT + j] = 1.0 if act else 0.0
    # counted in a loop of its own: a count (a reduction) inside the loop above keeps the
    # compiler from vectorising it
    for j in range(LANES):
        if Z[blk, i, _ACT + j] > 0.5:
            return True
    return False


@nb.njit(**_OWN_STAGE)
def iekf_finish_stage(Z, ring, blk, i, slot, cst):
    """The iterated EKF's posterior (the last iterate's, with the first iterate's NIS, use
    and refusal) through :func:`_update_health`."""
    rho_floor = cst.rho_floor
    for j in range(LANES):
        o0 = Z[blk, i, _O0 + j]
        _update_health(Z, ring, blk, i, j, slot, cst,
                       (o0 if o0 > rho_floor else rho_floor, Z[blk, i, _O1 + j], Z[blk, i, _O2 + j],
                        Z[blk, i, _Q00 + j], Z[blk, i, _Q01 + j], Z[blk, i, _Q02 + j],
                        Z[blk, i, _Q11 + j], Z[blk, i, _Q12 + j], Z[blk, i, _Q22 + j]),
                       Z[blk, i, _NIS + j], Z[blk, i, _USED + j], Z[blk, i, _REJ + j] > 0.5)


@nb.njit(**_OWN_STAGE)
def iekf_keep_stage(Z, blk, i):
    """Keep the (floored, repaired) posterior the coming prediction starts from: the next
    update's iterates relinearise from it."""
    for j in range(LANES):
        Z[blk, i, _X0 + j] = Z[blk, i, _S0 + j]
        Z[blk, i, _X1 + j] = Z[blk, i, _S1 + j]
        Z[blk, i, _X2 + j] = Z[blk, i, _S2 + j]
        Z[blk, i, _B00 + j] = Z[blk, i, _P00 + j]
        Z[blk, i, _B01 + j] = Z[blk, i, _P01 + j]
        Z[blk, i, _B02 + j] = Z[blk, i, _P02 + j]
        Z[blk, i, _B11 + j] = Z[blk, i, _P11 + j]
        Z[blk, i, _B12 + j] = Z[blk, i, _P12 + j]
        Z[blk, i, _B22 + j] = Z[blk, i, _P22 + j]


_P_OFF = ((_P00, _P01, _P02), (_P01, _P11, _P12), (_P02, _P12, _P22))


@nb.njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def repair_lane(Z, blk, i, j, floor):
    """Lift the eigenvalues of lane ``j``'s posterior covariance to ``floor`` (the rare repair
    of ``closed_loop_update``; not vectorised, run only on the lanes that need it)."""
    P = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            P[r, c] = Z[blk, i, _P_OFF[r][c] + j]
    lift_eigenvalues(P, floor)
    for r in range(3):
        for c in range(r, 3):
            Z[blk, i, _P_OFF[r][c] + j] = P[r, c]


@nb.njit(**_JIT)
def alarm_repair_stage(Z, blk, i, nis_alarm, eig_floor):
    """The running-NIS alarm (a table look-up by degrees of freedom, which would keep the
    update from vectorising) and the covariance repair on the lanes the update flagged."""
    for j in range(LANES):
        Z[blk, i, _H2 + j] += 1.0 if Z[blk, i, _NR + j] > nis_alarm[int(Z[blk, i, _DR + j] + 0.5)] else 0.0
        if Z[blk, i, _BAD + j] > 0.5:
            repair_lane(Z, blk, i, j, eig_floor)
            Z[blk, i, _H3 + j] += 1.0


@nb.njit(**_JIT)
def det_jbar_block(rho, cpt, spt, cf, sf, cl, sl, vf, wf, vl, d):
    """``det J_bar`` of eq. (13) on the true state (:func:`omniform.blocks.det_jbar`), from the
    ``cos, sin`` of ``psi``, of the follower's and of the leader's heading (``beta`` is their
    difference)."""
    cbt = cl * cf + sl * sf
    sbt = sl * cf - cl * sf
    return det_jbar(rho, vf, wf, vl, d, cbt * cpt - sbt * spt, sbt * cpt + cbt * spt, spt)


@nb.njit(**_JIT)
def control_predict_stage(Z, blk, i, cst, st, fol, ukf):
    """NEES (:func:`nees_block`), control (:func:`feedback_linearization_block`),
    ``det J_bar`` (:func:`det_jbar_block`) and the loop metrics of follower ``i``, then the
    prediction and the world step (:func:`unicycle_block`); the prediction replaces the
    posterior in ``Z``.

    ``ukf`` ``None``: the EKF prediction (:func:`ekf_predict_block`); a :class:`UkfParams`
    bundle: the unscented one (:func:`ukf_predict_block`). The choice is made when the stage
    compiles.

    The loop's body reads and writes ``Z`` itself and calls blocks of scalars only: with a
    per-lane helper that took ``Z``, LLVM reported a call in the loop (the array's
    reference-count updates) and left the stage scalar (58 against 6.4 ns a lane).
    """
    first, last, dt, d = st.first, st.last, cst.dt, fol.d
    idt = 1.0 / dt  # the input's rates by a product, not a division in every lane
    vl, wl, cl, sl = st.vl, st.wl, st.cl, st.sl
    rd, pd, g1, g2 = fol.rho_des, fol.psi_des, fol.k1, fol.k2
    lim = Limits(cst.rho_min, cst.v_max, cst.w_max, cst.sat_v, cst.sat_w)
    stop_lost = cst.stop_lost
    Q = ProcessCovariance(fol.Q00, fol.Q01, fol.Q02, fol.Q11, fol.Q12, fol.Q22)
    w = UkfWeights(0.0, 0.0, 0.0, 0.0)
    if ukf is not None:
        w = UkfWeights(ukf.lam, ukf.wm0, ukf.wc0, ukf.wi)
    for j in range(LANES):
        rho_t = Z[blk, i, _RHO + j]
        psi_t = Z[blk, i, _PSI + j]
        s0 = Z[blk, i, _S0 + j]
        s1 = Z[blk, i, _S1 + j]
        s2 = Z[blk, i, _S2 + j]
        p00 = Z[blk, i, _P00 + j]
        p01 = Z[blk, i, _P01 + j]
        p02 = Z[blk, i, _P02 + j]
        p11 = Z[blk, i, _P11 + j]
        p12 = Z[blk, i, _P12 + j]
        p22 = Z[blk, i, _P22 + j]
        e0 = rho_t - s0
        Z[blk, i, _NEES + j] = nees_block(e0, vwrap(psi_t - s1), vwrap(Z[blk, i, _BETA + j] - s2),
                                          (p00, p01, p02, p11, p12, p22))
        sg, cg = vsincos(s1 + s2)
        sp, cp = vsincos(s1)
        trig = Trig(cg, sg, cp, sp)
        vf, wf = feedback_linearization_block(s0, s1, (rd, pd, 0.0, 0.0), g1, g2, d, vl, wl, lim, trig)
        stop = stop_lost & (Z[blk, i, _LOST + j] > 0.5)
        vf = 0.0 if stop else vf
        wf = 0.0 if stop else wf
        cf = Z[blk, i, _CF + j]
        sf = Z[blk, i, _SF + j]
        Z[blk, i, _DJ + j] = det_jbar_block(rho_t, Z[blk, i, _CPT + j], Z[blk, i, _SPT + j], cf, sf,
                                            cl, sl, vf, wf, vl, d)
        Z[blk, i, _VF + j] = vf
        Z[blk, i, _WF + j] = wf
        # loop metrics of the tract (the previous input's rates from the second step on)
        ef = rho_t - rd
        ep = vwrap(psi_t - pd)
        dv = (vf - Z[blk, i, _UPV + j]) * idt
        dw = (wf - Z[blk, i, _UPW + j]) * idt
        Z[blk, i, _AL0 + j] += ep * ep
        Z[blk, i, _AL1 + j] += vf * vf
        Z[blk, i, _AL2 + j] += wf * wf
        Z[blk, i, _AL3 + j] += 0.0 if first else dv * dv
        Z[blk, i, _AL4 + j] += 0.0 if first else dw * dw
        Z[blk, i, _UPV + j] = vf
        Z[blk, i, _UPW + j] = wf
        Z[blk, i, _ARHO + j] += e0 * e0
        Z[blk, i, _AFORM + j] += ef * ef
        Z[blk, i, _FS0 + j] = e0 * e0 if last else Z[blk, i, _FS0 + j]
        Z[blk, i, _FS1 + j] = ef * ef if last else Z[blk, i, _FS1 + j]
        g = Gaussian(s0, s1, s2, p00, p01, p02, p11, p12, p22)
        inp = Inputs(vf, wf, vl, wl, d, dt)
        if ukf is None:
            n0, n1, n2, o00, o01, o02, o11, o12, o22 = ekf_predict_block(g, inp, trig, Q)
        else:
            n0, n1, n2, o00, o01, o02, o11, o12, o22 = ukf_predict_block(g, inp, Q, w)
        Z[blk, i, _S0 + j] = n0
        Z[blk, i, _S1 + j] = n1
        Z[blk, i, _S2 + j] = n2
        Z[blk, i, _P00 + j] = o00
        Z[blk, i, _P01 + j] = o01
        Z[blk, i, _P02 + j] = o02
        Z[blk, i, _P11 + j] = o11
        Z[blk, i, _P12 + j] = o12
        Z[blk, i, _P22 + j] = o22
        nx, ny, nth = unicycle_block(Z[blk, i, _F0 + j], Z[blk, i, _F1 + j], Z[blk, i, _F2 + j],
                                     cf, sf, vf, wf, dt)
        Z[blk, i, _F0 + j] = nx
        Z[blk, i, _F1 + j] = ny
        Z[blk, i, _F2 + j] = nth


@nb.njit(**_OWN_STAGE)
def control_ukf_predict_stage(Z, blk, i, cst, st, fol, ukf):
    """:func:`control_predict_stage` with the unscented prediction, compiled on its own."""
    control_predict_stage(Z, blk, i, cst, st, fol, ukf)


@nb.njit(**_JIT)
def truth_noise_stage(Z, proc, chol, trials, blk, i, cst, st, pose, d):
    """Process noise of the truth (:func:`truth_noise_block`), ``w = chol @ n``, about the
    leader's next pose ``pose = (x, y, theta, cos theta, sin theta)``; the normals from
    ``proc`` (exact mode) or drawn in place (``None``)."""
    seed, k, c = cst.seed, st.k, st.c
    lx, ly, lth, cl, sl = pose
    for j in range(LANES):
        w0, w1, w2 = three_normals(proc, seed, trials[blk, j], k, crng.STREAM_PROCESS, i, c, blk, j)
        x0 = chol[i, 0, 0] * w0 + chol[i, 0, 1] * w1 + chol[i, 0, 2] * w2
        x1 = chol[i, 1, 0] * w0 + chol[i, 1, 1] * w1 + chol[i, 1, 2] * w2
        x2 = chol[i, 2, 0] * w0 + chol[i, 2, 1] * w1 + chol[i, 2, 2] * w2
        nx, ny, nth = truth_noise_block(Z[blk, i, _F0 + j], Z[blk, i, _F1 + j], Z[blk, i, _F2 + j],
                                        lx, ly, lth, cl, sl, d, x0, x1, x2)
        Z[blk, i, _F0 + j] = nx
        Z[blk, i, _F1 + j] = ny
        Z[blk, i, _F2 + j] = nth


@nb.njit(**_JIT)
def record_state(Z, rec, r, i, blk):
    """The true state, the posterior, the update's NIS and the pose (before the step) of
    follower ``i`` into row ``r`` of the :class:`Records` ``rec``."""
    rec_s_true, rec_s_est, rec_P, rec_follower, rec_nis = rec.s_true, rec.s_est, rec.P, rec.follower, rec.nis
    for j in range(LANES):
        rec_nis[r, i, blk, j] = Z[blk, i, _NIS + j]
        rec_s_true[r, i, 0, blk, j] = Z[blk, i, _RHO + j]
        rec_s_true[r, i, 1, blk, j] = Z[blk, i, _PSI + j]
        rec_s_true[r, i, 2, blk, j] = Z[blk, i, _BETA + j]
        rec_s_est[r, i, 0, blk, j] = Z[blk, i, _S0 + j]
        rec_s_est[r, i, 1, blk, j] = Z[blk, i, _S1 + j]
        rec_s_est[r, i, 2, blk, j] = Z[blk, i, _S2 + j]
        rec_P[r, i, 0, blk, j] = Z[blk, i, _P00 + j]
        rec_P[r, i, 1, blk, j] = Z[blk, i, _P01 + j]
        rec_P[r, i, 2, blk, j] = Z[blk, i, _P02 + j]
        rec_P[r, i, 3, blk, j] = Z[blk, i, _P11 + j]
        rec_P[r, i, 4, blk, j] = Z[blk, i, _P12 + j]
        rec_P[r, i, 5, blk, j] = Z[blk, i, _P22 + j]
        rec_follower[r, i, 0, blk, j] = Z[blk, i, _F0 + j]
        rec_follower[r, i, 1, blk, j] = Z[blk, i, _F1 + j]
        rec_follower[r, i, 2, blk, j] = Z[blk, i, _F2 + j]


@nb.njit(cache=True, error_model="numpy", nogil=True, fastmath=_FASTMATH)
def tract_medians(buf, n, blk, out, tmp):
    """``out[j]`` = the median of ``buf[:n, blk, j]`` for every lane ``j`` (the tract's values
    of one lane gathered into ``tmp``, then :func:`select`: the middle value, or the mean of
    the two middle values, as :func:`numpy.median` computes it)."""
    for j in range(LANES):
        for m in range(n):
            tmp[m] = buf[m, blk, j]
        lo = (n - 1) // 2
        v = select(tmp, n, lo)
        if n % 2 == 0:  # the smallest of the upper part, which select left above lo
            w = tmp[lo + 1]
            for m in range(lo + 2, n):
                w = min(w, tmp[m])
            v = (v + w) / 2.0
        out[j] = v


@nb.njit(cache=True, error_model="numpy", nogil=True, fastmath=_FASTMATH)
def select(a, n, k):
    """The ``k``-th smallest of ``a[:n]`` (Hoare's selection with a median-of-three pivot);
    ``a`` is reordered so that ``a[:k] <= a[k] <= a[k + 1:n]``. Written here rather than
    :func:`numpy.median`'s, whose compiled form costs seconds of compilation."""
    lo = 0
    hi = n - 1
    while hi > lo:
        mid = (lo + hi) // 2
        # median of three to a[hi]
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[mid] < a[hi]:
            a[mid], a[hi] = a[hi], a[mid]
        pivot = a[hi]
        store = lo
        for m in range(lo, hi):
            if a[m] < pivot:
                a[m], a[store] = a[store], a[m]
                store += 1
        a[store], a[hi] = a[hi], a[store]
        if store == k:
            return a[k]
        if store < k:
            lo = store + 1
        else:
            hi = store - 1
    return a[k]


# ---------------------------------------------------------------------------- kernel


# ---------------------------------------------------------------------------- estimators
#
# The estimator's stages are chosen by the class of its parameter bundle
# (:data:`omniform.estimation.blocks.ESTIMATOR_PARAMS`) when the loop compiles: each hook below
# is overloaded on that type, so a scenario's loop types and compiles the stages of its own
# estimator only.


def estimator_update(est, Z, ring, blk, i, cst, st, fol):
    """The update stage(s) of the estimator ``est`` for follower ``i`` (compiled hook)."""
    raise NotImplementedError("a compiled hook: called from the loop only")


def estimator_after_update(est, Z, blk, i):
    """What the estimator does after the alarm and repair, before anything reads the polar
    posterior (the inverse-range EKF converts it to polar)."""
    raise NotImplementedError("a compiled hook: called from the loop only")


def estimator_control_predict(est, Z, blk, i, cst, st, fol):
    """Control, metrics, the estimator's prediction and the world step of follower ``i``, and
    what the estimator keeps around them (the iterated EKF its posterior, the inverse-range
    EKF its coordinates)."""
    raise NotImplementedError("a compiled hook: called from the loop only")


@overload(estimator_update, jit_options=dict(cache=True, error_model="numpy", fastmath=_FASTMATH))
def _ov_estimator_update(est, Z, ring, blk, i, cst, st, fol):
    cls = params_class(est)
    if cls is EkfParams:
        def impl(est, Z, ring, blk, i, cst, st, fol):
            update_stage(Z, ring, blk, i, st.slot, cst, fol)
    elif cls is UkfParams:
        def impl(est, Z, ring, blk, i, cst, st, fol):
            ukf_update_stage(Z, ring, blk, i, st.slot, cst, fol, est)
    elif cls is MpEkfParams:
        def impl(est, Z, ring, blk, i, cst, st, fol):
            mp_update_stage(Z, ring, blk, i, st.slot, cst, fol, est)
    elif cls is IekfParams:
        def impl(est, Z, ring, blk, i, cst, st, fol):
            iekf_first_stage(Z, blk, i, cst, st, fol)
            if st.k > 0:
                for _it in range(est.iterations - 1):
                    if not iekf_iterate_stage(Z, blk, i, cst, st, fol, est.tol):
                        break
            iekf_finish_stage(Z, ring, blk, i, st.slot, cst)
    else:
        return None
    return impl


@overload(estimator_after_update, jit_options=dict(cache=True, error_model="numpy", fastmath=_FASTMATH))
def _ov_estimator_after_update(est, Z, blk, i):
    if params_class(est) is MpEkfParams:  # the repair acts on P_m; downstream reads polar
        def impl(est, Z, blk, i):
            mp_polar_stage(Z, blk, i)
    elif params_class(est) in (EkfParams, UkfParams, IekfParams):
        def impl(est, Z, blk, i):
            pass
    else:
        return None
    return impl


@overload(estimator_control_predict, jit_options=dict(cache=True, error_model="numpy", fastmath=_FASTMATH))
def _ov_estimator_control_predict(est, Z, blk, i, cst, st, fol):
    cls = params_class(est)
    if cls is UkfParams:
        def impl(est, Z, blk, i, cst, st, fol):
            control_ukf_predict_stage(Z, blk, i, cst, st, fol, est)
    elif cls is IekfParams:
        def impl(est, Z, blk, i, cst, st, fol):
            iekf_keep_stage(Z, blk, i)
            control_predict_stage(Z, blk, i, cst, st, fol, None)
    elif cls is MpEkfParams:
        def impl(est, Z, blk, i, cst, st, fol):
            control_predict_stage(Z, blk, i, cst, st, fol, None)
            mp_polar_stage(Z, blk, i)
    elif cls is EkfParams:
        def impl(est, Z, blk, i, cst, st, fol):
            control_predict_stage(Z, blk, i, cst, st, fol, None)
    else:
        return None
    return impl


# ---------------------------------------------------------------------------- the loop


@nb.njit(cache=True, error_model="numpy", nogil=True, fastmath=_FASTMATH)
def soa_chunk(blocks, k0, C, cst, tab, lanes, acc, est, meas, proc, faults, rec):
    """Advance the lane blocks ``blocks = (first, end)`` (:data:`LANES` lanes each) by steps
    ``k0 .. k0 + C - 1``. Blocks share nothing, so threads may run disjoint ranges of blocks
    at once (the function releases the GIL).

    ``cst`` the run's scalar constants (:class:`Consts`), ``tab`` its tables (:class:`Tables`),
    ``lanes`` the lane state (:class:`Lanes`, updated in place: inside the loop over the lanes
    only the lane index varies, so the compiler sees that the accesses do not overlap), ``acc``
    the outputs (:class:`Accumulators`): at the end of each tract its sums and smallest
    distance, each step's 3q-state NEES, ``|det J_bar|`` of follower 1 at the step's place in
    its tract and at the tract's end its median.

    Two of the run's parts are chosen by type when the loop compiles: ``est`` the estimator's
    parameter bundle (:data:`~omniform.estimation.blocks.ESTIMATOR_PARAMS`) and ``meas`` the
    measurement normals (C, q, 3, blocks, LANES), or ``None`` to draw them in place from the
    counter-based generator keyed by ``cst.seed`` and each lane's trial. The others are
    switched at run time: ``proc`` the truth's :class:`ProcessNoise` (applied when its
    ``chol`` is not empty), ``faults`` the :class:`Faults` (when ``on``), ``rec`` the
    :class:`Records` (when ``every`` is positive).
    For the iterated EKF the rows of ``Z`` are ``(NZ + NE) * LANES`` long (its own lane
    variables after the others).
    """
    Z = lanes.Z
    ring = lanes.ring
    dmin_run = lanes.dmin_run
    trials = lanes.trials
    u_leader = tab.u_leader
    LT = tab.LT
    seg_of_step = tab.seg_of_step
    seg_start = tab.seg_start
    F = tab.followers
    det_buf = acc.det_buf
    nees_lane = acc.nees_lane
    q = Z.shape[1]
    W = ring.shape[2]
    K_total = cst.steps
    med_tmp = np.empty(det_buf.shape[0])
    for blk in range(blocks[0], blocks[1]):
        for c in range(C):
            k = k0 + c
            if k >= K_total:
                break
            kp = max(k - 1, 0)  # the inputs of the last prediction
            kn = min(k + 1, K_total - 1)
            seg = seg_of_step[k]
            last = k == K_total - 1
            st = Step(k, c, k % W, k == 0, last, u_leader[k, 0], u_leader[k, 1], u_leader[kp, 0],
                      u_leader[kp, 1], LT[k, 0], LT[k, 1], LT[k, 2], LT[k, 3], LT[k, 4])
            tract_end = last or seg_of_step[kn] != seg
            rec_row = -1  # the row of the recorded series this step writes, if any
            if rec.every > 0:
                if k % rec.every == 0:
                    rec_row = k // rec.every
            for i in range(q):
                fol = Follower(F[i, 0], F[i, 1], F[i, 2], F[i, 3], F[i, 4], F[i, 5], F[i, 6], F[i, 7],
                               F[i, 8], F[i, 9], F[i, 10], F[i, 11], F[i, 12], F[i, 13])
                sensor_stage(Z, meas, trials, blk, i, cst, st, fol.d)
                if faults.on:
                    fault_stage(Z, faults.u, faults.n, trials, blk, i, cst, st, faults)
                estimator_update(est, Z, ring, blk, i, cst, st, fol)
                alarm_repair_stage(Z, blk, i, tab.nis_alarm, cst.eig_floor)
                estimator_after_update(est, Z, blk, i)
                if rec_row >= 0:
                    record_state(Z, rec, rec_row, i, blk)
                estimator_control_predict(est, Z, blk, i, cst, st, fol)
                if proc.chol.shape[0] > 0:
                    truth_noise_stage(Z, proc.normals, proc.chol, trials, blk, i, cst, st,
                                      (LT[kn, 0], LT[kn, 1], LT[kn, 2], LT[kn, 3], LT[kn, 4]), fol.d)
                if rec_row >= 0:
                    for j in range(LANES):
                        rec.u[rec_row, i, 0, blk, j] = Z[blk, i, _VF + j]
                        rec.u[rec_row, i, 1, blk, j] = Z[blk, i, _WF + j]
            # per-step values of the block: NEES, det J_bar of follower 1, smallest distance
            pos = k - seg_start[seg]
            for j in range(LANES):
                nees_lane[c, blk, j] = Z[blk, 0, _NEES + j]
                det_buf[pos, blk, j] = abs(Z[blk, 0, _DJ + j])
            for i in range(1, q):
                for j in range(LANES):
                    nees_lane[c, blk, j] += Z[blk, i, _NEES + j]
            for j in range(LANES):
                acc.nees[blk, j] += nees_lane[c, blk, j]
            for i in range(q):
                for j in range(LANES):
                    dmin_run[blk, j] = min(dmin_run[blk, j], Z[blk, i, _RHO + j])
                for i2 in range(i + 1, q):
                    for j in range(LANES):
                        dx = Z[blk, i, _MKX + j] - Z[blk, i2, _MKX + j]
                        dy = Z[blk, i, _MKY + j] - Z[blk, i2, _MKY + j]
                        dmin_run[blk, j] = min(dmin_run[blk, j], math.sqrt(dx * dx + dy * dy))
            if tract_end:  # hand the tract's sums over and restart them
                for i in range(q):
                    for j in range(LANES):
                        acc.rho[seg, blk, j] += Z[blk, i, _ARHO + j]
                        acc.form[seg, blk, j] += Z[blk, i, _AFORM + j]
                        Z[blk, i, _ARHO + j] = 0.0
                        Z[blk, i, _AFORM + j] = 0.0
                    for a in range(5):
                        for j in range(LANES):
                            acc.loop[seg, a, blk, j] += Z[blk, i, _AL0 + a * LANES + j]
                            Z[blk, i, _AL0 + a * LANES + j] = 0.0
                for j in range(LANES):
                    acc.min_dist[seg, blk, j] = dmin_run[blk, j]
                    dmin_run[blk, j] = np.inf
                tract_medians(det_buf, k + 1 - seg_start[seg], blk, acc.det_med[seg, blk], med_tmp)


# ---------------------------------------------------------------------------- driver


def leader_table(sc, u_leader) -> np.ndarray:
    """The leader's pose and ``cos, sin`` of its heading at every step, ``(K, 5)``: the same
    numbers as ``simulate``'s (the leader's path does not depend on the trial).

    :func:`omniform.models.unicycle_step` applied step after step, with its operations in its
    order: the chord ``v dt sinc(omega dt / 2 pi)`` and the mean heading's ``cos``, ``sin`` are
    elementwise over the steps (numpy, all steps at once); only the recursions are sequential,
    the heading ``theta_{k+1} = wrap(theta_k + omega_k dt)`` (compiled, :func:`vwrap` is
    ``wrap_angle`` bit for bit) and the positions ``x_{k+1} = x_k + chord_k cos(mid_k)``
    (``np.add.accumulate``, left to right).
    """
    K = u_leader.shape[0]
    LT = np.empty((K, 5))
    pose = np.asarray(sc.leader.initial_pose, dtype=float)
    v = np.ascontiguousarray(u_leader[: K - 1, 0], dtype=float)
    dth = np.ascontiguousarray(u_leader[: K - 1, 1], dtype=float) * sc.dt
    chord = v * sc.dt * np.sinc(dth / (2.0 * np.pi))
    th = _heading_recursion(float(pose[2]), dth)
    mid = th[:-1] + 0.5 * dth
    LT[:, 0] = np.add.accumulate(np.concatenate([[pose[0]], chord * np.cos(mid)]))
    LT[:, 1] = np.add.accumulate(np.concatenate([[pose[1]], chord * np.sin(mid)]))
    LT[:, 2] = th
    LT[:, 3] = np.cos(LT[:, 2])
    LT[:, 4] = np.sin(LT[:, 2])
    return LT


# stated unfused: the recursion of unicycle_step (numpy) bit for bit
@nb.njit(cache=True, error_model="numpy", fastmath=False)
def _heading_recursion(th0, dth):
    th = np.empty(dth.size + 1)
    th[0] = th0
    for k in range(dth.size):
        th[k + 1] = vwrap(th[k] + dth[k])
    return th


def blob_table(sc, t, q) -> np.ndarray:
    """``(K, q)`` flags of the lost-blob windows ``t0 <= t < t0 + duration``."""
    blob = np.zeros((t.size, q), dtype=np.uint8)
    for follower, t0, dur in sc.faults.blob_loss:
        blob[(t0 <= t) & (t < t0 + dur), int(follower) - 1] = 1
    return blob


class HealthParams(NamedTuple):
    """The loop's health settings, by name (:attr:`Consts.lost_timeout` and the others;
    the faults' probabilities reach the loop in :class:`Faults`)."""

    lost_timeout: float
    stop_lost: bool
    eig_floor: float


def health_params(sc, params) -> HealthParams:
    """The kernel's :class:`HealthParams` from the loop parameters."""
    return HealthParams(lost_timeout=float(params.lost_timeout), stop_lost=params.on_lost == "stop",
                        eig_floor=float(params.eigenvalue_floor))


#: The draws of a switched-off feature in exact mode (the types of the real ones)
_EMPTY5 = np.zeros((0, 0, 0, 0, 0))
_EMPTY6 = np.zeros((0, 0, 0, 0, 0, 0))


class _ExactFaultDraws:
    """Fault draws of ``FaultInjector`` from the trials' own fault streams, lanes last."""

    def __init__(self, seed, idx, q, nblk):
        from ..simulation.closed_loop import STREAM_FAULTS, stream_generators

        self.gens = stream_generators(seed, idx, STREAM_FAULTS)
        self.q = q
        self.nblk = nblk

    def chunk(self, steps):
        """The next ``steps`` steps' uniforms ``(steps, 4, q, 3, nblk, LANES)`` and normals
        ``(steps, q, 3, nblk, LANES)``, zero on padded lanes."""
        B, q = len(self.gens), self.q
        u = np.empty((steps, 4, q, 3, B))
        n = np.empty((steps, q, 3, B))
        for c in range(steps):
            for b, g in enumerate(self.gens):
                u[c, ..., b] = g.random((4, q, 3))
                n[c, ..., b] = g.standard_normal((q, 3))
        return (_noise_lanes(np.moveaxis(u, -1, 0), self.nblk),
                _noise_lanes(np.moveaxis(n, -1, 0), self.nblk))


@nb.njit(cache=True, error_model="numpy", nogil=True, fastmath=_FASTMATH)
def _to_lanes(buf, out):
    """Trial-major draws ``buf`` (nblk LANES, C, q, n) as ``out`` (C, q, n, nblk, LANES), one
    block of lanes at a time (its rows stay in cache while the steps advance)."""
    C, q, n, nblk, L = out.shape
    for blk in range(nblk):
        for c in range(C):
            for i in range(q):
                for m in range(n):
                    for j in range(L):
                        out[c, i, m, blk, j] = buf[blk * L + j, c, i, m]


class _ExactNoise:
    """The trials' measurement and process-noise normals (the streams of ``simulate``,
    :class:`omniform.simulation.closed_loop.NoiseStreams`), drawn chunk by chunk straight into
    reused trial-major buffers (``Generator.standard_normal(out=...)``, one call per trial and
    stream) and laid out as lanes by a compiled transpose. Padded lanes stay zero."""

    def __init__(self, seed, idx, q, has_proc, C, nblk):
        from ..simulation.closed_loop import NoiseStreams, trial_seed_sequence

        dims = [3, 3 if has_proc else 0]
        self.gens = NoiseStreams([trial_seed_sequence(seed, int(i)) for i in idx], q, dims).gens
        self.bufs = [np.zeros((nblk * LANES, C, q, 3)) if n else None for n in dims]
        self.outs = [np.zeros((C, q, 3, nblk, LANES)) if n else _EMPTY5 for n in dims]

    def chunk(self, steps):
        """The lane-major normals of the next ``steps`` steps: ``(meas, proc)``."""
        for s, (buf, out) in enumerate(zip(self.bufs, self.outs)):
            if buf is None:
                continue
            if steps == buf.shape[1]:
                for b, g in enumerate(self.gens):
                    g[s].standard_normal(out=buf[b])
            else:  # the last, shorter chunk
                for b, g in enumerate(self.gens):
                    buf[b, :steps] = g[s].standard_normal((steps,) + buf.shape[2:])
            _to_lanes(buf, out)
        return self.outs[0], self.outs[1]


def default_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _lanes(a, nblk):
    """``a`` (..., B) padded to ``nblk * LANES`` lanes (copies of lane 0) and split as
    ``(..., nblk, LANES)``."""
    B = a.shape[-1]
    pad = nblk * LANES - B
    if pad:
        a = np.concatenate([a, np.repeat(a[..., :1], pad, axis=-1)], axis=-1)
    return np.ascontiguousarray(a.reshape(a.shape[:-1] + (nblk, LANES)))


def _unlanes(a, B):
    """Inverse of :func:`_lanes`: ``(..., nblk, LANES)`` to ``(..., B)``."""
    return a.reshape(a.shape[:-2] + (-1,))[..., :B]


def _noise_lanes(a, nblk):
    """Exact-mode noise (B, C, ...) as ``(C, ..., nblk, LANES)``, zero on padded lanes."""
    a = np.moveaxis(a, 0, -1)
    pad = nblk * LANES - a.shape[-1]
    if pad:
        a = np.concatenate([a, np.zeros(a.shape[:-1] + (pad,))], axis=-1)
    return np.ascontiguousarray(a.reshape(a.shape[:-1] + (nblk, LANES)))


def run_soa_batch(sc, params, static, seed, idx, record_every, rng="counter", chunk=256,
                  threads=None):
    """Run one batch of trials through :func:`soa_chunk`; returns what a batch file holds
    (the layout of the scalar kernel's batches, trials first, plus ``health`` (B, 4)).

    ``threads`` (default: :func:`default_threads`) run contiguous ranges of lane blocks.
    Every buffer is allocated here, for this batch: nothing is carried from one batch to the
    next.
    """
    from ..simulation.closed_loop import initial_state

    if rng not in RNG_MODES:
        raise ValueError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}")
    u_leader, segs, seg_of_step, fpar, chol = (static.u_leader, static.segs, static.seg_of_step,
                                                static.fpar, static.chol)
    d, Qd, R, s_des, gains = static.d, static.Qd, static.R, static.s_des, static.gains
    LT, health, gate, blob = static.leader_table, static.health, static.gate, static.blob
    q, K, S = params.q, sc.steps, len(segs)
    B = len(idx)
    W = params.nis_window
    nblk = (B + LANES - 1) // LANES
    leader, followers, prior = initial_state(sc, params, B)
    est = estimator_params(params.estimator)
    nz = NZ + NE if isinstance(est, IekfParams) else NZ
    Zv = np.zeros((nblk, q, nz, LANES))
    Zv[:, :, _VF0:_VF0 + 3] = np.moveaxis(_lanes(np.moveaxis(followers, 0, -1), nblk), 2, 0)
    # the estimator's own moments (kernel_state: the polar ones but for the inverse-range EKF)
    x, Px = params.estimator.kernel_state(prior.belief)
    x, Px = np.asarray(x, dtype=float)[..., :3], np.ascontiguousarray(np.asarray(Px, dtype=float)[..., :3, :3])
    Zv[:, :, _VS0:_VS0 + 3] = np.moveaxis(_lanes(np.moveaxis(x, 0, -1), nblk), 2, 0)
    P6 = Px.reshape(B, q, 9)[:, :, [0, 1, 2, 4, 5, 8]]
    Zv[:, :, _VP00:_VP00 + 6] = np.moveaxis(_lanes(np.moveaxis(P6, 0, -1), nblk), 2, 0)
    Z = Zv.reshape(nblk, q, nz * LANES)
    ring = np.zeros((nblk, q, W, _L2))
    dmin_run = np.full((nblk, LANES), np.inf)
    acc_rho, acc_form = np.zeros((S, nblk, LANES)), np.zeros((S, nblk, LANES))
    acc_loop, min_dist = np.zeros((S, 5, nblk, LANES)), np.full((S, nblk, LANES), np.inf)
    C = min(chunk, K)
    nees_lane = np.zeros((C, nblk, LANES))
    nees_sum = np.zeros(K)
    acc_nees = np.zeros((nblk, LANES))
    trials = np.ascontiguousarray(idx, dtype=np.int64)
    trials_l = _lanes(trials, nblk)
    Kr = (K - 1) // record_every + 1 if record_every > 0 else 0
    nr = nblk if record_every > 0 else 0
    rec = dict(s_true=np.zeros((Kr, q, 3, nr, LANES)), s_est=np.zeros((Kr, q, 3, nr, LANES)),
               P=np.zeros((Kr, q, 6, nr, LANES)), u=np.zeros((Kr, q, 2, nr, LANES)),
               follower=np.zeros((Kr, q, 3, nr, LANES)), nis=np.zeros((Kr, q, nr, LANES)))
    # per-tract medians of |det J_bar| from one buffer as long as the longest tract
    seg_len = np.bincount(seg_of_step, minlength=S)
    seg_start = np.concatenate([[0], np.cumsum(seg_len)[:-1]]).astype(np.int64)
    det_buf = np.zeros((int(seg_len.max()), nblk, LANES))
    det_med = np.zeros((S, nblk, LANES))
    exact = rng == "exact"
    has_proc = chol.shape[0] > 0
    faults_on = bool(sc.faults.active)
    streams = _ExactNoise(seed, idx, q, has_proc, C, nblk) if exact else None
    fdraws = _ExactFaultDraws(seed, idx, q, nblk) if exact and faults_on else None
    n_threads = max(1, min(int(threads or default_threads()), nblk))
    pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
    cuts = np.linspace(0, nblk, n_threads + 1).round().astype(int)
    parts = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    cst = run_constants(params, fpar, health, gate, seed, K)
    tab = Tables(u_leader, LT, seg_of_step, seg_start, follower_table(d, R, Qd, s_des, gains),
                 np.ascontiguousarray(params.nis_alarm, dtype=float))
    lanes = Lanes(Z, ring, dmin_run, trials_l)
    acc = Accumulators(acc_rho, acc_form, acc_loop, min_dist, acc_nees, nees_lane, det_buf, det_med)
    records = Records(int(record_every), rec["s_true"], rec["s_est"], rec["P"], rec["u"],
                      rec["follower"], rec["nis"])
    f = sc.faults
    proc0 = ProcessNoise(np.ascontiguousarray(chol), None)
    faults0 = Faults(faults_on, float(f.outlier_probability), float(f.outlier_sigma),
                     float(f.spurious_probability), float(f.drop_probability), blob, None, None)
    try:
        for k0 in range(0, K, C):
            steps = min(C, K - k0)
            meas, proc, faults = None, proc0, faults0  # counter mode: the draws are made in place
            if exact:  # the trials' draws; the switched-off features' are empty arrays
                meas, pn = streams.chunk(steps)
                proc = proc._replace(normals=pn)
                u, n = fdraws.chunk(steps) if fdraws is not None else (_EMPTY6, _EMPTY5)
                faults = faults._replace(u=u, n=n)
            args = (k0, steps, cst, tab, lanes, acc, est, meas, proc, faults, records)
            if k0 == 0:
                _jit.compile_note("the vectorised campaign kernel", _jit.COMPILE_TIMES["campaign-soa"],
                                  soa_chunk, ((0, nblk),) + args)
            if pool is None:
                soa_chunk((0, nblk), *args)
            else:
                for fut in [pool.submit(soa_chunk, part, *args) for part in parts]:
                    fut.result()
            nl = _unlanes(nees_lane[:steps], B)
            nees_sum[k0 : k0 + steps] = nl.sum(axis=1)
    finally:
        if pool is not None:
            pool.shutdown()
    lane_sum = Zv.sum(axis=1)  # (nblk, NZ, LANES) summed over followers
    health = _unlanes(np.moveaxis(lane_sum[:, _VH0:_VH0 + 4], 1, 0), B)
    final_sq = _unlanes(np.moveaxis(lane_sum[:, _VFS0:_VFS0 + 2], 1, 0), B)
    out = dict(
        trial=trials.copy(), acc_rho=_unlanes(acc_rho, B).T.copy(), acc_form=_unlanes(acc_form, B).T.copy(),
        acc_nees=_unlanes(acc_nees, B).copy(), final_sq=final_sq.T.copy(),
        det_med=_unlanes(det_med, B).T.copy(),
        nees_sum=nees_sum, health=health.T.copy(),
        acc_loop=np.ascontiguousarray(np.moveaxis(_unlanes(acc_loop, B), -1, 0)),
        min_dist=_unlanes(min_dist, B).T.copy(),
    )
    if record_every > 0:
        r = {k: _unlanes(v, B) for k, v in rec.items()}
        P9 = r["P"][:, :, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(Kr, q, 3, 3, B)
        out.update(
            rec_s_true=np.moveaxis(r["s_true"], -1, 0), rec_s_est=np.moveaxis(r["s_est"], -1, 0),
            rec_P=np.moveaxis(P9, -1, 0), rec_u_follower=np.moveaxis(r["u"], -1, 0),
            rec_leader_pose=np.broadcast_to(LT[::record_every, :3], (B, Kr, 3)).copy(),
            rec_follower_pose=np.moveaxis(r["follower"], -1, 0),
            rec_nis=np.moveaxis(r["nis"], -1, 0),
        )
        out = {k: np.ascontiguousarray(v) for k, v in out.items()}
    return out


def run_constants(params, fpar, health, gate, seed, steps) -> Consts:
    """The loop's :class:`Consts` from the packed parameter vector (read by its names) and the
    :class:`HealthParams`."""
    from ..compiled import KernelParams as P

    return Consts(
        dt=float(fpar[P.DT]), rho_min=float(fpar[P.RHO_MIN]), v_max=float(fpar[P.V_MAX]),
        w_max=float(fpar[P.OMEGA_MAX]), sat_v=bool(fpar[P.SAT_V] > 0.5), sat_w=bool(fpar[P.SAT_W] > 0.5),
        sig_xi=float(fpar[P.SIG_XI]), sig_psi=float(fpar[P.SIG_PSI]), sig_eta=float(fpar[P.SIG_ETA]),
        rho_floor=float(fpar[P.RHO_FLOOR]), eig_floor=health.eig_floor,
        lost_timeout=health.lost_timeout, stop_lost=bool(health.stop_lost),
        gate1=float(gate[1]), gate2=float(gate[2]), seed=int(seed), steps=int(steps))


def follower_table(d, R, Qd, s_des, gains) -> np.ndarray:
    """The followers' constants, one row each in the order of :data:`FOLLOWER_FIELDS`
    (the symmetric parts of ``R`` and ``Qd``)."""
    sym = lambda M, a, b: 0.5 * (M[:, a, b] + M[:, b, a])  # noqa: E731
    cols = [np.asarray(d, dtype=float), R[:, 0, 0], sym(R, 0, 1), R[:, 1, 1],
            Qd[:, 0, 0], sym(Qd, 0, 1), sym(Qd, 0, 2), Qd[:, 1, 1], sym(Qd, 1, 2), Qd[:, 2, 2],
            s_des[:, 0], s_des[:, 1], gains[:, 0], gains[:, 1]]
    return np.ascontiguousarray(np.stack(cols, axis=1), dtype=float)


def soa_static(sc, params, u_leader, t):
    """The kernel's run-constant inputs beyond the scalar kernel's: leader table, health
    parameters, gate thresholds and lost-blob windows."""
    gate = params.gate if params.gate is not None else np.full(3, np.inf)
    return (leader_table(sc, u_leader), health_params(sc, params),
            np.ascontiguousarray(gate, dtype=float), blob_table(sc, t, params.q))
