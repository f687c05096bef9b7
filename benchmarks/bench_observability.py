"""Cost of the observability monitor against the simulation it monitors (issue 3: < 10 %).

Runs the paper's simulation (Sec. V-A: N = 15 trials, K = 4001 steps, q = 2), then the monitor
of Sec. III on its true and estimated states (``det J_bar``, EOJ smallest singular value and
condition number, batched), and prints both times and their ratio. The monitor is timed as the
best of several repetitions and also once cold (first call in the process); the optional
empirical Gramian is timed separately, it is not part of the per-run monitor.

    python benchmarks/bench_observability.py [--trials 15] [--gramian-window 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--gramian-window", type=float, default=2.0)
    args = ap.parse_args()

    from omniform.scenarios import load_scenario
    from omniform.simulation import simulate

    sc = load_scenario(args.scenario)
    t0 = time.perf_counter()
    res = simulate(sc, trials=args.trials)
    t_sim = time.perf_counter() - t0

    t0 = time.perf_counter()
    from omniform.observability.monitor import monitor  # cold: includes the import

    def run():
        for s in (res.s_true, res.s_est):
            monitor(res.t, s, res.u_follower, res.u_leader, res.d, res.dt)

    run()
    t_cold = time.perf_counter() - t0
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    t_mon = min(times)
    t0 = time.perf_counter()
    monitor(res.t, res.s_true, res.u_follower, res.u_leader, res.d, res.dt,
            gramian_window=args.gramian_window)
    t_gram = time.perf_counter() - t0

    N, K, q = res.s_true.shape[:3]
    print(f"scenario {args.scenario}: N = {N} trials, K = {K} steps, q = {q} followers")
    print(f"simulation                       {t_sim:8.3f} s")
    print(f"monitor, true + estimate (best)  {t_mon:8.3f} s   ratio {100 * t_mon / t_sim:5.2f} %")
    print(f"monitor, first call incl. import {t_cold:8.3f} s   ratio {100 * t_cold / t_sim:5.2f} %")
    print(f"  with Gramian ({args.gramian_window:g} s window, true state only) {t_gram:8.3f} s")
    assert np.isfinite(t_mon)


if __name__ == "__main__":
    main()
