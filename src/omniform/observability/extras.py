"""Symbolic extras of the observability analysis: the EOJ of eq. (7) and the Lie matrix of
eq. (6) in closed form, certifying minors, factored rank-drop conditions, unobservable
directions as formulas, and the rank on operating sets.

These are the parts that grow with the derivative order, so the analysis runs them after the
exact rank (:mod:`.exact`) and under a time budget (:class:`Budget`): what does not finish is
reported as skipped. Every zero test here is exact (values modulo a prime at random points).
"""

from __future__ import annotations

import itertools
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import sympy as sp
from sympy.simplify.fu import TR8, TR10i

from .exact import matrix_generic_rank, matrix_values_mod, rank_mod
from .model import ObservabilityModel, derivative_symbol

__all__ = [
    "Budget",
    "BudgetExceeded",
    "ExtendedOutputJacobian",
    "Minor",
    "RankDrop",
    "output_derivatives",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "certifying_minors",
    "rank_drop",
    "unobservable_directions",
]


# --------------------------------------------------------------------------------------------
# Time budget
# --------------------------------------------------------------------------------------------


class BudgetExceeded(Exception):
    """Raised inside a step that ran out of its share of the symbolic budget."""


class Budget:
    """A wall-clock budget for the symbolic extras, shared by all of them.

    Each step runs under :meth:`limit`, which interrupts it (``SIGALRM``) when the budget is
    spent. Outside the main thread, where signals are not delivered, steps run to completion
    and only the steps not yet started are skipped.

    Parameters
    ----------
    seconds : float or None
        ``None`` means no limit.
    """

    def __init__(self, seconds: float | None):
        self.seconds = seconds
        self.start = time.perf_counter()
        self.skipped: list[str] = []

    def remaining(self) -> float:
        if self.seconds is None:
            return float("inf")
        return self.seconds - (time.perf_counter() - self.start)

    @contextmanager
    def _alarm(self, seconds: float):
        usable = (seconds != float("inf") and hasattr(signal, "setitimer")
                  and threading.current_thread() is threading.main_thread())
        if not usable:
            yield
            return

        def handler(signum, frame):
            raise BudgetExceeded

        old = signal.signal(signal.SIGALRM, handler)
        signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3))
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)

    def run(self, label: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``, or None (and ``label`` recorded as skipped) when the budget
        runs out before or during it."""
        left = self.remaining()
        if left <= 0:
            self.skipped.append(label)
            return None
        try:
            with self._alarm(left):
                return fn(*args, **kwargs)
        except BudgetExceeded:
            self.skipped.append(label)
            return None


# --------------------------------------------------------------------------------------------
# EOJ and Lie matrix in closed form
# --------------------------------------------------------------------------------------------


def _input_chain(model: ObservabilityModel, orders: Mapping):
    """Augmented coordinates ``z = (s, u, u', ..., u^(r_u))`` and their rates; the last
    derivative of each input has rate zero."""
    z = list(model.states)
    rates = list(model.f)
    extra = []
    for u in model.inputs:
        r = int(orders.get(u, 0))
        for k in range(r + 1):
            sym = u if k == 0 else derivative_symbol(str(u), k)
            z.append(sym)
            rates.append(derivative_symbol(str(u), k + 1) if k < r else sp.Integer(0))
            if k > 0:
                extra.append(sym)
    return z, rates, extra


def _orders(model: ObservabilityModel, order: int, input_derivatives: bool) -> dict:
    if input_derivatives:
        return {u: order for u in model.inputs}
    return dict(model.input_orders)


def output_derivatives(model: ObservabilityModel, order: int, input_derivatives: bool = False):
    """Time derivatives ``y_i^(k)``, ``k = 0..order``, along ``s' = f(s, u)``.

    Parameters
    ----------
    model : ObservabilityModel
    order : int
        Highest derivative order.
    input_derivatives : bool
        If True every input gets derivative symbols up to ``order`` (``v_dot``, ``v_ddot``,
        ...); otherwise the model's declared input orders apply (none: the paper's eqs. 8-11).

    Returns
    -------
    list of list of sympy.Expr
        ``out[i][k] = y_i^(k)``.
    extra : list of sympy.Symbol
        The input-derivative symbols that appear.
    """
    z, rates, extra = _input_chain(model, _orders(model, order, input_derivatives))
    pairs = [(zj, rj) for zj, rj in zip(z, rates) if rj != 0]
    out = []
    for hi in model.h:
        seq = [hi]
        for _ in range(order):
            prev = seq[-1]
            seq.append(sum((sp.diff(prev, zj) * rj for zj, rj in pairs), sp.Integer(0)))
        out.append(seq)
    used = set().union(*(e.free_symbols for seq in out for e in seq))
    return out, [e for e in extra if e in used]


@dataclass(frozen=True)
class ExtendedOutputJacobian:
    """A stacked gradient matrix (EOJ of eq. 7 or Lie matrix of eq. 6) with its row labels.

    Attributes
    ----------
    matrix : sympy.Matrix, shape (m * (order + 1), n)
    rows : tuple of (int, int)
        ``(output index, derivative order)`` of each row, in eq. (7) order.
    row_labels : tuple of str
        ``d(psi)``, ``d(psi_dot)``, ...
    states : tuple of sympy.Symbol
        Column symbols.
    extra_symbols : tuple of sympy.Symbol
        Input-derivative symbols that appear in the entries.
    """

    matrix: sp.Matrix
    rows: tuple
    row_labels: tuple
    states: tuple
    extra_symbols: tuple = ()


def row_labels(model: ObservabilityModel, rows) -> tuple:
    """``d(y)``, ``d(y_dot)``, ... for ``(output, order)`` pairs."""
    return tuple(f"d({derivative_symbol(model.output_names[i], k)})" for i, k in rows)


def extended_output_jacobian(model: ObservabilityModel, order: int | None = None,
                             input_derivatives: bool = False) -> ExtendedOutputJacobian:
    """Extended output Jacobian of eq. (7): gradients of ``y_i^(k)``, ``k = 0..order``.

    Parameters
    ----------
    model : ObservabilityModel
        Columns are its states (use :meth:`~.model.ObservabilityModel.augmented` for columns
        of unknown parameters).
    order : int, optional
        Highest derivative order; ``n - 1`` by default (Prop. 3).
    input_derivatives : bool
        Give every input derivative symbols instead of the declared orders.

    Returns
    -------
    ExtendedOutputJacobian
        ``m (order + 1) x n``; for one follower of eq. (2) the 6 x 3 matrix of eq. (14).
    """
    order = model.n - 1 if order is None else order
    ders, extra = output_derivatives(model, order, input_derivatives)
    rows = tuple((i, k) for i in range(model.m) for k in range(order + 1))
    mat = sp.Matrix([[sp.diff(ders[i][k], s) for s in model.states] for i, k in rows])
    return ExtendedOutputJacobian(mat, rows, row_labels(model, rows), model.states, tuple(extra))


def lie_observability_matrix(model: ObservabilityModel, order: int | None = None,
                             input_derivatives: bool = False) -> ExtendedOutputJacobian:
    """Hermann-Krener observability matrix of eq. (6), rows ``L_f^k dh_i``.

    Computed from the Lie derivative of one-forms, ``L_f w = (dw^T f)^T + w df`` (for a row
    covector ``w``), starting from ``w = dh_i``; it never differentiates ``h_i^(k)`` as a
    function, so comparing it with the EOJ is a genuine check of eqs. (8)-(11). With input
    derivatives the field is extended by the chain ``u -> u' -> u'' ...`` and the one-forms are
    computed in the extended coordinates, then restricted to the state columns.
    """
    order = model.n - 1 if order is None else order
    z, rates, extra = _input_chain(model, _orders(model, order, input_derivatives))
    F = sp.Matrix(rates)
    dF = F.jacobian(z)
    n = model.n
    rows, data = [], []
    for i, hi in enumerate(model.h):
        w = sp.Matrix([[sp.diff(hi, zj) for zj in z]])
        for k in range(order + 1):
            rows.append((i, k))
            data.append(list(w[:, :n]))
            if k < order:
                w = (w.jacobian(z) * F).T + w * dF
    mat = sp.Matrix(data)
    used = mat.free_symbols
    return ExtendedOutputJacobian(mat, tuple(rows), row_labels(model, rows), model.states,
                                  tuple(e for e in extra if e in used))


# --------------------------------------------------------------------------------------------
# Certifying minors
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Minor:
    """An ``n x n`` minor of the EOJ that certifies full rank where it is nonzero.

    Attributes
    ----------
    rows : tuple of str
        Row labels, in the order used for the determinant (eq. 7 order).
    determinant : sympy.Expr
        Factored determinant in the model's symbols.
    in_output_derivatives : sympy.Expr or None
        The same determinant rewritten with output-derivative symbols (e.g. ``psi_dot``) when
        that is shorter, as the paper writes eq. (13).
    """

    rows: tuple
    determinant: sp.Expr
    in_output_derivatives: sp.Expr | None = None


def _det_berkowitz(m: sp.Matrix) -> sp.Expr:
    """Determinant without sympy's intermediate simplification (which costs seconds on
    trigonometric entries); the caller cancels and factors the result once."""
    from sympy.matrices.utilities import dotprodsimp

    with dotprodsimp(False):
        return m.det(method="berkowitz")


def _det(m: sp.Matrix) -> sp.Expr:
    """Determinant over the field of rational functions (sympy's ``DomainMatrix``), with
    ``sin``/``cos`` of each angle as polynomial variables reduced by ``sin^2 + cos^2 = 1``:
    one fraction, cancelled; much faster than ``Matrix.det`` on trigonometric entries."""
    from sympy.polys.matrices import DomainMatrix

    from .exact import _trig_normal

    m = sp.Matrix(m).applyfunc(_trig_normal)
    circle, to_sym, back = _circle_symbols(m)
    dm = DomainMatrix.from_Matrix(m.xreplace(to_sym).applyfunc(sp.together))
    num, den = sp.fraction(sp.together(dm.domain.to_sympy(dm.det())))
    num, den = _circle_reduce(num, circle), _circle_reduce(den, circle)
    return sp.cancel(num / den).xreplace(back)


def minimal_row_sets(rows_mod: np.ndarray, labels, n: int, max_sets: int) -> list[tuple]:
    """Sets of ``n`` independent rows with the lowest total derivative order.

    The rows of a matrix form a matroid, so choosing rows greedily by increasing order gives a
    basis of least total order; others of the same total order differ from it by exchanging
    rows of equal order. Independence is decided modulo p (``rows_mod``, from
    :func:`~.exact.taylor_rows`); a set found independent there is independent generically.
    """
    order = sorted(range(len(labels)), key=lambda r: (labels[r][1], labels[r][0]))
    kept = []
    for r in order:
        if rank_mod(rows_mod[kept + [r]]) == len(kept) + 1:
            kept.append(r)
        if len(kept) == n:
            break
    if len(kept) < n:
        return []
    found = [tuple(sorted(kept))]
    for i, r in enumerate(kept):
        for s in order:
            if len(found) >= max_sets:
                break
            if s in kept or labels[s][1] != labels[r][1]:
                continue
            cand = tuple(sorted(kept[:i] + [s] + kept[i + 1:]))
            if cand not in found and rank_mod(rows_mod[list(cand)]) == n:
                found.append(cand)
    return found


def _solve_linear(expr: sp.Expr, x: sp.Symbol):
    """Solution of ``expr = 0`` for ``x`` if ``expr`` is affine in ``x``, else None."""
    a = sp.diff(expr, x)
    if a == 0 or x in a.free_symbols:
        return None
    return sp.cancel(-(expr - a * x) / a)


def _rewrite_in_output_derivatives(det, model, ders):
    """Try to write ``det`` with symbols for first output derivatives (as eq. 13 does)."""
    best, best_ops = None, sp.count_ops(det)
    for i, seq in enumerate(ders):
        if len(seq) < 2 or seq[1] == 0:
            continue
        ysym = derivative_symbol(model.output_names[i], 1)
        e = seq[1]
        for x in list(model.inputs) + list(model.parameters) + list(model.states):
            if x not in e.free_symbols or x not in det.free_symbols:
                continue
            sol = _solve_linear(ysym - e, x)
            if sol is None:
                continue
            cand = sp.factor(sp.cancel(det.subs(x, sol)))
            if ysym in cand.free_symbols and x not in cand.free_symbols:
                ops = sp.count_ops(cand)
                if ops < best_ops:
                    best, best_ops = cand, ops
    return best


def certifying_minors(model: ObservabilityModel, row_sets, labels, input_derivatives=False):
    """Closed forms of the minors on ``row_sets`` (indices into ``labels``).

    Returns
    -------
    list of Minor
    """
    top = max(labels[r][1] for rs in row_sets for r in rs)
    ders, _ = output_derivatives(model, top, input_derivatives)
    out = []
    for rs in row_sets:
        mat = sp.Matrix([[sp.diff(ders[labels[r][0]][labels[r][1]], s) for s in model.states]
                         for r in rs])
        det = tidy(sp.factor(_det(mat)))
        out.append(Minor(row_labels(model, [labels[r] for r in rs]), det,
                         _rewrite_in_output_derivatives(det, model, ders)))
    return out


# --------------------------------------------------------------------------------------------
# Rank-drop conditions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RankDrop:
    """Where the rank of one block falls below its dimension.

    The rank drops exactly where every expression of ``all_of`` vanishes (each is the numerator
    of an ``n x n`` minor after eliminating constant rows, factored; denominators and factors
    that cannot vanish are removed). ``reduced`` restates the same set after solving the first
    condition for ``solved_for``: ``solved_for = solution`` together with ``reduced == 0``.

    Attributes
    ----------
    all_of : tuple of sympy.Expr
    solved_for : sympy.Symbol or None
    solution : sympy.Expr or None
    reduced : tuple of sympy.Expr
    never : bool
        True when the rank cannot drop (some condition is a nonzero constant).
    """

    all_of: tuple
    solved_for: sp.Symbol | None = None
    solution: sp.Expr | None = None
    reduced: tuple = ()
    never: bool = False


def _nonvanishing(factor: sp.Expr) -> bool:
    if factor.is_number:
        return factor != 0
    base = factor.base if factor.is_Pow else factor
    return bool(base.is_positive) or bool(factor.is_positive)


def _clean_factor(expr: sp.Expr) -> sp.Expr:
    """Numerator of ``expr`` with constants and non-vanishing factors removed, factored."""
    num = sp.numer(sp.together(expr))
    if num == 0:
        return sp.Integer(0)
    _, factors = sp.factor_list(num)
    keep = [b for b, _ in factors if not _nonvanishing(b)]
    if not keep:
        return sp.Integer(1)
    return sp.Mul(*keep)


def _eliminate_constant_rows(mat: sp.Matrix):
    """Split off the constant rows: ``rank(mat) = r0 + rank(reduced)``, exactly."""
    const = [i for i in range(mat.rows) if all(e.is_number for e in mat.row(i))]
    other = [i for i in range(mat.rows) if i not in const and any(e != 0 for e in mat.row(i))]
    if not const:
        return 0, mat.extract(other, list(range(mat.cols)))
    c = mat.extract(const, list(range(mat.cols)))
    rref, pivots = c.rref()
    r0 = len(pivots)
    free = [j for j in range(mat.cols) if j not in pivots]
    reduced_rows = []
    for i in other:
        row = mat.row(i)
        for p_row, p in enumerate(pivots):
            row = row - row[p] * rref.row(p_row)
        reduced_rows.append([sp.cancel(row[j]) for j in free])
    red = sp.Matrix(reduced_rows) if reduced_rows else sp.zeros(0, len(free))
    return r0, red


def tidy(expr: sp.Expr) -> sp.Expr:
    """Shortest of ``expr`` and two cheap trigonometric rewritings of it, factored.

    The rewritings expand every ``sin``/``cos`` of a sum and collect products back into
    ``sin``/``cos`` of sums (``TR10i``), optionally after turning products into sums (``TR8``);
    ``trigsimp`` would do better on paper but takes seconds per expression.
    """
    if expr.is_number or not expr.has(sp.sin, sp.cos, sp.tan):
        return sp.factor(expr)
    cand = [expr]
    try:
        expanded = sp.factor(sp.expand_trig(expr))
        cand.append(sp.factor(TR10i(expanded)))
        cand.append(sp.factor(TR10i(sp.expand(TR8(expanded)))))
    except (sp.PolynomialError, NotImplementedError):
        pass
    return min(cand, key=sp.count_ops)


#: Conditions up to this many operations are rewritten with :func:`tidy` (``sin``/``cos`` of
#: sums, seconds on long expressions); longer ones are only factored.
TIDY_OPS = 300


def _present(expr: sp.Expr) -> sp.Expr:
    return tidy(expr) if sp.count_ops(expr) <= TIDY_OPS else sp.factor(sp.expand_trig(expr))


class _LazyRows:
    """Closed-form EOJ rows ``d(y_i^(k))`` formed only up to the highest order asked for."""

    def __init__(self, model: ObservabilityModel, input_derivatives: bool):
        self.model, self.input_derivatives = model, input_derivatives
        self.top, self.ders = -1, None

    def row(self, i: int, k: int) -> list:
        if k > self.top:
            self.ders, _ = output_derivatives(self.model, k, self.input_derivatives)
            self.top = k
        return [sp.diff(self.ders[i][k], s) for s in self.model.states]


def rank_drop(model: ObservabilityModel, input_derivatives: bool = False, seed: int = 0,
              max_conditions: int = 8, max_combinations: int = 2000) -> RankDrop:
    """Factored conditions under which the rank of a full-rank block drops.

    The rows are chosen by the exact engine: the Taylor-mode EOJ modulo p at two random points
    (:func:`~.exact.taylor_rows`) tells which rows are constant (equal at both points) and which
    sets of ``n`` rows have a nonzero minor; only the rows of those minors are formed in closed
    form (up to their own derivative order, not ``n - 1``), and only their determinants are
    computed and factored. With ``C`` the constant rows (rank ``r0``), the rank is
    ``r0 + rank`` of the other rows reduced by ``C``, so it drops exactly where every minor made
    of ``r0`` independent constant rows and ``n - r0`` others vanishes; up to ``max_conditions``
    of these (lowest derivative orders first, of at most ``max_combinations`` candidates) are
    returned, numerators with constant and non-vanishing factors removed.
    """
    from .exact import PRIME, _echelon, lower_model, random_point, sample_box, taylor_rows
    from .model import resolve_branches

    model = resolve_branches(model)
    work = model.with_input_orders(model.n - 1) if input_derivatives else model
    low = lower_model(work)
    box = sample_box(low.program, work.sample_ranges)
    rng = np.random.default_rng(seed)
    n = model.n
    pts = []
    while len(pts) < 2:
        for _attempt in range(50):
            try:
                pts.append(taylor_rows(low, random_point(low.program, rng, work.inputs,
                                                         dict(work.input_orders), PRIME, box),
                                       n - 1))
                break
            except ZeroDivisionError:
                continue
        else:
            raise RuntimeError("50 random points all met a vanishing denominator")
    (A, labels), (B, _) = pts
    by_order = sorted(range(len(labels)), key=lambda r: (labels[r][1], labels[r][0]))
    const = [r for r in by_order if np.array_equal(A[r], B[r])]
    _, _, const_basis = _echelon(A, PRIME, const)
    k = n - len(const_basis)
    if k == 0:
        return RankDrop(all_of=(), never=True)
    others = [r for r in by_order if r not in const and (A[r].any() or B[r].any())]
    lazy = _LazyRows(model, input_derivatives)
    conds = []
    for count, combo in enumerate(itertools.combinations(others, k)):
        if count >= max_combinations:
            break
        rows = list(const_basis) + list(combo)
        if all(len(_echelon(M[rows], PRIME)[1]) < n for M in (A, B)):
            continue  # this minor vanishes identically (exactly, modulo p)
        mat = sp.Matrix([lazy.row(*labels[r]) for r in rows])
        c = _clean_factor(_det(mat))
        if c == 1 or (c.is_number and c != 0):
            return RankDrop(all_of=(), never=True)
        if c != 0 and c not in conds:
            conds.append(c)
        if len(conds) >= max_conditions:
            break
    states, parameters = set(model.states), set(model.parameters)
    conds = sorted((_clean_factor(_present(c)) for c in conds), key=sp.count_ops)
    if len(conds) < 2:
        return RankDrop(all_of=tuple(conds))
    first = conds[0]
    if first.is_Mul:
        # A product vanishes on a union of sets: solving it for one symbol would lose branches.
        return RankDrop(tuple(conds))
    # Solve the simplest condition for an input (parameters if no input will do) it is affine
    # in, and keep the choice that leaves the shortest remaining conditions. Candidates are
    # compared on a cheap expansion; only the winner is tidied.
    free = sorted(first.free_symbols, key=str)
    inputs = [x for x in free if x not in states and x not in parameters]
    params = [x for x in free if x in parameters]
    best = None
    for pool in (inputs, params):
        for x in pool:
            sol = _solve_linear(first, x)
            if sol is None:
                continue
            red_c = []
            for c in conds[1:]:
                r = _clean_factor(sp.expand_trig(c.subs(x, sol)))
                if r != 0 and r not in red_c:
                    red_c.append(r)
            ops = sum(sp.count_ops(r) for r in red_c)
            if best is None or ops < best[0]:
                best = (ops, x, sol, red_c)
        if best is not None:
            break
    if best is None:
        return RankDrop(tuple(conds))
    reduced = tuple(_clean_factor(_present(r)) for r in best[3])
    return RankDrop(tuple(conds), best[1], tidy(best[2]), reduced)


# --------------------------------------------------------------------------------------------
# Unobservable directions in closed form
# --------------------------------------------------------------------------------------------


def _circle_reduce(expr: sp.Expr, circle: list) -> sp.Expr:
    """Reduce a polynomial by the relations ``(z, z^2)`` of ``circle``: ``sin^2 = 1 - cos^2``
    for each angle, ``r^2 = Q`` for each square root ``r = sqrt(Q)``."""
    for z, square in circle:
        if expr.has(z):
            expr = sp.rem(sp.expand(expr), z**2 - square, z)
    return sp.expand(expr)


def _circle_symbols(expr):
    """Polynomial variables for ``sin``/``cos`` of each angle and for each square root of
    ``expr``: the relations ``(z, z^2)`` (:func:`_circle_reduce`), the substitution into the
    variables and the one back."""
    trig = sorted({a.args[0] for a in expr.atoms(sp.sin, sp.cos)}, key=str)
    circle, to_sym, back = [], {}, {}
    for a in trig:
        s_sym, c_sym = sp.Dummy("s"), sp.Dummy("c")
        circle.append((s_sym, 1 - c_sym**2))
        to_sym[sp.sin(a)], to_sym[sp.cos(a)] = s_sym, c_sym
        back[s_sym], back[c_sym] = sp.sin(a), sp.cos(a)
    roots = {}
    for a in expr.atoms(sp.Pow):
        if a.exp.is_Rational and a.exp.q == 2:
            roots.setdefault(a.base, []).append(a)
    for base in sorted(roots, key=str):
        r = sp.Dummy("r")
        circle.append((r, base.xreplace(to_sym)))
        back[r] = sp.sqrt(base)
        for a in roots[base]:
            to_sym[a] = r ** int(2 * a.exp)
    return circle, to_sym, back


def circle_simplify(expr: sp.Expr) -> sp.Expr:
    """``expr`` as one fraction with ``sin``/``cos`` of each angle reduced by
    ``sin^2 + cos^2 = 1``, cancelled and factored (cheaper than ``simplify`` and canonical for
    the numerator)."""
    from .exact import _trig_normal

    expr = _trig_normal(sp.sympify(expr))
    circle, to_sym, back = _circle_symbols(expr)
    num, den = sp.fraction(sp.together(expr.xreplace(to_sym)))
    num, den = _circle_reduce(num, circle), _circle_reduce(den, circle)
    return tidy(sp.cancel(num / den).xreplace(back))


def unobservable_directions(model: ObservabilityModel, independent_rows, free_columns,
                            input_derivatives: bool = False) -> list[dict]:
    """Basis of the kernel of the EOJ as vector fields on the coordinates.

    The kernel of the whole EOJ is the kernel of any set of rows that spans its row space, so
    only the rows ``independent_rows`` (``(output, order)``, found exactly) are formed, with
    ``sin``/``cos`` of each angle as polynomial variables. Their kernel is computed over the
    field of rational functions (sympy's ``DomainMatrix``); each basis vector is cleared of
    denominators, reduced with ``sin^2 + cos^2 = 1`` and divided by the common factor of its
    components. ``free_columns`` is accepted for the dimension check only.

    Returns
    -------
    list of dict of sympy.Symbol to sympy.Expr
        Nonzero components only.
    """
    from .exact import _trig_normal

    coords = model.states
    d = len(coords)
    if not independent_rows:
        return [{coords[c]: sp.Integer(1)} for c in free_columns]
    top = max(k for _, k in independent_rows)
    ders, _ = output_derivatives(model, top, input_derivatives)
    mat = sp.Matrix([[_trig_normal(sp.diff(ders[i][k], s)) for s in coords]
                     for i, k in independent_rows])
    circle, to_sym, back = _circle_symbols(mat)
    mat = mat.xreplace(to_sym).applyfunc(sp.together)
    from sympy.polys.matrices import DomainMatrix

    dm = DomainMatrix.from_Matrix(mat)
    kernel = dm.to_field().nullspace().to_Matrix() if dm.domain.is_Exact else None
    if kernel is None:  # pragma: no cover - every lowered model has an exact domain
        raise ValueError("inexact entries")
    if kernel.rows != len(free_columns):
        raise RuntimeError(f"the closed-form kernel has dimension {kernel.rows}, the exact one "
                           f"{len(free_columns)}")
    out = []
    for row in range(kernel.rows):
        comps = {k: kernel[row, k] for k in range(d) if kernel[row, k] != 0}
        fr = {k: sp.fraction(sp.together(e)) for k, e in comps.items()}
        den = sp.lcm([dd for _, dd in fr.values()])
        polys = {k: _circle_reduce(sp.cancel(nn * den / dd), circle) for k, (nn, dd) in
                 fr.items()}
        nonzero = {k: e for k, e in polys.items() if e != 0}
        if not nonzero:  # pragma: no cover - a kernel basis vector is nonzero
            continue
        g = sp.Integer(0)
        for e in nonzero.values():
            g = sp.gcd(g, e)
        vec = {}
        for k in sorted(nonzero):
            e = sp.factor(sp.cancel(nonzero[k] / g)).xreplace(back)
            vec[coords[k]] = tidy(e)
        neg = sum(e.could_extract_minus_sign() for e in vec.values()) * 2
        first = next(iter(vec.values()))
        if neg > len(vec) or (neg == len(vec) and first.could_extract_minus_sign()):
            vec = {k: -e for k, e in vec.items()}
        out.append(vec)
    return out


def rank_on(matrix: sp.Matrix, substitutions: Mapping, seed: int = 0) -> int:
    """Exact generic rank of ``matrix`` on the set defined by ``substitutions``."""
    subs = {sp.sympify(k): sp.sympify(v) for k, v in dict(substitutions).items()}
    m = matrix.subs(subs)
    return matrix_generic_rank(m, sorted(m.free_symbols, key=str), seed)
