"""A unicycle measuring its range to one anchor at a known position.

State ``(x, y, theta)``, inputs ``(v, omega)``, anchor at ``(x_a, y_a)``. Known answer:
rotating the whole pose about the anchor changes neither the range nor the motion the
body-frame inputs produce, so the rank is 2 and the unobservable direction is that rotation,
``(-(y - y_a), x - x_a, 1)``. A compass removes it: see ``unicycle_range_anchor_compass.py``.
The forward speed is declared with one derivative (the robot may accelerate).
"""

import sympy as sp

x, y, theta = sp.symbols("x y theta")
v, omega = sp.symbols("v omega")
x_a, y_a = sp.symbols("x_a y_a")

name = "unicycle, range to one anchor"
states = [x, y, theta]
inputs = [v, omega]
parameters = [x_a, y_a]
f = [v * sp.cos(theta), v * sp.sin(theta), omega]
h = [sp.sqrt((x - x_a) ** 2 + (y - y_a) ** 2)]
output_names = ["range"]
input_derivatives = {v: 1}
sample_ranges = {theta: (-3.14159, 3.14159), v: (0.1, 1.0)}
cases = {"at rest": {v: 0}}
