"""The structure-of-arrays kernel: equal to ``simulate`` in exact mode for every angle-sensor
feature, Monte Carlo agreement in counter mode, thread and batch independence, and the
vectorisable elementary functions against numpy."""

import numba as nb
import numpy as np
import pytest

from omniform.campaigns import run_campaign
from omniform.campaigns.engine import select_kernel
from omniform.campaigns.engine import PATHS, path_refusal
from omniform.vmath import vatan2, vlog, vsincos, vwrap
from omniform.estimation.consistency import estimation_error
from omniform.geometry import wrap_angle
from omniform.scenarios import load_scenario
from omniform.simulation import simulate
from omniform.simulation.closed_loop import HEALTH_DIVERGING, HEALTH_LOST, HEALTH_REJECTED, HEALTH_REPAIRED

# ---------------------------------------------------------------- elementary functions


@nb.njit(error_model="numpy")
def _apply(x, y, out):
    for i in range(x.shape[0]):
        s, c = vsincos(x[i])
        out[0, i] = s
        out[1, i] = c
        out[2, i] = vatan2(y[i], x[i])
        out[3, i] = vwrap(x[i])
        out[4, i] = vlog(abs(y[i]))


def _ulps(ref, got):
    return np.abs(ref - got) / np.spacing(np.abs(ref))


def test_polynomial_functions_match_numpy_to_a_few_ulp():
    rng = np.random.default_rng(12)
    k = np.arange(-4096, 4097)
    quarter = k * (np.pi / 2)
    x = np.concatenate([
        rng.uniform(-1e6, 1e6, 200_000), rng.uniform(-8, 8, 200_000), rng.uniform(-1e-3, 1e-3, 10_000),
        quarter, np.nextafter(quarter, np.inf), np.nextafter(quarter, -np.inf),  # quadrant edges
        k * np.pi, np.nextafter(k * np.pi, np.inf), np.nextafter(k * np.pi, -np.inf),  # wrap points
        [0.0, -0.0, 1e-300, np.pi / 4, -np.pi / 4],
    ])
    y = np.concatenate([rng.uniform(-1e3, 1e3, x.size - 8), [1e-300, 1.0, 2.0, 0.5, 1e300, 3.0, 7.0, 1e-5]])
    out = np.empty((5, x.size))
    _apply(x, y, out)
    # sin, cos: a few ulp of the result, or of 1 near their zeros
    for ref, got in ((np.sin(x), out[0]), (np.cos(x), out[1])):
        err = np.abs(ref - got)
        assert (err <= 4 * np.spacing(np.maximum(np.abs(ref), 2**-20))).all()
    assert _ulps(np.arctan2(y, x), out[2]).max() <= 4
    np.testing.assert_array_equal(out[3], wrap_angle(x))  # bit for bit
    assert _ulps(np.log(np.abs(y)), out[4]).max() <= 4


def test_atan2_on_axes_and_signed_zeros():
    ys = np.array([0.0, 0.0, -0.0, -0.0, 1.0, -1.0, 1.0, -1.0, 3.0, -3.0])
    xs = np.array([1.0, -1.0, 1.0, -1.0, 0.0, 0.0, 1.0, -1.0, -1e-300, -1e-300])
    out = np.empty((5, ys.size))
    _apply(xs, ys, out)
    ref = np.arctan2(ys, xs)
    np.testing.assert_array_max_ulp(out[2], ref, maxulp=1)
    np.testing.assert_array_equal(np.signbit(out[2]), np.signbit(ref))


def test_atan2_at_its_sub_interval_edges_and_the_top_of_the_range():
    """The one division of the reduction, (mn - c mx) / (mx + c mn), against numpy where the
    sub-interval changes (t = 7/16, 11/16, 1), for both orders of the arguments, all signs, and
    magnitudes up to the largest double (where mx + mn would overflow unhalved)."""
    rng = np.random.default_rng(5)
    t = np.concatenate([[7 / 16, 11 / 16, 1.0, 0.0], rng.uniform(0, 1, 20_000)])
    t = np.concatenate([t, np.nextafter(t, 0), np.nextafter(t, 2)])
    t = t[(t >= 0) & (t <= 1)]
    for mx in (1.0, 3.7e-200, 2.0**1020, 1.7e308, np.finfo(float).max):
        mn = t * mx
        for ys, xs in ((mn, mx + 0 * mn), (mx + 0 * mn, mn)):
            for sy, sx in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                y, x = sy * ys, sx * xs
                out = np.empty((5, y.size))
                _apply(x, y, out)
                assert np.isfinite(out[2]).all()
                assert _ulps(np.arctan2(y, x), out[2]).max() <= 4, (mx, sy, sx)


# ---------------------------------------------------------------- exact mode == simulate


def _compare(sc, trials=3, seed=4, health=True):
    ref = simulate(sc, trials=trials, seed=seed)
    res = run_campaign(sc, trials=trials, seed=seed, record_every=1, rng="exact", kernel="soa")
    assert res.summary["kernel"] == "soa" and res.summary["rng"] == "exact"
    ts = res.timeseries
    np.testing.assert_allclose(estimation_error(ts["s_true"], ref.s_true), 0, atol=1e-9)
    np.testing.assert_allclose(estimation_error(ts["s_est"], ref.s_est), 0, atol=1e-9)
    np.testing.assert_allclose(ts["P"], ref.P, atol=1e-9, rtol=1e-9)
    np.testing.assert_allclose(ts["u_follower"], ref.u_follower, atol=1e-9)
    np.testing.assert_allclose(ts["follower_pose"][..., :2], ref.follower_pose[..., :2], atol=1e-9)
    np.testing.assert_allclose(ts["leader_pose"], ref.leader_pose, atol=1e-12)
    np.testing.assert_allclose(res.nees, ref.nees, rtol=1e-9)
    np.testing.assert_allclose(ts["nis"], ref.nis, rtol=1e-9, atol=1e-9)  # the update's NIS
    for a, b in zip(res.summary["segments"], ref.summary()["segments"], strict=True):
        for key in ("rho_error_rms", "formation_error_rms", "det_j_median_abs", "nees_median"):
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12)
        _same_numbers(a, b, skip=("nees_in_band", "nees_above_band", "nees_below_band"))
    if health:
        for bit, name in ((HEALTH_REJECTED, "rejected"), (HEALTH_LOST, "lost"),
                          (HEALTH_DIVERGING, "diverging"), (HEALTH_REPAIRED, "repaired")):
            np.testing.assert_array_equal(res.trials[f"{name}_steps"],
                                          ((ref.health & bit) > 0).sum(axis=(1, 2)), err_msg=name)
    return res, ref


def _same_numbers(a: dict, b: dict, skip=()):
    """Every number both summaries hold (nested), to 1e-9 (the loop metrics included)."""
    for key in a.keys() & b.keys():
        if key in skip:
            continue
        if isinstance(a[key], dict):
            _same_numbers(a[key], b[key], skip)
        elif isinstance(a[key], float) and isinstance(b[key], float):
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key


def _sc(*overrides, duration=8.0):
    return load_scenario("paper-sim", [f"duration={duration}", *overrides])


def test_nominal_and_truth_process_noise_equal_simulate():
    _compare(_sc())
    _compare(_sc("truth.process_noise=true"))


def test_gate_and_every_fault_equal_simulate():
    res, ref = _compare(_sc("estimator.nis_gate=0.99", "faults.outlier_probability=0.03",
                            "faults.spurious_probability=0.02", "faults.drop_probability=0.05",
                            "faults.blob_loss=[[2, 2, 1.5]]"))
    assert res.trials["rejected_steps"].sum() > 0  # the gate did refuse measurements
    assert np.isnan(ref.y).any()


def test_lost_follower_timeout_coast_and_stop_equal_simulate():
    res, _ = _compare(_sc("faults.blob_loss=[[1, 2, 4]]", "estimator.lost_timeout=1.0",
                          "estimator.nis_gate=0.999"))
    assert (res.trials["lost_steps"] > 0).all()
    res, ref = _compare(_sc("faults.blob_loss=[[2, 1, 3]]", "estimator.lost_timeout=0.5",
                            "estimator.on_lost=stop"))
    lost = (ref.health[..., 1] & HEALTH_LOST) > 0
    assert lost.any() and (ref.u_follower[..., 1, :][lost] == 0).all()


def test_covariance_repair_and_saturation_equal_simulate():
    # a floor above the filter's smallest eigenvalue makes the repair run at every step
    res, _ = _compare(_sc("estimator.eigenvalue_floor=1e-3", duration=3.0))
    assert (res.trials["repaired_steps"] > 0).all()
    res, ref = _compare(_sc("controller.v_max=0.35", "controller.omega_max=0.8"))
    assert np.abs(ref.u_follower[..., 0]).max() == pytest.approx(0.35)


def test_many_followers_equal_simulate():
    from omniform.scenarios.formation import with_followers

    _compare(with_followers(_sc(duration=3.0), 5, "circle"), trials=2, seed=1)


# ---------------------------------------------------------------- estimator blocks

#: Estimators with blocks in the vectorised kernel besides the EKF.
ESTIMATOR_BLOCKS = ("iekf", "ukf", "mp-ekf")
_GATE_FAULTS = ("estimator.nis_gate=0.99", "faults.outlier_probability=0.03",
                "faults.spurious_probability=0.02", "faults.drop_probability=0.05",
                "faults.blob_loss=[[2, 2, 1.5]]", "truth.process_noise=true")


@pytest.mark.parametrize("kind", ESTIMATOR_BLOCKS)
def test_estimator_block_with_gate_faults_and_process_noise_equals_simulate(kind):
    res, ref = _compare(_sc(f"estimator.kind={kind}", *_GATE_FAULTS))
    assert res.trials["rejected_steps"].sum() > 0  # the gate did refuse measurements
    assert np.isnan(ref.y).any()


@pytest.mark.parametrize("kind", ESTIMATOR_BLOCKS)
def test_estimator_block_with_lost_stop_repair_and_saturation_equals_simulate(kind):
    res, ref = _compare(_sc(f"estimator.kind={kind}", "faults.blob_loss=[[2, 1, 3]]",
                            "estimator.lost_timeout=0.5", "estimator.on_lost=stop",
                            "estimator.eigenvalue_floor=1e-3", "controller.v_max=0.35",
                            "controller.omega_max=0.8", duration=5.0))
    assert (res.trials["lost_steps"] > 0).all() and (res.trials["repaired_steps"] > 0).all()
    assert np.abs(ref.u_follower[..., 0]).max() == pytest.approx(0.35)


def test_iekf_block_iterates_and_with_one_iteration_is_the_ekf_block():
    """The iterates move the estimate away from the EKF's (so the equality with ``simulate``
    above exercises them); with ``iterations = 1`` the iterated block is the EKF's, bit for bit."""
    sc = _sc("estimator.kind=iekf", duration=4.0)
    ekf = run_campaign(_sc(duration=4.0), trials=40, seed=6, record_every=1, rng="counter")
    iekf = run_campaign(sc, trials=40, seed=6, record_every=1, rng="counter")
    one = run_campaign(_sc("estimator.kind=iekf", "estimator.iekf.iterations=1", duration=4.0),
                       trials=40, seed=6, record_every=1, rng="counter")
    assert iekf.summary["kernel"] == one.summary["kernel"] == "soa"
    assert np.abs(iekf.timeseries["s_est"] - ekf.timeseries["s_est"]).max() > 1e-3
    for key in ("s_est", "P", "u_follower", "nis"):
        np.testing.assert_array_equal(one.timeseries[key], ekf.timeseries[key], err_msg=key)


@pytest.mark.parametrize("kind", ESTIMATOR_BLOCKS)
def test_estimator_block_is_independent_of_batch_threads_and_replays_alone(kind):
    """Counter and exact modes: the same trials whatever the batch size and thread count (the
    iterated EKF stops iterating a block of lanes when its last lane has converged, and a lane
    that converged earlier keeps its iterate), and a trial replayed alone."""
    sc = _sc(f"estimator.kind={kind}", "faults.outlier_probability=0.05", "estimator.nis_gate=0.99",
             "truth.process_noise=true", duration=2.0)
    for rng in ("counter", "exact"):
        one = run_campaign(sc, trials=150, seed=3, rng=rng, batch_size=1000, threads=1)
        many = run_campaign(sc, trials=150, seed=3, rng=rng, batch_size=70, threads=2)
        assert one.summary["kernel"] == "soa"
        for col in one.columns:
            np.testing.assert_array_equal(one.trials[col], many.trials[col], err_msg=(rng, col))
        alone = run_campaign(sc, seed=3, trial_indices=[137], rng=rng)
        for col in one.columns:
            assert alone.trials[col][0] == one.trials[col][137], (rng, col)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATOR_BLOCKS)
def test_estimator_block_counter_mode_agrees_with_exact_mode_within_monte_carlo_noise(kind):
    """As :func:`test_counter_mode_agrees_with_simulate_within_monte_carlo_noise` for the
    estimator's block: per-tract mean squared errors and the mean NEES of 200 counter-mode
    trials against 200 exact-mode ones (equal to ``simulate``), within 4.5 standard errors of
    the difference of two independent means."""
    sc = _sc(f"estimator.kind={kind}", duration=20.0)
    n = 200
    a = run_campaign(sc, trials=n, seed=11, rng="counter")
    b = run_campaign(sc, trials=n, seed=11, rng="exact")
    assert a.summary["kernel"] == b.summary["kernel"] == "soa"
    for j in range(len(a.summary["segments"])):
        for col in ("rho_rms", "formation_rms"):
            xa = a.trials[f"{col}_{j}"] ** 2
            xb = b.trials[f"{col}_{j}"] ** 2
            se = np.sqrt(xa.var(ddof=1) / n + xb.var(ddof=1) / n)
            assert abs(xa.mean() - xb.mean()) < 4.5 * se, (j, col)
    za, zb = a.trials["nees_mean"], b.trials["nees_mean"]
    assert abs(za.mean() - zb.mean()) < 4.5 * np.sqrt(za.var(ddof=1) / n + zb.var(ddof=1) / n)


# ---------------------------------------------------------------- counter mode


@pytest.mark.slow
def test_counter_mode_agrees_with_simulate_within_monte_carlo_noise():
    """Per-tract RMS errors of 200 counter-mode trials against 200 exact ones: the difference
    of two independent estimates of the same mean square, judged by their sample spread."""
    sc = _sc(duration=20.0)
    n = 200
    a = run_campaign(sc, trials=n, seed=11, rng="counter")
    b = run_campaign(sc, trials=n, seed=11, rng="exact")
    for j, (sa, sb) in enumerate(zip(a.summary["segments"], b.summary["segments"], strict=True)):
        for col in ("rho_rms", "formation_rms"):
            xa = a.trials[f"{col}_{j}"] ** 2
            xb = b.trials[f"{col}_{j}"] ** 2
            se = np.sqrt(xa.var(ddof=1) / n + xb.var(ddof=1) / n)
            assert abs(xa.mean() - xb.mean()) < 4.5 * se, (j, col)
    # the NEES of the 6-state filter: means of two samples of 200 trials agree
    za, zb = a.trials["nees_mean"], b.trials["nees_mean"]
    assert abs(za.mean() - zb.mean()) < 4.5 * np.sqrt(za.var(ddof=1) / n + zb.var(ddof=1) / n)


def test_counter_mode_is_independent_of_batch_threads_and_replays_alone():
    sc = _sc("faults.outlier_probability=0.05", "estimator.nis_gate=0.99", "truth.process_noise=true",
             duration=2.0)
    one = run_campaign(sc, trials=150, seed=3, rng="counter", batch_size=1000, threads=1)
    many = run_campaign(sc, trials=150, seed=3, rng="counter", batch_size=70, threads=2)
    for col in one.columns:
        np.testing.assert_array_equal(one.trials[col], many.trials[col], err_msg=col)
    alone = run_campaign(sc, seed=3, trial_indices=[137], rng="counter")
    for col in one.columns:
        assert alone.trials[col][0] == one.trials[col][137]
    np.testing.assert_allclose(one.nees, many.nees, rtol=1e-12)


def test_exact_mode_is_independent_of_threads():
    sc = _sc(duration=2.0)
    one = run_campaign(sc, trials=130, seed=2, rng="exact", threads=1)
    two = run_campaign(sc, trials=130, seed=2, rng="exact", threads=2)
    for col in one.columns:
        np.testing.assert_array_equal(one.trials[col], two.trials[col], err_msg=col)


# ---------------------------------------------------------------- kernel choice


def test_kernel_choice_follows_declared_blocks():
    sc = _sc()
    assert path_refusal(sc, PATHS["soa"]) is None
    assert select_kernel(sc, "auto", "counter") == ("soa", "counter", [])
    kernel, rng, notes = select_kernel(sc, "scalar", "counter")
    assert (kernel, rng) == ("scalar", "exact") and "exact" in notes[0]
    with pytest.raises(ValueError, match="rng"):
        select_kernel(sc, "auto", "fast")
    gated = _sc("estimator.nis_gate=0.99")
    assert select_kernel(gated, "scalar")[0] == "scalar"  # both kernels gate
    assert select_kernel(gated)[0] == "soa"
    for kind in ESTIMATOR_BLOCKS:
        assert select_kernel(_sc(f"estimator.kind={kind}"), "auto", "counter") == ("soa", "counter", [])
    with pytest.raises(ValueError, match="no estimator block 'pf'"):  # nor a compiled path
        select_kernel(_sc("estimator.kind=pf"), "soa", "counter")
    kernel, rng, notes = select_kernel(_sc("estimator.kind=pf"), "auto", "counter")
    assert (kernel, rng) == ("stepwise", "exact")
    assert "no estimator block 'pf'" in notes[0] and "no compiled path" in notes[1]


# ---------------------------------------------------------------- leader table, medians


def _leader_step_by_step(sc, u_leader):
    from omniform.models import unicycle_step

    K = u_leader.shape[0]
    poses = np.empty((K, 3))
    pose = np.asarray(sc.leader.initial_pose, dtype=float)[None, :]
    for k in range(K):
        poses[k] = pose[0]
        if k + 1 < K:
            pose = unicycle_step(pose, u_leader[k : k + 1, 0], u_leader[k : k + 1, 1], sc.dt)
    return poses


@pytest.mark.parametrize("name", ["paper-sim", "paper-experiment", "crossing", "paper-sim-active"])
def test_leader_table_is_unicycle_step_bit_for_bit(name):
    """The vectorised leader path equals ``unicycle_step`` applied step after step, exactly."""
    from omniform.campaigns.soa import leader_table
    from omniform.simulation.params import leader_inputs

    sc = load_scenario(name, ["duration=30.0"])
    u = np.ascontiguousarray(leader_inputs(sc, np.arange(sc.steps) * sc.dt))
    LT = leader_table(sc, u)
    np.testing.assert_array_equal(LT[:, :3], _leader_step_by_step(sc, u))
    np.testing.assert_array_equal(LT[:, 3], np.cos(LT[:, 2]))


def test_compiled_tract_medians_equal_numpy():
    """Odd and even tract lengths, ties, one value: the lane-wise median of the kernel's bounded
    buffer equals ``np.median``."""
    from omniform.campaigns.soa import LANES, tract_medians

    rng = np.random.default_rng(5)
    buf = rng.standard_normal((41, 3, LANES))
    buf[:, 1, :5] = np.round(buf[:, 1, :5])  # ties
    out = np.empty(LANES)
    tmp = np.empty(41)
    for n in (1, 2, 17, 40, 41):
        for blk in range(3):
            tract_medians(buf, n, blk, out, tmp)
            np.testing.assert_array_equal(out, np.median(buf[:n, blk], axis=0))


def test_tract_medians_equal_numpy_median():
    """The kernel's own selection gives numpy's median bit for bit: odd and even counts, ties,
    sorted and reversed input, one value."""
    from omniform.campaigns.soa import LANES, tract_medians

    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 4, 5, 10, 11, 100, 101, 777):
        for kind in ("normal", "ties", "sorted", "reversed"):
            a = rng.standard_normal(n)
            if kind == "ties":
                a = np.round(a, 1)
            elif kind == "sorted":
                a = np.sort(a)
            elif kind == "reversed":
                a = np.sort(a)[::-1].copy()
            buf = np.ascontiguousarray(np.broadcast_to(a[:, None, None], (n, 1, LANES)))
            out = np.zeros(LANES)
            tract_medians(buf, n, 0, out, np.zeros(n))
            assert np.all(out == np.median(a)), (n, kind)


_COMPILED_STAGES = """
import json, sys
from omniform.campaigns import run_campaign, soa
from omniform.scenarios import load_scenario
names = ("update_stage", "control_predict_stage", "ukf_update_stage", "control_ukf_predict_stage",
         "iekf_first_stage", "mp_update_stage", "fault_stage", "truth_noise_stage", "record_state")
groups = [[]]
for a in sys.argv[1:]:
    if a == "--":
        groups.append([])
    else:
        groups[-1].append(a)
for overrides in groups:
    before = {n: len(getattr(soa, n).signatures) for n in names}
    sc = load_scenario("paper-sim", ["duration=0.5", *overrides])
    run_campaign(sc, trials=8, rng="counter", kernel="soa", threads=1)
    print(json.dumps({n: len(getattr(soa, n).signatures) - before[n] for n in names}))
"""


@pytest.mark.slow
def test_the_vectorised_loop_compiles_only_what_the_scenario_uses(tmp_path):
    """From an empty cache, the paper's EKF scenario compiles the EKF's stages and none of
    the other estimators' (the estimator is chosen by type when the loop compiles); the
    faults', the truth noise's and the records' stages, switched at run time, compile with
    the loop. A UKF scenario with faults, run next in the same process, compiles the UKF's
    stages, and neither the EKF's nor the faults' again: the faults are a switch of the same
    types, not a specialisation of their own."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), OMNIFORM_QUIET_COMPILE="1")
    r = subprocess.run([sys.executable, "-c", _COMPILED_STAGES, "--", "estimator.kind=ukf",
                        "faults.outlier_probability=0.05"],
                       capture_output=True, text=True, env=env, check=True)
    ekf, ukf = (json.loads(line) for line in r.stdout.strip().splitlines()[-2:])
    assert ekf["update_stage"] == 1 and ekf["control_predict_stage"] == 1
    assert all(ekf[n] == 0 for n in ("ukf_update_stage", "control_ukf_predict_stage",
                                     "iekf_first_stage", "mp_update_stage")), ekf
    assert all(ekf[n] == 1 for n in ("fault_stage", "truth_noise_stage", "record_state")), ekf
    assert ukf["ukf_update_stage"] == 1 and ukf["control_ukf_predict_stage"] == 1, ukf
    assert all(ukf[n] == 0 for n in ("update_stage", "iekf_first_stage", "fault_stage",
                                     "truth_noise_stage", "record_state")), ukf
