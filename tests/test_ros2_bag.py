"""ROS 2 bags: rosbag2 directories (metadata.yaml and one MCAP file) written with ros2msg schemas
and CDR, decoded by the ROS 2 MCAP decoder into the standard types, read again by an independent
ROS 2 reader (rosbags: its own metadata parser, MCAP reader and CDR deserializer), checked record
by record like ``mcap doctor``, and replayed exactly."""

import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from omniform.io import LogError, TopicMap, read_log, read_ros2, recording_from_result, replay, write_run_logs
from omniform.geometry import marker_in_leader_frame
from omniform.io.ros2 import MSG_DEFS, WORLD_FRAME, msgdef, pose_covariance
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

STANDARD = {"tf2_msgs/msg/TFMessage", "geometry_msgs/msg/PoseWithCovarianceStamped",
            "geometry_msgs/msg/Twist", "omniform_msgs/msg/ViewAngles", "omniform_msgs/msg/PolarState"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    sc = load_scenario("paper-sim", ["duration=3"])
    res = simulate(sc, trials=3, seed=5)
    out = tmp_path_factory.mktemp("ros2")
    paths = write_run_logs(res, out, [0, 2], "ros2")
    return sc, res, paths


def _file(bag):
    """The MCAP file of a bag directory."""
    return bag / f"{bag.name}_0.mcap"


def _decoded(path):
    with open(_file(path), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        by_topic = {}
        for schema, channel, message, ros in reader.iter_decoded_messages(log_time_order=True):
            by_topic.setdefault(channel.topic, []).append((schema.name, message, ros))
    return by_topic


def test_log_paths_and_profile(run):
    _, _, paths = run
    assert [p.name for p in paths] == ["log.ros2", "log-trial-2.ros2"]
    assert sorted(f.name for f in paths[0].iterdir()) == ["log.ros2_0.mcap", "metadata.yaml"]
    with open(_file(paths[0]), "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.name for s in summary.schemas.values()} == STANDARD


def test_decodes_into_the_standard_types_and_matches_the_run(run):
    _, res, paths = run
    K, q = res.t.size, res.q
    msgs = _decoded(paths[0])
    tf = msgs["/tf"]
    assert len(tf) == K and {m[0] for m in tf} == {"tf2_msgs/msg/TFMessage"}
    for k in (0, K // 2, K - 1):
        tfs = tf[k][2].transforms
        assert [t.child_frame_id for t in tfs] == ["leader/base_link"] + [f"follower_{i + 1}/base_link" for i in range(q)]
        assert {t.header.frame_id for t in tfs} == {WORLD_FRAME}
        poses = [res.leader_pose[0, k]] + list(res.follower_pose[0, k])
        for t, pose in zip(tfs, poses):
            r = t.transform.rotation
            assert (t.transform.translation.x, t.transform.translation.y) == (pose[0], pose[1])
            assert math.remainder(2 * math.atan2(r.z, r.w) - pose[2], 2 * math.pi) == pytest.approx(0, abs=1e-12)
    lead = np.array([(m[2].linear.x, m[2].angular.z) for m in msgs["/leader/cmd_vel"]])
    np.testing.assert_array_equal(lead, res.u_leader)
    xy, _ = marker_in_leader_frame(res.s_est[0], res.P[0])
    _, cov6 = pose_covariance(res.s_est[0], res.P[0])
    for i in range(q):
        name = f"follower_{i + 1}"
        cmd = np.array([(m[2].linear.x, m[2].angular.z) for m in msgs[f"/{name}/cmd_vel"]])
        np.testing.assert_array_equal(cmd, res.u_follower[0, :, i])
        va = msgs[f"/{name}/view_angles"]
        assert va[0][0] == "omniform_msgs/msg/ViewAngles" and va[0][2].header.frame_id == "leader/base_link"
        np.testing.assert_array_equal([(m[2].psi, m[2].beta) for m in va], res.y[0, :, i])
        est = msgs[f"/{name}/estimate"]
        assert est[0][0] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        np.testing.assert_array_equal([(m[2].pose.pose.position.x, m[2].pose.pose.position.y) for m in est], xy[:, i])
        cov = np.array([m[2].pose.covariance for m in est]).reshape(K, 6, 6)
        np.testing.assert_array_equal(cov, cov6[:, i])
        # the x-x entry is the range-bearing propagation of P; yaw variance is P_beta,beta
        np.testing.assert_allclose(cov[:, 5, 5], res.P[0, :, i, 2, 2], rtol=1e-15)
        yaw = np.array([2 * math.atan2(m[2].pose.pose.orientation.z, m[2].pose.pose.orientation.w) for m in est])
        np.testing.assert_allclose(np.remainder(yaw + res.s_est[0, :, i, 2] + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-12)
        polar = msgs[f"/{name}/polar_estimate"]
        np.testing.assert_array_equal([(m[2].rho, m[2].psi, m[2].beta) for m in polar], res.s_est[0, :, i])
        np.testing.assert_array_equal([m[2].covariance for m in polar], res.P[0, :, i].reshape(K, 9))
        stamps = [m[2].header.stamp.sec * 10**9 + m[2].header.stamp.nanosec for m in polar]
        assert stamps == [m[1].log_time for m in polar] == [round(t * 1e9) for t in res.t]


def test_file_passes_doctor_checks(run):
    """What ``mcap doctor`` checks: magic, chunk CRCs, schema/channel references, the summary's
    statistics and indexes against the data section."""
    _, _, paths = run
    path = _file(paths[0])
    data = path.read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"
    schemas, channels, counts, times = {}, {}, {}, []
    chunks = 0
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            kind = type(record).__name__
            if kind == "Chunk":
                chunks += 1
                for inner in breakup_chunk(record, validate_crc=True):
                    if type(inner).__name__ == "Schema":
                        schemas[inner.id] = inner
                    elif type(inner).__name__ == "Channel":
                        assert inner.schema_id in schemas, f"channel {inner.topic} before its schema"
                        channels[inner.id] = inner
                    elif type(inner).__name__ == "Message":
                        assert inner.channel_id in channels, "message before its channel"
                        counts[inner.channel_id] = counts.get(inner.channel_id, 0) + 1
                        times.append(inner.log_time)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    assert chunks >= 1 and stats.chunk_count == chunks == len(summary.chunk_indexes)
    assert stats.message_count == sum(counts.values())
    assert dict(stats.channel_message_counts) == counts
    assert (stats.message_start_time, stats.message_end_time) == (min(times), max(times))
    assert stats.schema_count == len(schemas) and stats.channel_count == len(channels)
    for idx in summary.chunk_indexes:
        assert set(idx.message_index_offsets) <= set(channels)
    for cid, ch in summary.channels.items():
        assert ch.schema_id in summary.schemas and channels[cid].topic == ch.topic
    names = {m.name for m in make_reader(open(path, "rb")).iter_metadata()}
    assert {"omniform.scenario", "omniform.run"} <= names


@pytest.mark.parametrize("trial, index", [(0, 0), (2, 1)])
def test_replay_of_the_bag_is_exact(run, trial, index):
    sc, res, paths = run
    rec = read_log(paths[index])
    assert rec.scenario == res.scenario and rec.meta["trial"] == str(trial)
    out = replay(rec, sc)
    np.testing.assert_array_equal(out.s_est, res.s_est[res.trial_indices.tolist().index(trial)])
    np.testing.assert_array_equal(out.P, res.P[res.trial_indices.tolist().index(trial)])
    assert out.summary()["online_s_max_abs_diff"] == 0.0


def test_replay_differs_with_another_noise_model(run):
    # the exactness above can fail: another R gives other estimates
    sc, res, paths = run
    other = load_scenario("paper-sim", ["duration=3", "estimator.R_diag=[[1.0e-3, 1.0e-3]]"])
    out = replay(read_ros2(paths[0]), other)
    assert np.abs(out.s_est - res.s_est[0]).max() > 1e-4


def _robot_bag(path, va_topic, lead_topic, cmd_topic, K=20, q=2, stamped=True):
    """A bag laid out as a robot might record it: other topic names, TwistStamped, a stamp
    offset from the epoch, no scenario."""
    from mcap_ros2.writer import Writer

    t0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(3)
    y = rng.uniform(-1, 1, (K, q, 2))
    u_l = rng.uniform(0, 0.3, (K, 2))
    u_f = rng.uniform(0, 0.3, (K, q, 2))
    twist_name = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
    with open(path, "wb") as f:
        w = Writer(f)
        va = w.register_msgdef("omniform_msgs/msg/ViewAngles", MSG_DEFS["omniform_msgs/msg/ViewAngles"])
        tw = w.register_msgdef(twist_name, msgdef(twist_name.replace("/msg/", "/")))

        def twist(ns, v, om):
            body = {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": om}}
            hdr = {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base_link"}
            return {"header": hdr, "twist": body} if stamped else body

        for k in range(K):
            ns = t0 + k * 100_000_000
            w.write_message(lead_topic, tw, twist(ns, *u_l[k]), log_time=ns)
            for i in range(q):
                hdr = {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base_link"}
                # follower 2's beta is left to be composed from xi and eta
                beta = y[k, i, 1] if i == 0 else float("nan")
                xi, eta = (0.4, 0.4 + y[k, i, 1] - np.pi) if i == 1 else (float("nan"), float("nan"))
                w.write_message(va_topic.format(i=i + 1), va, {"header": hdr, "xi": xi, "psi": y[k, i, 0],
                                                               "eta": eta, "beta": beta}, log_time=ns + 5)
                w.write_message(cmd_topic.format(i=i + 1), tw, twist(ns, *u_f[k, i]), log_time=ns)
        w.finish()
    return y, u_l, u_f


def test_topic_mapping_by_option_and_by_yaml(tmp_path):
    bag = tmp_path / "robots.mcap"
    y, u_l, u_f = _robot_bag(bag, "/robot{i}/omni/angles", "/cmd_vel", "/robot{i}/cmd_vel")
    with pytest.raises(LogError, match="no view-angle topic /follower_1/view_angles"):
        read_ros2(bag)
    spec = "view_angles=/robot{i}/omni/angles,leader_cmd_vel=/cmd_vel,follower_cmd_vel=/robot{i}/cmd_vel"
    (tmp_path / "topics.yaml").write_text("view_angles: /robot{i}/omni/angles\nleader_cmd_vel: /cmd_vel\n"
                                          "follower_cmd_vel: /robot{i}/cmd_vel\n")
    for text in (spec, str(tmp_path / "topics.yaml")):
        rec = read_ros2(bag, TopicMap.parse(text))
        assert rec.q == 2 and rec.K == 20 and rec.scenario is None
        np.testing.assert_allclose(rec.t, np.arange(20) * 0.1, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rec.y[:, 0], y[:, 0])
        np.testing.assert_allclose(np.remainder(rec.y[:, 1, 1] - y[:, 1, 1] + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-12)
        np.testing.assert_array_equal(rec.u_leader, u_l)
        np.testing.assert_array_equal(rec.u_follower, u_f)
    one = read_ros2(bag, TopicMap.parse(spec + ",followers=1"))
    assert one.q == 1


def test_topic_mapping_errors(tmp_path):
    with pytest.raises(LogError, match="unknown key 'angles'"):
        TopicMap.parse("angles=/x")
    with pytest.raises(LogError, match="must contain"):
        TopicMap.parse("view_angles=/robot/angles")
    with pytest.raises(LogError, match="no such mapping file"):
        TopicMap.parse(str(tmp_path / "missing.yaml"))
    bag = tmp_path / "b.mcap"
    _robot_bag(bag, "/follower_{i}/view_angles", "/cmd_vel", "/follower_{i}/cmd_vel", stamped=False)
    with pytest.raises(LogError, match="no topic /leader/cmd_vel"):
        read_ros2(bag)
    with pytest.raises(LogError, match="topic /follower_1/view_angles has type omniform_msgs/msg/ViewAngles, expected"):
        read_ros2(bag, TopicMap.parse("leader_cmd_vel=/cmd_vel,follower_cmd_vel=/follower_{i}/view_angles"))


def test_truncated_bag_is_refused_with_the_place(run, tmp_path):
    _, _, paths = run
    data = _file(paths[0]).read_bytes()
    bad = tmp_path / "cut.ros2.mcap"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match="truncated or corrupt|summary"):
        read_ros2(bad)


def test_simulate_log_format_ros2_then_estimate_is_exact(tmp_path):
    """The command-line path: ``simulate --log-format ros2`` then ``estimate BAG``."""
    import json

    from typer.testing import CliRunner

    from omniform.cli import app
    from omniform.simulation import SimulationResult

    runner = CliRunner()
    run = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "-n", "2", "-o", str(run), "--set", "duration=2", "-q", "--no-figures",
                            "--log-format", "ros2"])
    assert r.exit_code == 0, r.output
    assert (run / "log.ros2" / "metadata.yaml").is_file() and not (run / "log.mcap").exists()
    out = tmp_path / "replay"
    r = runner.invoke(app, ["estimate", str(run / "log.ros2"), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["online_s_max_abs_diff"] == 0.0
    res = SimulationResult.load(run)
    with np.load(out / "replay.npz") as z:
        np.testing.assert_array_equal(z["s_est"], res.s_est[0])
        np.testing.assert_array_equal(z["P"], res.P[0])
    # a mapping that names no topic of the bag is refused with the topics it has, exit code 3
    r = runner.invoke(app, ["estimate", str(run / "log.ros2" / "log.ros2_0.mcap"), "--topics", "view_angles=/r{i}/a"])
    assert r.exit_code == 3 and "no view-angle topic /r1/a" in r.stderr and "/follower_1/view_angles" in r.stderr


# ------------------------------------------------------------------ an independent ROS 2 reader
def _typestore():
    from importlib import resources

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name in ("ViewAngles", "PolarState"):
        text = resources.files("omniform.msg").joinpath(f"{name}.msg").read_text()
        store.register(get_types_from_msg(text, f"omniform_msgs/msg/{name}"))
    return store


def test_rosbags_reads_the_bag_directory_and_its_metadata(run):
    """rosbags opens the directory as ``ros2 bag info`` would (metadata.yaml, then the storage
    file it names): topics, types, counts and times as the run wrote them."""
    from rosbags.rosbag2 import Reader

    _, res, paths = run
    K, q = res.t.size, res.q
    with Reader(paths[0]) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert reader.message_count == sum(n for _, n in topics.values())
        assert reader.start_time == 0 and reader.duration == round(res.t[-1] * 1e9) + 1
        counted = {}
        for conn, stamp, _ in reader.messages():
            counted[conn.topic] = counted.get(conn.topic, 0) + 1
    assert topics["/tf"] == ("tf2_msgs/msg/TFMessage", K)
    assert topics["/leader/cmd_vel"] == ("geometry_msgs/msg/Twist", K)
    for i in range(1, q + 1):
        assert topics[f"/follower_{i}/view_angles"] == ("omniform_msgs/msg/ViewAngles", K)
        assert topics[f"/follower_{i}/estimate"] == ("geometry_msgs/msg/PoseWithCovarianceStamped", K)
    assert counted == {t: n for t, (_, n) in topics.items()}


def test_rosbags_deserializes_every_message_to_the_run(run):
    """Every CDR message deserialized by rosbags (Humble's standard types and omniform's own
    .msg definitions) carries the run's numbers exactly."""
    from rosbags.rosbag2 import Reader

    _, res, paths = run
    store = _typestore()
    got: dict = {}
    with Reader(paths[0]) as reader:
        for conn, stamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append((stamp, store.deserialize_cdr(raw, conn.msgtype)))
    K, q = res.t.size, res.q
    np.testing.assert_array_equal([(m.linear.x, m.angular.z) for _, m in got["/leader/cmd_vel"]], res.u_leader)
    for i in range(q):
        name = f"follower_{i + 1}"
        va = got[f"/{name}/view_angles"]
        assert [s for s, _ in va] == [round(t * 1e9) for t in res.t]
        np.testing.assert_array_equal([(m.psi, m.beta) for _, m in va], res.y[0, :, i])
        polar = [m for _, m in got[f"/{name}/polar_estimate"]]
        np.testing.assert_array_equal([(m.rho, m.psi, m.beta) for m in polar], res.s_est[0, :, i])
        np.testing.assert_array_equal([m.covariance for m in polar], res.P[0, :, i].reshape(K, 9))
        truth = [m for _, m in got[f"/{name}/truth/polar_state"]]
        np.testing.assert_array_equal([(m.rho, m.psi, m.beta) for m in truth], res.s_true[0, :, i])
        np.testing.assert_array_equal([m.twist.linear.x if hasattr(m, "twist") else m.linear.x
                                       for _, m in got[f"/{name}/cmd_vel"]], res.u_follower[0, :, i, 0])
    tf = [m for _, m in got["/tf"]]
    np.testing.assert_array_equal([[t.transform.translation.x for t in m.transforms] for m in tf],
                                  np.concatenate([res.leader_pose[0, :, None, 0], res.follower_pose[0, :, :, 0]], 1))


def test_a_bag_directory_without_its_storage_file_is_refused_by_both_readers(run, tmp_path):
    import shutil

    from rosbags.rosbag2 import Reader, ReaderError

    _, _, paths = run
    bag = tmp_path / "log.ros2"
    shutil.copytree(paths[0], bag)
    (bag / "log.ros2_0.mcap").unlink()
    with pytest.raises(ReaderError, match="missing"):
        Reader(bag).open()
    with pytest.raises(LogError):
        read_log(bag)
