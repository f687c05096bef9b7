"""Export of the defining conditions of cusp points (closed form) as JSON or LaTeX."""

from __future__ import annotations

import sympy as sp

from .design import Design
from .dkp import RHO, T, dkp_polynomial
from .torus import PHI, THETA, section_conditions

__all__ = ["conditions_dict", "conditions_latex"]


def _triple(design: Design):
    P = dkp_polynomial(design).as_expr()
    return P, sp.diff(P, T), sp.diff(P, T, 2)


def conditions_dict(design: Design) -> dict:
    """The conditions as strings (sympy syntax), with the meaning of every symbol."""
    poly = dkp_polynomial(design)
    cond = section_conditions(design)
    P, Pt, Ptt = _triple(design)
    params = {design.param_name: design.param_value} if design.param_name else {}
    return {
        "design": design.name,
        "provenance": design.provenance,
        "symbols": {
            "t": "tan(theta/2)", "theta": "platform orientation [rad]",
            "phi": "angle of leg 1's platform point on its circle, B1 = a1 + r1 (cos phi, sin phi)",
            "rho1": "constant input of the section", "rho2": "input of leg 2", "rho3": "input of leg 3",
            **({design.param_name: "family parameter"} if design.param_name else {}),
        },
        "family_parameter": params,
        "dkp_polynomial": {
            "variable": "t", "degree": poly.degree,
            "coefficients_highest_first": [str(c) for c in poly.exprs],
        },
        "triple_root": {
            "meaning": "cusp: P = dP/dt = d2P/dt2 = 0 and d3P/dt3 != 0 (three assembly modes coalesce)",
            "P": str(P), "P_t": str(Pt), "P_tt": str(Ptt),
        },
        "section": {
            "meaning": "for constant rho1: leg constraints F2 = F3 = 0, singular curve S = det N = 0 "
                       "(det DG = 0), cusp condition C = grad_q S . ker N = 0 with ker N = (-N12, N11); "
                       "reject points where a row of N vanishes",
            "unknowns": ["phi", "theta", "rho2", "rho3"],
            "F2": str(cond.F[0]), "F3": str(cond.F[1]),
            "N": [[str(cond.N[i, j]) for j in range(2)] for i in range(2)],
            "S": str(cond.S), "C": str(cond.C),
        },
    }


def conditions_latex(design: Design) -> str:
    """A LaTeX fragment (``align*``) with the same conditions."""
    poly = dkp_polynomial(design)
    cond = section_conditions(design)
    lines = [f"% defining conditions of cusp points, design {design.name} ({design.provenance})",
             r"% t = \tan(\theta/2); B_1 = a_1 + r_1(\cos\varphi, \sin\varphi)", r"\begin{align*}"]
    deg = poly.degree
    for k, c in enumerate(poly.exprs):
        lines.append(rf"  p_{{{deg - k}}} &= {sp.latex(c)} \\")
    lines.append(r"  P(t) &= \sum_k p_k t^k, \qquad P = P' = P'' = 0,\ P''' \neq 0 \\")
    lines.append(rf"  F_2 &= {sp.latex(cond.F[0])} \\")
    lines.append(rf"  F_3 &= {sp.latex(cond.F[1])} \\")
    for i in range(2):
        for j in range(2):
            lines.append(rf"  N_{{{i + 1}{j + 1}}} &= {sp.latex(cond.N[i, j])} \\")
    lines.append(r"  S &= N_{11} N_{22} - N_{12} N_{21} = 0 \\")
    lines.append(r"  C &= -N_{12}\,\partial_\varphi S + N_{11}\,\partial_\theta S = 0")
    lines.append(r"\end{align*}")
    return "\n".join(lines) + "\n"


_ = (RHO, PHI, THETA)
