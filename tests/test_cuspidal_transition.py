"""Continuation around a cusp changes assembly mode without singularity; other loops return."""

import numpy as np
import pytest

from cuspidal.design import load_design
from cuspidal.dkp import solve_dkp
from cuspidal.section import find_cusps
from cuspidal.transition import circle_loop, plan_transition, track


@pytest.mark.parametrize("name, rho1, k", [("ipc-3rpr", 17.0, 1), ("rpr2prr-d1", 1.0, 0)])
def test_loop_around_cusp_changes_mode_without_singularity(name, rho1, k):
    d = load_design(name)
    cusps = find_cusps(d, rho1)
    t = plan_transition(d, rho1, k, cusps=cusps)
    p = t.path
    assert p.completed and t.assembly_mode_changed
    assert p.det_j_dkp_sign_constant and p.det_j_ikp_sign_constant
    np.testing.assert_allclose(p.rho[0], p.rho[-1], atol=1e-12)  # same inputs at start and end
    # start and end are two different DKP solutions of the same input, of one aspect
    sol = solve_dkp(d, t.start_rho)
    i0 = np.argmin(np.max(np.abs(sol.X - p.X[0]), -1))
    i1 = np.argmin(np.max(np.abs(sol.X - p.X[-1]), -1))
    assert i0 != i1
    assert np.max(np.abs(sol.X[i1] - p.X[-1])) < 1e-8
    assert np.sign(sol.det_j_dkp[i0]) == np.sign(sol.det_j_dkp[i1])
    # the path stays away from the singularity
    assert p.min_abs_det_j_dkp > 1e-3 * np.max(np.abs(p.det_j_dkp))
    assert t.as_dict()["det_j_dkp_sign_constant"] is True


def test_loop_encircling_no_cusp_returns_to_start():
    d = load_design("ipc-3rpr")
    centre = np.array([15.38, 12.0])  # the classic case; a small circle in its six-mode region
    rho_s, drho_s = circle_loop(14.98, centre, 0.2, (1.0, 0.0))
    counts = {len(solve_dkp(d, rho_s(s))) for s in np.linspace(0, 1, 25)}
    assert counts == {6}
    for X0 in solve_dkp(d, rho_s(0.0)).X:
        p = track(d, rho_s, drho_s, X0)
        assert p.completed and p.det_j_dkp_sign_constant
        np.testing.assert_allclose(p.X[-1], p.X[0], atol=1e-8)


def test_loop_around_cusp_but_outside_wedge_start_changes_nothing_without_encircling():
    """The same start as a transition, but a circle that does not contain the cusp: back to start."""
    d = load_design("rpr2prr-d1")
    cusps = find_cusps(d, 1.0)
    t = plan_transition(d, 1.0, 0, cusps=cusps)
    start = t.start_rho[1:]
    c = np.array([cusps[0].rho2, cusps[0].rho3])
    away = start + 0.5 * t.radius * (start - c) / np.linalg.norm(start - c)  # centre further from the cusp
    r = 0.4 * t.radius  # the circle through ... stays clear of the cusp
    rho_s, drho_s = circle_loop(1.0, away, r, (start - away))
    X0 = t.path.X[0]
    X0 = solve_dkp(d, rho_s(0.0)).X[np.argmin(np.max(np.abs(solve_dkp(d, rho_s(0.0)).X - X0), -1))]
    p = track(d, rho_s, drho_s, X0)
    if p.completed:
        np.testing.assert_allclose(p.X[-1], p.X[0], atol=1e-8)
    else:  # the tracked mode met a fold (the circle leaves the wedge through its own fold)
        assert np.min(np.abs(p.det_j_dkp)) < 0.5 * np.abs(p.det_j_dkp[0])


def test_cusp_index_out_of_range():
    d = load_design("ipc-3rpr")
    with pytest.raises(IndexError):
        plan_transition(d, 17.0, 99)
