"""The closed loop of the paper (world -> sensing -> EKF -> controller -> world) over a scenario,
its result object and summaries."""

from .params import LoopParams, leader_inputs, leader_segments
from .sensor import make_sensor
from .step import LoopState, closed_loop_update, closed_loop_predict
from .closed_loop import simulate, trial_seed_sequence
from .result import SimulationResult, segment_summary

__all__ = [
    "LoopParams",
    "leader_inputs",
    "leader_segments",
    "make_sensor",
    "LoopState",
    "closed_loop_update",
    "closed_loop_predict",
    "simulate",
    "trial_seed_sequence",
    "SimulationResult",
    "segment_summary",
]
