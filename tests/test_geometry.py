import numpy as np
from hypothesis import given, settings, strategies as st

from omniform.geometry import follower_poses_from_polar, marker_position, polar_from_poses, wrap_angle

angles = st.floats(-1e3, 1e3, allow_nan=False)


@given(angles)
def test_wrap_angle_range_and_equivalence(a):
    w = float(wrap_angle(a))
    assert -np.pi < w <= np.pi
    # same direction on the circle
    assert abs(np.sin(w) - np.sin(a)) < 1e-9 and abs(np.cos(w) - np.cos(a)) < 1e-9


def test_wrap_angle_boundaries():
    assert wrap_angle(np.pi) == np.pi
    assert wrap_angle(-np.pi) == np.pi
    assert wrap_angle(3 * np.pi) == np.pi
    np.testing.assert_allclose(wrap_angle([0.0, 2 * np.pi, -0.5]), [0.0, 0.0, -0.5], atol=1e-15)


coord = st.floats(-5, 5, allow_nan=False)
heading = st.floats(-np.pi, np.pi, allow_nan=False)


@settings(max_examples=200)
@given(coord, coord, heading, st.floats(0.05, 5), heading, heading, st.floats(0.0, 0.4))
def test_polar_round_trip(xl, yl, thl, rho, psi, beta, d):
    leader = np.array([xl, yl, thl])
    s = np.array([[rho, psi, beta]])
    f = follower_poses_from_polar(leader, s, d)
    s2 = polar_from_poses(leader, f, d)
    assert abs(s2[0, 0] - rho) < 1e-9
    assert abs(wrap_angle(s2[0, 1] - psi)) < 1e-9
    assert abs(wrap_angle(s2[0, 2] - beta)) < 1e-9


def test_polar_known_configuration():
    # Leader at origin facing +y; follower straight behind it, facing +y, marker 0.1 ahead.
    leader = np.array([0.0, 0.0, np.pi / 2])
    follower = np.array([[0.0, -1.1, np.pi / 2]])
    s = polar_from_poses(leader, follower, 0.1)[0]
    assert abs(s[0] - 1.0) < 1e-12 and abs(abs(s[1]) - np.pi) < 1e-12 and abs(s[2]) < 1e-12
    np.testing.assert_allclose(marker_position(follower, 0.1), [[0.0, -1.0]], atol=1e-12)


def test_batched_shapes():
    rng = np.random.default_rng(1)
    leader = rng.normal(size=(7, 3))
    s = np.abs(rng.normal(size=(7, 4, 3))) + 0.1
    f = follower_poses_from_polar(leader, s, np.array([0.1, 0.2, 0.1, 0.3]))
    assert f.shape == (7, 4, 3)
    assert polar_from_poses(leader, f, np.array([0.1, 0.2, 0.1, 0.3])).shape == (7, 4, 3)
