"""The control scenarios on the paper's 15 seeded trials, through the compiled campaign loop.

Thresholds are those the controllers are specified to meet (docs/control.md); the baselines
are run alongside, on the same trials.
"""

import pytest

from omniform.campaigns import run_campaign
from omniform.scenarios import load_scenario

pytestmark = pytest.mark.slow


def straight_after_first(summary):
    rows = [r for r in summary["segments"] if r["kind"] == "straight"]
    return rows[1:]


@pytest.fixture(scope="module")
def paper():
    return run_campaign(load_scenario("paper-sim")).summary


def test_active_keeps_the_range_on_straight_tracts(paper):
    active = run_campaign(load_scenario("paper-sim-active")).summary
    base = straight_after_first(paper)
    rows = straight_after_first(active)
    assert len(rows) == 2
    for r, b in zip(rows, base):
        assert b["rho_error_rms"] > 0.1  # the paper's controller loses the range there
        assert r["rho_error_rms"] <= 0.04
        assert r["formation_error_rms"] <= 0.04
        assert r["bearing_formation_error_rms"] <= 0.10
        assert r["nees_above_band"] <= b["nees_above_band"]
        assert r["control_effort"]["omega_rms"] > 0  # reported


def test_active_is_beyond_the_sinusoid_frontier():
    """A sinusoid that deviates the bearing more still leaves a larger range error."""
    active = straight_after_first(run_campaign(load_scenario("paper-sim-active")).summary)
    sine = straight_after_first(run_campaign(load_scenario(
        "paper-sim", ["controller.kind=sinusoid", "controller.sinusoid.amplitude=0.1"])).summary)
    for a, s in zip(active, sine):
        assert s["bearing_formation_error_rms"] > a["bearing_formation_error_rms"]
        assert s["rho_error_rms"] > a["rho_error_rms"]


def test_d0_holds_the_formation():
    s = run_campaign(load_scenario("paper-sim-d0")).summary
    for r in s["segments"][1:]:
        assert r["formation_error_rms"] < 0.02
        assert r["bearing_formation_error_rms"] < 0.02


def test_safety_filter_keeps_the_distance():
    bare = run_campaign(load_scenario("crossing")).summary
    safe_sc = load_scenario("crossing-safe")
    safe = run_campaign(safe_sc).summary
    D = safe_sc.controller.safety_distance
    assert bare["min_inter_robot_distance"] < D
    assert safe["min_inter_robot_distance"] >= D
    # and the formation change still completes
    assert safe["segments"][-1]["formation_error_rms"] < 0.1


def test_frontier_benchmark_runs(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "control_frontier.py"
    spec = importlib.util.spec_from_file_location("control_frontier", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = mod.main(["--quick", "--trials", "3", "--figure", str(tmp_path / "f.png")])
    assert rows[0]["label"] == "paper" and (tmp_path / "f.png").is_file()
    assert "vs paper" in capsys.readouterr().out
