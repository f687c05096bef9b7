"""Iterated extended Kalman filter: Gauss-Newton relinearisation of each step.

The output of eq. (16) is linear, ``y = C s``, so iterating the *measurement* update alone
(Bell & Cathey) would reproduce the EKF exactly. What the EKF linearises is the transition of
Sec. III-E, about the previous posterior ``s(k-1|k-1)``. The iterated filter here solves, for each
step, the maximum a posteriori problem of ``(s(k-1), s(k))`` given ``s(k-1|k-1), P(k-1|k-1)``,
``s(k) = Gamma(s(k-1), u) + w`` with ``w ~ N(0, Qd)`` and ``y(k)``, by Gauss-Newton: iterate
``i`` linearises ``Gamma`` about the smoothed ``s_i(k-1|k)``, runs the Kalman prediction and
update on that linearisation, and smooths back (the one-step iterated extended Kalman
smoother). The first iterate is the EKF. Each block (trial, follower) iterates until its own
smoothed estimate moves by less than ``tolerance``, so a block's result does not depend on the
others of the batch. The filter therefore keeps the previous posterior and the inputs of the
last prediction in its belief.

The compiled update (:func:`omniform.compiled.iekf_update`, on the shared blocks of
:mod:`omniform.estimation.blocks`) is made of the EKF's blocks and carries the same belief packed into its kernel state
(:data:`omniform.compiled.IEKF_STATE_SIZE`).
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
    compiled = ALL
    kernel_id = 3

    def kernel_params(self):
        return np.array([float(self.params.iterations), self.params.tolerance])

    def kernel_state(self, belief):
        s, P = np.asarray(belief.s, dtype=float), np.asarray(belief.P, dtype=float)
        batch = s.shape[:-1]
        x = np.zeros(batch + (13,))
        Px = np.zeros(batch + (3, 9))
        x[..., :3], Px[..., :3] = s, P
        if belief.inputs is not None:
            u_f, u_l, d, dt, Qd = belief.inputs
            x[..., 3:6], Px[..., 3:6] = belief.s_prev, belief.P_prev
            x[..., 6:8] = np.broadcast_to(u_f, batch + (2,))
            x[..., 8:10] = np.broadcast_to(u_l, batch + (2,))
            x[..., 10] = np.broadcast_to(d, batch)
            x[..., 11] = dt
            x[..., 12] = 1.0
            Px[..., 6:9] = np.broadcast_to(Qd, batch + (3, 3))
        return x, Px

    def from_kernel_state(self, x, Px):
        x, Px = np.asarray(x, dtype=float), np.asarray(Px, dtype=float)
        if not (x[..., 12] > 0.5).all():
            return IEKFBelief(x[..., :3].copy(), Px[..., :3].copy())
        # the loop predicts every block over the same interval
        inputs = (x[..., 6:8].copy(), x[..., 8:10].copy(), x[..., 10].copy(), float(x.reshape(-1, 13)[0, 11]),
                  Px[..., 6:9].copy())
        return IEKFBelief(x[..., :3].copy(), Px[..., :3].copy(), x[..., 3:6].copy(), Px[..., 3:6].copy(), inputs)

    @classmethod
    def from_config(cls, cfg):
        return cls(IEKFParams(iterations=cfg.iekf.iterations, tolerance=cfg.iekf.tolerance))

    def init(self, s, P, rngs=None):
        return IEKFBelief(np.array(s, dtype=float), np.array(P, dtype=float))

    def predict(self, belief, u_f, u_l, d, dt, Qd):
        s, P = ekf_predict(belief.s, belief.P, u_f, u_l, d, dt, Qd)
        return IEKFBelief(s, P, belief.s, belief.P, (u_f, u_l, d, dt, Qd))

    def update(self, belief, y, R, gate=None, force=None, C=None):
        upd = ekf_update(belief.s, belief.P, y, R, gate=gate, force=force, C=C)
        if belief.inputs is None or self.params.iterations <= 1:
            return IEKFBelief(upd.s, upd.P), upd
        u_f, u_l, d, dt, Qd = belief.inputs
        x0, P0 = belief.s_prev, belief.P_prev
        ok = ~upd.rejected[..., None]
        # iterate 1 is the EKF: the transition linearised about x0, prediction belief.s, P
        xi, F = x0, discrete_transition_jacobian(x0, u_f, u_l, d, dt)
        s_pred, P_pred, post = belief.s, belief.P, upd
        # blocks still iterating: the refused ones keep the prior and need none
        active = ~upd.rejected
        for _ in range(self.params.iterations - 1):
            if not active.any():
                break
            # smooth back: s(k-1|k) = x0 + G (s(k|k) - s_pred), G = P0 F^T P_pred^-1
            G = P0 @ np.swapaxes(F, -1, -2) @ np.linalg.inv(P_pred)
            x_new = _wrap_state(x0 + (G @ _residual(post.s, s_pred)[..., None])[..., 0])
            active = active & (np.abs(_residual(x_new, xi)).max(axis=-1) >= self.params.tolerance)
            if not active.any():
                break
            # relinearise about the smoothed estimate: Gamma(xi) + F (x0 - xi)
            a1, a2 = active[..., None], active[..., None, None]
            xi = np.where(a1, x_new, xi)
            F = np.where(a2, discrete_transition_jacobian(xi, u_f, u_l, d, dt), F)
            s_pred = np.where(a1, _wrap_state(discrete_transition(xi, u_f, u_l, d, dt)
                                              + (F @ _residual(x0, xi)[..., None])[..., 0]), s_pred)
            P_pred = np.where(a2, _symmetrize(F @ P0 @ np.swapaxes(F, -1, -2) + Qd), P_pred)
            new = ekf_update(s_pred, P_pred, y, R, C=C)
            post = replace(post, s=np.where(a1, new.s, post.s), P=np.where(a2, new.P, post.P))
        s = np.where(ok, post.s, upd.s)
        P = np.where(ok[..., None], post.P, upd.P)
        return IEKFBelief(s, P), replace(upd, s=s, P=P)
