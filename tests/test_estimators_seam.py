"""The estimator seam: registry, declared capabilities, refusals derived from them, and every
compiled block equal to its numpy estimator in the campaign kernel and the on-robot step."""

import numpy as np
import pytest

from omniform.campaigns import run_campaign
from omniform.campaigns import engine
from omniform.campaigns.engine import check_campaign_scenario
from omniform.estimation.base import Capabilities, refusal, requested_features
from omniform.estimation.registry import make_estimator, registry
from omniform.estimation.consistency import estimation_error
from omniform.robot import FormationNode
from omniform.scenarios import load_scenario
from omniform.scenarios.config import Estimator as EstimatorConfig
from omniform.simulation import simulate
from omniform.simulation.closed_loop import HEALTH_REPAIRED

COMPILED = [kind for kind, cls in registry().items() if cls.compiled is not None]


def test_every_configurable_kind_is_registered():
    kinds = EstimatorConfig.model_fields["kind"].annotation.__args__
    reg = registry()
    assert set(kinds) <= set(reg)
    for kind in kinds:
        est = make_estimator(load_scenario("paper-sim", [f"estimator.kind={kind}"]).estimator)
        assert est.kind == kind
        assert isinstance(est.params, est.Params)
        assert isinstance(est.capabilities, Capabilities)


@pytest.mark.parametrize("kind", COMPILED)
@pytest.mark.parametrize("extra", [[], ["estimator.eigenvalue_floor=1e-3"]])
def test_campaign_kernel_equals_simulate(kind, extra):
    sc = load_scenario("paper-sim", ["duration=8", f"estimator.kind={kind}"] + extra)
    assert check_campaign_scenario(sc) is None
    ref = simulate(sc, trials=3, seed=2)
    fast = run_campaign(sc, trials=3, seed=2, record_every=1)
    ts = fast.timeseries
    if extra:  # the floor is high enough to act, so the kernel must repair as simulate does
        assert ((ref.health & HEALTH_REPAIRED) > 0).sum() > 10
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-9)
    np.testing.assert_allclose(fast.nees, ref.nees, rtol=1e-8)


@pytest.mark.parametrize("kind", COMPILED)
def test_compiled_node_equals_numpy_node(kind):
    sc = load_scenario("paper-sim", ["duration=6", f"estimator.kind={kind}", "estimator.nis_gate=0.999",
                                     "faults.drop_probability=0.2"])
    res = simulate(sc, trials=1, seed=4)
    fast = FormationNode.from_scenario(sc, compiled=True)
    ref = FormationNode.from_scenario(sc, compiled=False)
    for k in range(res.t.size):
        a = fast.step(res.y[0, k], res.u_leader[k])
        b = ref.step(res.y[0, k], res.u_leader[k])
        np.testing.assert_allclose(estimation_error(a.s, b.s), 0, atol=1e-10)
        np.testing.assert_allclose(a.P, b.P, atol=1e-10, rtol=1e-9)
        np.testing.assert_allclose(estimation_error(a.s, res.s_est[0, k]), 0, atol=1e-10)
    np.testing.assert_allclose(fast.prior.s, ref.prior.s, atol=1e-10)


def test_requested_features_follow_the_scenario():
    plain = requested_features(load_scenario("paper-sim"))
    assert set(plain) == {"range_floor", "covariance_repair"}
    gated = requested_features(load_scenario("paper-sim", ["estimator.nis_gate=0.99"]))
    assert {"gating", "lost_follower"} <= set(gated)
    assert "estimator.nis_gate" in gated["gating"]
    vision = requested_features(load_scenario("paper-experiment"))
    assert "missing_measurements" in vision


def test_refusals_come_from_the_declarations(monkeypatch):
    sc = load_scenario("paper-sim", ["estimator.nis_gate=0.99"])
    assert check_campaign_scenario(sc) is None  # the scalar kernel declares the gate
    # a kernel that did not declare the gate and the lost-follower logic would refuse it: the
    # refusal is nothing but the declaration
    paths = dict(engine.PATHS)
    paths["scalar"] = paths["scalar"]._replace(loop=Capabilities(covariance_repair=True, range_floor=True))
    monkeypatch.setattr(engine, "PATHS", paths)
    why = check_campaign_scenario(sc)
    assert "gating" in why and "estimator.nis_gate=0.99" in why
    assert refusal(sc, Capabilities(), "x") .startswith("x does not implement")
    assert refusal(sc, None, "x") == "x does not exist"


def test_campaign_refuses_an_estimator_without_compiled_path(monkeypatch):
    cls = registry()["ekf"]
    monkeypatch.setattr(cls, "compiled", None)
    sc = load_scenario("paper-sim", ["duration=1"])
    assert "no compiled path" in check_campaign_scenario(sc)
    with pytest.raises(ValueError, match="no compiled path"):
        run_campaign(sc, trials=1, kernel="scalar")
    # nothing is left without a campaign: the step-by-step path runs the numpy estimator
    assert run_campaign(sc, trials=1).summary["kernel"] == "stepwise"
    with pytest.raises(ValueError, match="no compiled block"):
        FormationNode.from_scenario(sc, compiled=True)
    assert FormationNode.from_scenario(sc).compiled is False
