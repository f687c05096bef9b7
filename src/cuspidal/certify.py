"""Certified cusp counts: interval (ball) arithmetic on top of the exact eliminant.

The exact elimination (:mod:`cuspidal.elimination`) gives ``E(x) = Res_y(G_1, G_2)`` with every
real root isolated exactly. This module turns that into a certified count, with python-flint's
``arb`` balls (midpoint and radius, every operation rounded outwards, so a ball always contains
the exact value):

1. **The fibre above each real root.** At an isolating ball ``X`` of a real root ``x_i``, the
   coefficients of ``G_1(x, y)`` and ``G_2(x, y)`` in ``y`` are evaluated as balls and the
   subresultants ``S_j(y)`` of the two polynomials are taken as determinants of the Sylvester
   submatrices. ``E(x_i) = 0``, so the two share a root; if the leading coefficient ``psc_1`` of
   ``S_1`` excludes zero their gcd has degree exactly 1: the fibre holds exactly one common point,
   real (the gcd has real coefficients), at ``y_i = -s_0 / s_1`` (a ball). Leading coefficients
   that vanish at ``x_i`` are detected exactly (the irreducible factor of ``x_i`` divides them)
   and dropped; a rational root is treated exactly (gcd over Q).
2. **Each common point is classified by a Krawczyk test** (an interval Newton operator: if
   ``K(Z) = z - Y f(z) + (I - Y J(Z)) (Z - z)`` lies inside the box ``Z``, the system ``f`` has
   exactly one zero in ``Z``), in the coordinates of the section ``(phi, theta)`` and the inputs of
   the PRR legs, with ``cos``/``sin`` of the angle intervals enclosed rigorously:

   * a **cusp**: the defining conditions ``S = C = 0`` (and ``F_i = 0`` for PRR legs) have exactly
     one zero in the box, and on the whole box no row of ``N`` vanishes, every RPR length is
     positive and every PRR leg's ``J_IKP`` entry has one sign (its working mode);
   * an **extraneous point** of the elimination, certified the same way as the unique zero of the
     square system that produces it: a vanishing row of ``N`` for leg 2 (the kernel vector
     ``k = (-N_12, N_11)`` is zero, so ``C`` vanishes identically), or an input the conditions do
     not determine (``S``, or ``K_1``, independent of a PRR input: ``A_0 = A_1 = 0``);

   in both cases the box's projection ``tan(phi/2)`` must meet no other real root of ``E``, so
   the point found is the common point above ``x_i``.
3. **Points at infinity** of the half-angle substitution (``phi = pi`` or ``theta = pi``) come from
   the exact gcd of the restrictions to those lines and are classified the same way.

A section is **certified** when every real root of ``E`` and every candidate on the lines is
accounted for by one of these certificates: then the reported cusps are all the cusps of the
section, each in a box holding exactly one. Otherwise the result says which roots could not be
accounted for and why (several common points above one root that the subresultants do not
separate, a point where a condition vanishes to working precision, a Krawczyk test that fails at
the largest precision tried); the cusps found are still reported, each certified or not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from . import kinematics as kin
from .elimination import rotate_chart
from .optional import import_flint
from .torus import branches, section_map, section_pose

flint = import_flint()
from flint import acb, acb_poly, arb, arb_mat, arb_poly, ctx, fmpq, fmpz_poly  # noqa: E402

__all__ = ["TrigPoly", "Square", "krawczyk", "Certificate", "certify_section", "PRECISIONS", "Accounted"]

#: Working precisions tried, bits (each step doubles the cost of the ball arithmetic).
PRECISIONS = (128, 256, 512, 1024)

_NG = 8  # generators of the trigonometric system: cp, sp, ct, st, r1, r2, r3, p


class _Prec:
    """Set flint's working precision for a block (restored after)."""

    def __init__(self, bits: int):
        self.bits = bits

    def __enter__(self):
        self.old = ctx.prec
        ctx.prec = self.bits
        return self

    def __exit__(self, *exc):
        ctx.prec = self.old
        return False


class TrigPoly:
    """An exact ``fmpq_mpoly`` in ``(cp, sp, ct, st, r1, r2, r3, p)`` evaluated at balls."""

    def __init__(self, poly):
        self.poly = poly
        self.terms = [(tuple(int(e) for e in m), c) for m, c in poly.to_dict().items()]
        self.degs = [max((m[k] for m, _ in self.terms), default=0) for k in range(_NG)]
        self._E = np.array([m for m, _ in self.terms], float).reshape(-1, _NG)
        self._c = np.array([float(c) for _, c in self.terms], float)
        # per term, the (generator, exponent) pairs of its monomial; the coefficients as balls
        # are made once per working precision (the same balls as converting them at every call)
        self._factors = [tuple((k, e) for k, e in enumerate(m) if e) for m, _ in self.terms]
        self._balls = {}

    def __call__(self, vals, pw=None) -> arb:
        if pw is None:
            pw = _powers(vals, self.degs)
        balls = self._balls.get(ctx.prec)
        if balls is None:
            balls = self._balls[ctx.prec] = [arb(c) for _, c in self.terms]
        out = arb(0)
        for t, factors in zip(balls, self._factors):
            for k, e in factors:
                t = t * pw[k][e]
            out += t
        return out


def _powers(vals, degs) -> list:
    """``vals[k] ** e`` for ``e <= degs[k]``, one row per generator."""
    pw = []
    for k in range(_NG):
        row = [arb(1)]
        for _ in range(degs[k]):
            row.append(row[-1] * vals[k])
        pw.append(row)
    return pw


#: Unknowns of a square system: the section's angles and the inputs' generators.
_ANGLE = {"phi": (0, 1), "theta": (2, 3)}
_GEN = {"r2": 5, "r3": 6}


class Square:
    """A square polynomial system ``f(z) = 0`` in unknowns among ``phi, theta, r2, r3`` (the
    other generators fixed), with its Jacobian; ``d/dphi P(cos phi, sin phi) = -sin phi dP/dcp +
    cos phi dP/dsp``."""

    def __init__(self, polys, unknowns, fixed=None):
        self.unknowns = tuple(unknowns)
        self.fixed = dict(fixed or {})  # generator index -> fmpq
        gens = polys[0].context().gens()
        self.f = [TrigPoly(q) for q in polys]
        self.J = []
        for q in polys:
            row = []
            for u in self.unknowns:
                if u in _ANGLE:
                    c, s = _ANGLE[u]
                    row.append(TrigPoly(-gens[s] * q.derivative(c) + gens[c] * q.derivative(s)))
                else:
                    row.append(TrigPoly(q.derivative(_GEN[u])))
            self.J.append(row)

    def _vals(self, z):
        vals = [arb(0)] * _NG
        for k, v in self.fixed.items():
            vals[k] = arb(v)
        for u, v in zip(self.unknowns, z):
            if u in _ANGLE:
                c, s = _ANGLE[u]
                vals[c], vals[s] = v.cos(), v.sin()
            else:
                vals[_GEN[u]] = v
        return vals

    def _degs(self):
        if getattr(self, "_alldegs", None) is None:
            polys = list(self.f) + [j for row in self.J for j in row]
            self._alldegs = [max(q.degs[k] for q in polys) for k in range(_NG)]
        return self._alldegs

    def values(self, z):
        vals = self._vals(z)
        pw = _powers(vals, self._degs())
        return [f(vals, pw) for f in self.f]

    def _pack(self):
        """All terms of ``f`` and ``J`` in one array, for one vectorised evaluation; and the
        number of terms and polynomials of ``f`` alone (its residual needs no Jacobian)."""
        if getattr(self, "_packed", None) is None:
            polys = list(self.f) + [j for row in self.J for j in row]
            E = np.concatenate([q._E for q in polys], 0).astype(np.intp)
            c = np.concatenate([q._c for q in polys])
            lens = np.array([len(q._c) for q in polys])
            starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
            nf = int(np.sum(lens[:len(self.f)]))
            self._packed = (E, c, starts, lens == 0, nf, int(E.max(initial=0)))
        return self._packed

    def _all_floats(self, z, length: float = 1.0, f_only: bool = False):
        """Values of ``f`` and ``J`` (``f`` alone with ``f_only``) in floating point, and a bound
        of each one's terms' magnitudes (cosines and sines bounded by 1, inputs by
        ``max(|r|, length)``), for a relative residual."""
        E, c, starts, empty, nf, top = self._pack()
        npoly = len(starts)
        if f_only:
            E, c, npoly = E[:nf], c[:nf], len(self.f)
            starts, empty = starts[:npoly], empty[:npoly]
        v = np.asarray(self._fvals(z), float)
        w = np.maximum(np.abs(v), length)
        w[:4] = 1.0
        # the powers v_k^e (e <= top) once, gathered by the terms' exponents
        rows, e = np.arange(_NG), np.arange(top + 1)
        with np.errstate(all="ignore"):
            pv, pa = v[:, None] ** e, w[:, None] ** e
            t = c * np.prod(pv[rows, E], axis=1)
            a = np.abs(c) * np.prod(pa[rows, E], axis=1)
        if len(t) == 0:
            return np.zeros(npoly), np.zeros(npoly)
        vals = np.add.reduceat(t, np.minimum(starts, len(t) - 1))
        mags = np.add.reduceat(a, np.minimum(starts, len(t) - 1))
        vals[empty], mags[empty] = 0.0, 0.0
        return vals, mags

    def _fvals(self, z):
        vals = [0.0] * _NG
        for k, v in self.fixed.items():
            vals[k] = float(v)
        for u, v in zip(self.unknowns, z):
            if u in _ANGLE:
                c, s = _ANGLE[u]
                vals[c], vals[s] = math.cos(v), math.sin(v)
            else:
                vals[_GEN[u]] = v
        return vals

    def residual(self, z, length: float = 1.0) -> float:
        """Largest relative residual ``|f_k| / sum |terms of f_k|`` in floating point (inputs
        weighted as at least ``length``)."""
        vals, mags = self._all_floats(z, length, f_only=True)
        n = len(self.f)
        v, a = vals[:n], mags[:n]
        with np.errstate(all="ignore"):
            r = np.where(a > 0, np.abs(v) / np.where(a > 0, a, 1.0), np.where(v == 0, 0.0, np.inf))
        return float(np.max(r)) if n else 0.0

    def newton_floats(self, z, iterations: int = 8):
        """A few Newton steps in floating point (a start for the ball arithmetic)."""
        z = np.array(z, float)
        n = len(self.f)
        for _ in range(iterations):
            vals, _m = self._all_floats(z)
            F = vals[:n]
            J = vals[n:].reshape(n, len(self.unknowns))
            try:
                step = np.linalg.solve(J, F)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(step)):
                break
            z = z - step
            if np.max(np.abs(step)) < 1e-15 * (1 + np.max(np.abs(z))):
                break
        return z

    def jacobian(self, z) -> arb_mat:
        vals = self._vals(z)
        pw = _powers(vals, self._degs())
        return arb_mat([[j(vals, pw) for j in row] for row in self.J])


def _mid(a: arb) -> arb:
    return arb(a.mid())


@dataclass(frozen=True)
class Box:
    """A Krawczyk-certified box: exactly one zero of the system in ``centre +- radius``."""

    centre: tuple  # arb midpoints
    radius: tuple  # floats
    prec: int

    def ball(self, k) -> arb:
        return arb(self.centre[k].mid(), self.radius[k])

    def floats(self) -> list:
        return [float(c.mid()) for c in self.centre]


def krawczyk(system: Square, z0, scales, precisions=PRECISIONS) -> Box | None:
    """Refine ``z0`` by Newton's method and certify a box around it by the Krawczyk test.

    ``scales``: the size of each unknown (1 for angles, the section's length scale for inputs);
    the box radius is ``2^(-prec/3)`` times it. Returns ``None`` if the test fails at every
    precision (no zero near ``z0``, or a singular one).

    ``z0`` is a floating-point zero already (:meth:`Square.newton_floats`), so the Newton steps
    in ball arithmetic keep the Jacobian of their first point (each step then gains as many
    digits as the start had); they take a new one only when a step has not shrunk a thousandfold.
    The preconditioner of the test is the inverse of that Jacobian's midpoint, and if the test
    fails with it, of the Jacobian at the refined point (the classic choice): a box the classic
    test accepts is accepted.
    """
    n = len(z0)
    for prec in precisions:
        with _Prec(prec):
            z = [arb(float(v)) if not isinstance(v, arb) else _mid(v) for v in z0]
            ok, J, last = False, None, math.inf
            for _ in range(60):
                f = system.values(z)
                if J is None:
                    J = system.jacobian(z)
                try:
                    dz = J.solve(arb_mat([[v] for v in f]), nonstop=True)
                except (ZeroDivisionError, ValueError):
                    break
                step = [_mid(dz[k, 0]) for k in range(n)]
                if not all(s.is_finite() for s in step):
                    break
                z = [_mid(a - s) for a, s in zip(z, step)]
                size = max(abs(float(s.mid())) / sc for s, sc in zip(step, scales))
                if size <= 2.0 ** (-prec / 2):
                    ok = True
                    break
                if size > 1e-3 * last:
                    J = None  # too slow a contraction: Newton's own Jacobian at the next step
                last = size
            if not ok:
                continue
            rad = [2.0 ** (-prec / 3) * sc for sc in scales]
            Z = [arb(c.mid(), r) for c, r in zip(z, rad)]
            fz = arb_mat([[v] for v in system.values(z)])
            JZ = system.jacobian(Z)
            I = arb_mat([[arb(1) if i == j else arb(0) for j in range(n)] for i in range(n)])
            D = arb_mat([[Z[k] - z[k]] for k in range(n)])
            Zm = arb_mat([[z[k]] for k in range(n)])
            for Jm in (J, None):
                if Jm is None:
                    Jm = system.jacobian(z)
                try:
                    Y = arb_mat([[_mid(Jm[i, j]) for j in range(n)] for i in range(n)]).inv(nonstop=True)
                    Y = arb_mat([[_mid(Y[i, j]) for j in range(n)] for i in range(n)])
                except (ZeroDivisionError, ValueError):
                    continue
                K = Zm - Y * fz + (I - Y * JZ) * D
                if all(Z[k].contains_interior(K[k, 0]) for k in range(n)):
                    return Box(tuple(z), tuple(rad), prec)
    return None


# --------------------------------------------------------------------------- fibres
def _y_coefficients(G) -> list:
    """``G(x, y)`` as integer polynomials in ``x``, one per power of ``y`` (lowest first)."""
    d = G.to_dict()
    den = 1
    for v in d.values():
        den = den * int(v.q) // math.gcd(den, int(v.q))
    ny = int(max(m[1] for m in d)) + 1
    nx = int(max(m[0] for m in d)) + 1
    rows = [[0] * nx for _ in range(ny)]
    for m, v in d.items():
        rows[int(m[1])][int(m[0])] = int(v.p) * (den // int(v.q))
    return [fmpz_poly(r) for r in rows]


def _sylvester_rows(a: list, b: list, j: int, zero=None):
    """Rows of the ``j``-th Sylvester submatrix of the polynomials ``a``, ``b`` (coefficient
    lists, lowest first; highest power in the first column): ``n - j`` shifts of ``a`` and
    ``m - j`` of ``b``, ``m + n - j`` columns; ``zero`` fills the rest (default the ball 0).
    Returns ``(rows, ncol)``."""
    m, n = len(a) - 1, len(b) - 1
    ncol = m + n - j
    zero = arb(0) if zero is None else zero
    rows = []
    for poly, shifts in ((a, n - j), (b, m - j)):
        for k in range(shifts - 1, -1, -1):
            r = [zero] * ncol
            for p_, c in enumerate(poly):
                r[ncol - 1 - (p_ + k)] = c
            rows.append(r)
    return rows, ncol


def _subresultant(a: list, b: list, j: int) -> list:
    """Coefficients (highest first, ``y^j`` to ``y^0``) of the ``j``-th subresultant of the ball
    polynomials ``a``, ``b`` (lowest first), as determinants of Sylvester submatrices."""
    rows, ncol = _sylvester_rows(a, b, j)
    nr = len(rows)
    base = list(range(nr - 1))
    out = []
    for t in range(j, -1, -1):
        col = ncol - 1 - t
        out.append(arb_mat([[rows[i][c] for c in base + [col]] for i in range(nr)]).det())
    return out


def _accurate(Y: arb) -> bool:
    """A fibre coordinate accurate enough to start the classification from (relative radius
    at most ``1e-20``)."""
    return Y.is_finite() and float(Y.rad()) <= 1e-20 * (1 + abs(float(Y.mid())))


def _unique_y(a: list, b: list):
    """The common root of the ball polynomials ``a``, ``b`` (lowest first) when their first
    subresultant's leading coefficient excludes zero, else ``None``.

    ``S_1(y) = det [M | c_1 y + c_0]`` with ``M`` the first ``n - 1`` columns of the Sylvester
    submatrix, so its root makes ``c_1 y + c_0`` a combination of ``M``'s columns: ``y`` is the last
    unknown of ``[M | c_1] z = -c_0`` (one solve; the matrix is regular exactly when
    ``psc_1 != 0``).

    The solve is done by plain ball LU (a fifth of the cost of the preconditioned solve). When it
    succeeds, every matrix in the ball is regular, so its enclosure ``Y`` holds the unique common
    root; the enclosure is then narrowed by the interval Newton operator on ``a`` (or ``b``;
    :func:`_refine`): where the derivative excludes zero on ``Y`` the polynomial has a single root
    in ``Y``, which is therefore the common one. If that does not reach :func:`_accurate`, the
    preconditioned solve (whose enclosure is the tighter) is tried. If LU cannot show the matrix
    regular, ``None``: the caller tries again with more bits (on the sections of the benchmarks
    the preconditioned solve reached the accuracy at the same precision in 1 of 400 such cases)."""
    rows, ncol = _sylvester_rows(a, b, 1)
    nr = len(rows)
    M = arb_mat([[rows[i][c] for c in range(nr - 1)] + [rows[i][ncol - 2]] for i in range(nr)])
    rhs = arb_mat([[-rows[i][ncol - 1]] for i in range(nr)])
    y = M.solve(rhs, nonstop=True, algorithm="lu")[nr - 1, 0]
    if not y.is_finite():
        return None
    for p in (a, b):
        Y = _refine(arb_poly(p), y, ctx.prec)
        if _accurate(Y):
            return Y
    try:
        z = M.solve(rhs, nonstop=True)
    except (ZeroDivisionError, ValueError):
        return None
    y = z[nr - 1, 0]
    return y if y.is_finite() else None


def _drop_vanishing_top(coeffs: list, factor: fmpz_poly) -> list:
    """The coefficients in ``y`` with the leading ones that vanish at every root of ``factor``
    (exactly: ``factor`` divides them) removed."""
    out = list(coeffs)
    while len(out) > 1:
        top = out[-1]
        if top.is_zero() or (top % factor).is_zero():
            out.pop()
        else:
            break
    return out


@dataclass
class Accounted:
    """How one candidate (a real root of ``E``, or a point on a line at infinity) was accounted for."""

    where: str            # "x = ..." or "phi = pi, theta = ..." ...
    outcome: str          # "cusp", "extraneous: ...", "complex points only", "no finite point", "not certified: ..."
    certified: bool
    factor_degree: int = 0
    multiplicity: int = 0
    cusp: object = None   # the certified cusp record (dict), for outcome "cusp"

    def as_dict(self) -> dict:
        out = {"where": self.where, "outcome": self.outcome, "certified": self.certified}
        if self.factor_degree:
            out["factor_degree"], out["multiplicity"] = self.factor_degree, self.multiplicity
        return out


@dataclass
class Certificate:
    """The certificate of one section (see the module docstring)."""

    certified: bool
    reason: str
    cusps: list                      # dicts: phi, theta, r2, r3 (floats), branch, box
    accounted: list = field(default_factory=list)
    precision: int = 0

    def as_dict(self) -> dict:
        counts: dict = {}
        for a in self.accounted:
            counts[a.outcome] = counts.get(a.outcome, 0) + 1
        return {"certified": self.certified, "reason": self.reason, "candidates": len(self.accounted),
                "outcomes": counts, "max_precision_bits": self.precision}


# --------------------------------------------------------------------------- the section
def _q(v) -> fmpq:
    import sympy as sp

    r = sp.Rational(v) if not isinstance(v, Fraction) else sp.Rational(v.numerator, v.denominator)
    return fmpq(int(r.p), int(r.q))


class _Geometry:
    """The design's exact dimensions as ``fmpq`` and the positions of the legs' points as balls."""

    def __init__(self, design, rho1_exact: Fraction, scale):
        import sympy as sp

        from .design import exact_number

        p = design.param_symbol
        sub = {p: sp.Rational(repr(float(design.param_value)))}
        ev = lambda e: _q(exact_number(e.xreplace(sub)) if getattr(e, "free_symbols", None) else e)  # noqa: E731
        self.kinds = design.kinds
        self.base = [[ev(e) for e in row] for row in design.sym["base"]]
        self.b = [[ev(e) for e in row] for row in design.sym["b"]]
        self.link = [ev(e) for e in design.sym["link"]]
        self.ku = []  # k u (rational), k = scale of the input (rho = k r)
        self.ksign = []
        for i in range(3):
            if design.kinds[i] == "PRR":
                ux, uy = design.sym["u"][i]
                k = exact_number(1 / ux) if ux != 0 else exact_number(1 / uy)
                self.ku.append((_q(exact_number(ux * k)), _q(exact_number(uy * k))))
                self.ksign.append(1 if k > 0 else -1)
            else:
                self.ku.append((fmpq(0), fmpq(0)))
                self.ksign.append(1)
        self.rho1 = fmpq(rho1_exact.numerator, rho1_exact.denominator)
        self.scale = scale
        self.crank = [ev(e) for e in design.sym["crank"]]
        self.r1 = None  # RRR leg 1: tan(rho1/2), exact

    def points(self, phi: arb, theta: arb, r: dict):
        """``B_i`` and ``d_i = B_i - a_i`` (balls) for inputs ``r`` (generator index -> ball)."""
        c, s = phi.cos(), phi.sin()
        ct, st = theta.cos(), theta.sin()
        if self.kinds[0] == "RPR":
            a1 = (arb(self.base[0][0]), arb(self.base[0][1]))
            rad = arb(self.rho1)
        elif self.kinds[0] == "RRR":
            u = arb(self.r1)
            c1, s1 = (1 - u * u) / (1 + u * u), 2 * u / (1 + u * u)
            a1 = (arb(self.base[0][0]) + arb(self.crank[0]) * c1, arb(self.base[0][1]) + arb(self.crank[0]) * s1)
            rad = arb(self.link[0])
        else:
            a1 = (arb(self.base[0][0]) + arb(self.r1) * arb(self.ku[0][0]),  # r1 = rho1 / k
                  arb(self.base[0][1]) + arb(self.r1) * arb(self.ku[0][1]))
            rad = arb(self.link[0])
        B1 = (a1[0] + rad * c, a1[1] + rad * s)
        out = []
        for i in (1, 2):
            ex, ey = arb(self.b[i][0] - self.b[0][0]), arb(self.b[i][1] - self.b[0][1])
            B = (B1[0] + ct * ex - st * ey, B1[1] + st * ex + ct * ey)
            a = [arb(self.base[i][0]), arb(self.base[i][1])]
            if self.kinds[i] == "PRR":
                ri = r[4 + i]
                a = [a[0] + ri * arb(self.ku[i][0]), a[1] + ri * arb(self.ku[i][1])]
            elif self.kinds[i] == "RRR":
                q = self.crank_direction(i, B, r[4 + i])
                a = [a[0] + arb(self.crank[i]) * q[0], a[1] + arb(self.crank[i]) * q[1]]
            out.append((B, (B[0] - a[0], B[1] - a[1])))
        return out

    def z1sq(self) -> arb:
        """``(1 + r1^2)^2`` for an RRR leg 1 (the across generators are ``Z^2 w_perp . q``), else 1."""
        if self.kinds[0] != "RRR":
            return arb(1)
        u = arb(self.r1)
        return (1 + u * u) ** 2

    def crank_direction(self, i, B, r):
        """``q = (cos rho, sin rho) = (kappa w + r w_perp)/|w|^2`` of RRR leg ``i`` (balls), ``r``
        the generator (``Z^2`` times the across coordinate)."""
        r = r / self.z1sq()
        w = (B[0] - arb(self.base[i][0]), B[1] - arb(self.base[i][1]))
        nw = w[0] * w[0] + w[1] * w[1]
        l1, L = arb(self.crank[i]), arb(self.link[i])
        kappa = (nw + l1 * l1 - L * L) / (2 * l1)
        return ((kappa * w[0] - r * w[1]) / nw, (kappa * w[1] + r * w[0]) / nw)


def _contains_zero(a: arb) -> bool:
    return a.contains(0)


class _Section:
    """Everything the certificate of one section needs, built from the exact elimination."""

    def __init__(self, design, elim, sysm):
        vals = elim.vals
        self.design, self.elim = design, elim
        # the chart's angles: phi = phi' + offset[0], theta = theta' + offset[1]; every polynomial
        # here is in the chart's angles, the geometry and the inverse kinematics in the true ones
        self.offset = (elim.chart[0] * math.pi / 2, elim.chart[1] * math.pi / 2)
        rot = lambda poly: rotate_chart(poly.subs(vals), *elim.chart)  # noqa: E731
        self.S, self.C = rot(sysm.S), rot(sysm.C)
        self.F = {j: rot(f) for j, f in sysm.F.items()}  # 1 -> leg 2, 2 -> leg 3
        self.N = [rot(n) for n in sysm.N]
        self._ball_S, self._ball_C = TrigPoly(self.S), TrigPoly(self.C)  # evaluated at balls
        self._ball_N = [TrigPoly(n) for n in self.N]
        self.prr = [design.kinds[i] == "PRR" for i in (1, 2)]
        unk = ["phi", "theta"] + [f"r{i + 2}" for i, p in enumerate(self.prr) if p]
        polys = [self.S, self.C] + [self.F[j] for j in (1, 2) if j in self.F]
        self.cusp_system = Square(polys, unk)
        self.cusp_unknowns = unk
        scale = float(design.size + abs(float(elim.rho1)))
        self.len_scale = scale
        self.scales = [1.0, 1.0] + [scale / abs(k) for k, p in zip(sysm.scale[1:], self.prr) if p]
        self.kscale = sysm.scale
        # the square systems of the extraneous points (see the module docstring)
        self.degenerate = []
        a = ["phi", "theta"]
        if self.prr[0]:
            self.degenerate.append(("vanishing row of N (leg 2)", Square([self.N[0], self.N[1], self.F[1]], a + ["r2"])))
        else:
            self.degenerate.append(("vanishing row of N (leg 2)", Square([self.N[0], self.N[1]], a)))
        st = list(elim.stages)
        for k, stage in enumerate(st):
            others = [s_ for s_ in st[k + 1:]]
            polys = [stage["A0"], stage["A1"]]
            unknowns = list(a)
            for o in others:
                j = o["var"] - 4  # 1 for r2, 2 for r3
                polys.append(self.F[j])
                unknowns.append(f"r{j + 1}")
            leg = stage["leg"]
            self.degenerate.append((f"input of leg {leg} undetermined (A0 = A1 = 0)", Square(polys, unknowns)))
        self.geometry = _Geometry(design, elim.rho1, sysm.scale)
        self.geometry.r1 = elim.vals["r1"]
        self.input_kind = sysm.input_kind
        self.C1, self.C2 = _y_coefficients(elim.G1), _y_coefficients(elim.G2)
        self._inputs_at = None  # the last point's branch inputs (see _branch_inputs)

    # -- starting points for the square systems: the inputs of the PRR legs from the inverse kinematics
    def _true(self, phi, theta):
        """Chart angles -> the section's angles (floats or balls)."""
        if isinstance(phi, arb):
            return phi + arb.pi() * self.elim.chart[0] / 2, theta + arb.pi() * self.elim.chart[1] / 2
        return phi + self.offset[0], theta + self.offset[1]

    def _branch_inputs(self, phi: float, theta: float) -> list:
        """``(branch, {"r2": .., "r3": ..})`` for every inverse kinematics branch at the chart angles;
        the last point's are kept, as every square system of one candidate starts from them."""
        if self._inputs_at is not None and self._inputs_at[0] == (phi, theta):
            return self._inputs_at[1]
        out = []
        tphi, ttheta = self._true(phi, theta)
        for br in branches(self.design):
            r2, r3 = section_map(self.design, float(self.elim.rho1), tphi, ttheta, br)
            out.append((br, {"r2": self._r_of_rho(1, float(r2), tphi, ttheta),
                             "r3": self._r_of_rho(2, float(r3), tphi, ttheta)}))
        self._inputs_at = ((phi, theta), out)
        return out

    def _starts(self, phi: float, theta: float, unknowns):
        starts = []
        for br, r in self._branch_inputs(phi, theta):
            z = [phi, theta] + [r[u] for u in unknowns[2:]]
            if all(np.isfinite(z)):
                starts.append((br, z))
        uniq = []
        for br, z in starts:  # np.allclose's test, written out (it is called for every start)
            if not any(all(abs(a - b) <= 1e-8 + 1e-5 * abs(b) for a, b in zip(z, w)) for _, w in uniq):
                uniq.append((br, z))
        return uniq or [(None, [phi, theta] + [0.0] * (len(unknowns) - 2))]

    def _r_of_rho(self, i: int, rho: float, phi: float, theta: float) -> float:
        """The generator ``r_i`` of leg ``i``'s input ``rho`` at the section's angles (floats)."""
        if self.input_kind[i] != "across":
            return rho / self.kscale[i]
        X = section_pose(self.design, float(self.elim.rho1), phi, theta)
        w = kin.platform_points(self.design, X)[i] - self.design.base[i]
        return float(-w[1] * math.cos(rho) + w[0] * math.sin(rho)) * float(self.geometry.z1sq().mid())

    def _cusp_conditions(self, box) -> tuple[bool, str, str]:
        """On the whole box: no vanishing row of N, RPR lengths positive, PRR working modes fixed.
        Returns (ok, reason, branch label)."""
        with _Prec(box.prec):
            z = [box.ball(k) for k in range(len(self.cusp_unknowns))]
            vals = self.cusp_system._vals(z)
            for i in range(2):
                n1, n2 = self._ball_N[2 * i](vals), self._ball_N[2 * i + 1](vals)
                if _contains_zero(n1 * n1 + n2 * n2):
                    return False, f"a row of N (leg {i + 2}) not separated from zero", ""
            r = {k: z[idx] for idx, k in enumerate(self.cusp_unknowns) if k.startswith("r")}
            rgen = {5: r.get("r2"), 6: r.get("r3")}
            pts = self.geometry.points(*self._true(z[0], z[1]), rgen)
            label = ""
            for i, (B, d) in zip((1, 2), pts):
                if self.design.kinds[i] == "RPR":
                    if _contains_zero(d[0] * d[0] + d[1] * d[1]):
                        return False, f"leg {i + 1}'s length not separated from zero", ""
                elif self.design.kinds[i] == "RRR":
                    q = self.geometry.crank_direction(i, B, rgen[4 + i])
                    j = -d[0] * q[1] + d[1] * q[0]  # d . q_perp; J_IKP = -2 l d . q_perp
                    if _contains_zero(j):
                        return False, f"leg {i + 1} at its reach boundary (J_IKP not separated from zero)", ""
                    label += "+" if -(1 if j > 0 else -1) > 0 else "-"
                else:
                    ku = self.geometry.ku[i]
                    j = d[0] * arb(ku[0]) + d[1] * arb(ku[1])
                    if _contains_zero(j):
                        return False, f"leg {i + 1} at its reach boundary (J_IKP not separated from zero)", ""
                    # J_IKP entry -2 d.u; the working mode is its sign
                    sign = (1 if j > 0 else -1) * self.geometry.ksign[i]
                    label += "+" if -sign > 0 else "-"
            return True, "", label

    def excludes_cusp(self, Phi: arb, Theta: arb) -> bool:
        """No cusp has its ``(phi, theta)`` in the box ``Phi x Theta``: for every real working mode of
        the PRR legs (their inputs enclosed by the inverse kinematics on the box; none where a leg
        cannot reach) one of ``S``, ``C`` excludes zero on the box."""
        import itertools

        g = self.geometry
        pts = g.points(*self._true(Phi, Theta), {5: arb(0), 6: arb(0)})  # B_i do not depend on the inputs
        choices = []
        for i, (B, _d) in zip((1, 2), pts):
            if self.design.kinds[i] == "RRR":
                w = (B[0] - arb(g.base[i][0]), B[1] - arb(g.base[i][1]))
                nw = w[0] * w[0] + w[1] * w[1]
                l1, L = arb(g.crank[i]), arb(g.link[i])
                kappa = (nw + l1 * l1 - L * L) / (2 * l1)
                disc = nw - kappa * kappa
                if disc < 0:
                    choices.append([])
                    continue
                root = disc.nonnegative_part().sqrt() * g.z1sq()
                choices.append([root, -root])
                continue
            if self.design.kinds[i] != "PRR":
                choices.append([None])
                continue
            ku = (arb(g.ku[i][0]), arb(g.ku[i][1]))
            nrm = (ku[0] * ku[0] + ku[1] * ku[1]).sqrt()
            w = (B[0] - arb(g.base[i][0]), B[1] - arb(g.base[i][1]))
            along = (w[0] * ku[0] + w[1] * ku[1]) / nrm
            across = (-w[0] * ku[1] + w[1] * ku[0]) / nrm
            disc = arb(g.link[i]) ** 2 - across * across
            if disc < 0:
                choices.append([])  # the leg cannot reach anywhere on the box: no real input
                continue
            root = disc.nonnegative_part().sqrt()  # an enclosure of the real roots' half-distance
            k = arb(self.kscale[i])  # rho = k r
            choices.append([(along + root) / k, (along - root) / k])
        for combo in itertools.product(*choices):
            z = [Phi, Theta] + [r for r in combo if r is not None]
            vals = self.cusp_system._vals(z)
            S, C = self._ball_S(vals), self._ball_C(vals)
            if _contains_zero(S) and _contains_zero(C):
                return False
        return True

    def _screened(self, system, phi, theta, limit=1e-6):
        """Starts (inverse kinematics branches) where ``system`` nearly vanishes, polished."""
        out = []
        L = self.len_scale
        for br, z0 in self._starts(phi, theta, system.unknowns):
            if system.residual(z0, L) <= limit:
                z1 = system.newton_floats(z0)
                if np.all(np.isfinite(z1)) and system.residual(z1, L) <= 1e-9 and np.max(np.abs(z1[:2] - z0[:2])) < 1e-6:
                    out.append((br, z1))
        return out

    def classify(self, phi: float, theta: float, exclusive, exact=None, fibre_box=None) -> tuple[str, bool, object]:
        """Outcome of the common point near ``(phi, theta)``; ``exclusive(box)`` checks that the box's
        projection holds this candidate and no other; ``exact()``, if given, tries the exact tests."""
        degenerate_why = "no isolated zero of the defining conditions"
        for br, z0 in self._screened(self.cusp_system, phi, theta):
            box = krawczyk(self.cusp_system, z0, self.scales)
            if box is None or not exclusive(box):
                continue
            ok, why, label = self._cusp_conditions(box)
            if ok:
                zf = box.floats()
                tphi, ttheta = self._true(zf[0], zf[1])
                vals, _m = self.cusp_system._all_floats(zf, self.len_scale)
                n = len(self.cusp_unknowns)
                J = vals[n:].reshape(n, n) * np.asarray(self.scales)[None, :]
                J = J / np.maximum(np.max(np.abs(J), 1, keepdims=True), 1e-300)
                return "cusp", True, {"phi": tphi, "theta": ttheta, "box": box, "branch": label,
                                      "residual": self.cusp_system.residual(zf, self.len_scale),
                                      "cond": float(np.linalg.cond(J)),
                                      "r": {u: v for u, v in zip(self.cusp_unknowns[2:], zf[2:])}}
            # a zero of the defining conditions that is not a cusp (zero-length leg, reach boundary,
            # vanishing row): the extraneous systems below, else report why
            degenerate_why = why
            break
        for name, system in self.degenerate:
            scales = [1.0, 1.0] + [self.len_scale] * (len(system.unknowns) - 2)
            for _, z0 in self._screened(system, phi, theta):
                box = krawczyk(system, z0, scales, precisions=PRECISIONS[:3])
                if box is not None and exclusive(box):
                    return f"extraneous: {name}", True, None
        if exact is not None:
            ok, outcome = exact()
            if ok:
                return outcome, True, None
        if fibre_box is not None:
            Phi, Theta = fibre_box
            with _Prec(PRECISIONS[1]):
                if self.excludes_cusp(Phi, Theta):
                    return "no cusp (the defining conditions exclude zero on the point's box)", True, None
        tphi, ttheta = self._true(phi, theta)
        for sphi, stheta, label in getattr(self, "special", ()):
            d = max(abs(math.remainder(tphi - sphi, 2 * math.pi)), abs(math.remainder(ttheta - stheta, 2 * math.pi)))
            if d < 1e-8:
                return label, True, None
        return f"not certified: {degenerate_why}", False, None


def _root_balls(elim, prec: int):
    """Every real root of ``E`` as a ball refined to ``prec`` bits (from the elimination's isolating
    balls), with its factor and multiplicity."""
    out = []
    with _Prec(prec):
        for X, k in elim.root_balls:
            f, m = elim.factor_polys[k]
            out.append((_refine(f, X, prec), f, m))
    return out


def certify_section(design, elim, sysm, special=()) -> Certificate:
    """The certificate of the section of ``elim`` (see the module docstring).

    ``special``: known points of the section that solve the defining conditions without being
    cusps, as ``(phi, theta, label)`` (the configurations where four assembly modes meet, for
    analytic designs, :func:`cuspidal.analytic.four_mode_points`): a candidate whose fibre point is
    within ``1e-8`` of one, and whose root no other root of ``E`` approaches, is accounted for as it.
    """
    sec = _Section(design, elim, sysm)
    sec.special = list(special)
    cusps, accounted, top = [], [], PRECISIONS[0]
    roots = _root_balls(elim, 2 * PRECISIONS[0])
    fibre_y = {}  # index of root -> y balls of its finite common points (for the checks of the lines)

    def exclusive_for(index):
        def check(box):
            with _Prec(box.prec):
                X = (box.ball(0) / 2).tan()
                if not X.is_finite() or not X.overlaps(roots[index][0]):
                    return False
                return all(not X.overlaps(r) for k, (r, _, _) in enumerate(roots) if k != index)
        return check

    for idx, (X, f, mult) in enumerate(roots):
        where = (f"x = tan(phi/2) = {float(X.mid()):.12g}" if elim.chart == (0, 0) else
                 f"x = tan((phi - {elim.chart[0]} pi/2)/2) = {float(X.mid()):.12g}")
        entry = None
        if f.degree() == 1:  # a rational root: the fibre exactly
            entry = _rational_fibre(sec, X, f, mult, where, exclusive_for(idx), cusps, fibre_y, idx)
        else:
            for prec in PRECISIONS:
                with _Prec(prec):
                    Xp = _refine(f, X, prec)
                    a = _drop_vanishing_top([c for c in sec.C1], f)
                    b = _drop_vanishing_top([c for c in sec.C2], f)
                    A = [c(Xp) for c in a]
                    B = [c(Xp) for c in b]
                    if len(A) < 2 or len(B) < 2:
                        entry = Accounted(where, "no finite point (a condition is constant in y)", True, f.degree(), mult)
                        break
                    if len(A) < len(sec.C1) and len(B) < len(sec.C2):
                        # both leading coefficients vanish at the root: E vanishes there because of a
                        # common point at theta = pi; a finite one exists only if the resultant of the
                        # reduced pair vanishes too
                        res0 = _subresultant(A, B, 0)[0]
                        if not _contains_zero(res0):
                            fibre_y[idx] = []
                            entry = Accounted(where, "no finite point (its common point lies at theta = pi, "
                                              "among the line candidates)", True, f.degree(), mult)
                            break
                    Y = _unique_y(A, B)
                    if Y is None:
                        continue
                    if not _accurate(Y):
                        continue  # not accurate enough to start from: more bits
                    fibre_y[idx] = [Y]
                top = max(top, prec)
                phi, theta = 2 * math.atan(float(Xp.mid())), 2 * math.atan(float(Y.mid()))
                with _Prec(prec):
                    box = (2 * Xp.atan(), 2 * Y.atan())
                outcome, ok, cusp = sec.classify(phi, theta, exclusive_for(idx), fibre_box=box)
                entry = Accounted(where, outcome, ok, f.degree(), mult, cusp)
                break
            if entry is None:
                entry = _clustered_fibre(sec, f, X, where, mult, fibre_y, idx)
            if entry is None or not entry.certified:
                exact = _exact_fibre(sec, f, where, mult, exclusive_for(idx))
                if exact is not None:
                    entry = exact
            if entry is None:
                entry = Accounted(where, "not certified: several common points above this root (psc_1 not "
                                  "separated from zero)", False, f.degree(), mult)
        accounted.append(entry)
        if entry.cusp is not None:
            cusps.append(entry.cusp)
    # points at infinity: phi = pi or theta = pi, from the exact gcd of the restrictions
    for fixed, gl in elim.lines:
        if gl.degree() < 1:
            continue
        z = gl.numer() if isinstance(gl, flint.fmpq_poly) else gl
        with _Prec(2 * PRECISIONS[0]):
            line_roots = [r.real for r, _m in z.complex_roots() if r.imag.is_zero()]
        for own, t in enumerate(line_roots):
            other = 2 * math.atan(float(t.mid()))
            phi, theta = (math.pi, other) if fixed == "phi" else (other, math.pi)
            where = f"{fixed} = pi, {'theta' if fixed == 'phi' else 'phi'} = {other:.12g}"
            outcome, ok, cusp = sec.classify(phi, theta, _line_check(fixed, roots, fibre_y, own, line_roots))
            accounted.append(Accounted(where, outcome, ok, cusp=cusp))
            if cusp is not None:
                cusps.append(cusp)
    if elim.corner:
        outcome, ok, cusp = sec.classify(math.pi, math.pi, _line_check("both", roots, fibre_y, 0, []))
        accounted.append(Accounted("phi = theta = pi", outcome, ok, cusp=cusp))
        if cusp is not None:
            cusps.append(cusp)
    bad = [a for a in accounted if not a.certified]
    if bad:
        kinds: dict = {}
        for a in bad:
            kinds[a.outcome] = kinds.get(a.outcome, 0) + 1
        reason = (f"{len(bad)} of {len(accounted)} candidates not accounted for: "
                  + "; ".join(f"{v} x {k.removeprefix('not certified: ')}" for k, v in kinds.items()))
    else:
        reason = (f"all {len(roots)} real roots of the eliminant (isolated exactly) and {len(accounted) - len(roots)} "
                  "candidates on the lines at infinity accounted for; each cusp the unique zero of the defining "
                  "conditions in its box (Krawczyk), with no vanishing row of N, positive RPR lengths and fixed "
                  "PRR working modes on the box")
    return Certificate(not bad, reason, cusps, accounted, top)


def _clustered_fibre(sec, f, X, where, mult, fibre_y, idx) -> Accounted | None:
    """Above a root where ``psc_1`` is not separated from zero: the first subresultant ``S_j`` whose
    leading coefficient is, a multiple of the gcd (every subresultant lies in the ideal of the two
    polynomials), so every common point is among its roots; if they all lie in one small disk
    (Fujiwara's bound around their mean) and no cusp has its angles in the resulting box
    (:meth:`_Section.excludes_cusp`), the root carries no cusp."""
    for prec in PRECISIONS[1:]:
        with _Prec(prec):
            Xp = _refine(f, X, prec)
            A = [c(Xp) for c in _drop_vanishing_top(sec.C1, f)]
            B = [c(Xp) for c in _drop_vanishing_top(sec.C2, f)]
            for j in range(2, min(len(A), len(B)) - 1):
                sj = _subresultant(A, B, j)
                if not _contains_zero(sj[0]):
                    break
            else:
                continue
            lead = sj[0]
            mono = [c / lead for c in sj]  # highest first, mono[0] = 1
            centre = arb((-mono[1] / j).mid())
            n = j
            low = mono[::-1]
            shifted = []  # the coefficients of the polynomial in (y - centre)
            for k in range(n + 1):
                acc = arb(0)
                for m in range(k, n + 1):
                    acc += low[m] * arb(math.comb(m, k)) * centre ** (m - k)
                shifted.append(acc)
            R = 0.0
            lead_low = float(abs(shifted[n]).lower())
            if not lead_low > 0:
                continue
            for k in range(n):  # Fujiwara: every root within 2 max |a_k / a_n|^(1/(n-k)); 1 % margin for rounding
                bound = float(abs(shifted[k]).upper()) / lead_low
                R = max(R, 2.02 * bound ** (1.0 / (n - k)))
            if not math.isfinite(R) or R > 1e-12 * (1 + abs(float(centre.mid()))):
                continue
            Y = arb(centre.mid(), R)
            fibre_y[idx] = [Y]
            if sec.excludes_cusp(2 * Xp.atan(), 2 * Y.atan()):
                return Accounted(where, f"no cusp ({j} common points within {R:.1e} of one another; the defining "
                                        "conditions exclude zero on their box)", True, f.degree(), mult)
    return None


def _refine(f: fmpz_poly | arb_poly, X: arb, prec: int) -> arb:
    """The simple real root of ``f`` (exact, or with ball coefficients) in the ball ``X``, refined to ``prec`` bits by the
    interval Newton operator ``N(Y) = m - f(m)/f'(Y)``: ``N(Y)`` holds the root whenever ``Y``
    does, and ``N(Y) & Y`` shrinks quadratically to the working precision (called at it)."""
    df = f.derivative()
    Y = X
    stalls = 0
    for _ in range(200):
        d = df(Y)
        if _contains_zero(d):
            break
        m = arb(Y.mid())
        N = m - f(m) / d
        if not N.overlaps(Y):
            break
        Z = N.intersection(Y)
        stalls = stalls + 1 if float(Z.rad()) >= 0.9 * float(Y.rad()) else 0
        Y = Z
        if stalls >= 3 or float(Y.rad()) <= 2.0 ** (-prec + 4) * abs(float(Y.mid())):
            break
    return Y


def _line_check(fixed, roots, fibre_y, own, line_roots):
    """The box of a point at infinity holds exactly this line point and no finite common point:
    its other angle's half-angle tangent meets only this root (``own``) of the line's exact gcd
    (``line_roots``); for ``phi = pi`` every real root of ``E`` is smaller than ``|tan(phi/2)|`` on
    the box; for ``theta = pi`` every finite fibre point above a root in the box's ``x`` range is
    smaller than ``|tan(theta/2)|``."""
    def lower_tan(half: arb) -> arb:  # a lower bound of |tan| on the ball, as a ball
        c = abs(half.cos())
        s_ = abs(half.sin())
        cu = arb(c.upper())
        return arb(s_.lower()) / cu if cu > 0 else arb("inf")

    def check(box):
        with _Prec(box.prec):
            Phi, Theta = box.ball(0), box.ball(1)
            if fixed in ("phi", "theta"):
                T = (Theta / 2).tan() if fixed == "phi" else (Phi / 2).tan()
                if not T.is_finite() or not T.overlaps(line_roots[own]):
                    return False
                if any(T.overlaps(r) for k, r in enumerate(line_roots) if k != own):
                    return False
            if fixed in ("phi", "both"):
                bound = lower_tan(Phi / 2)
                if not all(abs(r) < bound for r, _, _ in roots):
                    return False
            if fixed in ("theta", "both"):
                bound = lower_tan(Theta / 2)
                X = (Phi / 2).tan() if fixed == "theta" else None
                for k, (r, _, _) in enumerate(roots):
                    if X is not None and not X.overlaps(r):
                        continue
                    Ys = fibre_y.get(k)
                    if Ys is None or not all(abs(Y) < bound for Y in Ys):
                        return False
            return True
    return check


def _rational_fibre(sec, X, f, mult, where, exclusive, cusps, fibre_y, idx) -> Accounted:
    """The fibre above a rational root ``x = q`` exactly: the gcd of ``G_1(q, y)`` and ``G_2(q, y)``
    over Q, its real roots isolated exactly, each classified."""
    c0, c1 = f.coeffs()[0], f.coeffs()[1]
    q = fmpq(-int(c0), int(c1))
    def at(coeffs):
        return flint.fmpq_poly([c(q) for c in coeffs])
    g1, g2 = at(sec.C1), at(sec.C2)
    g = g1.gcd(g2) if not (g1.is_zero() or g2.is_zero()) else (g2 if g1.is_zero() else g1)
    fibre_y[idx] = []
    if g.degree() < 1:
        return Accounted(where, "no finite point (its common point lies at theta = pi)", True, 1, mult)
    outcomes = []
    with _Prec(2 * PRECISIONS[0]):
        real = [r.real for r, _m in g.numer().complex_roots() if r.imag.is_zero()]
    fibre_y[idx] = list(real)
    if not real:
        return Accounted(where, "complex points only", True, 1, mult)
    found = None
    for Y in real:
        phi, theta = 2 * math.atan(float(q)), 2 * math.atan(float(Y.mid()))
        outcome, ok, cusp = sec.classify(phi, theta, exclusive)
        if not ok:
            ys = [h for h, _m in g.factor()[1] if h.degree() == 1]
            ys = [-h.coeffs()[0] / h.coeffs()[1] for h in ys]
            ys = [v for v in ys if Y.contains(arb(v))]
            if ys:
                ok, outcome = _exact_point(sec, _NF(f), _NF(f)(ys[0]))
        outcomes.append((outcome, ok))
        if cusp is not None:
            cusps.append(cusp)
            found = cusp
    good = all(o for _, o in outcomes)
    text = "; ".join(sorted({o for o, _ in outcomes}))
    entry = Accounted(where, text if len(outcomes) == 1 else f"{len(outcomes)} points: {text}", good, 1, mult)
    if found is not None and len(outcomes) == 1:
        cusps.pop()
        entry.cusp = found
    return entry


class _NF:
    """The number field Q[x]/(f) of an irreducible factor ``f`` of ``E`` (``x`` its root): elements
    are rational polynomials of degree below ``deg f``; a rational root gives Q itself."""

    def __init__(self, f):
        self.f = flint.fmpq_poly(f.coeffs()) if isinstance(f, fmpz_poly) else f

    def __call__(self, v) -> flint.fmpq_poly:
        return flint.fmpq_poly([v]) if not isinstance(v, flint.fmpq_poly) else v % self.f

    def mul(self, a, b):
        return (a * b) % self.f

    def inv(self, a):
        g, s_, _t = a.xgcd(self.f)
        if g.is_zero() or g.degree() > 0:
            raise ZeroDivisionError("not invertible in the number field")
        return (s_ * (1 / g.coeffs()[0])) % self.f

    def div(self, a, b):
        return self.mul(a, self.inv(b))

    @property
    def x(self):
        return flint.fmpq_poly([0, 1]) % self.f


def _nf_det(nf, M) -> flint.fmpq_poly:
    """Determinant of a square matrix of number-field elements (Gaussian elimination in the field)."""
    M = [list(r) for r in M]
    n = len(M)
    det = nf(fmpq(1))
    for c in range(n):
        piv = next((r for r in range(c, n) if not M[r][c].is_zero()), None)
        if piv is None:
            return nf(fmpq(0))
        if piv != c:
            M[c], M[piv] = M[piv], M[c]
            det = -det
        det = nf.mul(det, M[c][c])
        inv = nf.inv(M[c][c])
        for r in range(c + 1, n):
            if M[r][c].is_zero():
                continue
            k = nf.mul(M[r][c], inv)
            for cc in range(c, n):
                M[r][cc] = (M[r][cc] - nf.mul(k, M[c][cc])) % nf.f
    return det


def _nf_subresultant(nf, a, b, j) -> list:
    """:func:`_subresultant` with exact number-field entries."""
    rows, ncol = _sylvester_rows(a, b, j, zero=nf(fmpq(0)))
    nr = len(rows)
    base = list(range(nr - 1))
    return [_nf_det(nf, [[rows[i][c] for c in base + [ncol - 1 - t]] for i in range(nr)]) for t in range(j, -1, -1)]


def _nf_poly_at(nf, poly, point: dict) -> dict:
    """A trigonometric polynomial at the exact point (``cp, sp, ct, st`` number-field elements),
    as ``{(e_r2, e_r3): element}`` (the inputs left symbolic)."""
    idx = {"cp": 0, "sp": 1, "ct": 2, "st": 3}
    pw: dict = {}

    def power(k, e):
        if (k, e) not in pw:
            pw[(k, e)] = nf(fmpq(1)) if e == 0 else nf.mul(power(k, e - 1), point[k])
        return pw[(k, e)]

    out: dict = {}
    for m, c in poly.to_dict().items():
        t = nf(c)
        for name, k in idx.items():
            if int(m[k]):
                t = nf.mul(t, power(name, int(m[k])))
        key = (int(m[5]), int(m[6]))
        out[key] = (out.get(key, nf(fmpq(0))) + t) % nf.f
    return {k: v for k, v in out.items() if not v.is_zero()}


def _nf_common_root(nf, polys: list, F: dict, gen: int) -> bool:
    """Do the polynomials (dicts in one input) and the monic quadratic ``F`` share a root?"""
    def coeffs(d):
        n = max((k[gen - 5] for k in d), default=0)
        c = [nf(fmpq(0))] * (n + 1)
        for k, v in d.items():
            if k[1 - (gen - 5)]:
                raise ValueError("not univariate in the input")
            c[k[gen - 5]] = v
        return c
    Fc = coeffs(F)
    Q, P = Fc[0], Fc[1]

    def reduce(c):  # modulo r^2 + P r + Q
        c = list(c)
        while len(c) > 2:
            top = c.pop()
            c[-1] = (c[-1] - nf.mul(top, P)) % nf.f
            c[-2] = (c[-2] - nf.mul(top, Q)) % nf.f
        while len(c) < 2:
            c.append(nf(fmpq(0)))
        return c
    lin = [reduce(coeffs(p)) for p in polys]
    roots_ok = None  # a root r* = -c0/c1 of one linear form, if any
    for c0, c1 in lin:
        if c1.is_zero():
            if not c0.is_zero():
                return False
            continue
        r = nf.div(-c0, c1)
        roots_ok = r
        break
    if roots_ok is None:
        return True  # every form vanishes identically: every root of F is common
    r = roots_ok
    if not (nf.mul(r, r) + nf.mul(P, r) + Q) % nf.f == 0:
        return False
    return all(((c0 + nf.mul(c1, r)) % nf.f).is_zero() for c0, c1 in lin)


def _exact_point(sec, nf, y) -> tuple[bool, str]:
    """Exact tests at the point ``x`` = the field's generator, ``y`` (a field element): a vanishing
    row of N (leg 2) or an input the conditions do not determine."""
    x = nf.x
    one = nf(fmpq(1))
    dx, dy = nf.inv((one + nf.mul(x, x)) % nf.f), nf.inv((one + nf.mul(y, y)) % nf.f)
    point = {"cp": nf.mul((one - nf.mul(x, x)) % nf.f, dx), "sp": nf.mul(2 * x, dx),
             "ct": nf.mul((one - nf.mul(y, y)) % nf.f, dy), "st": nf.mul(2 * y, dy)}
    at = lambda q: _nf_poly_at(nf, q, point)  # noqa: E731
    row = [at(sec.N[0]), at(sec.N[1])]
    if sec.prr[0]:
        if _nf_common_root(nf, row, at(sec.F[1]), 5):
            return True, "extraneous: vanishing row of N (leg 2)"
    elif not row[0] and not row[1]:
        return True, "extraneous: vanishing row of N (leg 2)"
    stages = list(sec.elim.stages)
    for k, stage in enumerate(stages):
        polys = [at(stage["A0"]), at(stage["A1"])]
        others = stages[k + 1:]
        name = f"extraneous: input of leg {stage['leg']} undetermined (A0 = A1 = 0)"
        if not others:
            if not polys[0] and not polys[1]:
                return True, name
        else:
            var = others[0]["var"]
            if _nf_common_root(nf, polys, at(sec.F[var - 4]), var):
                return True, name
    return False, "not certified: a common point that is neither a certified cusp nor a known extraneous point"


#: Largest degree of a factor of ``E`` whose fibres are analysed exactly in its number field when
#: the ball arithmetic cannot decide (several common points above a root, a singular zero).
MAX_EXACT_FACTOR = 0


def _exact_fibre(sec, f, where: str, mult: int, exclusive) -> Accounted | None:
    """The fibre above the roots of ``f`` exactly, in Q[x]/(f): the first nonvanishing subresultant
    gives the gcd of ``G_1(x, .)`` and ``G_2(x, .)``; a gcd of degree 1 gives ``y`` in the field,
    a gcd with rational coefficients its rational roots; each point is tested exactly. ``None``
    where this does not decide."""
    if f.degree() > MAX_EXACT_FACTOR:
        return None
    nf = _NF(f)
    x = nf.x

    def at(coeffs):
        out = []
        for c in coeffs:
            v, p_ = nf(fmpq(0)), nf(fmpq(1))
            for a in c.coeffs():
                v = (v + p_ * fmpq(int(a))) % nf.f
                p_ = nf.mul(p_, x)
            out.append(v)
        while len(out) > 1 and out[-1].is_zero():
            out.pop()
        return out
    a, b = at(sec.C1), at(sec.C2)
    if len(a) < 2 or len(b) < 2:
        return Accounted(where, "no finite point (a condition is constant in y)", True, f.degree(), mult)
    for j in range(1, min(len(a), len(b)) - 1):
        sj = _nf_subresultant(nf, a, b, j)
        if not sj[0].is_zero():
            break
    else:
        return None
    lead = sj[0]
    norm = [nf.div(c, lead) for c in sj]  # monic gcd, highest first
    if all(c.degree() <= 0 for c in norm):  # rational coefficients: its rational roots
        h = flint.fmpq_poly([c.coeffs()[0] if c.degree() == 0 else fmpq(0) for c in norm][::-1])
        ys = []
        for g, _m in h.factor()[1]:
            if g.degree() == 1:
                c0, c1 = g.coeffs()
                ys.append(nf(-c0 / c1))
            else:
                with _Prec(2 * PRECISIONS[0]):
                    if any(r.imag.is_zero() for r, _ in g.numer().complex_roots()):
                        return None  # an irrational real point over Q(x): not resolved here
        if not ys:
            return Accounted(where, "complex points only", True, f.degree(), mult)
    elif j == 1:
        ys = [nf.div(-sj[1], sj[0])]
    else:
        return None
    results = [_exact_point(sec, nf, y) for y in ys]
    if all(ok for ok, _ in results):
        text = "; ".join(sorted({o for _, o in results}))
        return Accounted(where, text + (" (exact, in the factor's number field)" if f.degree() > 1 else " (exact)"),
                         True, f.degree(), mult)
    return None


