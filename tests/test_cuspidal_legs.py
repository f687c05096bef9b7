"""RRR and PRR legs (3rrr-symmetric, 3prr-equilateral, a mixed RPR-RRR-PRR fixture): inverse
then direct kinematics, Jacobians against central differences, cusps checked by an independent
direct kinematics (tests/cuspidal_checks.py) and the commands through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cuspidal import kinematics as kin
from cuspidal.cli import app
from cuspidal.design import load_design
from cuspidal.dkp import solve_dkp
from cuspidal.section import find_cusps, search_cusps

from cuspidal_checks import central_jacobians, counts_on_circle, modes_near

runner = CliRunner()

MIXED = """\
name: mixed-rpr-rrr-prr
description: one leg of each type (a test fixture)
provenance: test fixture (our own numbers)
legs:
  - {type: RPR, pivot: [0, 0]}
  - {type: RRR, pivot: [3, 0], crank: 1.2, link: 1.5}
  - {type: PRR, origin: [0, 3], direction: [1, 0], link: 1.5}
platform:
  - [0, 0]
  - [1, 0]
  - [0.3, 0.9]
rho1_range: [0.5, 4]
"""


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    p = tmp_path_factory.mktemp("mixed") / "mixed.yaml"
    p.write_text(MIXED)
    return str(p)


def _design(name, mixed):
    return load_design(mixed if name == "mixed" else name)


def _random_poses(d, rng, n):
    """Poses near the design whose inverse kinematics exists, with a random working mode."""
    out = []
    while len(out) < n:
        X = np.concatenate([rng.normal(0, 0.5 * d.size, 2) + d.base.mean(0) * 0.5, rng.uniform(-np.pi, np.pi, 1)])
        br = tuple(rng.choice([-1, 1], 3))
        rho = kin.ikp(d, X, br)
        if np.all(np.isfinite(rho)):
            out.append((X, br, rho))
    return out


@pytest.mark.parametrize("name", ["3rrr-symmetric", "3prr-equilateral", "mixed"])
def test_ikp_then_dkp_finds_the_pose(name, mixed):
    d = _design(name, mixed)
    rng = np.random.default_rng(2024)
    for X, br, rho in _random_poses(d, rng, 12):
        np.testing.assert_allclose(kin.constraints(d, X, rho), 0, atol=1e-10 * d.size**2)
        sol = solve_dkp(d, rho)
        assert sol.certified, sol.reason
        gap = np.abs(sol.X - X)
        gap[:, 2] = np.abs(np.angle(np.exp(1j * (sol.X[:, 2] - X[2]))))
        assert np.min(np.max(gap / [d.size, d.size, 1.0], -1)) < 1e-7, (X, sol.X)
        # every mode the DKP returns solves the constraints, and the scan of theta finds as many
        assert np.max(np.abs(kin.constraints(d, sol.X, rho))) < 1e-9 * d.size**2
        for th in sol.X[:, 2]:
            assert modes_near(d, rho, th, window=1e-3, n=2001) >= 1


@pytest.mark.parametrize("name", ["3rrr-symmetric", "3prr-equilateral", "mixed"])
def test_jacobians_match_central_differences(name, mixed):
    d = _design(name, mixed)
    rng = np.random.default_rng(7)
    for X, br, rho in _random_poses(d, rng, 10):
        Jx, Jr = central_jacobians(d, X, rho)
        J = kin.j_dkp(d, X, rho)
        np.testing.assert_allclose(J, Jx, rtol=1e-6, atol=1e-7 * np.max(np.abs(J)))
        Ji = kin.j_ikp(d, X, rho)
        np.testing.assert_allclose(Ji, Jr, rtol=1e-6, atol=1e-7 * np.max(np.abs(Ji)))
        # the working mode asked for is the sign of the leg's J_IKP entry, for PRR legs
        for i, k in enumerate(d.kinds):
            if k == "PRR":
                assert np.sign(Ji[i]) == br[i]


def _check_cusps_independently(d, rho1, cusps):
    """Each cusp: a singular configuration solving the constraints, and three modes meeting there:
    on a small circle around it the modes near its orientation number 1 and 3 (the wedge)."""
    assert cusps
    for c in cusps:
        X, rho = c.X, c.rho
        assert np.max(np.abs(kin.constraints(d, X, rho))) < 1e-9 * d.size**2
        J = kin.j_dkp(d, X, rho)
        assert abs(np.linalg.det(J)) < 1e-8 * np.prod(np.linalg.norm(J, axis=-1))
        r = 2e-3 * (1.0 if d.kinds[1] == "RRR" else d.size)  # the wedge is a thin arc of the circle
        counts = counts_on_circle(d, rho1, (c.rho2, c.rho3), r, c.theta, samples=720, window=0.2, n=4001)
        assert set(counts.tolist()) == {1, 3}, (c, np.unique(counts))


def test_3prr_cusps_certified_and_confirmed():
    d = load_design("3prr-equilateral")
    found = search_cusps(d, 3.0)
    assert found.certified, found.reason
    assert all(c.certified for c in found.cusps)
    _check_cusps_independently(d, 3.0, found.cusps)
    # the grid cross-check (another source of candidates) finds the same cusps
    grid = find_cusps(d, 3.0, method="grid", grid=241)
    assert sorted((c.branch, round(c.rho2, 6), round(c.rho3, 6)) for c in grid) == \
        sorted((c.branch, round(c.rho2, 6), round(c.rho3, 6)) for c in found.cusps)


@pytest.mark.slow
def test_3rrr_cusps_flagged_not_certified_and_confirmed():
    """RRR legs are searched on the torus grid and flagged so; each cusp is a genuine cusp
    (independent check), each appears once (crank angles modulo a full turn), and a denser grid
    finds no other."""
    d = load_design("3rrr-symmetric")
    found = search_cusps(d, -2.5)
    assert not found.certified and "RRR" in found.reason
    cusps = found.cusps
    assert all(-np.pi < c.rho2 <= np.pi and -np.pi < c.rho3 <= np.pi for c in cusps)
    for i, a in enumerate(cusps):
        for b in cusps[i + 1:]:
            assert max(abs(np.angle(np.exp(1j * (a.rho2 - b.rho2)))), abs(np.angle(np.exp(1j * (a.rho3 - b.rho3)))),
                       abs(np.angle(np.exp(1j * (a.theta - b.theta))))) > 1e-6
    _check_cusps_independently(d, -2.5, cusps)
    dense = find_cusps(d, -2.5, method="grid", grid=481)
    assert len(dense) == len(cusps)


@pytest.mark.slow
@pytest.mark.parametrize("name, rho, rho1", [
    ("3rrr-symmetric", "-0.5961,1.349,-2.7605", "-2.5"),
    ("3prr-equilateral", "1.6,2.40020499,1.95738867", "1.5"),
])
def test_dkp_cusps_transition_through_the_cli(tmp_path, name, rho, rho1):
    res = runner.invoke(app, ["dkp", name, "--rho", rho, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["certified"] is True and len(out["solutions"]) >= 1
    assert {"x", "y", "theta_deg", "det_j_dkp", "det_j_ikp", "mode"} <= set(out["solutions"][0])
    res = runner.invoke(app, ["cusps", name, "--rho1", rho1, "--json"])
    assert res.exit_code == 0, res.output
    cu = json.loads(res.stdout)
    assert cu["cusps"] and isinstance(cu["certified"], bool) and cu["reason"]
    assert cu["certified"] == (name != "3rrr-symmetric")
    res = runner.invoke(app, ["transition", name, "--rho1", rho1, "--cusp", "0", "--out", str(tmp_path / "t"),
                              "--json"])
    assert res.exit_code == 0, res.output
    tr = json.loads(res.stdout)
    assert tr["assembly_mode_changed"] and tr["det_j_dkp_sign_constant"] and tr["completed"]
    assert tr["start_solution"]["mode"] != tr["end_solution"]["mode"]
    # the loop returns to its start inputs, and the start is one of the wedge's three modes
    loop = np.array(tr["loop"])
    np.testing.assert_allclose(loop[0], loop[-1], atol=1e-9 * (1 + np.max(np.abs(loop))))
    assert len(tr["wedge_solutions"]) >= 3
    for f in tr["files"].values():
        assert (tmp_path / "t" / f.rsplit("/", 1)[-1]).stat().st_size > 0


def test_mixed_design_through_the_cli(mixed):
    res = runner.invoke(app, ["dkp", mixed, "--rho", "1.62788206,-3.08975592,2.38018851", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    thetas = sorted(s["theta_deg"] for s in out["solutions"])
    assert any(abs(t - np.degrees(0.3)) < 1e-5 for t in thetas)  # the pose these inputs were made from
    res = runner.invoke(app, ["cusps", mixed, "--rho1", "1.5", "--json"])
    assert res.exit_code == 0, res.output
    cu = json.loads(res.stdout)
    assert cu["certified"] is False and "RRR" in cu["reason"]
    d = load_design(mixed)
    _check_cusps_independently(d, 1.5, find_cusps(d, 1.5))


@pytest.mark.slow
@pytest.mark.parametrize("name, rho1, length_input", [("3prr-equilateral", 3.0, True),
                                                      ("3rrr-symmetric", -2.5, False)])
def test_other_legs_do_not_depend_on_units(name, rho1, length_input):
    """Lengths x1e-3 and x1e3: the same cusps, their length inputs scaled, their crank angles not."""
    from test_cuspidal_scale import scaled

    ref = search_cusps(scaled(name, 1.0), rho1)
    scales = (1e-3, 1e3) if length_input else (1e3,)
    for k in scales:
        d = scaled(name, k)
        f = search_cusps(d, rho1 * k if length_input else rho1)
        assert (len(f.cusps), f.certified) == (len(ref.cusps), ref.certified), (k, f.reason)
        u = k if length_input else 1.0
        got = sorted((c.branch, c.rho2 / u, c.rho3 / u) for c in f.cusps)
        want = sorted((c.branch, c.rho2, c.rho3) for c in ref.cusps)
        assert [g[0] for g in got] == [w[0] for w in want]
        np.testing.assert_allclose([g[1:] for g in got], [w[1:] for w in want], rtol=1e-8, atol=1e-8)
