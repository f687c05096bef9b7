"""Known answers: bearing-only target motion analysis with and without an observer manoeuvre, a
unicycle with one range anchor with and without a compass, linear systems against their Kalman
rank, and identifiability benchmarks with published answers (two-compartment models,
Lotka-Volterra, SIR). The models are the files of ``examples/models``; the answers are written
here from the literature cited in each file."""

from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from omniform.observability.analysis import analyse
from omniform.observability.model import ObservabilityModel, load_user_model

MODELS = Path(__file__).resolve().parents[1] / "examples" / "models"


def _load(name):
    return load_user_model(MODELS / f"{name}.py")[0]


def _names(verdicts, value):
    return {str(s) for s, v in verdicts.items() if v is value}


def _assert_parallel(got: dict, expected: dict):
    """Two directions (dict symbol -> component) are equal up to a nonzero scalar function."""
    names = {str(k): k for k in got}
    assert set(names) == {str(k) for k in expected}
    by = {str(k): v for k, v in expected.items()}
    keys = sorted(names)
    ref = keys[0]
    for k in keys[1:]:
        lhs = got[names[k]] * sp.sympify(by[ref]) - got[names[ref]] * sp.sympify(by[k])
        assert sp.simplify(lhs.xreplace({s: sp.Symbol(str(s)) for s in lhs.free_symbols})) == 0


SEEDS = [0, 1, 17, 74]


@pytest.mark.parametrize("seed", SEEDS)
def test_bearing_only_tma_needs_an_observer_manoeuvre(seed):
    a = analyse(_load("tma_bearing_only"), seed=seed, extras=False)
    assert a.generic_rank == 4 and a.observable
    still = analyse(_load("tma_bearing_only_no_manoeuvre"), seed=seed)
    assert still.generic_rank == 3
    assert _names(still.verdicts, True) == set()
    (direction,) = still.blocks[0].directions
    x, y, vx, vy = sp.symbols("x y v_x v_y")
    _assert_parallel(direction, {x: x, y: y, vx: vx, vy: vy})  # the scale


@pytest.mark.parametrize("seed", SEEDS)
def test_unicycle_range_anchor_rotation_and_compass(seed):
    a = analyse(_load("unicycle_range_anchor"), seed=seed)
    assert a.generic_rank == 2 and not any(a.verdicts.values())
    (direction,) = a.blocks[0].directions
    x, y, th, xa, ya = sp.symbols("x y theta x_a y_a")
    _assert_parallel(direction, {x: -(y - ya), y: x - xa, th: 1})  # rotation about the anchor
    c = analyse(_load("unicycle_range_anchor_compass"), seed=seed, extras=False)
    assert c.generic_rank == 3 and all(c.verdicts.values())


def _kalman_rank(A, C):
    n = A.shape[0]
    O = sp.Matrix.vstack(*[C * A**k for k in range(n)])
    return O.rank()


@pytest.mark.parametrize("seed", range(8))
def test_linear_systems_against_kalman_rank(seed):
    rng = np.random.default_rng(100 + seed)
    n = [3, 5, 8, 12][seed % 4]
    m = 1 + seed % 2
    A = rng.integers(-2, 3, (n, n))
    C = rng.integers(-2, 3, (m, n))
    if seed % 2 == 0:  # unobservable modes on purpose: a hidden block, then a change of basis
        k = n // 2
        A[:k, k:] = 0
        C[:, k:] = 0
        T = np.eye(n, dtype=int) + np.triu(rng.integers(-1, 2, (n, n)), 1)
        A = sp.Matrix(T.tolist()) * sp.Matrix(A.tolist()) * sp.Matrix(T.tolist()).inv()
        C = sp.Matrix(C.tolist()) * sp.Matrix(T.tolist()).inv()
    else:
        A, C = sp.Matrix(A.tolist()), sp.Matrix(C.tolist())
    xs = sp.symbols(f"x0:{n}")
    u = sp.Symbol("u")
    f = list(A * sp.Matrix(xs) + sp.Matrix([1] + [0] * (n - 1)) * u)
    model = ObservabilityModel(xs, [u], f, list(C * sp.Matrix(xs)))
    a = analyse(model, seed=seed, use_blocks=False, extras=False)
    assert a.generic_rank == _kalman_rank(A, C)
    # the verdicts are those of the Kalman matrix: e_j in its row space
    kernel = sp.Matrix.vstack(*[C * A**k for k in range(n)]).nullspace()
    for j, s in enumerate(xs):
        assert a.verdicts[s] == all(v[j] == 0 for v in kernel)


def test_spring_chain_file_is_observable():
    a = analyse(_load("mass_spring_chain"), extras=False)
    assert a.generic_rank == 8 and a.observable


@pytest.mark.parametrize("seed", SEEDS)
def test_two_compartment_identifiability(seed):
    both = analyse(_load("two_compartment"), seed=seed)
    v = {str(s): x for s, x in both.verdicts.items()}
    assert v == {"x1": True, "x2": False, "k01": False, "k02": False, "k12": False,
                 "k21": False}
    assert both.generic_rank == 5  # of 6: one direction mixes x2 with the rate constants
    (direction,) = both.blocks[0].directions
    # the direction leaves the three identifiable combinations unchanged
    k01, k02, k12, k21 = sp.symbols("k01 k02 k12 k21")
    d = {sp.Symbol(str(k)): e.xreplace({s: sp.Symbol(str(s)) for s in e.free_symbols})
         for k, e in direction.items()}
    for comb in (k02 + k12, k01 + k21, k01 * k02 + k01 * k12 + k02 * k21):
        assert sp.expand(sum(sp.diff(comb, p) * d.get(p, 0) for p in (k01, k02, k12, k21))) == 0
    central = analyse(_load("two_compartment_central_elimination"), seed=seed, extras=False)
    assert central.observable and all(central.verdicts.values())


@pytest.mark.parametrize("seed", SEEDS)
def test_lotka_volterra_identifiability(seed):
    a = analyse(_load("lotka_volterra"), seed=seed)
    assert _names(a.verdicts, True) == {"x1", "a", "c", "d"}
    assert _names(a.verdicts, False) == {"x2", "b"}
    (direction,) = a.blocks[0].directions
    x2, b = sp.symbols("x2 b")
    _assert_parallel(direction, {x2: x2, b: -b})


@pytest.mark.parametrize("seed", SEEDS)
def test_sir_identifiability(seed):
    a = analyse(_load("sir"), seed=seed)
    assert _names(a.verdicts, True) == {"gamma"}
    assert a.generic_rank == 4
    dirs = [d for bl in a.blocks for d in (bl.directions or ())]
    assert len(dirs) == 2
    S, I, R, beta, kappa = sp.symbols("S I R beta kappa")
    pure_r = [d for d in dirs if {str(k) for k in d} == {"R"}]
    scale = [d for d in dirs if {str(k) for k in d} != {"R"}]
    assert len(pure_r) == 1 and len(scale) == 1
    _assert_parallel(scale[0], {S: S, I: I, beta: -beta, kappa: -kappa})


def test_nine_state_rank_for_every_seed():
    """A 9-state model whose last singular value is tiny at most points: the exact rank does
    not depend on the seed."""
    xs = sp.symbols("x1:10")
    eps = sp.Rational(1, 10**6)
    f = [xs[i + 1] * (1 + eps * xs[i] ** 2) for i in range(8)] + [-eps**2 * xs[0] * xs[8]]
    model = ObservabilityModel(xs, [], f, [xs[0]])
    ranks = {analyse(model, seed=s, extras=False).generic_rank for s in range(12)}
    assert ranks == {9}
