"""Renderer of the robots' panoramic colour images (Sec. V-B, Figs. 2 and 5).

Each robot carries a central catadioptric camera (:mod:`.model`). The scene holds, for every
robot, a coloured body of Scarab size and, on a follower, the coloured marker ``P`` at distance
``d`` ahead of its centre; a grey floor, a pale background above the horizon, the black central
blind spot and the black outside of the mirror's rim. Robots occlude one another (per-pixel
depth test). The observing robot itself is not drawn: its own body lies under the mirror and its
own marker's mast is taken to be masked out of its image.

Method
------
Once per camera, the ray of every pixel centre inside the mirror's annulus is computed with
:func:`~.model.back_project` and expressed in the robot's body frame; the rays are sorted by their
bearing. Per frame, each object is moved into the observer's body frame, the contiguous run of
rays whose bearings can meet it is cut from the sorted table, and those rays are intersected with
the object in closed form (vertical cylinder: a quadratic; box: the slab test). A depth buffer
resolves occlusion. Everything else (floor, background, blind spot, rim) is a per-camera image
computed once.

Images are ``uint8`` arrays of shape ``(height, width, 3)`` in OpenCV's BGR channel order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from ...geometry import marker_position
from .model import CatadioptricCamera, back_project, camera_to_body

__all__ = [
    "RobotLook",
    "RenderOptions",
    "ray_table",
    "background_image",
    "render_view",
    "render_scene",
    "default_looks",
    "save_frame",
    "scene_objects",
    "SCARAB_SIZE",
]

SCARAB_SIZE = (0.20, 0.135, 0.222)
"""Scarab robot: length along the heading, width, height, metres (Sec. V-B)."""


@dataclass(frozen=True)
class RobotLook:
    """Shape and colours of one robot as its teammates' cameras see it.

    Parameters
    ----------
    body_bgr : tuple of int
        Body colour, BGR 0-255. Must be saturated (it is found by its hue).
    marker_bgr : tuple of int or None
        Colour of the marker ``P`` (followers); None for a robot without marker (the leader).
    body_shape : {"cylinder", "box"}
        ``"box"``: a box of ``body_size``. ``"cylinder"``: a vertical cylinder of radius
        ``body_radius`` and height ``body_size[2]`` about the robot's centre (a coloured shell
        around the Scarab's chassis); it is seen symmetric about the bearing of its axis from any
        viewpoint, so its blob's centroid gives the bearing of the centre ``C`` without bias
        (measured RMS error 0.05 deg at 320x240). A box is not: its silhouette and its visible
        faces are lopsided when seen at a slant, and its centroid's bearing is off by 0.25 deg
        RMS, up to about 1.1 deg, at 0.45-2.5 m.
    body_size : tuple of float
        ``(length, width, height)`` in metres (Scarab: 20 x 13.5 x 22.2 cm).
    body_radius : float
        Cylinder radius in metres (``body_shape="cylinder"``); default: half the mean of length
        and width.
    marker_radius : float
        Radius of the marker's vertical cylinder, metres.
    marker_z : tuple of float
        Bottom and top heights of the marker above the floor, metres.
    """

    body_bgr: tuple[int, int, int]
    marker_bgr: tuple[int, int, int] | None = None
    body_shape: Literal["cylinder", "box"] = "cylinder"
    body_size: tuple[float, float, float] = SCARAB_SIZE
    body_radius: float = 0.084
    marker_radius: float = 0.03
    marker_z: tuple[float, float] = (0.12, 0.34)

    def __post_init__(self):
        if self.body_shape not in ("cylinder", "box"):
            raise ValueError(f"body_shape must be 'cylinder' or 'box', got {self.body_shape!r}")
        if not self.marker_z[0] < self.marker_z[1]:
            raise ValueError(f"marker_z must be (bottom, top) with bottom < top, got {self.marker_z}")


def default_looks(q: int) -> tuple[RobotLook, ...]:
    """Looks of a leader and ``q <= 3`` followers, each body and marker with its own hue.

    Leader red (hue 0, so its threshold wraps around); followers' bodies blue, green, cyan;
    their markers yellow, magenta, orange.

    Returns
    -------
    tuple of RobotLook, length ``1 + q``: leader first.
    """
    bodies = [(220, 60, 0), (40, 200, 0), (210, 210, 0)]
    markers = [(0, 220, 230), (220, 0, 220), (0, 130, 255)]
    if q > len(bodies):
        raise ValueError(f"default colours exist for up to {len(bodies)} followers, got q={q}")
    leader = RobotLook(body_bgr=(0, 0, 210))
    return (leader,) + tuple(RobotLook(body_bgr=bodies[i], marker_bgr=markers[i]) for i in range(q))


@dataclass(frozen=True)
class RenderOptions:
    """Image formation options.

    Parameters
    ----------
    noise_sigma : float
        Standard deviation of additive white Gaussian pixel noise, grey levels (0-255 scale).
    blur_sigma : float
        Standard deviation of a Gaussian blur (optics, focus), pixels; 0 for none.
    brightness : float
        Global gain of the lighting (1 = nominal).
    brightness_jitter : float
        Standard deviation of the natural log of a random per-frame gain (flicker, auto-exposure).
    gradient : float
        Relative amplitude of a linear illumination ramp across the image (uneven lighting); its
        direction is drawn per frame.
    light_bearing : float
        World bearing (radians) of the horizontal light direction used to shade the vertical
        faces.
    ambient : float
        Shade of a vertical face turned away from the light, fraction of its full colour.
    floor_bgr, background_bgr : tuple of int
        Floor colour near the robot, and colour above the horizon (both unsaturated).
    noise_generator : {"opencv", "numpy"}
        Source of the pixel noise. ``"opencv"``: ``cv2.randn`` seeded per frame with an integer
        drawn from the caller's generator (reproducible, about 3x faster); ``"numpy"``: the
        caller's generator directly.
    """

    noise_sigma: float = 0.0
    blur_sigma: float = 0.0
    brightness: float = 1.0
    brightness_jitter: float = 0.0
    gradient: float = 0.0
    light_bearing: float = 0.6
    ambient: float = 0.6
    floor_bgr: tuple[int, int, int] = (120, 125, 130)
    background_bgr: tuple[int, int, int] = (205, 200, 195)
    noise_generator: Literal["opencv", "numpy"] = "opencv"

    @property
    def stochastic(self) -> bool:
        """Whether rendering draws random numbers (and so needs a generator)."""
        return self.noise_sigma > 0 or self.brightness_jitter > 0 or self.gradient > 0


@dataclass(frozen=True)
class RayTable:
    """Per-camera rays of the pixels inside the mirror's annulus, sorted by bearing.

    Attributes
    ----------
    pixel : ndarray of int, shape (n,)
        Flat pixel index ``v * width + u``.
    bearing : ndarray, shape (n,)
        Bearing of each ray in the robot's body frame, radians, increasing.
    direction : ndarray, shape (3, n)
        Unit direction of each ray in the body frame (``X`` ahead, ``Y`` left, ``Z`` up).
    """

    pixel: np.ndarray
    bearing: np.ndarray
    direction: np.ndarray = field(repr=False)


@lru_cache(maxsize=32)
def ray_table(camera: CatadioptricCamera) -> RayTable:
    """Rays of the pixel centres of ``camera`` between its blind spot and its rim (cached)."""
    w, h = camera.image_size
    v, u = np.mgrid[0:h, 0:w]
    rays = back_project(camera, np.stack([u, v], axis=-1).reshape(-1, 2).astype(float))
    d = camera_to_body(camera, rays) - np.array([0.0, 0.0, camera.height])
    elevation = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
    ok = np.isfinite(elevation)
    ok &= (elevation > camera.blind_spot_elevation) & (elevation < camera.rim_elevation)
    idx = np.nonzero(ok)[0]
    bearing = np.arctan2(d[idx, 1], d[idx, 0])
    order = np.argsort(bearing, kind="stable")
    idx, bearing = idx[order], bearing[order]
    direction = np.ascontiguousarray(d[idx].T)
    for a in (bearing, direction, idx):
        a.setflags(write=False)
    return RayTable(pixel=idx, bearing=bearing, direction=direction)


@lru_cache(maxsize=32)
def _background(camera: CatadioptricCamera, floor_bgr, background_bgr) -> np.ndarray:
    w, h = camera.image_size
    table = ray_table(camera)
    img = np.zeros((h * w, 3), np.uint8)
    dz = table.direction[2]
    floor = dz < 0
    # floor darkens slowly with distance (the light is overhead); above the horizon: uniform
    dist = np.where(floor, camera.height / np.maximum(-dz, 1e-9), np.inf)
    shade = 0.55 + 0.45 / (1.0 + (dist / 2.0) ** 2)
    col = np.where(
        floor[:, None],
        np.asarray(floor_bgr, float)[None, :] * shade[:, None],
        np.asarray(background_bgr, float)[None, :],
    )
    img[table.pixel] = np.clip(col, 0, 255).astype(np.uint8)
    img = img.reshape(h, w, 3)
    img.setflags(write=False)
    return img


def background_image(camera: CatadioptricCamera, options: RenderOptions = RenderOptions()):
    """The static part of a camera's image: floor, background, blind spot and rim (read-only)."""
    return _background(camera, tuple(options.floor_bgr), tuple(options.background_bgr))


# --- closed-form ray/object intersections; rays start at (0, 0, h) -------------------------


def _hit_cylinder(D, h, cx, cy, r, z0, z1, light):
    """Distance along rays ``D`` (3, n) to a vertical cylinder, inf where missed; and shade."""
    dx, dy, dz = D
    a = dx * dx + dy * dy
    b = dx * cx + dy * cy  # half of -b in the usual notation
    c = cx * cx + cy * cy - r * r
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (b - np.sqrt(disc)) / a
        z = h + t * dz
        side = (disc >= 0) & (t > 0) & (z >= z0) & (z <= z1)
        t = np.where(side, t, np.inf)
        nx = (t * dx - cx) / r
        ny = (t * dy - cy) / r
        shade = np.where(side, np.maximum(nx * light[0] + ny * light[1], 0.0), 1.0)
        for zc, visible in ((z1, h > z1), (z0, h < z0)):
            if visible:
                tc = (zc - h) / dz
                px, py = tc * dx - cx, tc * dy - cy
                cap = (tc > 0) & (px * px + py * py <= r * r) & (tc < t)
                t = np.where(cap, tc, t)
                shade = np.where(cap, 1.0, shade)
    return t, shade


def _hit_box(D, h, cx, cy, heading, half_l, half_w, z0, z1, light):
    """Distance along rays ``D`` (3, n) to an upright box, inf where missed; and shade."""
    c, s = np.cos(heading), np.sin(heading)
    ox, oy = c * -cx + s * -cy, -s * -cx + c * -cy
    dx = c * D[0] + s * D[1]
    dy = -s * D[0] + c * D[1]
    dz = D[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        tx1, tx2 = (-half_l - ox) / dx, (half_l - ox) / dx
        ty1, ty2 = (-half_w - oy) / dy, (half_w - oy) / dy
        tz1, tz2 = (z0 - h) / dz, (z1 - h) / dz
        nx, ny, nz = np.minimum(tx1, tx2), np.minimum(ty1, ty2), np.minimum(tz1, tz2)
        near = np.maximum(np.maximum(nx, ny), nz)
        far = np.minimum(np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)), np.maximum(tz1, tz2))
    hit = (near <= far) & (near > 0)
    t = np.where(hit, near, np.inf)
    # outward normal of the entry face, in the observer's frame
    on_x = near == nx
    on_y = (near == ny) & ~on_x
    sx = -np.sign(dx)
    sy = -np.sign(dy)
    lx, ly = light
    shade_x = np.maximum(sx * (c * lx + s * ly), 0.0)
    shade_y = np.maximum(sy * (-s * lx + c * ly), 0.0)
    shade = np.where(on_x, shade_x, np.where(on_y, shade_y, 1.0))
    return t, shade


def _scene_objects(leader, followers, d, looks):
    """World objects: list of (robot index, kind, x, y, heading, dims, z0, z1, bgr)."""
    objs = []
    poses = [np.asarray(leader, float)] + [np.asarray(f, float) for f in followers]
    for i, (pose, look) in enumerate(zip(poses, looks)):
        length, width, height = look.body_size
        if look.body_shape == "cylinder":
            objs.append((i, "cyl", pose[0], pose[1], pose[2], (look.body_radius,), 0.0, height,
                         look.body_bgr))
        else:
            objs.append((i, "box", pose[0], pose[1], pose[2], (length / 2, width / 2), 0.0, height,
                         look.body_bgr))
        if i > 0 and look.marker_bgr is not None:
            p = marker_position(pose, d[i - 1])
            objs.append((i, "cyl", p[0], p[1], pose[2], (look.marker_radius,), look.marker_z[0],
                         look.marker_z[1], look.marker_bgr))
    return objs


def _sector(bearing, lo, hi):
    """Slices of the sorted ``bearing`` array covering ``[lo, hi]`` (which may wrap at pi)."""
    lo = (lo + np.pi) % (2 * np.pi) - np.pi
    hi = (hi + np.pi) % (2 * np.pi) - np.pi
    i0 = int(np.searchsorted(bearing, lo))
    i1 = int(np.searchsorted(bearing, hi, side="right"))
    if lo <= hi:
        return [slice(i0, i1)]
    return [slice(i0, bearing.size), slice(0, i1)]


def render_view(
    camera: CatadioptricCamera,
    observer,
    objects,
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
    observer_index: int | None = None,
) -> np.ndarray:
    """Render one robot's panoramic image.

    Parameters
    ----------
    camera : CatadioptricCamera
        The observer's camera.
    observer : ndarray, shape (3,)
        The observer's world pose ``(x, y, theta)``, metres and radians.
    objects : list
        Scene objects from :func:`scene_objects` (bodies and markers of all robots).
    options : RenderOptions
    rng : numpy.random.Generator, optional
        Required when ``options.stochastic``.
    observer_index : int, optional
        Robot index of the observer; its own objects are not drawn.

    Returns
    -------
    ndarray of uint8, shape (height, width, 3), BGR.
    """
    if options.stochastic and rng is None:
        raise ValueError("these RenderOptions draw random numbers: pass an np.random.Generator")
    table = ray_table(camera)
    w, hgt = camera.image_size
    img = background_image(camera, options).copy()
    flat = img.reshape(-1, 3)
    ox, oy, oth = (float(v) for v in observer)
    c, s = np.cos(oth), np.sin(oth)
    lb = options.light_bearing - oth
    light = (np.cos(lb), np.sin(lb))
    h = camera.height
    depth = None
    hits = []  # (slice, mask, colour) per object, applied after the depth test
    for k, (robot, kind, x, y, heading, dims, z0, z1, bgr) in enumerate(objects):
        if robot == observer_index:
            continue
        bx, by = c * (x - ox) + s * (y - oy), -s * (x - ox) + c * (y - oy)
        bh = heading - oth
        radius = dims[0] if kind == "cyl" else float(np.hypot(*dims))
        dist = float(np.hypot(bx, by))
        if dist <= radius * 1.0001:
            continue  # the object encloses the camera: not a valid scene
        centre = np.arctan2(by, bx)
        half = np.arcsin(radius / dist) + 1e-3
        for sl in _sector(table.bearing, centre - half, centre + half):
            if sl.stop <= sl.start:
                continue
            D = table.direction[:, sl]
            if kind == "cyl":
                t, shade = _hit_cylinder(D, h, bx, by, dims[0], z0, z1, light)
            else:
                t, shade = _hit_box(D, h, bx, by, bh, dims[0], dims[1], z0, z1, light)
            if depth is None:
                depth = np.full(table.bearing.size, np.inf)
                label = np.full(table.bearing.size, -1, np.int32)
                shades = np.zeros(table.bearing.size)
            seg = depth[sl]
            closer = t < seg
            if not closer.any():
                continue
            seg[closer] = t[closer]
            label[sl][closer] = k
            shades[sl][closer] = options.ambient + (1.0 - options.ambient) * shade[closer]
    if depth is not None:
        sel = np.nonzero(label >= 0)[0]
        if sel.size:
            palette = np.array([o[8] for o in objects], float)
            col = palette[label[sel]] * shades[sel, None]
            flat[table.pixel[sel]] = col.astype(np.uint8)
    return _finish(img, options, rng)


@lru_cache(maxsize=8)
def _ramp_grids(height, width):
    """Pixel coordinates about the image centre, divided by half the diagonal (float32)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    half_diag = np.float32(0.5 * np.hypot(width, height))
    gu, gv = (u - width / 2) / half_diag, (v - height / 2) / half_diag
    gu.setflags(write=False)
    gv.setflags(write=False)
    return gu, gv


def _finish(img, options: RenderOptions, rng):
    """Blur, lighting and noise (in that order: optics, then the sensor)."""
    if options.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), options.blur_sigma)
    gain = options.brightness
    if options.brightness_jitter > 0:
        gain *= float(np.exp(options.brightness_jitter * rng.standard_normal()))
    if gain == 1.0 and options.gradient == 0 and options.noise_sigma == 0:
        return img
    out = img.astype(np.float32)
    if options.gradient > 0:
        a = rng.uniform(-np.pi, np.pi)
        gu, gv = _ramp_grids(*img.shape[:2])
        scale = gu * np.float32(np.cos(a) * options.gradient * gain)
        scale += gv * np.float32(np.sin(a) * options.gradient * gain)
        scale += np.float32(gain)
        out *= scale[..., None]
    elif gain != 1.0:
        out *= np.float32(gain)
    if options.noise_sigma > 0:
        if options.noise_generator == "opencv":
            # OpenCV's generator, seeded from ``rng`` for this frame: 3x faster than numpy's
            noise = np.empty_like(out)
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            # one channel: for a 3-channel array cv2.randn would take sigma for channel 0 only
            cv2.randn(noise.reshape(noise.shape[0], -1), 0.0, float(options.noise_sigma))
            out += noise
        else:
            out += np.float32(options.noise_sigma) * rng.standard_normal(out.shape, dtype=np.float32)
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)


def scene_objects(leader, followers, d, looks):
    """The bodies and markers of the leader and its followers, in world coordinates.

    Parameters
    ----------
    leader : ndarray, shape (3,)
    followers : ndarray, shape (q, 3)
    d : ndarray, shape (q,)
        Marker offsets, metres.
    looks : sequence of RobotLook, length ``1 + q`` (leader first)

    Returns
    -------
    list of tuples ``(robot, kind, x, y, heading, dims, z0, z1, bgr)``; robot 0 is the leader.
    """
    followers = np.asarray(followers, float).reshape(-1, 3)
    d = np.broadcast_to(np.asarray(d, float), (followers.shape[0],))
    if len(looks) != followers.shape[0] + 1:
        raise ValueError(f"need {followers.shape[0] + 1} looks (leader first), got {len(looks)}")
    return _scene_objects(leader, followers, d, looks)


def render_scene(
    leader,
    followers,
    d,
    looks,
    cameras,
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
):
    """Render the images of the leader and of every follower at one instant.

    Parameters
    ----------
    leader : ndarray, shape (3,)
        Leader pose ``(x, y, theta)``.
    followers : ndarray, shape (q, 3)
    d : ndarray, shape (q,)
        Marker offsets, metres.
    looks : sequence of RobotLook, length ``1 + q``, leader first
    cameras : sequence of CatadioptricCamera, length ``1 + q``, leader first
    options : RenderOptions
    rng : numpy.random.Generator, optional
        Required when ``options.stochastic``.

    Returns
    -------
    list of ndarray, length ``1 + q``: the leader's image, then each follower's.
    """
    followers = np.asarray(followers, float).reshape(-1, 3)
    objs = scene_objects(leader, followers, d, looks)
    poses = [np.asarray(leader, float)] + list(followers)
    return [
        render_view(cam, pose, objs, options, rng, observer_index=i)
        for i, (cam, pose) in enumerate(zip(cameras, poses))
    ]


def save_frame(path, image) -> Path:
    """Write a BGR frame as PNG (or any format ``cv2.imwrite`` knows by the suffix)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
    return path
