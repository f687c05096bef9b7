"""Worked example: a unicycle measuring the bearing to a known landmark.

Run it with ``python examples/landmark_bearing.py``, or analyse the model file from the command
line with ``omniform observability --model examples/landmark_bearing.py``.

State ``(x, y, theta)``, inputs ``(v, omega)``, landmark at the known point ``(x_l, y_l)``. The
camera gives the bearing of the landmark in the robot's frame,
``h = atan2(y_l - y, x_l - x) - theta``.

The answer is known: rotating the robot's pose about the landmark changes neither the body-frame
bearing nor the motion that the body-frame inputs produce, so the body-frame bearing to a single
landmark can never be observable. The EOJ has generic rank 2, and its kernel is the rotation
about the landmark, ``(-(y - y_l), x - x_l, 1)``. A compass (measuring ``theta``) breaks the
symmetry: the rank is 3 as soon as the robot moves, except when it drives along the line of
sight to the landmark (the bearing then stays constant and the range is unobservable).
"""

import sympy as sp

x, y, theta = sp.symbols("x y theta")
v, omega = sp.symbols("v omega")
x_l, y_l = sp.symbols("x_l y_l")

# What `omniform observability --model` reads from this file.
name = "unicycle, body-frame bearing to a known landmark"
states = [x, y, theta]
inputs = [v, omega]
parameters = [x_l, y_l]
f = [v * sp.cos(theta), v * sp.sin(theta), omega]
h = [sp.atan2(y_l - y, x_l - x) - theta]
output_names = ["bearing"]
cases = {"at rest": {v: 0}}


def main():
    from omniform.observability.analysis import analyse
    from omniform.observability.extras import extended_output_jacobian
    from omniform.observability.model import ObservabilityModel
    from omniform.observability.report import to_text

    body = ObservabilityModel(states, inputs, f, h, parameters, output_names, name)
    result = analyse(body)
    print(f"{name}: generic rank {result.generic_rank} of {result.n}")
    (direction,) = result.blocks[0].directions
    print("unobservable direction found by the engine:", direction)
    J = extended_output_jacobian(body).matrix
    rotation = sp.Matrix([-(y - y_l), x - x_l, 1])
    residual = sp.simplify(J * rotation)
    print("EOJ times the rotation about the landmark:", list(residual))

    compass = ObservabilityModel(states, inputs, f, h + [theta], parameters,
                                 ["bearing", "theta"],
                                 "unicycle, bearing to a known landmark and a compass")
    print()
    print(to_text(analyse(compass, symbolic_budget=30), {"at rest": {v: 0}}).rsplit("\n", 2)[0])


if __name__ == "__main__":
    main()
