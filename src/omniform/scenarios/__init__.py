"""Scenarios: validated configuration of a run, and the scenario files shipped with omniform."""

from .config import (
    Scenario,
    ScenarioError,
    load_scenario,
    builtin_scenarios,
    scenario_path,
    apply_overrides,
    validate_scenario,
)

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "builtin_scenarios",
    "scenario_path",
    "apply_overrides",
    "validate_scenario",
]
