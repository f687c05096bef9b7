"""Monte Carlo campaigns: many trials of a scenario through the compiled closed loop, streamed.

The engine (and numba with it) is imported on first use, so that commands which do not run a
campaign start quickly. :func:`write_campaign` writes a finished campaign's files
(:mod:`omniform.campaigns.output`).
"""

__all__ = ["CampaignResult", "run_campaign", "TRIAL_COLUMNS", "write_campaign"]

_MODULES = {"CampaignResult": "engine", "run_campaign": "engine", "TRIAL_COLUMNS": "engine",
            "write_campaign": "output"}


def __getattr__(name):
    if name in _MODULES:
        from importlib import import_module

        return getattr(import_module(f".{_MODULES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
