"""Sensing: view angles between robots (eq. 3) and the measurement ``y = (psi, beta)``.

A sensor maps world poses to measurements. Every sensor provides::

    measure(leader (N, 3), followers (N, q, 3), rng) -> Measurement

where ``Measurement.y`` has shape ``(N, q, 2)`` = ``(psi, beta)`` per follower and holds NaN for a
measurement that is missing (the estimator then only predicts). The noisy-angle sensor of this
module and the vision front end (render -> detect, :mod:`omniform.vision`) are interchangeable
through that call; :func:`omniform.simulation.make_sensor` builds the one a scenario names.
"""

from .angles import AngleSensor, Measurement, true_view_angles, beta_from_view_angles

__all__ = ["AngleSensor", "Measurement", "true_view_angles", "beta_from_view_angles"]
