"""Iterated extended Kalman filter: Gauss-Newton relinearisation of each step.

The output of eq. (16) is linear, ``y = C s``, so iterating the *measurement* update alone
(Bell & Cathey) would reproduce the EKF exactly. What the EKF linearises is the transition of
Sec. III-E, about the previous posterior ``s(k-1|k-1)``. The iterated filter here solves, for each
step, the maximum a posteriori problem of ``(s(k-1), s(k))`` given ``s(k-1|k-1), P(k-1|k-1)``,
``s(k) = Gamma(s(k-1), u) + w`` with ``w ~ N(0, Qd)`` and ``y(k)``, by Gauss-Newton: iterate
``i`` linearises ``Gamma`` about the smoothed ``s_i(k-1|k)``, runs the Kalman prediction and
update on that linearisation, and smooths back (the one-step iterated extended Kalman
smoother). The first iterate is the EKF. The filter therefore keeps the previous posterior and
the inputs of the last prediction in its belief.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np

from ..geometry import wrap_angle
from ..models.leader_follower import discrete_transition, discrete_transition_jacobian
from .base import ALL, Estimator, register
from .ekf import _symmetrize, _wrap_state, ekf_predict, ekf_update

__all__ = ["IEKF", "IEKFParams", "IEKFBelief"]


class IEKFParams(NamedTuple):
    """Parameters of :class:`IEKF`.

    Attributes
    ----------
    iterations : int
        Most Gauss-Newton iterations per step (1: the EKF).
    tolerance : float
        Stop when the largest change of the smoothed ``s(k-1|k)`` is below this (m, rad).
    """

    iterations: int = 5
    tolerance: float = 1.0e-9


class IEKFBelief(NamedTuple):
    """Belief of :class:`IEKF`.

    Attributes
    ----------
    s, P : ndarray
        Current moments (a prediction after ``predict``, a posterior after ``update``).
    s_prev, P_prev : ndarray or None
        The posterior the last prediction started from (``None`` before the first one).
    inputs : tuple or None
        ``(u_f, u_l, d, dt, Qd)`` of the last prediction.
    """

    s: np.ndarray
    P: np.ndarray
    s_prev: np.ndarray | None = None
    P_prev: np.ndarray | None = None
    inputs: tuple | None = None


def _residual(a, b):
    r = np.asarray(a, dtype=float) - b
    r[..., 1:] = wrap_angle(r[..., 1:])
    return r


@register
class IEKF(Estimator):
    """Iterated EKF; see the module docstring."""

    kind = "iekf"
    Params = IEKFParams
    capabilities = ALL

    @classmethod
    def from_config(cls, cfg):
        return cls(IEKFParams(iterations=cfg.iekf.iterations, tolerance=cfg.iekf.tolerance))

    def init(self, s, P, rngs=None):
        return IEKFBelief(np.array(s, dtype=float), np.array(P, dtype=float))

    def predict(self, belief, u_f, u_l, d, dt, Qd):
        s, P = ekf_predict(belief.s, belief.P, u_f, u_l, d, dt, Qd)
        return IEKFBelief(s, P, belief.s, belief.P, (u_f, u_l, d, dt, Qd))

    def update(self, belief, y, R, gate=None, force=None):
        upd = ekf_update(belief.s, belief.P, y, R, gate=gate, force=force)
        if belief.inputs is None or self.params.iterations <= 1:
            return IEKFBelief(upd.s, upd.P), upd
        u_f, u_l, d, dt, Qd = belief.inputs
        x0, P0 = belief.s_prev, belief.P_prev
        ok = ~upd.rejected[..., None]
        # iterate 1 is the EKF: the transition linearised about x0, prediction belief.s, P
        xi, F = x0, discrete_transition_jacobian(x0, u_f, u_l, d, dt)
        s_pred, P_pred, post = belief.s, belief.P, upd
        for _ in range(self.params.iterations - 1):
            # smooth back: s(k-1|k) = x0 + G (s(k|k) - s_pred), G = P0 F^T P_pred^-1
            G = P0 @ np.swapaxes(F, -1, -2) @ np.linalg.inv(P_pred)
            x_new = _wrap_state(x0 + (G @ _residual(post.s, s_pred)[..., None])[..., 0])
            if np.abs(_residual(x_new, xi)).max(initial=0.0) < self.params.tolerance:
                break
            # relinearise about the smoothed estimate: Gamma(xi) + F (x0 - xi)
            xi, F = x_new, discrete_transition_jacobian(x_new, u_f, u_l, d, dt)
            s_pred = _wrap_state(discrete_transition(xi, u_f, u_l, d, dt)
                                 + (F @ _residual(x0, xi)[..., None])[..., 0])
            P_pred = _symmetrize(F @ P0 @ np.swapaxes(F, -1, -2) + Qd)
            post = ekf_update(s_pred, P_pred, y, R)
        s = np.where(ok, post.s, upd.s)
        P = np.where(ok[..., None], post.P, upd.P)
        return IEKFBelief(s, P), replace(upd, s=s, P=P)
