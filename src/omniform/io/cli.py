"""Commands for scenarios, logs, replay and animations, added to the ``omniform`` app.

``omniform scenarios``, ``omniform scenario show NAME`` / ``check FILE``,
``omniform log RUN_DIR``, ``omniform estimate LOG`` and ``omniform animate RUN_DIR``.
"""

from __future__ import annotations

import copy
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.text import Text

__all__ = ["register", "parse_trials"]


#: Most trials one --trials/--log-trials list may name.
MAX_TRIAL_LIST = 100_000


def parse_trials(text: str | None, default=(0,)) -> list[int]:
    """``"0,3,7"`` or ``"0-4"`` (or a mix) -> trial numbers; ``None`` -> ``default``."""
    if text is None or not str(text).strip():
        return list(default)
    out = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a or a < 0:
                    raise ValueError
                if len(out) + b - a + 1 > MAX_TRIAL_LIST:
                    raise OverflowError
                out += list(range(a, b + 1))
            else:
                out.append(int(part))
        except OverflowError:
            raise ValueError(f"trials: at most {MAX_TRIAL_LIST} trials, got {text[:60]!r}") from None
        except ValueError:
            raise ValueError(f"trials must be like 0,3,7 or 0-4, got {text[:60]!r}") from None
    if any(i < 0 for i in out):
        raise ValueError(f"trial numbers must be >= 0, got {text[:60]!r}")
    return list(dict.fromkeys(out))


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    from ..cli.common import EXIT_FAILURE, HELP, fail, print_json, print_table, progress, quiet_compile_notes, say
    from ..scenarios import ScenarioError, builtin_scenarios, load_scenario

    # ------------------------------------------------------------------ scenarios
    @app.command("scenarios")
    def scenarios_cmd(
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors (exit code 3 if "
                                   "a built-in scenario is invalid)"),
        as_json: bool = typer.Option(False, "--json", help="print as JSON"),
    ):
        """List the built-in scenarios (use one with --scenario NAME; copy one with `scenario show`)."""
        rows = []
        for name, path in builtin_scenarios().items():
            try:
                sc = load_scenario(name)
                rows.append(dict(name=name, followers=sc.q, duration=sc.duration, dt=sc.dt,
                                 trials=sc.trials, description=sc.description, path=str(path)))
            except ScenarioError as exc:
                rows.append(dict(name=name, error=str(exc), path=str(path)))
        if quiet:
            bad = [r for r in rows if "error" in r]
            if bad:
                fail(f"built-in scenario {bad[0]['name']} is invalid: {bad[0]['error']}")
            return
        if as_json:
            print_json(rows)
            return
        print_table(
            "built-in scenarios", ("name", "followers", "duration [s]", "T_c [s]", "trials", "description"),
            [(r["name"], "", "", "", "", Text(f"invalid: {r['error']}", style="red")) if "error" in r
             else (r["name"], r["followers"], f"{r['duration']:g}", f"{r['dt']:g}", r["trials"], r["description"])
             for r in rows],
            justify="left",
        )
        say("copy one: omniform scenario show NAME > my.yaml; run it: omniform simulate --scenario my.yaml")

    scenario_app = typer.Typer(help="Show or check scenario files.", no_args_is_help=True, **HELP)
    app.add_typer(scenario_app, name="scenario")

    @scenario_app.command("show")
    def scenario_show(
        name: str = typer.Argument(..., help="built-in scenario name or path to a YAML file"),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable)"),
        resolved: bool = typer.Option(False, "--resolved", help="print every field as validated "
                                      "(defaults filled in, expressions evaluated) instead of the file"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors (validate only)"),
        as_json: bool = typer.Option(False, "--json", help="print the resolved scenario as JSON"),
    ):
        """Print a scenario file to copy and edit (`omniform scenario show paper-sim > my.yaml`).

        Without --set or --resolved the file is printed as it is, with its comments; it is
        validated first.
        """
        import yaml

        from ..scenarios import scenario_path

        try:
            sc = load_scenario(name, set_)
            path = scenario_path(name)
        except ScenarioError as exc:
            fail(str(exc))
        if quiet:
            return
        if as_json:
            print_json(sc.to_dict())
            return
        if resolved or set_:
            text = yaml.safe_dump(sc.to_dict(), sort_keys=False)
        else:
            from ..files import FileError, read_text

            try:
                text = read_text(path, "scenario")
            except FileError as exc:
                fail(str(exc))
        sys.stdout.write(text if text.endswith("\n") else text + "\n")

    @scenario_app.command("check")
    def scenario_check(
        name: str = typer.Argument(..., help="built-in scenario name or path to a YAML file"),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable)"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
    ):
        """Validate a scenario file; every invalid field is named (exit code 3 if any)."""
        try:
            sc = load_scenario(name, set_)
        except ScenarioError as exc:
            fail(str(exc))
        if as_json:
            print_json({"name": name, "valid": True, "followers": sc.q, "samples": sc.steps, "dt": sc.dt,
                        "trials": sc.trials})
        elif not quiet:
            say(f"{name}: valid ({sc.q} followers, {sc.steps} samples of {sc.dt:g} s, {sc.trials} trials)")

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
        from ..cli.common import interrupted
        from ..files import FileError, OutputDir, describe_os_error
        from ..simulation import SimulationResult
        from . import LOG_FORMATS, LogError, log_format_missing, log_path, write_run_logs

        if fmt not in LOG_FORMATS:
            fail(f"--format must be one of {', '.join(LOG_FORMATS)}, got {fmt!r}"[:200])
        why = log_format_missing(fmt)
        if why:
            fail(why, EXIT_FAILURE)
        try:
            result = SimulationResult.load(run_dir)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            fail(str(exc))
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
        from . import LogError, TopicMap, read_log, replay
        from .replay_plot import draw_replay_figure

        if not (log.is_file() or log.is_dir()):
            fail(f"{log}: no such log file or recording")
        from ..recordings.cli import RECORDING_FORMATS, detect_format, estimate_recording

        if fmt not in ("auto", "log") + RECORDING_FORMATS:
            fail(f"--format must be auto, log, {', '.join(RECORDING_FORMATS)}; got {fmt!r}")
        kind = detect_format(log) if fmt == "auto" else (None if fmt == "log" else fmt)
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
        from ..cli.common import warn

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
            from ..cli.common import EXIT_INTERRUPTED, console

            console.print(Text("interrupted during the replay: nothing was saved"), highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED)
        except (LogError, ValueError) as exc:
            fail(str(exc))
        wall = time.perf_counter() - t0
        summary = result.summary()
        if out is not None:
            from ..cli.common import interrupted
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

    # ------------------------------------------------------------------ animate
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
        from ..simulation import SimulationResult

        try:
            result = SimulationResult.load(run_dir)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            fail(str(exc))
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
            from ..cli.common import EXIT_INTERRUPTED, console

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


def _report_paths(paths, wall, quiet, as_json):
    from ..cli.common import print_json, say

    if as_json:
        print_json({"logs": [str(p) for p in paths], "wall_time_s": wall})
    elif not quiet:
        for p in paths:
            say(f"{p} ({p.stat().st_size / 1e6:.1f} MB)")


def _print_replay(summary: dict, wall: float) -> None:
    from ..cli.common import print_table, say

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


def write_logs_for_run(result, out_dir, trials, quiet: bool, fmt: str = "mcap",
                       image_every: float | None = None) -> list:
    """Write the logs of a run just simulated (``omniform simulate --log``).

    ``trials``: a list of trial numbers, or text for :func:`parse_trials`; by default the first
    trial of the run.
    """
    from ..cli.common import fail, progress
    from . import LogError, write_run_logs

    try:
        first = [int(result.trial_indices[0])]
        wanted = list(trials) if isinstance(trials, (list, tuple)) else parse_trials(trials, first)
        with progress(quiet) as prog:
            task = prog.add_task("writing log", total=len(wanted) * result.t.size)
            return write_run_logs(result, out_dir, wanted, fmt, image_every=image_every,
                                  progress=lambda k, K: prog.update(task, completed=k, total=K))
    except (LogError, ValueError) as exc:
        fail(str(exc))
