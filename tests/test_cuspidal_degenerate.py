"""Degenerate geometry: collinear platforms and bases are analysed (counts certified or flagged
with the reason, cusps confirmed independently); coincident pivots are refused with the reason;
non-finite numbers written in a design file exit 3 naming the field through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cuspidal.analytic import geometric_class
from cuspidal.cli import app
from cuspidal.design import DesignError, builtin_designs, design_from_dict
from cuspidal.section import find_cusps, search_cusps

from cuspidal import kinematics as kin

from cuspidal_checks import all_modes, linear_det, root_order

runner = CliRunner()


def _ipc() -> dict:
    return yaml.safe_load(builtin_designs()["ipc-3rpr"].read_text())


def _flat_platform(d):
    d["platform"] = [[0, 0], [17.04, 0], [8, 0]]


def _flat_base(d):
    d["legs"][2]["pivot"] = [8, 0]


def _both_flat(d):
    _flat_platform(d)
    d["legs"][2]["pivot"] = [7, 0]


@pytest.mark.parametrize("edit, rho1", [(_flat_platform, 10.0), (_flat_base, 17.0), (_both_flat, 17.0)])
def test_collinear_designs_are_analysed(edit, rho1):
    data = _ipc()
    edit(data)
    d = design_from_dict(data, edit.__name__)
    found = search_cusps(d, rho1)
    assert isinstance(found.certified, bool) and found.reason
    if found.certified:
        assert all(c.certified for c in found.cusps)
    # the grid cross-check (candidates from sign changes on the torus) finds the same cusps, and
    # whatever else it converges to is no cusp: a configuration where the platform lies along the
    # base line (both flat), a root of order 4 of the independent DKP with no real mode at all
    grid = find_cusps(d, rho1, method="grid", grid=241)
    key = lambda c: (round(c.rho2, 5), round(c.rho3, 5))  # noqa: E731
    assert {key(c) for c in found.cusps} <= {key(c) for c in grid}
    for c in grid:
        if key(c) not in {key(f) for f in found.cusps}:
            assert edit is _both_flat and abs(linear_det(d, c.rho, c.theta)) < 1e-6
            assert len(all_modes(d, c.rho, n=20001)) == 0
    for c in found.cusps:  # three modes meet there (the independent direct kinematics' root of order 3)
        J = kin.j_dkp(d, c.X, c.rho)
        assert abs(np.linalg.det(J)) < 1e-9 * np.prod(np.linalg.norm(J, axis=-1))
        assert abs(linear_det(d, c.rho, c.theta)) > 1e-6
        assert abs(root_order(d, c.rho, c.theta) - 3.0) < 0.05
    if edit is _both_flat:
        assert geometric_class(d) == "aligned base and platform"


def test_collinear_platform_through_the_cli(tmp_path):
    data = _ipc()
    _flat_platform(data)
    path = tmp_path / "flat.yaml"
    path.write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["cusps", str(path), "--rho1", "10", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert len(out["cusps"]) > 0 and isinstance(out["certified"], bool) and out["reason"]


@pytest.mark.parametrize("legs", [(0, 1), (1, 2), (0, 2)])
def test_coincident_pivots_are_refused_with_the_reason(tmp_path, legs):
    data = _ipc()
    i, j = legs
    data["legs"][j]["pivot"] = list(data["legs"][i]["pivot"])
    with pytest.raises(DesignError, match=rf"legs\.{i}\.pivot, legs\.{j}\.pivot: two RPR legs share their base pivot"):
        design_from_dict(data, "coincident")
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["cusps", str(path), "--rho1", "17"])
    assert res.exit_code == 3 and "not defined" in res.output and "Traceback" not in res.output


def test_coincident_pivots_written_differently_are_still_refused():
    data = _ipc()
    data["legs"][1]["pivot"] = ["0/3", "2*0"]
    with pytest.raises(DesignError, match="share their base pivot"):
        design_from_dict(data, "coincident")


@pytest.mark.parametrize("line, field", [
    ("  - {type: RPR, pivot: [15.91, .nan]}", "legs.1.pivot"),
    ("  - {type: RPR, pivot: [.inf, 0]}", "legs.1.pivot"),
    ("  - {type: PRR, origin: [0, 0], direction: [1, 0], link: .nan}", "legs.1.link"),
])
def test_non_finite_numbers_in_a_file_exit_3_naming_the_field(tmp_path, line, field):
    text = builtin_designs()["ipc-3rpr"].read_text().replace("  - {type: RPR, pivot: [15.91, 0]}", line)
    assert line in text
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    for args in (["cusps", str(path), "--rho1", "17"], ["dkp", str(path), "--rho", "14.98,15.38,12"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 3, res.output
        assert field in res.output and "Traceback" not in res.output
