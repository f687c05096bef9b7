"""Estimator blocks of the vectorised campaign kernel against the scalar kernel, side by side.

For each estimator with a block in the structure-of-arrays kernel
(:data:`omniform.campaigns.soa.BLOCKS`), ``run_campaign`` on the same scenario and trials with
the vectorised kernel in both noise modes and with the scalar compiled kernel
(:mod:`omniform.campaigns.kernel`, the named baseline: what these estimators ran on before
they had blocks), one thread, on one core. Costs are CPU time of this process per
follower-step (*fs*), best of ``--runs``; *scalar / row* is the scalar kernel's cost on the
same estimator divided by the row's (higher is faster).

    .venv/bin/python benchmarks/bench_estimators_soa.py            # about a minute
    .venv/bin/python benchmarks/bench_estimators_soa.py --quick    # smoke run

The process pins itself to core 0 (``sched_setaffinity``, as ``taskset -c 0``) with
single-threaded numerical libraries, and prints the load average at the start and the end.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

from omniform.campaigns import run_campaign  # noqa: E402
from omniform.campaigns.soa import BLOCKS  # noqa: E402
from omniform.scenarios import load_scenario  # noqa: E402

#: (kernel, rng) of the rows of each estimator; the last is the baseline.
ROWS = (("soa", "counter"), ("soa", "exact"), ("scalar", "exact"))


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def cpu_ns_per_fs(sc, N, kernel, rng, runs):
    """Best CPU time of ``runs`` campaigns per follower-step, ns."""
    best = None
    for _ in range(runs):
        c = time.process_time()
        res = run_campaign(sc, trials=N, seed=0, rng=rng, kernel=kernel, threads=1)
        c = time.process_time() - c
        assert res.summary["kernel"] == kernel
        best = c if best is None else min(best, c)
    return best / (N * sc.steps * sc.q) * 1e9


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=40.0)
    args = ap.parse_args(argv)
    duration = 4.0 if args.quick else args.duration
    N = 64 if args.quick else args.trials
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    kinds = BLOCKS["estimator"]
    print(f"load average at start: {load()}; scenario paper-sim, {duration:g} s, N = {N}, one core, "
          "one thread")
    table = []
    for kind in kinds:
        sc = load_scenario("paper-sim", [f"duration={duration}", f"estimator.kind={kind}"])
        costs = []
        for kernel, rng in ROWS:
            # load (or compile) the kernel before timing
            run_campaign(sc.model_copy(update={"duration": 0.5}), trials=8, rng=rng, kernel=kernel, threads=1)
            costs.append(cpu_ns_per_fs(sc, N, kernel, rng, args.runs))
        table.append((kind, costs))
    print(f"load average at end: {load()}")
    print()
    print(f"{'estimator':10s} {'kernel':8s} {'rng':8s} {'cpu ns/fs':>10s} {'scalar / row':>13s}")
    for kind, costs in table:
        for (kernel, rng), ns in zip(ROWS, costs):
            print(f"{kind:10s} {kernel:8s} {rng:8s} {ns:10.1f} {costs[-1] / ns:12.2f}×")


if __name__ == "__main__":
    main()
