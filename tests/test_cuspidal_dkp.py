"""DKP by elimination: the classic case, IKP o DKP = identity, parity of the count, the closed form."""

import numpy as np
import pytest
import sympy as sp

from cuspidal import kinematics as kin
from cuspidal.design import load_design
from cuspidal.dkp import RHO, T, dkp_polynomial, shift_polynomial, solve_dkp
from cuspidal.section import find_cusps, section_map


def test_ipc_classic_case_has_six_real_modes():
    d = load_design("ipc-3rpr")
    sol = solve_dkp(d, [14.98, 15.38, 12.0])
    assert len(sol) == 6
    assert dkp_polynomial(d).degree == 6
    np.testing.assert_allclose(kin.constraints(d, sol.X, sol.rho), 0, atol=1e-9)
    # aspects: det J_DKP takes both signs; all legs positive so det J_IKP keeps one sign
    assert set(np.sign(sol.det_j_dkp)) == {-1.0, 1.0}
    assert np.all(np.sign(sol.det_j_ikp) == -1)
    assert len(set(sol.modes)) == 6


@pytest.mark.parametrize("name", ["ipc-3rpr", "rpr2prr-d1", "rpr2prr-family@2.2"])
def test_ikp_of_dkp_is_identity(name):
    d = load_design(name)
    rng = np.random.default_rng(7)
    s = 10.0 if name == "ipc-3rpr" else 0.6
    checked = 0
    for _ in range(30):
        X = np.array([rng.normal(0, s), rng.normal(0, s), rng.uniform(-np.pi, np.pi)])
        br = (1, rng.choice([-1, 1]), rng.choice([-1, 1]))
        rho = kin.ikp(d, X, br)
        if not np.all(np.isfinite(rho)):
            continue
        sol = solve_dkp(d, rho)
        # the pose we started from is among the solutions
        err = np.min(np.max(np.abs(sol.X - X), -1))
        assert err < 1e-9 * (1 + s)
        # and every solution maps back to rho (legs' own branch at that pose)
        for Xs in sol.X:
            np.testing.assert_allclose(kin.constraints(d, Xs, rho), 0, atol=1e-9 * (1 + s) ** 2)
        checked += 1
    assert checked >= 15


def test_count_is_even_and_changes_by_two_across_a_singular_curve():
    d = load_design("ipc-3rpr")
    rng = np.random.default_rng(5)
    for _ in range(40):
        rho = rng.uniform([5, 5, 5], [30, 30, 30])
        assert len(solve_dkp(d, rho)) % 2 == 0
    # a point of the section's singular curve away from cusps: det J_DKP = 0 there
    import contourpy

    from cuspidal.section import section_conditions

    cond = section_conditions(d)
    ax = np.linspace(-np.pi, np.pi, 201)
    PH, TH = np.meshgrid(ax, ax)
    r2, r3 = section_map(d, 17.0, PH, TH)
    line = max(contourpy.contour_generator(ax, ax, cond.S_value(PH, TH, 17.0, r2, r3, 0.0)).lines(0.0), key=len)
    ph, th = line[len(line) // 3]
    q = np.array([ph, th])
    # polish onto S = 0 along the gradient
    for _ in range(20):
        g2, g3 = section_map(d, 17.0, q[0], q[1])
        s0 = cond.S_value(q[0], q[1], 17.0, g2, g3, 0.0)
        h = 1e-7
        grad = np.array([(cond.S_value(q[0] + h, q[1], 17.0, *section_map(d, 17.0, q[0] + h, q[1]), 0.0) - s0) / h,
                         (cond.S_value(q[0], q[1] + h, 17.0, *section_map(d, 17.0, q[0], q[1] + h), 0.0) - s0) / h])
        q = q - s0 * grad / (grad @ grad)
    rho_s = np.array([17.0, *section_map(d, 17.0, q[0], q[1])])
    # the singular point in joint space; its image tangent and the normal across it
    e = 1e-6
    c1 = np.array(section_map(d, 17.0, q[0] + e, q[1])) - np.array(section_map(d, 17.0, q[0] - e, q[1]))
    c2 = np.array(section_map(d, 17.0, q[0], q[1] + e)) - np.array(section_map(d, 17.0, q[0], q[1] - e))
    tang = c1 if np.linalg.norm(c1) > np.linalg.norm(c2) else c2
    n = np.array([-tang[1], tang[0]]) / np.linalg.norm(tang)
    counts = [len(solve_dkp(d, rho_s + np.concatenate([[0], sgn * 1e-3 * n]))) for sgn in (1, -1)]
    assert abs(counts[0] - counts[1]) == 2
    assert all(c % 2 == 0 for c in counts)


def test_closed_form_polynomial_vanishes_at_the_pose_angle():
    """The sympy polynomial (closed form in rho) is zero at tan(theta/2) of a pose and its IKP."""
    d = load_design("rpr2prr-d1")
    P = dkp_polynomial(d).as_expr()
    X = np.array([0.2, 0.6, 0.3])
    rho = kin.ikp(d, X, (1, 1, -1))
    val = P.subs({T: sp.Rational(np.tan(X[2] / 2)), RHO[0]: rho[0], RHO[1]: rho[1], RHO[2]: rho[2]})
    scale = max(abs(float(c.subs({RHO[0]: rho[0], RHO[1]: rho[1], RHO[2]: rho[2]}))) for c in dkp_polynomial(d).exprs)
    assert abs(float(val)) < 1e-10 * scale


def test_shift_polynomial_moves_the_root():
    c = np.poly(np.tan(np.array([0.3, -1.0, 2.0, 0.7]) / 2))
    cs = shift_polynomial(c, 0.3)
    assert abs(cs[-1]) < 1e-12 * np.max(np.abs(cs))
    # roots in the new variable are tan((theta - 0.3)/2)
    got = np.sort(2 * np.arctan(np.roots(cs).real) + 0.3)
    np.testing.assert_allclose(np.angle(np.exp(1j * got)), np.sort(np.array([0.3, -1.0, 2.0, 0.7])), atol=1e-9)


def test_solution_lost_at_infinity_is_recovered():
    """theta = pi makes the leading coefficient vanish; that mode must still be found."""
    d = load_design("ipc-3rpr")
    X = np.array([12.0, 14.0, np.pi])
    rho = kin.ikp(d, X)
    sol = solve_dkp(d, rho)
    assert np.min(np.max(np.abs(sol.X - X) * [1, 1, 0] + np.abs(np.angle(np.exp(1j * (sol.X - X)))) * [0, 0, 1], -1)) < 1e-8


_ = find_cusps


@pytest.mark.parametrize("name,rho", [("ipc-3rpr", [14.98, 15.38, 12.0]), ("rpr2prr-d1", [1.0, -1.5, 1.5]),
                                      ("rpr2prr-family", [1.2, -1.1, 1.3])])
def test_exact_coefficients_are_the_symbolic_polynomial_at_the_exact_input(name, rho):
    """The exact DKP polynomial of solve_dkp (the circles' elimination in flint's Q[t]) is, up to
    a constant factor, sympy's closed form in the inputs (derived separately in a sympy ring) at
    the same exact rational input."""
    flint = pytest.importorskip("flint")
    from cuspidal.dkp import _exact_inputs, exact_coefficients

    d = load_design(name)
    q, cs = _exact_inputs(d, rho)
    P, _D = exact_coefficients(d, q, cs, flint)
    rat = lambda f: sp.Rational(f.numerator, f.denominator)  # noqa: E731
    sub = {RHO[i]: rat(q[i]) for i in range(3)}
    if d.param_symbol is not None:
        sub[d.param_symbol] = rat(q[3])
    trig = {f(RHO[i]): rat(v) for i, (c, s_) in cs.items() for f, v in ((sp.cos, c), (sp.sin, s_))}
    coeffs = [e.xreplace(trig).xreplace(sub) for e in dkp_polynomial(d).exprs][::-1]  # lowest first
    assert all(c.is_Rational for c in coeffs)
    S = flint.fmpq_poly([flint.fmpq(int(c.p), int(c.q)) for c in coeffs])
    assert P.degree() == S.degree() == 6
    assert (P * S.coeffs()[-1] - S * P.coeffs()[-1]).is_zero()


def test_exact_coefficients_of_rrr_legs_vanish_at_the_pose_of_their_input():
    """With RRR legs (the cranks at the exact cosine and sine of ``2 atan`` of a decimal): the exact
    DKP polynomial at the input of a pose (its inverse kinematics) vanishes at ``tan(theta/2)``,
    and solve_dkp finds that pose among its certified modes."""
    flint = pytest.importorskip("flint")
    from cuspidal.dkp import _exact_inputs, exact_coefficients

    d = load_design("3rrr-symmetric")
    X = np.array([0.1, -0.2, 0.3])
    rho = kin.ikp(d, X, (1, 1, 1))
    assert np.all(np.isfinite(rho))
    P, _D = exact_coefficients(d, *_exact_inputs(d, rho), flint)
    c = np.array([float(v) for v in P.coeffs()])
    t = np.tan(X[2] / 2)
    assert abs(np.polyval(c[::-1], t)) <= 1e-9 * np.sum(np.abs(c) * np.abs(t) ** np.arange(len(c)))
    sol = solve_dkp(d, rho)
    assert sol.certified and np.min(np.max(np.abs(sol.X - X), 1)) < 1e-8


@pytest.mark.parametrize("name, rho1, lo, hi", [("ipc-3rpr", 17.0, 5.0, 30.0), ("rpr2prr-d1", 1.0, -3.0, 3.0),
                                                ("3prr-equilateral", 1.5, -1.0, 4.0),
                                                ("3rrr-symmetric", -2.5, -3.2, 3.2), ("similar-3rpr", 2.0, 0.1, 4.0)])
def test_batched_mode_counts_equal_the_per_input_solver(name, rho1, lo, hi):
    """``mode_counts`` (all inputs at once, the figures' shading) against ``solve_dkp(...,
    exact=False)`` input by input, on a grid of a section crossing its singular curves (every
    count from 0 to the design's most appears) and at a batch of other shapes."""
    from cuspidal.dkp import mode_counts

    d = load_design(name)
    ax = np.linspace(lo, hi, 31)
    R2, R3 = np.meshgrid(ax, ax)
    rho = np.stack([np.full_like(R2, rho1), R2, R3], -1)
    got = mode_counts(d, rho)
    ref = np.array([[len(solve_dkp(d, rho[i, j], exact=False)) for j in range(31)] for i in range(31)])
    np.testing.assert_array_equal(got, ref)
    assert len(np.unique(ref)) >= 2
    assert mode_counts(d, rho[0, 0]) == ref[0, 0] and mode_counts(d, rho[:0]).shape == (0, 31)


@pytest.mark.parametrize("name", ["ipc-3rpr", "rpr2prr-d1", "similar-3rpr"])
def test_batched_mode_counts_keep_a_mode_at_theta_pi(name):
    """Inputs of poses with ``theta = pi``, where ``P``'s leading coefficient vanishes (the root
    went to ``t = infinity``): the batch adds ``theta = pi`` as the per-input solver does, and
    counts what it counts (also where that pose is singular and Newton's steps take the
    pseudo-inverse for that input only)."""
    from cuspidal.dkp import mode_counts

    d = load_design(name)
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-0.3, 0.3, (40, 2)) * d.size, np.full(40, np.pi)])
    rho = kin.ikp(d, X)
    rho = rho[np.all(np.isfinite(rho), -1)]
    lead = np.abs(dkp_polynomial(d).coeffs(rho)[:, 0]) / np.max(np.abs(dkp_polynomial(d).coeffs(rho)), -1)
    assert len(rho) >= 10 and np.all(lead <= 1e-12)
    ref = [len(solve_dkp(d, r, exact=False)) for r in rho]
    np.testing.assert_array_equal(mode_counts(d, rho), ref)
    if name == "ipc-3rpr":  # the control that these inputs take the theta = pi branch (on the two other
        # designs the pose there is singular, or not fixed by theta (D = 0): the floating-point path,
        # per input or batched, does not find it; the exact path does)
        assert all(np.any(np.isclose(np.abs(solve_dkp(d, r, exact=False).X[:, 2]), np.pi)) for r in rho)
