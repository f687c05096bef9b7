"""The counter-based generator: Random123's known answers, the 32-bit uniforms and their
Box-Muller normals against an independent numpy computation, the distributions (moments,
independence of the channels of one block and of neighbouring trials and steps), purity."""

import numba as nb
import numpy as np
from scipy import stats

from omniform.campaigns.rng import (STREAM_FAULT_UNIFORM, STREAM_MEASUREMENT, normals, philox4x32,
                                    uniform4, uniforms)


@nb.njit
def _philox(c0, c1, c2, c3, k0, k1):
    return philox4x32(c0, c1, c2, c3, k0, k1)


@nb.njit
def _uniforms(seed, n):
    out = np.empty(2 * n)
    for t in range(n):
        a, b, _c, _d = uniform4(seed, t, 3, 0, 1, 0)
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


def test_uniforms_are_the_philox_words_and_normals_their_box_muller():
    """Channel ``4 b + c`` is word ``c`` of the block ``(step, trial, stream 2**20 + unit, b)``
    under the key ``(seed lo, seed hi)``, as ``(w + 1/2) 2**-32``; the normals are Box-Muller of
    the pairs (0, 1) and (2, 3), recomputed here with numpy's ``log``, ``cos`` and ``sin``."""
    seed = 2**40 + 12345
    trials = np.arange(0, 3000, 7)
    u = uniforms(seed, trials, range(5, 7), 3, 8, stream=STREAM_FAULT_UNIFORM)
    z = normals(seed, trials, range(5, 7), 3, 8, stream=STREAM_MEASUREMENT)
    for c, k in enumerate((5, 6)):
        for unit in range(3):
            for b in range(2):
                for t, trial in enumerate(trials[:20]):
                    w = _philox(k, trial, STREAM_FAULT_UNIFORM * 2**20 + unit, b, seed % 2**32, seed >> 32)
                    want = (np.array([int(v) for v in w], dtype=float) + 0.5) * 2.0**-32
                    np.testing.assert_array_equal(u[c, unit, 4 * b: 4 * b + 4, t], want)
    w = uniforms(seed, trials, range(5, 7), 3, 8, stream=STREAM_MEASUREMENT)
    frac = w * 2.0**32 - 0.5  # whole numbers in [0, 2**32)
    np.testing.assert_array_equal(frac, np.round(frac))
    assert frac.min() >= 0 and frac.max() < 2**32
    for p in (0, 2):
        r = np.sqrt(-2.0 * np.log(w[:, :, p::4]))
        a = 2.0 * np.pi * w[:, :, p + 1::4] - np.pi
        np.testing.assert_allclose(z[:, :, p::4], r * np.cos(a), rtol=0, atol=1e-14)
        np.testing.assert_allclose(z[:, :, p + 1::4], r * np.sin(a), rtol=0, atol=1e-14)
    # the resolution bound: |z| <= sqrt(-2 ln 2**-33)
    assert np.abs(z).max() <= np.sqrt(66 * np.log(2.0))


def test_normal_moments_and_channel_independence():
    """Mean, variance, skewness and excess kurtosis of 1.2 million normals within 5 standard
    errors (sqrt(1/n), sqrt(2/n), sqrt(6/n), sqrt(24/n)); every pair of the four channels of a
    block, and the same channel at neighbouring steps, uncorrelated (|r| < 5 / sqrt(n)), in the
    normals and in their squares (a radius shared by a Box-Muller pair would show there)."""
    z = normals(21, np.arange(10_000), 30, 1, 4)  # (30, 1, 4, 10 000)
    x = z.ravel()
    n = x.size
    assert abs(x.mean()) < 5 * np.sqrt(1 / n)
    assert abs(x.var() - 1) < 5 * np.sqrt(2 / n)
    assert abs(stats.skew(x)) < 5 * np.sqrt(6 / n)
    assert abs(stats.kurtosis(x)) < 5 * np.sqrt(24 / n)
    ch = z[:, 0].transpose(1, 0, 2).reshape(4, -1)
    m = ch.shape[1]
    for a in range(4):
        for b in range(a + 1, 4):
            assert abs(np.corrcoef(ch[a], ch[b])[0, 1]) < 5 / np.sqrt(m), (a, b)
            assert abs(np.corrcoef(ch[a] ** 2, ch[b] ** 2)[0, 1]) < 5 / np.sqrt(m), (a, b)
    s0, s1 = z[:-1, 0, 0].ravel(), z[1:, 0, 0].ravel()
    assert abs(np.corrcoef(s0, s1)[0, 1]) < 5 / np.sqrt(s0.size)
