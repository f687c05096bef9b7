"""Counter-based normal numbers: each a pure function of ``(seed, trial, step, channel)``.

The generator is Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3",
SC 2011): ten rounds of two 32 x 32 -> 64-bit products and xors that turn a 128-bit counter and
a 64-bit key into 128 random bits. Nothing is carried from one draw to the next, so

* any trial replays alone, in any batch, on any thread or worker, with the same numbers;
* a compiled loop over trials draws its noise in place, vectorised, with no buffer.

Layout of one draw: key ``(seed mod 2**32, seed div 2**32)``; counter ``(step, trial, stream
* 2**20 + unit, block)``. Its four 32-bit words ``w0 .. w3`` give the uniforms
``u_c = (w_c + 1/2) 2**-32`` in ``(0, 1)`` of channels ``4 block + c`` and, by Box-Muller on
the pairs ``(u0, u1)`` and ``(u2, u3)``, the normals ``sqrt(-2 ln u0) (cos, sin)(2 pi u1 - pi)``
and ``sqrt(-2 ln u2) (cos, sin)(2 pi u3 - pi)`` of the same four channels: one block per
follower-step gives the three normals of the sensor (or of the truth's process noise).
``unit`` is the follower, ``stream`` one of :data:`STREAM_MEASUREMENT`,
:data:`STREAM_PROCESS`, :data:`STREAM_FAULT_UNIFORM`, :data:`STREAM_FAULT_NORMAL` (the same
numbering as the trial's child streams in :mod:`omniform.simulation.closed_loop`).

Resolution. A uniform takes one of ``2**32`` values, ``2**-33`` apart from 0 and 1 at the
ends: the normals are therefore bounded by ``sqrt(-2 ln 2**-33) = 6.76`` (a true normal passes
6.66 with probability ``2.7e-11``; a campaign of 1000 trials x 4000 steps x 2 followers x 3
channels draws ``2.4e7``), and the radius is quantised most in the far tail (two neighbouring
``u0`` near ``2**-32`` give radii ``6.66`` and ``6.60``). Below ``4 sigma`` (the bulk of every
statistic the campaign reports) neighbouring radii are less than ``1e-6`` apart.

``tests/test_rng.py`` checks the Random123 known-answer vectors, the uniform and normal
distributions and the independence from batch and thread layout.
"""

from __future__ import annotations

import math

import numba as nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..vmath import FASTMATH, bits_to_double, vlog, vsincos

__all__ = ["philox4x32", "uniform4", "normal4", "normal", "uniform", "normals", "uniforms",
           "STREAM_MEASUREMENT", "STREAM_PROCESS", "STREAM_FAULT_UNIFORM", "STREAM_FAULT_NORMAL"]

_JIT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=FASTMATH)

STREAM_MEASUREMENT, STREAM_PROCESS, STREAM_FAULT_UNIFORM, STREAM_FAULT_NORMAL = 0, 1, 3, 4

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_R2, _R3, _R4, _R5, _R6, _R7, _R8, _R9 = (np.uint64(r) for r in range(2, 10))
_S32 = np.uint64(32)
_ONE_BITS = np.uint64(0x3FF0000000000000)
_ONE_LESS_HALF = 1.0 - 2.0**-33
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
def _counter(seed, trial, step, stream, unit, block):
    s = np.uint64(seed)
    return (np.uint64(step) & _MASK, np.uint64(trial) & _MASK,
            (np.uint64(stream) << np.uint64(20)) + np.uint64(unit), np.uint64(block),
            s & _MASK, s >> _S32)


@nb.njit(**_JIT)
def _unit32(w):
    # 32 bits -> (0, 1), never 0 or 1: (w + 1/2) 2**-32, exactly, as 1 + w 2**-32 (the word in
    # the top of the mantissa; no integer-to-float conversion, which AVX2 lacks) less 1 - 2**-33
    return bits_to_double((w << np.uint64(20)) | _ONE_BITS) - _ONE_LESS_HALF


@nb.njit(**_JIT)
def uniform4(seed, trial, step, stream, unit, block):
    """Uniforms in ``(0, 1)`` of channels ``4 block .. 4 block + 3`` (one Philox block)."""
    c0, c1, c2, c3, k0, k1 = _counter(seed, trial, step, stream, unit, block)
    w0, w1, w2, w3 = philox4x32(c0, c1, c2, c3, k0, k1)
    return _unit32(w0), _unit32(w1), _unit32(w2), _unit32(w3)


@nb.njit(**_JIT)
def _box_muller(u1, u2):
    r = math.sqrt(-2.0 * vlog(u1))
    s, c = vsincos(_TWO_PI * u2 - math.pi)
    return r * c, r * s


@nb.njit(**_JIT)
def normal4(seed, trial, step, stream, unit, block):
    """Standard normals of channels ``4 block .. 4 block + 3`` (Box-Muller on the uniform
    pairs of :func:`uniform4`)."""
    u0, u1, u2, u3 = uniform4(seed, trial, step, stream, unit, block)
    a, b = _box_muller(u0, u1)
    c, e = _box_muller(u2, u3)
    return a, b, c, e


@nb.njit(**_JIT)
def _pick4(a, b, c, e, channel):
    r = channel & 3
    return a if r == 0 else (b if r == 1 else (c if r == 2 else e))


@nb.njit(**_JIT)
def normal(seed, trial, step, stream, unit, channel):
    """The standard normal of one channel."""
    a, b, c, e = normal4(seed, trial, step, stream, unit, channel >> 2)
    return _pick4(a, b, c, e, channel)


@nb.njit(**_JIT)
def uniform(seed, trial, step, stream, unit, channel):
    """The uniform in ``(0, 1)`` of one channel."""
    a, b, c, e = uniform4(seed, trial, step, stream, unit, channel >> 2)
    return _pick4(a, b, c, e, channel)


@nb.njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def _fill(out, seed, trials, step0, stream, normal_numbers):
    C, q, n, B = out.shape
    for c in range(C):
        for i in range(q):
            for j in range(0, n, 4):
                for b in range(B):
                    if normal_numbers:
                        w = normal4(seed, trials[b], step0 + c, stream, i, j >> 2)
                    else:
                        w = uniform4(seed, trials[b], step0 + c, stream, i, j >> 2)
                    for m in range(min(4, n - j)):
                        out[c, i, j + m, b] = w[m]


def _draw(seed, trials, steps, units, channels, stream, normal_numbers):
    trials = np.ascontiguousarray(trials, dtype=np.int64)
    steps = range(steps) if isinstance(steps, int) else steps
    if len(steps) > 1 and steps.step != 1:
        raise ValueError("steps must be a contiguous range")
    out = np.empty((len(steps), units, channels, trials.size))
    _fill(out, int(seed), trials, int(steps[0]) if len(steps) else 0, int(stream), normal_numbers)
    return out


def normals(seed: int, trials, steps, units: int, channels: int, stream: int = STREAM_MEASUREMENT):
    """Normals of ``trials`` at steps ``steps`` (a range), as an array (steps, units, channels,
    trials) -- the numbers the kernel draws in place, for tests and replays."""
    return _draw(seed, trials, steps, units, channels, stream, True)


def uniforms(seed: int, trials, steps, units: int, channels: int, stream: int = STREAM_FAULT_UNIFORM):
    """Uniforms in ``(0, 1)`` laid out as :func:`normals`."""
    return _draw(seed, trials, steps, units, channels, stream, False)
