"""Arrays a run needs, derived once from a validated :class:`~omniform.scenarios.Scenario`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import ControlGains, Controller, FormationParams, SafetyParams, make_controller
from ..estimation import process_noise_per_step
from ..estimation.base import Estimator
from ..estimation.health import nis_alarm_table, nis_gate_thresholds
from ..scenarios import Scenario
from ..scenarios.config import NIS_ALARM_PROBABILITY

__all__ = ["LoopParams", "leader_inputs", "leader_segments", "tracts", "tract_index"]


@dataclass(frozen=True)
class LoopParams:
    """Parameters of the estimator-controller loop for ``q`` followers.

    Attributes
    ----------
    dt : float
        Sampling time ``T_c``, s.
    d : ndarray, shape (q,)
        Marker offsets, m.
    Qd : ndarray, shape (q, 3, 3)
        Per-step process noise covariance used by the EKF.
    R : ndarray, shape (q, 2, 2)
        Measurement noise covariance of ``(psi, beta)``, rad^2.
    s_r_des : ndarray, shape (q, 2)
        Desired ``(rho, psi)`` per follower.
    gains : ControlGains or None
        The paper controller's gains (``None`` when some ``d`` is zero).
    gate : ndarray, shape (3,), or None
        NIS gate thresholds by number of present components (see
        :func:`~omniform.estimation.health.nis_gate_thresholds`); ``None``: no gate.
    lost_timeout : float
        Seconds without an accepted measurement after which a follower is lost.
    on_lost : {"coast", "stop"}
        Control of a lost follower: on the prediction, or zero.
    rho_floor : float
        Smallest ``rho_hat`` kept, m.
    eigenvalue_floor : float
        Smallest covariance eigenvalue kept.
    nis_window : int
        Steps of the running NIS.
    nis_alarm : ndarray, shape (2 nis_window + 1,)
        Alarm thresholds by summed degrees of freedom.
    controller : Controller, optional
        The formation controller (default: the paper's, from ``gains`` and ``s_r_des``).
    safety : SafetyParams or None
        The inter-robot safety filter applied to the controller's commands (``None``: off).
    estimator : Estimator
        The estimator component (:mod:`omniform.estimation.base`); the paper's EKF by default.
    """

    def __post_init__(self):
        if self.nis_alarm is None:
            object.__setattr__(self, "nis_alarm", nis_alarm_table(NIS_ALARM_PROBABILITY, 2 * self.nis_window))
        if self.controller is None:
            g = self.gains
            base = FormationParams(k=np.asarray(g.k, float), d=np.asarray(self.d, float),
                                   s_r_des=np.asarray(self.s_r_des, float), v_max=g.v_max,
                                   omega_max=g.omega_max, rho_min=g.rho_min)
            object.__setattr__(self, "controller", make_controller("paper", base))
        if self.estimator is None:
            from ..estimation.ekf import EKF

            object.__setattr__(self, "estimator", EKF())

    dt: float
    d: np.ndarray
    Qd: np.ndarray
    R: np.ndarray
    s_r_des: np.ndarray
    gains: ControlGains
    gate: np.ndarray | None = None
    lost_timeout: float = 2.0
    on_lost: str = "coast"
    rho_floor: float = 1.0e-3
    eigenvalue_floor: float = 1.0e-12
    nis_window: int = 50
    nis_alarm: np.ndarray | None = None
    controller: Controller | None = None
    safety: SafetyParams | None = None
    estimator: Estimator | None = None

    @property
    def q(self) -> int:
        return self.d.shape[0]

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "LoopParams":
        from ..estimation.registry import make_estimator  # the shipped estimators, on first use

        d = sc.per_follower([[x] for x in sc.followers.d])[:, 0]
        Q = np.stack([np.diag(r) for r in sc.per_follower(sc.estimator.Q_diag)])
        R = np.stack([np.diag(r) for r in sc.per_follower(sc.estimator.R_diag)])
        c = sc.controller
        k = sc.per_follower(c.k)
        gains = ControlGains(k=k, d=d, v_max=c.v_max, omega_max=c.omega_max) if np.all(d > 0) else None
        s_r_des = sc.per_follower(sc.followers.s_des)
        base = FormationParams(k=k, d=d, s_r_des=s_r_des, v_max=c.v_max, omega_max=c.omega_max)
        safety = None
        if c.safety_distance is not None:
            safety = SafetyParams(distance=c.safety_distance, rate=c.safety_rate, margin=c.safety_margin)
        return cls(
            dt=sc.dt,
            d=d,
            Qd=process_noise_per_step(Q, sc.dt, sc.estimator.process_noise_convention),
            R=R,
            s_r_des=s_r_des,
            gains=gains,
            controller=make_controller(c.kind, base, c.options()),
            safety=safety,
            gate=nis_gate_thresholds(sc.estimator.nis_gate),
            lost_timeout=sc.estimator.lost_timeout,
            on_lost=sc.estimator.on_lost,
            rho_floor=sc.estimator.rho_floor,
            eigenvalue_floor=sc.estimator.eigenvalue_floor,
            nis_window=sc.estimator.nis_window,
            nis_alarm=nis_alarm_table(sc.estimator.nis_alarm_probability, 2 * sc.estimator.nis_window),
            estimator=make_estimator(sc.estimator),
        )


def tracts(segments, duration: float) -> list[dict]:
    """The leader's tracts ``{t0, t1, kind, v, omega}`` from its segments (each a mapping with
    ``until``, ``v``, ``omega``); ``kind`` is ``"straight"`` when ``omega == 0`` and ``"arc"``
    otherwise. The last tract is cut at ``duration``."""
    out, t0 = [], 0.0
    for seg in segments:
        if t0 >= duration:
            break
        t1 = min(float(seg["until"]), duration)
        kind = "straight" if seg["omega"] == 0 else "arc"
        out.append(dict(t0=t0, t1=t1, kind=kind, v=float(seg["v"]), omega=float(seg["omega"])))
        t0 = t1
    return out


def tract_index(t, ends, dt: float) -> np.ndarray:
    """Index of the tract holding each time of ``t``.

    Tract ``i`` holds on ``(ends[i-1], ends[i]]``, the first also at ``t = 0``; times past the
    last end belong to the last tract. A tolerance of a millionth of a step makes a sample
    ``k dt`` that lands on a boundary count as inside the earlier tract, whatever its rounding.
    """
    ends = np.asarray(ends, dtype=float)
    idx = np.searchsorted(ends, np.asarray(t, dtype=float) - 1e-6 * dt, side="left")
    return np.minimum(idx, len(ends) - 1)


def leader_segments(sc: Scenario) -> list[dict]:
    """The scenario's tracts, see :func:`tracts`."""
    return tracts([seg.model_dump() for seg in sc.leader.segments], sc.duration)


def leader_inputs(sc: Scenario, t: np.ndarray) -> np.ndarray:
    """Leader input ``(v_L, omega_L)`` at times ``t``, tract by tract (:func:`tract_index`);
    after the last tract the last input is held.

    Returns
    -------
    ndarray, shape (K, 2)
    """
    ends = [seg.until for seg in sc.leader.segments]
    table = np.array([[seg.v, seg.omega] for seg in sc.leader.segments])
    return table[tract_index(t, ends, sc.dt)]
