"""The ``cuspidal`` command line: designs, DKP, cusp points, range, conditions, transitions, figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from .design import DesignError, builtin_designs, load_design

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Cusp points and nonsingular assembly-mode changes of 3-DOF planar parallel manipulators "
    "(after Hernandez, Altuzarra, Petuya, Macho, IEEE T-RO 2009; kinematics reconstructed).",
)
design_app = typer.Typer(no_args_is_help=True, help="Inspect one design.")
app.add_typer(design_app, name="design")

#: Exit codes, as in omniform.
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BAD_INPUT = 0, 1, 2, 3

console = Console(stderr=True)
out_console = Console()
if not out_console.is_terminal:
    out_console.width = 120


def _fail(message: str, code: int = EXIT_BAD_INPUT):
    console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True, markup=True)
    raise typer.Exit(code)


def _design(name: str):
    try:
        return load_design(name)
    except DesignError as exc:
        _fail(str(exc))


def _json(obj) -> None:
    out_console.print_json(json.dumps(obj))


def _parse_rho(text: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        _fail(f"--rho: expected three comma-separated numbers R1,R2,R3, got {text!r}")
    if len(vals) != 3 or not all(np.isfinite(vals)):
        _fail(f"--rho: expected three finite numbers R1,R2,R3, got {text!r}")
    return np.array(vals)


def _check_rho1(design, rho1: float) -> None:
    if not np.isfinite(rho1):
        _fail(f"--rho1: must be a finite number, got {rho1}")
    if design.kinds[0] == "RPR" and rho1 <= 0:
        _fail(f"--rho1: leg 1 is an RPR leg, its length must be positive, got {rho1}")


def _out_dir(out: Optional[Path], design, what: str) -> Path:
    d = out or Path("runs") / "cuspidal" / design.name / what
    d.mkdir(parents=True, exist_ok=True)
    return d


@app.command("designs")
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
    t = Table(title="designs")
    for col in ("name", "legs", "family parameter", "provenance"):
        t.add_column(col)
    for r in rows:
        t.add_row(r["name"], r["legs"], r["family_parameter"] or "", r["provenance"])
    out_console.print(t)


@design_app.command("show")
def design_show(name: str = typer.Argument(..., help="built-in name, a YAML path, or NAME@VALUE for a family member"),
                as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Print one design."""
    d = _design(name)
    s = d.summary()
    if as_json:
        _json(s)
        return
    out_console.print(f"[bold]{d.name}[/] — {d.provenance}\n{d.description}")
    for i, leg in enumerate(s["legs"]):
        out_console.print(f"  leg {i + 1}: {leg}  platform point b{i + 1} = {s['platform'][i]}")
    if d.param_name:
        out_console.print(f"  family parameter {d.param_name} = {d.param_value} in {list(d.param_range)}")
    out_console.print(f"  rho1 range for `cuspidal range`: {list(d.rho1_range)}")


@app.command("dkp")
def dkp_cmd(design: str = typer.Argument(..., help="design name or file"),
            rho: str = typer.Option(..., "--rho", help="inputs R1,R2,R3"),
            as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Direct kinematics: all real assembly modes at one input."""
    from .dkp import solve_dkp

    d = _design(design)
    r = _parse_rho(rho)
    sol = solve_dkp(d, r)
    if len(sol) == 0:
        _fail(f"no real assembly mode at rho = {r.tolist()} for design {d.name!r}")
    out = {"design": d.name, "rho": r.tolist(), "solutions": sol.as_dicts()}
    if as_json:
        _json(out)
        return
    t = Table(title=f"{d.name}: {len(sol)} real assembly modes at rho = {r.tolist()}")
    for col in ("mode", "x", "y", "theta [deg]", "det J_DKP", "det J_IKP"):
        t.add_column(col, justify="right")
    for s in out["solutions"]:
        t.add_row(s["mode"], f"{s['x']:.6f}", f"{s['y']:.6f}", f"{s['theta_deg']:.6f}",
                  f"{s['det_j_dkp']:.6g}", f"{s['det_j_ikp']:.6g}")
    out_console.print(t)


@app.command("cusps")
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
        _fail(f"--method: must be one of {', '.join(METHODS)}, got {method!r}")
    d = _design(design)
    _check_rho1(d, rho1)
    try:
        found = search_cusps(d, rho1, grid=grid, method=method)
    except EliminationError as exc:
        _fail(f"{exc} (try --method grid)")
    cusps = found.cusps
    rows = [{**c.as_dict(), **({"certificate": c.certificate()} if certificate else {})} for c in cusps]
    if as_json:
        out = {"design": d.name, "rho1": rho1, "cusps": rows, "method": method}
        if found.eliminant is not None:
            out["eliminant"] = found.eliminant.as_dict()
        _json(out)
        return
    t = Table(title=f"{d.name}: {len(cusps)} cusp points in the section rho1 = {rho1:g}")
    for col in ("#", "rho2", "rho3", "x", "y", "theta [deg]", "branch"):
        t.add_column(col, justify="right")
    for i, c in enumerate(rows):
        t.add_row(str(i), f"{c['rho2']:.6f}", f"{c['rho3']:.6f}", f"{c['x']:.6f}", f"{c['y']:.6f}",
                  f"{c['theta_deg']:.4f}", c["branch"])
    out_console.print(t)
    if found.eliminant is not None:
        e = found.eliminant
        out_console.print(f"eliminant E(x), x = tan(phi/2): degree {e.degree}, {len(e.x_roots)} real roots "
                          f"(isolated exactly); {found.candidates} candidates, dropped: "
                          + (", ".join(f"{k} {v}" for k, v in sorted(found.rejected.items())) or "none"))


@app.command("range")
def range_cmd(design: str = typer.Argument(..., help="design name or file"),
              rho1_min: Optional[float] = typer.Option(None, "--rho1-min", help="default: the design's rho1_range"),
              rho1_max: Optional[float] = typer.Option(None, "--rho1-max"),
              samples: int = typer.Option(61, "--samples", min=2, max=2000, help="sections sampled"),
              method: str = typer.Option("auto", "--method",
                                         help="auto (elimination when python-flint is installed, else grid), elimination, grid: sampled sections counted so; "
                                              "exact: boundaries from the eliminant's critical values (no PRR inputs)"),
              out: Optional[Path] = typer.Option(None, "--out", help="also write range.json and the cusp-curve figure here"),
              jobs: int = typer.Option(1, "--jobs", min=1, help="worker processes counting the sections (same result; CPU time about the same, wall time divided)"),
              as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Range of existence: rho1 intervals with their cusp counts (and the cusp curves)."""
    from .joint_space import sweep_range

    d = _design(design)
    lo = d.rho1_range[0] if rho1_min is None else rho1_min
    hi = d.rho1_range[1] if rho1_max is None else rho1_max
    if not lo < hi:
        _fail(f"--rho1-min/--rho1-max: the interval must be increasing, got [{lo}, {hi}]")
    if d.kinds[0] == "RPR" and lo <= 0:
        _fail(f"--rho1-min: leg 1 is an RPR leg, its length must be positive, got {lo}")
    if method not in ("auto", "elimination", "grid", "exact"):
        _fail(f"--method: must be one of auto, elimination, grid, exact, got {method!r}")
    if method == "exact" and "PRR" in d.kinds[1:]:
        _fail(f"--method exact: needs a design without PRR legs among legs 2 and 3 ({d.name!r} has them; with "
              "rho1 symbolic its eliminant has degree up to 576 in rho1, see docs/cuspidal.md); "
              "--method elimination counts every section exactly")
    if method == "exact" and jobs > 1:
        _fail("--jobs: the exact range runs in one process (its critical values come from one "
              "eliminant); --jobs applies to --method auto, elimination and grid")
    if method == "exact":
        from .joint_space import exact_range

        sw = exact_range(d, lo, hi, samples=samples)
    else:
        sw = sweep_range(d, lo, hi, samples=samples, method=method, jobs=jobs)
    res = sw.as_dict()
    if out is not None:
        from .plots import plot_cusp_curves

        o = _out_dir(out, d, "range")
        (o / "range.json").write_text(json.dumps(res, indent=1))
        np.savetxt(o / "cusp_curves.csv", sw.curve_points(), delimiter=",", header="rho1,rho2,rho3", comments="")
        plot_cusp_curves(sw, o / "cusp_curves.png")
        res["out"] = str(o)
    if as_json:
        _json(res)
        return
    t = Table(title=f"{d.name}: cusp counts over rho1 in [{lo:g}, {hi:g}] ({samples} sections by {sw.method}, edges bisected)")
    for col in ("rho1 from", "rho1 to", "cusps"):
        t.add_column(col, justify="right")
    for iv in res["intervals"]:
        t.add_row(f"{iv['rho1_min']:.10g}" if sw.method == "exact" else f"{iv['rho1_min']:.5g}",
                  f"{iv['rho1_max']:.10g}" if sw.method == "exact" else f"{iv['rho1_max']:.5g}",
                  str(iv["cusps"]) + (" (narrow)" if iv.get("narrow") else ""))
    out_console.print(t)
    out_console.print(f"cusp points exist for rho1 in {res['existence'] or 'no interval'}")


@app.command("family")
def family_cmd(design: str = typer.Argument(..., help="a family design (with a parameter)"),
               rho1: float = typer.Option(..., "--rho1", help="the section"),
               samples: int = typer.Option(25, "--samples", min=2, max=1000, help="parameter values across its range"),
               as_json: bool = typer.Option(False, "--json", help="print as JSON")):
    """Cusp count of one section against the family parameter."""
    from .joint_space import family_counts

    d = _design(design)
    if d.param_name is None:
        _fail(f"design {d.name!r} is not a family (it declares no parameter)")
    _check_rho1(d, rho1)
    vals = np.linspace(*d.param_range, samples)
    counts = family_counts(d, rho1, vals)
    res = {"design": d.name, "parameter": d.param_name, "rho1": rho1,
           "values": vals.tolist(), "cusps": counts.tolist()}
    if as_json:
        _json(res)
        return
    t = Table(title=f"{d.name}: cusp points of the section rho1 = {rho1:g} against {d.param_name}")
    t.add_column(d.param_name, justify="right")
    t.add_column("cusps", justify="right")
    for v, c in zip(vals, counts):
        t.add_row(f"{v:.4g}", str(c))
    out_console.print(t)


@app.command("conditions")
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
        sys.stdout.write(json.dumps(res, indent=1) + "\n")
        return
    out_console.print(f"[bold]{d.name}[/]: DKP polynomial of degree {res['dkp_polynomial']['degree']} in t = tan(theta/2)")
    for k, c in enumerate(res["dkp_polynomial"]["coefficients_highest_first"]):
        out_console.print(f"  p{res['dkp_polynomial']['degree'] - k} = {c}", soft_wrap=True)
    out_console.print(f"cusps: {res['triple_root']['meaning']}")
    out_console.print(f"section: {res['section']['meaning']}")
    for key in ("F2", "F3", "S"):
        out_console.print(f"  {key} = {res['section'][key]}", soft_wrap=True)
    out_console.print(f"  C: {len(res['section']['C'])} characters (use --json or --latex)")


@app.command("transition")
def transition_cmd(design: str = typer.Argument(..., help="design name or file"),
                   rho1: float = typer.Option(..., "--rho1", help="the section"),
                   cusp: int = typer.Option(..., "--cusp", help="index of the cusp in `cuspidal cusps`"),
                   radius: Optional[float] = typer.Option(None, "--radius", help="loop radius (default: from the neighbouring cusps)"),
                   out: Optional[Path] = typer.Option(None, "--out", help="output directory"),
                   animate: bool = typer.Option(False, "--animate", help="also write the animation"),
                   fmt: str = typer.Option("auto", "--format", help="animation format: auto, mp4 or gif"),
                   as_json: bool = typer.Option(False, "--json", help="print transition.json to stdout")):
    """A nonsingular assembly-mode change: a closed loop around one cusp, tracked by continuation."""
    from .plots import plot_transition
    from .section import find_cusps
    from .transition import plan_transition

    d = _design(design)
    _check_rho1(d, rho1)
    if radius is not None and not (np.isfinite(radius) and radius > 0):
        _fail(f"--radius: must be a positive number, got {radius}")
    if fmt not in ("auto", "mp4", "gif"):
        _fail(f"--format: must be auto, mp4 or gif, got {fmt!r}")
    cusps = find_cusps(d, rho1)
    if not 0 <= cusp < len(cusps):
        _fail(f"--cusp {cusp}: out of range, the section rho1 = {rho1:g} of {d.name!r} has {len(cusps)} cusp point(s)"
              + (f" (0..{len(cusps) - 1})" if cusps else ""))
    try:
        tr = plan_transition(d, rho1, cusp, radius=radius, cusps=cusps)
    except RuntimeError as exc:
        _fail(str(exc), EXIT_FAILURE)
    o = _out_dir(out, d, f"transition_rho1_{rho1:g}_cusp_{cusp}")
    res = tr.as_dict()
    (o / "transition.json").write_text(json.dumps(res, indent=1))
    fig = plot_transition(d, tr, cusps, o / "transition.png")
    files = {"json": str(o / "transition.json"), "figure": str(fig)}
    if animate:
        from .animate import animate_transition

        files["animation"] = str(animate_transition(d, tr, o / "transition", fmt=fmt))
    if as_json:
        _json({**res, "files": files})
        return
    st, en = res["start_solution"], res["end_solution"]
    out_console.print(
        f"{d.name}, section rho1 = {rho1:g}, cusp {cusp} at (rho2, rho3) = ({tr.cusp.rho2:.6f}, {tr.cusp.rho3:.6f}); "
        f"loop radius {tr.radius:.4g}, start rho = {np.round(tr.start_rho, 6).tolist()}\n"
        f"  start {st['mode']} theta = {st['theta_deg']:.4f} deg  →  end {en['mode']} theta = {en['theta_deg']:.4f} deg\n"
        f"  assembly mode changed: {res['assembly_mode_changed']}; det J_DKP sign constant: {res['det_j_dkp_sign_constant']}"
        f" (min |det J_DKP| = {res['min_abs_det_j_dkp']:.4g}); det J_IKP sign constant: {res['det_j_ikp_sign_constant']}\n"
        f"  wrote {', '.join(files.values())}")


@app.command("plot")
def plot_cmd(design: str = typer.Argument(..., help="design name or file"),
             rho1: Optional[float] = typer.Option(None, "--rho1", help="the section (default: the design's example)"),
             what: str = typer.Option("section,surface,curves", "--what", help="comma list of section, surface, curves"),
             samples: int = typer.Option(41, "--samples", min=2, max=2000, help="sections for the cusp curves"),
             out: Optional[Path] = typer.Option(None, "--out", help="output directory"),
             as_json: bool = typer.Option(False, "--json", help="print the files written as JSON")):
    """Figures: singular curves of a section with cusps and mode counts, its configuration-space
    surface, the cusp curves in 3-D joint space."""
    from .plots import plot_cusp_curves, plot_section, plot_surface, singular_curves
    from .section import find_cusps

    d = _design(design)
    rho1 = d.example_rho1 if rho1 is None else rho1
    if rho1 is None:
        _fail("--rho1: the design has no example section, give one")
    _check_rho1(d, rho1)
    kinds = [w.strip() for w in what.split(",") if w.strip()]
    bad = [w for w in kinds if w not in ("section", "surface", "curves")]
    if bad or not kinds:
        _fail(f"--what: unknown figure(s) {bad or what!r}; choose from section, surface, curves")
    o = _out_dir(out, d, "figures")
    files = {}
    cusps = find_cusps(d, rho1) if {"section", "surface"} & set(kinds) else []
    curves = singular_curves(d, rho1) if {"section", "surface"} & set(kinds) else None
    if "section" in kinds:
        files["section"] = str(plot_section(d, rho1, cusps, o / f"section_rho1_{rho1:g}.png", curves=curves))
    if "surface" in kinds:
        files["surface"] = str(plot_surface(d, rho1, cusps, o / f"surface_rho1_{rho1:g}.png", curves=curves))
    if "curves" in kinds:
        from .joint_space import sweep_range

        sw = sweep_range(d, samples=samples)
        files["curves"] = str(plot_cusp_curves(sw, o / "cusp_curves.png", rho1_mark=rho1))
    if as_json:
        _json({"design": d.name, "rho1": rho1, "files": files})
        return
    for k, v in files.items():
        out_console.print(f"{k}: {v}")


@app.command("animate")
def animate_cmd(design: str = typer.Argument(..., help="design name or file"),
                rho1: float = typer.Option(..., "--rho1", help="the section"),
                cusp: int = typer.Option(0, "--cusp", help="index of the cusp in `cuspidal cusps`"),
                out: Optional[Path] = typer.Option(None, "--out", help="output directory"),
                fmt: str = typer.Option("auto", "--format", help="auto, mp4 or gif"),
                frames: int = typer.Option(90, "--frames", min=2, max=2000),
                as_json: bool = typer.Option(False, "--json", help="print the file written as JSON")):
    """The video: left the manipulator moving around a cusp, right its path on the configuration-space surface."""
    from .animate import animate_transition
    from .section import find_cusps
    from .transition import plan_transition

    d = _design(design)
    _check_rho1(d, rho1)
    if fmt not in ("auto", "mp4", "gif"):
        _fail(f"--format: must be auto, mp4 or gif, got {fmt!r}")
    cusps = find_cusps(d, rho1)
    if not 0 <= cusp < len(cusps):
        _fail(f"--cusp {cusp}: out of range, the section rho1 = {rho1:g} of {d.name!r} has {len(cusps)} cusp point(s)")
    try:
        tr = plan_transition(d, rho1, cusp, cusps=cusps)
    except RuntimeError as exc:
        _fail(str(exc), EXIT_FAILURE)
    o = _out_dir(out, d, f"transition_rho1_{rho1:g}_cusp_{cusp}")
    f = animate_transition(d, tr, o / "transition", frames=frames, fmt=fmt)
    if as_json:
        _json({"design": d.name, "rho1": rho1, "cusp": cusp, "file": str(f)})
        return
    out_console.print(f"wrote {f}")


def main() -> None:
    """Entry point of the ``cuspidal`` console script.

    A command that needs an extra that is not installed (the exact elimination: python-flint)
    says which, exit code 1.
    """
    from .optional import MissingExtra

    try:
        app(standalone_mode=True)
    except MissingExtra as exc:
        console.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        raise SystemExit(1) from None


if __name__ == "__main__":
    sys.exit(main())
