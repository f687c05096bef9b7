"""Structural identifiability: the SIR epidemic model with a fraction of the infected reported.

``S' = -beta S I``, ``I' = beta S I - gamma I``, ``R' = gamma I``, ``y = kappa I``. Known answer
(the SIR examples of the identifiability literature, e.g. Chis et al., PLoS ONE 6, 2011):
``gamma`` is identifiable; ``beta``, ``kappa``, ``S`` and ``I`` are not, only ``beta / kappa``,
``kappa S`` and ``kappa I``: the scaling ``(S, I, beta, kappa) -> (lambda S, lambda I,
beta / lambda, kappa / lambda)``. ``R`` never reaches the output.
"""

import sympy as sp

S, I, R = sp.symbols("S I R")
beta, gamma, kappa = sp.symbols("beta gamma kappa")

name = "SIR, reported infected"
states = [S, I, R]
inputs = []
unknown_parameters = [beta, gamma, kappa]
f = [-beta * S * I, beta * S * I - gamma * I, gamma * I]
h = [kappa * I]
