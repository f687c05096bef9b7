"""Logs and replay: MCAP logs with Foxglove-compatible schemas, ROS 2 bags (MCAP, CDR), a
documented CSV layout, and the estimator replayed over recorded view angles and velocities (see
``docs/logs.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

from .csv_log import csv_columns, read_csv, write_csv
from .mcap_log import read_mcap, write_mcap
from .recording import LogError, Recording, recording_from_result
from .replay import ReplayResult, replay, replay_batch
from .ros2 import TopicMap, is_ros2_bag, read_ros2, write_ros2, write_ros2_bag
from .team_recording import RECORDING_FORMATS, detect_recording_format, read_recording

#: Log formats :func:`write_run_logs` writes.
LOG_FORMATS = ("mcap", "ros2", "csv")

__all__ = [
    "LogError",
    "Recording",
    "recording_from_result",
    "write_mcap",
    "read_mcap",
    "write_ros2",
    "write_ros2_bag",
    "read_ros2",
    "is_ros2_bag",
    "TopicMap",
    "LOG_FORMATS",
    "write_csv",
    "read_csv",
    "csv_columns",
    "read_log",
    "log_path",
    "log_format_missing",
    "write_run_logs",
    "ReplayResult",
    "replay",
    "replay_batch",
    "RECORDING_FORMATS",
    "detect_recording_format",
    "read_recording",
]


def log_path(run_dir, trial: int = 0, fmt: str = "mcap") -> Path:
    """Where a run's log of ``trial`` lives: ``log.mcap`` (``log.csv``; the rosbag2 directory
    ``log.ros2``) for trial 0, ``log-trial-N.mcap`` (...) else."""
    stem = "log" if trial == 0 else f"log-trial-{trial}"
    return Path(run_dir) / f"{stem}.{fmt}"


def log_format_missing(fmt: str) -> str | None:
    """Why logs of format ``fmt`` cannot be written here (the extra to install), else ``None``.

    MCAP logs and ROS 2 bags need the ``logs`` extra; CSV logs need nothing beyond the core.
    """
    from ..optional import extra_message, have

    for module in {"mcap": ("mcap",), "ros2": ("mcap", "mcap_ros2")}.get(fmt, ()):
        if not have(module):
            return extra_message(module, f"{'ROS 2 bags' if fmt == 'ros2' else 'MCAP logs'}")
    return None


def write_run_logs(result, run_dir, trials: Iterable[int] = (0,), fmt: str = "mcap",
                   progress: Callable[[int, int], None] | None = None,
                   image_every: float | None = None) -> list[Path]:
    """Write one log per requested trial of a :class:`~omniform.simulation.SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
    run_dir : path-like
    trials : iterable of int
        Trial numbers as run (entries of ``result.trial_indices``).
    fmt : {"mcap", "ros2", "csv"}
        Foxglove MCAP (JSON), ROS 2 bag (a rosbag2 directory: MCAP with CDR messages and
        ``metadata.yaml``) or CSV.
    progress : callable, optional
        Called as ``progress(done, total)`` in samples over all trials.
    image_every : float, optional
        Seconds between the camera frames logged by a vision run (MCAP and ROS 2 formats);
        default :data:`omniform.io.images.DEFAULT_IMAGE_EVERY`, 0 for only the frames the run
        kept.

    Raises
    ------
    LogError
        For a trial that is not in the run or an unknown format.
    """
    from .images import DEFAULT_IMAGE_EVERY, camera_images

    if fmt not in LOG_FORMATS:
        raise LogError(f"unknown log format {fmt!r}: use {', '.join(LOG_FORMATS)}")
    every = DEFAULT_IMAGE_EVERY if image_every is None else float(image_every)
    trials = list(dict.fromkeys(int(i) for i in trials))
    recs = [recording_from_result(result, i) for i in trials]
    total = sum(r.K for r in recs)
    paths, done = [], 0
    for i, rec in zip(trials, recs):
        path = log_path(run_dir, i, fmt)
        cb = None if progress is None else (lambda k, K, base=done: progress(base + k, total))
        if fmt in ("mcap", "ros2"):
            kept = result.frames if i == int(result.trial_indices[0]) else None
            images = camera_images(rec, every, kept=kept, seed=int(result.seed))
            (write_mcap if fmt == "mcap" else write_ros2_bag)(rec, path, progress=cb, images=images)
        else:
            write_csv(rec, path)
        done += rec.K
        if progress is not None:
            progress(done, total)
        paths.append(path)
    return paths


def read_log(path, scenario: dict | None = None, topics: TopicMap | None = None) -> Recording:
    """Read a ROS 2 bag (an MCAP file with CDR messages, or a rosbag2 directory holding one),
    an MCAP log (``.mcap``) or a CSV log (any other suffix).

    For CSV, ``scenario`` is attached to the recording; for MCAP and ROS 2 bags it replaces the
    stored one when given. ``topics`` maps a ROS 2 bag's topics (:class:`TopicMap`).

    Raises
    ------
    LogError
        For a log that cannot be read, naming it and what is wrong.
    omniform.arguments.ArgumentTypeError
        For a ``path`` that is not a path, a ``scenario`` that is not a mapping, or ``topics``
        that are not a :class:`TopicMap` (also a ``TypeError``).
    """
    import os

    from ..arguments import ArgumentTypeError

    if not isinstance(path, (str, os.PathLike)):
        raise ArgumentTypeError(f"path must be the path of a log, got {type(path).__name__}")
    if scenario is not None and not isinstance(scenario, dict):
        raise ArgumentTypeError(f"scenario must be a mapping of scenario fields, got {type(scenario).__name__}")
    if topics is not None and not isinstance(topics, TopicMap):
        raise ArgumentTypeError(f"topics must be a TopicMap (TopicMap.parse(text)), got {type(topics).__name__}")
    path = Path(path)
    if path.is_dir() or path.suffix.lower() == ".mcap":
        # a directory can only be a rosbag2 bag: read_ros2 says what is wrong with it
        rec = read_ros2(path, topics) if path.is_dir() or is_ros2_bag(path) else read_mcap(path)
        if scenario is not None:
            from dataclasses import replace

            rec = replace(rec, scenario=scenario)
        return rec
    return read_csv(path, scenario)
