"""The errors of omniform's public functions for arguments out of range or of the wrong kind.

They sit below every package of omniform so that any layer may raise them; the checks that use
them are in :mod:`omniform.arguments` (which re-exports both).
"""

from __future__ import annotations

__all__ = ["ArgumentError", "ArgumentTypeError"]


class ArgumentError(ValueError):
    """An argument of a public function is out of range; the message names it."""


class ArgumentTypeError(ArgumentError, TypeError):
    """An argument of a public function is of the wrong kind; the message names it."""
