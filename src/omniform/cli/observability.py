"""``omniform observability``: the EOJ analysis of a model, and the monitor of a saved run
(:mod:`omniform.observability`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer

from ..observability.model_file import MODEL_TIMEOUT, load_model_file

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``observability`` command to ``app``."""
    from .common import fail

    @app.command("observability")
    def observability(
        run_dir: Optional[Path] = typer.Argument(
            None, help="A saved run (timeseries.npz): add the monitor and its figure to it."),
        latex: bool = typer.Option(False, "--latex", help="Print LaTeX instead of text."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
        model_file: Optional[Path] = typer.Option(
            None, "--model",
            help="Python file defining states, inputs, f, h (sympy). The file is Python and "
                 "runs as Python, in a child process under --model-timeout: run only files "
                 "you trust."),
        followers: int = typer.Option(2, "--followers", min=1,
                                      help="Followers q of the built-in model (eq. 2)."),
        inputs: Optional[str] = typer.Option(
            None, "--inputs",
            help="Input assumption: generic (time-varying, derivatives independent; the "
                 "default) or constant (the paper's setting). Inputs whose orders the model "
                 "file declares keep them."),
        input_derivatives: bool = typer.Option(
            False, "--input-derivatives",
            help="Give every input derivatives, the declared ones too."),
        known_initial: Optional[str] = typer.Option(
            None, "--known-initial", help="Comma-separated states of known initial value."),
        unknown_inputs: Optional[str] = typer.Option(
            None, "--unknown-inputs",
            help="Comma-separated inputs that are unknown disturbances."),
        experiments: Optional[int] = typer.Option(
            None, "--experiments", min=1, max=16,
            help="Experiments with the same parameters, each with its own inputs and "
                 "initial state."),
        identifiable_functions: bool = typer.Option(
            False, "--identifiable-functions",
            help="Identifiable combinations and closed-form symmetries (scalings first)."),
        global_: bool = typer.Option(
            False, "--global",
            help="Global identifiability of a rational model (SIAN's method; needs msolve: "
                 "pip install 'omniform[global]')."),
        operating_sets: bool = typer.Option(
            True, "--operating-sets/--no-operating-sets",
            help="Report the rank on the model's operating sets (cases), inputs held at the "
                 "set's values."),
        model_timeout: float = typer.Option(
            MODEL_TIMEOUT, "--model-timeout", min=0.1,
            help="Seconds the model file may take to run."),
        certainty: float = typer.Option(
            1 - 1e-9, "--certainty",
            help="Wanted probability that ranks and verdicts are right (0 < c < 1)."),
        symbolic_budget: Optional[float] = typer.Option(
            10.0, "--symbolic-budget", min=0.0,
            help="Seconds for the closed forms (minors, rank-drop conditions, directions); "
                 "what does not fit is reported as skipped."),
        global_timeout: float = typer.Option(
            1800.0, "--global-timeout", min=1.0,
            help="Seconds for the elimination of the global test."),
        no_blocks: bool = typer.Option(
            False, "--no-blocks", help="Do not split the model into independent blocks."),
        gramian_window: Optional[float] = typer.Option(
            None, "--gramian-window", min=0.0,
            help="Seconds: add an empirical observability Gramian over a sliding window."),
        weak_fraction: float = typer.Option(
            0.1, "--weak-fraction",
            help="Flag steps with |det J_bar| below this fraction of its 90th percentile."),
        seed: int = typer.Option(0, "--seed", help="Seed of the random points of the ranks."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors."),
    ):
        """EOJ observability and identifiability (Sec. III): the paper's model by default, or
        --model FILE (a Python file, run as Python)."""
        from ..observability.analysis import analyse
        from ..observability.assumptions import experiments as with_experiments
        from ..observability.assumptions import known_initial as with_known
        from ..observability.assumptions import with_input_signals
        from ..observability.exact import LoweringError
        from ..observability.model import ModelSetup, leader_follower_model, leader_follower_operating_points
        from ..observability.report import to_json, to_latex, to_text

        if latex and as_json:
            raise typer.BadParameter("choose one of --latex and --json")
        if not 0.0 < certainty < 1.0:
            fail("--certainty must lie strictly between 0 and 1")
        if inputs is not None and inputs not in ("generic", "constant"):
            fail(f"--inputs must be generic or constant, not {inputs!r}", 2)
        try:
            if model_file is not None:
                model, cases, setup = load_model_file(model_file, model_timeout,
                                                      with_setup=True)
            else:
                model = leader_follower_model(followers)
                cases = leader_follower_operating_points(followers)
                setup = ModelSetup()
            assumption = inputs or setup.input_assumption or "generic"
            model = with_input_signals(model, dict(setup.input_signals), setup.time)
            if known_initial:
                model = with_known(model, [x.strip() for x in known_initial.split(",")
                                           if x.strip()])
            count = experiments or setup.experiments
            if count > 1 or setup.experiment_known_initial:
                model = with_experiments(model, count, setup.experiment_known_initial)
            unknown = tuple(setup.unknown_inputs) + tuple(
                x.strip() for x in (unknown_inputs or "").split(",") if x.strip())
        except (FileNotFoundError, ValueError, TypeError, SyntaxError) as exc:
            fail(str(exc))
        if not operating_sets:
            cases = {}
        try:
            analysis = analyse(model, input_derivatives=input_derivatives,
                               use_blocks=not no_blocks, seed=seed, certainty=certainty,
                               symbolic_budget=symbolic_budget, inputs=assumption,
                               unknown_inputs=unknown)
        except (LoweringError, ValueError) as exc:
            fail(str(exc))
        extra = {}
        if identifiable_functions:
            from ..observability.combinations import identifiable_combinations

            if unknown:
                fail("--identifiable-functions: not with unknown inputs", 2)
            try:
                extra["combinations"] = identifiable_combinations(
                    model, inputs="generic" if input_derivatives else assumption, seed=seed,
                    with_global=global_, budget=symbolic_budget)
            except (LoweringError, ValueError) as exc:
                fail(str(exc))
        if global_:
            from ..observability.globalid import GlobalUnavailable, global_identifiability

            if unknown:
                fail("--global: not with unknown inputs", 2)
            try:
                extra["global"] = global_identifiability(
                    model, inputs="generic" if input_derivatives else assumption, seed=seed,
                    timeout=global_timeout)
            except GlobalUnavailable as exc:
                fail(str(exc), 1 if "msolve" in str(exc) else 3)
            except (LoweringError, ValueError) as exc:
                fail(str(exc))
        analysis = replace(analysis, extra=extra)
        render = to_json if as_json else to_latex if latex else to_text
        if (run_dir is None or not as_json) and not quiet:
            typer.echo(render(analysis, cases))
        if run_dir is None:
            return
        from ..files import OutputDir
        from ..plots.observability import draw_monitor_figure
        from ..observability.monitor import monitor_run_dir

        # the run's directory is extended: a file of its name that omniform did not write is kept
        try:
            with OutputDir(run_dir, extend=True, command="observability"):
                summary = monitor_run_dir(run_dir, gramian_window=gramian_window,
                                          weak_fraction=weak_fraction)
                summary["figure"] = str(draw_monitor_figure(run_dir, summary))
        except (FileNotFoundError, KeyError, ValueError) as exc:
            fail(str(exc))
        summary.pop("results")
        summary.pop("weak")
        if quiet:
            return
        if as_json:
            from ..files import dumps_json
            from ..observability.report import to_dict

            typer.echo(dumps_json({"analysis": to_dict(analysis, cases), "monitor": summary},
                                  indent=2))
            return
        typer.echo("")
        typer.echo(f"Monitor of {run_dir} (weak: |det J_bar| < {weak_fraction:g} x its 90th percentile):")
        for source, rows in summary["sources"].items():
            for r in rows:
                typer.echo(
                    f"  {source:9s} follower {r['follower']}: weak {100 * r['weak_time_fraction']:5.1f} %"
                    f" of the time, median |det J_bar| {r['abs_det_j_median']:.3g} 1/(m s), "
                    f"median sigma_min {r['sigma_min_median']:.3g}, "
                    f"median cond {r['condition_median']:.3g}")
        for name in ("observability.npz", "observability.json", "fig_observability.png"):
            typer.echo(f"  wrote {Path(run_dir) / name}")
