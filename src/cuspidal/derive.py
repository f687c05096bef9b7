"""The defining conditions of a section derived as polynomials (sympy's sparse polynomial rings).

Every condition of :mod:`cuspidal.section` is a polynomial in

    cp, sp, ct, st = cos phi, sin phi, cos theta, sin theta,
    the inputs: rho_i for RPR and PRR legs, (c_i, s_i) = (cos rho_i, sin rho_i) for RRR cranks,
    the family parameter p,

with rational coefficients (or coefficients rational in ``p``). Deriving them in a polynomial ring
over Q (sparse dictionaries of monomials) instead of expanding sympy expressions is what makes the
derivation take a fraction of a second for the RPR and PRR designs and seconds, not many minutes,
for designs with RRR legs. A derivative at fixed inputs along ``phi`` is
``-sp d/dcp + cp d/dsp`` (likewise ``theta``, and an RRR crank angle ``-s_i d/dc_i + c_i d/ds_i``).

:func:`section_polynomials` returns, for a design: the constraints ``F_2, F_3``, the rows of ``N``,
``S = det N``, ``C = -N_12 dS/dphi + N_11 dS/dtheta`` and the Jacobian of ``(F_2, F_3, S, C)`` with
respect to ``(phi, theta, rho_2, rho_3)``, all ring elements; :func:`to_expr` turns one into a
sympy expression of the section's symbols (``cos(phi)``, ``cos(rho2)``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp
from sympy.polys.polyerrors import CoercionFailed
from sympy.polys.rings import ring

from .design import Design, DesignError, exact_number

__all__ = ["SectionPolynomials", "section_polynomials", "to_expr", "ring_generators", "section_variables",
           "input_factor"]

CP, SP, CT, ST = sp.symbols("cp sp ct st", real=True)
RHO = sp.symbols("rho1 rho2 rho3", real=True)
TRIG = sp.symbols("c1 s1 c2 s2 c3 s3", real=True)


def prr_scale(design: Design, i: int):
    """``(k, k u)`` for PRR leg ``i``: ``k = 1/u_x`` (or ``1/u_y``) makes ``k u = (1, u_y/u_x)``
    rational for any rational guide direction, and the ring's variable of the leg is
    ``r_i = rho_i / k`` (``rho u = r (k u)``)."""
    ux, uy = design.sym["u"][i]
    k = exact_number(1 / ux) if ux != 0 else exact_number(1 / uy)
    return k, (exact_number(ux * k), exact_number(uy * k))


def ring_generators(design: Design) -> tuple:
    """The ring's generators: the angles' cosines and sines, the inputs' variables, the parameter
    when the dimensions are polynomials in it."""
    gens = [CP, SP, CT, ST]
    for i in range(3):
        gens += [TRIG[2 * i], TRIG[2 * i + 1]] if design.kinds[i] == "RRR" else [RHO[i]]
    return tuple(gens)


@dataclass(frozen=True)
class SectionPolynomials:
    ring: object
    gens: tuple
    F: tuple          # F_2, F_3
    N: tuple          # N11, N12, N21, N22
    S: object
    C: object
    jacobian: tuple   # 16 entries, row-major: d(F2, F3, S, C) / d(phi, theta, rho2, rho3)
    domain: object
    param: object


def _domain_and_gens(design: Design):
    p = design.param_symbol
    dims = [e for key in ("base", "u", "b") for row in design.sym[key] for e in row] + list(design.sym["link"]) \
        + list(design.sym["crank"])
    uses_p = any(p in getattr(e, "free_symbols", ()) for e in dims)
    gens = list(ring_generators(design))
    if not uses_p:
        return sp.QQ, gens
    rational = any(sp.fraction(sp.together(e))[1].free_symbols for e in dims if getattr(e, "free_symbols", None))
    if rational:
        return sp.QQ.frac_field(p), gens
    return sp.QQ, gens + [p]


def section_polynomials(design: Design) -> SectionPolynomials:
    """The section's conditions of ``design`` as ring elements (see the module docstring)."""
    domain, gens = _domain_and_gens(design)
    R, *G = ring(gens, domain)
    g = dict(zip(gens, G))

    def conv(e, where):
        e = sp.sympify(e)
        try:
            if not e.free_symbols or domain != sp.QQ:
                return R(domain.from_sympy(e))
            return R.from_expr(e)
        except (CoercionFailed, ValueError):
            raise DesignError(f"{design.name}: {where} is {e}, not rational: the section's cusp conditions are "
                              "derived over the rationals (give it as a decimal number or a fraction)") from None

    cp, s_p, ct, st = g[CP], g[SP], g[CT], g[ST]

    def circle(i):
        where = f"legs.{i}."
        base = [conv(v, where + ("pivot" if design.kinds[i] == "RPR" else "origin")) for v in design.sym["base"][i]]
        if design.kinds[i] == "RPR":
            return base, g[RHO[i]]
        if design.kinds[i] == "RRR":
            l1 = conv(design.sym["crank"][i], where + "crank")
            link = conv(design.sym["link"][i], where + "link")
            return [base[0] + l1 * g[TRIG[2 * i]], base[1] + l1 * g[TRIG[2 * i + 1]]], link
        _k, ku = prr_scale(design, i)  # the variable is r_i = rho_i / k
        u = [conv(v, where + "direction (its slope)") for v in ku]
        return [base[0] + g[RHO[i]] * u[0], base[1] + g[RHO[i]] * u[1]], conv(design.sym["link"][i], where + "link")

    def d_angle(f, c, s):  # derivative along an angle whose cosine and sine are the generators c, s
        return -s * f.diff(c) + c * f.diff(s)

    a1, r1 = circle(0)
    B1 = [a1[0] + r1 * cp, a1[1] + r1 * s_p]
    b = [[conv(v, f"platform.{i}") for v in row] for i, row in enumerate(design.sym["b"])]
    F, rows = [], []
    for i in (1, 2):
        ex, ey = b[i][0] - b[0][0], b[i][1] - b[0][1]
        Bi = [B1[0] + ct * ex - st * ey, B1[1] + st * ex + ct * ey]
        a, r = circle(i)
        d = [Bi[0] - a[0], Bi[1] - a[1]]
        F.append(d[0] ** 2 + d[1] ** 2 - r**2)
        dphi = [d_angle(Bi[0], cp, s_p), d_angle(Bi[1], cp, s_p)]
        dth = [d_angle(Bi[0], ct, st), d_angle(Bi[1], ct, st)]
        rows.append([d[0] * dphi[0] + d[1] * dphi[1], d[0] * dth[0] + d[1] * dth[1]])
    S = rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0]
    C = -rows[0][1] * d_angle(S, cp, s_p) + rows[0][0] * d_angle(S, ct, st)
    system = [F[0], F[1], S, C]
    jac = []
    for e in system:
        jac.append(d_angle(e, cp, s_p))
        jac.append(d_angle(e, ct, st))
        for i in (1, 2):
            if design.kinds[i] == "RRR":
                jac.append(d_angle(e, g[TRIG[2 * i]], g[TRIG[2 * i + 1]]))
            else:
                jac.append(e.diff(g[RHO[i]]))  # d/dr_i; d/drho_i = (1/k) d/dr_i for PRR (to_expr)
    N = (rows[0][0], rows[0][1], rows[1][0], rows[1][1])
    return SectionPolynomials(R, tuple(gens), tuple(F), N, S, C, tuple(jac), domain, design.param_symbol)


def input_factor(design: Design, i: int):
    """``1/k`` for a PRR leg ``i`` (:func:`prr_scale`): a derivative with respect to the ring's
    variable ``r_i`` is ``k`` times the one with respect to ``rho_i``; 1 for the other legs."""
    return 1 / prr_scale(design, i)[0] if design.kinds[i] == "PRR" else sp.Integer(1)


def section_variables(design: Design) -> tuple:
    """The ring's generators (:func:`ring_generators`, and the family parameter last when the
    coefficients are rational in it) as :class:`cuspidal.horner.Variable` of the section's
    arguments ``(phi, theta, rho1, rho2, rho3, p)``: ``cos phi``, ..., ``rho_i / k`` for a PRR leg."""
    from .horner import Variable

    out = [Variable("cos", "phi"), Variable("sin", "phi"), Variable("cos", "theta"), Variable("sin", "theta")]
    for i in range(3):
        arg = f"rho{i + 1}"
        if design.kinds[i] == "RRR":
            out += [Variable("cos", arg), Variable("sin", arg)]
        else:
            out.append(Variable("scale", arg, float(1 / prr_scale(design, i)[0]) if design.kinds[i] == "PRR" else 1.0))
    domain, gens = _domain_and_gens(design)
    if len(gens) > len(out) or domain != sp.QQ:
        out.append(Variable("scale", "p"))  # a generator of the ring, or the variable of its coefficients
    return tuple(out)


def to_expr(poly, design: Design, phi, theta, d_input: int | None = None) -> sp.Expr:
    """A ring element as a sympy expression of the section's angles and inputs (a PRR leg's
    variable ``r_i`` back to ``rho_i / k``; ``d_input = i`` when the element is a derivative with
    respect to ``r_i``, which is then divided by ``k``)."""
    back = {CP: sp.cos(phi), SP: sp.sin(phi), CT: sp.cos(theta), ST: sp.sin(theta)}
    factor = 1
    for i in range(3):
        if design.kinds[i] == "RRR":
            back[TRIG[2 * i]], back[TRIG[2 * i + 1]] = sp.cos(RHO[i]), sp.sin(RHO[i])
        elif design.kinds[i] == "PRR":
            k, _ = prr_scale(design, i)
            if k != 1:
                back[RHO[i]] = RHO[i] / k
                if d_input == i:
                    factor = 1 / k
    return poly.as_expr().xreplace(back) * factor
