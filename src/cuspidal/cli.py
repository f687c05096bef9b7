"""The ``cuspidal`` command line: designs, DKP, cusp points, range, conditions, transitions, figures."""

from __future__ import annotations

import contextlib
import functools
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from omniform.files import FileError, describe_os_error, dumps_json

from .design import DesignError, builtin_designs, load_design, shown
from .outputs import RunDir, default_out

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Cusp points and nonsingular assembly-mode changes of 3-DOF planar parallel manipulators "
    "(after Hernandez, Altuzarra, Petuya, Macho, IEEE T-RO 2009; kinematics reconstructed). "
    "Exit codes: 0 ok, 1 failure, 2 usage, 3 bad input, 130 interrupted.",
)
design_app = typer.Typer(no_args_is_help=True, help="Inspect one design.")
app.add_typer(design_app, name="design")

#: Exit codes, as in omniform.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
#: Largest input accepted, relative to the design's size (:attr:`cuspidal.design.Design.size`):
#: beyond a million times the manipulator the platform is a point and the numbers say nothing.
MAX_INPUT_RATIO = 1e6

console = Console(stderr=True)
out_console = Console()
if not out_console.is_terminal:
    out_console.width = 120


def _plain(text) -> Text:
    """Text printed as it is: names from data are never read as Rich markup."""
    return Text(str(text))


def _fail(message: str, code: int = EXIT_BAD_INPUT):
    console.print(Text("error: ", style="bold red") + Text(str(message)), highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _say(message: str) -> None:
    out_console.print(_plain(message), highlight=False, soft_wrap=True)


def _table(title: str, columns, rows, justify: str = "right") -> None:
    t = Table(title=_plain(title))
    for col in columns:
        t.add_column(_plain(col), justify=justify)
    for r in rows:
        t.add_row(*[_plain(c) for c in r])
    out_console.print(t)


_INTERRUPTS: list = []


def _on_sigint(signum, frame):
    """Ctrl-C: recorded, then raised as usual. The record makes an interrupt count even where a
    library swallows the ``KeyboardInterrupt`` (printed from inside a C callback, say)."""
    _INTERRUPTS.append(signum)
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigint_recorded():
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _INTERRUPTS.clear()
    previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _command(fn):
    """Every command: bad input (a design, a section the elimination refuses) exits 3 with its
    message, a missing extra exits 1 naming it, Ctrl-C exits 130; never a traceback for these."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        from .optional import EliminationError, MissingExtra

        try:
            with _sigint_recorded():
                out = fn(*args, **kwargs)
                if _INTERRUPTS:  # swallowed on the way: still an interrupted run
                    raise KeyboardInterrupt
                return out
        except DesignError as exc:
            _fail(str(exc))
        except EliminationError as exc:
            _fail(str(exc))
        except MissingExtra as exc:
            _fail(str(exc), EXIT_FAILURE)
        except KeyboardInterrupt:
            console.print(_plain("interrupted; nothing was written"), highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED) from None

    return run


def _design(name: str):
    try:
        return load_design(name)
    except DesignError as exc:
        _fail(str(exc))


def _json(obj) -> None:
    """Strictly valid JSON on stdout (non-finite numbers as ``null``)."""
    sys.stdout.write(dumps_json(obj, indent=1) + "\n")
    sys.stdout.flush()


def _bound(design) -> float:
    return MAX_INPUT_RATIO * design.size


def _check_inputs(design, rho, names=("rho1", "rho2", "rho3"), option="--rho") -> None:
    """Finite inputs, positive RPR lengths, magnitudes within :data:`MAX_INPUT_RATIO` x size."""
    for i, (v, n) in enumerate(zip(rho, names)):
        if not np.isfinite(v):
            _fail(f"{option}: {n} must be a finite number, got {v}")
        if design.kinds[i] == "RPR" and v <= 0:
            _fail(f"{option}: leg {i + 1} is an RPR leg, its length {n} must be positive, got {v:g}")
        if abs(v) > _bound(design):
            _fail(f"{option}: |{n}| = {abs(v):g} is beyond {MAX_INPUT_RATIO:g} times the design's size "
                  f"({design.size:g}); give inputs in the design's units")


def _parse_rho(text: str, design) -> np.ndarray:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        _fail(f"--rho: expected three comma-separated numbers R1,R2,R3, got {shown(text)}")
    if len(vals) != 3:
        _fail(f"--rho: expected three numbers R1,R2,R3, got {len(vals)} in {shown(text)}")
    _check_inputs(design, vals)
    return np.array(vals)


def _check_rho1(design, rho1: float) -> None:
    _check_inputs(design, [rho1], ("rho1",), "--rho1")


def _out_place(out: Optional[str], design, what: str, overwrite: bool, command: str, names=()) -> RunDir:
    """The run's output directory, checked before any work is done and without creating it:
    an unusable place (a file, read-only, a NUL or over-long name, ``''``, a non-empty
    directory without ``--overwrite``, one of ``names`` there and not an earlier run's) exits 3
    naming it."""
    try:
        run = RunDir(out, default_out(design.name, what), overwrite=overwrite, command=f"cuspidal {command}")
        run.check(names)
    except FileError as exc:
        _fail(str(exc))
    return run


@contextlib.contextmanager
def _writing(run: RunDir, names=()):
    """Write into ``run`` (:class:`cuspidal.outputs.RunDir`) with every failure reported: a place
    that cannot be used or filled (full, read-only, a foreign file in the way) exits 3 naming
    it; Ctrl-C exits 130 saying what was saved (the manifest marks the run incomplete).
    ``names``: the files the run will write, claimed on entry."""
    try:
        with run:
            run.claim(names)
            yield run
            if _INTERRUPTS:  # an interrupt some library swallowed: the run is not complete
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        saved = run.saved()
        console.print(_plain(
            "interrupted: " + (f"saved in {run.path}: {', '.join(saved)}" if saved else f"nothing was saved in {run.path}")
            + "; the run is marked incomplete in its manifest (rerun with --overwrite to replace it)"), highlight=False,
            soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except FileError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"cannot write into {run.path} ({describe_os_error(exc)}"
              f"{': ' + str(exc.filename) if getattr(exc, 'filename', None) else ''}); "
              "the run is marked incomplete in its manifest")


_OUT_HELP = "output directory (default: a new runs/cuspidal/<design>/<command>-<time>)"
_OVERWRITE_HELP = "replace an earlier run in --out (only the files it wrote; anything else is kept)"


def _progress(what: str):
    """A progress line on stderr for long work (sections counted), when stderr is a terminal."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    return Progress(SpinnerColumn(), TextColumn("{task.description}"), TextColumn("{task.completed} sections"),
                    TimeElapsedColumn(), console=console, transient=True, disable=not console.is_terminal)


@app.command("designs")
@_command
def designs_cmd(as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """List the shipped designs."""
    rows = []
    for name, path in builtin_designs().items():
        d = load_design(name)
        rows.append({"name": name, "legs": "-".join(d.kinds), "provenance": d.provenance,
                     "family_parameter": d.param_name, "file": str(path)})
    if as_json:
        _json({"designs": rows})
        return
    _table("designs", ("name", "legs", "family parameter", "provenance"),
           [(r["name"], r["legs"], r["family_parameter"] or "", r["provenance"]) for r in rows], justify="left")


@design_app.command("show")
@_command
def design_show(name: str = typer.Argument(..., help="built-in name, a YAML path, or NAME@VALUE for a family member"),
                as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Print one design."""
    d = _design(name)
    s = d.summary()
    if as_json:
        _json(s)
        return
    out_console.print(Text(d.name, style="bold") + Text(f" — {d.provenance}\n{d.description}"), highlight=False)
    for i, leg in enumerate(s["legs"]):
        _say(f"  leg {i + 1}: {leg}  platform point b{i + 1} = {s['platform'][i]}")
    if d.param_name:
        _say(f"  family parameter {d.param_name} = {d.param_value} in {list(d.param_range)}")
    _say(f"  rho1 range for `cuspidal range`: {list(d.rho1_range)}")


@app.command("dkp")
@_command
def dkp_cmd(design: str = typer.Argument(..., help="design name or file"),
            rho: str = typer.Option(..., "--rho", help="inputs R1,R2,R3 (RPR lengths positive)"),
            as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Direct kinematics: all real assembly modes at one input."""
    from .dkp import solve_dkp

    d = _design(design)
    r = _parse_rho(rho, d)
    sol = solve_dkp(d, r)
    if len(sol) == 0:
        _fail(f"no real assembly mode at rho = {r.tolist()} for design {shown(d.name)}")
    out = {"design": d.name, "rho": r.tolist(), "solutions": sol.as_dicts(), "certified": sol.certified,
           "reason": sol.reason}
    if as_json:
        _json(out)
        return
    _table(f"{d.name}: {len(sol)} real assembly modes at rho = {r.tolist()}",
           ("mode", "x", "y", "theta [deg]", "det J_DKP", "det J_IKP"),
           [(x["mode"], f"{x['x']:.6f}", f"{x['y']:.6f}", f"{x['theta_deg']:.6f}", f"{x['det_j_dkp']:.6g}",
             f"{x['det_j_ikp']:.6g}") for x in out["solutions"]])
    _say(("certified: " if sol.certified else "NOT certified: ") + sol.reason)


@app.command("cusps")
@_command
def cusps_cmd(design: str = typer.Argument(..., help="design name or file"),
              rho1: float = typer.Option(..., "--rho1", help="the constant input of the section"),
              method: str = typer.Option("elimination", "--method",
                                         help="candidates from the exact eliminant (complete) or from a torus grid (cross-check)"),
              grid: int = typer.Option(241, "--grid", min=41, max=2001, help="torus samples per axis (--method grid)"),
              certificate: bool = typer.Option(False, "--certificate", help="include each cusp's certificate"),
              as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """All cusp points of the joint-space section rho1 = const (certified)."""
    from .optional import EliminationError
    from .section import METHODS, search_cusps

    if method not in METHODS:
        _fail(f"--method: must be one of {', '.join(METHODS)}, got {shown(method)}")
    d = _design(design)
    _check_rho1(d, rho1)
    try:
        found = search_cusps(d, rho1, grid=grid, method=method)
    except EliminationError as exc:
        _fail(f"{exc} (try --method grid)")
    cusps = found.cusps
    rows = [{**c.as_dict(), **({"certificate": c.certificate()} if certificate else {})} for c in cusps]
    if as_json:
        out = {"design": d.name, "rho1": rho1, "cusps": rows, "method": method, "certified": found.certified,
               "reason": found.reason}
        if found.eliminant is not None:
            out["eliminant"] = found.eliminant.as_dict()
        if found.certificate is not None:
            out["certificate"] = found.certificate
        _json(out)
        return
    _table(f"{d.name}: {len(cusps)} cusp points in the section rho1 = {rho1:g}",
           ("#", "rho2", "rho3", "x", "y", "theta [deg]", "branch"),
           [(str(i), f"{c['rho2']:.6f}", f"{c['rho3']:.6f}", f"{c['x']:.6f}", f"{c['y']:.6f}",
             f"{c['theta_deg']:.4f}", c["branch"]) for i, c in enumerate(rows)])
    if found.eliminant is not None:
        e = found.eliminant
        _say(f"eliminant E(x), x = tan(phi/2): degree {e.degree}, {len(e.x_roots)} real roots "
             f"(isolated exactly); {found.candidates} candidates, not cusps:"
             + ("".join(f"\n  {v} x {k}" for k, v in sorted(found.rejected.items(), key=lambda kv: (-kv[1], kv[0])))
                or " none"))
    _say(("certified: " if found.certified else "NOT certified: ") + found.reason)


@app.command("range")
@_command
def range_cmd(design: str = typer.Argument(..., help="design name or file"),
              rho1_min: Optional[float] = typer.Option(None, "--rho1-min", help="default: the design's rho1_range"),
              rho1_max: Optional[float] = typer.Option(None, "--rho1-max"),
              samples: int = typer.Option(61, "--samples", min=2, max=2000, help="sections sampled"),
              method: str = typer.Option("auto", "--method",
                                         help="auto (elimination when python-flint is installed, else grid), elimination, grid: sampled sections counted so; "
                                              "exact: boundaries from the eliminant's critical values (no PRR inputs)"),
              out: Optional[str] = typer.Option(None, "--out", help="also write range.json, cusp_curves.csv and the cusp-curve figure here"),
              overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
              jobs: int = typer.Option(1, "--jobs", min=1, max=256, help="worker processes counting the sections (same result; CPU time about the same, wall time divided)"),
              as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Range of existence: rho1 intervals with their cusp counts (and the cusp curves)."""
    from omniform.files import interrupts_deferred

    from .joint_space import sweep_range

    d = _design(design)
    lo = d.rho1_range[0] if rho1_min is None else rho1_min
    hi = d.rho1_range[1] if rho1_max is None else rho1_max
    for name, v in (("--rho1-min", lo), ("--rho1-max", hi)):
        _check_inputs(d, [v], ("rho1",), name)
    if not lo < hi:
        _fail(f"--rho1-min/--rho1-max: the interval must be increasing, got [{lo}, {hi}]")
    if method not in ("auto", "elimination", "grid", "exact"):
        _fail(f"--method: must be one of auto, elimination, grid, exact, got {shown(method)}")
    if method == "exact" and "PRR" in d.kinds[1:]:
        _fail(f"--method exact: needs a design without PRR legs among legs 2 and 3 ({shown(d.name)} has them; with "
              "rho1 symbolic its eliminant has degree up to 576 in rho1, see docs/cuspidal.md); "
              "--method elimination counts every section exactly")
    if method == "exact" and jobs > 1:
        _fail("--jobs: the exact range runs in one process (its critical values come from one "
              "eliminant); --jobs applies to --method auto, elimination and grid")
    counted: list = []

    def sweep(progress):
        def on_sections(rs, cs):
            counted.extend((float(r), len(c)) for r, c in zip(rs, cs))
            progress(len(counted))

        if method == "exact":
            from .joint_space import exact_range

            return exact_range(d, lo, hi, samples=samples, progress=progress)
        return sweep_range(d, lo, hi, samples=samples, method=method, jobs=jobs, on_sections=on_sections)

    files = ("range.json", "cusp_curves.csv", "cusp_curves.png")
    place = _out_place(out, d, "range", overwrite, "range", files) if out is not None else None
    with (_writing(place, files) if place is not None else contextlib.nullcontext()) as run:
        with _progress("counting cusps") as bar:
            task = bar.add_task(f"{d.name}: range of rho1", total=None)
            try:
                sw = sweep(lambda n: bar.update(task, completed=n))
            except KeyboardInterrupt:
                if run is not None:
                    with interrupts_deferred():
                        run.write_json("range.json", {"design": d.name, "complete": False,
                                                      "rho1_min": lo, "rho1_max": hi, "method": method,
                                                      "sections_counted": [{"rho1": r, "cusps": n} for r, n in counted]})
                raise
        res = sw.as_dict()
        if run is not None:
            from .plots import plot_cusp_curves

            res["out"] = str(run.path)
            run.write_json("range.json", {**res, "complete": True})
            pts = sw.curve_points()
            run.write_text("cusp_curves.csv", "rho1,rho2,rho3\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in pts))
            plot_cusp_curves(sw, run.file("cusp_curves.png"))
    if as_json:
        _json(res)
        return
    exact = sw.method == "exact"
    _table(f"{d.name}: cusp counts over rho1 in [{lo:g}, {hi:g}] ({samples} sections by {sw.method}, edges bisected)",
           ("rho1 from", "rho1 to", "cusps"),
           [(f"{iv['rho1_min']:.10g}" if exact else f"{iv['rho1_min']:.5g}",
             f"{iv['rho1_max']:.10g}" if exact else f"{iv['rho1_max']:.5g}",
             str(iv["cusps"]) + (" (narrow)" if iv.get("narrow") else "")) for iv in res["intervals"]])
    _say(f"cusp points exist for rho1 in {res['existence'] or 'no interval'}")
    if out is not None:
        _say(f"wrote {', '.join(run.saved())} in {run.path}")


@app.command("family")
@_command
def family_cmd(design: str = typer.Argument(..., help="a family design (with a parameter)"),
               rho1: float = typer.Option(..., "--rho1", help="the section"),
               samples: int = typer.Option(25, "--samples", min=2, max=1000, help="parameter values across its range"),
               as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Cusp count of one section against the family parameter."""
    from .joint_space import family_counts

    d = _design(design)
    if d.param_name is None:
        _fail(f"design {shown(d.name)} is not a family (it declares no parameter)")
    _check_rho1(d, rho1)
    vals = np.linspace(*d.param_range, samples)
    counts = family_counts(d, rho1, vals)
    res = {"design": d.name, "parameter": d.param_name, "rho1": rho1,
           "values": vals.tolist(), "cusps": counts.tolist()}
    if as_json:
        _json(res)
        return
    _table(f"{d.name}: cusp points of the section rho1 = {rho1:g} against {d.param_name}",
           (d.param_name, "cusps"), [(f"{v:.4g}", str(c)) for v, c in zip(vals, counts)])


@app.command("analytic")
@_command
def analytic_cmd(design: str = typer.Argument(..., help="design name or file"),
                 rho1: Optional[float] = typer.Option(None, "--rho1", help="also find the section's four-mode points"),
                 as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Does the DKP polynomial factor (an analytic design)? Its degree, factors and geometric class,
    and the points of a section where four assembly modes meet."""
    from .analytic import dkp_structure, four_mode_points

    d = _design(design)
    st = dkp_structure(d)
    res = {"design": d.name, **st.as_dict(), "certified": True,
           "reason": "exact factorisation over Q of P(t; rho) with the inputs symbolic"}
    pts = []
    if rho1 is not None:
        _check_rho1(d, rho1)
        pts = four_mode_points(d, rho1)
        res["rho1"] = rho1
        res["four_mode_points"] = [p_.as_dict() for p_ in pts]
        if st.geometry not in ("similar base and platform", "congruent base and platform"):
            res["four_mode_note"] = "four-mode points are computed for the similar and congruent classes only"
    if as_json:
        _json(res)
        return
    _say(f"{d.name}: " + (f"analytic ({st.geometry or 'factoring DKP polynomial'})" if st.analytic else "not analytic")
         + f"; assembly modes from a polynomial of degree {st.degree} in t = tan(theta/2)")
    for f in st.factors:
        _say(f"  factor of degree {f['degree']}" + (f"^{f['multiplicity']}" if f["multiplicity"] > 1 else "")
             + ("" if f["depends_on_inputs"] else f": {f['factor']} (constant in the inputs: carries no mode)"))
    if st.structure:
        _say("  " + st.structure)
    if rho1 is not None:
        _table(f"{d.name}: {len(pts)} points of the section rho1 = {rho1:g} where four assembly modes meet",
               ("#", "rho2", "rho3", "theta [deg]", "x", "y", "exact"),
               [(str(i), f"{p_.rho2:.6f}", f"{p_.rho3:.6f}", f"{np.degrees(p_.theta):.4f}", f"{p_.X[0]:.6f}",
                 f"{p_.X[1]:.6f}", "yes" if p_.exact else "no") for i, p_ in enumerate(pts)])


#: Largest number of sections a classification may count (samples plus bisections, estimated up front).
MAX_CLASSIFY_SECTIONS = 20000


@app.command("classify")
@_command
def classify_cmd(design: str = typer.Argument(..., help="design name or file"),
                 param: list[str] = typer.Option(..., "--param", help="FIELD=LO:HI[:N] (a design dimension such as "
                                                 "platform.1.0 or legs.1.pivot.0, or the family's parameter); once or twice"),
                 rho1: float = typer.Option(..., "--rho1", help="the section"),
                 refine: int = typer.Option(4, "--refine", min=0, max=20, help="bisections of each boundary"),
                 modes_grid: int = typer.Option(40, "--modes-grid", min=5, max=400,
                                                help="grid of the section on which the maximum number of modes is sampled"),
                 out: Optional[str] = typer.Option(None, "--out", help=_OUT_HELP),
                 overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
                 as_json: bool = typer.Option(False, "--json", help="print classify.json to stdout")):
    """Map over one or two design parameters: the number of cusp points on the section and the
    maximum number of assembly modes, with the boundaries between regions (bisection)."""
    from .classify import classify, parse_parameter, plot_classification

    d = _design(design)
    _check_rho1(d, rho1)
    if not 1 <= len(param) <= 2:
        _fail("--param: give one or two parameters")
    try:
        params = [parse_parameter(t) for t in param]
    except ValueError as exc:
        _fail(str(exc))
    if len({p_[0] for p_ in params}) != len(params):
        _fail("--param: the two parameters must be different fields")
    n = int(np.prod([p_[3] for p_ in params]))
    estimate = n + 2 * refine * (params[0][3] - 1) * (params[1][3] if len(params) == 2 else 1)
    if estimate > MAX_CLASSIFY_SECTIONS:
        _fail(f"--param: this map counts up to {estimate} sections (samples and bisections), beyond "
              f"{MAX_CLASSIFY_SECTIONS}; lower N or --refine")
    from .classify import member, _data

    for f, lo, hi, _n in params:  # every corner must be a valid design: refused up front, the field named
        for v in (lo, hi):
            vals = {f: v}
            fv = vals.pop(d.param_name, None) if d.param_name else None
            member(_data(d), vals, fv if fv is not None else (d.param_value if d.param_name else None))
    names = ["classify.json", "classify.png"]
    place = _out_place(out, d, "classify", overwrite, "classify", names)
    with _progress("classifying") as bar:
        task = bar.add_task(f"{d.name}: map over {', '.join(p_[0] for p_ in params)}", total=None)
        cl = classify(d, params, rho1, refine=refine, modes_grid=modes_grid,
                      progress=lambda k: bar.update(task, completed=k))
    res = cl.as_dict()
    with _writing(place, names) as run:
        run.write_json("classify.json", res)
        plot_classification(cl, run.file("classify.png"))
    res["files"] = {"json": str(run.path / "classify.json"), "figure": str(run.path / "classify.png")}
    if as_json:
        _json(res)
        return
    _say(f"{d.name}: section rho1 = {rho1:g}, {n} samples + bisections in {cl.seconds:.1f} s CPU")
    if len(params) == 1:
        f, v = cl.params[0]
        _table("cusp points and maximum assembly modes", (f, "cusps", "certified", "max modes (sampled)"),
               [(f"{x:.6g}", str(c), "yes" if ok else "no", str(m)) for x, c, ok, m in
                zip(v, cl.cusps, cl.certified, cl.modes)])
    for bnd in cl.boundaries:
        at = ", ".join(f"{k} = {v:g}" for k, v in bnd["at"].items())
        _say(f"  {bnd['quantity']}: {bnd['from']} -> {bnd['to']} for {bnd['parameter']} in "
             f"[{bnd['bracket'][0]:.6g}, {bnd['bracket'][1]:.6g}]{' at ' + at if at else ''} ({bnd['method']})")
    _say(("certified: " if res["certified"] else "NOT certified: ") + res["reason"])
    _say(f"wrote {res['files']['json']}, {res['files']['figure']}")


@app.command("conditions")
@_command
def conditions_cmd(design: str = typer.Argument(..., help="design name or file"),
                   latex: bool = typer.Option(False, "--latex", help="print LaTeX"),
                   as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """The defining conditions of cusp points in closed form (DKP polynomial, triple root, det DG)."""
    from .conditions import conditions_dict, conditions_latex

    d = _design(design)
    if latex and as_json:
        _fail("choose one of --latex and --json")
    if latex:
        sys.stdout.write(conditions_latex(d))
        return
    res = conditions_dict(d)
    if as_json:
        _json(res)
        return
    out_console.print(Text(d.name, style="bold") + Text(f": DKP polynomial of degree {res['dkp_polynomial']['degree']} "
                                                        "in t = tan(theta/2)"), highlight=False)
    for k, c in enumerate(res["dkp_polynomial"]["coefficients_highest_first"]):
        _say(f"  p{res['dkp_polynomial']['degree'] - k} = {c}")
    _say(f"cusps: {res['triple_root']['meaning']}")
    _say(f"section: {res['section']['meaning']}")
    for key in ("F2", "F3", "S"):
        _say(f"  {key} = {res['section'][key]}")
    _say(f"  C: {len(res['section']['C'])} characters (use --json or --latex)")


#: Smallest and largest loop radius of ``transition --radius``, relative to the section's scale
#: (the design's size plus the cusp's inputs): below, the three modes of the wedge lie closer
#: together than double precision separates them; above, the loop leaves the manipulator's scale.
RADIUS_RANGE = (1e-6, 10.0)


def _section_cusps(d, rho1):
    from .section import find_cusps

    return find_cusps(d, rho1)


def _pick_cusp(d, rho1, cusp, cusps):
    if not 0 <= cusp < len(cusps):
        _fail(f"--cusp {cusp}: out of range, the section rho1 = {rho1:g} of {shown(d.name)} has {len(cusps)} cusp point(s)"
              + (f" (0..{len(cusps) - 1})" if cusps else ""))


def _check_radius(d, radius, c) -> None:
    if radius is not None:
        scale = d.size + abs(c.rho2) + abs(c.rho3)
        lo, hi = RADIUS_RANGE[0] * scale, RADIUS_RANGE[1] * scale
        if not lo <= radius <= hi:
            _fail(f"--radius: {radius:g} is outside [{lo:.3g}, {hi:.3g}] ({RADIUS_RANGE[0]:g} to {RADIUS_RANGE[1]:g} "
                  "times the section's scale: the design's size plus the cusp's inputs)")


def _plan(d, rho1, cusp, radius, cusps):
    from .transition import plan_transition

    try:
        return plan_transition(d, rho1, cusp, radius=radius, cusps=cusps)
    except RuntimeError as exc:
        _fail(str(exc), EXIT_FAILURE)


def _pick_four_mode(d, rho1, index):
    from .analytic import four_mode_points

    pts = four_mode_points(d, rho1)
    if not 0 <= index < len(pts):
        _fail(f"--four-mode {index}: out of range, the section rho1 = {rho1:g} of {shown(d.name)} has {len(pts)} "
              "four-mode point(s) (see cuspidal analytic DESIGN --rho1)")
    return pts[index]


def _plan_four(d, rho1, point, radius):
    from .transition import NoTransition, plan_loop

    try:
        return plan_loop(d, rho1, (point.rho2, point.rho3), point.X, radius=radius)
    except NoTransition as exc:
        _fail(str(exc), EXIT_FAILURE)


def _transition_ok(tr) -> bool:
    return bool(tr.path.completed and tr.assembly_mode_changed and tr.path.det_j_dkp_sign_constant)


def _transition_failure(tr) -> str:
    why = ("the continuation did not complete the loop" if not tr.path.completed
           else "det J_DKP changed sign along the loop" if not tr.path.det_j_dkp_sign_constant
           else "the loop returned to its start mode")
    return (f"no nonsingular assembly-mode change around this cusp at loop radius {tr.radius:.4g}: {why}"
            " (try another --radius, or none for the automatic choice)")


@app.command("transition")
@_command
def transition_cmd(design: str = typer.Argument(..., help="design name or file"),
                   rho1: float = typer.Option(..., "--rho1", help="the section"),
                   cusp: Optional[int] = typer.Option(None, "--cusp", help="index of the cusp in `cuspidal cusps`"),
                   four_mode: Optional[int] = typer.Option(None, "--four-mode", help="index of a four-mode point in `cuspidal analytic --rho1` (instead of a cusp)"),
                   radius: Optional[float] = typer.Option(None, "--radius", help="loop radius (default: from the neighbouring cusps)"),
                   out: Optional[str] = typer.Option(None, "--out", help=_OUT_HELP),
                   overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
                   animate: bool = typer.Option(False, "--animate", help="also write the animation"),
                   fmt: str = typer.Option("auto", "--format", help="animation format: auto, mp4 or gif"),
                   as_json: bool = typer.Option(False, "--json", help="print transition.json to stdout")):
    """A nonsingular assembly-mode change: a closed loop around one cusp, tracked by continuation.

    Exit code 1 (with the files written) when the loop found does not change assembly mode
    without crossing a singularity."""
    from .plots import plot_transition

    d = _design(design)
    _check_rho1(d, rho1)
    if radius is not None and not np.isfinite(radius):
        _fail(f"--radius: must be a finite positive number, got {radius}")
    if fmt not in ("auto", "mp4", "gif"):
        _fail(f"--format: must be auto, mp4 or gif, got {shown(fmt)}")
    if animate and fmt == "auto":
        from .animate import mp4_available

        fmt = "mp4" if mp4_available() else "gif"
    if (cusp is None) == (four_mode is None):
        _fail("give one of --cusp and --four-mode")
    names = ["transition.json", "transition.png"] + ([f"transition.{fmt}"] if animate else [])
    what = f"cusp-{cusp}" if cusp is not None else f"four-mode-{four_mode}"
    place = _out_place(out, d, f"transition-rho1-{rho1:g}-{what}", overwrite, "transition", names)
    if cusp is not None:
        cusps = _section_cusps(d, rho1)
        _pick_cusp(d, rho1, cusp, cusps)
        _check_radius(d, radius, cusps[cusp])
        tr = _plan(d, rho1, cusp, radius, cusps)
    else:  # the loop first: the section's cusps (for the figure only) are not counted for a refused loop
        tr = _plan_four(d, rho1, _pick_four_mode(d, rho1, four_mode), radius)
        cusps = _section_cusps(d, rho1)
    res = tr.as_dict()
    with _writing(place, names) as run:
        run.write_json("transition.json", res)
        plot_transition(d, tr, cusps, run.file("transition.png"))
        if animate:
            from .animate import animate_transition

            animate_transition(d, tr, run.file(f"transition.{fmt}"), fmt=fmt)
        files = {k: str(run.path / n) for k, n in zip(("json", "figure", "animation"), names)}
    if as_json:
        _json({**res, "files": files})
    else:
        st, en = res["start_solution"], res["end_solution"]
        _say(f"{d.name}, section rho1 = {rho1:g}, {tr.centre_kind} {cusp if cusp is not None else four_mode} at (rho2, rho3) = ({tr.cusp.rho2:.6f}, {tr.cusp.rho3:.6f}); "
             f"loop radius {tr.radius:.4g}, start rho = {np.round(tr.start_rho, 6).tolist()}\n"
             f"  start {st['mode']} theta = {st['theta_deg']:.4f} deg  ->  end {en['mode']} theta = {en['theta_deg']:.4f} deg\n"
             f"  assembly mode changed: {res['assembly_mode_changed']}; det J_DKP sign constant: {res['det_j_dkp_sign_constant']}"
             f" (min |det J_DKP| = {res['min_abs_det_j_dkp']:.4g}); det J_IKP sign constant: {res['det_j_ikp_sign_constant']}\n"
             f"  wrote {', '.join(files.values())}")
    if not _transition_ok(tr):
        _fail(_transition_failure(tr), EXIT_FAILURE)


@app.command("plot")
@_command
def plot_cmd(design: str = typer.Argument(..., help="design name or file"),
             rho1: Optional[float] = typer.Option(None, "--rho1", help="the section (default: the design's example)"),
             what: str = typer.Option("section,surface,curves", "--what", help="comma list of section, surface, curves"),
             samples: int = typer.Option(41, "--samples", min=2, max=2000, help="sections for the cusp curves"),
             out: Optional[str] = typer.Option(None, "--out", help=_OUT_HELP),
             overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
             as_json: bool = typer.Option(False, "--json", help="print the files written as JSON")):
    """Figures: singular curves of a section with cusps and mode counts, its configuration-space
    surface, the cusp curves in 3-D joint space."""
    from .plots import plot_cusp_curves, plot_section, plot_surface, singular_curves

    d = _design(design)
    rho1 = d.example_rho1 if rho1 is None else rho1
    if rho1 is None:
        _fail("--rho1: the design has no example section, give one")
    _check_rho1(d, rho1)
    kinds = [w.strip() for w in what.split(",") if w.strip()]
    bad = [w for w in kinds if w not in ("section", "surface", "curves")]
    if bad or not kinds:
        _fail(f"--what: unknown figure(s) {shown(','.join(bad) or what)}; choose from section, surface, curves")
    names = {"section": f"section_rho1_{rho1:g}.png", "surface": f"surface_rho1_{rho1:g}.png",
             "curves": "cusp_curves.png"}
    files = {}
    place = _out_place(out, d, "figures", overwrite, "plot", [names[k] for k in kinds])
    with _writing(place, [names[k] for k in kinds]) as run:
        cusps = _section_cusps(d, rho1) if {"section", "surface"} & set(kinds) else []
        curves = singular_curves(d, rho1) if {"section", "surface"} & set(kinds) else None
        if "section" in kinds:
            files["section"] = str(plot_section(d, rho1, cusps, run.file(names["section"]), curves=curves))
        if "surface" in kinds:
            files["surface"] = str(plot_surface(d, rho1, cusps, run.file(names["surface"]), curves=curves))
        if "curves" in kinds:
            from .joint_space import sweep_range

            sw = sweep_range(d, samples=samples)
            files["curves"] = str(plot_cusp_curves(sw, run.file(names["curves"]), rho1_mark=rho1))
    if as_json:
        _json({"design": d.name, "rho1": rho1, "files": files})
        return
    for k, v in files.items():
        _say(f"{k}: {v}")


@app.command("animate")
@_command
def animate_cmd(design: str = typer.Argument(..., help="design name or file"),
                rho1: float = typer.Option(..., "--rho1", help="the section"),
                cusp: int = typer.Option(0, "--cusp", help="index of the cusp in `cuspidal cusps`"),
                radius: Optional[float] = typer.Option(None, "--radius", help="loop radius (default: from the neighbouring cusps)"),
                out: Optional[str] = typer.Option(None, "--out", help=_OUT_HELP),
                overwrite: bool = typer.Option(False, "--overwrite", help=_OVERWRITE_HELP),
                fmt: str = typer.Option("auto", "--format", help="auto, mp4 or gif"),
                frames: int = typer.Option(90, "--frames", min=2, max=2000),
                as_json: bool = typer.Option(False, "--json", help="print the file written as JSON")):
    """The video: left the manipulator moving around a cusp, right its path on the configuration-space surface."""
    from .animate import animate_transition, mp4_available

    d = _design(design)
    _check_rho1(d, rho1)
    if radius is not None and not np.isfinite(radius):
        _fail(f"--radius: must be a finite positive number, got {radius}")
    if fmt not in ("auto", "mp4", "gif"):
        _fail(f"--format: must be auto, mp4 or gif, got {shown(fmt)}")
    if fmt == "auto":
        fmt = "mp4" if mp4_available() else "gif"
    name = f"transition.{fmt}"
    place = _out_place(out, d, f"transition-rho1-{rho1:g}-cusp-{cusp}", overwrite, "animate", [name])
    cusps = _section_cusps(d, rho1)
    _pick_cusp(d, rho1, cusp, cusps)
    _check_radius(d, radius, cusps[cusp])
    tr = _plan(d, rho1, cusp, radius, cusps)
    if not _transition_ok(tr):
        _fail(_transition_failure(tr), EXIT_FAILURE)
    with _writing(place, [name]) as run:
        f = animate_transition(d, tr, run.file(name), frames=frames, fmt=fmt)
    if as_json:
        _json({"design": d.name, "rho1": rho1, "cusp": cusp, "file": str(f)})
        return
    _say(f"wrote {f}")


def main() -> None:
    """Entry point of the ``cuspidal`` console script (exit codes: 0 ok, 1 failure, 2 usage,
    3 bad input, 130 interrupted; see :func:`_command`)."""
    try:
        app(standalone_mode=True)
    except KeyboardInterrupt:  # between commands' own handlers (start-up, argument parsing)
        console.print(_plain("interrupted"), highlight=False)
        raise SystemExit(EXIT_INTERRUPTED) from None


if __name__ == "__main__":
    sys.exit(main())
