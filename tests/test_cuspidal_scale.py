"""Scale-free, certified answers: every shipped design in metres, millimetres and kilometres
(dimensions x1e-3, x1, x1e3) gives the same certified counts, scaled, from small sections up to
rho1 = 10^4 times the design's size; the DKP counts are certified and checked against an
independent count (a dense scan of the orientation, no elimination)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from cuspidal.design import builtin_designs, design_from_dict, load_design
from cuspidal.dkp import solve_dkp
from cuspidal.section import search_cusps

SCALES = (1e-3, 1.0, 1e3)


def scaled(name: str, k: float):
    """The shipped design ``name`` with every length times ``k`` (exact decimal scaling)."""
    d = yaml.safe_load(builtin_designs()[name].read_text())

    def sc(v):
        return v * k if isinstance(v, (int, float)) else f"({v})*{k!r}"

    for leg in d["legs"]:
        for key in ("pivot", "origin"):
            if key in leg:
                leg[key] = [sc(v) for v in leg[key]]
        for key in ("link", "crank"):  # an RRR crank's angle input has no unit
            if key in leg:
                leg[key] = sc(leg[key])
    d["platform"] = [[sc(v) for v in p] for p in d["platform"]]
    d.pop("examples", None)
    d["rho1_range"] = [v * k for v in d["rho1_range"]]
    d["name"] = f"{name}-x{k:g}"
    return design_from_dict(d)


def _counts(name, sections):
    out = {}
    for k in SCALES:
        d = scaled(name, k)
        row = []
        for r in sections:
            found = search_cusps(d, r * k)
            row.append((len(found.cusps), found.certified))
            if found.cusps and k != 1.0:
                ref = search_cusps(scaled(name, 1.0), r)
                got = sorted((c.rho2 / k, c.rho3 / k) for c in found.cusps)
                want = sorted((c.rho2, c.rho3) for c in ref.cusps)
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * max(1.0, r))
        out[k] = row
    return out


def test_ipc_cusp_counts_do_not_depend_on_units_up_to_1e4_times_its_size():
    """The issue's reproducers: millimetres gave 0 cusps at 17000 where metres gave 6; rho1 = 2000
    gave 2 and 3000, 10000 gave 0 where 4 exist."""
    size = load_design("ipc-3rpr").size
    sections = [0.5, 1.66, 17.0, 28.1, 2000.0, 3000.0, 10000.0, round(1e4 * size)]
    got = _counts("ipc-3rpr", sections)
    for k in SCALES:
        assert got[k] == got[1.0], (k, got)
        assert all(cert for _, cert in got[k]), got[k]
    assert [n for n, _ in got[1.0]] == [2, 4, 6, 10, 4, 4, 4, 4]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rpr2prr-d1", "rpr2prr-family"])
def test_prr_designs_cusp_counts_do_not_depend_on_units(name):
    size = load_design(name).size
    sections = [0.05, 1.0, 2.0375, round(1e4 * size)]
    got = _counts(name, sections)
    for k in SCALES:
        assert got[k] == got[1.0], (k, got)
        assert all(cert for _, cert in got[k]), got[k]
    assert [n for n, _ in got[1.0]] == [12, 24, 24, 24]


def _brute_force_modes(design, rho, n: int = 20001) -> int:
    """Real assembly modes by a dense scan of theta, independent of the elimination: for each
    theta the platform point B_1 lies on two circles (leg 1's, and leg 2's moved by the
    platform), at most two points; leg 3's residual along each branch changes sign at a mode."""
    from cuspidal import kinematics as kin

    a, r = kin.circles(design, np.asarray(rho, float))
    th = np.linspace(-np.pi, np.pi, n)
    R = kin.rotation(th)
    e2 = np.einsum("...jk,k->...j", R, design.b[1] - design.b[0])
    e3 = np.einsum("...jk,k->...j", R, design.b[2] - design.b[0])
    c1, c2 = a[0], a[1] - e2  # B1 on both circles
    d = np.linalg.norm(c2 - c1, axis=-1)
    ok = (d <= r[0] + r[1]) & (d >= abs(r[0] - r[1])) & (d > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = (r[0] ** 2 - r[1] ** 2 + d**2) / (2 * d)
        h = np.sqrt(np.maximum(r[0] ** 2 - along**2, 0.0))
        u = (c2 - c1) / d[:, None]
        base = c1 + along[:, None] * u
        perp = np.stack([-u[:, 1], u[:, 0]], -1)
        count = 0
        for s in (1.0, -1.0):
            B1 = base + s * h[:, None] * perp
            g = np.sum((B1 + e3 - a[2]) ** 2, -1) - r[2] ** 2
            g = np.where(ok, g, np.nan)
            sgn = np.sign(g)
            count += int(np.sum((sgn[:-1] * sgn[1:] < 0) & np.isfinite(g[:-1]) & np.isfinite(g[1:])))
    return count


@pytest.mark.parametrize("name, rho", [
    ("ipc-3rpr", (14.98, 15.38, 12.0)), ("ipc-3rpr", (17.0, 16.0, 20.0)), ("ipc-3rpr", (25.0, 20.0, 16.0)),
    ("rpr2prr-d1", (1.0, -0.3, 1.2)), ("rpr2prr-d1", (0.7, 0.2, 1.9)),
])
def test_dkp_counts_certified_and_scale_free_and_match_a_dense_scan(name, rho):
    counts = []
    for k in SCALES:
        d = scaled(name, k)
        sol = solve_dkp(d, np.asarray(rho) * k)
        assert sol.certified, sol.reason
        counts.append(len(sol))
        if k != 1.0:
            ref = solve_dkp(scaled(name, 1.0), rho)
            np.testing.assert_allclose(sol.X[:, :2] / k, ref.X[:, :2], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(sol.X[:, 2], ref.X[:, 2], atol=1e-9)
    assert len(set(counts)) == 1
    assert counts[0] == _brute_force_modes(load_design(name), rho)
