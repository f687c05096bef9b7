"""Animation of a saved run: the formation moving, with the leader's uncertainty about it.

Two panels, drawn from a :class:`~omniform.simulation.SimulationResult` alone:

* left, the whole run: the leader's path coloured by the observability index ``|det J_bar|``
  (eq. 13; mean over followers, true state) — dark where the range is not observable — the
  followers' paths and a box around the formation;
* right, a window that follows the leader: the robots (triangles), their markers ``P`` (dots),
  the estimated marker positions (``+``) with their 95 % uncertainty ellipses, and short trails.

The ellipse of follower ``i`` is ``R(theta_L) J P_{rho psi} J^T R(theta_L)^T`` (see
:func:`omniform.geometry.marker_in_world`), placed with the leader's true pose.

Video is MP4 (H.264) through the ffmpeg binary shipped by ``imageio-ffmpeg``; where that is not
available, an animated GIF through Pillow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.patches import Ellipse, Polygon, Rectangle  # noqa: E402

from ..geometry import ellipse_axes, marker_in_world, marker_position  # noqa: E402
from .colours import FOLLOWER_COLOURS, LEADER_COLOUR  # noqa: E402

__all__ = ["AnimationInfo", "animate", "save_frame", "frame_indices", "mp4_available", "ELLIPSE_SCALE"]

#: Ellipses bound the 95 % region of a 2-D Gaussian: sqrt(chi2_2(0.95)).
ELLIPSE_SCALE = math.sqrt(-2.0 * math.log(0.05))
#: Colour scale of |det J_bar|, 1/(m s).
DETJ_RANGE = (1e-2, 3.0)
TRAIL_S = 3.0
FIGSIZE = (12.8, 5.6)


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`animate` wrote.

    Attributes
    ----------
    path : Path
    format : str
        ``"mp4"`` or ``"gif"``.
    frames : int
    fps : float
        Frames per second of the video.
    speed : float
        Simulated seconds per second of video.
    """

    path: Path
    format: str
    frames: int
    fps: float
    speed: float


def mp4_available() -> bool:
    """Whether an ffmpeg binary from ``imageio-ffmpeg`` can be used."""
    try:
        import imageio_ffmpeg

        return Path(imageio_ffmpeg.get_ffmpeg_exe()).is_file()
    except Exception:  # noqa: BLE001 - missing package, missing binary or unsupported platform
        return False


def frame_indices(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Sample indices shown at ``fps`` frames per second of video and ``speed`` s of run per s.

    The last sample is always shown.
    """
    if fps <= 0 or speed <= 0:
        raise ValueError(f"fps and speed must be > 0, got fps={fps}, speed={speed}")
    t = np.asarray(t, dtype=float)
    times = np.arange(t[0], t[-1], speed / fps)
    idx = np.searchsorted(t, times - 1e-9)
    idx = np.unique(np.append(np.clip(idx, 0, t.size - 1), t.size - 1))
    return idx


def _triangle(pose, size):
    pts = np.array([[1.0, 0.0], [-0.6, 0.55], [-0.6, -0.55]]) * size
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return pts @ np.array([[c, s], [-s, c]]) + pose[:2]


class _Scene:
    """The artists of one animation and how each frame moves them."""

    def __init__(self, result, trial: int, dpi: float):
        pos = np.flatnonzero(np.asarray(result.trial_indices) == trial)
        if pos.size == 0:
            raise ValueError(f"trial {trial} is not in this run (trials {list(map(int, result.trial_indices))})")
        i = int(pos[0])
        self.t = result.t
        self.dt = result.dt
        self.L = result.leader_pose[i]
        self.F = result.follower_pose[i]
        self.q = self.F.shape[1]
        self.M = marker_position(self.F, result.d)
        self.p_est, cov = marker_in_world(self.L, result.s_est[i], result.P[i])
        self.major, self.minor, self.angle = ellipse_axes(cov, ELLIPSE_SCALE)
        self.detj = np.abs(result.det_j[i]).mean(axis=-1)
        self.segments = result.segments()
        rho = result.s_true[i][..., 0]
        self.half = float(min(max(1.25 * np.nanmax(rho) + 0.15, 0.5), 3.0))
        self.size = 0.12 * self.half

        self.fig, (self.ax0, self.ax1) = plt.subplots(
            1, 2, figsize=FIGSIZE, dpi=dpi, gridspec_kw={"width_ratios": [1.35, 1]})
        self._overview()
        self._zoom()
        self.fig.tight_layout()

    def _colour(self, j):
        return FOLLOWER_COLOURS[j % len(FOLLOWER_COLOURS)]

    def _overview(self):
        ax, L = self.ax0, self.L
        pts = L[:, None, :2]
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        norm = LogNorm(*DETJ_RANGE)
        self.path = LineCollection(segs, cmap="viridis", norm=norm, lw=3.0, zorder=2)
        self.path.set_array(np.clip(self.detj[:-1], *DETJ_RANGE))
        ax.add_collection(self.path)
        for j in range(self.q):
            ax.plot(self.F[:, j, 0], self.F[:, j, 1], color=self._colour(j), lw=0.6, alpha=0.5, zorder=1)
        cb = self.fig.colorbar(self.path, ax=ax, fraction=0.04, pad=0.02)
        cb.set_label(r"observability $|\det \bar J|$ [1/(m s)]")
        self.box = Rectangle((0, 0), 2 * self.half, 2 * self.half, fill=False, ec="k", lw=0.8, zorder=4)
        ax.add_patch(self.box)
        self.leader_dot = ax.plot([], [], "o", color=LEADER_COLOUR, ms=5, zorder=5)[0]
        xy = np.concatenate([L[:, :2], self.F[..., :2].reshape(-1, 2)])
        lo, hi = xy.min(0) - self.half, xy.max(0) + self.half
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        ax.set_title("leader path coloured by observability")

    def _zoom(self):
        ax = self.ax1
        self.leader_tri = Polygon(np.zeros((3, 2)), closed=True, fc=LEADER_COLOUR, ec="k", lw=0.6, zorder=5)
        ax.add_patch(self.leader_tri)
        self.tri, self.ell, self.mark, self.est, self.trail, self.link = [], [], [], [], [], []
        for j in range(self.q):
            c = self._colour(j)
            self.trail.append(ax.plot([], [], color=c, lw=0.8, alpha=0.6, zorder=2)[0])
            self.link.append(ax.plot([], [], color="0.6", lw=0.6, ls=":", zorder=2)[0])
            tri = Polygon(np.zeros((3, 2)), closed=True, fc=c, ec="k", lw=0.6, zorder=5)
            ax.add_patch(tri)
            self.tri.append(tri)
            e = Ellipse((0, 0), 0, 0, angle=0, fc=c, ec=c, alpha=0.25, lw=1.2, zorder=3)
            ax.add_patch(e)
            self.ell.append(e)
            self.mark.append(ax.plot([], [], "o", color=c, ms=4, mec="k", mew=0.5, zorder=6,
                                     label="follower markers P" if j == 0 else None)[0])
            self.est.append(ax.plot([], [], "+", color="k", ms=9, mew=1.4, zorder=7,
                                    label="estimate of P, 95 % ellipse" if j == 0 else None)[0])
        self.leader_trail = ax.plot([], [], color=LEADER_COLOUR, lw=0.8, alpha=0.6, zorder=2)[0]
        ax.set_aspect("equal")
        ax.set_xlim(-self.half, self.half)
        ax.set_ylim(-self.half, self.half)
        ax.set_xlabel(r"$x - x_L$ [m]")
        ax.set_ylabel(r"$y - y_L$ [m]")
        ax.set_title(f"formation around the leader (window {2 * self.half:.1f} m)")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        self.text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", fontsize=9,
                            family="monospace", bbox=dict(fc="white", ec="0.7", alpha=0.85))

    def _kind(self, t):
        for seg in self.segments:
            if t <= seg["t1"] + 1e-9:
                return seg["kind"]
        return self.segments[-1]["kind"] if self.segments else ""

    def animated(self):
        """The artists that change from frame to frame."""
        return [self.leader_dot, self.box, self.leader_tri, self.leader_trail, *self.tri, *self.trail,
                *self.mark, *self.est, *self.link, *self.ell, self.text]

    def update(self, k: int):
        L, F, t = self.L, self.F, self.t
        o = L[k, :2]
        k0 = max(0, k - int(round(TRAIL_S / self.dt)))
        self.leader_dot.set_data([L[k, 0]], [L[k, 1]])
        self.box.set_xy((L[k, 0] - self.half, L[k, 1] - self.half))
        pose = L[k].copy()
        pose[:2] = 0.0
        self.leader_tri.set_xy(_triangle(pose, self.size))
        self.leader_trail.set_data(L[k0:k + 1, 0] - o[0], L[k0:k + 1, 1] - o[1])
        for j in range(self.q):
            pose = F[k, j].copy()
            pose[:2] -= o
            self.tri[j].set_xy(_triangle(pose, self.size))
            self.trail[j].set_data(F[k0:k + 1, j, 0] - o[0], F[k0:k + 1, j, 1] - o[1])
            m, e_ = self.M[k, j] - o, self.p_est[k, j] - o
            self.mark[j].set_data([m[0]], [m[1]])
            self.est[j].set_data([e_[0]], [e_[1]])
            self.link[j].set_data([0.0, e_[0]], [0.0, e_[1]])
            e = self.ell[j]
            e.set_center(e_)
            e.width, e.height = 2 * self.major[k, j], 2 * self.minor[k, j]
            e.angle = math.degrees(self.angle[k, j])
        err = np.hypot(*(self.p_est[k] - self.M[k]).T)
        self.text.set_text(
            f"t = {t[k]:6.2f} s   leader {self._kind(t[k])}\n"
            f"|det J| = {self.detj[k]:.3f} 1/(m s)\n"
            + "\n".join(f"F{j + 1}: |P - P_hat| = {100 * err[j]:5.1f} cm" for j in range(self.q))
        )

    def start_blit(self):
        """Draw the static background once; :meth:`rgb_blit` then redraws only what moves."""
        for a in self.animated():
            a.set_animated(True)
        self.fig.canvas.draw()
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def rgb_blit(self) -> np.ndarray:
        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        for a in self.animated():
            a.axes.draw_artist(a)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def rgb(self) -> np.ndarray:
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def save_frame(result, t: float, path, trial: int = 0, dpi: float = 100) -> Path:
    """Draw the animation's frame nearest to time ``t`` (s) as a PNG."""
    scene = _Scene(result, trial, dpi)
    try:
        k = int(np.argmin(np.abs(result.t - t)))
        scene.update(k)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        from ..files import save_figure

        save_figure(scene.fig, path, dpi=dpi)
    finally:
        plt.close(scene.fig)
    return path


def animate(result, path, trial: int = 0, fps: float = 15.0, speed: float = 2.0, fmt: str = "auto",
            progress: Callable[[int, int], None] | None = None, dpi: float | None = None) -> AnimationInfo:
    """Write an animation of one trial of a run.

    Parameters
    ----------
    result : SimulationResult
    path : path-like
        Output file; its suffix is replaced by the format's (``.mp4`` or ``.gif``).
    trial : int
        Trial number as run.
    fps : float
        Frames per second of the video.
    speed : float
        Seconds of the run per second of video (2: a 40 s run lasts 20 s).
    fmt : {"auto", "mp4", "gif"}
        ``"auto"``: MP4 where an encoder is available, else GIF.
    progress : callable, optional
        Called as ``progress(frame, frames)``.
    dpi : float, optional
        Resolution; default 100 for MP4 (1280x560 px) and 50 for GIF.

    Returns
    -------
    AnimationInfo
    """
    if fmt == "auto":
        fmt = "mp4" if mp4_available() else "gif"
    if fmt not in ("mp4", "gif"):
        raise ValueError(f"format must be auto, mp4 or gif, got {fmt!r}")
    if fmt == "mp4" and not mp4_available():
        raise ValueError("MP4 needs the 'video' extra (imageio-ffmpeg): pip install 'omniform[video]'; or use --format gif")
    path = Path(path).with_suffix("." + fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx = frame_indices(result.t, fps, speed)
    scene = _Scene(result, trial, dpi or (100 if fmt == "mp4" else 50))
    from ..files import guard, temporary_name

    guard(path)
    tmp = temporary_name(path)
    try:
        if fmt == "mp4":
            import imageio_ffmpeg

            scene.start_blit()
            scene.update(int(idx[0]))
            first = scene.rgb_blit()
            h, w = first.shape[:2]
            writer = imageio_ffmpeg.write_frames(
                str(tmp), (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                macro_block_size=1, quality=7, ffmpeg_log_level="error",
            )
            writer.send(None)
            try:
                for n, k in enumerate(idx):
                    if n:
                        scene.update(int(k))
                    writer.send((first if n == 0 else scene.rgb_blit()).tobytes())
                    if progress is not None:
                        progress(n + 1, idx.size)
            finally:
                writer.close()
        else:
            from PIL import Image

            frames = []
            scene.start_blit()
            for n, k in enumerate(idx):
                scene.update(int(k))
                frames.append(Image.fromarray(scene.rgb_blit()).quantize(colors=128, method=Image.Quantize.MEDIANCUT))
                if progress is not None:
                    progress(n + 1, idx.size)
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(round(1000 / fps)), loop=0)
        tmp.replace(path)
    finally:
        plt.close(scene.fig)
        if tmp.exists():
            tmp.unlink()
    return AnimationInfo(path=path, format=fmt, frames=int(idx.size), fps=float(fps), speed=float(speed))
