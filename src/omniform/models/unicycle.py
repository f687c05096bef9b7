"""Unicycle kinematics (paper eq. 1), integrated exactly over a step."""

from __future__ import annotations

import numpy as np

from ..geometry import wrap_angle

__all__ = ["unicycle_rates", "unicycle_step"]


def unicycle_rates(pose, v, omega):
    """Time derivative of a unicycle pose, eq. (1): ``x' = v cos th, y' = v sin th, th' = omega``.

    Parameters
    ----------
    pose : ndarray, shape (..., 3)
    v, omega : ndarray, shape (...)
        Linear (m/s) and angular (rad/s) velocity.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    pose = np.asarray(pose, dtype=float)
    th = pose[..., 2]
    v = np.asarray(v, dtype=float)
    omega = np.broadcast_to(np.asarray(omega, dtype=float), th.shape)
    return np.stack([v * np.cos(th), v * np.sin(th), omega], axis=-1)


def unicycle_step(pose, v, omega, dt):
    """Advance unicycle poses by ``dt`` under constant ``(v, omega)``, exactly.

    With constant inputs the robot moves on a circular arc; the chord is written as
    ``v dt sinc(omega dt / 2)`` along the mean heading ``th + omega dt / 2``, which is exact for
    every ``omega`` and reduces smoothly to the straight line when ``omega -> 0``.

    Parameters
    ----------
    pose : ndarray, shape (..., 3)
        Poses ``(x, y, theta)``.
    v, omega : ndarray, shape (...)
        Inputs held over the step.
    dt : float
        Step length in seconds.

    Returns
    -------
    ndarray, shape (..., 3)
        New poses, heading wrapped to ``(-pi, pi]``.
    """
    pose = np.asarray(pose, dtype=float)
    dth = np.asarray(omega, dtype=float) * dt
    # np.sinc(x) = sin(pi x)/(pi x): the chord factor sin(a)/a with a = dth/2.
    chord = np.asarray(v, dtype=float) * dt * np.sinc(dth / (2.0 * np.pi))
    mid = pose[..., 2] + 0.5 * dth
    return np.stack(
        [
            pose[..., 0] + chord * np.cos(mid),
            pose[..., 1] + chord * np.sin(mid),
            wrap_angle(pose[..., 2] + dth),
        ],
        axis=-1,
    )
