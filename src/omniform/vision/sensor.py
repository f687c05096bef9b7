"""The vision front end as a sensor: render each robot's panoramic image, detect the colour
blobs, turn them into view angles ``(xi, psi, eta)`` and the measurement ``y = (psi, beta)``
(Sec. II-B, eqs. 3-4; Sec. V-B).

:class:`VisionSensor` has the call of :class:`omniform.sensing.angles.AngleSensor`, so the
closed loop can use either. Association is by colour: in the leader's image, follower ``i``'s
body gives ``xi_i`` and its marker ``psi_i``; in follower ``i``'s image the leader's body gives
``eta_i``; ``beta_i = -xi_i + eta_i + pi``. A blob that is absent (occluded, outside the mirror,
too small) makes the measurements that need it NaN, so the EKF only predicts them; it is counted
in :attr:`VisionMeasurement.detected`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..geometry import wrap_angle
from ..sensing.angles import Measurement, beta_from_view_angles, true_view_angles
from ..sensing.camera.model import CatadioptricCamera, paper_follower_camera, paper_leader_camera
from ..sensing.camera.render import RenderOptions, RobotLook, default_looks, render_view, scene_objects
from .detector import HUE_TOLERANCE, ColorClass, DetectorParams, detect_blobs

__all__ = ["VisionSensor", "VisionMeasurement", "detector_params_for"]


def detector_params_for(camera: CatadioptricCamera, margin: float = 1.0, **overrides) -> DetectorParams:
    """Detector settings whose annulus is the camera's visible ring, shrunk by ``margin`` px.

    The radii are what one reads off a single frame (the black blind spot and the black outside
    of the rim), so this uses no calibration beyond the principal point in spirit; the view
    angles themselves never depend on them.
    """
    inner = float(camera.radius_at_elevation(camera.blind_spot_elevation)) + margin
    outer = float(camera.radius_at_elevation(camera.rim_elevation)) - margin
    return DetectorParams(**{"inner_radius": inner, "outer_radius": outer, **overrides})


@dataclass(frozen=True)
class VisionMeasurement(Measurement):
    """A :class:`~omniform.sensing.angles.Measurement` with the vision front end's diagnostics.

    Attributes
    ----------
    y : ndarray, shape (N, q, 2)
        ``(psi, beta)``; NaN where a needed blob was missing.
    angles : ndarray, shape (N, q, 3)
        Measured ``(xi, psi, eta)``, radians, NaN where missing.
    detected : ndarray of bool, shape (N, q, 3)
        Whether the blob behind each of ``(xi, psi, eta)`` was found.
    true_angles : ndarray, shape (N, q, 3)
        Noise-free ``(xi, psi, eta)`` of the true poses.
    error : ndarray, shape (N, q, 3)
        ``angles - true_angles`` wrapped to ``(-pi, pi]``, NaN where missing.
    area : ndarray of int, shape (N, q, 3)
        Pixel area of each blob, 0 where missing.
    frames : list or None
        If the sensor keeps frames: per trial, the list of ``1 + q`` BGR images (leader first).
    """

    detected: np.ndarray = None
    true_angles: np.ndarray = None
    error: np.ndarray = None
    area: np.ndarray = None
    frames: list | None = None


@dataclass(frozen=True)
class VisionSensor:
    """Camera-in-the-loop view-angle sensor (render -> HSV blob detection -> view angles).

    Parameters
    ----------
    d : ndarray, shape (q,)
        Marker offset of each follower, metres (also where the renderer puts the marker).
    leader_camera : CatadioptricCamera
        Default: the leader's camera of Sec. V-B (principal point (159.48, 123.70) px).
    follower_cameras : tuple of CatadioptricCamera
        One per follower, or a single one shared by all. Default: the follower's camera of
        Sec. V-B (principal point (172.89, 126.53) px).
    looks : tuple of RobotLook, optional
        Leader first, then each follower; default :func:`~omniform.sensing.camera.default_looks`.
    render_options : RenderOptions
        Image noise, blur and lighting.
    detector : DetectorParams, optional
        Shared by all cameras; default :func:`detector_params_for` each camera.
    hue_tolerance : float
        Half-width of each colour class's hue interval, degrees.
    angle_sigma : tuple of float
        Optional extra white Gaussian noise on ``(xi, psi, eta)``, radians, drawn from the
        ``noise`` argument of :meth:`measure` (zero: ``noise`` is ignored).
    keep_frames : bool
        Return the rendered images in :attr:`VisionMeasurement.frames`.
    """

    d: np.ndarray
    leader_camera: CatadioptricCamera = paper_leader_camera()
    follower_cameras: tuple[CatadioptricCamera, ...] = (paper_follower_camera(),)
    looks: tuple[RobotLook, ...] | None = None
    render_options: RenderOptions = RenderOptions()
    detector: DetectorParams | None = None
    hue_tolerance: float = HUE_TOLERANCE
    angle_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0)
    keep_frames: bool = False

    noise_dim = 3
    """Standard normals consumed per follower and step (used only by ``angle_sigma``)."""

    def __post_init__(self):
        d = np.atleast_1d(np.asarray(self.d, dtype=float))
        object.__setattr__(self, "d", d)
        q = d.size
        if len(self.follower_cameras) not in (1, q):
            raise ValueError(f"follower_cameras must hold 1 or {q} cameras, got {len(self.follower_cameras)}")
        if self.looks is not None and len(self.looks) != q + 1:
            raise ValueError(f"looks must hold {q + 1} entries (leader first), got {len(self.looks)}")

    @property
    def q(self) -> int:
        """Number of followers."""
        return self.d.size

    @cached_property
    def robot_looks(self) -> tuple[RobotLook, ...]:
        """The looks in use, leader first."""
        return self.looks if self.looks is not None else default_looks(self.q)

    @cached_property
    def cameras(self) -> tuple[CatadioptricCamera, ...]:
        """Leader's camera, then each follower's."""
        fc = self.follower_cameras
        return (self.leader_camera,) + (tuple(fc) if len(fc) == self.q else tuple(fc) * self.q)

    @cached_property
    def detector_params(self) -> tuple:
        """The blob detector's parameters per camera (leader's first)."""
        return tuple(self.detector or detector_params_for(c) for c in self.cameras)

    @cached_property
    def color_classes(self) -> tuple[list, list]:
        """Colour classes the leader's camera looks for (body and marker of each follower) and
        those each follower's camera looks for (the leader's body)."""
        looks = self.robot_looks
        tol = self.hue_tolerance
        for i, lk in enumerate(looks[1:]):
            if lk.marker_bgr is None:
                raise ValueError(f"follower {i} has no marker colour: psi cannot be measured")
        leader_classes = []
        for lk in looks[1:]:
            leader_classes += [ColorClass.from_bgr(lk.body_bgr, hue_tolerance=tol),
                               ColorClass.from_bgr(lk.marker_bgr, hue_tolerance=tol)]
        return leader_classes, [ColorClass.from_bgr(looks[0].body_bgr, hue_tolerance=tol)]

    def render(self, leader, followers, rng=None) -> list[np.ndarray]:
        """Images of the leader and of every follower for one trial.

        Parameters
        ----------
        leader : ndarray, shape (3,)
        followers : ndarray, shape (q, 3)
        rng : numpy.random.Generator, optional
            Required when :attr:`render_options` is stochastic.

        Returns
        -------
        list of ``1 + q`` BGR images, leader first.
        """
        objs = scene_objects(leader, followers, self.d, self.robot_looks)
        poses = [np.asarray(leader, float)] + list(np.asarray(followers, float).reshape(-1, 3))
        return [
            render_view(cam, pose, objs, self.render_options, rng, observer_index=i)
            for i, (cam, pose) in enumerate(zip(self.cameras, poses))
        ]

    def detect(self, frames):
        """View angles from the ``1 + q`` images of one trial.

        Returns
        -------
        angles : ndarray, shape (q, 3)
            ``(xi, psi, eta)`` radians, NaN where missing.
        found : ndarray of bool, shape (q, 3)
        area : ndarray of int, shape (q, 3)
        """
        q = self.q
        leader_classes, follower_classes = self.color_classes
        params = self.detector_params
        angles = np.full((q, 3), np.nan)
        found = np.zeros((q, 3), bool)
        area = np.zeros((q, 3), int)
        cam = self.cameras[0]
        b = detect_blobs(frames[0], leader_classes, cam.principal_point, cam.mounting_yaw, params[0])
        angles[:, :2] = b.view_angle.reshape(q, 2)
        found[:, :2] = b.found.reshape(q, 2)
        area[:, :2] = b.area.reshape(q, 2)
        for i in range(q):
            cam = self.cameras[i + 1]
            b = detect_blobs(frames[i + 1], follower_classes, cam.principal_point, cam.mounting_yaw,
                             params[i + 1])
            angles[i, 2], found[i, 2], area[i, 2] = b.view_angle[0], b.found[0], b.area[0]
        return angles, found, area

    def measure(self, leader, followers, noise, rngs=None) -> VisionMeasurement:
        """Measure ``y = (psi, beta)`` for every follower of every trial from rendered images.

        Parameters
        ----------
        leader : ndarray, shape (N, 3)
        followers : ndarray, shape (N, q, 3)
        noise : ndarray, shape (N, q, 3)
            Standard normals for the optional ``angle_sigma`` (ignored when it is zero).
        rngs : sequence of numpy.random.Generator, optional
            One per trial, for the image noise and lighting; required when
            :attr:`render_options` is stochastic.

        Returns
        -------
        VisionMeasurement
        """
        leader = np.asarray(leader, float).reshape(-1, 3)
        followers = np.asarray(followers, float).reshape(leader.shape[0], -1, 3)
        N, q = followers.shape[:2]
        if q != self.q:
            raise ValueError(f"sensor built for {self.q} followers, got {q}")
        if self.render_options.stochastic and (rngs is None or len(rngs) != N):
            raise ValueError("stochastic RenderOptions need one np.random.Generator per trial (rngs)")
        angles = np.empty((N, q, 3))
        found = np.empty((N, q, 3), bool)
        area = np.empty((N, q, 3), int)
        frames = [] if self.keep_frames else None
        for n in range(N):
            imgs = self.render(leader[n], followers[n], None if rngs is None else rngs[n])
            angles[n], found[n], area[n] = self.detect(imgs)
            if frames is not None:
                frames.append(imgs)
        if any(s > 0 for s in self.angle_sigma):
            angles = wrap_angle(angles + np.asarray(noise) * np.asarray(self.angle_sigma))
        truth = true_view_angles(leader, followers, self.d)
        y = np.stack([angles[..., 1], beta_from_view_angles(angles[..., 0], angles[..., 2])], axis=-1)
        return VisionMeasurement(
            y=y,
            angles=angles,
            detected=found,
            true_angles=truth,
            error=wrap_angle(angles - truth),
            area=area,
            frames=frames,
        )
