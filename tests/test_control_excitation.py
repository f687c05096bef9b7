"""Bearing excitation: the reference and its fed-forward rate, exact tracking on the true state,
and the active controller's amplitude rule (it gives the follower the RMS det J_bar it is asked
for, and nothing where the leader's turn already gives it)."""

import numpy as np
import pytest

from omniform.control import ActiveOptions, FormationParams, SinusoidOptions, make_controller
from omniform.control.excitation import active_amplitude, excited_reference
from omniform.geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from omniform.models import det_jbar, polar_rates, unicycle_step


def test_reference_rate_is_the_derivative(rng):
    s_des = np.array([[0.3, 2.3], [0.4, -2.3]])
    omega, t, h = 5.0, rng.uniform(0, 3, 10), 1e-6
    a = lambda t: 0.1 + 0.02 * np.sin(t)  # noqa: E731
    da = lambda t: 0.02 * np.cos(t)  # noqa: E731
    off = np.array([0.0, 1.0])  # a phase offset per follower
    ref = lambda t: excited_reference(  # noqa: E731
        s_des, omega * t[:, None] + off, a(t)[:, None] + 0 * off, da(t)[:, None] + 0 * off, omega)
    r_plus, _ = ref(t + h)
    r_minus, _ = ref(t - h)
    _, rate = ref(t)
    np.testing.assert_allclose(rate, (r_plus - r_minus) / (2 * h), atol=1e-8)


def test_sinusoid_tracks_its_reference_exactly():
    """With the exact state the bearing obeys e' = -k e around the moving reference (eq. 21)."""
    base = FormationParams(k=np.array([[6.0, 6.0]]), d=np.array([0.1]), s_r_des=np.array([[0.3, 2.4]]))
    ctl = make_controller("sinusoid", base, {"amplitude": 0.2, "frequency": 2.0})
    s = np.array([[0.32, 2.5, 0.1]])
    u_l = np.array([0.3, 0.0])
    state = np.array([[0.7, 0.0]])
    u, _ = ctl.control(state, s, None, u_l, 0.01)
    rates = polar_rates(s, u, u_l, 0.1)
    psi_ref = 2.4 + 0.2 * np.sin(0.7)
    expected = -6.0 * wrap_angle(2.5 - psi_ref) + 0.2 * 2.0 * np.cos(0.7)
    assert rates[0, 1] == pytest.approx(expected, abs=1e-12)
    assert rates[0, 0] == pytest.approx(-6.0 * (0.32 - 0.3), abs=1e-12)


def test_sinusoid_is_off_on_arcs_and_restarts_its_phase():
    base = FormationParams(k=np.array([[6.0, 6.0]]), d=np.array([0.1]), s_r_des=np.array([[0.3, 2.4]]))
    ctl = make_controller("sinusoid", base, {"amplitude": 0.2, "frequency": 2.0})
    s = np.array([[0.3, 2.4, 0.0]])
    _, nxt = ctl.control(np.array([[1.0, 0.2]]), s, None, np.array([0.3, 0.4]), 0.01)
    np.testing.assert_array_equal(nxt, [[0.0, 0.0]])
    _, nxt = ctl.control(nxt, s, None, np.array([0.3, 0.0]), 0.01)
    np.testing.assert_allclose(nxt, [[0.02, 0.2]])


def run_exact(kind, options, omega_l, T=4.0, dt=2e-3, P_rho=1e-2):
    """Closed loop on the exact state with a fixed covariance; det J_bar along the run."""
    d = np.array([0.1])
    base = FormationParams(k=np.array([[6.0, 6.0]]), d=d, s_r_des=np.array([[0.3, 3 * np.pi / 4]]))
    ctl = make_controller(kind, base, options)
    leader = np.zeros(3)
    followers = follower_poses_from_polar(leader, np.array([[0.3, 3 * np.pi / 4, 0.0]]), d)
    P = np.diag([P_rho, 1e-4, 1e-4])[None]
    u_l = np.array([0.3, omega_l])
    state = None
    out = []
    for _ in range(int(T / dt)):
        s = polar_from_poses(leader, followers, d)
        state = ctl.initial_state(s, u_l) if state is None else state
        u, state = ctl.control(state, s, P, u_l, dt)
        out.append((det_jbar(s, u, u_l, d)[0], s[0, 1], state[0, 1]))
        leader = unicycle_step(leader, u_l[0], u_l[1], dt)
        followers = unicycle_step(followers, u[:, 0], u[:, 1], dt)
    return np.array(out)


def test_active_gives_the_target_observability_on_straight_motion():
    o = ActiveOptions(frequency=6.0, det_j_target=1.0, amplitude_max=0.5, sigma_rho_target=0.02)
    run = run_exact("active", o._asdict(), 0.0)
    late = run[-int(2 * np.pi / o.frequency / 2e-3) * 3:]  # three periods, settled
    rms = np.sqrt(np.mean(late[:, 0] ** 2))
    assert rms == pytest.approx(o.det_j_target, rel=0.03)
    assert late[-1, 2] == pytest.approx(0.3 * np.sqrt(2) * 1.0 / 6.0, rel=1e-3)


def test_active_stays_still_where_the_turn_is_enough():
    o = ActiveOptions(det_j_target=1.0)
    run = run_exact("active", o._asdict(), np.pi / 8 * 4)  # |omega_L| / rho > 1
    assert np.abs(run[:, 2]).max() == 0.0
    np.testing.assert_allclose(run[-1, 1], 3 * np.pi / 4, atol=1e-9)


def test_active_amplitude_rule():
    o = ActiveOptions(frequency=4.0, det_j_target=1.2, amplitude_max=0.12, sigma_rho_target=0.02)
    rho = 0.3
    full = rho * np.sqrt(2) * 1.2 / 4.0
    assert active_amplitude(rho, 0.05, 0.0, o) == pytest.approx(min(full, 0.12))
    assert active_amplitude(rho, 0.01, 0.0, o) == pytest.approx(min(0.12, full * 0.25))  # cap last
    # the leader's turn supplies part of the index: omega_L / rho = 0.6 leaves sqrt(1.44 - 0.36)
    o2 = o._replace(amplitude_max=1.0)
    assert active_amplitude(rho, 0.05, 0.18, o2) == pytest.approx(rho * np.sqrt(2 * 1.08) / 4.0)
    assert active_amplitude(rho, 0.05, 0.5, o2) == 0.0


def test_sinusoid_options_defaults_are_the_baseline():
    assert SinusoidOptions() == SinusoidOptions(amplitude=0.2, frequency=2.0, turn_rate_threshold=1e-6)
