"""Maximum a posteriori over a whole recording: every robot's path from every sighting and input.

A causal filter sees each sighting once, at its stamp; offline, a recording can be explained as
a whole. This module builds the factor graph of a team over a window of its recording and
solves it with GTSAM (F. Dellaert and GTSAM contributors, https://gtsam.org; Levenberg-
Marquardt on the sparse problem, marginal covariances from its Bayes tree):

* a ``Pose2`` variable per robot at every clock time where it sees or is seen, and at knots
  every ``knot`` seconds in between;
* between consecutive variables of a robot, a ``BetweenFactorPose2``: the dead-reckoned
  increment of its corrected inputs (:func:`odometry_increment`) with the covariance of white
  input noise of the robot's density, propagated along the path (:func:`odometry_increment`);
* for every sighting a ``BearingFactorPose2`` from the observer's to the target's variable,
  with a robust (Huber) noise model so that a gross misdetection is down-weighted, not fitted;
* one prior on the anchor robot's first variable: bearings and inputs say nothing about where
  the team is in the world, only about its relative geometry, which is what is reported.

The result gives the poses at any time of the window (a variable's pose composed with the
dead-reckoned increment to that time) and the joint marginal covariance of all robots at the
knots, hence each pair's range and its standard deviation. The causal estimators use the same
graph over their first window to start (:func:`omniform.estimation.network.run_network`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import wrap_angle
from .initialization import compose, dead_reckon, relative_to
from .team_poses import network_from_team, polar_from_poses

__all__ = ["PoseGraphError", "ODOMETRY_FLOOR", "SmootherOptions", "odometry_increment", "odometry_increments", "PoseGraphSolution", "solve_pose_graph", "smooth_recording"]


#: Variance added to every odometry factor (0.1 mm and 0.1 mrad standard deviation): two
#: variables of a robot a millisecond apart would otherwise carry information so large that
#: the linear systems become too poorly conditioned to solve.
ODOMETRY_FLOOR = 1e-8


class PoseGraphError(ValueError):
    """The pose graph cannot be solved (a robot unconnected to the others, a degenerate system)."""


@dataclass(frozen=True)
class SmootherOptions:
    """Options of the pose graph.

    Attributes
    ----------
    knot : float
        Longest interval between two variables of a robot, s.
    huber : float
        Huber threshold of the bearing factors, in standard deviations (0: plain Gaussian).
    max_iterations : int
        Levenberg-Marquardt iterations.
    marginals_every : float
        Period of the joint marginal covariances reported, s.
    anchor_sigma : float
        Standard deviation of the prior that fixes the anchor's first pose (m and rad).
    """

    knot: float = 1.0
    huber: float = 2.0
    max_iterations: int = 100
    marginals_every: float = 1.0
    anchor_sigma: float = 1e-3


def odometry_increment(t, u, noise_v: float, noise_w: float, noise_lateral: float = 0.0):
    """Pose increment over held inputs and its covariance in the end pose's body frame.

    Parameters
    ----------
    t : ndarray, shape (K + 1,)
        Clock times of the segment.
    u : ndarray, shape (K, 2)
        Mean ``(v, omega)`` over each step.
    noise_v, noise_w : float
        Input noise densities, m/sqrt(s) and rad/sqrt(s).
    noise_lateral : float
        Side-slip density, m/sqrt(s).

    Returns
    -------
    delta : ndarray, shape (3,)
        End pose in the start pose's frame.
    cov : ndarray, shape (3, 3)
        Covariance of the end pose's error in its own body frame (GTSAM's ``Pose2`` tangent
        ``(x, y, theta)``), from first-order propagation: a velocity error at step ``k``
        moves the end along the heading of step ``k``; a turn-rate error rotates the rest of
        the path about the robot's position at step ``k``.
    """
    Q = dead_reckon(t, u)
    dt = np.diff(t)
    end = Q[-1]
    mid = Q[:-1, 2] + 0.5 * u[:, 1] * dt
    c, s = np.cos(mid), np.sin(mid)
    lever = end[:2] - Q[:-1, :2]  # rotation about each step's start
    # columns of the sensitivity of the end pose to (dv_k dt, dw_k dt)
    gv = np.stack([c, s, np.zeros_like(c)], axis=-1)
    gl = np.stack([-s, c, np.zeros_like(c)], axis=-1)
    gw = np.stack([-lever[:, 1], lever[:, 0], np.ones_like(c)], axis=-1)
    cov = (gv.T * (noise_v**2 * dt)) @ gv + (gw.T * (noise_w**2 * dt)) @ gw + (gl.T * (noise_lateral**2 * dt)) @ gl
    # express in the end pose's body frame (the start frame is that of Q's origin)
    ce, se = np.cos(end[2]), np.sin(end[2])
    A = np.array([[ce, se, 0.0], [-se, ce, 0.0], [0.0, 0.0, 1.0]])
    return end, A @ cov @ A.T + ODOMETRY_FLOOR * np.eye(3)


def odometry_increments(t, u, nodes, noise_v: float, noise_w: float, noise_lateral: float = 0.0):
    """:func:`odometry_increment` of every segment ``[nodes[j], nodes[j+1]]`` of one track at once.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Clock times.
    u : ndarray, shape (T - 1, 2)
        Mean inputs over each step.
    nodes : ndarray of int, shape (S + 1,)
        Increasing clock indices.

    Returns
    -------
    delta : ndarray, shape (S, 3)
    cov : ndarray, shape (S, 3, 3)

    The sums over each segment's steps are differences of prefix sums over the whole track:
    with ``Q`` the dead-reckoned poses, ``g_k = (cos m_k, sin m_k)`` the step directions and
    ``p_k`` the step starts, the lever arm of a turn-rate error is ``p_end - p_k``, whose outer
    products expand into sums of ``dt``, ``dt p_k`` and ``dt p_k p_k^T``.
    """
    nodes = np.asarray(nodes, dtype=np.int64)
    k0, k1 = int(nodes[0]), int(nodes[-1])
    tt = np.asarray(t[k0:k1 + 1], dtype=float)
    uu = np.asarray(u[k0:k1], dtype=float)
    Q = dead_reckon(tt, uu)
    nd = nodes - k0
    a, b = nd[:-1], nd[1:]
    dt = np.diff(tt)
    mid = Q[:-1, 2] + 0.5 * uu[:, 1] * dt
    c, s = np.cos(mid), np.sin(mid)
    px, py = Q[:-1, 0], Q[:-1, 1]

    def csum(x):
        return np.concatenate([[0.0], np.cumsum(x)])

    def seg(x):
        C = csum(x)
        return C[b] - C[a]

    sv, sw, sl = noise_v**2, noise_w**2, noise_lateral**2
    D = seg(dt)
    # velocity and side-slip terms: directions (c, s) and (-s, c)
    cc, cs, ss = seg(dt * c * c), seg(dt * c * s), seg(dt * s * s)
    Sxx = sv * cc + sl * ss
    Sxy = sv * cs - sl * cs
    Syy = sv * ss + sl * cc
    # turn-rate term: g = (-(Yb - y_k), Xb - x_k, 1)
    Xb, Yb = Q[b, 0], Q[b, 1]
    Sx, Sy = seg(dt * px), seg(dt * py)
    Sxx_p, Sxy_p, Syy_p = seg(dt * px * px), seg(dt * px * py), seg(dt * py * py)
    lyy = Yb * Yb * D - 2 * Yb * Sy + Syy_p  # sum dt (Yb - y)^2
    lxx = Xb * Xb * D - 2 * Xb * Sx + Sxx_p
    lxy = Xb * Yb * D - Xb * Sy - Yb * Sx + Sxy_p  # sum dt (Xb - x)(Yb - y)
    ly = Yb * D - Sy
    lx = Xb * D - Sx
    S = len(a)
    cov = np.zeros((S, 3, 3))
    cov[:, 0, 0] = Sxx + sw * lyy
    cov[:, 0, 1] = cov[:, 1, 0] = Sxy - sw * lxy
    cov[:, 1, 1] = Syy + sw * lxx
    cov[:, 0, 2] = cov[:, 2, 0] = -sw * ly
    cov[:, 1, 2] = cov[:, 2, 1] = sw * lx
    cov[:, 2, 2] = sw * D
    # world axes -> the end pose's body frame; the increment in the start pose's frame
    th = Q[b, 2]
    ce, se = np.cos(th), np.sin(th)
    A = np.zeros((S, 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1], A[:, 2, 2] = ce, se, -se, ce, 1.0
    cov = A @ cov @ np.swapaxes(A, -1, -2) + ODOMETRY_FLOOR * np.eye(3)
    return relative_to(Q[b], Q[a]), cov


@dataclass(frozen=True)
class PoseGraphSolution:
    """Solved poses of a team over a window.

    Attributes
    ----------
    robots : tuple of int
    nodes : dict of int to ndarray of int
        Clock indices of each robot's variables.
    poses : dict of int to ndarray, shape (n, 3)
        Their poses, world frame.
    marginal_t : ndarray, shape (M,)
        Times of the joint marginals, s.
    marginal_cov : ndarray, shape (M, 3R, 3R)
        Joint covariance of all robots' poses at those times (body-frame tangents).
    marginal_poses : ndarray, shape (M, R, 3)
        The poses there.
    error_before, error_after : float
        Graph error at the initial values and at the solution.
    iterations : int
    factors : int
    """

    robots: tuple
    nodes: dict
    poses: dict
    marginal_t: np.ndarray
    marginal_cov: np.ndarray
    marginal_poses: np.ndarray
    error_before: float
    error_after: float
    iterations: int
    factors: int
    timeline: object = None

    def poses_at(self, robot: int, t) -> np.ndarray:
        """Poses (n, 3) of ``robot`` at times ``t``: the variable before each time composed with
        the dead-reckoned increment from it."""
        tl = self.timeline
        t = np.atleast_1d(np.asarray(t, dtype=float))
        nodes = self.nodes[robot]
        k = np.clip(np.searchsorted(tl.t, t, side="right") - 1, nodes[0], nodes[-1])
        j = np.clip(np.searchsorted(nodes, k, side="right") - 1, 0, len(nodes) - 1)
        Q = dead_reckon(tl.t[nodes[0]:nodes[-1] + 1], tl.u[robot][nodes[0]:nodes[-1]])
        # dead-reckoned pose at t (inside step k) relative to that at the variable
        kk = np.clip(k - nodes[0], 0, len(Q) - 1)
        frac = np.clip(t - tl.t[np.clip(k, 0, tl.t.size - 1)], 0.0, None)
        ustep = tl.u[robot][np.clip(k, 0, tl.u[robot].shape[0] - 1)]
        Qt = Q[kk].copy()
        mid = Qt[:, 2] + 0.5 * ustep[:, 1] * frac
        Qt[:, 0] += ustep[:, 0] * frac * np.cos(mid)
        Qt[:, 1] += ustep[:, 0] * frac * np.sin(mid)
        Qt[:, 2] += ustep[:, 1] * frac
        out = np.empty((t.size, 3))
        for jj in np.unique(j):
            m = j == jj
            ref = Q[nodes[jj] - nodes[0]]
            D = relative_to(Qt[m], ref)
            W, _ = compose(np.broadcast_to(self.poses[robot][jj], D.shape), D)
            out[m] = W
        out[:, 2] = wrap_angle(out[:, 2])
        return out


def solve_pose_graph(timeline, robots, t0: float, t1: float, initial, sigma: float, noise,
                     options: SmootherOptions = SmootherOptions(), marginal_times=None,
                     progress=None) -> PoseGraphSolution:
    """Solve the pose graph of ``robots`` over ``[t0, t1]`` (see the module docstring).

    Parameters
    ----------
    timeline : Timeline
        The clock, inputs and sightings (:class:`omniform.estimation.asynchronous.Timeline`).
    robots : sequence of int
        The first is the anchor.
    t0, t1 : float
        The window, s.
    initial : callable
        ``initial(robot, t)`` -> world poses (n, 3) at clock times ``t``: the starting point.
    sigma : float
        Bearing standard deviation, rad.
    noise : callable
        ``noise(robot)`` -> :class:`~omniform.estimation.asynchronous.InputNoise`.
    options : SmootherOptions
    marginal_times : ndarray, optional
        Times of the joint marginals (default: every ``options.marginals_every`` s and ``t1``).

    Returns
    -------
    PoseGraphSolution
    """
    from ..optional import require

    gtsam = require("gtsam", what="the pose-graph smoother")
    robots = tuple(int(r) for r in robots)
    t = timeline.t
    k0 = int(np.searchsorted(t, t0, side="left"))
    k1 = int(np.searchsorted(t, t1, side="right")) - 1
    sg = timeline.sightings
    q0, q1 = int(timeline.first[k0]), int(timeline.first[k1 + 1])
    inside = set(robots)
    sel = np.array([q for q in range(q0, q1) if int(sg.observer[q]) in inside and int(sg.target[q]) in inside],
                   dtype=np.int64)
    ks = np.searchsorted(t, sg.t[sel]) if sel.size else np.zeros(0, dtype=np.int64)
    if marginal_times is None:
        marginal_times = np.append(np.arange(t[k0], t[k1], options.marginals_every), t[k1])
    mk = np.unique(np.clip(np.searchsorted(t, marginal_times, side="left"), k0, k1))
    knots = np.unique(np.clip(np.searchsorted(t, np.arange(t[k0], t[k1] + 1e-9, options.knot)), k0, k1))
    nodes = {}
    for r in robots:
        own = ks[(sg.observer[sel] == r) | (sg.target[sel] == r)] if sel.size else np.zeros(0, dtype=np.int64)
        nodes[r] = np.unique(np.concatenate([knots, own, mk, [k0, k1]])).astype(np.int64)

    # every robot must be tied to the anchor through sightings, or its place is undetermined
    linked = {robots[0]}
    pairs_seen = {(int(sg.observer[q]), int(sg.target[q])) for q in sel}
    grew = True
    while grew:
        grew = False
        for a, b in pairs_seen:
            if (a in linked) != (b in linked):
                linked |= {a, b}
                grew = True
    loose = [r for r in robots if r not in linked]
    if loose:
        raise PoseGraphError(f"robot(s) {loose} have no sightings tying them to robot {robots[0]} in "
                             f"[{t[k0]:.1f}, {t[k1]:.1f}] s")
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    base = {r: 1 + 10_000_000 * (i + 1) for i, r in enumerate(robots)}  # keys: robot block + node index

    def key(r, j):
        return base[r] + int(j)

    for r in robots:
        nd = nodes[r]
        P0 = np.asarray(initial(r, t[nd]), dtype=float)
        for j, p in enumerate(P0):
            values.insert(key(r, j), gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
        nz = noise(r)
        deltas, covs = odometry_increments(t, timeline.u[r], nd, nz.v, nz.omega, nz.lateral)
        for j in range(len(nd) - 1):
            graph.add(gtsam.BetweenFactorPose2(key(r, j), key(r, j + 1), gtsam.Pose2(*map(float, deltas[j])),
                                               gtsam.noiseModel.Gaussian.Covariance(covs[j])))
    bnoise = gtsam.noiseModel.Isotropic.Sigma(1, sigma)
    if options.huber > 0:
        bnoise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(options.huber), bnoise)
    for q, k in zip(sel, ks):
        a, b = int(sg.observer[q]), int(sg.target[q])
        ja = int(np.searchsorted(nodes[a], k))
        jb = int(np.searchsorted(nodes[b], k))
        graph.add(gtsam.BearingFactorPose2(key(a, ja), key(b, jb), gtsam.Rot2(float(sg.bearing[q])), bnoise))
    anchor = robots[0]
    graph.add(gtsam.PriorFactorPose2(key(anchor, 0), values.atPose2(key(anchor, 0)),
                                     gtsam.noiseModel.Isotropic.Sigma(3, options.anchor_sigma)))
    err0 = graph.error(values)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(options.max_iterations)
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = opt.optimize()
        err1 = graph.error(result)
        marg = gtsam.Marginals(graph, result)
    except RuntimeError as exc:  # GTSAM's IndeterminateLinearSystemException and kin
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PoseGraphError(f"the pose graph over [{t[k0]:.1f}, {t[k1]:.1f}] s cannot be solved: {first}") from None
    poses = {}
    for r in robots:
        arr = np.empty((len(nodes[r]), 3))
        for j in range(len(nodes[r])):
            p = result.atPose2(key(r, j))
            arr[j] = (p.x(), p.y(), p.theta())
        poses[r] = arr
    R = len(robots)
    mcov = np.empty((mk.size, 3 * R, 3 * R))
    mposes = np.empty((mk.size, R, 3))
    for m, k in enumerate(mk):
        keys = gtsam.KeyVector([key(r, int(np.searchsorted(nodes[r], k))) for r in robots])
        jm = marg.jointMarginalCovariance(keys)
        for i in range(R):
            for j in range(R):
                mcov[m, 3 * i:3 * i + 3, 3 * j:3 * j + 3] = jm.at(keys[i], keys[j])
        for i, r in enumerate(robots):
            mposes[m, i] = poses[r][int(np.searchsorted(nodes[r], k))]
        if progress is not None and m % 50 == 0:
            progress(m, mk.size)
    return PoseGraphSolution(robots=robots, nodes=nodes, poses=poses, marginal_t=t[mk], marginal_cov=mcov,
                             marginal_poses=mposes, error_before=float(err0), error_after=float(err1),
                             iterations=int(opt.iterations()), factors=int(graph.size()), timeline=timeline)


def smooth_recording(log, result, leader: int, robots=None, options=None, smoother: SmootherOptions = SmootherOptions(),
                     timeline=None, progress=None):
    """The pose graph of the whole recording, started from a filter's estimates.

    Parameters
    ----------
    log : EventLog
    result : PairwiseResult
        A formation-wide filter's estimates (:func:`omniform.estimation.network.run_formation`);
        the network of ``leader`` supplies the starting point: the leader's own dead-reckoned
        path, its followers placed relative to it by the estimates from the network's start on,
        and before that each robot's dead-reckoned track attached to its pose at the start.
    leader : int
        The anchor.
    robots : sequence of int, optional
        Robots in the graph (default: the leader and the followers of its network).
    options : AsyncOptions
        Inputs, noise and bearing model (the filter's; its input lag is the one the filter
        estimated if it was ``"auto"``).
    smoother : SmootherOptions
    timeline : Timeline, optional

    Returns
    -------
    (PairwiseResult, PoseGraphSolution)
        Every ordered pair of ``robots`` on the filter's record times, and the graph.
    """
    import time as _time

    from dataclasses import replace as _replace

    from .asynchronous import AsyncOptions, PairwiseResult, Timeline

    wall0 = _time.perf_counter()
    options = AsyncOptions() if options is None else options
    lag = (result.extra or {}).get("input_lag")
    if isinstance(options.input_lag, str):
        options = _replace(options, input_lag=float(lag) if lag is not None else 0.0)
    tl = Timeline.build(log, options) if timeline is None else timeline
    mine = [b for b, (i, _) in enumerate(result.pairs) if i == leader]
    followers = [result.pairs[b][1] for b in mine]
    robots = tuple([leader] + followers) if robots is None else tuple(int(r) for r in robots)
    t_start = (result.extra or {}).get("start")
    rec_t = result.t
    t0, t1 = float(tl.t[0]), float(tl.t[-1])
    # the leader's dead-reckoned path is the world frame of the starting point
    Q = {r: dead_reckon(tl.t, tl.u[r]) for r in robots}
    if t_start is None:  # the filter never started: dead reckoning only, robots side by side
        t_start = t0
    k_s = int(np.searchsorted(rec_t, t_start, side="left"))

    def world_at_records(r):
        """World poses of r at the record times from k_s on (the filter's estimate)."""
        Lw = _interp_pose(tl.t, Q[leader], rec_t[k_s:])
        if r == leader:
            return Lw
        b = mine[followers.index(r)]
        s = result.s[b, k_s:]
        node = np.stack([s[:, 0] * np.cos(s[:, 1]), s[:, 0] * np.sin(s[:, 1]), -s[:, 2]], -1)
        W, _ = compose(Lw, node)
        return W

    W_rec = {r: world_at_records(r) for r in robots}

    def initial(r, tt):
        tt = np.asarray(tt, dtype=float)
        # the record time at or before each query (the first from the start on), then the
        # robot's dead-reckoned motion from there
        j = np.clip(np.searchsorted(rec_t[k_s:], tt, side="right") - 1, 0, W_rec[r].shape[0] - 1)
        D = relative_to(_interp_pose(tl.t, Q[r], tt), _interp_pose(tl.t, Q[r], rec_t[k_s:][j]))
        W, _ = compose(W_rec[r][j], D)
        return W

    sol = solve_pose_graph(tl, robots, t0, t1, initial, options.bearing_sigma, options.noise_of, smoother,
                           progress=progress)
    # every ordered pair on the record grid
    pairs = [(i, j) for i in robots for j in robots if i != j]
    idx = {r: k for k, r in enumerate(robots)}
    poses = {r: sol.poses_at(r, rec_t) for r in robots}
    s = np.full((len(pairs), rec_t.size, 3), np.nan)
    P = np.full((len(pairs), rec_t.size, 3, 3), np.nan)
    mi = np.clip(np.searchsorted(sol.marginal_t, rec_t), 0, sol.marginal_t.size - 1)
    covs = {}
    for m in range(sol.marginal_t.size):
        for i in robots:
            covs[(m, i)] = network_from_team(sol.marginal_poses[m], sol.marginal_cov[m], idx[i],
                                             [idx[j] for j in robots if j != i])[1]
    for b, (i, j) in enumerate(pairs):
        si, _, _ = polar_from_poses(poses[i], poses[j])
        s[b] = si
        k = [jj for jj in robots if jj != i].index(j)
        P[b] = np.stack([covs[(m, i)][3 * k:3 * k + 3, 3 * k:3 * k + 3] for m in mi])
    inside = (rec_t >= t0) & (rec_t <= t1)
    s[:, ~inside] = np.nan
    stats = [{"sightings": 0, "gated": 0, "restarts": 0} for _ in pairs]
    res = PairwiseResult(pairs=pairs, t=rec_t, s=s, P=P, started=np.full(len(pairs), t0), stats=stats,
                         estimator="smoother", mode="smoother", wall_time_s=_time.perf_counter() - wall0,
                         extra={"input_lag": options.lag, "graph_error_before": sol.error_before,
                                "graph_error_after": sol.error_after, "iterations": sol.iterations,
                                "factors": sol.factors})
    return res, sol


def _interp_pose(t, Q, tq):
    """Poses ``Q`` (T, 3) given at ``t`` interpolated at ``tq`` (headings unwrapped, as dead
    reckoning gives them)."""
    tq = np.asarray(tq, dtype=float)
    return np.stack([np.interp(tq, t, Q[:, 0]), np.interp(tq, t, Q[:, 1]), np.interp(tq, t, Q[:, 2])], -1)
