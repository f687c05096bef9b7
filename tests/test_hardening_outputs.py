"""Output places (manifest, lock, paths), strictly valid JSON, divergence reported, --trial replay,
and campaign batches checked on resume."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, EXIT_FAILURE, app
from omniform.cli.common import default_out
from omniform.files import LOCK, MANIFEST, OutputDir, FileError

runner = CliRunner()
SHORT = ["--set", "duration=0.5", "-n", "2", "--no-figures", "-q"]


def strict_json(path):
    """Parse ``path`` refusing NaN/Infinity (RFC 8259)."""
    def refuse(token):
        raise AssertionError(f"{path}: non-standard JSON constant {token}")
    return json.loads(path.read_text(), parse_constant=refuse)


def _sim(out, *extra):
    return runner.invoke(app, ["simulate", "-o", str(out), *SHORT, *extra])


def test_overwrite_removes_only_what_omniform_wrote(tmp_path):
    out = tmp_path / "run"
    assert _sim(out, "--log-trials", "0,1").exit_code == 0
    assert (out / "log-trial-1.mcap").exists()
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "data.csv").write_text("1,2")
    r = _sim(out, "--overwrite")  # logs only trial 0 this time
    assert r.exit_code == 0, r.output
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine" / "data.csv").exists()
    assert not (out / "log-trial-1.mcap").exists()  # no stale file of the previous run
    m = json.loads((out / MANIFEST).read_text())
    assert m["complete"] and "notes.txt" not in m["files"] and "summary.json" in m["files"]
    assert not (out / LOCK).exists()


def test_nothing_is_removed_before_inputs_are_validated(tmp_path):
    out = tmp_path / "camp"
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "4", "--set", "duration=0.5", "--quiet"])
    assert r.exit_code == 0, r.output
    before = sorted(p.name for p in out.iterdir())
    for args in (["--trial", "-1"], ["--set", "trials=true"], ["--batch-size", "0"],
                 ["--set", "duration=1e6", "--set", "dt=1e-4"], ["--scenario", str(tmp_path / "nope.yaml")]):
        r = runner.invoke(app, ["campaign", "--out", str(out), "--overwrite", "--quiet", *args])
        assert r.exit_code in (2, EXIT_BAD_INPUT), (args, r.output)
        assert sorted(p.name for p in out.iterdir()) == before, args
    r = _sim(tmp_path / "run")
    assert r.exit_code == 0
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "run"), "--overwrite", "--set", "dt=-1"])
    assert r.exit_code == EXIT_BAD_INPUT and (tmp_path / "run" / "summary.json").exists()


def test_unusable_out_gets_a_clear_message(tmp_path):
    (tmp_path / "afile").write_text("x")
    cases = {
        str(tmp_path / "afile"): "not a directory",
        str(tmp_path / "afile" / "sub"): "not a writable directory",
        str(tmp_path / ("n" * 300)): "longer than 255",
    }
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        cases[str(ro / "sub")] = "not a writable directory"
    for out, words in cases.items():
        r = runner.invoke(app, ["simulate", "-o", out, *SHORT])
        assert r.exit_code == EXIT_BAD_INPUT, (out, r.output)
        assert words in " ".join(r.output.split()), (out, r.output)


def test_a_second_run_into_a_locked_directory_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / LOCK).write_text(str(os.getppid()))  # a live process holds it
    r = _sim(out, "--overwrite")
    assert r.exit_code == EXIT_BAD_INPUT and "in use by another omniform run" in r.output
    (out / LOCK).write_text("999999999")  # a process that no longer exists: stale, taken over
    assert _sim(out, "--overwrite").exit_code == 0


def test_interrupted_run_is_marked_incomplete_and_overwrite_cleans_it(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with OutputDir(out, command="simulate"):
            (out / "timeseries.npz").write_bytes(b"partial")
            raise RuntimeError("disk full")
    m = json.loads((out / MANIFEST).read_text())
    assert m["complete"] is False and m["files"] == ["timeseries.npz"]
    with OutputDir(out, overwrite=True):
        assert not (out / "timeseries.npz").exists()
    with pytest.raises(FileError, match="not empty"):
        OutputDir(out).check()


def test_scenario_name_never_leaves_runs():
    for name in ("../../etc", "/abs/path", "a/b", "x" * 300, "a\x00b", "..", ".hidden"):
        out = default_out(name)
        assert out.parts[0] == "runs" and len(out.parts) == 2, (name, out)
        assert len(out.name) < 130 and "\x00" not in str(out)


def test_log_does_not_replace_without_overwrite(tmp_path):
    out = tmp_path / "run"
    assert _sim(out).exit_code == 0
    before = (out / "log.mcap").read_bytes()
    r = runner.invoke(app, ["log", str(out)])
    assert r.exit_code == EXIT_BAD_INPUT and "--overwrite" in r.output
    assert (out / "log.mcap").read_bytes() == before
    assert runner.invoke(app, ["log", str(out), "--overwrite", "-q"]).exit_code == 0


def test_trial_replay_logs_the_first_replayed_trial(tmp_path):
    out = tmp_path / "replay"
    r = runner.invoke(app, ["simulate", "--seed", "0", "--trial", "437", "--trial", "12", "-o", str(out),
                            "--set", "duration=0.5", "--no-figures", "-q"])
    assert r.exit_code == 0, r.output
    assert (out / "log-trial-437.mcap").exists() and not (out / "log.mcap").exists()
    r = runner.invoke(app, ["simulate", "--trial", "5", "--log-trials", "3", "-o", str(tmp_path / "x"),
                            "--set", "duration=0.5", "-q"])
    assert r.exit_code == EXIT_BAD_INPUT and "not in this run" in r.output
    assert not (tmp_path / "x").exists()


def test_diverged_run_is_flagged_saved_as_strict_json_and_exits_1(tmp_path, monkeypatch):
    import omniform.simulation as simulation

    real = simulation.simulate

    def diverging(*a, **k):
        res = real(*a, **k)
        s = res.s_est.copy()
        s[:, 10:] = np.nan
        return replace(res, s_est=s, nees=np.where(np.arange(res.t.size) >= 10, np.nan, res.nees))

    monkeypatch.setattr(simulation, "simulate", diverging)
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "-o", str(out), "--set", "duration=0.5", "-n", "2", "-q"])
    assert r.exit_code == EXIT_FAILURE, r.output
    assert "diverged" in r.output
    summary = strict_json(out / "summary.json")
    assert summary["health"]["diverged"] and summary["health"]["diverged_trials"] == [0, 1]
    assert summary["health"]["diverging_follower_steps"] == summary["health"]["nonfinite_follower_steps"] > 0
    strict_json(out / "observability.json")
    strict_json(out / "extra.json")
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "j"), "--set", "duration=0.5", "-n", "2",
                            "--json", "--no-figures", "--no-log"])
    assert r.exit_code == EXIT_FAILURE
    json.loads(r.stdout[: r.stdout.rindex("}") + 1], parse_constant=lambda c: 1 / 0)


def test_campaign_trials_with_nonfinite_values_are_marked():
    from omniform.campaigns.engine import CampaignResult

    res = CampaignResult(summary={}, trials={"trial": np.arange(2), "finite": np.array([1, 0]),
                                             "nees_mean": np.array([1.0, np.nan])},
                         nees=np.zeros(1), columns=["trial", "finite", "nees_mean"])
    assert res.trials_csv().splitlines() == ["trial,finite,nees_mean", "0,1,1.0", "1,0,"]
    assert res.nonfinite_trials == [1]


def _campaign(out, *extra):
    return runner.invoke(app, ["campaign", "--out", str(out), "-n", "24", "--batch-size", "8",
                               "--set", "duration=0.5", "--quiet", *extra])


@pytest.mark.parametrize("damage", ["duplicate", "zero", "truncated", "foreign"])
def test_damaged_batches_are_recomputed_not_loaded_blind(tmp_path, damage):
    ref, out = tmp_path / "ref", tmp_path / "out"
    assert _campaign(ref).exit_code == 0
    assert _campaign(out).exit_code == 0
    b = out / "batches"
    (out / "summary.json").unlink()
    if damage == "duplicate":
        shutil.copy(b / "batch-00001.npz", b / "batch-00002.npz")
    elif damage == "zero":
        (b / "batch-00002.npz").write_bytes(b"")
    elif damage == "truncated":
        (b / "batch-00002.npz").write_bytes((b / "batch-00002.npz").read_bytes()[:300])
    else:
        other = tmp_path / "other"
        assert _campaign(other, "--seed", "5").exit_code == 0
        shutil.copy(other / "batches" / "batch-00002.npz", b / "batch-00002.npz")
    r = _campaign(out, "--resume")
    assert r.exit_code == 0, r.output
    assert "batch-00002.npz" in r.output  # named in the warning
    assert (ref / "trials.csv").read_text() == (out / "trials.csv").read_text()
    s = strict_json(out / "summary.json")
    assert s["batches_resumed"] == 2 and [x["file"].endswith("batch-00002.npz") for x in s["batches_recomputed"]] == [True]


def test_record_every_series_are_gathered_on_disk(tmp_path):
    from omniform.campaigns.engine import run_campaign
    from omniform.scenarios import load_scenario

    sc = load_scenario("paper-sim", ["duration=0.5"])
    disk = run_campaign(sc, trials=6, seed=1, batch_size=2, record_every=5, out_dir=tmp_path / "c")
    mem = run_campaign(sc, trials=6, seed=1, batch_size=2, record_every=5)
    assert isinstance(disk.timeseries["s_est"], np.memmap)
    for k in ("s_true", "s_est", "P", "u_follower"):
        np.testing.assert_array_equal(disk.timeseries[k], mem.timeseries[k])
    r = runner.invoke(app, ["campaign", "--out", str(tmp_path / "cli"), "-n", "4", "--batch-size", "2",
                            "--record-every", "5", "--set", "duration=0.5", "--quiet"])
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "cli" / "timeseries.npz") as z:
        assert z["s_est"].shape[0] == 4
    assert not list((tmp_path / "cli" / "batches").glob("series-*"))


@pytest.mark.parametrize("when", ["simulating", "saving"])
def test_ctrl_c_on_simulate_says_what_was_and_was_not_saved(tmp_path, monkeypatch, when):
    import omniform.simulation as simulation
    from omniform.simulation import SimulationResult

    if when == "simulating":
        def interrupted(*a, **k):
            raise KeyboardInterrupt
        monkeypatch.setattr(simulation, "simulate", interrupted)
    else:
        real_save = SimulationResult.save

        def save(self, out, **options):
            real_save(self, out, **options)
            (tmp_path / "run" / "summary.json").unlink()
            raise KeyboardInterrupt
        monkeypatch.setattr(SimulationResult, "save", save)
    out = tmp_path / "run"
    r = _sim(out)
    assert r.exit_code == 130, r.output
    text = " ".join(r.output.split())
    if when == "simulating":
        assert "interrupted during the simulation: nothing was saved" in text
    else:
        assert "saved in" in text and "timeseries.npz" in text and "not saved: summary.json" in text
        assert json.loads((out / MANIFEST).read_text())["complete"] is False


def test_full_disk_is_a_clear_error(tmp_path, monkeypatch):
    import errno

    from omniform.simulation import SimulationResult

    def full(self, out, **options):
        raise OSError(errno.ENOSPC, "No space left on device", str(out))
    monkeypatch.setattr(SimulationResult, "save", full)
    r = _sim(tmp_path / "run")
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "no space left on the device" in r.output and "Traceback" not in r.output
    assert json.loads((tmp_path / "run" / MANIFEST).read_text())["complete"] is False


def test_campaign_with_diverged_trials_exits_1_after_saving(tmp_path, monkeypatch):
    import omniform.campaigns.engine as engine

    real = engine.run_campaign

    def some_diverge(*a, **k):
        res = real(*a, **k)
        res.trials["nees_mean"][1] = np.nan
        res.trials["finite"][1] = 0
        res.summary["nonfinite_trials"] = [1]
        res.summary["segments"][0]["rho_error_rms"] = float("nan")
        return res

    monkeypatch.setattr(engine, "run_campaign", some_diverge)
    out = tmp_path / "c"
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "3", "--set", "duration=0.5", "--quiet"])
    assert r.exit_code == EXIT_FAILURE and "1 of 3 trials diverged" in r.output, r.output
    assert strict_json(out / "summary.json")["segments"][0]["rho_error_rms"] is None
    assert (out / "trials.csv").read_text().splitlines()[2].split(",")[2:4] == ["0", ""]


def test_nonfinite_measurement_in_a_log_is_missing_and_counted():
    from omniform.io import Recording

    K, q = 4, 2
    y = np.zeros((K, q, 2))
    y[1, 0, 0] = np.inf
    rec = Recording(t=np.arange(K) * 0.1, y=y, u_leader=np.zeros((K, 2)), u_follower=np.zeros((K, q, 2)),
                    scenario=None)
    assert np.isnan(rec.y[1, 0]).all() and np.isfinite(rec.y[0]).all()
    assert rec.meta["nonfinite_measurements"] == 1
    from omniform.io import LogError

    with pytest.raises(LogError, match="u_leader"):
        Recording(t=np.arange(K) * 0.1, y=np.zeros((K, q, 2)), u_leader=np.full((K, 2), np.inf),
                  u_follower=np.zeros((K, q, 2)), scenario=None)
