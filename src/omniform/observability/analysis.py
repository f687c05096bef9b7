"""The observability analysis of a model (Sec. III, Props. 2-3): block structure, the exact
generic rank with per-coordinate verdicts (:mod:`.exact`), then the symbolic extras under a time
budget (:mod:`.extras`).

Systems that split into independent subsystems (each output and each state rate depends only on
the states of its own block) are analysed block by block: the EOJ is then block diagonal up to a
permutation, its rank is the sum of the block ranks and each block needs derivatives only up to
its own dimension minus one. The ``q``-follower model of eq. (2) splits into ``q`` blocks of
three states.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from typing import Mapping

import sympy as sp

from .exact import ExactRank, NumericKernel, exact_generic_rank, matrix_generic_rank, numeric_kernel
from .extras import (
    Budget,
    ExtendedOutputJacobian,
    Minor,
    RankDrop,
    certifying_minors,
    extended_output_jacobian,
    lie_observability_matrix,
    minimal_row_sets,
    rank_drop,
    row_labels,
    unobservable_directions,
)
from .model import ObservabilityModel, derivative_symbol, resolve_branches

__all__ = [
    "BlockAnalysis",
    "ObservabilityAnalysis",
    "analyse",
    "find_blocks",
    "rank_on",
]

#: Default probability that the ranks and verdicts are right (``--certainty``).
DEFAULT_CERTAINTY = 1 - 1e-9


def find_blocks(model: ObservabilityModel) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """Split the model into independent subsystems.

    States ``s_a`` and ``s_b`` are linked when ``s_b`` appears in ``f_a`` or when both appear in
    the same output. Each connected component is a block; its outputs are those that depend on
    its states. Outputs that depend on no state are dropped (they carry no information about
    ``s``).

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
    orders = tuple((u, r) for u, r in model.input_orders if u in inputs)
    ranges = tuple((k, v) for k, v in model.sample_ranges if k in used)
    known = tuple(s for s in model.known_initial if s in states)
    if not h:
        # a block without outputs: keep a placeholder so the dataclass validates
        return ObservabilityModel(states, inputs, f, (sp.Integer(0),), params, ("none",),
                                  model.name, ranges, (), orders, known)
    return ObservabilityModel(states, inputs, f, h, params, names, model.name, ranges, (),
                              orders, known)


@dataclass(frozen=True)
class BlockAnalysis:
    """Analysis of one independent block of coordinates (states and unknown parameters).

    Attributes
    ----------
    states : tuple of sympy.Symbol
        The block's coordinates (the EOJ columns).
    outputs : tuple of str
    rank : int
        Exact generic rank (:func:`~.exact.exact_generic_rank`).
    observable : tuple of bool
        Per coordinate.
    independent_rows : tuple of str
        Row labels of a basis of the row space, lowest derivative orders first.
    directions : tuple of dict or None
        Basis of the unobservable directions as formulas (nonzero components), or None when the
        symbolic step was skipped.
    numeric : NumericKernel or None
        The same basis (same free columns, same zero pattern) as numbers at a real sample point
        (:func:`~.exact.numeric_kernel`); always there for a rank-deficient block.
    certifying_minors : tuple of Minor
        Nonzero ``n x n`` minors with the lowest total derivative order (full-rank blocks).
    rank_drop : RankDrop or None
        None when skipped or when the rank is not full.
    skipped : tuple of str
        Symbolic steps that ran out of budget.
    exact : ExactRank or None
    model : ObservabilityModel
        The block as a model of its own.
    """

    states: tuple
    outputs: tuple
    rank: int
    observable: tuple
    independent_rows: tuple
    directions: tuple | None
    certifying_minors: tuple
    rank_drop: RankDrop | None
    skipped: tuple
    exact: ExactRank | None
    model: ObservabilityModel = field(repr=False, default=None)
    input_derivatives: bool = False
    numeric: NumericKernel | None = None

    @cached_property
    def eoj(self) -> ExtendedOutputJacobian:
        """The block's EOJ in closed form, up to order ``len(states) - 1`` (computed on first
        use; it grows with the order)."""
        if not self.outputs:
            return ExtendedOutputJacobian(sp.zeros(0, len(self.states)), (), (), self.states)
        return extended_output_jacobian(self.model, None, self.input_derivatives)

    @cached_property
    def eoj_held(self) -> ExtendedOutputJacobian:
        """The block's EOJ with its inputs held constant (the operating sets of
        :func:`rank_on`)."""
        if not self.outputs:
            return ExtendedOutputJacobian(sp.zeros(0, len(self.states)), (), (), self.states)
        return extended_output_jacobian(self.model.with_input_orders(0), None, False)

    @cached_property
    def lie_rank(self) -> int:
        """Exact generic rank of the Lie matrix of eq. (6) in closed form (computed on first
        use)."""
        if not self.outputs:
            return 0
        lie = lie_observability_matrix(self.model, None, self.input_derivatives)
        return matrix_generic_rank(lie.matrix)


@dataclass(frozen=True)
class ObservabilityAnalysis:
    """Result of :func:`analyse`.

    Attributes
    ----------
    model : ObservabilityModel
    input_derivatives : bool
        Every input given derivatives (instead of the model's declared orders).
    blocks : tuple of BlockAnalysis
    generic_rank : int
        Sum of the block ranks.
    extra_symbols : tuple of sympy.Symbol
        Input-derivative symbols of the EOJ, if any.
    seconds : float
        Wall time of the whole analysis.
    rank_seconds : float
        Wall time of the exact ranks and verdicts alone.
    certainty : float
        Asked probability of a right answer.
    error_probability : float
        Bound on the probability that a rank or a verdict is wrong (summed over blocks).
    symbolic_budget : float or None
        Seconds allowed for the symbolic extras.
    inputs : str
        The input assumption (:data:`~.assumptions.INPUT_ASSUMPTIONS`): ``"generic"``
        (time-varying, derivatives as independent symbols) or ``"constant"``; inputs with
        declared orders (``model.input_orders``) keep them.
    unknown_inputs : tuple of sympy.Symbol
        Inputs analysed as unknown disturbances (their chains are states of ``model``).
    order : int or None
        Highest derivative order used when it is not the default ``d - 1`` per block.
    extra : dict
        Further answers attached by the command: ``"combinations"``
        (:class:`~.combinations.Combinations`), ``"global"``
        (:class:`~.globalid.GlobalIdentifiability`).
    """

    model: ObservabilityModel
    input_derivatives: bool
    blocks: tuple
    generic_rank: int
    extra_symbols: tuple = ()
    seconds: float = 0.0
    rank_seconds: float = 0.0
    certainty: float = DEFAULT_CERTAINTY
    error_probability: float = 0.0
    symbolic_budget: float | None = None
    inputs: str = "generic"
    unknown_inputs: tuple = ()
    order: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of coordinates: states and unknown parameters."""
        return len(self.model.coordinates)

    @property
    def verdicts(self) -> dict:
        """Coordinate symbol -> True (observable / identifiable) or False."""
        out = {}
        for bl in self.blocks:
            out.update(zip(bl.states, bl.observable))
        return {s: out[s] for s in self.model.coordinates}

    @property
    def observable(self) -> bool:
        """Every state (and unknown parameter) locally weakly observable at generic points
        (Props. 2-3)."""
        return self.generic_rank == self.n

    @property
    def skipped(self) -> tuple:
        return tuple(s for bl in self.blocks for s in bl.skipped)


def analyse(model: ObservabilityModel, input_derivatives: bool = False, use_blocks: bool = True,
            seed: int = 0, max_minors: int = 3, certainty: float = DEFAULT_CERTAINTY,
            symbolic_budget: float | None = None, extras: bool = True,
            n_points: int | None = None, inputs: str = "generic",
            unknown_inputs=(), order: int | None = None) -> ObservabilityAnalysis:
    """Observability (and identifiability) analysis of ``model`` with the EOJ test (Prop. 3).

    Parameters
    ----------
    model : ObservabilityModel
        Unknown parameters are analysed as constant states.
    input_derivatives : bool
        Give every input derivatives up to the needed order, the declared ones too (as
        ``--input-derivatives``).
    inputs : str
        ``"generic"`` (the default of the field: time-varying inputs whose derivatives are
        independent symbols up to the needed order) or ``"constant"`` (the paper's setting);
        inputs with declared orders (``input_derivatives`` of a model file) keep them.
    unknown_inputs : sequence of sympy.Symbol or str
        Inputs that are unknown disturbances (:func:`~.assumptions.with_unknown_inputs`): the
        verdicts then hold whatever the disturbance. The derivative order starts at
        ``n + p - 1`` and grows until the verdicts on the states and parameters stop changing
        (at most ``2 (n + p)``); a verdict "observable" is never withdrawn by a higher order.
    order : int, optional
        Highest derivative order of every block (default: its number of coordinates minus
        one, Prop. 3).
    use_blocks : bool
        Analyse independent subsystems separately (:func:`find_blocks`).
    seed : int
        Seed of the random points.
    max_minors : int
        Most certifying minors reported per block.
    certainty : float
        Wanted probability that ranks and verdicts are right (sets the number of points).
    symbolic_budget : float or None
        Seconds for the symbolic extras (certifying minors, rank-drop conditions, directions as
        formulas); what does not fit is reported as skipped. None: no limit.
    extras : bool
        Run the symbolic extras at all.
    n_points : int, optional
        Ignored (kept for callers of the former floating-point engine); ``certainty`` sets the
        number of points.

    Returns
    -------
    ObservabilityAnalysis
    """
    from .assumptions import INPUT_ASSUMPTIONS, with_unknown_inputs

    t0 = time.perf_counter()
    if not 0.0 < certainty < 1.0:
        raise ValueError("certainty must lie strictly between 0 and 1")
    if inputs not in INPUT_ASSUMPTIONS:
        raise ValueError(f"inputs must be one of {', '.join(INPUT_ASSUMPTIONS)}, not {inputs!r}")
    if unknown_inputs:
        return _analyse_unknown_inputs(model, tuple(unknown_inputs), dict(
            input_derivatives=input_derivatives, use_blocks=use_blocks, seed=seed,
            max_minors=max_minors, certainty=certainty, symbolic_budget=symbolic_budget,
            extras=extras, inputs=inputs), t0)
    aug = resolve_branches(model.augmented())
    top = max(len(aug.coordinates) - 1, 0) if order is None else order
    if input_derivatives:
        aug = aug.with_input_orders(top)
    elif inputs == "generic":
        aug = aug.with_input_orders(top, only_undeclared=True)
    if aug.known_initial:
        extras = False  # the closed forms take every state as a column
    parts = find_blocks(aug) if use_blocks else [(tuple(range(aug.n)), tuple(range(aug.m)))]
    nb = max(len(parts), 1)
    # each block gets an equal share of the allowed error
    share = 1.0 - (1.0 - certainty) / nb
    exact = []
    for b, (si, oi) in enumerate(parts):
        sub = _sub_model(aug, si, oi)
        if not sub.coordinates:
            continue  # only states of known initial value: nothing to decide
        er = (exact_generic_rank(sub, seed=seed + 7919 * b, certainty=share, order=order)
              if oi else None)
        # the directions as numbers come with the rank: one more point, in floating point
        nk = (numeric_kernel(sub, er, seed + 7919 * b)
              if er is not None and er.rank < len(si) else None)
        exact.append((sub, si, oi, er, nk))
    t_rank = time.perf_counter() - t0
    budget = Budget(symbolic_budget)
    blocks, cache = [], {}
    for b, (sub, si, oi, er, nk) in enumerate(exact):
        tag = f"block {b + 1}: " if len(parts) > 1 else ""
        if er is None:
            co = sub.coordinates
            blocks.append(BlockAnalysis(co, (), 0, (False,) * len(co), (),
                                        tuple({s: sp.Integer(1)} for s in co), (), None,
                                        (), None, sub, input_derivatives,
                                        NumericKernel({}, tuple({s: 1.0} for s in co), 0.0)))
            continue
        labels = er.row_labels
        indep = tuple(row_labels(sub, er.independent_rows))
        minors, drop, directions, before = (), None, None, len(budget.skipped)
        # Identical blocks up to renaming (the q copies of eq. 2) get their closed forms once.
        canon, back = _canonical(sub, len(sub.coordinates) - 1 if order is None else order)
        key = (canon.f, canon.h, er.rank, er.free_columns, er.independent_rows)
        if not extras:
            pass
        elif key in cache:
            # a copy of an earlier block: reuse its closed forms, and its skips
            got = cache[key]
            for step in ("certifying minors", "rank-drop conditions", "unobservable directions"):
                if step in got["skipped"]:
                    budget.skipped.append(tag + step)
            minors, drop, directions = _rename((got["minors"], got["drop"], got["directions"]),
                                               sub, back)
        elif er.rank == len(er.coordinates):
            sets = minimal_row_sets(er.rows, labels, len(si), max_minors)
            mark = len(budget.skipped)
            got_minors = budget.run(tag + "certifying minors", _cached_minors, canon,
                                    tuple(sets), tuple(labels))
            got_drop = budget.run(tag + "rank-drop conditions", _cached_rank_drop, canon, False,
                                  seed)
            cache[key] = {"minors": tuple(got_minors or ()), "drop": got_drop,
                          "directions": None,
                          "skipped": {x[len(tag):] for x in budget.skipped[mark:]}}
            minors, drop, directions = _rename((cache[key]["minors"], got_drop, None), sub,
                                               back)
        else:
            mark = len(budget.skipped)
            got = budget.run(tag + "unobservable directions", _cached_directions, canon,
                             tuple(er.independent_rows), tuple(er.free_columns))
            cache[key] = {"minors": (), "drop": None,
                          "directions": None if got is None else tuple(got),
                          "skipped": {x[len(tag):] for x in budget.skipped[mark:]}}
            minors, drop, directions = _rename(((), None, cache[key]["directions"]), sub, back)
        blocks.append(BlockAnalysis(er.coordinates, sub.output_names, er.rank, er.observable,
                                    indep, directions, minors, drop,
                                    tuple(budget.skipped[before:]), er, sub, False, nk))
    total = sum(bl.rank for bl in blocks)
    err = sum(bl.exact.error_probability for bl in blocks if bl.exact is not None)
    extra_syms = tuple(derivative_symbol(str(u), k) for u, r in aug.input_orders
                       for k in range(1, r + 1))
    return ObservabilityAnalysis(model, input_derivatives, tuple(blocks), total, extra_syms,
                                 time.perf_counter() - t0, t_rank, certainty, min(err, 1.0),
                                 symbolic_budget, "generic" if input_derivatives else inputs,
                                 (), order)


def _analyse_unknown_inputs(model: ObservabilityModel, unknown: tuple, kw: dict, t0: float):
    """:func:`analyse` with unknown inputs: chains of unknown states, the order capped at the
    chain length, raised until the verdicts on the original coordinates settle."""
    from .assumptions import with_unknown_inputs

    base = model.coordinates
    d = len(base)
    order, last, got = max(d - 1, 1), None, None
    while True:
        chained, chains = with_unknown_inputs(model, unknown, order)
        got = analyse(chained, order=order, **{**kw, "extras": False})
        verdicts = tuple(got.verdicts[c] for c in base)
        if verdicts == last or order >= 2 * d:
            break
        last, order = verdicts, order + 1
    return replace(got, unknown_inputs=tuple(chains.items()), seconds=time.perf_counter() - t0)


# Closed forms are pure functions of the (canonically renamed) block, so a process computes each
# once: the q copies of eq. (2), and every later analysis of the same model, reuse them.
_cached_minors = lru_cache(maxsize=256)(
    lambda canon, sets, labels: tuple(certifying_minors(canon, sets, labels)))
_cached_rank_drop = lru_cache(maxsize=256)(rank_drop)
_cached_directions = lru_cache(maxsize=256)(
    lambda canon, rows, free: tuple(unobservable_directions(canon, rows, free)))


def _canonical(sub: ObservabilityModel, top: int):
    """Rename a block's symbols positionally; return the renamed model and the inverse map
    (which also covers the derivative symbols of its inputs and outputs).

    The inputs' derivative orders are capped at ``top``, the block's highest derivative order:
    its rows (outputs differentiated ``top`` times at most) never reach a higher one. So a block
    is the same closed-form problem whatever the size of the model it was split from (a
    follower of a formation of ``q`` is the formation of one, renamed), and the caches below
    serve them all."""
    fwd, back = {}, {}
    order = sub.n

    def add(actual, canon_name, orders=0):
        c = sp.Symbol(canon_name, **actual.assumptions0)
        fwd[actual] = c
        back[c] = actual
        for k in range(1, orders + 1):
            back[derivative_symbol(canon_name, k)] = derivative_symbol(str(actual), k)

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
    canon = ObservabilityModel(
        tuple(fwd[x] for x in sub.states), tuple(fwd[x] for x in sub.inputs),
        tuple(e.xreplace(fwd) for e in sub.f), tuple(e.xreplace(fwd) for e in sub.h),
        tuple(fwd[x] for x in sub.parameters), names, "block",
        tuple(sorted(((fwd[k], v) for k, v in sub.sample_ranges if k in fwd),
                     key=lambda kv: str(kv[0]))), (),
        tuple((fwd[u], min(r, top)) for u, r in sub.input_orders))
    return canon, back


def _rename(extras, sub: ObservabilityModel, back: dict):
    minors, drop, directions = extras

    def r(e):
        return None if e is None else sp.sympify(e).xreplace(back)

    labels = {f"d({derivative_symbol(f'_y{i}', k)})": f"d({derivative_symbol(nm, k)})"
              for i, nm in enumerate(sub.output_names) for k in range(sub.n + 1)}
    minors = tuple(Minor(tuple(labels[x] for x in mi.rows), r(mi.determinant),
                         r(mi.in_output_derivatives)) for mi in minors)
    if drop is not None:
        drop = RankDrop(tuple(r(e) for e in drop.all_of), r(drop.solved_for), r(drop.solution),
                        tuple(r(e) for e in drop.reduced), drop.never)
    if directions is not None:
        directions = tuple({back.get(k, k): r(v) for k, v in vec.items()} for vec in directions)
    return minors, drop, directions


def rank_on(analysis: ObservabilityAnalysis, substitutions: Mapping, seed: int = 0,
            n_points: int | None = None) -> list[int]:
    """Exact generic rank of each block's EOJ on the set defined by ``substitutions``.

    The substitutions are applied after differentiation, so they describe an operating point
    (e.g. ``beta = 0``, ``omega_L = 0``, or follower inputs that hold the formation) rather than
    changing the model; the inputs are held constant at the set's values (the paper's Sec.
    III-D), whatever the analysis assumed for them. The block EOJs are formed in closed form
    here.

    Returns
    -------
    list of int
        One rank per block; their sum is the rank of the whole EOJ there.
    """
    subs = {sp.sympify(k): sp.sympify(v) for k, v in dict(substitutions).items()}
    ranks = []
    for b, bl in enumerate(analysis.blocks):
        if not bl.outputs:
            ranks.append(0)
            continue
        m = bl.eoj_held.matrix.subs(subs)
        ranks.append(matrix_generic_rank(m, sorted(m.free_symbols, key=str), seed + b))
    return ranks
