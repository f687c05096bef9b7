"""Figures of ``omniform compare`` and the bound under the range error of a run."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .colours import follower_colour  # noqa: E402

__all__ = ["fig_compare_nees", "fig_compare_rms_pcrb", "fig_rms_pcrb"]


def _shade(ax, tracts):
    for seg in tracts:
        if seg["kind"] == "straight":
            ax.axvspan(seg["t0"], seg["t1"], color="0.92", zorder=0)


def fig_compare_nees(result, tracts):
    """Trial-averaged NEES of every estimator with the two-sided 95 % band (log scale)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    _shade(ax, tracts)
    t = result.series["t"]
    for i, kind in enumerate(result.meta["estimators"]):
        ax.semilogy(t, result.series[kind]["nees"], color=follower_colour(i), lw=1, label=kind)
    lo, hi = result.meta["nees_band"]
    ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label=f"95 % band [{lo:.2f}, {hi:.2f}]")
    top = max(np.nanmax(result.series[k]["nees"]) for k in result.meta["estimators"])
    if top > 1e3:  # a transient spike would flatten every other curve: clip and say so
        ax.set_ylim(top=1e3)
        ax.text(0.01, 0.97, f"clipped at 1e3 (max {top:.2g})", transform=ax.transAxes, fontsize=8, va="top")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"average NEES (N = {result.meta['trials']}, 3q = {3 * result.meta['followers']})")
    ax.set_title("NEES of each estimator (straight tracts shaded)")
    ax.legend(fontsize=8, ncol=3)
    return fig


def fig_compare_rms_pcrb(result, tracts):
    """RMS range error of each estimator (solid) over the root of its PCRB (dashed)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    _shade(ax, tracts)
    t = result.series["t"]
    for i, kind in enumerate(result.meta["estimators"]):
        s = result.series[kind]
        ax.semilogy(t, s["rho_rms"], color=follower_colour(i), lw=1, label=f"{kind} RMS ρ−ρ̂")
        ax.semilogy(t, s["rho_bound"], color=follower_colour(i), lw=1, ls="--")
    ax.plot([], [], color="k", ls="--", label="√PCRB of ρ (dashed)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("range error [m]")
    ax.set_title("RMS range error against the posterior Cramér–Rao bound")
    ax.legend(fontsize=8, ncol=3)
    return fig


def fig_rms_pcrb(result):
    """RMS range error of a run with the root of the PCRB of ``rho`` drawn under it."""
    from ..estimation.consistency import estimation_error

    fig, ax = plt.subplots(figsize=(8, 3.6))
    _shade(ax, result.segments())
    if getattr(result, "rho_rms", None) is not None:
        rms = result.rho_rms
    else:
        rms = np.sqrt(np.mean(estimation_error(result.s_true, result.s_est)[..., 0] ** 2, axis=0))
    n = int(getattr(result, "nees_trials", None) or result.trials)
    for i in range(result.q):
        ax.semilogy(result.t, rms[:, i], color=follower_colour(i), lw=1,
                    label=f"follower {i + 1}: RMS ρ−ρ̂")
        ax.semilogy(result.t, np.sqrt(result.pcrb[:, i, 0, 0]), color=follower_colour(i), lw=1, ls="--",
                    label=f"follower {i + 1}: √PCRB")
    kind = result.scenario.get("estimator", {}).get("kind", "ekf")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("range error [m]")
    ax.set_title(f"RMS range error over {n} trials ({kind}) and the bound")
    ax.legend(fontsize=8, ncol=2)
    return fig
