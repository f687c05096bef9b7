"""Starting an estimate from the sightings alone: no range, no relative heading, no truth.

At the first sighting of a pair only one angle is known: ``psi`` when the leader saw the
follower, ``eta = psi + beta + pi`` when the follower saw the leader (:mod:`omniform.models.bearings`).
The range ``rho`` is unknown, and so is the relative heading ``beta``: the belief that starts
the filter must cover every range of the workspace and every heading. Such a belief is far
from Gaussian, and an EKF started from one broad Gaussian linearises at a wrong point and stays
there. :class:`SightingPrior` is that belief, with two faces:

* :meth:`SightingPrior.gaussians` — a bank of narrow Gaussians on a grid of ranges
  (log-spaced, each with a relative spread) and relative headings, equally weighted; the
  Gaussian filters carry one hypothesis per grid point and weight them by their innovations
  (a Gaussian-sum filter, Alspach & Sorenson, IEEE T-AC 17(4), 1972): wrong hypotheses lose
  their weight, right ones converge, and the mixture's moments are an honest estimate
  throughout;
* :meth:`SightingPrior.sample` — the same belief as particles (log-uniform range, uniform
  heading), for the particle filter.

The measured angle enters with its noise ``sigma``; ``psi`` then follows from ``eta`` and the
heading hypothesis, ``psi = eta - pi - beta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba as _nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..geometry import wrap_angle
from ..vmath import wrap as _wrap

__all__ = ["SightingPrior", "mixture_moments", "dead_reckon", "relative_to", "compose", "TeamSolution", "solve_team"]


@dataclass(frozen=True)
class SightingPrior:
    """The belief on ``s = (rho, psi, beta)`` after one sighting and nothing else.

    Attributes
    ----------
    z : float
        The measured bearing, rad.
    leader_observes : bool
        ``True``: the leader saw the follower (``z = psi``); ``False``: the follower saw the
        leader (``z = psi + beta + pi``).
    sigma : float
        Standard deviation of the bearing, rad.
    range_min, range_max : float
        The ranges the belief covers, m.
    ranges : int
        Range hypotheses of the Gaussian bank (log-spaced over ``[range_min, range_max]``).
    headings : int
        Relative-heading hypotheses of the bank (evenly spaced over the circle).
    range_spread : float
        Standard deviation of each range hypothesis relative to its range; by default half the
        log-spacing, so that neighbouring hypotheses overlap at one standard deviation.
    """

    z: float
    leader_observes: bool
    sigma: float
    range_min: float = 0.3
    range_max: float = 8.0
    ranges: int = 6
    headings: int = 8
    range_spread: float | None = None

    def __post_init__(self):
        if not (0 < self.range_min < self.range_max):
            raise ValueError(f"the sighting prior needs 0 < range_min < range_max, got {self.range_min}, {self.range_max}")
        if self.ranges < 1 or self.headings < 1:
            raise ValueError("the sighting prior needs at least one range and one heading hypothesis")

    @property
    def spread(self) -> float:
        if self.range_spread is not None:
            return float(self.range_spread)
        if self.ranges == 1:
            return 0.5
        step = np.log(self.range_max / self.range_min) / (self.ranges - 1)
        return float(np.expm1(step) / 2.0)

    def gaussians(self):
        """The bank: ``(s, P, logw)`` of shapes (H, 3), (H, 3, 3), (H,), ``H = ranges * headings``."""
        r = np.geomspace(self.range_min, self.range_max, self.ranges) if self.ranges > 1 \
            else np.array([np.sqrt(self.range_min * self.range_max)])
        width = 2 * np.pi / self.headings
        beta = wrap_angle(-np.pi + width * (np.arange(self.headings) + 0.5))
        R, B = np.meshgrid(r, beta, indexing="ij")
        R, B = R.ravel(), B.ravel()
        H = R.size
        sb2 = (width / 2.0) ** 2
        sz2 = self.sigma**2
        s = np.empty((H, 3))
        P = np.zeros((H, 3, 3))
        s[:, 0], s[:, 2] = R, B
        P[:, 0, 0] = (self.spread * R) ** 2
        P[:, 2, 2] = sb2
        if self.leader_observes:
            s[:, 1] = self.z
            P[:, 1, 1] = sz2
        else:  # psi = z - pi - beta
            s[:, 1] = wrap_angle(self.z - np.pi - B)
            P[:, 1, 1] = sz2 + sb2
            P[:, 1, 2] = P[:, 2, 1] = -sb2
        return s, P, np.full(H, -np.log(H))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` particles (n, 3) of the belief: log-uniform range, uniform heading."""
        rho = np.exp(rng.uniform(np.log(self.range_min), np.log(self.range_max), n))
        beta = rng.uniform(-np.pi, np.pi, n)
        z = self.z + self.sigma * rng.standard_normal(n)
        psi = z if self.leader_observes else z - np.pi - beta
        return np.stack([rho, wrap_angle(psi), wrap_angle(beta)], axis=-1)


def mixture_moments(s, P, logw):
    """Mean and covariance of a Gaussian mixture over its last batch axis.

    Angles (components 1, 2) are averaged on the circle: residuals about the circular mean
    (the direction of the weighted resultant, which moves continuously with the weights) are
    wrapped before they are weighted, so a mixture straddling ``+-pi`` has the right mean.

    Parameters
    ----------
    s : ndarray, shape (..., H, 3)
    P : ndarray, shape (..., H, 3, 3)
    logw : ndarray, shape (..., H)
        Log-weights (not necessarily normalised).

    Returns
    -------
    mean : ndarray, shape (..., 3)
    cov : ndarray, shape (..., 3, 3)
    w : ndarray, shape (..., H)
        The normalised weights.
    """
    s = np.asarray(s, dtype=float)
    lw = np.asarray(logw, dtype=float)
    w = np.exp(lw - lw.max(axis=-1, keepdims=True))
    w /= w.sum(axis=-1, keepdims=True)
    best = np.take_along_axis(s, np.argmax(w, axis=-1)[..., None, None], axis=-2).copy()  # (..., 1, 3)
    ang = s[..., 1:]
    best[..., 0, 1:] = np.arctan2((w[..., None] * np.sin(ang)).sum(-2), (w[..., None] * np.cos(ang)).sum(-2))
    d = s - best
    d[..., 1:] = wrap_angle(d[..., 1:])
    dm = (w[..., None, :] @ d)[..., 0, :]
    mean = best[..., 0, :] + dm
    r = d - dm[..., None, :]
    cov = (w[..., None, :] @ np.asarray(P, dtype=float).reshape(P.shape[:-2] + (9,))).reshape(
        w.shape[:-1] + (3, 3)) + np.swapaxes(r * w[..., None], -1, -2) @ r
    mean[..., 1:] = wrap_angle(mean[..., 1:])
    return mean, cov, w


# ---------------------------------------------------------------------------- the team at once
def dead_reckon(t, u):
    """Poses of a unicycle from ``(0, 0, 0)`` at ``t[0]`` under inputs held over each step.

    Parameters
    ----------
    t : ndarray, shape (T,)
    u : ndarray, shape (T - 1, 2)
        ``(v, omega)`` over ``[t[k], t[k+1])``.

    Returns
    -------
    ndarray, shape (T, 3)
        ``(x, y, theta)``; each step moves along the chord at the mid-step heading, which is
        exact to third order in the step.
    """
    dt = np.diff(np.asarray(t, dtype=float))
    v, w = u[:, 0], u[:, 1]
    th = np.concatenate([[0.0], np.cumsum(w * dt)])
    mid = th[:-1] + 0.5 * w * dt
    x = np.concatenate([[0.0], np.cumsum(v * dt * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(v * dt * np.sin(mid))])
    return np.stack([x, y, th], axis=-1)


def relative_to(poses, ref):
    """``ref^-1 (+) poses``: poses (..., 3) expressed in the frame of the pose(s) ``ref``
    (broadcast against ``poses``)."""
    ref = np.asarray(ref, dtype=float)
    c, s = np.cos(ref[..., 2]), np.sin(ref[..., 2])
    dx, dy = poses[..., 0] - ref[..., 0], poses[..., 1] - ref[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - ref[..., 2]], axis=-1)


def compose(T, D):
    """``T (+) D`` for poses ``T`` (..., 3) and increments ``D`` (..., 3), and ``d/dT``."""
    c, s = np.cos(T[..., 2]), np.sin(T[..., 2])
    x = T[..., 0] + c * D[..., 0] - s * D[..., 1]
    y = T[..., 1] + s * D[..., 0] + c * D[..., 1]
    W = np.stack([x, y, T[..., 2] + D[..., 2]], axis=-1)
    z, o = np.zeros_like(c), np.ones_like(c)
    J = np.stack([np.stack([o, z, -s * D[..., 0] - c * D[..., 1]], -1),
                  np.stack([z, o, c * D[..., 0] - s * D[..., 1]], -1),
                  np.stack([z, z, o], -1)], axis=-2)
    return W, J


@dataclass(frozen=True)
class TeamSolution:
    """The team's poses at one time from a window of sightings and inputs.

    Attributes
    ----------
    robots : tuple of int
        Robots solved for; the first is the anchor (the frame's origin).
    t : float
        Time of the poses, s (the window's end).
    poses : ndarray, shape (R, 3)
        ``(x, y, theta)`` in the anchor's frame at ``t``.
    cov : ndarray, shape (3R, 3R)
        Their covariance (zero for the anchor), scaled by the residuals' variance factor.
    cost : float
        Robust cost of the solution.
    runner_up : float
        Cost of the best distinct local minimum (``inf`` if none was found).
    variance_factor : float
        Residual variance over ``sigma**2`` (at least 1).
    sightings : int
        Sightings in the window.
    accepted : bool
        Unique and well determined (see :func:`solve_team`).
    reason : str
        Why not accepted ("" if accepted).
    """

    robots: tuple
    t: float
    poses: np.ndarray
    cov: np.ndarray
    cost: float
    runner_up: float
    variance_factor: float
    sightings: int
    accepted: bool
    reason: str = ""

    def range_sigma(self):
        """``(rho, sigma_rho)`` of every pair of robots, arrays (R, R)."""
        R = len(self.robots)
        rho = np.zeros((R, R))
        sig = np.zeros((R, R))
        for i in range(R):
            for j in range(R):
                if i == j:
                    continue
                d = self.poses[j, :2] - self.poses[i, :2]
                r = float(np.hypot(*d))
                g = np.zeros(3 * R)
                g[3 * j:3 * j + 2] = d / r
                g[3 * i:3 * i + 2] = -d / r
                rho[i, j], sig[i, j] = r, float(np.sqrt(max(g @ self.cov @ g, 0.0)))
        return rho, sig


def _window_tracks(timeline, robots, k0, k1):
    """Dead-reckoned increments of each robot relative to its pose at ``t[k1]``, (R, k1-k0+1, 3)."""
    t = timeline.t[k0:k1 + 1]
    out = []
    for r in robots:
        Q = dead_reckon(t, timeline.u[r][k0:k1])
        out.append(relative_to(Q, Q[-1]))
    return np.stack(out)


@_nb.njit(cache=True, fastmath=False)
def _team_residuals(T, a, b, Da, Db, z, sigma, f, J, with_jacobian):
    """Residuals ``wrap(z - bearing) / sigma`` of the sightings of :func:`solve_team` and, if
    asked, their Jacobian (n, 3R) in the poses ``T`` (R, 3): each robot's pose at a sighting is
    ``T (+) D`` (:func:`compose`)."""
    n = z.shape[0]
    if with_jacobian:
        J[:, :] = 0.0
    for i in range(n):
        ta, tb = T[a[i]], T[b[i]]
        ca, sa = math.cos(ta[2]), math.sin(ta[2])
        cb, sb = math.cos(tb[2]), math.sin(tb[2])
        dxa, dya = Da[i, 0], Da[i, 1]
        dxb, dyb = Db[i, 0], Db[i, 1]
        xa = ta[0] + ca * dxa - sa * dya
        ya = ta[1] + sa * dxa + ca * dya
        pha = ta[2] + Da[i, 2]
        xb = tb[0] + cb * dxb - sb * dyb
        yb = tb[1] + sb * dxb + cb * dyb
        dx, dy = xb - xa, yb - ya
        h = math.atan2(dy, dx) - pha
        r = _wrap(z[i] - h)
        f[i] = r / sigma
        if with_jacobian:
            qq = dx * dx + dy * dy
            ga0, ga1 = dy / qq, -dx / qq  # d h / d (xa, ya); d h / d pha = -1
            gb0, gb1 = -dy / qq, dx / qq
            ia, ib = 3 * a[i], 3 * b[i]
            # d world / d T: rows (1, 0, -s dx - c dy), (0, 1, c dx - s dy), (0, 0, 1)
            J[i, ia] += -ga0 / sigma
            J[i, ia + 1] += -ga1 / sigma
            J[i, ia + 2] += -(ga0 * (-sa * dxa - ca * dya) + ga1 * (ca * dxa - sa * dya) - 1.0) / sigma
            J[i, ib] += -gb0 / sigma
            J[i, ib + 1] += -gb1 / sigma
            J[i, ib + 2] += -(gb0 * (-sb * dxb - cb * dyb) + gb1 * (cb * dxb - sb * dyb)) / sigma


@_nb.njit(cache=True, fastmath=False)
def _soft_l1_cost(f, c):
    tot = 0.0
    for i in range(f.shape[0]):
        z = (f[i] / c) ** 2
        tot += 2.0 * (math.sqrt(1.0 + z) - 1.0)
    return 0.5 * c * c * tot


@_nb.njit(cache=True, fastmath=False)
def _spd_solve(M, r):
    """``M^-1 r`` for a symmetric positive definite ``M`` by Cholesky's factorisation (``M`` is
    overwritten by its factor); all NaN when a pivot is not positive. Small systems: written out
    rather than numba's ``np.linalg.solve``, whose LAPACK binding alone takes seconds to
    compile."""
    m = M.shape[0]
    x = r.copy()
    for j in range(m):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > 0.0:
            x[:] = np.nan
            return x
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, m):
            e = M[i, j]
            for k in range(j):
                e -= M[i, k] * M[j, k]
            M[i, j] = e / d
    for i in range(m):  # L y = r
        e = x[i]
        for k in range(i):
            e -= M[i, k] * x[k]
        x[i] = e / M[i, i]
    for i in range(m - 1, -1, -1):  # L^T x = y
        e = x[i]
        for k in range(i + 1, m):
            e -= M[k, i] * x[k]
        x[i] = e / M[i, i]
    return x


@_nb.njit(cache=True, fastmath=False)
def _team_lm(T, a, b, Da, Db, z, sigma, c, max_iter, f, J):
    """Levenberg-Marquardt on the soft-L1 cost (scale ``c``, as ``scipy.optimize.least_squares``'s
    ``soft_l1`` with ``f_scale = c``) of :func:`_team_residuals` over the poses ``T[1:]`` (the
    first robot is the anchor); iteratively reweighted normal equations. ``T`` is updated in
    place; returns the cost."""
    R = T.shape[0]
    m = 3 * (R - 1)
    n = z.shape[0]
    _team_residuals(T, a, b, Da, Db, z, sigma, f, J, True)
    cost = _soft_l1_cost(f, c)
    lam = 1e-3
    Tn = T.copy()
    fn = np.empty(n)
    for _ in range(max_iter):
        A = np.zeros((m, m))
        g = np.zeros(m)
        for i in range(n):
            w = 1.0 / math.sqrt(1.0 + (f[i] / c) ** 2)
            for p in range(m):
                jp = J[i, 3 + p]
                if jp == 0.0:
                    continue
                g[p] += w * jp * f[i]
                for q in range(m):
                    A[p, q] += w * jp * J[i, 3 + q]
        improved = False
        for _try in range(10):
            M = A.copy()
            for p in range(m):
                M[p, p] += lam * (A[p, p] + 1e-9)
            # the damped normal equations are positive definite (lam > 0); a step that
            # rounding leaves without one (NaN) is refused below like a step that costs more
            step = _spd_solve(M, -g)
            for r in range(1, R):
                for k in range(3):
                    Tn[r, k] = T[r, k] + step[3 * (r - 1) + k]
            _team_residuals(Tn, a, b, Da, Db, z, sigma, fn, J, False)
            new = _soft_l1_cost(fn, c)
            if new < cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            break
        rel = (cost - new) / max(cost, 1e-300)
        T[:, :] = Tn
        cost = new
        lam = max(lam / 3.0, 1e-9)
        _team_residuals(T, a, b, Da, Db, z, sigma, f, J, True)
        if rel < 1e-10:
            break
    return cost


def solve_team(timeline, robots, t0: float, t1: float, sigma: float, starts: int = 40,
               rng: np.random.Generator | None = None, guesses=(), range_max: float = 8.0,
               accept_rel: float = 0.15, accept_abs: float = 0.25, margin: float = 25.0,
               loss_scale: float = 3.0) -> TeamSolution:
    """The relative poses of a team at ``t1`` from the sightings in ``[t0, t1]`` alone.

    Over a short window the inputs are taken as exact: each robot's path is its dead-reckoned
    track, rigidly placed by its unknown pose at ``t1``; the first robot is the anchor. The
    unknown poses minimise a robust (soft-L1) sum of the bearing residuals of every sighting
    in the window, from ``starts`` random starts and the given ``guesses`` (a bearing-only
    problem has local minima: mirror images, wrong scales). Bearings alone fix the shape of the
    team; its scale comes from the motion, so the solution is accepted only when it is

    * unique: the best distinct minimum (ranges differing by more than 10 %) costs at least
      ``margin`` more (in units of ``sigma**2 / 2``, as the cost), and
    * well determined: every range's standard deviation (Laplace approximation, scaled by the
      residuals' variance factor) is below ``max(accept_abs, accept_rel * rho)``.

    Parameters
    ----------
    timeline : Timeline
    robots : sequence of int
    t0, t1 : float
        The window, s.
    sigma : float
        Bearing standard deviation, rad.
    starts : int
        Random starts.
    rng : np.random.Generator, optional
    guesses : sequence of ndarray (R, 3)
        Further starts, e.g. the previous window's solution.
    range_max : float
        Random starts place the robots within this distance of the anchor, m.
    accept_rel, accept_abs, margin, loss_scale : float
        Acceptance thresholds and the robust loss's scale (in ``sigma``).

    Returns
    -------
    TeamSolution
    """
    rng = np.random.default_rng(0) if rng is None else rng
    robots = tuple(int(r) for r in robots)
    R = len(robots)
    t = timeline.t
    k0 = int(np.searchsorted(t, t0, side="left"))
    k1 = int(np.searchsorted(t, t1, side="right")) - 1
    sg = timeline.sightings
    q0, q1 = int(timeline.first[k0]), int(timeline.first[k1 + 1])
    col = {r: i for i, r in enumerate(robots)}
    sel = [q for q in range(q0, q1) if int(sg.observer[q]) in col and int(sg.target[q]) in col]
    n = len(sel)
    empty = TeamSolution(robots, float(t[k1]), np.zeros((R, 3)), np.zeros((3 * R, 3 * R)), np.inf, np.inf, 1.0, n,
                         False, "")
    if n < 3 * (R - 1) + 1:
        return replace(empty, reason=f"{n} sightings for {3 * (R - 1)} unknowns")
    ks = np.searchsorted(t, sg.t[sel]) - k0
    a = np.array([col[int(sg.observer[q])] for q in sel], dtype=np.int64)
    b = np.array([col[int(sg.target[q])] for q in sel], dtype=np.int64)
    z = np.ascontiguousarray(sg.bearing[sel])
    D = _window_tracks(timeline, robots, k0, k1)  # (R, K, 3)
    Da, Db = np.ascontiguousarray(D[a, ks]), np.ascontiguousarray(D[b, ks])

    def unpack(p):
        T = np.zeros((R, 3))
        T[1:] = p.reshape(R - 1, 3)
        return T

    f_buf = np.empty(n)
    J_buf = np.empty((n, 3 * R))

    def fun(p):
        _team_residuals(unpack(p), a, b, Da, Db, z, sigma, f_buf, J_buf, False)
        return f_buf.copy()

    def jac(p):
        _team_residuals(unpack(p), a, b, Da, Db, z, sigma, f_buf, J_buf, True)
        return J_buf[:, 3:].copy()

    p0s = [np.asarray(g, dtype=float)[1:].ravel() for g in guesses]
    for _ in range(starts):
        ang = rng.uniform(-np.pi, np.pi, R - 1)
        rad = range_max * np.sqrt(rng.uniform(0.0, 1.0, R - 1))
        p0s.append(np.stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-np.pi, np.pi, R - 1)], -1).ravel())
    sols = []
    for p0 in p0s:
        T = unpack(p0)
        cost = _team_lm(T, a, b, Da, Db, z, sigma, loss_scale, 200, f_buf, J_buf)
        T[:, 2] = wrap_angle(T[:, 2])
        sols.append((float(cost), T))
    sols.sort(key=lambda c: c[0])
    cost, T = sols[0]

    def ranges(T):
        d = T[:, None, :2] - T[None, :, :2]
        return np.hypot(d[..., 0], d[..., 1])[np.triu_indices(R, 1)]

    r_best = ranges(T)
    runner = np.inf
    for c, T2 in sols[1:]:
        if np.max(np.abs(ranges(T2) - r_best) / np.maximum(r_best, 1e-9)) > 0.1:
            runner = c
            break
    # Laplace approximation with the robust weights (IRLS) at the solution
    f = fun(T[1:].ravel())
    w = 1.0 / np.sqrt(1.0 + (f / loss_scale) ** 2)  # soft-L1 weights
    J = jac(T[1:].ravel())
    vf = max(1.0, float(np.sum(w * f * f)) / max(n - 3 * (R - 1), 1))
    Hs = J.T @ (J * w[:, None])
    cov = np.zeros((3 * R, 3 * R))
    try:
        cov[3:, 3:] = vf * np.linalg.inv(Hs)
    except np.linalg.LinAlgError:
        return replace(empty, poses=T, cost=cost, runner_up=runner, reason="singular information (unobservable)")
    sol = TeamSolution(robots, float(t[k1]), T, cov, cost, runner, vf, n, False)
    rho, sig = sol.range_sigma()
    iu = np.triu_indices(R, 1)
    worst = np.max(sig[iu] / np.maximum(accept_abs, accept_rel * rho[iu]))
    if not np.all(np.isfinite(sig[iu])) or worst > 1.0:
        return replace(sol, reason=f"not well determined (a range's sigma is {worst:.2f} x its allowance)")
    if runner - cost < margin:
        return replace(sol, reason=f"not unique (a distinct solution costs only {runner - cost:.1f} more)")
    return replace(sol, accepted=True)
