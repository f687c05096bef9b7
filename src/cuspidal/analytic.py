"""Analytic designs: when the DKP polynomial factors, and the points where four assembly modes meet.

For most designs the DKP polynomial ``P(t; rho)`` (:mod:`cuspidal.dkp`) is irreducible of degree 6
in ``t = tan(theta/2)``. The literature lists 3-RPR geometries for which it is not — *analytic*
manipulators, whose direct kinematics reduces to quadratics or a cubic and a quadratic
(Wenger and Chablat, "Kinematic analysis of a class of analytic planar 3-RPR parallel
manipulators", arXiv:0909.0442, citing Kong and Gosselin and Gosselin and Merlet):

* similar triangular base and platform: ``P`` is a constant factor without real roots times a
  quartic that is a quadratic in ``tan^2((theta - theta_0)/2)``, ``theta_0`` the orientation at which
  the platform is homothetic to the base (there every leg line passes through the centre of
  similitude: a singular orientation, as is ``theta_0 + pi``); modes come in pairs
  ``theta_0 +- delta`` and meet four at a time where both roots of the quadratic vanish;
* congruent base and platform (similar with ratio 1): the same, with a factor ``t^2`` constant in
  the inputs (a spurious double root);
* base and platform congruent but mirrored (the platform turned over): ``P`` is the square of a
  cubic: every orientation carries two poses (the linear system is singular there);
* aligned base and platform (both collinear): ``P`` is even in ``t`` (a cubic in ``t^2``), the square
  of a quadratic when they are similar;
* two coincident joints (refused by :mod:`cuspidal.design`: the problem is not defined).

:func:`dkp_structure` factors ``P`` over Q with the inputs symbolic and reports the degree and
factors; :func:`geometric_class` names the class from the geometry (exact arithmetic);
:func:`four_mode_points` finds, in a section, the inputs where the DKP polynomial has a root of
multiplicity four (similar triangles: both coefficients of the quadratic in
``tan^2((theta - theta_0)/2)`` vanish, at ``theta_0`` or ``theta_0 + pi``), exactly when
``tan(theta_0/2)`` is rational.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .cache import derived
from .design import Design, exact_number
from .dkp import RHO, T, dkp_polynomial, pose_from_theta, taylor_at

__all__ = ["DKPStructure", "dkp_structure", "geometric_class", "FourModePoint", "four_mode_points"]


@dataclass(frozen=True)
class DKPStructure:
    """The factorisation of ``P(t; rho)`` over Q.

    Attributes
    ----------
    degree : int
        Degree in ``t`` of the part that carries assembly modes (factors depending on the inputs).
    factors : list of dict
        ``degree`` (in ``t``), ``multiplicity``, ``depends_on_inputs`` and the factor as text.
    analytic : bool
        Whether ``P`` factors (the modes' part has degree below 6, or several factors).
    geometry : str or None
        The class named from the geometry (:func:`geometric_class`).
    """

    degree: int
    factors: list
    analytic: bool
    geometry: str | None
    structure: str = ""

    def as_dict(self) -> dict:
        return {"analytic": self.analytic, "dkp_degree": self.degree, "geometry": self.geometry,
                "structure": self.structure, "factors": self.factors}


def _exact_dims(design: Design):
    p = design.param_symbol
    sub = {p: sp.Rational(repr(float(design.param_value)))}
    at = lambda e: exact_number(e.xreplace(sub)) if getattr(e, "free_symbols", None) else exact_number(e)  # noqa: E731
    base = [[at(e) for e in row] for row in design.sym["base"]]
    b = [[at(e) for e in row] for row in design.sym["b"]]
    return base, b


def geometric_class(design: Design) -> str | None:
    """The analytic class of a 3-RPR named from its geometry (exact), or ``None``."""
    if design.kinds != ("RPR", "RPR", "RPR"):
        return None
    base, b = _exact_dims(design)
    w = [exact_number((base[j][0] - base[0][0]) + sp.I * (base[j][1] - base[0][1])) for j in (1, 2)]
    z = [exact_number((b[j][0] - b[0][0]) + sp.I * (b[j][1] - b[0][1])) for j in (1, 2)]
    cross = lambda u: sp.simplify(sp.im(u[0] * sp.conjugate(u[1])))  # noqa: E731
    base_aligned, plat_aligned = cross(w) == 0, cross(z) == 0
    if base_aligned and plat_aligned:
        ratio = sp.simplify(z[0] * w[1] - z[1] * w[0]) == 0
        return "aligned base and platform, similar" if ratio else "aligned base and platform"
    if base_aligned or plat_aligned:
        return None
    if sp.simplify(z[0] * w[1] - z[1] * w[0]) == 0:
        mu = sp.simplify(z[0] / w[0])
        return "congruent base and platform" if sp.simplify(sp.Abs(mu) - 1) == 0 else \
            "similar base and platform"
    if sp.simplify(sp.conjugate(z[0]) * w[1] - sp.conjugate(z[1]) * w[0]) == 0:
        mu = sp.simplify(sp.conjugate(z[0]) / w[0])
        return ("congruent base and platform, mirrored" if sp.simplify(sp.Abs(mu) - 1) == 0 else
                "similar base and platform, mirrored")
    return None


def dkp_structure(design: Design) -> DKPStructure:
    """Factor ``P(t; rho1, rho2, rho3)`` over Q (the family parameter at its value); cached."""
    return derived(design, "dkp structure", _dkp_structure)


def _dkp_structure(design: Design) -> DKPStructure:
    poly = dkp_polynomial(design)
    p = design.param_symbol
    sub = {p: sp.Rational(repr(float(design.param_value)))} if design.param_name else {}
    P = sp.expand(sum(c * T ** (poly.degree - k) for k, c in enumerate(poly.exprs)).xreplace(sub))
    _, facs = sp.factor_list(P, T, *RHO)
    factors, deg = [], 0
    for g, m in facs:
        dg = sp.Poly(g, T).degree()
        if dg == 0:
            continue
        dep = bool(g.free_symbols & set(RHO))
        factors.append({"degree": int(dg), "multiplicity": int(m), "depends_on_inputs": dep,
                        "factor": str(sp.factor(g)) if not dep else f"degree {dg} in t ({len(sp.Add.make_args(sp.expand(g)))} terms)"})
        if dep:
            deg += dg * m
    modes = [f for f in factors if f["depends_on_inputs"]]
    analytic = deg < 6 or len(modes) > 1 or any(f["multiplicity"] > 1 for f in modes)
    structure = ""
    if analytic:
        parts = []
        for f in factors:
            if not f["depends_on_inputs"]:
                parts.append(f"{f['factor']} (constant in the inputs: no assembly modes)" if f["multiplicity"] == 1
                             else f"({f['factor']})^{f['multiplicity']} (constant in the inputs)")
            else:
                parts.append(f"a factor of degree {f['degree']}" + (f" squared" if f["multiplicity"] == 2 else
                                                                   (f" to the power {f['multiplicity']}" if f["multiplicity"] > 2 else "")))
        structure = "P = " + " x ".join(parts)
    return DKPStructure(deg, factors, analytic, geometric_class(design), structure)


@dataclass(frozen=True)
class FourModePoint:
    """A point of the section where the DKP polynomial has a root of multiplicity four.

    ``X`` is the configuration where the four modes meet (orientation ``theta``); ``exact`` says
    whether the point was found by exact elimination (``tan(theta/2)`` rational) or by Newton's
    method in floating point.
    """

    rho1: float
    rho2: float
    rho3: float
    theta: float
    X: tuple
    exact: bool
    phi: float = 0.0
    taylor: tuple = field(default=(), repr=False)

    def as_dict(self) -> dict:
        return {"rho2": self.rho2, "rho3": self.rho3, "theta_deg": float(np.degrees(self.theta)),
                "x": float(self.X[0]), "y": float(self.X[1]), "exact": self.exact,
                "taylor_P_P1_P2_P3": list(self.taylor)}


def _singular_orientations(design: Design):
    """``tan(theta_0/2)`` of the orientations where a similar platform is homothetic to the base
    (exact sympy numbers), for the similar classes; ``[]`` otherwise."""
    cls = geometric_class(design)
    if cls not in ("similar base and platform", "congruent base and platform"):
        return []
    base, b = _exact_dims(design)
    w = exact_number((base[1][0] - base[0][0]) + sp.I * (base[1][1] - base[0][1]))
    z = exact_number((b[1][0] - b[0][0]) + sp.I * (b[1][1] - b[0][1]))
    mu = sp.simplify(z / w)  # platform = mu * base; at theta the platform is e^{i theta} mu * base
    mr, mi = sp.re(mu), sp.im(mu)
    r = sp.sqrt(mr**2 + mi**2)
    # homothetic with a positive ratio: theta0 = -arg(mu); with a negative ratio: theta0 + pi
    t0 = sp.simplify(-mi / (r + mr)) if sp.simplify(r + mr) != 0 else sp.zoo
    t1 = sp.simplify((r + mr) / mi) if mi != 0 else sp.zoo  # tan((theta0 + pi)/2) = -1/t0
    return [t0, t1]


def four_mode_points(design: Design, rho1: float) -> list[FourModePoint]:
    """The inputs of the section ``rho1`` where four assembly modes meet (similar triangles).

    At a singular orientation ``theta_0`` (``t_0 = tan(theta_0/2)``) the quartic factor is a
    quadratic in ``tan^2((theta - theta_0)/2)``, so a root of multiplicity four there is
    ``P(t_0) = P''(t_0) = 0`` (``P'(t_0)`` and ``P'''(t_0)`` then vanish with them): two polynomials
    in ``(rho2, rho3)``, solved exactly by a resultant when ``t_0`` is rational (``t_0 = infinity``
    through the reversed polynomial), by Newton's method from a grid otherwise. Only points with
    positive leg lengths are kept; each is checked to be a root of multiplicity four (the
    normalised Taylor coefficients of ``P`` at its orientation).
    """
    rho1 = float(rho1)
    return list(derived(design, ("four-mode points", rho1), lambda d: _four_mode_points(d, rho1)))


def _four_mode_points(design: Design, rho1: float) -> list[FourModePoint]:
    orientations = _singular_orientations(design)
    if not orientations:
        return []
    poly = dkp_polynomial(design)
    q1 = sp.Rational(repr(float(rho1)))
    P = sp.expand(sum(c * T ** (poly.degree - k) for k, c in enumerate(poly.exprs)).xreplace({RHO[0]: q1}))
    out = []
    for t0 in orientations:
        if t0 is sp.zoo or t0 == sp.oo:
            Prev = sp.expand(T ** poly.degree * P.xreplace({T: 1 / T}))
            eqs, theta0, exact = [Prev.xreplace({T: 0}), sp.diff(Prev, T, 2).xreplace({T: 0})], np.pi, True
        else:
            eqs = [P.xreplace({T: t0}), sp.diff(P, T, 2).xreplace({T: t0})]
            theta0, exact = 2 * float(sp.atan(t0)), bool(t0.is_Rational)
        pts = _solve_pair(eqs, exact) if exact else _solve_pair_numeric(eqs)
        for r2, r3 in pts:
            if design.kinds[1] == "RPR" and r2 <= 0 or design.kinds[2] == "RPR" and r3 <= 0:
                continue
            rho = np.array([float(rho1), r2, r3])
            X = pose_from_theta(design, rho, np.array([theta0]))[0]
            tay = taylor_at(design, rho, theta0)
            if not np.all(np.isfinite(X)) or np.max(np.abs(tay[:4])) > 1e-6:
                continue
            B1 = X[:2] + np.array([[np.cos(theta0), -np.sin(theta0)], [np.sin(theta0), np.cos(theta0)]]) @ design.b[0]
            phi = float(np.arctan2(*(B1 - design.base[0])[::-1]))
            out.append(FourModePoint(float(rho1), float(r2), float(r3), float(np.angle(np.exp(1j * theta0))),
                                     tuple(float(v) for v in X), exact, phi, tuple(float(v) for v in tay)))
    out.sort(key=lambda p: (p.theta, p.rho2, p.rho3))
    uniq = []
    for p_ in out:
        if not any(abs(p_.rho2 - q.rho2) + abs(p_.rho3 - q.rho3) < 1e-9 * (1 + abs(q.rho2) + abs(q.rho3))
                   and abs(p_.theta - q.theta) < 1e-9 for q in uniq):
            uniq.append(p_)
    return uniq


def _solve_pair(eqs, exact: bool) -> list[tuple[float, float]]:
    """Real solutions ``(rho2, rho3)`` of two polynomials with rational coefficients (exact
    resultant, its real roots isolated exactly, then the common roots in ``rho3``: by a gcd over
    Q at a rational ``rho2``, matched at :data:`COMMON_ROOT_DIGITS` digits at an algebraic one)."""
    p1, p2 = (sp.Poly(e, RHO[1], RHO[2]) for e in eqs)
    if p1.is_zero or p2.is_zero:
        return []
    R = sp.Poly(sp.resultant(p1.as_expr(), p2.as_expr(), RHO[2]), RHO[1])
    if R.is_zero:
        return []
    out = []
    for r2 in sorted(set(R.real_roots())) if R.degree() > 0 else []:
        if r2.is_Rational:  # the common roots in rho3 exactly: a gcd over Q
            s1 = sp.Poly(p1.as_expr().xreplace({RHO[1]: r2}), RHO[2])
            s2 = sp.Poly(p2.as_expr().xreplace({RHO[1]: r2}), RHO[2])
            g = sp.gcd(s1, s2)
            r3s = g.real_roots() if g.degree() > 0 else []
        else:  # an algebraic r2 (a gcd over its field would take seconds): the roots matched numerically
            r3s = _common_real_roots(p1, p2, r2)
        for r3 in set(float(v) for v in r3s):
            out.append((float(r2), r3))
    return out


#: Working precision (decimal digits) of :func:`_common_real_roots`.
COMMON_ROOT_DIGITS = 50


def _common_real_roots(p1, p2, r2) -> list[float]:
    """The real ``rho3`` where both ``p1(r2, rho3)`` and ``p2(r2, rho3)`` vanish, for an algebraic
    ``r2`` (a ``CRootOf``): both polynomials' roots at :data:`COMMON_ROOT_DIGITS` digits, those of
    the first that are real and are roots of the second within ``10^-(digits/2)`` (relative).
    Each point found is checked afterwards to be a root of multiplicity four
    (:func:`_four_mode_points`)."""
    import mpmath

    digits = COMMON_ROOT_DIGITS
    x = sp.Float(r2.evalf(digits), digits)
    roots = []
    with mpmath.workdps(digits):
        for p in (p1, p2):
            coeffs = [mpmath.mpf(str(sp.N(c, digits))) for c in sp.Poly(p.as_expr().xreplace({RHO[1]: x}),
                                                                          RHO[2]).all_coeffs()]
            while coeffs and coeffs[0] == 0:
                coeffs.pop(0)
            roots.append(mpmath.polyroots(coeffs, maxsteps=400, extraprec=2 * digits) if len(coeffs) > 1 else [])
        tol = mpmath.mpf(10) ** (-(digits // 2))
        out = []
        for z in roots[0]:
            scale = 1 + abs(z)
            if abs(mpmath.im(z)) <= tol * scale and any(abs(z - w) <= tol * scale for w in roots[1]):
                out.append(float(mpmath.re(z)))
    return out


def _solve_pair_numeric(eqs) -> list[tuple[float, float]]:
    """As :func:`_solve_pair`, by Newton's method from a grid (irrational singular orientation)."""
    f = sp.lambdify([RHO[1], RHO[2]], [sp.N(e) for e in eqs], "numpy")
    J = sp.lambdify([RHO[1], RHO[2]], [[sp.N(sp.diff(e, v)) for v in (RHO[1], RHO[2])] for e in eqs], "numpy")
    out = []
    for a in np.linspace(0.05, 40, 40):
        for b in np.linspace(0.05, 40, 40):
            z = np.array([a, b])
            for _ in range(40):
                try:
                    step = np.linalg.solve(np.array(J(*z), float), np.array(f(*z), float))
                except np.linalg.LinAlgError:
                    break
                z = z - step
                if np.max(np.abs(step)) < 1e-13 * (1 + np.max(np.abs(z))):
                    if not any(np.allclose(z, w, rtol=1e-8) for w in out):
                        out.append(z.copy())
                    break
    return [tuple(map(float, z)) for z in out]
