"""A recorded run of one leader and its followers: what a log holds, whatever its format.

A :class:`Recording` is what the MCAP and CSV readers return and what the writers take. The
replay (:mod:`omniform.io.replay`) needs only its *inputs* — sample times, the measured
``y = (psi, beta)`` per follower, the leader's input and the commands the followers applied —
plus the scenario for the estimator's parameters. Everything else (true poses, the estimate
computed online, ``det J_bar``) is optional and used for display and comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..sensing import true_view_angles

__all__ = ["Recording", "LogError", "recording_from_result"]


class LogError(ValueError):
    """A log is missing, truncated or malformed; the message says where."""


@dataclass(frozen=True)
class Recording:
    """One recorded run, ``K`` samples and ``q`` followers.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Sample times, s, strictly increasing.
    y : ndarray, shape (K, q, 2)
        Measured ``(psi, beta)`` per follower, rad; NaN where missing.
    u_leader : ndarray, shape (K, 2)
        Leader input ``(v_L, omega_L)`` held from ``t[k]`` to ``t[k+1]``, m/s and rad/s.
    u_follower : ndarray, shape (K, q, 2)
        Commands ``(v_F, omega_F)`` the followers applied from ``t[k]`` to ``t[k+1]``.
    scenario : dict or None
        The resolved scenario (plain data), if the log carries it.
    view_angles : ndarray, shape (K, q, 3), optional
        Measured ``(xi, psi, eta)`` from which ``y`` was composed.
    true_view_angles : ndarray, shape (K, q, 3), optional
        Noise-free ``(xi, psi, eta)`` from the true poses (simulated runs only).
    leader_pose : ndarray, shape (K, 3), optional
    follower_pose : ndarray, shape (K, q, 3), optional
        True world poses ``(x, y, theta)``.
    s_true : ndarray, shape (K, q, 3), optional
    s_est : ndarray, shape (K, q, 3), optional
        The estimate ``s(k|k)`` computed online.
    P : ndarray, shape (K, q, 3, 3), optional
        Its covariance.
    det_j : ndarray, shape (K, q), optional
        ``det J_bar`` on the true state, 1/(m s).
    det_j_est : ndarray, shape (K, q), optional
        ``det J_bar`` on the online estimate.
    meta : dict
        Free-form identity of the run (seed, trial, source), JSON-serialisable.
    """

    t: np.ndarray
    y: np.ndarray
    u_leader: np.ndarray
    u_follower: np.ndarray
    scenario: dict | None = None
    view_angles: np.ndarray | None = None
    true_view_angles: np.ndarray | None = None
    leader_pose: np.ndarray | None = None
    follower_pose: np.ndarray | None = None
    s_true: np.ndarray | None = None
    s_est: np.ndarray | None = None
    P: np.ndarray | None = None
    det_j: np.ndarray | None = None
    det_j_est: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        K = np.shape(self.t)[0] if np.ndim(self.t) == 1 else -1
        if K < 1:
            raise LogError("a recording needs a one-dimensional, non-empty time axis t")
        q = np.shape(self.y)[1] if np.ndim(self.y) == 3 else -1
        expected = {
            "y": (K, q, 2),
            "u_leader": (K, 2),
            "u_follower": (K, q, 2),
            "view_angles": (K, q, 3),
            "true_view_angles": (K, q, 3),
            "leader_pose": (K, 3),
            "follower_pose": (K, q, 3),
            "s_true": (K, q, 3),
            "s_est": (K, q, 3),
            "P": (K, q, 3, 3),
            "det_j": (K, q),
            "det_j_est": (K, q),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                raise LogError(f"{name} has shape {np.shape(value)}, expected {shape} (K={K}, q={q})")
        if K > 1 and not np.all(np.diff(self.t) > 0):
            k = int(np.argmin(np.diff(self.t) > 0))
            raise LogError(f"sample times must increase strictly; t[{k + 1}] = {self.t[k + 1]} follows t[{k}] = {self.t[k]}")
        for name in ("u_leader", "u_follower"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise LogError(f"{name} holds NaN or infinite values; the replay needs every applied command")
        bad = np.isinf(np.asarray(self.y, dtype=float)).any(axis=-1)
        if bad.any():
            # an infinite angle is no measurement: treated as missing (NaN), and counted
            y = np.array(self.y, dtype=float)
            y[bad] = np.nan
            object.__setattr__(self, "y", y)
            object.__setattr__(self, "meta", {**self.meta, "nonfinite_measurements": int(bad.sum())})

    @property
    def K(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def q(self) -> int:
        """Number of followers."""
        return int(self.y.shape[1])


def recording_from_result(result, trial: int = 0) -> Recording:
    """The recording of one trial of a :class:`~omniform.simulation.SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
    trial : int
        Trial number as run (an entry of ``result.trial_indices``).
    """
    pos = np.flatnonzero(np.asarray(result.trial_indices) == trial)
    if pos.size == 0:
        raise LogError(
            f"trial {trial} is not in this run (trials {', '.join(map(str, result.trial_indices))})"
        )
    i = int(pos[0])
    leader = result.leader_pose[i]
    followers = result.follower_pose[i]
    measured = getattr(result, "view_angles", None)
    return Recording(
        t=np.asarray(result.t, float),
        y=result.y[i],
        u_leader=np.asarray(result.u_leader, float),
        u_follower=result.u_follower[i],
        scenario=result.scenario,
        view_angles=None if measured is None else np.asarray(measured)[i],
        true_view_angles=true_view_angles(leader, followers, result.d),
        leader_pose=leader,
        follower_pose=followers,
        s_true=result.s_true[i],
        s_est=result.s_est[i],
        P=result.P[i],
        det_j=result.det_j[i],
        det_j_est=result.det_j_est[i],
        meta={"seed": int(result.seed), "trial": int(trial), "source": "omniform simulate"},
    )
