"""The ``omniform`` command line: load a scenario, run, save, draw, print a summary.

One module per command group, each adding its commands to :data:`app` (``register(app)``):
:mod:`.simulate` (``simulate``, ``plot``), :mod:`.observability`, :mod:`.scenarios`
(``scenarios``, ``scenario show|check``), :mod:`.io` (``log``, ``estimate``), :mod:`.animate`,
:mod:`.campaign` (``campaign``, ``sweep``) and :mod:`.compare`. They share the helpers of
:mod:`omniform.cli.common` (messages, exit codes, progress, tables, output directories) and
nothing else of the CLI; no module outside ``omniform.cli`` imports the CLI.
"""

from __future__ import annotations

import typer

from .common import (
    HELP,
    EXIT_BAD_INPUT,
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    console,
    out_console,
    print_segments,
)

__all__ = ["app", "main", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_BAD_INPUT",
           "EXIT_INTERRUPTED", "console", "out_console", "print_segments"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Vision-based localization and control of leader-follower formations "
    "(Mariottini et al., IEEE T-RO 2009).",
    **HELP,
)


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"omniform {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="print the version and exit"),
):
    """Vision-based localization and control of leader-follower formations (Mariottini et al.,
    IEEE T-RO 2009)."""


def _register_commands() -> None:
    """Add every command group's commands, in the order ``omniform --help`` lists them."""
    from . import animate, campaign, compare, io, observability, scenarios, simulate

    for group in (simulate, observability, scenarios, io, animate, campaign, compare):
        group.register(app)


_register_commands()


def main() -> None:
    """Entry point of the ``omniform`` console script.

    A command that needs an optional part of the install (OpenCV, ffmpeg) that is missing ends
    with a message naming the extra to install, exit code 1; any other missing module (a
    broken install, a module a worker or a user's file imports) ends the same way, named.
    """
    from ..optional import missing_module_message

    try:
        app(standalone_mode=True)
    except ImportError as exc:  # an extra, a broken install, or a module a user's file imports
        console.print(f"error: {missing_module_message(exc)}", markup=False, highlight=False,
                      soft_wrap=True)
        raise SystemExit(EXIT_FAILURE) from None

