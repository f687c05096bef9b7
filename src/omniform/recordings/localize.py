"""Relative localization of a team from its recording: the whole pipeline, as a result object.

:func:`localize` reads nothing and draws nothing: it takes an :class:`EventLog`, the pairs
wanted and the settings (:class:`~omniform.recordings.config.RecordingConfig`), runs

* ``mode="formation"`` (default): each leader's formation-wide filter
  (:func:`omniform.estimation.network.run_formation`), every pair estimated by its own filter
  (``estimator``, any of the seam's) from its first sighting until the formation starts;
* ``mode="pairwise"``: the paper's filter on each ordered pair alone
  (:func:`omniform.estimation.asynchronous.run_pairwise`);

then, with ``smooth=True``, the pose graph of the whole recording started from the filter
(:func:`omniform.estimation.smoother.smooth_recording`), and scores both against the truth
where the recording has it (:mod:`omniform.recordings.metrics`). :class:`LocalizationRun`
saves itself (``estimates.npz``, ``summary.json``) so that figures are redrawn from files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config import RecordingConfig
from .events import EventLog, RecordingError
from .metrics import pair_metrics, summarize_pairs

__all__ = ["LocalizationRun", "localize", "resolve_pairs", "MODES"]

#: Modes of :func:`localize`.
MODES = ("formation", "pairwise")


def resolve_pairs(log: EventLog, leader=None, followers=None, all_pairs: bool = False):
    """``(leaders, followers_of)`` for the requested pairs.

    ``all_pairs`` (or neither ``leader`` nor ``followers``): every robot leads all the others.
    ``leader`` alone: it leads all the others. Robot numbers are checked against the recording.
    """
    robots = list(log.robots)
    if all_pairs or (leader is None and not followers):
        if leader is not None or followers:
            raise RecordingError("--all-pairs takes no --leader or --followers")
        return robots, {i: [j for j in robots if j != i] for i in robots}
    if leader is None:
        raise RecordingError("--followers needs --leader")
    leader = int(leader)
    if leader not in robots:
        raise RecordingError(f"--leader {leader}: no such robot in the recording (robots: {robots})")
    fl = [j for j in robots if j != leader] if not followers else [int(j) for j in followers]
    bad = [j for j in fl if j not in robots]
    if bad:
        raise RecordingError(f"--followers: no robot(s) {bad} in the recording (robots: {robots})")
    if leader in fl:
        raise RecordingError(f"--followers: the leader {leader} cannot follow itself")
    if len(set(fl)) != len(fl):
        raise RecordingError(f"--followers: robot(s) named twice in {fl}")
    return [leader], {leader: fl}


@dataclass
class LocalizationRun:
    """Estimates of a recording and their scores.

    Attributes
    ----------
    log : EventLog
    filtered : PairwiseResult
        The causal estimate (from the sightings alone, no truth).
    smoothed : PairwiseResult or None
    metrics, smoothed_metrics : list of dict
        Per pair (:func:`~omniform.recordings.metrics.pair_metrics`); error fields ``None``
        without truth.
    config : RecordingConfig
    mode, estimator : str
    timings : dict
        Wall time of each stage, s.
    """

    log: EventLog
    filtered: object
    smoothed: object | None
    metrics: list
    smoothed_metrics: list | None
    config: RecordingConfig
    mode: str
    estimator: str
    timings: dict = field(default_factory=dict)
    graph: object | None = None

    def summary(self) -> dict:
        """``summary.json``: the pairs with their scores, the run's settings and diagnostics."""
        ex = dict(self.filtered.extra or {})
        start = {
            "formation_started_s": ex.get("start"),
            "input_lag_s": ex.get("input_lag"),
            "attempts": [{k: v for k, v in a.items() if k != "lag_profile"} for a in ex.get("attempts", [])],
            "lag_profile": next((a["lag_profile"] for a in ex.get("attempts", []) if "lag_profile" in a), None),
        } if self.mode == "formation" else None
        out = {
            "recording": self.log.summary(),
            "mode": self.mode,
            "estimator": self.estimator,
            "filter": self.filtered.estimator,
            "pairs": self.metrics,
            "summary": summarize_pairs(self.metrics),
            "start": start,
            "timings_s": self.timings,
            "config": self.config.to_dict(),
        }
        if self.smoothed is not None:
            out["smoother"] = {"pairs": self.smoothed_metrics, "summary": summarize_pairs(self.smoothed_metrics),
                               "graph": {k: v for k, v in (self.smoothed.extra or {}).items()}}
        return out

    def save(self, out) -> list[Path]:
        """Write ``estimates.npz``, ``summary.json`` and ``config.yaml`` into ``out``."""
        import yaml

        from ..files import write_json, write_npz, write_text

        out = Path(out)
        arrays = {"t": self.filtered.t, "pairs": np.asarray(self.filtered.pairs, dtype=np.int64),
                  "s": self.filtered.s, "P": self.filtered.P, "started": self.filtered.started}
        if self.smoothed is not None:
            arrays.update(smoothed_pairs=np.asarray(self.smoothed.pairs, dtype=np.int64),
                          smoothed_s=self.smoothed.s, smoothed_P=self.smoothed.P)
        paths = [write_npz(out / "estimates.npz", arrays, compressed=True),
                 write_json(out / "summary.json", self.summary()),
                 write_text(out / "config.yaml", yaml.safe_dump(self.config.to_dict(), sort_keys=False))]
        return paths


def localize(log: EventLog, leaders, followers_of, config: RecordingConfig = RecordingConfig(),
             estimator: str = "ekf", mode: str = "formation", smooth: bool = False,
             progress=None) -> LocalizationRun:
    """Estimate every requested pair of ``log`` (see the module docstring).

    Parameters
    ----------
    log : EventLog
    leaders : sequence of int
    followers_of : dict of int to sequence of int
    config : RecordingConfig
    estimator : str
        The seam's estimator for the pairwise filters (``ekf``, ``iekf``, ``ukf``, ``mp-ekf``,
        ``pf``).
    mode : {"formation", "pairwise"}
    smooth : bool
        Also run the pose graph of the whole recording (needs the formation filter to start it).
    progress : callable, optional
        ``progress(stage, t, t_end)``.

    Returns
    -------
    LocalizationRun
    """
    from ..estimation.registry import registry
    from ..estimation.asynchronous import run_pairwise
    from ..estimation.network import run_formation

    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    reg = registry()
    if estimator not in reg:
        raise ValueError(f"unknown estimator {estimator!r} (known: {', '.join(reg)})")
    est = _make(reg[estimator], config)
    opts = config.async_options()
    timings = {}
    t0 = time.perf_counter()
    pairs = [(i, j) for i in leaders for j in followers_of[i]]
    cb = (lambda stage: (lambda t, te: progress(stage, t, te))) if progress is not None else (lambda stage: None)
    if mode == "pairwise":
        if isinstance(opts.input_lag, str):
            opts = replace(opts, input_lag=0.0)
        filt = run_pairwise(log, pairs, est, opts, progress=cb("pairwise filter"))
    else:
        filt = run_formation(log, leaders, followers_of, est, opts, config.network_options(),
                             progress=cb("formation filter"))
    timings["filter"] = time.perf_counter() - t0
    metrics = pair_metrics(log, filt, opts.converged_sigma)
    smoothed = smetrics = graph = None
    if smooth:
        from ..estimation.smoother import smooth_recording

        if mode != "formation":
            raise ValueError("the smoother starts from the formation filter: use mode='formation'")
        t1 = time.perf_counter()
        sopts, snoise = config.smoother_options()
        smoothed, graph = smooth_recording(log, filt, leaders[0], options=replace(opts, input_noise=snoise, robot_noise={}),
                                           smoother=sopts)
        # only the pairs asked for, in their order
        idx = {p: b for b, p in enumerate(smoothed.pairs)}
        sel = [idx[p] for p in pairs if p in idx]
        smoothed = replace(smoothed, pairs=[smoothed.pairs[b] for b in sel], s=smoothed.s[sel], P=smoothed.P[sel],
                           started=smoothed.started[sel], stats=[smoothed.stats[b] for b in sel])
        timings["smoother"] = time.perf_counter() - t1
        smetrics = pair_metrics(log, smoothed, opts.converged_sigma)
    return LocalizationRun(log=log, filtered=filt, smoothed=smoothed, metrics=metrics, smoothed_metrics=smetrics,
                           config=config, mode=mode, estimator=estimator, timings=timings, graph=graph)


def _make(cls, config: RecordingConfig):
    """The estimator for a recording: its defaults, but the particle filter with
    ``start.particles`` particles (the sightings-only belief spreads over every range and
    heading) and the inverse-range EKF's largest range at twice ``start.range_max`` (so that an
    unobserved inverse range cannot run off to the default's 100 m)."""
    params = cls.Params()
    if cls.kind == "pf":
        params = params._replace(particles=config.start.particles)
    elif cls.kind == "mp-ekf":
        params = params._replace(max_range=2.0 * config.start.range_max)
    return cls(params) if params != cls.Params() else cls()
