import numpy as np
import pytest

from omniform.robot import FormationNode
from omniform.sensing import beta_from_view_angles
from omniform.simulation import simulate


def test_node_reproduces_the_simulation(paper):
    """The on-robot API runs the same code as the simulation: same estimates and commands."""
    sc = paper.model_copy(update={"duration": 3.0})
    res = simulate(sc, trials=1, seed=9)
    node = FormationNode.from_scenario(sc)
    for k in range(res.t.size):
        out = node.step(res.y[0, k], res.u_leader[k])
        np.testing.assert_allclose(out.s, res.s_est[0, k], atol=1e-13)
        np.testing.assert_allclose(out.P, res.P[0, k], atol=1e-15)
        np.testing.assert_allclose(out.u_follower, res.u_follower[0, k], atol=1e-12)


def test_step_from_angles_composes_beta(paper):
    a, b = FormationNode.from_scenario(paper), FormationNode.from_scenario(paper)
    xi, psi, eta = np.array([2.0, -1.9]), np.array([2.1, -1.8]), np.array([0.3, 0.1])
    oa = a.step_from_angles(xi, psi, eta, [0.3, 0.0])
    ob = b.step(np.stack([psi, beta_from_view_angles(xi, eta)], -1), [0.3, 0.0])
    np.testing.assert_array_equal(oa.s, ob.s)


def test_missing_follower_only_predicts(paper):
    node = FormationNode.from_scenario(paper)
    prior = node.prior
    out = node.step([[np.nan, np.nan], [-1.88, 0.52]], [0.3, 0.0])
    from omniform.estimation.consistency import estimation_error

    np.testing.assert_allclose(estimation_error(out.s[0], prior.s[0]), 0, atol=1e-15)
    assert np.abs(estimation_error(out.s[1], prior.s[1])).max() > 1e-6
    np.testing.assert_allclose(out.P[0], prior.P[0], atol=1e-15)


def test_shape_errors(paper):
    node = FormationNode.from_scenario(paper)
    with pytest.raises(ValueError, match="shape"):
        FormationNode(node.params, np.zeros((3, 3)), np.zeros((3, 3, 3)))


@pytest.mark.parametrize("compiled", [False, True])
def test_the_node_keeps_no_reference_to_its_inputs(paper, compiled):
    """Inputs are read during the call only: a caller reusing (overwriting) its arrays between
    frames gets what fresh arrays give, with and without timestamps."""
    rng = np.random.default_rng(4)
    frames = [(np.array([[2.18, 1.05], [-1.88, 0.52]]) + 0.01 * rng.standard_normal((2, 2)),
               np.array([0.3, 0.05 * k])) for k in range(6)]
    for stamped in (False, True):
        fresh = FormationNode.from_scenario(paper, compiled=compiled)
        reused = FormationNode.from_scenario(paper, compiled=compiled)
        y_buf, u_buf = np.empty((2, 2)), np.empty(2)
        for k, (y, u) in enumerate(frames):
            t = 0.1 * k if stamped else None
            a = fresh.step(y.copy(), u.copy(), t=t)
            y_buf[:], u_buf[:] = y, u
            b = reused.step(y_buf, u_buf, t=t)
            y_buf[:], u_buf[:] = np.nan, 1e3  # the caller overwrites its buffers at once
            np.testing.assert_array_equal(a.s, b.s)
            np.testing.assert_array_equal(a.u_follower, b.u_follower)
        assert isinstance(a, tuple) and a._fields[0] == "u_follower"
