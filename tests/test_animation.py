"""Animation: frame selection, the uncertainty ellipses' geometry, and the files written."""

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.geometry import (ellipse_axes, follower_poses_from_polar, marker_in_leader_frame, marker_in_world,
                               marker_position, yaw_quaternion)
from omniform.plots.animation import frame_indices, mp4_available

runner = CliRunner()


def test_frame_indices_decimate_to_fps_and_speed():
    t = np.arange(4001) * 0.01
    idx = frame_indices(t, fps=15, speed=2)
    assert idx[0] == 0 and idx[-1] == 4000
    np.testing.assert_allclose(np.diff(t[idx[:-1]]), 2 / 15, atol=0.011)
    assert idx.size == 301
    with pytest.raises(ValueError):
        frame_indices(t, fps=0, speed=1)


def test_marker_covariance_is_the_linearised_polar_map(rng):
    leader = np.array([0.7, -0.4, 0.9])
    s = np.array([[0.5, 2.3, 0.4]])
    A = rng.standard_normal((3, 3)) * 0.05
    P = (A @ A.T)[None]
    p, cov = marker_in_world(leader, s, P)
    # the mean is the marker of the follower pose with this polar state
    d = 0.1
    pose = follower_poses_from_polar(leader, s, d)
    np.testing.assert_allclose(p, marker_position(pose, d), atol=1e-12)
    # the covariance is J P J^T: finite-difference Jacobian of s -> world marker position
    eps = 1e-7
    J = np.empty((2, 3))
    for j in range(3):
        ds = np.zeros(3)
        ds[j] = eps
        J[:, j] = (marker_in_world(leader, s + ds, P)[0][0] - marker_in_world(leader, s - ds, P)[0][0]) / (2 * eps)
    np.testing.assert_allclose(cov[0], J @ P[0] @ J.T, atol=1e-9)
    # and matches the sample covariance of small perturbations
    small = P * 1e-4
    draws = rng.multivariate_normal(s[0], small[0], size=200_000)
    pts = marker_in_world(leader, draws[:, None, :], np.broadcast_to(small, (200_000, 1, 3, 3)))[0][:, 0]
    np.testing.assert_allclose(np.cov(pts.T), marker_in_world(leader, s, small)[1][0], rtol=0.02, atol=1e-12)


def test_ellipse_axes_and_quaternions():
    th = 0.3
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    cov = R @ np.diag([4.0, 1.0]) @ R.T
    major, minor, ang = ellipse_axes(cov, 2.0)
    assert major == pytest.approx(4.0) and minor == pytest.approx(2.0)
    assert np.tan(ang) == pytest.approx(np.tan(th))
    q = yaw_quaternion(np.pi / 2)
    np.testing.assert_allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    p, c = marker_in_leader_frame(np.array([2.0, np.pi / 2, 0.0]), np.diag([0.01, 0.0004, 1.0]))
    np.testing.assert_allclose(p, [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(c, np.diag([0.0016, 0.01]), atol=1e-12)  # rho^2 var(psi) across, var(rho) along


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("anim") / "run"
    r = runner.invoke(app, ["simulate", "-n", "1", "-o", str(out), "--set", "duration=2", "-q", "--no-figures", "--no-log"])
    assert r.exit_code == 0, r.output
    return out


def test_animate_gif_and_still(run):
    r = runner.invoke(app, ["animate", str(run), "--format", "gif", "--fps", "5", "--speed", "1", "-q"])
    assert r.exit_code == 0, r.output
    gif = Image.open(run / "animation.gif")
    assert gif.n_frames == 11 and gif.size == (640, 280)
    r = runner.invoke(app, ["animate", str(run), "--still", "1.0", "--out", str(run / "f.png"), "-q"])
    assert r.exit_code == 0, r.output
    img = np.asarray(Image.open(run / "f.png").convert("RGB"))
    assert img.shape == (560, 1280, 3)
    # the leader (tab:red) is drawn in the zoom panel
    red = (np.abs(img.astype(int) - [214, 39, 40]).sum(-1) < 30)
    assert red[:, 700:].sum() > 100


def test_animate_mp4(run):
    assert mp4_available()
    r = runner.invoke(app, ["animate", str(run), "--fps", "10", "--speed", "2", "--json"])
    assert r.exit_code == 0, r.output
    path = run / "animation.mp4"
    assert path.stat().st_size > 10_000 and path.read_bytes()[4:8] == b"ftyp"


def test_animate_refuses_bad_input(run, tmp_path):
    assert runner.invoke(app, ["animate", str(tmp_path)]).exit_code == EXIT_BAD_INPUT
    assert runner.invoke(app, ["animate", str(run), "--format", "avi"]).exit_code == EXIT_BAD_INPUT
    assert runner.invoke(app, ["animate", str(run), "--trial", "3"]).exit_code == EXIT_BAD_INPUT
