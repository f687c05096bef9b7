"""A linear chain of four masses and springs, the position of the first mass measured.

Linear, so the answer is the Kalman rank of ``(A, C)``: 8 (observable) with distinct springs.
Declared as a plain model file; ``tests/test_observability_cases.py`` checks many random linear
systems against ``rank [C; CA; ...; CA^(n-1)]``.
"""

import sympy as sp

q = sp.symbols("q1:5")
p = sp.symbols("p1:5")
k = [sp.Rational(1), sp.Rational(2), sp.Rational(3), sp.Rational(5)]

name = "four masses and springs, first position measured"
states = list(q) + list(p)
inputs = []
f = list(p) + [
    -k[0] * q[0] + k[1] * (q[1] - q[0]),
    -k[1] * (q[1] - q[0]) + k[2] * (q[2] - q[1]),
    -k[2] * (q[2] - q[1]) + k[3] * (q[3] - q[2]),
    -k[3] * (q[3] - q[2]),
]
h = [q[0]]
