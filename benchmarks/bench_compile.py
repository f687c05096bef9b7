"""Cold and warm start of the compiled commands: what a first run costs, side by side with the next.

Each case runs one ``omniform`` command as a new process twice (or more) on its own, empty
numba cache directory (``NUMBA_CACHE_DIR``): *cold*, the first run, compiles every compiled
function it calls and writes the cache; *warm*, the runs after it, load the machine code from
that cache. The table gives wall and CPU seconds of both, the ratio cold / warm (the baseline
is the warm run of the same command), the compilation's share (cold less warm: wall, and CPU,
which a loaded machine does not inflate) and whether each printed the compile note
(:func:`omniform.jit.compile_note`: it must on the cold run of a command that compiles, never
on a warm one).

Cases (``--cases``, comma separated; default ``campaign,simulate,simulate-pf,estimate``):

* ``campaign``: ``omniform campaign --trials 1000`` (the paper's scenario, vectorised kernel,
  counter-based noise);
* ``campaign-scalar``: the same through the scalar kernel with the exact streams;
* ``simulate``: ``omniform simulate --trials 10`` (the readable numpy loop);
* ``simulate-pf``: ``omniform simulate --trials 10`` with the particle filter (compiled);
* ``estimate``: ``omniform estimate`` of a synthetic three-robot recording (the formation
  filter, compiled), written first in the MRCLAM layout;
* ``sweep``: ``omniform sweep`` over two grid points (two local workers);
* ``on-robot-step``: a Python process that makes a :class:`omniform.FormationNode` of the
  paper's scenario and steps it 100 times (the compiled on-robot step);
* ``cuspidal-cusps``: ``cuspidal cusps ipc-3rpr --rho1 17`` (the exact elimination's compiled
  modular arithmetic; its disk cache of derived conditions, ``CUSPIDAL_CACHE_DIR``, is emptied
  with numba's, so the cold run derives them too).

Run ``python benchmarks/bench_compile.py`` (cold runs take minutes each on two cores); the
machine should be otherwise idle, or the numbers say how loaded it was (load average printed).
``--warm N`` repeats the warm run (median). ``--json`` prints the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = ("campaign", "campaign-scalar", "simulate", "simulate-pf", "estimate", "sweep", "on-robot-step",
         "cuspidal-cusps")
DEFAULT_CASES = ("campaign", "simulate", "simulate-pf", "estimate")


def _omniform() -> list[str]:
    exe = Path(sys.executable).with_name("omniform")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "omniform.cli"]


def _recording(folder: Path) -> Path:
    """A synthetic three-robot recording in the MRCLAM layout (written once per run)."""
    from omniform.recordings import synthetic_team
    from omniform.recordings.mrclam import write_mrclam

    return write_mrclam(synthetic_team(robots=3, duration=120.0, seed=3), folder / "team")


ROBOT = """
import numpy as np
from omniform import FormationNode
from omniform.scenarios import load_scenario
node = FormationNode.from_scenario(load_scenario("paper-sim"))
y = np.array([[0.3, 2.0], [-0.3, 2.0]])
for _ in range(100):
    node.step(y, [0.1, 0.0])
"""


def command(case: str, work: Path) -> list[str]:
    """The command line of ``case``, writing under ``work``."""
    out = str(work / f"out-{case}")
    base = _omniform()
    if case == "campaign":
        return base + ["campaign", "--trials", "1000", "--out", out, "--overwrite"]
    if case == "campaign-scalar":
        return base + ["campaign", "--trials", "1000", "--kernel", "scalar", "--rng", "exact",
                       "--out", out, "--overwrite"]
    if case == "simulate":
        return base + ["simulate", "--trials", "10", "--no-figures", "--no-log", "--keep", "summaries",
                       "--out", out, "--overwrite"]
    if case == "simulate-pf":
        return base + ["simulate", "--trials", "10", "--no-figures", "--no-log", "--keep", "summaries",
                       "--set", "estimator.kind=pf", "--out", out, "--overwrite"]
    if case == "estimate":
        rec = work / "team"
        if not rec.exists():
            _recording(work)
        return base + ["estimate", str(rec), "--no-figures", "--no-mcap", "--out", out, "--overwrite"]
    if case == "sweep":
        return base + ["sweep", "--grid", "estimator.kind=ekf,ukf", "--trials", "256", "--workers", "2",
                       "--out", out, "--overwrite"]
    if case == "on-robot-step":
        return [sys.executable, "-c", ROBOT]
    if case == "cuspidal-cusps":
        exe = Path(sys.executable).with_name("cuspidal")
        return ([str(exe)] if exe.exists() else [sys.executable, "-m", "cuspidal.cli"]) + [
            "cusps", "ipc-3rpr", "--rho1", "17", "--json"]
    raise ValueError(f"unknown case {case!r} (one of {', '.join(CASES)})")


def run(cmd: list[str], cache: Path) -> dict:
    """Wall and CPU seconds (this child and its own children) of one run, and its note."""
    env = {k: v for k, v in os.environ.items() if k != "OMNIFORM_QUIET_COMPILE"}
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["CUSPIDAL_CACHE_DIR"] = str(cache / "cuspidal")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode not in (0,):
        sys.stderr.write(done.stderr[-2000:])
        raise SystemExit(f"{' '.join(cmd)} exited with {done.returncode}")
    note = [line for line in done.stderr.splitlines() if line.startswith("compiling ")]
    return {"wall_s": wall, "cpu_s": cpu, "note": note}


def bench(case: str, work: Path, warm_runs: int) -> dict:
    cache = Path(tempfile.mkdtemp(prefix=f"numba-{case}-", dir=work))
    cmd = command(case, work)
    cold = run(cmd, cache)
    warm = [run(cmd, cache) for _ in range(warm_runs)]
    w_wall = statistics.median(r["wall_s"] for r in warm)
    w_cpu = statistics.median(r["cpu_s"] for r in warm)
    return {
        "case": case,
        "command": ("python -c ..." if case == "on-robot-step" else " ".join(["cuspidal"] + cmd[-5:]) if case == "cuspidal-cusps"
                    else " ".join(["omniform"] + cmd[len(_omniform()):])),
        "cold_wall_s": cold["wall_s"], "warm_wall_s": w_wall, "cold_cpu_s": cold["cpu_s"],
        "warm_cpu_s": w_cpu, "ratio_wall": cold["wall_s"] / w_wall,
        "compile_wall_s": cold["wall_s"] - w_wall, "compile_cpu_s": cold["cpu_s"] - w_cpu,
        "note_cold": cold["note"], "note_warm": sorted({n for r in warm for n in r["note"]}),
        "load_before": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES),
                    help=f"comma-separated cases among {', '.join(CASES)}")
    ap.add_argument("--warm", type=int, default=1, help="warm runs per case (median)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--keep", action="store_true", help="keep the work directory (caches, outputs)")
    a = ap.parse_args(argv)
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            ap.error(f"unknown case {c!r} (one of {', '.join(CASES)})")
    if a.warm < 1:
        ap.error("--warm must be at least 1")
    work = Path(tempfile.mkdtemp(prefix="omniform-bench-compile-"))
    rows = []
    try:
        for c in cases:
            print(f"{c}: cold run (compiles), then {a.warm} warm run(s) ...", file=sys.stderr, flush=True)
            rows.append(bench(c, work, a.warm))
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"cores {os.cpu_count()}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          "(cold: empty NUMBA_CACHE_DIR; warm: the same cache, next run; baseline of the ratio: warm)")
    head = (f"{'case':<16} {'cold wall s':>11} {'warm wall s':>11} {'cold/warm':>9} {'compile s':>9} "
            f"{'cold cpu s':>10} {'warm cpu s':>10} {'compile cpu s':>13}  note cold / warm")
    print(head)
    print("-" * len(head))
    for r in rows:
        note = f"{'yes' if r['note_cold'] else 'no'} / {'yes' if r['note_warm'] else 'no'}"
        print(f"{r['case']:<16} {r['cold_wall_s']:>11.1f} {r['warm_wall_s']:>11.1f} {r['ratio_wall']:>9.1f} "
              f"{r['compile_wall_s']:>9.1f} {r['cold_cpu_s']:>10.1f} {r['warm_cpu_s']:>10.1f} "
              f"{r['compile_cpu_s']:>13.1f}  {note}")
    for r in rows:
        for n in r["note_cold"]:
            print(f"  {r['case']} cold: {n}")
        for n in r["note_warm"]:
            print(f"  {r['case']} warm (should be silent): {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
