"""The exact rank engine: Taylor-mode rows against the closed-form EOJ at the same point modulo
p, linear algebra modulo p, the stated error probability, lowering errors, the time budget and
the model file."""

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
import typer
from typer.testing import CliRunner

from omniform.observability import symbolic as S
from omniform.observability.analysis import analyse
from omniform.cli.observability import register
from omniform.observability.exact import (
    GRID,
    PRIME,
    LoweringError,
    _trig_normal,
    exact_generic_rank,
    lower_model,
    nullspace_mod,
    random_point,
    rank_mod,
    taylor_rows,
    trials_for,
)
from omniform.observability.extras import Budget
from omniform.observability.model import ObservabilityModel, derivative_symbol, load_user_model


def _mod(q) -> int:
    q = sp.Rational(q)
    return int(q.p) % PRIME * pow(int(q.q), PRIME - 2, PRIME) % PRIME


def _closed_form_rows_mod(model, low, pt, order):
    """The closed-form EOJ with derivative inputs, evaluated modulo p at the engine's point:
    symbols at their values, sin/cos of each angle at the point's circle values, input
    derivatives u^(j) = j! * (Taylor coefficient j)."""
    orders = dict(model.input_orders)
    e = S.extended_output_jacobian(model, order)
    subs, values = {}, dict(pt.values)
    for key, nodes in low.program.memo.items():
        if isinstance(key, tuple) and key[0] == "sincos":
            sv, cv = pt.circles[nodes[0]]
            s_sym, c_sym = sp.Dummy(), sp.Dummy()
            subs[sp.sin(key[1])], subs[sp.cos(key[1])] = s_sym, c_sym
            values[s_sym], values[c_sym] = sv, cv
    for u, coeffs in pt.inputs.items():
        for j in range(1, orders.get(u, 0) + 1):
            values[derivative_symbol(str(u), j)] = coeffs[j] * math.factorial(j) % PRIME
    out = np.zeros(e.matrix.shape, dtype=np.int64)
    for r in range(e.matrix.rows):
        for c in range(e.matrix.cols):
            entry = _trig_normal(e.matrix[r, c]).xreplace(subs)
            num, den = sp.fraction(sp.together(entry))
            nv = sp.Poly(num, *values).eval(tuple(values.values())) if num.free_symbols else num
            dv = sp.Poly(den, *values).eval(tuple(values.values())) if den.free_symbols else den
            out[r, c] = _mod(nv) * pow(_mod(dv), PRIME - 2, PRIME) % PRIME
    return out, e.rows


def _models():
    x, y, z = sp.symbols("x y z")
    u = sp.Symbol("u")
    a = sp.Symbol("a")
    rational = ObservabilityModel([x, y, z], [u], [y * z + u, x - a * z / (1 + y**2), x * y - u],
                                  [x + y**2, z / (x + 2)], parameters=[a], input_orders={u: 2})
    return [rational, S.leader_follower_model(1)]


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("seed", [0, 1])
def test_taylor_rows_equal_closed_form_eoj_modulo_p(which, seed):
    """Row (i, k) of the engine is d(y_i^(k)) / k!: the closed-form EOJ row, scaled."""
    model = _models()[which]
    low = lower_model(model)
    pt = random_point(low.program, np.random.default_rng(seed), model.inputs,
                      dict(model.input_orders))
    order = model.n - 1
    rows, labels = taylor_rows(low, pt, order)
    closed, closed_rows = _closed_form_rows_mod(model, low, pt, order)
    assert list(labels) == list(closed_rows)
    for r, (_, k) in enumerate(labels):
        assert np.array_equal(rows[r] * math.factorial(k) % PRIME, closed[r])


@pytest.mark.parametrize("seed", range(4))
def test_rank_and_kernel_modulo_p(seed):
    rng = np.random.default_rng(seed)
    r = 1 + seed
    A = rng.integers(-5, 6, (7, r)) @ rng.integers(-5, 6, (r, 6))
    assert rank_mod(A) == sp.Matrix(A.tolist()).rank()
    K = nullspace_mod(A)
    assert K.shape == (6 - rank_mod(A), 6)
    assert not np.any((A % PRIME) @ K.T % PRIME)


def test_error_probability_and_certainty():
    assert trials_for(1 - 1e-3, 1000) < trials_for(1 - 1e-12, 1000)
    with pytest.raises(ValueError, match="certainty"):
        trials_for(1.0, 10)
    m = S.leader_follower_model(1)
    for c in (0.9, 1 - 1e-12):
        er = exact_generic_rank(m, certainty=c)
        assert er.error_probability <= 1 - c
        # psi and beta have declared ranges: drawn from the grid of GRID - 1 rationals
        assert er.error_probability == pytest.approx((er.degree / (GRID - 1)) ** er.trials)
    free = S.ObservabilityModel(m.states, m.inputs, m.f, m.h)
    er = exact_generic_rank(free)
    assert er.error_probability == pytest.approx((er.degree / (PRIME - 1)) ** er.trials)


def test_lowering_rejects_what_it_cannot_make_exact():
    x, y = sp.symbols("x y")
    dep = ObservabilityModel([x, y], [], [sp.sin(x / 2), sp.sin(x)], [x])
    with pytest.raises(LoweringError, match="independent angles"):
        exact_generic_rank(dep)
    nonlinear = ObservabilityModel([x, y], [], [y, 0], [sp.atan(x) ** 2])
    with pytest.raises(LoweringError, match="nonlinearly"):
        exact_generic_rank(nonlinear)
    in_rate = ObservabilityModel([x, y], [], [sp.atan(y), 0], [x])
    with pytest.raises(LoweringError, match="f: rate"):
        exact_generic_rank(in_rate)
    with pytest.raises(LoweringError, match="besselj"):
        exact_generic_rank(ObservabilityModel([x, y], [], [sp.besselj(0, y), 0], [x]))


def test_independent_angles_and_constants_are_exact():
    """sin(2x), sin(x + y), floats and pi are lowered exactly or to long rationals."""
    x, y = sp.symbols("x y")
    m = ObservabilityModel([x, y], [], [sp.sin(2 * x) + 0.5 * sp.cos(x + y), sp.pi * x],
                           [sp.sin(x)])
    assert exact_generic_rank(m).rank == 2


def test_budget_interrupts_and_reports_skipped():
    b = Budget(0.2)
    t0 = time.perf_counter()

    def forever():
        while True:
            pass

    assert b.run("spin", forever) is None
    assert b.skipped == ["spin"]
    assert b.run("later", lambda: 1) is None  # nothing left
    assert b.skipped == ["spin", "later"]
    assert time.perf_counter() - t0 < 60  # it returned at all
    assert Budget(None).run("free", lambda: 7) == 7


def test_zero_budget_keeps_rank_and_verdicts():
    a = analyse(S.leader_follower_model(1), symbolic_budget=0)
    assert a.generic_rank == 3 and all(a.verdicts.values())
    assert set(a.skipped) == {"certifying minors", "rank-drop conditions"}
    assert a.blocks[0].certifying_minors == () and a.blocks[0].rank_drop is None


def test_unknown_parameters_are_constant_states():
    x = sp.Symbol("x")
    k = sp.Symbol("k")
    m = ObservabilityModel([x], [], [-k * x], [x], unknown_parameters=[k])
    assert m.parameters == () and m.coordinates == (x, k)
    a = analyse(m, extras=False)
    assert a.n == 2 and a.generic_rank == 2 and a.verdicts == {x: True, k: True}
    with pytest.raises(ValueError, match="unknown_parameters"):
        ObservabilityModel([x], [], [-k * x], [x], unknown_parameters=[x])


def _write(tmp_path, body):
    p = tmp_path / "model.py"
    p.write_text("import sympy as sp\nx, v, k = sp.symbols('x v k')\n" + body)
    return p


def test_model_file_fields(tmp_path):
    p = _write(tmp_path, "states = [x]\ninputs = [v]\nf = [-k * x + v]\nh = [x]\n"
                         "unknown_parameters = [k]\ninput_derivatives = 2\n"
                         "sample_ranges = {x: (0.5, 3.0)}\n")
    m, cases = load_user_model(p)
    assert m.unknown_parameters == (sp.Symbol("k"),) and m.parameters == ()
    assert m.input_orders == ((sp.Symbol("v"), 2),)
    assert m.sample_ranges == ((sp.Symbol("x"), (0.5, 3.0)),)
    assert cases == {}


@pytest.mark.parametrize("body, field", [
    ("states = [x]\ninputs = [v]\nf = [v]\nh = [x]\nsample_ranges = {x: (3, 1)}\n",
     "sample_ranges"),
    ("states = [x]\ninputs = [v]\nf = [v]\nh = [x]\ninput_derivatives = {x: 1}\n",
     "input_derivatives"),
    ("states = [x, x]\ninputs = [v]\nf = [v, v]\nh = [x]\n", "states"),
    ("states = [x]\ninputs = [x]\nf = [x]\nh = [x]\n", "inputs"),
    ("states = [x]\ninputs = [v]\nf = [sp.besselj(0, x)]\nh = [x]\n", "besselj"),
])
def test_bad_model_file_exits_3_naming_the_field(tmp_path, body, field):
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    res = CliRunner().invoke(app, ["observability", "--model", str(_write(tmp_path, body))])
    assert res.exit_code == 3
    assert field in res.output and "Traceback" not in res.output


def test_json_shape_of_verdicts_and_directions(tmp_path):
    p = _write(tmp_path, "y = sp.Symbol('y')\nstates = [x, y]\ninputs = []\n"
                         "f = [0, 0]\nh = [x + y]\nunknown_parameters = [k]\n")
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    res = CliRunner().invoke(app, ["observability", "--model", str(p), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["states"] == {"x": "unobservable", "y": "unobservable"}
    assert data["unknown_parameters"] == {"k": "unidentifiable"}
    dirs = data["unobservable_directions"]
    assert len(dirs) == 2 and {"k": "1"} in dirs
    assert {"x": "-1", "y": "1"} in dirs or {"x": "1", "y": "-1"} in dirs
    assert data["generic_rank"] == 1 and data["n"] == 3
    assert 0 < data["error_probability"] <= 1 - data["certainty"]
