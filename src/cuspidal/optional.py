"""Optional parts of cuspidal's install, and the errors that name them.

The exact elimination of cusp points (:mod:`cuspidal.elimination`: resultants and real-root
isolation over the rationals) needs python-flint, the ``cuspidal`` extra
(``pip install 'omniform[cuspidal]'``); everything else — designs, the DKP, the grid search for
cusps, transitions, plots — runs on the core install.
"""

from __future__ import annotations

__all__ = ["MissingExtra", "EliminationError", "FLINT_MESSAGE", "import_flint"]

FLINT_MESSAGE = ("the exact elimination of cusp points needs the 'cuspidal' extra (python-flint): "
                 "pip install 'omniform[cuspidal]' (or --method grid, the torus-grid search)")


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message names the extra."""


class EliminationError(ValueError):
    """The elimination cannot run on this design or section (message says why)."""


def import_flint():
    """``flint`` (python-flint), or :class:`MissingExtra` naming the extra that brings it."""
    try:
        import flint
    except ModuleNotFoundError as exc:
        if exc.name != "flint":
            raise
        raise MissingExtra(FLINT_MESSAGE) from None
    return flint
