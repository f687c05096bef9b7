"""Central catadioptric camera in the unified sphere model, mounted on a robot.

The unified model (Geyer and Daniilidis; Mei and Rives, the one of ``cv2.omnidir``) projects a
point ``X`` of the camera frame in three steps:

1. onto the unit sphere, ``X_s = X / |X|``;
2. from the point ``(0, 0, -xi)`` onto the plane ``z = 1``:
   ``m = (x_s / (z_s + xi), y_s / (z_s + xi))``, where ``xi`` is the mirror parameter
   (0 for a pinhole, 1 for a parabolic mirror, between for a hyperbolic one);
3. through the intrinsic matrix ``K = [[f_x, s, c_x], [0, f_y, c_y], [0, 0, 1]]``:
   ``u = f_x m_x + s m_y + c_x``, ``v = f_y m_y + c_y``.

No lens distortion is modelled (``D = 0`` in OpenCV's terms).

Mounting convention
-------------------
The camera looks up at a mirror whose axis is vertical; its single viewpoint sits ``height``
metres above the floor on the robot's centre. In the robot's body frame (``X`` ahead, ``Y`` to the
left, ``Z`` up) the camera frame is ``x_c`` = the horizontal direction at bearing
``mounting_yaw``, ``y_c`` = 90 degrees clockwise of it, ``z_c = -Z`` (the mirror axis, pointing
at the floor). Directions near the nadir therefore fall on the principal point (the camera sees
itself there: the central blind spot), the horizon on the circle of radius about ``f / xi`` and
directions above it further out, up to the rim of the mirror.

With that convention the image is not mirrored: with ``v`` growing downwards, the *image
azimuth* ``phi = atan2(-(v - c_v), u - c_u)`` increases counter-clockwise on the screen, and a
point at bearing ``alpha`` (counter-clockwise from the robot's heading, as the view angles of
eq. 3) appears at ``phi = alpha - mounting_yaw``. So ``alpha = phi + mounting_yaw``: the view
angle needs only the principal point and the mounting yaw, never ``xi`` nor the focal lengths
(Sec. II-B), provided the pixels are square and unskewed (``f_x = f_y``, ``s = 0``); otherwise
the azimuth is distorted by the aspect ratio (see :func:`view_angle_from_pixels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CatadioptricCamera",
    "project",
    "back_project",
    "body_to_camera",
    "camera_to_body",
    "image_azimuth",
    "view_angle_from_pixels",
    "paper_leader_camera",
    "paper_follower_camera",
]


@dataclass(frozen=True)
class CatadioptricCamera:
    """Intrinsic and mounting parameters of a central catadioptric camera.

    Parameters
    ----------
    xi : float
        Mirror parameter of the unified sphere model, dimensionless, ``0 <= xi <= 1``.
    fx, fy : float
        Generalised focal lengths in pixels (``gamma`` in Mei's notation).
    principal_point : tuple of float
        ``(c_u, c_v)`` in pixels; pixel centres are at integer coordinates (OpenCV's convention).
    skew : float
        Skew ``s`` in pixels.
    image_size : tuple of int
        ``(width, height)`` in pixels.
    mounting_yaw : float
        Bearing of the camera's ``x_c`` axis in the robot's body frame, radians,
        counter-clockwise from the heading.
    height : float
        Height of the single viewpoint above the floor, metres.
    blind_spot_elevation : float
        Rays more than this far below the horizon (radians, negative = downwards) see the camera
        itself: the black central blind spot.
    rim_elevation : float
        Rays more than this far above the horizon (radians) miss the mirror: black outside the
        rim.
    """

    xi: float = 0.9
    fx: float = 66.0
    fy: float = 66.0
    principal_point: tuple[float, float] = (159.48, 123.70)
    skew: float = 0.0
    image_size: tuple[int, int] = (320, 240)
    mounting_yaw: float = 0.0
    height: float = 0.20
    blind_spot_elevation: float = -0.95
    rim_elevation: float = 0.35

    def __post_init__(self):
        if not 0.0 <= self.xi <= 1.0:
            raise ValueError(f"xi must lie in [0, 1], got {self.xi}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")
        if not self.blind_spot_elevation < self.rim_elevation:
            raise ValueError("blind_spot_elevation must be below rim_elevation")
        if self.height <= 0:
            raise ValueError(f"height must be > 0 m, got {self.height}")

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix ``[[f_x, s, c_u], [0, f_y, c_v], [0, 0, 1]]`` (OpenCV's layout)."""
        cu, cv = self.principal_point
        return np.array([[self.fx, self.skew, cu], [0.0, self.fy, cv], [0.0, 0.0, 1.0]])

    def radius_at_elevation(self, elevation) -> np.ndarray:
        """Image radius in pixels (square pixels assumed, ``f_x`` used) of rays at ``elevation``.

        ``r = f cos(e) / (xi - sin(e))``: monotonically increasing in ``e`` for ``xi <= 1``.
        """
        e = np.asarray(elevation, dtype=float)
        return self.fx * np.cos(e) / (self.xi - np.sin(e))


def project(camera: CatadioptricCamera, points) -> np.ndarray:
    """Project points of the camera frame to pixels (unified sphere model).

    Parameters
    ----------
    camera : CatadioptricCamera
    points : ndarray, shape (..., 3)
        Points ``(x_c, y_c, z_c)`` in metres (any unit: only directions matter).

    Returns
    -------
    ndarray, shape (..., 2)
        ``(u, v)`` in pixels; NaN for points the model cannot image (``z_s + xi <= 0``).
    """
    p = np.asarray(points, dtype=float)
    n = np.linalg.norm(p, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = p[..., 2] / n + camera.xi
        ok = denom > 0
        mx = np.where(ok, p[..., 0] / n / denom, np.nan)
        my = np.where(ok, p[..., 1] / n / denom, np.nan)
    cu, cv = camera.principal_point
    return np.stack([camera.fx * mx + camera.skew * my + cu, camera.fy * my + cv], axis=-1)


def back_project(camera: CatadioptricCamera, pixels) -> np.ndarray:
    """Unit rays of the camera frame through pixels (inverse of :func:`project`).

    Parameters
    ----------
    camera : CatadioptricCamera
    pixels : ndarray, shape (..., 2)
        ``(u, v)`` in pixels.

    Returns
    -------
    ndarray, shape (..., 3)
        Unit vectors on the viewing sphere; NaN where no ray exists (``xi > 1`` only).
    """
    uv = np.asarray(pixels, dtype=float)
    cu, cv = camera.principal_point
    my = (uv[..., 1] - cv) / camera.fy
    mx = (uv[..., 0] - cu - camera.skew * my) / camera.fx
    r2 = mx * mx + my * my
    xi = camera.xi
    with np.errstate(invalid="ignore"):
        lam = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (r2 + 1.0)
    return np.stack([lam * mx, lam * my, lam - xi], axis=-1)


def body_to_camera(camera: CatadioptricCamera, points) -> np.ndarray:
    """Points of the robot's body frame (``X`` ahead, ``Y`` left, ``Z`` up, origin on the floor
    under the robot's centre) to the camera frame (module docstring).

    Parameters
    ----------
    points : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    p = np.asarray(points, dtype=float)
    c, s = np.cos(camera.mounting_yaw), np.sin(camera.mounting_yaw)
    x = c * p[..., 0] + s * p[..., 1]
    y = -s * p[..., 0] + c * p[..., 1]
    return np.stack([x, -y, camera.height - p[..., 2]], axis=-1)


def camera_to_body(camera: CatadioptricCamera, points) -> np.ndarray:
    """Inverse of :func:`body_to_camera` for points; for directions subtract the origin
    ``(0, 0, height)`` afterwards (or use ``camera_to_body(cam, rays) - (0, 0, height)``)."""
    p = np.asarray(points, dtype=float)
    c, s = np.cos(camera.mounting_yaw), np.sin(camera.mounting_yaw)
    x, y = p[..., 0], -p[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, camera.height - p[..., 2]], axis=-1)


def image_azimuth(pixels, principal_point) -> np.ndarray:
    """Image azimuth ``phi = atan2(-(v - c_v), u - c_u)`` about the principal point, radians.

    Counter-clockwise on the screen (``v`` grows downwards), from the ``+u`` axis.
    """
    uv = np.asarray(pixels, dtype=float)
    return np.arctan2(-(uv[..., 1] - principal_point[1]), uv[..., 0] - principal_point[0])


def view_angle_from_pixels(pixels, principal_point, mounting_yaw=0.0) -> np.ndarray:
    """View angle (bearing counter-clockwise from the robot's heading) of image points.

    ``alpha = phi + mounting_yaw`` wrapped to ``(-pi, pi]``, with ``phi`` from
    :func:`image_azimuth`. Uses only the principal point and the mounting yaw (Sec. II-B). Exact
    for ``f_x = f_y`` and zero skew whatever ``xi`` and ``f``; with an aspect ratio
    ``a = f_y / f_x != 1`` (no skew) the error is ``atan(a tan(alpha')) - alpha'`` with
    ``alpha' = alpha - mounting_yaw``, at most ``atan(|a - 1| / (2 sqrt(a)))`` radians
    (about ``|a - 1| / 2``).

    Parameters
    ----------
    pixels : ndarray, shape (..., 2)
    principal_point : tuple of float
    mounting_yaw : float

    Returns
    -------
    ndarray, shape (...)
    """
    from ...geometry import wrap_angle

    return wrap_angle(image_azimuth(pixels, principal_point) + mounting_yaw)


def paper_leader_camera(**overrides) -> CatadioptricCamera:
    """Camera of the leader in Sec. V-B: 320x240 px, principal point (159.48, 123.70) px.

    The paper gives only the principal point; ``xi`` (0.9), the focal lengths (66 px), the
    viewpoint height (0.20 m, just under the top of the 22.2 cm robot) and the mirror's field of
    view (-54 to +20 degrees of elevation) are assumed, plausible values for a folded hyperbolic
    mirror; the detector never uses them.
    """
    return CatadioptricCamera(**{"principal_point": (159.48, 123.70), **overrides})


def paper_follower_camera(**overrides) -> CatadioptricCamera:
    """Camera of the follower in Sec. V-B: principal point (172.89, 126.53) px; see
    :func:`paper_leader_camera`."""
    return CatadioptricCamera(**{"principal_point": (172.89, 126.53), **overrides})
