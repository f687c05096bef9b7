"""The observability engine under its former name.

The engine now lives in modules of its own: :mod:`.model` (models and the model file),
:mod:`.exact` (exact generic rank), :mod:`.analysis` (blocks, verdicts, the analysis),
:mod:`.extras` (closed forms under a time budget) and :mod:`.report`. This module keeps the names
that callers of the single-module engine import.
"""

from __future__ import annotations

from typing import Mapping

import sympy as sp

from .analysis import BlockAnalysis, ObservabilityAnalysis, analyse, find_blocks, rank_on
from .exact import matrix_generic_rank
from .extras import (
    ExtendedOutputJacobian,
    Minor,
    RankDrop,
    extended_output_jacobian,
    lie_observability_matrix,
    output_derivatives,
)
from .model import (
    ObservabilityModel,
    derivative_symbol,
    leader_follower_model,
    leader_follower_operating_points,
)

__all__ = [
    "ObservabilityModel",
    "ExtendedOutputJacobian",
    "Minor",
    "RankDrop",
    "BlockAnalysis",
    "ObservabilityAnalysis",
    "derivative_symbol",
    "output_derivatives",
    "extended_output_jacobian",
    "lie_observability_matrix",
    "find_blocks",
    "generic_rank",
    "analyse",
    "rank_on",
    "leader_follower_model",
    "leader_follower_operating_points",
]


def generic_rank(matrix: sp.Matrix, symbols=None, n_points: int = 3, seed: int = 0,
                 ranges: Mapping | None = None, rtol: float | None = None) -> int:
    """Exact generic rank of a sympy matrix (:func:`~.exact.matrix_generic_rank`).

    ``n_points`` independent points modulo a prime; ``ranges`` and ``rtol`` are accepted for
    callers of the former floating-point test and ignored: no threshold decides the rank.
    """
    return matrix_generic_rank(matrix, symbols, seed, max(int(n_points), 1))
