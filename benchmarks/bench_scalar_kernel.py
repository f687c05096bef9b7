"""Scalar campaign kernel: nanoseconds per follower-step, warm, one core, exact noise, against a
named baseline checkout timed in the same run (``--kernel soa`` times the vectorised one).

    .venv/bin/python benchmarks/bench_scalar_kernel.py                       # this tree only
    git worktree add /tmp/base main   # or any checkout of the baseline commit
    .venv/bin/python benchmarks/bench_scalar_kernel.py --baseline /tmp/base  # side by side

Each measurement is a fresh process pinned to one core (``--core``, default the last) with
single-threaded numerical libraries: it warms the kernel (compiling it on a cold cache), then
times ``run_campaign(sc, trials, kernel=..., rng=..., threads=1)`` ``--runs`` times
and keeps the best. The tree and the baseline are measured alternately ``--rounds`` times, and
the minimum, median and maximum over the rounds are printed with the load average: on a shared
machine read the ratio of the two rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import json, os, sys, time
for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[v] = "1"
os.environ.setdefault("OMNIFORM_QUIET_COMPILE", "1")
from omniform.campaigns import run_campaign
from omniform.scenarios import load_scenario
name, trials, runs, sets = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), json.loads(sys.argv[4])
kernel, rng = sys.argv[5], sys.argv[6]
sc = load_scenario(name, sets)
run_campaign(sc, 2, kernel=kernel, rng=rng, threads=1)
best = float("inf")
for _ in range(runs):
    t = time.perf_counter()
    r = run_campaign(sc, trials, kernel=kernel, rng=rng, threads=1)
    best = min(best, time.perf_counter() - t)
q = len(sc.followers.s0)
print(json.dumps({"ns": best / (trials * len(r.nees) * q) * 1e9, "K": len(r.nees), "q": q}))
"""


def measure(src: Path | None, args) -> float:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src / "src") + os.pathsep + env.get("PYTHONPATH", "")
    cmd = ["taskset", "-c", str(args.core), sys.executable, "-c", _CHILD, args.scenario,
           str(args.trials), str(args.runs), json.dumps(args.set), args.kernel, args.rng]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["ns"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="a checkout of the baseline commit (its src/ is imported)")
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--set", action="append", default=[], help="scenario override (repeatable)")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--kernel", default="scalar", choices=("scalar", "soa"),
                    help="the campaign kernel (soa: the vectorised one, for a check of the other host)")
    ap.add_argument("--rng", default="exact", choices=("exact", "counter"))
    ap.add_argument("--runs", type=int, default=3, help="timed runs per measurement (best kept)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating measurements of each tree")
    ap.add_argument("--core", type=int, default=max(os.sched_getaffinity(0)))
    args = ap.parse_args(argv)
    load = lambda: " ".join(f"{x:.2f}" for x in os.getloadavg())  # noqa: E731
    print(f"load average at start: {load()}; {args.scenario} {args.set}, kernel {args.kernel}, rng {args.rng}, "
          f"{args.trials} trials, core {args.core}")
    rows = {"this tree": []}
    if args.baseline is not None:
        rows[f"baseline {args.baseline}"] = []
    for _ in range(args.rounds):
        rows["this tree"].append(measure(None, args))
        if args.baseline is not None:
            rows[f"baseline {args.baseline}"].append(measure(args.baseline, args))
    print(f"{'':40s} {'min':>8s} {'median':>8s} {'max':>8s}  ns per follower-step")
    for name, v in rows.items():
        print(f"{name:40s} {min(v):8.1f} {statistics.median(v):8.1f} {max(v):8.1f}")
    if args.baseline is not None:
        a, b = (statistics.median(v) for v in rows.values())
        print(f"baseline / this tree (medians): {b / a:.2f}x")
    print(f"load average at end: {load()}")


if __name__ == "__main__":
    main()
