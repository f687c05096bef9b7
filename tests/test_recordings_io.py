"""Recordings: every reader gives the same events and estimates; bad files are named with their
line; ``omniform estimate`` on a recording."""

import gzip
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.estimation.asynchronous import AsyncOptions, run_pairwise
from omniform.estimation.registry import registry
from omniform.recordings import (RecordingError, read_events, read_mrclam, synthetic_team, write_events,
                                 write_mrclam)

runner = CliRunner()


@pytest.fixture(scope="module")
def team():
    return synthetic_team(3, 90, seed=2, t_ref=0.0, holes=1)


def _same(a, b, atol=0.0):
    assert a.robots == b.robots
    for r in a.robots:
        for f in ("t", "v", "omega"):
            np.testing.assert_allclose(getattr(a.inputs[r], f), getattr(b.inputs[r], f), atol=atol, rtol=0)
        for f in ("t", "x", "y", "theta"):
            np.testing.assert_allclose(getattr(a.truth[r], f), getattr(b.truth[r], f), atol=atol, rtol=0)
    for f in ("t", "observer", "target", "bearing"):
        np.testing.assert_allclose(getattr(a.sightings, f), getattr(b.sightings, f), atol=atol, rtol=0)


@pytest.mark.parametrize("gz", [False, True])
def test_every_reader_gives_the_same_events_and_estimates(team, tmp_path, gz):
    ev = write_events(team, tmp_path / ("e.txt.gz" if gz else "e.txt"))
    mr = write_mrclam(team, tmp_path / "mrclam", gz=gz)
    a, b = read_events(ev), read_mrclam(mr)
    _same(team, a)
    _same(team, b)
    est = registry()["ekf"]()
    opts = AsyncOptions(input_lag=0.0)
    ra = run_pairwise(a, a.ordered_pairs(), est, opts, t_stop=60)
    rb = run_pairwise(b, b.ordered_pairs(), est, opts, t_stop=60)
    np.testing.assert_array_equal(ra.s, rb.s)
    assert np.isfinite(ra.s[:, -1]).all()


def test_ros2_team_bag_gives_the_same_events_and_estimates(team, tmp_path):
    """A rosbag2 directory with per-robot topics (stamps in whole nanoseconds)."""
    from omniform.io.ros2 import TopicMap
    from omniform.io.ros2_team import read_ros2_team, write_ros2_team

    topics = TopicMap.parse("odometry=/r{r}/odom,sightings=/r{r}/camera/sightings,pose_truth=/r{r}/vicon")
    bag = write_ros2_team(team, tmp_path / "bag", topics)
    c = read_ros2_team(bag, topics)
    _same(team, c, atol=1e-9)
    est = registry()["ekf"]()
    opts = AsyncOptions(input_lag=0.0)
    ra = run_pairwise(team, team.ordered_pairs(), est, opts, t_stop=60)
    rc = run_pairwise(c, c.ordered_pairs(), est, opts, t_stop=60)
    # the range and every covariance agree; a mean angle only where the belief on it is
    # concentrated: a bank spread over the circle has no mean direction to speak of, and
    # nanosecond stamps move it
    np.testing.assert_allclose(rc.s[..., 0], ra.s[..., 0], atol=1e-7)
    np.testing.assert_allclose(rc.P[..., 0, 0], ra.P[..., 0, 0], atol=1e-7)
    sharp = (ra.P[..., 1, 1] < 1.0) & (ra.P[..., 2, 2] < 1.0)
    assert sharp.mean() > 0.5
    np.testing.assert_allclose(rc.s[sharp], ra.s[sharp], atol=1e-7)
    np.testing.assert_allclose(rc.P[sharp], ra.P[sharp], atol=1e-7)
    with pytest.raises(RecordingError, match="no topic /robot_1/sightings"):
        read_ros2_team(bag, TopicMap.parse("odometry=/r{r}/odom"))


def test_mrclam_misreads_landmarks_and_notes(team, tmp_path):
    folder = write_mrclam(team, tmp_path / "m", gz=False)
    p = folder / "Robot1_Measurement.dat"
    lines = p.read_text().splitlines()
    t0 = lines[4].split()[0]
    lines.insert(5, f"{t0} 77 1.0 0.1")       # a barcode of no subject: a misread
    lines.insert(5, f"{t0} 101 1.0 0.1")      # its own barcode
    p.write_text("\n".join(lines) + "\n")
    # robot 3's truth ends early
    g = folder / "Robot3_Groundtruth.dat"
    gl = g.read_text().splitlines()
    g.write_text("\n".join(gl[: len(gl) // 2]) + "\n")
    log = read_mrclam(folder)
    assert log.counts["misread_identities"] == 1 and log.counts["self_sightings"] == 1
    assert any("Robot3_Groundtruth" in n and "ends at" in n for n in log.notes)
    assert len(log.sightings) == len(team.sightings)


def _break(path, fn):
    text = path.read_text()
    path.write_text(fn(text))


@pytest.mark.parametrize("case, match", [
    ("missing", r"Robot2_Measurement\.dat: missing"),
    ("unsorted", r"Robot1_Odometry\.dat, line \d+: stamp .* goes back in time"),
    ("columns", r"Robot1_Odometry\.dat, line 7: expected 3 columns, got 2"),
    ("word", r"Robot1_Odometry\.dat, line 6: 'oops' is not a number"),
    ("truncated", r"Robot1_Odometry\.dat\.gz: truncated gzip archive"),
    ("truth", r"Robot2_Groundtruth\.dat, line \d+: stamp .* repeats or goes back"),
    ("barcode", r"Barcodes\.dat, line \d+: barcode 101 given to subjects"),
    ("folder", r"no such dataset folder"),
])
def test_bad_mrclam_files_are_named(team, tmp_path, case, match):
    folder = write_mrclam(team, tmp_path / "m", gz=False)
    if case == "missing":
        (folder / "Robot2_Measurement.dat").unlink()
    elif case == "unsorted":
        p = folder / "Robot1_Odometry.dat"
        lines = p.read_text().splitlines()
        lines[10], lines[11] = lines[11], lines[10]
        p.write_text("\n".join(lines) + "\n")
    elif case == "columns":
        _break(folder / "Robot1_Odometry.dat", lambda s: "\n".join(
            ln if i != 6 else " ".join(ln.split()[:2]) for i, ln in enumerate(s.splitlines())) + "\n")
    elif case == "word":
        _break(folder / "Robot1_Odometry.dat", lambda s: "\n".join(
            ln if i != 5 else ln.split()[0] + " oops 0" for i, ln in enumerate(s.splitlines())) + "\n")
    elif case == "truncated":
        p = folder / "Robot1_Odometry.dat"
        data = gzip.compress(p.read_bytes())
        p.unlink()
        (folder / "Robot1_Odometry.dat.gz").write_bytes(data[: len(data) // 2])
    elif case == "truth":
        p = folder / "Robot2_Groundtruth.dat"
        lines = p.read_text().splitlines()
        lines.insert(20, lines[19])
        p.write_text("\n".join(lines) + "\n")
    elif case == "barcode":
        p = folder / "Barcodes.dat"
        p.write_text(p.read_text() + "2 101\n")
    elif case == "folder":
        folder = tmp_path / "nowhere"
    with pytest.raises(RecordingError, match=match):
        read_mrclam(folder)


@pytest.mark.parametrize("row, match", [
    ("bogus 1 2 3", r"line \d+: unknown row kind 'bogus'"),
    ("sight 5.0 1 9 0.1", r"line \d+: robot 9 has no input rows"),
    ("sight 5.0 2 2 0.1", r"line \d+: robot 2 sights itself"),
    ("input 1.0 1 nan 0.0", r"line \d+: every number must be finite"),
    ("input 1.0 1 0.1", r"line \d+: a input row needs 4 numbers"),
    ("input 1.0 1.5 0.1 0.0", r"line \d+: robot numbers are positive integers"),
    ("input 0.0001 1 0.1 0.0", r"inputs of robot 1\), line \d+: stamp .* goes back in time"),
])
def test_bad_event_files_are_named(team, tmp_path, row, match):
    p = write_events(team, tmp_path / "e.txt")
    p.write_text(p.read_text() + row + "\n")
    with pytest.raises(RecordingError, match=match):
        read_events(p)


def test_event_file_truncated_gzip(team, tmp_path):
    p = write_events(team, tmp_path / "e.txt.gz")
    p.write_bytes(p.read_bytes()[:-40])
    with pytest.raises(RecordingError, match="truncated gzip"):
        read_events(p)


# ---------------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def events_file(team, tmp_path_factory):
    return write_events(team, tmp_path_factory.mktemp("rec") / "team.txt")


def test_estimate_all_pairs_writes_summary_figures_and_log(events_file, tmp_path):
    out = tmp_path / "out"
    r = runner.invoke(app, ["estimate", str(events_file), "--all-pairs", "--smooth", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert [(p["leader"], p["follower"]) for p in s["pairs"]] == [(i, j) for i in (1, 2, 3) for j in (1, 2, 3) if i != j]
    for p in s["pairs"]:
        assert set(p) >= {"leader", "follower", "rho_error_rms", "rho_within_3sigma", "sightings", "duration_s"}
        assert p["rho_error_rms"] is not None and 0 <= p["rho_within_3sigma"] <= 1 and p["duration_s"] > 0
    assert s["smoother"]["summary"]["rho_error_rms_median"] < s["summary"]["rho_error_rms_median"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["pairs"] == s["pairs"]
    for name in ("range.png", "range_smoothed.png", "paths.png", "estimates.npz", "config.yaml", "estimates.mcap"):
        assert (out / name).is_file(), name
    from mcap.reader import make_reader

    with open(out / "estimates.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {"/pair/1_2/estimate", "/pair/1_2/truth", "/pair/1_2/smoothed", "/robot/1/sightings"} <= topics


def test_estimate_one_leader_pairwise(events_file, tmp_path):
    r = runner.invoke(app, ["estimate", str(events_file), "--leader", "2", "--followers", "3", "--mode", "pairwise",
                            "--estimator", "mp-ekf", "--out", str(tmp_path / "o"), "--json", "--no-figures", "--no-mcap"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert [(p["leader"], p["follower"]) for p in s["pairs"]] == [(2, 3)] and s["estimator"] == "mp-ekf"


@pytest.mark.parametrize("args, match", [
    (["--leader", "7"], "no such robot"),
    (["--leader", "1", "--followers", "1,2"], "cannot follow itself"),
    (["--followers", "2"], "needs --leader"),
    (["--set", "camera.bearing_sigma=-1"], "camera.bearing_sigma"),
    (["--set", "nope.x=1"], "nope"),
    (["--smooth", "--mode", "pairwise"], "formation filter"),
    (["--estimator", "kalman"], "unknown estimator"),
])
def test_estimate_bad_requests_exit_3(events_file, tmp_path, args, match):
    r = runner.invoke(app, ["estimate", str(events_file), "--out", str(tmp_path / "o"), "-q", *args])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert match in r.output
    assert not (tmp_path / "o").exists()


def test_ros2_team_bag_with_odometry_messages(team, tmp_path):
    """Input streams as nav_msgs/msg/Odometry (the twist, header stamps), as many robots publish."""
    from mcap_ros2.writer import Writer

    from omniform.io.ros2 import MSG_DEFS, _header
    from omniform.io.ros2_team import read_ros2_team

    sep = "=" * 80 + "\n"
    odom = ("std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
            "geometry_msgs/TwistWithCovariance twist\n"
            + sep + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
            + sep + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
            + sep + "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n"
            + sep + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
            + sep + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
            + sep + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
            + sep + "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n"
            + sep + "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"
            + sep + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n")
    path = tmp_path / "odom.mcap"
    events = []
    for r in team.robots:
        s = team.inputs[r]
        for t, v, w in zip(s.t, s.v, s.omega):
            ns = int(round(t * 1e9))
            events.append((ns, f"/robot_{r}/cmd_vel", "nav_msgs/msg/Odometry", {
                "header": _header(ns, f"robot_{r}/odom"), "child_frame_id": f"robot_{r}/base_link",
                "pose": {"pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": float(v), "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": float(w)}}, "covariance": [0.0] * 36}}))
        sg = team.sightings.select(team.sightings.observer == r)
        for t, b, z in zip(sg.t, sg.target, sg.bearing):
            ns = int(round(t * 1e9))
            events.append((ns, f"/robot_{r}/sightings", "omniform_msgs/msg/Sighting",
                           {"header": _header(ns, f"robot_{r}/base_link"), "target": int(b), "bearing": float(z),
                            "range": float("nan")}))
    events.sort(key=lambda e: e[0])
    with open(path, "wb") as f:
        w = Writer(f)
        sch = {"nav_msgs/msg/Odometry": w.register_msgdef("nav_msgs/msg/Odometry", odom),
               "omniform_msgs/msg/Sighting": w.register_msgdef("omniform_msgs/msg/Sighting",
                                                               MSG_DEFS["omniform_msgs/msg/Sighting"])}
        for ns, topic, schema, msg in events:
            w.write_message(topic, sch[schema], msg, log_time=ns, publish_time=ns)
        w.finish()
    log = read_ros2_team(path)
    assert log.robots == team.robots and not log.truth
    for r in team.robots:
        np.testing.assert_allclose(log.inputs[r].omega, team.inputs[r].omega)
        np.testing.assert_allclose(log.inputs[r].t + log.t_ref, team.inputs[r].t, atol=1e-9)
    assert len(log.sightings) == len(team.sightings)
