"""Observability engine (Sec. III) on the paper's model: closed forms of the paper, Lie matrix
agreement, Kalman rank, block structure, report round trip, worked example, CLI."""

import json
import runpy
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
import typer
from typer.testing import CliRunner

from omniform.observability import symbolic as S
from omniform.cli.observability import register
from omniform.observability.exact import matrix_values_mod, rank_mod
from omniform.observability.report import to_dict, to_json

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lf1():
    return S.analyse(S.leader_follower_model(1))


def test_det_jbar_closed_form(lf1):
    """det J_bar = (psi' + omega_L)/rho with rows [d psi; d psi'; d beta] (eq. 13, NOTES)."""
    (bl,) = lf1.blocks
    minor = bl.certifying_minors[0]
    assert minor.rows == ("d(psi)", "d(psi_dot)", "d(beta)")
    rho, psi, beta, v_f, w_f, v_l, w_l, d = sp.symbols("rho psi beta v_F omega_F v_L omega_L d")
    expected = (-v_f * sp.sin(beta + psi) + d * w_f * sp.cos(beta + psi) + v_l * sp.sin(psi)) / rho**2
    by_name = {str(s): s for s in minor.determinant.free_symbols}
    got = minor.determinant.xreplace({by_name[k]: sp.Symbol(k) for k in by_name})
    assert sp.simplify(got - expected) == 0
    psi_dot, omega_l = sp.symbols("psi_dot omega_L")
    rew = minor.in_output_derivatives
    names = {str(s): s for s in rew.free_symbols}
    assert sp.simplify(rew - (names["psi_dot"] + names["omega_L"]) / names["rho"]) == 0


def test_a_follower_of_a_formation_is_the_formation_of_one_renamed(lf1):
    """Follower 2's block of a formation of three is the one-follower problem with its symbols
    renamed (its inputs carry derivatives to the formation's order, 8, which its rows never
    reach): the same certifying minor and rank-drop conditions, taken from the closed forms
    of ``q = 1`` without computing any anew."""
    from omniform.observability import analysis as A

    misses = (A._cached_rank_drop.cache_info().misses, A._cached_minors.cache_info().misses)
    a3 = S.analyse(S.leader_follower_model(3))
    assert (A._cached_rank_drop.cache_info().misses, A._cached_minors.cache_info().misses) == misses
    names = {"rho": "rho_2", "psi": "psi_2", "beta": "beta_2", "v_F": "v_F2", "omega_F": "omega_F2",
             "d": "d_2", "v_F_dot": "v_F2_dot", "omega_F_dot": "omega_F2_dot"}

    def renamed(e):
        return e.xreplace({x: sp.Symbol(names[x.name], **x.assumptions0)
                           for x in e.free_symbols if x.name in names})

    (one,), two = lf1.blocks, a3.blocks[1]
    # the same canonical problem (whatever this process analysed before)
    assert A._canonical(two.model, 2)[0] == A._canonical(one.model, 2)[0]
    assert sp.simplify(renamed(one.certifying_minors[0].determinant) - two.certifying_minors[0].determinant) == 0
    assert one.rank_drop.all_of and len(one.rank_drop.all_of) == len(two.rank_drop.all_of)
    for e1, e2 in zip(one.rank_drop.all_of, two.rank_drop.all_of):
        assert sp.expand(renamed(e1) - e2) == 0


def test_row_order_flips_sign():
    m = S.leader_follower_model(1)
    J = S.extended_output_jacobian(m, order=1).matrix  # rows psi, psi', beta, beta'
    a = J.extract([0, 1, 2], [0, 1, 2]).det()
    b = J.extract([0, 2, 1], [0, 1, 2]).det()
    assert sp.simplify(a + b) == 0 and sp.simplify(a) != 0


def test_generic_rank_and_operating_sets(lf1):
    assert lf1.generic_rank == 3 and lf1.observable
    cases = S.leader_follower_operating_points(1)
    f = S.leader_follower_model(1).f
    arc = cases["arc, formation held"]
    assert [sp.simplify(e.subs(arc)) for e in f[:2]] == [0, 0]  # rho' = psi' = 0 there
    assert S.rank_on(lf1, cases["straight, constant relative pose"]) == [2]
    assert S.rank_on(lf1, cases["arc, formation held"]) == [3]
    det = lf1.blocks[0].certifying_minors[0].determinant
    on_arc = sp.simplify(det.subs(cases["arc, formation held"]))
    names = {str(s): s for s in on_arc.free_symbols}
    assert sp.simplify(on_arc - names["omega_L"] / names["rho"]) == 0


def test_straight_motion_kills_all_derivative_rows_numerically():
    """Sec. III-D: with y constant every derivative row is parallel to d beta: rank 2."""
    m = S.leader_follower_model(1)
    J = S.extended_output_jacobian(m).matrix
    subs = S.leader_follower_operating_points(1)["straight, constant relative pose"]
    Js = J.subs(subs)
    vals = {s: v for s, v in zip(sorted(Js.free_symbols, key=str), [0.1, 0.7, 1.3, 0.4])}
    A = np.array(Js.subs(vals).evalf(), dtype=float)
    assert np.allclose(A[:, 0], 0.0)  # the rho column vanishes
    assert np.linalg.matrix_rank(A, tol=1e-10) == 2


@pytest.mark.parametrize("q", [2, 3, 4])
def test_q_followers_block_structure(q):
    a = S.analyse(S.leader_follower_model(q))
    assert len(a.blocks) == q
    assert [len(b.states) for b in a.blocks] == [3] * q
    assert a.generic_rank == 3 * q
    for i, bl in enumerate(a.blocks, start=1):
        assert [str(s) for s in bl.states] == [f"rho_{i}", f"psi_{i}", f"beta_{i}"]
        assert bl.certifying_minors[0].rows == (f"d(psi_{i})", f"d(psi_{i}_dot)", f"d(beta_{i})")
        assert {str(s) for s in bl.certifying_minors[0].determinant.free_symbols} == {
            f"rho_{i}", f"psi_{i}", f"beta_{i}", f"v_F{i}", f"omega_F{i}", "v_L", f"d_{i}"}


def test_whole_q2_eoj_is_block_diagonal_and_rank_6():
    """Without the split, the low-order EOJ of q = 2 has the block pattern of eq. (2)."""
    m = S.leader_follower_model(2)
    e = S.extended_output_jacobian(m, order=2)
    for r, (i, k) in enumerate(e.rows):
        follower = i // 2
        other = [c for c in range(6) if c // 3 != follower]
        assert all(e.matrix[r, c] == 0 for c in other)
    syms = sorted(e.matrix.free_symbols, key=str)
    assert S.generic_rank(e.matrix, syms, seed=3) == 6


@pytest.mark.slow
def test_unsplit_q2_eoj_and_lie_matrix_have_rank_6():
    """The whole 3q-state model, not split into blocks, to order 3: same rank as the blocks."""
    m = S.leader_follower_model(2)
    e = S.extended_output_jacobian(m, order=3)
    lie = S.lie_observability_matrix(m, order=3)
    syms = sorted(e.matrix.free_symbols, key=str)
    ranges = dict(m.sample_ranges)
    assert S.generic_rank(e.matrix, syms, seed=5, ranges=ranges) == 6
    assert S.generic_rank(lie.matrix, syms, seed=5, ranges=ranges) == 6


def _random_model(rng, n_states):
    xs = sp.symbols(f"x0:{n_states}")
    u = sp.Symbol("u")
    f = [sp.sin(xs[(i + 1) % n_states]) * xs[i] + rng.integers(1, 3) * u * sp.cos(xs[i])
         for i in range(n_states)]
    h = [xs[0] ** 2 + sp.sin(xs[1])]
    return S.ObservabilityModel(xs, [u], f, h)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_eoj_and_lie_matrix_agree_at_random_points(seed):
    """eqs. (8)-(11): the rows are equal, not only the ranks -- checked exactly, modulo p, at
    random points (both matrices evaluated at the same point)."""
    rng = np.random.default_rng(seed)
    for model in (_random_model(rng, 3), S.leader_follower_model(1)):
        for input_derivatives in (False, True):
            e = S.extended_output_jacobian(model, input_derivatives=input_derivatives)
            lie = S.lie_observability_matrix(model, input_derivatives=input_derivatives)
            both = e.matrix.col_join(lie.matrix)
            syms = sorted(both.free_symbols, key=str)
            vals = matrix_values_mod(both, syms, rng, 2)
            k = e.matrix.rows
            assert np.array_equal(vals[:, :k], vals[:, k:])
            assert rank_mod(vals[0, :k]) == S.generic_rank(e.matrix, syms, seed=seed)


def _kalman_rank(A, C):
    n = A.shape[0]
    O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    return np.linalg.matrix_rank(O)


@pytest.mark.parametrize("seed", range(6))
def test_linear_systems_rank_equals_kalman_rank(seed):
    rng = np.random.default_rng(seed)
    n, m = 4, 1 + seed % 2
    # Build unobservable modes on purpose for some seeds: a similarity of a block-triangular pair.
    A = rng.integers(-2, 3, (n, n)).astype(float)
    C = rng.integers(-2, 3, (m, n)).astype(float)
    if seed % 3 == 0:
        A[:2, 2:] = 0.0
        C[:, 2:] = 0.0
        T = np.eye(n) + np.triu(rng.integers(-1, 2, (n, n)), 1)
        A = T @ A @ np.linalg.inv(T)
        C = C @ np.linalg.inv(T)
    xs = sp.symbols(f"x0:{n}")
    u = sp.Symbol("u")
    B = rng.integers(-1, 2, n)
    Ar, Cr = sp.Matrix(np.round(A, 12)).applyfunc(sp.nsimplify), sp.Matrix(np.round(C, 12)).applyfunc(sp.nsimplify)
    f = list(Ar * sp.Matrix(xs) + sp.Matrix(B) * u)
    h = list(Cr * sp.Matrix(xs))
    model = S.ObservabilityModel(xs, [u], f, h)
    a = S.analyse(model)
    assert a.generic_rank == _kalman_rank(A, C)


def test_kalman_rank_deficient_case_is_exercised():
    A = np.diag([1.0, 2.0, 3.0])
    C = np.array([[1.0, 1.0, 0.0]])
    xs = sp.symbols("x0:3")
    model = S.ObservabilityModel(xs, [], list(sp.Matrix(A) * sp.Matrix(xs)), [xs[0] + xs[1]])
    assert S.analyse(model, use_blocks=False).generic_rank == _kalman_rank(A, C) == 2


def test_landmark_example_published_answer():
    ns = runpy.run_path(str(ROOT / "examples" / "landmark_bearing.py"))
    body = S.ObservabilityModel(ns["states"], ns["inputs"], ns["f"], ns["h"], ns["parameters"])
    assert S.analyse(body).generic_rank == 2
    J = S.extended_output_jacobian(body).matrix
    x, y, x_l, y_l = ns["x"], ns["y"], ns["x_l"], ns["y_l"]
    assert sp.simplify(J * sp.Matrix([-(y - y_l), x - x_l, 1])) == sp.zeros(3, 1)
    compass = S.ObservabilityModel(ns["states"], ns["inputs"], ns["f"], ns["h"] + [ns["theta"]],
                                   ns["parameters"])
    a = S.analyse(compass, extras=False)
    assert a.generic_rank == 3
    assert S.rank_on(a, {ns["v"]: 0}) == [2]
    # the engine finds the rotation itself, as a formula
    (direction,) = S.analyse(body).blocks[0].directions
    assert direction == {x: -(y - y_l), y: x - x_l, ns["theta"]: 1}


def test_json_is_parsable_and_round_trips(lf1):
    data = json.loads(to_json(lf1))
    assert data["states"] == {"rho": "observable", "psi": "observable", "beta": "observable"}
    assert data["unobservable_directions"] == []
    assert data["state_names"] == ["rho", "psi", "beta"]
    assert data["inputs"] == ["v_F", "omega_F", "v_L", "omega_L"]
    assert data["parameters"] == ["d"]
    assert data["generic_rank"] == 3
    names = data["state_names"] + data["inputs"] + data["parameters"]
    loc = {k: sp.Symbol(k) for k in names}
    det = sp.parse_expr(data["certifying_minors"][0]["determinant"], local_dict=loc)
    orig = lf1.blocks[0].certifying_minors[0].determinant
    pt = {"rho": 0.8, "psi": 2.1, "beta": 0.6, "v_F": 0.3, "omega_F": -0.2, "v_L": 0.25,
          "omega_L": 0.4, "d": 0.1}
    assert float(det.subs({loc[k]: v for k, v in pt.items()})) == pytest.approx(
        float(orig.subs({s: pt[str(s)] for s in orig.free_symbols})))
    for cond in data["rank_drop_conditions"][0]["all_of"]:
        sp.parse_expr(cond, local_dict=loc)


def test_cli_prints_paper_result_and_json():
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():  # a second command keeps typer from collapsing the app to one command
        pass

    runner = CliRunner()
    res = runner.invoke(app, ["observability", "--followers", "2", "--symbolic-budget", "6"])
    assert res.exit_code == 0, res.output
    assert "(omega_L + psi_1_dot)/rho_1" in res.output
    assert "straight, constant relative pose: rank 4" in res.output
    assert "arc, formation held: rank 6" in res.output
    res = runner.invoke(app, ["observability", "--followers", "1", "--json",
                              "--symbolic-budget", "0"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["generic_rank"] == 3
    assert "block 1: certifying minors" not in data["skipped"]  # one block: no prefix
    assert "certifying minors" in data["skipped"]
    res = runner.invoke(app, ["observability", "--followers", "1", "--latex",
                              "--symbolic-budget", "3"])
    assert res.exit_code == 0 and "\\begin{align*}" in res.output
    res = runner.invoke(app, ["observability", "--model",
                              str(ROOT / "examples" / "landmark_bearing.py")])
    assert res.exit_code == 0, res.output
    assert "generic rank 2 < n = 3" in res.output
