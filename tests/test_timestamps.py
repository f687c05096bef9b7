"""FormationNode on real timestamps: jittered and dropped frames keep the estimate consistent.

The truth moves over the actual intervals between frames (with the filter's process noise,
scaled to each interval, so that the filter is consistent by construction); the node gets each
frame's timestamp. The fraction of frames whose 15-trial average NEES lies in its 95 % band is
compared with that of a fixed period; the bound is three standard errors of the difference,
estimated by batch means over blocks of frames.
"""

import numpy as np
import pytest

from omniform.estimation import nees, nees_band
from omniform.geometry import follower_poses_from_polar, polar_from_poses
from omniform.models import unicycle_step
from omniform.robot import FormationNode
from omniform.scenarios import load_scenario
from omniform.sensing import AngleSensor
from omniform.simulation.closed_loop import initial_state
from omniform.simulation.params import LoopParams, leader_inputs

TRIALS = 15
BLOCKS = 20


def run(sc, seed, jitter=0.0, drop=0.0, timestamps=True, compiled=True):
    """Per-frame average NEES over trials, the frames' times and the number of frames fused."""
    params = LoopParams.from_scenario(sc)
    sensor = AngleSensor(d=params.d, sigma=tuple(sc.sensor.sigma))
    leader, followers, _ = initial_state(sc, params, TRIALS)
    nodes = [FormationNode.from_scenario(sc, compiled=compiled) for _ in range(TRIALS)]
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(params.Qd)
    K = sc.steps
    t = np.zeros(TRIALS)
    out = np.empty((K, TRIALS))
    for k in range(K):
        y = sensor.measure(leader, followers, rng.standard_normal((TRIALS, params.q, 3))).y
        u_l = leader_inputs(sc, t)
        s_true = polar_from_poses(leader, followers, params.d)
        u_f = np.empty((TRIALS, params.q, 2))
        for n, node in enumerate(nodes):
            o = node.step(y[n], u_l[n], t=t[n] if timestamps else None)
            u_f[n] = o.u_follower
            out[k, n] = nees(s_true[n], o.s, o.P).sum()
        # the next frame comes after a jittered period; each dropped frame (independently with
        # probability `drop`) adds a period
        periods = rng.geometric(1.0 - drop, TRIALS)
        dt = sc.dt * periods * (1.0 + rng.uniform(-jitter, jitter, TRIALS))
        for n in range(TRIALS):
            leader[n] = unicycle_step(leader[n], u_l[n, 0], u_l[n, 1], dt[n])
            followers[n] = unicycle_step(followers[n], u_f[n, :, 0], u_f[n, :, 1], dt[n])
        s = polar_from_poses(leader, followers, params.d)
        w = rng.standard_normal((TRIALS, params.q, 3, 1))
        s = s + np.sqrt(dt / sc.dt)[:, None, None] * (chol @ w)[..., 0]
        followers = follower_poses_from_polar(leader, s, params.d)
        t = t + dt
    return out.mean(axis=1)


def in_band(avg, q):
    lo, hi = nees_band(TRIALS, 3 * q)
    inside = (avg >= lo) & (avg <= hi)
    blocks = inside[: len(inside) // BLOCKS * BLOCKS].reshape(BLOCKS, -1).mean(axis=1)
    return inside.mean(), blocks.std(ddof=1) / np.sqrt(BLOCKS)


@pytest.fixture(scope="module")
def sc():
    # the arcs of paper-sim (the range observable throughout), truth with process noise
    return load_scenario("paper-sim", [
        "duration=10", "truth.process_noise=true", "estimator.initial_range_scale=1.0",
        "leader.segments=[{until: 10, v: 0.3, omega: pi/8}]",
    ])


@pytest.fixture(scope="module")
def fixed(sc):
    return in_band(run(sc, seed=11), sc.q)


@pytest.mark.slow
@pytest.mark.parametrize("drop", [0.0, 0.2])
def test_jittered_frames_keep_nees_in_band(sc, fixed, drop):
    p0, se0 = fixed
    p1, se1 = in_band(run(sc, seed=12, jitter=0.3, drop=drop), sc.q)
    assert p0 > 0.8  # the filter is consistent with a fixed period
    assert abs(p1 - p0) <= 3 * np.hypot(se0, se1), (p0, p1, se0, se1)


@pytest.mark.slow
def test_ignoring_the_timestamps_is_detected(sc, fixed):
    """The same jittered frames predicted over a fixed T_c fall out of the band: the check above
    can fail."""
    p0, se0 = fixed
    p1, se1 = in_band(run(sc, seed=12, jitter=0.3, drop=0.2, timestamps=False), sc.q)
    assert p0 - p1 > 3 * np.hypot(se0, se1), (p0, p1)


def test_numpy_and_compiled_nodes_agree_on_timestamps(sc):
    short = sc.model_copy(update={"duration": 0.3})
    a = run(short, seed=3, jitter=0.3, drop=0.2, compiled=True)
    b = run(short, seed=3, jitter=0.3, drop=0.2, compiled=False)
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_timestamps_must_increase(sc):
    node = FormationNode.from_scenario(sc)
    y = [[2.18, 1.05], [-1.88, 0.52]]
    node.step(y, [0.3, 0.0], t=5.0)
    with pytest.raises(ValueError, match="increase"):
        node.step(y, [0.3, 0.0], t=5.0)
    with pytest.raises(ValueError, match="timestamp"):
        node.step(y, [0.3, 0.0])
