"""ROS 2 bags of a multi-robot recording: per-robot input, camera and truth topics.

A team recorded with ``ros2 bag record -s mcap`` holds, for each robot ``r`` (the topics are a
:class:`~omniform.io.ros2.TopicMap`, ``{r}`` the robot's number, every name changeable with
``--topics``):

* ``/robot_{r}/cmd_vel`` — its input stream: ``geometry_msgs/msg/TwistStamped`` (the header
  stamp is the sample's time), ``geometry_msgs/msg/Twist`` (the log time) or
  ``nav_msgs/msg/Odometry`` (its twist, header stamp);
* ``/robot_{r}/sightings`` — its camera: ``omniform_msgs/msg/Sighting`` (header stamp, target
  number, bearing, range);
* ``/robot_{r}/ground_truth`` — optional ``geometry_msgs/msg/PoseStamped``, for metrics only.

:func:`read_ros2_team` turns such a bag into the same :class:`~omniform.recordings.EventLog` as
the other readers; :func:`write_ros2_team` writes one (what ``ros2 bag play`` replays).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import yaml

from ..recordings.events import EventLog, InputStream, RecordingError, Sightings, Trajectory
from .recording import LogError
from .ros2 import MSG_DEFS, TopicMap, _bag_file, _header, _open_bag, bag_metadata, robot_frame

__all__ = ["read_ros2_team", "write_ros2_team"]

_TWIST_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist", "nav_msgs/msg/Odometry")


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def write_ros2_team(log: EventLog, bag_dir, topics: TopicMap | None = None) -> Path:
    """Write ``log`` as a rosbag2 directory (one MCAP file and ``metadata.yaml``).

    Stamps are ``t_ref + t`` in nanoseconds (rounded to the nanosecond).
    """
    from mcap_ros2.writer import Writer

    topics = topics or TopicMap()
    bag_dir = Path(bag_dir)
    bag_dir.mkdir(parents=True, exist_ok=True)
    path = bag_dir / f"{bag_dir.name}_0.mcap"
    tmp = path.with_name(path.name + ".tmp")
    base = int(round(log.t_ref * 1e9))
    events = []  # (ns, topic, schema, message)
    for r in log.robots:
        s = log.inputs[r]
        frame = robot_frame(f"robot_{r}")
        for t, v, w in zip(s.t, s.v, s.omega):
            ns = base + int(round(t * 1e9))
            events.append((ns, topics.odometry.format(r=r), "geometry_msgs/msg/TwistStamped",
                           {"header": _header(ns, frame), "twist": {"linear": {"x": float(v), "y": 0.0, "z": 0.0},
                                                                     "angular": {"x": 0.0, "y": 0.0, "z": float(w)}}}))
        sg = log.sightings.select(log.sightings.observer == r)
        for t, b, z, rg in zip(sg.t, sg.target, sg.bearing, sg.range):
            ns = base + int(round(t * 1e9))
            events.append((ns, topics.sightings.format(r=r), "omniform_msgs/msg/Sighting",
                           {"header": _header(ns, frame), "target": int(b), "bearing": float(z), "range": float(rg)}))
        tr = log.truth.get(r)
        if tr is not None:
            for t, x, y, th in zip(tr.t, tr.x, tr.y, tr.theta):
                ns = base + int(round(t * 1e9))
                events.append((ns, topics.pose_truth.format(r=r), "geometry_msgs/msg/PoseStamped",
                               {"header": _header(ns, "map"), "pose": {
                                   "position": {"x": float(x), "y": float(y), "z": 0.0},
                                   "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(th / 2), "w": math.cos(th / 2)}}}))
    events.sort(key=lambda e: e[0])
    with open(tmp, "wb") as stream:
        w = Writer(stream)
        sch = {}
        for ns, topic, schema, msg in events:
            if schema not in sch:
                sch[schema] = w.register_msgdef(schema, MSG_DEFS[schema])
            w.write_message(topic, sch[schema], msg, log_time=ns, publish_time=ns)
        w.finish()
    tmp.replace(path)
    meta = bag_dir / "metadata.yaml.tmp"
    meta.write_text(yaml.safe_dump(bag_metadata(path), sort_keys=False))
    meta.replace(bag_dir / "metadata.yaml")
    return bag_dir


def read_ros2_team(path, topics: TopicMap | None = None) -> EventLog:
    """Read a ROS 2 bag of a team (see the module docstring) into an :class:`EventLog`.

    Raises
    ------
    RecordingError
        Naming the bag and the topic: no robot found, a topic of the wrong type, a sighting of
        an unknown robot, stamps going back in time.
    """
    from .mcap_log import _locate_damage

    topics = topics or TopicMap()
    given = Path(path)
    file = _bag_file(given)
    if file is None:
        raise RecordingError(f"{given}: a rosbag2 directory must hold exactly one .mcap file")
    if not file.is_file():
        raise RecordingError(f"{file}: no such bag file")

    def pattern(template):
        parts = template.split("{r}")
        return re.compile("^" + r"(\d+)".join(re.escape(p) for p in parts) + "$")

    msgs: dict[str, list] = {}
    try:
        with open(file, "rb") as f:
            reader, summary, present = _open_bag(f)
            pat = pattern(topics.odometry)
            found = sorted({int(m.group(1)) for tp in present if (m := pat.match(tp))})
            robots = [int(x) for x in topics.robots.split(",")] if topics.robots else found
            if len(robots) < 2:
                raise RecordingError(f"{file}: robots' input topics {topics.odometry} found for {robots or 'none'} "
                                     f"(topics: {', '.join(sorted(present)) or 'none'}); map yours with --topics")
            wanted = []
            for r in robots:
                for key, types, required in (("odometry", _TWIST_TYPES, True),
                                             ("sightings", ("omniform_msgs/msg/Sighting",), True),
                                             ("pose_truth", ("geometry_msgs/msg/PoseStamped",), False)):
                    tp = getattr(topics, key).format(r=r)
                    if tp not in present:
                        if required:
                            raise RecordingError(f"{file}: no topic {tp} for robot {r}; map yours with --topics")
                        continue
                    if present[tp] not in types:
                        raise RecordingError(f"{file}: topic {tp} has type {present[tp]}, expected "
                                             f"{' or '.join(types)}")
                    wanted.append(tp)
            for _, channel, message, ros in reader.iter_decoded_messages(topics=wanted, log_time_order=True):
                msgs.setdefault(channel.topic, []).append((message.log_time, ros))
    except (RecordingError, LogError):
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises McapError, struct.error, EOFError, ...
        raise RecordingError(str(_locate_damage(file, exc))) from None

    stamps = []
    inputs, raw_sg, truth = {}, [], {}
    for r in robots:
        tp = topics.odometry.format(r=r)
        items = msgs.get(tp, [])
        if not items:
            raise RecordingError(f"{file}: no messages on {tp}")
        ns, v, w = [], [], []
        for log_time, m in items:
            if hasattr(m, "header") and hasattr(m, "twist"):
                tw = m.twist.twist if hasattr(m.twist, "twist") else m.twist  # Odometry / TwistStamped
                ns.append(_ns(m.header.stamp))
            else:
                tw = m
                ns.append(int(log_time))
            v.append(tw.linear.x)
            w.append(tw.angular.z)
        inputs[r] = (np.array(ns, dtype=np.int64), np.array(v, float), np.array(w, float), tp)
        stamps.append(inputs[r][0][0])
        tp = topics.sightings.format(r=r)
        for _, m in msgs.get(tp, []):
            raw_sg.append((_ns(m.header.stamp), r, int(m.target), float(m.bearing), float(m.range), tp))
        tp = topics.pose_truth.format(r=r)
        if tp in msgs:
            arr = np.array([(_ns(m.header.stamp), m.pose.position.x, m.pose.position.y,
                             2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w)) for _, m in msgs[tp]])
            truth[r] = (arr, tp)
            stamps.append(int(arr[0, 0]))
    if raw_sg:
        stamps.append(min(s[0] for s in raw_sg))
    t0 = min(stamps)
    ev_inputs = {}
    for r, (ns, v, w, tp) in inputs.items():
        t = (ns - t0) / 1e9
        bad = np.flatnonzero(np.diff(t) < 0)
        if bad.size:
            raise RecordingError(f"{file}: {tp}: stamp {t[bad[0] + 1]:.9f} s (message {bad[0] + 2}) goes back in time")
        ev_inputs[r] = InputStream(t, v, w)
    unknown = sorted({s[2] for s in raw_sg} - set(robots))
    if unknown:
        first = next(s for s in raw_sg if s[2] in unknown)
        raise RecordingError(f"{file}: {first[5]}: a sighting of robot {first[2]}, which has no topics "
                             f"(robots: {robots})")
    raw_sg.sort(key=lambda s: s[0])
    a = np.array([s[:5] for s in raw_sg], dtype=float).reshape(-1, 5)
    sg = Sightings((a[:, 0] - t0) / 1e9 if a.size else a[:, 0], a[:, 1].astype(np.int64), a[:, 2].astype(np.int64),
                   a[:, 3], a[:, 4])
    tr_out = {}
    for r, (arr, tp) in truth.items():
        t = (arr[:, 0] - t0) / 1e9
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise RecordingError(f"{file}: {tp}: stamp {t[bad[0] + 1]:.9f} s repeats or goes back in time")
        tr_out[r] = Trajectory(t, arr[:, 1], arr[:, 2], np.angle(np.exp(1j * arr[:, 3])))
    return EventLog(robots=tuple(robots), inputs=ev_inputs, sightings=sg, truth=tr_out, t_ref=t0 / 1e9,
                    source=str(given), counts={"robot_sightings": len(sg)})
