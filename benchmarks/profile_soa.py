"""Per-stage cost of the vectorised campaign kernel: each stage of a follower-step timed alone
on one block of lanes, with the number of packed and scalar floating-point instructions the
compiler emitted for it.

    .venv/bin/python benchmarks/profile_soa.py            # pins itself to core 0

Each stage is called as the kernel calls it (the whole state array ``Z`` (1, 1, NZ LANES)
and the block and follower indices) and runs ``--reps`` times on the same block (its state stays finite: the stages are
run in their order, as a follower-step). Reported: CPU time per lane (one follower-step of one
trial) and, from the stage's assembly, packed (``ymm``/``zmm``) against scalar (``sd``)
arithmetic, the packed fused multiply-adds (``fma``) and divisions (``div``) among the packed,
and the scalar conversions between doubles and integers (``cvt``: AVX2 converts a 64-bit
integer one lane at a time). The
last line gives the same counts for the whole kernel (``soa_chunk``) as a paper-sim campaign
compiles it. The stages state the kernel's floating-point licence themselves
(:data:`omniform.vmath.FASTMATH`), so the code timed here is the kernel's whatever compiled
them first.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import collections  # noqa: E402
import re  # noqa: E402
import time  # noqa: E402

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

from omniform.campaigns import soa  # noqa: E402
from omniform.campaigns.soa import LANES  # noqa: E402

#: Scalar conversions between doubles and integers: what AVX2 does for a 64-bit integer, one
#: lane at a time (its packed int32 conversions, ``vcvtdq2pd``, are not counted).
_LANE_CVT = {"vcvtsi2sd", "vcvttsd2si", "vcvtsd2si", "cvtsi2sd", "cvttsd2si", "cvtsd2si"}
_OP = re.compile(r"v?(mul|add|sub|div|fmadd\w*|fmsub\w*|fnmadd\w*|sqrt|min|max|rndscale|round)(pd|sd)$")


def instruction_mix(f) -> str:
    cnt = collections.Counter()
    for sig in f.signatures:
        for line in f.inspect_asm(sig).splitlines():
            line = line.strip()
            if not line or line.startswith((".", "#")):
                continue
            op = line.split()[0]
            if _OP.match(op):
                cnt["scalar" if op.endswith("sd") else ("zmm" if "zmm" in line else "ymm" if "ymm" in line else "xmm")] += 1
                if op.endswith("pd") and (op.startswith("vfm") or op.startswith("vfnm")):
                    cnt["fma"] += 1  # packed fused multiply-adds (of the packed count)
                elif op == "vdivpd":
                    cnt["div"] += 1  # packed divisions (of the packed count)
            elif op.startswith("call"):
                cnt["calls"] += 1
            elif op in _LANE_CVT:
                cnt["cvt"] += 1  # a double to or from an integer one lane at a time
    return " ".join(f"{k} {v}" for k, v in sorted(cnt.items()))


#: The stages' scalar bundles for the profile: no gate, no saturation, a lost timeout of 1 s.
CST = soa.Consts(dt=0.01, rho_min=0.05, v_max=1.0, w_max=1.0, sat_v=False, sat_w=False,
                 sig_xi=0.01, sig_psi=0.01, sig_eta=0.01, rho_floor=0.01, eig_floor=1e-12,
                 lost_timeout=1.0, stop_lost=False, gate1=np.inf, gate2=np.inf, seed=7, steps=10**9)
FOL = soa.Follower(d=0.2, R00=1e-4, R01=0.0, R11=1e-4, Q00=1e-6, Q01=0.0, Q02=0.0, Q11=1e-6,
                   Q12=0.0, Q22=1e-6, rho_des=1.0, psi_des=2.0, k1=1.0, k2=1.0)
FAULTS = dict(p_out=0.01, sig_out=0.3, p_sp=0.01, p_drop=0.01, blob=np.zeros((1, 1), np.uint8))


@nb.njit(error_model="numpy")
def _step(r, w):
    """Step ``r`` (the ring's slot as the kernel computes it, ``k % W`` with ``W`` read at run
    time), the leader at the origin heading 0.1 rad."""
    return soa.Step(r, 0, r % w, False, False, 0.3, 0.05, 0.3, 0.05, 0.0, 0.0, 0.1, 0.995, 0.0998)


@nb.njit(error_model="numpy")
def _sensor(reps, z, meas, tr, d):
    for r in range(reps):
        soa.sensor_stage(z, meas, tr, 0, 0, CST, _step(r, 10), d)


@nb.njit(error_model="numpy")
def _faults(reps, z, fu, fn, tr, faults):
    for r in range(reps):
        soa.fault_stage(z, fu, fn, tr, 0, 0, CST, _step(r, 10), faults)


@nb.njit(error_model="numpy")
def _update(reps, z, ring):
    w = ring.shape[2]  # the ring's length at run time, as in the kernel (slot = k % W)
    for r in range(reps):
        soa.update_stage(z, ring, 0, 0, r % w, CST, FOL)


@nb.njit(error_model="numpy")
def _repair(reps, z, nis_alarm):
    for r in range(reps):
        soa.alarm_repair_stage(z, 0, 0, nis_alarm, 1e-12)


@nb.njit(error_model="numpy")
def _control(reps, z, d):
    for r in range(reps):
        soa.control_predict_stage(z, 0, 0, CST, _step(r, 10), FOL, None)


@nb.njit(error_model="numpy")
def _truth(reps, z, proc, chol, tr, d):
    for r in range(reps):
        soa.truth_noise_stage(z, proc, chol, tr, 0, 0, CST, _step(r, 10),
                              (0.0, 0.0, 0.1, 0.995, 0.0998), d)


def block_state():
    """One block's row ``z`` with a follower near its desired place and a settled covariance."""
    rng = np.random.default_rng(0)
    zv = np.zeros((soa.NZ, LANES))
    zv[soa._VF0] = -0.8 + 0.05 * rng.standard_normal(LANES)
    zv[soa._VF1] = -1.5 + 0.05 * rng.standard_normal(LANES)
    zv[soa._VF2] = 0.1 + 0.05 * rng.standard_normal(LANES)
    zv[soa._VS0] = 1.7
    zv[soa._VS1] = 2.1
    zv[soa._VS2] = 0.0
    zv[soa._VP00], zv[soa._VP11], zv[soa._VP22] = 1e-2, 1e-3, 1e-3
    return zv.reshape(1, 1, -1)


def timed(fn, reps, *args):
    fn(1, *args)  # compile
    t = time.process_time()
    fn(reps, *args)
    return (time.process_time() - t) / (reps * LANES) * 1e9


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000)
    args = ap.parse_args(argv)
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; LANES = {LANES}")
    n = args.reps
    tr = np.arange(LANES, dtype=np.int64).reshape(1, LANES)
    ring = np.zeros((1, 1, 10, 2 * LANES))
    alarm = np.full(21, np.inf)
    meas = np.random.default_rng(1).standard_normal((1, 1, 3, 1, LANES))
    fu = np.random.default_rng(2).random((1, 4, 1, 3, 1, LANES))
    fn = np.random.default_rng(3).standard_normal((1, 1, 3, 1, LANES))
    chol = (np.eye(3) * 1e-3)[None]
    faults = soa.Faults(on=True, u=None, n=None, **FAULTS)
    rows = []
    z = block_state()
    for name, f, a in (
        ("sensor + noise, counter", _sensor, (z, None, tr, 0.2)),
        ("sensor + noise, exact", _sensor, (z, meas, tr, 0.2)),
        ("update + health", _update, (z, ring)),
        ("NIS alarm, repair check (none needed)", _repair, (z, alarm)),
        ("control, metrics, prediction, world step", _control, (z, 0.2)),
        ("faults, counter", _faults, (z, None, None, tr, faults)),
        ("faults, exact", _faults, (z, fu, fn, tr, faults)),
        ("truth noise, counter", _truth, (z, None, chol, tr, 0.2)),
        ("truth noise, exact", _truth, (z, meas, chol, tr, 0.2)),
    ):
        z[:] = block_state()
        ns = timed(f, n, *a)
        rows.append((name, ns, instruction_mix(f)))
    print(f"\n{'stage (one follower, one lane)':44s} {'ns cpu':>8s}  instructions")
    for name, ns, mix in rows:
        print(f"{name:44s} {ns:8.1f}  {mix}")
    by = {r[0]: r[1] for r in rows}
    base = by["update + health"] + by["NIS alarm, repair check (none needed)"] + by["control, metrics, prediction, world step"]
    print(f"\nnominal follower-step (sensor, update, alarm and repair check, control):"
          f" counter {base + by['sensor + noise, counter']:.1f} ns, exact {base + by['sensor + noise, exact']:.1f} ns")
    from omniform.campaigns import run_campaign
    from omniform.scenarios import load_scenario

    from numba.core.caching import NullCache

    run_campaign(load_scenario("paper-sim", ["duration=1"]), trials=LANES, seed=0, rng="counter", kernel="soa")
    soa.soa_chunk._cache = NullCache()  # code loaded from the disk cache cannot be inspected
    soa.soa_chunk.recompile()
    print(f"whole kernel (soa_chunk, paper-sim, counter noise): {instruction_mix(soa.soa_chunk)}")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
