"""The shipped estimators; importing this module registers them (see :mod:`.base`)."""

from .ekf import EKF
from .mp_ekf import MPEKF

__all__ = ["EKF", "MPEKF"]
