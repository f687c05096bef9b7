"""Helpers shared by every ``omniform`` command: messages, exit codes, progress, tables, outputs,
lists of trials.

The command modules (``omniform.cli.simulate``, ``.scenarios``, ``.io``, ``.animate``,
``.campaign``, ``.compare``, ``.observability``) import from here and from nowhere else in the
CLI, so no command module depends on another; :mod:`omniform.cli` adds their commands to the
app. No module outside ``omniform.cli`` imports any of them.

Everything user-supplied (paths, scenario names, descriptions, error messages that quote a
value) is printed as plain text: it is never interpreted as Rich markup, so a path such as
``runs/[/x]`` prints as it is.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from pathlib import Path
from typing import Iterable, NoReturn, Sequence

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

__all__ = [
    "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED",
    "console", "out_console", "fail", "warn", "say", "progress", "print_table",
    "print_segments", "print_json", "default_out", "prepare_out", "PlainProgress",
    "PLAIN_PROGRESS_EVERY", "HELP", "interrupted", "parse_trials", "MAX_TRIAL_LIST",
]

#: Settings of every Typer app and sub-app: plain help, in which flags show as flags.
HELP = dict(rich_markup_mode=None)

#: Exit codes shared by every command: success, a run that failed (e.g. diverged), a usage
#: error (typer's own), bad input (a field, a file, a path; the message names it), Ctrl-C.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

#: Messages and progress go to stderr; tables, paths and JSON to stdout.
console = Console(stderr=True)
out_console = Console()
if not out_console.is_terminal:
    out_console.width = 110


def fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print ``error: message`` on stderr (as plain text) and exit with ``code``."""
    console.print(Text.assemble(("error: ", "bold red"), str(message)), highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def load_run(run_dir: Path):
    """The :class:`~omniform.simulation.SimulationResult` saved in ``run_dir``, or exit with
    its reason (missing, incomplete or malformed files are bad input)."""
    from ..simulation import SimulationResult

    try:
        return SimulationResult.load(run_dir)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        fail(str(exc))


def warn(message: str) -> None:
    """Print ``warning: message`` on stderr, as plain text."""
    console.print(Text.assemble(("warning: ", "bold yellow"), str(message)), highlight=False,
                  soft_wrap=True)


def say(message: str) -> None:
    """Print a line on stdout as plain text (no markup, no highlighting)."""
    out_console.print(Text(str(message)), highlight=False, soft_wrap=True)


#: Seconds between the plain progress lines printed when stderr is not a terminal.
PLAIN_PROGRESS_EVERY = 5.0


class PlainProgress:
    """Progress as plain lines on stderr, one every :data:`PLAIN_PROGRESS_EVERY` seconds and one
    at the end (``description: done/total (p %), elapsed s``), for logs and pipes where a bar
    would be noise. The same calls as :class:`rich.progress.Progress`."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.tasks: dict[int, dict] = {}

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            for task in self.tasks.values():
                if task["completed"] != task["printed"]:
                    self._line(task)
        return False

    def add_task(self, description: str, total=None, **_) -> int:
        import time

        tid = len(self.tasks)
        now = time.monotonic()
        self.tasks[tid] = {"description": description, "total": total, "completed": 0,
                           "start": now, "last": now, "printed": None}
        return tid

    def update(self, task_id: int, completed=None, total=None, advance=None, **_) -> None:
        import time

        task = self.tasks[task_id]
        if total is not None:
            task["total"] = total
        if advance is not None:
            task["completed"] += advance
        if completed is not None:
            task["completed"] = completed
        now = time.monotonic()
        if now - task["last"] >= PLAIN_PROGRESS_EVERY:
            task["last"] = now
            self._line(task)

    def _line(self, task) -> None:
        import time

        task["printed"] = task["completed"]
        if self.quiet:
            return
        done, total = task["completed"], task["total"]
        frac = f" ({100 * done / total:.0f} %)" if total else ""
        console.print(Text(f"{task['description']}: {done}/{total if total else '?'}{frac}, "
                           f"{time.monotonic() - task['start']:.0f} s"), highlight=False, soft_wrap=True)


def quiet_compile_notes(quiet: bool) -> None:
    """``--quiet``: no compile note either (:func:`omniform.jit.compile_note`), in this process
    and in the worker processes it starts (``OMNIFORM_QUIET_COMPILE``)."""
    if quiet:
        os.environ["OMNIFORM_QUIET_COMPILE"] = "1"


def progress(quiet: bool):
    """Progress on stderr (nothing when ``quiet``): a transient bar on a terminal, else plain
    periodic lines (:class:`PlainProgress`)."""
    if not console.is_terminal:
        return PlainProgress(quiet)
    return Progress(
        TextColumn("{task.description}", markup=False),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=quiet,
        transient=True,
    )


def print_table(title: str, columns: Sequence[str], rows: Iterable[Sequence[object]],
                justify: str = "right") -> None:
    """Print a table on stdout; every cell (and the title) is plain text."""
    table = Table(title=Text(str(title)))
    for col in columns:
        table.add_column(Text(str(col)), justify=justify)
    for row in rows:
        table.add_row(*(c if isinstance(c, Text) else Text(str(c)) for c in row))
    out_console.print(table)


def print_segments(summary: dict, title: str) -> None:
    """Print the per-tract table of a run's summary (``segments``, ``nees_band``)."""

    def num(x, fmt):
        return "—" if x is None else format(x, fmt)

    rows = [
        (f"{s['t0']:g}–{s['t1']:g}", s["kind"], num(s["rho_error_rms"], ".4f"),
         num(s["formation_error_rms"], ".4f"),
         "—" if s["nees_in_band"] is None else f"{100 * s['nees_in_band']:.0f} %",
         "—" if s["nees_above_band"] is None else f"{100 * s['nees_above_band']:.0f} %",
         num(s["det_j_median_abs"], ".3f"), num(s.get("bearing_formation_error_rms"), ".3f"),
         num(s.get("control_effort", {}).get("omega_rms"), ".3f"),
         num(s.get("min_inter_robot_distance"), ".3f"))
        for s in summary["segments"]
    ]
    print_table(title, ("tract [s]", "kind", "RMS ρ−ρ̂ [m]", "RMS ρ−ρ_des [m]", "NEES in band",
                        "NEES above", "median |det J̄|", "RMS ψ−ψ_des [rad]", "RMS ω_F [rad/s]",
                        "min dist [m]"), rows)
    lo, hi = summary["nees_band"]
    say(f"NEES band (95 %, N = {summary['trials']}, 3q = {3 * summary['followers']}): "
        f"[{lo:.2f}, {hi:.2f}]")
    effort = summary.get("control_effort")
    if effort is not None:
        say(f"control effort (RMS): v_F {effort['v_rms']:.3f} m/s, ω_F {effort['omega_rms']:.3f} rad/s, "
            f"v_F' {effort['v_rate_rms']:.2f} m/s², ω_F' {effort['omega_rate_rms']:.2f} rad/s²; "
            f"min inter-robot distance {summary['min_inter_robot_distance']:.3f} m")


def print_json(obj) -> None:
    """Print ``obj`` on stdout as strictly valid JSON (non-finite numbers become ``null``)."""
    from ..files import dumps_json

    out_console.print_json(dumps_json(obj))


def default_out(name: str) -> Path:
    """``runs/<name>-<timestamp>``: the default output directory of a run.

    The name is reduced to letters, digits and ``._+-`` (at most 100), so whatever a scenario
    is called the directory lies inside ``runs/``.
    """
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    safe = re.sub(r"[^A-Za-z0-9._+-]+", "_", str(name))[:100].lstrip("._-") or "run"
    return Path("runs") / f"{safe}-{stamp}"


def prepare_out(out: Path, overwrite: bool) -> Path:
    """Check and create ``out`` without removing anything (exit 3 with the reason if unusable).

    Commands that own a whole directory use :class:`omniform.files.OutputDir`, which also
    replaces an earlier run's files with ``--overwrite`` and records what it wrote.
    """
    from ..files import FileError, OutputDir

    try:
        OutputDir(out, overwrite=overwrite).check()
        Path(out).mkdir(parents=True, exist_ok=True)
    except FileError as exc:
        fail(str(exc))
    except OSError as exc:
        from ..files import describe_os_error

        fail(f"output directory {out}: cannot be created ({describe_os_error(exc)})")
    return Path(out)


def interrupted(place, stage: str, expected=(), resume_hint: str | None = None) -> NoReturn:
    """Ctrl-C during ``stage`` of a command writing into the :class:`~omniform.files.OutputDir`
    ``place``: print what was saved there (and which of ``expected`` was not), that the run is
    marked incomplete, and exit with :data:`EXIT_INTERRUPTED` (130)."""
    saved = place.saved()
    missing = [n for n in expected if n not in saved and not any(f.startswith(n + "/") for f in saved)]
    text = f"interrupted during {stage}: "
    shown = ", ".join(saved[:12]) + (f" and {len(saved) - 12} more" if len(saved) > 12 else "")
    text += f"saved in {place.path}: {shown}" if saved else f"nothing was saved in {place.path}"
    if missing:
        text += f"; not saved: {', '.join(missing)}"
    text += "; the run is marked incomplete in its manifest"
    if resume_hint:
        text += f" ({resume_hint})"
    elif saved:
        text += " (rerun with --overwrite to replace it)"
    console.print(Text(text), highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_INTERRUPTED)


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
