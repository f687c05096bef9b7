"""``omniform campaign`` and ``omniform sweep``: Monte Carlo campaigns and parameter sweeps from the
command line (:mod:`omniform.campaigns`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..arguments import MAX_BLOCK, MAX_SEED, MAX_TRIAL, MAX_WORKERS


def register(app: typer.Typer) -> None:
    """Add the ``campaign`` command to the ``omniform`` app."""
    from .common import (EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, fail,
                              print_json, print_segments, progress, quiet_compile_notes, say, warn)
    from ..campaigns.sweep import DEFAULT_MAX_CORE_HOURS, ESTIMATE_NS_PER_FOLLOWER_STEP, MAX_GRID_POINTS

    @app.command()
    def campaign(
        out: Path = typer.Option(..., "--out", "-o", help="output directory"),
        scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in name or YAML file"),
        trials: Optional[int] = typer.Option(None, "--trials", "-n", min=1, max=MAX_TRIAL + 1, help="number of trials"),
        followers: Optional[int] = typer.Option(
            None, "--followers", min=1,
            help="place this many followers on the scenario's generated formation shape",
        ),
        shape: Optional[str] = typer.Option(None, "--shape", help="formation shape: wedge, line or circle"),
        seed: Optional[int] = typer.Option(None, "--seed", min=0, max=MAX_SEED, help="root seed"),
        trial: list[int] = typer.Option([], "--trial", min=0, max=MAX_TRIAL, help="replay only this trial (repeatable)"),
        batch_size: int = typer.Option(1024, "--batch-size", min=1, max=MAX_BLOCK, help="trials per batch (unit of saving)"),
        record_every: int = typer.Option(
            0, "--record-every", min=0, max=MAX_TRIAL, help="also save every M-th sample of the time series (0: summaries only)"
        ),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value"),
        resume: bool = typer.Option(False, "--resume", help="continue an interrupted campaign in --out"),
        overwrite: bool = typer.Option(False, "--overwrite", help="discard what --out holds"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
        rng: str = typer.Option(
            "counter", "--rng",
            help="noise: counter (counter-based, drawn in place) or exact (simulate's streams)",
        ),
        kernel: str = typer.Option("auto", "--kernel", help="auto (the first path that runs the scenario), soa (vectorised), scalar or stepwise (the particle filter)"),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, max=MAX_WORKERS, help="threads (default: all cores)"),
        scheduler: Optional[str] = typer.Option(
            None, "--scheduler", help="run the trials as tasks on this Dask scheduler (tcp://host:8786)"
        ),
        block: int = typer.Option(256, "--block", min=1, max=MAX_BLOCK, help="trials per task with --scheduler"),
    ):
        """Run a Monte Carlo campaign with the compiled closed loop (noisy-angle sensor).

        Writes OUT/summary.json (trials, follower-steps, wall time, per-tract aggregates),
        OUT/trials.csv (one row per trial, with its seed), OUT/nees.npz and OUT/scenario.yaml;
        with --record-every, OUT/timeseries.npz. Batches are saved as they finish, so an
        interrupted campaign continues with --resume and ends with identical results.
        """
        quiet_compile_notes(quiet)
        from ..files import FileError, OutputDir, describe_os_error
        from ..scenarios import ScenarioError, load_scenario
        from ..scenarios.formation import with_followers
        from ..campaigns.engine import campaign_refusal, check_campaign_size, run_campaign
        from ..campaigns.output import write_campaign

        # every input is checked before anything in --out is touched
        n = len(trial) if trial else (trials or 0)
        try:
            sc = load_scenario(scenario, set_)
            if followers is not None or shape is not None:
                sc = with_followers(sc, followers or sc.q, shape)
            why = campaign_refusal(sc)
            if why:
                fail(why)
            n = n or sc.trials
            check_campaign_size(sc, n, batch_size, record_every, to_disk=True)
        except (ScenarioError, ValueError) as exc:
            fail(str(exc))
        place = OutputDir(out, overwrite=overwrite, resume=resume, command="campaign", resumes=("campaign",),
                          hint="pass --resume to continue the campaign in it or --overwrite to "
                               "discard it")
        if scheduler is not None:
            if trial:
                fail("--trial replays run locally; drop --scheduler")
            from ..campaigns.sweep import check_scheduler

            try:
                scheduler = check_scheduler(scheduler)
            except ValueError as exc:
                fail(str(exc))
            try:
                with place:
                    _distributed_campaign(out, scenario, set_, sc, n, seed, rng, block, scheduler,
                                          resume, quiet, as_json, place)
            except FileError as exc:
                fail(str(exc))
            return
        try:
            with place:
                with progress(quiet or as_json) as prog:
                    task = prog.add_task(f"campaign {sc.name} (q = {sc.q})", total=n)
                    res = run_campaign(
                        sc, trials=trials, seed=seed, batch_size=batch_size, record_every=record_every,
                        trial_indices=trial or None, out_dir=out, resume=resume,
                        progress=lambda k, total: prog.update(task, completed=k),
                        rng=rng, kernel=kernel, threads=threads,
                    )
                write_campaign(out, sc, res)
        except KeyboardInterrupt:
            done = len(list((out / "batches").glob("batch-[0-9]*.npz")))
            typer.echo(
                f"interrupted: {done} finished batch(es) are saved in {out}; "
                "run the same command with --resume to continue", err=True
            )
            raise typer.Exit(EXIT_INTERRUPTED)
        except (FileError, ValueError) as exc:
            fail(str(exc), EXIT_BAD_INPUT)
        except OSError as exc:  # a full disk, a read-only or vanished directory while writing
            fail(f"cannot write the campaign into {out} ({describe_os_error(exc)}); its finished "
                 "batches are kept: free space and rerun with --resume", EXIT_BAD_INPUT)
        for r in res.summary["batches_recomputed"]:
            warn(f"recomputed {r['file']}: {r['reason']}")
        if as_json:
            print_json(res.summary)
        elif not quiet:
            s = res.summary
            print_segments(
                s,
                f"{sc.name}: {s['trials']} trials × {s['followers']} followers, "
                f"{s['wall_time_s']:.2f} s ({s['ns_per_follower_step']:.0f} ns per follower-step)",
            )
            for note in s.get("notes", []):
                say(f"note: {note}")
            say(f"results in {out}")
        bad = res.summary["nonfinite_trials"]
        if bad:
            shown = ", ".join(map(str, bad[:10])) + (", ..." if len(bad) > 10 else "")
            fail(f"{len(bad)} of {res.summary['trials']} trials diverged (non-finite estimates): "
                 f"{shown}; they are marked finite=0 in {out / 'trials.csv'}", EXIT_FAILURE)

    @app.command()
    def sweep(
        out: Path = typer.Option(..., "--out", "-o", help="output directory"),
        grid: list[str] = typer.Option(..., "--grid", help="axis: path.to.field=v1,v2,... (repeatable)"),
        scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in name or YAML file"),
        trials: int = typer.Option(200, "--trials", "-n", min=1, max=MAX_TRIAL + 1, help="trials per grid point"),
        seed: Optional[int] = typer.Option(None, "--seed", min=0, max=MAX_SEED, help="root seed"),
        set_: list[str] = typer.Option([], "--set", help="override a field at every point: path=value"),
        rng: str = typer.Option("counter", "--rng", help="noise: counter or exact"),
        block: int = typer.Option(256, "--block", min=1, max=MAX_BLOCK,
                                  help="trials per task (unit of saving; best a multiple of 32)"),
        scheduler: Optional[str] = typer.Option(
            None, "--scheduler", help="address of a running Dask scheduler (default: a local cluster)"
        ),
        workers: Optional[int] = typer.Option(None, "--workers", min=1, max=MAX_WORKERS, help="local cluster processes (default: cores)"),
        resume: bool = typer.Option(False, "--resume", help="continue an interrupted sweep in --out (every "
                                    "saved task is checked; a damaged one is recomputed)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="discard the earlier sweep in --out "
                                       "(only the files it wrote)"),
        max_points: int = typer.Option(MAX_GRID_POINTS, "--max-points", min=0,
                                       help="refuse a grid of more points (0: no limit)"),
        max_core_hours: float = typer.Option(
            DEFAULT_MAX_CORE_HOURS, "--max-core-hours", min=0.0,
            help=f"refuse a sweep estimated at more CPU time, at {ESTIMATE_NS_PER_FOLLOWER_STEP:g} ns per "
                 "follower-step (0: no limit)"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
    ):
        """Run a campaign at every point of a parameter grid, as tasks on a Dask cluster.

        Writes OUT/sweep.parquet and OUT/sweep.csv (one row per grid point: the axis values,
        whole-run and per-tract metrics), OUT/sweep.json (the same with every tract's row) and
        OUT/sweep.png (heat maps for two axes, lines for one). Finished tasks are saved in
        OUT/tasks as they end; an interrupted sweep continues with --resume, which checks every
        task it reuses against this sweep (configuration, grid point, trials, checksum, finite
        numbers) and recomputes one that fails. Sizes are checked before anything runs: grid
        points (--max-points), tasks, memory and estimated CPU time (--max-core-hours).
        Exit codes: 0 done, 1 a worker or task failed or trials diverged (saved and counted),
        2 usage, 3 bad input, 130 interrupted (finished tasks kept).
        """
        quiet_compile_notes(quiet)
        from ..files import FileError, OutputDir, describe_os_error
        from ..scenarios import ScenarioError
        from ..campaigns.sweep import (TaskError, WorkerSetupError, check_scheduler, estimate_sweep, parse_grid,
                            run_sweep, sweep_points, write_sweep)

        if resume and overwrite:
            fail("choose one of --resume and --overwrite", EXIT_USAGE)
        try:
            scheduler = check_scheduler(scheduler)
            axes = parse_grid(grid)
            points = sweep_points(scenario, set_, axes, max_points=max_points or None)
            estimate_sweep(points, trials, block)  # the sizes are checked again, with limits, by run_sweep
        except (ScenarioError, ValueError) as exc:
            fail(str(exc))
        place = OutputDir(out, overwrite=overwrite, resume=resume, command="sweep", resumes=("sweep",),
                          hint="pass --resume to continue the sweep in it or --overwrite to discard "
                               "it (only the files it wrote)")
        recomputed: list = []
        try:
            with place:
                with progress(quiet or as_json) as prog:
                    task = prog.add_task(f"sweep {scenario}", total=None)
                    res = run_sweep(
                        scenario, axes, trials, out, overrides=set_, seed=seed, rng=rng, block=block,
                        scheduler=scheduler, workers=workers, resume=resume, place=place,
                        max_points=max_points or None, max_core_hours=max_core_hours or None,
                        recomputed=recomputed,
                        progress=lambda k, total: prog.update(task, completed=k, total=total),
                    )
                write_sweep(out, res)
        except KeyboardInterrupt:
            done = len([n for n in place.saved() if n.startswith("tasks/")])
            typer.echo(f"interrupted: {done} finished task(s) are saved in {out} and the sweep is "
                       "marked incomplete in its manifest; run the same command with --resume to "
                       "continue", err=True)
            raise typer.Exit(EXIT_INTERRUPTED)
        except (WorkerSetupError, TaskError) as exc:
            fail(str(exc), EXIT_FAILURE)
        except (ConnectionError, TimeoutError) as exc:
            fail(f"the Dask cluster cannot be reached ({type(exc).__name__}: {exc})"[:400], EXIT_FAILURE)
        except (ScenarioError, FileError, ValueError) as exc:
            fail(str(exc), EXIT_BAD_INPUT)
        except OSError as exc:
            if exc.errno is None:  # not the file system: dask could not reach its cluster
                fail(f"the Dask cluster cannot be reached ({type(exc).__name__}: {exc})"[:400], EXIT_FAILURE)
            fail(f"cannot run the sweep in {out} ({describe_os_error(exc)}); its finished tasks "
                 "are kept: rerun with --resume", EXIT_BAD_INPUT)
        for r in recomputed:
            warn(f"recomputed {r['task']}: {r['reason']}")
        if as_json:
            print_json(res.summary)
        elif not quiet:
            from .common import print_table
            from ..campaigns.sweep import METRICS

            cols = [k for k, _ in res.axes] + list(METRICS)
            print_table(
                f"{res.summary['grid_points']} grid points × {trials} trials, "
                f"{res.summary['tasks']} tasks ({res.summary['tasks_resumed']} resumed), "
                f"{res.summary['wall_time_s']:.1f} s ({_startup(res.summary)})",
                cols, [[_cell(res.table[c][r]) for c in cols] for r in range(len(res.points))],
            )
            say(f"results in {out}")
        bad = res.summary["nonfinite_trials"]
        if bad:
            where = [f"{', '.join(f'{k}={_cell(v)}' for (k, _), v in zip(res.axes, p['values'])) or 'the scenario'}"
                     f" ({p['summary']['nonfinite_trials']})" for p in res.points if p["summary"]["nonfinite_trials"]]
            fail(f"{bad} trial(s) diverged (non-finite estimates) at {len(where)} grid point(s): "
                 f"{'; '.join(where[:5])}{'; ...' if len(where) > 5 else ''}; they are saved and counted "
                 f"in {out / 'sweep.json'} (nonfinite_trials)", EXIT_FAILURE)

    def _distributed_campaign(out, scenario, set_, sc, n, seed, rng, block, scheduler, resume, quiet,
                              as_json, place):
        from ..files import FileError
        from ..scenarios import ScenarioError
        from ..campaigns.output import write_distributed_campaign
        from ..campaigns.sweep import TaskError, WorkerSetupError, run_sweep

        try:
            with progress(quiet or as_json) as prog:
                task = prog.add_task(f"campaign {sc.name} on {scheduler}", total=None)
                res = run_sweep(
                    scenario, [], n, out, overrides=set_, seed=seed, rng=rng, block=block,
                    scheduler=scheduler, resume=resume, place=place,
                    progress=lambda k, total: prog.update(task, completed=k, total=total),
                )
        except KeyboardInterrupt:
            done = len([f for f in place.saved() if f.startswith("tasks/")])
            typer.echo(f"interrupted: {done} finished task(s) are saved in {out} and the campaign is "
                       "marked incomplete; run the same command with --resume to continue", err=True)
            raise typer.Exit(EXIT_INTERRUPTED)
        except (WorkerSetupError, TaskError) as exc:
            fail(str(exc), EXIT_FAILURE)
        except (ConnectionError, TimeoutError) as exc:
            fail(f"the Dask scheduler {scheduler} cannot be reached ({type(exc).__name__}: {exc})"[:400],
                 EXIT_FAILURE)
        except OSError as exc:
            if exc.errno is None:
                fail(f"the Dask scheduler {scheduler} cannot be reached ({type(exc).__name__}: {exc})"[:400],
                     EXIT_FAILURE)
            fail(f"cannot write the campaign into {out} ({exc})", EXIT_BAD_INPUT)
        except (ScenarioError, FileError, ValueError) as exc:
            fail(str(exc), EXIT_BAD_INPUT)
        summary = write_distributed_campaign(out, sc, res, rng, scheduler)
        if as_json:
            print_json(summary)
        elif not quiet:
            print_segments(summary, f"{sc.name}: {n} trials on {scheduler}, {res.summary['wall_time_s']:.1f} s")
            say(f"results in {out}")


def _startup(summary: dict) -> str:
    """``"x s start-up"``, with the kernel's loading on the workers when the sweep ran tasks."""
    text = f"{summary['startup_s']:.1f} s start-up"
    if summary.get("warm_up_s") is not None:
        text += f", {summary['warm_up_s']:.1f} s of it loading the kernel"
    return text


def _cell(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)

