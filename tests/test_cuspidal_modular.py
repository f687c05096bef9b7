"""The compiled arithmetic modulo word-size primes behind the exact eliminant, each piece against
an independent computation in Python integers or sympy."""

import numpy as np
import pytest
import sympy as sp

flint = pytest.importorskip("flint")

from cuspidal import modular  # noqa: E402


def _is_prime(q):
    return flint.fmpz(q).is_prime()


P, G = modular.ntt_prime(0, _is_prime)
PINV = 1.0 / P


def test_ntt_primes_and_their_roots_of_unity():
    for k in range(4):
        p, g = modular.ntt_prime(k, _is_prime)
        assert sp.isprime(p) and 2**49 < p < 2**50 and (p - 1) % 2**modular.NTT_BITS == 0
        assert pow(g, 2**modular.NTT_BITS, p) == 1 and pow(g, 2 ** (modular.NTT_BITS - 1), p) == p - 1
        if k:
            assert p < modular.ntt_prime(k - 1, _is_prime)[0]


def test_mulmod_is_exact_including_the_extremes():
    rng = np.random.default_rng(0)
    a = rng.integers(0, P, 20000).astype(float)
    b = rng.integers(0, P, 20000).astype(float)
    a[:6] = [P - 1, P - 1, 0, 1, P - 2, (P - 1) // 2]
    b[:6] = [P - 1, 1, P - 1, P - 1, P - 2, 2]
    out = modular.mulmod_array(a, b, float(P))
    assert [int(v) for v in out] == [int(x) * int(y) % P for x, y in zip(a, b)]


@pytest.mark.parametrize("n", [2, 16, 128])
def test_ntt_is_evaluation_at_the_roots_of_unity(n):
    rng = np.random.default_rng(n)
    w = pow(G, 2**modular.NTT_BITS // n, P)
    a = rng.integers(0, P, n).astype(float)
    tw = np.array([pow(w, k, P) for k in range(n // 2)], float)
    out = a.copy()
    modular._ntt(out, tw, modular._bit_reversal(n), float(P), PINV)
    ref = [sum(int(c) * pow(w, i * k, P) for i, c in enumerate(a)) % P for k in range(n)]
    assert [int(v) for v in out] == ref


def _sympy_res_mod(A, B, m, n):
    """The formal Sylvester determinant of ``A`` (formal degree ``m``) and ``B`` modulo ``P``."""
    M = sp.zeros(m + n, m + n)
    for i in range(n):
        for j in range(m + 1):
            M[i, i + j] = int(A[m - j])
    for i in range(m):
        for j in range(n + 1):
            M[n + i, i + j] = int(B[n - j])
    return int(M.det(method="bareiss")) % P if m + n else 1


def _cases(rng):
    """Random pairs and the degenerate ones: vanishing leading coefficients (one or both), a
    remainder sequence that drops by more than one degree, equal polynomials, a zero polynomial,
    constants."""
    out = []
    for m, n in [(3, 2), (2, 3), (4, 4), (1, 5), (5, 1), (0, 3), (3, 0)]:
        out.append((rng.integers(0, P, m + 1).astype(float), rng.integers(0, P, n + 1).astype(float), m, n))
    A = rng.integers(0, P, 5).astype(float)
    B = rng.integers(0, P, 4).astype(float)
    a1 = A.copy(); a1[4] = 0
    out.append((a1, B, 4, 3))                       # lc(A) = 0
    b1 = B.copy(); b1[3] = 0
    out.append((A, b1, 4, 3))                       # lc(B) = 0
    out.append((a1, b1, 4, 3))                      # both: zero
    out.append((A, A.copy(), 4, 4))                 # equal: zero
    out.append((np.zeros(3, np.float64), B, 2, 3))   # a zero polynomial
    # y^4 + y + 1 modulo y^3 is y + 1: the remainder skips a degree
    out.append((np.array([1, 1, 0, 0, 1], np.float64), np.array([0, 0, 0, 1], np.float64), 4, 3))
    # (y^2 + 1)(y + 2) and (y^2 + 1)(y + 5) + (y + 7): a common-factor-free pair, equal degrees
    out.append((np.array([2, 1, 2, 1], np.float64), np.array([12, 2, 5, 1], np.float64), 3, 3))
    out.append((np.array([3, 0, 0, 1], np.float64), np.array([0, 0, 1], np.float64), 3, 2))  # y^3 + 3, y^2
    return out


def test_scalar_resultant_equals_the_sylvester_determinant():
    for A, B, m, n in _cases(np.random.default_rng(1)):
        num, den = modular._resultant(A.copy(), m, B.copy(), n, float(P), PINV)
        assert int(num) * pow(int(den), -1, P) % P == _sympy_res_mod(A, B, m, n), (A, B, m, n)


def test_lockstep_resultants_flag_every_non_generic_point():
    """All points at once equal the scalar routine wherever no point is flagged, and every
    degenerate case above is flagged (the scalar routine then recomputes it)."""
    rng = np.random.default_rng(2)
    m, n = 4, 3
    cases = [c for c in _cases(rng) if c[2] == m and c[3] == n]
    k = 40
    ca = rng.integers(0, P, (m + 1, k)).astype(float)
    cb = rng.integers(0, P, (n + 1, k)).astype(float)
    for i, (A, B, _, _) in enumerate(cases):
        ca[:, i], cb[:, i] = A, B
    num, den = np.empty(k, np.float64), np.empty(k, np.float64)
    bad = np.empty(k, np.bool_)
    modular._resultants_lockstep(ca, cb, float(P), PINV, num, den, bad)
    assert bad[:len(cases)].all() and not bad[len(cases):].any()
    for i in range(len(cases), k):
        got = int(num[i]) * pow(int(den[i]), -1, P) % P
        assert got == _sympy_res_mod(ca[:, i], cb[:, i], m, n)


def test_garner_reconstructs_integers():
    rng = np.random.default_rng(3)
    k = 6
    primes = [modular.ntt_prime(i, _is_prime)[0] for i in range(k)]
    M = int(np.prod([flint.fmpz(p) for p in primes]))
    xs = [int(rng.integers(0, 2**62)) * int(rng.integers(0, 2**62)) ** 3 % M for _ in range(50)] + [0, M - 1]
    R = np.array([[x % p for x in xs] for p in primes], np.float64)
    inv = modular.inverse_table(np.array(primes, float))
    assert all(int(inv[j, i]) == pow(primes[j], -1, primes[i]) for i in range(k) for j in range(i))
    V = modular.garner(R, np.array(primes, float), inv)
    back, radix = [0] * len(xs), 1
    for i in range(k):
        back = [b + int(v) * radix for b, v in zip(back, V[i])]
        radix *= primes[i]
    assert back == xs


def test_residues_of_big_signed_integers():
    """Every coefficient modulo every prime from its limbs, against Python's ``%``."""
    from cuspidal.elimination import _limbs

    rng = np.random.default_rng(4)
    vals = [0, 1, -1, 2**49 - 1, 2**49, -(2**200 + 12345)]
    vals += [int(rng.integers(-2**62, 2**62)) ** int(rng.integers(1, 40)) for _ in range(60)]
    primes = [modular.ntt_prime(i, _is_prime)[0] for i in range(5)]
    out = modular.residues(*_limbs(vals), np.array(primes, float))
    assert [[int(v) for v in row] for row in out] == [[v % p for v in vals] for p in primes]
