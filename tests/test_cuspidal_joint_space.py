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
