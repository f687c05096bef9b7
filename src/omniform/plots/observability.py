"""The observability monitor figure: paths coloured by observability above the monitor curves
(``det J_bar`` of eq. 13 as in Fig. 4c, and the EOJ's smallest singular value and condition
number), drawn from saved arrays and :class:`~omniform.observability.monitor.MonitorResult`."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

__all__ = ["plot_monitor", "draw_monitor_figure"]

from .colours import follower_colour as _colour  # noqa: E402 - the run's one follower palette


def _shade(ax, t, weak, label):
    edges = np.diff(np.concatenate([[0], weak.astype(int), [0]]))
    first = True
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
        ax.axvspan(t[a], t[b], color="0.85", lw=0, zorder=0,
                   label=label if (first and label) else None)
        first = False


def plot_monitor(data: dict, results: dict, trial: int = 0, weak_fraction: float = 0.1,
                 weak=None):
    """Draw the monitor of one trial.

    Parameters
    ----------
    data : dict of ndarray
        The saved run's arrays (``t``; ``leader_pose`` and ``follower_pose`` for the paths).
    results : dict of str to MonitorResult
        ``"true"`` and/or ``"estimate"``.
    trial : int
    weak_fraction : float
        Used for the legend, and to flag steps when ``weak`` is not given.
    weak : ndarray of bool, shape (K, q), optional
        Weakly observable steps of this trial (as flagged by the monitor); shaded for F1.

    Returns
    -------
    matplotlib.figure.Figure
    """
    ref = results.get("true") or results.get("estimate")
    t = np.asarray(data["t"])
    q = ref.det_j.shape[2]
    has_paths = "leader_pose" in data and "follower_pose" in data
    has_gram = ref.gramian_min_eig is not None
    n_curves = 3 + int(has_gram)
    heights = ([3.2] if has_paths else []) + [1.0] * n_curves
    fig = plt.figure(figsize=(9.5, 3.6 * has_paths + 1.9 * n_curves), layout="constrained")
    gs = fig.add_gridspec(len(heights), 1, height_ratios=heights)
    mag = np.abs(ref.det_j[trial])  # (K, q)
    if weak is None:
        weak = mag < weak_fraction * np.percentile(mag, 90, axis=0)
    row = 0
    if has_paths:
        ax = fig.add_subplot(gs[0])
        L = np.asarray(data["leader_pose"])[trial]
        Fp = np.asarray(data["follower_pose"])[trial]
        ax.plot(L[:, 0], L[:, 1], color="0.3", lw=1.2, ls="--", label="leader")
        floor = max(np.percentile(mag, 1), 1e-6)
        norm = LogNorm(vmin=floor, vmax=max(mag.max(), floor * 10))
        lc = None
        for i in range(q):
            pts = Fp[:, i, :2]
            segs = np.stack([pts[:-1], pts[1:]], axis=1)
            lc = LineCollection(segs, cmap="viridis", norm=norm, lw=3.0)
            lc.set_array(np.clip(mag[:-1, i], floor, None))
            ax.add_collection(lc)
            ax.annotate(f"F{i + 1}", pts[0], textcoords="offset points", xytext=(4, 4),
                        fontsize=9, color=_colour(i))
            ax.plot(*pts[0], "o", color=_colour(i), ms=4)
        ax.plot(*L[0, :2], "ks", ms=4)
        ax.annotate("L", L[0, :2], textcoords="offset points", xytext=(4, -10), fontsize=9)
        cb = fig.colorbar(lc, ax=ax, pad=0.01, fraction=0.04)
        cb.set_label(r"$|\det \bar J|$  [1/(m s)]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"Follower paths coloured by observability (trial {trial}; "
                     "dark = weakly observable)")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        row = 1
    axes = [fig.add_subplot(gs[row + j]) for j in range(n_curves)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    styles = {"true": ("-", "true state"), "estimate": ("--", "estimate")}
    for name, r in results.items():
        ls, lab = styles.get(name, (":", name))
        for i in range(q):
            kw = dict(color=_colour(i), ls=ls, lw=1.0)
            axes[0].plot(t, r.det_j[trial, :, i], label=f"F{i + 1}, {lab}", **kw)
            axes[1].semilogy(t, np.clip(r.sigma_min[trial, :, i], 1e-12, None), **kw)
            axes[2].semilogy(t, np.clip(r.condition[trial, :, i], 1, 1e12), **kw)
            if has_gram and r.gramian_min_eig is not None:
                axes[3].semilogy(r.gramian_t, np.clip(r.gramian_min_eig[trial, :, i], 1e-16,
                                                      None), **kw)
    for j, ax in enumerate(axes):
        _shade(ax, t, weak[:, 0], f"F1 weak (|det| < {weak_fraction:g} x P90)" if j == 0
               else None)
        ax.grid(alpha=0.3)
    axes[0].axhline(0, color="k", lw=0.6)
    # The start-up transient would squash the curves: limit to the bulk of the run.
    # A diverged run has non-finite samples: the limits come from the finite ones.
    vals = np.concatenate([r.det_j[trial].ravel() for r in results.values()])
    vals = vals[np.isfinite(vals)]
    lo, hi = np.percentile(vals, [0.5, 99.5]) if vals.size else (-1.0, 1.0)
    pad = 0.15 * (hi - lo + 1e-9)
    axes[0].set_ylim(min(lo, 0) - pad, max(hi, 0) + pad)
    axes[0].set_ylabel(r"$\det \bar J$" "\n[1/(m s)]")
    axes[0].set_title(r"Monitor: $\det \bar J$ (eq. 13), EOJ 6$\times$3 (eq. 14) "
                      r"$\sigma_{\min}$ and condition number")
    axes[0].legend(loc="upper right", fontsize=7, ncol=min(2 * q + 1, 5))
    axes[1].set_ylabel(r"EOJ $\sigma_{\min}$")
    axes[2].set_ylabel("EOJ cond")
    if has_gram:
        axes[3].set_ylabel("Gramian\n" r"$\lambda_{\min}$")
        axes[3].set_title(f"Empirical observability Gramian, window {ref.gramian_window:g} s "
                          "(at window start)", fontsize=9)
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(t[0], t[-1])
    return fig


def draw_monitor_figure(run_dir, summary: dict) -> Path:
    """Draw ``RUN_DIR/fig_observability.png`` from a run and its monitor.

    Parameters
    ----------
    run_dir : path
        The saved run.
    summary : dict
        What :func:`omniform.observability.monitor.monitor_run_dir` returned for it.
    """
    from ..observability.monitor import load_run

    run_dir = Path(run_dir)
    weak = summary["weak"]
    ref = "true" if "true" in weak else "estimate"
    fig = plot_monitor(load_run(run_dir), summary["results"], weak_fraction=summary["weak_fraction"],
                       weak=weak[ref][0])
    from ..files import save_figure

    path = run_dir / "fig_observability.png"
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
