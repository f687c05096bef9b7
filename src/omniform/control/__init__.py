"""Formation control (Sec. IV): controllers on one seam, chosen by ``controller.kind``.

* ``paper`` -- input-state feedback linearization, eqs. (17)-(21) (the default);
* ``sinusoid`` -- the same tracking a fixed bearing sinusoid on straight tracts (a baseline);
* ``active`` -- observability-aware bearing excitation that keeps the range observable;
* ``dynamic-extension`` -- the marker on the axle (``d = 0``), by dynamic extension;

and, on top of any of them, the inter-robot safety filter (control barrier functions).
"""

from .base import (
    CONTROLLERS,
    Capabilities,
    Controller,
    ControllerError,
    FormationParams,
    controller_class,
    make_controller,
    register_controller,
)
from .feedback_linearization import (
    ControlGains,
    H_matrix,
    F_matrix,
    PaperController,
    formation_control,
    saturate,
)
from .excitation import ActiveController, ActiveOptions, SinusoidController, SinusoidOptions
from .dynamic_extension import DynamicExtensionController, ExtensionOptions
from .safety import SafetyParams, pair_distances, safety_filter

__all__ = [
    "CONTROLLERS",
    "Capabilities",
    "Controller",
    "ControllerError",
    "FormationParams",
    "controller_class",
    "make_controller",
    "register_controller",
    "ControlGains",
    "H_matrix",
    "F_matrix",
    "PaperController",
    "formation_control",
    "saturate",
    "ActiveController",
    "ActiveOptions",
    "SinusoidController",
    "SinusoidOptions",
    "DynamicExtensionController",
    "ExtensionOptions",
    "SafetyParams",
    "pair_distances",
    "safety_filter",
]
