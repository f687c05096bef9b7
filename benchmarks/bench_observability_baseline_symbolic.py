"""Baseline for ``bench_observability_engine.py``: the former single-module observability engine
(sympy derivatives to order n - 1, floating-point rank at random points with a 1e-8 threshold),
kept verbatim as it was before the exact engine replaced it. Not used by the package.

Symbolic observability analysis with the extended output Jacobian (paper Sec. III).

The engine works on any nonlinear model ``s' = f(s, u)``, ``y = h(s)`` written as sympy
expressions (:class:`ObservabilityModel`) and computes

* the extended output Jacobian (EOJ) of eq. (7): the state gradients of every output and of its
  time derivatives up to order ``n - 1``, the inputs either held constant (the paper's setting)
  or with their time derivatives as extra symbols (:func:`extended_output_jacobian`);
* the Hermann-Krener observability matrix of eq. (6), built independently from Lie derivatives
  of the output one-forms, ``L_f^k dh`` (:func:`lie_observability_matrix`);
* the generic rank, evaluated at random points (:func:`generic_rank`);
* the ``n x n`` minors that certify full rank (Remark 1: one nonsingular ``n x n`` submatrix
  suffices), chosen with the lowest derivative orders first, so that on the leader-follower
  model it finds the paper's ``J_bar`` of eq. (12);
* factored, the conditions under which the rank drops (all ``n x n`` minors vanish).

Systems that split into independent subsystems (each output and each state rate depends only on
the states of its own block) are analysed block by block: the EOJ is then block diagonal up to a
permutation, its rank is the sum of the block ranks and each block needs derivatives only up to
its own dimension minus one. The ``q``-follower model of eq. (2) splits into ``q`` blocks of
three states, which keeps the analysis fast for any ``q``.

Rows of an EOJ are ordered as in eq. (7) and eq. (14): output by output, and for each output by
increasing derivative order, ``[dy_1, dy_1', ..., dy_2, dy_2', ...]``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import sympy as sp
from sympy.simplify.fu import TR8, TR10i

__all__ = [
    "ObservabilityModel",
    "ExtendedOutputJacobian",
    "Minor",
    "RankDrop",
    "BlockAnalysis",
    "ObservabilityAnalysis",
    "derivative_symbol",
    "output_derivatives",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "find_blocks",
    "generic_rank",
    "analyse",
    "rank_on",
    "leader_follower_model",
    "leader_follower_operating_points",
]


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------


def _as_tuple(x) -> tuple:
    if isinstance(x, sp.MatrixBase):
        return tuple(x)
    if isinstance(x, (sp.Basic, str)):
        return (x,)
    return tuple(x)


@dataclass(frozen=True)
class ObservabilityModel:
    """A nonlinear model ``s' = f(s, u)``, ``y = h(s)`` in sympy (paper eq. 5).

    Parameters
    ----------
    states : sequence of sympy.Symbol
        State symbols ``s``, in order; ``n = len(states)``.
    inputs : sequence of sympy.Symbol
        Input symbols ``u``. The analysis holds them constant unless asked to treat their time
        derivatives as extra symbols.
    f : sequence of sympy.Expr
        State rates, ``len(f) == n``.
    h : sequence of sympy.Expr
        Outputs, functions of the states (and parameters) only; ``m = len(h)``.
    parameters : sequence of sympy.Symbol, optional
        Constant parameters. If empty, every other free symbol of ``f`` and ``h`` is taken as a
        parameter, sorted by name.
    output_names : sequence of str, optional
        Labels of the outputs. By default an output that is a state symbol is named after it and
        the others ``y1, y2, ...``.
    name : str
        Shown in reports.
    sample_ranges : mapping of sympy.Symbol to (low, high), optional
        Where random points are drawn for the generic rank. Symbols not listed are drawn from
        ``(0.5, 2)`` if declared positive and from ``(-2, 2)`` otherwise.
    """

    states: tuple
    inputs: tuple
    f: tuple
    h: tuple
    parameters: tuple = ()
    output_names: tuple = ()
    name: str = "model"
    sample_ranges: tuple = ()

    def __post_init__(self):
        states = _as_tuple(self.states)
        inputs = _as_tuple(self.inputs)
        f = tuple(sp.sympify(e) for e in _as_tuple(self.f))
        h = tuple(sp.sympify(e) for e in _as_tuple(self.h))
        if len(f) != len(states):
            raise ValueError(f"f has {len(f)} entries but there are {len(states)} states")
        if not h:
            raise ValueError("the model needs at least one output")
        known = set(states) | set(inputs)
        for e in h:
            bad = e.free_symbols & set(inputs)
            if bad:
                raise ValueError(f"output {e} depends on inputs {sorted(map(str, bad))}; "
                                 "h must be a function of the states and parameters only")
        params = _as_tuple(self.parameters)
        if not params:
            free = set().union(*(e.free_symbols for e in f + h)) - known
            params = tuple(sorted(free, key=str))
        names = tuple(self.output_names)
        if not names:
            names = tuple(str(e) if e in states else f"y{i + 1}" for i, e in enumerate(h))
        if len(names) != len(h):
            raise ValueError("output_names must have one label per output")
        ranges = self.sample_ranges
        if isinstance(ranges, Mapping):
            ranges = tuple(ranges.items())
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "f", f)
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "output_names", names)
        object.__setattr__(self, "sample_ranges", tuple(ranges))

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of outputs."""
        return len(self.h)


def derivative_symbol(name: str, order: int, **assumptions) -> sp.Symbol:
    """Symbol for the ``order``-th time derivative of ``name``: ``x``, ``x_dot``, ``x_ddot``,
    ``x_d3``, ..."""
    if order == 0:
        return sp.Symbol(name, **assumptions)
    suffix = {1: "dot", 2: "ddot"}.get(order, f"d{order}")
    return sp.Symbol(f"{name}_{suffix}")


def _input_chain(model: ObservabilityModel, depth: int):
    """Augmented coordinates ``z = (s, u, u', ..., u^(depth))`` and their rates."""
    z = list(model.states)
    rates = list(model.f)
    extra = []
    if depth > 0:
        for k in range(depth + 1):
            level = [u if k == 0 else derivative_symbol(str(u), k) for u in model.inputs]
            z += level
            if k > 0:
                extra += level
        for k in range(depth + 1):
            rates += [derivative_symbol(str(u), k + 1) for u in model.inputs]
    return z, rates, extra


def output_derivatives(model: ObservabilityModel, order: int, input_derivatives: bool = False):
    """Time derivatives ``y_i^(k)``, ``k = 0..order``, along ``s' = f(s, u)``.

    Parameters
    ----------
    model : ObservabilityModel
    order : int
        Highest derivative order.
    input_derivatives : bool
        If False the inputs are held constant (the paper's eqs. 8-11). If True, ``u^(k)`` enter
        as extra symbols named by :func:`derivative_symbol` (``v_dot``, ``v_ddot``, ...).

    Returns
    -------
    list of list of sympy.Expr
        ``out[i][k] = y_i^(k)``.
    extra : list of sympy.Symbol
        The input-derivative symbols that appear (empty with constant inputs).
    """
    depth = order if input_derivatives else 0
    z, rates, extra = _input_chain(model, depth)
    out = []
    for hi in model.h:
        seq = [hi]
        for _ in range(order):
            prev = seq[-1]
            seq.append(sum((sp.diff(prev, zj) * rj for zj, rj in zip(z, rates)), sp.Integer(0)))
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


def _row_labels(model, rows):
    return tuple(f"d({derivative_symbol(model.output_names[i], k)})" for i, k in rows)


def extended_output_jacobian(model: ObservabilityModel, order: int | None = None,
                             input_derivatives: bool = False) -> ExtendedOutputJacobian:
    """Extended output Jacobian of eq. (7): gradients of ``y_i^(k)``, ``k = 0..order``.

    Parameters
    ----------
    model : ObservabilityModel
    order : int, optional
        Highest derivative order; ``n - 1`` by default (Prop. 3).
    input_derivatives : bool
        Treat input derivatives as symbols instead of holding inputs constant.

    Returns
    -------
    ExtendedOutputJacobian
        ``m (order + 1) x n``; for one follower of eq. (2) the 6 x 3 matrix of eq. (14).
    """
    order = model.n - 1 if order is None else order
    ders, extra = output_derivatives(model, order, input_derivatives)
    rows = tuple((i, k) for i in range(model.m) for k in range(order + 1))
    mat = sp.Matrix([[sp.diff(ders[i][k], s) for s in model.states] for i, k in rows])
    return ExtendedOutputJacobian(mat, rows, _row_labels(model, rows), model.states, tuple(extra))


def lie_observability_matrix(model: ObservabilityModel, order: int | None = None,
                             input_derivatives: bool = False) -> ExtendedOutputJacobian:
    """Hermann-Krener observability matrix of eq. (6), rows ``L_f^k dh_i``.

    Computed from the Lie derivative of one-forms, ``L_f w = (dw^T f)^T + w df`` (for a row
    covector ``w``), starting from ``w = dh_i``; it never differentiates ``h_i^(k)`` as a
    function, so comparing its rank with the EOJ's is a genuine check of eqs. (8)-(11).

    With ``input_derivatives`` the field is extended by the chain ``u -> u' -> u'' ...`` and the
    one-forms are computed in the extended coordinates, then restricted to the state columns.

    Returns
    -------
    ExtendedOutputJacobian
    """
    order = model.n - 1 if order is None else order
    depth = order if input_derivatives else 0
    z, rates, extra = _input_chain(model, depth)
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
    return ExtendedOutputJacobian(mat, tuple(rows), _row_labels(model, rows), model.states,
                                  tuple(e for e in extra if e in used))


# --------------------------------------------------------------------------------------------
# Block structure
# --------------------------------------------------------------------------------------------


def find_blocks(model: ObservabilityModel) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """Split the model into independent subsystems.

    States ``s_a`` and ``s_b`` are linked when ``s_b`` appears in ``f_a`` or when both appear in
    the same output. Each connected component whose rates depend only on its own states is a
    block; its outputs are those that depend on its states. Outputs that depend on no state
    are dropped (they carry no information about ``s``).

    Returns
    -------
    list of (state indices, output indices)
        Ordered by the first state of each block.
    """
    n = model.n
    idx = {s: i for i, s in enumerate(model.states)}
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(a, b):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    for a, fa in enumerate(model.f):
        for s in fa.free_symbols:
            if s in idx:
                union(a, idx[s])
    out_states = []
    for hi in model.h:
        ss = [idx[s] for s in hi.free_symbols if s in idx]
        out_states.append(ss)
        for b in ss[1:]:
            union(ss[0], b)
    comps: dict[int, list[int]] = {}
    for a in range(n):
        comps.setdefault(find(a), []).append(a)
    blocks = []
    for root in sorted(comps):
        st = tuple(comps[root])
        outs = tuple(i for i, ss in enumerate(out_states) if ss and find(ss[0]) == root)
        blocks.append((st, outs))
    return blocks


def _sub_model(model: ObservabilityModel, states_idx, outputs_idx) -> ObservabilityModel:
    states = tuple(model.states[i] for i in states_idx)
    f = tuple(model.f[i] for i in states_idx)
    h = tuple(model.h[i] for i in outputs_idx)
    used = set().union(*(e.free_symbols for e in f + h)) if (f or h) else set()
    inputs = tuple(u for u in model.inputs if u in used)
    params = tuple(p for p in model.parameters if p in used)
    names = tuple(model.output_names[i] for i in outputs_idx)
    return ObservabilityModel(states, inputs, f, h, params, names, model.name,
                              model.sample_ranges)


# --------------------------------------------------------------------------------------------
# Numerics: random points, generic rank
# --------------------------------------------------------------------------------------------


def _symbols_of(matrix_or_exprs, model: ObservabilityModel, extra=()):
    """All symbols that can appear, in a fixed order: states, inputs, extra, parameters."""
    order = list(model.states) + list(model.inputs) + list(extra) + list(model.parameters)
    seen, out = set(), []
    for s in order:
        if s not in seen:
            seen.add(s)
            out.append(s)
    exprs = matrix_or_exprs.free_symbols if hasattr(matrix_or_exprs, "free_symbols") else set()
    out += sorted(exprs - seen, key=str)
    return out


def _sample(symbols, ranges: Mapping, n_points: int, rng: np.random.Generator) -> np.ndarray:
    cols = []
    for s in symbols:
        if s in ranges:
            lo, hi = ranges[s]
        elif s.is_positive:
            lo, hi = 0.5, 2.0
        else:
            lo, hi = -2.0, 2.0
        cols.append(rng.uniform(lo, hi, n_points))
    return np.stack(cols, axis=-1) if cols else np.zeros((n_points, 0))


def _numeric(matrix: sp.Matrix, symbols, points: np.ndarray) -> np.ndarray:
    """Evaluate ``matrix`` at each row of ``points`` -> (P, rows, cols)."""
    fn = sp.lambdify(symbols, matrix, modules="numpy", cse=True)
    vals = [np.asarray(fn(*p), dtype=float) for p in points]
    return np.stack(vals).reshape(len(points), *matrix.shape)


def _rank(a: np.ndarray, rtol: float = 1e-8) -> int:
    if a.size == 0:
        return 0
    sv = np.linalg.svd(a, compute_uv=False)
    return int(np.sum(sv > rtol * max(sv[0], 1e-300))) if sv[0] > 1e-12 else 0


def generic_rank(matrix: sp.Matrix, symbols, n_points: int = 5, seed: int = 0,
                 ranges: Mapping | None = None, rtol: float = 1e-8) -> int:
    """Generic rank of a symbolic matrix: the largest numeric rank at random points.

    A matrix of analytic functions has its generic rank everywhere outside a closed set of
    measure zero, so random points find it with probability one; ``rtol`` guards against
    round-off in the singular values.

    Parameters
    ----------
    matrix : sympy.Matrix
    symbols : sequence of sympy.Symbol
        Every free symbol of ``matrix``.
    n_points : int
    seed : int
    ranges : mapping of sympy.Symbol to (low, high), optional
    rtol : float
        Singular values below ``rtol * sigma_max`` count as zero.

    Returns
    -------
    int
    """
    rng = np.random.default_rng(seed)
    pts = _sample(symbols, dict(ranges or {}), n_points, rng)
    vals = _numeric(matrix, symbols, pts)
    return max(_rank(v, rtol) for v in vals)


# --------------------------------------------------------------------------------------------
# Minors and rank-drop conditions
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


def _tidy(expr: sp.Expr) -> sp.Expr:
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


def _det(m: sp.Matrix) -> sp.Expr:
    """Determinant without sympy's intermediate simplification (which costs seconds on
    trigonometric entries); the caller cancels and factors the result once."""
    from sympy.matrices.utilities import dotprodsimp

    with dotprodsimp(False):
        return m.det(method="berkowitz")


def _solve_linear(expr: sp.Expr, x: sp.Symbol):
    """Solution of ``expr = 0`` for ``x`` if ``expr`` is affine in ``x``, else None."""
    a = sp.diff(expr, x)
    if a == 0 or x in a.free_symbols:
        return None
    return sp.cancel(-(expr - a * x) / a)


def _rank_drop(mat: sp.Matrix, symbols, states, parameters, pts,
               max_conditions: int = 8) -> RankDrop:
    n = mat.cols
    r0, red = _eliminate_constant_rows(mat)
    k = n - r0
    if k == 0:
        return RankDrop(all_of=(), never=True)
    vals = _numeric(red, symbols, pts) if red.rows else np.zeros((len(pts), 0, k))
    conds = []
    for combo in itertools.combinations(range(red.rows), k):
        sub = vals[:, list(combo), :]
        if np.all(np.abs(np.linalg.det(sub)) < 1e-10 * (1 + np.abs(sub).max())):
            continue
        det = _det(red.extract(list(combo), list(range(k))))
        c = _clean_factor(det)
        if c == 1 or (c.is_number and c != 0):
            return RankDrop(all_of=(), never=True)
        if c != 0 and c not in conds:
            conds.append(c)
        if len(conds) >= max_conditions:
            break
    conds = sorted((_clean_factor(_tidy(c)) for c in conds), key=sp.count_ops)
    if len(conds) < 2:
        return RankDrop(all_of=tuple(conds))
    first = conds[0]
    if first.is_Mul:
        # A product vanishes on a union of sets: solving it for one symbol would lose branches.
        return RankDrop(tuple(conds))
    # Solve the simplest condition for an input (parameters if no input will do) it is affine
    # in, and keep the choice that leaves the shortest remaining conditions. Candidates are
    # compared on a cheap expansion; only the winner is tidied.
    inputs = [x for x in symbols if x in first.free_symbols and x not in states
              and x not in parameters]
    params = [x for x in symbols if x in first.free_symbols and x in parameters]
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
    reduced = tuple(_clean_factor(_tidy(r)) for r in best[3])
    return RankDrop(tuple(conds), best[1], _tidy(best[2]), reduced)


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


def _certifying_minors(eoj: ExtendedOutputJacobian, symbols, pts, max_minors: int):
    vals = _numeric(eoj.matrix, symbols, pts)
    n = eoj.matrix.cols
    nonzero_rows = [r for r in range(eoj.matrix.rows) if any(e != 0 for e in eoj.matrix.row(r))]
    combos = sorted(itertools.combinations(nonzero_rows, n),
                    key=lambda c: (sum(eoj.rows[i][1] for i in c), c))
    found, best_order = [], None
    for c in combos:
        order = sum(eoj.rows[i][1] for i in c)
        if best_order is not None and order > best_order:
            break
        sub = vals[:, list(c), :]
        scale = np.prod(np.linalg.norm(sub, axis=-1), axis=-1) + 1e-300
        if np.all(np.abs(np.linalg.det(sub)) < 1e-9 * scale):
            continue
        best_order = order
        found.append(c)
        if len(found) >= max_minors:
            break
    return found


@dataclass(frozen=True)
class BlockAnalysis:
    """Analysis of one independent block of states.

    Attributes
    ----------
    states : tuple of sympy.Symbol
    outputs : tuple of str
    eoj : ExtendedOutputJacobian
        Up to order ``len(states) - 1``.
    rank : int
        Generic rank.
    lie_rank : int
        Generic rank of the Lie matrix of eq. (6) (must equal ``rank``).
    certifying_minors : tuple of Minor
        Nonzero ``n x n`` minors with the lowest total derivative order.
    rank_drop : RankDrop
    """

    states: tuple
    outputs: tuple
    eoj: ExtendedOutputJacobian
    rank: int
    lie_rank: int
    certifying_minors: tuple
    rank_drop: RankDrop


@dataclass(frozen=True)
class ObservabilityAnalysis:
    """Result of :func:`analyse`.

    Attributes
    ----------
    model : ObservabilityModel
    input_derivatives : bool
    blocks : tuple of BlockAnalysis
    generic_rank : int
        Sum of the block ranks.
    extra_symbols : tuple of sympy.Symbol
        Input-derivative symbols, if any.
    seconds : float
        Wall time of the analysis.
    """

    model: ObservabilityModel
    input_derivatives: bool
    blocks: tuple
    generic_rank: int
    extra_symbols: tuple = ()
    seconds: float = 0.0

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def observable(self) -> bool:
        """Locally weakly observable at generic points (Props. 2-3)."""
        return self.generic_rank == self.model.n


def analyse(model: ObservabilityModel, input_derivatives: bool = False, use_blocks: bool = True,
            seed: int = 0, n_points: int = 5, max_minors: int = 3) -> ObservabilityAnalysis:
    """Observability analysis of ``model`` with the EOJ test (Prop. 3).

    Parameters
    ----------
    model : ObservabilityModel
    input_derivatives : bool
        Inputs held constant (False, as in the paper) or their derivatives as symbols.
    use_blocks : bool
        Analyse independent subsystems separately (:func:`find_blocks`). With False the whole
        model is one block (slow for large ``n``: derivatives up to order ``n - 1``).
    seed : int
        Seed of the random points used for ranks and zero tests.
    n_points : int
        Number of random points.
    max_minors : int
        Most certifying minors reported per block.

    Returns
    -------
    ObservabilityAnalysis
    """
    t0 = time.perf_counter()
    if use_blocks:
        parts = find_blocks(model)
    else:
        parts = [(tuple(range(model.n)), tuple(range(model.m)))]
    cache: dict = {}
    blocks, extra_all = [], []
    for si, oi in parts:
        sub = _sub_model(model, si, oi)
        if not oi:
            eoj = ExtendedOutputJacobian(sp.zeros(0, len(si)), (), (), sub.states)
            blocks.append(BlockAnalysis(sub.states, (), eoj, 0, 0, (), RankDrop(())))
            continue
        # Identical blocks up to renaming (the q copies of eq. 2) are analysed once.
        canon, back = _canonical(sub)
        key = (canon.f, canon.h, canon.sample_ranges)
        if key not in cache:
            cache[key] = _analyse_block(canon, input_derivatives, seed, n_points, max_minors)
        bl = _rename_block(cache[key], sub, back)
        extra_all += [e for e in bl.eoj.extra_symbols if e not in extra_all]
        blocks.append(bl)
    total = sum(bl.rank for bl in blocks)
    return ObservabilityAnalysis(model, input_derivatives, tuple(blocks), total,
                                 tuple(extra_all), time.perf_counter() - t0)


def _canonical(sub: ObservabilityModel):
    """Rename a block's symbols positionally; return the renamed model and the inverse map."""
    fwd, back = {}, {}

    def add(actual, canon_name, orders=0):
        c = sp.Symbol(canon_name, **actual.assumptions0)
        fwd[actual] = c
        back[c] = actual
        for k in range(1, orders + 1):
            back[derivative_symbol(canon_name, k)] = derivative_symbol(str(actual), k)

    order = sub.n
    for i, x in enumerate(sub.states):
        add(x, f"_s{i}")
    for i, x in enumerate(sub.inputs):
        add(x, f"_u{i}", order)
    for i, x in enumerate(sub.parameters):
        add(x, f"_p{i}")
    names = tuple(f"_y{i}" for i in range(sub.m))
    for i, nm in enumerate(names):
        for k in range(0, order + 1):
            back[derivative_symbol(nm, k)] = derivative_symbol(sub.output_names[i], k)
    ranges = tuple(sorted(((fwd[k], v) for k, v in sub.sample_ranges if k in fwd),
                          key=lambda kv: str(kv[0])))
    canon = ObservabilityModel(tuple(fwd[x] for x in sub.states),
                               tuple(fwd[x] for x in sub.inputs),
                               tuple(e.xreplace(fwd) for e in sub.f),
                               tuple(e.xreplace(fwd) for e in sub.h),
                               tuple(fwd[x] for x in sub.parameters), names, sub.name, ranges)
    return canon, back


def _rename_block(bl: "BlockAnalysis", sub: ObservabilityModel, back: dict) -> "BlockAnalysis":
    def r(e):
        return None if e is None else sp.sympify(e).xreplace(back)

    eoj = ExtendedOutputJacobian(bl.eoj.matrix.xreplace(back), bl.eoj.rows,
                                 _row_labels(sub, bl.eoj.rows), sub.states,
                                 tuple(r(e) for e in bl.eoj.extra_symbols))
    labels = dict(zip(bl.eoj.row_labels, eoj.row_labels))
    minors = tuple(Minor(tuple(labels[x] for x in mi.rows), r(mi.determinant),
                         r(mi.in_output_derivatives)) for mi in bl.certifying_minors)
    d = bl.rank_drop
    drop = RankDrop(tuple(r(e) for e in d.all_of), r(d.solved_for), r(d.solution),
                    tuple(r(e) for e in d.reduced), d.never)
    return BlockAnalysis(sub.states, sub.output_names, eoj, bl.rank, bl.lie_rank, minors, drop)


def _analyse_block(sub: ObservabilityModel, input_derivatives: bool, seed: int, n_points: int,
                   max_minors: int) -> "BlockAnalysis":
    ranges = dict(sub.sample_ranges)
    ders, _ = output_derivatives(sub, sub.n - 1, input_derivatives)
    eoj = extended_output_jacobian(sub, None, input_derivatives)
    lie = lie_observability_matrix(sub, None, input_derivatives)
    symbols = _symbols_of(eoj.matrix, sub, eoj.extra_symbols)
    pts = _sample(symbols, ranges, n_points, np.random.default_rng(seed))
    vals = _numeric(eoj.matrix, symbols, pts)
    rank = max(_rank(v) for v in vals)
    lsym = _symbols_of(lie.matrix, sub, lie.extra_symbols)
    lie_rank = generic_rank(lie.matrix, lsym, n_points, seed, ranges)
    minors = []
    if rank == sub.n:
        for c in _certifying_minors(eoj, symbols, pts, max_minors):
            det = _det(eoj.matrix.extract(list(c), list(range(sub.n))))
            det = sp.factor(sp.cancel(det))
            minors.append(Minor(tuple(eoj.row_labels[i] for i in c), det,
                                _rewrite_in_output_derivatives(det, sub, ders)))
        drop = _rank_drop(eoj.matrix, symbols, set(sub.states), set(sub.parameters), pts)
    else:
        drop = RankDrop(all_of=(sp.Integer(0),))
    return BlockAnalysis(sub.states, sub.output_names, eoj, rank, lie_rank, tuple(minors), drop)


def rank_on(analysis: ObservabilityAnalysis, substitutions: Mapping, seed: int = 0,
            n_points: int = 5) -> list[int]:
    """Generic rank of each block's EOJ on the set defined by ``substitutions``.

    The substitutions are applied after differentiation, so they describe an operating point
    (e.g. ``beta = 0``, ``omega_L = 0``, or follower inputs that hold the formation) rather than
    changing the model.

    Returns
    -------
    list of int
        One rank per block; their sum is the rank of the whole EOJ there.
    """
    subs = {sp.sympify(k): sp.sympify(v) for k, v in dict(substitutions).items()}
    ranks = []
    for b, bl in enumerate(analysis.blocks):
        if bl.eoj.matrix.rows == 0:
            ranks.append(0)
            continue
        m = bl.eoj.matrix.subs(subs)
        symbols = sorted(m.free_symbols, key=str)
        ranks.append(generic_rank(m, symbols, n_points, seed + b,
                                  dict(analysis.model.sample_ranges)))
    return ranks


# --------------------------------------------------------------------------------------------
# The paper's model
# --------------------------------------------------------------------------------------------


def _lf_symbols(q: int):
    sfx = (lambda i: "") if q == 1 else (lambda i: f"_{i + 1}")
    rho = [sp.Symbol(f"rho{sfx(i)}", positive=True) for i in range(q)]
    psi = [sp.Symbol(f"psi{sfx(i)}") for i in range(q)]
    beta = [sp.Symbol(f"beta{sfx(i)}") for i in range(q)]
    v_f = [sp.Symbol(f"v_F{'' if q == 1 else i + 1}") for i in range(q)]
    w_f = [sp.Symbol(f"omega_F{'' if q == 1 else i + 1}") for i in range(q)]
    d = [sp.Symbol(f"d{sfx(i)}", positive=True) for i in range(q)]
    return rho, psi, beta, v_f, w_f, d


def leader_follower_model(q: int = 1) -> ObservabilityModel:
    """The leader-follower polar model of eq. (2) with outputs ``(psi_i, beta_i)`` of eq. (4).

    States ``(rho_1, psi_1, beta_1, ..., rho_q, psi_q, beta_q)``, inputs
    ``(v_F1, omega_F1, ..., v_Fq, omega_Fq, v_L, omega_L)``, parameters ``d_1 ... d_q`` (marker
    offsets). For ``q = 1`` the suffixes are dropped (``rho, psi, beta, v_F, omega_F, d``).
    """
    if q < 1:
        raise ValueError("q must be at least 1")
    rho, psi, beta, v_f, w_f, d = _lf_symbols(q)
    v_l, w_l = sp.symbols("v_L omega_L")
    states, inputs, f, h = [], [], [], []
    for i in range(q):
        g = beta[i] + psi[i]
        states += [rho[i], psi[i], beta[i]]
        inputs += [v_f[i], w_f[i]]
        f += [
            v_f[i] * sp.cos(g) + d[i] * w_f[i] * sp.sin(g) - v_l * sp.cos(psi[i]),
            (-v_f[i] * sp.sin(g) + d[i] * w_f[i] * sp.cos(g) + v_l * sp.sin(psi[i])) / rho[i]
            - w_l,
            w_l - w_f[i],
        ]
        h += [psi[i], beta[i]]
    inputs += [v_l, w_l]
    ranges = {s: (-np.pi, np.pi) for s in psi + beta}
    return ObservabilityModel(tuple(states), tuple(inputs), tuple(f), tuple(h), tuple(d),
                              name=f"leader-follower polar model, eq. (2), q = {q}",
                              sample_ranges=ranges)


def leader_follower_operating_points(q: int = 1) -> dict[str, dict]:
    """Named operating sets of the leader-follower model for :func:`rank_on` (Sec. III-B, D).

    * ``"straight, constant relative pose"``: ``omega_L = omega_Fi = 0``, ``v_Fi = v_L``,
      ``beta_i = 0`` -- every robot on a parallel straight line, the relative pose frozen
      (Fig. 3, follower 1). Rank ``2`` per follower.
    * ``"arc, formation held"``: ``omega_L`` free, follower inputs solving ``rho_i' = psi_i' = 0``
      (what the controller of eqs. 19-20 enforces). Rank ``3`` per follower where
      ``omega_L != 0``, and there ``det J_bar = omega_L / rho``.

    Returns
    -------
    dict of str to dict of sympy.Symbol to sympy.Expr
    """
    model = leader_follower_model(q)
    rho, psi, beta, v_f, w_f, d = _lf_symbols(q)
    v_l, w_l = sp.symbols("v_L omega_L")
    straight = {w_l: 0}
    arc = {}
    for i in range(q):
        straight.update({w_f[i]: 0, v_f[i]: v_l, beta[i]: 0})
        sol = sp.solve([model.f[3 * i], model.f[3 * i + 1]], [v_f[i], w_f[i]], dict=True)[0]
        arc.update({k: sp.simplify(v) for k, v in sol.items()})
    return {"straight, constant relative pose": straight, "arc, formation held": arc}
