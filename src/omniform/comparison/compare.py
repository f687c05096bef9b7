"""The same seeded trials through several estimators, measured against each other and the
posterior Cramér-Rao bound.

Every estimator runs the scenario's closed loop with the same root seed, so the trials see
the same measurement noise streams; the trajectories differ only through the estimator (its
estimate drives the controller). An estimator whose compiled path the campaign kernel accepts
for the scenario (:func:`omniform.campaigns.engine.check_campaign_scenario`, derived from the
declarations) runs there — it equals ``simulate`` to 1e-9 — the others run ``simulate``. The
bound is computed for each estimator's own true trajectories
(:func:`omniform.estimation.pcrb.posterior_crb`).

Per tract and estimator: RMS ``rho - rho_hat`` and ``rho - rho_des``; the fractions of samples
whose trial-averaged 3q-state NEES lies in / above / below its two-sided 95 % band for ``N``
trials and ``3q`` states; ANEES (the NEES averaged over trials and samples, divided by
``3q``: 1 for a consistent filter); ANIS (the NIS averaged over trials, followers and samples,
divided by its 2 degrees of freedom); the ratio of the RMS range error to the root of the
trial-averaged range bound; and the wall time per follower-step of the run.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import dataclass

import numpy as np

from ..estimation import nees, nees_band
from ..estimation.consistency import estimation_error
from ..estimation.pcrb import posterior_crb, true_measurement_covariance
from ..scenarios import Scenario
from ..simulation.params import LoopParams, leader_segments, tract_index

__all__ = ["COMPARE_COLUMNS", "CompareResult", "compare_estimators", "run_estimator"]

#: Columns of ``compare.csv`` and of the printed table, in order.
COMPARE_COLUMNS = (
    "tract", "t0", "t1", "kind", "estimator", "path", "rho_error_rms", "formation_error_rms",
    "nees_in_band", "nees_above_band", "nees_below_band", "anees", "anis", "rms_over_pcrb",
    "us_per_follower_step",
)


@dataclass(frozen=True)
class EstimatorRun:
    """What one estimator produced: the arrays the comparison needs."""

    kind: str
    path: str
    t: np.ndarray
    s_true: np.ndarray
    s_est: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    pcrb: np.ndarray
    wall_s: float


@dataclass
class CompareResult:
    """Outcome of :func:`compare_estimators`.

    Attributes
    ----------
    rows : list of dict
        One per tract and estimator (:data:`COMPARE_COLUMNS`), then one per estimator over
        the whole run (``tract = "all"``).
    meta : dict
        Scenario, trials, seed, NEES band, wall times.
    series : dict
        Per estimator: ``nees`` (K,) trial-averaged NEES, ``rho_rms`` (K,) RMS range error over
        trials and followers, ``rho_bound`` (K,) root of the trial- and follower-averaged range
        bound; and ``t`` (K,).
    """

    rows: list
    meta: dict
    series: dict

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(COMPARE_COLUMNS)
        for r in self.rows:
            w.writerow([r[c] for c in COMPARE_COLUMNS])
        return buf.getvalue()

    def to_dict(self) -> dict:
        return {"meta": self.meta, "rows": self.rows}


def run_estimator(sc: Scenario, kind: str, trials: int, seed: int) -> EstimatorRun:
    """Run ``sc`` with ``estimator.kind = kind`` on the compiled path if the kernel accepts it,
    else through ``simulate``; returns the arrays and the wall time of the loop."""
    from ..campaigns.engine import check_campaign_scenario, run_campaign
    from ..simulation import simulate

    sk = sc.model_copy(update={"estimator": sc.estimator.model_copy(update={"kind": kind})})
    params = LoopParams.from_scenario(sk)
    if check_campaign_scenario(sk) is None:
        t0 = time.perf_counter()
        # the kernel `omniform campaign` would take, with simulate's noise streams (the rows
        # equal simulate's to 1e-9); every compiled path records the NIS the table reports
        res = run_campaign(sk, trials=trials, seed=seed, record_every=1, kernel="auto", rng="exact")
        wall = time.perf_counter() - t0
        ts = res.timeseries
        path, t = "compiled", ts["t"]
        s_true, s_est, P, nis, u_f = ts["s_true"], ts["s_est"], ts["P"], ts["nis"], ts["u_follower"]
        present = None
        u_leader = None
    else:
        t0 = time.perf_counter()
        res = simulate(sk, trials=trials, seed=seed, bound=False)
        wall = time.perf_counter() - t0
        path, t = "numpy", res.t
        s_true, s_est, P, nis, u_f = res.s_true, res.s_est, res.P, res.nis, res.u_follower
        present = ~np.isnan(res.y)
        u_leader = res.u_leader
    if u_leader is None:
        from ..simulation.params import leader_inputs

        u_leader = leader_inputs(sk, t)
    from ..simulation.closed_loop import prior_covariance

    bound = posterior_crb(
        s_true, u_f, u_leader, params.d, sk.dt, prior_covariance(sk), true_measurement_covariance(sk.sensor.sigma),
        params.Qd if sk.truth.process_noise else None, present=present,
    ).mean(axis=0)
    return EstimatorRun(kind, path, t, s_true, s_est, P, nis, bound, wall)


def _row(tract, seg, run, sel, nees_k, band, q, N, form_err, rho_err):
    lo, hi = band
    n = nees_k[sel]
    bound = run.pcrb[sel][..., 0, 0]  # (k, q)
    rms = float(np.sqrt(np.mean(rho_err[:, sel] ** 2)))
    return {
        "tract": tract, "t0": seg[0], "t1": seg[1], "kind": seg[2], "estimator": run.kind,
        "path": run.path,
        "rho_error_rms": rms,
        "formation_error_rms": float(np.sqrt(np.mean(form_err[:, sel] ** 2))),
        "nees_in_band": float(np.mean((n >= lo) & (n <= hi))),
        "nees_above_band": float(np.mean(n > hi)),
        "nees_below_band": float(np.mean(n < lo)),
        "anees": float(np.mean(n) / (3 * q)),
        "anis": float(np.mean(run.nis[:, sel]) / 2.0),
        "rms_over_pcrb": rms / float(np.sqrt(np.mean(bound))),
        "us_per_follower_step": run.wall_s / (N * run.t.size * q) * 1e6,
    }


def compare_estimators(sc: Scenario, kinds, trials: int | None = None, seed: int | None = None,
                       progress=None) -> CompareResult:
    """Run each estimator of ``kinds`` on the same seeded trials of ``sc`` and tabulate.

    ``progress(i, n, kind)`` is called before each estimator. ``sc``, ``trials`` and ``seed``
    are checked as :func:`omniform.simulate` checks them (:mod:`omniform.arguments`), and
    ``kinds`` must name registered estimators, each once.
    """
    from .. import arguments as args
    from ..estimation.registry import registry

    sc = args.scenario(sc, "sc")
    if isinstance(kinds, str) or not hasattr(kinds, "__iter__"):
        raise args.ArgumentTypeError(f"kinds must be a list of estimator kinds, got {type(kinds).__name__}")
    kinds = list(kinds)
    known = registry()
    bad = [k for k in kinds if not isinstance(k, str) or k not in known]
    if not kinds or bad:
        raise args.ArgumentError(f"kinds: unknown estimator {', '.join(map(repr, bad[:3])) or '(none given)'} "
                                 f"(known: {', '.join(known)})")
    if len(set(kinds)) != len(kinds):
        raise args.ArgumentError("kinds: an estimator is listed twice")
    trials = sc.trials if trials is None else args.count("trials", trials, 1, args.MAX_TRIAL + 1)
    seed = sc.seed if seed is None else args.seed(seed)
    args.callback("progress", progress)
    if sc.sensor.kind != "angles" or not np.all(np.diag(true_measurement_covariance(sc.sensor.sigma)) > 0):
        raise ValueError("compare measures against the Cramér-Rao bound, which needs the noise model of "
                         "the noisy-angle sensor: sensor.kind=angles with positive sensor.sigma")
    N = sc.trials if trials is None else int(trials)
    seed = sc.seed if seed is None else int(seed)
    q = sc.q
    band = nees_band(N, 3 * q)
    segs = leader_segments(sc)
    s_des = sc.per_follower(sc.followers.s_des)[:, 0]
    rows, series, walls, paths = [], {}, {}, {}
    runs = []
    for i, kind in enumerate(kinds):
        if progress is not None:
            progress(i, len(kinds), kind)
        runs.append(run_estimator(sc, kind, N, seed))
    if progress is not None:
        progress(len(kinds), len(kinds), "")
    t = runs[0].t
    idx = tract_index(t, [s["t1"] for s in segs], sc.dt)
    per_tract = {j: [] for j in range(len(segs))}
    overall = []
    for run in runs:
        nees_k = nees(run.s_true, run.s_est, run.P).sum(axis=-1).mean(axis=0)
        rho_err = estimation_error(run.s_true, run.s_est)[..., 0]
        form_err = run.s_true[..., 0] - s_des
        for j, seg in enumerate(segs):
            sel = idx == j
            if sel.any():
                per_tract[j].append(_row(j, (seg["t0"], seg["t1"], seg["kind"]), run, sel, nees_k, band,
                                         q, N, form_err, rho_err))
        overall.append(_row("all", (float(t[0]), float(t[-1]), "all"), run, np.ones(t.size, bool),
                            nees_k, band, q, N, form_err, rho_err))
        series[run.kind] = {
            "nees": nees_k,
            "rho_rms": np.sqrt(np.mean(rho_err**2, axis=(0, 2))),
            "rho_bound": np.sqrt(np.mean(run.pcrb[..., 0, 0], axis=-1)),
        }
        walls[run.kind] = run.wall_s
        paths[run.kind] = run.path
    for j in per_tract:
        rows.extend(per_tract[j])
    rows.extend(overall)
    series["t"] = t
    meta = {
        "scenario": sc.name, "trials": N, "seed": seed, "followers": q, "steps": int(t.size),
        "estimators": list(kinds), "paths": paths, "wall_time_s": walls,
        "nees_band": list(band), "nees_band_probability": 0.95,
        "bound": "posterior Cramér-Rao bound along each estimator's true trajectories "
                 "(truth's process noise: " + ("the filter's Qd" if sc.truth.process_noise else "none")
                 + "; measurement noise: the sensor's)",
    }
    return CompareResult(rows=rows, meta=meta, series=series)
