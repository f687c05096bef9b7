"""Monte Carlo campaigns: many trials of a scenario through the compiled closed loop, streamed.

The engine (and numba with it) is imported on first use, so that commands which do not run a
campaign start quickly.
"""

__all__ = ["CampaignResult", "run_campaign", "TRIAL_COLUMNS"]


def __getattr__(name):
    if name in __all__:
        from . import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
