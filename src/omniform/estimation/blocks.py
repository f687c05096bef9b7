"""The compiled estimator blocks, each written once, in the one calling convention of the
compiled hosts: named tuples of scalars in, a tuple of scalars out, no arrays.

A follower's :class:`Gaussian` is its state ``(s0, s1, s2) = (rho, psi, beta)`` (or, for the
inverse-range EKF, ``(1/rho, psi, beta)``) and the six entries of its symmetric covariance
``(p00, p01, p02, p11, p12, p22)``; the :class:`Measurement` is ``y = (psi, beta)`` with
presence ``(m0, m1)`` in {0, 1}, its noise a :class:`MeasurementCovariance`, the NIS gate a
:class:`Gate`; the prediction takes its :class:`Inputs` and a :class:`ProcessCovariance`, the
unscented filter its :class:`UkfWeights`. The trigonometric values of the state a block does
not compute itself (a :class:`Trig`: ``cos, sin`` of ``gamma = beta + psi`` and of ``psi``)
are passed in. Inlined, a bundle's fields are registers: the machine code is that of the
scalars spelt out (``benchmarks/profile_soa.py`` counts the same instructions). Angles are wrapped with
:func:`omniform.vmath.vwrap` (bit for bit :func:`omniform.geometry.wrap_angle`) and the UKF's
sigma points use :func:`omniform.vmath.vsincos` / :func:`~omniform.vmath.vatan2` (a few ulp of
the library's), so that a block inlined into a loop over trials vectorises.

Two hosts call them: the vectorised campaign kernel (:mod:`omniform.campaigns.soa`, one lane
of a loop over trials) and the scalar host (:mod:`omniform.compiled`: the on-robot step and the
scalar campaign kernel), whose update and prediction adaptors load a follower's ``P`` (3, 3)
into scalars, call a block here and store the result. Each block is inlined into its caller
(``forceinline``).

* :func:`masked_innovation_block`, :func:`keep_prior_block` -- the masked innovation, its
  covariance's inverse, the NIS and the gate; the prior where the gate refuses;
* :func:`ekf_update_block` -- :func:`omniform.estimation.ekf_update` (eq. 16, Joseph form);
* :func:`covariance_predict_block`, :func:`ekf_predict_block` --
  :func:`omniform.estimation.ekf_predict` (Sec. III-E) on :func:`omniform.blocks.euler_transition`;
* :func:`iekf_smooth_block`, :func:`iekf_linearize_block` -- the Gauss-Newton iterates of
  :class:`omniform.estimation.iekf.IEKF`;
* :func:`ukf_sigma_block`, :func:`ukf_update_block`, :func:`ukf_predict_block` --
  :class:`omniform.estimation.ukf.UKF`;
* :func:`inverse_range_block` -- the change of the range coordinate of
  :class:`omniform.estimation.mp_ekf.MPEKF` (polar to inverse range and back);
* :func:`covariance_ok`, :func:`lift_eigenvalues` -- the health check and the repair of
  :func:`omniform.estimation.health.repair_covariance` (the repair on a (3, 3) array: the
  rare path, not inlined); :func:`clamp`, a branch-free limit.

The numpy estimators (:mod:`omniform.estimation.ekf`, ``ukf``, ``iekf``, ``mp_ekf``) stay the
readable reference: ``tests/test_blocks.py`` checks every block here against them at random
points, and the Jacobians against :mod:`omniform.models.symbolic`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
from numba.core import types as nbtypes
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..blocks import euler_transition, polar_rates
from ..vmath import FASTMATH, vatan2, vsincos, vwrap

__all__ = ["Gaussian", "Measurement", "Gate", "MeasurementCovariance", "ProcessCovariance", "Inputs", "Trig",
           "UkfWeights", "EST_EKF", "EST_MP_EKF", "EST_UKF", "EST_IEKF", "EkfParams", "UkfParams", "IekfParams",
           "MpEkfParams", "ESTIMATOR_PARAMS", "estimator_params", "params_class", "masked_innovation_block", "keep_prior_block", "ekf_update_block", "covariance_ok",
           "clamp", "covariance_predict_block", "ekf_predict_block", "iekf_smooth_block",
           "iekf_linearize_block", "ukf_sigma_block", "ukf_update_block", "ukf_predict_block",
           "inverse_range_block", "eigh3", "lift_eigenvalues", "adjugate3", "nees_block"]

_JIT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=FASTMATH)


# ---------------------------------------------------------------------------- bundles
#
# What the blocks take, as named tuples of scalars: inlined, their fields are registers (no
# arrays, no reference counts), and a block's signature reads as its equation's.


class Gaussian(NamedTuple):
    """A follower's state ``(s0, s1, s2) = (rho, psi, beta)`` (the inverse-range EKF's
    ``(1/rho, psi, beta)``) and the six entries of its symmetric covariance."""

    s0: float
    s1: float
    s2: float
    p00: float
    p01: float
    p02: float
    p11: float
    p12: float
    p22: float


class Measurement(NamedTuple):
    """The measurement ``y = (psi, beta)`` (eq. 16) and the presence ``m0, m1`` in {0, 1} of its
    components."""

    y0: float
    y1: float
    m0: float
    m1: float


class Gate(NamedTuple):
    """The NIS thresholds for one and two present components (``inf``: no gate) and whether the
    gate is bypassed (a follower lost before the update)."""

    gate1: float
    gate2: float
    force: bool


class MeasurementCovariance(NamedTuple):
    """The symmetric measurement noise ``R`` (2, 2): ``r00, r01, r11``."""

    r00: float
    r01: float
    r11: float


class ProcessCovariance(NamedTuple):
    """The symmetric process noise ``Qd`` (3, 3): its upper triangle."""

    q00: float
    q01: float
    q02: float
    q11: float
    q12: float
    q22: float


class Inputs(NamedTuple):
    """The prediction's inputs: the follower's ``(v_F, omega_F)``, the leader's ``(v_L,
    omega_L)``, the marker offset and the step."""

    vf: float
    wf: float
    vl: float
    wl: float
    d: float
    dt: float


class Trig(NamedTuple):
    """``cos, sin`` of ``gamma = psi + beta`` and of ``psi`` on the state a block is given."""

    cg: float
    sg: float
    cp: float
    sp: float


class UkfWeights(NamedTuple):
    """The unscented transform's scaling ``lam`` and weights (of the centre's mean and
    covariance, and of each other point)."""

    lam: float
    wm0: float
    wc0: float
    wi: float


# ---------------------------------------------------------------------------- estimators
#
# Which estimator a compiled loop runs is chosen by type, when the loop compiles: each host
# takes the estimator's parameter bundle below, and its hooks are overloaded on the bundle's
# class, so a loop types and compiles the blocks of its own estimator only.

#: ``kernel_id`` of the estimators with compiled blocks (``Estimator.kernel_id``).
EST_EKF, EST_MP_EKF, EST_UKF, EST_IEKF = 0, 1, 2, 3


class EkfParams(NamedTuple):
    """Selects the EKF's blocks (it has no parameters of its own)."""


class UkfParams(NamedTuple):
    """The UKF's weights (``UKF.kernel_params``): ``lam``, ``Wm0``, ``Wc0``, ``Wi``."""

    lam: float
    wm0: float
    wc0: float
    wi: float


class IekfParams(NamedTuple):
    """The iterated EKF's iteration count and tolerance (``IEKF.kernel_params``)."""

    iterations: int
    tol: float


class MpEkfParams(NamedTuple):
    """The inverse-range EKF's largest range (``MPEKF.kernel_params``)."""

    max_range: float


#: The estimators' parameter bundles by ``kernel_id``, each built from the estimator's own
#: ``kernel_params`` (:func:`estimator_params`).
ESTIMATOR_PARAMS = {EST_EKF: EkfParams, EST_UKF: UkfParams, EST_IEKF: IekfParams, EST_MP_EKF: MpEkfParams}


def estimator_params(est):
    """The parameter bundle of the estimator ``est``; its class selects the compiled blocks.

    Raises ``KeyError`` for an estimator without compiled blocks (``kernel_id`` not in
    :data:`ESTIMATOR_PARAMS`)."""
    cls = ESTIMATOR_PARAMS[int(est.kernel_id)]
    p = np.asarray(est.kernel_params(), dtype=float).ravel()
    if cls is IekfParams:
        return IekfParams(int(p[0]), float(p[1]))
    return cls(*(float(v) for v in p[: len(cls._fields)]))


def params_class(ty):
    """The bundle class of a numba type (in an overload), or ``None`` for another type."""
    return getattr(ty, "instance_class", None) if isinstance(ty, nbtypes.BaseNamedTuple) else None


@nb.njit(**_JIT)
def masked_innovation_block(S, z0, z1, meas, gate):
    """Innovation, inverse innovation covariance, NIS and gate of a masked two-component
    measurement, shared by every update block.

    ``S = (S00, S01, S11)`` is the unmasked innovation covariance ``P_zz + R`` of the
    :class:`Measurement` ``meas`` with predicted value ``(z0, z1)``: an absent component gets
    unit variance and no correlation, hence a zero innovation. ``gate`` is the :class:`Gate`.

    Returns ``nu0, nu1``, the masked ``S`` (``S00, S01, S11``), its inverse (``i00, i01,
    i11``), the NIS, the number of present components and whether the gate refused them.
    """
    S00, S01, S11 = S
    y0, y1, m0, m1 = meas
    gate1, gate2, force = gate
    S00 = S00 * m0 + (1.0 - m0)
    S01 = S01 * m0 * m1
    S11 = S11 * m1 + (1.0 - m1)
    det = S00 * S11 - S01 * S01
    i00 = S11 / det
    i01 = -S01 / det
    i11 = S00 / det
    nu0 = vwrap((y0 if m0 > 0.0 else 0.0) - z0) * m0
    nu1 = vwrap((y1 if m1 > 0.0 else 0.0) - z1) * m1
    nis = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i01 * nu0 + i11 * nu1)
    n_used = m0 + m1
    thr = gate2 if n_used > 1.5 else gate1
    rejected = (n_used > 0.5) & (nis > thr) & (not force)
    return nu0, nu1, S00, S01, S11, i00, i01, i11, nis, n_used, rejected


@nb.njit(**_JIT)
def keep_prior_block(rejected, prior, post, nis, n_used):
    """The posterior of an update block, or the (wrapped) prior where the gate refused the
    measurement (both :class:`Gaussian`): ``(s0, s1, s2, p00, p01, p02, p11, p12, p22, nis,
    used, rejected)``."""
    s0, s1, s2, p00, p01, p02, p11, p12, p22 = prior
    n0, n1, n2, q00, q01, q02, q11, q12, q22 = post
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
def ekf_update_block(g, meas, R, gate):
    """Masked EKF update with ``y = (psi, beta) = C s + v`` (eq. 16), Joseph form.

    ``g`` the prior (:class:`Gaussian`), ``meas`` the :class:`Measurement` (its presence marks
    the components used), ``R`` the :class:`MeasurementCovariance`, ``gate`` the :class:`Gate`.

    Returns the posterior ``(s0, s1, s2, p00, p01, p02, p11, p12, p22)``, the NIS, the number of
    components used and whether the gate refused the measurement.
    """
    s0, s1, s2, p00, p01, p02, p11, p12, p22 = g
    m0, m1 = meas.m0, meas.m1
    R00, R01, R11 = R
    nu0, nu1, _S00, _S01, _S11, i00, i01, i11, nis, n_used, rejected = masked_innovation_block(
        (p11 + R00, p12 + R01, p22 + R11), s1, s2, meas, gate)
    R00e = R00 * m0 + (1.0 - m0)  # the masked R of the Joseph form
    R01e = R01 * m0 * m1
    R11e = R11 * m1 + (1.0 - m1)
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
    # (T10 and T20 enter the lower triangle only: (I - K C) has ones and zeros in its first column)
    T00 = p00 - k00 * p01 - k01 * p02
    T01 = p01 - k00 * p11 - k01 * p12
    T02 = p02 - k00 * p12 - k01 * p22
    T11 = p11 - k10 * p11 - k11 * p12
    T12 = p12 - k10 * p12 - k11 * p22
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
    return keep_prior_block(rejected, g, Gaussian(n0, n1, n2, q00, q01, q02, q11, q12, q22),
                            nis, n_used)


@nb.njit(**_JIT)
def covariance_ok(p00, p01, p02, p11, p12, p22, floor):
    """Sylvester's criterion with the floor's powers, and finiteness (no repair needed)."""
    m2 = p00 * p11 - p01 * p01
    m3 = p00 * (p11 * p22 - p12 * p12) - p01 * (p01 * p22 - p12 * p02) + p02 * (p01 * p12 - p11 * p02)
    fin = ((abs(p00) < np.inf) & (abs(p01) < np.inf) & (abs(p02) < np.inf)
           & (abs(p11) < np.inf) & (abs(p12) < np.inf) & (abs(p22) < np.inf))
    return fin & (p00 > floor) & (m2 > floor * floor) & (m3 > floor * floor * floor)


@nb.njit(**_JIT)
def clamp(x, lo, hi):
    """``x`` limited to ``[lo, hi]`` by two selects (:func:`numpy.clip`; NaN stays NaN).

    Used in the stages compiled on their own, where LLVM reported the built-in ``min`` and
    ``max`` as calls it could not vectorise; inlined into the EKF's stages they become one
    vector instruction each, and the feedback linearisation keeps them."""
    x = lo if x < lo else x
    return hi if x > hi else x


@nb.njit(**_JIT)
def covariance_predict_block(P, a, Q):
    """``A P A^T + Qd`` (upper triangle) for the Jacobian entries ``a = (a01, a02, a10, a11,
    a12)`` of :func:`omniform.blocks.euler_transition`; ``P`` the six entries of the
    covariance, ``Q`` the :class:`ProcessCovariance`."""
    p00, p01, p02, p11, p12, p22 = P
    a01, a02, a10, a11, a12 = a
    Q00, Q01, Q02, Q11, Q12, Q22 = Q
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
    return o00, o01, o02, o11, o12, o22


@nb.njit(**_JIT)
def ekf_predict_block(g, inp, trig, Q):
    """EKF prediction through the Euler model (Sec. III-E): ``s(k+1|k)`` and ``A P A^T + Qd``
    from the posterior ``g`` (:class:`Gaussian`) with the :class:`Inputs` ``inp``, the
    :class:`Trig` of the posterior and the :class:`ProcessCovariance` ``Q``."""
    s0, s1, s2, p00, p01, p02, p11, p12, p22 = g
    vf, wf, vl, wl, d, dt = inp
    cg, sg, cp, sp = trig
    n0, n1, n2, a01, a02, a10, a11, a12 = euler_transition(s0, s1, s2, vf, wf, vl, wl, d, dt,
                                                           cg, sg, cp, sp)
    o00, o01, o02, o11, o12, o22 = covariance_predict_block(
        (p00, p01, p02, p11, p12, p22), (a01, a02, a10, a11, a12), Q)
    return n0, vwrap(n1), vwrap(n2), o00, o01, o02, o11, o12, o22


@nb.njit(**_JIT)
def adjugate3(P):
    """Cofactors of the symmetric 3x3 matrix with upper triangle ``P = (p00, p01, p02, p11,
    p12, p22)`` and its determinant: ``(c00, c01, c02, c11, c12, c22, det)``, with
    ``P^-1 = C / det``."""
    p00, p01, p02, p11, p12, p22 = P
    c00 = p11 * p22 - p12 * p12
    c01 = p12 * p02 - p01 * p22
    c02 = p01 * p12 - p11 * p02
    c11 = p00 * p22 - p02 * p02
    c12 = p01 * p02 - p00 * p12
    c22 = p00 * p11 - p01 * p01
    return c00, c01, c02, c11, c12, c22, p00 * c00 + p01 * c01 + p02 * c02


@nb.njit(**_JIT)
def nees_block(e0, e1, e2, P):
    """``e^T P^-1 e`` of one follower's error (:func:`omniform.estimation.consistency.nees`)
    with the covariance's upper triangle ``P``, by cofactors (:func:`adjugate3`)."""
    c00, c01, c02, c11, c12, c22, det = adjugate3(P)
    quad = (c00 * e0 * e0 + c11 * e1 * e1 + c22 * e2 * e2
            + 2.0 * (c01 * e0 * e1 + c02 * e0 * e2 + c12 * e1 * e2))
    return quad / det


@nb.njit(**_JIT)
def iekf_smooth_block(o, pred, start, a):
    """Smoothed ``s(k-1|k) = x0 + P0 A^T P_pred^-1 (s(k|k) - s_pred)`` of the iterated EKF
    (:func:`omniform.compiled.iekf_update`, :func:`omniform.campaigns.soa.iekf_iterate_stage`):
    ``o = (o0, o1, o2)`` the posterior state, ``pred`` the prediction with its covariance and
    ``start`` the posterior ``x0, P0`` the prediction started from (both :class:`Gaussian`),
    ``a = (a01, a02, a10, a11, a12)`` the Jacobian entries of the linearisation.
    ``P_pred^-1 r`` by cofactors."""
    o0, o1, o2 = o
    t0, t1, t2, c00, c01, c02, c11, c12, c22 = pred
    x0, x1, x2, b00, b01, b02, b11, b12, b22 = start
    a01, a02, a10, a11, a12 = a
    r0 = o0 - t0
    r1 = vwrap(o1 - t1)
    r2 = vwrap(o2 - t2)
    d00, d01, d02, d11, d12, d22, det = adjugate3((c00, c01, c02, c11, c12, c22))
    z0 = (d00 * r0 + d01 * r1 + d02 * r2) / det
    z1 = (d01 * r0 + d11 * r1 + d12 * r2) / det
    z2 = (d02 * r0 + d12 * r1 + d22 * r2) / det
    v0 = z0 + a10 * z1
    v1 = a01 * z0 + a11 * z1
    v2 = a02 * z0 + a12 * z1 + z2
    return (x0 + b00 * v0 + b01 * v1 + b02 * v2, vwrap(x1 + b01 * v0 + b11 * v1 + b12 * v2),
            vwrap(x2 + b02 * v0 + b12 * v1 + b22 * v2))


@nb.njit(**_JIT)
def iekf_linearize_block(xi, start, inp, Q):
    """Prediction of the iterated EKF linearised about ``xi = (xi0, xi1, xi2)``:
    ``Gamma(xi) + A (x0 - xi)`` and ``A P0 A^T + Qd`` (:func:`omniform.blocks.euler_transition`,
    :func:`covariance_predict_block`) from ``start = (x0, P0)`` (:class:`Gaussian`) with the
    :class:`Inputs` ``inp`` and the :class:`ProcessCovariance` ``Q``.

    Returns the prediction ``(t0, t1, t2)``, its covariance (six entries) and the Jacobian
    entries ``a01, a02, a10, a11, a12``.
    """
    xi0, xi1, xi2 = xi
    x0, x1, x2, b00, b01, b02, b11, b12, b22 = start
    vf, wf, vl, wl, d, dt = inp
    sg, cg = vsincos(xi1 + xi2)
    sp, cp = vsincos(xi1)
    n0, n1, n2, a01, a02, a10, a11, a12 = euler_transition(xi0, xi1, xi2, vf, wf, vl, wl, d, dt,
                                                           cg, sg, cp, sp)
    r0 = x0 - xi0
    r1 = vwrap(x1 - xi1)
    r2 = vwrap(x2 - xi2)
    c00, c01, c02, c11, c12, c22 = covariance_predict_block(
        (b00, b01, b02, b11, b12, b22), (a01, a02, a10, a11, a12), Q)
    return (n0 + r0 + a01 * r1 + a02 * r2, vwrap(n1 + a10 * r0 + a11 * r1 + a12 * r2),
            vwrap(n2 + r2), c00, c01, c02, c11, c12, c22, a01, a02, a10, a11, a12)


@nb.njit(**_JIT)
def ukf_sigma_block(P, lam):
    """The columns of ``L``, ``L L^T = (3 + lam) P`` (Cholesky): ``l00, l10, l20, l11, l21,
    l22``; the sigma points are ``s``, ``s + L_k``, ``s - L_k``
    (:func:`omniform.estimation.ukf.sigma_points`); ``P`` the six entries of the covariance."""
    p00, p01, p02, p11, p12, p22 = P
    c = 3.0 + lam
    l00 = math.sqrt(c * p00)
    l10 = c * p01 / l00
    l20 = c * p02 / l00
    l11 = math.sqrt(c * p11 - l10 * l10)
    l21 = (c * p12 - l20 * l10) / l11
    l22 = math.sqrt(c * p22 - l20 * l20 - l21 * l21)
    return l00, l10, l20, l11, l21, l22


@nb.njit(**_JIT)
def _circular_add(a, w, sn, cs):
    """``sn + w sin a, cs + w cos a`` (a term of a circular mean)."""
    sa, ca = vsincos(a)
    return sn + w * sa, cs + w * ca


@nb.njit(**_JIT)
def _ukf_cross_add(w, e0, e1, e2, r0, r1, acc):
    """One sigma point's terms of ``P_zz`` and ``P_xz`` added to the sums ``acc``."""
    S00, S01, S11, X00, X01, X10, X11, X20, X21 = acc
    return (S00 + w * r0 * r0, S01 + w * r0 * r1, S11 + w * r1 * r1, X00 + w * e0 * r0,
            X01 + w * e0 * r1, X10 + w * e1 * r0, X11 + w * e1 * r1, X20 + w * e2 * r0,
            X21 + w * e2 * r1)


@nb.njit(**_JIT)
def ukf_update_block(g, meas, R, gate, w):
    """:class:`omniform.estimation.ukf.UKF` update:
    sigma points of the prior, circular means of ``h = (psi, beta)`` (eq. 16), wrapped
    residuals, ``P - K S K^T``. ``w`` the :class:`UkfWeights`. Other arguments and returns as
    :func:`ekf_update_block`."""
    s0, s1, s2, p00, p01, p02, p11, p12, p22 = g
    m0, m1 = meas.m0, meas.m1
    R00, R01, R11 = R
    lam, wm0, wc0, wi = w
    l00, l10, l20, l11, l21, l22 = ukf_sigma_block((p00, p01, p02, p11, p12, p22), lam)
    # the angles (psi, beta) of the points 0, 1..3 (s + L_k) and 4..6 (s - L_k)
    u1, v1, w1 = s1 + l10, s1 + l11, s1
    u2, v2, w2 = s2 + l20, s2 + l21, s2 + l22
    g1, h1, k1 = s1 - l10, s1 - l11, s1
    g2, h2, k2 = s2 - l20, s2 - l21, s2 - l22
    sa, ca = vsincos(s1)
    sb, cb = vsincos(s2)
    sn0, cs0, sn1, cs1 = wm0 * sa, wm0 * ca, wm0 * sb, wm0 * cb
    sn0, cs0 = _circular_add(u1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(u2, wi, sn1, cs1)
    sn0, cs0 = _circular_add(v1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(v2, wi, sn1, cs1)
    sn0, cs0 = _circular_add(w1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(w2, wi, sn1, cs1)
    sn0, cs0 = _circular_add(g1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(g2, wi, sn1, cs1)
    sn0, cs0 = _circular_add(h1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(h2, wi, sn1, cs1)
    sn0, cs0 = _circular_add(k1, wi, sn0, cs0)
    sn1, cs1 = _circular_add(k2, wi, sn1, cs1)
    zp0 = vatan2(sn0, cs0)
    zp1 = vatan2(sn1, cs1)
    acc = _ukf_cross_add(wc0, s0 - s0, vwrap(s1 - s1), vwrap(s2 - s2), vwrap(s1 - zp0), vwrap(s2 - zp1),
                         (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    acc = _ukf_cross_add(wi, (s0 + l00) - s0, vwrap(u1 - s1), vwrap(u2 - s2), vwrap(u1 - zp0), vwrap(u2 - zp1), acc)
    acc = _ukf_cross_add(wi, s0 - s0, vwrap(v1 - s1), vwrap(v2 - s2), vwrap(v1 - zp0), vwrap(v2 - zp1), acc)
    acc = _ukf_cross_add(wi, s0 - s0, vwrap(w1 - s1), vwrap(w2 - s2), vwrap(w1 - zp0), vwrap(w2 - zp1), acc)
    acc = _ukf_cross_add(wi, (s0 - l00) - s0, vwrap(g1 - s1), vwrap(g2 - s2), vwrap(g1 - zp0), vwrap(g2 - zp1), acc)
    acc = _ukf_cross_add(wi, s0 - s0, vwrap(h1 - s1), vwrap(h2 - s2), vwrap(h1 - zp0), vwrap(h2 - zp1), acc)
    S00, S01, S11, X00, X01, X10, X11, X20, X21 = _ukf_cross_add(
        wi, s0 - s0, vwrap(k1 - s1), vwrap(k2 - s2), vwrap(k1 - zp0), vwrap(k2 - zp1), acc)
    nu0, nu1, S00, S01, S11, i00, i01, i11, nis, n_used, rejected = masked_innovation_block(
        (S00 + R00, S01 + R01, S11 + R11), zp0, zp1, meas, gate)
    X00 *= m0
    X10 *= m0
    X20 *= m0
    X01 *= m1
    X11 *= m1
    X21 *= m1
    K00 = X00 * i00 + X01 * i01
    K01 = X00 * i01 + X01 * i11
    K10 = X10 * i00 + X11 * i01
    K11 = X10 * i01 + X11 * i11
    K20 = X20 * i00 + X21 * i01
    K21 = X20 * i01 + X21 * i11
    n0 = s0 + K00 * nu0 + K01 * nu1
    n1 = vwrap(s1 + K10 * nu0 + K11 * nu1)
    n2 = vwrap(s2 + K20 * nu0 + K21 * nu1)
    # P - K S K^T
    t00 = K00 * S00 + K01 * S01
    t01 = K00 * S01 + K01 * S11
    t10 = K10 * S00 + K11 * S01
    t11 = K10 * S01 + K11 * S11
    t20 = K20 * S00 + K21 * S01
    t21 = K20 * S01 + K21 * S11
    q00 = p00 - (t00 * K00 + t01 * K01)
    q01 = p01 - (t00 * K10 + t01 * K11)
    q02 = p02 - (t00 * K20 + t01 * K21)
    q11 = p11 - (t10 * K10 + t11 * K11)
    q12 = p12 - (t10 * K20 + t11 * K21)
    q22 = p22 - (t20 * K20 + t21 * K21)
    return keep_prior_block(rejected, g, Gaussian(n0, n1, n2, q00, q01, q02, q11, q12, q22),
                            nis, n_used)


@nb.njit(**_JIT)
def _ukf_point(rho, psi, beta, vf, wf, vl, wl, d, dt):
    """One sigma point through the Euler model (eq. 2, :func:`omniform.blocks.polar_rates`),
    angles wrapped."""
    sg, cg = vsincos(beta + psi)
    sp, cp = vsincos(psi)
    r_dot, p_dot, b_dot = polar_rates(rho, vf, wf, vl, wl, d, cg, sg, cp, sp)
    return rho + dt * r_dot, vwrap(psi + dt * p_dot), vwrap(beta + dt * b_dot)


@nb.njit(**_JIT)
def _ukf_mean_add(w, r, a, b, acc):
    """One point's terms of the mean (arithmetic in ``rho``, circular in the angles) added to
    the sums ``acc``."""
    rm, sn1, cs1, sn2, cs2 = acc
    sa, ca = vsincos(a)
    sb, cb = vsincos(b)
    return rm + w * r, sn1 + w * sa, cs1 + w * ca, sn2 + w * sb, cs2 + w * cb


@nb.njit(**_JIT)
def _ukf_cov_add(w, r, a, b, m0, m1, m2, acc):
    """One point's terms of the predicted covariance (wrapped angle residuals) added to the
    sums ``acc``."""
    c00, c01, c02, c11, c12, c22 = acc
    e0 = r - m0
    e1 = vwrap(a - m1)
    e2 = vwrap(b - m2)
    return (c00 + w * e0 * e0, c01 + w * e0 * e1, c02 + w * e0 * e2, c11 + w * e1 * e1,
            c12 + w * e1 * e2, c22 + w * e2 * e2)


@nb.njit(**_JIT)
def ukf_predict_block(g, inp, Q, w):
    """:class:`omniform.estimation.ukf.UKF` prediction:
    the seven sigma points of the posterior ``g`` (:class:`Gaussian`) through the Euler model
    (eq. 2, Sec. III-E) with the :class:`Inputs` ``inp``, their mean (circular in the angles)
    and covariance plus the :class:`ProcessCovariance` ``Q``; ``w`` the :class:`UkfWeights`.
    Returns as :func:`ekf_predict_block`."""
    s0, s1, s2, p00, p01, p02, p11, p12, p22 = g
    vf, wf, vl, wl, d, dt = inp
    Q00, Q01, Q02, Q11, Q12, Q22 = Q
    lam, wm0, wc0, wi = w
    l00, l10, l20, l11, l21, l22 = ukf_sigma_block((p00, p01, p02, p11, p12, p22), lam)
    r0, a0, b0 = _ukf_point(s0, s1, s2, vf, wf, vl, wl, d, dt)
    r1, a1, b1 = _ukf_point(s0 + l00, s1 + l10, s2 + l20, vf, wf, vl, wl, d, dt)
    r2, a2, b2 = _ukf_point(s0, s1 + l11, s2 + l21, vf, wf, vl, wl, d, dt)
    r3, a3, b3 = _ukf_point(s0, s1, s2 + l22, vf, wf, vl, wl, d, dt)
    r4, a4, b4 = _ukf_point(s0 - l00, s1 - l10, s2 - l20, vf, wf, vl, wl, d, dt)
    r5, a5, b5 = _ukf_point(s0, s1 - l11, s2 - l21, vf, wf, vl, wl, d, dt)
    r6, a6, b6 = _ukf_point(s0, s1, s2 - l22, vf, wf, vl, wl, d, dt)
    acc = _ukf_mean_add(wm0, r0, a0, b0, (0.0, 0.0, 0.0, 0.0, 0.0))
    acc = _ukf_mean_add(wi, r1, a1, b1, acc)
    acc = _ukf_mean_add(wi, r2, a2, b2, acc)
    acc = _ukf_mean_add(wi, r3, a3, b3, acc)
    acc = _ukf_mean_add(wi, r4, a4, b4, acc)
    acc = _ukf_mean_add(wi, r5, a5, b5, acc)
    rm, sn1, cs1, sn2, cs2 = _ukf_mean_add(wi, r6, a6, b6, acc)
    m1 = vatan2(sn1, cs1)
    m2 = vatan2(sn2, cs2)
    c = _ukf_cov_add(wc0, r0, a0, b0, rm, m1, m2, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    c = _ukf_cov_add(wi, r1, a1, b1, rm, m1, m2, c)
    c = _ukf_cov_add(wi, r2, a2, b2, rm, m1, m2, c)
    c = _ukf_cov_add(wi, r3, a3, b3, rm, m1, m2, c)
    c = _ukf_cov_add(wi, r4, a4, b4, rm, m1, m2, c)
    c = _ukf_cov_add(wi, r5, a5, b5, rm, m1, m2, c)
    c00, c01, c02, c11, c12, c22 = _ukf_cov_add(wi, r6, a6, b6, rm, m1, m2, c)
    return rm, m1, m2, c00 + Q00, c01 + Q01, c02 + Q02, c11 + Q11, c12 + Q12, c22 + Q22




@nb.njit(**_JIT)
def inverse_range_block(x, p00, p01, p02):
    """The range coordinate of :class:`omniform.estimation.mp_ekf.MPEKF` changed: ``x -> 1/x``
    with ``P -> J P J^T``, ``J = diag(-1/x^2, 1, 1)`` -- from polar to inverse range
    (``to_modified_polar``) and, the same arithmetic, back (``from_modified_polar``).

    Returns ``(1/x, p00, p01, p02)``, the changed first row of ``P`` (``p11, p12, p22`` keep).
    """
    a = -1.0 / (x * x)
    return 1.0 / x, p00 * a * a, p01 * a, p02 * a


@nb.njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def eigh3(P):
    """Eigenvalues and eigenvectors (columns) of a symmetric 3x3 matrix by cyclic Jacobi
    rotations, to machine precision -- numba's ``np.linalg.eigh`` would need SciPy's LAPACK."""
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


@nb.njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def lift_eigenvalues(P, floor):
    """The repair of :func:`omniform.estimation.health.repair_covariance` on one covariance
    ``P`` (3, 3), in place: NaN entries set to ``floor``, infinite ones to ``1/floor`` (or 0
    when negative), then every eigenvalue below ``floor`` lifted to it (:func:`eigh3`); the
    result is written symmetric. Called only where :func:`covariance_ok` failed (not inlined:
    the rare path of both hosts)."""
    for r in range(3):
        for c in range(3):
            v = P[r, c]
            if math.isnan(v):
                P[r, c] = floor
            elif math.isinf(v):
                P[r, c] = 1.0 / floor if v > 0 else 0.0
    w, V = eigh3(P)
    for j in range(3):
        if w[j] < floor:
            w[j] = floor
    for r in range(3):
        for c in range(r, 3):
            acc = 0.0
            for j in range(3):
                acc += V[r, j] * w[j] * V[c, j]
            P[r, c] = acc
            P[c, r] = acc
