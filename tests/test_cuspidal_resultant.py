"""The multi-modular resultant in y: equal to sympy's and to flint's bivariate resultant, and the
cusps it leads to are those the previous (bivariate) resultant led to, on every shipped design."""

import numpy as np
import pytest
import sympy as sp

from cuspidal.design import load_design
from cuspidal.elimination import _XY, eliminate, resultant_y
from cuspidal.section import find_cusps

flint = pytest.importorskip("flint")


def _proportional(a, b) -> bool:
    return not a.is_zero() and (a * b.leading_coefficient() - b * a.leading_coefficient()).is_zero()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_resultant_y_equals_sympy(seed):
    """Random dense integer polynomials (large coefficients, several degrees), against the
    determinant of their Sylvester matrix (sympy, an independent computation)."""
    rng = np.random.default_rng(seed)
    x, y = sp.symbols("x y")
    polys = []
    for dx, dy in rng.integers(1, 5, size=(2, 2)):
        c = rng.integers(-10**6, 10**6, size=(dx + 1, dy + 1))
        polys.append(sum(int(c[i, j]) * x**i * y**j for i in range(dx + 1) for j in range(dy + 1)))
    F = [_XY.from_dict({m: flint.fmpq(int(v)) for m, v in sp.Poly(p, x, y).terms()}) for p in polys]
    R = sp.Poly(_sylvester(polys[0], polys[1], y).det(method="bareiss"), x)
    ref = flint.fmpz_poly([int(v) for v in reversed(R.all_coeffs())])
    assert resultant_y(F[0], F[1]) == ref  # the polynomials are integral: equal, not only proportional
    # sympy's subresultant resultant agrees up to its sign convention
    alt = sp.Poly(sp.resultant(polys[0], polys[1], y), x)
    assert alt == R or alt == -R


def _sylvester(f, g, y) -> sp.Matrix:
    """The Sylvester matrix of ``f`` and ``g`` in ``y`` (rows of ``f``'s coefficients first)."""
    a, b = sp.Poly(f, y).all_coeffs(), sp.Poly(g, y).all_coeffs()
    m, n = len(a) - 1, len(b) - 1
    M = sp.zeros(m + n, m + n)
    for i in range(n):
        for j, c in enumerate(a):
            M[i, i + j] = c
    for i in range(m):
        for j, c in enumerate(b):
            M[n + i, i + j] = c
    return M


def test_resultant_y_with_rational_coefficients_and_degree_drop():
    """A leading coefficient in y that vanishes at roots of unity (x = 1, x = -1: evaluation points
    of every transform, where the formal resultant takes over) and rational coefficients (scaled to
    integers: the result is proportional)."""
    x, y = _XY.gens()
    G1 = (x * (x - 1) * (x + 1)) * y**3 + flint.fmpq(1, 3) * x * y - 7
    G2 = (x - 1) * y**2 + flint.fmpq(5, 7) * y + x**2
    ref = G1.resultant(G2, "y")
    ref = flint.fmpq_poly([ref.to_dict().get((k, 0), 0) for k in range(20)])
    assert _proportional(resultant_y(G1, G2), ref.numer())


def _sections():
    ipc = load_design("ipc-3rpr")
    d1 = load_design("rpr2prr-d1")
    fam = load_design("rpr2prr-family")
    return [(ipc, r) for r in (1.66, 5.0, 17.0, 28.1)] + [(d1, 1.0), (d1, 2.5), (fam.with_parameter(2.2), 2.0)]


@pytest.mark.slow
@pytest.mark.parametrize("case", range(7))
def test_new_eliminant_is_the_old_one(case):
    """On all shipped designs, family members and several sections: the modular resultant is the
    bivariate one up to a constant factor, so the factors, the isolated real roots and hence the
    candidates and the certified cusps are identical (nothing found before is lost)."""
    design, rho1 = _sections()[case]
    new = eliminate(design, rho1)
    old = eliminate(design, rho1, resultant="mpoly")
    assert _proportional(new.E, old.E)
    assert new.factors == old.factors and new.degree == old.degree
    np.testing.assert_array_equal(new.x_roots, old.x_roots)
    np.testing.assert_array_equal(new.seeds(), old.seeds())


@pytest.mark.slow
@pytest.mark.parametrize("rho1", [0.5])
def test_prr_section_agrees_with_grid(rho1):
    """The independent cross-check: the grid method finds a subset of the elimination's cusps
    (the same set where the grid separates them)."""
    d1 = load_design("rpr2prr-d1")
    elim, grid = find_cusps(d1, rho1), find_cusps(d1, rho1, method="grid")
    P = np.array([[c.rho2, c.rho3] for c in elim]).reshape(-1, 2)
    assert len(elim) >= len(grid)
    for c in grid:
        assert np.min(np.max(np.abs(P - [c.rho2, c.rho3]), -1)) < 1e-9


def test_coefficient_bound_holds_on_a_prr_section():
    """The Goldstein--Graham bound exceeds every coefficient of the eliminant (rpr2prr-d1, where
    it is within about 280 bits of the largest coefficient) and is below the row 1-norm product."""
    from cuspidal.elimination import _coefficient_bound, _int_coeffs

    e = eliminate(load_design("rpr2prr-d1"), 1.0)
    a, b = _int_coeffs(e.G1), _int_coeffs(e.G2)
    dy1, dy2 = max(m[1] for m in a), max(m[1] for m in b)
    B = _coefficient_bound(a, dy1, dy2) * _coefficient_bound(b, dy2, dy1)
    top = max(abs(int(c)) for c in e.E.coeffs())
    assert top < B < (sum(map(abs, a.values())) ** dy2) * (sum(map(abs, b.values())) ** dy1)
    assert B.bit_length() - top.bit_length() < 400
