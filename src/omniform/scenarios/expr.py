"""Safe evaluation of the small arithmetic expressions allowed in scenario files (``3*pi/4``).

Only numbers, ``pi``, ``e``, ``+ - * / **`` and ``sqrt``/``radians``/``deg`` of one argument are
allowed; the text is at most :data:`MAX_LENGTH` characters and :data:`MAX_NODES` syntax nodes,
so nothing can take long or nest deeply. Every failure (a division by zero, an overflow such as
``10**400``, a result that is not finite) is a :class:`ValueError` with the reason.
"""

from __future__ import annotations

import ast
import math
import operator

__all__ = ["evaluate", "evaluate_exact", "MAX_LENGTH", "MAX_NODES", "MAX_MAGNITUDE", "MAX_EXPONENT", "MAX_BITS"]

#: Longest expression accepted, characters.
MAX_LENGTH = 200
#: Most syntax nodes in an expression.
MAX_NODES = 64

_BINOPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY = {ast.UAdd: operator.pos, ast.USub: operator.neg}
_NAMES = {"pi": math.pi, "e": math.e}
_FUNCS = {"sqrt": math.sqrt, "radians": math.radians, "deg": math.radians}


def evaluate(text: str) -> float:
    """Evaluate ``text`` made of numbers, ``pi``, ``e``, ``+ - * / **`` and ``sqrt``/``radians``.

    Raises
    ------
    ValueError
        For anything else, and for arithmetic that fails or does not give a finite number.
    """
    shown = text if len(text) <= 60 else text[:57] + "..."
    if len(text) > MAX_LENGTH:
        raise ValueError(f"expression of {len(text)} characters is too long (at most {MAX_LENGTH}): {shown!r}")

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id in _NAMES:
            return _NAMES[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            return _UNARY[type(node.op)](ev(node.operand))
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCS
            and len(node.args) == 1
            and not node.keywords
        ):
            return _FUNCS[node.func.id](ev(node.args[0]))
        raise ValueError(f"not a number or arithmetic expression: {shown!r}")

    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError):
        raise ValueError(f"not a number or arithmetic expression: {shown!r}") from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise ValueError(f"expression too complex (more than {MAX_NODES} terms): {shown!r}")
    try:
        value = ev(tree)
    except ValueError as exc:
        if str(exc).startswith("not a number"):
            raise
        raise ValueError(f"cannot evaluate {shown!r}: {exc}") from None
    except ZeroDivisionError:
        raise ValueError(f"division by zero in {shown!r}") from None
    except OverflowError:
        raise ValueError(f"overflow in {shown!r}: the value is too large") from None
    except (ArithmeticError, TypeError, RecursionError) as exc:  # e.g. sqrt(-1), complex powers
        raise ValueError(f"cannot evaluate {shown!r}: {exc}") from None
    if isinstance(value, complex) or not math.isfinite(value):
        raise ValueError(f"{shown!r} is not a finite real number")
    return value


#: Largest magnitude of a number written in an exact expression (a design dimension).
MAX_MAGNITUDE = 1e12
#: Largest integer exponent in an exact expression (``x**n``).
MAX_EXPONENT = 8
#: Largest numerator or denominator, in bits, of a power of a rational inside an exact
#: expression (the final value is bounded by :data:`MAX_MAGNITUDE`; this bounds the work on the
#: way there).
MAX_BITS = 1024


def evaluate_exact(text, names=None, where: str = "value"):
    """Parse a number or small expression into an exact sympy expression, never running code.

    The grammar is the one of :func:`evaluate` — numbers, ``pi``, ``e``, ``+ - * / **``,
    ``sqrt`` — plus the symbols named in ``names`` (e.g. a design family's parameter). The
    expression is built from its syntax tree node by node with sympy's constructors: nothing is
    handed to ``sympify``, ``eval`` or the parser of any other library. Numbers become exact
    rationals (``0.1`` is ``1/10``). Bounded: at most :data:`MAX_LENGTH` characters and
    :data:`MAX_NODES` nodes, numbers of magnitude at most :data:`MAX_MAGNITUDE`, exponents
    integers or halves of magnitude at most :data:`MAX_EXPONENT`.

    Parameters
    ----------
    text : str, int or float
        The value as written in the file.
    names : dict of str to sympy.Symbol, optional
        Symbols the expression may use.
    where : str
        Field named in error messages.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ValueError
        Naming ``where``, for anything outside the grammar or its bounds, and for a constant
        expression that is not a finite real number.
    """
    import sympy as sp

    names = dict(names or {})
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ValueError(f"{where}: must be a number or an arithmetic expression, got {type(text).__name__}")
    if isinstance(text, (int, float)):
        text = repr(text) if isinstance(text, float) else str(text)
    shown = text if len(text) <= 60 else text[:57] + "..."
    if len(text) > MAX_LENGTH:
        raise ValueError(f"{where}: expression of {len(text)} characters is too long (at most {MAX_LENGTH})")
    if "\x00" in text:
        raise ValueError(f"{where}: a NUL character in {shown!r}")

    def number(value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: not a number or arithmetic expression: {shown!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{where}: {shown!r} is not a finite real number")
        if abs(value) > MAX_MAGNITUDE:
            raise ValueError(f"{where}: the number {value!r} is larger than {MAX_MAGNITUDE:g} in magnitude")
        return sp.Integer(value) if isinstance(value, int) else sp.Rational(repr(value))

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant):
            return number(node.value)
        if isinstance(node, ast.Name):
            if node.id in names:
                return names[node.id]
            if node.id == "pi":
                return sp.pi
            if node.id == "e":
                return sp.E
            known = ", ".join(sorted(names)) or "none"
            raise ValueError(f"{where}: unknown name {node.id!r} in {shown!r} (names allowed: pi, e; parameters: {known})")
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            x = ev(node.operand)
            return -x if isinstance(node.op, ast.USub) else x
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            a, b = ev(node.left), ev(node.right)
            if isinstance(node.op, ast.Add):
                return a + b
            if isinstance(node.op, ast.Sub):
                return a - b
            if isinstance(node.op, ast.Mult):
                return a * b
            if isinstance(node.op, ast.Div):
                if b.is_zero:
                    raise ValueError(f"{where}: division by zero in {shown!r}")
                return a / b
            # a power: the exponent must be a small integer or half-integer constant
            if not (b.is_Rational and (2 * b).is_Integer and abs(b) <= MAX_EXPONENT):
                raise ValueError(f"{where}: exponents must be integers or halves of magnitude at most "
                                 f"{MAX_EXPONENT} in {shown!r}")
            if a.is_zero and b.is_negative:
                raise ValueError(f"{where}: division by zero in {shown!r}")
            if a.is_Rational and max(int(a.p).bit_length(), int(a.q).bit_length()) * abs(b) > MAX_BITS:
                # nested powers ((2**8)**8)**8... stay within the node bound but grow as 8^depth
                raise ValueError(f"{where}: an intermediate value of {shown!r} has more than {MAX_BITS} bits")
            return a ** b
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "sqrt"
                and len(node.args) == 1 and not node.keywords):
            return sp.sqrt(ev(node.args[0]))
        raise ValueError(f"{where}: not a number or arithmetic expression: {shown!r}")

    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError):
        raise ValueError(f"{where}: not a number or arithmetic expression: {shown!r}") from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise ValueError(f"{where}: expression too complex (more than {MAX_NODES} terms): {shown!r}")
    try:
        expr = ev(tree)
    except RecursionError:
        raise ValueError(f"{where}: expression too deeply nested: {shown!r}") from None
    if not expr.free_symbols:
        value = complex(sp.N(expr, 30))
        if value.imag != 0 or not math.isfinite(value.real):
            raise ValueError(f"{where}: {shown!r} is not a finite real number")
        if abs(value.real) > MAX_MAGNITUDE:
            raise ValueError(f"{where}: {shown!r} is larger than {MAX_MAGNITUDE:g} in magnitude")
    return expr
