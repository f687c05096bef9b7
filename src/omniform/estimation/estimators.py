"""The shipped estimators; importing this module registers them (see :mod:`.base`)."""

from .ekf import EKF
from .iekf import IEKF
from .mp_ekf import MPEKF
from .pf import PF
from .ukf import UKF

__all__ = ["EKF", "IEKF", "MPEKF", "PF", "UKF"]
