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
    rows = {}  # case -> its row, in the order measured

    def row(case, n, threads, wall, cpu, fs):
        rows[case] = dict(case=case, n=n, threads=threads, wall=wall, cpu=cpu, ns_fs=wall / fs * 1e9,
                          cpu_ns_fs=cpu / fs * 1e9)

    os.sched_setaffinity(0, {cores[0]})
    from baseline_filterpy import run_baseline

    nb_ = 2 if not args.quick else 1
    w, c, _ = timed(lambda: run_baseline(sc, trials=nb_, seed=0), 1)
    filterpy = "baseline: filterpy EKF, Python loops"
    row(filterpy, nb_, 1, w, c, nb_ * K * q)
    base, base_cpu = rows[filterpy]["ns_fs"], rows[filterpy]["cpu_ns_fs"]
    # Stone Soup costs about 1 ms a follower-step: one trial of a shorter run of the same scenario
    from baseline_stonesoup import run_baseline as run_stonesoup

    ss_sc = sc.model_copy(update={"duration": min(duration, 10.0)})
    w, c, _ = timed(lambda: run_stonesoup(ss_sc, trials=1, seed=0), 1)
    stonesoup = f"baseline: Stone Soup EKF ({ss_sc.duration:g} s run)"
    row(stonesoup, 1, 1, w, c, ss_sc.steps * q)
    for kernel, rng in (("soa", "counter"), ("soa", "exact"), ("scalar", "exact")):
        run_campaign(sc.model_copy(update={"duration": 0.5}), trials=8, rng=rng, kernel=kernel, threads=1)
        w, c, _ = timed(lambda: run_campaign(sc, trials=N, seed=0, rng=rng, kernel=kernel, threads=1), args.runs)
        row(f"campaign {kernel} kernel, rng {rng}", N, 1, w, c, N * K * q)
    os.sched_setaffinity(0, set(cores))
    one_thread, two_threads = "campaign soa counter, 1 thread (2 cores free)", "campaign soa counter, 2 threads"
    if len(cores) > 1:
        w1, c1, _ = timed(lambda: run_campaign(sc, trials=N, seed=0, rng="counter", threads=1), args.runs)
        w2, c2, _ = timed(lambda: run_campaign(sc, trials=N, seed=0, rng="counter", threads=2), args.runs)
        row(one_thread, N, 1, w1, c1, N * K * q)
        row(two_threads, N, 2, w2, c2, N * K * q)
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
            sweep_rows.append(dict(block=block, workers=workers, tasks=s["tasks"], total=total,
                                   startup=s["startup_s"], warm_up=s["warm_up_s"], tasks_wall=s["tasks_wall_time_s"],
                                   ns_fs=s["ns_per_follower_step"], overhead=s["overhead_per_task_s"],
                                   in_task=s["in_task_overhead_s"], cpu_campaign=s["cpu_per_task_s"]["campaign"],
                                   cpu_task=s["cpu_per_task_s"]["task"]))
    print(f"load average at end: {load()}")
    print()
    ss_cpu = rows[stonesoup]["cpu_ns_fs"]
    print("vs baseline: against filterpy (wall); cpu vs base: against filterpy, cpu vs SS: against "
          "Stone Soup (CPU time)")
    print(f"{'case':48s} {'N':>6s} {'thr':>4s} {'wall s':>8s} {'cpu s':>8s} {'ns/fs':>10s} {'vs baseline':>12s}"
          f" {'cpu ns/fs':>10s} {'cpu vs base':>12s} {'cpu vs SS':>10s}")
    for r in rows.values():
        print(f"{r['case']:48s} {r['n']:6d} {r['threads']:4d} {r['wall']:8.2f} {r['cpu']:8.2f} {r['ns_fs']:10.1f}"
              f" {_ratio(base / r['ns_fs']):>12s} {r['cpu_ns_fs']:10.1f} {_ratio(base_cpu / r['cpu_ns_fs']):>12s}"
              f" {_ratio(ss_cpu / r['cpu_ns_fs']):>10s}")
    if two_threads in rows:
        print(f"2 threads / 1 thread: {rows[one_thread]['ns_fs'] / rows[two_threads]['ns_fs']:.2f}×")
    print()
    print(f"Dask sweep, 3 grid points × {ns} trials of {min(duration, 20.0):g} s (LocalCluster); start-up: "
          "cluster start and kernel loading on every worker (warm-up: the longest worker's loading); "
          "ns/fs and overhead over the tasks "
          "(overhead: worker time outside the batch loops per task; in task: the part inside the task;\n"
          "cpu/task: CPU time of a task's thread, cpu outside: the part of it outside run_campaign)")
    print(f"{'block':>6s} {'workers':>7s} {'tasks':>6s} {'total s':>8s} {'start-up s':>11s} {'warm-up s':>10s}"
          f" {'tasks s':>8s} {'ns/fs':>8s} {'overhead/task s':>16s} {'in task s':>10s} {'cpu/task s':>11s}"
          f" {'cpu outside s':>14s}")
    for r in sweep_rows:
        print(f"{r['block']:6d} {r['workers']:7d} {r['tasks']:6d} {r['total']:8.2f} {r['startup']:11.2f}"
              f" {r['warm_up']:10.2f} {r['tasks_wall']:8.2f} {r['ns_fs']:8.1f} {r['overhead']:16.4f}"
              f" {r['in_task']:10.4f} {r['cpu_task']:11.4f} {r['cpu_task'] - r['cpu_campaign']:14.4f}")
    by_block = {}
    for r in sweep_rows:
        by_block.setdefault(r["block"], {})[r["workers"]] = r
    for block, by_workers in by_block.items():
        if 1 in by_workers and 2 in by_workers:
            one, two = by_workers[1], by_workers[2]
            print(f"tasks of {block}: 2 workers / 1 worker: {one['tasks_wall'] / two['tasks_wall']:.2f}× on the "
                  f"tasks, {one['total'] / two['total']:.2f}× with start-up")


if __name__ == "__main__":
    main()
