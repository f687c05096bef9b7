"""Sensor faults injected into the paper's simulation: how many runs survive, and the error.

    python examples/fault_injection.py [--trials 50] [--seed 42]

Each fault is run with the NIS gate off and on (chi-square 99.9 %). A run survives when its
estimate stays finite with a positive range and its RMS range error stays below 0.5 m.
"""

from __future__ import annotations

import argparse

import numpy as np

from omniform.scenarios import load_scenario
from omniform.simulation import simulate

FAULTS = {
    "none": [],
    "dropped frames 30 %": ["faults.drop_probability=0.3"],
    "blob of follower 1 lost 5 s (t = 8 s)": ["faults.blob_loss=[[1, 8, 5]]"],
    "spurious blob 5 % of angles": ["faults.spurious_probability=0.05"],
    "bearing outliers 5 % (20 deg std)": ["faults.outlier_probability=0.05"],
}
GATES = {"off": [], "99.9 %": ["estimator.nis_gate=0.999"]}


def fault_table(trials=50, seed=42, extra=()):
    """Rows ``(fault, gate, survived, trials, rms range error [m], rejected, diverging flags)``."""
    rows = []
    for name, fault in FAULTS.items():
        for gate_name, gate in GATES.items():
            res = simulate(load_scenario("paper-sim", list(fault) + list(gate) + list(extra)),
                           trials=trials, seed=seed)
            err = res.s_true[..., 0] - res.s_est[..., 0]
            per_trial = np.sqrt(np.nanmean(err**2, axis=(1, 2)))
            ok = np.isfinite(res.s_est).all(axis=(1, 2, 3)) & (res.s_est[..., 0] > 0).all(axis=(1, 2))
            ok &= per_trial < 0.5
            h = res.health_summary()
            rows.append((name, gate_name, int(ok.sum()), trials, float(np.sqrt(np.mean(per_trial**2))),
                         h["rejected_measurements"], h["diverging_follower_steps"]))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=42)
    args = ap.parse_args(argv)
    print(f"| fault | NIS gate | survived | RMS rho - rho_hat [m] | refused | divergence flags |")
    print("|---|---|---|---|---|---|")
    for name, gate, ok, n, rms, rej, div in fault_table(args.trials, args.seed):
        print(f"| {name} | {gate} | {ok}/{n} | {rms:.3f} | {rej} | {div} |")


if __name__ == "__main__":
    main()
