"""Logs and replay: MCAP logs with Foxglove-compatible schemas, a documented CSV layout, and the
estimator replayed over recorded view angles and velocities (see ``docs/logs.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

from .csv_log import csv_columns, read_csv, write_csv
from .mcap_log import read_mcap, write_mcap
from .recording import LogError, Recording, recording_from_result
from .replay import ReplayResult, replay, replay_batch

__all__ = [
    "LogError",
    "Recording",
    "recording_from_result",
    "write_mcap",
    "read_mcap",
    "write_csv",
    "read_csv",
    "csv_columns",
    "read_log",
    "log_path",
    "write_run_logs",
    "ReplayResult",
    "replay",
    "replay_batch",
]


def log_path(run_dir, trial: int = 0, fmt: str = "mcap") -> Path:
    """Where a run's log of ``trial`` lives: ``log.mcap`` for trial 0, ``log-trial-N.mcap`` else."""
    stem = "log" if trial == 0 else f"log-trial-{trial}"
    return Path(run_dir) / f"{stem}.{fmt}"


def write_run_logs(result, run_dir, trials: Iterable[int] = (0,), fmt: str = "mcap",
                   progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Write one log per requested trial of a :class:`~omniform.simulation.SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
    run_dir : path-like
    trials : iterable of int
        Trial numbers as run (entries of ``result.trial_indices``).
    fmt : {"mcap", "csv"}
    progress : callable, optional
        Called as ``progress(done, total)`` in samples over all trials.

    Raises
    ------
    LogError
        For a trial that is not in the run or an unknown format.
    """
    if fmt not in ("mcap", "csv"):
        raise LogError(f"unknown log format {fmt!r}: use mcap or csv")
    trials = list(dict.fromkeys(int(i) for i in trials))
    recs = [recording_from_result(result, i) for i in trials]
    total = sum(r.K for r in recs)
    paths, done = [], 0
    for i, rec in zip(trials, recs):
        path = log_path(run_dir, i, fmt)
        if fmt == "mcap":
            cb = None if progress is None else (lambda k, K, base=done: progress(base + k, total))
            write_mcap(rec, path, progress=cb)
        else:
            write_csv(rec, path)
        done += rec.K
        if progress is not None:
            progress(done, total)
        paths.append(path)
    return paths


def read_log(path, scenario: dict | None = None) -> Recording:
    """Read an MCAP (``.mcap``) or CSV (any other suffix) log.

    For CSV, ``scenario`` is attached to the recording; for MCAP it replaces the stored one when
    given.
    """
    path = Path(path)
    if path.suffix.lower() == ".mcap":
        rec = read_mcap(path)
        if scenario is not None:
            from dataclasses import replace

            rec = replace(rec, scenario=scenario)
        return rec
    return read_csv(path, scenario)
