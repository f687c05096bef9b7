"""Polynomials evaluated by Horner's scheme: numpy functions written from their terms.

A condition of :mod:`cuspidal.derive` is a polynomial with rational coefficients in a handful of
variables (the cosines and sines of the section's angles, the inputs or their cranks' cosines and
sines, the family parameter). This module turns such polynomials into one Python function of the
section's arguments ``(phi, theta, rho1, rho2, rho3, p)`` that evaluates them with numpy, without
going through sympy expressions: the terms are nested by Horner's scheme, variable by variable,

    f = x^k0 (q_0 + x^(k1-k0) (q_1 + ...)),     q_j polynomials of the later variables,

so a polynomial of ``n`` terms takes ``n - 1`` additions of arrays, each with one multiplication
by a power (computed once per variable and exponent), plus one multiplication for each nested
polynomial whose terms all carry its variable. Writing the function takes milliseconds where
``sympy.lambdify`` with common-subexpression elimination took seconds for a design with RRR legs.

The terms are plain data (:class:`Poly`: integer exponents, float coefficients): the function's
source is written here from those numbers alone, so nothing read from a file is ever executed.

A coefficient that is rational in the family parameter (a design whose dimensions are rational
functions of it) is written over the common denominator of the polynomial's coefficients: the
polynomial is then ``numerator / denominator``, both polynomials (the denominator in ``p`` alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["ARGS", "Variable", "Poly", "poly_from_ring", "write_function", "compile_function"]

#: The generated functions' arguments, in order.
ARGS = ("phi", "theta", "rho1", "rho2", "rho3", "p")
#: How a variable is computed from one argument: its cosine, its sine, or the argument times a
#: constant.
KINDS = ("cos", "sin", "scale")


@dataclass(frozen=True)
class Variable:
    """One variable of the polynomials: ``cos(arg)``, ``sin(arg)`` or ``factor * arg``."""

    kind: str
    arg: str
    factor: float = 1.0

    def __post_init__(self):
        if self.kind not in KINDS or self.arg not in ARGS or not math.isfinite(float(self.factor)):
            raise ValueError(f"not a variable of the section's arguments: {self!r}")

    def source(self) -> str:
        if self.kind == "scale":
            return self.arg if float(self.factor) == 1.0 else f"{self.arg} * {float(self.factor)!r}"
        return f"np.{self.kind}({self.arg})"


@dataclass(frozen=True)
class Poly:
    """A polynomial as data: ``numerator`` and (``None`` for 1) ``denominator``, each a tuple of
    ``(exponents, coefficient)`` terms with one exponent per variable."""

    numerator: tuple
    denominator: tuple | None = None

    def as_data(self) -> dict:
        """A JSON-able form (coefficients as exact float hex strings)."""
        enc = lambda terms: [[list(e), float(c).hex()] for e, c in terms]  # noqa: E731
        return {"num": enc(self.numerator), "den": None if self.denominator is None else enc(self.denominator)}

    @classmethod
    def from_data(cls, data: dict, nvars: int) -> Poly:
        """The inverse of :meth:`as_data`; ``ValueError`` for anything but exponents (non-negative
        integers, ``nvars`` of them) and finite float coefficients."""

        def dec(terms):
            out = []
            for e, c in terms:
                if len(e) != nvars or not all(type(k) is int and 0 <= k <= 1000 for k in e):
                    raise ValueError(f"bad exponents {e!r}")
                c = float.fromhex(c)
                if not math.isfinite(c):
                    raise ValueError(f"bad coefficient {c!r}")
                out.append((tuple(e), c))
            return tuple(out)

        den = data["den"]
        return cls(dec(data["num"]), None if den is None else dec(den))


def _fraction(c) -> Fraction:
    """An exact rational coefficient of a sympy ring over QQ or ZZ."""
    return Fraction(int(c.numerator), int(c.denominator)) if hasattr(c, "denominator") else Fraction(int(c))


def poly_from_ring(element, factor=1, param_in_field: bool = False) -> Poly:
    """A sympy ring element (:mod:`sympy.polys.rings`) as :class:`Poly`.

    Parameters
    ----------
    element : PolyElement
        Over ``QQ`` (or ``ZZ``), or over ``QQ.frac_field(p)`` with ``param_in_field``.
    factor : int, Fraction or float
        Multiplies every coefficient: exactly (before rounding to a float) when rational.
    param_in_field : bool
        The ring's domain is the rational functions of the family parameter: the parameter is
        then the last variable, after the ring's own, and the polynomial is written over its
        coefficients' common denominator (``Poly.denominator``, a polynomial in the parameter).

    Returns
    -------
    Poly
        Float coefficients, each the correctly rounded value of the exact one (times ``factor``).
    """
    exact = isinstance(factor, (int, Fraction))
    scale = Fraction(factor) if exact else 1
    late = 1.0 if exact else float(factor)
    if not param_in_field:
        terms = tuple((tuple(e), float(_fraction(c) * scale) * late) for e, c in element.terms())
        return Poly(terms)
    coeffs = list(element.terms())
    if not coeffs:
        return Poly(())
    den = coeffs[0][1].denom
    for _, c in coeffs[1:]:
        den = den.lcm(c.denom)
    num = []
    for e, c in coeffs:
        scaled = c.numer * den.exquo(c.denom)  # the coefficient over the common denominator
        for (k,), a in scaled.terms():
            num.append((tuple(e) + (k,), float(_fraction(a) * scale) * late))
    nvars = len(coeffs[0][0]) + 1
    dterms = tuple(((0,) * (nvars - 1) + (k,), float(_fraction(a))) for (k,), a in den.terms())
    return Poly(tuple(num), dterms)


class _Writer:
    """Statements of one generated function: variables, their powers, Horner temporaries."""

    def __init__(self, variables):
        self.variables = variables
        self.lines = [f"    x{j} = {v.source()}" for j, v in enumerate(variables)]
        self.powers = {}
        self.count = 0

    def power(self, j: int, k: int) -> str:
        if k == 1:
            return f"x{j}"
        if (j, k) not in self.powers:
            half = self.power(j, k // 2)
            name = f"x{j}_{k}"
            rest = f" * x{j}" if k % 2 else ""
            self.lines.append(f"    {name} = {half} * {half}{rest}")
            self.powers[j, k] = name
        return self.powers[j, k]

    def temp(self, expr: str) -> str:
        name = f"t{self.count}"
        self.count += 1
        self.lines.append(f"    {name} = {expr}")
        return name

    def horner(self, terms: dict, j: int = 0) -> str:
        """The name (or literal) of the value of ``terms`` ({exponents: coefficient}) whose
        exponents before variable ``j`` are all zero."""
        n = len(self.variables)
        while j < n and all(e[j] == 0 for e in terms):
            j += 1
        if j == n:
            value = sum(terms.values())
            return repr(float(value)) if value >= 0 else f"({float(value)!r})"
        groups: dict = {}
        for e, c in terms.items():
            groups.setdefault(e[j], {})[e] = c
        ks = sorted(groups, reverse=True)
        acc = self.horner(groups[ks[0]], j + 1)
        for hi, lo in zip(ks, ks[1:]):
            lower = self.horner(groups[lo], j + 1)
            acc = self.temp(f"{acc} * {self.power(j, hi - lo)} + {lower}")
        if ks[-1] > 0:
            acc = self.temp(f"{acc} * {self.power(j, ks[-1])}")
        return acc

    def value(self, poly: Poly) -> str:
        num = self.horner(dict(_summed(poly.numerator))) if poly.numerator else "0.0"
        if poly.denominator is None:
            return num
        return self.temp(f"{num} / {self.horner(dict(_summed(poly.denominator)))}")


def _summed(terms):
    out: dict = {}
    for e, c in terms:
        out[e] = out.get(e, 0.0) + c
    return out.items()


def write_function(polys, variables, name: str = "conditions", single: bool = False) -> str:
    """The source of ``def name(phi, theta, rho1, rho2, rho3, p)`` evaluating ``polys``.

    Parameters
    ----------
    polys : sequence of Poly
        Each with one exponent per entry of ``variables``.
    variables : sequence of Variable
        What each variable is in the arguments (:data:`ARGS`).
    name : str
        The function's name (an identifier).
    single : bool
        Return the one value of ``polys[0]`` instead of a tuple.

    Returns
    -------
    str
        The source: the variables, their powers and Horner's temporaries, one statement each,
        made of :data:`ARGS`, ``np.cos``/``np.sin``, numbers and arithmetic only.
    """
    if not name.isidentifier():
        raise ValueError(f"not a function name: {name!r}")
    w = _Writer(tuple(variables))
    outs = [w.value(p) for p in polys]
    body = outs[0] if single else "(" + ", ".join(outs) + ("," if len(outs) == 1 else "") + ")"
    return f"def {name}({', '.join(ARGS)}):\n" + "\n".join(w.lines) + f"\n    return {body}\n"


def compile_function(polys, variables, name: str = "conditions", single: bool = False):
    """:func:`write_function`, compiled: a numpy function of the section's arguments (scalars or
    broadcasting arrays), with its source as the attribute ``source``."""
    source = write_function(polys, variables, name, single)
    namespace = {"np": np}
    exec(compile(source, f"<cuspidal.horner: {name}>", "exec"), namespace)  # noqa: S102 - written from numbers here
    fn = namespace[name]
    fn.source = source
    return fn
