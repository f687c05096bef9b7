"""Formation control: input-state feedback linearization (Sec. IV, eqs. 17-21)."""

from .feedback_linearization import (
    ControlGains,
    H_matrix,
    F_matrix,
    formation_control,
    saturate,
)

__all__ = ["ControlGains", "H_matrix", "F_matrix", "formation_control", "saturate"]
