"""Observability analysis of Sec. III: the extended output Jacobian (EOJ) test for any
nonlinear model (:mod:`.symbolic`, sympy) and a numeric monitor along runs (:mod:`.monitor`).

Only :mod:`omniform.models` is needed; the symbolic engine is imported lazily so that the
monitor does not pay for sympy.
"""

from .monitor import (
    MonitorResult,
    eoj_numeric,
    eoj_singular_values,
    empirical_gramian,
    monitor,
    monitor_run_dir,
)

__all__ = [
    "MonitorResult",
    "eoj_numeric",
    "eoj_singular_values",
    "empirical_gramian",
    "monitor",
    "monitor_run_dir",
    "ObservabilityModel",
    "analyse",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "leader_follower_model",
    "leader_follower_operating_points",
    "rank_on",
]

_SYMBOLIC = {
    "ObservabilityModel",
    "analyse",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "leader_follower_model",
    "leader_follower_operating_points",
    "rank_on",
}


def __getattr__(name):
    if name in _SYMBOLIC:
        from . import symbolic

        return getattr(symbolic, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
