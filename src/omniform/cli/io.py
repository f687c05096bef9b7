"""``omniform log RUN_DIR`` and ``omniform estimate LOG``: the logs of a saved run, and the
estimator over a recorded log of the paper's loop or a multi-robot recording (:mod:`omniform.io`,
:mod:`omniform.recordings`)."""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Optional

import typer
from rich.text import Text

from .common import parse_trials

__all__ = ["register", "estimate_recording"]


def register(app: typer.Typer) -> None:
    """Add ``log`` and ``estimate`` to ``app``."""
    from .common import EXIT_FAILURE, fail, load_run, print_json, progress, quiet_compile_notes, say
    from ..scenarios import ScenarioError, load_scenario

    # ------------------------------------------------------------------ log
    @app.command("log")
    def log_cmd(
        run_dir: Path = typer.Argument(..., help="directory written by `omniform simulate`"),
        trials: Optional[str] = typer.Option(None, "--trials", help="trials to log, e.g. 0,3 or 0-4 (default: the run's first)"),
        fmt: str = typer.Option("mcap", "--format", "-f", help="mcap (Foxglove, JSON), ros2 (ROS 2 bag, CDR) or csv"),
        image_every: float = typer.Option(1.0, "--image-every", min=0.0, help="seconds between the camera "
                                          "frames logged by a vision run (0: only the frames the run kept)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace existing log files"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the written paths as JSON"),
    ):
        """Write the log of a saved run: RUN_DIR/log.mcap for trial 0, log-trial-N.mcap for others
        (the rosbag2 directories log.ros2, log-trial-N.ros2 for ROS 2 bags; .csv for CSV).

        By default the first trial of the run is logged; an existing log is replaced only with
        --overwrite.
        """
        from .common import interrupted
        from ..files import FileError, OutputDir, describe_os_error
        from ..io import LOG_FORMATS, LogError, log_format_missing, log_path, write_run_logs

        if fmt not in LOG_FORMATS:
            fail(f"--format must be one of {', '.join(LOG_FORMATS)}, got {fmt!r}"[:200])
        why = log_format_missing(fmt)
        if why:
            fail(why, EXIT_FAILURE)
        result = load_run(run_dir)
        try:
            wanted = parse_trials(trials, [int(result.trial_indices[0])])
            absent = sorted(set(wanted) - {int(i) for i in result.trial_indices})
            if absent:
                fail(f"--trials: trial {', '.join(map(str, absent[:5]))} "
                     f"{'is' if len(absent) == 1 else 'are'} not in the run {run_dir} (it holds "
                     f"{len(result.trial_indices)} trial(s) from {int(min(result.trial_indices))})")
            names = [log_path(run_dir, i, fmt).name for i in wanted]
            there = [n for n in names if (run_dir / n).exists()]
            if there and not overwrite:
                fail(f"{run_dir / there[0]} exists; pass --overwrite to replace it")
        except ValueError as exc:
            fail(str(exc))
        # the run's directory is extended: its manifest gains the logs, a file it does not
        # list (someone else's) is never replaced, a killed writer's temporary is removed
        place = OutputDir(run_dir, extend=True, command="log")
        t0 = time.perf_counter()
        try:
            with place:
                for n in names:
                    place.file(n, "log")
                with progress(quiet or as_json) as prog:
                    task = prog.add_task("writing logs", total=len(wanted) * result.t.size)
                    paths = write_run_logs(result, run_dir, wanted, fmt, image_every=image_every,
                                           progress=lambda k, K: prog.update(task, completed=k, total=K))
        except KeyboardInterrupt:
            interrupted(place, "the logs", names)
        except (LogError, FileError, ValueError) as exc:
            fail(str(exc))
        except OSError as exc:
            fail(f"cannot write the logs into {run_dir} ({describe_os_error(exc)})")
        _report_paths(paths, time.perf_counter() - t0, quiet, as_json)

    # ------------------------------------------------------------------ estimate
    @app.command("estimate")
    def estimate_cmd(
        log: Path = typer.Argument(..., help="a log of the paper's loop — a ROS 2 bag (.mcap, or a rosbag2 "
                                   "directory), an MCAP log (.mcap) or a CSV log (docs/logs.md) — or a multi-robot "
                                   "recording: an MRCLAM dataset folder, an event file (.txt, .txt.gz) or a ROS 2 "
                                   "team bag (docs/recordings.md)"),
        topics: Optional[str] = typer.Option(None, "--topics", help="ROS 2 bag topics: key=topic,... or a YAML "
                                             "file (keys view_angles, leader_cmd_vel, follower_cmd_vel, "
                                             "estimate, truth, followers, {i} the follower number; for a team "
                                             "bag odometry, sightings, pose_truth, robots, {r} the robot number)"),
        scenario: Optional[str] = typer.Option(None, "--scenario", "-s", help="scenario for the estimator: "
                                               "built-in name or file (default: the one stored in an MCAP log, "
                                               "or scenario.yaml beside a CSV log)"),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable; "
                                       "a scenario's field for a log, a setting for a recording)"),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="write the results here (a log: replay.npz, "
                                           "summary.json, scenario.yaml, replay.png; a recording: summary.json, "
                                           "estimates.npz, config.yaml, figures, estimates.mcap)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier replay in --out (only its files)"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
        fmt: str = typer.Option("auto", "--format", "-f", help="auto, log (a log of the paper's loop: MCAP, "
                                "CSV, ROS 2), or a multi-robot recording: mrclam (an MRCLAM dataset folder), "
                                "events (omniform's event layout, docs/recordings.md), ros2-team (a ROS 2 bag "
                                "with per-robot topics, see --topics)"),
        leader: Optional[int] = typer.Option(None, "--leader", help="recordings: the leader robot"),
        followers: Optional[str] = typer.Option(None, "--followers", help="recordings: its followers, e.g. 2,3,4 "
                                                "(default: every other robot)"),
        all_pairs: bool = typer.Option(False, "--all-pairs", help="recordings: every ordered pair (each robot "
                                       "leads all the others; the default without --leader)"),
        smooth: bool = typer.Option(False, "--smooth", help="recordings: also the pose-graph smoother of the "
                                    "whole recording (GTSAM)"),
        estimator: str = typer.Option("ekf", "--estimator", help="recordings: each pair's own filter: "
                                      "ekf, iekf, ukf, mp-ekf or pf"),
        mode: str = typer.Option("formation", "--mode", help="recordings: formation (each leader's filter over "
                                 "all its followers and every sighting among them) or pairwise (the paper's "
                                 "filter on each pair alone)"),
        config: Optional[Path] = typer.Option(None, "--config", help="recordings: settings file (YAML; every "
                                              "field in docs/recordings.md); --set overrides it"),
        figures: bool = typer.Option(True, "--figures/--no-figures", help="recordings: draw the figures"),
        mcap: Optional[bool] = typer.Option(None, "--mcap/--no-mcap", help="recordings: write estimates.mcap "
                                            "(default: yes when the 'logs' extra is installed)"),
    ):
        """Estimate over a recording: a log of the paper's loop, or a multi-robot recording.

        A log of the loop (MCAP, CSV, ROS 2): the EKF and the observability index over the recorded
        angles and velocities, no simulation. A multi-robot recording (an MRCLAM folder, the event
        layout, a ROS 2 bag with per-robot topics): the relative state of every requested pair
        from its asynchronous, one-sided sightings and each robot's inputs, started without
        truth; truth, where recorded, only scores the result (summary.json, figures).
        """
        quiet_compile_notes(quiet)
        from ..files import FileError, load_yaml
        from ..scenarios import validate_scenario
        from ..io import LogError, TopicMap, read_log, replay
        from ..io.replay_plot import draw_replay_figure

        if not (log.is_file() or log.is_dir()):
            fail(f"{log}: no such log file or recording")
        from ..io.team_recording import RECORDING_FORMATS, detect_recording_format

        if fmt not in ("auto", "log") + RECORDING_FORMATS:
            fail(f"--format must be auto, log, {', '.join(RECORDING_FORMATS)}; got {fmt!r}")
        kind = detect_recording_format(log) if fmt == "auto" else (None if fmt == "log" else fmt)
        if kind is not None:
            if scenario is not None:
                fail("--scenario applies to logs of the paper's loop, not to recordings (use --config/--set)")
            team_topics = None
            if kind == "ros2-team":
                try:
                    team_topics = TopicMap.parse(topics)
                except LogError as exc:
                    fail(str(exc))
            estimate_recording(log, kind, leader, followers, all_pairs, smooth, estimator, mode, config, set_,
                               out, overwrite, quiet, as_json, figures, mcap, team_topics)
            return
        if leader is not None or followers or all_pairs or smooth or config is not None:
            fail("--leader, --followers, --all-pairs, --smooth and --config apply to multi-robot recordings "
                 f"(--format {', '.join(RECORDING_FORMATS)}), not to a log of the paper's loop")
        try:
            mapping = TopicMap.parse(topics)
            if scenario is not None:
                sc = load_scenario(scenario, set_)
                rec = read_log(log, sc.to_dict(), topics=mapping)
            else:
                rec = read_log(log, topics=mapping)
                data = rec.scenario
                if data is None:
                    beside = log.parent / "scenario.yaml"
                    if not beside.is_file():
                        fail(f"{log} carries no scenario and there is no scenario.yaml beside it; pass --scenario NAME|FILE")
                    data = load_yaml(beside, "scenario")
                    source = str(beside)
                else:
                    source = f"stored in {log}"
                sc = validate_scenario(copy.deepcopy(data), source, list(set_))
        except (LogError, ScenarioError, FileError) as exc:
            fail(str(exc))
        from .common import warn

        for note in rec.meta.get("warnings", []) if not quiet else []:
            warn(f"{log}: {note}")
        if out is not None:
            from ..files import OutputDir

            try:
                OutputDir(out, overwrite=overwrite).check()
            except FileError as exc:
                fail(str(exc))
        t0 = time.perf_counter()
        try:
            with progress(quiet or as_json) as prog:
                task = prog.add_task(f"replaying {log.name}", total=rec.K)
                result = replay(rec, sc, progress=lambda k, K: prog.update(task, completed=k))
        except KeyboardInterrupt:
            from .common import EXIT_INTERRUPTED, console

            console.print(Text("interrupted during the replay: nothing was saved"), highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED)
        except (LogError, ValueError) as exc:
            fail(str(exc))
        wall = time.perf_counter() - t0
        summary = result.summary()
        if out is not None:
            from .common import interrupted
            from ..files import OutputDir

            place = OutputDir(out, overwrite=overwrite, command="estimate")
            try:
                with place:
                    result.save(out)
                    draw_replay_figure(result, out / "replay.png")
            except KeyboardInterrupt:
                interrupted(place, "saving the replay", ["replay.npz", "summary.json", "scenario.yaml",
                                                         "replay.png"])
            except FileError as exc:
                fail(str(exc))
            except (OSError, ValueError) as exc:
                fail(f"cannot write the replay into {out} ({exc})")
        if as_json:
            print_json({**summary, "out": None if out is None else str(out), "wall_time_s": wall})
        elif not quiet:
            _print_replay(summary, wall)
            if out is not None:
                say(f"results in {out}")
        health = summary["health"]
        if health["diverged"]:
            where = f"; saved and flagged in {out / 'summary.json'}" if out is not None else ""
            fail(f"the replayed estimate diverged: {health['nonfinite_follower_samples']} "
                 f"follower-samples are not finite (follower(s) "
                 f"{', '.join(map(str, health['diverged_followers']))}, from t = "
                 f"{health['first_nonfinite_t']:.6g} s){where}", EXIT_FAILURE)


def _report_paths(paths, wall, quiet, as_json):
    from .common import print_json, say

    if as_json:
        print_json({"logs": [str(p) for p in paths], "wall_time_s": wall})
    elif not quiet:
        for p in paths:
            say(f"{p} ({p.stat().st_size / 1e6:.1f} MB)")


def _print_replay(summary: dict, wall: float) -> None:
    from .common import print_table, say

    truth = any("rho_error_rms" in r for r in summary["tracts"])
    cols = ["tract [s]", "kind", "σ_ρ at end [m]", "median |det J̄(ŝ)|"]
    if truth:
        cols += ["RMS ρ−ρ̂ [m]", "median NEES"]
    rows = []
    for r in summary["tracts"]:
        row = [f"{r['t0']:.2f}–{r['t1']:.2f}", r["kind"], f"{r['sigma_rho_end']:.4f}", f"{r['det_j_median_abs']:.3f}"]
        if truth:
            row += [f"{r['rho_error_rms']:.4f}", f"{r['nees_median']:.2f}"]
        rows.append(row)
    print_table(f"replay of {summary['source']}: {summary['samples']} samples, "
                f"{summary['followers']} followers, {wall:.2f} s", cols, rows)
    finals = ", ".join(f"F{i + 1}: ρ̂ = {f['rho']:.3f} ± {f['sigma_rho']:.3f} m" for i, f in enumerate(summary["final"]))
    say(f"final estimates: {finals}")
    if "online_s_max_abs_diff" in summary:
        say(f"against the estimates in the log: max |Δs| = {summary['online_s_max_abs_diff']:.2e}"
            + (f", max |ΔP| = {summary['online_P_max_abs_diff']:.2e}" if "online_P_max_abs_diff" in summary else ""))
    if not summary["uniform_dt"]:
        say("sampling is not uniform at the scenario's T_c: each step used its own interval")


def _f(x, fmt=".3f"):
    return "—" if x is None else format(x, fmt)


def estimate_recording(path: Path, fmt: str, leader, followers, all_pairs: bool, smooth: bool, estimator: str,
                       mode: str, config, set_, out, overwrite: bool, quiet: bool, as_json: bool,
                       figures: bool = True, mcap: bool | None = None, topics=None) -> None:
    """``omniform estimate`` on a multi-robot recording (MRCLAM, the event layout, ROS 2 team
    bags): reads it, estimates the requested pairs (:func:`omniform.recordings.localize`),
    prints a table per pair and writes ``out``: ``summary.json`` (a list ``pairs``),
    ``estimates.npz``, ``config.yaml``, the figures (``range.png``, ``range_smoothed.png``,
    ``paths.png``) and the MCAP log ``estimates.mcap`` for Foxglove. Exits through
    :func:`fail` on bad input."""
    from ..files import FileError, OutputDir
    from ..io.team_recording import read_recording
    from ..optional import missing_extra
    from ..recordings import RecordingError
    from ..recordings.config import ConfigError, load_recording_config
    from ..recordings.localize import MODES, localize, resolve_pairs
    from .common import EXIT_FAILURE, default_out, fail, print_json, print_table, progress, say, warn

    if mode not in MODES:
        fail(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    if smooth and mode != "formation":
        fail("--smooth starts from the formation filter: drop --mode pairwise")
    try:
        cfg = load_recording_config(config, list(set_))
    except ConfigError as exc:
        fail(str(exc))
    followers_list = None
    if followers:
        try:
            followers_list = [int(x) for x in str(followers).split(",") if x.strip()]
        except ValueError:
            fail(f"--followers must be robot numbers like 2,3,4, got {followers!r}")
    t0 = time.perf_counter()
    try:
        log = read_recording(path, fmt, topics)
        leaders, followers_of = resolve_pairs(log, leader, followers_list, all_pairs)
    except (RecordingError, FileError) as exc:
        fail(str(exc))
    except ImportError as exc:
        why = missing_extra(exc)
        if why is None:
            raise
        fail(why, EXIT_FAILURE)
    read_s = time.perf_counter() - t0
    out = Path(out) if out is not None else default_out(f"estimate-{path.name}")
    try:
        OutputDir(out, overwrite=overwrite).check()
    except FileError as exc:
        fail(str(exc))
    if not quiet and not as_json:
        s = log.summary()
        say(f"{path}: {len(log.robots)} robots, {s['sightings']} robot sightings over {log.duration:.0f} s "
            f"({s['set_aside'].get('misread_identities', 0)} misread identities dropped)")
        for note in log.notes:
            say(f"  note: {note}")
    try:
        with progress(quiet or as_json) as prog:
            tasks = {}

            def cb(stage, t, te):
                if stage not in tasks:
                    tasks[stage] = prog.add_task(stage, total=round(te - log.t_start))
                prog.update(tasks[stage], completed=round(t - log.t_start))

            run = localize(log, leaders, followers_of, cfg, estimator=estimator, mode=mode, smooth=smooth,
                           progress=cb)
    except ImportError as exc:
        why = missing_extra(exc)
        if why is None:
            raise
        fail(why, EXIT_FAILURE)
    except (RecordingError, ValueError) as exc:
        fail(str(exc))
    run.timings["read"] = read_s
    written = []
    try:
        with OutputDir(out, overwrite=overwrite, command="estimate"):
            written += run.save(out)
            if figures:
                from ..plots.recordings import draw_paths_figure, draw_range_figure

                start = (run.filtered.extra or {}).get("start")
                written.append(draw_range_figure(log, run.filtered, out / "range.png", run.metrics,
                                                 marks={"formation": start},
                                                 title=f"{path.name}: {run.filtered.estimator} (causal, from the "
                                                       "sightings alone); truth in black"))
                if run.smoothed is not None:
                    written.append(draw_range_figure(log, run.smoothed, out / "range_smoothed.png",
                                                     run.smoothed_metrics,
                                                     title=f"{path.name}: pose-graph smoother; truth in black"))
                written.append(draw_paths_figure(log, out / "paths.png", run.filtered, leader=leaders[0],
                                                 smoothed=run.graph, title=f"{path.name}: paths"))
            if mcap is not False:
                from ..optional import have

                if have("mcap"):
                    from ..io.team_log import write_team_mcap

                    written.append(write_team_mcap(log, run.filtered, out / "estimates.mcap", smoothed=run.smoothed))
                elif mcap:
                    fail("the MCAP log needs the 'logs' extra (mcap): pip install 'omniform[logs]'", EXIT_FAILURE)
                else:
                    warn("estimates.mcap skipped: the 'logs' extra (mcap) is not installed")
    except FileError as exc:
        fail(str(exc))
    summary = run.summary()
    if as_json:
        print_json({"out": str(out), **summary})
        return
    if quiet:
        return
    rows = []
    sm = {(m["leader"], m["follower"]): m for m in (run.smoothed_metrics or [])}
    for m in run.metrics:
        s2 = sm.get((m["leader"], m["follower"]), {})
        rows.append((f"{m['leader']}→{m['follower']}", m["sightings"], _f(m.get("duration_s"), ".0f"),
                     _f(m.get("rho_error_rms")),
                     "—" if m.get("rho_within_3sigma") is None else f"{100 * m['rho_within_3sigma']:.1f} %",
                     m["gated"], _f(s2.get("rho_error_rms"))))
    print_table(f"{path.name}: {run.filtered.estimator}", ("pair", "sightings", "scored [s]", "RMS ρ−ρ̂ [m]",
                                                           "in 3σ", "gated", "smoothed RMS [m]"), rows)
    sumry = summary["summary"]
    if sumry.get("pairs_with_truth"):
        say(f"filter: median RMS {sumry['rho_error_rms_median']:.3f} m, worst {sumry['rho_error_rms_worst']:.3f} m "
            f"({sumry['worst_pair']}), least share within 3σ {100 * sumry['rho_within_3sigma_min']:.1f} %")
    if run.smoothed is not None and summary["smoother"]["summary"].get("pairs_with_truth"):
        ss = summary["smoother"]["summary"]
        say(f"smoother: median RMS {ss['rho_error_rms_median']:.3f} m, worst {ss['rho_error_rms_worst']:.3f} m "
            f"({ss['worst_pair']})")
    st = summary.get("start")
    if st and st.get("formation_started_s") is not None:
        say(f"formation filter started at {st['formation_started_s']:.1f} s (input lag {st['input_lag_s']:.3f} s); "
            "before that each pair's own filter")
    tm = run.timings
    say(f"read {tm['read']:.1f} s, filter {tm['filter']:.1f} s" + (f", smoother {tm['smoother']:.1f} s" if "smoother" in tm else "")
        + f"; results in {out}")
