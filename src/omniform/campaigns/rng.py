"""Counter-based normal numbers: each a pure function of ``(seed, trial, step, channel)``.

The generator is Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3",
SC 2011): ten rounds of two 32 x 32 -> 64-bit products and xors that turn a 128-bit counter and
a 64-bit key into 128 random bits. Nothing is carried from one draw to the next, so

* any trial replays alone, in any batch, on any thread or worker, with the same numbers;
* a compiled loop over trials draws its noise in place, vectorised, with no buffer.

Layout of one draw: key ``(seed mod 2**32, seed div 2**32)``; counter ``(step, trial, stream
* 2**20 + unit, pair)``. Its four words give two 53-bit uniforms ``u1, u2`` in ``(0, 1)`` and,
by Box-Muller, the normals ``sqrt(-2 ln u1) (cos, sin)(2 pi u2 - pi)`` of channels ``2 pair``
and ``2 pair + 1``. ``unit`` is the follower, ``stream`` one of :data:`STREAM_MEASUREMENT`,
:data:`STREAM_PROCESS`, :data:`STREAM_FAULT_UNIFORM`, :data:`STREAM_FAULT_NORMAL` (the same
numbering as the trial's child streams in :mod:`omniform.simulation.closed_loop`).

``tests/test_rng.py`` checks the Random123 known-answer vectors, the uniform and normal
distributions and the independence from batch and thread layout.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .vmath import vlog, vsincos

__all__ = ["philox4x32", "uniform_pair", "normal_pair", "normal", "uniform", "normals",
           "STREAM_MEASUREMENT", "STREAM_PROCESS", "STREAM_FAULT_UNIFORM", "STREAM_FAULT_NORMAL"]

_JIT = dict(cache=True, error_model="numpy", inline="always")

STREAM_MEASUREMENT, STREAM_PROCESS, STREAM_FAULT_UNIFORM, STREAM_FAULT_NORMAL = 0, 1, 3, 4

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_R2, _R3, _R4, _R5, _R6, _R7, _R8, _R9 = (np.uint64(r) for r in range(2, 10))
_S32 = np.uint64(32)
_TWO_M53 = 2.0**-53
_TWO_PI = 2.0 * math.pi


@nb.njit(**_JIT)
def _round(c0, c1, c2, c3, k0, k1):
    p0 = _M0 * c0
    p1 = _M1 * c2
    return ((p1 >> _S32) ^ c1 ^ k0, p1 & _MASK, (p0 >> _S32) ^ c3 ^ k1, p0 & _MASK)


@nb.njit(**_JIT)
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of the counter ``(c0, c1, c2, c3)`` under the key ``(k0, k1)``.

    All arguments and results are 32-bit values held in ``uint64``.
    """
    c0 = np.uint64(c0)
    c1 = np.uint64(c1)
    c2 = np.uint64(c2)
    c3 = np.uint64(c3)
    k0 = np.uint64(k0)
    k1 = np.uint64(k1)
    # ten rounds, unrolled so that a loop over counters vectorises (key schedule k + r W)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0) & _MASK, (k1 + _W1) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R2) & _MASK, (k1 + _W1 * _R2) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R3) & _MASK, (k1 + _W1 * _R3) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R4) & _MASK, (k1 + _W1 * _R4) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R5) & _MASK, (k1 + _W1 * _R5) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R6) & _MASK, (k1 + _W1 * _R6) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R7) & _MASK, (k1 + _W1 * _R7) & _MASK)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0 * _R8) & _MASK, (k1 + _W1 * _R8) & _MASK)
    return _round(c0, c1, c2, c3, (k0 + _W0 * _R9) & _MASK, (k1 + _W1 * _R9) & _MASK)


@nb.njit(**_JIT)
def _counter(seed, trial, step, stream, unit, pair):
    s = np.uint64(seed)
    return (np.uint64(step) & _MASK, np.uint64(trial) & _MASK,
            (np.uint64(stream) << np.uint64(20)) + np.uint64(unit), np.uint64(pair),
            s & _MASK, s >> _S32)


@nb.njit(**_JIT)
def _unit53(hi, lo):
    # 53 bits -> (0, 1), never 0 or 1
    bits = (hi << np.uint64(21)) ^ (lo >> np.uint64(11))
    return (float(np.int64(bits)) + 0.5) * _TWO_M53


@nb.njit(**_JIT)
def uniform_pair(seed, trial, step, stream, unit, pair):
    """Uniforms in ``(0, 1)`` of channels ``2 pair`` and ``2 pair + 1``."""
    c0, c1, c2, c3, k0, k1 = _counter(seed, trial, step, stream, unit, pair)
    w0, w1, w2, w3 = philox4x32(c0, c1, c2, c3, k0, k1)
    return _unit53(w0, w1), _unit53(w2, w3)


@nb.njit(**_JIT)
def normal_pair(seed, trial, step, stream, unit, pair):
    """Standard normals of channels ``2 pair`` and ``2 pair + 1`` (Box-Muller)."""
    u1, u2 = uniform_pair(seed, trial, step, stream, unit, pair)
    r = math.sqrt(-2.0 * vlog(u1))
    s, c = vsincos(_TWO_PI * u2 - math.pi)
    return r * c, r * s


@nb.njit(**_JIT)
def normal(seed, trial, step, stream, unit, channel):
    """The standard normal of one channel."""
    a, b = normal_pair(seed, trial, step, stream, unit, channel >> 1)
    return b if channel & 1 else a


@nb.njit(**_JIT)
def uniform(seed, trial, step, stream, unit, channel):
    """The uniform in ``(0, 1)`` of one channel."""
    a, b = uniform_pair(seed, trial, step, stream, unit, channel >> 1)
    return b if channel & 1 else a


@nb.njit(cache=True, error_model="numpy")
def _fill_normals(out, seed, trials, step0, stream):
    C, q, n, B = out.shape
    for c in range(C):
        for i in range(q):
            for j in range(0, n, 2):
                for b in range(B):
                    a, z = normal_pair(seed, trials[b], step0 + c, stream, i, j >> 1)
                    out[c, i, j, b] = a
                    if j + 1 < n:
                        out[c, i, j + 1, b] = z


def normals(seed: int, trials, steps, units: int, channels: int, stream: int = STREAM_MEASUREMENT):
    """Normals of ``trials`` at steps ``steps`` (a range), as an array (steps, units, channels,
    trials) -- the numbers the kernel draws in place, for tests and replays."""
    trials = np.ascontiguousarray(trials, dtype=np.int64)
    steps = range(steps) if isinstance(steps, int) else steps
    out = np.empty((len(steps), units, channels, trials.size))
    _fill_normals(out, int(seed), trials, int(steps[0]) if len(steps) else 0, int(stream))
    return out
