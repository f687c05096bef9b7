"""Structural identifiability: the linear two-compartment model with elimination from both
compartments (a classic of pharmacokinetics; e.g. Bellu et al., Comput. Methods Programs
Biomed. 88, 2007, and the examples of StructuralIdentifiability.jl).

``x1' = -(k01 + k21) x1 + k12 x2 + u``, ``x2' = k21 x1 - (k02 + k12) x2``, ``y = x1``, with the
input ``u`` known and allowed to vary. Known answer: the transfer function has three
coefficients, ``k02 + k12``, ``k01 + k21`` and ``k01 k02 + k01 k12 + k02 k21``, for four rate
constants, so no rate constant is identifiable (and ``x2`` is not observable). Fixing
``k02 = 0`` (``two_compartment_central_elimination.py``) makes all of them identifiable.
"""

import sympy as sp

x1, x2 = sp.symbols("x1 x2")
u = sp.Symbol("u")
k01, k02, k12, k21 = sp.symbols("k01 k02 k12 k21")

name = "two-compartment model, elimination from both compartments"
states = [x1, x2]
inputs = [u]
unknown_parameters = [k01, k02, k12, k21]
f = [-(k01 + k21) * x1 + k12 * x2 + u, k21 * x1 - (k02 + k12) * x2]
h = [x1]
input_derivatives = {u: 3}
