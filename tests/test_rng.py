"""The counter-based generator: Random123's known answers, the distributions, purity."""

import numba as nb
import numpy as np
from scipy import stats

from omniform.campaigns.rng import STREAM_MEASUREMENT, normals, philox4x32, uniform_pair


@nb.njit
def _philox(c0, c1, c2, c3, k0, k1):
    return philox4x32(c0, c1, c2, c3, k0, k1)


@nb.njit
def _uniforms(seed, n):
    out = np.empty(2 * n)
    for t in range(n):
        a, b = uniform_pair(seed, t, 3, 0, 1, 0)
        out[2 * t] = a
        out[2 * t + 1] = b
    return out


def test_philox4x32_10_known_answers():
    """Random123 tests/kat_vectors, the three philox4x32 10 lines."""
    kat = [
        ((0, 0, 0, 0, 0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
        ((0xFFFFFFFF,) * 6, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
        ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344, 0xA4093822, 0x299F31D0),
         (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
    ]
    for args, want in kat:
        assert tuple(int(v) for v in _philox(*args)) == want


def test_uniforms_and_normals_have_their_distributions():
    u = _uniforms(5, 100_000)
    assert 0.0 < u.min() and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    z = normals(11, np.arange(2000), 50, 2, 4).ravel()  # 800 000 normals
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # channels of one draw and neighbouring trials are uncorrelated (|r| < 5 / sqrt(n))
    zz = normals(11, np.arange(20_000), 1, 1, 4)[0, 0]
    for a, b in ((0, 1), (0, 2), (2, 3)):
        assert abs(np.corrcoef(zz[a], zz[b])[0, 1]) < 5 / np.sqrt(zz.shape[1])
    assert abs(np.corrcoef(zz[0, :-1], zz[0, 1:])[0, 1]) < 5 / np.sqrt(zz.shape[1])


def test_a_normal_is_a_function_of_seed_trial_step_channel_only():
    full = normals(3, np.arange(100), range(0, 40), 2, 3)
    part = normals(3, np.array([57, 12]), range(30, 40), 2, 3)
    np.testing.assert_array_equal(part, full[30:40][..., [57, 12]])
    other_seed = normals(4, np.arange(100), range(0, 40), 2, 3)
    assert not np.isclose(other_seed, full).any(axis=(0, 1, 2)).all()
    other_stream = normals(3, np.arange(100), range(0, 40), 2, 3, stream=STREAM_MEASUREMENT + 1)
    assert np.abs(other_stream - full).max() > 1
