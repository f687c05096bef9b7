"""Robot and formation models: unicycle world kinematics (eq. 1) and the
leader-follower polar model (eq. 2) with its Jacobians."""

from .leader_follower import (
    G_matrix,
    polar_rates,
    polar_rates_jacobian_state,
    discrete_transition,
    discrete_transition_jacobian,
    det_jbar,
)
from .unicycle import unicycle_step, unicycle_rates

__all__ = [
    "G_matrix",
    "polar_rates",
    "polar_rates_jacobian_state",
    "discrete_transition",
    "discrete_transition_jacobian",
    "det_jbar",
    "unicycle_step",
    "unicycle_rates",
]
