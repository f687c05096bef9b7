"""ROS 2 bags of a run (MCAP, ``ros2msg`` schemas, CDR messages): writer and reader.

The bag plays with ``ros2 bag play`` and opens in Foxglove and PlotJuggler. Standard message
types carry what they can — ``/tf`` (``tf2_msgs/msg/TFMessage``), each follower's estimate as a
``geometry_msgs/msg/PoseWithCovarianceStamped`` in the leader's frame, the velocity commands as
``geometry_msgs/msg/Twist``, camera frames as ``sensor_msgs/msg/CompressedImage`` — and the view
angles and the polar state go in omniform's own types ``omniform_msgs/msg/ViewAngles`` and
``omniform_msgs/msg/PolarState`` (definitions in ``omniform/msg/*.msg``). Frames follow REP 105:
the world frame is ``map``, each robot's body frame ``<robot>/base_link`` (``leader/base_link``,
``follower_1/base_link``, ...). Topics and the mapping the reader takes are in ``docs/logs.md``.

The reader, :func:`read_ros2`, builds a :class:`~omniform.io.Recording` from any ROS 2 MCAP bag
whose topics a :class:`TopicMap` names, so recorded robot data replays through the estimator.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from .. import __version__ as _omniform_version
from ..sensing import beta_from_view_angles
from ..geometry import marker_in_leader_frame, yaw_quaternion
from .recording import LogError, Recording
from .schemas import FORMAT_VERSION

__all__ = ["write_ros2", "write_ros2_bag", "bag_metadata", "bag_info", "read_ros2", "is_ros2_bag", "TopicMap",
           "MSG_DEFS", "WORLD_FRAME", "robot_frame", "msgdef", "ROSBAG2_METADATA_VERSION"]

#: Version of the rosbag2 ``metadata.yaml`` written (5: ROS 2 Humble's; later releases read it).
ROSBAG2_METADATA_VERSION = 5

#: The fixed world frame of REP 105 (true poses are global and do not drift).
WORLD_FRAME = "map"

_SEP = "=" * 80 + "\n"

# Standard ROS 2 definitions (comments removed), as rosbag2 stores them: the type's own text,
# then each dependency after a separator line and ``MSG: pkg/Type``.
_STD = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/PoseWithCovarianceStamped": "std_msgs/Header header\nPoseWithCovariance pose\n",
    "geometry_msgs/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/TwistStamped": "std_msgs/Header header\nTwist twist\n",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose\n",
}
_DEPS = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "geometry_msgs/Transform": ["geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    "geometry_msgs/TransformStamped": ["std_msgs/Header", "geometry_msgs/Transform"],
    "tf2_msgs/TFMessage": ["geometry_msgs/TransformStamped"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "geometry_msgs/PoseWithCovariance": ["geometry_msgs/Pose"],
    "geometry_msgs/PoseWithCovarianceStamped": ["std_msgs/Header", "geometry_msgs/PoseWithCovariance"],
    "geometry_msgs/Twist": ["geometry_msgs/Vector3"],
    "geometry_msgs/TwistStamped": ["std_msgs/Header", "geometry_msgs/Twist"],
    "sensor_msgs/CompressedImage": ["std_msgs/Header"],
    "omniform_msgs/ViewAngles": ["std_msgs/Header"],
    "omniform_msgs/PolarState": ["std_msgs/Header"],
    "omniform_msgs/Sighting": ["std_msgs/Header"],
    "geometry_msgs/PoseStamped": ["std_msgs/Header", "geometry_msgs/Pose"],
}


def _strict_json(value) -> str:
    """A metadata value as strictly valid JSON (a non-finite number as ``null``)."""
    from ..files import dumps_json

    return dumps_json(value)


def _own(name: str) -> str:
    text = resources.files("omniform").joinpath("msg", f"{name}.msg").read_text()
    return "".join(line + "\n" for line in text.splitlines() if line.strip() and not line.startswith("#"))


def _text(name: str) -> str:
    pkg, typ = name.split("/")
    return _own(typ) if pkg == "omniform_msgs" else _STD[name]


def _closure(name: str) -> list[str]:
    out: list[str] = []

    def visit(n):
        for d in _DEPS.get(n, []):
            visit(d)
            if d not in out:
                out.append(d)

    visit(name)
    return out


def msgdef(name: str) -> str:
    """The full ``ros2msg`` schema text of ``pkg/Type`` (its dependencies appended)."""
    return _text(name) + "".join(f"{_SEP}MSG: {d}\n{_text(d)}" for d in _closure(name))


#: Schema name (``pkg/msg/Type``) -> ``ros2msg`` text of every type the writer uses.
MSG_DEFS = {
    n.replace("/", "/msg/"): msgdef(n)
    for n in ("tf2_msgs/TFMessage", "geometry_msgs/PoseWithCovarianceStamped", "geometry_msgs/Twist",
              "sensor_msgs/CompressedImage", "omniform_msgs/ViewAngles", "omniform_msgs/PolarState",
              "geometry_msgs/TwistStamped", "geometry_msgs/PoseStamped", "omniform_msgs/Sighting")
}


def robot_frame(robot: str) -> str:
    """REP 105 body frame of ``leader`` or ``follower_i``: ``<robot>/base_link``."""
    return f"{robot}/base_link"


def _header(ns: int, frame: str) -> dict:
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame}


def _twist(v: float, omega: float) -> dict:
    return {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": omega}}


def _quat(q) -> dict:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def pose_covariance(s, P) -> tuple[np.ndarray, np.ndarray]:
    """Marker position, follower heading and their 6x6 covariance in the leader's frame.

    The pose of follower ``i``'s estimate is the marker position ``rho (cos psi, sin psi)`` and
    the heading ``theta_F - theta_L = -beta``; its covariance over ``(x, y, z, roll, pitch, yaw)``
    is ``J P J^T`` on the ``(x, y, yaw)`` rows (``J`` the Jacobian of ``(rho, psi, beta) ->
    (x, y, -beta)``, first order) and zero elsewhere.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
    P : ndarray, shape (..., 3, 3)

    Returns
    -------
    xy : ndarray, shape (..., 2)
    cov6 : ndarray, shape (..., 6, 6)
    """
    s = np.asarray(s, float)
    P = np.asarray(P, float)
    rho, psi = s[..., 0], s[..., 1]
    c, sn = np.cos(psi), np.sin(psi)
    z = np.zeros_like(rho)
    J = np.stack([np.stack([c, -rho * sn, z], -1), np.stack([sn, rho * c, z], -1),
                  np.stack([z, z, z - 1.0], -1)], -2)
    C = J @ P @ np.swapaxes(J, -1, -2)
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    cov6 = np.zeros(s.shape[:-1] + (6, 6))
    idx = np.array([0, 1, 5])
    cov6[..., idx[:, None], idx[None, :]] = C
    xy, _ = marker_in_leader_frame(s, P)
    return xy, cov6


# ---------------------------------------------------------------------------------- writing
def write_ros2(rec: Recording, path, images=None, progress: Callable[[int, int], None] | None = None) -> Path:
    """Write a recording as a ROS 2 bag (one MCAP file, ``ros2`` profile, CDR messages).

    Parameters
    ----------
    rec : Recording
    path : path-like
        Output file (``.mcap``); written to a temporary name and renamed when complete.
    images : list of CameraImage, optional
        Camera frames (:func:`omniform.io.images.camera_images`), one
        ``sensor_msgs/msg/CompressedImage`` each.
    progress : callable, optional
        Called as ``progress(k, K)`` every few hundred samples.

    Returns
    -------
    Path
    """
    from mcap_ros2.writer import Writer

    from .mcap_log import as_lists

    path = Path(path)
    K, q = rec.K, rec.q
    c = as_lists(rec)
    ns, y, ul, uf, va = c.ns, c.y, c.u_leader, c.u_follower, c.view_angles
    s_true, s_est, P, dj, dje, poses = c.s_true, c.s_est, c.P, c.det_j, c.det_j_est, c.poses
    est_pose = None
    if rec.s_est is not None and rec.P is not None:
        xy, cov6 = pose_covariance(rec.s_est, rec.P)
        est_pose = (xy.tolist(), yaw_quaternion(-np.asarray(rec.s_est)[..., 2]).tolist(),
                    cov6.reshape(K, q, 36).tolist())
    lead = robot_frame("leader")
    names = [f"follower_{i + 1}" for i in range(q)]
    nan = float("nan")

    from ..files import atomic

    with atomic(path) as tmp, open(tmp, "wb") as stream:
        w = Writer(stream)
        full = {n.split("/")[-1]: n for n in MSG_DEFS}
        sch: dict = {}
        scenario_yaml = "" if rec.scenario is None else yaml.safe_dump(rec.scenario, sort_keys=False)
        w.add_metadata("omniform.scenario", {"yaml": scenario_yaml})
        w.add_metadata("omniform.run", {
            "format_version": str(FORMAT_VERSION), "followers": str(q), "samples": str(K),
            "omniform_version": _omniform_version, "world_frame": WORLD_FRAME,
            **{str(k): _strict_json(v) if not isinstance(v, str) else v for k, v in rec.meta.items()}})
        if scenario_yaml:
            w.add_attachment(create_time=0, log_time=ns[0], name="scenario.yaml",
                             media_type="application/yaml", data=scenario_yaml.encode())
        by_k: dict[int, list] = {}
        for im in images or ():
            by_k.setdefault(im.k, []).append(im)

        def put(topic, schema, k, msg):
            if schema not in sch:  # schemas are registered as first used
                sch[schema] = w.register_msgdef(full[schema], MSG_DEFS[full[schema]])
            w.write_message(topic, sch[schema], msg, log_time=ns[k], publish_time=ns[k], sequence=k)

        every = max(1, K // 50)
        for k in range(K):
            if poses is not None:
                lp, lq, fp, fq = poses
                tfs = [{"header": _header(ns[k], WORLD_FRAME), "child_frame_id": lead,
                        "transform": {"translation": {"x": lp[k][0], "y": lp[k][1], "z": 0.0},
                                      "rotation": _quat(lq[k])}}]
                tfs += [{"header": _header(ns[k], WORLD_FRAME), "child_frame_id": robot_frame(names[i]),
                         "transform": {"translation": {"x": fp[k][i][0], "y": fp[k][i][1], "z": 0.0},
                                       "rotation": _quat(fq[k][i])}} for i in range(q)]
                put("/tf", "TFMessage", k, {"transforms": tfs})
            put("/leader/cmd_vel", "Twist", k, _twist(ul[k][0], ul[k][1]))
            for i, name in enumerate(names):
                hdr = _header(ns[k], lead)
                xi, eta = (va[k][i][0], va[k][i][2]) if va is not None else (nan, nan)
                put(f"/{name}/view_angles", "ViewAngles", k,
                    {"header": hdr, "xi": xi, "psi": y[k][i][0], "eta": eta, "beta": y[k][i][1]})
                put(f"/{name}/cmd_vel", "Twist", k, _twist(uf[k][i][0], uf[k][i][1]))
                if est_pose is not None:
                    pxy, pq, pc = est_pose
                    put(f"/{name}/estimate", "PoseWithCovarianceStamped", k, {"header": hdr, "pose": {
                        "pose": {"position": {"x": pxy[k][i][0], "y": pxy[k][i][1], "z": 0.0},
                                 "orientation": _quat(pq[k][i])},
                        "covariance": pc[k][i]}})
                    put(f"/{name}/polar_estimate", "PolarState", k, {
                        "header": hdr, "rho": s_est[k][i][0], "psi": s_est[k][i][1], "beta": s_est[k][i][2],
                        "covariance": P[k][i], "det_jbar": nan if dje is None else dje[k][i]})
                if s_true is not None:
                    put(f"/{name}/truth/polar_state", "PolarState", k, {
                        "header": hdr, "rho": s_true[k][i][0], "psi": s_true[k][i][1], "beta": s_true[k][i][2],
                        "covariance": [0.0] * 9, "det_jbar": nan if dj is None else dj[k][i]})
            for im in by_k.get(k, ()):
                put(f"/{im.robot}/camera/image/compressed", "CompressedImage", k,
                    {"header": _header(ns[k], robot_frame(im.robot)), "format": im.format, "data": im.data})
            if progress is not None and (k % every == 0 or k == K - 1):
                progress(k + 1, K)
        w.finish()
    return path


def write_ros2_bag(rec: Recording, bag_dir, images=None, progress: Callable[[int, int], None] | None = None) -> Path:
    """Write a rosbag2 bag: the directory ``bag_dir`` with ``<name>_0.mcap`` and ``metadata.yaml``,
    built under a temporary name beside it and renamed when complete (an existing ``bag_dir``
    is replaced as a whole).

    This is the layout ``ros2 bag record -s mcap`` produces, so ``ros2 bag info`` and
    ``ros2 bag play`` take the directory; the ``.mcap`` inside is the file of :func:`write_ros2`
    (also readable on its own). Arguments as :func:`write_ros2`; returns ``bag_dir``.
    """
    from ..files import atomic

    bag_dir = Path(bag_dir)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    # the whole directory is written under a temporary name and renamed when complete: a bag
    # is whole or absent, and what a killed writer leaves is recognised by its name
    with atomic(bag_dir) as tmp:
        tmp.mkdir()
        mcap_path = write_ros2(rec, tmp / f"{bag_dir.name}_0.mcap", images=images, progress=progress)
        # plain YAML without anchors (readers such as omniform's refuse aliases)
        meta = yaml.dump(bag_metadata(mcap_path), Dumper=_NoAliases, sort_keys=False)
        (tmp / "metadata.yaml").write_text(meta)
    return bag_dir


class _NoAliases(yaml.SafeDumper):
    """A safe dumper that writes a value used twice in full, never as an anchor and alias."""

    def ignore_aliases(self, data):
        return True


def bag_metadata(mcap_path) -> dict:
    """The rosbag2 ``metadata.yaml`` content (version :data:`ROSBAG2_METADATA_VERSION`) of a
    one-file MCAP bag, from the file's own summary: topics, types, message counts, start time
    and duration."""
    from mcap.reader import make_reader

    mcap_path = Path(mcap_path)
    with open(mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise LogError(f"{mcap_path}: an MCAP file without a summary (not written to its end)")
    st = summary.statistics
    start, duration = int(st.message_start_time), int(st.message_end_time - st.message_start_time)
    topics = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        topics.append({
            "topic_metadata": {"name": ch.topic, "type": schema.name if schema else "",
                               "serialization_format": ch.message_encoding,
                               "offered_qos_profiles": ""},
            "message_count": int(st.channel_message_counts.get(cid, 0))})
    def span():  # a fresh copy at each use: the YAML written has no anchors and aliases
        return {"starting_time": {"nanoseconds_since_epoch": start}, "duration": {"nanoseconds": duration}}

    return {"rosbag2_bagfile_information": {
        "version": ROSBAG2_METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": span()["duration"],
        "starting_time": span()["starting_time"],
        "message_count": int(st.message_count),
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_path.name],
        "files": [{"path": mcap_path.name, **span(), "message_count": int(st.message_count)}],
    }}


# ---------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class TopicMap:
    """Which topics of a ROS 2 bag hold what the replay needs; ``{i}`` is the follower number
    (1, 2, ...).

    Attributes
    ----------
    view_angles : str
        ``omniform_msgs/msg/ViewAngles`` per follower: the samples are their header stamps.
    leader_cmd_vel : str
        The leader's ``geometry_msgs/msg/Twist`` (or ``TwistStamped``): ``linear.x = v_L``,
        ``angular.z = omega_L``; the latest one at or before each sample is applied.
    follower_cmd_vel : str
        Each follower's applied command, same type and rule.
    estimate : str
        Optional ``omniform_msgs/msg/PolarState`` of an online estimate, to compare with.
    truth : str
        Optional true ``omniform_msgs/msg/PolarState`` (simulated runs), for the RMS error and
        the NEES.
    followers : int or None
        Number of followers; default: as many consecutive ``{i}`` as have view angles.
    odometry : str
        A multi-robot recording (``--format ros2-team``, :mod:`omniform.io.ros2_team`): each
        robot's input stream, ``{r}`` its number: ``geometry_msgs/msg/TwistStamped``, ``Twist``
        or ``nav_msgs/msg/Odometry`` (its twist).
    sightings : str
        Each robot's camera: ``omniform_msgs/msg/Sighting`` (the target's number and bearing).
    pose_truth : str
        Optional true pose of each robot, ``geometry_msgs/msg/PoseStamped`` (metrics only).
    robots : str or None
        The robots, e.g. ``1,2,3`` (default: every number with an odometry topic).
    """

    view_angles: str = "/follower_{i}/view_angles"
    leader_cmd_vel: str = "/leader/cmd_vel"
    follower_cmd_vel: str = "/follower_{i}/cmd_vel"
    estimate: str = "/follower_{i}/polar_estimate"
    truth: str = "/follower_{i}/truth/polar_state"
    followers: int | None = None
    odometry: str = "/robot_{r}/cmd_vel"
    sightings: str = "/robot_{r}/sightings"
    pose_truth: str = "/robot_{r}/ground_truth"
    robots: str | None = None

    def __post_init__(self):
        # every topic is checked wherever the map comes from (parse, or built in Python): a
        # template is formatted with the follower number, so it may hold no field but {i}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "followers":
                _check_followers(value, "TopicMap")
            elif f.name != "robots" and (isinstance(value, str) or f.type == "str"):  # a topic
                _check_topic(f.name, value, "TopicMap")

    @classmethod
    def parse(cls, text: str | None) -> "TopicMap":
        """From ``key=topic,key=topic`` or the path of a YAML mapping of the same keys.

        The file is read by omniform's safe layer (:func:`omniform.files.load_yaml`: a regular
        UTF-8 file, no tags, aliases or duplicate keys). Every topic must be text of at most
        :data:`MAX_TOPIC_LENGTH` characters without spaces or control characters, holding no
        ``{...}`` field but ``{i}``; ``followers`` an integer ``1 ..``
        :data:`MAX_TOPIC_FOLLOWERS`.

        Raises
        ------
        LogError
            For an unknown key, a missing or unreadable file, a malformed entry, naming it.
        """
        from ..files import FileError, load_yaml

        if text is None or not str(text).strip():
            return cls()
        if not isinstance(text, (str, Path)):
            raise LogError(f"--topics must be text or a path, got {type(text).__name__}")
        text = str(text).strip()
        if "=" not in text:
            p = Path(text)
            try:
                exists = p.exists()
            except (OSError, ValueError):
                exists = False
            if not exists:
                raise LogError(f"--topics {text[:200]}: no such mapping file (or write key=topic,key=topic)")
            try:
                data = load_yaml(p, "--topics file")
            except FileError as exc:
                raise LogError(str(exc)) from None
            data = {} if data is None else data
            if not isinstance(data, dict):
                raise LogError(f"--topics {text[:200]}: expected a mapping of {', '.join(cls.keys())}")
            where = f"--topics {text[:200]}"
        else:
            data = {}
            for part in text.split(","):
                key, sep, value = part.partition("=")
                if not sep or not key.strip():
                    raise LogError(f"--topics: expected key=topic, got {part[:80]!r}")
                if key.strip() in data:
                    raise LogError(f"--topics: {key.strip()!r} is given twice")
                data[key.strip()] = value.strip()
            where = "--topics"
        unknown = sorted((str(k) for k in set(data) - set(cls.keys())))
        if unknown:
            raise LogError(f"{where}: unknown key {unknown[0][:60]!r}; the keys are {', '.join(cls.keys())}")
        if "followers" in data and data["followers"] is not None:
            value = data["followers"]
            if isinstance(value, str):
                try:
                    value = int(value.strip())
                except ValueError:
                    raise LogError(f"{where}: followers must be an integer, got {value[:40]!r}") from None
            data["followers"] = _check_followers(value, where)
        if data.get("robots") is not None:
            raw = data["robots"]
            items = raw if isinstance(raw, (list, tuple)) else str(raw).replace(";", ",").split(",")
            try:
                nums = [int(x) for x in items if str(x).strip()]
            except (TypeError, ValueError):
                raise LogError(f"{where}: robots must be robot numbers like 1,2,3, got {raw!r}"[:200]) from None
            if not nums or any(n < 1 for n in nums) or len(set(nums)) != len(nums) or len(nums) > 1000:
                raise LogError(f"{where}: robots must be distinct positive numbers (at most 1000), got {raw!r}"[:200])
            data["robots"] = ",".join(map(str, nums))
        for key, value in data.items():
            if key not in ("followers", "robots"):
                _check_topic(key, value, where)
        for key in ("view_angles", "follower_cmd_vel"):
            if key in data and "{i}" not in data[key]:
                raise LogError(f"{where}: {key} must contain {{i}} (the follower number), got {data[key][:80]!r}")
        for key in _ROBOT_TEMPLATES:
            if key in data and "{r}" not in data[key]:
                raise LogError(f"{where}: {key} must contain {{r}} (the robot number), got {data[key][:80]!r}")
        return replace(cls(), **data)

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]


#: Longest topic name (or template) accepted.
MAX_TOPIC_LENGTH = 256
#: Most followers a topic map may name (``followers``): each needs its own topics in the bag.
MAX_TOPIC_FOLLOWERS = 1000
_FIELD = re.compile(r"\{[^{}]*\}|[{}]")


#: Topic templates of a robot's streams (formatted with the robot number ``{r}``); the others
#: are formatted with the follower number ``{i}``.
_ROBOT_TEMPLATES = ("odometry", "sightings", "pose_truth")


def _check_topic(key: str, value, where: str) -> str:
    """A topic (template) of ``key``, or :class:`LogError` naming it: text, at most
    :data:`MAX_TOPIC_LENGTH` characters, no whitespace or control characters, no ``{...}``
    field but ``{i}`` (``{r}`` for a robot's streams, :data:`_ROBOT_TEMPLATES`): a template is
    formatted with that number only."""
    field_ = "{r}" if key in _ROBOT_TEMPLATES else "{i}"
    if not isinstance(value, str):
        raise LogError(f"{where}: {key} must be a topic name (text), got {type(value).__name__}")
    if not value or len(value) > MAX_TOPIC_LENGTH:
        raise LogError(f"{where}: {key} must be a topic name of 1 to {MAX_TOPIC_LENGTH} characters, "
                       f"got {len(value)}")
    if any(c.isspace() or ord(c) < 32 or ord(c) == 127 for c in value):
        raise LogError(f"{where}: {key} {value[:80]!r}: a topic name has no spaces or control characters")
    bad = [m for m in _FIELD.findall(value) if m != field_]
    if bad:
        raise LogError(f"{where}: {key} {value[:80]!r}: {bad[0][:20]!r} is not allowed; the only "
                       f"field of this topic is {field_} (the "
                       f"{'robot' if field_ == '{r}' else 'follower'} number)")
    return value


def _check_followers(value, where: str):
    """``followers`` of a topic map: ``None`` or an integer ``1 ..`` :data:`MAX_TOPIC_FOLLOWERS`."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise LogError(f"{where}: followers must be an integer, got {type(value).__name__} {value!r}"[:160])
    if not 1 <= value <= MAX_TOPIC_FOLLOWERS:
        raise LogError(f"{where}: followers must be 1 to {MAX_TOPIC_FOLLOWERS}, got "
                       + (str(value) if abs(value) < 10**20 else f"an integer of {len(str(abs(value)))} digits"))
    return value


def is_ros2_bag(path) -> bool:
    """Whether ``path`` is an MCAP file with the ``ros2`` profile or CDR channels (or a rosbag2
    directory holding one)."""
    try:
        path = _bag_file(Path(path))
    except LogError:
        return False
    if path is None or not path.is_file():
        return False
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                return False
            f.seek(0)
            reader = make_reader(f)
            if reader.get_header().profile == "ros2":
                return True
            summary = reader.get_summary()
            return summary is not None and any(c.message_encoding == "cdr" for c in summary.channels.values())
    except Exception:  # noqa: BLE001 - not readable as MCAP: not a bag; the JSON reader says why
        return False


def _plain_name(name, where: str) -> str:
    """A file name of a bag's metadata: text naming a file inside the bag's directory."""
    if not isinstance(name, str) or not name or "\x00" in name:
        raise LogError(f"{where}: a storage file must be named by text, got {name!r}"[:200])
    p = Path(name)
    if p.is_absolute() or len(p.parts) != 1 or name in (".", "..") or len(name.encode()) > 255:
        raise LogError(f"{where}: storage file {name[:80]!r} is not a file of the bag's directory")
    return name


def bag_info(bag_dir) -> dict:
    """What a rosbag2 directory's ``metadata.yaml`` says, checked: ``files`` (the storage files,
    plain names inside the directory), ``message_count`` and ``topic_counts`` (``None`` when not
    given). The file is read by omniform's safe layer (regular UTF-8 file, no tags, aliases or
    duplicate keys, bounded nesting).

    Raises
    ------
    LogError
        For unreadable or malformed metadata, a storage other than MCAP, a compressed bag, or a
        storage file named outside the directory, naming the field.
    """
    from ..files import FileError, load_yaml

    meta = Path(bag_dir) / "metadata.yaml"
    where = f"{meta}"
    try:
        doc = load_yaml(meta, "rosbag2 metadata")
    except FileError as exc:
        raise LogError(str(exc)) from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise LogError(f"{where}: not rosbag2 metadata (no rosbag2_bagfile_information mapping)")
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise LogError(f"{where}: storage {str(storage)[:40]!r}: only MCAP bags are read; convert it "
                       "with ros2 bag convert (storage_id: mcap)")
    compression = info.get("compression_format") or ""
    if compression:
        raise LogError(f"{where}: a compressed bag ({str(compression)[:20]}); convert it to an "
                       "uncompressed one with ros2 bag convert")
    paths = info.get("relative_file_paths")
    if paths is None:
        paths = [f.get("path") for f in info.get("files", []) if isinstance(f, dict)] \
            if isinstance(info.get("files"), list) else []
    if not isinstance(paths, list):
        raise LogError(f"{where}: relative_file_paths must be a list of file names")
    files = [_plain_name(n, f"{where}: relative_file_paths") for n in paths]

    def count(value, what):
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise LogError(f"{where}: {what} must be a count (an integer >= 0), got {value!r}"[:200])
        return value

    total = count(info.get("message_count"), "message_count")
    topics = {}
    listed = info.get("topics_with_message_count", [])
    if not isinstance(listed, list):
        raise LogError(f"{where}: topics_with_message_count must be a list")
    for i, t in enumerate(listed):
        tm = t.get("topic_metadata") if isinstance(t, dict) else None
        name = tm.get("name") if isinstance(tm, dict) else None
        if not isinstance(name, str):
            raise LogError(f"{where}: topics_with_message_count[{i}] has no topic name")
        topics[name] = count(t.get("message_count"), f"topics_with_message_count[{i}].message_count")
    return {"files": files, "message_count": total, "topic_counts": topics}


def _bag_file(path: Path) -> Path | None:
    """A rosbag2 directory's single ``.mcap`` file (the one its ``metadata.yaml`` names, else the
    only one there), or ``path`` itself.

    Raises
    ------
    LogError
        For metadata that cannot be read or lies (:func:`bag_info`), a split bag (several
        storage files), a listed file that is missing, or storage files the metadata does not
        list.
    """
    if not path.is_dir():
        return path
    mcaps = sorted(p.name for p in path.glob("*.mcap"))
    others = sorted(p.name for p in path.iterdir() if p.suffix in (".db3", ".sqlite3"))
    meta = path / "metadata.yaml"
    if meta.exists() or meta.is_symlink():
        names = bag_info(path)["files"]
        if len(names) != 1:
            raise LogError(f"{path}: its metadata.yaml lists {len(names)} storage files "
                           f"({', '.join(names[:4]) or 'none'}); only one-file bags are read")
        if not (path / names[0]).is_file():
            raise LogError(f"{path}: the storage file {names[0]} that metadata.yaml lists is not there")
        extra = [n for n in mcaps + others if n != names[0]]
        if extra:
            raise LogError(f"{path}: holds storage files its metadata.yaml does not list "
                           f"({', '.join(extra[:4])}); which one is the bag is not clear")
        return path / names[0]
    if others and not mcaps:
        raise LogError(f"{path}: a sqlite3 bag ({others[0]}); only MCAP bags are read: convert it "
                       "with ros2 bag convert (storage_id: mcap)")
    if len(mcaps) != 1:
        raise LogError(f"{path}: a rosbag2 directory must hold exactly one .mcap file, it holds "
                       f"{len(mcaps)}" + (f" ({', '.join(mcaps[:4])})" if mcaps else ""))
    return path / mcaps[0]


def _open_bag(f):
    """A ROS 2 decoding MCAP reader over the open file ``f``, its summary and the topics
    present (topic -> schema name). Raises ``EOFError`` when the file has no summary
    section (not closed properly)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
    summary = reader.get_summary()
    if summary is None:
        raise EOFError("the file has no summary section: it was not closed properly")
    present = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()
               if c.schema_id in summary.schemas}
    return reader, summary, present


def read_ros2(path, topics: TopicMap | None = None) -> Recording:
    """Read a ROS 2 MCAP bag into a :class:`~omniform.io.Recording`.

    Samples are the header stamps of the view-angle messages (the union over followers; a
    follower without a message at a sample has NaN angles there), counted from the first one.
    The commands in force at each sample are the latest at or before it (by log time). The
    scenario is read from the metadata record ``omniform.scenario`` when the bag has one.

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file, or a rosbag2 directory holding exactly one.
    topics : TopicMap, optional

    Raises
    ------
    LogError
        Naming the topic, message or record at fault.
    """
    from .mcap_log import _locate_damage

    topics = topics or TopicMap()
    given = Path(path)
    path = _bag_file(given)
    if not path.is_file():
        raise LogError(f"{path}: no such bag file")
    declared = bag_info(given) if given.is_dir() and (given / "metadata.yaml").exists() else None
    msgs: dict[str, list] = {}
    try:
        with open(path, "rb") as f:
            reader, summary, present = _open_bag(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            warnings = _count_warnings(declared, summary, path) if declared else []
            q = topics.followers or _count_followers(topics.view_angles, present)
            if q > len(present):
                raise LogError(f"{path}: --topics names {q} followers but the bag has "
                               f"{len(present)} topics in all")
            if q == 0:
                raise LogError(f"{path}: no view-angle topic {topics.view_angles.format(i=1)} "
                               f"(topics: {', '.join(sorted(present)) or 'none'}); map yours with --topics")
            wanted = _wanted(topics, q, present, path)
            for _, channel, message, ros in reader.iter_decoded_messages(topics=sorted(wanted), log_time_order=True):
                msgs.setdefault(channel.topic, []).append((message.log_time, ros))
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises McapError, struct.error, EOFError, ...
        raise _locate_damage(path, exc) from None

    va_topics = [topics.view_angles.format(i=i + 1) for i in range(q)]
    stamps = {}
    for i, tp in enumerate(va_topics):
        for log_time, m in msgs.get(tp, []):
            st = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
            stamps.setdefault(st, {})[i] = m
    if not stamps:
        raise LogError(f"{path}: the view-angle topics hold no messages")
    times = np.array(sorted(stamps), dtype=np.int64)
    K = times.size
    view = np.full((K, q, 3), np.nan)
    y = np.full((K, q, 2), np.nan)
    for k, st in enumerate(times):
        for i, m in stamps[st].items():
            view[k, i] = (m.xi, m.psi, m.eta)
            beta = m.beta if math.isfinite(m.beta) else float(beta_from_view_angles(m.xi, m.eta))
            y[k, i] = (m.psi, beta)

    def held(topic):
        items = msgs.get(topic)
        if not items:
            raise LogError(f"{path}: no messages on {topic}; the replay needs the applied velocities")
        lt = np.array([it[0] for it in items], dtype=np.int64)
        idx = np.searchsorted(lt, times, side="right") - 1
        if idx[0] < 0:
            raise LogError(f"{path}: no message on {topic} at or before the first sample "
                           f"(t = {times[0] / 1e9:.9f} s)")
        vel = np.array([_twist_of(m) for _, m in items], dtype=float)
        return vel[idx]

    u_l = held(topics.leader_cmd_vel)
    u_f = np.stack([held(topics.follower_cmd_vel.format(i=i + 1)) for i in range(q)], axis=1)
    opt = {}
    if np.isfinite(view[..., [0, 2]]).any():
        opt["view_angles"] = view
    for key, name in (("estimate", "s_est"), ("truth", "s_true")):
        st = _polar_aligned(msgs, getattr(topics, key), q, times)
        if st is not None:
            opt[name] = st[0]
            if name == "s_est":
                opt["P"] = st[1]
                if np.isfinite(st[2]).all():
                    opt["det_j_est"] = st[2]
            elif np.isfinite(st[2]).all():
                opt["det_j"] = st[2]
    scenario = None
    text = metadata.get("omniform.scenario", {}).get("yaml", "")
    if text:
        from ..files import FileError, parse_yaml

        try:  # the safe layer: no tags, aliases or duplicate keys, bounded nesting
            scenario = parse_yaml(text, f"{path}: metadata omniform.scenario")
        except FileError as exc:
            raise LogError(str(exc)) from None
    meta = dict(metadata.get("omniform.run", {}))
    meta.update(source=str(given), start_stamp_ns=int(times[0]))
    if warnings:
        meta["warnings"] = warnings
    try:
        return Recording(t=(times - times[0]) / 1e9, y=y, u_leader=u_l, u_follower=u_f,
                         scenario=scenario, meta=meta, **opt)
    except LogError as exc:
        raise LogError(f"{path}: {exc}") from None


def _count_warnings(declared: dict, summary, path) -> list[str]:
    """Where a bag's ``metadata.yaml`` counts disagree with its storage file's own summary (the
    file is what is read; the metadata is only reported)."""
    out = []
    st = summary.statistics
    if st is None:
        return out
    if declared["message_count"] is not None and declared["message_count"] != st.message_count:
        out.append(f"metadata.yaml says {declared['message_count']} messages, {path.name} holds "
                   f"{st.message_count}: the file is read (ros2 bag reindex rewrites the metadata)")
    counts = {ch.topic: int(st.channel_message_counts.get(cid, 0)) for cid, ch in summary.channels.items()}
    wrong = [t for t, n in declared["topic_counts"].items()
             if n is not None and counts.get(t, 0) != n]
    if wrong:
        out.append(f"metadata.yaml gives other message counts than {path.name} for "
                   f"{len(wrong)} topic(s) ({', '.join(w[:60] for w in wrong[:3])})")
    return out


def _count_followers(template: str, present: dict) -> int:
    q = 0
    while template.format(i=q + 1) in present:
        q += 1
    return q


def _wanted(topics: TopicMap, q: int, present: dict, path) -> set:
    need = {topics.leader_cmd_vel: ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")}
    for i in range(q):
        need[topics.view_angles.format(i=i + 1)] = ("omniform_msgs/msg/ViewAngles",)
        need[topics.follower_cmd_vel.format(i=i + 1)] = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
    for tp, types in need.items():
        if tp not in present:
            raise LogError(f"{path}: no topic {tp} (topics: {', '.join(sorted(present))}); map yours with --topics")
        if present[tp] not in types:
            raise LogError(f"{path}: topic {tp} has type {present[tp]}, expected {' or '.join(types)}")
    out = set(need)
    for key in ("estimate", "truth"):
        tps = [getattr(topics, key).format(i=i + 1) for i in range(q)]
        if all(present.get(tp) == "omniform_msgs/msg/PolarState" for tp in tps):
            out.update(tps)
    return out


def _twist_of(m):
    tw = m.twist if hasattr(m, "twist") else m
    return (tw.linear.x, tw.angular.z)


def _polar_aligned(msgs, template, q, times):
    """``(s, P, det_jbar)`` of PolarState topics whose stamps equal the samples, else None."""
    s = np.empty((times.size, q, 3))
    P = np.empty((times.size, q, 9))
    dj = np.empty((times.size, q))
    for i in range(q):
        items = msgs.get(template.format(i=i + 1))
        if not items or len(items) != times.size:
            return None
        st = np.array([int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec) for _, m in items])
        order = np.argsort(st, kind="stable")
        if not np.array_equal(st[order], times):
            return None
        for k, j in enumerate(order):
            m = items[j][1]
            s[k, i] = (m.rho, m.psi, m.beta)
            P[k, i] = m.covariance
            dj[k, i] = m.det_jbar
    return s, P.reshape(times.size, q, 3, 3), dj
