"""``omniform campaign``: Monte Carlo campaigns from the command line."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer
import yaml


def register(app: typer.Typer) -> None:
    """Add the ``campaign`` command to the ``omniform`` app."""
    from ..cli.common import (EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED, fail, print_json,
                              print_segments, progress, say, warn)

    @app.command()
    def campaign(
        out: Path = typer.Option(..., "--out", "-o", help="output directory"),
        scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in name or YAML file"),
        trials: Optional[int] = typer.Option(None, "--trials", "-n", min=1, help="number of trials"),
        followers: Optional[int] = typer.Option(
            None, "--followers", min=1,
            help="place this many followers on the scenario's generated formation shape",
        ),
        shape: Optional[str] = typer.Option(None, "--shape", help="formation shape: wedge, line or circle"),
        seed: Optional[int] = typer.Option(None, "--seed", min=0, help="root seed"),
        trial: list[int] = typer.Option([], "--trial", min=0, help="replay only this trial (repeatable)"),
        batch_size: int = typer.Option(1024, "--batch-size", min=1, help="trials per batch (unit of saving)"),
        record_every: int = typer.Option(
            0, "--record-every", min=0, help="also save every M-th sample of the time series (0: summaries only)"
        ),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value"),
        resume: bool = typer.Option(False, "--resume", help="continue an interrupted campaign in --out"),
        overwrite: bool = typer.Option(False, "--overwrite", help="discard what --out holds"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
    ):
        """Run a Monte Carlo campaign with the compiled closed loop (noisy-angle sensor).

        Writes OUT/summary.json (trials, follower-steps, wall time, per-tract aggregates),
        OUT/trials.csv (one row per trial, with its seed), OUT/nees.npz and OUT/scenario.yaml;
        with --record-every, OUT/timeseries.npz. Batches are saved as they finish, so an
        interrupted campaign continues with --resume and ends with identical results.
        """
        from ..files import FileError, OutputDir, describe_os_error
        from ..scenarios import ScenarioError, load_scenario
        from ..scenarios.formation import with_followers
        from .engine import check_campaign_scenario, check_campaign_size, run_campaign

        # every input is checked before anything in --out is touched
        n = len(trial) if trial else (trials or 0)
        try:
            sc = load_scenario(scenario, set_)
            if followers is not None or shape is not None:
                sc = with_followers(sc, followers or sc.q, shape)
            why = check_campaign_scenario(sc)
            if why:
                fail(why)
            n = n or sc.trials
            check_campaign_size(sc, n, batch_size, record_every, to_disk=True)
        except (ScenarioError, ValueError) as exc:
            fail(str(exc))
        place = OutputDir(out, overwrite=overwrite, resume=resume, command="campaign",
                          hint="pass --resume to continue the campaign in it or --overwrite to "
                               "discard it")
        try:
            with place:
                with progress(quiet or as_json) as prog:
                    task = prog.add_task(f"campaign {sc.name} (q = {sc.q})", total=n)
                    res = run_campaign(
                        sc, trials=trials, seed=seed, batch_size=batch_size, record_every=record_every,
                        trial_indices=trial or None, out_dir=out, resume=resume,
                        progress=lambda k, total: prog.update(task, completed=k),
                    )
                _write_results(out, sc, res)
        except KeyboardInterrupt:
            done = len(list((out / "batches").glob("batch-*.npz")))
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
            say(f"results in {out}")
        bad = res.summary["nonfinite_trials"]
        if bad:
            shown = ", ".join(map(str, bad[:10])) + (", ..." if len(bad) > 10 else "")
            fail(f"{len(bad)} of {res.summary['trials']} trials diverged (non-finite estimates): "
                 f"{shown}; they are marked finite=0 in {out / 'trials.csv'}", EXIT_FAILURE)


def _write_results(out: Path, sc, res) -> None:
    """Write the campaign's files, each atomically, ``summary.json`` (strict JSON) last."""
    from ..files import write_json, write_text

    write_text(out / "scenario.yaml", yaml.safe_dump(sc.to_dict(), sort_keys=False))
    write_text(out / "trials.csv", res.trials_csv())
    with open(out / "nees.tmp.npz", "wb") as fh:
        np.savez(fh, t=np.arange(res.nees.size) * sc.dt, nees=res.nees)
    (out / "nees.tmp.npz").replace(out / "nees.npz")
    if res.timeseries is not None:
        with open(out / "timeseries.tmp.npz", "wb") as fh:
            np.savez_compressed(fh, **res.timeseries)  # memory-mapped series are written in chunks
        (out / "timeseries.tmp.npz").replace(out / "timeseries.npz")
        for p in (out / "batches").glob("series-*.npy"):
            p.unlink()
    write_json(out / "summary.json", res.summary)
