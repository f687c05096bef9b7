"""A pair's relative polar state from world poses, and a leader's network state from team poses.

The formation filter (:mod:`omniform.estimation.network`) starts from a solution of the team's
poses and the pose-graph smoother (:mod:`omniform.estimation.smoother`) hands its poses back as
the same states; both convert through this module. ``s = (rho, psi, beta)`` of follower ``j``
relative to leader ``i`` is the paper's (Sec. II-A) with the marker at the follower's centre
(``d = 0``).
"""

from __future__ import annotations

import numpy as np

from ..geometry import wrap_angle

__all__ = ["polar_from_poses", "network_from_team"]


def polar_from_poses(Ti, Tj):
    """``s`` of ``j`` relative to ``i`` from world poses, and its Jacobians.

    Returns
    -------
    s : ndarray, shape (..., 3)
    Ji, Jj : ndarray, shape (..., 3, 3)
        ``ds/dTi`` and ``ds/dTj`` in world coordinates.
    """
    Ti, Tj = np.asarray(Ti, dtype=float), np.asarray(Tj, dtype=float)
    dx, dy = Tj[..., 0] - Ti[..., 0], Tj[..., 1] - Ti[..., 1]
    q = dx * dx + dy * dy
    rho = np.sqrt(q)
    s = np.stack([rho, wrap_angle(np.arctan2(dy, dx) - Ti[..., 2]), wrap_angle(Ti[..., 2] - Tj[..., 2])], -1)
    z, o = np.zeros_like(dx), np.ones_like(dx)
    Jj = np.stack([np.stack([dx / rho, dy / rho, z], -1), np.stack([-dy / q, dx / q, z], -1),
                   np.stack([z, z, -o], -1)], -2)
    Ji = np.stack([np.stack([-dx / rho, -dy / rho, z], -1), np.stack([dy / q, -dx / q, -o], -1),
                   np.stack([z, z, o], -1)], -2)
    return s, Ji, Jj


def _body_to_world(T):
    """``d(world pose)/d(body tangent)`` of poses ``T`` (..., 3): ``blockdiag(R(theta), 1)``."""
    c, s = np.cos(T[..., 2]), np.sin(T[..., 2])
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def network_from_team(poses, cov, leader: int, followers, body_tangent: bool = True):
    """The network state of ``leader`` from team poses and their joint covariance.

    Parameters
    ----------
    poses : ndarray, shape (R, 3)
        World poses of the team's robots (indices into the rows).
    cov : ndarray, shape (3R, 3R)
        Their joint covariance, in body-frame tangents (``body_tangent``) or world coordinates.
    leader : int
        Row of the leader.
    followers : sequence of int
        Rows of the followers, in the network's order.

    Returns
    -------
    x : ndarray, shape (q, 3)
    P : ndarray, shape (3q, 3q)
    """
    poses = np.asarray(poses, dtype=float)
    R = poses.shape[0]
    Bw = _body_to_world(poses) if body_tangent else np.broadcast_to(np.eye(3), (R, 3, 3))
    q = len(followers)
    x = np.empty((q, 3))
    J = np.zeros((3 * q, 3 * R))
    for k, j in enumerate(followers):
        s, Ji, Jj = polar_from_poses(poses[leader], poses[j])
        x[k] = s
        J[3 * k:3 * k + 3, 3 * leader:3 * leader + 3] += Ji @ Bw[leader]
        J[3 * k:3 * k + 3, 3 * j:3 * j + 3] += Jj @ Bw[j]
    P = J @ cov @ J.T
    return x, 0.5 * (P + P.T)
