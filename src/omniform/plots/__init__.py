"""Figures drawn from saved results only (never from a live simulation)."""

from .figures import draw_run_figures, fig_trajectories, fig_nees, fig_det_j

__all__ = ["draw_run_figures", "fig_trajectories", "fig_nees", "fig_det_j"]
