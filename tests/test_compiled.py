"""The compiled on-robot step equals the numpy step the simulation runs."""

import numpy as np
import pytest

from omniform.compiled import repair
from omniform.estimation.consistency import estimation_error
from omniform.estimation.health import repair_covariance
from omniform.robot import FormationNode
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

CASES = {
    "paper": [],
    "gate + outliers": ["estimator.nis_gate=0.999", "faults.outlier_probability=0.05"],
    "lost + stop": ["faults.blob_loss=[[1, 3, 3]]", "estimator.on_lost=stop", "estimator.lost_timeout=1.0"],
    "drops + saturation": ["faults.drop_probability=0.3", "controller.v_max=0.4", "controller.omega_max=2.0"],
}


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_node_equals_numpy_node(case):
    sc = load_scenario("paper-sim", ["duration=8"] + CASES[case])
    res = simulate(sc, trials=1, seed=4)
    fast = FormationNode.from_scenario(sc, compiled=True)
    ref = FormationNode.from_scenario(sc, compiled=False)
    flags = {"rejected": 0, "lost": 0}
    for k in range(res.t.size):
        a = fast.step(res.y[0, k], res.u_leader[k])
        b = ref.step(res.y[0, k], res.u_leader[k])
        np.testing.assert_allclose(estimation_error(a.s, b.s), 0, atol=1e-12)
        np.testing.assert_allclose(a.P, b.P, atol=1e-14)
        np.testing.assert_allclose(a.u_follower, b.u_follower, atol=1e-10)
        np.testing.assert_allclose(a.nis, b.nis, rtol=1e-9, atol=1e-12)
        for name in ("rejected", "lost", "diverging"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        flags["rejected"] += int(a.rejected.sum())
        flags["lost"] += int(a.lost.sum())
        # and both reproduce the simulation itself
        np.testing.assert_allclose(estimation_error(a.s, res.s_est[0, k]), 0, atol=1e-12)
    if "gate" in case:
        assert flags["rejected"] > 0
    if "lost" in case:
        assert flags["lost"] > 0
    pa, pb = fast.prior, ref.prior
    np.testing.assert_array_equal(pa.unseen, pb.unseen)
    np.testing.assert_allclose(pa.nis_ring, pb.nis_ring, rtol=1e-9, atol=1e-12)


def test_compiled_repair_equals_numpy_repair(rng):
    L = rng.normal(size=(20, 3, 3))
    P = L @ np.swapaxes(L, -1, -2)
    P[2] = np.diag([1.0, -1e-3, 2.0])
    P[5] = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    P[9, 1, 1] = np.nan
    ref, bad = repair_covariance(P, 1e-9)
    for i in range(20):
        Q = P[i].copy()
        assert repair(Q, 1e-9) == bad[i]
        np.testing.assert_allclose(Q, ref[i], atol=1e-12)
