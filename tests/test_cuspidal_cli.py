"""The cuspidal command line: JSON shapes, exit code 3 for bad input with a message, no traceback."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cuspidal.cli import app

runner = CliRunner()


def _run(*args):
    res = runner.invoke(app, list(args))
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res


def _json(*args):
    res = _run(*args, "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_designs_and_show():
    names = [d["name"] for d in _json("designs")["designs"]]
    assert {"ipc-3rpr", "rpr2prr-d1", "rpr2prr-family"} <= set(names)
    s = _json("design", "show", "rpr2prr-d1")
    assert s["legs"][1]["type"] == "PRR" and s["legs"][1]["link"] == 1.5


def test_dkp_json():
    out = _json("dkp", "ipc-3rpr", "--rho", "14.98,15.38,12")
    assert out["design"] == "ipc-3rpr" and out["rho"] == [14.98, 15.38, 12.0]
    assert len(out["solutions"]) == 6
    assert set(out["solutions"][0]) == {"x", "y", "theta_deg", "det_j_dkp", "det_j_ikp", "mode"}


def test_cusps_json():
    out = _json("cusps", "ipc-3rpr", "--rho1", "17")
    assert out["rho1"] == 17 and len(out["cusps"]) == 6
    assert set(out["cusps"][0]) == {"rho2", "rho3", "x", "y", "theta_deg", "branch", "certified"}
    assert out["method"] == "elimination" and out["eliminant"]["real_roots"] >= len(out["cusps"])
    assert out["certified"] is True and all(c["certified"] for c in out["cusps"]) and out["reason"]
    grid = _json("cusps", "ipc-3rpr", "--rho1", "17", "--method", "grid")
    assert [c["rho2"] for c in grid["cusps"]] == pytest.approx([c["rho2"] for c in out["cusps"]], abs=1e-9)
    assert grid["certified"] is False and "grid" in grid["reason"]


def test_conditions_export():
    out = _json("conditions", "rpr2prr-d1")
    assert out["dkp_polynomial"]["degree"] == 6 and len(out["dkp_polynomial"]["coefficients_highest_first"]) == 7
    assert {"F2", "F3", "S", "C", "N"} <= set(out["section"])
    tex = _run("conditions", "rpr2prr-d1", "--latex")
    assert tex.exit_code == 0 and r"\begin{align*}" in tex.stdout and "rho_{2}" in tex.stdout


@pytest.mark.slow
def test_transition_writes_json_and_figure(tmp_path):
    out = _json("transition", "rpr2prr-d1", "--rho1", "1", "--cusp", "0", "--out", str(tmp_path))
    for key in ("start_rho", "loop", "start_solution", "end_solution", "assembly_mode_changed",
                "min_abs_det_j_dkp", "det_j_dkp_sign_constant", "det_j_ikp_sign_constant"):
        assert key in out
    assert out["assembly_mode_changed"] and out["det_j_dkp_sign_constant"]
    saved = json.loads((tmp_path / "transition.json").read_text())
    assert saved["end_solution"] == out["end_solution"]
    assert (tmp_path / "transition.png").stat().st_size > 10_000


@pytest.mark.slow
def test_range_json_small_interval():
    out = _json("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "3")
    assert out["method"] == "elimination"
    assert out["intervals"][0]["rho1_min"] == 16 and out["intervals"][-1]["rho1_max"] == 18
    assert all(iv["cusps"] == 6 for iv in out["intervals"])
    assert out["existence"] == [[16.0, 18.0]]


def test_range_jobs_gives_the_same_json():
    """``--jobs 2`` (two worker processes) reports what one process reports, count changes included."""
    args = ("range", "ipc-3rpr", "--rho1-min", "1", "--rho1-max", "30", "--samples", "7")
    one, two = _json(*args), _json(*args, "--jobs", "2")
    assert len(one["intervals"]) >= 2 and one == two


@pytest.mark.parametrize(
    "args, needle",
    [
        (("dkp", "no-such", "--rho", "1,2,3"), "no design"),
        (("dkp", "ipc-3rpr", "--rho", "1,2"), "--rho"),
        (("dkp", "ipc-3rpr", "--rho", "a,b,c"), "--rho"),
        (("dkp", "ipc-3rpr", "--rho", "1,1,1"), "no real assembly mode"),
        (("cusps", "ipc-3rpr", "--rho1", "-2"), "--rho1"),
        (("transition", "ipc-3rpr", "--rho1", "17", "--cusp", "42"), "out of range"),
        (("conditions", "ipc-3rpr", "--latex", "--json"), "one of"),
        (("range", "ipc-3rpr", "--rho1-min", "5", "--rho1-max", "2"), "increasing"),
        (("range", "ipc-3rpr", "--method", "dense"), "--method"),
        (("range", "rpr2prr-d1", "--method", "exact"), "--method exact"),
        (("range", "ipc-3rpr", "--method", "exact", "--jobs", "2"), "--jobs"),
        (("cusps", "ipc-3rpr", "--rho1", "17", "--method", "dense"), "--method"),
        (("family", "ipc-3rpr", "--rho1", "1"), "not a family"),
        (("design", "show", "rpr2prr-family@99"), "outside the family range"),
        # a section whose exact rational is too tall for the elimination: refused, with what to do
        (("cusps", "ipc-3rpr", "--rho1", "1e-300"), "fewer significant digits"),
    ],
)
def test_bad_input_exit_3(args, needle):
    res = _run(*args)
    assert res.exit_code == 3, res.output
    assert needle in res.output
    assert "Traceback" not in res.output


def test_file_that_is_not_a_design(tmp_path):
    p = tmp_path / "scenario.yaml"
    p.write_text("leader: {v: 1}\nfollowers: 2\n")
    res = _run("dkp", str(p), "--rho", "1,2,3")
    assert res.exit_code == 3
    assert "unknown key" in res.output and "Traceback" not in res.output
    _ = np


def test_without_python_flint_the_elimination_names_its_extra():
    """A core install (no python-flint): the exact elimination says which extra brings it and
    exits 1; the grid search and the DKP still run."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['flint'] = None; from cuspidal.cli import main; "
            "sys.argv = ['cuspidal'] + sys.argv[1:]; main()")

    def run(*args):
        return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600)

    r = run("cusps", "ipc-3rpr", "--rho1", "17")
    assert r.returncode == 1, r.stderr
    assert "pip install 'omniform[cuspidal]'" in r.stderr and "Traceback" not in r.stderr
    r = run("cusps", "ipc-3rpr", "--rho1", "17", "--method", "grid", "--json")
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["cusps"]) == 6
    r = run("dkp", "ipc-3rpr", "--rho", "14.98,15.38,12", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["solutions"]


def test_section_legend_names_only_the_branches_drawn_in_its_window():
    """A zoomed section (the transition figure's window) names in its legend exactly the
    branches of the singular curve that have points inside the window -- none of the others."""
    import matplotlib.pyplot as plt

    from cuspidal.design import load_design
    from cuspidal.plots import plot_section, singular_curves

    d = load_design("rpr2prr-d1")
    curves = singular_curves(d, 1.0)
    lo, hi = np.array([-0.67, 1.33]), np.array([-0.05, 1.95])  # 3 loop radii around cusp 0
    inside = {lab for lab, lines in curves for ln in lines
              if np.any((ln[:, 2] >= lo[0]) & (ln[:, 2] <= hi[0]) & (ln[:, 3] >= lo[1]) & (ln[:, 3] <= hi[1]))}
    fig, ax = plt.subplots()
    plot_section(d, 1.0, [], None, counts_n=0, curves=curves, window=(lo, hi), ax=ax)
    named = {t.split("branch ")[-1] for t in (h.get_label() for h in ax.get_lines()) if not t.startswith("_")}
    plt.close(fig)
    assert named == inside
    assert 0 < len(inside) < len(curves)  # the window shows some branches and hides others


def test_a_refused_section_is_bad_input_for_every_command(tmp_path):
    """Through the console entry point (``main``): a section the elimination refuses (here a
    rational too tall) gives its message and exit code 3, no traceback, whichever command met it."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import cuspidal

    env = {**os.environ, "PYTHONPATH": str(Path(cuspidal.__file__).resolve().parents[1])}  # the code under test
    for cmd in (["transition", "ipc-3rpr", "--rho1", "1e-300", "--cusp", "0"],
                ["plot", "ipc-3rpr", "--rho1", "1e-300", "--what", "section"]):
        res = subprocess.run([sys.executable, "-m", "cuspidal.cli", *cmd], capture_output=True, text=True,
                             timeout=600, cwd=tmp_path, env=env)
        out = res.stdout + res.stderr
        assert res.returncode == 3, out
        assert "fewer significant digits" in out and "Traceback" not in out


@pytest.mark.parametrize("field, value, named", [("pivot: [0, 0]}", 'pivot: ["sqrt(2)", 0]}', "legs.0.pivot is sqrt(2)"),
                                                 ("direction: [1, 0], link: link}\n  - {type: PRR, origin: [0, 0], "
                                                  "direction: [1, 0]", 'direction: [1, 0], link: link}\n  - {type: '
                                                  'PRR, origin: [0, 0], direction: [1, "sqrt(3)"]',
                                                  "legs.2.direction (its slope) is sqrt(3)")])
def test_an_irrational_dimension_is_bad_input_for_the_closed_forms(tmp_path, field, value, named):
    """A design file may give a dimension as an algebraic number (``sqrt(2)``); the DKP still
    solves it (floating point, not certified), but the closed forms are derived over the
    rationals: every command that needs them exits 3 naming the dimension, never a traceback."""
    from importlib.resources import files

    text = (files("cuspidal") / "designs" / "rpr2prr-family.yaml").read_text()
    assert field in text
    path = tmp_path / "irrational.yaml"
    path.write_text(text.replace(field, value, 1))
    dkp = _run("dkp", str(path), "--rho", "1,-0.5,1.5")
    assert dkp.exit_code == 0 and "not certified" in dkp.output.lower(), dkp.output
    for cmd in (["cusps", str(path), "--rho1", "1"], ["cusps", str(path), "--rho1", "1", "--method", "grid"],
                ["range", str(path)], ["family", str(path), "--rho1", "1"], ["conditions", str(path)],
                ["plot", str(path), "--rho1", "1", "--what", "section", "--out", str(tmp_path / "f")]):
        res = _run(*cmd)
        assert res.exit_code == 3, (cmd, res.output)
        assert named in " ".join(res.output.split()) and "not rational" in res.output, (cmd, res.output)
    res = _run("analytic", str(path))  # the DKP polynomial's closed form: the dimension as the design holds it
    assert res.exit_code == 3 and "a dimension is sqrt(" in res.output and "not rational" in res.output, res.output


def test_singular_curves_of_crank_angles_are_cut_where_the_angle_wraps(monkeypatch):
    """An RRR leg's input is an angle in (-pi, pi]: a singular curve leaving the section at
    rho3 = pi comes back at -pi, and is cut there rather than drawn across the whole axis. The
    cut loses no point, and the control: the section of 3rrr-symmetric has curves that wrap."""
    from cuspidal.design import load_design
    from cuspidal.plots import _split_at_wraps, singular_curves

    d = load_design("3rrr-symmetric")
    curves = singular_curves(d, -2.5, grid=121)
    lines = [ln for _, ls in curves for ln in ls]
    assert lines
    for ln in lines:
        steps = np.abs(np.diff(ln[:, 2:], axis=0))
        assert not np.any(steps[np.isfinite(steps)] > np.pi)
    joined = [np.concatenate(_split_at_wraps(ln, [2, 3])) for ln in lines]
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(joined, lines))
    import cuspidal.plots as plots

    monkeypatch.setattr(plots, "_split_at_wraps", lambda line, columns: [line])  # the control: uncut, they jump
    uncut = [ln for _, ls in plots.singular_curves(d, -2.5, grid=121) for ln in ls]
    assert any(np.nanmax(np.abs(np.diff(ln[:, 2:], axis=0)), initial=0) > np.pi for ln in uncut)
    wrapped = np.array([[0.0, 0.0, 0.5, 3.0], [0.1, 0.0, 0.6, 3.1], [0.2, 0.0, 0.7, -3.1], [0.3, 0.0, 0.8, -3.0]])
    assert [len(p) for p in _split_at_wraps(wrapped, [2, 3])] == [2, 2]
    assert len(_split_at_wraps(wrapped, [])) == 1  # no angle columns (RPR, PRR legs): never cut
