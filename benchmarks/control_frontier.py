"""Where the observability-aware controller sits against the sinusoid baseline's frontier.

Runs, on the same seeded trials of ``paper-sim`` (the paper's 15 by default) through the
compiled campaign loop, side by side in one process:

* ``paper``: the paper's controller, the named baseline of the ratios;
* ``sinusoid`` at 2 rad/s over a sweep of amplitudes: the naive baseline's frontier;
* ``sinusoid`` at 6 rad/s over a sweep of amplitudes: the same excitation at the frequency the
  active design uses, to separate what the frequency buys from what the sizing rule buys;
* ``active`` (``paper-sim-active``), a sweep of its ``det_j_target`` and one of its frequency.

For each it reports, over the straight tracts after the first (where the paper's controller
loses the range), the RMS bearing deviation ``psi - psi_des``, the RMS range error
``rho - rho_hat`` and range formation error ``rho - rho_des``, the fraction of samples with the
NEES above its band, and the control effort (RMS of ``omega_F`` and of the rates of ``v_F`` and
``omega_F``) over the whole run; ratios are the baseline's range error over the row's.

    .venv/bin/python benchmarks/control_frontier.py [--trials 15] [--figure docs/img/control_frontier.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from omniform.campaigns import run_campaign
from omniform.scenarios import load_scenario

SINE_SLOW = [0.025, 0.05, 0.1, 0.15, 0.2, 0.3]
SINE_FAST = [0.02, 0.04, 0.06, 0.08, 0.12]
ACTIVE_TARGETS = [0.6, 0.9, 1.2, 1.5]
ACTIVE_FREQUENCIES = [3.0, 10.0, 15.0]


def cases(quick: bool = False):
    """``(label, family, scenario, overrides)`` of every run."""
    out = [("paper", "paper", "paper-sim", [])]
    slow = SINE_SLOW[2:4] if quick else SINE_SLOW
    fast = SINE_FAST[1:2] if quick else SINE_FAST
    targets = [] if quick else ACTIVE_TARGETS
    freqs = [] if quick else ACTIVE_FREQUENCIES
    for a in slow:
        out.append((f"sinusoid a={a} Ω=2", "sinusoid Ω = 2 rad/s", "paper-sim",
                    ["controller.kind=sinusoid", f"controller.sinusoid.amplitude={a}"]))
    for a in fast:
        out.append((f"sinusoid a={a} Ω=6", "sinusoid Ω = 6 rad/s", "paper-sim",
                    ["controller.kind=sinusoid", f"controller.sinusoid.amplitude={a}",
                     "controller.sinusoid.frequency=6.0"]))
    out.append(("active (paper-sim-active)", "active", "paper-sim-active", []))
    for j in targets:
        out.append((f"active J*={j}", "active sweep", "paper-sim-active",
                    [f"controller.active.det_j_target={j}"]))
    for f in freqs:
        out.append((f"active Ω={f:g}", "active frequency", "paper-sim-active",
                    [f"controller.active.frequency={f}"]))
    return out


def straight_metrics(summary: dict) -> dict:
    """RMS over the straight tracts after the first (equal weights by samples)."""
    rows = [r for r in summary["segments"] if r["kind"] == "straight"][1:]
    w = np.array([r["t1"] - r["t0"] for r in rows])

    def rms(key, sub=None):
        v = np.array([(r[key] if sub is None else r[key][sub]) for r in rows])
        return float(np.sqrt(np.sum(w * v**2) / w.sum()))

    return {
        "bearing_rms": rms("bearing_formation_error_rms"),
        "rho_error_rms": rms("rho_error_rms"),
        "formation_error_rms": rms("formation_error_rms"),
        "nees_above": float(np.sum(w * np.array([r["nees_above_band"] for r in rows])) / w.sum()),
        "tracts": [{k: r[k] for k in ("t0", "t1", "rho_error_rms", "formation_error_rms",
                                      "bearing_formation_error_rms", "nees_above_band",
                                      "nees_in_band")} for r in rows],
    }


def measure(trials: int, seed: int, quick: bool = False, extra=()) -> list[dict]:
    rows = []
    for label, family, name, sets in cases(quick):
        sc = load_scenario(name, list(sets) + list(extra))
        s = run_campaign(sc, trials=trials, seed=seed).summary
        rows.append({"label": label, "family": family, "scenario": name, "overrides": sets,
                     **straight_metrics(s), "control_effort": s["control_effort"]})
    return rows


def print_table(rows) -> None:
    base = rows[0]["rho_error_rms"]
    head = (f"{'case':28s} {'ψ−ψdes':>8s} {'ρ−ρ̂':>8s} {'ρ−ρdes':>8s} {'NEES>':>6s} "
            f"{'ω_F':>6s} {'v̇_F':>6s} {'ω̇_F':>6s} {'ρ err vs paper':>15s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        e = r["control_effort"]
        print(f"{r['label']:28s} {r['bearing_rms']:8.4f} {r['rho_error_rms']:8.4f} "
              f"{r['formation_error_rms']:8.4f} {r['nees_above']:6.2f} {e['omega_rms']:6.3f} "
              f"{e['v_rate_rms']:6.2f} {e['omega_rate_rms']:6.2f} {base / r['rho_error_rms']:14.2f}x")
    print("straight tracts after the first: RMS ψ−ψdes [rad], ρ−ρ̂ and ρ−ρdes [m], NEES> "
          "(fraction above the band); whole run: RMS ω_F [rad/s], v̇_F [m/s²], ω̇_F [rad/s²]")


def draw(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), constrained_layout=True)
    styles = {"sinusoid Ω = 2 rad/s": ("o-", "tab:blue"), "sinusoid Ω = 6 rad/s": ("s--", "tab:gray"),
              "active sweep": ("^:", "tab:orange"), "active frequency": ("v-.", "tab:purple"),
              "active": ("*", "tab:red"), "paper": ("X", "black")}
    for fam, (marker, colour) in styles.items():
        sel = [r for r in rows if r["family"] == fam]
        if not sel:
            continue
        sel.sort(key=lambda r: r["bearing_rms"])
        ax.plot([r["bearing_rms"] for r in sel], [r["rho_error_rms"] for r in sel], marker,
                color=colour, ms=12 if fam == "active" else 6,
                label={"active": "active (paper-sim-active: Ω = 6, J* = 1.2)",
                       "active sweep": "active, Ω = 6, J* = 0.6 … 1.5",
                       "active frequency": "active, J* = 1.2, Ω = 3 … 15",
                       "paper": "paper controller"}.get(fam, fam))
    ax.axhline(0.04, color="tab:green", lw=0.8, ls="--")
    ax.axvline(0.10, color="tab:green", lw=0.8, ls="--")
    ax.text(0.155, 0.042, "target: ≤ 0.04 m at ≤ 0.10 rad", color="tab:green", fontsize=8)
    ax.set_xlabel("RMS bearing deviation ψ − ψ_des on straight tracts [rad]")
    ax.set_ylabel("RMS range error ρ − ρ̂ on straight tracts [m]")
    ax.set_yscale("log")
    ax.set_xlim(-0.005, 0.23)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("paper-sim, 15 trials: straight tracts after the first", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a few cases, 10 s runs (smoke test)")
    ap.add_argument("--figure", type=Path, default=None, help="write the frontier figure here")
    ap.add_argument("--json", type=Path, default=None, help="write the measurements here")
    args = ap.parse_args(argv)
    extra = ["duration=22"] if args.quick else []
    rows = measure(args.trials, args.seed, args.quick, extra)
    print_table(rows)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    if args.figure:
        draw(rows, args.figure)
    return rows


if __name__ == "__main__":
    main()
