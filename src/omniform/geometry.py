"""Angles, frames and conversions between world poses and the polar state; the estimated marker
position with its covariance in the leader's frame and in the world, its ellipses, and
quaternions from yaw (for logs and animations).

Conventions
-----------
* A world pose is an array with last axis ``(x, y, theta)`` in metres and radians.
* The polar state of one follower is ``s = (rho, psi, beta)`` (paper, Sec. II-A, Fig. 1):
  ``rho`` is the distance from the leader's centre to the follower's marker ``P``, ``psi`` the
  view angle of ``P`` measured counter-clockwise from the leader's heading, and
  ``beta = theta_L - theta_F``.
* The marker ``P`` sits at distance ``d`` ahead of the follower's centre.
* The leader's estimate of follower ``i`` is ``s = (rho, psi, beta)``; its marker ``P`` sits at
  ``rho (cos psi, sin psi)`` in the leader's body frame (first axis along the heading). The
  covariance of that position follows from ``P`` by the Jacobian of the polar -> Cartesian map,
  ``J = [[cos psi, -rho sin psi], [sin psi, rho cos psi]]``: ``Sigma = J P[:2, :2] J^T``.

All functions broadcast over leading batch axes.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "wrap_angle",
    "marker_position",
    "polar_from_poses",
    "follower_poses_from_polar",
    "yaw_quaternion",
    "marker_in_leader_frame",
    "marker_in_world",
    "ellipse_axes",
]

_INV_TWO_PI = 1.0 / (2.0 * np.pi)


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
    # a - 2 pi rint(a (1 / 2 pi)) leaves angles already in range untouched (bit for bit: pi
    # times the rounded 1 / 2 pi rounds to 0.5); only -pi itself (and its odd multiples) must
    # still be moved to +pi. A product, not a division by 2 pi: the compiled kernels' vwrap
    # computes the same, and a division is the slowest of their arithmetic.
    w = a - (2.0 * np.pi) * np.rint(a * _INV_TWO_PI)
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


def yaw_quaternion(theta):
    """Unit quaternions ``(x, y, z, w)`` of rotations by ``theta`` about the z axis.

    Parameters
    ----------
    theta : array_like
        Yaw angles, rad, any shape.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    h = 0.5 * np.asarray(theta, dtype=float)
    z = np.zeros_like(h)
    return np.stack([z, z, np.sin(h), np.cos(h)], axis=-1)


def marker_in_leader_frame(s, P):
    """Estimated marker position and its covariance in the leader's body frame.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
        ``(rho, psi, beta)``.
    P : ndarray, shape (..., 3, 3)
        Covariance of ``s``.

    Returns
    -------
    p : ndarray, shape (..., 2)
        ``rho (cos psi, sin psi)``, m.
    cov : ndarray, shape (..., 2, 2)
        ``J P[:2, :2] J^T``, m^2 (first-order propagation).
    """
    s = np.asarray(s, dtype=float)
    P = np.asarray(P, dtype=float)
    rho, psi = s[..., 0], s[..., 1]
    c, sn = np.cos(psi), np.sin(psi)
    p = np.stack([rho * c, rho * sn], axis=-1)
    J = np.stack([np.stack([c, -rho * sn], -1), np.stack([sn, rho * c], -1)], -2)
    cov = J @ P[..., :2, :2] @ np.swapaxes(J, -1, -2)
    return p, 0.5 * (cov + np.swapaxes(cov, -1, -2))


def marker_in_world(leader_pose, s, P):
    """Estimated marker positions and covariances in the world frame.

    Parameters
    ----------
    leader_pose : ndarray, shape (..., 3)
        The leader's ``(x, y, theta)``, broadcast against the followers' axis of ``s``.
    s : ndarray, shape (..., q, 3)
    P : ndarray, shape (..., q, 3, 3)

    Returns
    -------
    p : ndarray, shape (..., q, 2)
    cov : ndarray, shape (..., q, 2, 2)
        ``R(theta_L) Sigma R(theta_L)^T`` with ``Sigma`` from :func:`marker_in_leader_frame`.
    """
    leader = np.asarray(leader_pose, dtype=float)[..., None, :]
    p_l, cov_l = marker_in_leader_frame(s, P)
    th = leader[..., 2]
    c, sn = np.cos(th), np.sin(th)
    R = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)
    p = leader[..., :2] + (R @ p_l[..., None])[..., 0]
    cov = R @ cov_l @ np.swapaxes(R, -1, -2)
    return p, cov


def ellipse_axes(cov, scale=1.0):
    """Semi-axes and orientation of the ellipses ``x^T cov^-1 x = scale^2``.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)
    scale : float
        Number of standard deviations (``sqrt(chi2_2(0.95)) = 2.448`` for a 95 % region).

    Returns
    -------
    major, minor : ndarray, shape (...)
        Semi-axes, in the units of ``sqrt(cov)``.
    angle : ndarray, shape (...)
        Angle of the major axis from the first coordinate axis, rad.
    """
    w, v = np.linalg.eigh(np.asarray(cov, dtype=float))
    w = np.clip(w, 0.0, None)
    major = scale * np.sqrt(w[..., 1])
    minor = scale * np.sqrt(w[..., 0])
    angle = np.arctan2(v[..., 1, 1], v[..., 0, 1])
    return major, minor, angle
