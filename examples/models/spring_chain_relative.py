"""Ten masses on a line joined by cubic springs; only the distance between the first two is
measured.

Known answer: the springs and the measurement depend only on differences of positions, so
moving every mass by the same amount, or giving every mass the same extra velocity, changes no
output. The rank is 18 of 20 and the unobservable directions are the common translation
``(q1, ..., q10) = (1, ..., 1)`` and the common velocity ``(p1, ..., p10) = (1, ..., 1)``. The
largest rank-deficient model here: its directions in closed form take longer than the default
budget, the numeric basis comes with the rank.
"""

import sympy as sp

m = 10
q = sp.symbols(f"q1:{m + 1}")
p = sp.symbols(f"p1:{m + 1}")

name = "ten masses, cubic springs, distance between the first two measured"
states = list(q) + list(p)
inputs = []
f = list(p)
for i in range(m):
    acc = sp.Integer(0)
    for j in (i - 1, i + 1):
        if 0 <= j < m:
            d = q[j] - q[i]
            acc += d + d**3 / (i + j + 1)  # stiffer near the start of the chain
    f.append(acc)
h = [q[1] - q[0]]
output_names = ["gap"]
