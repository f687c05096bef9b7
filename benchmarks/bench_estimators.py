"""The five estimators on the same seeded trials of ``paper-sim``, side by side, against the
paper's EKF through the numpy loop.

Each row runs the path ``omniform compare`` takes for that estimator (the campaign kernel for
an estimator with a compiled block, :func:`omniform.simulation.simulate` otherwise) and reports
the CPU time of this single-threaded process per follower-step; *vs baseline* is the baseline's
cost divided by the row's (higher is faster). Baseline: ``ekf`` through ``simulate`` (the
readable numpy loop). The kernels are loaded (and compiled if needed) by a one-sample warm-up
before timing.

Run ``python benchmarks/bench_estimators.py [--trials 15] [--particles 400]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

from omniform.campaigns.engine import check_campaign_scenario, run_campaign  # noqa: E402
from omniform.scenarios import load_scenario  # noqa: E402
from omniform.simulation import simulate  # noqa: E402

KINDS = ("ekf", "iekf", "ukf", "mp-ekf", "pf")


def _run(sc, trials, path):
    if path == "compiled":
        run_campaign(sc, trials=trials, seed=0, record_every=1, kernel="scalar")
    else:
        simulate(sc, trials=trials, seed=0, bound=False)


def _timed(sc, trials, path):
    _run(sc.model_copy(update={"duration": sc.dt}), 1, path)  # load the kernels
    c0, w0 = time.process_time(), time.perf_counter()
    _run(sc, trials, path)
    return time.process_time() - c0, time.perf_counter() - w0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--particles", type=int, default=400)
    a = ap.parse_args(argv)
    base = load_scenario("paper-sim", [f"estimator.pf.particles={a.particles}"])
    fs = a.trials * base.steps * base.q
    print(f"paper-sim, N = {a.trials}, q = {base.q}, {base.steps} samples, "
          f"load average at start {os.getloadavg()[0]:.2f}; CPU µs per follower-step")
    print(f"{'estimator':<18}{'path':<10}{'cpu s':>8}{'wall s':>8}{'cpu µs/fs':>11}{'vs baseline':>13}")
    rows = [("ekf (baseline)", "ekf", "numpy")]
    for kind in KINDS:
        sk = base.model_copy(update={"estimator": base.estimator.model_copy(update={"kind": kind})})
        rows.append((kind, kind, "compiled" if check_campaign_scenario(sk) is None else "numpy"))
    ref = None
    for label, kind, path in rows:
        sk = base.model_copy(update={"estimator": base.estimator.model_copy(update={"kind": kind})})
        cpu, wall = _timed(sk, a.trials, path)
        us = cpu / fs * 1e6
        ref = us if ref is None else ref
        print(f"{label:<18}{path:<10}{cpu:>8.2f}{wall:>8.2f}{us:>11.2f}{ref / us:>13.3g}")
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
