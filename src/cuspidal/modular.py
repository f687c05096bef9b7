"""Compiled arithmetic modulo word-size primes: the inner loop of the exact eliminant.

:func:`cuspidal.elimination.resultant_y` computes ``E(x) = Res_y(G_1, G_2)`` exactly by Chinese
remaindering of its images modulo many primes. One image is computed here, in compiled code
(numba), for a prime ``p = c 2^16 + 1 < 2^50``:

1. **Evaluation at the N-th roots of unity** (``N`` a power of two above the degree bound ``D``):
   each coefficient ``g_j(x)`` of ``y^j`` is transformed by a number-theoretic transform (NTT), so
   ``G_1(w^k, y)`` and ``G_2(w^k, y)`` are known for all ``k`` in ``O(N log N)`` per coefficient.
2. **The formal resultant at each point.** ``Res_(m,n)`` with the formal degrees ``m = deg_y G_1``,
   ``n = deg_y G_2`` is the Sylvester determinant evaluated at the point, so it is ``E(w^k)`` also
   where a leading coefficient vanishes (no point is skipped): with actual degrees ``m' <= m``,
   ``n' <= n``, ``Res_(m,n)(A, B) = (-1)^((m-m') n) lc(B)^(m-m') Res_(m',n)(A, B)`` if ``n' = n``,
   ``lc(A)^(n-n') Res_(m,n')(A, B)`` if ``m' = m``, and 0 if both drop. The resultant of the actual
   degrees follows the Euclidean algorithm, ``Res(A, B) = (-1)^(deg A deg B) lc(B)^(deg A - deg R)
   Res(B, R)`` with ``R = A mod B``, written fraction-free: the pseudo-remainder ``R' = lc(B)^k R``
   (``k`` the elimination steps taken) needs no inverse, and the factor ``lc(B)^(-k deg B)`` is
   collected in a denominator. All points run at once where the degree sequence is generic
   (:func:`_resultants_lockstep`, the points innermost); a point where it is not is flagged and
   recomputed alone (:func:`_resultant`). The denominators of all points are inverted together
   (Montgomery's trick: one modular inverse, three products a point).
3. **Interpolation** by the inverse NTT; coefficients of degree above ``D`` must come out zero (a
   check on the degree bound that costs nothing).

Residues are held in doubles (exact below ``2^53``). A product ``a b mod p`` is computed as in
floating-point NTT libraries: ``h = fl(a b)`` and its exact error ``l = a b - h`` by a fused
multiply-add, ``q = floor(h / p)`` (within one of the true quotient), ``r = (h - q p) + l`` exactly
(an FMA and an addition of integers below ``2^53``), one correction. The loops over points
vectorise (four products at once with AVX2). :func:`garner` turns the images into mixed-radix
digits for the Chinese remaindering.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["NTT_BITS", "P_BITS", "LIMB_BITS", "ntt_prime", "image_mod_p", "garner", "inverse_table", "residues",
           "mulmod_array"]

_JIT = dict(cache=True, error_model="numpy")
#: Primes are ``c 2^NTT_BITS + 1``: transforms of up to ``2^NTT_BITS`` points.
NTT_BITS = 16
P_BITS = 50
#: Big integers enter as limbs of this many bits (below every prime, so a limb is a residue).
LIMB_BITS = 49


@intrinsic
def _fma(typingctx, a, b, c):
    """``a b + c`` with one rounding (LLVM's ``fma``; a single instruction where the CPU has FMA)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@nb.njit(forceinline=True, **_JIT)
def _mul(a, b, p, pinv):
    """``a b mod p`` for integers ``0 <= a, b < p < 2^50`` held in doubles, branch-free."""
    h = a * b
    lo = _fma(a, b, -h)  # a b = h + lo exactly
    q = np.floor(h * pinv)  # within one of floor(a b / p)
    r = _fma(-q, p, h) + lo  # exact: an integer in [-p, 2p)
    r = r + p if r < 0.0 else r
    return r - p if r >= p else r


@nb.njit(forceinline=True, **_JIT)
def _add(a, b, p):
    s = a + b
    return s - p if s >= p else s


@nb.njit(forceinline=True, **_JIT)
def _sub(a, b, p):
    s = a - b
    return s + p if s < 0.0 else s


@nb.njit(**_JIT)
def _pow(a, e, p, pinv):
    r = 1.0
    while e > 0:
        if e & 1:
            r = _mul(r, a, p, pinv)
        a = _mul(a, a, p, pinv)
        e >>= 1
    return r


@nb.njit(**_JIT)
def mulmod_array(a, b, p):
    """Elementwise ``a b mod p`` (for the tests of the reduction)."""
    pinv = 1.0 / p
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = _mul(a[i], b[i], p, pinv)
    return out


@nb.njit(**_JIT)
def _bit_reversal(n):
    rev = np.zeros(n, np.int64)
    j = 0
    for i in range(1, n):
        bit = n >> 1
        while j & bit:
            j ^= bit
            bit >>= 1
        j ^= bit
        rev[i] = j
    return rev


@nb.njit(**_JIT)
def _ntt(a, tw, rev, p, pinv):
    """In-place radix-2 NTT of ``a`` (length ``N``, a power of two); ``tw[k] = w^k``, ``k < N/2``;
    ``rev`` the bit-reversal permutation of ``N``."""
    n = a.shape[0]
    for i in range(n):
        j = rev[i]
        if i < j:
            t = a[i]
            a[i] = a[j]
            a[j] = t
    length = 2
    while length <= n:
        half = length >> 1
        step = n // length
        for i in range(0, n, length):
            for k in range(half):
                u = a[i + k]
                v = _mul(a[i + k + half], tw[k * step], p, pinv)
                a[i + k] = _add(u, v, p)
                a[i + k + half] = _sub(u, v, p)
        length <<= 1


@nb.njit(forceinline=True, **_JIT)
def _degree(a, d):
    while d >= 0 and a[d] == 0.0:
        d -= 1
    return d


@nb.njit(**_JIT)
def _resultant(A, m, B, n, p, pinv):
    """``(num, den)`` with ``Res_(m,n)(A, B) = num / den`` modulo ``p`` (formal degrees ``m, n``);
    ``A`` and ``B`` are overwritten."""
    if n == 0:  # the Sylvester matrix is B[0] times the identity of size m
        return _pow(B[0], m, p, pinv), 1.0
    if m == 0:
        return _pow(A[0], n, p, pinv), 1.0
    dA, dB = _degree(A, m), _degree(B, n)
    num, den = 1.0, 1.0
    if (dA < m and dB < n) or dA < 0 or dB < 0:  # a zero first column, or zero rows
        return 0.0, 1.0
    if dA < m:
        num = _pow(B[dB], m - dA, p, pinv)
        if ((m - dA) * n) & 1:
            num = _sub(0.0, num, p)
    elif dB < n:
        num = _pow(A[dA], n - dB, p, pinv)
    # now Res(A, B) of the actual degrees; keep deg A >= deg B by swapping
    if dA < dB:
        A, B, dA, dB = B, A, dB, dA
        if (dA * dB) & 1:
            num = _sub(0.0, num, p)
    while True:
        if dB == 0:
            return _mul(num, _pow(B[0], dA, p, pinv), p, pinv), den
        lb = B[dB]
        k = 0
        d = dA
        while d >= dB:  # pseudo-remainder: A <- lb A - A[d] y^(d - dB) B
            a = A[d]
            if a != 0.0:
                s = d - dB
                for i in range(d):
                    A[i] = _mul(A[i], lb, p, pinv)
                for i in range(dB):
                    A[s + i] = _sub(A[s + i], _mul(a, B[i], p, pinv), p)
                k += 1
            A[d] = 0.0
            d -= 1
        dR = _degree(A, dB - 1)
        if dR < 0:
            return 0.0, 1.0
        # Res(A, B) = (-1)^(dA dB) lb^(dA - dR) Res(B, R),  R' = lb^k R,  Res(B, R') = lb^(k dB) Res(B, R)
        if (dA * dB) & 1:
            num = _sub(0.0, num, p)
        num = _mul(num, _pow(lb, dA - dR, p, pinv), p, pinv)
        den = _mul(den, _pow(lb, k * dB, p, pinv), p, pinv)
        A, B, dA, dB = B, A, dB, dR


@nb.njit(**_JIT)
def _pow_rows(base, e, out, p, pinv):
    """``out *= base^e`` elementwise (one exponent for all points, independent chains)."""
    n = base.shape[0]
    b = base.copy()
    while e > 0:
        if e & 1:
            for k in range(n):
                out[k] = _mul(out[k], b[k], p, pinv)
        e >>= 1
        if e > 0:
            for k in range(n):
                b[k] = _mul(b[k], b[k], p, pinv)


@nb.njit(**_JIT)
def _resultants_lockstep(ca, cb, p, pinv, num, den, bad):
    """``Res_(m,n)`` at all points at once, assuming the generic degree sequence (full leading
    coefficients, each remainder of degree one less than its divisor); a point where that fails is
    flagged in ``bad`` (its values are then meaningless) and recomputed by :func:`_resultant`.
    The points are the innermost axis: every step is a loop of independent products."""
    m, n = ca.shape[0] - 1, cb.shape[0] - 1
    N = ca.shape[1]
    h = max(m, n) + 1
    A = np.zeros((h, N))
    B = np.zeros((h, N))
    for j in range(m + 1):
        for k in range(N):
            A[j, k] = ca[j, k]
    for j in range(n + 1):
        for k in range(N):
            B[j, k] = cb[j, k]
    dA, dB = m, n
    for k in range(N):
        num[k] = 1.0
        den[k] = 1.0
        bad[k] = A[dA, k] == 0.0 or B[dB, k] == 0.0
    if dA < dB:
        A, B, dA, dB = B, A, dB, dA
        if (dA * dB) & 1:
            for k in range(N):
                num[k] = _sub(0.0, num[k], p)
    while dB > 0:
        lb = B[dB].copy()
        delta = dA - dB
        for s in range(delta, -1, -1):  # pseudo-remainder, delta + 1 steps
            d = dB + s
            a = A[d]
            for i in range(d):
                Ai = A[i]
                for k in range(N):
                    Ai[k] = _mul(Ai[k], lb[k], p, pinv)
            for i in range(dB):
                As, Bi = A[s + i], B[i]
                for k in range(N):
                    As[k] = _sub(As[k], _mul(a[k], Bi[k], p, pinv), p)
            for k in range(N):
                a[k] = 0.0
        dR = dB - 1
        for k in range(N):
            if A[dR, k] == 0.0:
                bad[k] = True
        # Res(A, B) = (-1)^(dA dB) lb^(dA - dR) Res(B, R),  Res(B, lb^(delta+1) R) = lb^((delta+1) dB) Res(B, R)
        if (dA * dB) & 1:
            for k in range(N):
                num[k] = _sub(0.0, num[k], p)
        e = (delta + 1) * dB - (dA - dR)
        if e >= 0:
            _pow_rows(lb, e, den, p, pinv)
        else:
            _pow_rows(lb, -e, num, p, pinv)
        A, B, dA, dB = B, A, dB, dR
    _pow_rows(B[0], dA, num, p, pinv)


@nb.njit(**_JIT)
def image_mod_p(ca, cb, p, w, D):
    """The coefficients ``0..N-1`` of ``Res_y(G_1, G_2)`` modulo ``p``.

    Parameters
    ----------
    ca, cb : ndarray of float64, shape (deg_y + 1, N)
        Row ``j``: the coefficients in ``x`` of ``y^j`` reduced modulo ``p`` (integers held in
        doubles), zero-padded to ``N`` (overwritten).
    p : float
        A prime ``c 2^NTT_BITS + 1`` below ``2^50``.
    w : float
        A primitive ``N``-th root of unity modulo ``p``.
    D : int
        The degree bound.

    Returns
    -------
    ndarray of float64, shape (N,), and a bool: whether every coefficient above ``D`` vanished.
    """
    N = ca.shape[1]
    m, n = ca.shape[0] - 1, cb.shape[0] - 1
    pinv = 1.0 / p
    rev = _bit_reversal(N)
    tw = np.empty(N // 2)
    t = 1.0
    for k in range(N // 2):
        tw[k] = t
        t = _mul(t, w, p, pinv)
    for j in range(m + 1):
        _ntt(ca[j], tw, rev, p, pinv)
    for j in range(n + 1):
        _ntt(cb[j], tw, rev, p, pinv)
    num = np.empty(N)
    den = np.empty(N)
    bad = np.empty(N, np.bool_)
    _resultants_lockstep(ca, cb, p, pinv, num, den, bad)
    A = np.empty(m + 1)
    B = np.empty(n + 1)
    for k in range(N):
        if not bad[k]:
            continue
        for j in range(m + 1):
            A[j] = ca[j, k]
        for j in range(n + 1):
            B[j] = cb[j, k]
        num[k], den[k] = _resultant(A, m, B, n, p, pinv)
    # Montgomery's batch inversion of the denominators
    pre = np.empty(N)
    acc = 1.0
    for k in range(N):
        pre[k] = acc
        acc = _mul(acc, den[k], p, pinv)
    pm2 = np.int64(p) - 2
    inv = _pow(acc, pm2, p, pinv)
    for k in range(N - 1, -1, -1):
        ik = _mul(inv, pre[k], p, pinv)
        inv = _mul(inv, den[k], p, pinv)
        num[k] = _mul(num[k], ik, p, pinv)
    # inverse transform: the transform with w^-1, scaled by 1/N
    wi = _pow(w, N - 1, p, pinv)
    t = 1.0
    for k in range(N // 2):
        tw[k] = t
        t = _mul(t, wi, p, pinv)
    _ntt(num, tw, rev, p, pinv)
    ninv = _pow(float(N), pm2, p, pinv)
    ok = True
    for k in range(N):
        num[k] = _mul(num[k], ninv, p, pinv)
        if k > D and num[k] != 0.0:
            ok = False
    return num, ok


@nb.njit(**_JIT)
def garner(R, primes, inv):
    """Mixed-radix digits of the Chinese remaindering: ``x = v_0 + v_1 p_0 + v_2 p_0 p_1 + ...``.

    ``R[i, c]`` is coefficient ``c`` modulo ``primes[i]``; ``inv[j, i] = p_j^(-1) mod p_i`` for
    ``j < i`` (all held in doubles). Returns the digits ``v[i, c] < p_i``. All primes lie in
    ``(2^49, 2^50)``, so a residue modulo one is below twice any other (one subtraction reduces it).
    """
    k, n = R.shape
    V = np.empty_like(R)
    t = np.empty(n)
    for i in range(k):  # the coefficients innermost: independent products, no latency chain
        p = primes[i]
        pinv = 1.0 / p
        for c in range(n):
            t[c] = R[i, c]
        for j in range(i):
            w = inv[j, i]
            Vj = V[j]
            for c in range(n):
                v = Vj[c]
                v = v - p if v >= p else v
                t[c] = _mul(_sub(t[c], v, p), w, p, pinv)
        for c in range(n):
            V[i, c] = t[c]
    return V


@nb.njit(**_JIT)
def inverse_table(primes):
    """``inv[j, i] = p_j^(-1) mod p_i`` for ``j < i`` (Fermat: ``p_j^(p_i - 2)``), for :func:`garner`."""
    k = primes.shape[0]
    inv = np.zeros((k, k))
    for i in range(k):
        p = primes[i]
        pinv = 1.0 / p
        e = np.int64(p) - 2
        for j in range(i):
            a = primes[j]
            a = a - p if a >= p else a
            inv[j, i] = _pow(a, e, p, pinv)
    return inv


@nb.njit(**_JIT)
def residues(L, neg, primes):
    """``out[i, c] = v_c mod p_i`` for the integers ``v_c = (-1)^neg[c] sum_t L[c, t] 2^(LIMB_BITS t)``.

    ``L`` holds the limbs (below ``2^LIMB_BITS < p``) of ``|v_c|``, lowest first."""
    n, T = L.shape
    k = primes.shape[0]
    out = np.empty((k, n))
    base = float(1 << LIMB_BITS)
    for i in range(k):
        p = primes[i]
        pinv = 1.0 / p
        pw = np.empty(T)  # 2^(LIMB_BITS t) mod p
        b = base - p if base >= p else base
        acc = 1.0
        for t in range(T):
            pw[t] = acc
            acc = _mul(acc, b, p, pinv)
        for c in range(n):
            r = 0.0
            for t in range(T):
                r = _add(r, _mul(L[c, t], pw[t], p, pinv), p)
            out[i, c] = _sub(0.0, r, p) if neg[c] else r
    return out


_NTT_PRIMES: list[tuple[int, int]] = []


def ntt_prime(k: int, is_prime) -> tuple[int, int]:
    """The ``k``-th prime ``c 2^NTT_BITS + 1`` below ``2^50`` (descending, above ``2^49``) and a
    generator of its subgroup of order ``2^NTT_BITS``. ``is_prime``: an exact primality test."""
    while len(_NTT_PRIMES) <= k:
        c = (_NTT_PRIMES[-1][0] >> NTT_BITS) - 1 if _NTT_PRIMES else ((1 << P_BITS) - 1) >> NTT_BITS
        while not is_prime(c * (1 << NTT_BITS) + 1):
            c -= 1
        p = c * (1 << NTT_BITS) + 1
        if p < 1 << (P_BITS - 1):
            raise ValueError("out of NTT primes between 2^49 and 2^50")
        for a in range(2, 1000):  # a^((p-1)/2^s) has order exactly 2^s iff its 2^(s-1)-th power is -1
            g = pow(a, (p - 1) >> NTT_BITS, p)
            if pow(g, 1 << (NTT_BITS - 1), p) == p - 1:
                break
        _NTT_PRIMES.append((p, g))
    return _NTT_PRIMES[k]
