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


_TYPED_BLOCKS = r"""
import json
import numpy as np
from omniform import compiled
from omniform.estimation import blocks as eb
from omniform.estimation.registry import make_estimator
from omniform.scenarios import load_scenario

NAMES = ("ekf_update_block", "ekf_predict_block", "ukf_update_block", "ukf_predict_block",
         "iekf_smooth_block", "iekf_linearize_block", "inverse_range_block")
q = 2
for kind in ("ekf", "ukf"):
    before = {n: len(getattr(eb, n).signatures) for n in NAMES}
    est = eb.estimator_params(make_estimator(load_scenario("paper-sim", [f"estimator.kind={kind}"]).estimator))
    x, Px, Pp = np.zeros((q, 13)), np.zeros((q, 3, 9)), np.zeros((q, 3, 3))
    x[:, 0] = 1.0
    Px[:, :, :3] = np.eye(3)
    compiled.estimator_update_block(est, x, Px, 0, eb.Measurement(0.1, 0.2, 1.0, 1.0),
                                    eb.MeasurementCovariance(1e-3, 0.0, 1e-3), eb.Gate(np.inf, np.inf, False),
                                    0.05, 0.0, Pp)
    compiled.estimator_predict_block(est, 0, (1.0, 0.1, 0.2), Pp, eb.Inputs(0.1, 0.0, 0.1, 0.0, 0.2, 0.1),
                                     eb.Trig(1.0, 0.0, 1.0, 0.0), np.zeros((q, 3, 3)), 1.0, x, Px)
    print(json.dumps({n: len(getattr(eb, n).signatures) - before[n] for n in NAMES}))

import numba as nb

CONTROL = ("_sinusoid_control", "_active_control", "_dynamic_extension_control", "safety_block")


@nb.njit
def control(ctrl, safe, cst, s_post, u, d, active, A, b, C):
    v = compiled.controller_block(ctrl, cst, 0, 1.0, 0.1, 0.2, 0.01, (1.0, 0.0, 1.0, 0.0),
                                  compiled.Formation(1.0, 0.5, 1.0, 1.0, 0.2), 0.1, 0.0, 0.1,
                                  compiled.Limits(0.05, 1.0, 1.0, False, False))
    compiled.safety_stage(safe, s_post, u, 0.1, d, active, A, b, C)
    return v


for ctrl, safe in ((compiled.PaperControl(), compiled.SafetyFilter(False, 0.0, 0.0)),
                   (compiled.ActiveControl(0.3, 1.0, 0.2, 0.05, 2.0), compiled.SafetyFilter(True, 0.5, 1.0))):
    before = {n: len(getattr(compiled, n).signatures) for n in CONTROL}
    s_post = np.array([[1.0, 0.1, 0.2], [1.5, -0.4, 0.1]])
    control(ctrl, safe, np.zeros((q, 2)), s_post, np.ones((q, 2)), np.full(q, 0.2), np.zeros(q, np.bool_),
            np.empty((q, 2)), np.empty(q), np.empty((1 + q + q * (q - 1) // 2, 2)))
    print(json.dumps({n: len(getattr(compiled, n).signatures) - before[n] for n in CONTROL}))
"""


@pytest.mark.slow
def test_the_scalar_host_compiles_only_the_components_it_is_given(tmp_path):
    """From an empty cache, the scalar host's update and prediction for the EKF's parameter
    bundle type the EKF's blocks and none of the unscented filter's, the iterated EKF's or the
    inverse-range EKF's (the bundle's class chooses them when the host compiles); the UKF's
    bundle, next in the same process, types the UKF's blocks and nothing of the others. The
    same for the controller's bundle. The safety filter is a switch of its bundle: it compiles
    with the first loop, switched off, and not again for a loop that switches it on."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), OMNIFORM_QUIET_COMPILE="1")
    r = subprocess.run([sys.executable, "-c", _TYPED_BLOCKS], capture_output=True, text=True, env=env,
                       check=True)
    ekf, ukf, paper, active = (json.loads(line) for line in r.stdout.strip().splitlines()[-4:])
    assert ekf["ekf_update_block"] == 1 and ekf["ekf_predict_block"] == 1, ekf
    assert all(ekf[n] == 0 for n in ("ukf_update_block", "ukf_predict_block", "iekf_smooth_block",
                                     "iekf_linearize_block", "inverse_range_block")), ekf
    assert ukf["ukf_update_block"] == 1 and ukf["ukf_predict_block"] == 1, ukf
    assert all(ukf[n] == 0 for n in ("ekf_update_block", "iekf_smooth_block", "iekf_linearize_block",
                                     "inverse_range_block")), ukf
    # the controller likewise: the paper's law compiles no other controller; the excitation
    # compiles its own. The filter (one function, called) compiled with the first loop, off.
    assert paper == {"_sinusoid_control": 0, "_active_control": 0, "_dynamic_extension_control": 0,
                     "safety_block": 1}, paper
    assert active == {"_sinusoid_control": 0, "_active_control": 1, "_dynamic_extension_control": 0,
                      "safety_block": 0}, active
