"""A campaign setup built once and reused (as a sweep's worker does for every task of a grid
point) gives the numbers of a fresh build, and no batch writes into it."""

import numpy as np
import pytest

from omniform.campaigns.engine import prepare_campaign, run_campaign
from omniform.scenarios import load_scenario

CASES = {
    "soa counter, gate and faults": (["estimator.nis_gate=0.999", "faults.drop_probability=0.2",
                                      "faults.outlier_probability=0.05"], "auto", "counter"),
    "soa exact, process noise": (["truth.process_noise=true"], "auto", "exact"),
    "scalar ukf": (["estimator.kind=ukf"], "scalar", "exact"),
}


def _copy(static):
    return [np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in static]


@pytest.mark.parametrize("case", list(CASES))
def test_a_reused_setup_gives_the_numbers_of_a_fresh_one(case):
    sets, kernel, rng = CASES[case]
    sc = load_scenario("paper-sim", ["duration=3"] + sets)
    setup = prepare_campaign(sc, kernel, rng)
    before = _copy(setup.static)
    runs = [run_campaign(sc, seed=5, trial_indices=idx, rng=rng, kernel=kernel, setup=setup)
            for idx in (np.arange(0, 7), np.arange(7, 12), np.arange(0, 7))]
    for a, b in zip(before, setup.static, strict=True):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
    fresh = run_campaign(sc, seed=5, trials=12, rng=rng, kernel=kernel)
    for col in fresh.columns:
        got = np.concatenate([runs[0].trials[col], runs[1].trials[col]])
        np.testing.assert_array_equal(got, fresh.trials[col], err_msg=col)
        np.testing.assert_array_equal(runs[2].trials[col], runs[0].trials[col], err_msg=col)


def test_a_setup_is_only_taken_for_its_own_scenario_and_request():
    sc = load_scenario("paper-sim", ["duration=1"])
    setup = prepare_campaign(sc, "auto", "counter")
    other = load_scenario("paper-sim", ["duration=1"])
    with pytest.raises(ValueError, match="another scenario"):
        run_campaign(other, trials=2, rng="counter", setup=setup)
    with pytest.raises(ValueError, match="another scenario"):
        run_campaign(sc, trials=2, rng="exact", setup=setup)
