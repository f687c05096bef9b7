"""The estimators of the loop on a general clock: events of a real recording, not frames.

The paper's loop (Sec. III-E, :mod:`omniform.simulation.step`) samples every follower at the
fixed period ``T_c``. A recording (:class:`~omniform.recordings.EventLog`) has instead one
input stream per robot at its own stamps, and sightings at the camera's stamps, one direction
at a time. This module runs the same estimator components (:mod:`omniform.estimation.base`) and
the same model (eq. 2, Euler-discretised) on that clock:

* the **clock** (:class:`Timeline`) is every sighting's stamp, moved back by the camera
  latency, plus a regular grid of at most ``step`` seconds; between two clock times every input
  is the *time average* of the held stream (each sample holds until the next, holes bridged by
  the last sample), so a step that spans several input samples integrates them exactly, and a
  clock through every input stamp (``step = 0``) is the exact piecewise-constant input;
* the **inputs** are the commands corrected by an optional lag and scale,
  ``u(t) = scale * u_cmd(t - lag)`` (commands lead the motion of real robots);
* the **process noise** is that of white input noise with a density per robot,
  ``Qd = dt G(s) diag(sigma_vF^2, sigma_wF^2, sigma_vL^2, sigma_wL^2) G(s)^T`` (``G`` of eq. 2 is
  the Jacobian of ``s'`` in the input), or the scenario's per-step ``Q`` scaled by ``dt / T_c``;
* each **sighting** is applied at its stamp with its own measurement row
  (:mod:`omniform.models.bearings`): the leader seeing the follower measures ``psi``, the
  follower seeing the leader ``psi + beta + pi``; both in one frame make the paper's output;
* each pair's estimate **starts at its first sighting** from the sightings-only belief of
  :mod:`omniform.estimation.initialization` (a bank of hypotheses weighted by their
  innovations, or particles), so no truth is needed; a hypothesis whose weight falls below
  ``prune`` is replaced by a copy of the best one;
* outliers are refused by the NIS gate and counted; a pair whose most probable hypothesis
  refuses ``reacquire_after`` sightings in a row is started again from the next sighting.

:func:`run_pairwise` runs every ordered pair as its own block of the batch (``(pairs,
hypotheses)`` leading axes): the paper's one-leader-one-follower filter, on events. The
formation-wide filter that also uses the followers' sightings of each other is
:mod:`omniform.estimation.network`. At a fixed period with both angles in every frame and the
scenario's ``Q`` this is the fixed-period loop, to rounding (:func:`run_frames`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ..geometry import wrap_angle
from ..models.bearings import FOLLOWER_SEES, LEADER_SEES
from ..models.leader_follower import G_matrix
from .base import Estimator
from .initialization import SightingPrior, mixture_moments

__all__ = [
    "InputNoise", "AsyncOptions", "Timeline", "chi2_quantiles", "held_input_integral", "input_process_noise",
    "PairwiseResult", "run_pairwise", "take_blocks", "put_blocks",
]


@dataclass(frozen=True)
class InputNoise:
    """Density of white noise on a robot's actual input about the corrected command.

    Attributes
    ----------
    v : float
        Forward velocity, m/sqrt(s).
    omega : float
        Turn rate, rad/sqrt(s).
    lateral : float
        Side slip, m/sqrt(s): a unicycle does not move sideways, but a real one slips a little;
        used by the pose graph (:mod:`omniform.estimation.smoother`), where an exactly zero
        lateral variance would make the problem ill-conditioned.
    """

    v: float = 0.025
    omega: float = 0.035
    lateral: float = 0.003


@dataclass(frozen=True)
class AsyncOptions:
    """Options of the estimators on a recording's clock (every one documented with its
    measured effect in ``docs/recordings.md``).

    Attributes
    ----------
    step : float
        Longest clock step between events, s (0: a step at every input stamp as well).
    record_every : float
        Period of the recorded estimates, s.
    d : float
        Marker offset of eq. (2), m. A sighting of the leader by the follower measures
        ``psi + beta + pi`` only for ``d = 0`` (the cameras see the robots' centres), the
        recordings' case; a marker ahead of the follower is for the paper's two-component
        output ``y = (psi, beta)``.
    latency : float
        Camera latency, s: a sighting stamped ``t`` is applied at ``t - latency``.
    input_lag : float or "auto"
        Commands lead the motion by this, s: ``u(t) = scale * u_cmd(t - input_lag)``.
        ``"auto"``: estimated from the recording itself by the formation filter when it starts
        (:func:`omniform.estimation.network.run_network`): the lag of ``lag_candidates`` whose
        pose graph over the start window explains the sightings best (a profile likelihood,
        refined by a parabola). Only the sum of the input lag and the camera latency shows in
        the data; the estimate is that sum. Before it is known (the pairwise filters before the
        start) the lag is 0.
    lag_candidates : tuple of float
        Lags tried by ``"auto"``, s.
    input_scale : tuple of float
        ``(v, omega)`` ratio of actual to commanded input.
    robot_scale : dict of int to (float, float)
        Per-robot overrides of ``input_scale``.
    input_noise : InputNoise
        Input noise density of every robot.
    robot_noise : dict of int to InputNoise
        Per-robot overrides of ``input_noise``.
    bearing_sigma : float
        Standard deviation of a sighting's bearing, rad.
    gate_probability : float or None
        NIS gate: a sighting whose NIS exceeds this chi-square quantile (1 degree of freedom)
        is refused and counted; ``None``: no gate.
    reacquire_after : int
        A pair whose most probable hypothesis refuses this many sightings in a row is started
        again from the next sighting (0: never).
    outlier_probability : float
        Probability that a sighting is an outlier, in the weights of the hypotheses (a uniform
        density on the circle beside the Gaussian likelihood), so that one gross error cannot
        wipe out the right hypothesis.
    prune : float
        A hypothesis whose normalised weight falls below this is replaced by a copy of the
        most probable one.
    range_min, range_max : float
        Ranges the sightings-only belief covers, m.
    range_hypotheses, heading_hypotheses : int
        Grid of the Gaussian bank (:class:`SightingPrior`).
    rho_floor : float
        Least range kept by the estimators, m.
    eigenvalue_floor : float
        Covariance repair floor.
    converged_sigma : float
        A pair's estimate counts as converged once the standard deviation of its range falls
        to this, m (reported, not used by the filter).
    seed : int
        Root seed of stochastic estimators (one child stream per pair).
    """

    step: float = 0.05
    record_every: float = 0.1
    d: float = 0.0
    latency: float = 0.0
    input_lag: float | str = "auto"
    lag_candidates: tuple = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    input_scale: tuple = (1.0, 1.0)
    robot_scale: dict = field(default_factory=dict)
    input_noise: InputNoise = InputNoise()
    robot_noise: dict = field(default_factory=dict)
    bearing_sigma: float = 0.02
    gate_probability: float | None = 0.999
    reacquire_after: int = 3
    outlier_probability: float = 0.01
    prune: float = 1e-4
    range_min: float = 0.3
    range_max: float = 8.0
    range_hypotheses: int = 6
    heading_hypotheses: int = 8
    rho_floor: float = 0.05
    eigenvalue_floor: float = 1e-12
    converged_sigma: float = 0.5
    seed: int = 0

    @property
    def lag(self) -> float:
        """The input lag in force (0 while ``input_lag`` is ``"auto"`` and not yet estimated)."""
        return 0.0 if isinstance(self.input_lag, str) else float(self.input_lag)

    def scale_of(self, robot: int) -> np.ndarray:
        return np.asarray(self.robot_scale.get(robot, self.input_scale), dtype=float)

    def noise_of(self, robot: int) -> InputNoise:
        return self.robot_noise.get(robot, self.input_noise)

    def gate(self):
        """NIS thresholds by number of components (entry 0 unused), or ``None``."""
        if self.gate_probability is None:
            return None
        return np.array([np.inf, *chi2_quantiles(self.gate_probability)])

    def prior(self, z: float, leader_observes: bool) -> SightingPrior:
        return SightingPrior(float(z), bool(leader_observes), self.bearing_sigma, self.range_min, self.range_max,
                             self.range_hypotheses, self.heading_hypotheses)


def chi2_quantiles(p: float):
    """Quantiles ``p`` of the chi-square distribution with 1 and 2 degrees of freedom.

    Closed forms: with one degree of freedom the square of the standard normal's
    ``(1 + p) / 2`` quantile; with two, ``-2 ln(1 - p)``.
    """
    from statistics import NormalDist

    if not 0.0 < p < 1.0:
        raise ValueError(f"a gate probability must lie in (0, 1), got {p}")
    return NormalDist().inv_cdf(0.5 + 0.5 * p) ** 2, -2.0 * np.log1p(-p)


# ---------------------------------------------------------------------------- the clock
def held_input_integral(t, v, omega, lag=0.0, scale=(1.0, 1.0)):
    """The integral of a held input stream as a function of time.

    Each sample holds from its stamp (moved by ``lag``) until the next; before the first the
    input is zero (the robot at rest); after the last it holds.

    Returns
    -------
    callable
        ``I(tq)`` of shape ``tq.shape + (2,)``: ``int_{-inf}^{tq} u dt`` of ``(v, omega)``.
    """
    ts = np.asarray(t, dtype=float) + float(lag)
    u = np.stack([np.asarray(v, dtype=float), np.asarray(omega, dtype=float)], axis=-1) * np.asarray(scale, dtype=float)
    if ts.size == 0:
        return lambda tq: np.zeros(np.shape(tq) + (2,))
    C = np.concatenate([np.zeros((1, 2)), np.cumsum(u[:-1] * np.diff(ts)[:, None], axis=0)])

    def integral(tq):
        tq = np.asarray(tq, dtype=float)
        k = np.searchsorted(ts, tq, side="right") - 1
        ok = k >= 0
        kk = np.clip(k, 0, None)
        out = C[kk] + u[kk] * (tq - ts[kk])[..., None]
        return np.where(ok[..., None], out, 0.0)

    return integral


@dataclass(frozen=True)
class Timeline:
    """A recording's clock and everything the estimators read at each of its times.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Clock times, s: sighting stamps (less the latency), the grid, the record times.
    u : dict of int to ndarray, shape (T - 1, 2)
        Each robot's mean actual input over ``[t[k], t[k+1])``.
    sightings : Sightings
        The sightings on the clock (stamps less the latency), sorted.
    first : ndarray of int, shape (T + 1,)
        Sightings ``first[k]:first[k+1]`` fall at ``t[k]``.
    record : ndarray of bool, shape (T,)
        Whether ``t[k]`` is a record time.
    """

    t: np.ndarray
    u: dict
    sightings: object
    first: np.ndarray
    record: np.ndarray

    @classmethod
    def build(cls, log, options: AsyncOptions, t0: float | None = None, t1: float | None = None) -> "Timeline":
        """The clock of ``log`` from ``t0`` to ``t1`` (default: the whole recording)."""
        t0 = log.t_start if t0 is None else float(t0)
        t1 = log.t_end if t1 is None else float(t1)
        if not t1 > t0:
            raise ValueError(f"the recording spans no time ({t0:g} to {t1:g} s)")
        sg = log.sightings
        ts = _us(sg.t - options.latency)
        keep = (ts >= t0) & (ts <= t1)
        order = np.argsort(ts[keep], kind="stable")
        # the log's own sightings type (it validates what it holds), shifted and kept
        sg = replace(sg, t=ts[keep][order], observer=sg.observer[keep][order], target=sg.target[keep][order],
                     bearing=sg.bearing[keep][order], range=sg.range[keep][order])
        rec = _us(np.arange(np.ceil(t0 / options.record_every) * options.record_every, t1 + 1e-9,
                            options.record_every))
        parts = [rec, sg.t, _us(np.array([t0, t1]))]
        if options.step > 0:
            parts.append(_us(np.arange(t0, t1, options.step)))
        else:
            for s in log.inputs.values():
                st = _us(s.t + options.lag)
                parts.append(st[(st >= t0) & (st <= t1)])
        t = np.unique(np.concatenate([np.asarray(p, dtype=float) for p in parts]))
        first = np.searchsorted(sg.t, t, side="left")
        first = np.append(first, len(sg))
        record = np.isin(t, rec)
        u = {}
        dt = np.diff(t)
        for r in log.robots:
            s = log.inputs[r]
            integral = held_input_integral(s.t, s.v, s.omega, options.lag, options.scale_of(r))
            u[r] = np.diff(integral(t), axis=0) / dt[:, None]
        return cls(t=t, u=u, sightings=sg, first=first, record=record)

    def at(self, k: int):
        """Indices of the sightings at clock time ``k``."""
        return range(int(self.first[k]), int(self.first[k + 1]))


def _us(t):
    """Times rounded to the microsecond: the clock's resolution, so that equal stamps merge."""
    return np.round(np.asarray(t, dtype=float) * 1e6) / 1e6


def input_process_noise(s, dt, noise_f, noise_l, d=0.0):
    """Per-step process noise of white input noise through eq. (2).

    Parameters
    ----------
    s : ndarray, shape (..., 3)
    dt : float
    noise_f, noise_l : ndarray, shape (..., 2)
        Densities ``(sigma_v, sigma_omega)`` of the follower's and the leader's inputs.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``dt G(s) diag(sigma^2) G(s)^T``.
    """
    G = G_matrix(s, d)
    var = np.concatenate(np.broadcast_arrays(np.asarray(noise_f, dtype=float), np.asarray(noise_l, dtype=float)), -1) ** 2
    return dt * (G * var[..., None, :]) @ np.swapaxes(G, -1, -2)


# ---------------------------------------------------------------------------- blocks of a belief
def _map_fields(value, n, fn):
    if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n:
        return fn(value)
    if isinstance(value, list) and len(value) == n:
        return fn(value)
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_map_fields(v, n, fn) for v in value)
    return value


def take_blocks(belief, idx, n: int):
    """The belief of blocks ``idx`` of the first batch axis (of length ``n``): every array
    field with that leading axis, every list of one entry per block (generators)."""
    idx = np.asarray(idx, dtype=np.int64)

    def fn(v):
        return [v[i] for i in idx] if isinstance(v, list) else v[idx]

    return type(belief)(*(_map_fields(v, n, fn) for v in belief))


def put_blocks(belief, idx, sub, n: int):
    """``belief`` with blocks ``idx`` replaced by those of ``sub`` (see :func:`take_blocks`)."""
    idx = np.asarray(idx, dtype=np.int64)
    out = []
    for v, w in zip(belief, sub):
        out.append(_put(v, w, idx, n))
    return type(belief)(*out)


def _put(v, w, idx, n):
    if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n and isinstance(w, np.ndarray):
        v = v.copy()
        v[idx] = w
        return v
    if isinstance(v, list) and len(v) == n and isinstance(w, list):
        v = list(v)
        for i, g in zip(idx, w):
            v[i] = g
        return v
    if isinstance(v, tuple) and not hasattr(v, "_fields") and isinstance(w, tuple):
        return tuple(_put(a, b, idx, n) for a, b in zip(v, w))
    return v


def _take_hypotheses(belief, sel, n: int):
    """Along the hypothesis axis (the second, of the length of ``belief.s``'s): ``sel`` (n, H')
    indices."""
    rows = np.arange(n)[:, None]
    H = belief.s.shape[1]

    def fn(v):
        if isinstance(v, list):
            return v
        return v[rows, sel] if v.ndim >= 2 and v.shape[1] == H else v

    return type(belief)(*(_map_fields(v, n, fn) for v in belief))


# ---------------------------------------------------------------------------- pairwise
@dataclass(frozen=True)
class PairwiseResult:
    """Estimates of ordered pairs on a recording's record times.

    Attributes
    ----------
    pairs : list of (int, int)
        ``(leader, follower)`` per block.
    t : ndarray, shape (N,)
        Record times, s.
    s : ndarray, shape (B, N, 3)
        Estimate ``(rho, psi, beta)`` (the mixture's mean); NaN before the pair's first sighting.
    P : ndarray, shape (B, N, 3, 3)
        Its covariance.
    started : ndarray, shape (B,)
        Time of each pair's first sighting, s (NaN: never seen).
    stats : list of dict
        Per pair: ``sightings`` applied, ``gated`` (refused by the most probable hypothesis),
        ``restarts``.
    estimator : str
    wall_time_s : float
    """

    pairs: list
    t: np.ndarray
    s: np.ndarray
    P: np.ndarray
    started: np.ndarray
    stats: list
    estimator: str
    mode: str = "pairwise"
    wall_time_s: float = 0.0
    extra: dict = field(default_factory=dict)


def _pair_index(pairs, robots):
    idx = {r: k for k, r in enumerate(robots)}
    table = np.full((len(robots), len(robots)), -1, dtype=np.int64)
    for b, (i, j) in enumerate(pairs):
        table[idx[i], idx[j]] = b
    return idx, table


def run_pairwise(log, pairs, estimator: Estimator, options: AsyncOptions = AsyncOptions(),
                 progress: Callable[[float, float], None] | None = None, timeline: Timeline | None = None,
                 t_stop: float | None = None, prior=None, process_noise=None, joint_R=None,
                 rngs=None) -> PairwiseResult:
    """Run ``estimator`` on every ordered pair of ``pairs`` over the events of ``log``.

    At each clock time the sightings of a pair are one update of its filter: the leader's view
    of the follower is the component ``psi``, the follower's view of the leader the component
    ``psi + beta + pi`` (rows of :mod:`omniform.models.bearings`); both at one stamp make the
    paper's two-component output.

    Parameters
    ----------
    log : EventLog
    pairs : sequence of (int, int)
        ``(leader, follower)``.
    estimator : Estimator
        Any estimator of the seam (``ekf``, ``iekf``, ``ukf``, ``mp-ekf``, ``pf``).
    options : AsyncOptions
    progress : callable, optional
        ``progress(t, t_end)`` now and then.
    timeline : Timeline, optional
        A prebuilt clock (default: built from ``log`` and ``options``).
    t_stop : float, optional
        Stop at this time (default: the end of the clock).
    prior : dict of (int, int) to (ndarray (3,), ndarray (3, 3)), optional
        A given prior ``s(0|-1), P(0|-1)`` of every pair at the clock's first time, in place of
        the sightings-only start (the paper's setting).
    process_noise : (ndarray (3, 3), float), optional
        ``(Q, T_c)``: the per-step process noise of a loop of period ``T_c``, scaled by
        ``dt / T_c`` (as :func:`omniform.simulation.closed_loop_predict` does), in place of the
        input noise densities.
    joint_R : ndarray (2, 2), optional
        Covariance of the two components ``(psi, psi + beta + pi)`` seen at one stamp (default:
        ``bearing_sigma**2 I``, two cameras with independent errors).
    rngs : list of np.random.Generator, optional
        One generator per pair for stochastic estimators (default: children of
        ``options.seed``).

    Returns
    -------
    PairwiseResult
    """
    import time as _time

    wall0 = _time.perf_counter()
    pairs = [(int(i), int(j)) for i, j in pairs]
    for i, j in pairs:
        if i == j or i not in log.robots or j not in log.robots:
            raise ValueError(f"pair {i}->{j}: leader and follower must be two robots of the recording ({list(log.robots)})")
    tl = Timeline.build(log, options) if timeline is None else timeline
    B = len(pairs)
    ridx, table = _pair_index(pairs, log.robots)
    leaders = np.array([i for i, _ in pairs])
    followers = np.array([j for _, j in pairs])
    U = np.stack([tl.u[r] for r in log.robots], axis=1)  # (T-1, robots, 2)
    li = np.array([ridx[i] for i in leaders])
    fi = np.array([ridx[j] for j in followers])
    nz_f = np.array([[options.noise_of(j).v, options.noise_of(j).omega] for j in followers])
    nz_l = np.array([[options.noise_of(i).v, options.noise_of(i).omega] for i in leaders])
    gate = options.gate()
    R = np.eye(2) * options.bearing_sigma**2 if joint_R is None else np.asarray(joint_R, dtype=float)
    eps = options.outlier_probability
    if rngs is None:
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(options.seed).spawn(B)]
    elif len(rngs) != B:
        raise ValueError(f"rngs: one generator per pair ({B}), got {len(rngs)}")
    rows = np.stack([LEADER_SEES, FOLLOWER_SEES])  # measurement rows of the two components

    belief = None
    logw = owner = None
    H = None
    started = np.full(B, np.nan)
    live = np.zeros(B, dtype=bool)
    stats = [{"sightings": 0, "gated": 0, "restarts": 0} for _ in range(B)]
    refused_run = np.zeros(B, dtype=np.int64)
    restart_next = np.zeros(B, dtype=bool)
    if prior is not None:
        missing = [p for p in pairs if p not in prior]
        if missing:
            raise ValueError(f"prior: no prior for pair(s) {missing}")
        s0 = np.stack([np.asarray(prior[p][0], dtype=float) for p in pairs])[:, None, :]
        P0 = np.stack([np.asarray(prior[p][1], dtype=float) for p in pairs])[:, None, :, :]
        belief = estimator.init(s0, P0, rngs=rngs)
        H = 1
        logw = np.zeros((B, 1))
        owner = np.zeros((B, 1), dtype=np.int64)
        live[:] = True
        started[:] = tl.t[0]

    n_rec = int(tl.record.sum())
    rec_t = tl.t[tl.record]
    S_out = np.full((B, n_rec, 3), np.nan)
    P_out = np.full((B, n_rec, 3, 3), np.nan)
    r_k = 0
    T = tl.t.size
    stop = T if t_stop is None else int(np.searchsorted(tl.t, t_stop, side="right"))
    sg = tl.sightings
    for k in range(stop):
        # ---- sightings at t[k]: per pair, the components (psi, psi + beta + pi) seen now
        todo: dict[int, list] = {}
        for q in tl.at(k):
            a, c, z = int(sg.observer[q]), int(sg.target[q]), float(sg.bearing[q])
            for b, comp, val in ((table[ridx[a], ridx[c]], 0, z), (table[ridx[c], ridx[a]], 1, wrap_angle(z - np.pi))):
                if b < 0:
                    continue
                slots = todo.setdefault(int(b), [])
                if not slots or not np.isnan(slots[-1][comp]):
                    slots.append([np.nan, np.nan])
                slots[-1][comp] = float(val)
        for b, slots in todo.items():
            for y_b in slots:
                if not live[b] or restart_next[b]:
                    comp = 0 if not np.isnan(y_b[0]) else 1
                    z = y_b[0] if comp == 0 else float(wrap_angle(y_b[1] + np.pi))
                    sub, lw = estimator.init_mixture([options.prior(z, comp == 0)], rngs=[rngs[b]])
                    if belief is None:
                        H = lw.shape[1]
                        belief = _tile_first(sub, B, rngs)
                        logw = np.zeros((B, H))
                        owner = np.tile(np.arange(H), (B, 1))
                    elif lw.shape[1] > H:  # a fresh bank after a compaction: room for it again
                        belief, logw, owner, H = _expand(belief, logw, owner, B, lw.shape[1])
                    belief = put_blocks(belief, [b], sub, B)
                    logw[b] = lw[0]
                    owner[b] = np.arange(H)
                    if not live[b]:
                        started[b] = tl.t[k]
                    else:
                        stats[b]["restarts"] += 1
                    live[b] = True
                    restart_next[b] = False
                    refused_run[b] = 0
                    continue
                y = np.broadcast_to(np.asarray(y_b, dtype=float), (1, H, 2))
                C = np.broadcast_to(rows, (1, H, 2, 3))
                sub = take_blocks(belief, [b], B)
                sub, upd = estimator.update(sub, y, R, gate=gate, C=C)
                sub = estimator.floor_range(sub, options.rho_floor)
                sub, _ = estimator.repair(sub, options.eigenvalue_floor)
                stats[b]["sightings"] += int(np.count_nonzero(~np.isnan(y_b)))
                best = int(np.argmax(logw[b]))
                if H > 1:
                    # weights: robust likelihood of every hypothesis's innovation
                    m = int(np.count_nonzero(~np.isnan(y_b)))
                    used = ~np.isnan(np.asarray(y_b))
                    Su = upd.S[0][:, used][:, :, used]
                    det = np.linalg.det(Su)
                    lik = (1 - eps) * np.exp(-0.5 * upd.nis[0]) / np.sqrt((2 * np.pi) ** m * det) + eps / (2 * np.pi) ** m
                    lw = logw[b] + np.log(lik)
                    lw -= lw.max()
                    best = int(np.argmax(lw))
                else:
                    lw = logw[b]
                if bool(upd.rejected[0, best]):
                    stats[b]["gated"] += 1
                    refused_run[b] += 1
                    if options.reacquire_after and refused_run[b] >= options.reacquire_after:
                        restart_next[b] = True
                else:
                    refused_run[b] = 0
                if H > 1:
                    # prune: hypotheses of negligible weight become copies of the best one
                    w = np.exp(lw)
                    w /= w.sum()
                    weak = w < options.prune
                    if weak.any():
                        sel = np.arange(H)
                        sel[weak] = best
                        sub = _take_hypotheses(sub, sel[None, :], 1)
                        n = 1 + int(weak.sum())
                        lw = np.where(weak | (np.arange(H) == best), np.log(w[best] / n),
                                      np.log(np.maximum(w, 1e-300)))
                        owner[b, weak] = owner[b, best]
                belief = put_blocks(belief, [b], sub, B)
                logw[b] = lw
        # ---- fewer hypotheses once most are copies of others
        if belief is not None and H > 1 and tl.record[k] and r_k % 50 == 0:
            belief, logw, owner, H = _compact(belief, logw, owner, live, B)
        # ---- record
        if tl.record[k]:
            if belief is not None and live.any():
                if H > 1:
                    m, Pm, _ = mixture_moments(belief.s, belief.P, logw)
                else:
                    m, Pm = belief.s[:, 0], belief.P[:, 0]
                S_out[live, r_k] = m[live]
                P_out[live, r_k] = Pm[live]
            r_k += 1
        # ---- predict to t[k+1]
        if k + 1 >= T or belief is None:
            continue
        dt = float(tl.t[k + 1] - tl.t[k])
        idx = np.flatnonzero(live)  # the pairs not yet seen are placeholders: not predicted
        if idx.size == 0:
            continue
        n_live = idx.size
        sub = belief if n_live == B else take_blocks(belief, idx, B)
        uf = np.broadcast_to(U[k, fi[idx]][:, None, :], (n_live, H, 2))
        ul = np.broadcast_to(U[k, li[idx]][:, None, :], (n_live, H, 2))
        if process_noise is None:
            Qd = input_process_noise(sub.s, dt, nz_f[idx][:, None, :], nz_l[idx][:, None, :], options.d)
        else:
            Q, Tc = process_noise
            Qd = np.broadcast_to(np.asarray(Q, dtype=float) * (dt / float(Tc)), (n_live, H, 3, 3))
        sub = estimator.predict(sub, uf, ul, options.d, dt, Qd)
        sub = estimator.floor_range(sub, options.rho_floor)
        belief = sub if n_live == B else put_blocks(belief, idx, sub, B)
        if progress is not None and k % 2000 == 0:
            progress(float(tl.t[k]), float(tl.t[-1]))
    return PairwiseResult(pairs=pairs, t=rec_t[:r_k], s=S_out[:, :r_k], P=P_out[:, :r_k], started=started,
                          stats=stats, estimator=estimator.kind, wall_time_s=_time.perf_counter() - wall0)


def _compact(belief, logw, owner, live, B):
    """Drop the copies: with every pair down to ``H'`` distinct hypotheses (at most half the
    slots), keep ``H'`` slots per pair, each distinct hypothesis once with the weight of all its
    copies, padded with copies of the most probable one (which share its weight)."""
    H = logw.shape[1]
    distinct = [np.unique(owner[b]).size if live[b] else 1 for b in range(B)]
    Hn = max(distinct)
    if Hn > H // 2:
        return belief, logw, owner, H
    sel = np.zeros((B, Hn), dtype=np.int64)
    new_lw = np.zeros((B, Hn))
    new_owner = np.tile(np.arange(Hn), (B, 1))
    for b in range(B):
        if not live[b]:
            sel[b] = np.arange(Hn) % H
            continue
        w = np.exp(logw[b] - logw[b].max())
        ids, inv = np.unique(owner[b], return_inverse=True)
        tot = np.bincount(inv, weights=w, minlength=ids.size)
        reps = np.array([int(np.flatnonzero(inv == g)[0]) for g in range(ids.size)])
        order = np.argsort(-tot)
        reps, tot = reps[order], tot[order]
        pad = Hn - reps.size
        sel[b, :reps.size] = reps
        sel[b, reps.size:] = reps[0]
        lw = np.log(np.maximum(tot, 1e-300))
        lw[0] -= np.log(1 + pad)
        new_lw[b, :reps.size] = lw
        new_lw[b, reps.size:] = lw[0]
        new_owner[b, reps.size:] = 0
    return _take_hypotheses(belief, sel, B), new_lw, new_owner, Hn


def _expand(belief, logw, owner, B, Hn):
    """``Hn`` slots per pair: the present ones, then copies of each pair's most probable
    hypothesis (sharing its weight)."""
    H = logw.shape[1]
    best = np.argmax(logw, axis=1)
    sel = np.concatenate([np.tile(np.arange(H), (B, 1)), np.repeat(best[:, None], Hn - H, axis=1)], axis=1)
    lw = np.concatenate([logw, np.repeat(logw[np.arange(B), best][:, None], Hn - H, axis=1)], axis=1)
    share = np.log(1 + Hn - H)
    lw[np.arange(B), best] -= share
    lw[:, H:] -= share
    own = np.concatenate([owner, np.repeat(owner[np.arange(B), best][:, None], Hn - H, axis=1)], axis=1)
    return _take_hypotheses(belief, sel, B), lw, own, Hn


def _tile_first(sub, B, rngs):
    """A belief of ``B`` copies of the single block ``sub`` (placeholders until each starts);
    a list of generators becomes ``rngs``, one per block."""

    def fn(v):
        if isinstance(v, list):
            return list(rngs)
        return np.repeat(v, B, axis=0)

    return type(sub)(*(_map_fields(v, 1, fn) for v in sub))
