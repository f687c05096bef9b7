"""Inter-robot collision avoidance by control barrier functions, on top of any controller.

Like Robotarium's barrier certificates, the filter works on the points that the unicycles drive
as single integrators: each follower's marker ``P`` (``d > 0``), whose velocity
``V = R(-beta) (v_F, d omega_F)`` (leader-frame axes) is any vector the follower chooses, and
the leader's centre. In the leader's frame ``p_i = rho_i (cos psi_i, sin psi_i)``.

For a pair ``(i, j)`` the barrier is ``h = |p_i - p_j|^2 - D^2`` (``D``: the safety distance
plus a margin). The leader's rotation moves both points alike and drops out of ``h'``, so
``h' = 2 (p_i - p_j) . (V_i - V_j)`` for two followers and ``h' = 2 p_i . (V_i - (v_L, 0))``
for a follower and the leader. The filter asks ``h' >= -alpha h``: between followers each takes
half (``(p_i - p_j) . V_i >= -alpha h / 4``), against the leader, whose input is not ours, the
follower takes it all (``p_i . V_i >= p_i . (v_L, 0) - alpha h / 2``). Each follower then keeps
the velocity closest to its nominal one that meets its ``q`` half-planes: a QP in two variables,
solved exactly by enumerating the active sets (none, one, two constraints; with ``q`` followers
at most ``1 + q + q(q-1)/2`` candidates). If the half-planes do not intersect, the candidate with
the smallest largest violation is used.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SafetyParams", "safety_filter", "solve_qp2", "marker_positions", "pair_distances"]


class SafetyParams(NamedTuple):
    """Parameters of the safety filter (``controller.safety_distance`` and friends).

    Attributes
    ----------
    distance : float
        Safety distance ``D_s`` between robots (markers and the leader's centre), m.
    rate : float
        ``alpha`` of ``h' >= -alpha h``, 1/s: how fast the robots may approach the boundary.
    margin : float
        Added to ``D_s`` in the barrier, m; absorbs the error of the estimated positions.
    """

    distance: float
    rate: float = 2.0
    margin: float = 0.0


def marker_positions(s):
    """Markers ``P`` in the leader's frame, ``rho (cos psi, sin psi)``, shape (..., q, 2)."""
    s = np.asarray(s, dtype=float)
    return s[..., 0:1] * np.stack([np.cos(s[..., 1]), np.sin(s[..., 1])], axis=-1)


def pair_distances(leader_pose, follower_pose, d):
    """Distances between robots: every follower's marker to the leader's centre and to every other
    follower's marker (the points the filter keeps apart).

    Parameters
    ----------
    leader_pose : ndarray, shape (..., 3)
    follower_pose : ndarray, shape (..., q, 3)
    d : ndarray, shape (q,)

    Returns
    -------
    ndarray, shape (..., q + q(q-1)/2)
        Leader pairs first, then follower pairs ``(i, j), i < j``.
    """
    f = np.asarray(follower_pose, dtype=float)
    lp = np.asarray(leader_pose, dtype=float)
    p = f[..., :2] + np.asarray(d, dtype=float)[:, None] * np.stack([np.cos(f[..., 2]), np.sin(f[..., 2])], -1)
    out = [np.linalg.norm(p - lp[..., None, :2], axis=-1)]
    q = f.shape[-2]
    iu, ju = np.triu_indices(q, 1)
    if iu.size:
        out.append(np.linalg.norm(p[..., iu, :] - p[..., ju, :], axis=-1))
    return np.concatenate(out, axis=-1)


def solve_qp2(v0, A, b):
    """``argmin |v - v0|^2`` subject to ``A v >= b``, for two-vectors, batched.

    Parameters
    ----------
    v0 : ndarray, shape (..., 2)
    A : ndarray, shape (..., m, 2)
    b : ndarray, shape (..., m)

    Returns
    -------
    v : ndarray, shape (..., 2)
    active : ndarray of bool, shape (...)
        Whether the nominal ``v0`` had to be changed.
    """
    v0, A, b = (np.asarray(x, dtype=float) for x in (v0, A, b))
    m = A.shape[-2]
    cands = [v0]
    nrm2 = np.maximum(np.sum(A * A, axis=-1), 1e-300)
    slack = b - np.einsum("...mi,...i->...m", A, v0)
    for j in range(m):
        cands.append(v0 + (slack[..., j] / nrm2[..., j])[..., None] * A[..., j, :])
    for j in range(m):
        for l in range(j + 1, m):
            a1, a2 = A[..., j, :], A[..., l, :]
            det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
            ok = np.abs(det) > 1e-12
            safe = np.where(ok, det, 1.0)
            x = (b[..., j] * a2[..., 1] - a1[..., 1] * b[..., l]) / safe
            y = (a1[..., 0] * b[..., l] - b[..., j] * a2[..., 0]) / safe
            cand = np.stack([x, y], axis=-1)
            cands.append(np.where(ok[..., None], cand, np.nan))
    C = np.stack(cands, axis=-2)  # (..., n, 2)
    viol = np.max(b[..., None, :] - np.einsum("...mi,...ni->...nm", A, C), axis=-1)
    viol = np.where(np.isnan(viol), np.inf, viol)
    cost = np.sum((C - v0[..., None, :]) ** 2, axis=-1)
    cost = np.where(np.isnan(cost), np.inf, cost)
    feasible = viol <= 1e-12 * (1.0 + np.abs(b).max(axis=-1, initial=0.0))[..., None]
    score = np.where(feasible, cost, np.inf)
    best = np.argmin(score, axis=-1)
    none = ~feasible.any(axis=-1)
    best = np.where(none, np.argmin(viol, axis=-1), best)
    v = np.take_along_axis(C, best[..., None, None], axis=-2)[..., 0, :]
    return v, best != 0


def safety_filter(s_hat, u_f, u_l, d, params: SafetyParams):
    """Follower commands changed as little as needed to keep every pair ``D`` apart.

    Parameters
    ----------
    s_hat : ndarray, shape (..., q, 3)
    u_f : ndarray, shape (..., q, 2)
        Nominal commands.
    u_l : ndarray, shape (..., 2)
    d : ndarray, shape (q,)
        Marker offsets, m; must be positive.
    params : SafetyParams

    Returns
    -------
    u_safe : ndarray, shape (..., q, 2)
    active : ndarray of bool, shape (..., q)
        Whether a follower's command was changed.
    """
    s_hat = np.asarray(s_hat, dtype=float)
    u_f = np.asarray(u_f, dtype=float)
    u_l = np.asarray(u_l, dtype=float)
    d = np.asarray(d, dtype=float)
    q = s_hat.shape[-2]
    D2 = (params.distance + params.margin) ** 2
    alpha = params.rate
    p = marker_positions(s_hat)
    cb, sb = np.cos(s_hat[..., 2]), np.sin(s_hat[..., 2])
    # V = R(-beta) (v, d w), R(-beta) = [[cos b, sin b], [-sin b, cos b]]
    lat = d * u_f[..., 1]
    V0 = np.stack([cb * u_f[..., 0] + sb * lat, -sb * u_f[..., 0] + cb * lat], axis=-1)
    A = np.empty(s_hat.shape[:-2] + (q, q, 2))
    b = np.empty(s_hat.shape[:-2] + (q, q))
    vl = np.stack([u_l[..., 0], np.zeros_like(u_l[..., 0])], axis=-1)
    for i in range(q):
        h0 = np.sum(p[..., i, :] ** 2, axis=-1) - D2
        A[..., i, 0, :] = p[..., i, :]
        b[..., i, 0] = np.sum(p[..., i, :] * vl, axis=-1) - 0.5 * alpha * h0
        col = 1
        for j in range(q):
            if j == i:
                continue
            dp = p[..., i, :] - p[..., j, :]
            h = np.sum(dp * dp, axis=-1) - D2
            A[..., i, col, :] = dp
            b[..., i, col] = -0.25 * alpha * h
            col += 1
    V, active = solve_qp2(V0, A, b)
    # back to (v, w): (v, d w) = R(beta) V
    v = cb * V[..., 0] - sb * V[..., 1]
    w = (sb * V[..., 0] + cb * V[..., 1]) / d
    u = np.where(active[..., None], np.stack([v, w], axis=-1), u_f)
    return u, active
