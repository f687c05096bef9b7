"""Numeric observability monitor: closed-form EOJ against the symbolic engine, det J_bar along a
run, fast singular values against SVD, Gramian behaviour, saved-run round trip and CLI."""

import json

import numpy as np
import pytest
import sympy as sp
import typer
from typer.testing import CliRunner

from omniform.geometry import polar_from_poses
from omniform.models import det_jbar, unicycle_step
from omniform.observability import symbolic as S
from omniform.cli.observability import register
from omniform.observability.monitor import (
    _fast_sigma,
    eoj_numeric,
    eoj_singular_values,
    monitor,
    monitor_run_dir,
    weak_intervals,
)


def _lambdified_eoj():
    m = S.leader_follower_model(1)
    e = S.extended_output_jacobian(m)
    syms = list(m.states) + list(m.inputs) + list(m.parameters)
    return sp.lambdify(syms, e.matrix, "numpy"), m, e


def _lambdified_minor():
    a = S.analyse(S.leader_follower_model(1))
    m = a.model
    det = a.blocks[0].certifying_minors[0].determinant
    syms = list(m.states) + list(m.inputs) + list(m.parameters)
    return sp.lambdify(syms, det, "numpy")


def synthetic_run(N=2, K=1201, q=2, dt=0.01, seed=7):
    """A leader on straight-arc-straight, followers with their own smooth inputs, integrated
    exactly (eq. 1); the polar state comes from the poses."""
    rng = np.random.default_rng(seed)
    t = np.arange(K) * dt
    u_leader = np.stack([np.full(K, 0.3), np.where((t > 4) & (t <= 8), np.pi / 8, 0.0)], -1)
    d = np.array([0.1, 0.15][:q])
    leader = np.zeros((N, K, 3))
    follower = np.zeros((N, K, q, 3))
    follower[:, 0, :, 0] = -0.3 + 0.05 * rng.standard_normal((N, q))
    follower[:, 0, :, 1] = np.array([0.3, -0.3][:q]) + 0.05 * rng.standard_normal((N, q))
    phase = rng.uniform(0, 2 * np.pi, (N, 1, q))
    u_follower = np.stack([0.3 + 0.002 * np.sin(0.7 * t[None, :, None] + phase),
                           u_leader[None, :, None, 1] + 0.002 * np.cos(1.3 * t[None, :, None] + phase)], -1)
    for k in range(K - 1):
        leader[:, k + 1] = unicycle_step(leader[:, k], u_leader[k, 0], u_leader[k, 1], dt)
        follower[:, k + 1] = unicycle_step(follower[:, k], u_follower[:, k, :, 0], u_follower[:, k, :, 1], dt)
    s_true = polar_from_poses(leader, follower, d)
    s_est = s_true + 0.01 * rng.standard_normal(s_true.shape)
    return dict(t=t, leader_pose=leader, follower_pose=follower, s_true=s_true, s_est=s_est,
                P=np.broadcast_to(np.eye(3) * 1e-4, s_true.shape + (3,)).copy(),
                nees=np.ones(K), det_j=det_jbar(s_true, u_follower, u_leader[None, :, None], d),
                det_j_est=det_jbar(s_est, u_follower, u_leader[None, :, None], d),
                u_follower=u_follower, u_leader=u_leader, d=d, dt=np.float64(dt))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    np.savez(out / "timeseries.npz", **synthetic_run())
    (out / "summary.json").write_text("{}")
    return out


def test_numeric_eoj_equals_symbolic_at_random_points():
    fn, m, e = _lambdified_eoj()
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-2, 2, 8)
        x[0] = abs(x[0]) + 0.2
        x[7] = abs(x[7]) + 0.05
        J = eoj_numeric(x[:3], x[3:5], x[5:7], x[7])
        assert np.allclose(J, np.array(fn(*x), dtype=float), rtol=1e-10, atol=1e-10)


def test_monitor_det_j_equals_symbolic_minor_along_a_run():
    data = synthetic_run()
    r = monitor(data["t"], data["s_true"], data["u_follower"], data["u_leader"], data["d"])
    fn = _lambdified_minor()
    s, uf = data["s_true"], data["u_follower"]
    ul = np.broadcast_to(data["u_leader"][None, :, None, :], uf.shape)
    dd = np.broadcast_to(data["d"], s.shape[:-1])
    sym = fn(s[..., 0], s[..., 1], s[..., 2], uf[..., 0], uf[..., 1], ul[..., 0], ul[..., 1], dd)
    assert np.allclose(r.det_j, sym, rtol=1e-10, atol=1e-12)
    # and it is the sign of the row order [d psi; d psi'; d beta] of the 6 x 3 EOJ
    J = eoj_numeric(s, uf, ul, dd)
    assert np.allclose(np.linalg.det(J[..., [0, 1, 3], :]), r.det_j, atol=1e-10)


def test_monitor_sees_the_straight_and_arc_tracts():
    data = synthetic_run()
    r = monitor(data["t"], data["s_true"], data["u_follower"], data["u_leader"], data["d"])
    t = data["t"]
    arc = (t > 5) & (t < 8)
    # holding formation on an arc, det J_bar is near omega_L / rho (eq. 13, NOTES)
    assert np.median(np.abs(r.det_j[:, arc])) > 10 * np.median(np.abs(r.det_j[:, t > 10]))
    assert np.median(r.sigma_min[:, arc]) > 5 * np.median(r.sigma_min[:, (t > 10)])


def test_fast_singular_values_match_svd():
    rng = np.random.default_rng(3)
    s = np.concatenate([rng.uniform(0.2, 2, (500, 1)), rng.uniform(-3, 3, (500, 2))], -1)
    uf = rng.uniform(-1, 1, (500, 2))
    ul = rng.uniform(-1, 1, (500, 2))
    # nearly singular points: straight motion with frozen pose plus a tiny perturbation
    s[:100, 2] = 1e-4 * rng.standard_normal(100)
    uf[:100] = np.c_[np.full(100, 0.3), 1e-5 * rng.standard_normal(100)]
    ul[:100] = np.c_[np.full(100, 0.3), np.zeros(100)]
    sv = eoj_singular_values(eoj_numeric(s, uf, ul, 0.1))
    smax, smin = _fast_sigma(s, uf, ul, 0.1)
    assert np.allclose(smax, sv[:, 0], rtol=1e-9)
    assert np.allclose(smin, sv[:, 2], rtol=1e-6, atol=1e-14)
    assert sv[:100, 2].max() < 1e-2  # the near-singular set is really near-singular


def test_gramian_small_on_straight_large_on_arc():
    data = synthetic_run(N=1)
    r = monitor(data["t"], data["s_true"], data["u_follower"], data["u_leader"], data["d"],
                gramian_window=1.0)
    gt = r.gramian_t
    on_arc = (gt > 4.5) & (gt < 6.5)
    straight = gt > 9.5
    assert np.median(r.gramian_min_eig[:, on_arc]) > 10 * np.median(r.gramian_min_eig[:, straight])


def test_weak_intervals():
    t = np.arange(6.0)
    assert weak_intervals(t, [0, 1, 1, 0, 1, 1]) == [(1.0, 2.0), (4.0, 5.0)]
    assert weak_intervals(t, [0] * 6) == []


def test_run_dir_outputs_and_cli(run_dir):
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    res = CliRunner().invoke(app, ["observability", str(run_dir), "--followers", "2",
                                   "--gramian-window", "1.0"])
    assert res.exit_code == 0, res.output
    for f in ("observability.npz", "observability.json", "fig_observability.png"):
        assert (run_dir / f).stat().st_size > 0
    summary = json.loads((run_dir / "observability.json").read_text())
    true1 = summary["sources"]["true"][0]
    # The arc lies in (4, 8] s: the weak intervals must avoid its middle.
    assert all(not (a < 6.0 < b) for a, b in true1["weak_intervals_trial_1"])
    assert 0.2 < true1["weak_time_fraction"] < 0.95
    with np.load(run_dir / "observability.npz") as z:
        assert z["true_det_j"].shape == (2, 1201, 2)
        assert z["true_gramian_min_eig"].shape[0] == 2


def test_missing_run_reports_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        monitor_run_dir(tmp_path)
