"""Where sweeps place their sections: short decimals inside the middle half of each bracket."""

from decimal import Decimal

import numpy as np
import pytest

from cuspidal.joint_space import _samples, short_decimal


def _digits(v: float) -> int:
    return max(0, -Decimal(repr(float(v))).normalize().as_tuple().exponent)


@pytest.mark.parametrize("a,b", [(0.05, 0.1158333333), (1.655192, 1.660813), (14.5792162014, 14.5792162100),
                                 (-3.2, -1.1), (0.9, 1.3), (7.0, 7.0004)])
def test_short_decimal_is_the_shortest_in_the_middle_half(a, b):
    v = short_decimal(a, b)
    lo, hi = a + 0.25 * (b - a), b - 0.25 * (b - a)
    assert lo <= v <= hi
    d = _digits(v)
    if d > 0:  # no decimal with fewer digits lies in the middle half
        step = 10.0 ** -(d - 1)
        k = np.arange(np.floor(lo / step) - 1, np.ceil(hi / step) + 2)
        assert not np.any((k * step >= lo + 1e-15) & (k * step <= hi - 1e-15))


def test_sweep_samples_keep_their_ends_and_move_at_most_a_quarter_step():
    r = _samples(0.05, 4.0, 61)
    ref = np.linspace(0.05, 4.0, 61)
    assert r[0] == 0.05 and r[-1] == 4.0
    assert np.all(np.abs(r - ref) <= 0.25 * (ref[1] - ref[0]) + 1e-15)
    assert np.all(np.diff(r) > 0)
    assert max(_digits(v) for v in r) <= 3


def _recursive_reference(design, lo, hi, samples, refine, method):
    """The sweep's bisection written as the recursion it replaced (section by section)."""
    from cuspidal.joint_space import _samples
    from cuspidal.section import find_cusps

    def n(r):
        return len(find_cusps(design, float(r), method=method))

    def edges(a, b, na, nb, depth):
        if na == nb:
            return []
        if depth == 0:
            return [(0.5 * (a + b), na, nb)]
        m = short_decimal(a, b)
        nm = n(m)
        return edges(a, m, na, nm, depth - 1) + edges(m, b, nm, nb, depth - 1)

    r = _samples(lo, hi, samples)
    c = [n(v) for v in r]
    out = []
    for k in range(samples - 1):
        out += edges(float(r[k]), float(r[k + 1]), c[k], c[k + 1], refine)
    return out


def test_sweep_levelwise_bisection_and_jobs_give_the_recursive_result():
    """The level-by-level bisection (all brackets of a level counted together, in this process or
    on two worker processes) places the same breakpoints with the same counts as the recursion."""
    from cuspidal.design import load_design
    from cuspidal.joint_space import sweep_range

    pytest.importorskip("flint")
    ipc = load_design("ipc-3rpr")
    lo, hi, samples, refine = 1.0, 30.0, 9, 3
    ref = _recursive_reference(ipc, lo, hi, samples, refine, "elimination")
    assert len(ref) >= 2  # the interval has count changes to bisect
    one = sweep_range(ipc, lo, hi, samples=samples, refine=refine, method="elimination")
    two = sweep_range(ipc, lo, hi, samples=samples, refine=refine, method="elimination", jobs=2)
    for sw in (one, two):
        got = [(iv["rho1_max"], iv["cusps"]) for iv in sw.intervals[:-1]]
        assert got == [(x, left) for x, left, _ in ref]
        assert sw.intervals[-1]["cusps"] == ref[-1][2]
    assert [len(c) for c in one.cusps] == [len(c) for c in two.cusps]
    np.testing.assert_array_equal(one.curve_points(), two.curve_points())
    with pytest.raises(ValueError):
        sweep_range(ipc, lo, hi, samples=3, jobs=0)
