"""One step of the on-board loop: EKF update on the new angles, control, EKF prediction.

The simulation and the on-robot API (:class:`omniform.robot.FormationNode`) both run exactly
these two functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import formation_control
from ..estimation import UpdateResult, ekf_predict, ekf_update
from .params import LoopParams

__all__ = ["LoopState", "closed_loop_update", "closed_loop_predict"]


@dataclass(frozen=True)
class LoopState:
    """Prior of the EKF for the coming step.

    Attributes
    ----------
    s : ndarray, shape (..., q, 3)
        ``s(k|k-1)``.
    P : ndarray, shape (..., q, 3, 3)
        ``P(k|k-1)``.
    """

    s: np.ndarray
    P: np.ndarray


def closed_loop_update(prior: LoopState, y, u_l, params: LoopParams):
    """EKF update with the measured ``y`` and the control computed on the posterior.

    Parameters
    ----------
    prior : LoopState
    y : ndarray, shape (..., q, 2)
        Measured ``(psi, beta)``; NaN where missing.
    u_l : ndarray, shape (..., 2)
        Leader input ``(v_L, omega_L)`` for the coming step.
    params : LoopParams

    Returns
    -------
    update : UpdateResult
        Posterior ``s(k|k), P(k|k)``, innovations and NIS.
    u_f : ndarray, shape (..., q, 2)
        Follower commands ``(v_F, omega_F)`` of eqs. (19)-(20) on the posterior.
    """
    upd: UpdateResult = ekf_update(prior.s, prior.P, y, params.R)
    u_f = formation_control(upd.s, params.s_r_des, u_l, params.gains)
    return upd, u_f


def closed_loop_predict(update: UpdateResult, u_f, u_l, params: LoopParams) -> LoopState:
    """EKF prediction to the next sample with the inputs that were applied."""
    u_l = np.asarray(u_l, dtype=float)[..., None, :]
    s, P = ekf_predict(update.s, update.P, u_f, u_l, params.d, params.dt, params.Qd)
    return LoopState(s=s, P=P)
