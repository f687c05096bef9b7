"""The Stone Soup baseline of the benchmarks runs the same closed loop as omniform: for the same
seeds it sees the same noise and gives the same estimates (1e-9), so the benchmarks compare
implementations of one computation."""

import importlib.util
from pathlib import Path

import numpy as np

from omniform.estimation.consistency import estimation_error
from omniform.simulation import simulate

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "baseline_stonesoup.py"
_spec = importlib.util.spec_from_file_location("baseline_stonesoup", _PATH)
baseline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(baseline)


def test_stonesoup_baseline_equals_omniform(paper):
    sc = paper.model_copy(update={"duration": 3.0})
    base = baseline.run_baseline(sc, trials=2, seed=11)
    ref = simulate(sc, trials=2, seed=11)
    np.testing.assert_allclose(estimation_error(base["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(base["P"], ref.P, atol=1e-12)
    np.testing.assert_allclose(base["u_follower"], ref.u_follower, atol=1e-9)


def test_stonesoup_innovations_wrap_across_the_half_turn():
    """A measured bearing just past +pi against a prediction just below it is a small innovation
    (Stone Soup's Bearing arithmetic), not a jump of 2 pi."""
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.types.angle import Bearing
    from stonesoup.types.array import CovarianceMatrix, StateVector
    from stonesoup.types.detection import Detection
    from stonesoup.types.hypothesis import SingleHypothesis
    from stonesoup.types.state import GaussianState
    from stonesoup.updater.kalman import ExtendedKalmanUpdater

    upd = ExtendedKalmanUpdater(LinearGaussian(ndim_state=3, mapping=(1, 2),
                                               noise_covar=CovarianceMatrix(np.eye(2) * 1e-4)))
    prior = GaussianState(StateVector([1.0, np.pi - 0.01, 0.0]), CovarianceMatrix(np.eye(3) * 1e-4))
    det = Detection(StateVector([Bearing(-np.pi + 0.01), Bearing(0.0)]), measurement_model=upd.measurement_model)
    post = upd.update(SingleHypothesis(prior, det))
    # halfway between the two in angle: pi (or -pi), not 0
    assert abs(abs(float(post.state_vector[1, 0])) - np.pi) < 1e-9
