"""Bearing excitation: formation control that keeps the range observable.

On a straight leader tract a follower holding its formation sees a constant view angle, so
``det J_bar = (psi' + omega_L)/rho`` (eq. 13) is zero and the range is unobservable. Both
controllers here add a moving offset to the desired bearing, ``psi_des = psi_des^0 + a sin phi``,
feed its derivative forward into eq. (20) and let eqs. (19)-(21) track it, so that ``psi'`` and
with it ``det J_bar`` are kept away from zero:

* :class:`SinusoidController` (``controller.kind: sinusoid``), the naive baseline: a fixed
  amplitude and frequency, switched on while the leader drives straight;
* :class:`ActiveController` (``controller.kind: active``), observability-aware: the amplitude is
  the smallest that gives the follower a prescribed RMS observability index, given what the
  leader's own turning already provides, scaled down while the filter's range uncertainty is
  small and smoothed by a first-order filter; see ``docs/control.md`` for the argument.

Controller state per follower: ``(phi, a)``, the phase (rad) and the present amplitude (rad).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .base import Capabilities, Controller, register_controller
from .feedback_linearization import formation_control

__all__ = [
    "SinusoidOptions",
    "SinusoidController",
    "ActiveOptions",
    "ActiveController",
    "excited_reference",
    "active_amplitude",
]


def excited_reference(s_r_des, phi, a, a_dot, omega):
    """Desired ``(rho, psi)`` and its rate with the bearing offset ``a sin phi``.

    Parameters
    ----------
    s_r_des : ndarray, shape (q, 2)
        Nominal desired ``(rho, psi)``.
    phi, a, a_dot : ndarray, shape (..., q)
        Phase (rad), amplitude (rad) and amplitude rate (rad/s).
    omega : float
        Phase rate ``phi'``, rad/s.

    Returns
    -------
    s_ref, s_ref_dot : ndarray, shape (..., q, 2)
    """
    phi, a, a_dot = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (phi, a, a_dot)))
    s_r_des = np.asarray(s_r_des, dtype=float)
    sin_p, cos_p = np.sin(phi), np.cos(phi)
    s_ref = np.broadcast_to(s_r_des, phi.shape + (2,)).copy()
    s_ref[..., 1] += a * sin_p
    s_ref_dot = np.zeros_like(s_ref)
    s_ref_dot[..., 1] = a_dot * sin_p + a * omega * cos_p
    return s_ref, s_ref_dot


def _wrap_phase(phi):
    return np.mod(phi, 2.0 * np.pi)


class SinusoidOptions(NamedTuple):
    """Parameters of the fixed sinusoidal excitation (``controller.sinusoid``).

    Attributes
    ----------
    amplitude : float
        ``a``, rad.
    frequency : float
        ``phi' = Omega``, rad/s.
    turn_rate_threshold : float
        The excitation is on while ``|omega_L| <= turn_rate_threshold`` (rad/s): on straight
        tracts. Its phase restarts at zero each time it switches on.
    """

    amplitude: float = 0.2
    frequency: float = 2.0
    turn_rate_threshold: float = 1e-6


@register_controller
class SinusoidController(Controller):
    """Eqs. (19)-(20) tracking ``psi_des^0 + a sin(Omega t')`` on straight tracts (``t'``: time
    since the tract began), with the rate ``a Omega cos(Omega t')`` fed forward."""

    kind = "sinusoid"
    capabilities = Capabilities(marker_offset="positive", compiled=True, uses_time=True)
    state_dim = 2
    Options = SinusoidOptions

    def control(self, state, s_hat, P, u_l, dt):
        o = self.options
        u_l = np.asarray(u_l, dtype=float)
        on = np.broadcast_to(np.abs(u_l[..., None, 1]) <= o.turn_rate_threshold, state.shape[:-1])
        phi = np.where(on, state[..., 0], 0.0)
        a = np.where(on, o.amplitude, 0.0)
        s_ref, s_ref_dot = excited_reference(self.base.s_r_des, phi, a, 0.0, o.frequency)
        u_f = formation_control(s_hat, s_ref, u_l, self.base, s_ref_dot)
        dt = np.asarray(dt, dtype=float)[..., None]
        nxt = np.stack([np.where(on, _wrap_phase(phi + o.frequency * dt), 0.0), a], axis=-1)
        return u_f, nxt


class ActiveOptions(NamedTuple):
    """Parameters of the observability-aware excitation (``controller.active``).

    Attributes
    ----------
    frequency : float
        ``Omega``, rad/s. The range information a period brings grows as ``(a Omega)^2`` while
        the bearing deviation grows as ``a``: the higher ``Omega``, the cheaper the information
        in bearing deviation, up to what the loop (``k2``) and the actuators follow.
    det_j_target : float
        RMS ``|det J_bar|`` the excitation gives the follower together with the leader's turn,
        1/(m s).
    amplitude_max : float
        Largest ``a``, rad: a bound on the bearing deviation.
    sigma_rho_target : float
        Range standard deviation ``sqrt(P_rho_rho)`` (m) at and above which the full amplitude is
        used; below it the amplitude scales with ``(sigma / sigma_target)^2``.
    time_constant : float
        Of the first-order filter the amplitude follows, s; keeps ``psi_des`` continuous.
    """

    frequency: float = 6.0
    det_j_target: float = 1.2
    amplitude_max: float = 0.12
    sigma_rho_target: float = 0.02
    time_constant: float = 0.5


def active_amplitude(rho_hat, sigma_rho, omega_l, options: ActiveOptions):
    """Target amplitude of :class:`ActiveController`, rad.

    A sinusoid ``a sin(Omega t)`` on the bearing adds ``a Omega cos(Omega t)`` to ``psi'``; with
    the leader turning at ``omega_L`` the RMS of ``det J_bar = (psi' + omega_L)/rho`` over a
    period is ``sqrt(omega_L^2 + (a Omega)^2/2)/rho``. The amplitude that brings it to
    ``J*`` (``det_j_target``) is ``a = rho sqrt(2 max(0, J*^2 - (omega_L/rho)^2))/Omega``,
    scaled by ``min(1, (sigma_rho/sigma*)^2)`` and capped at ``amplitude_max``.
    """
    o = options
    rho = np.maximum(np.asarray(rho_hat, dtype=float), 1e-3)
    deficit = np.maximum(0.0, o.det_j_target**2 - (np.asarray(omega_l, dtype=float) / rho) ** 2)
    a = rho * np.sqrt(2.0 * deficit) / o.frequency
    scale = np.minimum(1.0, (np.asarray(sigma_rho, dtype=float) / o.sigma_rho_target) ** 2)
    return np.minimum(o.amplitude_max, a * scale)


@register_controller
class ActiveController(Controller):
    """Eqs. (19)-(20) tracking a bearing excitation sized by the observability it lacks.

    The amplitude ``a`` follows :func:`active_amplitude` through ``a' = (a* - a)/tau``; the
    reference rate ``a' sin phi + a Omega cos phi`` is fed forward.
    """

    kind = "active"
    capabilities = Capabilities(marker_offset="positive", compiled=True, uses_covariance=True,
                                uses_time=True)
    state_dim = 2
    Options = ActiveOptions

    def control(self, state, s_hat, P, u_l, dt):
        o = self.options
        s_hat = np.asarray(s_hat, dtype=float)
        u_l = np.asarray(u_l, dtype=float)
        sigma = np.sqrt(np.maximum(np.asarray(P, dtype=float)[..., 0, 0], 0.0))
        target = active_amplitude(s_hat[..., 0], sigma, u_l[..., None, 1], o)
        phi, a = state[..., 0], state[..., 1]
        a_dot = (target - a) / o.time_constant
        s_ref, s_ref_dot = excited_reference(self.base.s_r_des, phi, a, a_dot, o.frequency)
        u_f = formation_control(s_hat, s_ref, u_l, self.base, s_ref_dot)
        dt = np.asarray(dt, dtype=float)[..., None]
        a_next = target + (a - target) * np.exp(-dt / o.time_constant)
        nxt = np.stack([_wrap_phase(phi + o.frequency * dt), a_next], axis=-1)
        return u_f, nxt
