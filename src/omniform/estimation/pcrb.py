"""Posterior Cramér-Rao bound of the polar state along the simulated truth.

For ``x(k+1) = f(x(k)) + w`` with ``w ~ N(0, Q)`` and ``y(k) = h(x(k)) + v`` with
``v ~ N(0, R)``, Tichavský, Muravchik & Nehorai (IEEE T-SP 46(5), 1998) give the Fisher
information ``J(k)`` of the state recursively::

    J(k+1) = D22 - D21 (J(k) + D11)^-1 D12,
    D11 = F^T Q^-1 F,  D12 = D21^T = -F^T Q^-1,  D22 = Q^-1 + H^T R^-1 H,

with ``F = df/dx`` and ``H = dh/dx``; ``E[(x - x_hat)(x - x_hat)^T] >= J^-1`` for any
estimator. Along one given trajectory (the expectations replaced by the values on it) this is
the information the measurements actually carry about that trajectory. ``Q = 0`` (the truth of
``paper-sim`` moves without process noise) is the limit ``J(k+1) = F^-T J(k) F^-1 + H^T R^-1 H``
(the transition is invertible); a singular non-zero ``Q`` uses the equivalent
``(Q + F J^-1 F^T)^-1 + H^T R^-1 H``. On a linear-Gaussian model the bound is the Kalman
filter's covariance (``tests/test_pcrb.py``).

For the loop, ``f`` is the *true* transition (the exact unicycle step of both robots, eq. 1,
in polar coordinates), ``h`` selects ``(psi, beta)`` (eq. 16) and ``R`` is the noise of the
simulated sensor, not the filter's assumed ``Q`` and ``R``. The follower inputs are taken as
known (the bound is conditional on the commands that were applied), and the prior information
is ``P(0|-1)^-1``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from ..models import unicycle_step
from .ekf import MEASUREMENT_MATRIX

__all__ = [
    "information_step",
    "information_recursion",
    "true_transition",
    "true_transition_jacobian",
    "true_measurement_covariance",
    "posterior_crb",
]


def _inv(A):
    return np.linalg.inv(A)


def _sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def information_step(J, F, Q, HRH):
    """``J(k+1)`` from ``J(k)`` (Tichavský's recursion; see the module docstring).

    Parameters
    ----------
    J : ndarray, shape (..., n, n)
        Information of ``x(k)``.
    F : ndarray, shape (..., n, n)
        Transition Jacobian at ``x(k)``.
    Q : ndarray, shape (..., n, n)
        Process noise covariance; zero or singular allowed.
    HRH : ndarray, shape (..., n, n)
        ``H^T R^-1 H`` of the measurement at ``k + 1`` (zero when none).
    """
    Q = np.asarray(Q, dtype=float)
    if not np.any(Q):
        Fi = _inv(F)
        return _sym(np.swapaxes(Fi, -1, -2) @ J @ Fi + HRH)
    w = np.linalg.eigvalsh(_sym(Q))
    if np.all(w > 1e-14 * np.maximum(1.0, np.abs(w).max())):
        Qi = _inv(Q)
        Ft = np.swapaxes(F, -1, -2)
        D11 = Ft @ Qi @ F
        D12 = -Ft @ Qi
        D21 = np.swapaxes(D12, -1, -2)
        D22 = Qi + HRH
        return _sym(D22 - D21 @ np.linalg.solve(J + D11, D12))
    return _sym(_inv(Q + F @ _inv(J) @ np.swapaxes(F, -1, -2)) + HRH)


def information_recursion(J0, F, Q, HRH):
    """Information ``J(k)`` for ``k = 0 .. K-1``.

    ``J0`` (..., n, n) is the information of ``x(0)`` after its measurement; ``F`` (..., K, n, n)
    the Jacobians at ``x(0) .. x(K-1)`` (the last unused); ``Q`` (..., n, n) or
    (..., K, n, n); ``HRH`` (..., K, n, n) the measurement information at each ``k``.

    Returns
    -------
    ndarray, shape (..., K, n, n)
    """
    K = F.shape[-3]
    Q = np.asarray(Q, dtype=float)
    out = np.empty(F.shape)
    J = np.asarray(J0, dtype=float)
    out[..., 0, :, :] = J
    if Q.ndim == F.ndim or K < 2:
        for k in range(K - 1):
            J = information_step(J, F[..., k, :, :], Q[..., k, :, :], HRH[..., k + 1, :, :])
            out[..., k + 1, :, :] = J
        return out
    # a constant Q: the same recursion with the step's matrices formed for all k at once
    if not np.any(Q):
        Fi = _inv(F[..., :-1, :, :])
        Fit = np.swapaxes(Fi, -1, -2)
        for k in range(K - 1):
            J = Fit[..., k, :, :] @ J @ Fi[..., k, :, :] + HRH[..., k + 1, :, :]
            J = 0.5 * (J + np.swapaxes(J, -1, -2))
            out[..., k + 1, :, :] = J
        return out
    for k in range(K - 1):
        J = information_step(J, F[..., k, :, :], Q, HRH[..., k + 1, :, :])
        out[..., k + 1, :, :] = J
    return out


def true_transition(s, u_f, u_l, d, dt):
    """The simulated truth's transition in polar coordinates: both robots move exactly along
    their arcs for ``dt`` (eq. 1).

    ``s`` (..., q, 3), ``u_f`` (..., q, 2), ``u_l`` (..., 2), ``d`` (q,) or float.
    """
    s = np.asarray(s, dtype=float)
    leader = np.zeros(s.shape[:-2] + (3,))
    f = follower_poses_from_polar(leader, s, d)
    u_l = np.asarray(u_l, dtype=float)
    leader2 = unicycle_step(leader, np.broadcast_to(u_l[..., 0], leader.shape[:-1]),
                            np.broadcast_to(u_l[..., 1], leader.shape[:-1]), dt)
    f2 = unicycle_step(f, u_f[..., 0], u_f[..., 1], dt)
    return polar_from_poses(leader2, f2, d)


def true_transition_jacobian(s, u_f, u_l, d, dt, step=1e-6):
    """Central differences of :func:`true_transition`, shape (..., q, 3, 3)."""
    s = np.asarray(s, dtype=float)
    E = np.eye(3) * step
    pert = np.concatenate([s[None] + E[j] for j in range(3)] + [s[None] - E[j] for j in range(3)])
    ul = np.asarray(u_l, dtype=float)
    out = true_transition(pert, np.broadcast_to(u_f, pert.shape[:-1] + (2,)),
                          np.broadcast_to(ul, pert.shape[:-2] + (2,)), d, dt)
    diff = out[:3] - out[3:]
    diff[..., 1:] = wrap_angle(diff[..., 1:])
    return np.moveaxis(diff / (2 * step), 0, -1)  # columns = perturbed component


def true_measurement_covariance(sigma):
    """Covariance of ``y = (psi, beta)`` from the sensor's ``(sigma_xi, sigma_psi, sigma_eta)``:
    ``beta = eta - xi + pi`` (eq. 4), so ``diag(sigma_psi^2, sigma_xi^2 + sigma_eta^2)``."""
    sx, sp, se = (float(v) for v in sigma)
    return np.diag([sp * sp, sx * sx + se * se])


def posterior_crb(s_true, u_follower, u_leader, d, dt, P0, R_true, Q_true=None, present=None):
    """PCRB covariance ``J(k)^-1`` of every follower along every trial's true trajectory.

    Parameters
    ----------
    s_true : ndarray, shape (N, K, q, 3)
    u_follower : ndarray, shape (N, K, q, 2)
        Applied commands.
    u_leader : ndarray, shape (K, 2)
    d : ndarray, shape (q,)
    dt : float
    P0 : ndarray, shape (q, 3, 3) or (N, q, 3, 3)
        Prior covariance ``P(0|-1)``; its inverse is the prior information.
    R_true : ndarray, shape (2, 2)
        The simulated sensor's noise of ``(psi, beta)``.
    Q_true : ndarray, shape (q, 3, 3), optional
        The truth's per-step process noise (``None``: none).
    present : ndarray of bool, shape (N, K, q, 2), optional
        Which measurement components existed (default all).

    Returns
    -------
    ndarray, shape (N, K, q, 3, 3)
    """
    N, K, q = s_true.shape[:3]
    F = true_transition_jacobian(s_true, u_follower, np.asarray(u_leader, dtype=float)[None], d, dt)
    F = np.moveaxis(F, 1, 2)  # (N, q, K, 3, 3)
    Ri = np.linalg.inv(R_true)
    C = MEASUREMENT_MATRIX
    if present is None:
        HRH = np.broadcast_to(C.T @ Ri @ C, (N, q, K, 3, 3))
    else:
        m = np.moveaxis(np.asarray(present, dtype=float), 1, 2)  # (N, q, K, 2)
        Rim = Ri * m[..., :, None] * m[..., None, :]
        HRH = C.T @ Rim @ C
    J0 = np.linalg.inv(np.broadcast_to(P0, (N, q, 3, 3))) + HRH[:, :, 0]
    Q = np.zeros((3, 3)) if Q_true is None else np.asarray(Q_true, dtype=float)[None, :]
    J = information_recursion(J0, F, Q, HRH)
    return np.moveaxis(np.linalg.inv(J), 2, 1)
