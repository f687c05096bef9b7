"""Campaign conformance: every registered estimator and controller on every campaign path, with
every loop capability. What a path declares (``omniform.campaigns.engine.PATHS`` with the
components' own declarations) runs and equals ``simulate`` with the same seed to 1e-9 (exact
noise streams); what it does not declare is refused with a message naming the capability or the
component. The expected coverage is spelled out below, so that a declaration that silently
shrinks fails here too."""

from functools import lru_cache

import numpy as np
import pytest

from omniform.campaigns import run_campaign
from omniform.campaigns.engine import PATHS, path_refusal, select_kernel
from omniform.control.base import CONTROLLERS
from omniform.estimation.registry import registry
from omniform.estimation.consistency import estimation_error
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

TRIALS, SEED = 2, 7
SHORT = ["duration=1.5", "estimator.pf.particles=32"]

#: capability -> (overrides that turn it on, words of its refusal)
FEATURES = {
    "plain": ([], None),
    "gating": (["estimator.nis_gate=0.9"], "gating"),
    # with the gate, as a run with outliers and spurious blobs needs it: ungated, they drive
    # rho_hat to its floor, and in that diverged filter the last bits by which a compiled block
    # and its numpy estimator differ grow past 1e-9
    "faults": (["faults.outlier_probability=0.1", "faults.spurious_probability=0.05",
                "faults.drop_probability=0.2", "estimator.nis_gate=0.999"], "sensor faults"),
    "lost_follower": (["faults.blob_loss=[[1,0.2,0.8]]", "estimator.lost_timeout=0.3",
                       "estimator.on_lost=stop"], "lost follower"),
    "safety_filter": (["controller.safety_distance=0.25"], "safety filter"),
    "covariance_repair": (["estimator.eigenvalue_floor=1e-3"], None),  # always declared
}
ESTIMATORS = sorted(registry())
#: controller kind -> (scenario, overrides)
CONTROLLER_CASES = {
    "paper": ("paper-sim", []),
    "sinusoid": ("paper-sim", ["controller.kind=sinusoid"]),
    "active": ("paper-sim-active", []),
    "dynamic-extension": ("paper-sim-d0", []),
}
_HEALTH_BITS = {"rejected_steps": 1, "lost_steps": 2, "diverging_steps": 4, "repaired_steps": 8}


def _expected_refused(path, estimator="ekf", controller="paper", feature="plain") -> bool:
    """The coverage the paths are meant to have (a copy of the declarations in words)."""
    if path == "soa":
        return estimator == "pf" or controller != "paper" or feature == "safety_filter"
    if path == "scalar":
        return estimator == "pf"
    return False  # the step-by-step path runs whatever simulate runs with the angle sensor


@lru_cache(maxsize=None)
def _scenario(name, sets):
    return load_scenario(name, SHORT + list(sets))


@lru_cache(maxsize=None)
def _reference(name, sets):
    return simulate(_scenario(name, sets), trials=TRIALS, seed=SEED, bound=False)


def _check(name, sets, path, refused_expected, words):
    sc = _scenario(name, sets)
    why = path_refusal(sc, PATHS[path])
    assert (why is not None) == refused_expected, why
    if why is not None:
        assert any(w in why for w in words), why
        with pytest.raises(ValueError, match="use `omniform simulate"):
            run_campaign(sc, trials=TRIALS, seed=SEED, kernel=path)
        return
    ref = _reference(name, sets)
    fast = run_campaign(sc, trials=TRIALS, seed=SEED, record_every=1, kernel=path, rng="exact")
    assert fast.summary["kernel"] == path
    ts = fast.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-9)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-9)
    np.testing.assert_allclose(ts["follower_pose"], ref.follower_pose, atol=1e-9)
    np.testing.assert_allclose(fast.nees, ref.nees, rtol=1e-8)
    for col, bit in _HEALTH_BITS.items():
        np.testing.assert_array_equal(fast.trials[col], ((ref.health & bit) > 0).sum(axis=(1, 2)),
                                      err_msg=col)


@pytest.mark.parametrize("feature", list(FEATURES))
@pytest.mark.parametrize("path", list(PATHS))
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_estimator_capability_on_path(estimator, path, feature):
    sets, word = FEATURES[feature]
    words = [word] if word else []
    words += [f"'{estimator}'", f"estimator.kind={estimator}"]  # a component it has no block for
    _check("paper-sim", tuple([f"estimator.kind={estimator}"] + sets), path,
           _expected_refused(path, estimator=estimator, feature=feature), words)


@pytest.mark.parametrize("path", list(PATHS))
@pytest.mark.parametrize("controller", list(CONTROLLER_CASES))
def test_controller_on_path(controller, path):
    name, sets = CONTROLLER_CASES[controller]
    _check(name, tuple(sets + ["estimator.nis_gate=0.9"]), path,
           _expected_refused(path, controller=controller), [f"'{controller}'"])


def test_every_component_is_covered():
    assert set(CONTROLLER_CASES) == set(CONTROLLERS)
    assert set(ESTIMATORS) >= {"ekf", "iekf", "ukf", "mp-ekf", "pf"}


def test_auto_takes_the_first_path_that_declares_everything():
    gated = _scenario("paper-sim", ("estimator.nis_gate=0.9",))
    assert select_kernel(gated, "auto", "counter")[:2] == ("soa", "counter")
    safe = _scenario("crossing-safe", ())
    kernel, rng, notes = select_kernel(safe, "auto", "counter")
    assert (kernel, rng) == ("scalar", "exact")
    assert "safety filter" in notes[0] and "exact" in notes[-1]
    pf = _scenario("paper-sim", ("estimator.kind=pf",))
    assert select_kernel(pf)[0] == "stepwise"
    vision = load_scenario("paper-experiment")
    with pytest.raises(ValueError, match="sensor.kind=vision"):
        select_kernel(vision)
