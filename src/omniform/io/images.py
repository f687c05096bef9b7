"""Camera frames for the logs: the vision scenario's panoramic images with the detections drawn.

A log holds the frames at every ``every`` seconds of the run (and at the times the run itself
kept frames, ``sensor.vision.snapshot_times``, which are logged as they were). The others are
rendered again from the logged true poses with the scenario's cameras and rendering options;
their image noise and lighting are drawn from ``seed``, not the run's own draw, so they can
differ from the frames the estimator saw by that noise. Each frame is JPEG-compressed with the
blobs the vision front end finds in it, the rays from the principal point and their labels
drawn on (as in ``fig_frames.png``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optional import require
from .recording import Recording

__all__ = ["CameraImage", "camera_images", "DEFAULT_IMAGE_EVERY"]

#: Seconds between logged camera frames by default.
DEFAULT_IMAGE_EVERY = 1.0


@dataclass(frozen=True)
class CameraImage:
    """One compressed camera frame: sample index ``k``, ``robot`` (``leader``, ``follower_i``),
    ``format`` (``jpeg``) and the encoded bytes."""

    k: int
    robot: str
    format: str
    data: bytes


def camera_images(rec: Recording, every: float = DEFAULT_IMAGE_EVERY, kept: dict | None = None,
                  seed: int = 0, quality: int = 85) -> list[CameraImage]:
    """The camera frames of a recording of a vision scenario, every ``every`` seconds.

    Parameters
    ----------
    rec : Recording
        Needs the scenario and the true poses; without them, or for a scenario without vision,
        the result is empty.
    every : float
        Seconds between frames; 0 logs only the frames in ``kept``.
    kept : dict, optional
        Frames the run kept (``SimulationResult.frames``: time -> ``1 + q`` BGR images).
    seed : int
        Seed of the image noise of re-rendered frames.
    quality : int
        JPEG quality, 1-100.

    Returns
    -------
    list of CameraImage
        Sorted by sample, leader's frame first at each.
    """
    sc_data = rec.scenario or {}
    if (sc_data.get("sensor") or {}).get("kind") != "vision" or rec.leader_pose is None \
            or rec.follower_pose is None:
        return []
    if every < 0:
        raise ValueError(f"image period must be >= 0 s, got {every}")
    cv2 = require("cv2", "vision", "camera frames in the logs")
    from ..scenarios import Scenario
    from ..simulation import make_sensor
    from ..simulation.params import LoopParams
    from ..vision.annotate import annotated_views

    sc = Scenario.model_validate(sc_data)
    sensor = make_sensor(sc, LoopParams.from_scenario(sc))
    t = np.asarray(rec.t, float)
    wanted: dict[int, list | None] = {}
    if every > 0:
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        stride = max(1, int(round(every / dt)))
        wanted.update({k: None for k in range(0, t.size, stride)})
    for ts, imgs in (kept or {}).items():
        k = int(np.argmin(np.abs(t - float(ts))))
        if abs(t[k] - float(ts)) < 1e-6:
            wanted[k] = imgs
    rng = np.random.default_rng(seed)
    out = []
    names = ["leader"] + [f"follower_{i + 1}" for i in range(rec.q)]
    for k in sorted(wanted):
        imgs = wanted[k]
        if imgs is None:
            imgs = sensor.render(rec.leader_pose[k], rec.follower_pose[k], rng)
        for name, img in zip(names, annotated_views(sensor, imgs)):
            ok, buf = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
            if not ok:
                raise ValueError(f"could not encode the camera frame of {name} at t = {t[k]:g} s")
            out.append(CameraImage(k=k, robot=name, format="jpeg", data=buf.tobytes()))
    return out
