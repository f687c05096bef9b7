"""Camera frames with what the vision front end finds in them drawn on: the principal point, each
found blob's centroid and the ray from the principal point through it (BGR images, OpenCV).

Used by the panel of a vision run's frames (:func:`omniform.plots.frames.fig_frames`) and by the
annotated camera frames of the logs (:mod:`omniform.io.images`).
"""

from __future__ import annotations

import cv2

from .detector import detect_blobs

__all__ = ["annotate_frame", "annotated_views"]


def annotate_frame(img, blobs, principal_point, labels):
    """Copy of ``img`` with the principal point, each found blob's centroid and the ray from the
    principal point through it."""
    out = img.copy()
    c = tuple(int(round(x)) for x in principal_point)
    cv2.drawMarker(out, c, (255, 255, 255), cv2.MARKER_CROSS, 8, 1)
    for (u, v), found, lab in zip(blobs.centroid, blobs.found, labels):
        if not found:
            continue
        p = (int(round(u)), int(round(v)))
        cv2.line(out, c, p, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.circle(out, p, 5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(out, lab, (p[0] + 5, p[1] - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def annotated_views(sensor, imgs):
    """The ``1 + q`` images of one instant (leader first) with what the vision front end finds
    in them drawn on (:func:`annotate_frame`), BGR."""
    leader_classes, follower_classes = sensor.color_classes
    params = sensor.detector_params
    out = []
    for j, img in enumerate(imgs):
        cam = sensor.cameras[j]
        if j == 0:
            classes = leader_classes
            labels = [s for i in range(sensor.q) for s in (f"C{i + 1} (xi)", f"P{i + 1} (psi)")]
        else:
            classes = follower_classes
            labels = ["L (eta)"]
        blobs = detect_blobs(img, classes, cam.principal_point, cam.mounting_yaw, params[j])
        out.append(annotate_frame(img, blobs, cam.principal_point, labels))
    return out
