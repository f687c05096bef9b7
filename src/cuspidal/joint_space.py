"""The whole joint space: range of existence of cusp points, cusp curves, counts along a family.

Cusp points of the sections ``rho1 = const`` trace cusp curves in ``(rho1, rho2, rho3)``. The range
of existence is the set of ``rho1`` whose section carries real cusps; it is reported as intervals
of constant cusp count, each boundary located by bisection between sweep samples.

Each section is counted by :func:`cuspidal.section.find_cusps`. ``method="auto"`` counts every
section completely by the exact elimination (about 0.02 s a section for ``ipc-3rpr``; 0.2 to
0.45 s for ``rpr2prr-d1``, whose eliminant has degree 740, so its sweep of about 80 sections takes
about 30 s of CPU) when python-flint is installed, and on the torus grid otherwise (about 40 s
for ``rpr2prr-d1``; its counts can miss close cusps);
the method used is recorded in the result. ``jobs`` worker processes count the sections of each
stage (the samples, then each bisection level of all brackets at once): the same result, the
wall time divided by up to ``jobs``, the CPU time not reduced. The sampling itself is not certified: two count changes closer than the bisection
resolution, or a pair of cusps that is born and dies between two samples, can be missed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .design import Design
from .optional import MissingExtra, import_flint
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
    #: the sweep as a whole is certified only by the exact method (its ends exact, every
    #: interval's count certified); a sampled sweep's counts may be certified per section while
    #: intervals narrower than the sampling can be missed
    certified: bool = False
    reason: str = ""
    section_certified: tuple = ()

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
                "samples": len(self.rho1), "method": self.method, "certified": self.certified,
                "reason": self.reason, "sections_certified": int(sum(self.section_certified)),
                "sections": len(self.section_certified), "intervals": self.intervals,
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
    """``"elimination"`` (every section counted completely) when python-flint, the ``cuspidal``
    extra, is installed, else ``"grid"``; the same for every design."""
    try:
        import_flint()
    except MissingExtra:
        return "grid"
    return "elimination"


class Counted(list):
    """The cusps of one section, with whether their count is certified."""

    certified: bool = False
    reason: str = ""


def _section_cusps(design: Design, rho1: float, grid: int, method: str) -> Counted:
    """One section (module level, so a worker process can run it)."""
    from .section import search_cusps

    found = search_cusps(design, rho1, grid=grid, method=method)
    out = Counted(found.cusps)
    out.certified, out.reason = bool(found.certified), found.reason
    return out


def _ignore_sigint():
    """Worker initialiser: Ctrl-C is the parent's to handle (it cancels the pool and reports)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Sections:
    """Counts sections in this process (``jobs=1``) or on a pool of ``jobs`` worker processes."""

    def __init__(self, design: Design, grid: int, method: str, jobs: int, progress, on_sections=None):
        self.design, self.grid, self.method, self.progress, self.done = design, grid, method, progress, 0
        self.on_sections = on_sections
        self.pool = None
        if jobs > 1:
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(jobs, initializer=_ignore_sigint)

    def __call__(self, rho1s) -> list[list[Cusp]]:
        rho1s = [float(r) for r in rho1s]
        if self.pool is None:
            out = []
            for r in rho1s:
                out.append(_section_cusps(self.design, r, self.grid, self.method))
                self._tick([r], out[-1:])
            return out
        n = len(rho1s)
        out = []
        for r, c in zip(rho1s, self.pool.map(_section_cusps, [self.design] * n, rho1s, [self.grid] * n,
                                             [self.method] * n)):
            out.append(c)  # as each arrives (in order): what an interrupted stage has done
            self._tick([r], [c])
        return out

    def _tick(self, rho1s, cusps):
        self.done += len(rho1s)
        if self.on_sections:
            self.on_sections(rho1s, cusps)
        if self.progress:
            self.progress(self.done)

    def close(self, cancel: bool = False):
        if self.pool is not None:
            self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


def sweep_range(design: Design, rho1_min: float | None = None, rho1_max: float | None = None,
                samples: int = 61, refine: int = 4, grid: int = 201, progress=None,
                method: str = "auto", jobs: int = 1, on_sections=None) -> RangeSweep:
    """Count cusps on ``samples`` sections and bisect every change of count ``refine`` times.

    Counts can change by one: for an RPR leg the inputs enter squared, and a cusp leaves the
    physical section where its ``rho_i^2`` crosses zero.

    Parameters
    ----------
    rho1_min, rho1_max : float, optional
        Sweep interval; defaults to the design's ``rho1_range``.
    progress : callable, optional
        Called with the number of sections done (for progress bars).
    on_sections : callable, optional
        Called with ``(rho1s, cusps)`` for every batch of sections counted (what an interrupted
        sweep has done).
    method : {"auto", "elimination", "grid"}
        How each section is counted (see the module docstring); ``grid`` is the torus size for
        ``"grid"``.
    jobs : int
        Worker processes counting the sections (``concurrent.futures.ProcessPoolExecutor``); 1
        (default) counts them in this process. The sections of one stage (the samples, then each
        bisection level of all brackets together) are independent, so the result does not depend
        on ``jobs``; the CPU time is about the same, the wall time divided by up to ``jobs``.
    """
    method = auto_method(design) if method == "auto" else method
    lo = design.rho1_range[0] if rho1_min is None else rho1_min
    hi = design.rho1_range[1] if rho1_max is None else rho1_max
    if not lo < hi:
        raise ValueError(f"rho1 interval must be increasing, got [{lo}, {hi}]")
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    rho1 = _samples(lo, hi, samples)
    count = _Sections(design, grid, method, jobs, progress, on_sections)
    cancel = True
    try:
        cusps: list[list[Cusp]] = count(rho1)
        counts = np.array([len(c) for c in cusps])
        certs = [bool(getattr(c, "certified", False)) for c in cusps]
        # bisection, level by level over all brackets (the sections of a level counted together):
        # a bracket whose ends differ is split at a short decimal into both halves, down to
        # ``refine`` levels; a breakpoint is then placed in the middle of the last bracket
        brackets = [(float(rho1[k]), float(rho1[k + 1]), int(counts[k]), int(counts[k + 1]))
                    for k in range(samples - 1) if counts[k] != counts[k + 1]]
        for _ in range(refine):
            if not brackets:
                break
            mids = [short_decimal(a, b) for a, b, _, _ in brackets]
            level = count(mids)
            nm = [len(c) for c in level]
            certs += [bool(getattr(c, "certified", False)) for c in level]
            brackets = [h for (a, b, na, nb), m, n in zip(brackets, mids, nm)
                        for h in ((a, m, na, n), (m, b, n, nb)) if h[2] != h[3]]
        cancel = False
    finally:
        count.close(cancel)
    breaks = [(0.5 * (a + b), na, nb) for a, b, na, nb in sorted(brackets)]
    intervals, start, current = [], float(rho1[0]), int(counts[0])
    for x, left, right in breaks:
        intervals.append({"rho1_min": start, "rho1_max": x, "cusps": left})
        start, current = x, right
    intervals.append({"rho1_min": start, "rho1_max": float(rho1[-1]), "cusps": current})
    width = max((b - a for a, b, _, _ in brackets), default=0.0)
    reason = (f"sampled sweep ({len(certs)} sections, {sum(certs)} with a certified count): an interval narrower "
              "than the sampling can fall between two sections of equal count, and each end is the middle of a "
              f"bisection bracket (widest {width:.3g})"
              + ("" if "PRR" in design.kinds[1:] else "; --method exact places the ends exactly"))
    return RangeSweep(design.name, rho1, counts, cusps, intervals, method, None, False, reason, tuple(certs))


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
    from .section import search_cusps

    intervals, certs = [], []
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        m = short_decimal(a, b)
        found = search_cusps(design, m, method="elimination")
        n, ok = len(found.cusps), bool(found.certified)
        certs.append(ok)
        narrow = (b - a) < narrow_width * (1 + abs(m))
        if (intervals and intervals[-1]["cusps"] == n and not narrow and not intervals[-1]["narrow"]
                and intervals[-1]["certified"] == ok):
            intervals[-1]["rho1_max"] = b
        else:
            intervals.append({"rho1_min": a, "rho1_max": b, "cusps": n, "rho1_count": m, "narrow": bool(narrow),
                              "certified": ok})
        if progress:
            progress(k + 1)
    rho1 = _samples(lo, hi, samples)
    cusps = [find_cusps(design, float(r), method="elimination") for r in rho1]
    counts = np.array([len(c) for c in cusps])
    bad = [iv for iv in intervals if not iv["certified"]]
    if bad:
        reason = (f"{len(bad)} of {len(intervals)} intervals have a count that is not certified (their section's "
                  "certificate failed: see cuspidal cusps at rho1_count)")
    else:
        reason = (f"interval ends: the {len(cv.values)} exact critical values in the range (real roots, isolated "
                  "exactly, of the leading coefficients, discriminants and pairwise resultants of the factors of "
                  "E(x; rho1)); each interval's count certified at one section inside it")
    return RangeSweep(design.name, rho1, counts, cusps, intervals, "exact", [float(v) for v in cv.values],
                      not bad, reason, tuple(certs))
