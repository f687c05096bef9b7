"""The formation as a whole: one leader, all its followers, every sighting among them.

The paper's filter (Sec. III-E) treats each follower on its own: the leader's view of ``j`` and
``j``'s view of the leader inform ``s_j`` and nothing else. In a formation of more than two
robots the followers also see each other, and a sighting of ``k`` by ``j`` ties ``s_j`` to
``s_k``: the team's sightings make a rigid network whose shape bearings fix, and whose scale
the motion of every robot contributes to. This module is the same model, eq. (2) stacked over
the ``q`` followers (``s in R^{3q}``), with the full covariance:

* prediction: each block through eq. (2) with its follower's and the leader's inputs; the
  process noise is that of the inputs (:func:`~omniform.estimation.asynchronous.input_process_noise`),
  and the leader's input noise, common to every block, couples them;
* update: a sighting of node ``b`` by node ``a`` (the leader, or a follower) is
  ``z = bearing(node_pose(s_a), node_pose(s_b))`` (:mod:`omniform.models.bearings`), linearised
  about the estimate (EKF) or re-linearised at the posterior until it settles (iterated EKF,
  Bell & Cathey, IEEE T-AC 38(2), 1993); its innovation is wrapped and gated; Joseph update.

Starting it needs no truth: :func:`run_network` waits until the sightings since the first one
determine the team (the rigid multi-start solve of
:func:`~omniform.estimation.initialization.solve_team`, refined by the pose graph of
:mod:`omniform.estimation.smoother` over the same window, which models the inputs' noise and
gives the covariance), then starts every leader's network from that solution at the window's
end; until then each pair's estimate is the pairwise filter's (:func:`run_formation`).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple

import numpy as np

from ..geometry import wrap_angle
from ..models.bearings import bearing, bearing_jacobians, node_pose, node_pose_jacobian
from ..models.leader_follower import G_matrix, discrete_transition, discrete_transition_jacobian
from .asynchronous import AsyncOptions, PairwiseResult, Timeline, run_pairwise
from .initialization import compose, solve_team, _window_tracks
from .team_poses import network_from_team, polar_from_poses

__all__ = [
    "NetworkOptions", "polar_from_poses", "network_from_team", "network_predict", "network_update",
    "run_network", "run_formation",
]

#: Estimator kinds with a network (joint) form.
NETWORK_KINDS = ("ekf", "iekf")


@dataclass(frozen=True)
class NetworkOptions:
    """Options of the formation-wide filter and of how it starts.

    Attributes
    ----------
    iterations : int
        Measurement iterations (1: EKF; more: iterated EKF).
    init_after : float
        First attempt to start the team this long after its first sighting, s.
    init_every : float
        Then a new attempt every this many seconds, s; after twelve failed attempts the wait grows
        by a quarter of it per failure, up to ``init_every_max``.
    init_every_max : float
        Longest wait between two attempts, s.
    init_window : float
        Longest window of sightings an attempt uses (the most recent), s.
    init_starts : int
        Random starts of the first attempt (later attempts add a quarter as many to the
        previous solutions).
    accept_rel, accept_abs : float
        An attempt is accepted when every range's standard deviation is below
        ``max(accept_abs, accept_rel * rho)`` (and the solution is unique).
    inflate : float
        Factor on the starting covariance (a margin for what the window's model leaves out).
    reacquire_inflate : float
        A block whose sightings the gate refuses ``AsyncOptions.reacquire_after`` times in a row
        has its standard deviations multiplied by this (correlations kept).
    estimate_scale : bool
        Estimate each robot's input scales online as extra states of every network:
        ``(k_v, k_omega)`` per robot, the actual input ``k * u`` (on top of
        ``AsyncOptions.input_scale``), starting at 1.
    scale_prior : (float, float)
        Their standard deviations at the start.
    scale_walk : (float, float)
        Their random-walk densities, 1/sqrt(s).
    """

    iterations: int = 1
    init_after: float = 20.0
    init_every: float = 5.0
    init_every_max: float = 30.0
    init_window: float = 90.0
    init_starts: int = 40
    accept_rel: float = 0.35
    accept_abs: float = 0.5
    inflate: float = 2.0
    reacquire_inflate: float = 2.0
    estimate_scale: bool = False
    scale_prior: tuple = (0.05, 0.1)
    scale_walk: tuple = (0.0005, 0.001)


# ---------------------------------------------------------------------------- filter steps
def _block_diag_index(q):
    r = np.arange(3 * q)
    blk = r // 3
    rows, cols = np.meshgrid(r, r, indexing="ij")
    same = blk[:, None] == blk[None, :]
    return rows[same], cols[same]


def network_predict(x, P, active, uf, ul, dt, noise_f, noise_l, rho_floor=0.05):
    """Time update of networks through eq. (2) with input noise (see the module docstring).

    Parameters
    ----------
    x : ndarray, shape (N, q, 3)
    P : ndarray, shape (N, 3q, 3q)
    active : ndarray of bool, shape (N, q)
        Blocks in the network; the others keep zero rows and columns.
    uf : ndarray, shape (N, q, 2)
    ul : ndarray, shape (N, 2)
    dt : float
    noise_f : ndarray, shape (N, q, 2)
    noise_l : ndarray, shape (N, 2)
        Input noise densities ``(sigma_v, sigma_omega)``.

    Returns
    -------
    x, P : the prediction.
    """
    N, q, _ = x.shape
    ul_b = np.broadcast_to(ul[:, None, :], (N, q, 2))
    A = discrete_transition_jacobian(x, uf, ul_b, 0.0, dt)  # (N, q, 3, 3)
    G = G_matrix(x, 0.0)  # (N, q, 3, 4)
    xn = discrete_transition(x, uf, ul_b, 0.0, dt)
    xn[..., 1:] = wrap_angle(xn[..., 1:])
    xn[..., 0] = np.maximum(xn[..., 0], rho_floor)
    xn = np.where(active[..., None], xn, x)
    F = np.zeros((N, 3 * q, 3 * q))
    rows, cols = _block_diag_index(q)
    F[:, rows, cols] = A.reshape(N, -1)
    Gf = G[..., :2] * np.asarray(noise_f, dtype=float)[..., None, :]  # (N, q, 3, 2) scaled
    Qf = Gf @ np.swapaxes(Gf, -1, -2)  # (N, q, 3, 3)
    L = (G[..., 2:] * np.asarray(noise_l, dtype=float)[:, None, None, :]).reshape(N, 3 * q, 2)
    m = np.repeat(active, 3, axis=1).astype(float)
    L = L * m[..., None]
    Q = L @ np.swapaxes(L, -1, -2)
    Q[:, rows, cols] += (Qf * active[..., None, None]).reshape(N, -1)
    Pn = F @ P @ np.swapaxes(F, -1, -2) + dt * Q
    Pn = Pn * m[:, :, None] * m[:, None, :]
    return xn, 0.5 * (Pn + np.swapaxes(Pn, -1, -2))


def _measure(x, node_a, node_b):
    """Predicted bearing and its Jacobian row for nodes (``-1``: the leader), batched over N."""
    N, q, _ = x.shape
    n = np.arange(N)
    pa = np.where((node_a >= 0)[:, None], node_pose(x[n, np.maximum(node_a, 0)]), 0.0)
    pb = np.where((node_b >= 0)[:, None], node_pose(x[n, np.maximum(node_b, 0)]), 0.0)
    h = bearing(pa, pb)
    ga, gb = bearing_jacobians(pa, pb)
    H = np.zeros((N, q, 3))
    Ja = (ga[:, None, :] @ node_pose_jacobian(x[n, np.maximum(node_a, 0)]))[:, 0]
    Jb = (gb[:, None, :] @ node_pose_jacobian(x[n, np.maximum(node_b, 0)]))[:, 0]
    ia, ib = node_a >= 0, node_b >= 0
    H[n[ia], node_a[ia]] += Ja[ia]
    H[n[ib], node_b[ib]] += Jb[ib]
    return h, H.reshape(N, 3 * q)


def network_update(x, P, node_a, node_b, z, sigma, use, gate=None, iterations=1, rho_floor=0.05):
    """Update networks with the sighting ``z`` of node ``node_b`` by node ``node_a``.

    Parameters
    ----------
    x : ndarray, shape (N, q, 3)
    P : ndarray, shape (N, 3q, 3q)
    node_a, node_b : ndarray of int, shape (N,)
        Follower index per network, ``-1`` for the leader.
    z : float
        Bearing, rad.
    sigma : float
    use : ndarray of bool, shape (N,)
        Networks the sighting concerns.
    gate : float, optional
        NIS threshold (one degree of freedom).
    iterations : int
        1: EKF; more: iterated EKF.

    Returns
    -------
    x, P : posterior (unchanged where not used or refused)
    nis : ndarray, shape (N,)
    refused : ndarray of bool, shape (N,)
    """
    N, q, _ = x.shape
    x0 = x.reshape(N, 3 * q)
    xi = x0
    R = sigma * sigma
    h, H = _measure(x, node_a, node_b)
    nu0 = wrap_angle(z - h)
    S = np.einsum("ni,nij,nj->n", H, P, H) + R
    nis = nu0 * nu0 / S
    refused = use & (nis > gate) if gate is not None else np.zeros(N, dtype=bool)
    ok = use & ~refused
    for it in range(max(1, int(iterations))):
        if it:
            h, H = _measure(xi.reshape(N, q, 3), node_a, node_b)
            S = np.einsum("ni,nij,nj->n", H, P, H) + R
        PH = np.einsum("nij,nj->ni", P, H)
        K = PH / S[:, None]
        nu = wrap_angle(z - h) - np.einsum("ni,ni->n", H, _state_residual(x0 - xi, q))
        x_new = x0 + K * nu[:, None]
        step = np.abs(_state_residual(x_new - xi, q)).max(axis=1)
        xi = x_new
        if it and np.all(step[ok] < 1e-9):
            break
    I = np.eye(3 * q)
    IKH = I - K[:, :, None] * H[:, None, :]
    Pn = IKH @ P @ np.swapaxes(IKH, -1, -2) + R * K[:, :, None] * K[:, None, :]
    xn = xi.reshape(N, q, 3).copy()
    xn[..., 1:] = wrap_angle(xn[..., 1:])
    xn[..., 0] = np.maximum(xn[..., 0], rho_floor)
    x_out = np.where(ok[:, None, None], xn, x)
    P_out = np.where(ok[:, None, None], 0.5 * (Pn + np.swapaxes(Pn, -1, -2)), P)
    return x_out, P_out, nis, refused


def _state_residual(d, q):
    d = d.reshape(d.shape[0], q, 3).copy()
    d[..., 1:] = wrap_angle(d[..., 1:])
    return d.reshape(d.shape[0], 3 * q)


# ---------------------------------------------------------------------------- the run
def _rigid_initial(tl, robots, poses, t0, t1):
    """``initial(robot, t)`` of the pose graph over ``[t0, t1]``: each robot's dead-reckoned
    track placed rigidly by its pose ``poses[i]`` at the window's end (a rigid team solution)."""
    k0 = int(np.searchsorted(tl.t, t0, side="left"))
    k1 = int(np.searchsorted(tl.t, t1, side="right")) - 1
    D = _window_tracks(tl, robots, k0, k1)

    def initial(r, tt):
        i = robots.index(r)
        kk = np.searchsorted(tl.t, tt) - k0
        W, _ = compose(np.broadcast_to(poses[i], (len(kk), 3)), D[i, kk])
        return W

    return initial, k1


def _profile_lag(log, robots, t0, t1, poses, options: AsyncOptions):
    """The input lag that best explains the window's sightings (see ``AsyncOptions.input_lag``).

    For each candidate the window's inputs are shifted, the rigid solution is refined from
    ``poses`` and the pose graph solved; the candidate of least graph error wins, refined by
    the vertex of the parabola through it and its neighbours. Returns ``(lag, [(lag,
    error), ...])``.
    """
    from .smoother import PoseGraphError, SmootherOptions, solve_pose_graph

    win = log.window(max(t0 - 1.0, log.t_start), t1 + 1.0)
    errs = []
    cands = sorted(float(c) for c in options.lag_candidates)
    for lag in cands:
        o = replace(options, input_lag=lag)
        tl = Timeline.build(win, o)
        rig = solve_team(tl, robots, t0, t1, options.bearing_sigma, starts=0, guesses=[poses],
                         accept_rel=np.inf, accept_abs=np.inf)
        initial, k1 = _rigid_initial(tl, robots, rig.poses, t0, t1)
        try:
            pg = solve_pose_graph(tl, robots, t0, t1, initial, options.bearing_sigma, options.noise_of,
                                  SmootherOptions(), marginal_times=np.array([tl.t[k1]]))
            errs.append(pg.error_after)
        except PoseGraphError:
            errs.append(np.inf)
    e = np.array(errs)
    if not np.isfinite(e).any():
        return 0.0, [(c, None) for c in cands]
    k = int(np.argmin(e))
    lag = cands[k]
    if 0 < k < len(cands) - 1 and np.isfinite(e[k - 1:k + 2]).all():
        x = np.array(cands[k - 1:k + 2])
        a, b, _ = np.polyfit(x, e[k - 1:k + 2], 2)
        if a > 0:
            lag = float(np.clip(-b / (2 * a), x[0], x[2]))
    return float(lag), [(c, float(v) if np.isfinite(v) else None) for c, v in zip(cands, errs)]


def _team_start(log, tl, robots, options: AsyncOptions, net: NetworkOptions, rng):
    """First accepted team solution (rigid multi-start, then the pose graph), or None."""
    from .smoother import PoseGraphError, SmootherOptions, solve_pose_graph

    sg = tl.sightings
    everyone = list(robots)
    inside = np.isin(sg.observer, everyone) & np.isin(sg.target, everyone)
    if not inside.any():
        return None, []
    t_first = float(sg.t[inside][0])
    attempts = []
    guesses = ()
    lag = None
    failures = 0
    t_try = t_first + net.init_after
    while t_try <= tl.t[-1]:
        t0 = max(t_first, t_try - net.init_window)
        team = _largest_team(sg, everyone, t0, t_try)
        if len(team) < 2:
            t_try += net.init_every
            continue
        if guesses and len(guesses[0]) != len(team) or tuple(team) != tuple(robots):
            guesses = ()
        robots = team
        rigid = solve_team(tl, robots, t0, t_try, options.bearing_sigma,
                           starts=net.init_starts if not guesses else max(4, net.init_starts // 4),
                           rng=rng, guesses=guesses, range_max=options.range_max,
                           accept_rel=np.inf, accept_abs=np.inf)
        guesses = [rigid.poses] if np.all(np.isfinite(rigid.poses)) and rigid.cost < np.inf else ()
        info = {"t": float(rigid.t), "window": [t0, float(rigid.t)], "robots": list(robots),
                "sightings": rigid.sightings, "rigid_cost": rigid.cost, "runner_up": rigid.runner_up,
                "accepted": False, "reason": rigid.reason}
        if rigid.accepted:  # unique; now the pose graph decides whether it is well determined
            if isinstance(options.input_lag, str) and lag is None:  # "auto": profile likelihood, once
                lag, profile = _profile_lag(log, robots, t0, t_try, rigid.poses, options)
                info.update(lag=lag, lag_profile=profile)
                tl = Timeline.build(log, replace(options, input_lag=lag))
                rigid = solve_team(tl, robots, t0, t_try, options.bearing_sigma, starts=0, guesses=[rigid.poses],
                                   accept_rel=np.inf, accept_abs=np.inf)
            initial, k1 = _rigid_initial(tl, robots, rigid.poses, t0, t_try)
            try:
                pg = solve_pose_graph(tl, robots, t0, t_try, initial, options.bearing_sigma, options.noise_of,
                                      SmootherOptions(), marginal_times=np.array([tl.t[k1]]))
            except PoseGraphError as exc:
                info["reason"] = str(exc)
                attempts.append(info)
                failures += 1
                t_try += _backoff(net, failures)
                continue
            poses, cov = pg.marginal_poses[-1], pg.marginal_cov[-1] * net.inflate
            worst = 0.0
            for i in range(len(robots)):
                for j in range(i + 1, len(robots)):
                    _, Pij = network_from_team(poses, cov, i, [j])
                    s, _, _ = polar_from_poses(poses[i], poses[j])
                    worst = max(worst, np.sqrt(Pij[0, 0]) / max(net.accept_abs, net.accept_rel * s[0]))
            info.update(graph_error=pg.error_after, worst_sigma_ratio=float(worst))
            if worst <= 1.0:
                info.update(accepted=True, reason="")
                attempts.append(info)
                return (float(tl.t[k1]), poses, cov, lag, tl, tuple(robots)), attempts
            info["reason"] = f"not well determined (a range's sigma is {worst:.2f} x its allowance)"
        attempts.append(info)
        failures += 1
        t_try += _backoff(net, failures)
    return None, attempts


def _backoff(net: NetworkOptions, failures: int) -> float:
    """The wait before the next start attempt: ``init_every`` for the first twelve failed
    attempts, then growing by a quarter of it per failure up to ``init_every_max`` (a team that
    is never determined costs little)."""
    return min(net.init_every * (1.0 + 0.25 * max(failures - 12, 0)), max(net.init_every_max, net.init_every))


def _largest_team(sg, robots, t0, t1):
    """The robots of the largest group that sightings in ``[t0, t1]`` tie together (most
    sightings among them), at least two of them seen at least twice each way or not."""
    m = (sg.t >= t0) & (sg.t <= t1) & np.isin(sg.observer, robots) & np.isin(sg.target, robots)
    a, b = sg.observer[m], sg.target[m]
    count: dict = {}
    for x, y in zip(a.tolist(), b.tolist()):
        key = (min(x, y), max(x, y))
        count[key] = count.get(key, 0) + 1
    links = [k for k, c in count.items() if c >= 2]
    parent = {r: r for r in robots}

    def root(r):
        while parent[r] != r:
            parent[r] = parent[parent[r]]
            r = parent[r]
        return r

    for x, y in links:
        parent[root(x)] = root(y)
    groups: dict = {}
    for r in robots:
        groups.setdefault(root(r), []).append(r)
    weight = {g: sum(c for (x, y), c in count.items() if root(x) == g and root(y) == g) for g in groups}
    best = max(groups, key=lambda g: (len(groups[g]), weight[g]))
    return [r for r in robots if r in groups[best]] if len(groups[best]) >= 2 else []


def run_network(log, leaders, followers_of, options: AsyncOptions = AsyncOptions(),
                network: NetworkOptions = NetworkOptions(), timeline: Timeline | None = None,
                progress: Callable[[float, float], None] | None = None) -> PairwiseResult:
    """Run the formation-wide filter of each leader over the events of ``log``.

    Parameters
    ----------
    log : EventLog
    leaders : sequence of int
        One network per leader.
    followers_of : dict of int to sequence of int
        Each leader's followers (the same number for every leader).
    options : AsyncOptions
    network : NetworkOptions
    timeline : Timeline, optional
    progress : callable, optional

    Returns
    -------
    PairwiseResult
        One block per ``(leader, follower)``; NaN before the network starts. ``extra`` holds
        ``start`` (the team solution's time), ``attempts`` and per-network counts.
    """
    wall0 = _time.perf_counter()
    if options.d != 0.0:
        raise ValueError("the formation filter's sightings see the robots' centres (d = 0); "
                         f"got a marker offset d = {options.d}")
    tl = Timeline.build(log, options) if timeline is None else timeline
    leaders = [int(i) for i in leaders]
    F = [[int(j) for j in followers_of[i]] for i in leaders]
    q = len(F[0])
    if any(len(f) != q for f in F):
        raise ValueError("every leader's network needs the same number of followers")
    _jit.compile_note("the formation filter", _jit.COMPILE_TIMES["formation-filter"], _network_loop)
    N = len(leaders)
    robots = tuple(sorted({*leaders, *(j for f in F for j in f)}))
    ridx = {r: k for k, r in enumerate(robots)}
    node_of = np.full((N, len(robots)), -2, dtype=np.int64)
    for n, i in enumerate(leaders):
        node_of[n, ridx[i]] = -1
        for k, j in enumerate(F[n]):
            node_of[n, ridx[j]] = k
    pairs = [(i, j) for n, i in enumerate(leaders) for j in F[n]]
    rng = np.random.default_rng(np.random.SeedSequence(options.seed).spawn(1)[0])
    start, attempts = _team_start(log, tl, list(robots), options, network, rng)

    rec_t = tl.t[tl.record]
    S_out = np.full((N, q, rec_t.size, 3), np.nan)
    P_out = np.full((N, q, rec_t.size, 3, 3), np.nan)
    stats = [{"sightings": 0, "gated": 0, "restarts": 0} for _ in pairs]
    started = np.full(len(pairs), np.nan)
    extra = {"attempts": attempts, "start": None, "robots": list(robots)}
    if start is None:
        return PairwiseResult(pairs, rec_t, S_out.reshape(N * q, -1, 3), P_out.reshape(N * q, -1, 3, 3), started,
                              stats, "network-" + ("iekf" if network.iterations > 1 else "ekf"), "network",
                              _time.perf_counter() - wall0, extra)
    t_start, poses, cov, lag, tl, team = start
    extra["start"] = t_start
    extra["input_lag"] = options.lag if lag is None else lag
    extra["team"] = list(team)
    row = {r: k for k, r in enumerate(team)}
    x = np.zeros((N, q, 3))
    x[..., 0] = 1.0
    P = np.zeros((N, 3 * q, 3 * q))
    active = np.zeros((N, q), dtype=bool)
    for n, i in enumerate(leaders):
        if i not in row:
            continue  # a leader the start did not place: its network does not run
        ks = [k for k, j in enumerate(F[n]) if j in row]
        if not ks:
            continue
        xs, Ps = network_from_team(poses, cov, row[i], [row[F[n][k]] for k in ks])
        idx = np.concatenate([np.arange(3 * k, 3 * k + 3) for k in ks])
        x[n, ks] = xs
        P[n][np.ix_(idx, idx)] = Ps
        active[n, ks] = True
    started[active.reshape(-1)] = t_start
    U = np.ascontiguousarray(np.stack([tl.u[r] for r in robots], axis=1))
    li = np.array([ridx[i] for i in leaders], dtype=np.int64)
    fi = np.array([[ridx[j] for j in f] for f in F], dtype=np.int64)
    nz = np.array([[options.noise_of(r).v, options.noise_of(r).omega] for r in robots])
    gate = options.gate()
    g1 = np.inf if gate is None else float(gate[1])
    st = NetworkSteps(q)
    sg = tl.sightings
    sg_a = np.array([ridx.get(int(r), -1) for r in sg.observer], dtype=np.int64)
    sg_b = np.array([ridx.get(int(r), -1) for r in sg.target], dtype=np.int64)
    k_start = int(np.searchsorted(tl.t, t_start, side="left"))
    rec_index = (np.cumsum(tl.record) - 1).astype(np.int64)
    used = np.zeros((N, q), dtype=np.int64)
    gated = np.zeros((N, q), dtype=np.int64)
    restarts = np.zeros((N, q), dtype=np.int64)
    m = 2 * (q + 1) if network.estimate_scale else 0
    c = np.ones((N, m))
    if m:
        Pa = np.zeros((N, 3 * q + m, 3 * q + m))
        Pa[:, :3 * q, :3 * q] = P
        sv, sw = network.scale_prior
        Pa[:, 3 * q:, 3 * q:] = np.diag(np.tile([sv**2, sw**2], q + 1))
        P = Pa
        st = NetworkSteps(q, m)
    C_out = np.full((N, rec_t.size, m), np.nan)
    _network_loop(
        NetworkClock(tl.t, U, li, fi, np.ascontiguousarray(nz[fi]), np.ascontiguousarray(nz[li]), sg_a,
                     sg_b, np.ascontiguousarray(sg.bearing), tl.first.astype(np.int64), tl.record,
                     rec_index, int(k_start), node_of),
        NetworkBelief(x, c, np.asarray(network.scale_walk, dtype=float), P, active),
        NetworkLoopSettings(float(options.bearing_sigma), float(g1), int(network.iterations),
                            float(options.rho_floor), int(options.reacquire_after),
                            float(network.reacquire_inflate)),
        NetworkRecords(S_out, P_out, C_out, used, gated, restarts),
        (st._A, st._L, st._Qf, st._T, st._H, st._PH, st._K, st._x0, st._xi, st._M, st._F),
    )
    if m:
        # each robot's scales as its own network estimated them (the leader's slot), at the end
        extra["input_scale"] = {str(i): [float(v) for v in c[n, :2]] for n, i in enumerate(leaders)}
    for n in range(N):
        for kk in range(q):
            stats[n * q + kk].update(sightings=int(used[n, kk]), gated=int(gated[n, kk]),
                                     restarts=int(restarts[n, kk]))
    S_out[~active] = np.nan  # blocks the start did not place: their pairs' own filters carry them
    P_out[~active] = np.nan
    kind = "network-" + ("iekf" if network.iterations > 1 else "ekf")
    return PairwiseResult(pairs, rec_t, S_out.reshape(N * q, -1, 3), P_out.reshape(N * q, -1, 3, 3), started, stats,
                          kind, "network", _time.perf_counter() - wall0, extra)


def run_formation(log, leaders, followers_of, estimator, options: AsyncOptions = AsyncOptions(),
                  network: NetworkOptions = NetworkOptions(), progress=None) -> PairwiseResult:
    """The formation-wide filter, with each pair's own filter (``estimator``) until it starts.

    Every pair's estimate comes from its leader's network once the team is determined, and
    before that from :func:`~omniform.estimation.asynchronous.run_pairwise` with
    ``estimator`` (started from the pair's first sighting), so that every pair has an estimate
    from its first sighting on.
    """
    tl = Timeline.build(log, options)
    net = run_network(log, leaders, followers_of, options, network, timeline=tl, progress=progress)
    t_stop = net.extra.get("start")
    # the pairs the formation never placed need their own filter to the end
    never = ~np.isfinite(net.s[:, :, 0]).any(axis=1)
    if t_stop is not None and never.any() and not never.all():
        pw = run_pairwise(log, net.pairs, estimator, options, timeline=tl, t_stop=t_stop)
        rest = run_pairwise(log, [p for p, nv in zip(net.pairs, never) if nv], estimator, options, timeline=tl)
        pw_s = np.full(net.s.shape, np.nan)
        pw_P = np.full(net.P.shape, np.nan)
        pw_s[:, :pw.t.size], pw_P[:, :pw.t.size] = pw.s, pw.P
        pw_s[never], pw_P[never] = rest.s, rest.P
        stats_pw = [dict(a) for a in pw.stats]
        for b, st in zip(np.flatnonzero(never), rest.stats):
            stats_pw[b] = st
        pw = replace(pw, s=pw_s, P=pw_P, stats=stats_pw)
    else:
        pw = run_pairwise(log, net.pairs, estimator, options, timeline=tl, t_stop=t_stop)
    s = net.s.copy()
    P = net.P.copy()
    n_pw = pw.s.shape[1]
    before = np.isnan(s[:, :n_pw, 0])
    s[:, :n_pw][before] = pw.s[before]
    P[:, :n_pw][before] = pw.P[before]
    stats = []
    for a, b in zip(net.stats, pw.stats):
        stats.append({"sightings": a["sightings"] + b["sightings"], "gated": a["gated"] + b["gated"],
                      "restarts": a["restarts"] + b["restarts"], "pairwise_sightings": b["sightings"]})
    extra = dict(net.extra)
    extra["pairwise_until"] = t_stop
    return replace(net, s=s, P=P, started=pw.started, stats=stats, estimator=f"{net.estimator}+{pw.estimator}",
                   wall_time_s=net.wall_time_s + pw.wall_time_s, extra=extra)


# ---------------------------------------------------------------------------- compiled steps
# The same two steps as network_predict / network_update, one network at a time without
# temporaries; the transition (eq. 2) is the loop's own compiled block.
import math as _math  # noqa: E402

import numba as _nb  # noqa: E402
from .. import jit as _jit  # noqa: E402,F401 - the cache locator, before the decorators below

from ..blocks import euler_transition as _transition_block  # noqa: E402
from ..vmath import vwrap as _wrap  # noqa: E402


@_nb.njit(cache=True, fastmath=False)
def _predict_kernel(x, P, active, uf, ul, dt, nf, nl, rho_floor, A, L, Qf, T):
    """In place: :func:`network_predict` for every network; ``A`` (q, 3, 3), ``L`` (3q, 2),
    ``Qf`` (q, 3, 3) and ``T`` (3q, 3q) are scratch."""
    N, q = x.shape[0], x.shape[1]
    n3 = 3 * q
    for n in range(N):
        vl, wl = ul[n, 0], ul[n, 1]
        for k in range(q):
            for i in range(3):
                for j in range(3):
                    A[k, i, j] = 1.0 if i == j else 0.0
                    Qf[k, i, j] = 0.0
                L[3 * k + i, 0] = 0.0
                L[3 * k + i, 1] = 0.0
            if not active[n, k]:
                continue
            s0, s1, s2 = x[n, k, 0], x[n, k, 1], x[n, k, 2]
            g = s1 + s2
            cg, sg, cp, sp = _math.cos(g), _math.sin(g), _math.cos(s1), _math.sin(s1)
            r0, r1, r2, a01, a02, a10, a11, a12 = _transition_block(
                s0, s1, s2, uf[n, k, 0], uf[n, k, 1], vl, wl, 0.0, dt, cg, sg, cp, sp)
            A[k, 0, 1], A[k, 0, 2] = a01, a02
            A[k, 1, 0], A[k, 1, 1], A[k, 1, 2] = a10, a11, a12
            # G (eq. 2, d = 0) times the noise densities: follower columns (v_F, omega_F), leader (v_L, omega_L)
            f0, f1 = nf[n, k, 0], nf[n, k, 1]
            g00, g10 = cg * f0, -sg / s0 * f0
            g21 = -f1
            Qf[k, 0, 0] = g00 * g00
            Qf[k, 0, 1] = Qf[k, 1, 0] = g00 * g10
            Qf[k, 1, 1] = g10 * g10
            Qf[k, 2, 2] = g21 * g21
            l0, l1 = nl[n, 0], nl[n, 1]
            L[3 * k, 0] = -cp * l0
            L[3 * k + 1, 0] = sp / s0 * l0
            L[3 * k + 1, 1] = -l1
            L[3 * k + 2, 1] = l1
            x[n, k, 0] = max(r0, rho_floor)
            x[n, k, 1] = _wrap(r1)
            x[n, k, 2] = _wrap(r2)
        # T = A P (block rows), then P = T A^T (block columns) + dt Q
        for k in range(q):
            for c in range(n3):
                for i in range(3):
                    acc = 0.0
                    for j in range(3):
                        acc += A[k, i, j] * P[n, 3 * k + j, c]
                    T[3 * k + i, c] = acc
        for r in range(n3):
            for l in range(q):
                for i in range(3):
                    acc = 0.0
                    for j in range(3):
                        acc += T[r, 3 * l + j] * A[l, i, j]
                    P[n, r, 3 * l + i] = acc
        for r in range(n3):
            for c in range(n3):
                P[n, r, c] += dt * (L[r, 0] * L[c, 0] + L[r, 1] * L[c, 1])
        for k in range(q):
            for i in range(3):
                for j in range(3):
                    P[n, 3 * k + i, 3 * k + j] += dt * Qf[k, i, j]
        for r in range(n3):
            ar = active[n, r // 3]
            for c in range(r, n3):
                if ar and active[n, c // 3]:
                    v = 0.5 * (P[n, r, c] + P[n, c, r])
                else:
                    v = 0.0
                P[n, r, c] = v
                P[n, c, r] = v


@_nb.njit(cache=True, fastmath=False)
def _measure_kernel(x, n, node_a, node_b, H):
    """Predicted bearing of node ``node_b`` from ``node_a`` in network ``n`` (``-1``: the
    leader) and its Jacobian row into ``H`` (3q,)."""
    for i in range(H.shape[0]):
        H[i] = 0.0
    xa = ya = pha = 0.0
    xb = yb = 0.0
    if node_a >= 0:
        r, p = x[n, node_a, 0], x[n, node_a, 1]
        xa, ya, pha = r * _math.cos(p), r * _math.sin(p), -x[n, node_a, 2]
    if node_b >= 0:
        r, p = x[n, node_b, 0], x[n, node_b, 1]
        xb, yb = r * _math.cos(p), r * _math.sin(p)
    dx, dy = xb - xa, yb - ya
    qq = dx * dx + dy * dy
    h = _wrap(_math.atan2(dy, dx) - pha)
    # d h / d pose_a = (dy/q, -dx/q, -1); d h / d pose_b = (-dy/q, dx/q, 0); pose = (r c, r s, -beta)
    if node_a >= 0:
        r, p = x[n, node_a, 0], x[n, node_a, 1]
        c, s = _math.cos(p), _math.sin(p)
        ga0, ga1 = dy / qq, -dx / qq
        H[3 * node_a] += ga0 * c + ga1 * s
        H[3 * node_a + 1] += r * (-ga0 * s + ga1 * c)
        H[3 * node_a + 2] += 1.0
    if node_b >= 0:
        r, p = x[n, node_b, 0], x[n, node_b, 1]
        c, s = _math.cos(p), _math.sin(p)
        gb0, gb1 = -dy / qq, dx / qq
        H[3 * node_b] += gb0 * c + gb1 * s
        H[3 * node_b + 1] += r * (-gb0 * s + gb1 * c)
    return h


@_nb.njit(cache=True, forceinline=True, fastmath=False)
def _gain_terms(P, n, H, PH, R):
    """``PH = P[n] H`` into ``PH``; returns the innovation variance ``H P H + R``."""
    S = R
    for i in range(H.shape[0]):
        acc = 0.0
        for j in range(H.shape[0]):
            acc += P[n, i, j] * H[j]
        PH[i] = acc
        S += H[i] * acc
    return S


@_nb.njit(cache=True, fastmath=False)
def _update_kernel(x, c, P, node_a, node_b, z, R, use, settings, out, work):
    """In place: :func:`network_update` for every network. ``settings`` is ``(gate,
    iterations, rho_floor)``, ``out`` the arrays ``(nis, refused)`` (N,) written, ``work`` the
    scratch ``(H, PH, K, x0, xi, M, T)``.

    ``c`` (N, m): states after the followers' blocks (the online input scales, ``m = 0``
    without them); the sighting does not depend on them but the update moves them through
    their correlations."""
    gate, iterations, rho_floor = settings
    nis_out, refused_out = out
    H, PH, K, x0, xi, M, T = work
    N, q = x.shape[0], x.shape[1]
    n3 = 3 * q + c.shape[1]
    nb3 = 3 * q
    for n in range(N):
        nis_out[n] = 0.0
        refused_out[n] = False
        if not use[n]:
            continue
        h = _measure_kernel(x, n, node_a[n], node_b[n], H)
        S = _gain_terms(P, n, H, PH, R)
        nu = _wrap(z - h)
        nis = nu * nu / S
        nis_out[n] = nis
        if nis > gate:
            refused_out[n] = True
            continue
        for k in range(q):
            for i in range(3):
                x0[3 * k + i] = x[n, k, i]
                xi[3 * k + i] = x[n, k, i]
        for i in range(nb3, n3):
            x0[i] = c[n, i - nb3]
            xi[i] = c[n, i - nb3]
        for it in range(max(1, iterations)):
            if it > 0:
                for k in range(q):
                    for i in range(3):
                        x[n, k, i] = xi[3 * k + i]
                h = _measure_kernel(x, n, node_a[n], node_b[n], H)
                S = _gain_terms(P, n, H, PH, R)
            corr = 0.0
            for i in range(n3):
                d = x0[i] - xi[i]
                if i < nb3 and i % 3 != 0:
                    d = _wrap(d)
                corr += H[i] * d
            nu_i = _wrap(z - h) - corr
            step = 0.0
            for i in range(n3):
                K[i] = PH[i] / S
                new = x0[i] + K[i] * nu_i
                d = new - xi[i]
                if i < nb3 and i % 3 != 0:
                    d = _wrap(d)
                step = max(step, abs(d))
                xi[i] = new
            if it > 0 and step < 1e-9:
                break
        # Joseph form: (I - K H) P (I - K H)^T + R K K^T, with T = (I - K H) P as scratch
        for i in range(n3):
            for j in range(n3):
                M[i, j] = (1.0 if i == j else 0.0) - K[i] * H[j]
        for i in range(n3):
            for j in range(n3):
                acc = 0.0
                for k in range(n3):
                    acc += M[i, k] * P[n, k, j]
                T[i, j] = acc
        for i in range(n3):
            for j in range(i, n3):
                acc = R * K[i] * K[j]
                for k in range(n3):
                    acc += T[i, k] * M[j, k]
                T2 = acc
                P[n, i, j] = T2
        for i in range(n3):
            for j in range(i):
                P[n, i, j] = P[n, j, i]
        for k in range(q):
            x[n, k, 0] = max(xi[3 * k], rho_floor)
            x[n, k, 1] = _wrap(xi[3 * k + 1])
            x[n, k, 2] = _wrap(xi[3 * k + 2])
        for i in range(nb3, n3):
            c[n, i - nb3] = xi[i]


@_nb.njit(cache=True, fastmath=False)
def _predict_kernel_scaled(x, c, P, active, uf, ul, dt, nf, nl, walk, rho_floor, F, Q, T):
    """In place: :func:`network_predict_scaled` (the followers' blocks, then the robots' input
    scales ``c`` (N, 2(q+1)): the leader's first, ``(k_v, k_omega)`` each); ``F``, ``Q``, ``T``
    (n, n) are scratch."""
    N, q = x.shape[0], x.shape[1]
    nb3 = 3 * q
    n = nb3 + c.shape[1]
    L = np.zeros((nb3, 2))
    for m in range(N):
        for i in range(n):
            for j in range(n):
                F[i, j] = 1.0 if i == j else 0.0
                Q[i, j] = 0.0
        for i in range(nb3):
            L[i, 0] = 0.0
            L[i, 1] = 0.0
        vl, wl = c[m, 0] * ul[m, 0], c[m, 1] * ul[m, 1]
        l0, l1 = nl[m, 0], nl[m, 1]
        for k in range(q):
            if not active[m, k]:
                continue
            vf, wf = c[m, 2 * (k + 1)] * uf[m, k, 0], c[m, 2 * (k + 1) + 1] * uf[m, k, 1]
            s0, s1, s2 = x[m, k, 0], x[m, k, 1], x[m, k, 2]
            g = s1 + s2
            cg, sg, cp, sp = _math.cos(g), _math.sin(g), _math.cos(s1), _math.sin(s1)
            r0, r1, r2, a01, a02, a10, a11, a12 = _transition_block(s0, s1, s2, vf, wf, vl, wl, 0.0, dt, cg, sg, cp, sp)
            b = 3 * k
            F[b, b + 1], F[b, b + 2] = a01, a02
            F[b + 1, b], F[b + 1, b + 1], F[b + 1, b + 2] = a10, a11, a12
            # G of eq. (2) with d = 0, columns (v_F, omega_F, v_L, omega_L), at the prior state
            g00, g10, g21 = cg, -sg / s0, -1.0
            g02, g12, g13, g23 = -cp, sp / s0, -1.0, 1.0
            cf = nb3 + 2 * (k + 1)
            # d s(k+1) / d scale = dt * G column * commanded input
            F[b, cf] = dt * g00 * uf[m, k, 0]
            F[b + 1, cf] = dt * g10 * uf[m, k, 0]
            F[b + 2, cf + 1] = dt * g21 * uf[m, k, 1]
            F[b, nb3] = dt * g02 * ul[m, 0]
            F[b + 1, nb3] = dt * g12 * ul[m, 0]
            F[b + 1, nb3 + 1] = dt * g13 * ul[m, 1]
            F[b + 2, nb3 + 1] = dt * g23 * ul[m, 1]
            f0, f1 = nf[m, k, 0], nf[m, k, 1]
            Q[b, b] = dt * (g00 * f0) ** 2
            Q[b, b + 1] = Q[b + 1, b] = dt * (g00 * f0) * (g10 * f0)
            Q[b + 1, b + 1] = dt * (g10 * f0) ** 2
            Q[b + 2, b + 2] = dt * (g21 * f1) ** 2
            L[b, 0] = g02 * l0
            L[b + 1, 0] = g12 * l0
            L[b + 1, 1] = g13 * l1
            L[b + 2, 1] = g23 * l1
            x[m, k, 0] = max(r0, rho_floor)
            x[m, k, 1] = _wrap(r1)
            x[m, k, 2] = _wrap(r2)
        for i in range(nb3):
            for j in range(nb3):
                Q[i, j] += dt * (L[i, 0] * L[j, 0] + L[i, 1] * L[j, 1])
        for i in range(nb3, n):
            Q[i, i] += dt * walk[(i - nb3) % 2] ** 2
        for i in range(n):  # T = F P, then P = T F^T + Q
            for j in range(n):
                acc = 0.0
                for kk in range(n):
                    acc += F[i, kk] * P[m, kk, j]
                T[i, j] = acc
        for i in range(n):
            for j in range(i, n):
                acc = Q[i, j]
                for kk in range(n):
                    acc += T[i, kk] * F[j, kk]
                P[m, i, j] = acc
        for i in range(n):
            for j in range(i):
                P[m, i, j] = P[m, j, i]


def network_predict_scaled(x, c, P, active, uf, ul, dt, noise_f, noise_l, walk, rho_floor=0.05):
    """:func:`network_predict` with each robot's input scales as states (numpy reference).

    The state is the followers' blocks then ``c`` (N, 2(q+1)): ``(k_v, k_omega)`` of the leader,
    then of each follower; the inputs are ``k * u``; the scales follow a random walk of density
    ``walk = (sigma_kv, sigma_komega)`` per sqrt(s). Returns ``(x, c, P)``.
    """
    N, q, _ = x.shape
    nb3 = 3 * q
    n = nb3 + c.shape[1]
    kl = c[:, :2]
    kf = c[:, 2:].reshape(N, q, 2)
    ufe, ule = uf * kf, ul * kl
    ul_b = np.broadcast_to(ule[:, None, :], (N, q, 2))
    A = discrete_transition_jacobian(x, ufe, ul_b, 0.0, dt)
    G = G_matrix(x, 0.0)  # (N, q, 3, 4)
    xn = discrete_transition(x, ufe, ul_b, 0.0, dt)
    xn[..., 1:] = wrap_angle(xn[..., 1:])
    xn[..., 0] = np.maximum(xn[..., 0], rho_floor)
    xn = np.where(active[..., None], xn, x)
    F = np.broadcast_to(np.eye(n), (N, n, n)).copy()
    Q = np.zeros((N, n, n))
    for k in range(q):
        b = slice(3 * k, 3 * k + 3)
        act = active[:, k][:, None, None]
        F[:, b, b] = np.where(act, A[:, k], np.eye(3))
        cf = nb3 + 2 * (k + 1)
        F[:, b, cf] = np.where(act[..., 0], dt * G[:, k, :, 0] * uf[:, k, 0:1], 0.0)
        F[:, b, cf + 1] = np.where(act[..., 0], dt * G[:, k, :, 1] * uf[:, k, 1:2], 0.0)
        F[:, b, nb3] = np.where(act[..., 0], dt * G[:, k, :, 2] * ul[:, 0:1], 0.0)
        F[:, b, nb3 + 1] = np.where(act[..., 0], dt * G[:, k, :, 3] * ul[:, 1:2], 0.0)
        Gf = G[:, k, :, :2] * noise_f[:, k, None, :]
        Q[:, b, b] += np.where(act, dt * Gf @ np.swapaxes(Gf, -1, -2), 0.0)
    Lg = (G[..., 2:] * noise_l[:, None, None, :]) * active[..., None, None]
    Lg = Lg.reshape(N, nb3, 2)
    Q[:, :nb3, :nb3] += dt * Lg @ np.swapaxes(Lg, -1, -2)
    idx = np.arange(nb3, n)
    Q[:, idx, idx] += dt * np.asarray(walk, dtype=float)[(idx - nb3) % 2] ** 2
    Pn = F @ P @ np.swapaxes(F, -1, -2) + Q
    return xn, c.copy(), 0.5 * (Pn + np.swapaxes(Pn, -1, -2))


class NetworkSteps:
    """The compiled steps with their scratch arrays, for networks of ``q`` followers."""

    def __init__(self, q: int, m: int = 0):
        n3 = 3 * q + m
        self.q = q
        self._F = np.zeros((n3, n3))
        self._A = np.zeros((q, 3, 3))
        self._L = np.zeros((n3, 2))
        self._Qf = np.zeros((q, 3, 3))
        self._T = np.zeros((n3, n3))
        self._H = np.zeros(n3)
        self._PH = np.zeros(n3)
        self._K = np.zeros(n3)
        self._x0 = np.zeros(n3)
        self._xi = np.zeros(n3)
        self._M = np.zeros((n3, n3))

    def predict(self, x, P, active, uf, ul, dt, nf, nl, rho_floor=0.05):
        """In place; same result as :func:`network_predict`."""
        _predict_kernel(x, P, active, np.ascontiguousarray(uf), np.ascontiguousarray(ul), float(dt),
                        np.ascontiguousarray(nf), np.ascontiguousarray(nl), float(rho_floor),
                        self._A, self._L, self._Qf, self._T)

    def update(self, x, P, node_a, node_b, z, sigma, use, gate=None, iterations=1, rho_floor=0.05):
        """In place; returns ``(nis, refused)`` as :func:`network_update`."""
        N = x.shape[0]
        nis = np.zeros(N)
        refused = np.zeros(N, dtype=np.bool_)
        _update_kernel(x, np.zeros((N, 0)), P, np.ascontiguousarray(node_a, dtype=np.int64), np.ascontiguousarray(node_b, dtype=np.int64),
                       float(z), float(sigma) ** 2, np.ascontiguousarray(use, dtype=np.bool_),
                       (np.inf if gate is None else float(gate), int(iterations), float(rho_floor)),
                       (nis, refused), (self._H, self._PH, self._K, self._x0, self._xi, self._M, self._T))
        return nis, refused


class NetworkClock(NamedTuple):
    """What the clock loop of :func:`run_network` reads: the clock times ``t`` and inputs ``U``,
    the leaders' and followers' robot indices ``li``, ``fi`` and their motion noise ``nz_l``,
    ``nz_f``, the sightings (``sg_a`` observer, ``sg_b`` target -- ``-1`` outside the networks
    -- and bearing ``sg_z``) from index ``first[k]`` at time ``k``, which times are recorded
    (``record``, ``rec_index``), the first time ``k_start`` and each robot's node ``node_of``."""

    t: np.ndarray
    U: np.ndarray
    li: np.ndarray
    fi: np.ndarray
    nz_f: np.ndarray
    nz_l: np.ndarray
    sg_a: np.ndarray
    sg_b: np.ndarray
    sg_z: np.ndarray
    first: np.ndarray
    record: np.ndarray
    rec_index: np.ndarray
    k_start: int
    node_of: np.ndarray


class NetworkBelief(NamedTuple):
    """The networks' state, updated in place: the states ``x``, the input scales ``c`` and
    their random walk ``walk``, the covariances ``P`` and which blocks are ``active``."""

    x: np.ndarray
    c: np.ndarray
    walk: np.ndarray
    P: np.ndarray
    active: np.ndarray


class NetworkLoopSettings(NamedTuple):
    """The loop's settings: the bearing noise ``sigma`` (rad), the NIS ``gate`` (``inf``:
    none), Gauss-Newton ``iterations``, the range floor ``rho_floor`` (m), and the re-acquisition
    after ``reacquire_after`` refusals in a row (0: never) with standard deviations multiplied
    by ``reacquire_inflate``."""

    sigma: float
    gate: float
    iterations: int
    rho_floor: float
    reacquire_after: int
    reacquire_inflate: float


class NetworkRecords(NamedTuple):
    """What the loop writes: the recorded states ``S_out``, covariances ``P_out`` and scales
    ``C_out``, and per block the sightings ``used`` and ``gated`` and the ``restarts``."""

    S_out: np.ndarray
    P_out: np.ndarray
    C_out: np.ndarray
    used: np.ndarray
    gated: np.ndarray
    restarts: np.ndarray


@_nb.njit(cache=True, fastmath=False)
def _network_loop(clk, bel, opt, out, work):
    """The clock loop of :func:`run_network` from ``clk.k_start``: sightings at each clock time
    (robot indices ``sg_a`` observer, ``sg_b`` target, ``-1`` outside the networks), records,
    prediction to the next time. Writes the records (:class:`NetworkRecords`) and the
    per-block counts in place; ``clk`` (:class:`NetworkClock`) is read, ``bel``
    (:class:`NetworkBelief`) updated, ``opt`` the :class:`NetworkLoopSettings`, ``work`` the
    scratch of :class:`NetworkSteps` ``(A, L, Qf, T, H, PH, K, x0, xi, M, F)``.

    A block whose sightings the gate refuses ``reacquire_after`` times in a row (0: never) is
    re-acquired: its standard deviations are multiplied by ``reacquire_inflate`` (its
    correlations kept), so that the next sightings are taken and pull it back, instead of being
    refused by an estimate that is sure and wrong."""
    # every array taken out of its bundle once
    t, U, li, fi, nz_f, nz_l, sg_a, sg_b, sg_z = (clk.t, clk.U, clk.li, clk.fi, clk.nz_f, clk.nz_l,
                                                  clk.sg_a, clk.sg_b, clk.sg_z)
    first, record, rec_index, k_start, node_of = clk.first, clk.record, clk.rec_index, clk.k_start, clk.node_of
    x, c, walk, P, active = bel.x, bel.c, bel.walk, bel.P, bel.active
    sigma, gate, iterations, rho_floor = opt.sigma, opt.gate, opt.iterations, opt.rho_floor
    reacquire_after, reacquire_inflate = opt.reacquire_after, opt.reacquire_inflate
    S_out, P_out, C_out, used, gated, restarts = out
    A, L, Qf, T, H, PH, K, x0, xi, M, Fd = work
    N, q = x.shape[0], x.shape[1]
    run = np.zeros((N, q), dtype=np.int64)
    Tn = t.shape[0]
    R = sigma * sigma
    nis = np.zeros(N)
    refused = np.zeros(N, dtype=np.bool_)
    use = np.zeros(N, dtype=np.bool_)
    na = np.zeros(N, dtype=np.int64)
    nb = np.zeros(N, dtype=np.int64)
    uf = np.empty((N, q, 2))
    ul = np.empty((N, 2))
    for k in range(k_start, Tn):
        if k > k_start:
            for s_i in range(first[k], first[k + 1]):
                a, b = sg_a[s_i], sg_b[s_i]
                if a < 0 or b < 0:
                    continue
                anyuse = False
                for n in range(N):
                    na[n] = node_of[n, a]
                    nb[n] = node_of[n, b]
                    use[n] = na[n] > -2 and nb[n] > -2 and (na[n] < 0 or active[n, na[n]]) and (nb[n] < 0 or active[n, nb[n]])
                    anyuse = anyuse or use[n]
                if not anyuse:
                    continue
                _update_kernel(x, c, P, na, nb, sg_z[s_i], R, use, (gate, iterations, rho_floor),
                               (nis, refused), (H, PH, K, x0, xi, M, T))
                for n in range(N):
                    if use[n]:
                        for node in (na[n], nb[n]):
                            if node < 0:
                                continue
                            used[n, node] += 1
                            if refused[n]:
                                gated[n, node] += 1
                                run[n, node] += 1
                                if reacquire_after > 0 and run[n, node] >= reacquire_after:
                                    run[n, node] = 0
                                    restarts[n, node] += 1
                                    # D P D with D = diag(1, .., f, .., 1) on the block: its standard
                                    # deviations grow by f, its correlations stay (P stays positive)
                                    for i in range(3 * q):
                                        for j in range(3):
                                            P[n, i, 3 * node + j] *= reacquire_inflate
                                            P[n, 3 * node + j, i] *= reacquire_inflate
                            else:
                                run[n, node] = 0
        if record[k]:
            r = rec_index[k]
            for n in range(N):
                for kk in range(q):
                    for i in range(3):
                        S_out[n, kk, r, i] = x[n, kk, i]
                        for j in range(3):
                            P_out[n, kk, r, i, j] = P[n, 3 * kk + i, 3 * kk + j]
                for i in range(c.shape[1]):
                    C_out[n, r, i] = c[n, i]
        if k + 1 < Tn:
            dt = t[k + 1] - t[k]
            for n in range(N):
                ul[n, 0] = U[k, li[n], 0]
                ul[n, 1] = U[k, li[n], 1]
                for kk in range(q):
                    uf[n, kk, 0] = U[k, fi[n, kk], 0]
                    uf[n, kk, 1] = U[k, fi[n, kk], 1]
            if c.shape[1] == 0:
                _predict_kernel(x, P, active, uf, ul, dt, nz_f, nz_l, rho_floor, A, L, Qf, T)
            else:
                _predict_kernel_scaled(x, c, P, active, uf, ul, dt, nz_f, nz_l, walk, rho_floor, Fd, M, T)
