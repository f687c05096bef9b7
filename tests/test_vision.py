"""Vision front end: HSV blob detection and the camera-in-the-loop sensor."""

import cv2
import numpy as np
import pytest

from omniform.geometry import follower_poses_from_polar, wrap_angle
from omniform.sensing.angles import AngleSensor, Measurement, beta_from_view_angles
from omniform.sensing.camera import (
    RenderOptions,
    RobotLook,
    default_looks,
    paper_follower_camera,
    paper_leader_camera,
)
from omniform.vision import (
    ColorClass,
    DetectorParams,
    VisionMeasurement,
    VisionSensor,
    detect_blobs,
    detector_params_for,
)

D = 0.2  # marker offset of Sec. V-B, m
NOISY = RenderOptions(noise_sigma=8.0, blur_sigma=0.7, brightness_jitter=0.1, gradient=0.2)
"""Image noise used for the stated bound: pixel noise of 8 grey levels, blur, flicker, ramp."""


def _scenes(rng, n, rho=(0.45, 2.0)):
    """Random leader poses and one follower per leader, polar state uniform in a box."""
    leader = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-np.pi, np.pi, n)])
    s = np.column_stack([rng.uniform(*rho, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)])
    return leader, follower_poses_from_polar(leader, s[:, None, :], D)


def _clear(leader, followers, looks):
    """Scenes where, in the leader's image, the follower's marker does not overlap its body.

    (A marker in front of the body splits the body's blob and biases ``xi``: a real effect of
    the setup, kept out of the accuracy statistics and measured separately.)"""
    c = followers[:, 0, :2] - leader[:, :2]
    p = c + D * np.column_stack([np.cos(followers[:, 0, 2]), np.sin(followers[:, 0, 2])])
    dc, dp = np.hypot(*c.T), np.hypot(*p.T)
    gap = np.abs(wrap_angle(np.arctan2(c[:, 1], c[:, 0]) - np.arctan2(p[:, 1], p[:, 0])))
    half = np.arcsin(looks[1].body_radius / dc) + np.arcsin(looks[1].marker_radius / dp)
    return gap > half + np.radians(0.5)


def _rms_deg(err):
    return np.degrees(np.sqrt(np.mean(err**2, axis=0)))


# --- detector ---------------------------------------------------------------------------------


def test_hue_ranges_wrap_around_red():
    red = ColorClass(hue=0.0, hue_tolerance=10.0)
    (lo1, hi1), (lo2, hi2) = red.ranges()
    assert lo1[0] == 175 and hi1[0] == 179 and lo2[0] == 0 and hi2[0] == 5
    (lo, hi), = ColorClass(hue=120.0, hue_tolerance=10.0).ranges()
    assert (lo[0], hi[0]) == (55, 65)
    (lo1, _), (_, hi2) = ColorClass(hue=352.0, hue_tolerance=14.0).ranges()
    assert lo1[0] == 169 and hi2[0] == 3


def _disc_image(centre, hues, radius=6, size=(320, 240)):
    """Black image with a disc whose left and right halves have the given OpenCV hues."""
    hsv = np.zeros((size[1], size[0], 3), np.uint8)
    v, u = np.mgrid[0 : size[1], 0 : size[0]]
    inside = (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius**2
    hsv[inside & (u < centre[0])] = (hues[0], 230, 200)
    hsv[inside & (u >= centre[0])] = (hues[1], 230, 200)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def test_red_blob_across_hue_zero_is_one_blob():
    pp = (159.48, 123.70)
    centre = (215.0, 80.0)
    img = _disc_image(centre, (177, 2))  # hues 354 and 4 degrees
    b = detect_blobs(img, [ColorClass(hue=0.0)], pp)
    assert b.found[0]
    assert b.area[0] == np.count_nonzero(img.any(-1))  # both halves in one component
    expected = np.arctan2(-(centre[1] - pp[1]), centre[0] - pp[0])
    assert abs(wrap_angle(b.view_angle[0] - expected)) < np.radians(0.5)
    # without the wrap-around one half is lost and the bearing moves
    no_wrap = ColorClass(hue=5.0, hue_tolerance=5.0)  # covers 0-10 deg only
    b2 = detect_blobs(img, [no_wrap], pp)
    assert b2.area[0] < 0.6 * b.area[0]


def test_detector_keeps_largest_blob_and_rejects_small_and_unsaturated():
    pp = (160.0, 120.0)
    img = _disc_image((220.0, 120.0), (60, 60), radius=5)  # green, on the +u axis: bearing 0
    img[40, 150] = cv2.cvtColor(np.array([[[60, 230, 200]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    b = detect_blobs(img, [ColorClass(hue=120.0)], pp)
    assert b.found[0] and abs(b.view_angle[0]) < 1e-9
    grey = np.full_like(img, 128)
    assert not detect_blobs(grey, [ColorClass(hue=120.0)], pp).found[0]
    tiny = _disc_image((220.0, 120.0), (60, 60), radius=1)  # a 5 px blob
    assert not detect_blobs(tiny, [ColorClass(hue=120.0)], pp, params=DetectorParams(min_area=9)).found[0]


def test_detector_ignores_blobs_outside_the_annulus():
    pp = (160.0, 120.0)
    img = _disc_image((163.0, 121.0), (60, 60), radius=4)  # in the blind spot
    params = DetectorParams(inner_radius=20.0, outer_radius=110.0)
    assert not detect_blobs(img, [ColorClass(hue=120.0)], pp, params=params).found[0]


def test_opening_removes_speckle_but_keeps_blobs():
    pp = (160.0, 120.0)
    rng = np.random.default_rng(4)
    img = _disc_image((200.0, 60.0), (120, 120), radius=6)  # blue
    speckle = rng.random(img.shape[:2]) < 0.01
    img[speckle] = (255, 0, 0)
    opened = detect_blobs(img, [ColorClass(hue=240.0)], pp, params=DetectorParams(opening=3))
    disc_area = np.count_nonzero(_disc_image((200.0, 60.0), (120, 120), radius=6).any(-1))
    assert opened.found[0] and opened.area[0] <= disc_area
    expected = np.arctan2(60.0, 40.0)
    assert abs(wrap_angle(opened.view_angle[0] - expected)) < np.radians(0.5)


# --- sensor: accuracy -------------------------------------------------------------------------


def test_sensor_matches_the_angle_sensor_interface():
    rng = np.random.default_rng(0)
    leader, followers = _scenes(rng, 3)
    vs = VisionSensor(d=np.array([D]))
    m = vs.measure(leader, followers, np.zeros((3, 1, 3)))
    assert isinstance(m, Measurement) and isinstance(m, VisionMeasurement)
    assert m.y.shape == (3, 1, 2) and m.angles.shape == (3, 1, 3)
    assert m.detected.shape == m.error.shape == m.true_angles.shape == (3, 1, 3)
    ref = AngleSensor(d=np.array([D]), sigma=(0.0, 0.0, 0.0)).measure(leader, followers, np.zeros((3, 1, 3)))
    np.testing.assert_allclose(m.true_angles, ref.angles, atol=1e-12)
    np.testing.assert_allclose(m.y[..., 0], m.angles[..., 1])
    np.testing.assert_allclose(m.y[..., 1], beta_from_view_angles(m.angles[..., 0], m.angles[..., 2]))
    assert m.frames is None


def _accuracy(options, n, seed):
    rng = np.random.default_rng(seed)
    leader, followers = _scenes(rng, n)
    vs = VisionSensor(d=np.array([D]), render_options=options)
    rngs = [np.random.default_rng([seed, i]) for i in range(n)]
    m = vs.measure(leader, followers, np.zeros((n, 1, 3)), rngs)
    clear = _clear(leader, followers, vs.robot_looks)
    return m, clear


@pytest.mark.slow
def test_bearing_rms_without_image_noise():
    """Known bearings, 320x240, no image noise: RMS error of each view angle below 0.5 deg.

    Measured about 0.05 deg (pixel quantisation of the blob boundaries); 0.2 deg is also
    asserted so that a regression of the renderer or detector is caught well before the
    requirement fails. With 200 scenes the sample RMS has a relative spread of
    ``1 / sqrt(2 n) = 5 %``."""
    m, clear = _accuracy(RenderOptions(), 300, seed=1)
    assert clear.sum() >= 120  # enough unobstructed scenes for the statistic
    assert m.detected.all()
    rms = _rms_deg(m.error[clear, 0])
    assert np.all(rms < 0.5), rms
    assert np.all(rms < 0.2), rms
    assert np.degrees(np.abs(m.error[clear, 0])).max() < 1.0
    # beta = -xi + eta + pi inherits both errors
    beta_err = wrap_angle(m.y[clear, 0, 1] - beta_from_view_angles(m.true_angles[clear, 0, 0], m.true_angles[clear, 0, 2]))
    assert _rms_deg(beta_err) < 0.5


@pytest.mark.slow
def test_bearing_rms_with_image_noise():
    """With pixel noise of 8 grey levels, 0.7 px blur, 10 % flicker and a 20 % lighting ramp the
    stated bound is RMS < 0.3 deg per view angle (measured about 0.14 deg) and no blob lost."""
    m, clear = _accuracy(NOISY, 300, seed=2)
    assert m.detected.all()
    rms = _rms_deg(m.error[clear, 0])
    assert np.all(rms < 0.3), rms


def test_marker_in_front_of_body_biases_xi_only():
    """When the marker stands in front of the body (from the leader), ``xi`` degrades but
    ``psi`` (the marker is in front) does not."""
    m, clear = _accuracy(RenderOptions(), 150, seed=3)
    blocked = ~clear
    assert blocked.sum() > 20
    rms_blocked = _rms_deg(m.error[blocked, 0][~np.isnan(m.error[blocked, 0]).any(1)])
    assert rms_blocked[1] < 0.5  # psi
    assert rms_blocked[0] > _rms_deg(m.error[clear, 0])[0]  # xi is worse


@pytest.mark.parametrize(
    "xi, f, rim",
    [(0.9, 66.0, 0.35), (0.7, 45.0, 0.25), (1.0, 60.0, 0.40), (0.8, 45.0, 0.45)],
)
def test_bearings_unchanged_when_xi_and_focal_length_change(xi, f, rim):
    """The detector uses the principal point only: changing the mirror and focal length moves
    the blobs radially but leaves their view angles unchanged (to pixel quantisation)."""
    rng = np.random.default_rng(5)
    leader, followers = _scenes(rng, 40, rho=(0.5, 1.2))
    base = VisionSensor(d=np.array([D])).measure(leader, followers, np.zeros((40, 1, 3)))
    cam_l = paper_leader_camera(xi=xi, fx=f, fy=f, rim_elevation=rim)
    cam_f = paper_follower_camera(xi=xi, fx=f, fy=f, rim_elevation=rim)
    for cam in (cam_l, cam_f):
        assert cam.radius_at_elevation(rim) < 112  # the mirror fits in the 320x240 frame
    vs = VisionSensor(d=np.array([D]), leader_camera=cam_l, follower_cameras=(cam_f,))
    m = vs.measure(leader, followers, np.zeros((40, 1, 3)))
    clear = _clear(leader, followers, vs.robot_looks)
    assert m.detected[clear].all()
    diff = wrap_angle(m.angles[clear] - base.angles[clear])
    assert np.degrees(np.abs(diff)).max() < 0.6
    assert np.all(_rms_deg(m.error[clear, 0]) < 0.5)


def test_mounting_yaw_is_compensated():
    rng = np.random.default_rng(6)
    leader, followers = _scenes(rng, 30, rho=(0.5, 1.2))
    vs = VisionSensor(
        d=np.array([D]),
        leader_camera=paper_leader_camera(mounting_yaw=1.1),
        follower_cameras=(paper_follower_camera(mounting_yaw=-2.5),),
    )
    m = vs.measure(leader, followers, np.zeros((30, 1, 3)))
    clear = _clear(leader, followers, vs.robot_looks)
    assert np.all(_rms_deg(m.error[clear, 0]) < 0.5)


def test_wrong_principal_point_gives_wrong_bearings():
    """Using the picture's geometric centre instead of the principal point (they differ by
    13 px on the follower's camera of Sec. V-B) shifts the view angles by degrees: the test of
    the principal-point requirement can fail."""
    cam = paper_follower_camera()
    looks = default_looks(1)
    rng = np.random.default_rng(7)
    leader, followers = _scenes(rng, 30, rho=(0.5, 1.2))
    vs = VisionSensor(d=np.array([D]))
    errs = []
    for n in range(30):
        frames = vs.render(leader[n], followers[n])
        cls = [ColorClass.from_bgr(looks[0].body_bgr)]
        good = detect_blobs(frames[1], cls, cam.principal_point, params=detector_params_for(cam))
        bad = detect_blobs(frames[1], cls, (160.0, 120.0), params=detector_params_for(cam))
        errs.append(wrap_angle(bad.view_angle - good.view_angle))
    assert np.degrees(np.sqrt(np.mean(np.square(errs)))) > 3.0


# --- sensor: missing measurements -------------------------------------------------------------


def test_occluded_follower_makes_xi_and_beta_missing():
    """Follower 2 directly between the leader and follower 1 hides follower 1's body: xi_1 is
    missing, hence beta_1; it is counted in ``detected``; follower 2 is measured."""
    leader = np.array([[0.0, 0.0, 0.0]])
    followers = np.array([[[-1.1, 0.0, np.pi], [-0.5, 0.0, 0.0]]])  # F1 far behind, F2 near
    vs = VisionSensor(d=np.array([D, D]))
    m = vs.measure(leader, followers, np.zeros((1, 2, 3)))
    assert not m.detected[0, 0, 0]
    assert np.isnan(m.angles[0, 0, 0]) and np.isnan(m.y[0, 0, 1])
    assert m.detected[0, 1].all() and np.isfinite(m.y[0, 1]).all()
    # the same scene without follower 2 in the way: everything is measured
    followers_clear = followers.copy()
    followers_clear[0, 1] = (-0.5, 1.0, 0.0)
    m2 = vs.measure(leader, followers_clear, np.zeros((1, 2, 3)))
    assert m2.detected.all()


def test_too_dark_images_lose_every_blob():
    rng = np.random.default_rng(8)
    leader, followers = _scenes(rng, 4)
    vs = VisionSensor(d=np.array([D]), render_options=RenderOptions(brightness=0.15))
    m = vs.measure(leader, followers, np.zeros((4, 1, 3)))
    assert not m.detected.any() and np.isnan(m.y).all()
    dim = VisionSensor(d=np.array([D]), render_options=RenderOptions(brightness=0.6))
    m_dim = dim.measure(leader, followers, np.zeros((4, 1, 3)))
    assert m_dim.detected.all()


# --- sensor: randomness, frames, validation ---------------------------------------------------


def test_image_noise_needs_generators_and_replays():
    rng = np.random.default_rng(9)
    leader, followers = _scenes(rng, 2)
    vs = VisionSensor(d=np.array([D]), render_options=NOISY, keep_frames=True)
    with pytest.raises(ValueError, match="Generator"):
        vs.measure(leader, followers, np.zeros((2, 1, 3)))
    a = vs.measure(leader, followers, None, [np.random.default_rng(1), np.random.default_rng(2)])
    b = vs.measure(leader, followers, None, [np.random.default_rng(1), np.random.default_rng(2)])
    np.testing.assert_array_equal(a.angles, b.angles)
    assert len(a.frames) == 2 and len(a.frames[0]) == 2
    np.testing.assert_array_equal(a.frames[1][0], b.frames[1][0])
    # trial 1 replayed alone gives the same answer as inside the batch
    c = vs.measure(leader[1:], followers[1:], None, [np.random.default_rng(2)])
    np.testing.assert_array_equal(c.angles[0], a.angles[1])


def test_extra_angle_noise_uses_the_noise_argument():
    rng = np.random.default_rng(10)
    leader, followers = _scenes(rng, 2)
    noise = np.ones((2, 1, 3))
    sig = (0.01, 0.02, 0.03)
    base = VisionSensor(d=np.array([D])).measure(leader, followers, noise)
    extra = VisionSensor(d=np.array([D]), angle_sigma=sig).measure(leader, followers, noise)
    np.testing.assert_allclose(wrap_angle(extra.angles - base.angles), np.broadcast_to(sig, (2, 1, 3)), atol=1e-12)


def test_sensor_validates_its_configuration():
    with pytest.raises(ValueError, match="follower_cameras"):
        VisionSensor(d=np.array([D, D, D]), follower_cameras=(paper_follower_camera(),) * 2)
    with pytest.raises(ValueError, match="looks"):
        VisionSensor(d=np.array([D]), looks=default_looks(2))
    vs = VisionSensor(d=np.array([D]), looks=(RobotLook((0, 0, 200)), RobotLook((200, 0, 0))))
    with pytest.raises(ValueError, match="marker"):
        vs.measure(np.zeros((1, 3)), np.array([[[-1.0, 0.0, 0.0]]]), None)
    with pytest.raises(ValueError, match="followers"):
        VisionSensor(d=np.array([D])).measure(np.zeros((1, 3)), np.zeros((1, 2, 3)), None)
