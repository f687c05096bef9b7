"""Central catadioptric camera (unified sphere model) and renderer."""

import cv2
import numpy as np
import pytest

from omniform.sensing.camera import (
    CatadioptricCamera,
    RenderOptions,
    RobotLook,
    back_project,
    background_image,
    body_to_camera,
    camera_to_body,
    default_looks,
    image_azimuth,
    paper_follower_camera,
    paper_leader_camera,
    project,
    ray_table,
    render_scene,
    render_view,
    save_frame,
    scene_objects,
    view_angle_from_pixels,
)


def _random_camera(rng, square=False):
    fx = rng.uniform(40, 400)
    fy = fx if square else fx * rng.uniform(0.8, 1.25)
    return CatadioptricCamera(
        xi=rng.uniform(0.0, 1.0),
        fx=fx,
        fy=fy,
        skew=0.0 if square else rng.uniform(-2, 2),
        principal_point=(rng.uniform(100, 220), rng.uniform(80, 160)),
        mounting_yaw=rng.uniform(-np.pi, np.pi),
    )


def _random_points(rng, n, xi):
    """Points the model can image (z_s + xi > 0 with a margin)."""
    p = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10.0, size=(n, 1))
    zs = p[:, 2] / np.linalg.norm(p, axis=1)
    return p[zs + xi > 0.05]


def test_projection_matches_opencv_omnidir():
    rng = np.random.default_rng(0)
    for _ in range(50):
        cam = _random_camera(rng)
        pts = _random_points(rng, 200, cam.xi)
        ours = project(cam, pts)
        ref, _ = cv2.omnidir.projectPoints(
            pts[None].astype(np.float64), np.zeros(3), np.zeros(3), cam.K, cam.xi, np.zeros((1, 4))
        )
        np.testing.assert_allclose(ours, ref[0], atol=1e-6, rtol=0)


def test_projection_against_opencv_would_catch_a_wrong_xi():
    rng = np.random.default_rng(1)
    cam = _random_camera(rng)
    pts = _random_points(rng, 50, cam.xi)
    ref, _ = cv2.omnidir.projectPoints(
        pts[None], np.zeros(3), np.zeros(3), cam.K, cam.xi + 0.01, np.zeros((1, 4))
    )
    assert np.max(np.abs(project(cam, pts) - ref[0])) > 1e-3


def test_back_projection_round_trips():
    rng = np.random.default_rng(2)
    for _ in range(20):
        cam = _random_camera(rng)
        pts = _random_points(rng, 100, cam.xi)
        rays = back_project(cam, project(cam, pts))
        np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-10)
        uv = rng.uniform(0, 320, size=(100, 2))
        np.testing.assert_allclose(project(cam, back_project(cam, uv)), uv, atol=1e-8)


def test_unimageable_points_are_nan():
    cam = CatadioptricCamera(xi=0.5)
    uv = project(cam, np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))


def test_body_camera_frames_are_inverse_and_right_handed():
    rng = np.random.default_rng(3)
    cam = _random_camera(rng)
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(camera_to_body(cam, body_to_camera(cam, p)), p, atol=1e-12)
    axes = body_to_camera(cam, np.eye(3)) - body_to_camera(cam, np.zeros(3))
    assert np.linalg.det(axes) == pytest.approx(1.0)
    # the floor under the robot lies along +z_c (nadir at the principal point)
    np.testing.assert_allclose(body_to_camera(cam, np.zeros(3)), [0, 0, cam.height], atol=1e-15)


@pytest.mark.parametrize("trial", range(5))
def test_view_angle_needs_only_principal_point_and_yaw(trial):
    """Bearings about the principal point equal the 3-D bearings for any xi and focal length."""
    rng = np.random.default_rng(10 + trial)
    cam = _random_camera(rng, square=True)
    alpha = rng.uniform(-np.pi, np.pi, 500)
    dist = rng.uniform(0.3, 5.0, 500)
    z = rng.uniform(0.0, 0.95 * cam.height, 500)  # below the viewpoint: imageable for any xi
    pts = np.stack([dist * np.cos(alpha), dist * np.sin(alpha), z], axis=-1)
    uv = project(cam, body_to_camera(cam, pts))
    got = view_angle_from_pixels(uv, cam.principal_point, cam.mounting_yaw)
    err = np.angle(np.exp(1j * (got - alpha)))
    assert np.max(np.abs(err)) < 1e-9
    # image azimuth itself is alpha - mounting_yaw: counter-clockwise on screen
    phi = image_azimuth(uv, cam.principal_point)
    assert np.max(np.abs(np.angle(np.exp(1j * (phi - alpha + cam.mounting_yaw))))) < 1e-9


def test_aspect_ratio_bound_of_the_azimuth_error():
    a = 1.05
    cam = CatadioptricCamera(fx=66.0, fy=66.0 * a)
    alpha = np.linspace(-np.pi, np.pi, 3601)
    pts = np.stack([np.cos(alpha), np.sin(alpha), np.full_like(alpha, 0.1)], axis=-1)
    got = view_angle_from_pixels(project(cam, body_to_camera(cam, pts)), cam.principal_point)
    err = np.abs(np.angle(np.exp(1j * (got - alpha))))
    bound = np.arctan(abs(a - 1) / (2 * np.sqrt(a)))
    assert err.max() <= bound + 1e-12
    assert err.max() > 0.99 * bound  # the bound is attained: the formula is the maximum


def test_paper_cameras_fit_the_image():
    for cam in (paper_leader_camera(), paper_follower_camera()):
        r = cam.radius_at_elevation(cam.rim_elevation)
        cu, cv = cam.principal_point
        w, h = cam.image_size
        assert min(cu, cv, w - 1 - cu, h - 1 - cv) > r
        assert cam.radius_at_elevation(cam.blind_spot_elevation) > 10


def test_camera_validates_parameters():
    with pytest.raises(ValueError, match="xi"):
        CatadioptricCamera(xi=1.5)
    with pytest.raises(ValueError, match="focal"):
        CatadioptricCamera(fx=0.0)


# --- renderer ---------------------------------------------------------------------------------


def test_ray_table_is_sorted_and_inside_the_annulus():
    cam = paper_leader_camera()
    t = ray_table(cam)
    assert np.all(np.diff(t.bearing) >= 0)
    np.testing.assert_allclose(np.linalg.norm(t.direction, axis=0), 1.0, atol=1e-12)
    w = cam.image_size[0]
    r = np.hypot(t.pixel % w - cam.principal_point[0], t.pixel // w - cam.principal_point[1])
    assert r.min() >= cam.radius_at_elevation(cam.blind_spot_elevation) - 1e-9
    assert r.max() <= cam.radius_at_elevation(cam.rim_elevation) + 1e-9


def test_background_has_black_blind_spot_and_rim():
    cam = paper_leader_camera()
    img = background_image(cam)
    cu, cv = cam.principal_point
    assert img[int(round(cv)), int(round(cu))].sum() == 0  # centre: blind spot
    assert img[0, 0].sum() == 0 and img[-1, -1].sum() == 0  # outside the mirror's rim
    r_floor = 0.5 * (cam.radius_at_elevation(cam.blind_spot_elevation) + cam.fx / cam.xi)
    assert img[int(round(cv)), int(round(cu + r_floor))].sum() > 100  # the floor is lit


def _hue_pixels(img, bgr, tol=6):
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV_FULL).astype(int)
    h0 = cv2.cvtColor(np.array([[bgr]], np.uint8), cv2.COLOR_BGR2HSV_FULL)[0, 0, 0]
    dh = np.abs((hsv[..., 0] - int(h0) + 128) % 256 - 128)
    return (dh <= tol) & (hsv[..., 1] > 100)


def test_robot_appears_at_its_bearing():
    cam = paper_leader_camera(mounting_yaw=0.4)
    looks = default_looks(1)
    leader = np.array([1.0, -2.0, 0.7])
    for alpha in np.linspace(-3.0, 3.0, 7):
        f = np.array([[leader[0] + 0.8 * np.cos(0.7 + alpha), leader[1] + 0.8 * np.sin(0.7 + alpha), 0.0]])
        img = render_view(cam, leader, scene_objects(leader, f, [0.2], looks), observer_index=0)
        v, u = np.nonzero(_hue_pixels(img, looks[1].body_bgr))
        assert u.size > 50
        got = view_angle_from_pixels(np.stack([u.mean(), v.mean()]), cam.principal_point, cam.mounting_yaw)
        assert abs(np.angle(np.exp(1j * (got - alpha)))) < np.radians(0.5)


def test_observer_is_not_drawn_in_its_own_image():
    cam = paper_leader_camera()
    looks = default_looks(1)
    leader = np.zeros(3)
    f = np.array([[-0.7, 0.0, 0.0]])
    objs = scene_objects(leader, f, [0.2], looks)
    img = render_view(cam, leader, objs, observer_index=0)
    assert not _hue_pixels(img, looks[0].body_bgr).any()
    assert _hue_pixels(img, looks[1].body_bgr).any()


def test_occlusion_nearer_robot_hides_farther_one():
    """Depth order: with a nearer robot on the same line of sight, the farther robot loses
    exactly the pixels the nearer one covers, and the nearer one loses none."""
    cam = paper_leader_camera()
    a = RobotLook(body_bgr=(220, 60, 0))  # blue, near
    b = RobotLook(body_bgr=(40, 200, 0))  # green, far
    leader = np.zeros(3)
    near = (1, "cyl", 0.6, 0.0, 0.0, (a.body_radius,), 0.0, a.body_size[2], a.body_bgr)
    far = (2, "cyl", 1.0, 0.15, 0.0, (b.body_radius,), 0.0, b.body_size[2], b.body_bgr)
    only_near = _hue_pixels(render_view(cam, leader, [near]), a.body_bgr)
    only_far = _hue_pixels(render_view(cam, leader, [far]), b.body_bgr)
    for objs in ([near, far], [far, near]):  # independent of drawing order
        img = render_view(cam, leader, objs)
        both_near = _hue_pixels(img, a.body_bgr)
        both_far = _hue_pixels(img, b.body_bgr)
        np.testing.assert_array_equal(both_near, only_near)
        np.testing.assert_array_equal(both_far, only_far & ~only_near)
        assert 0 < both_far.sum() < only_far.sum()


def test_box_bodies_render_with_scarab_size():
    cam = paper_leader_camera()
    box = RobotLook(body_bgr=(220, 60, 0), body_shape="box")
    cyl = RobotLook(body_bgr=(220, 60, 0), body_shape="cylinder")
    leader = np.zeros(3)
    # seen side-on at 0.6 m, the box's 20 cm length spans 2 atan(0.1 / 0.6) of bearing
    f = np.array([[0.0, 0.6 + 0.135 / 2, 0.0]])
    img = render_view(cam, leader, scene_objects(leader, f, [0.2], (cyl, box)), observer_index=0)
    v, u = np.nonzero(_hue_pixels(img, box.body_bgr))
    ang = view_angle_from_pixels(np.stack([u, v], -1), cam.principal_point)
    span = ang.max() - ang.min()
    assert span == pytest.approx(2 * np.arctan(0.1 / 0.6), abs=np.radians(2.5))


def test_noise_needs_a_generator_and_is_reproducible():
    cam = paper_leader_camera()
    looks = default_looks(1)
    objs = scene_objects(np.zeros(3), np.array([[0.7, 0.3, 0.0]]), [0.2], looks)
    opt = RenderOptions(noise_sigma=5.0, brightness_jitter=0.1, gradient=0.2, blur_sigma=0.8)
    with pytest.raises(ValueError, match="Generator"):
        render_view(cam, np.zeros(3), objs, opt)
    a = render_view(cam, np.zeros(3), objs, opt, np.random.default_rng(7))
    b = render_view(cam, np.zeros(3), objs, opt, np.random.default_rng(7))
    c = render_view(cam, np.zeros(3), objs, opt, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


@pytest.mark.parametrize("generator", ["opencv", "numpy"])
def test_pixel_noise_has_the_requested_standard_deviation(generator):
    cam = paper_leader_camera()
    clean = render_view(cam, np.zeros(3), [])
    opt = RenderOptions(noise_sigma=6.0, noise_generator=generator)
    noisy = render_view(cam, np.zeros(3), [], opt, np.random.default_rng(3))
    # inside the lit annulus no value is clipped (grey levels 60-210, 6 sigma = 36)
    lit = clean.sum(-1) > 150
    lit &= (clean > 40).all(-1) & (clean < 215).all(-1)
    diff = noisy.astype(float)[lit] - clean.astype(float)[lit]
    n = diff.size
    # rounding to integers adds variance 1/12; the sample std has relative sd 1/sqrt(2n)
    expected = np.sqrt(36.0 + 1.0 / 12.0)
    assert abs(diff.std() - expected) < 5 * expected / np.sqrt(2 * n)
    assert abs(diff.mean()) < 5 * expected / np.sqrt(n) + 0.5  # truncation towards zero: < 0.5


def test_brightness_scales_the_image():
    cam = paper_leader_camera()
    clean = render_view(cam, np.zeros(3), [])
    dark = render_view(cam, np.zeros(3), [], RenderOptions(brightness=0.5))
    np.testing.assert_allclose(dark.astype(float), np.floor(clean * 0.5), atol=1.0)


def test_render_scene_and_save_png(tmp_path):
    looks = default_looks(2)
    cams = [paper_leader_camera(), paper_follower_camera(), paper_follower_camera()]
    leader = np.array([0.0, 0.0, 0.2])
    followers = np.array([[-0.6, -0.4, 0.2], [-0.6, 0.5, 0.1]])
    imgs = render_scene(leader, followers, [0.2, 0.2], looks, cams)
    assert len(imgs) == 3 and all(im.shape == (240, 320, 3) and im.dtype == np.uint8 for im in imgs)
    path = save_frame(tmp_path / "frames" / "leader.png", imgs[0])
    np.testing.assert_array_equal(cv2.imread(str(path)), imgs[0])
    with pytest.raises(ValueError, match="looks"):
        render_scene(leader, followers, [0.2, 0.2], looks[:2], cams)
