"""The whole joint space: range of existence of cusp points, cusp curves, counts along a family.

Cusp points of the sections ``rho1 = const`` trace cusp curves in ``(rho1, rho2, rho3)``. The range
of existence is the set of ``rho1`` whose section carries real cusps; it is reported as intervals
of constant cusp count, each boundary located by bisection between sweep samples.

Each section is counted by :func:`cuspidal.section.find_cusps`. ``method="auto"`` uses the exact
elimination where it is cheap (no PRR input among legs 2 and 3: about 0.05 s a section for
``ipc-3rpr``) and the torus grid otherwise (the eliminant of a section of ``rpr2prr-d1`` has degree
740 and takes 1 to 4 s, so a complete sweep of about a hundred sections takes about 200 s of CPU,
``method="elimination"``, against about 40 s by the grid, whose counts can miss close cusps);
the method used is recorded in the result. The sampling itself is not certified: two count changes closer than the bisection
resolution, or a pair of cusps that is born and dies between two samples, can be missed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .design import Design
from .section import Cusp, find_cusps

__all__ = ["RangeSweep", "sweep_range", "exact_range", "family_counts", "auto_method", "short_decimal"]


@dataclass(frozen=True)
class RangeSweep:
    """Cusp counts over a ``rho1`` sweep.

    Attributes
    ----------
    rho1 : ndarray, shape (n,)
    counts : ndarray, shape (n,)
    cusps : list of list of Cusp
        The certified cusps of every sampled section (the cusp curves).
    intervals : list of dict
        ``{"rho1_min", "rho1_max", "cusps"}``, consecutive, covering the sweep.
    """

    design: str
    rho1: np.ndarray
    counts: np.ndarray
    cusps: list
    intervals: list
    method: str = "grid"
    critical: list | None = None

    @property
    def existence(self) -> list[tuple[float, float]]:
        """Maximal ``rho1`` intervals with at least one cusp."""
        out = []
        for iv in self.intervals:
            if iv["cusps"] > 0:
                if out and abs(out[-1][1] - iv["rho1_min"]) < 1e-12:
                    out[-1] = (out[-1][0], iv["rho1_max"])
                else:
                    out.append((iv["rho1_min"], iv["rho1_max"]))
        return out

    def curve_points(self) -> np.ndarray:
        """All cusp points ``(rho1, rho2, rho3)`` of the sweep, shape ``(m, 3)``."""
        pts = [c.rho for cs in self.cusps for c in cs]
        return np.array(pts) if pts else np.zeros((0, 3))

    def as_dict(self) -> dict:
        return {"design": self.design, "rho1_min": float(self.rho1[0]), "rho1_max": float(self.rho1[-1]),
                "samples": len(self.rho1), "method": self.method, "intervals": self.intervals,
                **({"critical_rho1": self.critical} if self.critical is not None else {}),
                "existence": [list(e) for e in self.existence]}


def short_decimal(a: float, b: float) -> float:
    """The decimal with the fewest digits in the middle half of ``[a, b]`` (``a < b``).

    Where a section is placed inside a bracket is free; the elimination reads ``rho1`` as the exact
    rational of its decimal form, and the eliminant's coefficients grow with its height (the
    conditions have degree 12 in ``rho1`` for ``rpr2prr-d1``: a section at ``rho1 = 0.1158`` takes
    about 3x as long as at ``1``, at ``0.115833333333333`` about 10x). Sweeps therefore place their
    sections at short decimals.
    """
    lo, hi = a + 0.25 * (b - a), b - 0.25 * (b - a)
    m = 0.5 * (a + b)
    for digits in range(0, 17):
        v = round(m, digits)
        if lo <= v <= hi:
            return float(v)
    return float(m)


def _samples(lo: float, hi: float, samples: int) -> np.ndarray:
    """``samples`` sections from ``lo`` to ``hi`` (the ends as given), each interior one moved by at
    most a quarter step to a short decimal (:func:`short_decimal`)."""
    r = np.linspace(lo, hi, samples)
    if samples > 2:
        h = r[1] - r[0]
        r[1:-1] = [short_decimal(v - 0.5 * h, v + 0.5 * h) for v in r[1:-1]]
    return r


def auto_method(design: Design) -> str:
    """``"elimination"`` when no PRR input enters the section conditions, else ``"grid"``."""
    return "grid" if "PRR" in design.kinds[1:] else "elimination"


def sweep_range(design: Design, rho1_min: float | None = None, rho1_max: float | None = None,
                samples: int = 61, refine: int = 4, grid: int = 201, progress=None,
                method: str = "auto") -> RangeSweep:
    """Count cusps on ``samples`` sections and bisect every change of count ``refine`` times.

    Counts can change by one: for an RPR leg the inputs enter squared, and a cusp leaves the
    physical section where its ``rho_i^2`` crosses zero.

    Parameters
    ----------
    rho1_min, rho1_max : float, optional
        Sweep interval; defaults to the design's ``rho1_range``.
    progress : callable, optional
        Called with the number of sections done (for progress bars).
    method : {"auto", "elimination", "grid"}
        How each section is counted (see the module docstring); ``grid`` is the torus size for
        ``"grid"``.
    """
    method = auto_method(design) if method == "auto" else method
    lo = design.rho1_range[0] if rho1_min is None else rho1_min
    hi = design.rho1_range[1] if rho1_max is None else rho1_max
    if not lo < hi:
        raise ValueError(f"rho1 interval must be increasing, got [{lo}, {hi}]")
    rho1 = _samples(lo, hi, samples)
    cusps: list[list[Cusp]] = []
    for k, r in enumerate(rho1):
        cusps.append(find_cusps(design, float(r), grid=grid, method=method))
        if progress:
            progress(k + 1)
    counts = np.array([len(c) for c in cusps])

    def edges(a, b, na, nb, depth):
        """Breakpoints ``(rho1, count left, count right)`` between ``a`` and ``b`` (bisection that
        splits into both halves when a third count shows up in between)."""
        if na == nb:
            return []
        if depth == 0:
            return [(0.5 * (a + b), na, nb)]
        m = short_decimal(a, b)
        nm = len(find_cusps(design, m, grid=grid, method=method))
        return edges(a, m, na, nm, depth - 1) + edges(m, b, nm, nb, depth - 1)

    breaks = []
    for k in range(samples - 1):
        breaks += edges(float(rho1[k]), float(rho1[k + 1]), int(counts[k]), int(counts[k + 1]), refine)
    intervals, start, current = [], float(rho1[0]), int(counts[0])
    for x, left, right in breaks:
        intervals.append({"rho1_min": start, "rho1_max": x, "cusps": left})
        start, current = x, right
    intervals.append({"rho1_min": start, "rho1_max": float(rho1[-1]), "cusps": current})
    return RangeSweep(design.name, rho1, counts, cusps, intervals, method)


def family_counts(design: Design, rho1: float, values, grid: int = 161, method: str = "auto") -> np.ndarray:
    """Cusp count of the section ``rho1`` for each value of the family parameter."""
    method = auto_method(design) if method == "auto" else method
    return np.array([len(find_cusps(design.with_parameter(float(v)), rho1, grid=grid, method=method))
                     for v in values])


def exact_range(design: Design, rho1_min: float | None = None, rho1_max: float | None = None,
                samples: int = 61, progress=None, narrow_width: float = 1e-4) -> RangeSweep:
    """Range of existence with exact interval boundaries (designs without PRR inputs).

    The candidate boundaries are the critical values of :func:`cuspidal.elimination.critical_rho1`
    (real roots, isolated exactly, of discriminants, resultants and leading coefficients of the
    eliminant with ``rho1`` symbolic); on each open interval between two consecutive ones the
    cusp count is constant, so one section in its middle counts it (by elimination). Neighbouring
    intervals with equal counts are merged. ``samples`` further sections, evenly spaced, give the
    cusp curves. Unlike :func:`sweep_range` no interval can fall between samples; what remains
    floating point is the certification of the cusps of each middle section. An interval
    narrower than ``narrow_width`` (relative) lies next to a point where several cusps coalesce;
    its section holds cusps closer together than the certification separates (about 1e-6), so its
    count is flagged ``narrow`` and is not reliable (``ipc-3rpr`` has four such intervals in
    [1, 40], the narrowest 8.6e-9 wide).

    Returns
    -------
    RangeSweep
        ``method = "exact"``; ``intervals`` also carry, per interval, the section it was counted at
        (``rho1_count``); ``critical`` lists all critical values in the interval.
    """
    from .elimination import critical_rho1

    lo = design.rho1_range[0] if rho1_min is None else rho1_min
    hi = design.rho1_range[1] if rho1_max is None else rho1_max
    if not lo < hi:
        raise ValueError(f"rho1 interval must be increasing, got [{lo}, {hi}]")
    cv = critical_rho1(design, lo, hi)
    edges = [float(lo), *[float(v) for v in cv.values], float(hi)]
    intervals = []
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        m = short_decimal(a, b)
        n = len(find_cusps(design, m, method="elimination"))
        narrow = (b - a) < narrow_width * (1 + abs(m))
        if intervals and intervals[-1]["cusps"] == n and not narrow and not intervals[-1]["narrow"]:
            intervals[-1]["rho1_max"] = b
        else:
            intervals.append({"rho1_min": a, "rho1_max": b, "cusps": n, "rho1_count": m, "narrow": bool(narrow)})
        if progress:
            progress(k + 1)
    rho1 = _samples(lo, hi, samples)
    cusps = [find_cusps(design, float(r), method="elimination") for r in rho1]
    counts = np.array([len(c) for c in cusps])
    return RangeSweep(design.name, rho1, counts, cusps, intervals, "exact", [float(v) for v in cv.values])
