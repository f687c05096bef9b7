"""The compiled control law, written once for both compiled hosts (scalars in, a tuple out).

:func:`feedback_linearization_block` is :func:`omniform.control.formation_control` for one
follower: the feedback-linearizing law of eqs. (19)-(20) on the estimate, with the reference's
rates fed forward (zero for a fixed formation) and the saturation of the commands. The
trigonometric values of the estimate are passed in, as the estimator blocks of
:mod:`omniform.estimation.blocks` take theirs, so the host that computed them shares them with
the prediction. The vectorised campaign kernel (:mod:`omniform.campaigns.soa`) inlines it into
its loop over trials; the scalar host (:func:`omniform.compiled.controller_block`) calls it for
the paper's controller, the sinusoid and the observability-aware excitation, which move the
reference. ``tests/test_blocks.py`` checks it against the numpy law.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below

from ..vmath import FASTMATH, vwrap

__all__ = ["Limits", "feedback_linearization_block"]


class Limits(NamedTuple):
    """The law's range floor and the saturations of its commands (the loop parameters'
    ``rho_min``, ``v_max``, ``omega_max``; ``sat_v``, ``sat_w``: whether each is on)."""

    rho_min: float
    v_max: float
    w_max: float
    sat_v: bool
    sat_w: bool


@nb.njit(cache=True, error_model="numpy", forceinline=True, fastmath=FASTMATH)
def feedback_linearization_block(s0, s1, ref, k1, k2, d, vl, wl, lim, trig):
    """Commands ``(v_F, omega_F)`` of eqs. (19)-(20) on the estimate ``(s0, s1) = (rho, psi)``.

    Parameters
    ----------
    s0, s1 : float
        Estimated range and bearing; the range is taken at least ``lim.rho_min``.
    ref : tuple of float
        ``(rho_ref, psi_ref, rho_ref_dot, psi_ref_dot)``: the desired range and bearing and
        their rates (fed forward; zero for a fixed formation).
    k1, k2, d : float
        The gains of eq. (19) and the marker offset.
    vl, wl : float
        The leader's input.
    lim : Limits
        Range floor of the law and the command limits.
    trig : omniform.estimation.blocks.Trig
        ``cos, sin`` of ``gamma = psi + beta`` and of ``psi`` on the estimate.

    Returns
    -------
    tuple of float
        ``(v_F, omega_F)``.
    """
    rho_ref, psi_ref, rho_ref_dot, psi_ref_dot = ref
    rho_min, v_max, w_max, sat_v, sat_w = lim
    cg, sg, cp, sp = trig
    rho_c = s0 if s0 > rho_min else rho_min
    w_rho = -k1 * (rho_c - rho_ref) + rho_ref_dot + vl * cp
    w_psi = -k2 * vwrap(s1 - psi_ref) + psi_ref_dot - vl * sp / rho_c + wl
    vf = cg * w_rho - rho_c * sg * w_psi
    wf = (sg * w_rho + rho_c * cg * w_psi) * (1.0 / d)  # 1 / d: hoisted out of a loop over lanes
    vf = min(max(vf, -v_max), v_max) if sat_v else vf
    wf = min(max(wf, -w_max), w_max) if sat_w else wf
    return vf, wf
