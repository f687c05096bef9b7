"""Figures: joint-space section, configuration-space surface, cusp curves, transitions.

Plotting reads designs and result objects only (cusps, sweeps, transitions).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import kinematics as kin  # noqa: E402
from .design import Design  # noqa: E402
from .dkp import mode_counts  # noqa: E402
from .torus import branch_label, branches, section_conditions, section_map  # noqa: E402

__all__ = ["singular_curves", "mode_count_grid", "plot_section", "plot_surface", "plot_cusp_curves",
           "plot_transition", "draw_manipulator"]

BRANCH_COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:purple"]


def plain(text) -> str:
    """A name from data as literal figure text (a ``$`` would start matplotlib's mathtext)."""
    return str(text).replace("$", r"\$")


def save_figure(fig, path, **kw) -> Path:
    """``fig.savefig`` through a hidden temporary name and a rename: the file is whole or absent
    (an interrupt or a full disk leaves no half figure under ``path``)."""
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kw)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return path


def singular_curves(design: Design, rho1: float, grid: int = 401):
    """The singular curve ``S = 0`` of a section, per branch.

    Returns
    -------
    list of (branch_label, list of ndarray (m, 4))
        Polylines with columns ``(phi, theta, rho2, rho3)``; broken where a PRR leg cannot reach,
        and cut where an RRR crank angle wraps around from ``pi`` to ``-pi``.
    """
    import contourpy

    cond = section_conditions(design)
    ax = np.linspace(-np.pi, np.pi, grid)
    PH, TH = np.meshgrid(ax, ax)
    angles = [2 + k for k in (0, 1) if design.kinds[k + 1] == "RRR"]  # columns of crank angles
    out = []
    for br in branches(design):
        r2, r3 = section_map(design, rho1, PH, TH, br)
        S = cond.S_value(PH, TH, rho1, r2, r3, design.param_value)
        lines = []
        if np.any(np.isfinite(S)):
            for line in contourpy.contour_generator(ax, ax, np.ma.masked_invalid(S)).lines(0.0):
                l2, l3 = section_map(design, rho1, line[:, 0], line[:, 1], br)
                lines += _split_at_wraps(np.column_stack([line, l2, l3]), angles)
        out.append((branch_label(design, br), lines))
    return out


def _split_at_wraps(line: np.ndarray, columns) -> list:
    """``line`` cut where one of its angle ``columns`` (an RRR crank angle, in ``(-pi, pi]``)
    wraps around, so that no segment is drawn across the whole axis."""
    if not columns or len(line) < 2:
        return [line]
    jump = np.any(np.abs(np.diff(line[:, columns], axis=0)) > np.pi, axis=1)
    return [part for part in np.split(line, np.flatnonzero(jump) + 1) if len(part)]


def mode_count_grid(design: Design, rho1: float, r2, r3) -> np.ndarray:
    """Number of real assembly modes on the grid ``r2 x r3`` of the section (rows along ``r3``),
    all points at once (:func:`cuspidal.dkp.mode_counts`)."""
    R2, R3 = np.meshgrid(np.asarray(r2, float), np.asarray(r3, float))
    return mode_counts(design, np.stack([np.full_like(R2, float(rho1)), R2, R3], -1))


def _bounds(curves, cusps, pad=0.08):
    pts = [ln[:, 2:] for _, lines in curves for ln in lines] + [np.array([[c.rho2, c.rho3] for c in cusps]).reshape(-1, 2)]
    P = np.concatenate(pts) if pts else np.zeros((0, 2))
    P = P[np.all(np.isfinite(P), -1)]
    lo, hi = P.min(0), P.max(0)
    span = hi - lo
    return lo - pad * span, hi + pad * span


def plot_section(design: Design, rho1: float, cusps, path: Path, counts_n: int = 121, curves=None,
                 window=None, ax=None, title: str | None = None):
    """Singular curves of the section ``rho1`` in (rho2, rho3), cusps marked, mode counts shaded."""
    curves = singular_curves(design, rho1) if curves is None else curves
    lo, hi = _bounds(curves, cusps) if window is None else window
    lo = np.array(lo, float)
    for k in (0, 1):  # an RPR input is a leg length: rho_i < 0 is no configuration (the DKP would
        if design.kinds[k + 1] == "RPR":  # count the modes of |rho_i| there)
            lo[k] = max(lo[k], 0.0)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7.5, 6.5))
    if counts_n:
        r2 = np.linspace(lo[0], hi[0], counts_n)
        r3 = np.linspace(lo[1], hi[1], counts_n)
        counts = mode_count_grid(design, rho1, r2, r3)
        levels = np.arange(-0.5, 7.5, 1.0)
        cf = ax.contourf(r2, r3, counts, levels=levels, cmap="Greys", alpha=0.55)
        cb = plt.colorbar(cf, ax=ax, ticks=range(0, 7))
        cb.set_label("real assembly modes")
    for k, (lab, lines) in enumerate(curves):
        named = False  # a branch is named in the legend only where it is drawn in the window
        for ln in lines:
            seen = bool(np.any((ln[:, 2] >= lo[0]) & (ln[:, 2] <= hi[0]) & (ln[:, 3] >= lo[1]) & (ln[:, 3] <= hi[1])))
            label = None
            if seen and not named:
                label = f"singular curve, branch {lab}" if len(curves) > 1 else "singular curve"
                named = True
            ax.plot(ln[:, 2], ln[:, 3], "-", lw=1.2, color=BRANCH_COLOURS[k % 4], label=label)
    for i, c in enumerate(cusps):
        ax.plot(c.rho2, c.rho3, "r*", ms=11, mec="k", mew=0.5, label="cusp" if i == 0 else None)
        ax.annotate(str(i), (c.rho2, c.rho3), textcoords="offset points", xytext=(5, 5), fontsize=8, color="darkred")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel(r"$\rho_2$")
    ax.set_ylabel(r"$\rho_3$")
    ax.set_title(title or f"{plain(design.name)}: joint-space section $\\rho_1$ = {rho1:g}, {len(cusps)} cusp points")
    if own:  # below the axes, where it hides no cusp
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=7)
        fig.tight_layout()
        save_figure(fig, path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return path


def surface_mesh(design: Design, rho1: float, branch, n: int = 121):
    """Configuration-space surface of the section: ``(rho2, rho3, theta)`` over the torus ``(phi, theta)``."""
    ax = np.linspace(-np.pi, np.pi, n)
    PH, TH = np.meshgrid(ax, ax)
    r2, r3 = section_map(design, rho1, PH, TH, branch)
    X = np.stack([PH, TH], -1)
    return PH, TH, r2, r3, X


def plot_surface(design: Design, rho1: float, cusps, path: Path, curves=None, branch_index: int = 0,
                 track=None, ax=None):
    """The section's configuration space as a surface over (rho2, rho3), height theta, with the
    singular curve (red) and cusps on it; ``track`` (ndarray (m, 3) of rho2, rho3, theta) is drawn too."""
    curves = singular_curves(design, rho1) if curves is None else curves
    br = branches(design)[branch_index]
    lab = branch_label(design, br)
    PH, TH, r2, r3, _ = surface_mesh(design, rho1, br)
    own = ax is None
    if own:
        fig = plt.figure(figsize=(8, 6.5))
        ax = fig.add_subplot(111, projection="3d")
    ax.plot_surface(r2, r3, np.degrees(TH), cmap="viridis", alpha=0.45, linewidth=0, rstride=2, cstride=2)
    for blab, lines in curves:
        if blab != lab:
            continue
        for ln in lines:
            ax.plot(ln[:, 2], ln[:, 3], np.degrees(ln[:, 1]), "r-", lw=1.4)
    for c in cusps:
        if c.branch == lab:
            ax.scatter([c.rho2], [c.rho3], [np.degrees(c.theta)], color="red", s=40, marker="*", edgecolor="k")
    if track is not None:
        ax.plot(track[:, 0], track[:, 1], np.degrees(track[:, 2]), "k-", lw=2.0)
    ax.set_xlabel(r"$\rho_2$")
    ax.set_ylabel(r"$\rho_3$")
    ax.set_zlabel(r"$\theta$ [deg]")
    ax.set_title(f"{plain(design.name)}: configuration space of the section $\\rho_1$ = {rho1:g}"
                 + (f" (branch {lab})" if len(branches(design)) > 1 else ""), fontsize=10)
    if own:
        fig.tight_layout()
        save_figure(fig, path, dpi=120)
        plt.close(fig)
    return path


def plot_cusp_curves(sweep, path: Path, rho1_mark: float | None = None):
    """Cusp curves in (rho1, rho2, rho3) from a range sweep."""
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(111, projection="3d")
    labels = sorted({c.branch for cs in sweep.cusps for c in cs})
    for k, lab in enumerate(labels):
        P = np.array([c.rho for cs in sweep.cusps for c in cs if c.branch == lab]).reshape(-1, 3)
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=5, color=BRANCH_COLOURS[k % 4],
                   label=f"branch {lab}" if len(labels) > 1 else "cusp points")
    if rho1_mark is not None and len(sweep.rho1):  # the cusps of the sampled section nearest to it
        k = int(np.argmin(np.abs(np.asarray(sweep.rho1) - rho1_mark)))
        P = np.array([c.rho for c in sweep.cusps[k]]).reshape(-1, 3)
        if len(P):
            ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=30, color="k", marker="*",
                       label=f"section rho1 = {sweep.rho1[k]:.4g}")
    ax.set_xlabel(r"$\rho_1$")
    ax.set_ylabel(r"$\rho_2$")
    ax.set_zlabel(r"$\rho_3$")
    ex = ", ".join(f"[{a:.3g}, {b:.3g}]" for a, b in sweep.existence) or "none"
    ax.set_title(f"{plain(sweep.design)}: cusp curves in joint space (cusps exist for $\\rho_1$ in {ex})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def plot_transition(design: Design, transition, cusps, path: Path, curves=None):
    """The loop over the section's singular curves (left) and det J_DKP, theta along it (right)."""
    rho1 = transition.cusp.rho1
    curves = singular_curves(design, rho1) if curves is None else curves
    c = transition.cusp
    r = transition.radius
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(12, 5.2))
    window = (np.array([c.rho2 - 3 * r, c.rho3 - 3 * r]), np.array([c.rho2 + 3 * r, c.rho3 + 3 * r]))
    plot_section(design, rho1, cusps, path, counts_n=80, curves=curves, window=window, ax=a0,
                 title=f"loop around cusp at ($\\rho_2$, $\\rho_3$) = ({c.rho2:.4g}, {c.rho3:.4g})")
    L = transition.path.rho
    a0.plot(L[:, 1], L[:, 2], "k-", lw=1.8, label="loop")
    a0.plot(L[0, 1], L[0, 2], "go", ms=8, label="start = end input")
    a0.legend(loc="upper left", fontsize=7)
    s = transition.path.s
    a1.plot(s, transition.path.det_j_dkp, "b-", label=r"det $J_{DKP}$")
    a1.axhline(0, color="k", lw=0.6)
    a1.set_xlabel("loop parameter s")
    a1.set_ylabel(r"det $J_{DKP}$", color="b")
    a2 = a1.twinx()
    a2.plot(s, np.degrees(transition.path.X[:, 2]), "r--", label=r"$\theta$")
    a2.set_ylabel(r"$\theta$ [deg]", color="r")
    st, en = transition.start_solution, transition.end_solution
    a1.set_title(f"start {st['mode']} (θ = {st['theta_deg']:.2f}°) → end {en['mode']} (θ = {en['theta_deg']:.2f}°); "
                 f"min |det J| = {transition.path.min_abs_det_j_dkp:.3g}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def draw_manipulator(ax, design: Design, X, rho, trail=None):
    """Base, guides, legs and platform of the design at pose ``X`` and inputs ``rho``."""
    B = kin.platform_points(design, X)
    a, _ = kin.circles(design, rho)
    span = np.max(np.abs(np.concatenate([B, a, design.base]))) * 1.3 + 0.5
    for i, k in enumerate(design.kinds):
        if k == "PRR":
            u = design.u[i]
            g = np.array([design.base[i] - 2 * span * u, design.base[i] + 2 * span * u])
            ax.plot(g[:, 0], g[:, 1], "-", color="0.6", lw=3, zorder=1)
            ax.plot(*a[i], "s", color="tab:orange", ms=8, zorder=3)
        else:
            ax.plot(*design.base[i], "^", color="k", ms=9, zorder=3)
        ax.plot([a[i][0], B[i][0]], [a[i][1], B[i][1]], "-", color="tab:orange" if k == "PRR" else "tab:blue", lw=2.5, zorder=2)
    tri = np.vstack([B, B[:1]])
    ax.fill(tri[:-1, 0], tri[:-1, 1], color="tab:green", alpha=0.35, zorder=2)
    ax.plot(tri[:, 0], tri[:, 1], "g-", lw=2, zorder=3)
    ax.plot(B[:, 0], B[:, 1], "ko", ms=4, zorder=4)
    if trail is not None:
        ax.plot(trail[:, 0], trail[:, 1], "k:", lw=1)
    return span
