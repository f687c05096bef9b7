"""Bearing-only target motion analysis with the observer at constant velocity (no manoeuvre).

The same relative model as ``tma_bearing_only.py`` with zero observer acceleration. Known
answer: rank 3 of 4; the bearings fix the direction of the relative trajectory but not its
scale, the unobservable direction ``(x, y, v_x, v_y)``.
"""

import sympy as sp

x, y, v_x, v_y = sp.symbols("x y v_x v_y")

name = "bearing-only target motion analysis, observer at constant velocity"
states = [x, y, v_x, v_y]
inputs = []
f = [v_x, v_y, 0, 0]
h = [sp.atan2(y, x)]
output_names = ["bearing"]
