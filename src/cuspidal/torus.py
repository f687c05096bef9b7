"""The section's torus: its map, its poses, its branches and the defining conditions of cusps on it.

Fix ``rho1``. Leg 1 then keeps ``B_1`` on its circle, ``B_1 = a_1 + r_1 (cos phi, sin phi)``,
so the section's configuration space is the torus ``q = (phi, theta)`` and the two other inputs
are explicit, ``(rho2, rho3) = G(phi, theta)`` (:func:`section_map`; two branches for each PRR
or RRR leg, :func:`branches`). The defining conditions of cusp points on it (the leg
constraints ``F2, F3``, the singular curve ``S = det N`` and the cusp condition ``C``, see
:mod:`cuspidal.section`) are derived once per design family (:mod:`cuspidal.derive`), written as
numpy functions by Horner's scheme (:mod:`cuspidal.horner`) and their terms cached on disk
(:mod:`cuspidal.cache`).

This module is below everything that works on a section (the cusp search of
:mod:`cuspidal.section`, the elimination, the interval certificate, the plots): it imports none of
them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import sympy as sp

from . import derive, horner
from . import kinematics as kin
from .cache import cache_dir, cache_key, derived, load_cached, store
from .design import Design, exact_number
from .dkp import RHO

__all__ = ["PHI", "THETA", "SectionConditions", "section_conditions", "branches", "branch_label", "section_pose",
           "section_map"]

PHI, THETA = sp.symbols("phi theta", real=True)


@dataclass(frozen=True)
class SectionConditions:
    """The defining conditions of one design: compiled functions, and (on first access) the same
    conditions as sympy expressions ``F2, F3, S, C, N`` of ``(phi, theta, rho1, rho2, rho3, p)``
    (only ``cuspidal conditions`` prints them; writing them costs about a second for RRR legs).
    """

    _system: object  # (phi, theta, rho1, rho2, rho3, p) -> (..., 4)
    _jac: object     # -> (..., 16) d system / d(phi, theta, rho2, rho3)
    _S: object       # -> S
    _C: object       # -> C
    _rows: object    # -> (..., 4) N row-major
    _design: object = None

    def _exprs(self) -> dict:
        return derived(self._design, "section expressions", _expressions, scope="family")

    @property
    def F(self) -> tuple:
        return self._exprs()["F"]

    @property
    def S(self) -> sp.Expr:
        return self._exprs()["S"]

    @property
    def C(self) -> sp.Expr:
        return self._exprs()["C"]

    @property
    def N(self) -> sp.Matrix:
        return self._exprs()["N"]

    def system(self, v, rho1, p):
        v = np.asarray(v, float)
        return self._system(v[..., 0], v[..., 1], rho1, v[..., 2], v[..., 3], p)

    def jacobian(self, v, rho1, p):
        v = np.asarray(v, float)
        return self._jac(v[..., 0], v[..., 1], rho1, v[..., 2], v[..., 3], p).reshape(v.shape[:-1] + (4, 4))

    def S_value(self, phi, theta, rho1, rho2, rho3, p):
        return self._S(phi, theta, rho1, rho2, rho3, p)

    def C_value(self, phi, theta, rho1, rho2, rho3, p):
        return self._C(phi, theta, rho1, rho2, rho3, p)

    def N_rows(self, v, rho1, p):
        v = np.asarray(v, float)
        return self._rows(v[..., 0], v[..., 1], rho1, v[..., 2], v[..., 3], p).reshape(v.shape[:-1] + (2, 2))


def _vec_wrap(fn):
    def f(*vals):
        out = fn(*vals)
        return np.stack(np.broadcast_arrays(*[np.asarray(o, float) for o in out]), -1)

    return f


def _scalar_wrap(fn):
    def f(*vals):
        out = np.asarray(fn(*vals), float)
        return np.broadcast_to(out, np.broadcast_shapes(*[np.shape(v) for v in vals])) if out.ndim == 0 else out

    return f


def _expressions(design: Design) -> dict:
    """The conditions as sympy expressions of the section's symbols (:attr:`SectionConditions.S`, ...)."""
    sp_ = derive.section_polynomials(design)
    ex = lambda f: derive.to_expr(f, design, PHI, THETA)  # noqa: E731
    return {"F": tuple(ex(f) for f in sp_.F), "S": ex(sp_.S), "C": ex(sp_.C),
            "N": sp.Matrix(2, 2, [ex(f) for f in sp_.N])}


def _leg_circle(design: Design, i: int):
    """Centre (sympy 2-vector) and radius of leg ``i``'s circle, symbolic in its input."""
    base, u = design.sym["base"][i], design.sym["u"][i]
    if design.kinds[i] == "RPR":
        return sp.Matrix(base), RHO[i]
    if design.kinds[i] == "RRR":
        l1 = design.sym["crank"][i]
        return sp.Matrix([base[0] + l1 * sp.cos(RHO[i]), base[1] + l1 * sp.sin(RHO[i])]), design.sym["link"][i]
    return sp.Matrix([base[0] + RHO[i] * u[0], base[1] + RHO[i] * u[1]]), design.sym["link"][i]


def _leg1_point(design: Design):
    a, r = _leg_circle(design, 0)
    return sp.Matrix([a[0] + r * sp.cos(PHI), a[1] + r * sp.sin(PHI)])


def _exact(x):
    """A sympy number as an exact ``Fraction`` when rational (else a float)."""
    x = exact_number(x)
    return Fraction(int(x.p), int(x.q)) if isinstance(x, sp.Rational) else float(x)


#: How many polynomials each function returns.
_COUNTS = {"system": 4, "jac": 16, "S": 1, "C": 1, "rows": 4}


def _read(data, nvars: int):
    """The cached polynomials (:func:`cuspidal.cache.load_cached`), or ``None`` if any is not
    what :meth:`cuspidal.horner.Poly.as_data` writes."""
    if data is None:
        return None
    try:
        if any(len(data[k]) != n for k, n in _COUNTS.items()):
            return None
        return {k: [horner.Poly.from_data(p, nvars) for p in v] for k, v in data.items()}
    except (ValueError, KeyError, TypeError, AttributeError):
        return None  # a damaged entry: derived again and rewritten


def _build(design: Design) -> SectionConditions:
    """The conditions derived as polynomials (:mod:`cuspidal.derive`) and written as numpy
    functions by Horner's scheme (:mod:`cuspidal.horner`): the polynomials' terms, cached on disk
    (:func:`cache_dir`) under :func:`cache_key`, so later processes skip the derivation."""
    variables = derive.section_variables(design)
    root = cache_dir()
    key = cache_key(design)
    polys = _read(load_cached(root / f"{key}.json"), len(variables)) if root is not None else None
    if polys is None:
        sp_ = derive.section_polynomials(design)
        in_field = sp_.domain != sp.QQ
        conv = lambda f, factor=1: horner.poly_from_ring(f, factor, in_field)  # noqa: E731
        factor = [1, 1] + [_exact(derive.input_factor(design, i)) for i in (1, 2)]
        polys = {"system": [conv(f) for f in (*sp_.F, sp_.S, sp_.C)],
                 "jac": [conv(f, factor[k % 4]) for k, f in enumerate(sp_.jacobian)],
                 "S": [conv(sp_.S)], "C": [conv(sp_.C)], "rows": [conv(f) for f in sp_.N]}
        if root is not None:
            store(root / f"{key}.json", key, {k: [p.as_data() for p in v] for k, v in polys.items()})
    fns = {k: horner.compile_function(v, variables, f"section_{k}", single=k in ("S", "C")) for k, v in polys.items()}
    return SectionConditions(_vec_wrap(fns["system"]), _vec_wrap(fns["jac"]), _scalar_wrap(fns["S"]),
                             _scalar_wrap(fns["C"]), _vec_wrap(fns["rows"]), design)


def section_conditions(design: Design) -> SectionConditions:
    """The design's defining conditions (derived on first use, then shared by every design of the
    same family content key, :func:`cuspidal.cache.design_key`)."""
    return derived(design, "section conditions", _build, scope="family")


def branches(design: Design) -> list[tuple[int, int, int]]:
    """Working-mode sign vectors of the section map: two per PRR leg among legs 2 and 3."""
    choices = [(1,) if design.kinds[i] == "RPR" else (1, -1) for i in (1, 2)]  # PRR and RRR: two working modes
    return [(1, s2, s3) for s2, s3 in itertools.product(*choices)]


def branch_label(design: Design, branch) -> str:
    return "".join("+" if s > 0 else "-" for s in branch[1:])


def section_pose(design: Design, rho1: float, phi, theta) -> np.ndarray:
    """Pose ``X(phi, theta)`` of the section (leg 1 at input ``rho1``)."""
    phi, theta = np.broadcast_arrays(np.asarray(phi, float), np.asarray(theta, float))
    a, r = kin.circles(design, np.array([rho1, 0.0, 0.0]))
    B1 = a[0] + r[0] * np.stack([np.cos(phi), np.sin(phi)], -1)
    P = B1 - np.einsum("...jk,k->...j", kin.rotation(theta), design.b[0])
    return np.concatenate([P, theta[..., None]], -1)


def section_map(design: Design, rho1: float, phi, theta, branch=(1, 1, 1), clip: bool = False):
    """``(rho2, rho3) = G(phi, theta)`` on one branch; NaN where a PRR leg cannot reach
    (unless ``clip``, see :func:`cuspidal.kinematics.ikp`)."""
    X = section_pose(design, rho1, phi, theta)
    rho = kin.ikp(design, X, branch, clip=clip)
    return rho[..., 1], rho[..., 2]
