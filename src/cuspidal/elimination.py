"""All cusps of a section by elimination: one univariate polynomial, exact real-root isolation.

The defining conditions of a section (:mod:`cuspidal.section`) are polynomial in
``(cos phi, sin phi, cos theta, sin theta)`` and in the inputs of the PRR legs. This module
eliminates everything but ``x = tan(phi/2)``, exactly, over the rationals (python-flint):

1. **Dimensions and the section exact.** The design's dimensions are exact rationals (the YAML
   numbers read as decimals), ``rho1`` and a family parameter are converted with
   ``Fraction(repr(v))``. A PRR guide direction ``u`` enters only through ``rho u = r (u/u_x)``,
   so with the unknown ``r = u_x rho`` the equations stay rational.
2. **The PRR inputs.** For a PRR leg, ``F_i = 0`` is a quadratic in its input ``r_i`` (leading
   coefficient ``|v|^2``), ``S`` is linear in it (row ``i`` of ``N`` is) and ``C`` is reduced
   modulo ``F_i`` to a linear polynomial. With ``S = A_0 + A_1 r``, ``C = B_0 + B_1 r``,
   ``F = r^2 + P r + Q``, the pair

       K_1 = A_0^2 - P A_0 A_1 + Q A_1^2,        K_2 = A_1 B_0 - A_0 B_1

   vanishes wherever ``F``, ``S`` and ``C`` have a common root ``r`` (an identity, no division:
   at such a root ``A_0 = -A_1 r`` makes ``K_1 = A_1^2 F(r)`` and ``K_2 = A_1 C``). Unlike the two
   resultants ``Res_r(F, S)`` and ``Res_r(F, C)``, it does not pair ``S = 0`` on one branch with
   ``C = 0`` on the other. The second PRR input is removed the same way (``K_1, K_2`` reduced
   modulo its quadratic). RPR inputs do not enter ``S`` and ``C`` at all.
3. **Half-angle substitution.** ``cos phi = (1 - x^2)/(1 + x^2)``, ``sin phi = 2x/(1 + x^2)``,
   likewise ``y = tan(theta/2)``; multiplied by ``(1 + x^2)^k (1 + y^2)^m`` (``k, m`` the
   trigonometric degrees) the two conditions become polynomials ``G_1(x, y)``, ``G_2(x, y)``.
4. **The eliminant** ``E(x) = Res_y(G_1, G_2)``, factored over the rationals; the real roots of
   every factor are isolated exactly (``fmpz_poly.complex_roots``: validated balls, real roots
   returned with an exactly zero imaginary part).
5. **Points at infinity** of the substitution, ``phi = pi`` or ``theta = pi``, are handled on the
   lines themselves: there the conditions are univariate and their exact gcd gives the
   candidates (and the corner ``phi = theta = pi`` is evaluated exactly).

Every cusp of the section is a common zero of ``G_1`` and ``G_2`` (or lies on a line at
infinity), so its ``x`` is a real root of ``E``: the candidate set is complete, and no grid or
sampling parameter enters. The converse does not hold: ``E`` also vanishes at the projections of
extraneous points (complex ``y``, the circular points ``x = +-i``, points where ``A_0 = A_1 = 0``,
where a row of ``N`` vanishes, leg lengths of the wrong sign, coincident leading coefficients in
``y``). Each candidate ``(x, y)`` is therefore back-substituted (real roots ``y`` of
``G_1(x, .)`` and ``G_2(x, .)``, inputs from the inverse kinematics on every branch), polished by
Newton's method on the four defining equations and certified (:func:`cuspidal.section.find_cusps`);
what fails is dropped with its reason recorded in :class:`Eliminant` / ``CuspSearch``.

What is certified: the real-root isolation of ``E`` is exact; each reported cusp is a Newton-
certified isolated solution (converged residual, well-conditioned Jacobian) of the defining
conditions that is a triple root of the DKP polynomial. What is not: the back-substitution and the
polish run in floating point.

Degrees (measured, ``cuspidal cusps DESIGN --rho1 V --json``, key ``eliminant``): ``ipc-3rpr``
(three RPR legs, ``G_1 = S``, ``G_2 = C`` of degrees (4, 4) and (6, 6)): ``E`` of degree 46, the
cusps on its factor of degree 24, about 30 ms; ``rpr2prr-d1`` (two PRR inputs eliminated,
``G_1, G_2`` of degree (20, 20), Bezout bound 800) at ``rho1 = 1``: ``E`` of degree 740 =
96 (the cusp factor, 24 real roots) + 448 (``(1 + x^2)^224``) + 196 (twelve further factors of
degrees 1, 2, 4 and 16, most of them repeated, whose real roots the certification rejects).

Where the spurious factors come from, and why they are not divided out first: ``x = +-i`` are the
circular points of the half-angle substitution. Writing a condition as ``sum_m a_m(y) e^{i m phi}``
(``|m| <= k``), ``G(x, y) = sum_m a_m (1 + i x)^(k+m) (1 - i x)^(k-m)``, so ``G(+-i, y)`` is a multiple
of the extreme coefficient ``a_(-+k)(y)`` alone; the extreme coefficients of the two conditions share
roots, and the curves meet above ``x = +-i`` with high multiplicity. ``G_1`` and ``G_2`` are
irreducible over Q (checked with ``fmpq_mpoly.factor``) and free of ``1 + x^2`` after
:func:`_strip_circular`, so no factor can be divided out of them before the resultant; what made
the section fast is the resultant itself. flint's bivariate ``fmpq_mpoly.resultant`` (the previous
method, kept as ``resultant="mpoly"``) spends 4.8 s on it at ``rho1 = 1`` and 18 s at
``rho1 = 2.0375``; :func:`resultant_y` computes the same polynomial exactly by evaluation at roots
of unity, univariate resultants modulo 50-bit primes and interpolation, all in compiled code
(:mod:`cuspidal.modular`), and Chinese remaindering up to a proven coefficient bound: 0.10 s and
0.19 s (27 and 56 primes, about 2 to 3 ms a prime). The factorisation of ``E`` over Q then takes about
13 ms, circular factor included. A whole section of ``rpr2prr-d1`` (elimination, seeds, Newton,
certification) takes 0.2 to 0.45 s of CPU (``benchmarks/bench_cuspidal.py``).
:func:`critical_rho1` keeps ``rho1`` symbolic (designs without PRR inputs) to locate the ``rho1``
where the cusp count can change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from .cache import derived
from .design import Design, exact_number
from . import modular
from .optional import EliminationError, import_flint

flint = import_flint()  # the 'cuspidal' extra; MissingExtra names it when absent
from .dkp import RHO

__all__ = ["EliminationError", "Eliminant", "TrigSystem", "CriticalValues", "trig_system", "eliminate", "exact", "resultant_y",
           "critical_rho1"]

_GENS = ("cp", "sp", "ct", "st", "r1", "r2", "r3", "p")
_CTX = flint.fmpq_mpoly_ctx.get(_GENS, "lex")
_XY = flint.fmpq_mpoly_ctx.get(("x", "y"), "lex")
_X1 = flint.fmpq_mpoly_ctx.get(("x",), "lex")
_SYMS = sp.symbols(" ".join(_GENS))


def exact(value) -> Fraction:
    """A float or int as the exact rational of its shortest decimal form (``0.1 -> 1/10``)."""
    if isinstance(value, Fraction):
        return value
    if isinstance(value, (int, np.integer)):
        return Fraction(int(value))
    v = float(value)
    if not np.isfinite(v):
        raise EliminationError(f"not a finite number: {value!r}")
    return Fraction(repr(v))


def _q(f: Fraction) -> flint.fmpq:
    return flint.fmpq(f.numerator, f.denominator)


@dataclass(frozen=True)
class TrigSystem:
    """The defining conditions of a design as exact polynomials (python-flint ``fmpq_mpoly``).

    Generators ``(cp, sp, ct, st, r1, r2, r3, p)``: ``cos phi, sin phi, cos theta, sin theta``, the
    three inputs (``r_i = u_x rho_i``, or ``u_y rho_i``, for a PRR leg with unit guide ``u``) and the family
    parameter. ``F`` maps the index (1 or 2) of each PRR leg among legs 2 and 3 to its constraint,
    divided by its leading coefficient in ``r_i`` (monic).
    """

    S: object
    C: object
    F: dict
    scale: tuple  # rho_i = scale_i * r_i (1 for RPR legs)
    N: tuple = ()  # (N11, N12, N21, N22): rows of N, legs 2 and 3
    #: what the generator ``r_i`` of each leg holds: "length" (RPR, and PRR through ``scale``),
    #: "across" (RRR legs 2, 3: ``r = w_perp . (cos rho, sin rho)``, ``w = B_i - A_i``) or
    #: "half-angle" (an RRR leg 1: ``r1 = tan(rho1/2)``)
    input_kind: tuple = ("length", "length", "length")


def _to_flint(expr: sp.Expr, where: str):
    poly = sp.Poly(sp.expand(expr), *_SYMS)
    if not poly.domain.is_QQ and not poly.domain.is_ZZ:
        raise EliminationError(
            f"{where}: the elimination needs rational dimensions (got coefficients in {poly.domain}); "
            "give pivots, origins, guide directions, links and platform points as decimals or fractions")
    return _CTX.from_dict({m: flint.fmpq(int(sp.Rational(c).p), int(sp.Rational(c).q)) for m, c in poly.terms()})


def _build(design: Design) -> TrigSystem:
    """The defining conditions as exact flint polynomials in ``(cp, sp, ct, st, r1, r2, r3, p)``,
    from the section's polynomial ring (:mod:`cuspidal.derive`), every input written with its
    generator ``r_i``:

    * RPR: ``rho_i = r_i``; PRR: ``rho_i = k r_i`` with ``k = 1/u_x`` (or ``1/u_y``), so that
      ``rho u = r (k u)`` stays rational for any rational guide direction (``rho_1 = r_1``);
    * RRR leg 1 (given): ``(cos rho1, sin rho1) = ((1 - r1^2), 2 r1)/(1 + r1^2)``, ``r1 = tan(rho1/2)``;
    * RRR legs 2 and 3: the leg's constraint ``|w - l q|^2 = L^2`` (``w = B_i - A_i``,
      ``q = (cos rho, sin rho)``) is linear in ``q``: ``w . q = kappa``,
      ``kappa = (|w|^2 + l^2 - L^2)/(2 l)``, so on the unit circle
      ``q = (kappa w + r w_perp)/|w|^2`` with the monic quadratic ``r^2 = |w|^2 - kappa^2`` (two
      working modes; ``r = w_perp . q``, the across coordinate) — the quadratic the PRR machinery
      eliminates. With an RRR leg 1, ``w`` has the denominator ``Z = 1 + r1^2``: the conditions are
      written with ``W = Z w`` and ``r' = Z^2 r``.

    Every condition is a polynomial in ``q``; the denominators (powers of ``1 + r1^2`` or ``|W|^2``,
    nonzero away from the extraneous points ``B_i = A_i``) are cleared by homogenising."""
    from sympy.polys.rings import ring

    from .derive import CP, SP, CT, ST, TRIG as DT, prr_scale, section_polynomials

    src = section_polynomials(design)
    if src.domain != sp.QQ:
        raise EliminationError("the elimination needs dimensions polynomial in the family parameter "
                               "(a rational function of it is not supported here)")
    cp, s_p, ct, st, r1, r2, r3, p = _SYMS
    Rt, *Gt = ring(list(_SYMS), sp.QQ)
    tg = dict(zip(_SYMS, Gt))
    rv = (tg[r1], tg[r2], tg[r3])
    conv = lambda e: Rt(sp.QQ.from_sympy(exact_number(e))) if not getattr(e, "free_symbols", None) \
        else Rt.from_expr(sp.expand(e).xreplace({design.param_symbol: p}))  # noqa: E731
    # the images of the source generators: cosines and sines and the inputs
    image, scale, kinds, pairs = {CP: tg[cp], SP: tg[s_p], CT: tg[ct], ST: tg[st]}, [], [], {}
    if design.param_symbol in src.gens:
        image[design.param_symbol] = tg[p]
    Z1 = Rt(1)
    if design.kinds[0] == "RRR":
        Z1 = 1 + rv[0] ** 2
        pairs[0] = (1 - rv[0] ** 2, 2 * rv[0], Z1)
    for i in range(3):
        if design.kinds[i] == "RRR":
            kinds.append("half-angle" if i == 0 else "across")
            scale.append(1.0)
            continue
        kinds.append("length")
        image[RHO[i]] = rv[i]  # the ring's variable already is r_i = rho_i / k for a PRR leg
        scale.append(float(prr_scale(design, i)[0]) if design.kinds[i] == "PRR" else 1.0)
    Frrr = {}
    if any(k == "RRR" for k in design.kinds[1:]):
        # W = Z1 (B_i - A_i) in the target ring
        a1 = [conv(v) for v in design.sym["base"][0]]
        if design.kinds[0] == "RRR":
            l1 = conv(design.sym["crank"][0])
            B1Z = [Z1 * a1[0] + l1 * pairs[0][0] + Z1 * conv(design.sym["link"][0]) * tg[cp],
                   Z1 * a1[1] + l1 * pairs[0][1] + Z1 * conv(design.sym["link"][0]) * tg[s_p]]
        else:
            rad = image.get(RHO[0], rv[0]) if design.kinds[0] == "RPR" else conv(design.sym["link"][0])
            if design.kinds[0] == "PRR":
                u0 = [conv(v) for v in prr_scale(design, 0)[1]]
                a1 = [a1[0] + rv[0] * u0[0], a1[1] + rv[0] * u0[1]]
            B1Z = [a1[0] + rad * tg[cp], a1[1] + rad * tg[s_p]]
        b = design.sym["b"]
        for i in (1, 2):
            if design.kinds[i] != "RRR":
                continue
            ex, ey = conv(b[i][0] - b[0][0]), conv(b[i][1] - b[0][1])
            A = [conv(v) for v in design.sym["base"][i]]
            W = [B1Z[0] + Z1 * (tg[ct] * ex - tg[st] * ey) - Z1 * A[0], B1Z[1] + Z1 * (tg[st] * ex + tg[ct] * ey) - Z1 * A[1]]
            nW = W[0] ** 2 + W[1] ** 2
            l1, L = conv(design.sym["crank"][i]), conv(design.sym["link"][i])
            K = (nW + Z1**2 * (l1**2 - L**2)) * Rt(sp.QQ(1) / (2 * sp.QQ.from_sympy(exact_number(design.sym["crank"][i]))))
            r = rv[i]
            pairs[i] = (K * W[0] - r * W[1], K * W[1] + r * W[0], Z1 * nW)
            Frrr[i] = r**2 - (Z1**2 * nW - K**2)

    def transform(f):
        """``f`` from the source ring to the target ring (inputs replaced, RRR pairs homogenised)."""
        gens = src.gens
        idx = {g: k for k, g in enumerate(gens)}
        trig_idx = {i: (idx[DT[2 * i]], idx[DT[2 * i + 1]]) for i in pairs}
        degs = {i: max((m[c] + m[s_] for m, _ in f.terms()), default=0) for i, (c, s_) in trig_idx.items()}
        cache: dict = {}

        def power(x, n, key):
            if (key, n) not in cache:
                cache[(key, n)] = x**n
            return cache[(key, n)]
        out = Rt(0)
        for m, c in f.terms():
            t = Rt(c)
            for k, g in enumerate(gens):
                e = m[k]
                if e == 0 or g in DT:
                    continue
                t *= power(image[g], e, g)
            for i, (ci, si) in trig_idx.items():
                X, Y, Z = pairs[i]
                a, b_ = m[ci], m[si]
                if a:
                    t *= power(X, a, ("X", i))
                if b_:
                    t *= power(Y, b_, ("Y", i))
                if degs[i] - a - b_:
                    t *= power(Z, degs[i] - a - b_, ("Z", i))
            out += t
        return out

    to_flint = lambda f: _CTX.from_dict({tuple(int(e) for e in m): flint.fmpq(int(c.numerator), int(c.denominator))  # noqa: E731
                                         for m, c in f.terms()})
    S, C = to_flint(transform(src.S)), to_flint(transform(src.C))
    F = {}
    for j, i in enumerate((1, 2)):
        if design.kinds[i] in ("PRR", "RRR"):
            Fi = to_flint(Frrr[i] if design.kinds[i] == "RRR" else transform(src.F[j]))
            lc = _coeffs(Fi, 5 + j)[2]
            if not lc.is_constant():
                raise EliminationError(f"F{i + 1}: leading coefficient in rho{i + 1} is not constant")
            F[j + 1] = Fi * (1 / lc.leading_coefficient())
    N = tuple(to_flint(transform(n)) for n in src.N)
    return TrigSystem(S, C, F, tuple(scale), N, tuple(kinds))


def trig_system(design: Design) -> TrigSystem:
    """The design's :class:`TrigSystem` (built once per family content key, :mod:`cuspidal.cache`)."""
    return derived(design, "trigonometric system", _build, scope="family")


def _coeffs(poly, var: int) -> list:
    """Coefficients of ``poly`` in generator ``var`` (lowest first), each free of it."""
    parts: dict = {}
    ctx = poly.context()
    for m, c in poly.to_dict().items():
        k = m[var]
        mm = list(m)
        mm[var] = 0
        parts.setdefault(k, {})[tuple(mm)] = c
    n = max(parts, default=0)
    return [ctx.from_dict(parts.get(k, {})) for k in range(n + 1)]


def _reduce_linear(poly, F, var: int):
    """``poly`` modulo the monic quadratic ``F`` in generator ``var``: ``(c0, c1)`` with
    ``poly = c0 + c1 r (mod F)``."""
    Q, P, _ = _coeffs(F, var)
    cs = _coeffs(poly, var)
    while len(cs) > 2:  # r^n = r^(n-2) r^2 = r^(n-2) (-P r - Q)
        top = cs.pop()
        n = len(cs)  # degree of top was n
        cs[n - 1] = cs[n - 1] - top * P
        cs[n - 2] = cs[n - 2] - top * Q
    while len(cs) < 2:
        cs.append(poly.context().from_dict({}))
    return cs[0], cs[1]


def _eliminate_input(K1, K2, F, var: int):
    """One PRR input out of the pair ``(K1 = 0 [linear in r], K2 = 0)`` given ``F(r) = 0``."""
    Q, P, _ = _coeffs(F, var)
    A0, A1 = _reduce_linear(K1, F, var)
    B0, B1 = _reduce_linear(K2, F, var)
    return A0 * A0 - P * A0 * A1 + Q * A1 * A1, A1 * B0 - A0 * B1


def _half_angle(poly):
    """``(cp, sp, ct, st)``-polynomial -> ``G(x, y)`` (times ``(1 + x^2)^k (1 + y^2)^m``).

    Separable: the terms are grouped by their powers of ``(cp, sp)``, the ``y``-polynomial of each
    group is summed first, and each group contributes one product of a polynomial in ``x`` alone
    and one in ``y`` alone."""
    terms = poly.to_dict()
    if not terms:
        return _XY.from_dict({}), 0, 0
    kx = int(max(m[0] + m[1] for m in terms))
    ky = int(max(m[2] + m[3] for m in terms))
    x, y = _XY.gens()
    pw: dict = {}

    def power(base, n, key):
        if (key, n) not in pw:
            pw[(key, n)] = base**n
        return pw[(key, n)]

    groups: dict = {}
    for m, c in terms.items():
        a, b, cc, dd = (int(v) for v in m[:4])
        Y = c * power(1 - y * y, cc, 3) * power(2 * y, dd, 4) * power(1 + y * y, ky - cc - dd, 5)
        groups[(a, b)] = groups[(a, b)] + Y if (a, b) in groups else Y
    out = _XY.from_dict({})
    for (a, b), Y in groups.items():
        out += power(1 - x * x, a, 0) * power(2 * x, b, 1) * power(1 + x * x, kx - a - b, 2) * Y
    return out, kx, ky


def _strip_circular(G):
    """``G`` without its factors ``1 + x^2`` and ``1 + y^2`` (no real zeros; they appear where the
    trigonometric degree drops once ``cos^2 + sin^2 = 1`` is used)."""
    x, y = _XY.gens()
    for w in (1 + x * x, 1 + y * y):
        while not G.is_zero():
            q, r = divmod(G, w)
            if not r.is_zero():
                break
            G = q
    return G


def _on_line(poly, fixed: str):
    """The ``(cp, sp, ct, st)``-polynomial on ``phi = pi`` (``fixed='phi'``) or ``theta = pi``, as a
    univariate polynomial in the other half-angle tangent (``fmpq_poly``)."""
    terms = poly.to_dict()
    t = flint.fmpq_poly([0, 1])
    one = flint.fmpq_poly([1])
    out = flint.fmpq_poly([])
    if not terms:
        return out
    if fixed == "phi":
        k = max(m[2] + m[3] for m in terms)
        for m, c in terms.items():
            if m[1]:
                continue  # sin(pi) = 0
            out += c * (-1) ** m[0] * (1 - t * t) ** m[2] * (2 * t) ** m[3] * (one + t * t) ** (k - m[2] - m[3])
    else:
        k = max(m[0] + m[1] for m in terms)
        for m, c in terms.items():
            if m[3]:
                continue
            out += c * (-1) ** m[2] * (1 - t * t) ** m[0] * (2 * t) ** m[1] * (one + t * t) ** (k - m[0] - m[1])
    return out


def _corner(poly) -> bool:
    """Whether the polynomial vanishes at ``phi = theta = pi``."""
    val = flint.fmpq(0)
    for m, c in poly.to_dict().items():
        if m[1] == 0 and m[3] == 0:
            val += c * (-1) ** (m[0] + m[2])
    return val == 0


def _real_roots(f, balls: list | None = None) -> list[float]:
    """Exactly isolated real roots of a univariate rational polynomial, as floats (ball midpoints);
    the isolating balls are appended to ``balls`` if given."""
    if f.degree() < 1:
        return []
    z = f.numer() if isinstance(f, flint.fmpq_poly) else f
    out = []
    for r, _m in z.complex_roots():
        if r.imag.is_zero():
            out.append(float(r.real.mid()))
            if balls is not None:
                balls.append(r.real)
    return out


def _as_fmpq_poly_x(poly) -> flint.fmpq_poly:
    d = poly.to_dict()
    n = max((m[0] for m in d), default=-1)
    c = [flint.fmpq(0)] * (n + 1)
    for m, v in d.items():
        c[m[0]] = v
    return flint.fmpq_poly(c)


# --- the resultant in y: evaluation, interpolation and Chinese remaindering ---------------------

_INV = np.zeros((0, 0))  # _INV[j, i] = p_j^-1 mod p_i (j < i), grown on demand
#: Largest coefficient bound :func:`resultant_y` accepts, in bits. The number of primes grows
#: with it linearly, Garner's algorithm and the factorisation of ``E`` faster: a section of
#: ``rpr2prr-d1`` at a 15-digit decimal (``rho1 = 3.14159265358979``) needs about 15,600 bits and
#: 318 primes (about 1 s); ``rho1 = 1e-300`` (the rational ``10^-300``) would need about ten times
#: as many and is refused.
MAX_BOUND_BITS = 40_000
#: Largest height (bits of the numerator or the denominator) of ``rho1`` as an exact rational
#: that :func:`eliminate` accepts: ``1e-45`` (150 bits) costs 0.3 s on ``ipc-3rpr``, ``1e-77``
#: (256 bits) 3 s, ``1e-300`` minutes (the real-root isolation of coefficients that tall).
MAX_RHO1_BITS = 192


def _primes(k: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The first ``k`` NTT primes (:func:`cuspidal.modular.ntt_prime`), the inverses Garner's
    algorithm needs, and the roots of unity of order ``2^NTT_BITS``."""
    global _INV
    pg = [modular.ntt_prime(i, lambda q: flint.fmpz(q).is_prime()) for i in range(k)]
    primes = np.array([q for q, _ in pg], float)
    if _INV.shape[0] < k:
        _INV = modular.inverse_table(primes)
    return primes, _INV[:k, :k], [g for _, g in pg]


def _limbs(vals: list) -> tuple[np.ndarray, np.ndarray]:
    """Limbs of ``|v|`` (:data:`cuspidal.modular.LIMB_BITS` bits, lowest first) and signs."""
    b = modular.LIMB_BITS
    T = max(1, max(abs(v).bit_length() for v in vals) // b + 1)
    L = np.zeros((len(vals), T))
    mask = (1 << b) - 1
    for c, v in enumerate(vals):
        a, t = abs(v), 0
        while a:
            L[c, t] = a & mask
            a >>= b
            t += 1
    return L, np.array([v < 0 for v in vals])


def _int_coeffs(G) -> dict:
    """The primitive integer multiple of ``G(x, y)``: times the lcm of its denominators, divided by
    the gcd of the numerators, ``{(i, j): int}`` (same zeros). The content matters: at
    ``rho1 = 2.0375`` that of ``G_1`` and ``G_2`` of ``rpr2prr-d1`` has 30 bits each, which would
    raise the eliminant's coefficients, hence the number of primes, by 1200 bits."""
    d = G.to_dict()
    den = 1
    for v in d.values():
        den = den * int(v.q) // math.gcd(den, int(v.q))
    out = {(int(m[0]), int(m[1])): int(v * den) for m, v in d.items()}
    g = math.gcd(*out.values()) if out else 1
    return {m: v // g for m, v in out.items()} if g > 1 else out


def _coefficient_bound(d: dict, dy: int, rows: int) -> int:
    """``ceil(W^(rows/2))`` with ``W = sum_j ||g_j||_1^2``, ``g_j(x)`` the coefficient of ``y^j`` in
    ``{(i, j): int}``: the Goldstein--Graham factor of ``rows`` Sylvester rows (see
    :func:`resultant_y`)."""
    w = [0] * (dy + 1)
    for (_, j), v in d.items():
        w[j] += abs(v)
    W = sum(v * v for v in w) ** rows
    r = math.isqrt(W)
    return r if r * r == W else r + 1


def resultant_y(G1, G2) -> flint.fmpz_poly:
    """``Res_y(G_1, G_2)`` (up to a nonzero rational factor) as an integer polynomial in ``x``.

    Multi-modular evaluation/interpolation, exact:

    * **Degree bound.** The Sylvester matrix has ``deg_y G_2`` rows of ``G_1``'s coefficients (each
      of degree ``<= deg_x G_1`` in ``x``) and ``deg_y G_1`` rows of ``G_2``'s, so
      ``deg E <= D = deg_y G_2 deg_x G_1 + deg_y G_1 deg_x G_2`` (the Bezout number of the two
      curves).
    * **Coefficient bound** (Goldstein--Graham). On the unit circle ``|z| = 1`` every entry
      ``g_j(z)`` of the Sylvester matrix is at most ``||g_j||_1`` in modulus (``||.||_1``: sum of the
      absolute values of the coefficients), so by Hadamard's inequality ``|E(z)|`` is at most
      ``B = (sum_j ||g_(1,j)||_1^2)^(deg_y G_2 / 2) (sum_j ||g_(2,j)||_1^2)^(deg_y G_1 / 2)``, and by
      Parseval every coefficient of ``E`` is at most ``||E||_2 <= max_(|z|=1) |E(z)| <= B`` in
      modulus (for ``rpr2prr-d1`` at ``rho1 = 1``: a bound of 1296 bits; the coefficients reach
      1016 bits).
    * **Modulo a prime** ``p = c 2^16 + 1 < 2^50``, in compiled code
      (:func:`cuspidal.modular.image_mod_p`): ``G_1``, ``G_2`` are evaluated at the ``N``-th roots
      of unity (``N`` the power of two above ``D``) by number-theoretic transforms, the formal
      Sylvester resultants (formal degrees in ``y``, so no point is skipped where a leading
      coefficient vanishes) are taken at every point, fraction-free with one batched inversion,
      and interpolated by the inverse transform; ``deg E <= D < N`` makes it exact, and the
      coefficients above ``D`` are checked to vanish.
    * **Chinese remaindering** (Garner's mixed radix, :func:`cuspidal.modular.garner`) over primes
      until their product exceeds ``2B``; the balanced residues are then the coefficients of
      ``E``: no probabilistic step, no early termination.

    The result equals ``c Res_y(G_1, G_2)`` with ``c`` the product of the rational scalings of
    ``G_1`` and ``G_2`` to their primitive integer multiples, raised to their powers (tested
    against the Sylvester determinant and flint's ``fmpq_mpoly.resultant``).
    """
    a, b = _int_coeffs(G1), _int_coeffs(G2)
    if not a or not b:
        return flint.fmpz_poly([])
    dx1, dy1 = max(m[0] for m in a), max(m[1] for m in a)
    dx2, dy2 = max(m[0] for m in b), max(m[1] for m in b)
    D = dy2 * dx1 + dy1 * dx2
    bound = _coefficient_bound(a, dy1, dy2) * _coefficient_bound(b, dy2, dy1) + 1
    if bound.bit_length() > MAX_BOUND_BITS:
        raise EliminationError(
            f"the eliminant's coefficients are bounded by 2^{bound.bit_length()}, beyond the "
            f"2^{MAX_BOUND_BITS} this implementation goes to (about {MAX_BOUND_BITS // (modular.P_BITS - 1)} primes)")
    N = 1 << max(1, D.bit_length())  # the power of two above D
    if N > 1 << modular.NTT_BITS:
        raise EliminationError(f"the resultant's degree bound {D} is beyond this implementation "
                               f"({(1 << modular.NTT_BITS) - 1})")
    k, mod = 0, 1
    while mod <= 2 * bound:
        mod *= modular.ntt_prime(k, lambda q: flint.fmpz(q).is_prime())[0]
        k += 1
    primes, inv, roots = _primes(k)
    layout = []
    for d, dy in ((a, dy1), (b, dy2)):
        keys = list(d)
        res = modular.residues(*_limbs([d[m] for m in keys]), primes)  # every coefficient mod every prime
        layout.append((dy, np.array([j for _, j in keys]), np.array([i for i, _ in keys]), res))
    R = np.empty((k, D + 1))
    for i in range(k):
        p, rows = int(primes[i]), []
        for dy, jj, ii, res in layout:
            c = np.zeros((dy + 1, N))
            c[jj, ii] = res[i]
            rows.append(c)
        w = pow(roots[i], (1 << modular.NTT_BITS) // N, p)  # of order N
        img, ok = modular.image_mod_p(rows[0], rows[1], primes[i], float(w), D)
        if not ok:
            raise EliminationError(f"internal: the resultant modulo {p} exceeds its degree bound {D}")
        R[i] = img[:D + 1]
    V = modular.garner(R, primes, inv)
    E, P = flint.fmpz_poly([]), 1
    for i in range(k):
        E += flint.fmpz_poly(V[i].astype(np.int64).tolist()) * P
        P *= int(primes[i])
    half = P // 2
    return flint.fmpz_poly([c - P if c > half else c for c in (int(v) for v in E.coeffs())])


def _resultant_mpoly(G1, G2) -> flint.fmpz_poly:
    """``Res_y(G_1, G_2)`` by flint's bivariate ``fmpq_mpoly.resultant`` (the previous method; kept
    as the reference for the tests and the benchmark)."""
    E = G1.resultant(G2, "y")
    return _as_fmpq_poly_x(_X1.from_dict({(m[0],): c for m, c in E.to_dict().items()})).numer()


@dataclass(frozen=True)
class Eliminant:
    """The exact elimination of one section.

    Attributes
    ----------
    rho1 : Fraction
        The section, as the exact rational it was computed at.
    degree : int
        Degree of ``E(x) = Res_y(G_1, G_2)``.
    factors : list of (int, int, int)
        ``(degree, multiplicity, number of real roots)`` of each irreducible factor of ``E`` over Q.
    x_roots : ndarray
        All real roots of ``E`` (each isolated exactly; the float is the ball's midpoint).
    line_candidates : list of (float, float)
        Candidate ``(phi, theta)`` on the lines at infinity ``phi = pi`` / ``theta = pi``.
    g_degrees : tuple
        ``(deg_x G_1, deg_y G_1, deg_x G_2, deg_y G_2)``.
    """

    rho1: Fraction
    degree: int
    factors: list
    x_roots: np.ndarray
    line_candidates: list
    g_degrees: tuple
    G1: object = field(repr=False)
    G2: object = field(repr=False)
    E: object = field(default=None, repr=False)  # the eliminant, an fmpz_poly
    #: the exact intermediate polynomials, for the certificate (:mod:`cuspidal.certify`):
    #: ``K`` the final pair before the half-angle substitution (trigonometric), ``stages`` one dict
    #: per eliminated input (``var``: its generator, ``A0``, ``A1``: ``S`` (or ``K_1``) reduced
    #: to ``A0 + A1 r`` modulo its quadratic), ``vals`` the values substituted (``r1``, ``p``),
    #: ``lines`` the exact univariate polynomials whose real roots are the candidates on
    #: ``phi = pi`` / ``theta = pi`` and ``corner`` whether ``phi = theta = pi`` solves both.
    K: tuple = field(default=(), repr=False)
    stages: tuple = field(default=(), repr=False)
    vals: dict = field(default_factory=dict, repr=False)
    lines: tuple = field(default=(), repr=False)
    corner: bool = False
    factor_polys: tuple = field(default=(), repr=False)  # (fmpz_poly, multiplicity) of E over Q
    chart: tuple = (0, 0)  # quarter turns of the half-angle chart (see :func:`eliminate`)
    root_balls: tuple = field(default=(), repr=False)  # (isolating arb ball, index in factor_polys)

    def as_dict(self) -> dict:
        return {"rho1": str(self.rho1), "eliminant_degree": self.degree,
                "factors": [{"degree": d, "multiplicity": m, "real_roots": r} for d, m, r in self.factors],
                "real_roots": len(self.x_roots), "line_candidates": len(self.line_candidates),
                "G_degrees": list(self.g_degrees)}

    def seeds(self) -> np.ndarray:
        """Candidate ``(phi, theta)`` of every cusp, shape ``(n, 2)``.

        For each real root ``x`` of ``E``: the real roots ``y`` of ``G_1(x, .)`` that are close to a
        root of ``G_2(x, .)`` (a loose floating-point pairing, ``1e-3`` relative: Newton's method
        and the certification decide), plus the candidates on the lines at infinity.
        """
        out = [np.array(self.line_candidates, float).reshape(-1, 2)]
        if self.x_roots.size:
            roots = [_y_roots(G, self.x_roots) for G in (self.G1, self.G2)]
            for x0, y1, y2 in zip(self.x_roots, *roots):
                if not len(y1) or not len(y2):
                    continue
                near = np.min(np.abs(y1.real[:, None] - y2[None, :]), -1) <= 1e-3 * (1 + np.abs(y1))
                keep = near & (np.abs(y1.imag) <= 1e-3 * (1 + np.abs(y1)))
                ys = y1.real[keep]
                if len(ys):
                    out.append(np.column_stack([np.full(len(ys), 2 * np.arctan(x0)), 2 * np.arctan(ys)]))
        return np.concatenate(out, 0)


def _y_roots(G, xs) -> list:
    """Complex roots in ``y`` of ``G(x, y)`` at each ``x`` in ``xs`` (floating point).

    The coefficients are scaled by one power of two so that none overflows a double; a row
    ``G(x, .)`` that still overflows (large ``x`` or extreme sections) is evaluated exactly over
    Q at the float ``x`` and normalised before it is rounded."""
    d = G.to_dict()
    top = max(abs(int(v.p)).bit_length() - int(v.q).bit_length() for v in d.values())
    shift = flint.fmpq(2) ** max(0, top - 900)
    A = np.zeros((max(int(m[1]) for m in d) + 1, max(int(m[0]) for m in d) + 1))
    for m, v in d.items():
        A[int(m[1]), int(m[0])] = float(v / shift)  # row: power of y, column: power of x
    with np.errstate(all="ignore"):
        vals = np.polynomial.polynomial.polyval(np.asarray(xs, float), A.T).T.reshape(len(xs), len(A))
    for k in np.flatnonzero(~np.all(np.isfinite(vals), -1)):
        x0 = flint.fmpq(*Fraction(float(xs[k])).as_integer_ratio())
        exact_row = [flint.fmpq(0)] * len(A)
        for m, v in d.items():
            exact_row[int(m[1])] += v * x0 ** int(m[0])
        big = max(abs(c) for c in exact_row)
        vals[k] = [float(c / big) if big != 0 else 0.0 for c in exact_row]
    out = []
    for row in vals:
        row = row[::-1]
        nz = np.flatnonzero(row != 0)
        if len(nz) == 0:
            out.append(np.zeros(0, complex))
            continue
        row = row[nz[0]:] / np.max(np.abs(row))
        out.append(np.roots(row).astype(complex) if len(row) > 1 else np.zeros(0, complex))
    return out


def _too_tall(rho1, why: str) -> str:
    q = exact(rho1)
    return (f"section rho1 = {rho1} (an exact rational whose numerator and denominator have "
            f"{q.numerator.bit_length()} and {q.denominator.bit_length()} bits): {why}; the cost grows "
            "with the digits of rho1 (its exponent included), give it with fewer significant digits")


def rotate_chart(poly, turns_phi: int, turns_theta: int):
    """``poly(cp, sp, ct, st, ...)`` in the chart ``phi = phi' + turns_phi pi/2``,
    ``theta = theta' + turns_theta pi/2`` (exact: a quarter turn maps ``cos -> -sin'``,
    ``sin -> cos'``)."""
    if not (turns_phi % 4 or turns_theta % 4):
        return poly
    out = {}
    for m, c in poly.to_dict().items():
        e = [int(v) for v in m]
        sign = 1
        for (ic, is_), turns in (((0, 1), turns_phi % 4), ((2, 3), turns_theta % 4)):
            for _ in range(turns):  # cos^a sin^b -> (-sin)^a cos^b
                a, b = e[ic], e[is_]
                sign *= (-1) ** a
                e[ic], e[is_] = b, a
        key = tuple(e)
        out[key] = out.get(key, 0) + sign * c
    return poly.context().from_dict({k: v for k, v in out.items() if v != 0})


def eliminate(design: Design, rho1: float, resultant: str = "modular", chart: tuple = (0, 0)) -> Eliminant:
    """Eliminate the section ``rho1`` of ``design`` to ``E(x)`` and isolate its real roots.

    See the module docstring for the steps and for what is exact.

    Parameters
    ----------
    resultant : {"modular", "mpoly"}
        How ``Res_y(G_1, G_2)`` is computed: :func:`resultant_y` (default), or flint's bivariate
        resultant (the previous method, several times slower on designs with PRR legs; the same
        polynomial up to a constant factor).
    chart : (int, int)
        Quarter turns of the half-angle chart: ``x = tan((phi - chart[0] pi/2)/2)``,
        ``y = tan((theta - chart[1] pi/2)/2)``. The certificate is best conditioned where the
        solutions lie far from the chart's points at infinity: for sections far larger than the
        design they crowd near ``phi, theta in {0, pi}``, and ``(1, 1)`` puts them at ``+-1``.

    Raises
    ------
    EliminationError
        If ``rho1`` as an exact rational is taller than :data:`MAX_RHO1_BITS` or its eliminant's
        coefficient bound exceeds :data:`MAX_BOUND_BITS`, the dimensions are not rational, or the
        two conditions share a curve component
        (then ``E`` vanishes identically and the projection argument does not apply).
    """
    q = exact(rho1)
    height = max(q.numerator.bit_length(), q.denominator.bit_length())
    if height > MAX_RHO1_BITS:
        raise EliminationError(_too_tall(rho1, f"beyond the {MAX_RHO1_BITS} bits the elimination goes to"))
    sysm = trig_system(design)
    if sysm.input_kind[0] != "length":
        r1 = exact(float(np.tan(float(rho1) / 2)))  # RRR leg 1: tan(rho1/2)
    elif sysm.scale[0] != 1.0:
        r1 = exact(float(rho1) / sysm.scale[0])  # PRR leg 1: r1 = rho1 / k, the section taken at k r1
    else:
        r1 = q
    vals = {"r1": _q(r1), "p": _q(exact(design.param_value))}
    rot = lambda poly: rotate_chart(poly.subs(vals), *chart)  # noqa: E731
    S, C = rot(sysm.S), rot(sysm.C)
    K1, K2 = S, C
    stages = []
    for j, var in ((1, 5), (2, 6)):
        if j in sysm.F:
            Fj = rot(sysm.F[j])
            A0, A1 = _reduce_linear(K1, Fj, var)
            stages.append({"leg": j + 1, "var": var, "A0": A0, "A1": A1})
            K1, K2 = _eliminate_input(K1, K2, Fj, var)
    for j, var in ((1, 5), (2, 6)):
        if j in sysm.F:  # the second removal re-introduces no input, check the first did not leak
            assert K1.degrees()[var] == 0 and K2.degrees()[var] == 0
    G1, G2 = _strip_circular(_half_angle(K1)[0]), _strip_circular(_half_angle(K2)[0])
    if G1.is_zero() or G2.is_zero():
        raise EliminationError(f"section rho1 = {rho1}: a defining condition vanishes identically")
    g = G1.gcd(G2)
    if not g.is_constant():
        raise EliminationError(
            f"section rho1 = {rho1}: the conditions share a curve component (gcd of degrees {g.degrees()}); "
            "the section is degenerate for the elimination")
    try:
        Ex = (resultant_y if resultant == "modular" else _resultant_mpoly)(G1, G2)
    except EliminationError as exc:
        raise EliminationError(_too_tall(rho1, str(exc))) from None
    if Ex.is_zero():
        raise EliminationError(f"section rho1 = {rho1}: the eliminant vanishes identically")
    _, facs = Ex.factor()
    factors, roots, balls = [], [], []
    for k, (f, mult) in enumerate(facs):
        bk: list = []
        rr = _real_roots(f, bk)
        balls += [(b, k) for b in bk]
        factors.append((int(f.degree()), int(mult), len(rr)))
        roots += rr
    line, lines = [], []
    for fixed in ("phi", "theta"):
        l1, l2 = _on_line(K1, fixed), _on_line(K2, fixed)
        if l1.is_zero() and l2.is_zero():
            raise EliminationError(f"section rho1 = {rho1}: both conditions vanish on {fixed} = pi")
        gl = l2 if l1.is_zero() else l1 if l2.is_zero() else l1.gcd(l2)
        lines.append((fixed, gl))
        for t in _real_roots(gl):
            line.append((np.pi, 2 * np.arctan(t)) if fixed == "phi" else (2 * np.arctan(t), np.pi))
    corner = bool(_corner(K1) and _corner(K2))
    if corner:
        line.append((np.pi, np.pi))
    dg = tuple(int(v) for v in (*G1.degrees(), *G2.degrees()))
    return Eliminant(exact(rho1), int(Ex.degree()), factors, np.array(sorted(roots)), line, dg, G1, G2, Ex,
                     K=(K1, K2), stages=tuple(stages), vals=vals, lines=tuple(lines), corner=corner,
                     factor_polys=tuple((f, int(m)) for f, m in facs), chart=tuple(chart),
                     root_balls=tuple(balls))


# --- the rho1 values where the cusp count of a section can change --------------------------------

_XYR = flint.fmpq_mpoly_ctx.get(("x", "y", "r1"), "lex")


def _half_angle_r1(poly):
    """As :func:`_half_angle`, keeping ``r1``: a polynomial in ``(x, y, r1)``."""
    terms = poly.to_dict()
    kx = int(max(m[0] + m[1] for m in terms))
    ky = int(max(m[2] + m[3] for m in terms))
    x, y, r1 = _XYR.gens()
    out = _XYR.from_dict({})
    for m, c in terms.items():
        a, b, cc, dd, e = (int(v) for v in m[:5])
        out += (c * (1 - x * x) ** a * (2 * x) ** b * (1 + x * x) ** (kx - a - b)
                * (1 - y * y) ** cc * (2 * y) ** dd * (1 + y * y) ** (ky - cc - dd) * r1**e)
    return out


def _x_coeffs(f) -> list:
    """``f(x, r1)`` as its coefficients in ``x`` (lowest first), each an ``fmpq_poly`` in ``r1``."""
    d = f.to_dict()
    nx = max(int(m[0]) for m in d)
    nr = max(int(m[2]) for m in d)
    c = [[flint.fmpq(0)] * (nr + 1) for _ in range(nx + 1)]
    for m, v in d.items():
        c[int(m[0])][int(m[2])] = v
    return [flint.fmpq_poly(row) for row in c]


def _at(coeffs, k) -> flint.fmpq_poly:
    return flint.fmpq_poly([c(k) for c in coeffs])


def _interpolate(nodes, values) -> flint.fmpq_poly:
    """The polynomial of degree < len(nodes) through ``(nodes, values)`` (exact, Lagrange)."""
    t = flint.fmpq_poly([0, 1])
    M = flint.fmpq_poly([1])
    for a in nodes:
        M *= t - a
    dM = M.derivative()
    out = flint.fmpq_poly([])
    for a, v in zip(nodes, values):
        if v != 0:
            out += (v / dM(a)) * (M // (t - a))
    return out


def _by_values(fn, degree_bound: int, lcs) -> flint.fmpq_poly:
    """A univariate polynomial in ``r1`` of degree at most ``degree_bound`` from exact values at
    integers where none of the leading coefficients ``lcs`` vanishes (so specialising commutes
    with the discriminant or resultant taken)."""
    nodes, values, k = [], [], 0
    while len(nodes) <= degree_bound:
        if all(lc(k) != 0 for lc in lcs):
            nodes.append(flint.fmpq(k))
            values.append(fn(k))
        k += 1
    return _interpolate(nodes, values)


@dataclass(frozen=True)
class CriticalValues:
    """The ``rho1`` values where the real solutions of the section's conditions can change.

    ``values`` are the real roots (isolated exactly, floats of the ball midpoints) in the requested
    interval of: the leading coefficient in ``x`` of every factor of ``E(x; rho1)``, the
    discriminant of every factor, and the resultant of every pair of factors. Between two
    consecutive values no two real projections collide and none passes through ``phi = pi``, so the
    set of real solutions of the defining conditions, and with it the cusp count, is constant.
    ``polynomials`` lists ``(what, degree)`` of the univariate polynomials whose roots they are.
    """

    values: np.ndarray
    polynomials: list
    factors: list  # (deg_x, deg_rho1) of the factors of E(x; rho1)


def critical_rho1(design: Design, lo: float, hi: float) -> CriticalValues:
    """Exact critical values of ``rho1`` in ``(lo, hi)`` for a design without PRR inputs.

    ``E(x; rho1) = Res_y(G_1, G_2)`` with ``rho1`` kept symbolic, factored over Q (the factors free of
    ``x`` and the circular factor ``1 + x^2`` dropped); discriminants and pairwise resultants are
    computed from exact values at integer ``rho1`` and interpolated (their degree in ``rho1`` is
    bounded by the Sylvester matrix), then their real roots isolated exactly.

    Raises
    ------
    EliminationError
        If legs 2 or 3 are PRR legs. Why: for ``rpr2prr-d1`` with ``rho1`` symbolic, ``G_1`` and
        ``G_2`` have degrees (24, 24, 12) in ``(x, y, rho1)`` (1829 and 3879 terms), so
        ``E(x; rho1)`` has degree up to 576 in ``rho1`` (``24 * 12 + 24 * 12``) and about 800 in
        ``x``. Interpolating it alone takes 577 exact sections (:func:`resultant_y`, about 0.7 s
        each: some 7 min of CPU), and the discriminant of its cusp factor (degree 96 in ``x``) has a
        degree bound in ``rho1`` in the tens of thousands; against the 60 s budget of a range
        sweep this is not attempted. Such designs are swept with every section counted exactly
        (:func:`cuspidal.joint_space.sweep_range` with ``method="elimination"``) and the
        boundaries bisected.
    """
    if "PRR" in design.kinds[1:]:
        raise EliminationError(
            "exact critical values of rho1 need a design without PRR legs among legs 2 and 3 (with rho1 "
            "symbolic the eliminant has degree up to 576 in rho1: hundreds of exact sections before any "
            "discriminant); sweep with --method elimination instead")
    sysm = trig_system(design)
    vals = {"p": _q(exact(design.param_value))}
    G1 = _half_angle_r1(sysm.S.subs(vals))
    G2 = _half_angle_r1(sysm.C.subs(vals))
    E = G1.resultant(G2, "y")
    x = _XYR.gens()[0]
    _, facs = E.factor()
    fs = [f for f, _m in facs if f.degrees()[0] > 0 and f != 1 + x * x]
    cs = [_x_coeffs(f) for f in fs]
    polys, what = [], []
    for i, c in enumerate(cs):
        n, d = len(c) - 1, max(cc.degree() for cc in c)
        polys.append(c[-1])
        what.append((f"leading coefficient of factor {i}", int(c[-1].degree())))
        if n >= 2:
            D = _by_values(lambda k, c=c: _at(c, k).discriminant(), (2 * n - 1) * d, [c[-1]])
            polys.append(D)
            what.append((f"discriminant of factor {i}", int(D.degree())))
        for j in range(i):
            c2 = cs[j]
            n2, d2 = len(c2) - 1, max(cc.degree() for cc in c2)
            R = _by_values(lambda k, c=c, c2=c2: _at(c, k).resultant(_at(c2, k)), n * d2 + n2 * d, [c[-1], c2[-1]])
            polys.append(R)
            what.append((f"resultant of factors {j} and {i}", int(R.degree())))
    out = []
    for P in polys:
        if P.degree() < 1:
            continue
        _, pf = P.factor()
        for f, _m in pf:
            out += [r for r in _real_roots(f) if lo < r < hi]
    vals_ = np.unique(np.round(np.array(sorted(out)), 15))
    return CriticalValues(vals_, what, [(int(f.degrees()[0]), int(f.degrees()[2])) for f in fs])
