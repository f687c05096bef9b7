"""Observability analysis of Sec. III: the extended output Jacobian (EOJ) test for any
nonlinear model, and a numeric monitor along runs (:mod:`.monitor`).

The engine: :mod:`.model` (models, unknown parameters, the model file, the paper's model),
:mod:`.exact` (exact generic rank by Taylor-mode differentiation modulo a prime),
:mod:`.analysis` (blocks, per-coordinate verdicts), :mod:`.extras` (closed forms under a time
budget), :mod:`.report` (text, LaTeX, JSON) and :mod:`.model_file` (a user's model file run in a
child process under a time limit). :mod:`.symbolic` keeps the former names.

Only :mod:`omniform.models` is needed; the engine is imported lazily so that the monitor does
not pay for sympy.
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
    "exact_generic_rank",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "leader_follower_model",
    "leader_follower_operating_points",
    "load_user_model",
    "load_model_file",
    "ModelFileError",
    "MODEL_TIMEOUT",
    "rank_on",
]

_LAZY = {
    "ObservabilityModel": "model",
    "leader_follower_model": "model",
    "leader_follower_operating_points": "model",
    "load_user_model": "model",
    "load_model_file": "model_file",
    "ModelFileError": "model_file",
    "MODEL_TIMEOUT": "model_file",
    "analyse": "analysis",
    "rank_on": "analysis",
    "exact_generic_rank": "exact",
    "extended_output_jacobian": "extras",
    "lie_observability_matrix": "extras",
}


def __getattr__(name):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
