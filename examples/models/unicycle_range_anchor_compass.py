"""A unicycle measuring its range to one anchor and its heading (a compass).

As ``unicycle_range_anchor.py`` with ``theta`` measured too. Known answer: rank 3, every state
observable while the robot moves (at rest the range and the heading fix only a circle).
"""

import sympy as sp

x, y, theta = sp.symbols("x y theta")
v, omega = sp.symbols("v omega")
x_a, y_a = sp.symbols("x_a y_a")

name = "unicycle, range to one anchor and a compass"
states = [x, y, theta]
inputs = [v, omega]
parameters = [x_a, y_a]
f = [v * sp.cos(theta), v * sp.sin(theta), omega]
h = [sp.sqrt((x - x_a) ** 2 + (y - y_a) ** 2), theta]
output_names = ["range", "heading"]
cases = {"at rest": {v: 0}}
