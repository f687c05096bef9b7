"""Structural identifiability: the Lotka-Volterra predator-prey model with the prey observed.

``x1' = a x1 - b x1 x2``, ``x2' = -c x2 + d x1 x2``, ``y = x1``. Known answer (e.g. the
Lotka-Volterra example of StructuralIdentifiability.jl): ``a``, ``c`` and ``d`` are
identifiable; ``b`` and the predator ``x2`` are not, only their product ``b x2`` is: the
unobservable direction is the scaling ``(x2, b) -> (lambda x2, b / lambda)``, i.e.
``(x2: x2, b: -b)``.
"""

import sympy as sp

x1, x2 = sp.symbols("x1 x2")
a, b, c, d = sp.symbols("a b c d")

name = "Lotka-Volterra, prey observed"
states = [x1, x2]
inputs = []
unknown_parameters = [a, b, c, d]
f = [a * x1 - b * x1 * x2, -c * x2 + d * x1 * x2]
h = [x1]
