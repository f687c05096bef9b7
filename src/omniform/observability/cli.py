"""``omniform observability``: the EOJ analysis of a model, and the monitor of a saved run."""

from __future__ import annotations

import runpy
from pathlib import Path
from typing import Optional

import typer

__all__ = ["register", "load_user_model"]


def load_user_model(path):
    """Build an :class:`~.symbolic.ObservabilityModel` from a user's Python file.

    The file either defines ``model`` (an ``ObservabilityModel``), or the sympy objects
    ``states``, ``inputs``, ``f`` and ``h`` (sequences, in order), and optionally
    ``parameters``, ``output_names``, ``name`` and ``cases`` (a dict of named substitutions,
    e.g. ``{"at rest": {v: 0}}``, reported with their rank).

    Returns
    -------
    model : ObservabilityModel
    cases : dict
    """
    from .symbolic import ObservabilityModel

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} not found")
    ns = runpy.run_path(str(path), run_name="omniform_user_model")
    cases = ns.get("cases") or {}
    if isinstance(ns.get("model"), ObservabilityModel):
        return ns["model"], cases
    missing = [k for k in ("states", "inputs", "f", "h") if k not in ns]
    if missing:
        raise ValueError(f"{path} must define `model` or all of states, inputs, f, h "
                         f"(missing: {', '.join(missing)})")
    model = ObservabilityModel(
        states=tuple(ns["states"]), inputs=tuple(ns["inputs"]), f=tuple(ns["f"]),
        h=tuple(ns["h"]), parameters=tuple(ns.get("parameters", ())),
        output_names=tuple(ns.get("output_names", ())), name=ns.get("name", path.stem),
    )
    return model, cases


def register(app: typer.Typer) -> None:
    """Add the ``observability`` command to ``app``."""
    from ..cli.common import fail

    @app.command("observability")
    def observability(
        run_dir: Optional[Path] = typer.Argument(
            None, help="A saved run (timeseries.npz): add the monitor and its figure to it."),
        latex: bool = typer.Option(False, "--latex", help="Print LaTeX instead of text."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
        model_file: Optional[Path] = typer.Option(
            None, "--model", help="Python file defining states, inputs, f, h (sympy)."),
        followers: int = typer.Option(2, "--followers", min=1,
                                      help="Followers q of the built-in model (eq. 2)."),
        input_derivatives: bool = typer.Option(
            False, "--input-derivatives",
            help="Input derivatives as extra symbols instead of constant inputs."),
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
        """EOJ observability analysis (Sec. III): the paper's model by default, or --model."""
        from .report import to_json, to_latex, to_text
        from .symbolic import analyse, leader_follower_model, leader_follower_operating_points

        if latex and as_json:
            raise typer.BadParameter("choose one of --latex and --json")
        try:
            if model_file is not None:
                model, cases = load_user_model(model_file)
            else:
                model = leader_follower_model(followers)
                cases = leader_follower_operating_points(followers)
        except (FileNotFoundError, ValueError, TypeError, SyntaxError) as exc:
            fail(str(exc))
        analysis = analyse(model, input_derivatives=input_derivatives,
                           use_blocks=not no_blocks, seed=seed)
        render = to_json if as_json else to_latex if latex else to_text
        if (run_dir is None or not as_json) and not quiet:
            typer.echo(render(analysis, cases))
        if run_dir is None:
            return
        import json

        from .monitor import monitor_run_dir

        try:
            summary = monitor_run_dir(run_dir, gramian_window=gramian_window,
                                      weak_fraction=weak_fraction)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            fail(str(exc))
        summary.pop("results")
        if quiet:
            return
        if as_json:
            from .report import to_dict

            typer.echo(json.dumps({"analysis": to_dict(analysis, cases), "monitor": summary},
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
