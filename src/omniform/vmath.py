"""Vectorisable elementary functions for the structure-of-arrays kernel (numba).

The library's ``sin``, ``cos``, ``atan2`` and ``log`` are scalar calls that stop the compiler
from vectorising a loop. These are branch-free polynomial versions (selects only) that LLVM
turns into SIMD code when inlined into a loop over trials:

* :func:`vsincos` -- Cody-Waite reduction by ``pi/2`` in three parts (exact products for
  ``|x| < 2**20 pi/2``) and the fdlibm kernels on ``[-pi/4, pi/4]``;
* :func:`vatan2` -- reduction to ``[0, 1]`` by octant, three sub-intervals (one division for
  both reductions) and the fdlibm arctangent polynomial;
* :func:`vlog` -- exponent and mantissa from the bits, ``2 atanh((m - 1)/(m + 1))`` series;
* :func:`vwrap` -- :func:`omniform.geometry.wrap_angle` without a branch (bit for bit the same);
  :func:`wrap` the same with a fast exit for the scalar hosts.

They are written to vectorise well on AVX2 (four doubles), which lacks much that AVX-512 has:
no conversion between floats and 64-bit integers (AVX2 has no vector instruction for it, and
LLVM then converts lane by lane), and a division only where no product serves (a vector
division costs the time of about ten multiplications).

``tests/test_soa_kernel.py`` checks them against numpy over the whole range, including the
wrap points and the quadrant boundaries, to a few units in the last place.
"""

from __future__ import annotations

import math

import numba as nb
from . import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

__all__ = ["vsincos", "vsin", "vcos", "vatan2", "vlog", "vwrap", "wrap", "bits_to_double", "double_to_bits",
           "FASTMATH"]

#: Floating-point licence of the lane kernel and of every block it shares with the scalar
#: hosts (these functions, :mod:`omniform.blocks`, :mod:`omniform.estimation.blocks`,
#: :mod:`omniform.control.blocks`, :mod:`omniform.campaigns.rng`): fused multiply-adds only
#: (LLVM's ``contract``; no ``nnan``/``ninf``: the covariance check and divergence detection
#: test for NaN and infinity; no reassociation: the compensated sums here stay as written).
#:
#: Every one of them states this licence (but for the few that must stay numpy's bit for bit),
#: and every other compiled function of omniform (the scalar hosts, the particle filter, the
#: formation filter of recordings) states ``fastmath=False`` (``tests/test_compiled_cache.py``
#: checks both). A product and a sum fuse only where both instructions carry the licence, and
#: numba gives a function that states nothing the flags of the caller it is first compiled for
#: (its ``inherit_if_not_set``), keeping that machine code for the signature and in the disk
#: cache: a block's code would then depend on which host happened to compile it first. Defined
#: here, in a compiled module, so that changing it recompiles every cached function
#: (:mod:`omniform.jit`).
FASTMATH = {"contract"}

_JIT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=FASTMATH)
# vwrap, wrap and rint stated unfused: bit for bit geometry.wrap_angle (numpy does not fuse)
_EXACT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=False)

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_TWO_OVER_PI = 6.36619772367581382433e-01
_INV_TWO_PI = 1.0 / _TWO_PI
# 1.5 * 2**52: x + this, for an integral |x| < 2**51, holds x in the low bits of its mantissa
_RINT_MAGIC = 6755399441055744.0
# pi/2 in three 33-bit pieces (fdlibm's pio2_1, pio2_2 and the tail of their sum)
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
_AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
       -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
       6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
       -3.65315727442169155270e-02, 1.62858201153657823623e-02)
_AT0, _AT1, _AT2, _AT3, _AT4, _AT5, _AT6, _AT7, _AT8, _AT9, _AT10 = _AT
_ATAN_HALF_HI, _ATAN_HALF_LO = 4.63647609000806093515e-01, 2.26987774529616870924e-17
_ATAN_ONE_HI, _ATAN_ONE_LO = 7.85398163397448278999e-01, 3.06161699786838301793e-17
_PIO2_HI, _PIO2_LO = 1.57079632679489655800e00, 6.12323399573676603587e-17
_PI_HI, _PI_LO = 3.1415926535897931160e00, 1.2246467991473531772e-16
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_SQRT2 = 1.4142135623730951


@intrinsic
def bits_to_double(typingctx, x):
    """Reinterpret the 64 bits of an integer as a float64."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(x), codegen


@intrinsic
def double_to_bits(typingctx, x):
    """Reinterpret the 64 bits of a float64 as an int64."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(x), codegen


@nb.njit(**_EXACT)
def vwrap(a):
    """Wrap to ``(-pi, pi]``: ``a - 2 pi rint(a (1 / 2 pi))``, then ``-pi`` moved to ``pi``.

    The multiplication by the rounded ``1 / 2 pi``, not a division by ``2 pi`` (which costs
    about ten multiplications' time), as :func:`omniform.geometry.wrap_angle` does: an angle
    already in ``(-pi, pi]`` is left as it is (``pi (1 / 2 pi)`` rounds to ``0.5``)."""
    w = a - _TWO_PI * _rint(a * _INV_TWO_PI)
    return w + _TWO_PI if w <= -_PI else w


@nb.njit(**_EXACT)
def wrap(a):
    """:func:`vwrap` for the scalar hosts: an angle already in ``(-pi, pi]`` returned at once (a
    branch they predict), so ``-0.0`` stays ``-0.0`` where :func:`vwrap` and
    :func:`omniform.geometry.wrap_angle` give ``+0.0``; every other angle the same bits."""
    if a > -_PI and a <= _PI:
        return a
    w = a - _TWO_PI * _rint(a * _INV_TWO_PI)
    return w + _TWO_PI if w <= -_PI else w


@nb.njit(**_EXACT)
def _rint(x):
    # round half to even, as numpy.rint (vectorises to one rounding instruction)
    return np.rint(x)


@nb.njit(**_JIT)
def _kernel_sin(x):
    z = x * x
    return x + x * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))


@nb.njit(**_JIT)
def _kernel_cos(x):
    z = x * x
    r = z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + r)


@nb.njit(**_JIT)
def vsincos(x):
    """``(sin x, cos x)``; a few ulp for ``|x| < 2**20 pi/2`` (about 1.6e6)."""
    k = _rint(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    s = _kernel_sin(r)
    c = _kernel_cos(r)
    # the quadrant from the bits, not int(k): AVX2 has no vector float-to-int64 conversion,
    # and int(k) made LLVM convert lane by lane
    n = double_to_bits(k + _RINT_MAGIC) & 3
    odd = (n & 1) == 1
    sv = c if odd else s
    cv = s if odd else c
    sv = -sv if (n & 2) != 0 else sv
    cv = -cv if ((n + 1) & 2) != 0 else cv
    return sv, cv


@nb.njit(**_JIT)
def vsin(x):
    """``sin x`` (see :func:`vsincos`)."""
    return vsincos(x)[0]


@nb.njit(**_JIT)
def vcos(x):
    """``cos x`` (see :func:`vsincos`)."""
    return vsincos(x)[1]


@nb.njit(**_JIT)
def _atan01(mn, mx):
    # arctangent of t = mn / mx in [0, 1] (0 <= mn <= mx): x = (t - c) / (1 + c t) with c in
    # {0, 1/2, 1} by sub-interval, as (mn - c mx) / (mx + c mn), one division instead of two
    # (the numerator is exact: mn - c mx by Sterbenz's lemma on the sub-intervals of c > 0)
    small = mn <= 0.4375 * mx
    mid = mn < 0.6875 * mx
    c = 0.0 if small else (0.5 if mid else 1.0)
    hi = 0.0 if small else (_ATAN_HALF_HI if mid else _ATAN_ONE_HI)
    lo = 0.0 if small else (_ATAN_HALF_LO if mid else _ATAN_ONE_LO)
    den = mx + c * mn
    x = (mn - c * mx) / (den if den > 0.0 else 1.0)
    z = x * x
    w = z * z
    s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
    s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
    return hi - ((x * (s1 + s2) - lo) - x)


@nb.njit(**_JIT)
def vatan2(y, x):
    """``atan2(y, x)`` in ``[-pi, pi]`` for finite arguments, a few ulp."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    mx = ay if swap else ax
    mn = ax if swap else ay
    # halved near the top of the range, where mx + mn could overflow (t is unchanged)
    big = mx > 2.0**1020
    a = _atan01(0.5 * mn if big else mn, 0.5 * mx if big else mx)
    a = (_PIO2_HI - a) + _PIO2_LO if swap else a
    a = (_PI_HI - a) + _PI_LO if math.copysign(1.0, x) < 0.0 else a
    return math.copysign(a, y)


@nb.njit(**_JIT)
def vlog(u):
    """Natural logarithm of a positive normal float64, a few ulp."""
    bits = double_to_bits(u)
    e = ((bits >> 52) & 0x7FF) - 1023
    m = bits_to_double((bits & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    e = e + 1 if big else e
    f = (m - 1.0) / (m + 1.0)
    f2 = f * f
    p = f2 * (1.0 / 3 + f2 * (1.0 / 5 + f2 * (1.0 / 7 + f2 * (1.0 / 9 + f2 * (
        1.0 / 11 + f2 * (1.0 / 13 + f2 * (1.0 / 15 + f2 * (1.0 / 17 + f2 * (1.0 / 19 + f2 / 21)))))))))
    fe = float(e)
    return fe * _LN2_HI + ((2.0 * f + (2.0 * f) * p) + fe * _LN2_LO)
