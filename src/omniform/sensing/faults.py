"""Sensor faults injected between a sensor and the estimator (dropped frames, lost blobs,
spurious blobs, bearing outliers), each trial from its own random stream."""

from __future__ import annotations

import numpy as np

from ..geometry import wrap_angle
from .angles import Measurement, beta_from_view_angles

__all__ = ["FaultInjector"]

FAULT_KINDS = ("dropped", "lost", "spurious", "outlier")


class FaultInjector:
    """Apply a scenario's :class:`~omniform.scenarios.config.Faults` to measurements, with one
    generator per trial (the simulation gives each trial's fault stream).

    * dropped frame: the leader's frame (all ``xi, psi``) or a follower's frame (its ``eta``)
      is missing with probability ``drop_probability`` each step;
    * lost blob: during each ``[follower, t0, duration]`` window the leader does not see that
      follower (``xi, psi`` missing);
    * spurious blob: a view angle is replaced by a uniformly random bearing;
    * outlier: a view angle receives an error of std ``outlier_sigma``.

    ``counts`` holds, per fault kind, how many view angles it affected.
    """

    def __init__(self, faults, q: int, rngs):
        self.faults = faults
        self.q = q
        self.rngs = rngs
        self.counts = dict.fromkeys(FAULT_KINDS, 0)

    def apply(self, meas: Measurement, t: float) -> Measurement:
        f, q = self.faults, self.q
        ang = np.array(meas.angles, dtype=float, copy=True)  # (N, q, 3)
        N = ang.shape[0]
        draws = np.stack([g.random((4, q, 3)) for g in self.rngs])  # (N, 4, q, 3)
        normals = np.stack([g.standard_normal((q, 3)) for g in self.rngs])
        if f.outlier_probability:
            hit = draws[:, 0] < f.outlier_probability
            ang = np.where(hit, wrap_angle(ang + f.outlier_sigma * normals), ang)
            self.counts["outlier"] += int(hit.sum())
        if f.spurious_probability:
            hit = draws[:, 1] < f.spurious_probability
            ang = np.where(hit, wrap_angle(2 * np.pi * draws[:, 2] - np.pi), ang)
            self.counts["spurious"] += int(hit.sum())
        if f.drop_probability:
            # column 0 of follower 0 decides the leader's frame; column 2 each follower's frame
            lead = draws[:, 3, 0, 0] < f.drop_probability  # (N,)
            foll = draws[:, 3, :, 2] < f.drop_probability  # (N, q)
            mask = np.zeros((N, q, 3), dtype=bool)
            mask[:, :, :2] = lead[:, None, None]
            mask[:, :, 2] = foll
            mask &= ~np.isnan(ang)
            ang[mask] = np.nan
            self.counts["dropped"] += int(mask.sum())
        for follower, t0, dur in f.blob_loss:
            if t0 <= t < t0 + dur:
                i = int(follower) - 1
                sel = ~np.isnan(ang[:, i, :2])
                ang[:, i, :2][sel] = np.nan
                self.counts["lost"] += int(sel.sum())
        y = np.stack([ang[..., 1], beta_from_view_angles(ang[..., 0], ang[..., 2])], axis=-1)
        return Measurement(y=y, angles=ang)
