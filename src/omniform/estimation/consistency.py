"""Consistency of an estimator (paper Appendix): NEES and chi-square bands (the NIS is computed
by :func:`omniform.estimation.ekf_update`)."""

from __future__ import annotations

import numpy as np
from scipy.special import chdtri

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


def chi2_ppf(probability, dof):
    """Quantile of the chi-square distribution (``scipy.stats.chi2.ppf``, through the lighter
    ``scipy.special.chdtri``, the inverse of the upper tail)."""
    return chdtri(dof, 1.0 - np.asarray(probability, dtype=float))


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
