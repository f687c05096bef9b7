"""The figures of Sec. V-A (Fig. 4) from a :class:`~omniform.simulation.SimulationResult`."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from .colours import LEADER_COLOUR, follower_colour  # noqa: E402

__all__ = ["draw_run_figures", "fig_trajectories", "fig_nees", "fig_det_j", "fig_range_error", "shade_straight"]


def shade_straight(ax, result, label=True):
    """Shade the leader's straight tracts (where the state is not observable)."""
    first = True
    for seg in result.segments():
        if seg["kind"] == "straight":
            ax.axvspan(seg["t0"], seg["t1"], color="0.85", zorder=0,
                       label="leader straight" if (first and label) else None)
            first = False


def _robot_triangle(x, y, th, size):
    pts = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5]]) * size
    c, s = np.cos(th), np.sin(th)
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + np.array([x, y])


def fig_trajectories(result, trial=0, every=2.0, ax=None):
    """Fig. 4(a): paths of the leader and followers, robots drawn every ``every`` seconds."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 6))
    t = result.t
    L = result.leader_pose[trial]
    F = result.follower_pose[trial]
    ax.plot(L[:, 0], L[:, 1], color=LEADER_COLOUR, lw=1.5, label="leader")
    for i in range(result.q):
        ax.plot(F[:, i, 0], F[:, i, 1], color=follower_colour(i), lw=1.0, label=f"follower {i + 1}")
    step = max(1, int(round(every / result.dt)))
    size = 0.06
    for k in range(0, t.size, step):
        ax.add_patch(Polygon(_robot_triangle(*L[k], size), closed=True, fc=LEADER_COLOUR, ec="k", lw=0.4, alpha=0.8))
        for i in range(result.q):
            ax.add_patch(Polygon(_robot_triangle(*F[k, i], size), closed=True, fc=follower_colour(i), ec="k", lw=0.4, alpha=0.8))
    ax.plot(*L[0, :2], "k.", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Trajectories (trial {trial}; robots every {every:g} s)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return fig or ax.figure


def fig_nees(result, ax=None):
    """Fig. 4(b): average NEES over the trials with its two-sided 95 % band."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
    lo, hi = result.nees_band
    shade_straight(ax, result)
    ax.semilogy(result.t, result.nees, color="k", lw=1.0, label=f"NEES (N = {result.nees_trials or result.trials})")
    ax.axhline(lo, color="tab:red", ls="--", lw=1.0, label=f"95 % band [{lo:.2f}, {hi:.2f}]")
    ax.axhline(hi, color="tab:red", ls="--", lw=1.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("average NEES")
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_title("Consistency of the EKF")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return fig or ax.figure


def fig_det_j(result, follower=0, trial=0, ax=None):
    """Fig. 4(c): ``det J_bar`` of one follower along the run (true and estimated state)."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
    shade_straight(ax, result)
    ax.plot(result.t, result.det_j[trial, :, follower], color="k", lw=1.0, label="true state")
    ax.plot(result.t, result.det_j_est[trial, :, follower], color="tab:orange", lw=0.8, alpha=0.8,
            label="estimated state")
    ax.axhline(0.0, color="0.4", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\det \bar J$ [1/(m s)]")
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_title(f"Observability index, follower {follower + 1} (trial {trial})")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return fig or ax.figure


def fig_range_error(result, follower=0, trial=0, kind="estimate", ax=None):
    """Fig. 7(a) ``rho - rho_hat`` (``kind="estimate"``) or Fig. 7(b) ``rho_des - rho_hat``
    (``kind="formation"``) along the run, with the EKF's 3-sigma bound for the former."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 3.2))
    shade_straight(ax, result)
    rho_hat = result.s_est[trial, :, follower, 0]
    if kind == "estimate":
        err = result.s_true[trial, :, follower, 0] - rho_hat
        sig = 3 * np.sqrt(result.P[trial, :, follower, 0, 0])
        ax.fill_between(result.t, -sig, sig, color="tab:blue", alpha=0.15, label=r"$\pm 3\sigma$ (EKF)")
        ax.plot(result.t, err, color="k", lw=1.0, label=r"$\rho - \hat\rho$")
        ax.set_title(f"Range estimation error, follower {follower + 1}")
    else:
        err = result.s_r_des[follower, 0] - rho_hat
        ax.plot(result.t, err, color="k", lw=1.0, label=r"$\rho^{des} - \hat\rho$")
        ax.set_title(f"Formation error on the estimate, follower {follower + 1}")
    ax.axhline(0.0, color="0.4", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.set_xlim(result.t[0], result.t[-1])
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return fig or ax.figure


FIGURE_SETS = {
    "fig4": (
        ("fig4a_trajectories.png", fig_trajectories),
        ("fig4b_nees.png", fig_nees),
        ("fig4c_det_j.png", fig_det_j),
    ),
    "fig6-7": (
        ("fig6a_trajectory.png", fig_trajectories),
        ("fig7a_rho_error.png", lambda r: fig_range_error(r, kind="estimate")),
        ("fig7b_formation_error.png", lambda r: fig_range_error(r, kind="formation")),
        ("fig7c_det_j.png", fig_det_j),
        ("fig_nees.png", fig_nees),
    ),
}


def draw_run_figures(result, out_dir) -> list[Path]:
    """Write the scenario's figure set: ``fig4a_trajectories.png``, ``fig4b_nees.png``,
    ``fig4c_det_j.png`` (Sec. V-A) or ``fig6a_trajectory.png``, ``fig7a_rho_error.png``,
    ``fig7b_formation_error.png``, ``fig7c_det_j.png`` (Sec. V-B); plus ``fig_rms_pcrb.png``
    (RMS range error over the posterior Cramér-Rao bound) when the run has the bound, and
    ``fig_frames.png`` when it kept camera frames."""
    from ..files import OutputDir

    with OutputDir(out_dir, extend=True, command="figures"):  # or the command's, inside one
        return _draw_run_figures(result, out_dir)


def _draw_run_figures(result, out_dir) -> list[Path]:
    from ..files import save_figure

    out = Path(out_dir)
    paths = []
    figure_set = result.scenario.get("figure_set", "fig4")
    for name, maker in FIGURE_SETS[figure_set]:
        fig = maker(result)
        fig.tight_layout()
        path = out / name
        save_figure(fig, path, dpi=120)
        plt.close(fig)
        paths.append(path)
    if getattr(result, "pcrb", None) is not None:
        from .compare import fig_rms_pcrb

        fig = fig_rms_pcrb(result)
        fig.tight_layout()
        path = out / "fig_rms_pcrb.png"
        save_figure(fig, path, dpi=120)
        plt.close(fig)
        paths.append(path)
    if result.frames:
        from .frames import fig_frames

        fig = fig_frames(result)
        path = out / "fig_frames.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
