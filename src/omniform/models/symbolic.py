"""The one symbolic source of the loop's model math (sympy).

The leader-follower polar model of eq. (2), its Euler discretisation of Sec. III-E, the output
of eq. (16) and the observability index of eq. (13) are written here once. Every hand-written
numeric copy — the batched numpy functions of :mod:`omniform.models.leader_follower`, the
compiled blocks of :mod:`omniform.compiled` and the particle kernel of
:mod:`omniform.estimation.pf` — is checked against these expressions (lambdified) at random
states and inputs, Jacobians included (``tests/test_estimators_symbolic.py``); the observability
analysis builds its model from :func:`polar_rates_expr`.
"""

from __future__ import annotations

from functools import lru_cache

import sympy as sp

__all__ = [
    "SYMBOLS",
    "polar_rates_expr",
    "transition_expr",
    "measurement_expr",
    "det_jbar_expr",
    "lambdified",
]

#: ``rho, psi, beta, v_F, omega_F, v_L, omega_L, d, T_c``.
SYMBOLS = sp.symbols("rho psi beta v_F omega_F v_L omega_L d T_c", real=True)


def polar_rates_expr(rho, psi, beta, v_f, w_f, v_l, w_l, d):
    """``(rho', psi', beta')`` of eq. (2) for one follower, as sympy expressions."""
    g = beta + psi
    return (
        v_f * sp.cos(g) + d * w_f * sp.sin(g) - v_l * sp.cos(psi),
        (-v_f * sp.sin(g) + d * w_f * sp.cos(g) + v_l * sp.sin(psi)) / rho - w_l,
        w_l - w_f,
    )


def transition_expr():
    """``Gamma(s, u) = s + T_c s'`` (Sec. III-E) as a 3-vector (sympy Matrix)."""
    rho, psi, beta, v_f, w_f, v_l, w_l, d, dt = SYMBOLS
    f = polar_rates_expr(rho, psi, beta, v_f, w_f, v_l, w_l, d)
    return sp.Matrix([rho, psi, beta]) + dt * sp.Matrix(f)


def measurement_expr():
    """``y = h(s) = (psi, beta)`` of eq. (16)."""
    rho, psi, beta = SYMBOLS[:3]
    return sp.Matrix([psi, beta])


def det_jbar_expr():
    """``det J_bar`` of eq. (13): the determinant of the gradients of ``psi``, ``psi'``, ``beta``."""
    rho, psi, beta, v_f, w_f, v_l, w_l, d, _ = SYMBOLS
    f = polar_rates_expr(rho, psi, beta, v_f, w_f, v_l, w_l, d)
    s = [rho, psi, beta]
    Jb = sp.Matrix([[sp.diff(e, x) for x in s] for e in (psi, f[1], beta)])
    return sp.simplify(Jb.det())


@lru_cache(maxsize=None)
def lambdified():
    """numpy functions of ``(rho, psi, beta, v_F, omega_F, v_L, omega_L, d, T_c)``:
    ``rates``, ``rates_jacobian``, ``G`` (d s'/d u, columns v_F, omega_F, v_L, omega_L),
    ``transition``, ``transition_jacobian``, ``measurement_jacobian``, ``det_jbar``."""
    rho, psi, beta, v_f, w_f, v_l, w_l, d, dt = SYMBOLS
    s = sp.Matrix([rho, psi, beta])
    f = sp.Matrix(polar_rates_expr(rho, psi, beta, v_f, w_f, v_l, w_l, d))
    Gam = transition_expr()
    h = measurement_expr()
    args = SYMBOLS
    mk = lambda e: sp.lambdify(args, e, "numpy")  # noqa: E731
    return {
        "rates": mk(f),
        "rates_jacobian": mk(f.jacobian(s)),
        "G": mk(f.jacobian(sp.Matrix([v_f, w_f, v_l, w_l]))),
        "transition": mk(Gam),
        "transition_jacobian": mk(Gam.jacobian(s)),
        "measurement_jacobian": mk(h.jacobian(s)),
        "det_jbar": mk(det_jbar_expr()),
    }
