"""Closed-form kinematics of a design: platform points, leg constraints, IKP, Jacobians.

Pose ``X = (x, y, theta)`` (last axis), ``P = (x, y)`` the origin of the platform frame,
``B_i = P + R(theta) b_i``. Leg ``i`` is the circle constraint (a reconstruction of the lost
paper's kinematics, the standard one of the cusp literature)

    f_i(X, rho) = |B_i - a_i(rho_i)|^2 - r_i(rho_i)^2 = 0,

RPR: ``a_i = A_i``, ``r_i = rho_i``; PRR: ``a_i = C_i + rho_i u_i``, ``r_i = L_i``; RRR (an
actuated crank of length ``l_i`` at ``A_i``, the input its angle): ``a_i = A_i + l_i (cos rho_i,
sin rho_i)``, ``r_i = L_i``. Velocity relation ``J_DKP dX + J_IKP drho = 0`` with, for
``d_i = B_i - a_i`` and ``(r_x, r_y) = R(theta) b_i``::

    row i of J_DKP = 2 [d_ix, d_iy, -d_ix r_y + d_iy r_x]
    J_IKP = diag(-2 rho_i  (RPR),  -2 d_i . u_i  (PRR),  -2 l_i d_i . (-sin rho_i, cos rho_i)  (RRR))

All functions take leading batch axes.
"""

from __future__ import annotations

import numpy as np

from .design import Design

__all__ = [
    "rotation", "platform_points", "circles", "constraints", "ikp", "j_dkp", "j_ikp",
    "det_j_dkp", "det_j_ikp", "polish",
]


def rotation(theta):
    """``R(theta)`` with shape ``theta.shape + (2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def platform_points(design: Design, X) -> np.ndarray:
    """``B_i = P + R(theta) b_i``, shape ``(..., 3, 2)``."""
    X = np.asarray(X, float)
    Rb = np.einsum("...jk,ik->...ij", rotation(X[..., 2]), design.b)
    return X[..., None, :2] + Rb


def circles(design: Design, rho):
    """Centres ``a_i(rho_i)`` ``(..., 3, 2)`` and radii ``r_i(rho_i)`` ``(..., 3)`` of the legs."""
    rho = np.asarray(rho, float)
    prr, rrr = design.is_prr, design.is_rrr
    a = design.base + np.where(prr[:, None], rho[..., :, None] * design.u, 0.0)
    if np.any(rrr):
        crank = np.stack([np.cos(rho), np.sin(rho)], -1) * design.crank[:, None]
        a = a + np.where(rrr[:, None], crank, 0.0)
    r = np.where(prr | rrr, design.link, rho)
    return a, r


def _given(design: Design, rho, given):
    """The legs' circles of ``rho``: ``given`` if the caller computed them (:func:`circles`),
    else computed here."""
    return circles(design, rho) if given is None else given


def _legs(design: Design, X, a):
    """``d_i = B_i - a_i`` as ``(dx, dy)`` and ``R(theta) b_i`` as ``(rx, ry)``, each
    ``(..., 3)``, for poses ``X`` and leg centres ``a`` ``(..., 3, 2)``: the one place the
    constraints and both Jacobians take their geometry from."""
    X = np.asarray(X, float)
    c, s = np.cos(X[..., 2])[..., None], np.sin(X[..., 2])[..., None]
    bx, by = design.b[:, 0], design.b[:, 1]
    rx, ry = c * bx - s * by, s * bx + c * by
    dx = X[..., 0:1] + rx - a[..., 0]
    dy = X[..., 1:2] + ry - a[..., 1]
    return dx, dy, rx, ry


def constraints(design: Design, X, rho, circles=None) -> np.ndarray:
    """``f_i(X, rho)``, shape ``(..., 3)``.

    ``circles``, optional: the legs' circles ``(a, r)`` of ``rho`` from :func:`circles`, for a
    caller that evaluates many poses at one ``rho`` (as here and in the functions below).
    """
    a, r = _given(design, rho, circles)
    dx, dy, _, _ = _legs(design, X, a)
    return dx * dx + dy * dy - r**2


def ikp(design: Design, X, branch=(1, 1, 1), clip: bool = False):
    """Inverse kinematics in closed form.

    Parameters
    ----------
    X : array_like, shape (..., 3)
    branch : sequence of +-1, length 3
        Working mode of each PRR leg: ``rho_i = u.w + branch_i sqrt(L^2 - (u_perp.w)^2)`` with
        ``w = B_i - C_i``; of each RRR leg: the elbow, ``branch_i`` the side of ``w = B_i - A_i``
        the crank's end lies on; ignored for RPR legs (``rho_i = |B_i - A_i| >= 0``).

    Returns
    -------
    rho : ndarray, shape (..., 3)
        NaN where a PRR leg cannot reach.
    """
    B = platform_points(design, X)
    w = B - design.base
    out = np.sqrt(np.einsum("...ij,...ij->...i", w, w))
    for i, k in enumerate(design.kinds):
        if k == "RRR":
            # the crank's end on the line w . q = kappa of the unit circle: q = (kappa w + s w_perp)/|w|^2
            # with s = branch sqrt(|w|^2 - kappa^2) (the elbow); rho = the angle of q
            l1, L = design.crank[i], design.link[i]
            wx, wy = w[..., i, 0], w[..., i, 1]
            n2 = wx * wx + wy * wy
            with np.errstate(invalid="ignore", divide="ignore"):
                kappa = (n2 + l1 * l1 - L * L) / (2 * l1)
                disc = n2 - kappa * kappa
                sq = np.sqrt(np.where(disc >= 0, disc, 0.0 if clip else np.nan))
                qx = (kappa * wx - branch[i] * sq * wy) / n2
                qy = (kappa * wy + branch[i] * sq * wx) / n2
            out[..., i] = np.arctan2(qy, qx)
        if k == "PRR":
            u = design.u[i]
            along = w[..., i, :] @ u
            across = w[..., i, 0] * -u[1] + w[..., i, 1] * u[0]
            disc = design.link[i] ** 2 - across**2
            root = np.sqrt(np.where(disc >= 0, disc, 0.0 if clip else np.nan))
            out[..., i] = along + branch[i] * root
    return out


def j_dkp(design: Design, X, rho, circles=None) -> np.ndarray:
    """``J_DKP = df/dX``, shape ``(..., 3, 3)`` (``circles`` as in :func:`constraints`)."""
    return residual_and_jacobian(design, X, rho, circles)[1]


def j_ikp(design: Design, X, rho, circles=None) -> np.ndarray:
    """Diagonal of ``J_IKP = df/drho``, shape ``(..., 3)``: ``-2 rho_i`` (RPR), ``-2 d_i . u_i``
    (PRR) (``circles`` as in :func:`constraints`)."""
    rho = np.asarray(rho, float)
    dx, dy, _, _ = _legs(design, X, _given(design, rho, circles)[0])
    out = np.where(design.is_prr, -2.0 * (dx * design.u[:, 0] + dy * design.u[:, 1]), -2.0 * rho)
    if np.any(design.is_rrr):  # d a_i / d rho_i = l_i (-sin rho_i, cos rho_i)
        rrr = -2.0 * design.crank * (-dx * np.sin(rho) + dy * np.cos(rho))
        out = np.where(design.is_rrr, rrr, out)
    return out


def det_j_dkp(design: Design, X, rho) -> np.ndarray:
    return np.linalg.det(j_dkp(design, X, rho))


def det_j_ikp(design: Design, X, rho) -> np.ndarray:
    return np.prod(j_ikp(design, X, rho), -1)


def _solve(J, f):
    """``J^-1 f`` batched; pseudo-inverse where ``J`` is singular."""
    try:
        return np.linalg.solve(J, f[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("...ij,...j->...i", np.linalg.pinv(J), f)


def residual_and_jacobian(design: Design, X, rho, circles=None):
    """``f(X, rho)`` ``(..., 3)`` and ``J_DKP`` ``(..., 3, 3)`` in one pass (shared
    trigonometry), for Newton loops (``circles`` as in :func:`constraints`)."""
    a, r = _given(design, rho, circles)
    dx, dy, rx, ry = _legs(design, X, a)
    f = dx * dx + dy * dy - r**2
    J = 2.0 * np.stack([dx, dy, -dx * ry + dy * rx], -1)
    return f, J


def polish(design: Design, X, rho, iterations: int = 3, tol: float = 1e-13, circles=None) -> np.ndarray:
    """Newton steps on ``f(X, rho) = 0`` for fixed ``rho`` (batched), stopping once converged
    (``circles`` as in :func:`constraints`)."""
    X = np.array(X, float)
    circles = _given(design, rho, circles)
    for _ in range(iterations):
        f, J = residual_and_jacobian(design, X, rho, circles)
        step = _solve(J, f)
        step = np.where(np.isfinite(step), step, 0.0)
        X = X - step
        if np.max(np.abs(step), initial=0.0) < tol * (1.0 + np.max(np.abs(X), initial=0.0)):
            break
    return X
