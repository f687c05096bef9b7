"""Panel of the camera frames a vision run kept, with the detections drawn on them
(:mod:`omniform.vision.annotate`)."""

from __future__ import annotations

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["fig_frames"]


def fig_frames(result):
    """Leader's and followers' frames at each kept time, detections overlaid (like Fig. 6b-e)."""
    from ..scenarios import Scenario
    from ..simulation import make_sensor
    from ..simulation.params import LoopParams
    from ..vision.annotate import annotated_views

    sc = Scenario.model_validate(result.scenario)
    sensor = make_sensor(sc, LoopParams.from_scenario(sc))
    times = sorted(result.frames)
    ncol = len(result.frames[times[0]])
    fig, axes = plt.subplots(len(times), ncol, figsize=(3.2 * ncol, 2.5 * len(times)), squeeze=False)
    for r, ts in enumerate(times):
        for j, img in enumerate(annotated_views(sensor, result.frames[ts])):
            who = "leader" if j == 0 else f"follower {j}"
            ax = axes[r, j]
            ax.imshow(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            ax.set_title(f"t = {ts:g} s, {who}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    return fig
