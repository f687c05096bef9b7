"""Rendering of an :class:`~omniform.observability.symbolic.ObservabilityAnalysis` as readable
text, LaTeX or JSON.

The JSON form is meant for machines: symbol names in order and every expression as a
sympy-parsable string (``sympy.parse_expr`` with the listed names gives the expression back).
"""

from __future__ import annotations


import sympy as sp

from .symbolic import ObservabilityAnalysis, rank_on

__all__ = ["to_dict", "to_json", "to_text", "to_latex"]


def _s(e) -> str | None:
    return None if e is None else sp.sstr(e)


def _block_dict(bl) -> dict:
    d = bl.rank_drop
    return {
        "states": [str(x) for x in bl.states],
        "outputs": list(bl.outputs),
        "rank": bl.rank,
        "lie_rank": bl.lie_rank,
        "eoj_rows": list(bl.eoj.row_labels),
        "certifying_minors": [
            {"rows": list(m.rows), "determinant": _s(m.determinant),
             "in_output_derivatives": _s(m.in_output_derivatives)}
            for m in bl.certifying_minors
        ],
        "rank_drop": {
            "never": d.never,
            "all_of": [_s(e) for e in d.all_of],
            "solved_for": _s(d.solved_for),
            "solution": _s(d.solution),
            "reduced": [_s(e) for e in d.reduced],
        },
    }


def to_dict(analysis: ObservabilityAnalysis, cases: dict | None = None) -> dict:
    """Plain-data form of an analysis.

    Parameters
    ----------
    analysis : ObservabilityAnalysis
    cases : dict of str to substitutions, optional
        Operating sets to report the rank on (:func:`~.symbolic.rank_on`).

    Returns
    -------
    dict
        Keys ``model``, ``states``, ``inputs``, ``parameters``, ``input_derivative_symbols``,
        ``outputs``, ``f``, ``h``, ``n``, ``generic_rank``, ``observable``, ``blocks`` (each with
        its rank, certifying minors and rank-drop conditions), ``certifying_minors`` and
        ``rank_drop_conditions`` (flattened over blocks), ``cases`` and ``seconds``.
    """
    m = analysis.model
    blocks = [_block_dict(bl) for bl in analysis.blocks]
    minors, drops = [], []
    for b, bl in enumerate(blocks):
        for mi in bl["certifying_minors"]:
            minors.append({"block": b, **mi})
        rd = bl["rank_drop"]
        if not rd["never"]:
            drops.append({"block": b, "all_of": rd["all_of"], "solved_for": rd["solved_for"],
                          "solution": rd["solution"], "reduced": rd["reduced"]})
    out = {
        "model": m.name,
        "states": [str(x) for x in m.states],
        "inputs": [str(x) for x in m.inputs],
        "parameters": [str(x) for x in m.parameters],
        "input_derivative_symbols": [str(x) for x in analysis.extra_symbols],
        "inputs_held_constant": not analysis.input_derivatives,
        "outputs": list(m.output_names),
        "f": [_s(e) for e in m.f],
        "h": [_s(e) for e in m.h],
        "n": m.n,
        "generic_rank": analysis.generic_rank,
        "observable": analysis.observable,
        "blocks": blocks,
        "certifying_minors": minors,
        "rank_drop_conditions": drops,
        "seconds": round(analysis.seconds, 3),
    }
    if cases:
        out["cases"] = {
            name: {"substitutions": {str(k): _s(v) for k, v in subs.items()},
                   "block_ranks": rank_on(analysis, subs),
                   "minor_there": [_s(sp.factor(sp.simplify(mi.determinant.subs(subs))))
                                   for bl in analysis.blocks[:1]
                                   for mi in bl.certifying_minors[:1]]}
            for name, subs in cases.items()
        }
    return out


def to_json(analysis: ObservabilityAnalysis, cases: dict | None = None) -> str:
    """JSON text of :func:`to_dict`."""
    from ..files import dumps_json

    return dumps_json(to_dict(analysis, cases), indent=2)


def _verdict(data: dict) -> str:
    n, r = data["n"], data["generic_rank"]
    if r == n:
        return f"generic rank {r} = n: locally weakly observable at generic points (Prop. 3)"
    return f"generic rank {r} < n = {n}: not locally weakly observable anywhere (Sec. III-D)"


def to_text(analysis: ObservabilityAnalysis, cases: dict | None = None) -> str:
    """Readable report: model, blocks, certifying minors, rank-drop conditions, cases."""
    data = to_dict(analysis, cases)
    held = "held constant" if data["inputs_held_constant"] else "with derivatives " + ", ".join(
        data["input_derivative_symbols"])
    lines = [
        f"Observability of: {data['model']}",
        f"  states     s = ({', '.join(data['states'])})   n = {data['n']}",
        f"  inputs     u = ({', '.join(data['inputs'])})   [{held}]",
        f"  parameters     {', '.join(data['parameters']) or '-'}",
        f"  outputs    y = ({', '.join(data['h'])})",
        "",
        f"EOJ of eq. (7): {_verdict(data)}",
    ]
    nb = len(data["blocks"])
    if nb > 1:
        sizes = ", ".join(str(len(b["states"])) for b in data["blocks"])
        lines.append(f"  block structure: {nb} independent blocks of {sizes} states; the EOJ is "
                     "block diagonal, its rank is the sum of the block ranks and a certifying "
                     "minor of the whole system is the product of the block minors.")
    for b, bl in enumerate(data["blocks"]):
        lines.append("")
        head = f"Block {b + 1}: " if nb > 1 else ""
        lines.append(f"{head}states ({', '.join(bl['states'])}), outputs "
                     f"({', '.join(bl['outputs'])}): rank {bl['rank']} of {len(bl['states'])} "
                     f"(Lie matrix of eq. (6): rank {bl['lie_rank']})")
        for mi in bl["certifying_minors"]:
            lines.append(f"  certifying minor [{'; '.join(mi['rows'])}]:")
            lines.append(f"    det = {mi['determinant']}")
            if mi["in_output_derivatives"]:
                lines.append(f"        = {mi['in_output_derivatives']}")
        rd = bl["rank_drop"]
        if rd["never"]:
            lines.append("  the rank never drops")
        elif bl["rank"] == len(bl["states"]):
            lines.append("  rank drops exactly where all of these vanish:")
            for e in rd["all_of"]:
                lines.append(f"    {e} = 0")
            if rd["solved_for"]:
                lines.append(f"  equivalently: {rd['solved_for']} = {rd['solution']} and")
                for e in rd["reduced"]:
                    lines.append(f"    {e} = 0")
    if data.get("cases"):
        lines.append("")
        lines.append("Operating sets (substitutions applied after differentiation):")
        for name, c in data["cases"].items():
            ranks = c["block_ranks"]
            total = sum(ranks)
            subs = ", ".join(f"{k} = {v}" for k, v in c["substitutions"].items())
            lines.append(f"  {name}: rank {total}" + (f" (per block {ranks})" if nb > 1 else ""))
            lines.append(f"    where {subs}")
            if c["minor_there"]:
                lines.append(f"    first certifying minor there: {c['minor_there'][0]}")
    lines.append("")
    lines.append(f"({data['seconds']:.2f} s)")
    return "\n".join(lines)


def to_latex(analysis: ObservabilityAnalysis, cases: dict | None = None) -> str:
    """LaTeX fragment (``align*`` environments) of the certifying minors and rank-drop sets."""
    out = [f"% Observability of {analysis.model.name}",
           f"% generic rank {analysis.generic_rank} of n = {analysis.n}"]
    for b, bl in enumerate(analysis.blocks):
        out.append(f"% block {b + 1}: states {', '.join(map(str, bl.states))}, rank {bl.rank}")
        out.append("\\begin{align*}")
        rows = []
        for mi in bl.certifying_minors:
            labels = ";\\ ".join(sp.latex(sp.Symbol(r[2:-1])) for r in mi.rows)
            rhs = sp.latex(mi.determinant)
            if mi.in_output_derivatives is not None:
                rhs += " = " + sp.latex(mi.in_output_derivatives)
            rows.append(f"\\det[\\mathrm{{d}}\\,{labels}] &= {rhs}")
        for e in bl.rank_drop.all_of:
            rows.append(f"\\text{{rank drop:}}\\quad 0 &= {sp.latex(e)}")
        out.append(" \\\\\n".join(rows))
        out.append("\\end{align*}")
    if cases:
        for name, subs in cases.items():
            ranks = rank_on(analysis, subs)
            out.append(f"% {name}: rank {sum(ranks)}")
    return "\n".join(out)
