"""Exact generic rank of the observability matrix, without symbolic high-order derivatives.

The rows of the EOJ (eq. 7) with the inputs given as polynomials in time are the gradients,
with respect to the initial state ``s(0)`` and the unknown parameters, of the Taylor
coefficients ``y^(k)(0) / k!`` of the output along the solution. This module computes those
coefficients by Taylor-mode automatic differentiation (the coefficient recurrences of Moore's
method for every elementary operation), carrying one tangent per coordinate ("dual numbers" of
truncated power series), and does all of it in exact arithmetic modulo a prime ``p`` at a random
point. The cost is polynomial in the number of states and in the derivative order; no expression
grows.

Models with trigonometric functions are made rational: ``sin a`` and ``cos a`` of each argument
``a`` (after ``sympy.expand_trig``) are the series of ``(s, c)`` with ``s' = c a'``,
``c' = -s a'``, started at a rational point of the circle ``c = (1 - t^2)/(1 + t^2)``,
``s = 2t/(1 + t^2)`` with random ``t``; ``exp a`` is the series ``w' = w a'`` from a random
``w(0)``. This is exact when the arguments are linearly independent over the rationals modulo
constants (then the values are algebraically independent of everything else, Ax's theorem), which
is checked. Square roots are roots modulo ``p``; ``atan``, ``atan2`` and ``log`` enter through
their (rational) derivatives and may only appear additively in the outputs.

Errors are one-sided. The rank modulo ``p`` at any point never exceeds the generic rank over the
reals; it is lower only if a nonzero polynomial (a maximal minor, times the denominators met on
the way) vanishes at the random point, which by the Schwartz-Zippel lemma has probability at most
``D / p`` for a polynomial of degree ``D``. :func:`degree_bound` bounds ``D`` from the degrees of
the model, and independent points make the probability as small as asked (``certainty``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

__all__ = [
    "PRIME",
    "ExactRank",
    "LoweringError",
    "lower_expression",
    "lower_model",
    "taylor_rows",
    "rank_mod",
    "nullspace_mod",
    "degree_bound",
    "exact_generic_rank",
    "matrix_generic_rank",
    "matrix_values_mod",
    "GRID",
    "SampleBox",
    "sample_box",
    "random_point",
    "real_point",
    "NumericKernel",
    "numeric_kernel",
]

#: The modulus: the largest prime below 2**28 with ``p % 4 == 3``. Products of two residues fit
#: 56 bits, so sums of up to 128 of them are exact in int64 (series up to order 127).
PRIME = 268435399
_MAX_TERMS = (2**63 - 1) // (PRIME - 1) ** 2


class LoweringError(ValueError):
    """A model expression the exact engine cannot make rational (names the expression)."""


def _inv(a: int, p: int = PRIME) -> int:
    a %= p
    if a == 0:
        raise ZeroDivisionError
    return pow(a, p - 2, p)


def _sqrt_mod(a: int, p: int = PRIME) -> int:
    """A square root modulo ``p`` (``p % 4 == 3``); ZeroDivisionError when there is none."""
    a %= p
    if a == 0:
        raise ZeroDivisionError
    r = pow(a, (p + 1) // 4, p)
    if r * r % p != a:
        raise ZeroDivisionError  # not a residue: the caller draws another point
    return r


def _rational_mod(q: sp.Rational, p: int = PRIME) -> int:
    q = sp.Rational(q)
    return int(q.p) % p * _inv(int(q.q), p) % p


# --------------------------------------------------------------------------------------------
# Lowering: sympy expressions -> a straight-line program of rational operations and atoms
# --------------------------------------------------------------------------------------------

# Node kinds: ("var", name) ("const", residue, (numerator, denominator)) ("add", a, b) ("mul", a, b) ("inv", a)
# ("sin", a, partner) ("cos", a, partner) ("exp", a) ("sqrt", a) ("dlog", a, g) for log/atan:
# c' = a' g, ("atan2", N, D, P1, P2): c' = N' P1 + D' P2.
_OPAQUE = ("dlog", "atan2")


def _trig_normal(e: sp.Expr) -> sp.Expr:
    e = e.replace(sp.tan, lambda a: sp.sin(a) / sp.cos(a))
    e = e.replace(sp.cot, lambda a: sp.cos(a) / sp.sin(a))
    e = e.replace(sp.sec, lambda a: 1 / sp.cos(a))
    e = e.replace(sp.csc, lambda a: 1 / sp.sin(a))
    if e.has(sp.sin, sp.cos):
        e = sp.expand_trig(e)
    floats = e.atoms(sp.Float)
    if floats:
        e = e.xreplace({x: sp.Rational(str(x)) for x in floats})
    return e


class Program:
    """A straight-line program shared by the rates and outputs of one model.

    Attributes
    ----------
    nodes : list of tuple
        In topological order.
    roles : dict of sympy.Symbol to str
        ``"state"``, ``"unknown"`` (unknown parameter), ``"input"``, ``"param"`` or ``"free"``.
    """

    def __init__(self, roles: Mapping):
        self.nodes: list = []
        self.memo: dict = {}
        self.roles = dict(roles)
        self.symbol_node: dict = {}
        self.trig_args: list = []
        self.exp_args: list = []
        self.node_arg: dict = {}  # sin and exp node -> its sympy argument

    def _add_node(self, node) -> int:
        self.nodes.append(node)
        return len(self.nodes) - 1

    def const(self, q) -> int:
        key = ("const", _rational_mod(q))
        if key not in self.memo:
            q = sp.Rational(q)
            self.memo[key] = self._add_node(key + ((int(q.p), int(q.q)),))
        return self.memo[key]

    def lower(self, e: sp.Expr) -> int:
        if e in self.memo:
            return self.memo[e]
        idx = self._lower(e)
        self.memo[e] = idx
        return idx

    def _binary(self, kind, args):
        idx = args[0]
        for a in args[1:]:
            idx = self._add_node((kind, idx, a))
        return idx

    def _power(self, base: int, k: int) -> int:
        result, sq = None, base
        while k:
            if k & 1:
                result = sq if result is None else self._add_node(("mul", result, sq))
            k >>= 1
            if k:
                sq = self._add_node(("mul", sq, sq))
        return result

    def _lower(self, e: sp.Expr) -> int:
        if e.is_Symbol:
            if e not in self.roles:
                raise LoweringError(f"symbol {e} is neither a state, an input nor a parameter")
            idx = self._add_node(("var", e))
            self.symbol_node[e] = idx
            return idx
        if e.is_Rational:
            return self.const(e)
        if e.is_number and not e.has(sp.Symbol):
            if e.is_real is False:
                raise LoweringError(f"complex constant {e}")
            if isinstance(e, sp.Pow) and e.exp == sp.Rational(1, 2) and e.base.is_Rational:
                return self._add_node(("sqrt", self.const(e.base)))
            # pi, E, ...: a 30-digit rational; a rank that changed with the 31st digit of a
            # constant would not be generic.
            return self.const(sp.Rational(str(sp.N(e, 30))))
        if e.is_Add:
            return self._binary("add", [self.lower(a) for a in e.args])
        if e.is_Mul:
            return self._binary("mul", [self.lower(a) for a in e.args])
        if e.is_Pow:
            b, x = e.args
            if x.is_Integer:
                k = int(x)
                base = self.lower(b)
                if k == 0:
                    return self.const(1)
                if k < 0:
                    base = self._add_node(("inv", base))
                return self._power(base, abs(k))
            if x.is_Rational and x.q == 2:
                root = self._add_node(("sqrt", self.lower(b)))
                k = int(x.p)
                if k < 0:
                    root = self._add_node(("inv", root))
                return self._power(root, abs(k))
            raise LoweringError(f"power {e}: only integer and half-integer exponents")
        if isinstance(e, (sp.sin, sp.cos)):
            a = e.args[0]
            key = ("sincos", a)
            if key not in self.memo:
                ai = self.lower(a)
                s = self._add_node(("sin", ai, None))
                c = self._add_node(("cos", ai, s))
                self.nodes[s] = ("sin", ai, c)
                self.memo[key] = (s, c)
                self.trig_args.append(a)
                self.node_arg[s] = a
            s, c = self.memo[key]
            return s if isinstance(e, sp.sin) else c
        if isinstance(e, sp.exp):
            self.exp_args.append(e.args[0])
            idx = self._add_node(("exp", self.lower(e.args[0])))
            self.node_arg[idx] = e.args[0]
            return idx
        if isinstance(e, sp.log):
            a = self.lower(e.args[0])
            g = self._add_node(("inv", a))
            return self._add_node(("dlog", a, g))
        if isinstance(e, sp.atan):
            a = self.lower(e.args[0])
            g = self._add_node(("inv", self._add_node(("add", self.const(1),
                                                          self._add_node(("mul", a, a))))))
            return self._add_node(("dlog", a, g))
        if isinstance(e, sp.atan2):
            num, den = self.lower(e.args[0]), self.lower(e.args[1])
            r2 = self._add_node(("add", self._add_node(("mul", num, num)),
                                 self._add_node(("mul", den, den))))
            g = self._add_node(("inv", r2))
            p1 = self._add_node(("mul", den, g))
            p2 = self._add_node(("mul", self.const(-1), self._add_node(("mul", num, g))))
            return self._add_node(("atan2", num, den, p1, p2))
        raise LoweringError(f"{e}: the exact engine handles + - * /, integer and half-integer "
                            "powers, sin, cos, tan, exp, log, atan, atan2")

    def check(self):
        """Linear independence of the trigonometric (and of the exponential) arguments over the
        rationals modulo constants, which makes their values free on the circle."""
        for label, args in (("trigonometric", self.trig_args), ("exponential", self.exp_args)):
            if len(args) < 2:
                continue
            keys, rows = [], []
            for a in args:
                d = sp.expand(a).as_coefficients_dict()
                rows.append(d)
                keys += [k for k in d if k != 1 and k not in keys]
            mat = sp.Matrix([[sp.nsimplify(r.get(k, 0)) for k in keys] for r in rows])
            if any(not x.is_Rational for x in mat) or mat.rank() < len(args):
                raise LoweringError(
                    f"the {label} arguments {', '.join(map(str, args))} are not independent "
                    "angles; write them in terms of independent ones (sin(2*x) and sin(x + y) "
                    "are fine, sin(x/2) beside sin(x) is not)")


def _opaque_linear(model_f, model_h, prog: Program, f_idx, h_idx):
    """Values of atan, atan2 and log are not computed: they must not feed a nonlinear operation.
    Checked on the program: opaque nodes may reach outputs through ``add`` and multiplication
    by constants only, and may not reach the rates."""
    n = len(prog.nodes)
    tainted = [False] * n
    linear_ok = [True] * n
    for i, node in enumerate(prog.nodes):
        kind = node[0]
        if kind in _OPAQUE:
            tainted[i] = True
            continue
        if kind == "add":
            tainted[i] = tainted[node[1]] or tainted[node[2]]
            linear_ok[i] = linear_ok[node[1]] and linear_ok[node[2]]
        elif kind == "mul":
            a, b = node[1], node[2]
            if tainted[a] or tainted[b]:
                tainted[i] = True
                other = b if tainted[a] else a
                const = prog.nodes[other][0] == "const"
                linear_ok[i] = linear_ok[a] and linear_ok[b] and const and not (
                    tainted[a] and tainted[b])
        elif kind in ("inv", "sin", "cos", "exp", "sqrt"):
            src = node[1]
            if tainted[src]:
                tainted[i] = True
                linear_ok[i] = False
    for j, i in enumerate(f_idx):
        if tainted[i]:
            raise LoweringError(f"f: rate {model_f[j]} uses atan/atan2/log, whose values the "
                                "exact engine does not compute; introduce the angle as a state")
    for j, i in enumerate(h_idx):
        if tainted[i] and not linear_ok[i]:
            raise LoweringError(f"h: output {model_h[j]} uses atan/atan2/log nonlinearly; only "
                                "sums such as atan2(y, x) - theta are supported")


@dataclass
class LoweredModel:
    """A model as one straight-line program: rate and output node indices."""

    program: Program
    states: tuple
    unknown: tuple
    inputs: tuple
    input_orders: dict
    f_nodes: list
    h_nodes: list
    f: tuple
    h: tuple
    known: tuple = ()

    @property
    def coordinates(self) -> tuple:
        """The columns: states of unknown initial value, then unknown parameters."""
        known = set(self.known)
        return tuple(s for s in self.states if s not in known) + tuple(self.unknown)


def lower_expression(exprs: Sequence, symbols: Sequence) -> tuple[Program, list]:
    """Lower plain expressions (no dynamics) whose every symbol is drawn at random."""
    prog = Program({s: "free" for s in symbols})
    idx = [prog.lower(_trig_normal(sp.sympify(e))) for e in exprs]
    prog.check()
    return prog, idx


def lower_model(model) -> LoweredModel:
    """Lower an :class:`~.model.ObservabilityModel` (its augmented form is used by callers)."""
    known = set(getattr(model, "known_initial", ()))
    roles = {s: "kstate" if s in known else "state" for s in model.states}
    roles.update({s: "unknown" for s in model.unknown_parameters})
    roles.update({s: "input" for s in model.inputs})
    roles.update({s: "param" for s in model.parameters})
    for e in model.f + model.h:
        for s in e.free_symbols:
            roles.setdefault(s, "param")
    prog = Program(roles)
    f_nodes = [prog.lower(_trig_normal(e)) for e in model.f]
    h_nodes = [prog.lower(_trig_normal(e)) for e in model.h]
    prog.check()
    _opaque_linear(model.f, model.h, prog, f_nodes, h_nodes)
    return LoweredModel(prog, tuple(model.states), tuple(model.unknown_parameters),
                        tuple(model.inputs), dict(model.input_orders), f_nodes, h_nodes,
                        tuple(model.f), tuple(model.h), tuple(s for s in model.states
                                                             if s in known))


# --------------------------------------------------------------------------------------------
# Taylor-mode arithmetic on dual series modulo p
# --------------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray, p: int) -> int:
    """sum(a * b) mod p for residue vectors of any length (chunked to stay inside int64)."""
    if len(a) <= _MAX_TERMS:
        return int((a * b).sum() % p)
    return sum(int((a[i:i + _MAX_TERMS] * b[i:i + _MAX_TERMS]).sum() % p)
               for i in range(0, len(a), _MAX_TERMS)) % p


def _cauchy(A: np.ndarray, B: np.ndarray, p: int) -> np.ndarray:
    """Dual coefficient ``sum_j A[j] (.) B[-1-j]`` for dual rows ``[value, tangents...]``."""
    Br = B[::-1]
    out = np.empty(A.shape[1], dtype=np.int64)
    out[0] = _dot(A[:, 0], Br[:, 0], p)
    if A.shape[1] > 1:
        if len(A) <= _MAX_TERMS:
            out[1:] = ((A[:, 0] @ Br[:, 1:]) % p + (Br[:, 0] @ A[:, 1:]) % p) % p
        else:
            acc = np.zeros(A.shape[1] - 1, dtype=np.int64)
            for i in range(0, len(A), _MAX_TERMS):
                a, b = A[i:i + _MAX_TERMS], Br[i:i + _MAX_TERMS]
                acc = (acc + (a[:, 0] @ b[:, 1:]) % p + (b[:, 0] @ a[:, 1:]) % p) % p
            out[1:] = acc
    return out


def _dmul(x: np.ndarray, y: np.ndarray, p: int) -> np.ndarray:
    out = np.empty_like(x)
    out[0] = x[0] * y[0] % p
    out[1:] = (x[0] * y[1:] % p + y[0] * x[1:] % p) % p
    return out


def _dscale(x: np.ndarray, c: int, p: int) -> np.ndarray:
    return x * (c % p) % p


def _dinv(x: np.ndarray, p: int) -> np.ndarray:
    iv = _inv(int(x[0]), p)
    out = np.empty_like(x)
    out[0] = iv
    out[1:] = (p - x[1:]) % p * (iv * iv % p) % p
    return out


@dataclass
class Point:
    """A random point modulo p: values of every symbol, circle points, exponential values."""

    values: dict
    inputs: dict  # symbol -> list of Taylor coefficients u^(j)(0)/j!
    circles: dict = field(default_factory=dict)  # node index of sin -> (s, c)
    exps: dict = field(default_factory=dict)


#: Rationals drawn inside a declared range lie on the grid ``low + (high - low) k / GRID``,
#: ``k = 1 ... GRID - 1``: ``GRID - 1`` distinct residues modulo p, the set size of the
#: Schwartz-Zippel bound.
GRID = 2**27


@dataclass(frozen=True)
class SampleBox:
    """Where :func:`random_point` draws, from a model's declared ``sample_ranges``.

    Attributes
    ----------
    symbols : dict of sympy.Symbol to (Fraction, Fraction)
        Declared ranges: these symbols are rationals on the grid inside them.
    circles : dict of int to (Fraction, Fraction)
        ``sin`` node -> range of ``t = tan(a / 2)`` when the argument ``a`` covers less than a
        period on the box: the circle point ``((1 - t^2), 2t) / (1 + t^2)`` then lies on the arc
        of the angles the box allows.
    exps : dict of int to (Fraction, Fraction)
        ``exp`` node -> range of its value when its argument is bounded on the box.
    """

    symbols: dict = field(default_factory=dict)
    circles: dict = field(default_factory=dict)
    exps: dict = field(default_factory=dict)

    def set_size(self, p: int = PRIME) -> int:
        """Fewest values any coordinate of the point is drawn from (``D / set_size`` bounds
        the probability that a nonzero polynomial of degree ``D`` vanishes at the point)."""
        return GRID - 1 if (self.symbols or self.circles or self.exps) else p - 1


def _fraction(x) -> Fraction:
    return Fraction(float(x))


def sample_box(prog: Program, ranges: Mapping) -> SampleBox:
    """The :class:`SampleBox` of a program for the declared ``ranges`` (symbol -> (low,
    high))."""
    from .model import interval_of

    ranges = {k: v for k, v in dict(ranges).items()}
    symbols = {k: (_fraction(lo), _fraction(hi)) for k, (lo, hi) in ranges.items()}
    circles, exps = {}, {}
    if not ranges:
        return SampleBox()
    for i, a in prog.node_arg.items():
        if not a.free_symbols <= set(ranges):
            continue
        ival = interval_of(a, ranges)
        lo, hi = float(ival.a), float(ival.b)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            continue
        if prog.nodes[i][0] == "exp":
            if hi < 700:
                exps[i] = (_fraction(math.exp(lo)), _fraction(math.exp(hi)))
            continue
        if hi - lo >= 2 * math.pi:
            continue
        shift = 2 * math.pi * round((lo + hi) / (4 * math.pi))
        lo, hi = lo - shift, hi - shift
        if -math.pi < lo and hi < math.pi:
            circles[i] = (_fraction(math.tan(lo / 2)), _fraction(math.tan(hi / 2)))
    return SampleBox(symbols, circles, exps)


def _draw(rng: np.random.Generator, p: int, interval=None) -> int:
    """A residue: uniform over ``1 ... p - 1``, or the grid rational inside ``interval``."""
    if interval is None:
        return int(rng.integers(1, p))
    lo, hi = interval
    x = lo + (hi - lo) * int(rng.integers(1, GRID)) / GRID
    return x.numerator % p * _inv(x.denominator, p) % p


def _circle(t: int, p: int):
    """The rational point of the circle with parameter ``t``: ``(sin, cos)``; ``1 + t^2`` never
    vanishes modulo p since ``p % 4 == 3``."""
    iv = _inv((1 + t * t) % p, p)
    return 2 * t % p * iv % p, (1 - t * t) % p * iv % p


def random_point(prog: Program, rng: np.random.Generator, inputs=(), orders=None,
                 p: int = PRIME, box: SampleBox | None = None) -> Point:
    """Draw every symbol, input coefficient, circle point and exponential value of ``prog``,
    inside ``box`` where it declares a range (input derivatives are never bounded)."""
    orders = orders or {}
    box = box or SampleBox()
    values = {s: _draw(rng, p, box.symbols.get(s)) for s in prog.symbol_node}
    series = {u: [values.get(u, _draw(rng, p, box.symbols.get(u)))]
              + [_draw(rng, p) for _ in range(orders.get(u, 0))] for u in inputs}
    circles, exps = {}, {}
    for i, node in enumerate(prog.nodes):
        if node[0] == "sin":
            arc = box.circles.get(i)
            circles[i] = _circle(_draw(rng, p, arc) if arc else int(rng.integers(0, p)), p)
        elif node[0] == "exp":
            exps[i] = _draw(rng, p, box.exps.get(i))
    return Point(values, series, circles, exps)


class _Modular:
    """Arithmetic of the Taylor recurrences on residues modulo p (int64 arrays)."""

    dtype = np.int64

    def __init__(self, p: int):
        self.p = p

    def red(self, x):
        return x % self.p

    def neg(self, x):
        return (self.p - x) % self.p

    def cauchy(self, A, B):
        return _cauchy(A, B, self.p)

    def dmul(self, x, y):
        return _dmul(x, y, self.p)

    def scale(self, x, c):
        return _dscale(x, c, self.p)

    def dinv(self, x):
        return _dinv(x, self.p)

    def inv(self, k):
        return _inv(k, self.p)

    def sqrt(self, a):
        return _sqrt_mod(int(a), self.p)

    def rows(self, A, w):
        return A * w[:, None] % self.p

    def sincos(self, i, a0, point):
        return point.circles[i]

    def const(self, node):
        return node[1]

    def exp(self, i, a0, point):
        return point.exps[i]


class _Real:
    """The same recurrences in floating point, at a real point (for the numeric directions)."""

    dtype = np.float64

    def red(self, x):
        return x

    def neg(self, x):
        return -x

    def cauchy(self, A, B):
        Br = B[::-1]
        out = np.empty(A.shape[1])
        out[0] = A[:, 0] @ Br[:, 0]
        out[1:] = A[:, 0] @ Br[:, 1:] + Br[:, 0] @ A[:, 1:]
        return out

    def dmul(self, x, y):
        out = np.empty_like(x)
        out[0] = x[0] * y[0]
        out[1:] = x[0] * y[1:] + y[0] * x[1:]
        return out

    def scale(self, x, c):
        return x * c

    def dinv(self, x):
        if x[0] == 0:
            raise ZeroDivisionError
        out = np.empty_like(x)
        out[0] = 1.0 / x[0]
        out[1:] = -x[1:] / x[0] ** 2
        return out

    def inv(self, k):
        return 1.0 / k

    def sqrt(self, a):
        if not a > 0:
            raise ZeroDivisionError
        return math.sqrt(a)

    def rows(self, A, w):
        return A * w[:, None]

    def sincos(self, i, a0, point):
        return math.sin(a0), math.cos(a0)

    def exp(self, i, a0, point):
        return math.exp(a0)

    def const(self, node):
        return node[2][0] / node[2][1]


class _Long(_Real):
    """The floating-point recurrences in extended precision (``numpy.longdouble``, 64-bit
    mantissa on x86): a fast middle step between double precision and ``mpmath``."""

    dtype = np.longdouble

    def cauchy(self, A, B):
        Br = B[::-1]
        out = np.empty(A.shape[1], dtype=np.longdouble)
        out[0] = A[:, 0] @ Br[:, 0]
        out[1:] = A[:, 0] @ Br[:, 1:] + Br[:, 0] @ A[:, 1:]
        return out

    def dinv(self, x):
        if x[0] == 0:
            raise ZeroDivisionError
        out = np.empty_like(x)
        out[0] = np.longdouble(1) / x[0]
        out[1:] = -x[1:] / x[0] ** 2
        return out

    def inv(self, k):
        return np.longdouble(1) / np.longdouble(k)

    def sqrt(self, a):
        if not a > 0:
            raise ZeroDivisionError
        return np.sqrt(np.longdouble(a))

    def sincos(self, i, a0, point):
        a0 = np.longdouble(a0)
        return np.sin(a0), np.cos(a0)

    def exp(self, i, a0, point):
        return np.exp(np.longdouble(a0))

    def const(self, node):
        return np.longdouble(node[2][0]) / np.longdouble(node[2][1])


class _Multi(_Real):
    """The floating-point recurrences in ``mpmath`` multiprecision (object arrays), for rows too
    ill-conditioned for double precision (high derivative orders)."""

    dtype = object

    def __init__(self):
        import mpmath

        self.mp = mpmath.mp  # the caller sets the precision (mpmath.workdps)

    def cauchy(self, A, B):
        Br = B[::-1]
        out = np.empty(A.shape[1], dtype=object)
        out[0] = A[:, 0] @ Br[:, 0]
        out[1:] = A[:, 0] @ Br[:, 1:] + Br[:, 0] @ A[:, 1:]
        return out

    def inv(self, k):
        return self.mp.mpf(1) / k

    def sqrt(self, a):
        if not a > 0:
            raise ZeroDivisionError
        return self.mp.sqrt(a)

    def sincos(self, i, a0, point):
        return self.mp.sin(a0), self.mp.cos(a0)

    def exp(self, i, a0, point):
        return self.mp.exp(a0)

    def const(self, node):
        return self.mp.mpf(node[2][0]) / node[2][1]


def evaluate_series(low: LoweredModel, point: Point, order: int, p: int | None = PRIME,
                    dps: int | None = None):
    """Taylor coefficients ``0..order`` of every node along the solution, with tangents.

    ``p = None`` evaluates in floating point at a real point (``point.values`` and
    ``point.inputs`` real; ``sin``, ``cos``, ``exp`` and square roots of the actual values), in
    double precision or, with ``dps``, with that many decimal digits (``mpmath``).

    Returns
    -------
    S : ndarray, shape (nodes, order + 1, 1 + d), int64 (float64 for ``p = None``)
        ``S[i, k, 0]`` is the ``k``-th coefficient of node ``i``, ``S[i, k, 1:]`` its gradient
        with respect to the coordinates (states, then unknown parameters).

    Raises
    ------
    ZeroDivisionError
        When the point meets a denominator (or a square root) that vanishes modulo p (is zero,
        or negative under a root, at a real point).
    """
    if p is None and dps == "long":
        return _evaluate(low, point, order, _Long())
    if p is None and dps:
        import mpmath

        with mpmath.workdps(dps):
            return _evaluate(low, point, order, _Multi())
    return _evaluate(low, point, order, _Real() if p is None else _Modular(p))


def _evaluate(low: LoweredModel, point: Point, order: int, ar):
    prog = low.program
    coords = list(low.coordinates)
    d = len(coords)
    col = {s: j for j, s in enumerate(coords)}
    nn = len(prog.nodes)
    K = order + 1
    S = np.zeros((nn, K, 1 + d), dtype=ar.dtype)
    state_rate = {prog.symbol_node[s]: low.f_nodes[j] for j, s in enumerate(low.states)
                  if s in prog.symbol_node}
    weights = np.arange(K, dtype=ar.dtype)
    inv_k = [0] + [ar.inv(k) for k in range(1, K)]
    for i, node in enumerate(prog.nodes):  # constants and inputs are known for every order
        kind = node[0]
        if kind == "const":
            S[i, 0, 0] = ar.const(node)
        elif kind == "var":
            s = node[1]
            role = prog.roles[s]
            if role == "input":
                for k, c in enumerate(point.inputs.get(s, [point.values[s]])[:K]):
                    S[i, k, 0] = c
            elif role in ("state", "unknown"):
                S[i, 0, 0] = point.values[s]
                S[i, 0, 1 + col[s]] = 1
            else:
                S[i, 0, 0] = point.values[s]
    for k in range(K):
        if k > 0:
            for vi, fi in state_rate.items():
                S[vi, k] = ar.scale(S[fi, k - 1], inv_k[k])
        for i, node in enumerate(prog.nodes):
            kind = node[0]
            if kind in ("const", "var", "cos"):
                continue
            if kind == "add":
                S[i, k] = ar.red(S[node[1], k] + S[node[2], k])
            elif kind == "mul":
                S[i, k] = ar.cauchy(S[node[1], :k + 1], S[node[2], :k + 1])
            elif kind == "inv":
                a = S[node[1]]
                if k == 0:
                    S[i, 0] = ar.dinv(a[0])
                else:
                    acc = ar.cauchy(a[1:k + 1], S[i, :k])
                    S[i, k] = ar.dmul(ar.neg(acc), S[i, 0])
            elif kind == "sin":
                a, c = S[node[1]], node[2]
                if k == 0:
                    sv, cv = ar.sincos(i, a[0, 0], point)
                    S[i, 0, 0], S[c, 0, 0] = sv, cv
                    S[i, 0, 1:] = ar.red(cv * a[0, 1:])
                    S[c, 0, 1:] = ar.red(ar.neg(sv) * a[0, 1:])
                else:
                    ja = ar.rows(a[1:k + 1], weights[1:k + 1])
                    s_k = ar.cauchy(ja, S[c, :k])
                    c_k = ar.cauchy(ja, S[i, :k])
                    S[i, k] = ar.scale(s_k, inv_k[k])
                    S[c, k] = ar.scale(ar.neg(c_k), inv_k[k])
            elif kind == "exp":
                a = S[node[1]]
                if k == 0:
                    w = ar.exp(i, a[0, 0], point)
                    S[i, 0, 0] = w
                    S[i, 0, 1:] = ar.red(w * a[0, 1:])
                else:
                    ja = ar.rows(a[1:k + 1], weights[1:k + 1])
                    S[i, k] = ar.scale(ar.cauchy(ja, S[i, :k]), inv_k[k])
            elif kind == "sqrt":
                a = S[node[1]]
                if k == 0:
                    r = ar.sqrt(a[0, 0])
                    S[i, 0, 0] = r
                    S[i, 0, 1:] = ar.red(a[0, 1:] * ar.inv(2 * r))
                else:
                    acc = ar.cauchy(S[i, 1:k], S[i, 1:k]) if k > 1 else np.zeros(
                        1 + d, dtype=ar.dtype)
                    two_w0 = ar.scale(S[i, 0], 2)
                    S[i, k] = ar.dmul(ar.red(a[k] - acc), ar.dinv(two_w0))
            elif kind == "dlog":
                a, g = S[node[1]], S[node[2]]
                if k == 0:
                    S[i, 0, 0] = 0  # the value itself is never used (checked when lowering)
                    S[i, 0, 1:] = ar.red(g[0, 0] * a[0, 1:])
                else:
                    ja = ar.rows(a[1:k + 1], weights[1:k + 1])
                    S[i, k] = ar.scale(ar.cauchy(ja, g[:k]), inv_k[k])
            elif kind == "atan2":
                num, den, p1, p2 = (S[j] for j in node[1:])
                if k == 0:
                    S[i, 0, 0] = 0
                    S[i, 0, 1:] = ar.red(ar.red(p1[0, 0] * num[0, 1:])
                                         + ar.red(p2[0, 0] * den[0, 1:]))
                else:
                    jn = ar.rows(num[1:k + 1], weights[1:k + 1])
                    jd = ar.rows(den[1:k + 1], weights[1:k + 1])
                    acc = ar.red(ar.cauchy(jn, p1[:k]) + ar.cauchy(jd, p2[:k]))
                    S[i, k] = ar.scale(acc, inv_k[k])
            else:  # pragma: no cover - every kind is handled above
                raise AssertionError(kind)
    return S


def taylor_rows(low: LoweredModel, point: Point, order: int, p: int = PRIME):
    """Rows of the observability matrix modulo p: gradient of the ``k``-th Taylor coefficient of
    output ``i`` with respect to the coordinates, ordered output by output as in eq. (7).

    Returns
    -------
    rows : ndarray, shape (m * (order + 1), d), int64
    labels : list of (int, int)
        ``(output index, order)`` of each row.
    """
    S = evaluate_series(low, point, order, p)
    rows, labels = [], []
    for i, hi in enumerate(low.h_nodes):
        for k in range(order + 1):
            rows.append(S[hi, k, 1:])
            labels.append((i, k))
    d = len(low.coordinates)
    return (np.array(rows, dtype=np.int64).reshape(len(rows), d), labels)


# --------------------------------------------------------------------------------------------
# Linear algebra modulo p
# --------------------------------------------------------------------------------------------


def _echelon(M: np.ndarray, p: int, order=None):
    """Row echelon form built row by row in ``order``: (reduced basis rows, pivot columns,
    indices of the rows that were independent of the earlier ones)."""
    M = np.asarray(M, dtype=np.int64) % p
    order = range(len(M)) if order is None else order
    basis, pivots, kept = [], [], []
    for r in order:
        v = M[r].copy()
        for b, c in zip(basis, pivots):
            if v[c]:
                v = (v - v[c] * b) % p
        nz = np.flatnonzero(v)
        if len(nz):
            c = int(nz[0])
            v = v * _inv(int(v[c]), p) % p
            for j, b in enumerate(basis):  # keep the basis reduced
                if b[c]:
                    basis[j] = (b - b[c] * v) % p
            basis.append(v)
            pivots.append(c)
            kept.append(r)
    return basis, pivots, kept


def rank_mod(M: np.ndarray, p: int = PRIME) -> int:
    """Rank of an integer matrix modulo ``p``."""
    return len(_echelon(M, p)[1])


def nullspace_mod(M: np.ndarray, p: int = PRIME) -> np.ndarray:
    """A basis of the right kernel of ``M`` modulo ``p``, one vector per free column, with a 1
    in its free column (shape (d - rank, d))."""
    M = np.asarray(M, dtype=np.int64)
    d = M.shape[1]
    basis, pivots, _ = _echelon(M, p)
    free = [c for c in range(d) if c not in pivots]
    out = np.zeros((len(free), d), dtype=np.int64)
    for j, c in enumerate(free):
        out[j, c] = 1
        for b, pc in zip(basis, pivots):
            out[j, pc] = (-b[c]) % p
    return out


# --------------------------------------------------------------------------------------------
# Degree bound and the rank with a stated error probability
# --------------------------------------------------------------------------------------------


def _poly_degree(e: sp.Expr, gens) -> int:
    if e.is_number:
        return 0
    try:
        return int(sp.Poly(e, *gens).total_degree())
    except sp.PolynomialError:
        return int(sp.Poly(sp.expand(e), *gens).total_degree())


def degree_bound(model, order: int, rank: int) -> int:
    """Degree ``D`` of a polynomial whose nonvanishing at the random point certifies ``rank``.

    The model is made polynomial (``sin``/``cos`` of each argument, square roots, ``exp``,
    ``atan``, ``atan2`` and ``log`` as variables of their own, with their rates along the field
    as extra rows of ``f``), written as ``f_i = P_i / Q`` and ``h_j = H_j / R_j`` with numerator and denominator degrees
    at most ``delta`` and ``eta``. The ``k``-th Lie derivative is then ``A_k / (R^(k+1) Q^(2k))``
    with ``deg A_k <= eta + k (eta + 2 delta - 1)``, and a row of order ``k`` has entries of
    numerator degree ``e_k = deg A_k + eta + delta - 1`` over a denominator of degree
    ``(k + 2) eta + (2k + 1) delta``. A rank-``r`` minor times all denominators has degree at
    most ``r (e_K + (K + 2) eta + (2K + 1) delta)``. Substituting rational points of the circle
    doubles it; each square root doubles it again.

    Returns
    -------
    int
    """
    z = {}
    counter = [0]

    def fresh():
        counter[0] += 1
        return sp.Dummy(f"z{counter[0]}")

    def poly_form(e):
        e = _trig_normal(e)
        repl = {}
        for a in e.atoms(sp.sin, sp.cos, sp.exp, sp.log, sp.atan, sp.atan2):
            repl[a] = z.setdefault(a, fresh())
        for a in e.atoms(sp.Pow):
            if a.exp.is_Rational and not a.exp.is_Integer:
                base = sp.sqrt(a.base)
                repl[a] = z.setdefault(base, fresh()) ** int(2 * a.exp)
        return e.xreplace(repl) if repl else e

    fs = [poly_form(e) for e in model.f]
    hs = [poly_form(e) for e in model.h]
    # the auxiliary variables have rates of their own (s' = c a', w' = w a', ...): their
    # first derivatives along the field, made polynomial the same way
    rate_of = dict(zip(model.states, model.f))
    moving = [u for u, r in model.input_orders if r > 0]
    u_dot = {u: sp.Dummy(f"{u}_dot") for u in moving}
    done = set()
    while len(done) < len(z):
        for key in [k for k in z if k not in done]:
            done.add(key)
            rate = sum((sp.diff(key, x) * r for x, r in rate_of.items()), sp.Integer(0))
            rate += sum((sp.diff(key, u) * u_dot[u] for u in moving), sp.Integer(0))
            fs.append(poly_form(rate))
    sqrt_count = sum(1 for key in z if isinstance(key, sp.Pow))
    gens = sorted(set().union(*(e.free_symbols for e in fs + hs)) | set(z.values()), key=str)
    if not gens:
        return 1
    dens, delta = [], 1
    for e in fs:
        num, den = sp.fraction(sp.together(e))
        dens.append(den)
        delta = max(delta, _poly_degree(num, gens))
    q_deg = sum(_poly_degree(d, gens) for d in set(dens))
    delta = max(delta + q_deg, q_deg, 1)
    eta = 1
    for e in hs:
        num, den = sp.fraction(sp.together(e))
        eta = max(eta, _poly_degree(num, gens), _poly_degree(den, gens))
    K = order
    a_k = eta + K * (eta + 2 * delta - 1)
    row = a_k + eta + delta - 1 + (K + 2) * eta + (2 * K + 1) * delta
    D = max(rank, 1) * row
    if any(isinstance(k, (sp.sin, sp.cos)) for k in z):
        D *= 2
    return int(D * 2**sqrt_count)


@dataclass(frozen=True)
class ExactRank:
    """Exact generic rank of one (block of a) model, with per-coordinate verdicts.

    Attributes
    ----------
    coordinates : tuple of sympy.Symbol
        States then unknown parameters (the columns).
    rank : int
        Largest rank modulo p over the trials (never above the generic rank).
    order : int
        Highest derivative order used.
    observable : tuple of bool
        Per coordinate: its differential lies in the row space (a verdict of "unobservable" is
        never wrong when ``rank`` is the generic rank; "observable" fails with probability at
        most ``error_probability``).
    kernel : ndarray, shape (d - rank, d)
        Kernel basis modulo p at the first trial of maximal rank.
    independent_rows : tuple of (int, int)
        ``(output, order)`` of rows forming a basis of the row space, lowest orders first.
    trials : int
    degree : int
        Bound ``D`` of :func:`degree_bound`.
    error_probability : float
        Bound ``(D / p) ** trials`` on the probability that ``rank`` or a verdict is wrong.
    prime : int
    rows : ndarray
        The rows modulo p at the first trial of maximal rank (for certifying minors).
    row_labels : tuple of (int, int)
    points : tuple of Point
        The points of all trials, in order.
    """

    coordinates: tuple
    rank: int
    order: int
    observable: tuple
    kernel: np.ndarray
    independent_rows: tuple
    trials: int
    degree: int
    error_probability: float
    prime: int = PRIME
    rows: np.ndarray = None
    row_labels: tuple = ()
    points: tuple = ()
    free_columns: tuple = ()


def trials_for(certainty: float, degree: int, p: int = PRIME, size: int | None = None) -> int:
    """Independent points needed for ``P(error) <= 1 - certainty`` given ``D / size`` per point
    (``size``: values each coordinate is drawn from, ``p`` by default)."""
    if not 0.0 < certainty < 1.0:
        raise ValueError("certainty must lie strictly between 0 and 1")
    size = p if size is None else size
    eps = degree / size
    if eps >= 1.0:
        raise ValueError(f"degree bound {degree} exceeds the {size} values a coordinate is "
                         "drawn from: the model is too large for a stated error probability")
    return max(1, math.ceil(math.log(1.0 - certainty) / math.log(eps)))


def exact_generic_rank(model, seed: int = 0, certainty: float = 1 - 1e-9,
                       order: int | None = None, max_resample: int = 50) -> ExactRank:
    """Exact generic rank of the observability matrix of ``model`` (states and unknown
    parameters as columns) and the verdict of each coordinate.

    Parameters
    ----------
    model : ObservabilityModel
        Its unknown parameters are columns with zero rate.
    seed : int
        Seed of the random points (``np.random.default_rng``).
    certainty : float
        Wanted probability that the answer is right; sets the number of points.
    order : int, optional
        Highest derivative order; by default ``d - 1`` with ``d`` the number of coordinates
        (Prop. 3). This holds with varying inputs too: the differentials of the input chain
        ``u, u', ..., u^(r)`` span a space that the Lie derivative maps into itself, so modulo
        it the row space still grows at most ``d`` times.

    Returns
    -------
    ExactRank

    Notes
    -----
    Symbols with a declared ``sample_ranges`` entry are drawn as rationals inside it, and
    ``sin``/``cos`` of arguments bounded there on the arc the box allows (:func:`sample_box`);
    branches (``Abs``, ``Max``, ``Piecewise``, ...) are resolved on the box first
    (:func:`~.model.resolve_branches`). The error bound is then ``(D / (GRID - 1)) ** trials``.
    """
    from .model import resolve_branches

    model = resolve_branches(model)
    low = lower_model(model)
    coords = low.coordinates
    d = len(coords)
    if order is None:
        order = max(d - 1, 0)
    if order + 1 > 127:
        raise ValueError(f"derivative order {order} is above the supported 126")
    rng = np.random.default_rng(seed)
    D = degree_bound(model, order, d)
    box = sample_box(low.program, model.sample_ranges)
    size = box.set_size(PRIME)
    T = trials_for(certainty, D, PRIME, size)
    best, results, points = -1, [], []
    for _ in range(T):
        for _attempt in range(max_resample):
            pt = random_point(low.program, rng, model.inputs, dict(model.input_orders),
                              PRIME, box)
            try:
                M, labels = taylor_rows(low, pt, order)
                break
            except ZeroDivisionError:
                continue
        else:
            raise RuntimeError(f"{max_resample} random points all met a vanishing denominator")
        points.append(pt)
        # rows by increasing order first: the kept rows are the lowest-order basis
        by_order = sorted(range(len(labels)), key=lambda r: (labels[r][1], labels[r][0]))
        basis, pivots, kept = _echelon(M, PRIME, by_order)
        results.append((len(pivots), M, labels, kept, pivots))
        best = max(best, len(pivots))
    observable = [True] * d
    first = None
    for r, M, labels, kept, pivots in results:
        if r != best:
            continue
        K = nullspace_mod(M)
        for j in range(d):
            if K.size and np.any(K[:, j]):
                observable[j] = False
        if first is None:
            first = (M, labels, kept, K, pivots)
    M, labels, kept, K, pivots = first
    eps = D / size
    return ExactRank(coords, best, order, tuple(observable), K,
                     tuple(labels[r] for r in kept), T, D, float(eps**T), PRIME, M,
                     tuple(labels), tuple(points),
                     tuple(c for c in range(d) if c not in set(_echelon(M, PRIME)[1])))


def matrix_values_mod(matrix: sp.Matrix, symbols: Sequence, rng: np.random.Generator,
                      count: int = 1, max_resample: int = 50) -> np.ndarray:
    """Values modulo p of a sympy matrix at ``count`` random points, shape (count, rows, cols).

    Every free symbol is drawn at random; trigonometric functions become rational points of the
    circle as in :func:`lower_model`.
    """
    matrix = sp.Matrix(matrix)
    symbols = list(symbols)
    symbols += sorted(matrix.free_symbols - set(symbols), key=str)
    prog, idx = lower_expression(list(matrix), symbols)
    out = []
    for _ in range(count):
        for _attempt in range(max_resample):
            pt = random_point(prog, rng)
            try:
                vals = _evaluate_plain(prog, pt)
                break
            except ZeroDivisionError:
                continue
        else:
            raise RuntimeError(f"{max_resample} random points all met a vanishing denominator")
        out.append(np.array([vals[i] for i in idx], dtype=np.int64).reshape(matrix.shape))
    return np.stack(out)


def matrix_generic_rank(matrix: sp.Matrix, symbols: Sequence | None = None, seed: int = 0,
                        trials: int = 3) -> int:
    """Exact generic rank of a sympy matrix: the largest rank modulo p at random points.

    Never above the generic rank; lower with probability at most ``(D / p) ** trials`` for a
    nonzero maximal minor of degree ``D``.
    """
    matrix = sp.Matrix(matrix)
    if matrix.rows == 0 or matrix.cols == 0:
        return 0
    vals = matrix_values_mod(matrix, symbols or (), np.random.default_rng(seed), trials)
    return max(rank_mod(v) for v in vals)


def _evaluate_plain(prog: Program, pt: Point, p: int = PRIME) -> list:
    """Values modulo p of every node of a program without dynamics."""
    vals = [0] * len(prog.nodes)
    for i, node in enumerate(prog.nodes):
        kind = node[0]
        if kind == "const":
            vals[i] = node[1]
        elif kind == "var":
            vals[i] = pt.values[node[1]]
        elif kind == "add":
            vals[i] = (vals[node[1]] + vals[node[2]]) % p
        elif kind == "mul":
            vals[i] = vals[node[1]] * vals[node[2]] % p
        elif kind == "inv":
            vals[i] = _inv(vals[node[1]], p)
        elif kind == "sin":
            vals[i], vals[node[2]] = pt.circles[i]
        elif kind == "cos":
            pass
        elif kind == "exp":
            vals[i] = pt.exps[i]
        elif kind == "sqrt":
            vals[i] = _sqrt_mod(vals[node[1]], p)
        else:
            raise LoweringError("atan, atan2 and log values are not computed by the exact "
                                "engine; differentiate them first")
    return vals


# --------------------------------------------------------------------------------------------
# The kernel at a real point: unobservable directions as numbers
# --------------------------------------------------------------------------------------------


def real_point(prog: Program, rng: np.random.Generator, ranges: Mapping, inputs=(),
               orders=None) -> Point:
    """A real point: symbols uniform in their declared range, else in ``(0.5, 2)`` if declared
    positive and in ``(-2, 2)`` otherwise; input derivative coefficients in ``(-1, 1)``."""
    orders = orders or {}
    ranges = dict(ranges)

    def draw(s):
        lo, hi = ranges.get(s, (0.5, 2.0) if s.is_positive else (-2.0, 2.0))
        return float(rng.uniform(lo, hi))

    values = {s: draw(s) for s in prog.symbol_node}
    series = {u: [values.get(u, draw(u))] + [float(rng.uniform(-1, 1))
                                             for _ in range(orders.get(u, 0))] for u in inputs}
    return Point(values, series)


@dataclass(frozen=True)
class NumericKernel:
    """A basis of the unobservable directions at one real point.

    Attributes
    ----------
    point : dict of sympy.Symbol to float
        The point (states, unknown parameters, inputs and parameters that appear).
    vectors : tuple of dict of sympy.Symbol to float
        One per free column of the exact kernel (component 1 there, 0 in the other free
        columns), nonzero components only; a component the exact kernel has zero is left out.
    residual : float
        Largest ``|R v| / (|R| |v|)`` over the vectors, ``R`` the independent rows there.
    """

    point: dict
    vectors: tuple
    residual: float


def _solve_reduced(R: list, piv: list, free: list, max_condition: float, mp=None):
    """Reduced-form kernel vectors of the rows ``R`` (lists of numbers): ``v[free_j] = 1``, 0 at
    the other free columns, ``R[:, piv] v[piv] = -R[:, free_j]``. In double precision
    (``mp=None``) or in ``mpmath`` at its working precision. None when ``R[:, piv]`` has a
    condition number above ``max_condition``; else (vectors as float arrays, residual)."""
    d = len(piv) + len(free)
    if mp is None:
        Rs = np.array(R, dtype=float).reshape(len(R), d)
        if not np.all(np.isfinite(Rs)):
            return None
        scale = np.abs(Rs).max(axis=1, keepdims=True)
        scale[scale == 0] = 1.0
        Rs = Rs / scale
        A = Rs[:, piv]
        # column equilibration too: the coordinates may differ in scale by orders of magnitude
        cs = np.abs(A).max(axis=0) if A.size else np.ones(0)
        cs[cs == 0] = 1.0
        A = A / cs
        if A.size and not np.linalg.cond(A) <= max_condition:
            return None
        X = (np.linalg.solve(A, -Rs[:, free]) / cs[:, None] if A.size
             else np.zeros((0, len(free))))
    else:
        rows = []
        for r in R:
            m = max((abs(x) for x in r), default=0) or 1
            rows.append([x / m for x in r])
        A = mp.matrix([[r[c] for c in piv] for r in rows]) if piv else None
        X = np.zeros((len(piv), len(free)))
        if A is not None:
            try:
                cond = mp.mnorm(A, 1) * mp.mnorm(mp.inverse(A), 1)
            except ZeroDivisionError:
                return None
            if not cond <= max_condition:
                return None
            for j, c in enumerate(free):
                x = mp.lu_solve(A, mp.matrix([-r[c] for r in rows]))
                X[:, j] = [float(x[i]) for i in range(len(piv))]
        Rs = np.array([[float(x) for x in r] for r in rows], dtype=float).reshape(len(R), d)
    vectors, residual = [], 0.0
    for j, c in enumerate(free):
        v = np.zeros(d)
        v[c] = 1.0
        v[piv] = X[:, j]
        residual = max(residual, float(np.abs(Rs @ v).max(initial=0.0) / np.abs(v).max()))
        vectors.append(v)
    return vectors, residual


def constant_kernel(model, exact: ExactRank, seed: int = 0, points: int = 3):
    """The kernel as constant vector fields, when it is spanned by such (translations, common
    velocities): exact, from the rows modulo p at a few points, rebuilt as rationals and given
    in the reduced form of :func:`numeric_kernel`. None when the constant fields do not span
    it (then the numbers come from a real point)."""
    from .model import resolve_branches

    free = list(exact.free_columns)
    if not free:
        return None
    model = resolve_branches(model)
    low = lower_model(model)
    coords = low.coordinates
    d = len(coords)
    rng = np.random.default_rng(seed + 65537)
    box = sample_box(low.program, model.sample_ranges)
    top = max((k for _, k in exact.independent_rows), default=0)
    stack = []
    for _ in range(points):
        for _attempt in range(20):
            pt = random_point(low.program, rng, model.inputs, dict(model.input_orders), PRIME,
                              box)
            try:
                M, labels = taylor_rows(low, pt, top)
                break
            except ZeroDivisionError:
                continue
        else:
            return None
        stack.append(M[[labels.index(r) for r in exact.independent_rows]])
    K = nullspace_mod(np.vstack(stack))
    if len(K) != len(free):
        return None
    # nullspace_mod's basis is reduced at its own free columns; they must be the exact
    # kernel's, else the constant fields span something else
    # a small bound: a large rational coefficient then fails (numbers from a real point
    # instead) rather than being rebuilt wrongly (about 2 * 1024^2 / p of the residues pass)
    half = 1024
    vectors = []
    for j, c in enumerate(free):
        if K[j, c] != 1:
            return None
        vec = {}
        for i in range(d):
            a = int(K[j, i]) % PRIME
            if a == 0:
                continue
            # rational reconstruction of a small rational
            r0, r1, s0, s1 = PRIME, a, 0, 1
            while r1 > half:
                q = r0 // r1
                r0, r1, s0, s1 = r1, r0 - q * r1, s1, s0 - q * s1
            if s1 == 0 or abs(s1) > half:
                return None
            vec[coords[i]] = float(Fraction(r1, s1))
        vectors.append(vec)
    return NumericKernel({}, tuple(vectors), 0.0)


def numeric_kernel(model, exact: ExactRank, seed: int = 0, max_resample: int = 10,
                   max_condition: float = 1e12, digits=(50, 120)) -> NumericKernel:
    """Basis of the kernel of the EOJ of ``model`` at a random real point (Taylor-mode rows in
    floating point, :func:`evaluate_series` with ``p = None``), in the reduced form of the exact
    kernel of ``exact``: the same free columns and zero pattern, so the two bases are the same
    vector fields.

    No threshold decides anything here: the dimension and the pattern come from ``exact``, and
    only the values are computed in floating point at the point. Rows of high derivative order
    are ill-conditioned in double precision; where the rows' condition number exceeds
    ``max_condition`` they are computed again at the same point with ``digits`` decimal digits
    (``mpmath``), each allowed a condition number up to ``10 ** (digits - 12)``. Points where
    even that fails, or that meet a vanishing denominator, are drawn again.
    """
    from .model import resolve_branches

    model = resolve_branches(model)
    coords = tuple(model.coordinates)
    free = list(exact.free_columns)
    if not free:
        return NumericKernel({}, (), 0.0)
    piv = [c for c in range(len(coords)) if c not in set(free)]
    const = constant_kernel(model, exact, seed)
    if const is not None:
        return const
    low = lower_model(model)
    rng = np.random.default_rng(seed)
    top = max((k for _, k in exact.independent_rows), default=0)

    def rows(S):
        return [list(S[low.h_nodes[i], k, 1:]) for i, k in exact.independent_rows]

    for _attempt in range(max_resample):
        pt = real_point(low.program, rng, model.sample_ranges, model.inputs,
                        dict(model.input_orders))
        try:
            got = _solve_reduced(rows(evaluate_series(low, pt, top, None)), piv, free,
                                 max_condition)
            for dps in digits:
                if got is not None:
                    break
                import mpmath

                with mpmath.workdps(dps):
                    got = _solve_reduced(rows(evaluate_series(low, pt, top, None, dps)), piv,
                                         free, 10.0 ** (dps - 12), mpmath.mp)
        except (ZeroDivisionError, ValueError, OverflowError):
            continue
        if got is None:
            continue
        vecs, residual = got
        vectors = []
        for j, v in enumerate(vecs):
            v[exact.kernel[j] == 0] = 0.0  # exact zeros (the pattern of the exact kernel)
            vectors.append({coords[i]: float(v[i]) for i in range(len(coords)) if v[i] != 0})
        every = {**pt.values, **{u: c[0] for u, c in pt.inputs.items()}}
        order = list(coords) + list(model.inputs) + list(model.parameters)
        shown = {x: every[x] for x in order if x in every}
        shown.update({x: v for x, v in every.items() if x not in shown})
        return NumericKernel(shown, tuple(vectors), residual)
    raise RuntimeError(f"{max_resample} real points all met a singular or ill-conditioned "
                       "row set")
