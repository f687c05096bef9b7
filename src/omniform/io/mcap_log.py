"""MCAP logs of a run: writer and reader (Foxglove-compatible JSON schemas).

One log holds one trial: the measured angles and the applied velocities (everything the replay
needs), the scenario as a metadata record (``omniform.scenario``, key ``yaml``) and as the
attachment ``scenario.yaml``, and — for simulated runs — the true poses, the online estimate with
its covariance, ``det J_bar`` and a 3-D scene of uncertainty ellipses. Topics and schemas are in
:mod:`omniform.io.schemas`; the layout is described in ``docs/logs.md``.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np
import yaml

from .. import __version__ as _omniform_version
from ..sensing import beta_from_view_angles
from ..geometry import ellipse_axes, marker_in_leader_frame, yaw_quaternion
from .recording import LogError, Recording
from .schemas import FORMAT_VERSION, TOPICS, schema_bytes

__all__ = ["write_mcap", "read_mcap", "ELLIPSE_SCALE"]

#: Ellipses in ``/scene`` bound the 95 % region of the position estimate: sqrt(chi2_2(0.95)).
ELLIPSE_SCALE = math.sqrt(-2.0 * math.log(0.05))

#: The followers' colours in ``/scene`` (RGB of the figures' palette, ``omniform.plots.colours``,
#: to two decimals; a test checks that they agree).
_FOLLOWER_COLOURS = (
    (0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74),
    (1.00, 0.50, 0.05), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76),
)


def _strict_json(value) -> str:
    """A metadata value as strictly valid JSON (a non-finite number as ``null``)."""
    from ..files import dumps_json

    return dumps_json(value)


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _f(x: float):
    """A JSON number, or null for NaN."""
    return None if x != x else x


def _pose(x, y, q):
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}


def as_lists(rec: Recording) -> SimpleNamespace:
    """A recording's arrays as nested lists (fast to index sample by sample when writing a log):
    sample times ``ns`` in integer ns, ``P`` as 9 numbers per follower, and ``poses`` =
    ``(leader xyt, leader quaternions, followers xyt, followers quaternions)`` or None."""
    L = lambda a: None if a is None else np.asarray(a, dtype=float).tolist()  # noqa: E731
    poses = None
    if rec.leader_pose is not None and rec.follower_pose is not None:
        poses = (L(rec.leader_pose), yaw_quaternion(rec.leader_pose[:, 2]).tolist(),
                 L(rec.follower_pose), yaw_quaternion(rec.follower_pose[..., 2]).tolist())
    return SimpleNamespace(
        ns=[_ns(t) for t in rec.t], y=L(rec.y), u_leader=L(rec.u_leader), u_follower=L(rec.u_follower),
        view_angles=L(rec.view_angles), true_view_angles=L(rec.true_view_angles),
        s_true=L(rec.s_true), s_est=L(rec.s_est),
        P=None if rec.P is None else np.asarray(rec.P, float).reshape(rec.K, rec.q, 9).tolist(),
        det_j=L(rec.det_j), det_j_est=L(rec.det_j_est), poses=poses)


def write_mcap(rec: Recording, path, progress: Callable[[int, int], None] | None = None,
               scene: bool = True, images=None) -> Path:
    """Write a recording as an MCAP file.

    Parameters
    ----------
    rec : Recording
    path : path-like
        Output file (``.mcap``); written to a temporary name and renamed when complete.
    progress : callable, optional
        Called as ``progress(k, K)`` every few hundred samples.
    scene : bool
        Also write ``/scene`` (``foxglove.SceneUpdate`` ellipses) when the recording has
        estimates.
    images : list of CameraImage, optional
        Camera frames (:func:`omniform.io.images.camera_images`), written as
        ``foxglove.CompressedImage`` on ``/leader/camera/image`` and ``/follower_i/camera/image``.

    Returns
    -------
    Path
    """
    from mcap.writer import Writer

    path = Path(path)
    K, q = rec.K, rec.q
    c = as_lists(rec)
    ns, y, ul, uf, va, tva = c.ns, c.y, c.u_leader, c.u_follower, c.view_angles, c.true_view_angles
    s_true, s_est, P, dj, dje, poses = c.s_true, c.s_est, c.P, c.det_j, c.det_j_est, c.poses
    ellipses = None
    if rec.s_est is not None and rec.P is not None:
        p_l, cov = marker_in_leader_frame(rec.s_est, rec.P)
        major, minor, ang = ellipse_axes(cov, ELLIPSE_SCALE)
        eq = yaw_quaternion(ang).tolist()
        hq = yaw_quaternion(-np.asarray(rec.s_est)[..., 2]).tolist()  # follower heading in leader frame
        ellipses = (p_l.tolist(), major.tolist(), minor.tolist(), eq, hq)

    from ..files import atomic

    with atomic(path) as tmp, open(tmp, "wb") as stream:
        w = Writer(stream)
        w.start(profile="", library=f"omniform {_omniform_version}")
        schema_ids: dict[str, int] = {}

        def channel(topic):
            name = TOPICS[topic if topic in TOPICS else _generic(topic)][0]
            if name not in schema_ids:
                schema_ids[name] = w.register_schema(name=name, encoding="jsonschema", data=schema_bytes(name))
            return w.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[name])

        scenario_yaml = "" if rec.scenario is None else yaml.safe_dump(rec.scenario, sort_keys=False)
        w.add_metadata("omniform.scenario", {"yaml": scenario_yaml})
        w.add_metadata(
            "omniform.run",
            {"format_version": str(FORMAT_VERSION), "followers": str(q), "samples": str(K),
             **{str(k): _strict_json(v) if not isinstance(v, str) else v for k, v in rec.meta.items()}},
        )
        if scenario_yaml:
            w.add_attachment(create_time=0, log_time=ns[0], name="scenario.yaml",
                             media_type="application/yaml", data=scenario_yaml.encode())

        ch = {"/measurement": channel("/measurement"), "/control": channel("/control")}
        optional = {
            "/view_angles": va is not None, "/truth/view_angles": tva is not None,
            "/truth/state": s_true is not None, "/estimate": s_est is not None and P is not None,
            "/observability": dj is not None or dje is not None,
            "/tf": poses is not None, "/leader/pose": poses is not None,
            "/scene": scene and ellipses is not None,
        }
        for topic, on in optional.items():
            if on:
                ch[topic] = channel(topic)
        fpose = [channel(f"/follower_{i + 1}/pose") for i in range(q)] if poses is not None else None
        fest = [channel(f"/follower_{i + 1}/estimate") for i in range(q)] if ellipses is not None else None

        by_k: dict[int, list] = {}
        for im in images or ():
            by_k.setdefault(im.k, []).append(im)
        robots = dict.fromkeys(im.robot for ims in by_k.values() for im in ims)
        cams = {r: channel(f"/{r}/camera/image") for r in robots}

        def put(topic_or_id, k, msg):
            cid = ch[topic_or_id] if isinstance(topic_or_id, str) else topic_or_id
            w.add_message(channel_id=cid, log_time=ns[k], publish_time=ns[k], sequence=k,
                          data=json.dumps(msg, separators=(",", ":")).encode())

        every = max(1, K // 50)
        for k in range(K):
            st = _stamp(ns[k])
            R = range(q)
            put("/measurement", k, {"timestamp": st, "followers": [
                {"psi": _f(y[k][i][0]), "beta": _f(y[k][i][1])} for i in R]})
            put("/control", k, {"timestamp": st, "leader": {"v": ul[k][0], "omega": ul[k][1]},
                                "followers": [{"v": uf[k][i][0], "omega": uf[k][i][1]} for i in R]})
            for topic, src in (("/view_angles", va), ("/truth/view_angles", tva)):
                if src is not None:
                    put(topic, k, {"timestamp": st, "followers": [
                        {"xi": _f(src[k][i][0]), "psi": _f(src[k][i][1]), "eta": _f(src[k][i][2])} for i in R]})
            if s_true is not None:
                put("/truth/state", k, {"timestamp": st, "followers": [
                    {"rho": s_true[k][i][0], "psi": s_true[k][i][1], "beta": s_true[k][i][2]} for i in R]})
            if "/estimate" in ch:
                put("/estimate", k, {"timestamp": st, "followers": [
                    {"rho": s_est[k][i][0], "psi": s_est[k][i][1], "beta": s_est[k][i][2],
                     "covariance": P[k][i], "sigma_rho": math.sqrt(max(P[k][i][0], 0.0))} for i in R]})
            if "/observability" in ch:
                obs = []
                for i in R:
                    o = {}
                    if dj is not None:
                        o["det_jbar"] = _f(dj[k][i])
                    if dje is not None:
                        o["det_jbar_est"] = _f(dje[k][i])
                    obs.append(o)
                put("/observability", k, {"timestamp": st, "followers": obs})
            if poses is not None:
                lp, lq, fp, fq = poses
                tfs = [{"timestamp": st, "parent_frame_id": "world", "child_frame_id": "leader",
                        "translation": {"x": lp[k][0], "y": lp[k][1], "z": 0.0},
                        "rotation": dict(zip("xyzw", lq[k]))}]
                tfs += [{"timestamp": st, "parent_frame_id": "world", "child_frame_id": f"follower_{i + 1}",
                         "translation": {"x": fp[k][i][0], "y": fp[k][i][1], "z": 0.0},
                         "rotation": dict(zip("xyzw", fq[k][i]))} for i in R]
                put("/tf", k, {"transforms": tfs})
                put("/leader/pose", k, {"timestamp": st, "frame_id": "world", "pose": _pose(lp[k][0], lp[k][1], lq[k])})
                for i in R:
                    put(fpose[i], k, {"timestamp": st, "frame_id": "world",
                                      "pose": _pose(fp[k][i][0], fp[k][i][1], fq[k][i])})
            if ellipses is not None:
                pl, major, minor, eq, hq = ellipses
                for i in R:
                    put(fest[i], k, {"timestamp": st, "frame_id": "leader",
                                     "pose": _pose(pl[k][i][0], pl[k][i][1], hq[k][i])})
                if "/scene" in ch:
                    put("/scene", k, {"deletions": [], "entities": [
                        _scene_entity(st, i, pl[k][i], major[k][i], minor[k][i], eq[k][i], hq[k][i]) for i in R]})
            for im in by_k.get(k, ()):
                put(cams[im.robot], k, {"timestamp": st, "frame_id": im.robot, "format": im.format,
                                        "data": base64.b64encode(im.data).decode()})
            if progress is not None and (k % every == 0 or k == K - 1):
                progress(k + 1, K)
        w.finish()
    return path


def _generic(topic: str) -> str:
    parts = topic.split("/")
    if len(parts) >= 3 and parts[1].startswith("follower_"):
        return "/follower_{i}/" + "/".join(parts[2:])
    raise KeyError(topic)


def _scene_entity(st, i, p, major, minor, q_ell, q_head):
    r, g, b = _FOLLOWER_COLOURS[i % len(_FOLLOWER_COLOURS)]
    return {
        "timestamp": st, "frame_id": "leader", "id": f"follower_{i + 1}_estimate",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
        "metadata": [{"key": "region", "value": "95 % of the estimated marker position"}],
        "arrows": [{"pose": _pose(p[0], p[1], q_head), "shaft_length": 0.08, "shaft_diameter": 0.01,
                    "head_length": 0.03, "head_diameter": 0.025, "color": {"r": r, "g": g, "b": b, "a": 1.0}}],
        "cubes": [], "cylinders": [], "lines": [], "triangles": [], "texts": [], "models": [],
        "spheres": [{"pose": _pose(p[0], p[1], q_ell),
                     "size": {"x": 2 * major, "y": 2 * minor, "z": 0.005},
                     "color": {"r": r, "g": g, "b": b, "a": 0.35}}],
    }


# ---------------------------------------------------------------------------------- reading
def _locate_damage(path: Path, exc: Exception) -> LogError:
    """Walk the file record by record to say where it breaks."""
    from mcap.stream_reader import StreamReader

    n, offset = 0, 8
    try:
        with open(path, "rb") as f:
            reader = StreamReader(f, emit_chunks=True)
            for record in reader.records:
                n += 1
                offset = f.tell()
                if type(record).__name__ == "Chunk":
                    from mcap.stream_reader import breakup_chunk

                    breakup_chunk(record, validate_crc=True)
    except Exception as inner:  # noqa: BLE001 - any failure is the damage we are locating
        what = str(inner) or type(inner).__name__
        return LogError(
            f"{path}: MCAP file is truncated or corrupt at record {n + 1} (after byte {offset}): {what}"
        )
    what = str(exc) or type(exc).__name__
    return LogError(f"{path}: cannot read MCAP file ({type(exc).__name__}: {what})")


def _read_all(path: Path):
    """Metadata, attachments and messages by topic, through :func:`mcap.reader.make_reader`."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{path}: not an MCAP file (bad magic bytes at record 0)")
        f.seek(0)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise EOFError("the file has no summary section: it was not closed properly")
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            messages = defaultdict(list)
            for n, (_, ch, msg) in enumerate(reader.iter_messages(log_time_order=True)):
                messages[ch.topic].append((n, msg.log_time, ch.message_encoding, msg.data))
            stats = summary.statistics
            if stats is not None:
                got = sum(len(v) for v in messages.values())
                if got != stats.message_count:
                    raise EOFError(f"the summary counts {stats.message_count} messages, "
                                   f"the data section holds {got}")
        except Exception as exc:  # noqa: BLE001 - mcap raises McapError, struct.error, EOFError, ...
            raise _locate_damage(path, exc) from None
    return metadata, messages


def _decode(topic, item, path):
    n, log_time, encoding, data = item
    if encoding != "json":
        raise LogError(f"{path}: message {n} on {topic} has encoding {encoding!r}; omniform reads json")
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: message {n} on {topic} (t = {log_time / 1e9:.6f} s) is not valid JSON: {exc}") from None
    except RecursionError:
        raise LogError(f"{path}: message {n} on {topic} (t = {log_time / 1e9:.6f} s) is nested too deeply") from None


def _followers_array(topic, items, fields, path, q=None):
    """Stack ``followers[i][field]`` of every message into an array (M, q, len(fields))."""
    out = []
    for item in items:
        msg = _decode(topic, item, path)
        try:
            fl = msg["followers"]
            row = [[np.nan if f_.get(name) is None else float(f_[name]) for name in fields] for f_ in fl]
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise LogError(f"{path}: message {item[0]} on {topic} (t = {item[1] / 1e9:.6f} s): "
                           f"expected followers[] with fields {', '.join(fields)} ({type(exc).__name__}: {exc})") from None
        if q is None:
            q = len(row)
        if len(row) != q or q == 0:
            raise LogError(f"{path}: message {item[0]} on {topic} (t = {item[1] / 1e9:.6f} s) has "
                           f"{len(row)} followers, expected {q}")
        out.append(row)
    return np.array(out, dtype=float).reshape(len(items), q, len(fields))


def _aligned(topic, items, times, path):
    """Indices ``j`` such that message ``j`` has log time ``times[k]``, or None if not aligned."""
    lt = np.array([it[1] for it in items], dtype=np.int64)
    if lt.shape != times.shape or not np.array_equal(lt, times):
        return None
    return lt


def read_mcap(path) -> Recording:
    """Read an MCAP log written by :func:`write_mcap` or laid out as in ``docs/logs.md``.

    Replay inputs: ``/measurement`` (or, if absent, ``/view_angles``, from which
    ``beta = -xi + eta + pi``) defines the samples; ``/control`` gives the inputs, the latest one
    at or before each sample being applied. The scenario comes from the metadata record
    ``omniform.scenario`` (key ``yaml``). Other topics are read when they are aligned with the
    samples.

    Raises
    ------
    LogError
        For a missing, truncated or malformed file, naming the record or message at fault.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file")
    metadata, messages = _read_all(path)
    run_meta = metadata.get("omniform.run", {})
    version = run_meta.get("format_version")
    if version is not None and (not version.isdigit() or int(version) > FORMAT_VERSION):
        raise LogError(f"{path}: log format version {version} is newer than this omniform reads ({FORMAT_VERSION})")
    scenario = None
    text = metadata.get("omniform.scenario", {}).get("yaml", "")
    if text:
        from ..files import FileError, parse_yaml

        try:  # the safe layer: no tags, aliases or duplicate keys, bounded nesting
            scenario = parse_yaml(text, f"{path}: metadata omniform.scenario")
        except FileError as exc:
            raise LogError(str(exc)) from None

    if messages.get("/measurement"):
        items = messages["/measurement"]
        y = _followers_array("/measurement", items, ("psi", "beta"), path)
        view = None
    elif messages.get("/view_angles"):
        items = messages["/view_angles"]
        view = _followers_array("/view_angles", items, ("xi", "psi", "eta"), path)
        y = np.stack([view[..., 1], beta_from_view_angles(view[..., 0], view[..., 2])], axis=-1)
    else:
        raise LogError(f"{path}: no /measurement or /view_angles messages; topics present: "
                       f"{', '.join(sorted(messages)) or 'none'}")
    times = np.array([it[1] for it in items], dtype=np.int64)
    if np.any(np.diff(times) <= 0):
        k = int(np.argmax(np.diff(times) <= 0)) + 1
        raise LogError(f"{path}: two measurements share or reverse a timestamp (sample {k}, t = {times[k] / 1e9} s)")
    K, q = y.shape[:2]

    ctrl = messages.get("/control")
    if not ctrl:
        raise LogError(f"{path}: no /control messages; the replay needs the applied velocities")
    ct = np.array([it[1] for it in ctrl], dtype=np.int64)
    idx = np.searchsorted(ct, times, side="right") - 1
    if idx[0] < 0:
        raise LogError(f"{path}: no /control message at or before the first measurement (t = {times[0] / 1e9} s)")
    u_l, u_f = np.empty((len(ctrl), 2)), np.empty((len(ctrl), q, 2))
    for j, item in enumerate(ctrl):
        msg = _decode("/control", item, path)
        try:
            u_l[j] = (float(msg["leader"]["v"]), float(msg["leader"]["omega"]))
            fl = msg["followers"]
            if len(fl) != q:
                raise ValueError(f"{len(fl)} followers, expected {q}")
            u_f[j] = [(float(f_["v"]), float(f_["omega"])) for f_ in fl]
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(f"{path}: message {item[0]} on /control (t = {item[1] / 1e9:.6f} s): expected "
                           f"leader.v, leader.omega and followers[].v, .omega ({type(exc).__name__}: {exc})") from None

    opt = {}
    for topic, fields, name in (
        ("/truth/state", ("rho", "psi", "beta"), "s_true"),
        ("/truth/view_angles", ("xi", "psi", "eta"), "true_view_angles"),
        ("/view_angles", ("xi", "psi", "eta"), "view_angles"),
    ):
        its = messages.get(topic)
        if its and _aligned(topic, its, times, path) is not None:
            opt[name] = _followers_array(topic, its, fields, path, q)
    if view is not None:
        opt["view_angles"] = view
    its = messages.get("/estimate")
    if its and _aligned("/estimate", its, times, path) is not None:
        est = _followers_array("/estimate", its, ("rho", "psi", "beta"), path, q)
        cov = np.empty((K, q, 9))
        for j, item in enumerate(its):
            msg = _decode("/estimate", item, path)
            try:
                cov[j] = [f_["covariance"] for f_ in msg["followers"]]
            except (KeyError, TypeError, ValueError) as exc:
                raise LogError(f"{path}: message {item[0]} on /estimate: followers[].covariance must be 9 "
                               f"numbers ({type(exc).__name__}: {exc})") from None
        opt["s_est"], opt["P"] = est, cov.reshape(K, q, 3, 3)
    its = messages.get("/observability")
    if its and _aligned("/observability", its, times, path) is not None:
        for field, name in (("det_jbar", "det_j"), ("det_jbar_est", "det_j_est")):
            a = _followers_array("/observability", its, (field,), path, q)[..., 0]
            if not np.all(np.isnan(a)):
                opt[name] = a
    its = messages.get("/tf")
    if its and _aligned("/tf", its, times, path) is not None:
        opt.update(_poses_from_tf(its, q, path))

    meta = {k: v for k, v in run_meta.items()}
    meta["source"] = str(path)
    try:
        return Recording(t=times / 1e9, y=y, u_leader=u_l[idx], u_follower=u_f[idx],
                         scenario=scenario, meta=meta, **opt)
    except LogError as exc:
        raise LogError(f"{path}: {exc}") from None


def _poses_from_tf(items, q, path):
    leader = np.full((len(items), 3), np.nan)
    followers = np.full((len(items), q, 3), np.nan)
    names = {"leader": -1, **{f"follower_{i + 1}": i for i in range(q)}}
    for j, item in enumerate(items):
        msg = _decode("/tf", item, path)
        try:
            for tf in msg["transforms"]:
                i = names.get(tf["child_frame_id"])
                if i is None or tf["parent_frame_id"] != "world":
                    continue
                r = tf["rotation"]
                th = 2.0 * math.atan2(r["z"], r["w"])
                row = (tf["translation"]["x"], tf["translation"]["y"], math.atan2(math.sin(th), math.cos(th)))
                if i < 0:
                    leader[j] = row
                else:
                    followers[j, i] = row
        except (KeyError, TypeError) as exc:
            raise LogError(f"{path}: message {item[0]} on /tf is not a foxglove.FrameTransforms ({exc})") from None
    if np.isnan(leader).any() or np.isnan(followers).any():
        return {}
    return {"leader_pose": leader, "follower_pose": followers}
