"""The CBF safety filter: the two-variable QP against a general solver, the barrier condition
on the true motion, and no change when the robots are far apart."""

import numpy as np
import pytest
from scipy.optimize import minimize

from omniform.control import SafetyParams, pair_distances, safety_filter
from omniform.control.safety import solve_qp2
from omniform.geometry import follower_poses_from_polar, polar_from_poses
from omniform.models import unicycle_step


def test_qp_equals_a_general_solver(rng):
    for _ in range(40):
        m = rng.integers(1, 4)
        A = rng.normal(size=(m, 2))
        x_feas = rng.normal(size=2)
        b = A @ x_feas - rng.uniform(0, 1, m)  # x_feas is feasible
        v0 = rng.normal(size=2) * 2
        v, active = solve_qp2(v0, A, b)
        ref = minimize(lambda x: np.sum((x - v0) ** 2), x_feas, jac=lambda x: 2 * (x - v0),
                       constraints=[{"type": "ineq", "fun": lambda x: A @ x - b, "jac": lambda x: A}],
                       method="SLSQP", options={"ftol": 1e-14, "maxiter": 200})
        np.testing.assert_allclose(v, ref.x, atol=1e-6)
        assert np.all(A @ v >= b - 1e-9)
        assert active == (not np.all(A @ v0 >= b))


def test_qp_is_batched(rng):
    A = rng.normal(size=(5, 3, 2))
    b = np.einsum("nmi,ni->nm", A, rng.normal(size=(5, 2))) - 0.1
    v0 = rng.normal(size=(5, 2))
    v, active = solve_qp2(v0, A, b)
    for n in range(5):
        vn, an = solve_qp2(v0[n], A[n], b[n])
        np.testing.assert_allclose(v[n], vn, atol=1e-14)
        assert active[n] == an


def barrier_rates(s, u, u_l, d, D, dt=1e-6):
    """h and h' of every pair on the true motion (finite difference of the world step)."""
    leader = np.zeros(3)
    f0 = follower_poses_from_polar(leader, s, d)
    dist0 = pair_distances(leader, f0, d)
    l1 = unicycle_step(leader, u_l[0], u_l[1], dt)
    f1 = unicycle_step(f0, u[:, 0], u[:, 1], dt)
    dist1 = pair_distances(l1, f1, d)
    return dist0**2 - D**2, (dist1**2 - dist0**2) / dt


def test_filtered_commands_meet_the_barrier_condition(rng):
    d = np.array([0.1, 0.1, 0.1])
    prm = SafetyParams(distance=0.2, rate=2.0)
    checked = changed = 0
    for _ in range(200):
        s = np.column_stack([rng.uniform(0.21, 0.6, 3), rng.uniform(1.2, 5.1, 3), rng.uniform(-1, 1, 3)])
        h, _ = barrier_rates(s, np.zeros((3, 2)), np.array([0.3, 0.0]), d, 0.2)
        if np.any(h < 0):
            continue  # start inside the safe set
        u = rng.normal(size=(3, 2)) * [0.5, 3.0]
        u_l = np.array([0.3, rng.uniform(-0.5, 0.5)])
        us, active = safety_filter(s, u, u_l, d, prm)
        h, hdot = barrier_rates(s, us, u_l, d, 0.2)
        assert np.all(hdot >= -prm.rate * h - 1e-4), (hdot, h)
        checked += 1
        changed += bool(active.any())
    assert checked > 20 and changed > 5


def test_far_apart_nothing_changes():
    d = np.array([0.1, 0.1])
    s = np.array([[0.6, 3 * np.pi / 4, 0.0], [0.6, -3 * np.pi / 4, 0.0]])
    u = np.array([[0.3, 0.1], [0.3, -0.1]])
    us, active = safety_filter(s, u, np.array([0.3, 0.0]), d, SafetyParams(distance=0.2))
    np.testing.assert_array_equal(us, u)
    assert not active.any()


def test_pair_distances_orders_leader_pairs_first():
    d = np.array([0.0, 0.0, 0.0])
    leader = np.array([0.0, 0.0, 0.0])
    followers = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, -2.0, 0.0]])
    np.testing.assert_allclose(pair_distances(leader, followers, d), [1.0, 2.0, 2.0, np.sqrt(5), np.sqrt(5), 4.0])
    assert polar_from_poses(leader, followers, d)[0, 0] == pytest.approx(1.0)
