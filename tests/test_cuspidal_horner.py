"""cuspidal.horner: polynomials written as numpy functions by Horner's scheme, against exact
rational evaluation, against sympy's expressions of the section conditions (every design), the
data form of the disk cache, and a source written from numbers only."""

from __future__ import annotations

import io
import tokenize
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
from sympy.polys.rings import ring

from cuspidal import derive, horner, torus
from cuspidal.design import load_design
from cuspidal.dkp import RHO

X = sp.symbols("x0:4")
VARS = (horner.Variable("scale", "phi"), horner.Variable("scale", "theta"), horner.Variable("scale", "rho2", 0.5),
        horner.Variable("cos", "rho3"))


def _random_ring_element(rng, R, gens, terms):
    f = R.zero
    for _ in range(terms):
        e = rng.integers(0, 5, len(gens))
        c = sp.Rational(int(rng.integers(-10**6, 10**6)), int(rng.integers(1, 10**4)))
        m = R(c)
        for g, k in zip(gens, e):
            m *= g ** int(k)
        f += m
    return f


def _exact(f_terms, values):
    """The exact value of ``{exponents: Fraction}`` at float ``values`` (as exact rationals),
    and the sum of the terms' magnitudes."""
    v = [Fraction(float(x)) for x in values]
    total = bound = Fraction(0)
    for e, c in f_terms:
        t = Fraction(c)
        for x, k in zip(v, e):
            t *= x**k
        total += t
        bound += abs(t)
    return total, bound


def _args(x):
    """The generated function's arguments for the variables ``VARS`` at ``x``: phi, theta, rho2 / 0.5,
    arccos(rho3's cosine)."""
    return x[0], x[1], 0.0, x[2] / 0.5, np.arccos(x[3]), 0.0


def test_random_polynomials_equal_exact_rational_evaluation():
    rng = np.random.default_rng(11)
    R, *G = ring(X, sp.QQ)
    for trial in range(20):
        f = _random_ring_element(rng, R, G, int(rng.integers(1, 60)))
        poly = horner.poly_from_ring(f)
        fn = horner.compile_function([poly], VARS, single=True)
        pts = rng.uniform(-1.5, 1.5, (25, 4))
        pts[:, 3] = np.cos(np.arccos(np.clip(pts[:, 3], -1, 1)))  # the cosine the function will compute
        got = fn(*_args(pts.T))
        terms = [(e, Fraction(int(c.numerator), int(c.denominator))) for e, c in f.terms()]
        for k, x in enumerate(pts):
            value, bound = _exact(terms, x)
            # Horner in double precision: within a small multiple of eps times the terms' magnitudes
            assert abs(Fraction(float(got[k])) - value) <= 64 * 2.0**-52 * bound + Fraction(1, 10**300), (trial, k)


def test_a_polynomial_of_n_terms_takes_n_minus_1_additions():
    rng = np.random.default_rng(3)
    R, *G = ring(X, sp.QQ)
    for _ in range(10):
        f = _random_ring_element(rng, R, G, int(rng.integers(1, 80)))
        n = len(f.terms())
        src = horner.write_function([horner.poly_from_ring(f)], VARS, single=True)
        temps = [line for line in src.splitlines() if line.lstrip().startswith("t")]
        assert sum(line.count(" + ") for line in temps) == n - 1


def test_coefficients_rational_in_the_parameter_are_written_over_their_common_denominator():
    p = sp.Symbol("p", real=True)
    K = sp.QQ.frac_field(p)
    R, *G = ring(X[:2], K)
    rng = np.random.default_rng(5)
    for _ in range(8):
        f = R.zero
        for _ in range(6):
            a, b, c = (int(v) for v in rng.integers(-5, 6, 3))
            coeff = K.from_sympy((a * p**2 + b) / (p - 3) + c / (p + 2) if a or b or c else sp.Integer(1))
            f += R(coeff) * G[0] ** int(rng.integers(0, 4)) * G[1] ** int(rng.integers(0, 4))
        poly = horner.poly_from_ring(f, param_in_field=True)
        assert poly.denominator is not None and all(e[:2] == (0, 0) for e, _ in poly.denominator)
        variables = (horner.Variable("scale", "phi"), horner.Variable("scale", "theta"), horner.Variable("scale", "p"))
        fn = horner.compile_function([poly], variables, single=True)
        expr = f.as_expr()
        for x0, x1, pv in rng.uniform(-1.5, 1.5, (10, 3)):
            exact = expr.subs({X[0]: sp.Rational(x0), X[1]: sp.Rational(x1), p: sp.Rational(pv)})
            got = fn(x0, x1, 0.0, 0.0, 0.0, pv)
            assert abs(got - float(exact)) <= 1e-12 * max(1.0, abs(float(exact))), (got, exact)


def _frac_design(tmp_path):
    from importlib.resources import files

    text = (files("cuspidal") / "designs" / "rpr2prr-family.yaml").read_text()
    path = tmp_path / "frac.yaml"
    path.write_text(text.replace("link: link}", "link: 3/link}").replace("name: rpr2prr-family", "name: frac"))
    return load_design(str(path))


@pytest.mark.parametrize("name", ["ipc-3rpr", "similar-3rpr", "rpr2prr-d1", "rpr2prr-family", "3prr-equilateral",
                                  "3rrr-symmetric", "frac"])
def test_section_conditions_equal_sympys_expressions(name, tmp_path, monkeypatch):
    """The five functions of a design's conditions against ``lambdify`` of the sympy expressions
    (:func:`cuspidal.derive.to_expr`, which maps the ring's variables back to the angles and inputs
    independently), at random points of the torus, inputs and family parameter."""
    monkeypatch.setenv("CUSPIDAL_CACHE_DIR", "off")
    d = _frac_design(tmp_path) if name == "frac" else load_design(name)
    cond = torus._build(d)
    sp_ = derive.section_polynomials(d)
    ex = lambda f, **k: derive.to_expr(f, d, torus.PHI, torus.THETA, **k)  # noqa: E731
    args = (torus.PHI, torus.THETA, *RHO, d.param_symbol)
    ref = {"system": [ex(f) for f in (*sp_.F, sp_.S, sp_.C)],
           "jac": [ex(f, d_input=(k % 4) - 1 if k % 4 >= 2 else None) for k, f in enumerate(sp_.jacobian)],
           "rows": [ex(f) for f in sp_.N]}
    fns = {what: sp.lambdify(args, exprs, "numpy") for what, exprs in ref.items()}
    rng = np.random.default_rng(17)
    size = d.size
    v = np.column_stack([rng.uniform(-np.pi, np.pi, (40, 2)), rng.uniform(-2 * size, 2 * size, (40, 2))])
    for rho1, pv in zip(rng.uniform(-2 * size, 2 * size, 3), rng.uniform(0.7, 2.9, 3)):
        p = pv if d.param_name else 0.0
        for what, got in (("system", cond.system(v, rho1, p)), ("jac", cond.jacobian(v, rho1, p).reshape(40, 16)),
                          ("rows", cond.N_rows(v, rho1, p).reshape(40, 4))):
            want = np.stack(np.broadcast_arrays(*[np.asarray(o, float)
                                                  for o in fns[what](v[:, 0], v[:, 1], rho1, v[:, 2], v[:, 3], p)]), -1)
            scale = np.max(np.abs(want), axis=0) + 1e-300
            np.testing.assert_allclose(got / scale, want / scale, rtol=0, atol=1e-12, err_msg=f"{name} {what}")
        S = cond.S_value(v[:, 0], v[:, 1], rho1, v[:, 2], v[:, 3], p)
        C = cond.C_value(v[:, 0], v[:, 1], rho1, v[:, 2], v[:, 3], p)
        np.testing.assert_array_equal(S, cond.system(v, rho1, p)[:, 2])
        np.testing.assert_array_equal(C, cond.system(v, rho1, p)[:, 3])


def test_the_data_form_round_trips_and_refuses_anything_else():
    R, *G = ring(X, sp.QQ)
    f = _random_ring_element(np.random.default_rng(2), R, G, 30)
    poly = horner.poly_from_ring(f)
    assert horner.Poly.from_data(poly.as_data(), 4) == poly
    good = poly.as_data()
    for bad_term in ([[1, 2, 3], good["num"][0][1]], [[1, 2, 3, -1], good["num"][0][1]],
                     [[1, 2, 3, 1.0], good["num"][0][1]], [[1, 2, 3, True], good["num"][0][1]],
                     [[1, 2, 3, 10**6], good["num"][0][1]], [[1, 2, 3, 4], "1/0"], [[1, 2, 3, 4], (float("inf")).hex()],
                     [[1, 2, 3, 4], "__import__('os')"]):
        with pytest.raises((ValueError, TypeError)):
            horner.Poly.from_data({"num": [bad_term], "den": None}, 4)
    with pytest.raises(ValueError):
        horner.Variable("exec", "phi")
    with pytest.raises(ValueError):
        horner.Variable("cos", "__import__('os')")
    with pytest.raises(ValueError):
        horner.write_function([poly], VARS, name="f(); import os")


def test_the_source_holds_only_its_own_names_and_numbers():
    """What a generated function can do is fixed by this module: its tokens are the arguments,
    ``np.cos``/``np.sin``, its own temporaries, numbers and arithmetic."""
    R, *G = ring(X, sp.QQ)
    f = _random_ring_element(np.random.default_rng(8), R, G, 40)
    src = horner.write_function([horner.poly_from_ring(f), horner.poly_from_ring(f * f)], VARS)
    allowed = set(horner.ARGS) | {"def", "return", "conditions", "np", "cos", "sin"}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.NAME:
            assert tok.string in allowed or tok.string[0] in "xt" and tok.string[1:].replace("_", "").isdigit(), tok
        elif tok.type == tokenize.OP:
            assert tok.string in "()*+/-,.:=", tok
        else:
            assert tok.type in (tokenize.NUMBER, tokenize.NEWLINE, tokenize.NL, tokenize.INDENT, tokenize.DEDENT,
                                tokenize.ENDMARKER), tok
