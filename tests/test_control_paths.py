"""Every controller kind runs the same in the reference loop, the campaign kernel and the
compiled on-robot step, and its summary measurements agree between the loops."""

import numpy as np
import pytest

from omniform.campaigns import run_campaign
from omniform.estimation.consistency import estimation_error
from omniform.robot import FormationNode
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

#: (scenario, overrides): one case per controller kind, and the safety filter
CASES = {
    "paper": ("paper-sim", ["duration=4"]),
    "sinusoid": ("paper-sim", ["duration=4", "controller.kind=sinusoid"]),
    "active": ("paper-sim-active", ["duration=4"]),
    "dynamic-extension": ("paper-sim-d0", ["duration=4"]),
    "safety": ("crossing-safe", ["duration=4"]),
    "active+safety": ("paper-sim-active", ["duration=4", "controller.safety_distance=0.25"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_campaign_kernel_equals_reference_loop(case):
    name, sets = CASES[case]
    sc = load_scenario(name, sets)
    ref = simulate(sc, trials=3, seed=2)
    fast = run_campaign(sc, trials=3, seed=2, record_every=1)
    ts = fast.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-8)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-7)
    np.testing.assert_allclose(ts["follower_pose"], ref.follower_pose, atol=1e-9)
    a, b = fast.summary, ref.summary()
    for ra, rb in zip(a["segments"], b["segments"], strict=True):
        for key in ("rho_error_rms", "formation_error_rms", "bearing_formation_error_rms",
                    "min_inter_robot_distance"):
            assert ra[key] == pytest.approx(rb[key], rel=1e-7, abs=1e-12), key
        for key, val in rb["control_effort"].items():
            assert ra["control_effort"][key] == pytest.approx(val, rel=1e-7, abs=1e-12), key
    assert a["min_inter_robot_distance"] == pytest.approx(b["min_inter_robot_distance"], rel=1e-9)
    for key, val in b["control_effort"].items():
        assert a["control_effort"][key] == pytest.approx(val, rel=1e-7), key
    if "safety" in case:
        assert ref.summary()["health"]["safety_filter_steps"] > 0


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_node_equals_numpy_node(case):
    name, sets = CASES[case]
    sc = load_scenario(name, sets)
    res = simulate(sc, trials=1, seed=4)
    fast = FormationNode.from_scenario(sc, compiled=True)
    ref = FormationNode.from_scenario(sc, compiled=False)
    for k in range(res.t.size):
        a = fast.step(res.y[0, k], res.u_leader[k])
        b = ref.step(res.y[0, k], res.u_leader[k])
        np.testing.assert_allclose(a.u_follower, b.u_follower, atol=1e-9)
        np.testing.assert_array_equal(a.safety_active, b.safety_active)
        np.testing.assert_allclose(a.u_follower, res.u_follower[0, k], atol=1e-9)
        np.testing.assert_allclose(estimation_error(a.s, res.s_est[0, k]), 0, atol=1e-10)
