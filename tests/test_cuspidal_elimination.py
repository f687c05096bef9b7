"""All cusps of a section by elimination: exact candidates, agreement with the grid cross-check."""

from fractions import Fraction

import flint
import numpy as np
import pytest

from cuspidal.design import load_design
from cuspidal.elimination import _CTX, _corner, _half_angle, _on_line, eliminate, exact, trig_system
from cuspidal.section import find_cusps, search_cusps


@pytest.fixture(scope="module")
def ipc():
    return load_design("ipc-3rpr")


def _pts(cusps):
    return np.array([[c.rho2, c.rho3] for c in cusps]).reshape(-1, 2)


def test_exact_rationals():
    assert exact(0.1) == Fraction(1, 10)
    assert exact(17) == Fraction(17)
    assert exact(15.91) == Fraction(1591, 100)
    with pytest.raises(ValueError):
        exact(float("nan"))


@pytest.mark.parametrize("rho1", [5.0, 17.0, 35.0])
def test_elimination_agrees_with_grid(ipc, rho1):
    elim = find_cusps(ipc, rho1)
    grid = find_cusps(ipc, rho1, method="grid", grid=241)
    assert len(elim) == len(grid) > 0
    np.testing.assert_allclose(_pts(elim), _pts(grid), atol=1e-9)


def test_near_1_66_the_grid_misses_cusps_the_eliminant_does_not(ipc):
    """At rho1 = 1.66 the grid's count depends on the grid; the eliminant's count has no such
    parameter, and every grid result is a subset of it."""
    elim = search_cusps(ipc, 1.66)
    assert len(elim.cusps) == 4
    counts = []
    for n in (121, 241, 481):
        g = find_cusps(ipc, 1.66, method="grid", grid=n)
        counts.append(len(g))
        for c in g:
            assert np.min(np.max(np.abs(_pts(elim.cusps) - [c.rho2, c.rho3]), -1)) < 1e-9
    assert max(counts) == 4 and min(counts) < 4  # the grid is not reliable here, elimination is


@pytest.mark.parametrize("rho1", [1.63, 1.66, 17.0])
def test_every_cusp_projects_to_a_real_root_of_the_eliminant(ipc, rho1):
    found = search_cusps(ipc, rho1)
    e = found.eliminant
    assert e.degree <= e.g_degrees[0] * e.g_degrees[3] + e.g_degrees[1] * e.g_degrees[2]  # Bezout
    for c in found.cusps:
        x = np.tan(c.phi / 2)
        assert np.min(np.abs(e.x_roots - x)) < 1e-9 * (1 + abs(x))
    assert len(e.x_roots) >= len(found.cusps)
    # the spurious candidates are dropped with a reason
    assert found.candidates >= len(found.cusps)
    assert all(isinstance(k, str) and v > 0 for k, v in found.rejected.items())


def test_half_angle_and_lines_at_infinity_match_the_trig_polynomial(ipc):
    sysm = trig_system(ipc)
    vals = {"r1": flint.fmpq(17), "p": flint.fmpq(0)}
    K = sysm.C.subs(vals)
    G, kx, ky = _half_angle(K)
    rng = np.random.default_rng(3)
    cp_i, sp_i = _CTX.variable_to_index("cp"), _CTX.variable_to_index("sp")
    ct_i, st_i = _CTX.variable_to_index("ct"), _CTX.variable_to_index("st")

    def trig(phi, th):
        val = 0.0
        for m, c in K.to_dict().items():
            m = [int(e) for e in m]
            val += float(c) * np.cos(phi) ** m[cp_i] * np.sin(phi) ** m[sp_i] * np.cos(th) ** m[ct_i] * np.sin(th) ** m[st_i]
        return val

    for phi, th in rng.uniform(-3, 3, (5, 2)):
        x, y = np.tan(phi / 2), np.tan(th / 2)
        g = sum(float(c) * x ** int(m[0]) * y ** int(m[1]) for m, c in G.to_dict().items())
        assert g / ((1 + x * x) ** kx * (1 + y * y) ** ky) == pytest.approx(trig(phi, th), rel=1e-9, abs=1e-6)
        on_phi = _on_line(K, "phi")
        on_th = _on_line(K, "theta")
        kk = int(max(m[ct_i] + m[st_i] for m in K.to_dict()))
        assert float(on_phi(flint.fmpq(exact(y).numerator, exact(y).denominator))) / (1 + y * y) ** kk \
            == pytest.approx(trig(np.pi, th), rel=1e-9, abs=1e-6)
        kk = int(max(m[cp_i] + m[sp_i] for m in K.to_dict()))
        assert float(on_th(flint.fmpq(exact(x).numerator, exact(x).denominator))) / (1 + x * x) ** kk \
            == pytest.approx(trig(phi, np.pi), rel=1e-9, abs=1e-6)
    size = sum(abs(float(c)) for c in K.to_dict().values())
    assert _corner(K) == (abs(trig(np.pi, np.pi)) < 1e-12 * size)
    assert _corner(K - K.subs({"cp": flint.fmpq(-1), "sp": flint.fmpq(0), "ct": flint.fmpq(-1), "st": flint.fmpq(0)}) + 1) is False


def test_eliminant_is_exact_at_the_stated_rational(ipc):
    e = eliminate(ipc, 1.65)
    assert e.rho1 == Fraction(33, 20)
    assert e.as_dict()["eliminant_degree"] == e.degree
    assert sum(d * m for d, m, _ in e.factors) == e.degree


def test_memoised(ipc):
    assert search_cusps(ipc, 17.0) is search_cusps(load_design("ipc-3rpr"), 17.0)


@pytest.mark.slow
def test_prr_design_elimination_agrees_with_grid():
    """rpr2prr-d1 at rho1 = 1: two PRR inputs eliminated exactly; same 24 cusps as the grid."""
    d = load_design("rpr2prr-d1")
    found = search_cusps(d, 1.0)
    grid = find_cusps(d, 1.0, method="grid")
    assert len(found.cusps) == len(grid) == 24
    np.testing.assert_allclose(_pts(found.cusps), _pts(grid), atol=1e-9)
    for c in found.cusps:
        x = np.tan(c.phi / 2)
        assert np.min(np.abs(found.eliminant.x_roots - x)) < 1e-9 * (1 + abs(x))


@pytest.mark.slow
def test_exact_range_boundaries_near_1_66(ipc):
    """The critical values bracket the short interval of 4 cusps near rho1 = 1.66 that sampled
    sweeps miss; sections inside each interval (by elimination) agree with its count."""
    from cuspidal.joint_space import exact_range

    sw = exact_range(ipc, 1.6, 1.7, samples=3)
    assert [iv["cusps"] for iv in sw.intervals] == [2, 4, 2]
    a, b = sw.intervals[1]["rho1_min"], sw.intervals[1]["rho1_max"]
    assert 1.65 < a < b < 1.665 and not sw.intervals[1]["narrow"]
    for iv in sw.intervals:
        for f in (0.2, 0.8):
            r = iv["rho1_min"] + f * (iv["rho1_max"] - iv["rho1_min"])
            assert len(find_cusps(ipc, r)) == iv["cusps"]
    # the evenly spaced sweep of the same interval does not see the 4-cusp interval
    from cuspidal.joint_space import sweep_range

    assert 4 not in [iv["cusps"] for iv in sweep_range(ipc, 1.6, 1.7, samples=5, refine=1, method="elimination").intervals]
