"""Angles, frames and conversions between world poses and the polar state.

Conventions
-----------
* A world pose is an array with last axis ``(x, y, theta)`` in metres and radians.
* The polar state of one follower is ``s = (rho, psi, beta)`` (paper, Sec. II-A, Fig. 1):
  ``rho`` is the distance from the leader's centre to the follower's marker ``P``, ``psi`` the
  view angle of ``P`` measured counter-clockwise from the leader's heading, and
  ``beta = theta_L - theta_F``.
* The marker ``P`` sits at distance ``d`` ahead of the follower's centre.

All functions broadcast over leading batch axes.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "wrap_angle",
    "marker_position",
    "polar_from_poses",
    "follower_poses_from_polar",
]


def wrap_angle(angle):
    """Wrap angles to the half-open interval ``(-pi, pi]``.

    Parameters
    ----------
    angle : array_like
        Angles in radians, any shape.

    Returns
    -------
    ndarray
        Wrapped angles, same shape.
    """
    a = np.asarray(angle, dtype=float)
    # a - 2 pi rint(a / 2 pi) leaves angles already in range untouched (bit for bit); only
    # -pi itself (and its odd multiples) must still be moved to +pi.
    w = a - (2.0 * np.pi) * np.rint(a / (2.0 * np.pi))
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def marker_position(pose, d):
    """Position of the marker ``P`` at distance ``d`` ahead of a robot's centre.

    Parameters
    ----------
    pose : ndarray, shape (..., 3)
        Robot poses ``(x, y, theta)``.
    d : float or ndarray
        Marker offset in metres, broadcast against ``pose[..., 0]``.

    Returns
    -------
    ndarray, shape (..., 2)
    """
    pose = np.asarray(pose, dtype=float)
    th = pose[..., 2]
    return np.stack([pose[..., 0] + d * np.cos(th), pose[..., 1] + d * np.sin(th)], axis=-1)


def polar_from_poses(leader, followers, d):
    """Polar state ``s = (rho, psi, beta)`` of each follower relative to the leader.

    Parameters
    ----------
    leader : ndarray, shape (..., 3)
        Leader pose.
    followers : ndarray, shape (..., q, 3)
        Follower poses.
    d : float or ndarray, shape (q,)
        Marker offset of each follower in metres.

    Returns
    -------
    ndarray, shape (..., q, 3)
        ``(rho, psi, beta)`` per follower, angles wrapped to ``(-pi, pi]``.
    """
    leader = np.asarray(leader, dtype=float)[..., None, :]
    followers = np.asarray(followers, dtype=float)
    p = marker_position(followers, d)
    dx = p[..., 0] - leader[..., 0]
    dy = p[..., 1] - leader[..., 1]
    th = leader[..., 2]
    c, s = np.cos(th), np.sin(th)
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    rho = np.hypot(bx, by)
    psi = np.arctan2(by, bx)
    beta = wrap_angle(th - followers[..., 2])
    return np.stack([rho, psi, beta], axis=-1)


def follower_poses_from_polar(leader, s, d):
    """Follower world poses from the leader's pose and the polar state (inverse of
    :func:`polar_from_poses`).

    Parameters
    ----------
    leader : ndarray, shape (..., 3)
    s : ndarray, shape (..., q, 3)
        ``(rho, psi, beta)`` per follower.
    d : float or ndarray, shape (q,)

    Returns
    -------
    ndarray, shape (..., q, 3)
        Follower poses, heading wrapped to ``(-pi, pi]``.
    """
    leader = np.asarray(leader, dtype=float)[..., None, :]
    s = np.asarray(s, dtype=float)
    rho, psi, beta = s[..., 0], s[..., 1], s[..., 2]
    th_l = leader[..., 2]
    px = leader[..., 0] + rho * np.cos(th_l + psi)
    py = leader[..., 1] + rho * np.sin(th_l + psi)
    th_f = th_l - beta
    x = px - d * np.cos(th_f)
    y = py - d * np.sin(th_f)
    return np.stack([x, y, wrap_angle(th_f)], axis=-1)
