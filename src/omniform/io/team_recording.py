"""Multi-robot recordings by format: which format a path holds, and its reader.

A recording is an MRCLAM dataset folder (:mod:`omniform.recordings.mrclam`), an event file in
omniform's layout (:mod:`omniform.recordings.text`) or a ROS 2 bag with per-robot topics
(:mod:`omniform.io.ros2_team`); each reader returns an
:class:`~omniform.recordings.EventLog`. A path that holds none of them is a log of the paper's
loop (:func:`omniform.io.read_log`).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["RECORDING_FORMATS", "detect_recording_format", "read_recording"]

#: Formats of multi-robot recordings (``omniform estimate --format``).
RECORDING_FORMATS = ("mrclam", "events", "ros2-team")


def detect_recording_format(path) -> str | None:
    """The recording format of ``path`` (one of :data:`RECORDING_FORMATS`), or ``None`` (then it
    is a log of the paper's loop)."""
    from ..recordings import is_mrclam

    path = Path(path)
    if path.is_dir() and is_mrclam(path):
        return "mrclam"
    if path.is_file() and path.name.endswith((".txt", ".txt.gz", ".events", ".events.gz")):
        return "events"
    if _is_team_bag(path):
        return "ros2-team"
    return None


def _is_team_bag(path: Path) -> bool:
    """A ROS 2 bag with omniform Sighting topics (default names) is a team recording."""
    from ..optional import have

    if not have("mcap"):
        return False
    from .ros2 import _bag_file, is_ros2_bag

    if not is_ros2_bag(path):
        return False
    from mcap.reader import make_reader

    try:
        with open(_bag_file(Path(path)), "rb") as f:
            summary = make_reader(f).get_summary()
        return summary is not None and any(s.name == "omniform_msgs/msg/Sighting" for s in summary.schemas.values())
    except Exception:  # noqa: BLE001 - unreadable: the replay's reader says why
        return False


def read_recording(path, fmt: str, topics=None):
    """The :class:`~omniform.recordings.EventLog` of the recording ``path`` in format ``fmt``
    (``topics``: the :class:`~omniform.io.TopicMap` of a ROS 2 team bag, ``None`` for the
    default names)."""
    from ..recordings import read_events, read_mrclam

    if fmt == "mrclam":
        return read_mrclam(path)
    if fmt == "events":
        return read_events(path)
    if fmt == "ros2-team":
        from .ros2_team import read_ros2_team

        return read_ros2_team(path, topics)
    raise ValueError(f"unknown recording format {fmt!r}")
