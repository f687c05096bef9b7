"""cuspidal benchmarks: DKP solve, all cusps of a section, range sweep, each against a named baseline.

    .venv/bin/python benchmarks/bench_cuspidal.py            # ~3 min on a quiet machine
    .venv/bin/python benchmarks/bench_cuspidal.py --quick    # smoke run

Costs are CPU time of this process (the machine is shared; wall time printed beside it), after a
first call that derives and compiles the closed forms. "vs baseline" is the baseline's cost divided
by the row's (higher is faster).

Baselines
---------
* DKP: ``scipy.optimize.fsolve`` on the three constraints from 24 starts (theta on a grid, (x, y)
  from the linear equations), solutions merged — what one writes without the elimination. It is
  also scored on how many of the real modes it finds.
* cusps of a section: the same certified pipeline seeded from a dense 801 x 801 torus grid
  instead of the default 241 x 241 (a dense grid search is the usual way to be sure).
* range sweep: no baseline (the target is an absolute 60 s).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import fsolve  # noqa: E402

from cuspidal import kinematics as kin  # noqa: E402
from cuspidal.design import load_design  # noqa: E402
from cuspidal.dkp import pose_from_theta, solve_dkp  # noqa: E402
from cuspidal.joint_space import sweep_range  # noqa: E402
from cuspidal.section import find_cusps  # noqa: E402


def _cost(fn, repeat):
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return (time.process_time() - c0) / repeat, (time.perf_counter() - w0) / repeat, out


def fsolve_dkp(design, rho, starts=24):
    found = []
    for th in np.linspace(-np.pi, np.pi, starts, endpoint=False):
        X0 = pose_from_theta(design, rho, np.array([th]))[0]
        X, info, ier, _ = fsolve(lambda X: kin.constraints(design, X, rho), X0,
                                 fprime=lambda X: kin.j_dkp(design, X, rho), full_output=True)
        if ier == 1 and np.max(np.abs(kin.constraints(design, X, rho))) < 1e-8:
            X[2] = np.angle(np.exp(1j * X[2]))
            if not any(np.max(np.abs(X - Y)) < 1e-6 for Y in found):
                found.append(X)
    return found


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    ipc, d1 = load_design("ipc-3rpr"), load_design("rpr2prr-d1")
    rho = np.array([14.98, 15.38, 12.0])
    solve_dkp(ipc, rho), find_cusps(ipc, 17.0), find_cusps(d1, 1.0)  # derive and compile

    n = 50 if args.quick else 2000
    c, w, sol = _cost(lambda: solve_dkp(ipc, rho), n)
    cb, wb, fs = _cost(lambda: fsolve_dkp(ipc, rho), max(3, n // 50))
    rows.append(("DKP ipc-3rpr rho=(14.98,15.38,12)", "baseline fsolve x24", cb, wb, f"{len(fs)}/6 modes", 1.0))
    rows.append(("DKP ipc-3rpr rho=(14.98,15.38,12)", "cuspidal solve_dkp", c, w, f"{len(sol)}/6 modes", cb / c))
    c, w, sol = _cost(lambda: solve_dkp(d1, [1.0, -1.5, 1.5]), n)
    rows.append(("DKP rpr2prr-d1 rho=(1,-1.5,1.5)", "cuspidal solve_dkp", c, w, f"{len(sol)} modes", None))

    for design, rho1 in ((ipc, 17.0), (d1, 1.0)):
        r = 1 if args.quick else 3
        cb, wb, base = _cost(lambda: find_cusps(design, rho1, grid=801), 1)
        c, w, cusps = _cost(lambda: find_cusps(design, rho1), r)
        same = len(base) == len(cusps) and np.allclose([[x.rho2, x.rho3] for x in base],
                                                       [[x.rho2, x.rho3] for x in cusps], atol=1e-8)
        label = f"cusps {design.name} rho1={rho1:g}"
        rows.append((label, "baseline grid 801", cb, wb, f"{len(base)} cusps", 1.0))
        rows.append((label, "cuspidal grid 241", c, w, f"{len(cusps)} cusps, same={same}", cb / c))

    for design in (ipc, d1):
        kw = dict(samples=5, refine=1) if args.quick else {}
        c, w, sw = _cost(lambda: sweep_range(design, **kw), 1)
        ex = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in sw.existence)
        rows.append((f"range {design.name} rho1 in {list(design.rho1_range)}", "cuspidal sweep_range", c, w,
                     f"{len(sw.intervals)} intervals, exist {ex}", None))

    print(f"{'case':44s} {'contender':22s} {'CPU [s]':>10s} {'wall [s]':>10s} {'vs baseline':>12s}  result")
    for case, who, c, w, res, ratio in rows:
        rs = "" if ratio is None else f"{ratio:.1f}x"
        unit = (lambda x: f"{x * 1e3:8.3f}ms") if c < 0.1 else (lambda x: f"{x:9.3f}s")
        print(f"{case:44s} {who:22s} {unit(c):>10s} {unit(w):>10s} {rs:>12s}  {res}")


if __name__ == "__main__":
    main()
