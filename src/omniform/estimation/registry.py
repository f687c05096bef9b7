"""The estimators by ``kind``: the shipped ones and any class decorated with
:func:`~omniform.estimation.base.register`.

The concrete estimators import only :mod:`.base` (the seam and the decorator); this module
imports them, so the registry is complete whenever it is asked and no estimator depends on it.
"""

from __future__ import annotations

# the shipped estimators: importing their modules registers them (@register in .base)
from . import ekf, iekf, mp_ekf, pf, ukf  # noqa: F401
from .base import Estimator, _REGISTRY

__all__ = ["registry", "make_estimator"]


def registry() -> dict[str, type[Estimator]]:
    """The registered estimators by kind."""
    return dict(_REGISTRY)


def make_estimator(cfg) -> Estimator:
    """The estimator named by a scenario's ``estimator`` section (``cfg.kind``)."""
    reg = registry()
    if cfg.kind not in reg:
        raise ValueError(f"estimator.kind: unknown estimator {cfg.kind!r} (known: {', '.join(reg)})")
    return reg[cfg.kind].from_config(cfg)
