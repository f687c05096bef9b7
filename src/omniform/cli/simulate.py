"""``omniform simulate`` and ``omniform plot``: the closed loop of a scenario, saved, drawn and
summarised, and a saved run's figures redrawn (:mod:`omniform.simulation`, :mod:`omniform.plots`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..arguments import MAX_SEED, MAX_TRIAL
from ..scenarios import ScenarioError, load_scenario
from .common import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    console,
    default_out,
    fail,
    interrupted,
    load_run,
    parse_trials,
    print_json,
    print_segments,
    progress,
    quiet_compile_notes,
    say,
    warn,
)

__all__ = ["register", "write_logs_for_run"]


def register(app: typer.Typer) -> None:
    """Add ``simulate`` and ``plot`` to ``app``."""
    app.command()(simulate)
    app.command()(plot)


def simulate(
    scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in scenario name or path to a YAML file"),
    trials: Optional[int] = typer.Option(None, "--trials", "-n", min=1, max=MAX_TRIAL + 1, help="Monte Carlo trials (default: the scenario's)"),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, max=MAX_SEED, help="root seed (default: the scenario's)"),
    trial: list[int] = typer.Option([], "--trial", min=0, max=MAX_TRIAL, help="run only this trial of the seed, e.g. to replay it alone (repeatable)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="output directory (default runs/<scenario>-<timestamp>)"),
    set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier run in --out (only the files it wrote)"),
    no_figures: bool = typer.Option(False, "--no-figures", help="skip drawing the figures"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON instead of a table"),
    log: Optional[bool] = typer.Option(None, "--log/--no-log", help="write the log of the first trial run (default: "
                                       "yes; an MCAP or ROS 2 log without the 'logs' extra is skipped with a note)"),
    log_trials: Optional[str] = typer.Option(None, "--log-trials", help="trials to log, e.g. 0,3 or 0-4 (default: the first trial run)"),
    log_format: str = typer.Option("mcap", "--log-format", help="mcap (Foxglove, JSON), ros2 (ROS 2 bag: "
                                   "the rosbag2 directory DIR/log.ros2, CDR) or csv"),
    log_image_every: float = typer.Option(1.0, "--log-image-every", min=0.0, help="seconds between the camera "
                                          "frames logged by a vision run (0: only the frames the run kept)"),
    keep: str = typer.Option("decimated", "--keep", help="arrays to keep: decimated (the logged trials at every "
                             "sample, all trials every 0.1 s), full, or summaries"),
):
    """Run the closed loop of a scenario (default: the paper's simulation, Sec. V-A / Fig. 4).

    Every input is checked before --out is touched. A run whose estimates become non-finite is
    saved, flagged in summary.json (health.diverged) and exits with code 1.
    """
    quiet_compile_notes(quiet)
    from ..files import FileError, OutputDir, describe_os_error
    from ..io import LOG_FORMATS, log_format_missing
    from ..scenarios.limits import check_run_size, simulate_bytes
    from ..simulation.result import KEEP_MODES

    if keep not in KEEP_MODES:
        fail(f"--keep must be one of {', '.join(KEEP_MODES)}, got {keep!r}")
    if log_format not in LOG_FORMATS:
        fail(f"--log-format must be one of {', '.join(LOG_FORMATS)}, got {log_format!r}")
    skipped_log = None
    if log is not False:
        why = log_format_missing(log_format)
        if why and log:  # asked for explicitly: refused before anything runs
            fail(why, EXIT_FAILURE)
        if why:  # the default log of a core install: skipped, and said so
            skipped_log, log = why, False
    log = log is not False
    try:
        sc = load_scenario(scenario, set_)
        n = len(trial) if trial else (trials or sc.trials)
        check_run_size(simulate_bytes(sc, n), f"simulating {n} trials × {sc.steps} samples × {sc.q} followers",
                       "lower duration, raise dt, or run fewer trials (--trials) or followers")
        run_trials = list(dict.fromkeys(trial)) if trial else list(range(n))
        logged = parse_trials(log_trials, default=run_trials[:1]) if log else []
        absent = [i for i in logged if i not in set(run_trials)]
        if absent:
            fail(f"--log-trials {log_trials}: trial(s) {', '.join(map(str, absent[:5]))} are not in this "
                 f"run (it runs {_describe_trials(run_trials)})")
    except (ScenarioError, ValueError) as exc:
        fail(str(exc))
    out = out or default_out(sc.name)
    stage = "the simulation"
    try:
        with OutputDir(out, overwrite=overwrite, command="simulate") as place:
            result, wall = _run(sc, trials, seed, trial, quiet or as_json)
            stage = "saving the results"
            result.save(out, keep=keep, trials=logged or None)
            stage = "the figures"
            if not no_figures:
                from ..plots import draw_run_figures

                _figure(draw_run_figures, result, out)
            if keep != "summaries":
                # the observability monitor along the run (over the trials kept at every
                # sample): observability.{npz,json}, fig_observability.png
                from ..observability.monitor import monitor_run_dir

                stage = "the observability monitor"
                monitor = monitor_run_dir(out)
                if not no_figures:
                    from ..plots.observability import draw_monitor_figure

                    _figure(draw_monitor_figure, out, monitor)
            if logged:
                stage = "the logs"
                write_logs_for_run(result, out, logged, quiet or as_json, fmt=log_format,
                                   image_every=log_image_every)
    except KeyboardInterrupt:
        console.print(_interrupted(out, stage, logged, log_format), markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    except (FileError, ValueError) as exc:
        fail(str(exc))
    except OSError as exc:  # a full disk, a read-only or vanished directory while writing
        fail(f"cannot write the run into {out} ({describe_os_error(exc)}"
             f"{': ' + exc.filename if getattr(exc, 'filename', None) else ''}); "
             "it is marked incomplete in its manifest")
    summary = result.summary()
    if as_json:
        print_json({**summary, "out": str(out), "wall_time_s": wall})
    elif not quiet:
        print_segments(summary, f"{sc.name}: {result.trials} trials, {result.q} followers, {wall:.2f} s")
        say(f"results in {out}")
    if skipped_log and not quiet:
        warn(f"no log written: {skipped_log} (or --log-format csv; --no-log silences this)")
    health = summary["health"]
    if health["diverged"]:
        fail(f"the run diverged: {health['nonfinite_follower_steps']} follower-steps have non-finite "
             f"estimates in trial(s) {_describe_trials(health['diverged_trials'])}; "
             f"saved and flagged in {Path(out) / 'summary.json'}", EXIT_FAILURE)


def _interrupted(out, stage: str, logged, fmt: str = "mcap") -> str:
    """What an interrupted ``simulate`` saved and did not save."""
    from ..io import log_path

    out = Path(out)
    expected = ["timeseries.npz", "scenario.yaml", "summary.json", "observability.json"]
    expected += [log_path(out, i, fmt).name for i in logged]
    there = [n for n in expected if (out / n).exists()]
    missing = [n for n in expected if n not in there]
    text = f"interrupted during {stage}: "
    text += f"saved in {out}: {', '.join(there)}" if there else "nothing was saved"
    if missing:
        text += f"; not saved: {', '.join(missing)}"
    if there:
        text += "; the run is marked incomplete (rerun with --overwrite to replace it)"
    return text


def _figure(draw, *args):
    """Draw a figure; one that cannot be drawn (e.g. a diverged run's NaN) is reported, and the
    run's data are kept."""
    try:
        draw(*args)
    except (ValueError, OverflowError, FloatingPointError, np.linalg.LinAlgError) as exc:
        warn(f"a figure was not drawn ({getattr(draw, '__name__', 'figure')}: {exc})")


def _describe_trials(trials) -> str:
    shown = ", ".join(map(str, trials[:5]))
    return f"trial {shown}" if len(trials) == 1 else f"{len(trials)} trials: {shown}" + (", ..." if len(trials) > 5 else "")


def _run(sc, trials, seed, trial, quiet):
    from ..simulation import simulate as run_simulation

    t0 = time.perf_counter()
    with progress(quiet) as prog:
        task = prog.add_task(f"simulating {sc.name}", total=sc.steps)
        result = run_simulation(
            sc, trials=trials, seed=seed, trial_indices=trial or None,
            progress=lambda k, K: prog.update(task, completed=k),
        )
    return result, time.perf_counter() - t0


def plot(
    run_dir: Path = typer.Argument(..., help="directory written by `omniform simulate`"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
    as_json: bool = typer.Option(False, "--json", help="print the written figures as JSON"),
):
    """Redraw a run's figures from its saved results alone."""
    from ..files import FileError, OutputDir
    from ..plots import draw_run_figures

    result = load_run(run_dir)
    place = OutputDir(run_dir, extend=True, command="plot")  # a figure omniform did not write is kept
    try:
        with place:
            paths = draw_run_figures(result, run_dir)
    except KeyboardInterrupt:
        interrupted(place, "the figures")
    except (FileError, ValueError, OverflowError, np.linalg.LinAlgError) as exc:
        fail(str(exc))
    if as_json:
        print_json({"figures": [str(p) for p in paths]})
    elif not quiet:
        for p in paths:
            say(str(p))


def write_logs_for_run(result, out_dir, trials, quiet: bool, fmt: str = "mcap",
                       image_every: float | None = None) -> list:
    """Write the logs of a run just simulated (``omniform simulate --log``).

    ``trials``: a list of trial numbers, or text for :func:`parse_trials`; by default the first
    trial of the run.
    """
    from ..io import LogError, write_run_logs

    try:
        first = [int(result.trial_indices[0])]
        wanted = list(trials) if isinstance(trials, (list, tuple)) else parse_trials(trials, first)
        with progress(quiet) as prog:
            task = prog.add_task("writing log", total=len(wanted) * result.t.size)
            return write_run_logs(result, out_dir, wanted, fmt, image_every=image_every,
                                  progress=lambda k, K: prog.update(task, completed=k, total=K))
    except (LogError, ValueError) as exc:
        fail(str(exc))
