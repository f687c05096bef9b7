"""Monte Carlo campaigns: many trials of a scenario through the compiled closed loop, streamed."""

from .engine import CampaignResult, run_campaign, TRIAL_COLUMNS

__all__ = ["CampaignResult", "run_campaign", "TRIAL_COLUMNS"]
