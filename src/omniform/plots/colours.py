"""The colours of the robots in every figure and animation of a run."""

from __future__ import annotations

__all__ = ["FOLLOWER_COLOURS", "LEADER_COLOUR", "follower_colour"]

#: Matplotlib colours of followers 1, 2, ... (repeated past the sixth).
FOLLOWER_COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:pink")
#: Matplotlib colour of the leader.
LEADER_COLOUR = "tab:red"


def follower_colour(i: int) -> str:
    """The colour of follower ``i`` (from 0)."""
    return FOLLOWER_COLOURS[i % len(FOLLOWER_COLOURS)]
