"""Input-state feedback-linearizing formation controller (eqs. 17-21).

With the reduced state ``s_r = (rho, psi)``, eq. (17) reads ``s_r' = F(s) u_L + H(s) u_F`` with::

    H(s) = [[ cos g,       d sin g     ],      F(s) = [[ -cos psi,     0 ],
            [ -sin g/rho,  d cos g/rho ]]              [  sin psi/rho, -1 ]]

``det H = d / rho``. The control (19)-(20) is ``u_F = H^-1 (p - F u_L)`` with
``p = s_r_des' - K (s_r - s_r_des)``, which makes the tracking error obey
``e' = -K e`` (eq. 21). The controller runs on the estimate ``s_hat``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import wrap_angle
from .base import Capabilities, Controller, register_controller

__all__ = ["ControlGains", "H_matrix", "F_matrix", "formation_control", "saturate", "PaperController"]


@dataclass(frozen=True)
class ControlGains:
    """Gains and limits of the formation controller.

    Attributes
    ----------
    k : ndarray, shape (q, 2)
        ``(k1, k2)`` per follower, in 1/s; must be positive.
    d : ndarray, shape (q,)
        Marker offset per follower in metres; must be positive (``H`` is singular at ``d = 0``).
    v_max, omega_max : float or None
        Optional saturation of ``|v_F|`` (m/s) and ``|omega_F|`` (rad/s); ``None`` disables it.
    rho_min : float
        Floor on ``rho_hat`` in metres where the control divides by it.
    """

    k: np.ndarray
    d: np.ndarray
    v_max: float | None = None
    omega_max: float | None = None
    rho_min: float = 1e-3

    def __post_init__(self):
        d = np.asarray(self.d, dtype=float)
        k = np.asarray(self.k, dtype=float)
        if np.any(~np.isfinite(d)) or np.any(d <= 0):
            raise ValueError(
                "the feedback-linearizing controller needs a marker offset d > 0 for every "
                f"follower (det H = d/rho is zero at d = 0); got d = {d.tolist()}"
            )
        if np.any(~np.isfinite(k)) or np.any(k <= 0):
            raise ValueError(f"controller gains k1, k2 must be positive, got {k.tolist()}")
        for name in ("v_max", "omega_max"):
            val = getattr(self, name)
            if val is not None and not val > 0:
                raise ValueError(f"{name} must be positive or None, got {val}")


def H_matrix(s, d):
    """``H(s)``, the follower columns of the first two rows of ``G`` (eq. 17), shape (..., 2, 2)."""
    s = np.asarray(s, dtype=float)
    rho, g = s[..., 0], s[..., 1] + s[..., 2]
    d = np.broadcast_to(np.asarray(d, dtype=float), rho.shape)
    cg, sg = np.cos(g), np.sin(g)
    return np.stack([np.stack([cg, d * sg], -1), np.stack([-sg / rho, d * cg / rho], -1)], -2)


def F_matrix(s):
    """``F(s)``, the leader columns of the first two rows of ``G`` (eq. 17), shape (..., 2, 2)."""
    s = np.asarray(s, dtype=float)
    rho, psi = s[..., 0], s[..., 1]
    zero = np.zeros_like(rho)
    return np.stack(
        [np.stack([-np.cos(psi), zero], -1), np.stack([np.sin(psi) / rho, zero - 1.0], -1)], -2
    )


def saturate(u_f, v_max=None, omega_max=None):
    """Clip ``(v_F, omega_F)`` to ``|v_F| <= v_max`` and ``|omega_F| <= omega_max``."""
    u = np.array(u_f, dtype=float, copy=True)
    if v_max is not None:
        u[..., 0] = np.clip(u[..., 0], -v_max, v_max)
    if omega_max is not None:
        u[..., 1] = np.clip(u[..., 1], -omega_max, omega_max)
    return u


def formation_control(s_hat, s_r_des, u_l, gains: ControlGains, s_r_des_dot=None):
    """Follower velocities of eqs. (19)-(20) on the estimate.

    Parameters
    ----------
    s_hat : ndarray, shape (..., q, 3)
        Estimated ``(rho, psi, beta)`` per follower.
    s_r_des : ndarray, shape (..., q, 2)
        Desired ``(rho, psi)`` per follower.
    u_l : ndarray, shape (..., 2)
        Leader input ``(v_L, omega_L)``.
    gains : ControlGains or FormationParams
        Gains, marker offsets and saturation (any object with ``k, d, v_max, omega_max,
        rho_min``).
    s_r_des_dot : ndarray, shape (..., q, 2), optional
        Rate of the desired ``(rho, psi)``; zero (a fixed formation) if omitted.

    Returns
    -------
    ndarray, shape (..., q, 2)
        ``(v_F, omega_F)`` per follower, saturated if the gains ask for it.
    """
    s_hat = np.asarray(s_hat, dtype=float)
    rho = np.maximum(s_hat[..., 0], gains.rho_min)
    psi = s_hat[..., 1]
    g = psi + s_hat[..., 2]
    vl = np.asarray(u_l, dtype=float)[..., None, 0]
    wl = np.asarray(u_l, dtype=float)[..., None, 1]
    s_r_des = np.asarray(s_r_des, dtype=float)
    k = np.asarray(gains.k, dtype=float)
    e_rho = rho - s_r_des[..., 0]
    e_psi = wrap_angle(psi - s_r_des[..., 1])
    p_rho = -k[..., 0] * e_rho
    p_psi = -k[..., 1] * e_psi
    if s_r_des_dot is not None:
        s_r_des_dot = np.asarray(s_r_des_dot, dtype=float)
        p_rho = p_rho + s_r_des_dot[..., 0]
        p_psi = p_psi + s_r_des_dot[..., 1]
    # w = p - F u_L
    w_rho = p_rho + vl * np.cos(psi)
    w_psi = p_psi - vl * np.sin(psi) / rho + wl
    # H^-1 = [[cos g, -rho sin g], [sin g / d, rho cos g / d]]
    cg, sg = np.cos(g), np.sin(g)
    d = np.asarray(gains.d, dtype=float)
    v_f = cg * w_rho - rho * sg * w_psi
    w_f = (sg * w_rho + rho * cg * w_psi) / d
    u = np.stack([v_f, w_f], axis=-1)
    if gains.v_max is not None or gains.omega_max is not None:
        u = saturate(u, gains.v_max, gains.omega_max)
    return u


@register_controller
class PaperController(Controller):
    """The paper's controller, eqs. (19)-(20), for a fixed formation (``controller.kind: paper``).

    Stateless; needs ``d > 0``.
    """

    kind = "paper"
    capabilities = Capabilities(marker_offset="positive", compiled=True)

    def control(self, state, s_hat, P, u_l, dt):
        return formation_control(s_hat, self.base.s_r_des, u_l, self.base), state
