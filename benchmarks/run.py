"""Benchmarks of the estimator-controller loop, side by side in one run, printed as one table.

Cases (all on one core; timings are the best of up to three runs):

* baseline: the closed loop written as a filterpy user would (``baseline_filterpy.py``: one
  ``ExtendedKalmanFilter`` per follower per trial, Python loops), a few trials of the full
  paper scenario; every other row is compared with it per follower-step;
* reference: the readable numpy loop :func:`omniform.simulation.simulate`;
* fast path: :func:`omniform.campaigns.run_campaign` (numba) on the paper scenario, N = 1000,
  q = 2, 4001 steps; with the cost of its noise draws alone and the cost of the transcendental
  functions its follower-step needs (the floor of the scalar kernel on this CPU);
* latency: one on-robot step (EKF update, control, EKF predict; q = 2) through
  :meth:`omniform.robot.FormationNode.step`, against the same step done with filterpy;
* scaling with the number of followers q at fixed N, and with the number of trials N at q = 2;
* peak memory of N = 100 000 trials with summaries only, in a child process.

Run ``python benchmarks/run.py`` (``make bench``); ``--quick`` for a smoke run of a few
seconds with small sizes (its numbers are not the benchmark); ``--full-memory`` to measure the
memory of 100 000 trials at the full length instead of 401 samples.
"""

from __future__ import annotations

import os

# One core: fix every thread pool before numpy and numba are imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline_filterpy import filterpy_step, make_filters, run_baseline  # noqa: E402
from baseline_stonesoup import make_trackers, stonesoup_step  # noqa: E402

from omniform.campaigns import run_campaign  # noqa: E402
from omniform.robot import FormationNode  # noqa: E402
from omniform.scenarios import load_scenario  # noqa: E402
from omniform.scenarios.formation import with_followers  # noqa: E402
from omniform.simulation import simulate, trial_seed_sequence  # noqa: E402
from omniform.simulation.closed_loop import NOISE_CHUNK, NoiseStreams  # noqa: E402

#: Targets of the issue.
NS_TARGET = 150.0  # ns per follower-step, fast path
RATIO_TARGET = 500.0  # fast path against the baseline, per follower-step
LATENCY_TARGET_US = 20.0  # one on-robot step, q = 2
SEED = 0


@dataclass
class Row:
    case: str
    N: str = ""
    q: str = ""
    steps: str = ""
    runs: str = ""
    wall: str = ""
    cpu: str = ""
    cost: str = ""
    ratio: str = ""
    target: str = ""
    met: str = ""


COLUMNS = (
    ("case", "case"),
    ("N", "N"),
    ("q", "q"),
    ("steps", "steps"),
    ("runs", "runs"),
    ("wall", "wall s"),
    ("cpu", "cpu s"),
    ("cost", "cost"),
    ("ratio", "vs baseline"),
    ("target", "target"),
    ("met", "met?"),
)


def machine() -> str:
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    import filterpy

    return (
        f"{model}, {cores} cores ({usable} usable), {platform.system()} {platform.machine()}; "
        f"Python {platform.python_version()}, numpy {np.__version__}, numba {nb.__version__}, "
        f"filterpy {filterpy.__version__}; SVML {'on' if nb.config.USING_SVML else 'off'}; "
        f"load average at start {load:.2f}; timed on one thread"
    )


@dataclass
class Timing:
    """Best of ``runs`` calls: CPU time of this (single-threaded) process and wall time, s."""

    cpu: float
    wall: float
    runs: int


def best_of(fn, runs, long_run=8.0):
    """Time up to ``runs`` calls of ``fn`` (a single call if it takes over ``long_run`` s).

    The machine may be shared, so the cost is the process's CPU time (the time it held a
    core), which other processes inflate far less than wall time.
    Returns (Timing, last result).
    """
    cpu, wall, n, out = math.inf, math.inf, 0, None
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        c1, t1 = time.process_time(), time.perf_counter()
        cpu, wall, n = min(cpu, c1 - c0), min(wall, t1 - t0), n + 1
        if t1 - t0 > long_run:
            break
    return Timing(cpu, wall, n), out


def fmt_ns(ns):
    return f"{ns / 1e3:.1f} µs/fs" if ns >= 1e4 else f"{ns:.0f} ns/fs"


def fmt_ratio(r):
    return f"{r:,.0f}×" if r >= 10 else f"{r:.2f}×"


def short(sc, duration):
    return sc.model_copy(update={"duration": duration}) if duration is not None else sc


# ------------------------------------------------------------------ cases
def fs(N, sc):
    """Follower-steps of ``N`` trials of ``sc``."""
    return N * sc.steps * sc.q


def timed_row(case, N, q, steps, t: Timing, ns, **extra):
    return Row(case, N, q, steps, t.runs, f"{t.wall:.2f}", f"{t.cpu:.2f}", fmt_ns(ns), **extra)


def case_baseline(sc, N, runs):
    t, _ = best_of(lambda: run_baseline(sc, N, SEED), runs)
    ns = t.cpu / fs(N, sc) * 1e9
    return timed_row("baseline: filterpy EKF, Python loops", N, sc.q, sc.steps, t, ns, ratio="1×"), ns


def case_reference(sc, N, runs, base_ns):
    t, _ = best_of(lambda: simulate(sc, trials=N, seed=SEED), runs)
    ns = t.cpu / fs(N, sc) * 1e9
    return timed_row("reference: simulate (numpy)", N, sc.q, sc.steps, t, ns, ratio=fmt_ratio(base_ns / ns))


def campaign_timing(sc, N, runs):
    t, _ = best_of(lambda: run_campaign(sc, trials=N, seed=SEED), runs)
    return t, t.cpu / fs(N, sc) * 1e9


def case_fast(sc, N, runs, base_ns):
    t, ns = campaign_timing(sc, N, runs)
    ratio = base_ns / ns
    met = f"{'yes' if ns <= NS_TARGET else 'no'} / {'yes' if ratio >= RATIO_TARGET else 'no'}"
    row = timed_row("fast path: run_campaign (numba)", N, sc.q, sc.steps, t, ns, ratio=fmt_ratio(ratio),
                    target=f"≤{NS_TARGET:.0f} ns/fs / ≥{RATIO_TARGET:.0f}×", met=met)
    return row, (t, ns)


def case_noise(sc, N, runs, batch_size=1024):
    """The campaign's noise draws alone: the same generators, batches and chunks."""

    def draw():
        for b0 in range(0, N, batch_size):
            idx = range(b0, min(N, b0 + batch_size))
            streams = NoiseStreams([trial_seed_sequence(SEED, i) for i in idx], sc.q, [3, 0])
            for k0 in range(0, sc.steps, NOISE_CHUNK):
                streams.chunk(min(NOISE_CHUNK, sc.steps - k0))

    t, _ = best_of(draw, runs)
    return timed_row("  of which: noise draws (PCG64, 3 normals)", N, sc.q, sc.steps, t, t.cpu / fs(N, sc) * 1e9)


@nb.njit(cache=False)
def _transcendentals(x, y):
    # The calls of one follower-step of the kernel: 10 sin/cos, 2 atan2, 1 sqrt.
    acc = 0.0
    for j in range(x.size):
        a, b = x[j], y[j]
        acc += (math.cos(a) + math.sin(a) + math.cos(b) + math.sin(b) + math.cos(a + b)
                + math.sin(a + b) + math.cos(a - b) + math.sin(a - b) + math.cos(0.5 * a)
                + math.sin(0.5 * b) + math.atan2(b, a) + math.atan2(a, b + 2.0)
                + math.sqrt(a * a + b * b))
    return acc


def case_floor(runs, size=2_000_000):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-3, 3, size), rng.uniform(-3, 3, size)
    _transcendentals(x[:10], y[:10])
    t, _ = best_of(lambda: _transcendentals(x, y), max(runs, 3))
    return timed_row("  floor: 10 sin/cos + 2 atan2 + sqrt (numba)", "", "", "", t, t.cpu / size * 1e9)


def _median_us(step, calls):
    ts = np.empty(calls)
    for j in range(calls):
        t0 = time.perf_counter_ns()
        step()
        ts[j] = time.perf_counter_ns() - t0
    return float(np.median(ts)) / 1e3


def case_latency(sc, calls, rounds):
    """Median per call of ``FormationNode.step`` and of the same step with filterpy and with
    Stone Soup.

    The three are measured in alternating rounds, so that all see the same load on a shared
    machine; the best round's median is kept.
    """
    y = np.array([[2.18, 1.05], [-1.88, 0.52]])
    u_leader = np.array([0.3, np.pi / 8])
    node = FormationNode.from_scenario(sc)
    filters = make_filters(sc, node.params)
    trackers = make_trackers(sc, node.params)
    steps = {
        "base": lambda: filterpy_step(filters, y, u_leader, node.params),
        "stonesoup": lambda: stonesoup_step(trackers, y, u_leader, node.params),
        "node": lambda: node.step(y, u_leader),
    }
    # Stone Soup's step is about a hundred times slower: fewer calls give as good a median
    n_calls = {name: max(50, calls // 50) if name == "stonesoup" else calls for name in steps}
    best = {}
    for name, step in steps.items():  # warm-up
        for _ in range(max(20, n_calls[name] // 10)):
            step()
    for _ in range(rounds):
        for name, step in steps.items():
            best[name] = min(best.get(name, math.inf), _median_us(step, n_calls[name]))
    base_us, node_us, ss_us = best["base"], best["node"], best["stonesoup"]
    label = f"{calls:,} calls"
    return [
        Row("latency: filterpy step (baseline)", 1, sc.q, label, rounds, cost=f"{base_us:.1f} µs/step",
            ratio="1×"),
        Row("latency: Stone Soup step", 1, sc.q, label, rounds, cost=f"{ss_us:.1f} µs/step",
            ratio=fmt_ratio(base_us / ss_us)),
        Row("latency: FormationNode.step", 1, sc.q, label, rounds, cost=f"{node_us:.1f} µs/step",
            ratio=fmt_ratio(base_us / node_us), target=f"≤{LATENCY_TARGET_US:.0f} µs",
            met="yes" if node_us <= LATENCY_TARGET_US else "no"),
    ]


def exponent(xs, costs):
    """Slope of log(cost) against log(x) over the upper half of the points."""
    xs, costs = np.log(np.asarray(xs, float)), np.log(np.asarray(costs, float))
    h = len(xs) // 2
    return float(np.polyfit(xs[h:], costs[h:], 1)[0])


def case_scaling(scenarios, sizes, key, runs, base_ns, reuse=None):
    """One row per size, then the exponent ``a`` of total cost ~ size^a (same steps)."""
    rows, xs, totals = [], [], []
    for sc, N in zip(scenarios, sizes):
        if reuse is not None and reuse[0] == (N, sc.q, sc.steps):
            t, ns = reuse[1]
        else:
            t, ns = campaign_timing(sc, N, runs)
        rows.append(timed_row(f"scaling {key}: run_campaign", N, sc.q, sc.steps, t, ns,
                              ratio=fmt_ratio(base_ns / ns)))
        xs.append(sc.q if key == "q" else N)
        totals.append(ns * N * sc.q)  # the cost of the run at a common number of steps
    a = exponent(xs, totals)
    rows.append(Row(f"  cost ∝ {key}^a, fitted over the larger half", cost=f"a = {a:.2f}",
                    target="a ≈ 1 (not 3)" if key == "q" else "a ≈ 1", met="yes" if a < 1.2 else "no"))
    return rows


def case_memory(N, duration):
    """Peak resident memory of one summaries-only campaign, run in a child process."""
    cmd = [sys.executable, __file__, "--memory-child", str(N)]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=os.environ.copy())
    rep = json.loads(out.stdout.strip().splitlines()[-1])
    return Row(
        "peak memory, summaries only", f"{N:,}", 2, rep["steps"], 1, f"{rep['wall']:.2f}",
        f"{rep['cpu']:.2f}",
        f"peak RSS {rep['peak_rss_mib']:.0f} MiB ({rep['rss_start_mib']:.0f} before the run)",
    )


def _status_mib(field):
    """A memory field of /proc/self/status (Linux), MiB; None elsewhere."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def memory_child(N, duration):
    """Child process of the memory rows: one campaign, summaries only; prints a JSON report.

    After the imports and the loading of the kernel the peak resident size is reset (Linux
    ``clear_refs``), so the peak reported is that of the run, resident libraries included.
    """
    sc = short(load_scenario("paper-sim"), duration)
    run_campaign(sc.model_copy(update={"duration": 0.1}), trials=2, seed=SEED)  # load the kernel
    try:
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    rss_start = _status_mib("VmRSS")
    c0, t0 = time.process_time(), time.perf_counter()
    res = run_campaign(sc, trials=N, seed=SEED)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    assert res.summary["trials"] == N
    peak = _status_mib("VmHWM") if reset else None
    if peak is None:  # not Linux: the peak of the whole process, imports included
        unit = 1 if sys.platform == "darwin" else 1024
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * unit / 2**20
    print(json.dumps({"steps": sc.steps, "wall": wall, "cpu": cpu,
                      "rss_start_mib": rss_start or float("nan"), "peak_rss_mib": peak}))


# ------------------------------------------------------------------ table
def render(rows, title):
    widths = {k: max(len(h), *(len(str(getattr(r, k))) for r in rows)) for k, h in COLUMNS}
    right = {"N", "q", "steps", "runs", "wall", "cpu", "cost", "ratio"}

    def line(vals):
        return "  ".join(str(v).rjust(widths[k]) if k in right else str(v).ljust(widths[k])
                         for (k, _), v in zip(COLUMNS, vals)).rstrip()

    out = [title, line([h for _, h in COLUMNS]), line(["-" * widths[k] for k, _ in COLUMNS])]
    out += [line([getattr(r, k) for k, _ in COLUMNS]) for r in rows]
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run of a few seconds, small sizes")
    parser.add_argument("--skip-memory", action="store_true", help="leave out the peak-memory rows")
    parser.add_argument("--full-memory", action="store_true",
                        help="peak memory of 100 000 trials at the full 4001 samples (~4 min more)")
    parser.add_argument("--memory-child", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_child is not None:
        memory_child(args.memory_child, args.duration)
        return

    t_start = time.perf_counter()
    paper = load_scenario("paper-sim")
    if args.quick:
        dur, n_base, n_ref, n_fast, runs = 2.0, 1, 10, 100, 1
        q_list, q_N = (1, 2, 8), 20
        N_list, N_dur, big_N_dur = (1, 10, 100), 2.0, 2.0
        lat_calls, lat_rounds = 500, 1
        memory = [(5_000, 1.0)]
    else:
        dur, n_base, n_ref, n_fast, runs = None, 3, 100, 1000, 3
        q_list, q_N = (1, 2, 8, 32, 128), 100
        N_list, N_dur, big_N_dur = (1, 10, 100, 1000, 10_000), None, 10.0
        lat_calls, lat_rounds = 5_000, 5
        # N = 100 000 at the full 4001 steps would take ~5 min: 401 steps, and the per-batch
        # share of memory (it grows with the steps) at full length with two batches
        memory = [(100_000, 4.0), (2_048, None)]
    if args.full_memory:
        memory = [(100_000, None)]
    sc = short(paper, dur)
    print(f"machine: {machine()}", flush=True)
    # warm-up: load the compiled kernel before anything is timed
    run_campaign(paper.model_copy(update={"duration": 0.1}), trials=2, seed=SEED)

    rows = []

    def progress(msg):
        print(f"  [{time.perf_counter() - t_start:6.1f} s] {msg}", file=sys.stderr, flush=True)

    progress("baseline (filterpy)")
    row, base_ns = case_baseline(sc, n_base, runs)
    rows.append(row)
    progress("reference (numpy simulate)")
    rows.append(case_reference(sc, n_ref, runs, base_ns))
    progress("fast path (numba run_campaign)")
    row, fast = case_fast(sc, n_fast, runs, base_ns)
    rows.append(row)
    rows.append(case_noise(sc, n_fast, runs))
    rows.append(case_floor(runs))
    progress("latency of one on-robot step")
    rows += case_latency(paper, lat_calls, lat_rounds)
    progress("scaling in q")
    rows += case_scaling([with_followers(sc, q) for q in q_list], [q_N] * len(q_list), "q", runs, base_ns)
    progress("scaling in N")
    scs = [short(paper, N_dur if N < 10_000 else big_N_dur) for N in N_list]
    rows += case_scaling(scs, N_list, "N", runs, base_ns, reuse=((n_fast, sc.q, sc.steps), fast))
    if not args.skip_memory:
        for mem_N, mem_dur in memory:
            progress(f"peak memory of {mem_N:,} trials (child process)")
            rows.append(case_memory(mem_N, mem_dur))
    progress("done")
    title = (
        f"omniform benchmarks{' (--quick: small sizes, not the benchmark)' if args.quick else ''}; "
        f"scenario paper-sim (q = 2 unless said), seed {SEED}; fs = follower-step; "
        "cost from CPU time (best of runs), latency as the median per call"
    )
    print(render(rows, title))
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
