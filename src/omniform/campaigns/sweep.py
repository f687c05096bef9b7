"""Parameter sweeps on Dask: a campaign per grid point, split into tasks of trial blocks.

``run_sweep`` expands ``field=v1,v2,...`` axes into the Cartesian grid of scenarios, sends one
task per (grid point, block of trials) to a Dask cluster -- a ``LocalCluster`` of worker
processes on this machine by default, any running scheduler by address -- and saves each task's
per-trial rows as it finishes (``tasks/pNNNN-bNNNNN.npz``, written atomically), so that an
interrupted sweep continues with ``resume=True``. Each worker loads the compiled kernel once
when it joins and builds each grid point's run-constant inputs once, for all the tasks of that
point it runs (:mod:`omniform.campaigns.sweep_worker`). Trial ``i`` of every grid point draws the
noise of trial ``i`` of the root seed (common random numbers: differences between grid points
are not masked by different noise), so every number is a function of (grid point, trial)
alone, whatever the task size, the worker count or the order tasks finish in.

Results per grid point, with the per-tract metrics of :func:`omniform.simulation.result.tract_row`,
go to ``sweep.parquet`` (and ``sweep.csv``), ``sweep.json`` and a figure: heat maps for two grid
axes, lines for one.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from ..estimation import nees_band
from ..files import read_json, write_json, write_npz, write_text
from ..scenarios import Scenario, load_scenario
from ..simulation.result import tract_row

__all__ = ["parse_grid", "sweep_points", "run_sweep", "SweepResult", "plot_sweep", "METRICS",
           "WorkerSetupError"]

#: Metrics of a grid point over the whole run, shown in the figure.
METRICS = ("rho_error_rms", "formation_error_rms", "nees_in_band")
_TRACT_METRICS = ("rho_error_rms", "formation_error_rms", "nees_in_band", "det_j_median_abs")


def parse_grid(specs) -> list[tuple[str, list]]:
    """``["field=v1,v2", ...]`` -> ``[(field, [v1, v2]), ...]``; values are parsed as YAML."""
    axes = []
    for spec in specs:
        if "=" not in spec:
            raise ValueError(f"--grid expects path.to.field=v1,v2,..., got {spec!r}")
        key, raw = spec.split("=", 1)
        key = key.strip()
        values = [yaml.safe_load(v) for v in raw.split(",") if v.strip()]
        if not key or not values:
            raise ValueError(f"--grid {spec!r}: a field and at least one value are needed")
        if key in (k for k, _ in axes):
            raise ValueError(f"--grid names {key!r} twice")
        axes.append((key, values))
    return axes


def sweep_points(scenario: str, overrides, axes) -> list[tuple[tuple, Scenario]]:
    """The grid's scenarios, in row-major order of the axes (each validated)."""
    out = []
    for values in itertools.product(*[v for _, v in axes]) if axes else [()]:
        sets = list(overrides) + [f"{k}={json.dumps(v)}" for (k, _), v in zip(axes, values)]
        out.append((values, load_scenario(scenario, sets)))
    return out


class WorkerSetupError(RuntimeError):
    """A worker could not load the sweep's kernel (its warm-up failed); the message names the
    workers and what failed. Raised before any task is sent: the tasks would fail the same way."""


def _aggregate(sc: Scenario, blocks: list[dict]) -> tuple[dict, dict]:
    """The campaign summary of one grid point from its blocks, in trial order."""
    cols = [k[4:] for k in blocks[0] if k.startswith("col_")]
    trials = {c: np.concatenate([b[f"col_{c}"] for b in blocks]) for c in cols}
    N = trials["trial"].size
    nees_k = sum(b["nees_sum"] for b in blocks) / N
    from .engine import Tracts

    tracts = Tracts.of(sc)
    _, segs, seg_of_step = tracts
    counts = tracts.steps
    band = nees_band(N, 3 * sc.q)
    rows, ms_rho, ms_form = [], 0.0, 0.0
    for j, seg in enumerate(segs):
        if counts[j] == 0:
            continue
        r2 = float(np.mean(trials[f"rho_rms_{j}"] ** 2))
        f2 = float(np.mean(trials[f"formation_rms_{j}"] ** 2))
        ms_rho += r2 * counts[j]
        ms_form += f2 * counts[j]
        rows.append(tract_row(seg, nees_k[seg_of_step == j], band, r2, f2,
                              trials[f"det_j_median_abs_{j}"]))
    lo, hi = band
    summary = {
        "trials": int(N),
        "followers": sc.q,
        "rho_error_rms": float(np.sqrt(ms_rho / counts.sum())),
        "formation_error_rms": float(np.sqrt(ms_form / counts.sum())),
        "nees_in_band": float(np.mean((nees_k >= lo) & (nees_k <= hi))),
        "nees_band": [lo, hi],
        "task_wall_time_s": float(sum(float(b["wall_time_s"]) for b in blocks)),
        "kernel": str(blocks[0]["kernel"]),
        "segments": rows,
    }
    return summary, trials


@dataclass
class SweepResult:
    """Outcome of a sweep.

    Attributes
    ----------
    axes : list of (field, values)
    points : list of dict
        Per grid point: ``values`` (one per axis) and ``summary`` (whole-run metrics and
        ``segments``, the per-tract rows).
    table : dict of list
        One row per grid point: the axis values, the whole-run metrics and, per tract ``j``,
        ``<metric>_<j>``.
    summary : dict
        Sweep identity, counts, tasks run and resumed, and times: ``wall_time_s`` (all of
        it), ``startup_s`` (connecting to or starting the cluster and loading the kernel on
        every worker), ``warm_up_s`` (of it, the longest worker's kernel loading, read from
        the workers; ``None`` when no task ran), ``tasks_wall_time_s`` (from then to the last task saved; closing an own
        cluster is in neither), ``kernel_time_s`` (the tasks' batch
        loops, summed); when tasks ran, ``ns_per_follower_step`` (``tasks_wall_time_s`` per
        follower-step run) and ``overhead_per_task_s`` (worker time not spent in batch loops,
        per task: ``tasks_wall_time_s`` × workers − their batch loops, over the tasks), of
        which ``in_task_overhead_s`` inside the task (the grid point's setup on a worker's
        first task of it, the campaign's bookkeeping) and the rest in Dask (scheduling,
        transfer, idle workers); ``cpu_per_task_s``: the task thread's CPU time per task in
        the campaign and in the whole task (what a loaded machine does not inflate).
    trials : list of dict
        Per grid point, the per-trial table (as a campaign's).
    """

    axes: list
    points: list
    table: dict
    summary: dict
    trials: list


def _table(axes, points) -> dict:
    table: dict[str, list] = {k: [] for k, _ in axes}
    for p in points:
        for (k, _), v in zip(axes, p["values"]):
            table[k].append(v)
        s = p["summary"]
        for m in ("trials",) + METRICS:
            table.setdefault(m, []).append(s[m])
        for j, seg in enumerate(s["segments"]):
            for m in _TRACT_METRICS:
                table.setdefault(f"{m}_{j}", []).append(seg[m])
    return table


def _client(scheduler: str | None, workers: int | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    from .soa import default_threads

    cluster = LocalCluster(n_workers=workers or default_threads(), threads_per_worker=1,
                           processes=True, dashboard_address=":0", worker_dashboard_address=None,
                           scheduler_port=0)
    return Client(cluster), cluster


def run_sweep(
    scenario: str,
    axes,
    trials: int,
    out_dir,
    overrides=(),
    seed: int | None = None,
    rng: str = "counter",
    block: int = 256,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    client=None,
) -> SweepResult:
    """Run a campaign of ``trials`` trials at every point of the grid ``axes`` on Dask.

    Parameters
    ----------
    scenario : str
        Built-in name or YAML file; ``overrides`` (``path=value``) apply to every point.
    axes : list of (field, values)
        The grid (see :func:`parse_grid`); empty: one point, a distributed campaign.
    trials : int
    out_dir : path
        Receives ``tasks/``, ``sweep-config.json`` and the results.
    seed : int, optional
        Root seed (default: the scenario's).
    rng : {"counter", "exact"}
    block : int
        Trials per task (the unit of saving and resuming). Besides its trials a task costs
        about 5 ms in Dask, and a worker's first task of a grid point builds the point's
        setup (about 10 ms); 256 trials of a 40 s, two-follower scenario take about 0.25 s in
        the kernel. A multiple of 32 (the kernel's lane block) wastes no lanes.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); default: a ``LocalCluster``
        of ``workers`` processes (default: one per core), closed at the end. A cluster that
        is not the sweep's own (``scheduler`` or ``client``) is left as it was found: the
        warm-up plugin is removed from it when the sweep ends, however it ends.
    resume : bool
        Reuse the task files in ``out_dir`` (same configuration only): the result is
        identical to that of an uninterrupted sweep.
    progress : callable, optional
        ``progress(done_tasks, total_tasks)``.
    client : dask.distributed.Client, optional
        Use this client (and its cluster) instead of connecting.

    Raises
    ------
    WorkerSetupError
        If loading the kernel failed on a worker (before any task is sent).
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    from .soa import RNG_MODES

    if rng not in RNG_MODES:
        raise ValueError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}")
    points = sweep_points(scenario, overrides, axes)
    from .engine import check_campaign_size, select_kernel

    for _, sc in points:  # refused here, before any worker builds or allocates anything
        select_kernel(sc, "auto", rng)
        check_campaign_size(sc, min(trials, block), block)
    seed = points[0][1].seed if seed is None else int(seed)
    dicts = [sc.to_dict() for _, sc in points]
    config = {"points": dicts, "axes": [[k, v] for k, v in axes], "trials": int(trials),
              "seed": seed, "rng": rng, "block": int(block)}
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]
    out = Path(out_dir)
    task_dir = out / "tasks"
    task_dir.mkdir(parents=True, exist_ok=True)
    cpath = out / "sweep-config.json"
    if cpath.is_file():
        old = read_json(cpath, "sweep configuration")
        if not isinstance(old, dict) or old.get("config") != digest:
            raise ValueError(f"{out} holds a sweep with another configuration; use a new --out directory")
        if not resume and any(task_dir.glob("*.npz")):
            raise ValueError(f"{out} holds a partial sweep; pass --resume to continue it")
    write_json(cpath, {"config": digest, **{k: v for k, v in config.items() if k != "points"}})

    blocks = [np.arange(b0, min(trials, b0 + block)) for b0 in range(0, trials, block)]
    todo, done = [], {}
    for p in range(len(points)):
        for bi, idx in enumerate(blocks):
            path = task_dir / f"p{p:04d}-b{bi:05d}.npz"
            if resume and path.is_file():
                with np.load(path) as z:
                    done[p, bi] = {k: z[k] for k in z.files}
            else:
                todo.append((p, bi, idx, path))
    n_total = len(points) * len(blocks)
    resumed = len(done)
    if progress is not None:
        progress(len(done), n_total)
    t0 = time.perf_counter()
    t_ready = t0
    n_workers = warm_up = None
    ran_time = in_task = cpu_task = cpu_campaign = 0.0
    if todo:
        from dask.distributed import as_completed

        from .sweep_worker import WarmUp, run_task, warm_up_report

        own_client, cluster = client is None, None
        if own_client:
            client, cluster = _client(scheduler, workers)  # cluster: None for a scheduler's
        plugin, sent = f"{WarmUp.name}-{digest}", False
        try:
            # every worker loads the kernel once, now and whenever one (re)joins
            sent = True  # from here the scheduler may hold it, even if Ctrl-C cuts the call short
            client.register_plugin(WarmUp(dicts[todo[0][0]], rng), name=plugin)
            warm_up = _warm_up(client.run(warm_up_report, plugin))
            n_workers = len(client.scheduler_info().get("workers", {}))
            t_ready = time.perf_counter()
            futs = {}
            for p, bi, idx, path in todo:
                f = client.submit(run_task, dicts[p], seed, idx, rng,
                                  key=f"omniform-{digest}-p{p}-b{bi}", pure=False, retries=3)
                futs[f] = (p, bi, path)
            for fut in as_completed(list(futs)):
                p, bi, path = futs[fut]
                data = fut.result()
                write_npz(path, data)
                done[p, bi] = data
                ran_time += float(data["wall_time_s"])
                in_task += float(data["task_s"])
                cpu_task += float(data["task_cpu_s"])
                cpu_campaign += float(data["campaign_cpu_s"])
                fut.release()
                if progress is not None:
                    progress(len(done), n_total)
            t_end = time.perf_counter()
        finally:
            if sent and cluster is None:  # not our cluster: leave it as we found it
                _unregister(client, plugin)
            if own_client:
                client.close()
                if cluster is not None:
                    cluster.close()
    else:
        t_end = t0
    wall = time.perf_counter() - t0

    results, per_trials = [], []
    for p, (values, sc) in enumerate(points):
        summary, tab = _aggregate(sc, [done[p, bi] for bi in range(len(blocks))])
        results.append({"values": list(values), "summary": summary})
        per_trials.append(tab)
    ran = n_total - resumed
    task_time = sum(r["summary"]["task_wall_time_s"] for r in results)
    summary = {
        "scenario": points[0][1].name,
        "axes": {k: v for k, v in axes},
        "grid_points": len(points),
        "trials_per_point": int(trials),
        "seed": seed,
        "rng": rng,
        "block": int(block),
        "tasks": n_total,
        "tasks_resumed": resumed,
        "workers": n_workers,
        "wall_time_s": wall,
        "startup_s": t_ready - t0,
        "warm_up_s": warm_up,
        "tasks_wall_time_s": t_end - t_ready,
        "follower_steps": int(sum(sc.q * sc.steps for _, sc in points) * trials),
        "kernel_time_s": task_time,
    }
    if ran:
        fs_ran = summary["follower_steps"] * ran / n_total
        busy = (t_end - t_ready) * (n_workers or 1)
        summary["ns_per_follower_step"] = (t_end - t_ready) / fs_ran * 1e9
        summary["overhead_per_task_s"] = max(0.0, (busy - ran_time) / ran)
        summary["in_task_overhead_s"] = (in_task - ran_time) / ran
        summary["cpu_per_task_s"] = {"campaign": cpu_campaign / ran, "task": cpu_task / ran}
    return SweepResult(axes=list(axes), points=results, table=_table(axes, results), summary=summary,
                       trials=per_trials)


def _warm_up(reports: dict) -> float | None:
    """The longest warm-up among the workers' ``reports`` (address -> what
    :func:`~omniform.campaigns.sweep_worker.warm_up_report` read there), or
    :class:`WorkerSetupError` naming every worker where it failed."""
    failed = {w: r["error"] for w, r in reports.items() if r is not None and r["error"] is not None}
    if failed:
        named = "; ".join(f"{w}: {e}" for w, e in sorted(failed.items())[:3])
        more = f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""
        raise WorkerSetupError(f"loading the campaign kernel failed on {len(failed)} of "
                               f"{len(reports)} worker(s), so no task was sent: {named}{more}")
    seconds = [r["seconds"] for r in reports.values() if r is not None and r["seconds"] is not None]
    return max(seconds) if seconds else None


def _unregister(client, name: str) -> None:
    """Remove the warm-up plugin ``name`` from a cluster that outlives the sweep, if it is
    there; if the cluster cannot be reached, say so (a warning) rather than hide what the
    sweep raised."""
    try:
        client.unregister_worker_plugin(name)
    except ValueError as exc:
        if "does not exist" not in str(exc):  # else never registered: nothing to remove
            raise
    except Exception as exc:  # noqa: BLE001 - scheduler gone, connection lost, timeout
        warnings.warn(f"the sweep's warm-up plugin {name} could not be removed from the cluster: "
                      f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=3)


def write_sweep(out_dir, res: SweepResult) -> list[Path]:
    """``sweep.parquet`` (when pyarrow is installed), ``sweep.csv``, ``sweep.json`` and the
    figure ``sweep.png``; returns the paths written."""
    out = Path(out_dir)
    written = []
    cols = list(res.table)
    n = len(res.points)
    lines = [",".join(cols)] + [",".join(_fmt(res.table[c][r]) for c in cols) for r in range(n)]
    write_text(out / "sweep.csv", "\n".join(lines) + "\n")
    written.append(out / "sweep.csv")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - pyarrow is a dependency
        pass
    else:
        tmp = out / "sweep.tmp.parquet"
        pq.write_table(pa.table({c: res.table[c] for c in cols}), tmp)
        tmp.replace(out / "sweep.parquet")
        written.append(out / "sweep.parquet")
    write_json(out / "sweep.json", {"summary": res.summary, "points": res.points})
    written.append(out / "sweep.json")
    fig = plot_sweep(res)
    if fig is not None:
        fig.savefig(out / "sweep.png", dpi=110)
        written.append(out / "sweep.png")
        import matplotlib.pyplot as plt

        plt.close(fig)
    return written


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


_LABELS = {"rho_error_rms": "RMS range error (m)", "formation_error_rms": "RMS formation error (m)",
           "nees_in_band": "NEES in 95 % band (fraction)"}


def plot_sweep(res: SweepResult):
    """Heat maps of :data:`METRICS` over two grid axes, lines over one; ``None`` otherwise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if len(res.axes) not in (1, 2):
        return None
    fig, axs = plt.subplots(1, len(METRICS), figsize=(4.6 * len(METRICS), 3.8), constrained_layout=True)
    if len(res.axes) == 1:
        (name, values), = res.axes
        x = np.arange(len(values))
        for ax, m in zip(axs, METRICS):
            ax.plot(x, res.table[m], "o-")
            ax.set_xticks(x, [str(v) for v in values])
            ax.set_xlabel(name)
            ax.set_title(_LABELS[m], fontsize=10)
            ax.grid(alpha=0.3)
    else:
        (n0, v0), (n1, v1) = res.axes
        for ax, m in zip(axs, METRICS):
            z = np.asarray(res.table[m], dtype=float).reshape(len(v0), len(v1))
            im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
            for a in range(len(v0)):
                for b in range(len(v1)):
                    ax.text(b, a, f"{z[a, b]:.3g}", ha="center", va="center", fontsize=8,
                            color="w" if z[a, b] < np.nanmean(z) else "k")
            ax.set_xticks(range(len(v1)), [str(v) for v in v1])
            ax.set_yticks(range(len(v0)), [str(v) for v in v0])
            ax.set_xlabel(n1)
            ax.set_ylabel(n0)
            ax.set_title(_LABELS[m], fontsize=10)
            fig.colorbar(im, ax=ax, shrink=0.85)
    s = res.summary
    fig.suptitle(f"{s['scenario']}: {s['grid_points']} grid points × {s['trials_per_point']} trials", fontsize=11)
    return fig
