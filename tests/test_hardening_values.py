"""One validation layer for every path a value takes: files, --set, model_copy, attributes,
FormationNode; and values that pass are runnable (bounded, sized before allocating)."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.robot import FormationNode
from omniform.scenarios import ScenarioError, load_scenario
from omniform.scenarios.formation import with_followers

runner = CliRunner()

#: --set item -> words the message must hold (the field, and the override for override errors)
OVERRIDES = {
    "duration=1/0": ["duration", "division by zero", "--set duration=1/0"],
    "duration=10**400": ["duration", "overflow"],
    "duration=" + "+".join(["1"] * 1500): ["duration", "too long"],
    "duration=" + "7" * 400: ["duration", "400 digits"],
    "trials=true": ["trials", "boolean"],
    "trials=2.5": ["trials", "integer"],
    "seed=1e30": ["seed", "64 bits"],
    "truth.process_noise=1": ["truth.process_noise", "boolean"],
    "followers.d.5=1": ["followers.d", "index 5 is out of range"],
    "followers.d.x=1": ["followers.d", "is a list"],
    "duration.x=1": ["duration", "not a section"],
    "dt=[1,": ["--set dt=[1,", "not valid YAML"],
    "a..b=1": ["empty part"],
    "estimator.P0_diag=[[1e300, 1, 1]]": ["estimator", "P0_diag.0.0", "at most"],
    "estimator.Q_diag=[[1, 1e300, 1]]": ["Q_diag.0.1", "at most"],
    "controller.k=[[1e300, 1]]": ["controller", "k.0.0", "at most"],
    "controller.k=[[500, 6]]": ["controller.k", "unstable"],
    "leader.segments.0.v=1e300": ["leader", "segments.0.v", "at most"],
    "name=../../outside": ["name", "letters"],
    "name=/abs": ["name"],
    "name=" + "x" * 300: ["name"],
    "name=a\x00b": ["name"],
    "estimator.nis_window=true": ["nis_window", "boolean"],
}


@pytest.mark.parametrize("item", list(OVERRIDES), ids=lambda s: s[:30])
def test_bad_override_names_field_and_override(item):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-sim", [item])
    text = str(info.value)
    for w in OVERRIDES[item]:
        assert w in text, (item, w, text)
    assert "paper-sim.yaml:" not in text  # the shipped file is valid: the override is named


def test_overrides_through_the_cli_exit_3_without_traceback(tmp_path):
    for item in list(OVERRIDES)[:12]:
        r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "never"), "--set", item])
        assert r.exit_code == EXIT_BAD_INPUT, (item, r.output)
        assert "Traceback" not in r.output
        assert not (tmp_path / "never").exists()


def test_model_copy_validates_and_attributes_are_immutable(paper):
    with pytest.raises(ScenarioError, match="trials"):
        paper.model_copy(update={"trials": True})
    with pytest.raises(ScenarioError, match="dt"):
        paper.model_copy(update={"dt": -1.0})
    with pytest.raises(ScenarioError, match="unknown field"):
        paper.model_copy(update={"trails": 3})
    with pytest.raises(ScenarioError, match="P0_diag"):
        paper.estimator.model_copy(update={"P0_diag": [[1, 1]]})
    with pytest.raises(ScenarioError, match="immutable"):
        paper.trials = 3
    with pytest.raises(ScenarioError, match="immutable"):
        paper.estimator.Q_diag = [[1, 1, 1]]
    ok = paper.model_copy(update={"duration": 2.0, "estimator": paper.estimator.model_copy(
        update={"nis_gate": 0.99})})
    assert ok.duration == 2.0 and ok.estimator.nis_gate == 0.99
    assert paper.model_copy() == paper


def test_runs_too_large_are_refused_before_allocating(monkeypatch, tmp_path):
    from omniform.campaigns.engine import run_campaign
    from omniform.simulation import simulate

    huge = load_scenario("paper-sim", ["duration=1e6", "dt=1e-4"])
    with pytest.raises(ScenarioError, match=r"GiB.*lower duration, raise dt"):
        simulate(huge, trials=1)
    with pytest.raises(ScenarioError, match=r"GiB.*batch-size"):
        run_campaign(huge, trials=1)
    monkeypatch.setenv("OMNIFORM_MEMORY_LIMIT", "0.01")
    many = with_followers(load_scenario("paper-sim"), 1000)
    r = runner.invoke(app, ["simulate", "-n", "15", "-o", str(tmp_path / "never")])
    assert r.exit_code == EXIT_BAD_INPUT and "GiB" in r.output, r.output
    assert not (tmp_path / "never").exists()
    with pytest.raises(ScenarioError, match="1000 followers"):
        simulate(many, trials=15)


def test_formation_node_rejects_wrong_shapes_and_nonfinite(paper):
    node = FormationNode.from_scenario(paper)
    with pytest.raises(ValueError, match=r"y must have shape \(2, 2\).*got shape \(3,\)"):
        node.step([1.0, 2.0, 3.0], [0.3, 0.0])
    with pytest.raises(ValueError, match=r"u_leader must have shape \(2,\)"):
        node.step([[2.18, 1.05], [-1.88, 0.52]], [0.3])
    with pytest.raises(ValueError, match="u_leader must be finite"):
        node.step([[2.18, 1.05], [-1.88, 0.52]], [np.nan, 0.0])
    with pytest.raises(ValueError, match="y must be numbers"):
        node.step("abc", [0.3, 0.0])
    with pytest.raises(ValueError, match=r"s0 must have shape \(2, 3\)"):
        FormationNode(node.params, np.zeros((3, 3)), np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(ValueError, match="positive-definite"):
        FormationNode(node.params, np.ones((2, 3)), -np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(TypeError, match="LoopParams"):
        FormationNode({"q": 2}, np.ones((2, 3)), np.tile(np.eye(3), (2, 1, 1)))


@pytest.mark.parametrize("compiled", [True, False])
def test_infinite_measurement_is_missing_and_does_not_poison_the_filter(paper, compiled):
    node = FormationNode.from_scenario(paper, compiled=compiled)
    ref = FormationNode.from_scenario(paper, compiled=compiled)
    y = np.array([[2.18, 1.05], [-1.88, 0.52]])
    bad = y.copy()
    bad[0, 1] = np.inf
    missing = y.copy()
    missing[0] = np.nan
    out = node.step(bad, [0.3, 0.0])
    exp = ref.step(missing, [0.3, 0.0])
    assert out.invalid.tolist() == [True, False] and out.rejected[0]
    np.testing.assert_allclose(out.s, exp.s)
    for _ in range(5):
        out = node.step(y, [0.3, 0.0])
    assert np.isfinite(out.s).all() and np.isfinite(out.P).all()
