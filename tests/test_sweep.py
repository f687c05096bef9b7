"""Sweeps on a real Dask cluster of two worker processes: results equal to local campaigns,
survival of a killed worker, resume after an interruption, files and figure, the warm-up
plugin (on every worker, a restarted one included; its failure stopping the sweep; removed
from a cluster that is not the sweep's own)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.campaigns import run_campaign
from omniform.campaigns.sweep import parse_grid, run_sweep, sweep_points
from omniform.cli import EXIT_BAD_INPUT, EXIT_FAILURE, app

# slow; serial: its Dask clusters restart worker processes, which must not compete with other
# test processes (make test runs these files after the parallel ones, on their own)
pytestmark = [pytest.mark.slow, pytest.mark.serial]

runner = CliRunner()
GRID = ["followers.d.0=0.05,0.2", "estimator.initial_range_scale=1.2,2.0"]
BASE = ["duration=2"]
TRIALS, BLOCK = 24, 8


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import Client, LocalCluster

    # compile (or load) the counter-mode kernel once here, so that workers find it cached
    from omniform.scenarios import load_scenario

    run_campaign(load_scenario("paper-sim", BASE), trials=2, rng="counter")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      worker_dashboard_address=None, scheduler_port=0) as lc, Client(lc) as client:
        yield lc, client


@pytest.fixture(scope="module")
def reference(cluster, tmp_path_factory):
    _, client = cluster
    return run_sweep("paper-sim", parse_grid(GRID), TRIALS, tmp_path_factory.mktemp("ref"),
                     overrides=BASE, seed=7, block=BLOCK, client=client)


def _warm_ups(client) -> dict:
    """The sweep warm-up plugins on the scheduler and on every worker."""
    def mine(names):
        return sorted(n for n in names if n.startswith("omniform-warm-up"))

    on = {"scheduler": client.run_on_scheduler(lambda dask_scheduler: mine(dask_scheduler.worker_plugins))}
    on.update(client.run(lambda dask_worker: mine(dask_worker.plugins)))
    return {k: v for k, v in on.items() if v}


def _same(a, b):
    assert a.table == b.table
    for ta, tb in zip(a.trials, b.trials, strict=True):
        for col in ta:
            np.testing.assert_array_equal(ta[col], tb[col], err_msg=col)


def test_parse_grid_and_bad_input():
    assert parse_grid(["a.b=1,2.5", "c=x"]) == [("a.b", [1, 2.5]), ("c", ["x"])]
    for bad in (["nofield"], ["a="], ["a=1", "a=2"]):
        with pytest.raises(ValueError):
            parse_grid(bad)
    r = runner.invoke(app, ["sweep", "--out", "unused", "--grid", "followers.d.0=0.1,-1"])
    assert r.exit_code == EXIT_BAD_INPUT and "followers.d.0" in r.output


def test_grid_points_equal_local_campaigns(reference):
    res = reference
    assert res.summary["grid_points"] == 4 and res.summary["tasks"] == 4 * 3
    points = sweep_points("paper-sim", BASE, parse_grid(GRID))
    for (values, sc), p, tab in zip(points, res.points, res.trials, strict=True):
        assert p["values"] == list(values)
        local = run_campaign(sc, trials=TRIALS, seed=7, rng="counter")
        for col in local.columns:
            np.testing.assert_array_equal(tab[col], local.trials[col], err_msg=col)
        for a, b in zip(p["summary"]["segments"], local.summary["segments"], strict=True):
            for key in ("rho_error_rms", "formation_error_rms", "det_j_median_abs", "nees_in_band"):
                assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-15)
    # common random numbers: the same trial sees the same noise at every grid point, so the
    # larger initial range error costs more at every marker offset
    t = res.table
    for d in (0.05, 0.2):
        rows = [i for i, v in enumerate(t["followers.d.0"]) if v == d]
        small, large = sorted(rows, key=lambda i: t["estimator.initial_range_scale"][i])
        assert t["rho_error_rms_0"][large] > t["rho_error_rms_0"][small]


def test_a_killed_worker_changes_nothing(cluster, reference, tmp_path):
    lc, client = cluster
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_one(done, total):
        if done >= 1 and not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    res = run_sweep("paper-sim", parse_grid(GRID), TRIALS, tmp_path, overrides=BASE, seed=7,
                    block=BLOCK, client=client, progress=kill_one)
    assert killed
    _same(res, reference)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it


def test_interrupted_sweep_resumes_to_identical_results(cluster, reference, tmp_path):
    lc, client = cluster
    from held_cli import held_process

    out = tmp_path / "sweep"
    cmd = ["sweep", "--out", str(out), "--scheduler", lc.scheduler_address, "-n", str(TRIALS),
           "--block", "1", "--seed", "7", "--quiet",
           *sum((["--grid", g] for g in GRID), []), *sum((["--set", s] for s in BASE), [])]
    # held still (asleep in its progress callback) once 3 tasks are saved, then interrupted:
    # tasks already sent keep running on the workers, but no more are saved
    proc = held_process("omniform.campaigns.sweep:run_sweep", 3, cmd, tmp_path / "held",
                        start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130 and "--resume" in err, err
    assert not _warm_ups(client)  # interrupted, it still left the cluster as it found it
    saved = len(list((out / "tasks").glob("p*-b*.npz")))
    assert saved == 3 and "3 finished task(s)" in err
    r = runner.invoke(app, ["sweep", "--out", str(out), "--grid", GRID[0], "--grid", GRID[1],
                            "-n", str(TRIALS), "--block", "1", "--seed", "7", "--set", BASE[0]])
    assert r.exit_code == EXIT_BAD_INPUT and "--resume" in r.output
    res = run_sweep("paper-sim", parse_grid(GRID), TRIALS, out, overrides=BASE, seed=7, block=1,
                    client=client, resume=True)
    assert res.summary["tasks_resumed"] == saved
    # another task size regroups the same trials: identical per-trial rows
    _same(res, reference)


def test_cli_on_the_default_local_cluster(reference, tmp_path):
    out = tmp_path / "cli"
    r = runner.invoke(app, ["sweep", "--out", str(out), "--grid", GRID[0], "--grid", GRID[1],
                            "-n", str(TRIALS), "--block", str(BLOCK), "--seed", "7", "--set", BASE[0],
                            "--workers", "2"])
    assert r.exit_code == 0, r.output
    for name in ("sweep.parquet", "sweep.csv", "sweep.json", "sweep.png"):
        assert (out / name).is_file()
    import pyarrow.parquet as pq

    table = pq.read_table(out / "sweep.parquet").to_pydict()
    assert table["rho_error_rms_0"] == reference.table["rho_error_rms_0"]
    doc = json.loads((out / "sweep.json").read_text())
    assert len(doc["points"]) == 4 and len(doc["points"][0]["summary"]["segments"]) == 1
    # one axis: a line figure; a distributed campaign with --scheduler is tested above via sweep
    out1 = tmp_path / "line"
    res = run_sweep("paper-sim", parse_grid([GRID[1]]), 8, out1, overrides=BASE, seed=7, block=8,
                    workers=1)
    from omniform.campaigns.sweep import write_sweep

    assert out1 / "sweep.png" in write_sweep(out1, res)


def test_campaign_on_a_scheduler(cluster, tmp_path):
    lc, _ = cluster
    out = tmp_path / "camp"
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "20", "--seed", "3", "--set", BASE[0],
                            "--scheduler", lc.scheduler_address, "--block", "6", "--quiet"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    from omniform.scenarios import load_scenario

    local = run_campaign(load_scenario("paper-sim", BASE), trials=20, seed=3, rng="counter")
    assert summary["trials"] == 20 and summary["tasks"] == 4
    for a, b in zip(summary["segments"], local.summary["segments"], strict=True):
        assert a["rho_error_rms"] == pytest.approx(b["rho_error_rms"], rel=1e-12)


def test_a_sweep_leaves_a_cluster_that_is_not_its_own_as_it_found_it(cluster, tmp_path):
    lc, client = cluster
    assert not _warm_ups(client)
    during = []
    res = run_sweep("paper-sim", parse_grid([GRID[0]]), 8, tmp_path, overrides=BASE, seed=7, block=4,
                    scheduler=lc.scheduler_address, progress=lambda done, total: during.append(_warm_ups(client)))
    # while it ran, the scheduler and both workers held its warm-up plugin; after, none does
    assert len(during[-1]) == 3, during
    assert not _warm_ups(client)
    s = res.summary
    assert s["workers"] == 2 and 0 < s["warm_up_s"] <= s["startup_s"]


def _kernel_loaded() -> bool:
    from omniform.campaigns.soa import soa_chunk

    return len(soa_chunk.signatures) > 0


def test_the_warm_up_loads_the_kernel_on_every_worker_a_restarted_one_included(cluster):
    lc, client = cluster
    from distributed.comm.core import CommClosedError

    from omniform.campaigns.sweep_worker import WarmUp, warm_up_report

    # a fresh process has not loaded the kernel: what the check below sees is the plugin's doing
    fresh = subprocess.run([sys.executable, "-c", "from omniform.campaigns.soa import soa_chunk; "
                            "print(len(soa_chunk.signatures))"], capture_output=True, text=True, check=True)
    assert fresh.stdout.strip() == "0"
    from omniform.scenarios import load_scenario

    name = "omniform-warm-up-test"
    client.register_plugin(WarmUp(load_scenario("paper-sim", BASE).to_dict(), "counter"), name=name)
    try:
        reports = client.run(warm_up_report, name)
        assert len(reports) == 2
        assert all(r["error"] is None and r["seconds"] > 0 for r in reports.values()), reports
        pids = client.run(os.getpid)
        # the worker process dies, as in a sweep, and its nanny starts a new one
        os.kill(min(pids.values()), signal.SIGKILL)
        report = ran = loaded = None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                client.wait_for_workers(2, timeout=60)
                new = {w: p for w, p in client.run(os.getpid).items() if p not in pids.values()}
                if len(new) != 1:
                    time.sleep(0.5)
                    continue
                (worker,) = new
                report = client.run(warm_up_report, name, workers=[worker])[worker]
                ran = client.run(lambda dask_worker: dask_worker.state.executed_count, workers=[worker])[worker]
                loaded = client.run(_kernel_loaded, workers=[worker])[worker]
                break
            except (CommClosedError, OSError):  # the new worker was still starting or closing
                time.sleep(0.5)
        assert report is not None, "no worker replaced the killed one within 120 s"
        assert report["error"] is None and report["seconds"] > 0
        assert ran == 0 and loaded
    finally:
        client.unregister_worker_plugin(name)


def test_a_failed_warm_up_stops_the_sweep_and_says_where(tmp_path, monkeypatch):
    from dask.distributed import Client, LocalCluster

    import omniform.campaigns.engine as engine
    from omniform.campaigns.sweep import WorkerSetupError

    def broken(*args, **kwargs):
        raise RuntimeError("no kernel on this worker")

    # workers in this process, so that the patched engine is the one they run
    with LocalCluster(n_workers=1, processes=False, threads_per_worker=1, dashboard_address=":0",
                      worker_dashboard_address=None, scheduler_port=0) as lc, Client(lc) as client:
        monkeypatch.setattr(engine, "run_campaign", broken)
        (address,) = client.scheduler_info()["workers"]
        with pytest.raises(WorkerSetupError, match=f"failed on 1 of 1 worker.*{address}: RuntimeError: no kernel"):
            run_sweep("paper-sim", [], 8, tmp_path / "api", overrides=BASE, block=4, client=client)
        assert not list((tmp_path / "api" / "tasks").glob("*.npz"))
        assert not _warm_ups(client)
        r = runner.invoke(app, ["sweep", "--out", str(tmp_path / "cli"), "--grid", GRID[0], "-n", "8",
                                "--set", BASE[0], "--scheduler", lc.scheduler_address])
        assert r.exit_code == EXIT_FAILURE and "RuntimeError: no kernel on this worker" in r.output, r.output
        assert not _warm_ups(client)


def test_a_resumed_sweep_checks_every_task_it_reuses(cluster, reference, tmp_path):
    """Damaged, copied, NaN and foreign task files are recomputed (and said so), another
    configuration or another sweep's tasks without a configuration are refused: a resumed
    sweep reports its own numbers only."""
    _, client = cluster
    out = tmp_path / "sw"
    run_sweep("paper-sim", parse_grid(GRID), TRIALS, out, overrides=BASE, seed=7, block=BLOCK, client=client)
    tasks = out / "tasks"
    (tasks / "p0000-b00000.npz").write_bytes(b"PK\x03\x04 not a zip")
    import shutil

    shutil.copy(tasks / "p0000-b00001.npz", tasks / "p0001-b00001.npz")
    from omniform.campaigns.sweep import _TASK_ID, _checksum

    z = dict(np.load(tasks / "p0002-b00000.npz"))
    z["col_rho_rms_0"] = z["col_rho_rms_0"] * np.nan  # NaN with a checksum that matches it
    z["checksum"] = np.asarray(_checksum({k: v for k, v in z.items() if k not in _TASK_ID}))
    np.savez(tasks / "p0002-b00000.npz", **z)
    z = dict(np.load(tasks / "p0003-b00002.npz"))
    z["col_rho_rms_0"] = z["col_rho_rms_0"] + 1.0  # a number changed, the checksum not
    np.savez(tasks / "p0003-b00002.npz", **z)
    recomputed = []
    res = run_sweep("paper-sim", parse_grid(GRID), TRIALS, out, overrides=BASE, seed=7, block=BLOCK,
                    client=client, resume=True, recomputed=recomputed)
    _same(res, reference)
    why = {r["task"]: r["reason"] for r in recomputed}
    assert sorted(why) == ["tasks/p0000-b00000.npz", "tasks/p0001-b00001.npz", "tasks/p0002-b00000.npz",
                           "tasks/p0003-b00002.npz"], why
    assert "another grid point or block" in why["tasks/p0001-b00001.npz"]
    assert "non-finite" in why["tasks/p0002-b00000.npz"] and "checksum" in why["tasks/p0003-b00002.npz"]
    assert res.summary["tasks_resumed"] == 12 - 4 and res.summary["tasks_recomputed"] == recomputed
    other = parse_grid(["followers.d.0=0.3,0.4", GRID[1]])
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep("paper-sim", other, TRIALS, out, overrides=BASE, seed=7, block=BLOCK, client=client, resume=True)
    (out / "sweep-config.json").unlink()
    with pytest.raises(ValueError, match="task of another sweep"):
        run_sweep("paper-sim", other, TRIALS, out, overrides=BASE, seed=7, block=BLOCK, client=client, resume=True)
