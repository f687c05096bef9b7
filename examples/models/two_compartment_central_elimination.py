"""Structural identifiability: the two-compartment model with elimination from the central
compartment only (``k02 = 0``). Known answer: ``k01``, ``k12``, ``k21`` are globally
identifiable and ``x2`` is observable (the three transfer-function coefficients ``k12``,
``k01 + k21 + k12`` and ``k01 k12`` determine them)."""

import sympy as sp

x1, x2 = sp.symbols("x1 x2")
u = sp.Symbol("u")
k01, k12, k21 = sp.symbols("k01 k12 k21")

name = "two-compartment model, elimination from the central compartment"
states = [x1, x2]
inputs = [u]
unknown_parameters = [k01, k12, k21]
f = [-(k01 + k21) * x1 + k12 * x2 + u, k21 * x1 - k12 * x2]
h = [x1]
input_derivatives = {u: 3}
