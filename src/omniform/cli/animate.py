"""``omniform animate RUN_DIR``: a saved run as a video or a still frame (:mod:`omniform.plots.animation`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.text import Text

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add ``animate`` to ``app``."""
    from .common import fail, load_run, print_json, progress, say

    @app.command("animate")
    def animate_cmd(
        run_dir: Path = typer.Argument(..., help="directory written by `omniform simulate`"),
        trial: int = typer.Option(0, "--trial", "-t", min=0, help="trial to show"),
        fps: float = typer.Option(15.0, "--fps", min=1.0, max=60.0, help="frames per second of video"),
        speed: float = typer.Option(2.0, "--speed", min=0.05, help="seconds of run per second of video"),
        fmt: str = typer.Option("auto", "--format", "-f", help="auto (MP4 if an encoder is available, else GIF), mp4 or gif"),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="output file (default RUN_DIR/animation.mp4 or .gif)"),
        still: Optional[float] = typer.Option(None, "--still", help="write only the frame at this time (s) as a PNG"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing --out file outside a "
                                       "run's directory (in one, only a file omniform wrote is replaced)"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print what was written as JSON"),
    ):
        """Animate a saved run: robots, markers, 95 % ellipses of the estimates, observability-coloured path."""
        from ..plots.animation import animate, save_frame

        result = load_run(run_dir)
        if fmt not in ("auto", "mp4", "gif"):
            fail(f"--format must be auto, mp4 or gif, got {fmt!r}")
        from ..files import FileError, output_file
        from ..plots.animation import mp4_available

        if still is not None:
            target = out or run_dir / f"frame-{still:g}s.png"
        else:
            chosen = ("mp4" if mp4_available() else "gif") if fmt == "auto" else fmt
            target = Path(out or run_dir / "animation.mp4").with_suffix("." + chosen)
        t0 = time.perf_counter()
        try:
            # in a run's directory only a file omniform wrote is replaced; elsewhere an existing
            # file is refused
            with output_file(target, "animate", overwrite=overwrite):
                if still is not None:
                    path = save_frame(result, still, target, trial=trial)
                    info = {"path": str(path), "format": "png", "frames": 1}
                else:
                    with progress(quiet or as_json) as prog:
                        task = prog.add_task("animating", total=None)
                        a = animate(result, target, trial=trial, fps=fps, speed=speed, fmt=fmt,
                                    progress=lambda n, N: prog.update(task, completed=n, total=N))
                    info = {"path": str(a.path), "format": a.format, "frames": a.frames, "fps": a.fps,
                            "speed": a.speed}
        except KeyboardInterrupt:
            from .common import EXIT_INTERRUPTED, console

            console.print(Text(f"interrupted: {target} was not written (nothing half-written is "
                               "left)"), highlight=False, soft_wrap=True)
            raise typer.Exit(EXIT_INTERRUPTED)
        except (FileError, ValueError) as exc:
            fail(str(exc))
        info["wall_time_s"] = time.perf_counter() - t0
        if as_json:
            print_json(info)
        elif not quiet:
            say(f"{info['path']} ({info['format']}, {info['frames']} frame(s), {info['wall_time_s']:.1f} s)")

