"""The compiled model blocks: eq. (2), its Jacobian and ``det J_bar`` (eq. 13), each written once.

Every compiled host -- the lane stages of :mod:`omniform.campaigns.soa`, the scalar blocks of
:mod:`omniform.compiled` -- calls these functions of scalars. The trigonometric values are
passed in (``cos, sin`` of ``gamma = beta + psi`` and of ``psi``): the scalar host takes them from
the library, the lane host from its polynomial versions (:mod:`omniform.vmath`), and
a caller that needs them twice computes them once. Each block is inlined by LLVM into its
caller (``forceinline``), so it costs nothing beside writing the expression in place. The
blocks divide by ``rho`` once, as ``1 / rho``, and multiply: inlined side by side (the
prediction's rates and Jacobian), the compiler computes the one reciprocal once, where it
must keep every division as written.

The readable references are the batched numpy functions of
:mod:`omniform.models.leader_follower`; the symbolic source is :mod:`omniform.models.symbolic`,
against which ``tests/test_blocks.py`` checks every block here at random states and inputs.
"""

from __future__ import annotations

import numba as nb
from . import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
from .vmath import FASTMATH

__all__ = ["polar_rates", "polar_jacobian", "euler_transition", "det_jbar"]

_JIT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=FASTMATH)


@nb.njit(**_JIT)
def polar_rates(rho, vf, wf, vl, wl, d, cg, sg, cp, sp):
    """``(rho', psi', beta')`` of eq. (2) for one follower.

    Parameters
    ----------
    rho : float
        Range of the follower's marker from the leader.
    vf, wf, vl, wl : float
        The follower's and the leader's linear and angular speeds.
    d : float
        Offset of the follower's marker ahead of its wheel axis.
    cg, sg, cp, sp : float
        ``cos, sin`` of ``gamma = beta + psi`` and of ``psi``.
    """
    ir = 1.0 / rho
    return (vf * cg + d * wf * sg - vl * cp,
            (-vf * sg + d * wf * cg + vl * sp) * ir - wl,
            wl - wf)


@nb.njit(**_JIT)
def polar_jacobian(rho, vf, wf, vl, d, cg, sg, cp, sp):
    """The entries of ``d s' / d s`` of eq. (2) that are not zero (``beta'`` depends on no
    state): ``(d rho'/d psi, d rho'/d beta, d psi'/d rho, d psi'/d psi, d psi'/d beta)``
    (``d rho'/d rho = 0``). Arguments as :func:`polar_rates`."""
    a = -vf * sg + d * wf * cg
    b = -vf * cg - d * wf * sg
    num = a + vl * sp
    ir = 1.0 / rho
    return num, a, -num * (ir * ir), (b + vl * cp) * ir, b * ir


@nb.njit(**_JIT)
def euler_transition(rho, psi, beta, vf, wf, vl, wl, d, dt, cg, sg, cp, sp):
    """The Euler step ``s + T_c s'`` of Sec. III-E and the entries of its Jacobian
    ``A = I + T_c d s'/d s``: ``(rho', psi', beta', a01, a02, a10, a11, a12)`` (rows ``(1, a01,
    a02)``, ``(a10, a11, a12)``, ``(0, 0, 1)``), angles not wrapped. Trigonometric values of the
    state ``(rho, psi, beta)`` as in :func:`polar_rates`."""
    r_dot, p_dot, b_dot = polar_rates(rho, vf, wf, vl, wl, d, cg, sg, cp, sp)
    j01, j02, j10, j11, j12 = polar_jacobian(rho, vf, wf, vl, d, cg, sg, cp, sp)
    return (rho + dt * r_dot, psi + dt * p_dot, beta + dt * b_dot,
            dt * j01, dt * j02, dt * j10, 1.0 + dt * j11, dt * j12)


@nb.njit(**_JIT)
def det_jbar(rho, vf, wf, vl, d, cg, sg, sp):
    """``det J_bar`` of eq. (13), ``(psi' + omega_L) / rho``: ``(-v_F sin gamma + d omega_F cos
    gamma + v_L sin psi) / rho**2``, zero exactly where the leader's view of the follower is
    unobservable. Arguments as :func:`polar_rates` (``psi'`` with ``omega_L = 0``; it does not
    read ``cos psi``)."""
    return polar_rates(rho, vf, wf, vl, 0.0, d, cg, sg, 0.0, sp)[1] * (1.0 / rho)
