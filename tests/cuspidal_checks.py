"""Independent numerical checks for the cuspidal tests: the direct kinematics by a dense scan of
the orientation, written from the leg circles alone (no DKP polynomial, no elimination, no
derived conditions), and finite differences.

For a fixed orientation ``theta`` the three circle constraints ``|P + R b_i - a_i|^2 = r_i^2``
minus the first are linear in ``P``; with ``M P = c`` that linear system, the first constraint
times ``det(M)^2``,

    g(theta) = |adj(M) c + det(M) (R b_1 - a_1)|^2 - det(M)^2 r_1^2,

is a continuous function of ``theta`` whose sign changes are the assembly modes (where
``det M != 0``).
"""

from __future__ import annotations

import numpy as np

from cuspidal import kinematics as kin


def g_theta(design, rho, theta) -> np.ndarray:
    """``g(theta)`` (module docstring) at the inputs ``rho``, for an array of ``theta``."""
    a, r = kin.circles(design, np.asarray(rho, float))
    theta = np.asarray(theta, float)
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    bx, by = design.b[:, 0], design.b[:, 1]
    w = np.stack([c * bx - s * by - a[:, 0], s * bx + c * by - a[:, 1]], -1)  # R b_i - a_i, (..., 3, 2)
    rows = 2.0 * (w[..., 1:, :] - w[..., :1, :])                            # M, (..., 2, 2)
    rhs = (r[1:] ** 2 - r[0] ** 2) - (np.sum(w[..., 1:, :] ** 2, -1) - np.sum(w[..., :1, :] ** 2, -1))
    det = rows[..., 0, 0] * rows[..., 1, 1] - rows[..., 0, 1] * rows[..., 1, 0]
    adj_c = np.stack([rows[..., 1, 1] * rhs[..., 0] - rows[..., 0, 1] * rhs[..., 1],
                      -rows[..., 1, 0] * rhs[..., 0] + rows[..., 0, 0] * rhs[..., 1]], -1)
    v = adj_c + det[..., None] * w[..., 0, :]
    return np.sum(v * v, -1) - det**2 * r[0] ** 2


def _changes(g) -> np.ndarray:
    """Where consecutive samples change sign (a sample exactly at zero counts as positive)."""
    s = np.where(g >= 0, 1, -1)
    return np.flatnonzero(s[:-1] != s[1:])


def modes_near(design, rho, theta_c, window=0.3, n=40001) -> int:
    """Number of assembly modes with ``|theta - theta_c| < window`` (sign changes of ``g``)."""
    th = theta_c + np.linspace(-window, window, n)
    return int(len(_changes(g_theta(design, rho, th))))


def all_modes(design, rho, n=200001) -> np.ndarray:
    """The orientations of all assembly modes (sign changes of ``g`` over a full turn)."""
    th = np.linspace(-np.pi, np.pi, n)
    k = _changes(g_theta(design, rho, th))
    return 0.5 * (th[k] + th[k + 1])


def counts_on_circle(design, rho1, centre, radius, theta_c, samples=90, window=0.3, n=40001) -> np.ndarray:
    """Modes near ``theta_c`` at ``samples`` points of the circle of ``radius`` around ``centre``
    in ``(rho2, rho3)``."""
    out = []
    for a in np.linspace(0, 2 * np.pi, samples, endpoint=False):
        rho = [rho1, centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)]
        out.append(modes_near(design, rho, theta_c, window, n))
    return np.array(out)


def central_jacobians(design, X, rho, h=1e-6):
    """``df/dX`` and the diagonal of ``df/drho`` by central differences of the constraints."""
    X, rho = np.asarray(X, float), np.asarray(rho, float)
    Jx = np.stack([(kin.constraints(design, X + h * e, rho) - kin.constraints(design, X - h * e, rho)) / (2 * h)
                   for e in np.eye(3)], -1)
    Jr = np.array([(kin.constraints(design, X, rho + h * e) - kin.constraints(design, X, rho - h * e))[i] / (2 * h)
                   for i, e in enumerate(np.eye(3))])
    return Jx, Jr


def root_order(design, rho, theta, h=1e-3) -> float:
    """The order of the root of ``g`` at ``theta``, ``log2(g(theta +- 2h) / g(theta +- h))``
    averaged over both sides: 1 for a simple mode, 3 where three modes meet, 4 for four."""
    g1 = g_theta(design, rho, np.array([theta + h, theta - h]))
    g2 = g_theta(design, rho, np.array([theta + 2 * h, theta - 2 * h]))
    return float(np.mean(np.log2(g2 / g1)))


def linear_det(design, rho, theta) -> float:
    """``det M`` of the linear system at ``theta`` relative to the product of its rows' norms:
    away from zero, a root of ``g`` there is a root of the first constraint itself (not one
    brought in by the factor ``det(M)^2``)."""
    a, r = kin.circles(design, np.asarray(rho, float))
    c, s = np.cos(theta), np.sin(theta)
    w = np.stack([c * design.b[:, 0] - s * design.b[:, 1] - a[:, 0], s * design.b[:, 0] + c * design.b[:, 1] - a[:, 1]], -1)
    M = w[1:] - w[:1]
    return float(np.linalg.det(M) / np.prod(np.linalg.norm(M, axis=-1)))
