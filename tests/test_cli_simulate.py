"""``omniform simulate`` and ``omniform plot`` (:mod:`omniform.cli.simulate`): the files and figures a run
writes, redrawing from them, refusals, ``--json`` and ``--trial`` replays."""

import json

import numpy as np
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app

runner = CliRunner()


def test_simulate_writes_results_and_figures(tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "--trials", "2", "--seed", "4", "--out", str(out), "--set", "duration=3",
                            "--keep", "full"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "paper-sim" and summary["trials"] == 2 and summary["seed"] == 4
    assert len(summary["nees_band"]) == 2 and summary["segments"][0]["kind"] == "straight"
    with np.load(out / "timeseries.npz") as z:
        K = z["t"].shape[0]
        assert z["leader_pose"].shape == (2, K, 3)
        assert z["follower_pose"].shape == (2, K, 2, 3)
        assert z["s_true"].shape == z["s_est"].shape == (2, K, 2, 3)
        assert z["P"].shape == (2, K, 2, 3, 3) and z["nees"].shape == (K,) and z["det_j"].shape == (2, K, 2)
    for name in ("fig4a_trajectories.png", "fig4b_nees.png", "fig4c_det_j.png", "scenario.yaml"):
        assert (out / name).stat().st_size > 1000 or name == "scenario.yaml"
    assert "RMS" in r.output


def test_plot_redraws_from_saved_results(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["simulate", "-n", "1", "-o", str(out), "--set", "duration=1", "--no-figures", "-q"]).exit_code == 0
    assert not (out / "fig4b_nees.png").exists()
    r = runner.invoke(app, ["plot", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "fig4b_nees.png").is_file()


def test_refuses_to_overwrite(tmp_path):
    out = tmp_path / "run"
    args = ["simulate", "-n", "1", "-o", str(out), "--set", "duration=0.5", "-q", "--no-figures"]
    assert runner.invoke(app, args).exit_code == 0
    r = runner.invoke(app, args)
    assert r.exit_code == EXIT_BAD_INPUT and "exists" in r.output
    assert runner.invoke(app, args + ["--overwrite"]).exit_code == 0


def test_bad_scenario_value_names_field(tmp_path):
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "x"), "--set", "dt=-0.01"])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "dt" in r.output and "greater than 0" in r.output
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "y"), "--set", "followers.d=[0.0]"])
    assert r.exit_code == EXIT_BAD_INPUT and "followers.d" in r.output


def test_json_output(tmp_path):
    r = runner.invoke(app, ["simulate", "-n", "1", "-o", str(tmp_path / "j"), "--set", "duration=0.5", "--json", "--no-figures"])
    assert r.exit_code == 0
    data = json.loads(r.stdout)
    assert data["trials"] == 1 and "wall_time_s" in data


def test_plot_of_missing_run(tmp_path):
    r = runner.invoke(app, ["plot", str(tmp_path)])
    assert r.exit_code == EXIT_BAD_INPUT and "not a saved run" in r.output


def test_trial_replays_alone(tmp_path):
    a, b = tmp_path / "all", tmp_path / "one"
    common = ["--seed", "3", "--set", "duration=1", "--no-figures", "--no-log", "-q"]
    assert runner.invoke(app, ["simulate", "-n", "4", "-o", str(a), "--keep", "full", *common]).exit_code == 0
    assert runner.invoke(app, ["simulate", "--trial", "2", "-o", str(b), *common]).exit_code == 0
    with np.load(a / "timeseries.npz") as za, np.load(b / "timeseries.npz") as zb:
        np.testing.assert_array_equal(zb["s_est"][0], za["s_est"][2])
        assert zb["trial_indices"].tolist() == [2]
