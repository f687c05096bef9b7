import json

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.campaigns import run_campaign
from omniform.cli import EXIT_BAD_INPUT, app
from omniform.estimation.consistency import estimation_error
from omniform.scenarios import load_scenario
from omniform.scenarios.formation import formation_targets, with_followers
from omniform.simulation import simulate

runner = CliRunner()


def _short(paper, duration=8.0, **upd):
    return paper.model_copy(update={"duration": duration, **upd})


@pytest.mark.parametrize("process_noise", [False, True])
def test_fast_path_equals_reference_path(paper, process_noise):
    sc = _short(paper, truth=paper.truth.model_copy(update={"process_noise": process_noise}))
    ref = simulate(sc, trials=4, seed=3)
    fast = run_campaign(sc, trials=4, seed=3, record_every=1)
    ts = fast.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_true"], ref.s_true), 0, atol=1e-9)
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-12)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-8)
    np.testing.assert_allclose(ts["leader_pose"], ref.leader_pose, atol=1e-12)
    np.testing.assert_allclose(fast.nees, ref.nees, rtol=1e-8)
    for a, b in zip(fast.summary["segments"], ref.summary()["segments"], strict=True):
        assert a["kind"] == b["kind"]
        for key in ("rho_error_rms", "formation_error_rms", "det_j_median_abs", "nees_median"):
            assert a[key] == pytest.approx(b[key], rel=1e-8, abs=1e-12)
        for key in ("nees_in_band", "nees_above_band"):
            assert a[key] == pytest.approx(b[key], abs=2 / 800)  # at most a sample on a band edge


def test_fast_path_with_many_followers_equals_reference(paper):
    sc = with_followers(_short(paper, duration=3.0), 7, "circle")
    ref = simulate(sc, trials=2, seed=1)
    fast = run_campaign(sc, trials=2, seed=1, record_every=10)
    np.testing.assert_allclose(estimation_error(fast.timeseries["s_est"], ref.s_est[:, ::10]), 0, atol=1e-9)


def test_batches_do_not_change_results_and_trials_replay_alone(paper):
    sc = _short(paper, duration=4.0)
    one = run_campaign(sc, trials=9, seed=5, batch_size=100)
    many = run_campaign(sc, trials=9, seed=5, batch_size=2)
    for col in one.columns:
        np.testing.assert_array_equal(one.trials[col], many.trials[col])
    alone = run_campaign(sc, seed=5, trial_indices=[6])
    for col in one.columns:
        assert alone.trials[col][0] == one.trials[col][6]


def test_formation_shapes():
    w = formation_targets("wedge", 4, 0.3)
    np.testing.assert_allclose(w[:, 0], [0.3, 0.3, 0.6, 0.6])
    np.testing.assert_allclose(np.abs(w[:, 1]), 3 * np.pi / 4)
    assert np.sign(w[0, 1]) != np.sign(w[1, 1])
    line = formation_targets("line", 3, 0.5)
    np.testing.assert_allclose(line, [[0.5, np.pi], [1.0, np.pi], [1.5, np.pi]])
    c = formation_targets("circle", 40, 0.3)
    pts = c[:, :1] * np.column_stack([np.cos(c[:, 1]), np.sin(c[:, 1])])
    gaps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert gaps.min() >= 0.3 * 0.99
    with pytest.raises(ValueError, match="shape"):
        formation_targets("star", 3, 0.3)


def test_generated_formation_scales(paper):
    for q in (1, 16):
        sc = with_followers(paper, q)
        assert sc.q == q
        res = run_campaign(sc.model_copy(update={"duration": 2.0}), trials=3, seed=0)
        assert res.summary["follower_steps"] == 3 * 201 * q
        assert np.isfinite(res.nees).all()


def test_campaign_cli(tmp_path):
    out = tmp_path / "c"
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "5", "--followers", "3", "--set", "duration=3"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["trials"] == 5 and s["followers"] == 3 and s["follower_steps"] == 5 * 301 * 3
    assert s["wall_time_s"] > 0 and len(s["segments"]) == 1
    rows = (out / "trials.csv").read_text().strip().splitlines()
    assert len(rows) == 6 and rows[0].startswith("trial,seed,")
    # existing output is never overwritten silently
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "5", "--set", "duration=3"])
    assert r.exit_code == EXIT_BAD_INPUT and "--resume" in r.output


def test_resume_gives_identical_results(paper, tmp_path):
    sc = _short(paper, duration=3.0)
    full = run_campaign(sc, trials=6, seed=2, batch_size=2)
    out = tmp_path / "r"
    run_campaign(sc, trials=6, seed=2, batch_size=2, out_dir=out)
    # simulate an interruption after the first batch: remove the others
    for p in sorted((out / "batches").glob("batch-*.npz"))[1:]:
        p.unlink()
    with pytest.raises(ValueError, match="--resume"):
        run_campaign(sc, trials=6, seed=2, batch_size=2, out_dir=out)
    resumed = run_campaign(sc, trials=6, seed=2, batch_size=2, out_dir=out, resume=True)
    assert resumed.summary["batches_resumed"] == 1
    for col in full.columns:
        np.testing.assert_array_equal(resumed.trials[col], full.trials[col])
    np.testing.assert_array_equal(resumed.nees, full.nees)
    with pytest.raises(ValueError, match="another configuration"):
        run_campaign(sc, trials=6, seed=3, batch_size=2, out_dir=out, resume=True)


#: (scenario, overrides, health flags that must occur in the run): the scalar kernel with every
#: estimator feature around every compiled estimator, controller and the safety filter
SCALAR_CASES = {
    "active+gate": ("paper-sim-active", ["estimator.nis_gate=0.999", "faults.outlier_probability=0.1"],
                    ("rejected_steps",)),
    "outliers+spurious+alarm": ("paper-sim-active", ["estimator.nis_gate=0.99", "faults.outlier_probability=0.1",
                                                     "faults.spurious_probability=0.05"],
                                ("rejected_steps", "diverging_steps")),
    "ukf+drops": ("paper-sim", ["estimator.kind=ukf", "estimator.nis_gate=0.99",
                                "faults.drop_probability=0.3", "controller.kind=sinusoid"], ()),
    "iekf+lost+stop": ("paper-sim", ["estimator.kind=iekf", "faults.blob_loss=[[1,0.5,2.0]]",
                                     "estimator.lost_timeout=0.5", "estimator.on_lost=stop"],
                       ("lost_steps",)),
    "mp-ekf+d0": ("paper-sim-d0", ["estimator.kind=mp-ekf", "faults.drop_probability=0.2"], ()),
    "safety+drops": ("crossing-safe", ["faults.drop_probability=0.2", "estimator.nis_gate=0.99"], ()),
    "repair": ("paper-sim", ["estimator.eigenvalue_floor=1e-3", "faults.drop_probability=0.1"],
               ("repaired_steps",)),
}

_HEALTH_BITS = {"rejected_steps": 1, "lost_steps": 2, "diverging_steps": 4, "repaired_steps": 8}


@pytest.mark.parametrize("case", list(SCALAR_CASES))
def test_scalar_kernel_with_every_loop_feature_equals_simulate(case):
    """Gate, faults, lost follower (and stop), NIS alarm and repair in the scalar kernel: the
    numbers of ``simulate`` with the same seed, and the same health counts."""
    name, sets, must = SCALAR_CASES[case]
    sc = load_scenario(name, ["duration=4"] + sets)
    ref = simulate(sc, trials=3, seed=2)
    fast = run_campaign(sc, trials=3, seed=2, record_every=1, kernel="scalar")
    assert fast.summary["kernel"] == "scalar"
    ts = fast.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-9)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-9)
    np.testing.assert_allclose(ts["follower_pose"], ref.follower_pose, atol=1e-9)
    np.testing.assert_allclose(ts["nis"], ref.nis, atol=1e-8)
    np.testing.assert_allclose(fast.nees, ref.nees, rtol=1e-8)
    for col, bit in _HEALTH_BITS.items():
        expected = ((ref.health & bit) > 0).sum(axis=(1, 2))
        np.testing.assert_array_equal(fast.trials[col], expected, err_msg=col)
    for col in must:  # the feature acted in this run
        assert fast.trials[col].sum() > 0, col
    for ra, rb in zip(fast.summary["segments"], ref.summary()["segments"], strict=True):
        for key in ("rho_error_rms", "formation_error_rms", "min_inter_robot_distance"):
            assert ra[key] == pytest.approx(rb[key], rel=1e-8, abs=1e-12), key


def test_particle_filter_campaign_equals_simulate():
    """``estimator.kind=pf`` runs in campaigns (the step-by-step path, the filter's compiled
    particle loops): the numbers of ``simulate`` with the same draws, whatever the batches,
    because every trial draws its particles, process noise and resampling from its own
    streams."""
    sc = load_scenario("paper-sim", ["duration=2", "estimator.kind=pf", "estimator.pf.particles=64",
                                     "estimator.nis_gate=0.99", "faults.drop_probability=0.2"])
    ref = simulate(sc, trials=5, seed=2)
    fast = run_campaign(sc, trials=5, seed=2, record_every=1, batch_size=2)
    assert fast.summary["kernel"] == "stepwise" and "pf" in fast.summary["notes"][0]
    ts = fast.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-9)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-9)
    np.testing.assert_allclose(fast.nees, ref.nees, rtol=1e-9)
    a, b = fast.summary, ref.summary()
    for ra, rb in zip(a["segments"], b["segments"], strict=True):
        for key in ("rho_error_rms", "formation_error_rms", "det_j_median_abs", "nees_median",
                    "min_inter_robot_distance", "bearing_formation_error_rms"):
            assert ra[key] == pytest.approx(rb[key], rel=1e-9, abs=1e-12), key
        for key, val in rb["control_effort"].items():
            assert ra["control_effort"][key] == pytest.approx(val, rel=1e-9), key
    for col, bit in _HEALTH_BITS.items():
        np.testing.assert_array_equal(fast.trials[col], ((ref.health & bit) > 0).sum(axis=(1, 2)))
    assert fast.trials["rejected_steps"].sum() > 0
    # a trial replays alone: the same draws; numpy's arithmetic over a batch of another size
    # may round the last bit differently
    alone = run_campaign(sc, seed=2, trial_indices=[3])
    for col in fast.columns:
        assert alone.trials[col][0] == pytest.approx(fast.trials[col][3], rel=1e-12, abs=1e-15), col


def test_particle_filter_campaign_cli(tmp_path):
    out = tmp_path / "pf"
    r = runner.invoke(app, ["campaign", "--out", str(out), "-n", "2", "--set", "duration=1",
                            "--set", "estimator.kind=pf", "--set", "estimator.pf.particles=32"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["kernel"] == "stepwise" and s["trials"] == 2
