"""omniform: vision-based localization and control of leader-follower formations.

Implements Mariottini et al., "Vision-Based Localization for Leader-Follower Formation Control",
IEEE Trans. Robotics 25(6), 2009.

The package is laid out like the paper's block diagram::

    models (world, eq. 1; leader-follower polar model, eq. 2)
      -> sensing (view angles, eq. 3)  -> estimation (EKF, Sec. III-E)
      -> control (feedback linearization, eqs. 19-20) -> simulation -> plots / cli

``observability`` (Sec. III) sits beside the loop and needs only ``models``.

The main objects are exported here (and imported on first use, so ``import omniform`` stays
quick)::

    import omniform

    sc = omniform.load_scenario("paper-sim")
    sc = sc.model_copy(update={"duration": 20.0})      # a changed copy, validated
    result = omniform.simulate(sc, trials=5, seed=1)   # a SimulationResult
    omniform.draw_run_figures(result, "runs/mine")

See the README section "From Python" for a complete example.
"""

__version__ = "0.1.0"

#: Public name -> (module, attribute), imported on first access.
_EXPORTS = {
    "load_scenario": ("omniform.scenarios", "load_scenario"),
    "Scenario": ("omniform.scenarios", "Scenario"),
    "ScenarioError": ("omniform.scenarios", "ScenarioError"),
    "simulate": ("omniform.simulation", "simulate"),
    "SimulationResult": ("omniform.simulation", "SimulationResult"),
    "campaign": ("omniform.campaigns", "run_campaign"),
    "CampaignResult": ("omniform.campaigns", "CampaignResult"),
    "FormationNode": ("omniform.robot", "FormationNode"),
    "draw_run_figures": ("omniform.plots", "draw_run_figures"),
    "read_log": ("omniform.io", "read_log"),
    "replay": ("omniform.io", "replay"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        module, attr = _EXPORTS[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'omniform' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
