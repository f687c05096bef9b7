"""Monte Carlo simulation of the closed loop of Sec. V-A, batched over trials and followers."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..estimation import nees
from ..estimation.pcrb import posterior_crb, true_measurement_covariance
from ..geometry import follower_poses_from_polar, polar_from_poses
from ..models import det_jbar, unicycle_step
from ..scenarios import Scenario
from ..scenarios.limits import check_run_size, simulate_bytes
from .sensor import make_sensor
from .params import LoopParams, leader_inputs
from .result import (HEALTH_DIVERGING, HEALTH_LOST, HEALTH_REJECTED, HEALTH_REPAIRED, HEALTH_SAFETY,
                     SimulationResult)
from .step import LoopState, closed_loop_predict, closed_loop_update

__all__ = ["simulate", "trial_seed_sequence", "initial_state"]

#: Steps of noise drawn at once from each trial's generators. Draws are sequential, so the
#: numbers a trial sees do not depend on this value.
NOISE_CHUNK = 256


def trial_seed_sequence(seed: int, trial: int) -> np.random.SeedSequence:
    """Seed sequence of trial ``trial`` of a run seeded with ``seed``.

    Equal to ``np.random.SeedSequence(seed).spawn(N)[trial]`` for any ``N > trial``, so a trial
    can be replayed alone. Each trial spawns two streams: measurement noise, then process noise.
    """
    return np.random.SeedSequence(entropy=seed, spawn_key=(trial,))


#: The random streams of a trial, by their index among the trial's children: measurement
#: noise and the truth's process noise (drawn by :class:`NoiseStreams`), image noise of the
#: vision sensor, injected sensor faults, the estimator's own draws (particle filter).
STREAM_MEASUREMENT, STREAM_PROCESS, STREAM_RENDER, STREAM_FAULTS, STREAM_ESTIMATOR = 0, 1, 2, 3, 4


def stream_generators(seed: int, indices, stream: int) -> list[np.random.Generator]:
    """One generator per trial of ``indices`` for the trial's child stream ``stream``
    (``SeedSequence(seed, spawn_key=(trial, stream))``, the ``stream``-th child of
    :func:`trial_seed_sequence`)."""
    return [
        np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy=seed, spawn_key=(int(i), stream))))
        for i in indices
    ]


class VisionStats:
    """Running statistics of the vision front end: bearing errors and detection counts."""

    NAMES = ("xi", "psi", "eta")

    def __init__(self):
        self.err = []
        self.found = []

    def add(self, meas) -> None:
        self.err.append(np.asarray(meas.error))
        self.found.append(np.asarray(meas.detected))

    def summary(self) -> dict:
        err = np.degrees(np.stack(self.err, 1))  # (N, K, q, 3)
        found = np.stack(self.found, 1)
        out = {"frames": int(found.shape[0] * found.shape[1] * (1 + found.shape[2]))}
        for j, name in enumerate(self.NAMES + ("all",)):
            e = err[..., j] if j < 3 else err
            f = found[..., j] if j < 3 else found
            e = e[np.isfinite(e)]
            out[name] = {
                "bias_deg": float(e.mean()) if e.size else None,
                "rms_deg": float(np.sqrt(np.mean(e**2))) if e.size else None,
                "max_abs_deg": float(np.abs(e).max()) if e.size else None,
                "detection_rate": float(f.mean()),
                "missing": int((~f).sum()),
            }
        return out


def prior_covariance(sc: Scenario) -> np.ndarray:
    """The prior ``P(0|-1)`` (q, 3, 3) of the scenario (``estimator.P0_diag``): what the
    estimator starts from and the bound's prior information, whatever moments a sampling
    estimator's initial belief happens to have."""
    return np.stack([np.diag(r) for r in sc.per_follower(sc.estimator.P0_diag)])


def initial_state(sc: Scenario, params: LoopParams, n_trials: int, seed: int | None = None,
                  trial_indices=None):
    """True initial poses and the estimator's prior ``s(0|-1), P(0|-1)`` for ``n_trials``
    trials.

    A stochastic estimator draws from each trial's :data:`STREAM_ESTIMATOR` stream of ``seed``
    (default: the scenario's) for the trials ``trial_indices`` (default ``0 .. n_trials-1``).
    """
    s0 = np.asarray(sc.followers.s0, dtype=float)
    leader = np.broadcast_to(np.asarray(sc.leader.initial_pose, float), (n_trials, 3)).copy()
    followers = follower_poses_from_polar(leader, np.broadcast_to(s0, (n_trials,) + s0.shape), params.d)
    s_hat = s0.copy()
    s_hat[:, 0] *= sc.estimator.initial_range_scale
    P0 = prior_covariance(sc)
    s_prior = np.broadcast_to(s_hat, (n_trials,) + s_hat.shape).copy()
    P_prior = np.broadcast_to(P0, (n_trials,) + P0.shape).copy()
    rngs = None
    if params.estimator.stochastic:
        indices = np.arange(n_trials) if trial_indices is None else trial_indices
        rngs = stream_generators(sc.seed if seed is None else seed, indices, STREAM_ESTIMATOR)
    belief = params.estimator.init(s_prior, P_prior, rngs)
    prior = LoopState(s=belief.s, P=belief.P, belief=belief)
    return leader, followers, prior


class NoiseStreams:
    """Per-trial standard-normal streams, drawn in chunks of :data:`NOISE_CHUNK` steps."""

    def __init__(self, seqs, q, dims):
        self.gens = [[np.random.Generator(np.random.PCG64(c)) for c in s.spawn(len(dims))] for s in seqs]
        self.q, self.dims = q, dims
        self.buf = [None] * len(dims)
        self.start = -1

    def chunk(self, steps):
        """The next ``steps`` steps of every stream: one (N, steps, q, dim) array (or None)."""
        return [
            np.stack([g[j].standard_normal((steps, self.q, dim)) for g in self.gens], 0) if dim else None
            for j, dim in enumerate(self.dims)
        ]

    def get(self, k):
        """Standard normals for step ``k``: a list with one (N, q, dim) array per stream."""
        if self.start < 0 or k >= self.start + NOISE_CHUNK:
            self.start = k
            self.buf = self.chunk(NOISE_CHUNK)
        i = k - self.start
        return [b[:, i] if b is not None else None for b in self.buf]


def simulate(
    sc: Scenario,
    trials: int | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    trial_indices=None,
    bound: bool = True,
) -> SimulationResult:
    """Run the closed loop of the scenario over Monte Carlo trials.

    Each step ``k`` (``t_k = k T_c``): the sensor measures ``y(k)`` on the true poses; the EKF
    updates ``s(k|k-1) -> s(k|k)``; the scenario's controller (by default eqs. (19)-(20))
    computes ``u_F(k)`` on ``s(k|k)``, through the safety filter if it is on; the world moves every robot exactly along its arc for ``T_c``
    (:func:`~omniform.models.unicycle_step`); the EKF predicts ``s(k+1|k)``.

    Parameters
    ----------
    sc : Scenario, str, path or dict
        The scenario; a built-in name or a file is loaded with
        :func:`~omniform.scenarios.load_scenario`, a mapping of fields validated with
        :func:`~omniform.scenarios.validate_scenario` (:func:`omniform.arguments.scenario`).
    trials : int, optional
        Number of trials ``N`` (default: the scenario's); an integer >= 1 (not a float, a
        boolean or text).
    seed : int, optional
        Root seed (default: the scenario's), an integer in ``0 .. 2**63 - 1``. Trial ``i``
        uses :func:`trial_seed_sequence`.
    progress : callable, optional
        Called as ``progress(k, K)`` every few hundred steps.
    trial_indices : sequence of int, optional
        Run only these trial numbers of the ``seed`` (e.g. ``[437]`` to replay trial 437 alone):
        distinct integers in ``0 .. 2**32 - 1``.
    bound : bool
        Compute the posterior Cramér-Rao bound along the true trajectories
        (:attr:`SimulationResult.pcrb`; default). Computed for the noisy-angle sensor with
        positive noise only: the vision sensor's error distribution is not modelled.

    Returns
    -------
    SimulationResult

    Raises
    ------
    omniform.arguments.ArgumentError
        For an argument of the wrong kind (also a ``TypeError``) or out of range, naming it.
    omniform.scenarios.ScenarioError
        For an invalid scenario, or a run too large for the memory budget (refused before
        anything is allocated).
    """
    from .. import arguments as args

    sc = args.scenario(sc, "sc")
    N, indices = args.run_trials(trials, trial_indices, sc.trials)
    seed = sc.seed if seed is None else args.seed(seed)
    args.callback("progress", progress)
    check_run_size(simulate_bytes(sc, N), f"simulating {N} trials × {sc.steps} samples × {sc.q} followers",
                   "lower duration, raise dt, or run fewer trials (--trials) or followers")
    if indices is None:  # built once the run is known to fit
        indices = np.arange(N)
    params = LoopParams.from_scenario(sc)
    sensor = make_sensor(sc, params)
    q, K, dt = params.q, sc.steps, sc.dt
    t = np.arange(K) * dt
    u_leader = leader_inputs(sc, t)

    leader, followers, prior = initial_state(sc, params, N, seed, indices)
    P0 = prior_covariance(sc)
    seqs = [trial_seed_sequence(seed, int(i)) for i in indices]
    is_vision = sc.sensor.kind == "vision"
    rngs = stream_generators(seed, indices, STREAM_RENDER) if is_vision else None
    stats = VisionStats() if is_vision else None
    snap_steps = (
        {int(round(ts / dt)): ts for ts in sc.sensor.vision.snapshot_times if ts <= sc.duration + 1e-9}
        if is_vision
        else {}
    )
    snap_sensor = None
    if snap_steps:
        from dataclasses import replace

        snap_sensor = replace(sensor, keep_frames=True)
    frames = {}
    injector = None
    if sc.faults.active:
        from ..sensing.faults import FaultInjector

        injector = FaultInjector(sc.faults, q, stream_generators(seed, indices, STREAM_FAULTS))
    streams = NoiseStreams(seqs, q, [sensor.noise_dim, 3 if sc.truth.process_noise else 0])
    chol_Qd = np.linalg.cholesky(params.Qd) if sc.truth.process_noise else None

    out = dict(
        leader_pose=np.empty((N, K, 3)),
        follower_pose=np.empty((N, K, q, 3)),
        s_true=np.empty((N, K, q, 3)),
        s_est=np.empty((N, K, q, 3)),
        P=np.empty((N, K, q, 3, 3)),
        y=np.empty((N, K, q, 2)),
        u_follower=np.empty((N, K, q, 2)),
        nis=np.empty((N, K, q)),
        health=np.zeros((N, K, q), dtype=np.uint8),
    )
    report_every = max(1, K // 50)
    for k in range(K):
        meas_noise, proc_noise = streams.get(k)
        if k in snap_steps:
            meas = snap_sensor.measure(leader, followers, meas_noise, rngs)
            frames[snap_steps[k]] = meas.frames[0]
        else:
            meas = sensor.measure(leader, followers, meas_noise, rngs)
        if stats is not None:
            stats.add(meas)
        if injector is not None:
            meas = injector.apply(meas, t[k])
        u_l = np.broadcast_to(u_leader[k], (N, 2))
        upd, u_f = closed_loop_update(prior, meas.y, u_l, params)
        out["leader_pose"][:, k] = leader
        out["follower_pose"][:, k] = followers
        out["s_true"][:, k] = polar_from_poses(leader, followers, params.d)
        out["s_est"][:, k] = upd.s
        out["P"][:, k] = upd.P
        out["y"][:, k] = meas.y
        out["u_follower"][:, k] = u_f
        out["nis"][:, k] = upd.nis
        out["health"][:, k] = (
            upd.rejected * HEALTH_REJECTED + upd.lost * HEALTH_LOST
            + upd.diverging * HEALTH_DIVERGING + upd.repaired * HEALTH_REPAIRED
            + upd.safety_active * HEALTH_SAFETY
        )
        if k + 1 < K:
            prior = closed_loop_predict(upd, u_f, u_l, params)
            leader = unicycle_step(leader, u_l[:, 0], u_l[:, 1], dt)
            followers = unicycle_step(followers, u_f[..., 0], u_f[..., 1], dt)
            if chol_Qd is not None:
                s = polar_from_poses(leader, followers, params.d)
                s = s + (chol_Qd @ proc_noise[..., None])[..., 0]
                followers = follower_poses_from_polar(leader, s, params.d)
        if progress is not None and (k % report_every == 0 or k == K - 1):
            progress(k + 1, K)

    u_l_b = u_leader[None, :, None, :]
    det_j = det_jbar(out["s_true"], out["u_follower"], u_l_b, params.d)
    det_j_est = det_jbar(out["s_est"], out["u_follower"], u_l_b, params.d)
    nees_k = nees(out["s_true"], out["s_est"], out["P"]).sum(axis=-1).mean(axis=0)
    pcrb = None
    R_true = true_measurement_covariance(sc.sensor.sigma)
    # the bound needs the sensor's noise model: the noisy-angle sensor with positive noise (the
    # vision sensor's errors come from the images, whose distribution is not modelled)
    if bound and sc.sensor.kind == "angles" and np.all(np.diag(R_true) > 0):
        pcrb = posterior_crb(
            out["s_true"], out["u_follower"], u_leader, params.d, dt, P0, R_true,
            params.Qd if sc.truth.process_noise else None, present=~np.isnan(out["y"]),
        ).mean(axis=0)
    return SimulationResult(
        scenario=sc.to_dict(),
        seed=seed,
        trial_indices=indices,
        t=t,
        u_leader=u_leader,
        d=params.d,
        dt=dt,
        nees=nees_k,
        pcrb=pcrb,
        rho_rms=np.sqrt(np.mean((out["s_true"][..., 0] - out["s_est"][..., 0]) ** 2, axis=0)),
        det_j=det_j,
        det_j_est=det_j_est,
        extra={
            **({"vision": stats.summary()} if stats is not None else {}),
            **({"faults": injector.counts} if injector is not None else {}),
        },
        frames=frames or None,
        **out,
    )
