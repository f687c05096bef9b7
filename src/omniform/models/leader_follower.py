"""Leader-follower kinematics in polar coordinates (paper eq. 2).

For one follower, ``s = (rho, psi, beta)``, ``u = (v_F, omega_F, v_L, omega_L)`` and
``s' = G(s) u`` with ``gamma = beta + psi`` and::

    G(s) = [  cos g      d sin g      -cos psi      0 ]
           [ -sin g/rho  d cos g/rho   sin psi/rho  -1 ]
           [  0          -1            0             1 ]

For ``q`` followers the model is ``q`` copies of this block: follower ``i`` depends only on
``s_i``, its own input ``(v_Fi, omega_Fi)`` and the leader's input ``(v_L, omega_L)``.
Every function here therefore works on arrays with a last axis of 3 (state) or 2 (inputs) and
any leading batch axes, e.g. ``(trials, followers, 3)``; the leader's input broadcasts against
the followers' axis.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "G_matrix",
    "polar_rates",
    "polar_rates_jacobian_state",
    "discrete_transition",
    "discrete_transition_jacobian",
    "det_jbar",
]


def _split(s, u_f, u_l):
    s = np.asarray(s, dtype=float)
    u_f = np.asarray(u_f, dtype=float)
    u_l = np.asarray(u_l, dtype=float)
    return (s[..., 0], s[..., 1], s[..., 2], u_f[..., 0], u_f[..., 1], u_l[..., 0], u_l[..., 1])


def G_matrix(s, d):
    """Input matrix ``G(s)`` of eq. (2) for each follower; the model is affine in the input, so
    this is also the Jacobian ``d(s')/du``.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
        ``(rho, psi, beta)``.
    d : float or ndarray
        Marker offset in metres, broadcast against ``s[..., 0]``.

    Returns
    -------
    ndarray, shape (..., 3, 4)
        Columns ordered ``(v_F, omega_F, v_L, omega_L)``.
    """
    s = np.asarray(s, dtype=float)
    rho, psi, beta = s[..., 0], s[..., 1], s[..., 2]
    g = beta + psi
    cg, sg, cp, sp = np.cos(g), np.sin(g), np.cos(psi), np.sin(psi)
    d = np.broadcast_to(np.asarray(d, dtype=float), rho.shape)
    zero, one = np.zeros_like(rho), np.ones_like(rho)
    rows = [
        [cg, d * sg, -cp, zero],
        [-sg / rho, d * cg / rho, sp / rho, -one],
        [zero, -one, zero, one],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def polar_rates(s, u_f, u_l, d):
    """``s' = G(s) u`` of eq. (2), evaluated without forming ``G``.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
    u_f : ndarray, shape (..., 2)
        Follower input ``(v_F, omega_F)``.
    u_l : ndarray, shape (..., 2)
        Leader input ``(v_L, omega_L)``, broadcast against ``u_f``.
    d : float or ndarray

    Returns
    -------
    ndarray, shape (..., 3)
        ``(rho', psi', beta')``.
    """
    rho, psi, beta, vf, wf, vl, wl = _split(s, u_f, u_l)
    g = beta + psi
    cg, sg = np.cos(g), np.sin(g)
    rho_dot = vf * cg + d * wf * sg - vl * np.cos(psi)
    psi_dot = (-vf * sg + d * wf * cg + vl * np.sin(psi)) / rho - wl
    beta_dot = wl - wf
    return np.stack(np.broadcast_arrays(rho_dot, psi_dot, beta_dot), axis=-1)


def polar_rates_jacobian_state(s, u_f, u_l, d):
    """Jacobian ``d(s')/ds`` of eq. (2).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Rows ``(rho', psi', beta')``, columns ``(rho, psi, beta)``.
    """
    rho, psi, beta, vf, wf, vl, wl = _split(s, u_f, u_l)
    g = beta + psi
    cg, sg, cp, sp = np.cos(g), np.sin(g), np.cos(psi), np.sin(psi)
    a = -vf * sg + d * wf * cg  # d(rho')/d(gamma)
    b = -vf * cg - d * wf * sg  # d(a)/d(gamma)
    num = a + vl * sp  # rho * (psi' + omega_L)
    rho, a, b, num, cp, sp, vl = np.broadcast_arrays(rho, a, b, num, cp, sp, vl)
    zero = np.zeros_like(rho)
    rows = [
        [zero, a + vl * sp, a],
        [-num / rho**2, (b + vl * cp) / rho, b / rho],
        [zero, zero, zero],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def discrete_transition(s, u_f, u_l, d, dt):
    """Euler-forward transition ``Gamma(s, u) = s + dt G(s) u`` (Sec. III-E), angles not wrapped.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
    u_f, u_l : ndarray, shape (..., 2)
    d : float or ndarray
    dt : float
        Sampling time ``T_c`` in seconds.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return np.asarray(s, dtype=float) + dt * polar_rates(s, u_f, u_l, d)


def discrete_transition_jacobian(s, u_f, u_l, d, dt):
    """Jacobian of :func:`discrete_transition`: ``I + dt d(s')/ds``, shape (..., 3, 3)."""
    return np.eye(3) + dt * polar_rates_jacobian_state(s, u_f, u_l, d)


def det_jbar(s, u_f, u_l, d):
    """Observability index ``det J_bar`` of eq. (13) per follower.

    ``J_bar`` stacks the state gradients of ``psi``, ``psi'`` and ``beta`` (in that row order);
    its determinant is ``-d(psi')/d(rho) = (psi' + omega_L)/rho``, i.e.
    ``(-v_F sin g + d omega_F cos g + v_L sin psi) / rho**2``. It vanishes when the relative
    motion leaves the view angle unchanged (straight motion in formation) and equals
    ``omega_L / rho`` when the follower holds formation on an arc.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
    u_f, u_l : ndarray, shape (..., 2)
    d : float or ndarray

    Returns
    -------
    ndarray, shape (...)
        In 1/(m s).
    """
    rho, psi, beta, vf, wf, vl, wl = _split(s, u_f, u_l)
    g = beta + psi
    return (-vf * np.sin(g) + d * wf * np.cos(g) + vl * np.sin(psi)) / rho**2
