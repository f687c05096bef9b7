"""The exact observability engine against the previous symbolic path, on models of growing size.

For each n = 3 ... 20 one model (three families in turn: a chain of pendulum-like oscillators
with ``sin``, a chain of saturating compartments (rational), a Lotka-Volterra food web
(polynomial)), prints

* ``exact``: the new engine's generic rank and per-coordinate verdicts (``analyse`` without the
  symbolic extras), wall time;
* ``symbolic`` (the named baseline): the previous path to the rank: sympy derivatives of the
  outputs to order ``n - 1``, the EOJ in closed form (the library's
  ``extended_output_jacobian``), and its floating-point rank at random points with the former
  ``1e-8`` threshold (``bench_observability_baseline_symbolic.py``), run in a child process
  and stopped after ``--cap`` seconds;
* their ratio, and whether the ranks agree.

Then, for every model of ``examples/models`` (the known answers), the exact engine's time for the
ranks and verdicts and the time with the closed forms (directions, minors, rank-drop conditions)
under ``--budget`` seconds.

    python benchmarks/bench_observability_engine.py [--cap 60] [--sizes 3-20] [--seed 0]
                                                   [--budget 10] [--seeds 1]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))


def suite_model(n: int, seed: int = 0):
    """(family, states, inputs, f, h) of size ``n``; the family cycles with ``n``."""
    rng = np.random.default_rng(seed + n)
    xs = list(sp.symbols(f"x1:{n + 1}"))
    u = sp.Symbol("u")
    family = ("oscillator chain", "compartment chain", "Lotka-Volterra web")[n % 3]
    if family == "oscillator chain":
        f = [xs[i + 1] - sp.sin(xs[i]) for i in range(n - 1)] + [u - sp.sin(xs[-1] - xs[0])]
        h = [xs[0]]
    elif family == "compartment chain":
        sat = [x / (1 + x) for x in xs]
        f = [u - sat[0]] + [sat[i - 1] - sat[i] for i in range(1, n)]
        h = [xs[-1]]
    else:
        f = []
        for i, x in enumerate(xs):
            inter = sum(int(rng.choice([-2, -1, 1, 2])) * xs[j]
                        for j in (i - 1, (i + 1) % n) if j >= 0)
            f.append(x * (int(rng.integers(1, 3)) + inter))
        h = [xs[0] + xs[-1]]
    return family, xs, [u], f, h


def new_engine(n: int, seed: int):
    from omniform.observability.analysis import analyse
    from omniform.observability.model import ObservabilityModel

    fam, xs, us, f, h = suite_model(n)
    t0 = time.perf_counter()
    a = analyse(ObservabilityModel(xs, us, f, h), seed=seed, extras=False, use_blocks=False)
    return time.perf_counter() - t0, a.generic_rank, sum(a.verdicts.values())


def _old_rank(n: int, seed: int, out):
    from bench_observability_baseline_symbolic import symbolic_path_rank
    from omniform.observability.model import ObservabilityModel

    fam, xs, us, f, h = suite_model(n)
    t0 = time.perf_counter()
    r = symbolic_path_rank(ObservabilityModel(xs, us, f, h), seed=seed)
    out.put((time.perf_counter() - t0, r))


def old_engine(n: int, seed: int, cap: float):
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_old_rank, args=(n, seed, q))
    t0 = time.perf_counter()
    p.start()
    p.join(cap)
    if p.is_alive():
        p.terminate()
        p.join()
        return None, None
    if q.empty():
        return time.perf_counter() - t0, None
    return q.get()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cap", type=float, default=60.0, help="seconds for the symbolic path")
    ap.add_argument("--sizes", default="3-20")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=1,
                    help="run the exact engine with seeds seed ... seed + seeds - 1 and report "
                         "its slowest time and whether every seed gave the same rank")
    ap.add_argument("--budget", type=float, default=10.0,
                    help="seconds of closed forms per example model")
    args = ap.parse_args()
    lo, _, hi = args.sizes.partition("-")
    sizes = range(int(lo), int(hi or lo) + 1)
    new_engine(3, args.seed)  # imports and caches warm
    seeds = range(args.seed, args.seed + max(args.seeds, 1))
    head = "exact s" if len(seeds) == 1 else f"max of {len(seeds)}"
    print(f"{'n':>3} {'family':20s} {head:>10} {'rank':>5} {'obs':>4} "
          f"{'symbolic s':>11} {'rank':>5} {'ratio':>8}")
    total_new = 0.0
    for n in sizes:
        fam = suite_model(n)[0]
        runs = [new_engine(n, s) for s in seeds]
        t_new = max(r[0] for r in runs)
        r_new, n_obs = runs[0][1], runs[0][2]
        if any(r[1:] != (r_new, n_obs) for r in runs):
            r_new = f"{r_new} !"  # the seeds disagree
        total_new += runs[0][0]
        t_old, r_old = old_engine(n, args.seed, args.cap)
        if t_old is None:
            old_txt, ratio = f"> {args.cap:.0f} (cap)", f"> {args.cap / t_new:.0f}x"
            r_txt = "-"
        else:
            old_txt, ratio = f"{t_old:.2f}", f"{t_old / t_new:.1f}x"
            r_txt = str(r_old) + ("" if r_old == r_new else " !")
        print(f"{n:>3} {fam:20s} {t_new:10.3f} {r_new:>5} {n_obs:>4} {old_txt:>11} "
              f"{r_txt:>5} {ratio:>8}", flush=True)
    print(f"exact engine, whole suite (seed {args.seed}): {total_new:.2f} s")
    print()
    examples(seeds, args.budget)


def examples(seeds, budget: float) -> None:
    from omniform.observability.analysis import analyse
    from omniform.observability.model import load_user_model

    root = Path(__file__).resolve().parents[1] / "examples" / "models"
    seeds = list(seeds)
    print(f"{'example model':40s} {'d':>3} {'rank':>5} {'ranks+verdicts s':>17} "
          f"{'with closed forms s':>20}  skipped")
    if len(seeds) > 1:
        print(f"(ranks+verdicts: slowest of seeds {seeds[0]}-{seeds[-1]}, a ! if they disagree; "
              f"closed forms: seed {seeds[0]})")
    for path in sorted(root.glob("*.py")):
        model, _ = load_user_model(path)
        t_rank, ranks = 0.0, set()
        for seed in seeds:
            t0 = time.perf_counter()
            a = analyse(model, seed=seed, extras=False)
            t_rank = max(t_rank, time.perf_counter() - t0)
            ranks.add((a.generic_rank, tuple(a.verdicts.values())))
        t0 = time.perf_counter()
        b = analyse(model, seed=seeds[0], symbolic_budget=budget)
        t_all = time.perf_counter() - t0
        rank = f"{a.generic_rank}" + (" !" if len(ranks) > 1 else "")
        print(f"{path.stem:40s} {a.n:>3} {rank:>5} {t_rank:17.3f} {t_all:20.2f}  "
              f"{', '.join(b.skipped) or '-'}", flush=True)


if __name__ == "__main__":
    main()
