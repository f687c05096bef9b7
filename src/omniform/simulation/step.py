"""One step of the on-board loop: estimator update on the new angles, control, prediction.

The simulation, the replay of logs and the on-robot API (:class:`omniform.robot.FormationNode`)
all run exactly these two functions. The estimator is the component of ``params.estimator``
(:mod:`omniform.estimation.base`; the paper's EKF by default), called only through its
interface. Around it the step keeps the filter healthy: an optional NIS gate, a lost-follower
timeout, a floor on ``rho_hat``, a repair of non-positive-definite covariances and a
running-NIS divergence alarm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import safety_filter
from ..estimation import UpdateResult
from .params import LoopParams

__all__ = ["LoopState", "LoopUpdate", "closed_loop_update", "closed_loop_predict"]


@dataclass(frozen=True)
class LoopState:
    """Prior of the estimator for the coming step, and the loop's health bookkeeping.

    Attributes
    ----------
    s : ndarray, shape (..., q, 3)
        ``s(k|k-1)``.
    P : ndarray, shape (..., q, 3, 3)
        ``P(k|k-1)``.
    belief : NamedTuple, optional
        The estimator's full prior (its first fields are ``s`` and ``P``); built from ``s`` and
        ``P`` by the estimator's ``init`` when omitted.
    unseen : ndarray of int, shape (..., q), optional
        Steps since each follower's last accepted measurement (zeros if omitted); counted in
        steps, not summed seconds, so that the timeout does not depend on rounding.
    nis_ring, dof_ring : ndarray, shape (..., q, W), optional
        The last ``W`` NIS values and their degrees of freedom (zeros if omitted).
    step : int
        Number of updates done so far.
    ctrl : ndarray, shape (..., q, state_dim), optional
        The controller's state (its ``initial_state`` if omitted).
    """

    s: np.ndarray
    P: np.ndarray
    unseen: np.ndarray | None = None
    nis_ring: np.ndarray | None = None
    dof_ring: np.ndarray | None = None
    step: int = 0
    ctrl: np.ndarray | None = None
    belief: tuple | None = None


@dataclass(frozen=True)
class LoopUpdate(UpdateResult):
    """:class:`~omniform.estimation.UpdateResult` of the loop, with its health flags.

    Attributes
    ----------
    lost : ndarray of bool, shape (..., q)
        No measurement accepted for longer than ``lost_timeout``.
    diverging : ndarray of bool, shape (..., q)
        The running NIS over the last ``nis_window`` steps exceeds its chi-square quantile.
    repaired : ndarray of bool, shape (..., q)
        The posterior covariance had to be lifted to positive definiteness.
    unseen, nis_ring, dof_ring, step, ctrl :
        Bookkeeping carried into the next :class:`LoopState`.
    safety_active : ndarray of bool, shape (..., q)
        The safety filter changed the follower's command.
    belief : NamedTuple
        The estimator's full posterior.
    """

    lost: np.ndarray = None
    diverging: np.ndarray = None
    repaired: np.ndarray = None
    unseen: np.ndarray = None
    nis_ring: np.ndarray = None
    dof_ring: np.ndarray = None
    step: int = 0
    ctrl: np.ndarray = None
    safety_active: np.ndarray = None
    belief: tuple | None = None


def closed_loop_update(prior: LoopState, y, u_l, params: LoopParams):
    """Estimator update with the measured ``y`` and the control computed on the posterior.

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
    update : LoopUpdate
        Posterior ``s(k|k), P(k|k)``, innovations, NIS and health flags.
    u_f : ndarray, shape (..., q, 2)
        Follower commands ``(v_F, omega_F)`` of ``params.controller`` on the posterior (eqs.
        (19)-(20) by default), through the safety filter when ``params.safety`` is set (zero
        for a lost follower when ``on_lost`` is ``"stop"``). The controller's state advances by
        ``params.dt``, the nominal period.
    """
    batch = prior.s.shape[:-1]
    W = params.nis_window
    unseen = np.zeros(batch, dtype=np.int64) if prior.unseen is None else prior.unseen
    nis_ring = np.zeros(batch + (W,)) if prior.nis_ring is None else prior.nis_ring
    dof_ring = np.zeros(batch + (W,), dtype=np.int64) if prior.dof_ring is None else prior.dof_ring
    was_lost = unseen * params.dt > params.lost_timeout

    est = params.estimator
    belief = est.init(prior.s, prior.P) if prior.belief is None else prior.belief
    belief, upd = est.update(belief, y, params.R, gate=params.gate, force=was_lost)
    belief = est.floor_range(belief, params.rho_floor)
    belief, repaired = est.repair(belief, params.eigenvalue_floor)
    s, P = belief.s, belief.P

    accepted = upd.used.any(axis=-1)
    unseen = np.where(accepted, 0, unseen + 1)
    lost = unseen * params.dt > params.lost_timeout
    slot = prior.step % W
    nis_ring = nis_ring.copy()
    dof_ring = dof_ring.copy()
    nis_ring[..., slot] = np.where(accepted, upd.nis, 0.0)
    dof_ring[..., slot] = upd.used.sum(axis=-1)
    diverging = nis_ring.sum(axis=-1) > params.nis_alarm[dof_ring.sum(axis=-1)]

    ctl = params.controller
    u_l = np.asarray(u_l, dtype=float)
    ctrl = ctl.initial_state(s, u_l) if prior.ctrl is None else prior.ctrl
    u_f, ctrl = ctl.control(ctrl, s, P, u_l, params.dt)
    safety_active = np.zeros(batch, dtype=bool)
    if params.safety is not None:
        u_f, safety_active = safety_filter(s, u_f, u_l, params.d, params.safety)
    if params.on_lost == "stop":
        u_f = np.where(lost[..., None], 0.0, u_f)
    out = LoopUpdate(
        s=s, P=P, innovation=upd.innovation, S=upd.S, nis=upd.nis, used=upd.used,
        rejected=upd.rejected, lost=lost, diverging=diverging, repaired=repaired,
        unseen=unseen, nis_ring=nis_ring, dof_ring=dof_ring, step=prior.step + 1,
        ctrl=ctrl, safety_active=safety_active,
        belief=belief,
    )
    return out, u_f


def closed_loop_predict(update: UpdateResult, u_f, u_l, params: LoopParams, dt=None) -> LoopState:
    """Estimator prediction to the next sample with the inputs that were applied.

    Parameters
    ----------
    update : UpdateResult
        A :class:`LoopUpdate` (its ``belief`` is predicted) or any result with the posterior
        moments ``s`` and ``P``.
    u_f, u_l : ndarray
        The inputs held since the update.
    params : LoopParams
    dt : float, optional
        Time elapsed until the next measurement, s (default: ``params.dt``). With a measured
        timestamp the prediction runs over the actual interval and the per-step process noise
        is scaled by ``dt / T_c`` (that of a random walk).
    """
    u_l = np.asarray(u_l, dtype=float)[..., None, :]
    Qd = params.Qd if dt is None else params.Qd * (float(dt) / params.dt)
    dt = params.dt if dt is None else float(dt)
    est = params.estimator
    belief = getattr(update, "belief", None)
    if belief is None:
        belief = est.init(update.s, update.P)
    belief = est.predict(belief, u_f, u_l, params.d, dt, Qd)
    return LoopState(
        s=belief.s, P=belief.P, belief=belief,
        unseen=getattr(update, "unseen", None),
        nis_ring=getattr(update, "nis_ring", None),
        dof_ring=getattr(update, "dof_ring", None),
        step=getattr(update, "step", 0),
        ctrl=getattr(update, "ctrl", None),
    )
