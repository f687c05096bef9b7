"""Numerical health of the filter: positive ranges, positive-definite covariances and an online
divergence alarm from the running NIS (NEES needs the truth; the NIS does not)."""

from __future__ import annotations

import numpy as np
from .consistency import chi2_ppf

__all__ = ["floor_range", "repair_covariance", "nis_gate_thresholds", "nis_alarm_table"]


def floor_range(s, rho_floor):
    """Keep ``rho_hat >= rho_floor`` (m); returns a new array, shape (..., 3)."""
    s = np.array(s, dtype=float, copy=True)
    s[..., 0] = np.maximum(s[..., 0], rho_floor)
    return s


def _leading_minors_positive(P, floor):
    a = P[..., 0, 0]
    m2 = P[..., 0, 0] * P[..., 1, 1] - P[..., 0, 1] * P[..., 1, 0]
    m3 = (P[..., 0, 0] * (P[..., 1, 1] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 1])
          - P[..., 0, 1] * (P[..., 1, 0] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 0])
          + P[..., 0, 2] * (P[..., 1, 0] * P[..., 2, 1] - P[..., 1, 1] * P[..., 2, 0]))
    return (a > floor) & (m2 > floor**2) & (m3 > floor**3)


def repair_covariance(P, eigenvalue_floor):
    """Symmetrise covariances and lift eigenvalues below ``eigenvalue_floor``.

    Only blocks that fail Sylvester's criterion (leading minors above the floor's powers) are
    decomposed, so healthy filters pay three small determinants per block.

    Parameters
    ----------
    P : ndarray, shape (..., 3, 3)
    eigenvalue_floor : float
        Smallest eigenvalue allowed, in the units of the state squared.

    Returns
    -------
    P : ndarray, shape (..., 3, 3)
    repaired : ndarray of bool, shape (...)
    """
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    ok = _leading_minors_positive(P, eigenvalue_floor) & np.isfinite(P).all(axis=(-1, -2))
    if ok.all():
        return P, ~ok
    bad = ~ok
    Pb = np.nan_to_num(P[bad], nan=eigenvalue_floor, posinf=1.0 / eigenvalue_floor, neginf=0.0)
    w, V = np.linalg.eigh(Pb)
    w = np.maximum(w, eigenvalue_floor)
    P = P.copy()
    P[bad] = (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)
    return P, bad


def nis_gate_thresholds(probability):
    """Gate thresholds by number of present components (index 0 unused): ``chi2.ppf(p, m)``."""
    if probability is None:
        return None
    return np.array([np.inf, chi2_ppf(probability, 1), chi2_ppf(probability, 2)])


def nis_alarm_table(probability, max_dof):
    """Thresholds of the running-NIS alarm for ``0 .. max_dof`` degrees of freedom.

    Under consistency the sum of ``W`` NIS values with ``m_k`` components each is
    ``chi2(sum m_k)``; the alarm rings above its ``probability`` quantile. Entry 0 is
    infinite (nothing seen, nothing to judge).
    """
    dof = np.arange(max_dof + 1)
    table = np.full(max_dof + 1, np.inf)
    table[1:] = chi2_ppf(probability, dof[1:])
    return table
