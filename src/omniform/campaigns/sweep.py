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

import copy
import hashlib
import itertools
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..arguments import ArgumentError
from ..estimation import nees_band
from ..files import FileError, OutputDir, load_npz, read_json, write_json, write_npz, write_text
from ..scenarios import Scenario, ScenarioError
from ..simulation.result import tract_row

__all__ = ["parse_grid", "sweep_points", "run_sweep", "SweepResult", "plot_sweep", "METRICS",
           "WorkerSetupError", "TaskError", "estimate_sweep", "MAX_GRID_POINTS", "MAX_TASKS",
           "MAX_AXIS_VALUES", "NOT_SWEPT", "ESTIMATE_NS_PER_FOLLOWER_STEP", "DEFAULT_MAX_CORE_HOURS",
           "check_scheduler", "write_sweep", "LOCAL_WORKERS_PER_CORE"]

#: Metrics of a grid point over the whole run, shown in the figure.
METRICS = ("rho_error_rms", "formation_error_rms", "nees_in_band")
_TRACT_METRICS = ("rho_error_rms", "formation_error_rms", "nees_in_band", "det_j_median_abs")

#: Most grid points a sweep takes by default (``max_points``, ``--max-points``): every point is
#: validated, and a campaign run, before the sweep may start.
MAX_GRID_POINTS = 10_000
#: Most tasks (grid points × blocks of trials) by default (``max_tasks``): each is a future
#: held by the client and a file on disk.
MAX_TASKS = 200_000
#: Most values one ``--grid`` axis may list.
MAX_AXIS_VALUES = 10_000
#: Longest ``--grid`` specification, characters.
MAX_GRID_SPEC = 100_000
#: Fields a grid axis cannot sweep, and why: a sweep sets them once for every point, or they
#: do not change a number.
NOT_SWEPT = {
    "trials": "the trials of every grid point are set by --trials (run_sweep's trials)",
    "seed": "a sweep draws every grid point from one root seed (--seed), so that points "
            "differ only by their parameters; run several sweeps for several seeds",
    "name": "a scenario's name does not change its numbers",
    "description": "a scenario's description does not change its numbers",
}
#: Cost of a follower-step assumed by :func:`estimate_sweep`, ns (the compiled kernel takes
#: 25-80 ns on one core, ``docs/scale.md``; the estimate errs on the long side).
ESTIMATE_NS_PER_FOLLOWER_STEP = 100.0
#: Default limit of a sweep's estimated CPU time, core-hours (``max_core_hours``,
#: ``--max-core-hours``; 0 or ``None``: no limit).
DEFAULT_MAX_CORE_HOURS = 24.0


def _split_values(raw: str, spec: str) -> list[str]:
    """The comma-separated values of ``raw``, commas inside brackets or quotes kept
    (``[0.1, 0.2],[0.3, 0.4]`` is two values)."""
    out, cur, depth, quote = [], [], 0, None
    for ch in raw:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ArgumentError(f"--grid {spec[:80]!r}: a closing bracket without an opening one")
        elif ch == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    if quote or depth:
        raise ArgumentError(f"--grid {spec[:80]!r}: an unclosed {'quote' if quote else 'bracket'}")
    out.append("".join(cur))
    return out


def _plain(value) -> bool:
    """Whether ``value`` is plain data (what a scenario field can hold)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def parse_grid(specs) -> list[tuple[str, list]]:
    """``["field=v1,v2", ...]`` -> ``[(field, [v1, v2]), ...]``.

    Values are separated by commas outside brackets and quotes (``followers.d=[0.1,0.2],[0.2,0.3]``
    is two values) and each is parsed by omniform's safe YAML layer (:func:`omniform.files.parse_yaml`:
    no tags, aliases or duplicate keys); a value that does not parse, an empty value, a field
    named twice (or inside another axis's field), a field of :data:`NOT_SWEPT` and more than
    :data:`MAX_AXIS_VALUES` values are refused with a ``ValueError`` naming the axis. Values
    that validate to the same scenario (``0.1,0.10,1e-1``) are refused by :func:`sweep_points`.
    """
    from ..files import parse_yaml

    if isinstance(specs, str):
        raise ArgumentError("--grid takes a list of path.to.field=v1,v2,... items, got one string")
    axes = []
    for spec in specs:
        if not isinstance(spec, str):
            raise ArgumentError(f"--grid items must be text, got {type(spec).__name__}")
        if len(spec) > MAX_GRID_SPEC:
            raise ArgumentError(f"--grid {spec[:40]!r}...: {len(spec)} characters, at most {MAX_GRID_SPEC}")
        if "=" not in spec:
            raise ArgumentError(f"--grid expects path.to.field=v1,v2,..., got {spec[:80]!r}")
        key, raw = spec.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p or p != p.strip() for p in parts) or "\x00" in key:
            raise ArgumentError(f"--grid {spec[:80]!r}: the field must be path.to.field with no empty part")
        if len(parts) > 32:
            raise ArgumentError(f"--grid {key[:60]!r}...: a path of {len(parts)} parts; no scenario "
                             "field is deeper than 32")
        if parts[0] in NOT_SWEPT and len(parts) == 1:
            raise ArgumentError(f"--grid {key}: cannot be swept: {NOT_SWEPT[parts[0]]}")
        texts = _split_values(raw, spec)
        if len(texts) > MAX_AXIS_VALUES:
            raise ArgumentError(f"--grid {key}: {len(texts)} values, at most {MAX_AXIS_VALUES}")
        values = []
        for text in texts:
            if not text.strip():
                raise ArgumentError(f"--grid {spec[:80]!r}: an empty value (two commas, or one at an end)")
            try:
                v = parse_yaml(text, f"--grid {key}: the value {text.strip()[:40]!r}")
            except FileError as exc:
                raise ArgumentError(str(exc)) from None
            if not _plain(v):
                raise ArgumentError(f"--grid {key}: the value {text.strip()[:40]!r} is not a plain "
                                 f"number, text, boolean or list (it is {type(v).__name__})")
            values.append(v)
        for other, _ in axes:
            if other == key:
                raise ArgumentError(f"--grid names {key!r} twice")
            o = other.split(".")
            if parts[: len(o)] == o or o[: len(parts)] == parts:
                raise ArgumentError(f"--grid {key} and {other} overlap (one is inside the other); "
                                 "sweep one of them")
        axes.append((key, values))
    return axes


def _canonical(data: dict, key: str, fallback):
    """The value at the dotted ``key`` of a validated scenario's dict (``1e-1`` -> ``0.1``)."""
    node = data
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return fallback
    return node


def _shown(v) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text if len(text) <= 40 else text[:37] + "..."


def sweep_points(scenario: str, overrides, axes, max_points: int | None = MAX_GRID_POINTS
                 ) -> list[tuple[tuple, Scenario]]:
    """The grid's scenarios, in row-major order of the axes (each validated).

    Each point's values are returned as the scenario holds them once validated (``1e-1`` is
    ``0.1``). Raises ``ValueError`` (a :class:`~omniform.scenarios.ScenarioError` for an
    invalid point, naming it) for more than ``max_points`` points, counted before any is
    built, and for two values of an axis that give the same scenario.
    """
    from ..scenarios import validate_scenario
    from ..scenarios.config import _set_path, apply_overrides, read_scenario_data

    n = math.prod(len(v) for _, v in axes) if axes else 1
    if max_points and n > max_points:
        shape = " × ".join(str(len(v)) for _, v in axes)
        raise ArgumentError(f"the grid has {n} points ({shape}), more than {max_points}: sweep fewer "
                         "values (or raise --max-points)")
    if not isinstance(scenario, str):
        raise ArgumentError(f"scenario must be a built-in name or the path of a file, got {type(scenario).__name__}")
    data, source = read_scenario_data(scenario)
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario {source} must be a mapping of fields, got {type(data).__name__}")
    overrides = list(overrides or [])
    base = apply_overrides(copy.deepcopy(data), overrides)
    out, seen = [], {}
    for pos in itertools.product(*[range(len(v)) for _, v in axes]) if axes else [()]:
        values = tuple(axes[i][1][j] for i, j in enumerate(pos))
        point = copy.deepcopy(base)
        where = ", ".join(f"{k}={_shown(v)}" for (k, _), v in zip(axes, values))
        try:
            for (k, _), v in zip(axes, values):
                _set_path(point, k, copy.deepcopy(v), f"{k}={_shown(v)}")
            sc = validate_scenario(point, f"{source} at the grid point {where}" if axes else source)
        except ScenarioError as exc:
            text = str(exc).replace("--set ", "--grid ")
            if axes and "grid point" not in text:
                text = f"grid point {where}: {text}"
            raise ScenarioError(text) from None
        d = sc.to_dict()
        key = json.dumps(d, sort_keys=True)
        if key in seen:
            first = seen[key]
            differ = [i for i in range(len(pos)) if pos[i] != first[i]]
            named = "; ".join(f"--grid {axes[i][0]}: values {first[i] + 1} and {pos[i] + 1} "
                              f"({_shown(axes[i][1][first[i]])} and {_shown(axes[i][1][pos[i]])})"
                              for i in differ)
            raise ArgumentError(f"{named} give the same scenario (one value written twice, as 0.1, "
                             "0.10 or 1e-1?); list each value once")
        seen[key] = pos
        canon = tuple(_canonical(d, k, v) for (k, _), v in zip(axes, values))
        out.append((canon, sc))
    return out


def estimate_sweep(points, trials: int, block: int) -> dict:
    """What a sweep of ``trials`` trials at each of ``points`` (from :func:`sweep_points`) in
    tasks of ``block`` trials will cost, before it runs: ``tasks``, ``follower_steps``,
    ``core_seconds`` (at :data:`ESTIMATE_NS_PER_FOLLOWER_STEP`) and ``memory_bytes`` (the
    per-trial tables and per-task NEES sums it keeps until the results are written)."""
    from ..scenarios.limits import trial_table_bytes
    from ..simulation.params import leader_segments

    blocks = -(-trials // block)
    fs = sum(sc.q * sc.steps for _, sc in points) * trials
    mem = 0.0
    for _, sc in points:
        mem += trial_table_bytes(trials, len(leader_segments(sc))) + 8.0 * blocks * sc.steps
    return {"tasks": len(points) * blocks, "follower_steps": int(fs),
            "core_seconds": fs * ESTIMATE_NS_PER_FOLLOWER_STEP * 1e-9, "memory_bytes": mem}


class WorkerSetupError(RuntimeError):
    """A worker could not load the sweep's kernel (its warm-up failed); the message names the
    workers and what failed. Raised before any task is sent: the tasks would fail the same way."""


class TaskError(RuntimeError):
    """A task failed on a worker; the message names the task, its grid point and trials, and
    the worker's error (with the extra to install when a module is missing)."""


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
        "nonfinite_trials": int(np.count_nonzero(trials["finite"] == 0)) if "finite" in trials else 0,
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


#: Identity every task file carries besides its results (:func:`_load_task` checks them).
_TASK_ID = ("sweep", "point", "point_index", "block_index", "trial_first", "trial_count", "checksum")
#: Results every task file holds (:func:`omniform.campaigns.sweep_worker.run_task`).
_TASK_KEYS = ("nees_sum", "wall_time_s", "kernel", "campaign_cpu_s", "task_s", "task_cpu_s")


def _point_id(scenario: dict, seed: int, rng: str) -> str:
    """The identity of a grid point's numbers: a digest of its scenario, the seed and the
    noise mode (a task of another point, or of this point in another sweep, differs)."""
    blob = json.dumps({"scenario": scenario, "seed": seed, "rng": rng}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _checksum(data: dict) -> str:
    """A digest of a task's results (names, kinds, shapes and bytes of every array)."""
    h = hashlib.sha256()
    for k in sorted(data):
        a = np.ascontiguousarray(np.asarray(data[k]))
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes() if a.dtype.kind != "U" else str(a).encode())
    return h.hexdigest()[:32]


class _ForeignTask(Exception):
    """A task file of another sweep where this sweep's configuration is not recorded."""


def _load_task(path: Path, digest: str, pid: str, p: int, bi: int, idx: np.ndarray, K: int,
               config_matched: bool):
    """A saved task if it is this sweep's task ``(p, bi)`` of trials ``idx``, else why not:
    ``(data, None)`` or ``(None, reason)``. Nothing is taken on trust: the file must open,
    carry this sweep's identity, this grid point's and this block's, hold exactly these
    trials, match its checksum and hold finite numbers only (a task with a diverged trial is
    recomputed, never reused)."""
    try:
        z = load_npz(path, "sweep task")
    except FileError as exc:
        return None, str(exc)
    missing = [k for k in _TASK_ID + _TASK_KEYS if k not in z]
    if missing:
        return None, f"{path.name} lacks {', '.join(missing[:4])} (not a task of this version of omniform)"
    try:
        ident = {k: z[k].item() for k in _TASK_ID}
    except (ValueError, TypeError):
        return None, f"{path.name}: its identity is not readable"
    if str(ident["sweep"]) != digest:
        if not config_matched:
            raise _ForeignTask(f"{path} is a task of another sweep (configuration {ident['sweep']}, "
                               f"not {digest}); use a new --out directory")
        return None, f"{path.name} is a task of another sweep (configuration {ident['sweep']})"
    if str(ident["point"]) != pid or ident["point_index"] != p or ident["block_index"] != bi:
        return None, (f"{path.name} holds task p{int(ident['point_index']):04d}-b{int(ident['block_index']):05d}"
                      f" of another grid point or block, not p{p:04d}-b{bi:05d}")
    results = {k: z[k] for k in z if k not in _TASK_ID}
    if _checksum(results) != str(ident["checksum"]):
        return None, f"{path.name} is damaged: its content does not match its checksum"
    trial = results.get("col_trial")
    if (trial is None or ident["trial_first"] != int(idx[0]) or ident["trial_count"] != idx.size
            or not np.array_equal(trial, idx)):
        return None, f"{path.name} holds other trials than {int(idx[0])}-{int(idx[-1])}"
    for k, a in results.items():
        if k.startswith("col_") and a.shape != idx.shape:
            return None, f"{path.name}: {k[4:]} has shape {a.shape}, expected {idx.shape}"
    if results["nees_sum"].shape != (K,):
        return None, f"{path.name}: nees_sum has shape {results['nees_sum'].shape}, expected ({K},)"
    for k, a in results.items():
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            return None, f"{path.name} holds non-finite numbers ({k[4:] if k.startswith('col_') else k})"
    if any(float(results[k]) < 0 for k in ("wall_time_s", "task_s", "task_cpu_s", "campaign_cpu_s")):
        return None, f"{path.name}: a negative time"
    return results, None


def _task_file(data: dict, digest: str, pid: str, p: int, bi: int, idx: np.ndarray) -> dict:
    """A task's results with its identity, as written to its file."""
    return {**data, "sweep": np.asarray(digest), "point": np.asarray(pid),
            "point_index": np.asarray(p), "block_index": np.asarray(bi),
            "trial_first": np.asarray(int(idx[0])), "trial_count": np.asarray(idx.size),
            "checksum": np.asarray(_checksum(data))}


def _check_workers(workers, scheduler) -> int | None:
    import os

    from .. import arguments as args

    if workers is None:
        return None
    workers = args.count("workers", workers, 1, args.MAX_WORKERS)
    cores = os.cpu_count() or 1
    if scheduler is None and workers > LOCAL_WORKERS_PER_CORE * cores:
        raise args.ArgumentError(f"workers: {workers} local processes on a machine of {cores} "
                                 f"core(s); at most {LOCAL_WORKERS_PER_CORE * cores} "
                                 f"({LOCAL_WORKERS_PER_CORE} per core)")
    return workers


#: Most local worker processes per core (``workers``): more only share the cores.
LOCAL_WORKERS_PER_CORE = 4


def check_scheduler(address) -> str | None:
    """A Dask scheduler address as given (``tcp://host:8786``, ``host:8786``), ``None`` for a
    local cluster, or ``ValueError`` for an empty or malformed one."""
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise ArgumentError("--scheduler: an empty address; give tcp://host:port (or leave it out for a "
                         "local cluster)")
    text = address.strip()
    if len(text) > 1000 or any(c.isspace() or ord(c) < 32 for c in text):
        raise ArgumentError(f"--scheduler {text[:60]!r}: not an address (tcp://host:port)")
    scheme, sep, rest = text.partition("://")
    if sep and scheme not in ("tcp", "tls", "inproc", "ucx", "ws", "wss"):
        raise ArgumentError(f"--scheduler {text[:60]!r}: unknown protocol {scheme!r} "
                         "(tcp, tls, inproc, ucx, ws or wss)")
    if not (rest if sep else text):
        raise ArgumentError(f"--scheduler {text[:60]!r}: no host")
    return text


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
    place: OutputDir | None = None,
    max_points: int | None = MAX_GRID_POINTS,
    max_tasks: int | None = MAX_TASKS,
    max_core_hours: float | None = DEFAULT_MAX_CORE_HOURS,
    recomputed: list | None = None,
) -> SweepResult:
    """Run a campaign of ``trials`` trials at every point of the grid ``axes`` on Dask.

    Parameters
    ----------
    scenario : str
        Built-in name or YAML file; ``overrides`` (``path=value``) apply to every point.
    axes : list of (field, values)
        The grid (see :func:`parse_grid`); empty: one point, a distributed campaign.
    trials : int
        Trials per grid point, an integer >= 1.
    out_dir : path
        Receives ``tasks/``, ``sweep-config.json`` and the results; owned through
        :class:`omniform.files.OutputDir` (manifest and lock): a directory holding anything
        but an earlier run of this sweep is refused, and no file the sweep did not write is
        replaced.
    seed : int, optional
        Root seed (default: the scenario's), ``0 .. 2**63 - 1``.
    rng : {"counter", "exact"}
    block : int
        Trials per task (the unit of saving and resuming). Besides its trials a task costs
        about 5 ms in Dask, and a worker's first task of a grid point builds the point's
        setup (about 10 ms); 256 trials of a 40 s, two-follower scenario take about 0.25 s in
        the kernel. A multiple of 32 (the kernel's lane block) wastes no lanes.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); default: a ``LocalCluster``
        of ``workers`` processes (default: one per core, at most
        :data:`LOCAL_WORKERS_PER_CORE` per core), closed at the end. A cluster that
        is not the sweep's own (``scheduler`` or ``client``) is left as it was found: the
        warm-up plugin is removed from it when the sweep ends, however it ends.
    resume : bool
        Reuse the task files in ``out_dir`` of this very sweep: the configuration recorded in
        ``sweep-config.json`` must be the same, and every task file is checked against the
        task it stands for (:func:`_load_task`: the sweep's and the grid point's identity, the
        block, the trials, its checksum, finite numbers); one that fails is recomputed (the
        reason is listed in ``summary["tasks_recomputed"]``), one of another sweep where no
        configuration is recorded is refused. The result is identical to that of an
        uninterrupted sweep.
    progress : callable, optional
        ``progress(done_tasks, total_tasks)``.
    client : dask.distributed.Client, optional
        Use this client (and its cluster) instead of connecting.
    place : OutputDir, optional
        The already-entered owner of ``out_dir`` (a command writing more files there);
        default: the sweep takes ``out_dir`` itself for its duration.
    max_points, max_tasks : int, optional
        Refuse a grid of more points (:data:`MAX_GRID_POINTS`), or a sweep of more tasks
        (:data:`MAX_TASKS`), before anything runs; ``None``: no limit.
    max_core_hours : float, optional
        Refuse a sweep whose estimated CPU time (:func:`estimate_sweep`) exceeds this many
        core-hours (default :data:`DEFAULT_MAX_CORE_HOURS`); 0 or ``None``: no limit.

    Raises
    ------
    WorkerSetupError
        If loading the kernel failed on a worker (before any task is sent).
    TaskError
        If a task failed on a worker.
    ValueError
        For an invalid argument, grid or scenario (:class:`~omniform.arguments.ArgumentError`,
        :class:`~omniform.scenarios.ScenarioError`), a sweep too large, a directory of another
        sweep; :class:`~omniform.files.FileError` for an unusable ``out_dir``.
    """
    from .. import arguments as args

    trials = args.count("trials", trials, 1, args.MAX_TRIAL + 1)
    block = args.count("block", block, 1, args.MAX_BLOCK)
    seed = None if seed is None else args.seed(seed)
    args.callback("progress", progress)
    from .soa import RNG_MODES

    if rng not in RNG_MODES:
        raise args.ArgumentError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}"[:120])
    scheduler = check_scheduler(scheduler)
    workers = _check_workers(workers, scheduler if client is None else "client")
    points = sweep_points(scenario, overrides, axes, max_points=max_points)
    from ..scenarios.limits import check_run_size
    from .engine import check_campaign_size, select_kernel

    for _, sc in points:  # refused here, before any worker builds or allocates anything
        select_kernel(sc, "auto", rng)
        check_campaign_size(sc, min(trials, block), block)
    cost = estimate_sweep(points, trials, block)
    if max_tasks and cost["tasks"] > max_tasks:
        raise ArgumentError(f"the sweep would run {cost['tasks']} tasks ({len(points)} grid points × "
                         f"{-(-trials // block)} blocks of {block} trials), more than {max_tasks}: "
                         "raise --block or run fewer trials or grid points")
    hours = cost["core_seconds"] / 3600
    if max_core_hours and hours > max_core_hours:
        raise ArgumentError(f"the sweep is {cost['follower_steps']:.3g} follower-steps, about {hours:.3g} "
                         f"core-hours at {ESTIMATE_NS_PER_FOLLOWER_STEP:g} ns each, more than the "
                         f"{max_core_hours:g} allowed: run fewer trials or grid points, or raise "
                         "--max-core-hours (0: no limit)")
    check_run_size(cost["memory_bytes"], f"the per-trial tables of {len(points)} grid points × "
                   f"{trials} trials", "run fewer trials or grid points")
    if place is None:
        with OutputDir(out_dir, resume=resume, command="sweep",
                       hint="pass resume=True to continue the sweep in it, or choose another "
                            "directory") as own:
            return _run_sweep(points, axes, trials, own, seed, rng, block, scheduler, workers,
                              resume, progress, client, cost, recomputed)
    return _run_sweep(points, axes, trials, place, seed, rng, block, scheduler, workers, resume,
                      progress, client, cost, recomputed)


def _run_sweep(points, axes, trials, place, seed, rng, block, scheduler, workers, resume,
               progress, client, cost, recomputed_out) -> SweepResult:
    seed = points[0][1].seed if seed is None else seed
    dicts = [sc.to_dict() for _, sc in points]
    config = {"points": dicts, "axes": [[k, v] for k, v in axes], "trials": int(trials),
              "seed": seed, "rng": rng, "block": int(block)}
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]
    out = Path(place.path)
    earlier = place.earlier_manifest
    if resume and earlier and earlier.get("command") not in ("sweep", "campaign"):
        raise ArgumentError(f"{out} holds an omniform {earlier.get('command')!r} run, not a sweep; "
                         "use a new --out directory")
    task_dir = out / "tasks"
    cpath = out / "sweep-config.json"
    config_matched = False
    if cpath.is_file():
        if not place.owns("sweep-config.json"):
            raise FileError(f"{cpath} was not written by omniform; it is left alone: use a new --out directory")
        old = read_json(cpath, "sweep configuration")
        if not isinstance(old, dict) or old.get("config") != digest:
            raise ArgumentError(f"{out} holds a sweep with another configuration "
                             f"({old.get('config') if isinstance(old, dict) else 'unreadable'}, "
                             f"not {digest}); use a new --out directory")
        config_matched = True
        if not resume and any(task_dir.glob("*.npz")):
            raise ArgumentError(f"{out} holds a partial sweep; pass --resume to continue it")
    task_dir.mkdir(parents=True, exist_ok=True)
    pids = [_point_id(d, seed, rng) for d in dicts]
    blocks = [np.arange(b0, min(trials, b0 + block), dtype=np.int64) for b0 in range(0, trials, block)]
    K = [sc.steps for _, sc in points]
    todo, done, recomputed = [], {}, []
    for p in range(len(points)):
        for bi, idx in enumerate(blocks):
            rel = f"tasks/p{p:04d}-b{bi:05d}.npz"
            path = out / rel
            if path.exists() or path.is_symlink():
                if not place.owns(rel) or path.is_symlink():
                    raise FileError(f"{path} was not written by this sweep; it is left alone: move it "
                                    "away or use a new --out directory")
                if resume:
                    try:
                        data, why = _load_task(path, digest, pids[p], p, bi, idx, K[p], config_matched)
                    except _ForeignTask as exc:
                        raise ArgumentError(str(exc)) from None
                    if data is not None:
                        done[p, bi] = data
                        continue
                    recomputed.append({"task": rel, "reason": why})
            todo.append((p, bi, idx, path))
    write_json(cpath, {"config": digest, **{k: v for k, v in config.items() if k != "points"}})
    if recomputed_out is not None:
        recomputed_out.extend(recomputed)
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

        from .sweep_worker import KERNEL, WarmUp, run_task, warm_up_report

        own_client, cluster = client is None, None
        if own_client:
            client, cluster = _client(scheduler, workers)  # cluster: None for a scheduler's
        plugin, sent = f"{WarmUp.name}-{digest}", False
        try:
            # every worker loads the kernel once, now and whenever one (re)joins; this machine's
            # workers share its cache: the note is said here, once, and the workers keep quiet
            local = cluster is not None
            if local:
                from .engine import kernel_compile_note

                kernel_compile_note(points[todo[0][0]][1], KERNEL, rng, " on each worker")
            sent = True  # from here the scheduler may hold it, even if Ctrl-C cuts the call short
            client.register_plugin(WarmUp(dicts[todo[0][0]], rng, quiet_compile=local), name=plugin)
            warm_up = _warm_up(client.run(warm_up_report, plugin))
            n_workers = len(client.scheduler_info().get("workers", {}))
            t_ready = time.perf_counter()
            futs = {}
            for p, bi, idx, path in todo:
                f = client.submit(run_task, dicts[p], seed, idx, rng,
                                  key=f"omniform-{digest}-p{p}-b{bi}", pure=False, retries=3)
                futs[f] = (p, bi, idx, path)
            for fut in as_completed(list(futs)):
                p, bi, idx, path = futs[fut]
                try:
                    data = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker's error, named with its task
                    where = ", ".join(f"{k}={_shown(v)}" for (k, _), v in zip(axes, points[p][0]))
                    raise TaskError(f"task p{p:04d}-b{bi:05d} (grid point {where or 'the scenario'}, "
                                    f"trials {int(idx[0])}-{int(idx[-1])}) failed on a worker: "
                                    f"{_describe_error(exc)}") from None
                write_npz(path, _task_file(data, digest, pids[p], p, bi, idx))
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
    canon_axes = []  # each axis's values as the scenarios hold them, in grid order
    for i, (k, _) in enumerate(axes):
        seen = {}
        for values, _ in points:
            seen.setdefault(json.dumps(values[i], sort_keys=True), values[i])
        canon_axes.append((k, list(seen.values())))
    summary = {
        "scenario": points[0][1].name,
        "axes": {k: v for k, v in canon_axes},
        "grid_points": len(points),
        "trials_per_point": int(trials),
        "seed": seed,
        "rng": rng,
        "block": int(block),
        "tasks": n_total,
        "tasks_resumed": resumed,
        "tasks_recomputed": recomputed,
        "nonfinite_trials": int(sum(r["summary"]["nonfinite_trials"] for r in results)),
        "workers": n_workers,
        "wall_time_s": wall,
        "startup_s": t_ready - t0,
        "warm_up_s": warm_up,
        "tasks_wall_time_s": t_end - t_ready,
        "follower_steps": int(sum(sc.q * sc.steps for _, sc in points) * trials),
        "estimated_core_s": cost["core_seconds"],
        "kernel_time_s": task_time,
    }
    if ran:
        fs_ran = summary["follower_steps"] * ran / n_total
        busy = (t_end - t_ready) * (n_workers or 1)
        summary["ns_per_follower_step"] = (t_end - t_ready) / fs_ran * 1e9
        summary["overhead_per_task_s"] = max(0.0, (busy - ran_time) / ran)
        summary["in_task_overhead_s"] = (in_task - ran_time) / ran
        summary["cpu_per_task_s"] = {"campaign": cpu_campaign / ran, "task": cpu_task / ran}
    return SweepResult(axes=canon_axes, points=results, table=_table(canon_axes, results),
                       summary=summary, trials=per_trials)


def _describe_error(exc: BaseException) -> str:
    """``Type: message`` of a worker's error; for a missing module, what to install."""
    from ..optional import missing_module_message

    hint = missing_module_message(exc)
    return hint if hint else f"{type(exc).__name__}: {exc}"[:500]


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
    figure ``sweep.png``, each written atomically; returns the paths written.

    Axis values that are not numbers (text, booleans, lists) are written as text (lists as
    JSON), so every column has one type."""
    import csv
    import io

    from ..files import atomic, save_figure

    out = Path(out_dir)
    written = []
    cols = list(res.table)
    n = len(res.points)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in range(n):
        w.writerow([_fmt(res.table[c][r]) for c in cols])
    write_text(out / "sweep.csv", buf.getvalue())
    written.append(out / "sweep.csv")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - pyarrow is a dependency
        pass
    else:
        with atomic(out / "sweep.parquet") as tmp:
            pq.write_table(pa.table({c: _column(pa, res.table[c]) for c in cols}), tmp)
        written.append(out / "sweep.parquet")
    write_json(out / "sweep.json", {"summary": res.summary, "points": res.points})
    written.append(out / "sweep.json")
    fig = plot_sweep(res)
    if fig is not None:
        import matplotlib.pyplot as plt

        try:
            save_figure(fig, out / "sweep.png", dpi=110)
        finally:
            plt.close(fig)
        written.append(out / "sweep.png")
    return written


def _column(pa, values):
    """A pyarrow array of one column: numbers as they are, anything else (or a mix) as text."""
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    if numeric or all(isinstance(v, bool) for v in values) or all(isinstance(v, str) for v in values):
        try:
            return pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
            pass
    return pa.array([_fmt(v) for v in values], type=pa.string())


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, dict)) or v is None:
        return json.dumps(v)
    return str(v)


def _tick(v) -> str:
    """An axis value as a tick label: plain text (a ``$`` would start mathtext)."""
    text = _fmt(v)
    text = text if len(text) <= 24 else text[:21] + "..."
    return text.replace("$", r"\$")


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
            ax.set_xticks(x, [_tick(v) for v in values])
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
            ax.set_xticks(range(len(v1)), [_tick(v) for v in v1])
            ax.set_yticks(range(len(v0)), [_tick(v) for v in v0])
            ax.set_xlabel(n1)
            ax.set_ylabel(n0)
            ax.set_title(_LABELS[m], fontsize=10)
            fig.colorbar(im, ax=ax, shrink=0.85)
    s = res.summary
    fig.suptitle(f"{s['scenario']}: {s['grid_points']} grid points × {s['trials_per_point']} trials", fontsize=11)
    return fig
