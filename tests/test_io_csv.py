"""The CSV layout: round trip, the replay from CSV, and errors that name line and column."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.io import LogError, read_csv, recording_from_result, replay, write_csv
from omniform.io.csv_log import csv_columns
from omniform.scenarios import load_scenario
from omniform.simulation import SimulationResult, simulate

runner = CliRunner()


@pytest.fixture(scope="module")
def sim():
    sc = load_scenario("paper-sim", ["duration=2"])
    return sc, simulate(sc, trials=1)


def test_round_trip_is_exact(sim, tmp_path):
    sc, res = sim
    rec = recording_from_result(res, 0)
    back = read_csv(write_csv(rec, tmp_path / "log.csv"))
    for name in ("t", "y", "u_leader", "u_follower", "s_true", "s_est"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))


def test_cli_csv_replay_reproduces_online_estimates(tmp_path):
    run = tmp_path / "run"
    assert runner.invoke(app, ["simulate", "-n", "1", "-o", str(run), "--set", "duration=3", "-q",
                               "--no-figures", "--no-log"]).exit_code == 0
    assert not (run / "log.mcap").exists()
    r = runner.invoke(app, ["log", str(run), "--format", "csv", "-q"])
    assert r.exit_code == 0, r.output
    header = (run / "log.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == csv_columns(2)[:7]
    out = tmp_path / "rep"
    # No --scenario: the scenario.yaml beside the CSV is used.
    r = runner.invoke(app, ["estimate", str(run / "log.csv"), "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    res = SimulationResult.load(run)
    with np.load(out / "replay.npz") as z:
        np.testing.assert_allclose(z["s_est"], res.s_est[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(z["P"], res.P[0], rtol=0, atol=1e-12)


def test_view_angles_instead_of_beta_and_missing_cells(sim, tmp_path):
    sc, res = sim
    rec = recording_from_result(res, 0)
    K = rec.K
    # A hand-written file: xi, eta instead of beta; psi of follower 2 missing at sample 5.
    xi = rec.true_view_angles[..., 0]
    eta = xi + rec.y[..., 1] - np.pi  # so that -xi + eta + pi = beta
    rows = ["# my robot, 2 followers", "t,v_L,omega_L," + ",".join(
        f"psi_{i},xi_{i},eta_{i},v_F_{i},omega_F_{i}" for i in (1, 2))]
    for k in range(K):
        cells = [str(rec.t[k]), str(rec.u_leader[k, 0]), str(rec.u_leader[k, 1])]
        for i in range(2):
            psi = "" if (k == 5 and i == 1) else str(rec.y[k, i, 0])
            cells += [psi, str(xi[k, i]), str(eta[k, i]), str(rec.u_follower[k, i, 0]), str(rec.u_follower[k, i, 1])]
        rows.append(",".join(cells))
    path = tmp_path / "mine.csv"
    path.write_text("\n".join(rows) + "\n")
    back = read_csv(path)
    assert np.isnan(back.y[5, 1, 0]) and np.isfinite(back.y[5, 1, 1])
    np.testing.assert_allclose(back.y[..., 1], rec.y[..., 1], atol=1e-12)
    out = replay(back, sc)
    ref = replay(rec, sc)
    # Identical before the gap, different after it, and a larger psi variance at the gap.
    np.testing.assert_allclose(out.s_est[:5], ref.s_est[:5], atol=1e-12)
    assert out.P[5, 1, 1, 1] > ref.P[5, 1, 1, 1]


@pytest.mark.parametrize("text, words", [
    ("t,v_L,omega_L,psi_1,beta_1,v_F_1\n0,0.3,0,1,0,0.1\n", ["missing column", "omega_F_1"]),
    ("t,v_L,omega_L,psi_1,beta_1,v_F_1,omega_F_1\n0,0.3,0,1,0,0.1,0\n0.1,0.3,zero,1,0,0.1,0\n",
     ["line 3", "omega_L", "not a number"]),
    ("t,v_L,omega_L,psi_1,beta_1,v_F_1,omega_F_1\n0,0.3,0,1,0,,0\n", ["line 2", "v_F_1", "required"]),
    ("t,v_L,omega_L,psi_1,beta_1,v_F_1,omega_F_1\n0.1,0.3,0,1,0,0.1,0\n0.1,0.3,0,1,0,0.1,0\n", ["increase"]),
    ("t,v_L,omega_L,psi_1,beta_1,v_F_1,omega_F_1\n", ["no samples"]),
])
def test_bad_csv_names_line_and_column(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(LogError) as err:
        read_csv(path)
    assert all(w in str(err.value) for w in words), str(err.value)
    r = runner.invoke(app, ["estimate", str(path), "--scenario", "paper-sim"])
    assert r.exit_code == EXIT_BAD_INPUT and "Traceback" not in r.output


def test_csv_without_scenario_is_refused(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("t,v_L,omega_L,psi_1,beta_1,v_F_1,omega_F_1\n0,0.3,0,1,0,0.1,0\n")
    r = runner.invoke(app, ["estimate", str(path)])
    assert r.exit_code == EXIT_BAD_INPUT and "--scenario" in r.output
    r = runner.invoke(app, ["estimate", str(path), "--scenario", "paper-sim"])
    assert r.exit_code == EXIT_BAD_INPUT and "1 followers" in r.output and "2" in r.output
    r = runner.invoke(app, ["estimate", str(path), "--scenario", "paper-experiment", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["samples"] == 1
