"""View angles between the leader and its followers, and the noisy-angle sensor (eqs. 3-4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import marker_position, wrap_angle

__all__ = ["true_view_angles", "beta_from_view_angles", "Measurement", "AngleSensor"]


def _bearing(frm, to_xy):
    """Bearing of points ``to_xy`` (..., 2) in the body frame of poses ``frm`` (..., 3)."""
    dx = to_xy[..., 0] - frm[..., 0]
    dy = to_xy[..., 1] - frm[..., 1]
    return wrap_angle(np.arctan2(dy, dx) - frm[..., 2])


def true_view_angles(leader, followers, d):
    """Noise-free view angles ``(xi, psi, eta)`` of each follower (Sec. II-B, Fig. 1).

    * ``xi``: in the leader's camera, the view angle of the follower's centre ``C``;
    * ``psi``: in the leader's camera, the view angle of the follower's marker ``P``;
    * ``eta``: in the follower's camera, the view angle of the leader's centre.

    Parameters
    ----------
    leader : ndarray, shape (..., 3)
    followers : ndarray, shape (..., q, 3)
    d : float or ndarray, shape (q,)

    Returns
    -------
    ndarray, shape (..., q, 3)
        ``(xi, psi, eta)`` in radians, each measured counter-clockwise from the observing
        robot's heading and wrapped to ``(-pi, pi]``.
    """
    leader = np.asarray(leader, dtype=float)
    followers = np.asarray(followers, dtype=float)
    lb = leader[..., None, :]
    xi = _bearing(lb, followers[..., :2])
    psi = _bearing(lb, marker_position(followers, d))
    eta = _bearing(followers, np.broadcast_to(lb[..., :2], followers[..., :2].shape))
    return np.stack([xi, psi, eta], axis=-1)


def beta_from_view_angles(xi, eta):
    """Relative heading ``beta = -xi + eta + pi`` (eq. 3), wrapped to ``(-pi, pi]``.

    Exact: the line from the leader to the follower's centre is seen at ``theta_L + xi`` and,
    reversed, at ``theta_F + eta``, so ``theta_L - theta_F = eta - xi + pi (mod 2 pi)``.
    """
    return wrap_angle(-np.asarray(xi) + np.asarray(eta) + np.pi)


@dataclass(frozen=True)
class Measurement:
    """What a sensor returns for one time step.

    Attributes
    ----------
    y : ndarray, shape (N, q, 2)
        ``(psi, beta)`` per follower, NaN where missing.
    angles : ndarray, shape (N, q, 3)
        The measured ``(xi, psi, eta)`` from which ``y`` was composed (NaN where missing).
    """

    y: np.ndarray
    angles: np.ndarray


@dataclass(frozen=True)
class AngleSensor:
    """Noisy view-angle sensor: true ``(xi, psi, eta)`` plus independent Gaussian noise.

    ``beta`` is composed from the noisy ``xi`` and ``eta`` by eq. (3), so its noise variance is
    ``sigma_xi**2 + sigma_eta**2``. The vision front end replaces this class one for one.

    Parameters
    ----------
    d : ndarray, shape (q,)
        Marker offset of each follower in metres.
    sigma : tuple of float
        Standard deviations ``(sigma_xi, sigma_psi, sigma_eta)`` in radians.
    """

    d: np.ndarray
    sigma: tuple[float, float, float]

    noise_dim = 3
    """Standard normals consumed per follower and step: one each for ``(xi, psi, eta)``."""

    def measure(self, leader, followers, noise, rngs=None) -> Measurement:
        """Measure ``y = (psi, beta)`` for every follower.

        Parameters
        ----------
        leader : ndarray, shape (N, 3)
        followers : ndarray, shape (N, q, 3)
        noise : ndarray, shape (N, q, 3)
            Standard normal draws for ``(xi, psi, eta)``, taken by the caller from each trial's
            own generator so that any trial can be replayed alone.
        rngs : sequence of numpy.random.Generator, optional
            Per-trial generators for sensors that need more randomness (unused here).
        """
        ang = true_view_angles(leader, followers, self.d)
        ang = wrap_angle(ang + np.asarray(noise) * np.asarray(self.sigma))
        y = np.stack([ang[..., 1], beta_from_view_angles(ang[..., 0], ang[..., 2])], axis=-1)
        return Measurement(y=y, angles=ang)
