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
