"""HSV colour-blob detection of robots and markers in panoramic images (Sec. V-B, Fig. 2).

Per colour class: threshold hue, saturation and value (``cv2.inRange``; a hue range that
crosses 0/180, such as red's, is the union of two ranges), keep the mirror's annulus, open the
mask morphologically to remove speckle, label connected components
(``cv2.connectedComponentsWithStats``) and keep the largest one if it is big enough. The blob's
centroid ``(u, v)`` gives the view angle about the principal point,
``alpha = atan2(-(v - c_v), u - c_u) + mounting_yaw`` (see :mod:`omniform.sensing.camera.model`);
no other camera parameter is used.

OpenCV's hue is in ``[0, 180)`` (degrees / 2); this module's parameters are in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from ..geometry import wrap_angle

__all__ = ["ColorClass", "DetectorParams", "Blob", "detect_blobs", "annulus_mask", "hue_of_bgr",
           "HUE_TOLERANCE"]

#: Default half-width of a colour's hue interval, degrees (``sensor.vision.hue_tolerance``).
HUE_TOLERANCE = 14.0


def hue_of_bgr(bgr) -> float:
    """Hue of a BGR colour in degrees ``[0, 360)``."""
    px = np.array([[bgr]], np.uint8)
    return float(cv2.cvtColor(px, cv2.COLOR_BGR2HSV_FULL)[0, 0, 0]) * 360.0 / 256.0


@dataclass(frozen=True)
class ColorClass:
    """A colour to look for.

    Parameters
    ----------
    hue : float
        Centre hue in degrees, any value (taken modulo 360).
    hue_tolerance : float
        Half-width of the accepted hue interval, degrees.
    min_saturation, min_value : int
        Lower bounds of saturation and value, 0-255.
    """

    hue: float
    hue_tolerance: float = HUE_TOLERANCE
    min_saturation: int = 90
    min_value: int = 50

    @classmethod
    def from_bgr(cls, bgr, **kwargs) -> "ColorClass":
        """The class centred on the hue of a BGR colour."""
        return cls(hue=hue_of_bgr(bgr), **kwargs)

    def ranges(self):
        """``cv2.inRange`` bounds in OpenCV's units, one or two (hue wrap-around) pairs."""
        lo = (self.hue - self.hue_tolerance) % 360.0 / 2.0
        hi = (self.hue + self.hue_tolerance) % 360.0 / 2.0
        s, v = int(self.min_saturation), int(self.min_value)
        if self.hue_tolerance >= 180.0:
            return [((0, s, v), (179, 255, 255))]
        lo_i, hi_i = int(np.ceil(lo)), int(np.floor(hi))
        if lo <= hi:
            return [((lo_i, s, v), (hi_i, 255, 255))]
        return [((lo_i, s, v), (179, 255, 255)), ((0, s, v), (hi_i, 255, 255))]


@dataclass(frozen=True)
class DetectorParams:
    """Blob detector settings.

    Parameters
    ----------
    inner_radius, outer_radius : float
        The annulus searched, pixels about the principal point: outside the central blind spot
        and inside the mirror's rim (both are visible in the image as black).
    opening : int
        Side of the square structuring element of the morphological opening, pixels; 0 or 1 for
        none. An opening of side ``k`` removes blobs thinner than ``k`` pixels.
    min_area : int
        Smallest accepted blob, pixels; a smaller or absent blob is a missing detection.
    """

    inner_radius: float = 20.0
    outer_radius: float = 115.0
    opening: int = 0
    min_area: int = 4


@dataclass(frozen=True)
class Blob:
    """Detected blobs, one entry per requested colour class.

    Attributes
    ----------
    found : ndarray of bool, shape (k,)
    centroid : ndarray, shape (k, 2)
        ``(u, v)`` pixels, NaN where not found.
    area : ndarray of int, shape (k,)
        Pixels of the kept component (0 where not found).
    view_angle : ndarray, shape (k,)
        Bearing counter-clockwise from the robot's heading, radians, NaN where not found.
    """

    found: np.ndarray
    centroid: np.ndarray
    area: np.ndarray
    view_angle: np.ndarray


@lru_cache(maxsize=64)
def annulus_mask(image_size, principal_point, inner_radius, outer_radius):
    """The annulus about the principal point, cropped to its bounding box (cached).

    Returns
    -------
    mask : ndarray of uint8, shape (v1 - v0, u1 - u0)
        255 inside the annulus.
    box : tuple of int
        ``(u0, v0, u1, v1)``: the crop in image pixels.
    """
    w, h = image_size
    cu, cv = principal_point
    u0, v0 = max(0, int(np.floor(cu - outer_radius))), max(0, int(np.floor(cv - outer_radius)))
    u1, v1 = min(w, int(np.ceil(cu + outer_radius)) + 1), min(h, int(np.ceil(cv + outer_radius)) + 1)
    v, u = np.mgrid[v0:v1, u0:u1]
    r2 = (u - cu) ** 2 + (v - cv) ** 2
    m = ((r2 >= inner_radius**2) & (r2 <= outer_radius**2)).astype(np.uint8) * 255
    m.setflags(write=False)
    return m, (u0, v0, u1, v1)


@lru_cache(maxsize=8)
def _kernel(k):
    return np.ones((k, k), np.uint8)


def detect_blobs(
    image,
    classes,
    principal_point,
    mounting_yaw: float = 0.0,
    params: DetectorParams = DetectorParams(),
) -> Blob:
    """Find the largest blob of each colour class and its view angle.

    Parameters
    ----------
    image : ndarray of uint8, shape (height, width, 3)
        BGR image.
    classes : sequence of ColorClass
    principal_point : tuple of float
        ``(c_u, c_v)`` pixels: the only calibration used.
    mounting_yaw : float
        Bearing of the camera's ``x_c`` axis on the robot, radians.
    params : DetectorParams

    Returns
    -------
    Blob
    """
    h, w = image.shape[:2]
    ann, (u0, v0, u1, v1) = annulus_mask(
        (w, h), (float(principal_point[0]), float(principal_point[1])),
        float(params.inner_radius), float(params.outer_radius),
    )
    hsv = cv2.cvtColor(image[v0:v1, u0:u1], cv2.COLOR_BGR2HSV)
    k = len(classes)
    found = np.zeros(k, bool)
    centroid = np.full((k, 2), np.nan)
    area = np.zeros(k, int)
    mask = np.empty(ann.shape, np.uint8)
    extra = np.empty(ann.shape, np.uint8)
    kernel = _kernel(params.opening) if params.opening > 1 else None
    for j, cls in enumerate(classes):
        rs = cls.ranges()
        cv2.inRange(hsv, rs[0][0], rs[0][1], dst=mask)
        if len(rs) > 1:
            cv2.inRange(hsv, rs[1][0], rs[1][1], dst=extra)
            cv2.bitwise_or(mask, extra, dst=mask)
        cv2.bitwise_and(mask, ann, dst=mask)
        if kernel is not None:
            cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel, dst=mask)
        # label only the bounding box of the lit pixels: blobs are small
        bx, by, bw, bh = cv2.boundingRect(mask)
        if bw == 0:
            continue
        n, _, stats, cents = cv2.connectedComponentsWithStats(
            mask[by : by + bh, bx : bx + bw], connectivity=8
        )
        if n < 2:
            continue
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        a = int(stats[best, cv2.CC_STAT_AREA])
        if a < params.min_area:
            continue
        found[j] = True
        area[j] = a
        centroid[j] = cents[best] + (u0 + bx, v0 + by)
    angle = np.arctan2(-(centroid[:, 1] - principal_point[1]), centroid[:, 0] - principal_point[0])
    return Blob(found=found, centroid=centroid, area=area, view_angle=wrap_angle(angle + mounting_yaw))
