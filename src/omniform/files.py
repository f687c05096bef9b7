"""Reading and writing files safely: one place for decoding, strict JSON and output directories."""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["finite_or_none", "dumps_json"]


def finite_or_none(obj):
    """``obj`` with every non-finite float (NaN, ±inf) replaced by ``None``; numpy made plain."""
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def dumps_json(obj, indent: int | None = None) -> str:
    """Strictly valid JSON (RFC 8259): NaN and ±inf are written as ``null``, never ``NaN``."""
    return json.dumps(finite_or_none(obj), indent=indent, allow_nan=False)
