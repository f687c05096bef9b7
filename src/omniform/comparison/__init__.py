"""Estimators compared on the same seeded trials (``omniform compare``)."""

from .compare import COMPARE_COLUMNS, CompareResult, compare_estimators

__all__ = ["COMPARE_COLUMNS", "CompareResult", "compare_estimators"]
