"""MCAP logs: simulate -> log -> estimate reproduces the online estimates; schemas; damage."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.io import LogError, read_mcap, recording_from_result, write_mcap
from omniform.io.schemas import SCHEMAS
from omniform.scenarios import load_scenario
from omniform.simulation import SimulationResult, simulate

runner = CliRunner()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("io") / "run"
    r = runner.invoke(app, ["simulate", "-n", "3", "-o", str(out), "--set", "duration=3",
                            "--no-figures", "-q", "--log-trials", "0,2"])
    assert r.exit_code == 0, r.output
    return out


def _check(schema, value, where="$"):
    """A small JSON-schema check: type, required, properties and items."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
              "integer": int, "number": (int, float)}
        ok = any(isinstance(value, py[t]) and not (t in ("number", "integer") and isinstance(value, bool))
                 for t in types)
        assert ok, f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                _check(sub, value[key], f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            _check(schema["items"], v, f"{where}[{i}]")
    if "minItems" in schema:
        assert len(value) >= schema["minItems"], where


def test_simulate_writes_logs_of_requested_trials(run):
    assert (run / "log.mcap").is_file() and (run / "log-trial-2.mcap").is_file()
    assert not (run / "log-trial-1.mcap").exists()


def test_every_message_matches_its_schema_and_foxglove_names(run):
    with open(run / "log.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert topics["/tf"].name == "foxglove.FrameTransforms"
        assert topics["/leader/pose"].name == "foxglove.PoseInFrame"
        assert topics["/scene"].name == "foxglove.SceneUpdate"
        assert topics["/estimate"].name == "omniform.PolarEstimate"
        seen = set()
        for schema, channel, message in reader.iter_messages():
            if channel.topic in seen and message.sequence % 37:
                continue  # every topic's first message and a sample of the rest
            seen.add(channel.topic)
            _check(json.loads(schema.data), json.loads(message.data), channel.topic)
        names = {m.name for m in reader.iter_metadata()}
        assert {"omniform.scenario", "omniform.run"} <= names
        assert [a.name for a in reader.iter_attachments()] == ["scenario.yaml"]
    assert set(SCHEMAS) >= {s.name for s in summary.schemas.values()}


def test_poses_and_quaternions_round_trip(run):
    res = SimulationResult.load(run)
    rec = read_mcap(run / "log.mcap")
    np.testing.assert_allclose(rec.leader_pose, res.leader_pose[0], atol=1e-12)
    np.testing.assert_allclose(rec.follower_pose, res.follower_pose[0], atol=1e-12)
    np.testing.assert_array_equal(rec.y, res.y[0])
    np.testing.assert_array_equal(rec.u_follower, res.u_follower[0])
    assert rec.scenario == res.scenario


@pytest.mark.parametrize("log_name, trial", [("log.mcap", 0), ("log-trial-2.mcap", 2)])
def test_estimate_from_log_reproduces_online_estimates(run, tmp_path, log_name, trial):
    out = tmp_path / "replay"
    r = runner.invoke(app, ["estimate", str(run / log_name), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    res = SimulationResult.load(run)  # keeps the logged trials (0 and 2) at every sample
    i = res.trial_indices.tolist().index(trial)
    with np.load(out / "replay.npz") as z:
        np.testing.assert_allclose(z["s_est"], res.s_est[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(z["P"], res.P[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(z["det_j_est"], res.det_j_est[i], rtol=0, atol=1e-9)
    summary = json.loads(r.stdout)
    assert summary["online_s_max_abs_diff"] <= 1e-12 and summary["controller_vs_recorded_max_abs"] <= 1e-9
    assert (out / "replay.png").stat().st_size > 1000 and (out / "scenario.yaml").is_file()


def test_replay_differs_when_the_scenario_differs(run):
    # The test above must be able to fail: another R gives other estimates.
    r = runner.invoke(app, ["estimate", str(run / "log.mcap"), "--set", "estimator.R_diag=[[1.0e-3, 1.0e-3]]", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["online_s_max_abs_diff"] > 1e-4


def _damaged(run, tmp_path, edit):
    data = bytearray((run / "log.mcap").read_bytes())
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(edit(data)))
    return path


@pytest.mark.parametrize("edit, words", [
    (lambda d: d[: len(d) // 2], ["truncated or corrupt", "record"]),
    (lambda d: d[:-40], ["truncated or corrupt", "record"]),
    (lambda d: d[: len(d) // 3] + b"\xff" * 16 + d[len(d) // 3 + 16:], ["record"]),
    (lambda d: b"not an mcap file at all", ["not an MCAP file"]),
])
def test_damaged_log_gives_clear_error_and_exit_3(run, tmp_path, edit, words):
    path = _damaged(run, tmp_path, edit)
    r = runner.invoke(app, ["estimate", str(path)])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "Traceback" not in r.output and all(w in r.output for w in words), r.output
    with pytest.raises(LogError):
        read_mcap(path)


def test_log_without_control_or_with_bad_message_is_refused(tmp_path):
    sc = load_scenario("paper-sim", ["duration=0.2"])
    rec = recording_from_result(simulate(sc, trials=1), 0)
    good = write_mcap(rec, tmp_path / "ok.mcap")
    assert read_mcap(good).K == rec.K
    from mcap.writer import Writer

    path = tmp_path / "nocontrol.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("omniform.Measurement", "jsonschema", b"{}")
        cid = w.register_channel("/measurement", "json", sid)
        w.add_message(cid, 0, json.dumps({"followers": [{"psi": 1.0, "beta": 0.0}]}).encode(), 0)
        w.add_message(cid, 10_000_000, b"{not json", 10_000_000)
        w.finish()
    with pytest.raises(LogError, match=r"message 1 on /measurement .*not valid JSON"):
        read_mcap(path)


def test_the_log_colours_the_followers_as_the_figures_do():
    """``/scene`` draws follower ``i`` in the RGB of the figures' colour of follower ``i``
    (``omniform.plots.colours``), so a log opened beside the run's figures matches them."""
    from matplotlib.colors import to_rgb

    from omniform.io import mcap_log
    from omniform.plots.colours import FOLLOWER_COLOURS

    assert len(mcap_log._FOLLOWER_COLOURS) == len(FOLLOWER_COLOURS)
    for rgb, name in zip(mcap_log._FOLLOWER_COLOURS, FOLLOWER_COLOURS):
        np.testing.assert_allclose(rgb, to_rgb(name), atol=0.005 + 1e-12)
