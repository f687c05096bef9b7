import json
from pathlib import Path

import numpy as np
import pytest

import omniform.simulation.closed_loop as closed_loop
from omniform.estimation import nees_band
from omniform.scenarios import load_scenario
from omniform.simulation import SimulationResult, leader_inputs, simulate, trial_seed_sequence

GOLDEN = Path(__file__).parent / "golden" / "paper_sim_short.json"


def _short(paper, **upd):
    return paper.model_copy(update={"duration": 2.0, **upd})


def test_leader_input_profile(paper):
    t = np.array([0.0, 5.99, 6.0, 6.01, 14.0, 14.01, 20.0, 27.5, 28.0, 30.0, 34.0, 39.9])
    w = leader_inputs(paper, t)[:, 1]
    straight = np.array([1, 1, 1, 0, 0, 1, 1, 0, 0, 1, 1, 0], dtype=bool)
    np.testing.assert_array_equal(w == 0, straight)
    np.testing.assert_allclose(w[~straight], np.pi / 8)
    np.testing.assert_allclose(leader_inputs(paper, t)[:, 0], 0.3)


def test_shapes_and_initial_conditions(paper):
    res = simulate(_short(paper), trials=3, seed=1)
    N, K, q = 3, 201, 2
    assert res.leader_pose.shape == (N, K, 3) and res.follower_pose.shape == (N, K, q, 3)
    assert res.s_true.shape == res.s_est.shape == (N, K, q, 3)
    assert res.P.shape == (N, K, q, 3, 3) and res.nees.shape == (K,) and res.det_j.shape == (N, K, q)
    from omniform.estimation.consistency import estimation_error

    s0 = np.broadcast_to(paper.followers.s0, (N, q, 3))
    np.testing.assert_allclose(estimation_error(res.s_true[:, 0], s0), 0, atol=1e-12)
    assert res.nees_band == nees_band(3, 6)


def test_same_seed_same_result_and_different_seed_differs(paper):
    a = simulate(_short(paper), trials=2, seed=5)
    b = simulate(_short(paper), trials=2, seed=5)
    c = simulate(_short(paper), trials=2, seed=6)
    np.testing.assert_array_equal(a.s_est, b.s_est)
    assert not np.array_equal(a.s_est, c.s_est)


def test_single_trial_replays_bit_for_bit(paper):
    full = simulate(_short(paper), trials=6, seed=11)
    alone = simulate(_short(paper), seed=11, trial_indices=[4])
    for name in ("s_true", "s_est", "P", "y", "u_follower", "follower_pose"):
        np.testing.assert_array_equal(getattr(alone, name)[0], getattr(full, name)[4])


def test_noise_chunk_size_does_not_change_draws(paper, monkeypatch):
    a = simulate(_short(paper), trials=2, seed=2)
    monkeypatch.setattr(closed_loop, "NOISE_CHUNK", 7)
    b = simulate(_short(paper), trials=2, seed=2)
    np.testing.assert_array_equal(a.y, b.y)


def test_truth_process_noise_changes_truth_only_when_enabled(paper):
    a = simulate(_short(paper), trials=1, seed=0)
    b = simulate(_short(paper, truth=paper.truth.model_copy(update={"process_noise": True})), trials=1, seed=0)
    # same measurement stream: the first measurement is identical, the truth then differs
    np.testing.assert_array_equal(a.y[:, 0], b.y[:, 0])
    assert np.abs(a.s_true[:, -1] - b.s_true[:, -1]).max() > 1e-3


def test_save_load_round_trip(paper, tmp_path):
    res = simulate(_short(paper), trials=2, seed=1)
    res.save(tmp_path)
    back = SimulationResult.load(tmp_path)
    for name in ("t", "s_true", "s_est", "P", "nees", "det_j", "u_leader", "u_follower"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.summary() == json.loads((tmp_path / "summary.json").read_text())


def test_summary_fields(paper):
    s = simulate(_short(paper, duration=8.0), trials=2, seed=0).summary()
    for key in ("scenario", "trials", "seed", "nees_band", "segments"):
        assert key in s
    assert [g["kind"] for g in s["segments"]] == ["straight", "arc"]
    assert s["segments"][0]["t0"] == 0.0 and s["segments"][1]["t1"] == 8.0
    for g in s["segments"]:
        for key in ("t0", "t1", "kind", "rho_error_rms", "formation_error_rms", "nees_in_band", "det_j_median_abs"):
            assert key in g


def _golden_numbers(res):
    s = res.summary()
    return {
        "segments": s["segments"],
        "s_est_last": res.s_est[:, -1].tolist(),
        "nees_sum": float(res.nees.sum()),
    }


def test_golden_short_run(paper):
    """Regression of a short run (regenerate with OMNIFORM_REGEN_GOLDEN=1 after a deliberate change)."""
    import os

    res = simulate(paper.model_copy(update={"duration": 8.0}), trials=3, seed=7)
    got = _golden_numbers(res)
    if os.environ.get("OMNIFORM_REGEN_GOLDEN"):
        GOLDEN.write_text(json.dumps(got, indent=1))
    want = json.loads(GOLDEN.read_text())
    np.testing.assert_allclose(got["s_est_last"], want["s_est_last"], rtol=1e-9, atol=1e-12)
    assert got["nees_sum"] == pytest.approx(want["nees_sum"], rel=1e-9)
    for g, w in zip(got["segments"], want["segments"], strict=True):
        assert g["kind"] == w["kind"]
        for key in ("rho_error_rms", "formation_error_rms", "nees_in_band", "det_j_median_abs"):
            assert g[key] == pytest.approx(w[key], rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_paper_claims_under_default_options(paper):
    """Sec. V-A: formation lost on straight tracts, NEES leaves its band there, det J near zero."""
    res = simulate(paper)
    seg = res.summary()["segments"]
    straight = [g for g in seg if g["kind"] == "straight"][1:]  # the first starts off formation
    arcs = [g for g in seg if g["kind"] == "arc"]
    for g in straight:
        assert g["formation_error_rms"] > 1.5 * max(a["formation_error_rms"] for a in arcs)
        assert g["nees_above_band"] > 0.1
        assert g["det_j_median_abs"] < 0.1 * min(a["det_j_median_abs"] for a in arcs)
    for a in arcs:
        # on arcs in formation det J ~ omega_L / rho_des = (pi/8)/0.3
        assert a["det_j_median_abs"] == pytest.approx(np.pi / 8 / 0.3, rel=0.2)


@pytest.mark.slow
def test_ekf_consistent_when_truth_matches_model(paper):
    """On an observable (arc-only) path with the truth driven by the filter's own process noise,
    the time-averaged NEES of a consistent filter lies inside the per-step 95 % band (the time
    average has a smaller spread than one step's average, so this bound is conservative)."""
    sc = load_scenario(
        "paper-sim",
        [
            "truth.process_noise=true",
            "estimator.initial_range_scale=1.0",
            "leader.segments=[{until: 20, v: 0.3, omega: pi/8}]",
            "duration=20",
        ],
    )
    res = simulate(sc, trials=30, seed=123)
    lo, hi = res.nees_band
    late = res.nees[res.t > 10.0].mean()
    assert lo < late < hi
    # without process noise in the truth the same filter is conservative: NEES below the band
    sc2 = sc.model_copy(update={"truth": sc.truth.model_copy(update={"process_noise": False})})
    assert simulate(sc2, trials=30, seed=123).nees[res.t > 10.0].mean() < lo


def test_trial_streams_are_the_children_of_the_trial_seed():
    from omniform.simulation.closed_loop import STREAM_FAULTS, stream_generators

    children = trial_seed_sequence(11, 5).spawn(4)
    for stream in range(4):
        a = stream_generators(11, [5], stream)[0].standard_normal(8)
        b = np.random.Generator(np.random.PCG64(children[stream])).standard_normal(8)
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(stream_generators(11, [5], STREAM_FAULTS)[0].random(4),
                              stream_generators(11, [6], STREAM_FAULTS)[0].random(4))
