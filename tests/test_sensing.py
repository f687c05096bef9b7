import numpy as np
from scipy import stats

from omniform.geometry import polar_from_poses, wrap_angle
from omniform.sensing import AngleSensor, beta_from_view_angles, true_view_angles


def _random_world(rng, N=200, q=3):
    leader = np.column_stack([rng.uniform(-2, 2, N), rng.uniform(-2, 2, N), rng.uniform(-np.pi, np.pi, N)])
    followers = np.stack(
        [rng.uniform(-2, 2, (N, q)), rng.uniform(-2, 2, (N, q)), rng.uniform(-np.pi, np.pi, (N, q))], -1
    )
    return leader, followers


def test_beta_from_view_angles_is_exact(rng):
    leader, followers = _random_world(rng)
    d = np.array([0.1, 0.2, 0.05])
    ang = true_view_angles(leader, followers, d)
    s = polar_from_poses(leader, followers, d)
    np.testing.assert_allclose(wrap_angle(beta_from_view_angles(ang[..., 0], ang[..., 2]) - s[..., 2]), 0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(ang[..., 1] - s[..., 1]), 0, atol=1e-12)


def test_view_angles_known_case():
    leader = np.array([[0.0, 0.0, 0.0]])
    followers = np.array([[[0.0, 1.0, -np.pi / 2]]])  # to the left of the leader, facing it... away
    ang = true_view_angles(leader, followers, 0.1)[0, 0]
    assert abs(ang[0] - np.pi / 2) < 1e-12  # xi: follower centre to the left
    # follower faces -y, the leader is straight ahead of it
    assert abs(ang[2]) < 1e-12
    # marker P = (0, 0.9): still to the left
    assert abs(ang[1] - np.pi / 2) < 1e-12


def test_noise_statistics(rng):
    """Noise on y matches (sigma_psi^2, sigma_xi^2 + sigma_eta^2); chi-square bounds at 99.9 %."""
    leader, followers = _random_world(rng, N=4000, q=2)
    d = np.array([0.1, 0.1])
    sigma = (0.01, 0.02, 0.015)
    sensor = AngleSensor(d=d, sigma=sigma)
    meas = sensor.measure(leader, followers, rng.standard_normal((4000, 2, 3)))
    s = polar_from_poses(leader, followers, d)
    err = wrap_angle(meas.y - s[..., 1:])
    n = err[..., 0].size
    for col, var in ((0, sigma[1] ** 2), (1, sigma[0] ** 2 + sigma[2] ** 2)):
        stat = np.sum(err[..., col] ** 2) / var  # ~ chi2(n) (zero-mean noise)
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], n)
        assert lo < stat < hi
    # psi and beta noises are independent (different cameras/angles)
    r = np.corrcoef(err[..., 0].ravel(), err[..., 1].ravel())[0, 1]
    assert abs(r) < 4 / np.sqrt(n)


def test_zero_noise_sensor_is_exact(rng):
    leader, followers = _random_world(rng, N=10, q=2)
    d = np.array([0.1, 0.3])
    meas = AngleSensor(d=d, sigma=(0.0, 0.0, 0.0)).measure(leader, followers, rng.standard_normal((10, 2, 3)))
    s = polar_from_poses(leader, followers, d)
    np.testing.assert_allclose(wrap_angle(meas.y - s[..., 1:]), 0, atol=1e-12)
