"""State estimation: the extended Kalman filter of Sec. III-E and consistency tests (Appendix)."""

from .ekf import (
    MEASUREMENT_MATRIX,
    ekf_predict,
    linearized_predict,
    ekf_update,
    UpdateResult,
    process_noise_per_step,
)
from .consistency import nees, nees_band, chi2_band

__all__ = [
    "MEASUREMENT_MATRIX",
    "ekf_predict",
    "linearized_predict",
    "ekf_update",
    "UpdateResult",
    "process_noise_per_step",
    "nees",
    "nees_band",
    "chi2_band",
]
