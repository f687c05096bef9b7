"""The ``omniform`` command line: load a scenario, run, save, draw, print a summary.

Shared helpers (messages, exit codes, progress, tables, output directories) live in
:mod:`omniform.cli.common`; the commands beside their subsystems register themselves here.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from ..scenarios import ScenarioError, load_scenario
from .common import (
    EXIT_BAD_INPUT,
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    console,
    default_out,
    fail,
    out_console,
    prepare_out,
    print_json,
    print_segments,
    progress,
    say,
)

__all__ = ["app", "main", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_BAD_INPUT",
           "EXIT_INTERRUPTED", "console", "out_console", "print_segments"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Vision-based localization and control of leader-follower formations "
    "(Mariottini et al., IEEE T-RO 2009).",
)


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
    from ..plots import draw_run_figures
    from ..simulation import simulate as run_simulation

    try:
        sc = load_scenario(scenario, set_)
    except ScenarioError as exc:
        fail(str(exc))
    out = prepare_out(out or default_out(sc.name), overwrite)
    t0 = time.perf_counter()
    with progress(quiet or as_json) as prog:
        task = prog.add_task(f"simulating {sc.name}", total=sc.steps)
        try:
            result = run_simulation(
                sc, trials=trials, seed=seed, trial_indices=trial or None,
                progress=lambda k, K: prog.update(task, completed=k),
            )
        except ValueError as exc:
            fail(str(exc))
    wall = time.perf_counter() - t0
    result.save(out)
    if not no_figures:
        draw_run_figures(result, out)
    # the observability monitor along the run: observability.{npz,json}, fig_observability.png
    from ..observability.monitor import monitor_run_dir

    monitor_run_dir(out, figure=not no_figures)
    if log:
        from ..io.cli import write_logs_for_run

        write_logs_for_run(result, out, log_trials, quiet or as_json)
    summary = result.summary()
    if as_json:
        print_json({**summary, "out": str(out), "wall_time_s": wall})
    elif not quiet:
        print_segments(summary, f"{sc.name}: {result.trials} trials, {result.q} followers, {wall:.2f} s")
        say(f"results in {out}")


@app.command()
def plot(
    run_dir: Path = typer.Argument(..., help="directory written by `omniform simulate`"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
):
    """Redraw a run's figures from its saved results alone."""
    from ..plots import draw_run_figures
    from ..simulation import SimulationResult

    try:
        result = SimulationResult.load(run_dir)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        fail(str(exc))
    paths = draw_run_figures(result, run_dir)
    if not quiet:
        for p in paths:
            say(str(p))


def _register_extensions() -> None:
    """Add the commands that live beside their subsystems."""
    from ..campaigns.cli import register as register_campaign
    from ..comparison.cli import register as register_compare
    from ..io.cli import register as register_io
    from ..observability.cli import register as register_observability

    for register in (register_observability, register_io, register_campaign, register_compare):
        register(app)


_register_extensions()


def main() -> None:
    """Entry point of the ``omniform`` console script."""
    app()

