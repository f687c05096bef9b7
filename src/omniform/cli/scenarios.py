"""``omniform scenarios`` and ``omniform scenario show NAME`` / ``check FILE``: the built-in
scenarios, and scenario files to copy, edit and validate (:mod:`omniform.scenarios`)."""

from __future__ import annotations

import sys

import typer
from rich.text import Text

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add ``scenarios`` and the ``scenario`` group to ``app``."""
    from .common import HELP, fail, print_json, print_table, say
    from ..scenarios import ScenarioError, builtin_scenarios, load_scenario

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

