"""Dynamic extension for d = 0: with the exact state each output error obeys
e'' + 2k e' + k^2 e = 0; the v_F -> 0 singularity is handled; what it cannot do it refuses."""

import numpy as np
import pytest

from omniform.control import ControllerError, FormationParams, make_controller
from omniform.control.dynamic_extension import extension_control
from omniform.geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from omniform.models import polar_rates, unicycle_step


def base(k=(2.0, 3.0)):
    return FormationParams(k=np.array([k]), d=np.array([0.0]), s_r_des=np.array([[0.5, 3 * np.pi / 4]]))


def test_second_derivatives_are_assigned(rng):
    """(rho'', psi'') from finite differences of the model equal -2k e' - k^2 e."""
    k = np.array([2.0, 3.0])
    s_des = np.array([[0.5, 3 * np.pi / 4]])
    for _ in range(5):
        s = np.array([[rng.uniform(0.3, 0.8), rng.uniform(-3, 3), rng.uniform(-1, 1)]])
        v = rng.uniform(0.1, 0.5)
        u_l = np.array([0.3, rng.uniform(-0.4, 0.4)])
        a, w = extension_control(s, np.array([v]), s_des, u_l, k[None], 1e-3, 0.05)
        u = np.array([[v, w[0]]])
        h = 1e-6
        r0 = polar_rates(s, u, u_l, 0.0)
        r_plus = polar_rates(s + h * r0, np.array([[v + h * a[0], w[0]]]), u_l, 0.0)
        r_minus = polar_rates(s - h * r0, np.array([[v - h * a[0], w[0]]]), u_l, 0.0)
        acc = (r_plus - r_minus)[0, :2] / (2 * h)
        e = np.array([s[0, 0] - s_des[0, 0], wrap_angle(s[0, 1] - s_des[0, 1])])
        np.testing.assert_allclose(acc, -2 * k * r0[0, :2] - k**2 * e, rtol=1e-7, atol=1e-7)


def run(ctl, s0, T=3.0, dt=1e-3, omega_l=lambda t: 0.0):
    d = np.array([0.0])
    leader = np.zeros(3)
    followers = follower_poses_from_polar(leader, s0, d)
    state = None
    errs, speeds, turns = [], [], []
    for n in range(int(T / dt)):
        u_l = np.array([0.3, omega_l(n * dt)])
        s = polar_from_poses(leader, followers, d)
        state = ctl.initial_state(s, u_l) if state is None else state
        u, state = ctl.control(state, s, None, u_l, dt)
        errs.append([s[0, 0] - ctl.base.s_r_des[0, 0], wrap_angle(s[0, 1] - ctl.base.s_r_des[0, 1])])
        speeds.append(u[0, 0])
        turns.append(u[0, 1])
        leader = unicycle_step(leader, u_l[0], u_l[1], dt)
        followers = unicycle_step(followers, u[:, 0], u[:, 1], dt)
    return np.array(errs), np.array(speeds), np.array(turns)


def test_errors_converge_as_designed():
    """From a state where the speed matches the formation, e(t) = (e0 + (e0' + k e0) t) e^{-kt}."""
    ctl = make_controller("dynamic-extension", base())
    k = np.array([2.0, 3.0])
    s0 = np.array([[0.6, 3 * np.pi / 4 + 0.2, 0.0]])
    dt = 1e-3
    # the leader's input is held (a step in omega_L is a step in psi', outside the design)
    errs, speeds, _ = run(ctl, s0, dt=dt, omega_l=lambda t: np.pi / 8)
    # initial error rates from the model with the initial speed v_L (omega_F does not enter)
    r0 = polar_rates(s0, np.array([[0.3, 0.0]]), np.array([0.3, np.pi / 8]), 0.0)[0, :2]
    e0 = errs[0]
    t = np.arange(len(errs)) * dt
    expected = (e0 + (r0 + k * e0) * t[:, None]) * np.exp(-k * t[:, None])
    assert np.abs(errs - expected).max() < 2e-3  # zero-order hold over dt
    assert np.abs(errs[-1]).max() < 0.02


def test_standing_start_leaves_the_singularity():
    """v_F(0) = 0: the turn rate stays bounded and the speed leaves the v_min band."""
    ctl = make_controller("dynamic-extension", base(), {"v_min": 0.05, "initial_speed": 0.0})
    errs, speeds, turns = run(ctl, np.array([[0.5, 3 * np.pi / 4, 0.0]]), T=4.0)
    assert speeds[0] == 0.0
    assert np.all(np.isfinite(turns)) and np.abs(turns).max() < 50.0
    assert np.abs(speeds[-500:]).min() > 0.05
    assert np.abs(errs[-1]).max() < 0.02


def test_refuses_a_marker_off_the_axle():
    b = base()._replace(d=np.array([0.1]))
    with pytest.raises(ControllerError, match="axle"):
        make_controller("dynamic-extension", b)
