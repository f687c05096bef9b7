"""Declared sample ranges in the exact engine: rationals inside the ranges, circle points on the
arc the box allows, branches resolved on the box, so that a model whose generic rank differs
outside its declared box gets the in-box answer."""

import math
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
import typer
from typer.testing import CliRunner

from omniform.observability.analysis import analyse
from omniform.cli.observability import register
from omniform.observability.exact import (
    GRID,
    PRIME,
    exact_generic_rank,
    lower_model,
    random_point,
    sample_box,
)
from omniform.observability.model import ObservabilityModel, resolve_branches

x, v, th, w = sp.symbols("x v theta omega")


def _grid_index(residue: int, lo: float, hi: float) -> int:
    """k with residue == lo + (hi - lo) k / GRID modulo p (unique among 0 ... p - 1)."""
    lo, hi = Fraction(lo), Fraction(hi)
    step = (hi - lo) / GRID
    num = (residue - lo.numerator * pow(lo.denominator, -1, PRIME)) % PRIME
    return num * step.denominator % PRIME * pow(step.numerator % PRIME, -1, PRIME) % PRIME


def _rectified(low, high):
    """A position behind a one-sided sensor that reads max(x, 0); constant velocity."""
    return ObservabilityModel([x, v], [], [v, 0], [sp.Max(x, 0)], sample_ranges={x: (low, high)})


def test_rank_differs_outside_the_box_and_the_in_box_answer_is_given():
    # in front of the sensor the reading is x: (x, v) observable; behind it the reading is 0
    inside = exact_generic_rank(_rectified(0.5, 3.0), seed=3)
    assert inside.rank == 2 and inside.observable == (True, True)
    behind = analyse(_rectified(-3.0, -0.5), seed=3)
    assert behind.generic_rank == 0 and not any(behind.verdicts.values())
    assert resolve_branches(_rectified(-3.0, -0.5)).h == (0,)


@pytest.mark.parametrize("expr, low, high, want", [
    (sp.Abs(x - 1), 2.0, 3.0, x - 1),
    (sp.Abs(x - 1), -3.0, 0.0, 1 - x),
    (sp.Heaviside(x) * x, 0.1, 1.0, x),
    (sp.Piecewise((x**2, x < 0), (x, True)), 0.5, 1.0, x),
    (sp.Min(x, 2 - x) + sp.sign(x - 5), 1.5, 2.0, 2 - x - 1),
])
def test_branches_resolved_on_the_box(expr, low, high, want):
    m = ObservabilityModel([x], [], [0], [expr], sample_ranges={x: (low, high)})
    assert sp.simplify(resolve_branches(m).h[0] - want) == 0


def test_undecided_branch_is_an_error_naming_sample_ranges(tmp_path):
    with pytest.raises(ValueError, match="sample_ranges"):
        exact_generic_rank(_rectified(-1.0, 1.0))
    p = tmp_path / "model.py"
    p.write_text("import sympy as sp\nx, v = sp.symbols('x v')\nstates = [x, v]\ninputs = []\n"
                 "f = [v, 0]\nh = [sp.Max(x, 0)]\n")
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    res = CliRunner().invoke(app, ["observability", "--model", str(p)])
    assert res.exit_code == 3
    assert "sample_ranges" in res.output and "Traceback" not in res.output


def test_points_are_grid_rationals_inside_the_declared_ranges():
    m = ObservabilityModel([x, th], [v, w], [v * sp.cos(th), w], [x],
                           sample_ranges={x: (0.25, 0.75), v: (-2.0, -1.0), th: (0.1, 0.4)})
    low = lower_model(m)
    box = sample_box(low.program, m.sample_ranges)
    rng = np.random.default_rng(11)
    (sin_node,) = [i for i, nd in enumerate(low.program.nodes) if nd[0] == "sin"]
    t_lo, t_hi = math.tan(0.05), math.tan(0.2)
    assert box.circles[sin_node] == (Fraction(t_lo), Fraction(t_hi))
    for _ in range(20):
        pt = random_point(low.program, rng, m.inputs, {}, PRIME, box)
        assert 0 < _grid_index(pt.values[x], 0.25, 0.75) < GRID
        assert 0 < _grid_index(pt.inputs[v][0], -2.0, -1.0) < GRID
        s, c = pt.circles[sin_node]
        t = s * pow((1 + c) % PRIME, -1, PRIME) % PRIME  # tan(a/2) = sin a / (1 + cos a)
        assert 0 < _grid_index(t, t_lo, t_hi) < GRID
    assert w not in box.symbols  # undeclared: uniform over the field


def test_no_range_means_whole_circle_and_the_field():
    m = ObservabilityModel([th], [w], [w], [sp.sin(th)])
    low = lower_model(m)
    box = sample_box(low.program, m.sample_ranges)
    assert not box.circles and not box.symbols and box.set_size() == PRIME - 1
    wide = sample_box(low.program, {th: (-4.0, 4.0)})  # more than a period: the whole circle
    assert not wide.circles and wide.set_size() == GRID - 1


def test_error_probability_uses_the_grid_size():
    a = exact_generic_rank(_rectified(0.5, 3.0))
    assert a.error_probability == pytest.approx((a.degree / (GRID - 1)) ** a.trials)
    assert a.error_probability <= 1e-9
