"""Consistency of an estimator (paper Appendix): NEES and chi-square bands (the NIS is computed
by :func:`omniform.estimation.ekf_update`)."""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_angle

__all__ = ["estimation_error", "nees", "chi2_ppf", "chi2_band", "nees_band"]


def estimation_error(s_true, s_est):
    """Error ``s - s_hat`` with the angle components ``(psi, beta)`` wrapped, shape (..., 3)."""
    e = np.asarray(s_true, dtype=float) - np.asarray(s_est, dtype=float)
    e[..., 1:] = wrap_angle(e[..., 1:])
    return e


def nees(s_true, s_est, P):
    """Normalised estimation error squared ``e^T P^-1 e`` per block.

    Parameters
    ----------
    s_true, s_est : ndarray, shape (..., 3)
    P : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)
        Sum the last batch axis (followers) to get the NEES of the full 3q-state filter, whose
        covariance is block diagonal.
    """
    e = estimation_error(s_true, s_est)
    x = np.linalg.solve(P, e[..., None])[..., 0]
    return np.einsum("...i,...i->...", e, x)


def _gamma_pq(a: float, x: float) -> tuple[float, float]:
    """Regularized incomplete gamma functions ``(P(a, x), Q(a, x))``: the series of ``P`` for
    ``x < a + 1``, else Lentz's continued fraction of ``Q`` (Numerical Recipes, Sec. 6.2); the
    other is one minus it."""
    if x <= 0.0:
        return 0.0, 1.0
    log_pre = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        n = a
        while abs(term) > abs(total) * 1e-17:
            n += 1.0
            term *= x / n
            total += term
        p = math.exp(log_pre) * total
        return p, 1.0 - p
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 100_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    q = math.exp(log_pre) * h
    return 1.0 - q, q


def _chi2_ppf_scalar(p: float, k: float) -> float:
    if not (0.0 <= p <= 1.0) or not k > 0:
        return math.nan
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return math.inf
    a = 0.5 * k
    upper = p > 0.5

    def g(x):  # increasing in x, zero at the quantile; the tail that is small is computed directly
        P, Q = _gamma_pq(a, 0.5 * x)
        return (1.0 - p) - Q if upper else P - p

    # Wilson-Hilferty start, a bracket around it, then Newton steps kept inside the bracket
    z = math.sqrt(2.0) * _erfinv(2.0 * p - 1.0)
    h = 2.0 / (9.0 * k)
    x = k * (1.0 - h + z * math.sqrt(h)) ** 3
    x = x if x > 0 else 0.5 * k
    lo = hi = x
    while g(lo) > 0 and lo > 1e-300:
        lo *= 0.5
    while g(hi) < 0:
        hi *= 2.0
    x = min(max(x, lo), hi)
    for _ in range(300):
        f = g(x)
        if f == 0:
            return x
        if f < 0:
            lo = x
        else:
            hi = x
        log_dens = (a - 1.0) * math.log(0.5 * x) - 0.5 * x - math.lgamma(a) - math.log(2.0)
        new = x - f / math.exp(log_dens) if log_dens > -700 else math.nan
        if not (lo < new < hi):
            new = 0.5 * (lo + hi)
        if abs(new - x) <= 4e-16 * x or hi - lo <= 4e-16 * hi:
            return new
        x = new
    return x


def _erfinv(y: float) -> float:
    """Inverse error function (Newton on ``math.erf`` from Giles' single-precision start)."""
    if y <= -1.0:
        return -math.inf
    if y >= 1.0:
        return math.inf
    w = -math.log((1.0 - y) * (1.0 + y))
    if w < 5.0:
        w -= 2.5
        x = 2.81022636e-08
        for c in (3.43273939e-07, -3.5233877e-06, -4.39150654e-06, 0.00021858087, -0.00125372503,
                  -0.00417768164, 0.246640727, 1.50140941):
            x = c + x * w
    else:
        w = math.sqrt(w) - 3.0
        x = -0.000200214257
        for c in (0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773, -0.0076224613,
                  0.00943887047, 1.00167406, 2.83297682):
            x = c + x * w
    x *= y
    for _ in range(3):
        x -= (math.erf(x) - y) / (2.0 / math.sqrt(math.pi) * math.exp(-x * x))
    return x


def chi2_ppf(probability, dof):
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom (as
    ``scipy.stats.chi2.ppf``, to about 1e-13 relative): Newton's method on the regularized
    incomplete gamma function, which needs nothing beyond the standard library."""
    p, k = np.broadcast_arrays(np.asarray(probability, dtype=float), np.asarray(dof, dtype=float))
    out = np.array([_chi2_ppf_scalar(float(pi), float(ki)) for pi, ki in zip(p.ravel(), k.ravel())])
    return out.reshape(p.shape) if p.ndim else float(out[0])


def chi2_band(dof, probability=0.95):
    """Two-sided ``probability`` interval of a chi-square variable with ``dof`` degrees of freedom."""
    alpha = 1.0 - probability
    return float(chi2_ppf(alpha / 2, dof)), float(chi2_ppf(1 - alpha / 2, dof))


def nees_band(trials, state_dim, probability=0.95):
    """Band for the average NEES over ``trials`` Monte Carlo runs (Appendix).

    ``N * mean(NEES) ~ chi2(N * n)``, so the band is ``chi2_band(N n) / N``. For ``N = 15`` and
    ``n = 3q = 6`` it is ``[4.38, 7.87]``, as in the paper.

    Parameters
    ----------
    trials : int
        Number of runs ``N``.
    state_dim : int
        Dimension ``n`` of the full state (``3 q``).
    """
    lo, hi = chi2_band(trials * state_dim, probability)
    return lo / trials, hi / trials
