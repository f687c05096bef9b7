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

__all__ = ["evaluate", "MAX_LENGTH", "MAX_NODES"]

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
