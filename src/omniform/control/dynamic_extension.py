"""Formation control with the marker on the axle (``d = 0``) by dynamic extension (ref. [23]).

With ``d = 0`` the follower columns of eq. (17) are ``H = [[cos g, 0], [-sin g/rho, 0]]``:
``omega_F`` does not enter ``(rho', psi')`` and no static feedback can place both. Making the
forward speed a state, ``v_F' = a`` with the acceleration ``a`` as input, and differentiating
the outputs once more gives (``g = psi + beta``, ``v_L`` and ``omega_L`` held constant over a
step)::

    rho'' = a cos g + v_F sin g omega_F + c_rho,
    psi'' = (-a sin g + v_F cos g omega_F)/rho + c_psi,

    c_rho = -v_F sin g (psi' + omega_L) + v_L sin psi psi',
    c_psi = (-v_F cos g (psi' + omega_L) + v_L cos psi psi' - rho' (psi' + omega_L)) / rho,

with ``rho' = v_F cos g - v_L cos psi`` and ``psi' = (-v_F sin g + v_L sin psi)/rho - omega_L``.
The decoupling matrix ``M = [[cos g, v_F sin g], [-sin g/rho, v_F cos g/rho]]`` has
``det M = v_F/rho``: the extension is regular wherever the follower moves. The control
``(a, omega_F) = M^-1 (r - c)`` with ``r = -k_d e' - k_p e`` makes each output error obey
``e'' + k_d e' + k_p e = 0``; the scenario's ``(k1, k2)`` place a double pole at ``-k``
(``k_p = k^2, k_d = 2k``), so the errors settle at the rate the paper's controller gives them.

The singularity ``v_F -> 0``: ``M^-1`` is evaluated with ``v_F`` replaced by
``sign(v_F) max(|v_F|, v_min)`` (``controller.extension.v_min``). Inside that band the
linearization is approximate, ``omega_F`` stays bounded (by ``rho |r - c| / v_min``) and the
acceleration channel, which is regular there, drives the speed out of the band; a formation
whose leader moves (``v_L != 0``) asks for ``|v_F|`` near ``v_L`` and leaves the band for good.

Controller state per follower: ``(v_F,)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..geometry import wrap_angle
from .base import Capabilities, Controller, register_controller
from .feedback_linearization import saturate

__all__ = ["ExtensionOptions", "DynamicExtensionController", "extension_control"]


class ExtensionOptions(NamedTuple):
    """Parameters of the dynamic extension (``controller.extension``).

    Attributes
    ----------
    v_min : float
        Smallest ``|v_F|`` used in the decoupling matrix, m/s.
    initial_speed : float or None
        The extension state ``v_F`` at the first step, m/s; ``None``: the leader's speed then
        (a follower holding formation behind a straight-driving leader moves at ``v_L``).
    """

    v_min: float = 0.05
    initial_speed: float | None = None


def extension_control(s_hat, v_f, s_r_des, u_l, k, rho_min, v_min):
    """Acceleration and turn rate of the dynamic extension (module docstring).

    Parameters
    ----------
    s_hat : ndarray, shape (..., q, 3)
    v_f : ndarray, shape (..., q)
        Present forward speed (the extension's state), m/s.
    s_r_des : ndarray, shape (q, 2)
    u_l : ndarray, shape (..., 2)
    k : ndarray, shape (q, 2)
        ``(k1, k2)``; ``k_p = k^2``, ``k_d = 2 k``.
    rho_min, v_min : float

    Returns
    -------
    a, omega_f : ndarray, shape (..., q)
    """
    s_hat = np.asarray(s_hat, dtype=float)
    rho = np.maximum(s_hat[..., 0], rho_min)
    psi = s_hat[..., 1]
    g = psi + s_hat[..., 2]
    u_l = np.asarray(u_l, dtype=float)
    vl, wl = u_l[..., None, 0], u_l[..., None, 1]
    cg, sg, cp, sp = np.cos(g), np.sin(g), np.cos(psi), np.sin(psi)
    rho_dot = v_f * cg - vl * cp
    turn = (-v_f * sg + vl * sp) / rho  # psi' + omega_L
    psi_dot = turn - wl
    c_rho = -v_f * sg * turn + vl * sp * psi_dot
    c_psi = (-v_f * cg * turn + vl * cp * psi_dot - rho_dot * turn) / rho
    k = np.asarray(k, dtype=float)
    e_rho = rho - s_r_des[..., 0]
    e_psi = wrap_angle(psi - s_r_des[..., 1])
    w_rho = -2.0 * k[..., 0] * rho_dot - k[..., 0] ** 2 * e_rho - c_rho
    w_psi = -2.0 * k[..., 1] * psi_dot - k[..., 1] ** 2 * e_psi - c_psi
    v_eff = np.where(v_f >= 0.0, 1.0, -1.0) * np.maximum(np.abs(v_f), v_min)
    # M^-1 = [[cos g, -rho sin g], [sin g / v, rho cos g / v]]
    a = cg * w_rho - rho * sg * w_psi
    omega_f = (sg * w_rho + rho * cg * w_psi) / v_eff
    return a, omega_f


@register_controller
class DynamicExtensionController(Controller):
    """The dynamic extension for ``d = 0`` (``controller.kind: dynamic-extension``).

    The command held over a step is ``(v_F, omega_F)`` with ``v_F`` the extension's state,
    which then integrates the acceleration: ``v_F(k+1) = v_F(k) + a(k) dt``.
    """

    kind = "dynamic-extension"
    capabilities = Capabilities(marker_offset="zero", compiled=True, uses_time=True,
                                safety_filter=False)
    state_dim = 1
    Options = ExtensionOptions

    def initial_state(self, s_hat, u_l):
        s_hat = np.asarray(s_hat, dtype=float)
        v0 = self.options.initial_speed
        if v0 is None:
            v0 = np.asarray(u_l, dtype=float)[..., None, 0]
        return np.broadcast_to(np.asarray(v0, dtype=float), s_hat.shape[:-1]).copy()[..., None]

    def control(self, state, s_hat, P, u_l, dt):
        b, o = self.base, self.options
        v = state[..., 0]
        if b.v_max is not None:
            v = np.clip(v, -b.v_max, b.v_max)
        a, w = extension_control(s_hat, v, b.s_r_des, u_l, b.k, b.rho_min, o.v_min)
        u_f = np.stack([v, w], axis=-1)
        if b.omega_max is not None:
            u_f = saturate(u_f, None, b.omega_max)
        dt = np.asarray(dt, dtype=float)[..., None]
        return u_f, (v + a * dt)[..., None]
