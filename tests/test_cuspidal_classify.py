"""`cuspidal classify`: maps over one or two design dimensions or the family parameter. The
boundaries are checked by counting the sections at their brackets' ends again, on designs built
independently of the map (the YAML edited here, not by classify.member)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cuspidal.cli import app
from cuspidal.design import builtin_designs, design_from_dict, load_design
from cuspidal.section import search_cusps

runner = CliRunner()


def _ipc_with(field: str, value: float):
    data = yaml.safe_load(builtin_designs()["ipc-3rpr"].read_text())
    keys = field.split(".")
    node = data
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    node[int(keys[-1])] = value
    return design_from_dict(data, "edited")


def _check_boundaries(out, recount):
    """Every change between neighbouring samples has a bracket inside their interval; every
    bracket's ends carry different counts, recounted here; certified ones are certified recounts."""
    (param,) = out["parameters"]
    v = np.array(param["values"])
    for qname, arr in (("cusps", out["cusps"]), ("max_modes", out["max_modes"])):
        bnds = [b for b in out["boundaries"] if b["quantity"] == qname]
        for k in range(len(v) - 1):
            inside = [b for b in bnds if v[k] <= b["bracket"][0] < b["bracket"][1] <= v[k + 1]]
            assert bool(inside) == (arr[k] != arr[k + 1]), (qname, k, arr)
            if inside:  # the brackets chain the left sample's count to the right one's
                inside.sort(key=lambda b: b["bracket"][0])
                assert inside[0]["from"] == arr[k] and inside[-1]["to"] == arr[k + 1]
                for b0, b1 in zip(inside, inside[1:]):
                    assert b0["to"] == b1["from"]
        for b in bnds:
            assert b["from"] != b["to"]
            if qname == "cusps":
                lo, hi = (recount(x) for x in b["bracket"])
                assert (lo[0], hi[0]) == (b["from"], b["to"])
                assert b["certified"] == (lo[1] and hi[1]) and b["method"] == "certified bisection"
            else:
                assert b["method"] == "sampled bisection" and not b["certified"]


def test_one_parameter_map_of_the_ipc_design_over_a_platform_side(tmp_path):
    res = runner.invoke(app, ["classify", "ipc-3rpr", "--param", "platform.1.0=8:26:7", "--rho1", "3",
                              "--refine", "3", "--out", str(tmp_path / "m"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["parameters"][0]["field"] == "platform.1.0" and len(out["parameters"][0]["values"]) == 7
    assert len(out["cusps"]) == len(out["cusps_certified"]) == len(out["max_modes"]) == 7
    assert all(isinstance(c, bool) for c in out["cusps_certified"])
    assert len(set(out["cusps"])) > 1, "the map should cross a change of the cusp count"
    # the samples' counts are those of the section counted on its own
    for x, n, ok in zip(out["parameters"][0]["values"][::3], out["cusps"][::3], out["cusps_certified"][::3]):
        f = search_cusps(_ipc_with("platform.1.0", x), 3.0)
        assert (len(f.cusps), f.certified) == (n, ok)

    def recount(x):
        f = search_cusps(_ipc_with("platform.1.0", x), 3.0)
        return len(f.cusps), f.certified

    _check_boundaries(out, recount)
    for b in out["boundaries"]:  # refine 3: an eighth of the sampling step
        assert b["bracket"][1] - b["bracket"][0] == pytest.approx(3.0 / 8)
    assert (tmp_path / "m" / "classify.png").stat().st_size > 0
    assert json.loads((tmp_path / "m" / "classify.json").read_text())["cusps"] == out["cusps"]


def test_two_parameter_map_of_the_ipc_design_draws_a_figure(tmp_path):
    res = runner.invoke(app, ["classify", "ipc-3rpr", "--param", "platform.1.0=14:20:3", "--param",
                              "legs.1.pivot.0=13:19:3", "--rho1", "3", "--refine", "1", "--out", str(tmp_path / "m2")])
    assert res.exit_code == 0, res.output
    png = tmp_path / "m2" / "classify.png"
    assert png.stat().st_size > 10_000
    out = json.loads((tmp_path / "m2" / "classify.json").read_text())
    assert np.array(out["cusps"]).shape == (3, 3) and np.array(out["max_modes"]).shape == (3, 3)
    for b in out["boundaries"]:  # rows along the second parameter, bisected along the first
        assert set(b["at"]) == {"legs.1.pivot.0"} and b["from"] != b["to"]


@pytest.mark.slow
def test_map_over_the_family_parameter():
    from cuspidal.classify import classify

    fam = load_design("rpr2prr-family")
    cl = classify(fam, [("link", 1.3, 1.8, 2)], 1.0, refine=2, modes_grid=20)
    out = cl.as_dict()
    assert out["cusps"][0] != out["cusps"][1]

    def recount(x):
        f = search_cusps(fam.with_parameter(x), 1.0)
        return len(f.cusps), f.certified

    _check_boundaries(out, recount)


@pytest.mark.parametrize("param, needle", [
    ("platform.1.0", "expected FIELD=LO:HI"),
    ("platform.1.0=3:1", "LO < HI"),
    ("platform.7.0=1:2", "not a design dimension"),
    ("legs.0.link=1:2", "no such field"),
    ("legs.1.pivot.0=0:15.91:3", "share their base pivot"),
])
def test_bad_parameters_exit_3_naming_them(tmp_path, param, needle):
    res = runner.invoke(app, ["classify", "ipc-3rpr", "--param", param, "--rho1", "17", "--out", str(tmp_path / "x")])
    assert res.exit_code == 3, res.output
    assert needle in res.output
    assert not (tmp_path / "x").exists()
