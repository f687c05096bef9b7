"""Bearing-only target motion analysis: a target at constant velocity seen from an observer that
measures only the bearing.

State: the target's position and velocity relative to the observer, ``(x, y, v_x, v_y)``. The
observer's acceleration ``(a_x, a_y)`` is the input (known to the observer).

Known answer (Nardone and Aidala, IEEE T-AES 17(2), 1981): without an observer manoeuvre the
bearings are unchanged when the relative trajectory is scaled, so the rank is 3 and the
unobservable direction is the scale ``(x, y, v_x, v_y)``; an observer that accelerates breaks
the scale and the rank is 4. Run

    omniform observability --model examples/models/tma_bearing_only.py

and see ``tma_bearing_only_no_manoeuvre.py`` for the observer at constant velocity.
"""

import sympy as sp

x, y, v_x, v_y = sp.symbols("x y v_x v_y")
a_x, a_y = sp.symbols("a_x a_y")

name = "bearing-only target motion analysis, manoeuvring observer"
states = [x, y, v_x, v_y]
inputs = [a_x, a_y]
f = [v_x, v_y, -a_x, -a_y]
h = [sp.atan2(y, x)]
output_names = ["bearing"]
