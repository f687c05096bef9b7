"""The filterpy baseline of the benchmarks runs the same closed loop as omniform.

For the same seeds it must see the same noise and give the same estimates, to 1e-9, so that the
benchmarks compare two implementations of one computation.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from omniform.estimation.consistency import estimation_error
from omniform.robot import FormationNode
from omniform.scenarios.formation import with_followers
from omniform.simulation import simulate

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "baseline_filterpy.py"
_spec = importlib.util.spec_from_file_location("baseline_filterpy", _PATH)
baseline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(baseline)


def _assert_same_run(base, ref):
    np.testing.assert_allclose(estimation_error(base["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(estimation_error(base["s_true"], ref.s_true), 0, atol=1e-9)
    np.testing.assert_allclose(base["P"], ref.P, atol=1e-12)
    np.testing.assert_allclose(base["u_follower"], ref.u_follower, atol=1e-9)
    np.testing.assert_allclose(base["leader_pose"], ref.leader_pose, atol=1e-12)


@pytest.mark.slow
def test_baseline_equals_omniform_on_the_paper_scenario(paper):
    # the whole 40 s run: estimates stay equal through every straight tract and arc
    base = baseline.run_baseline(paper, trials=2, seed=7)
    ref = simulate(paper, trials=2, seed=7)
    _assert_same_run(base, ref)


def test_baseline_replays_trials_and_follows_truth_noise_and_saturation(paper):
    sc = with_followers(paper.model_copy(update={"duration": 3.0}), 3, "circle")
    sc = sc.model_copy(
        update={
            "truth": sc.truth.model_copy(update={"process_noise": True}),
            "controller": sc.controller.model_copy(update={"v_max": 0.35, "omega_max": 1.0}),
        }
    )
    base = baseline.run_baseline(sc, trials=0, seed=11, trial_indices=[4, 1])
    ref = simulate(sc, seed=11, trial_indices=[4, 1])
    _assert_same_run(base, ref)
    assert np.any(np.abs(ref.u_follower[..., 1]) == 1.0)  # saturation was exercised


def test_filterpy_step_equals_formation_node(paper):
    node = FormationNode.from_scenario(paper)
    filters = baseline.make_filters(paper, node.params)
    rng = np.random.default_rng(3)
    y = np.array([[2.18, 1.05], [-1.88, 0.52]])
    for _ in range(50):
        y_k = y + 0.01 * rng.standard_normal(y.shape)
        out = node.step(y_k, [0.3, np.pi / 8])
        s, P, u_f = baseline.filterpy_step(filters, y_k, (0.3, np.pi / 8), node.params)
        np.testing.assert_allclose(estimation_error(s, out.s), 0, atol=1e-12)
        np.testing.assert_allclose(P, out.P, atol=1e-14)
        np.testing.assert_allclose(u_f, out.u_follower, atol=1e-12)


def test_baseline_refuses_what_it_does_not_model(paper):
    gated = paper.model_copy(update={"estimator": paper.estimator.model_copy(update={"nis_gate": 0.999})})
    with pytest.raises(ValueError, match="gate"):
        baseline.run_baseline(gated, trials=1, seed=0)
