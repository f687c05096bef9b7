"""Frames for logs and animations: quaternions from yaw, and the estimated marker position with
its covariance in the leader's frame and in the world.

The leader's estimate of follower ``i`` is ``s = (rho, psi, beta)``; its marker ``P`` sits at
``rho (cos psi, sin psi)`` in the leader's body frame (first axis along the heading). The
covariance of that position follows from ``P`` by the Jacobian of the polar -> Cartesian map,
``J = [[cos psi, -rho sin psi], [sin psi, rho cos psi]]``: ``Sigma = J P[:2, :2] J^T``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "yaw_quaternion",
    "marker_in_leader_frame",
    "marker_in_world",
    "ellipse_axes",
]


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
