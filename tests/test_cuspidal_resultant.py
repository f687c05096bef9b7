"""The multi-modular resultant in y: equal to sympy's and to flint's bivariate resultant, and the
cusps it leads to are those the previous (bivariate) resultant led to, on every shipped design."""

import math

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


def test_y_roots_survive_coefficients_and_abscissae_beyond_double_range():
    """Seeds in y at huge x and with huge coefficients (extreme sections): the scaled and the exact
    fallback evaluations give the roots a moderate example gives."""
    from cuspidal.elimination import _y_roots

    x, y = _XY.gens()
    big = flint.fmpq(10) ** 400
    G = big * (y * y - 2) * (x**3 + 1) + (y - 3) * x  # at |x| >> 1: roots near +-sqrt(2)
    for xs in ([2.0, 10.0], [1e200, -1e250]):
        for r in _y_roots(G, xs):
            assert np.allclose(np.sort(r.real), [-np.sqrt(2), np.sqrt(2)], rtol=1e-9)
            assert np.allclose(r.imag, 0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_ball_subresultants_and_the_common_root_against_sympy(seed):
    """certify's ball subresultants (Sylvester submatrices): S_0 is sympy's resultant up to sign
    and contains 0 for polynomials with a common root, S_1 = c1 y + c0 vanishes at that root,
    and the common root is recovered inside its ball."""
    from flint import arb

    from cuspidal.certify import _subresultant, _unique_y

    rng = np.random.default_rng(seed)
    y = sp.Symbol("y")
    root = sp.Rational(int(rng.integers(-9, 10)), int(rng.integers(1, 5)))
    f = sp.expand((y - root) * sp.Poly(list(rng.integers(-5, 6, 4)) + [7], y).as_expr())
    g = sp.expand((y - root) * sp.Poly(list(rng.integers(-5, 6, 3)) + [3], y).as_expr())
    balls = lambda e: [arb(str(c)) for c in reversed(sp.Poly(e, y).all_coeffs())]  # noqa: E731
    A, B = balls(f), balls(g)
    s0 = _subresultant(A, B, 0)[0]
    assert s0.contains(0)  # a common root: the resultant vanishes
    h = sp.expand(f + 1)  # no common root with g
    want = abs(float(sp.resultant(h, g, y)))
    got = _subresultant(balls(h), B, 0)[0]
    assert want > 0 and not got.contains(0)
    assert abs(abs(float(got.mid())) - want) <= 1e-9 * want
    s1 = [float(c.mid()) for c in _subresultant(A, B, 1)]  # c1 y + c0, vanishing at the root
    assert abs(s1[0] * float(root) + s1[1]) <= 1e-9 * max(abs(s1[0]), abs(s1[1]))
    found = _unique_y(A, B)
    assert found is not None and found.contains(arb(str(root)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unique_y_by_lu_and_newton_equals_the_preconditioned_solve(seed):
    """The common root of two polynomials of degree 20 with ball coefficients (the size of the
    fibres of rpr2prr-d1): _unique_y's plain LU solve, narrowed by interval Newton, encloses the
    root to the accuracy the certificate asks for and meets the preconditioned solve's ball; with
    two common roots (psc_1 = 0) there is no unique one; with coefficient balls too wide for LU
    to prove the matrix regular it returns None (the caller then takes more bits)."""
    from flint import arb, arb_mat, ctx

    from cuspidal.certify import _accurate, _sylvester_rows, _unique_y

    rng = np.random.default_rng(seed)
    y = sp.Symbol("y")
    root = sp.Rational(int(rng.integers(-30, 31)), int(rng.integers(7, 13)))
    cofactor = lambda n: sp.Poly([int(v) for v in rng.integers(-9, 10, n)] + [1], y).as_expr()  # noqa: E731
    f, g = sp.expand((y - root) * cofactor(20)), sp.expand((y - root) * cofactor(20))

    def balls(e, rad):
        return [arb(sp.Float(c, 60).__str__(), rad * max(1, abs(float(c))))
                for c in reversed(sp.Poly(e, y).all_coeffs())]

    old = ctx.prec
    ctx.prec = 128
    try:
        A, B = balls(f, 1e-36), balls(g, 1e-36)
        found = _unique_y(A, B)
        assert found is not None and _accurate(found) and found.contains(arb(str(root)))
        rows, ncol = _sylvester_rows(A, B, 1)
        nr = len(rows)
        M = arb_mat([[rows[i][c] for c in range(nr - 1)] + [rows[i][ncol - 2]] for i in range(nr)])
        rhs = arb_mat([[-rows[i][ncol - 1]] for i in range(nr)])
        pre = M.solve(rhs, nonstop=True)[nr - 1, 0]
        assert pre.overlaps(found)
        lu = M.solve(rhs, nonstop=True, algorithm="lu")[nr - 1, 0]  # LU alone: a valid but wide ball
        assert lu.contains(found) and float(lu.rad()) > 1e6 * float(found.rad())
        second = sp.Rational(1, 3) if root != sp.Rational(1, 3) else sp.Rational(2, 3)
        two = [sp.expand(e * (y - second)) for e in (f, g)]  # two common roots: psc_1 = 0
        got = _unique_y(balls(two[0], 1e-36), balls(two[1], 1e-36))
        assert got is None or not _accurate(got)
        assert _unique_y(balls(f, 1e-3), balls(g, 1e-3)) is None
    finally:
        ctx.prec = old


def test_krawczyk_certifies_from_a_poor_start_the_box_of_the_exact_zero():
    """krawczyk's Newton steps keep one Jacobian while they contract and take a new one when they
    do not: from a start 1e-15 and one 3e-2 away from the zero of a coupled trigonometric system
    whose zero is known exactly (cos phi = 3/5, cos theta = 5/13, both sines positive), the
    certified box holds the exact zero and both starts give the same point."""
    from flint import arb, fmpq

    from cuspidal.certify import Square, krawczyk
    from cuspidal.elimination import _CTX

    cp, sp_, ct, st = _CTX.gens()[:4]
    f1 = cp * ct - fmpq(3, 13) + (sp_ - fmpq(4, 5)) * (st - fmpq(12, 13))  # a product of the roots' values
    f2 = sp_ * st + cp * cp - fmpq(48, 65) - fmpq(9, 25)
    system = Square([f1, f2], ["phi", "theta"])
    evaluated = []
    jacobian = system.jacobian
    system.jacobian = lambda z: evaluated.append(z) or jacobian(z)
    phi, theta = math.atan2(4, 3), math.atan2(12, 5)
    exact = (arb.atan2(arb(4), arb(3)), arb.atan2(arb(12), arb(5)))
    points, jacobians = [], []
    for off in (1e-15, 3e-2):
        evaluated.clear()
        box = krawczyk(system, [phi + off, theta - off], [1.0, 1.0])
        jacobians.append(len(evaluated))
        assert box is not None
        assert all(box.ball(k).contains(exact[k]) for k in range(2))
        points.append(box.floats())
    assert np.allclose(points[0], points[1], rtol=0, atol=1e-15)
    assert np.allclose(points[0], [phi, theta], rtol=0, atol=1e-15)
    # a good start: one Jacobian for the Newton steps and one on the box; a poor one takes more
    assert jacobians[0] == 2 and jacobians[1] > 2


def test_number_field_subresultants_equal_the_ball_ones_and_sympy():
    """The exact subresultants in Q[x]/(f): in Q(sqrt 2) (f = x^2 - 2) two polynomials in y
    with coefficients a + b sqrt 2 give S_0 equal to sympy's resultant with sqrt 2 substituted
    and S_1 equal to the ball version at x = sqrt 2; over Q (f = x - 3) S_0 is the resultant."""
    import flint
    from flint import arb

    from cuspidal.certify import _NF, _nf_subresultant, _subresultant

    y, s2 = sp.Symbol("y"), sp.sqrt(2)
    nf = _NF(flint.fmpq_poly([-2, 0, 1]))
    A = [(1, 2), (-3, 1), (0, 1), (2, 0)]  # lowest first, (a, b) means a + b x, x = sqrt 2
    B = [(5, -1), (1, 1), (-1, 0)]
    el = lambda ab: nf(flint.fmpq_poly([ab[0], ab[1]]))  # noqa: E731
    ex = lambda c: sum((a + b * s2) * y**k for k, (a, b) in enumerate(c))  # noqa: E731
    sq2 = arb(2).sqrt()
    ball = lambda c: [arb(a) + arb(b) * sq2 for a, b in c]  # noqa: E731
    s0 = _nf_subresultant(nf, [el(c) for c in A], [el(c) for c in B], 0)[0]
    want = sp.nsimplify(sp.expand(sp.resultant(ex(A), ex(B), y)))
    got = sum(sp.Rational(int(q.p), int(q.q)) * s2**k for k, q in enumerate(s0.coeffs()))
    assert sp.simplify(got - want) == 0
    s1 = _nf_subresultant(nf, [el(c) for c in A], [el(c) for c in B], 1)
    s1_ball = _subresultant(ball(A), ball(B), 1)
    for e, bb in zip(s1, s1_ball):
        value = sum(float(q) * 2 ** (k / 2) for k, q in enumerate(e.coeffs()))
        assert bb.contains(arb(value)) or abs(value - float(bb.mid())) <= 1e-9 * max(1.0, abs(value))
    q = _NF(flint.fmpq_poly([-3, 1]))  # Q itself
    r0 = _nf_subresultant(q, [q(flint.fmpq(a)) for a, _ in A], [q(flint.fmpq(a)) for a, _ in B], 0)[0]
    exq = lambda c: sum(a * y**k for k, (a, _) in enumerate(c))  # noqa: E731
    assert r0.coeffs()[0] == flint.fmpq(int(sp.resultant(exq(A), exq(B), y)))
