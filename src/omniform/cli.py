"""The ``omniform`` command line: load a scenario, run, save, draw, print a summary."""

from __future__ import annotations

import datetime as _dt
import json
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from .scenarios import ScenarioError, load_scenario

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Vision-based localization and control of leader-follower formations "
    "(Mariottini et al., IEEE T-RO 2009).",
)

#: Exit codes shared by every command.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BAD_INPUT = 0, 1, 2, 3

console = Console(stderr=True)
out_console = Console()
if not out_console.is_terminal:
    out_console.width = 110


def _fail(message: str, code: int = EXIT_BAD_INPUT):
    console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _progress(quiet: bool):
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=quiet,
        transient=True,
    )


def print_segments(summary: dict, title: str) -> None:
    """Print the per-tract table of a run's summary."""
    table = Table(title=title)
    for col in ("tract [s]", "kind", "RMS ρ−ρ̂ [m]", "RMS ρ−ρ_des [m]", "NEES in band",
                "NEES above", "median |det J̄|"):
        table.add_column(col, justify="right")
    for s in summary["segments"]:
        table.add_row(
            f"{s['t0']:.1f}–{s['t1']:.1f}",
            s["kind"],
            f"{s['rho_error_rms']:.4f}",
            f"{s['formation_error_rms']:.4f}",
            f"{100 * s['nees_in_band']:.0f} %",
            f"{100 * s['nees_above_band']:.0f} %",
            f"{s['det_j_median_abs']:.3f}",
        )
    out_console.print(table)
    lo, hi = summary["nees_band"]
    out_console.print(
        f"NEES band (95 %, N = {summary['trials']}, 3q = {3 * summary['followers']}): "
        f"[{lo:.2f}, {hi:.2f}]"
    )


def _default_out(scenario: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{scenario}-{stamp}"


def _prepare_out(out: Path, overwrite: bool) -> Path:
    if out.exists() and any(out.iterdir()) and not overwrite:
        _fail(f"output directory {out} exists and is not empty; pass --overwrite or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    return out


@app.command()
def simulate(
    scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in scenario name or path to a YAML file"),
    trials: Optional[int] = typer.Option(None, "--trials", "-n", min=1, help="Monte Carlo trials (default: the scenario's)"),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="root seed (default: the scenario's)"),
    trial: list[int] = typer.Option([], "--trial", min=0, help="run only this trial of the seed, e.g. to replay it alone (repeatable)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="output directory (default runs/<scenario>-<timestamp>)"),
    set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="allow writing into a non-empty --out"),
    no_figures: bool = typer.Option(False, "--no-figures", help="skip drawing the figures"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON instead of a table"),
    log: bool = typer.Option(True, "--log/--no-log", help="write DIR/log.mcap (MCAP, opens in Foxglove) for trial 0"),
    log_trials: Optional[str] = typer.Option(None, "--log-trials", help="trials to log, e.g. 0,3 or 0-4 (default 0)"),
):
    """Run the closed loop of a scenario (default: the paper's simulation, Sec. V-A / Fig. 4)."""
    from .plots import draw_run_figures
    from .simulation import simulate as run_simulation

    try:
        sc = load_scenario(scenario, set_)
    except ScenarioError as exc:
        _fail(str(exc))
    out = _prepare_out(out or _default_out(sc.name), overwrite)
    t0 = time.perf_counter()
    with _progress(quiet or as_json) as prog:
        task = prog.add_task(f"simulating {sc.name}", total=sc.steps)
        try:
            result = run_simulation(
                sc, trials=trials, seed=seed, trial_indices=trial or None,
                progress=lambda k, K: prog.update(task, completed=k),
            )
        except ValueError as exc:
            _fail(str(exc))
    wall = time.perf_counter() - t0
    result.save(out)
    if not no_figures:
        draw_run_figures(result, out)
    # the observability monitor along the run: observability.{npz,json}, fig_observability.png
    from .observability.monitor import monitor_run_dir

    monitor_run_dir(out, figure=not no_figures)
    if log:
        from .io.cli import write_logs_for_run

        write_logs_for_run(result, out, log_trials, quiet or as_json)
    summary = result.summary()
    if as_json:
        out_console.print_json(json.dumps({**summary, "out": str(out), "wall_time_s": wall}))
    elif not quiet:
        print_segments(summary, f"{sc.name}: {result.trials} trials, {result.q} followers, {wall:.2f} s")
        out_console.print(f"results in {out}")


@app.command()
def plot(
    run_dir: Path = typer.Argument(..., help="directory written by `omniform simulate`"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
):
    """Redraw a run's figures from its saved results alone."""
    from .plots import draw_run_figures
    from .simulation import SimulationResult

    try:
        result = SimulationResult.load(run_dir)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        _fail(str(exc))
    paths = draw_run_figures(result, run_dir)
    if not quiet:
        for p in paths:
            out_console.print(str(p))


def _register_extensions() -> None:
    """Add the commands that live beside their subsystems."""
    from .campaigns.cli import register as register_campaign
    from .io.cli import register as register_io
    from .observability.cli import register as register_observability

    for register in (register_observability, register_io, register_campaign):
        register(app)


_register_extensions()


def main() -> None:
    """Entry point of the ``omniform`` console script."""
    app()


if __name__ == "__main__":
    sys.exit(main())
