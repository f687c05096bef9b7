"""Analytic designs: the factored DKP of similar base and platform, its points where four modes
meet, checked against an independent direct kinematics (a dense scan of the orientation,
tests/cuspidal_checks.py), and the refusals of designs outside the class."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sympy as sp
import yaml
from typer.testing import CliRunner

from cuspidal.analytic import dkp_structure, four_mode_points, geometric_class
from cuspidal.cli import app
from cuspidal.design import builtin_designs, design_from_dict, load_design
from cuspidal.section import search_cusps

from cuspidal_checks import all_modes, counts_on_circle, g_theta

runner = CliRunner()


@pytest.fixture(scope="module")
def similar():
    return load_design("similar-3rpr")


def _scaled(name: str, k: float):
    data = yaml.safe_load(builtin_designs()[name].read_text())
    for leg in data["legs"]:
        leg["pivot"] = [v * k for v in leg["pivot"]]
    data["platform"] = [[v * k for v in p] for p in data["platform"]]
    data.pop("examples", None)
    data["rho1_range"] = [v * k for v in data["rho1_range"]]
    return design_from_dict(data, f"{name}x{k:g}")


def test_similar_design_is_analytic_with_a_quartic_factor(similar):
    st = dkp_structure(similar)
    assert st.analytic and st.degree == 4
    assert st.geometry == "similar base and platform" == geometric_class(similar)
    modes = [f for f in st.factors if f["depends_on_inputs"]]
    const = [f for f in st.factors if not f["depends_on_inputs"]]
    assert [(f["degree"], f["multiplicity"]) for f in modes] == [(4, 1)]
    assert [(f["degree"], f["factor"]) for f in const] == [(2, "9*t**2 + 1")]  # no real root: carries no mode


def test_similar_design_modes_come_in_pairs_about_the_singular_orientation(similar):
    """Independently of the factorisation: at random inputs the modes found by a dense scan of
    theta are at most 4 and symmetric about theta_0 = 0 (a quadratic in tan^2(theta/2))."""
    rng = np.random.default_rng(24)
    seen = 0
    for _ in range(25):
        rho = rng.uniform(0.3, 6.0, 3)
        th = all_modes(similar, rho, n=40001)
        assert len(th) <= 4 and len(th) % 2 == 0
        np.testing.assert_allclose(np.sort(th), np.sort(-th), atol=2 * np.pi / 40000)
        seen += len(th) > 0
    assert seen >= 3  # the check saw real modes


def test_non_analytic_design_is_reported_so():
    d = load_design("ipc-3rpr")
    st = dkp_structure(d)
    assert not st.analytic and st.degree == 6 and st.geometry is None
    res = runner.invoke(app, ["analytic", "ipc-3rpr", "--rho1", "17", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["analytic"] is False and out["dkp_degree"] == 6 and out["four_mode_points"] == []
    assert "four_mode_note" in out


def test_four_mode_points_are_fourfold_roots_on_the_workspace_boundary(similar, rho1=2.5):
    """Each reported point: the configuration solves the constraints and is singular; the
    independent g(theta) has a fourfold root there (g(2h)/g(h) -> 2^4); and on a small circle
    around it the modes near theta_0 number 0 or 2 (the point is where the 2-mode region, the
    thin 4-mode region and the region of no assembly mode meet)."""
    from cuspidal import kinematics as kin

    pts = four_mode_points(similar, rho1)
    assert pts, "a section of the similar design without four-mode points"
    scale = similar.size + rho1
    for p in pts:
        rho = np.array([rho1, p.rho2, p.rho3])
        X = np.array(p.X)
        assert np.max(np.abs(kin.constraints(similar, X, rho))) < 1e-9 * scale**2
        J = kin.j_dkp(similar, X, rho)
        assert abs(np.linalg.det(J)) < 1e-9 * np.prod(np.linalg.norm(J, axis=-1))
        g_max = np.max(np.abs(g_theta(similar, rho, np.linspace(-np.pi, np.pi, 2001))))
        assert abs(g_theta(similar, rho, np.array([p.theta]))[0]) < 1e-9 * g_max
        h = 1e-2
        ratio = g_theta(similar, rho, np.array([p.theta + 2 * h, p.theta - 2 * h])) / \
            g_theta(similar, rho, np.array([p.theta + h, p.theta - h]))
        np.testing.assert_allclose(np.log2(ratio), 4.0, atol=0.05)
        counts = counts_on_circle(similar, rho1, (p.rho2, p.rho3), 1e-2 * scale, p.theta, samples=48,
                                  window=0.6)
        assert {0, 2} <= set(counts.tolist()) <= {0, 2, 4}


def test_similar_design_has_no_cusps_and_its_counts_are_certified(similar):
    found = search_cusps(similar, 1.0)
    assert found.cusps == [] and found.certified, found.reason
    assert found.certificate["analytic"]["dkp_degree"] == 4
    assert len(found.certificate["four_mode_points"]) == len(four_mode_points(similar, 1.0))


@pytest.mark.slow
def test_analytic_structure_and_four_mode_points_do_not_depend_on_units(similar):
    big = _scaled("similar-3rpr", 1000.0)
    st = dkp_structure(big)
    assert st.analytic and st.degree == 4 and st.geometry == "similar base and platform"
    small, large = four_mode_points(similar, 1.0), four_mode_points(big, 1000.0)
    assert len(small) == len(large) > 0
    for p, q in zip(small, large):
        np.testing.assert_allclose([q.rho2, q.rho3], [1000 * p.rho2, 1000 * p.rho3], rtol=1e-9)
        assert abs(q.theta - p.theta) < 1e-9


@pytest.mark.slow
def test_transition_around_a_four_mode_point_is_refused_with_the_reason(tmp_path):
    """On the similar design every four-mode point lies on the boundary of the section's
    workspace (see the test above): no loop around it keeps a real assembly mode, and
    ``transition --four-mode`` says so (exit 1) without writing a loop it did not find."""
    out = tmp_path / "fm"
    res = runner.invoke(app, ["transition", "similar-3rpr", "--rho1", "1", "--four-mode", "0", "--radius", "0.05",
                                 "--out", str(out)])
    assert res.exit_code == 1, res.output
    assert "no real assembly mode" in res.output and "four-mode point" in res.output
    assert not out.exists()
    res = runner.invoke(app, ["transition", "similar-3rpr", "--rho1", "1", "--four-mode", "9"])
    assert res.exit_code == 3 and "out of range" in res.output


def test_common_roots_at_an_algebraic_rho2_match_a_float_search_and_solve_both_conditions():
    """The four-mode conditions' common roots in rho3 at an algebraic root rho2 of their
    resultant, matched at 50 digits, against the search in floating point (both polynomials'
    roots by numpy, matched within 1e-7: what the search fell back to before, after a gcd over the
    root's field that sympy cannot take real roots over): the same roots, and each a root of both
    conditions at 40 digits."""
    from cuspidal import analytic

    d = load_design("similar-3rpr")
    poly = analytic.dkp_polynomial(d)
    P = sp.expand(sum(c * analytic.T ** (poly.degree - k) for k, c in enumerate(poly.exprs))
                  .xreplace({analytic.RHO[0]: sp.Rational(2)}))
    Prev = sp.expand(analytic.T ** poly.degree * P.xreplace({analytic.T: 1 / analytic.T}))
    eqs = [Prev.xreplace({analytic.T: 0}), sp.diff(Prev, analytic.T, 2).xreplace({analytic.T: 0})]
    p1, p2 = (sp.Poly(e, analytic.RHO[1], analytic.RHO[2]) for e in eqs)
    R = sp.Poly(sp.resultant(p1.as_expr(), p2.as_expr(), analytic.RHO[2]), analytic.RHO[1])
    algebraic = [r for r in sorted(set(R.real_roots())) if not r.is_Rational]
    assert algebraic
    found = 0
    for r2 in algebraic:
        s1, s2 = (sp.Poly(p.as_expr().xreplace({analytic.RHO[1]: r2}), analytic.RHO[2]) for p in (p1, p2))
        a = np.roots([complex(c) for c in s1.all_coeffs()])
        b = np.roots([complex(c) for c in s2.all_coeffs()])
        want = sorted({x.real for x in a if abs(x.imag) < 1e-9 and np.min(np.abs(b - x), initial=1.0) < 1e-7})
        got = sorted(set(analytic._common_real_roots(p1, p2, r2)))
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
        x = sp.Float(r2.evalf(60), 60)
        for r3 in got:
            for p in (p1, p2):
                q = sp.Poly(p.as_expr().xreplace({analytic.RHO[1]: x}), analytic.RHO[2])
                scale = sum(abs(c) * max(1.0, abs(r3)) ** k for k, c in enumerate(reversed(q.all_coeffs())))
                # evaluated with 40-digit sympy Floats; r3 is a double: 1e-12, not 1e-40
                assert abs(q.eval(sp.Float(r3, 40))) <= 1e-12 * scale
        found += len(got)
    assert found > 0
