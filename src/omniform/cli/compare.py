"""``omniform compare``: the same seeded trials through several estimators (:mod:`omniform.comparison`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..arguments import MAX_SEED, MAX_TRIAL


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command to the ``omniform`` app."""
    from .common import default_out, fail, print_json, print_table, progress, quiet_compile_notes, say

    @app.command()
    def compare(
        scenario: str = typer.Option("paper-sim", "--scenario", "-s", help="built-in name or YAML file"),
        estimators: str = typer.Option("ekf,iekf,ukf,mp-ekf,pf", "--estimators",
                                       help="comma-separated estimator kinds"),
        trials: Optional[int] = typer.Option(None, "--trials", "-n", min=1, max=MAX_TRIAL + 1, help="trials (default: the scenario's)"),
        seed: Optional[int] = typer.Option(None, "--seed", min=0, max=MAX_SEED, help="root seed (default: the scenario's)"),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="output directory (default runs/compare-<scenario>-<timestamp>)"),
        set_: list[str] = typer.Option([], "--set", help="override a field: path.to.field=value (repeatable)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="allow writing into a non-empty --out"),
        no_figures: bool = typer.Option(False, "--no-figures", help="skip drawing the figures"),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="print nothing but errors"),
        as_json: bool = typer.Option(False, "--json", help="print the table as JSON"),
    ):
        """Run the same seeded trials through each estimator and compare them per tract.

        Prints and writes OUT/compare.json and OUT/compare.csv (per tract and estimator: RMS
        ρ−ρ̂, RMS ρ−ρ_des, NEES in / above / below its band, ANEES, ANIS, RMS over the
        posterior Cramér–Rao bound, µs per follower-step) and the figures
        OUT/compare_nees.png and OUT/compare_rms_pcrb.png.
        """
        quiet_compile_notes(quiet)
        from ..estimation.registry import registry
        from ..scenarios import ScenarioError, load_scenario
        from ..simulation.params import leader_segments
        from ..comparison.compare import compare_estimators

        try:
            sc = load_scenario(scenario, set_)
        except ScenarioError as exc:
            fail(str(exc))
        kinds = [k.strip() for k in estimators.split(",") if k.strip()]
        known = registry()
        bad = [k for k in kinds if k not in known]
        if not kinds or bad:
            fail(f"--estimators: unknown estimator {', '.join(bad) or '(none given)'} (known: {', '.join(known)})")
        if len(set(kinds)) != len(kinds):
            fail("--estimators: an estimator is listed twice")
        from .common import interrupted
        from ..files import FileError, OutputDir, describe_os_error

        out = out or default_out(f"compare-{sc.name}")
        place = OutputDir(out, overwrite=overwrite, command="compare")
        try:
            place.check()  # before the estimators run: nothing is touched yet
        except FileError as exc:
            fail(str(exc))
        stage = "the estimators"
        try:
            with place:
                with progress(quiet or as_json) as prog:
                    task = prog.add_task("comparing", total=len(kinds))

                    def report(i, n, kind):
                        prog.update(task, completed=i, description=f"running {kind}" if kind else "done")

                    res = compare_estimators(sc, kinds, trials=trials, seed=seed, progress=report)
                stage = "saving the results"
                place.write_json("compare.json", res.to_dict(), indent=None)
                place.write_text("compare.csv", res.csv())
                if not no_figures:
                    import matplotlib.pyplot as plt

                    from ..plots.compare import fig_compare_nees, fig_compare_rms_pcrb

                    stage = "the figures"
                    tracts = leader_segments(sc)
                    for name, maker in (("compare_nees.png", fig_compare_nees),
                                        ("compare_rms_pcrb.png", fig_compare_rms_pcrb)):
                        fig = maker(res, tracts)
                        fig.tight_layout()
                        try:
                            place.save_figure(name, fig, dpi=120)
                        finally:
                            plt.close(fig)
        except KeyboardInterrupt:
            expected = ["compare.json", "compare.csv"] + ([] if no_figures else
                                                          ["compare_nees.png", "compare_rms_pcrb.png"])
            interrupted(place, stage, expected)
        except (FileError, ValueError) as exc:
            fail(str(exc))
        except OSError as exc:
            fail(f"cannot write the comparison into {out} ({describe_os_error(exc)}); it is marked "
                 "incomplete in its manifest")
        if as_json:
            print_json(res.to_dict())
            return
        if quiet:
            return

        def pct(x):
            return f"{100 * x:.0f} %"

        rows = [
            (r["tract"] if r["tract"] == "all" else f"{r['t0']:.0f}–{r['t1']:.0f} {r['kind']}", r["estimator"],
             f"{r['rho_error_rms']:.4f}", f"{r['formation_error_rms']:.4f}", pct(r["nees_in_band"]),
             pct(r["nees_above_band"]), pct(r["nees_below_band"]), f"{r['anees']:.3g}", f"{r['anis']:.2f}",
             f"{r['rms_over_pcrb']:.1f}", f"{r['us_per_follower_step']:.2f}")
            for r in res.rows
        ]
        m = res.meta
        print_table(f"{m['scenario']}: {m['trials']} trials, seed {m['seed']}",
                    ("tract [s]", "estimator", "RMS ρ−ρ̂ [m]", "RMS ρ−ρ_des [m]", "NEES in", "above",
                     "below", "ANEES", "ANIS", "RMS/√PCRB", "µs/follower-step"), rows)
        lo, hi = m["nees_band"]
        say(f"NEES band (95 %, N = {m['trials']}, 3q = {3 * m['followers']}): [{lo:.2f}, {hi:.2f}]; "
            f"paths: {', '.join(f'{k} {v}' for k, v in m['paths'].items())}")
        say(f"results in {out}")
