"""Unobservable directions as numbers at a real sample point: always reported, the same basis
as the closed form, and labelled in the JSON with the form each direction is in."""

import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
import typer
from typer.testing import CliRunner

from omniform.observability.analysis import analyse
from omniform.cli.observability import register
from omniform.observability.extras import extended_output_jacobian
from omniform.observability.model import load_user_model
from omniform.observability.report import CLOSED_FORM, NUMERIC, to_dict

MODELS = Path(__file__).resolve().parents[1] / "examples" / "models"
DEFICIENT = ["tma_bearing_only_no_manoeuvre", "unicycle_range_anchor", "lotka_volterra", "sir",
             "two_compartment"]


def _eoj_at(block, point):
    eoj = extended_output_jacobian(block.model, None, block.input_derivatives).matrix
    subs = {s: point.get(s, 0.0) for s in eoj.free_symbols}  # input derivatives: see point
    return np.array(eoj.subs(subs).evalf(), dtype=float)


@pytest.mark.parametrize("name", DEFICIENT)
def test_numeric_basis_is_the_kernel_at_its_point_and_spans_the_closed_form(name):
    model, _ = load_user_model(MODELS / f"{name}.py")
    a = analyse(model, seed=2)
    for bl in a.blocks:
        if bl.rank == len(bl.states):
            assert bl.numeric is None
            continue
        nk = bl.numeric
        assert len(nk.vectors) == len(bl.states) - bl.rank and nk.residual < 1e-9
        N = np.array([[vec.get(s, 0.0) for s in bl.states] for vec in nk.vectors])
        if bl.model.input_orders:  # the closed-form EOJ then has input derivative symbols
            continue
        if len(bl.states) <= 4:  # the closed-form EOJ itself is cheap only for small blocks
            J = _eoj_at(bl, nk.point)
            assert np.abs(J @ N.T).max() <= 1e-8 * max(np.abs(J).max(), 1.0) * np.abs(N).max()
        assert bl.directions is not None  # within the default (unlimited) budget
        C = np.array([[float(sp.sympify(vec.get(s, 0)).subs(nk.point)) for s in bl.states]
                      for vec in bl.directions])
        both = np.linalg.svd(np.vstack([N, C]), compute_uv=False)
        assert np.sum(both > 1e-9 * both[0]) == len(nk.vectors)  # the same span


def test_known_directions_at_the_point():
    model, _ = load_user_model(MODELS / "tma_bearing_only_no_manoeuvre.py")
    (bl,) = analyse(model, symbolic_budget=0).blocks
    assert bl.directions is None and "unobservable directions" in bl.skipped
    (vec,) = bl.numeric.vectors
    x, y, vx, vy = bl.states
    pt = bl.numeric.point
    scale = vec[vy] / pt[vy]  # the scale of the relative trajectory
    for s in (x, y, vx):
        assert vec[s] == pytest.approx(scale * pt[s], rel=1e-9)
    model, _ = load_user_model(MODELS / "unicycle_range_anchor.py")
    (bl,) = analyse(model, symbolic_budget=0).blocks
    (vec,) = bl.numeric.vectors
    x, y, th = bl.states
    x_a, y_a = sp.symbols("x_a y_a")
    pt = bl.numeric.point  # the rotation about the anchor, theta component 1
    assert vec[th] == 1.0
    assert vec[x] == pytest.approx(-(pt[y] - pt[y_a]), rel=1e-9)
    assert vec[y] == pytest.approx(pt[x] - pt[x_a], rel=1e-9)


def test_json_says_which_form_each_direction_is_in():
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    path = str(MODELS / "two_compartment.py")
    res = CliRunner().invoke(app, ["observability", "--model", path, "--json",
                                   "--symbolic-budget", "0"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["unobservable_direction_forms"] == [NUMERIC]
    (vec,) = data["unobservable_directions"]
    assert all(isinstance(v, float) for v in vec.values())
    (block,) = data["blocks"]
    assert set(vec) <= set(block["direction_sample_point"])
    model, _ = load_user_model(path)
    full = to_dict(analyse(model))
    assert full["unobservable_direction_forms"] == [CLOSED_FORM]
    assert all(isinstance(v, str) for v in full["unobservable_directions"][0].values())
    assert full["blocks"][0]["unobservable_directions_numeric"]  # the numbers are always there
    assert set(full["unobservable_directions"][0]) == set(vec)  # same zero pattern


def test_largest_deficient_example_gets_numeric_directions_with_the_rank():
    model, _ = load_user_model(MODELS / "spring_chain_relative.py")
    a = analyse(model, symbolic_budget=0)
    (bl,) = a.blocks
    assert a.generic_rank == 18 and bl.directions is None
    q = [s for s in bl.states if str(s).startswith("q")]
    p = [s for s in bl.states if str(s).startswith("p")]
    got = sorted((tuple(sorted(map(str, vec))), tuple(vec.values())) for vec in bl.numeric.vectors)
    want = sorted([(tuple(sorted(map(str, q))), (1.0,) * 10), (tuple(sorted(map(str, p))),
                                                                 (1.0,) * 10)])
    assert [g[0] for g in got] == [w[0] for w in want]
    for (_, vals), _w in zip(got, want):
        assert np.allclose(vals, 1.0, rtol=1e-9)
    data = to_dict(a)
    # constant fields (the common translation and velocity) are found exactly modulo p and
    # rebuilt as rationals: the numbers are their closed form, with no sample point
    assert data["unobservable_direction_forms"] == [CLOSED_FORM, CLOSED_FORM]
    assert all(set(vec.values()) == {"1"} for vec in data["unobservable_directions"])
    assert bl.numeric.point == {}
