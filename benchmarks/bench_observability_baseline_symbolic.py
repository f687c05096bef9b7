"""Baseline for ``bench_observability_engine.py``: the previous symbolic path to the rank.

The previous engine found the generic rank by forming the EOJ of eq. (7) in closed form (sympy
derivatives of the outputs up to order ``n - 1``, then their gradients) and taking its
floating-point rank at random points, a singular value counting as zero below ``1e-8`` times
the largest. The closed-form EOJ is still the library's
:func:`omniform.observability.extras.extended_output_jacobian`, imported here; only the
floating-point rank, which the library no longer has (no threshold decides a rank there), is
written out below. Not used by the package.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from omniform.observability.extras import extended_output_jacobian

__all__ = ["float_rank", "symbolic_path_rank"]


def float_rank(matrix: sp.Matrix, symbols, n_points: int = 5, seed: int = 0,
               rtol: float = 1e-8) -> int:
    """Largest floating-point rank of ``matrix`` at ``n_points`` random points (the previous
    ``generic_rank``): symbols declared positive drawn from ``(0.5, 2)``, others from
    ``(-2, 2)``; singular values below ``rtol * sigma_max`` count as zero."""
    rng = np.random.default_rng(seed)
    lows = np.array([0.5 if s.is_positive else -2.0 for s in symbols])
    pts = rng.uniform(lows, 2.0, (n_points, len(symbols)))
    fn = sp.lambdify(symbols, matrix, modules="numpy", cse=True)
    best = 0
    for p in pts:
        a = np.asarray(fn(*p), dtype=float).reshape(matrix.shape)
        sv = np.linalg.svd(a, compute_uv=False) if a.size else np.zeros(1)
        best = max(best, int(np.sum(sv > rtol * sv[0])) if sv[0] > 1e-12 else 0)
    return best


def symbolic_path_rank(model, seed: int = 0) -> int:
    """Generic rank of ``model`` by the previous path: closed-form EOJ to order ``n - 1``, then
    :func:`float_rank` over every symbol it contains (states, inputs, parameters)."""
    eoj = extended_output_jacobian(model)
    known = list(model.states) + list(model.inputs) + list(model.parameters)
    symbols = known + sorted(eoj.matrix.free_symbols - set(known), key=str)
    return float_rank(eoj.matrix, symbols, seed=seed)
