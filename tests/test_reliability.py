"""Reliability: bad input, sensor faults, numerical health, interrupted campaigns."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.control import ControlGains, formation_control
from omniform.estimation import ekf_update
from omniform.estimation.health import floor_range, nis_gate_thresholds, repair_covariance
from omniform.scenarios import ScenarioError, load_scenario
from omniform.simulation import simulate

runner = CliRunner()

#: (override, words the message must contain)
BAD_INPUTS = [
    ("followers.s0=[[0.0, 2.183, 1.047], [0.368, 4.399, 0.524]]", ["s0[0][0]", "rho", "> 0"]),
    ("followers.s0=[[-0.2, 2.183, 1.047], [0.368, 4.399, 0.524]]", ["s0[0][0]", "> 0"]),
    ("followers.s_des=[[0.0, 2.3], [0.3, 3.9]]", ["s_des[0][0]", "> 0"]),
    ("followers.d=[0.0]", ["followers.d.0", "greater than 0"]),
    ("followers.d=[-0.1]", ["followers.d.0", "greater than 0"]),
    ("estimator.P0_diag=[[0.01, -0.011, 0.011]]", ["estimator.P0_diag.0.1", "greater than 0"]),
    ("estimator.Q_diag=[[0.0, 1e-4, 1e-4]]", ["estimator.Q_diag.0.0", "greater than 0"]),
    ("estimator.R_diag=[[1e-4]]", ["estimator.R_diag.0", "at least 2"]),
    ("dt=.nan", ["dt", "finite"]),
    ("duration=.inf", ["duration", "finite"]),
    ("dt=0", ["dt", "greater than 0"]),
    ("dt=-0.01", ["dt", "greater than 0"]),
    ("followers.s0=[]", ["followers.s0", "at least 1"]),
    ("trials=0", ["trials", "greater than or equal to 1"]),
    ("controller.k=[[6.0, 0.0]]", ["controller.k.0.1", "greater than 0"]),
    ("dt=fast", ["dt", "not a number"]),
    ("bogus=1", ["bogus", "unknown key"]),
    ("estimator.nis_gate=1.5", ["estimator.nis_gate", "less than 1"]),
    ("faults.blob_loss=[[3, 1, 1]]", ["faults.blob_loss[0][0]", "1..2"]),
    ("sensor.kind=vision", ["sensor.vision", "must be given"]),
]


@pytest.mark.parametrize("override,words", BAD_INPUTS)
def test_bad_input_is_rejected_with_the_field_named(override, words, tmp_path):
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "out"), "--set", override])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    for w in words:
        assert w in r.output, (w, r.output)
    assert "Traceback" not in r.output
    assert not (tmp_path / "out" / "summary.json").exists()


def test_unknown_colour_is_rejected(tmp_path):
    r = runner.invoke(app, ["simulate", "-s", "paper-experiment", "-o", str(tmp_path / "o"),
                            "--set", "sensor.vision.colours.leader=pink"])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "unknown colour 'pink'" in r.output and "allowed: red" in r.output
    r = runner.invoke(app, ["simulate", "-s", "paper-experiment", "-o", str(tmp_path / "p"),
                            "--set", "sensor.vision.colours.followers=[[red, yellow]]"])
    assert r.exit_code == EXIT_BAD_INPUT and "repeated: red" in r.output


def test_controller_refuses_zero_marker_offset_before_running():
    with pytest.raises(ValueError, match="d > 0"):
        ControlGains(k=np.array([[1.0, 1.0]]), d=np.array([0.0]))


field_paths = st.sampled_from([
    "dt", "duration", "trials", "seed", "followers.d", "followers.s0", "estimator.Q_diag",
    "estimator.nis_gate", "sensor.sigma", "controller.v_max", "truth.process_noise", "leader.segments",
    "faults.drop_probability", "formation.shape", "nonsense.field",
])
values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 5).map(str),
    st.sampled_from(["[]", "[0.1]", "[[1, 2, 3]]", "true", "null", "abc", "{}", "[[0.1, 0.2]]", "3*pi/4"]),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field_paths, values)
def test_scenario_parsing_never_crashes(path, value):
    """Any override gives either a valid scenario or a ScenarioError, never another exception."""
    try:
        sc = load_scenario("paper-sim", [f"{path}={value}"])
    except ScenarioError as exc:
        assert str(exc).strip()
    else:
        assert sc.dt > 0 and sc.q >= 1 and np.isfinite(sc.duration)


# ---------------------------------------------------------------- numerical health
def test_repair_covariance_lifts_bad_blocks_only(rng):
    L = rng.normal(size=(50, 3, 3))
    P = L @ np.swapaxes(L, -1, -2) + 0.1 * np.eye(3)
    P[3] = np.diag([1.0, -1e-3, 2.0])
    P[7, 0, 1] += 1e-9  # asymmetric, still positive definite
    out, bad = repair_covariance(P, 1e-9)
    assert bad.tolist() == [i == 3 for i in range(50)]
    assert np.linalg.eigvalsh(out).min() >= 1e-9 * (1 - 1e-6)
    np.testing.assert_array_equal(out, np.swapaxes(out, -1, -2))
    np.testing.assert_allclose(out[0], P[0])


def test_range_floor_and_control_guard():
    s = np.array([[1e-9, 2.0, 0.3], [-0.5, 2.0, 0.3]])
    assert (floor_range(s, 1e-3)[:, 0] == 1e-3).all()
    gains = ControlGains(k=np.array([[1.0, 1.0]]), d=np.array([0.1]))
    u = formation_control(s, np.array([[0.3, 2.0]]), np.array([0.3, 0.2]), gains)
    assert np.isfinite(u).all()


def test_gate_refuses_outlier_and_keeps_prediction():
    s = np.array([0.5, 1.0, 0.2])
    P = np.diag([0.01, 1e-4, 1e-4])
    R = np.diag([1e-4, 1e-4])
    gate = nis_gate_thresholds(0.999)
    good = ekf_update(s, P, np.array([1.005, 0.2]), R, gate=gate)
    bad = ekf_update(s, P, np.array([1.5, 0.2]), R, gate=gate)
    assert not good.rejected and bad.rejected
    np.testing.assert_array_equal(bad.s, s)
    np.testing.assert_array_equal(bad.P, P)
    forced = ekf_update(s, P, np.array([1.5, 0.2]), R, gate=gate, force=np.array(True))
    assert not forced.rejected and forced.s[1] > 1.2


# ---------------------------------------------------------------- faults in the loop
FAULTS = {
    "dropped frames 30 %": ["faults.drop_probability=0.3"],
    "blob lost 5 s": ["faults.blob_loss=[[1, 8, 5]]"],
    "spurious blobs 5 %": ["faults.spurious_probability=0.05"],
    "bearing outliers 5 %": ["faults.outlier_probability=0.05"],
}


@pytest.fixture(scope="module")
def gated_fault_free():
    """The fault-free run the fault cases are measured against (run once for all of them)."""
    return simulate(load_scenario("paper-sim", ["estimator.nis_gate=0.999"]), trials=15, seed=42)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(FAULTS))
def test_faults_survived_with_gate(name, gated_fault_free):
    """Every trial survives (finite, positive range) and the range error stays within the
    fault-free run's envelope widened by half."""
    base = gated_fault_free
    res = simulate(load_scenario("paper-sim", ["estimator.nis_gate=0.999"] + FAULTS[name]), trials=15, seed=42)
    assert np.isfinite(res.s_est).all() and (res.s_est[..., 0] > 0).all()
    rms = lambda r: np.sqrt(np.mean((r.s_true[..., 0] - r.s_est[..., 0]) ** 2))
    assert rms(res) < 1.5 * rms(base)
    assert sum(res.extra["faults"].values()) > 0


@pytest.mark.slow
def test_spurious_blobs_ungated_are_flagged_by_the_nis_alarm():
    res = simulate(load_scenario("paper-sim", ["faults.spurious_probability=0.05"]), trials=5, seed=1)
    clean = simulate(load_scenario("paper-sim"), trials=5, seed=1)
    assert res.summary()["health"]["diverging_follower_steps"] > 0.5 * res.nis.size
    # on the clean run the alarm is rare (its per-window false-alarm rate is 0.1 %)
    assert clean.summary()["health"]["diverging_follower_steps"] < 0.01 * clean.nis.size


def test_lost_follower_coasts_is_flagged_and_recovers():
    sc = load_scenario("paper-sim", ["faults.blob_loss=[[1, 8, 5]]", "estimator.nis_gate=0.999",
                                     "estimator.lost_timeout=2.0"])
    res = simulate(sc, trials=3, seed=5)
    t = res.t
    lost = (res.health[..., 0] & 2) > 0
    # flagged lost from 2 s into the window until the first measurement after it
    assert not lost[:, t < 10.0 - 1e-9].any()
    assert lost[:, (t > 10.05) & (t < 13.0)].all()
    assert not lost[:, t > 13.0 + 1e-9].any()
    assert not lost[..., :].any(axis=0)[t < 8].any()
    # coasting: the range variance grows while unseen
    var = res.P[:, :, 0, 0, 0]
    assert (np.diff(var[:, (t > 8.0) & (t < 13.0)], axis=1) > 0).all()
    # follower 2 is unaffected
    assert not (res.health[..., 1] & 2).any()
    # recovered: the range error shrinks back after re-acquisition on the arc
    err = np.abs(res.s_true[..., 0, 0] - res.s_est[..., 0, 0])
    assert err[:, (t > 16) & (t < 20)].mean() < 0.2


def test_stop_on_lost():
    sc = load_scenario("paper-sim", ["faults.blob_loss=[[2, 5, 4]]", "estimator.on_lost=stop",
                                     "duration=10"])
    res = simulate(sc, trials=1, seed=0)
    lost = (res.health[0, :, 1] & 2) > 0
    assert lost.any()
    np.testing.assert_array_equal(res.u_follower[0, lost, 1], 0.0)


# ---------------------------------------------------------------- nothing lost
def _campaign_cmd(out, extra=()):
    return ["campaign", "--out", str(out), "-n", "24", "--batch-size", "3", "--seed", "9",
            "--set", "duration=20", "--quiet", *extra]


def _cli(args, **kw):
    return subprocess.run([sys.executable, "-m", "omniform.cli", *args], **kw)


def _held(args, tmp_path, hold_after, **popen):
    """The campaign command held still once ``hold_after`` trials are saved (``held_cli``)."""
    from held_cli import held_process

    return held_process("omniform.campaigns.engine:run_campaign", hold_after, args,
                        tmp_path / "held", **popen)


def _finished_batches(out):
    return sorted((out / "batches").glob("batch-[0-9][0-9][0-9][0-9][0-9].npz"))


@pytest.mark.slow
def test_killed_campaign_resumes_to_identical_results(tmp_path):
    ref = tmp_path / "ref"
    _cli(_campaign_cmd(ref), check=True, timeout=600)
    out = tmp_path / "killed"
    proc = _held(_campaign_cmd(out), tmp_path, hold_after=6)  # two batches of 3 saved
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(_finished_batches(out)) == 2
    assert not (out / "summary.json").exists()
    # without --resume it refuses to touch the partial campaign
    r = _cli(_campaign_cmd(out), capture_output=True, text=True)
    assert r.returncode == EXIT_BAD_INPUT and "--resume" in r.stderr
    _cli(_campaign_cmd(out, ["--resume"]), check=True, timeout=600)
    a = json.loads((ref / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    assert b["batches_resumed"] == 2
    assert a["segments"] == b["segments"]
    assert (ref / "trials.csv").read_text() == (out / "trials.csv").read_text()


@pytest.mark.slow
def test_interrupted_campaign_says_how_to_resume(tmp_path):
    out = tmp_path / "int"
    proc = _held(_campaign_cmd(out), tmp_path, hold_after=3, stderr=subprocess.PIPE, text=True)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "1 finished batch(es)" in err and "--resume" in err
    assert len(_finished_batches(out)) == 1


@pytest.fixture
def sigint_raises():
    """Ctrl-C as a terminal delivers it, whatever this process inherited (started in the
    background by a shell without job control, it has SIGINT ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("options", [{}, {"compressed": True, "level": 1}], ids=["plain", "deflate-1"])
def test_an_interrupt_while_a_batch_is_written_leaves_it_whole(tmp_path, sigint_raises, options):
    """Ctrl-C at any moment of an atomic ``.npz`` write (the signal raised at every line the
    write runs in turn) surfaces as ``KeyboardInterrupt``, never as another error, and leaves
    the file absent or whole -- without the deferral, ``zipfile``'s cleanup turned some of
    these interrupts into a ``ValueError``, which the command reported as bad input (exit 3)."""
    from omniform.files import write_npz

    data = {"a": np.arange(6.0).reshape(2, 3), "b": np.array(3)}
    path = tmp_path / "batch-00000.npz"
    outcomes = set()
    n = 0
    while True:
        n += 1
        count = [0]

        def tracer(frame, event, arg, n=n):
            count[0] += 1
            if count[0] == n:
                signal.raise_signal(signal.SIGINT)
            return tracer

        path.unlink(missing_ok=True)
        sys.settrace(tracer)
        try:
            write_npz(path, data, **options)
            outcome = "completed"
        except KeyboardInterrupt:
            outcome = "interrupted"
        finally:
            sys.settrace(None)
        if path.exists():
            with np.load(path) as z:
                assert sorted(z.files) == ["a", "b"]
                np.testing.assert_array_equal(z["a"], data["a"])
        if outcome == "completed" and count[0] < n:
            break  # the signal point lies beyond the write: every point was tried
        assert outcome == "interrupted"
        outcomes.add(path.exists())
    assert outcomes == {False, True} and n > 100
    assert not list(tmp_path.glob("*.tmp"))


def test_write_npz_deflate_level_round_trips_and_checks_its_arguments(tmp_path):
    """Every writer of ``.npz`` files goes through ``write_npz``: the level-1 deflate of saved
    runs reads back exactly and is compressed; a level without compression, or out of 1-9,
    is refused before anything is written."""
    import zipfile

    from omniform.files import write_npz

    data = {"x": np.zeros((200, 50)), "k": np.arange(7)}
    path = write_npz(tmp_path / "run.npz", data, compressed=True, level=1)
    with np.load(path) as z:
        np.testing.assert_array_equal(z["x"], data["x"])
        np.testing.assert_array_equal(z["k"], data["k"])
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("x.npy")
        assert info.compress_type == zipfile.ZIP_DEFLATED and info.compress_size < info.file_size / 10
    for bad in ({"level": 1}, {"compressed": True, "level": 0}, {"compressed": True, "level": 10}):
        with pytest.raises(ValueError, match="level"):
            write_npz(tmp_path / "bad.npz", data, **bad)
    assert not list(tmp_path.glob("bad*"))


def test_fault_table_example_runs():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "examples" / "fault_injection.py"
    spec = importlib.util.spec_from_file_location("fault_injection", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = mod.fault_table(trials=2, seed=0, extra=["duration=3"])
    assert len(rows) == 2 * len(mod.FAULTS)
    assert all(r[2] <= r[3] == 2 for r in rows)


@pytest.mark.parametrize("options", [{}, {"compressed": True, "level": 1}], ids=["plain", "deflate-1"])
def test_write_npz_failure_is_a_file_error_and_leaves_no_temporary(tmp_path, options):
    """An ``.npz`` that cannot be written (here: its directory is a file) is refused as
    ``write_text`` refuses text -- a ``FileError`` naming the path -- with no ``.tmp`` left."""
    from omniform.files import FileError, write_npz

    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    with pytest.raises(FileError, match="cannot write"):
        write_npz(blocker / "out.npz", {"a": np.zeros(3)}, **options)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-a-dir"]
