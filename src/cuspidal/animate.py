"""The seed's video: left the manipulator moving along a transition, right its path on the
configuration-space surface of the section. MP4 (H.264, ffmpeg from ``imageio-ffmpeg``) or GIF."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .design import Design  # noqa: E402
from .plots import draw_manipulator, plain, plot_surface, singular_curves  # noqa: E402
from .torus import branches  # noqa: E402

__all__ = ["animate_transition", "mp4_available"]


def mp4_available() -> bool:
    try:
        import imageio_ffmpeg

        return Path(imageio_ffmpeg.get_ffmpeg_exe()).is_file()
    except Exception:  # noqa: BLE001 - any failure means no MP4
        return False


def _frames(n_path: int, frames: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_path - 1, frames).round().astype(int))


def animate_transition(design: Design, transition, path: Path, frames: int = 90, fps: int = 15,
                       fmt: str = "auto", dpi: int = 80) -> Path:
    """Write the animation of a :class:`~cuspidal.transition.Transition`; returns the file written."""
    if fmt == "auto":
        fmt = "mp4" if mp4_available() else "gif"
    if fmt not in ("mp4", "gif"):
        raise ValueError(f"format must be auto, mp4 or gif, got {fmt!r}")
    path = Path(path).with_suffix("." + fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    # written under a hidden temporary name (suffix kept: the writers pick the format from it)
    # and renamed when whole: an interrupted animation leaves no half file under ``path``
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    rho1 = transition.cusp.rho1
    p = transition.path
    curves = singular_curves(design, rho1, grid=241)
    labels = ["".join("+" if s > 0 else "-" for s in b[1:]) for b in branches(design)]
    bi = labels.index(transition.cusp.branch) if transition.cusp.branch in labels else 0
    track = np.column_stack([p.rho[:, 1], p.rho[:, 2], p.X[:, 2]])

    fig = plt.figure(figsize=(12, 5.5), dpi=dpi)
    a0 = fig.add_subplot(1, 2, 1)
    a1 = fig.add_subplot(1, 2, 2, projection="3d")
    plot_surface(design, rho1, [transition.cusp], None, curves=curves, branch_index=bi, track=track, ax=a1)
    marker, = a1.plot([track[0, 0]], [track[0, 1]], [np.degrees(track[0, 2])], "o", color="orange",
                      mec="k", ms=9)
    idx = _frames(len(p.s), frames)
    # fixed window for the manipulator
    pts = []
    from . import kinematics as kin

    for k in idx:
        pts.append(kin.platform_points(design, p.X[k]))
        pts.append(kin.circles(design, p.rho[k])[0])
    P = np.concatenate(pts + [design.base])
    lo, hi = P.min(0), P.max(0)
    pad = 0.15 * np.max(hi - lo) + 0.1
    writer = None
    images = []
    try:
        for n, k in enumerate(idx):
            a0.cla()
            draw_manipulator(a0, design, p.X[k], p.rho[k],
                             trail=kin.platform_points(design, p.X[: k + 1])[:, 0, :])
            a0.set_xlim(lo[0] - pad, hi[0] + pad)
            a0.set_ylim(lo[1] - pad, hi[1] + pad)
            a0.set_aspect("equal")
            d = p.det_j_dkp[k]
            a0.set_title(f"{plain(design.name)}: s = {p.s[k]:.2f}, rho = ({p.rho[k, 1]:.3f}, {p.rho[k, 2]:.3f}), "
                         f"theta = {np.degrees(p.X[k, 2]):.1f} deg, det J_DKP = {d:.3g}", fontsize=8)
            marker.set_data_3d([track[k, 0]], [track[k, 1]], [np.degrees(track[k, 2])])
            fig.canvas.draw()
            img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
            if fmt == "mp4":
                if writer is None:
                    import imageio_ffmpeg

                    h, w = img.shape[:2]
                    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, codec="libx264",
                                                         pix_fmt_out="yuv420p", macro_block_size=1,
                                                         quality=7, ffmpeg_log_level="error")
                    writer.send(None)
                writer.send(img.tobytes())
            else:
                from PIL import Image

                images.append(Image.fromarray(img).quantize(colors=128))
        if fmt == "gif" and images:
            images[0].save(tmp, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        if writer is not None:
            writer.close()
            writer = None
        os.replace(tmp, path)
    except BaseException:
        if writer is not None:
            try:
                writer.close()
            except Exception:  # noqa: BLE001 - ffmpeg already gone (interrupted with us)
                pass
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    finally:
        plt.close(fig)
    return path
