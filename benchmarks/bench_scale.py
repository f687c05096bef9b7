"""Scale benchmark: campaign kernels on one core in both noise modes, two threads, and Dask
sweep throughput with one and two workers, against the filterpy and Stone Soup baselines timed
in the same run.

    .venv/bin/python benchmarks/bench_scale.py            # ~3 min on an idle 2-core machine
    .venv/bin/python benchmarks/bench_scale.py --quick    # smoke run, small sizes

Single-core rows pin the process to core 0 (``sched_setaffinity``, as ``taskset -c 0``) with
single-threaded numerical libraries; the two-thread and Dask rows use cores 0 and 1. Every row
prints the wall time and the process's CPU time; costs are from the wall time, best of
``--runs``. The load average is printed at the start and at the end: on a shared machine the
ratios between rows measured in one run are the figures to read.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))

from omniform.campaigns import run_campaign  # noqa: E402
from omniform.scenarios import load_scenario  # noqa: E402


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _ratio(r: float) -> str:
    return f"{r:.0f}×" if r >= 10 else f"{r:.2f}×"


def timed(fn, runs):
    """(best wall, cpu of that run, result)."""
    best = None
    for _ in range(runs):
        w, c = time.perf_counter(), time.process_time()
        res = fn()
        w, c = time.perf_counter() - w, time.process_time() - c
        if best is None or w < best[0]:
            best = (w, c, res)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--sweep-trials", type=int, default=400, help="trials per grid point of the Dask rows")
    ap.add_argument("--block", type=int, default=None,
                    help="task size of the second pair of Dask rows (default: run_sweep's default)")
    args = ap.parse_args(argv)
    if args.block is None:
        import inspect

        from omniform.campaigns.sweep import run_sweep

        args.block = inspect.signature(run_sweep).parameters["block"].default
    cores = sorted(os.sched_getaffinity(0))
    duration = 4.0 if args.quick else 40.0
    N = 100 if args.quick else args.trials
    sc = load_scenario("paper-sim", [f"duration={duration}"])
    q, K = sc.q, sc.steps
    print(f"load average at start: {load()}; cores {cores}; scenario paper-sim, {duration:g} s, q = {q}")
    rows = []

    def row(case, n, threads, wall, cpu, fs):
        rows.append((case, n, threads, wall, cpu, wall / fs * 1e9, cpu / fs * 1e9))

    os.sched_setaffinity(0, {cores[0]})
    from baseline_filterpy import run_baseline

    nb_ = 2 if not args.quick else 1
    w, c, _ = timed(lambda: run_baseline(sc, trials=nb_, seed=0), 1)
    row("baseline: filterpy EKF, Python loops", nb_, 1, w, c, nb_ * K * q)
    base, base_cpu = rows[-1][-2], rows[-1][-1]
    # Stone Soup costs about 1 ms a follower-step: one trial of a shorter run of the same scenario
    from baseline_stonesoup import run_baseline as run_stonesoup

    ss_sc = sc.model_copy(update={"duration": min(duration, 10.0)})
    w, c, _ = timed(lambda: run_stonesoup(ss_sc, trials=1, seed=0), 1)
    row(f"baseline: Stone Soup EKF ({ss_sc.duration:g} s run)", 1, 1, w, c, ss_sc.steps * q)
    for kernel, rng in (("soa", "counter"), ("soa", "exact"), ("scalar", "exact")):
        run_campaign(sc.model_copy(update={"duration": 0.5}), trials=8, rng=rng, kernel=kernel, threads=1)
        w, c, _ = timed(lambda: run_campaign(sc, trials=N, seed=0, rng=rng, kernel=kernel, threads=1), args.runs)
        row(f"campaign {kernel} kernel, rng {rng}", N, 1, w, c, N * K * q)
    os.sched_setaffinity(0, set(cores))
    if len(cores) > 1:
        one = timed(lambda: run_campaign(sc, trials=N, seed=0, rng="counter", threads=1), args.runs)
        two = timed(lambda: run_campaign(sc, trials=N, seed=0, rng="counter", threads=2), args.runs)
        row("campaign soa counter, 1 thread (2 cores free)", N, 1, one[0], one[1], N * K * q)
        row("campaign soa counter, 2 threads", N, 2, two[0], two[1], N * K * q)
    from omniform.campaigns.sweep import parse_grid, run_sweep

    grid = parse_grid(["estimator.initial_range_scale=1.2,1.5,2.0"])
    ns = 60 if args.quick else args.sweep_trials
    sweep_rows = []
    for block in sorted({100, args.block}):
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as tmp:
                w0 = time.perf_counter()
                res = run_sweep("paper-sim", grid, ns, tmp, overrides=[f"duration={min(duration, 20.0)}"],
                                block=block, workers=workers)
                total = time.perf_counter() - w0
            s = res.summary
            sweep_rows.append((block, workers, s["tasks"], total, s["startup_s"], s["tasks_wall_time_s"],
                               s["ns_per_follower_step"], s["overhead_per_task_s"], s["in_task_overhead_s"],
                               s["cpu_per_task_s"]["campaign"], s["cpu_per_task_s"]["task"]))
    print(f"load average at end: {load()}")
    print()
    ss_cpu = rows[1][-1]
    print("vs baseline: against filterpy (wall); cpu vs base: against filterpy, cpu vs SS: against "
          "Stone Soup (CPU time)")
    print(f"{'case':48s} {'N':>6s} {'thr':>4s} {'wall s':>8s} {'cpu s':>8s} {'ns/fs':>10s} {'vs baseline':>12s}"
          f" {'cpu ns/fs':>10s} {'cpu vs base':>12s} {'cpu vs SS':>10s}")
    for case, n, thr, w, c, ns_fs, cpu_fs in rows:
        print(f"{case:48s} {n:6d} {thr:4d} {w:8.2f} {c:8.2f} {ns_fs:10.1f} {_ratio(base / ns_fs):>12s}"
              f" {cpu_fs:10.1f} {_ratio(base_cpu / cpu_fs):>12s} {_ratio(ss_cpu / cpu_fs):>10s}")
    by = {r[0]: r for r in rows}
    if "campaign soa counter, 2 threads" in by:
        r1 = by["campaign soa counter, 1 thread (2 cores free)"][-2]
        r2 = by["campaign soa counter, 2 threads"][-2]
        print(f"2 threads / 1 thread: {r1 / r2:.2f}×")
    print()
    print(f"Dask sweep, 3 grid points × {ns} trials of {min(duration, 20.0):g} s (LocalCluster); start-up: "
          "cluster start and kernel loading on every worker; ns/fs and overhead over the tasks "
          "(overhead: worker time outside the batch loops per task; in task: the part inside the task;\n"
          "cpu/task: CPU time of a task's thread, cpu outside: the part of it outside run_campaign)")
    print(f"{'block':>6s} {'workers':>7s} {'tasks':>6s} {'total s':>8s} {'start-up s':>11s} {'tasks s':>8s}"
          f" {'ns/fs':>8s} {'overhead/task s':>16s} {'in task s':>10s} {'cpu/task s':>11s} {'cpu outside s':>14s}")
    for block, workers, tasks, total, start, wall, ns_fs, over, in_task, cpu_c, cpu_t in sweep_rows:
        print(f"{block:6d} {workers:7d} {tasks:6d} {total:8.2f} {start:11.2f} {wall:8.2f} {ns_fs:8.1f} {over:16.4f}"
              f" {in_task:10.4f} {cpu_t:11.4f} {cpu_t - cpu_c:14.4f}")
    by_block = {}
    for r in sweep_rows:
        by_block.setdefault(r[0], {})[r[1]] = r
    for block, r in by_block.items():
        if 1 in r and 2 in r:
            print(f"tasks of {block}: 2 workers / 1 worker: {r[1][5] / r[2][5]:.2f}× on the tasks, "
                  f"{r[1][3] / r[2][3]:.2f}× with start-up")


if __name__ == "__main__":
    main()
