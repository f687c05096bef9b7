"""Vision front end: HSV colour-blob detection in panoramic images -> view angles (Sec. V-B).

``VisionSensor`` renders every robot's image (:mod:`omniform.sensing.camera`), detects the
blobs (:mod:`.detector`) and returns the measurement of :class:`~omniform.sensing.AngleSensor`,
with detection diagnostics.
"""

from .detector import Blob, ColorClass, DetectorParams, annulus_mask, detect_blobs, hue_of_bgr
from .sensor import VisionMeasurement, VisionSensor, detector_params_for

__all__ = [
    "Blob",
    "ColorClass",
    "DetectorParams",
    "annulus_mask",
    "detect_blobs",
    "hue_of_bgr",
    "VisionSensor",
    "VisionMeasurement",
    "detector_params_for",
]
