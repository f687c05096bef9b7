"""cuspidal benchmarks: DKP solve, all cusps of a section, range sweep, each against a named baseline.

    taskset -c 0 .venv/bin/python benchmarks/bench_cuspidal.py            # ~4 min on a quiet machine
    taskset -c 0 .venv/bin/python benchmarks/bench_cuspidal.py --quick    # smoke run
    taskset -c 0 .venv/bin/python benchmarks/bench_cuspidal.py --interactive   # derivation, commands, classify (~3 min)

Costs are CPU time of this process and wall time (pinned to one core with ``taskset -c 0``; the
machine is shared, so wall time is the CPU time plus the waiting), after a first call that derives
and compiles the closed forms. Memoised results are cleared before every timed call. "vs baseline"
is the baseline's CPU cost divided by the row's (higher is faster).

Baselines
---------
* DKP: ``scipy.optimize.fsolve`` on the three constraints from 24 starts (theta on a grid, (x, y)
  from the linear equations), solutions merged — what one writes without the elimination. It is
  also scored on how many of the real modes it finds.
* cusps of a section: the grid method (the certified pipeline seeded from sign changes on a
  241 x 241 torus grid, and a dense 801 x 801 one, the usual way to be more sure) against the
  exact elimination (``method="elimination"``, the default), which has no grid to tune.
* the eliminant of a section alone: flint's bivariate resultant (``eliminate(...,
  resultant="mpoly")``) as the named baseline of the multi-modular one (``resultant_y``), at a
  section of height 0 (rho1 = 1) and one of a four-digit decimal (rho1 = 2.0375 = 163/80).
* range sweep: the same sweep counting each section with the grid method (201 x 201) against the
  elimination (every sampled section counted completely), and for ``ipc-3rpr`` the exact range.
* interactive use (``--interactive`` runs only these): the section conditions compiled as
  before, sympy expressions through ``lambdify`` with common-subexpression elimination (the named
  baseline), against derived as ring polynomials written by Horner's scheme
  (:mod:`cuspidal.horner`, disk cache off) and against read from the disk cache, per design; the command
  ``cuspidal cusps ipc-3rpr --rho1 17`` as a new process with an empty disk cache (baseline)
  against a warm one (CPU and wall time of the child process: imports, numba's cached kernels,
  the section); a one-parameter classification of ``ipc-3rpr`` over its platform side (20
  samples, ``--refine 4``, rho1 = 3) as one ``cuspidal classify`` command against the named
  baseline of one ``cuspidal cusps`` command per sample (what a user does without it; the
  classification also samples the maximum number of modes and bisects the boundaries).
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
from cuspidal.joint_space import exact_range, sweep_range  # noqa: E402
from cuspidal import cache, torus  # noqa: E402
from cuspidal.elimination import eliminate  # noqa: E402
from cuspidal.section import find_cusps  # noqa: E402


def _cost(fn, repeat):
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(repeat):
        cache.clear_derived("cusp search")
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


def lambdified_conditions(design):
    """The named baseline of the derivation: the section conditions as sympy expressions
    compiled by ``lambdify`` with common-subexpression elimination (how cuspidal compiled them
    before :mod:`cuspidal.horner`)."""
    import sympy as sp

    from cuspidal import derive
    from cuspidal.dkp import RHO

    sp_ = derive.section_polynomials(design)
    ex = lambda f, **k: derive.to_expr(f, design, torus.PHI, torus.THETA, **k)  # noqa: E731
    F, N, S, C = tuple(ex(f) for f in sp_.F), [ex(f) for f in sp_.N], ex(sp_.S), ex(sp_.C)
    jac = [ex(f, d_input=(k % 4) - 1 if k % 4 >= 2 else None) for k, f in enumerate(sp_.jacobian)]
    args = (torus.PHI, torus.THETA, *RHO, design.param_symbol)
    lam = lambda e: sp.lambdify(args, e, "numpy", cse=True)  # noqa: E731
    return {"system": lam([F[0], F[1], S, C]), "jac": lam(jac), "S": lam(S), "C": lam(C), "rows": lam(N)}


def _child(args, env=None):
    """CPU (user + system of the child) and wall time of one ``cuspidal`` command in a new process."""
    import resource
    import subprocess
    import sys

    r0, w0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    out = subprocess.run([sys.executable, "-c", "from cuspidal.cli import main; main()", *args],
                         capture_output=True, text=True, env={**os.environ, **(env or {})}, check=True)
    r1, w1 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), w1 - w0, out.stdout


def interactive(rows, quick: bool) -> None:
    """The rows of interactive use (module docstring)."""
    import json
    import tempfile

    from cuspidal.design import load_design as load

    for name in ("ipc-3rpr", "3prr-equilateral", "3rrr-symmetric"):
        design = load(name)

        def build(env):
            os.environ["CUSPIDAL_CACHE_DIR"] = env
            cache.clear_derived()
            return torus.section_conditions(design)

        cb, wb, _ = _cost(lambda: lambdified_conditions(design), 1)
        with tempfile.TemporaryDirectory() as folder:
            build(folder)  # fills the cache
            cd, wd, _ = _cost(lambda: build("off"), 3)
            c, w, _ = _cost(lambda: build(folder), 3)
        os.environ.pop("CUSPIDAL_CACHE_DIR")
        label = f"derivation {name}"
        rows.append((label, "baseline sympy lambdify", cb, wb, "expressions, lambdify(cse=True), as before", 1.0))
        rows.append((label, "cuspidal derived", cd, wd, "ring polynomials written by Horner's scheme", cb / cd))
        rows.append((label, "cuspidal disk cache", c, w, "the polynomials' terms read back", cb / c))

    with tempfile.TemporaryDirectory() as folder:
        cmd = ["cusps", "ipc-3rpr", "--rho1", "17", "--json"]
        runs = [_child(cmd, {"CUSPIDAL_CACHE_DIR": os.path.join(folder, f"empty{k}")}) for k in range(2)]
        cb, wb = min(r[0] for r in runs), min(r[1] for r in runs)
        _child(cmd, {"CUSPIDAL_CACHE_DIR": folder})
        runs = [_child(cmd, {"CUSPIDAL_CACHE_DIR": folder}) for _ in range(3)]
        c, w = min(r[0] for r in runs), min(r[1] for r in runs)
        n = len(json.loads(runs[0][2])["cusps"])
    label = "command: cusps ipc-3rpr --rho1 17"
    rows.append((label, "baseline empty cache", cb, wb, f"{n} cusps (best of 2 processes)", 1.0))
    rows.append((label, "cuspidal warm cache", c, w, f"{n} cusps (best of 3 processes)", cb / c))

    samples = 5 if quick else 20
    values = np.linspace(8.0, 26.0, samples)
    with tempfile.TemporaryDirectory() as tmp:
        cb = wb = 0.0
        for k, v in enumerate(values):
            design = os.path.join(tmp, f"d{k}.yaml")
            import yaml

            from cuspidal.design import builtin_designs

            data = yaml.safe_load(builtin_designs()["ipc-3rpr"].read_text())
            data["platform"][1][0] = float(v)
            with open(design, "w") as f:
                yaml.safe_dump(data, f)
            ci, wi, _ = _child(["cusps", design, "--rho1", "3", "--json"])
            cb, wb = cb + ci, wb + wi
        c, w, out = _child(["classify", "ipc-3rpr", "--param", f"platform.1.0=8:26:{samples}", "--rho1", "3",
                            "--refine", "4", "--out", os.path.join(tmp, "map"), "--json"])
        res = json.loads(out)
    label = f"classify ipc-3rpr platform.1.0 x{samples}"
    nb = sum(b["quantity"] == "cusps" for b in res["boundaries"])
    rows.append((label, f"baseline {samples} cusps cmds", cb, wb, "cusp counts only", 1.0))
    rows.append((label, "cuspidal classify", c, w,
                 f"counts {sorted(set(res['cusps']))}, {nb} cusp boundaries bisected x4, max modes sampled", cb / c))


def _print(rows) -> None:
    print(f"{'case':44s} {'contender':22s} {'CPU':>10s} {'wall':>10s} {'vs baseline':>12s}  result")
    for case, who, c, w, res, ratio in rows:
        rs = "" if ratio is None else f"{ratio:.1f}x"
        unit = (lambda x: f"{x * 1e3:8.3f}ms") if c < 0.1 else (lambda x: f"{x:9.3f}s")
        print(f"{case:44s} {who:22s} {unit(c):>10s} {unit(w):>10s} {rs:>12s}  {res}")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--interactive", action="store_true", help="only the rows of interactive use")
    args = ap.parse_args(argv)
    rows = []
    if args.interactive:
        interactive(rows, args.quick)
        _print(rows)
        return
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

    def same(a, b):
        return len(a) == len(b) and np.allclose([[x.rho2, x.rho3] for x in a], [[x.rho2, x.rho3] for x in b], atol=1e-8)

    for design, rho1 in ((ipc, 17.0), (ipc, 1.66), (d1, 1.0), (d1, 2.0375)):
        r = 1 if args.quick or design is d1 else 3
        cb, wb, base = _cost(lambda: find_cusps(design, rho1, method="grid"), r)
        cd, wd, dense = _cost(lambda: find_cusps(design, rho1, method="grid", grid=801), 1)
        c, w, cusps = _cost(lambda: find_cusps(design, rho1), r)
        label = f"cusps {design.name} rho1={rho1:g}"
        rows.append((label, "baseline grid 241", cb, wb, f"{len(base)} cusps", 1.0))
        rows.append((label, "grid 801", cd, wd, f"{len(dense)} cusps", cb / cd))
        rows.append((label, "cuspidal elimination", c, w,
                     f"{len(cusps)} cusps, same as grid 241: {same(base, cusps)}", cb / c))
        # the eliminant alone: flint's bivariate resultant (the named baseline) against resultant_y
        if not (args.quick and design is d1):
            cp, wp, old = _cost(lambda: eliminate(design, rho1, resultant="mpoly"), 1)
            c, w, new = _cost(lambda: eliminate(design, rho1), r)
            label = f"eliminant {design.name} rho1={rho1:g}"
            prop = (new.E * old.E.leading_coefficient() - old.E * new.E.leading_coefficient()).is_zero()
            rows.append((label, "baseline bivariate res.", cp, wp, f"degree {old.degree}", 1.0))
            rows.append((label, "cuspidal resultant_y", c, w, f"degree {new.degree}, proportional: {prop}", cp / c))

    for design in (ipc, d1):
        kw = dict(samples=5, refine=1) if args.quick else {}
        label = f"range {design.name} rho1 in {list(design.rho1_range)}"
        cb, wb, sb = _cost(lambda: sweep_range(design, method="grid", **kw), 1)
        ex = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in sb.existence)
        rows.append((label, "baseline sweep grid", cb, wb, f"{len(sb.intervals)} intervals, exist {ex}", 1.0))
        c, w, sw = _cost(lambda: sweep_range(design, method="elimination", **kw), 1)
        ex = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in sw.existence)
        rows.append((label, "cuspidal sweep elim.", c, w, f"{len(sw.intervals)} intervals, exist {ex}", cb / c))
        if design is ipc:
            if not args.quick:
                c, w, sx = _cost(lambda: exact_range(design), 1)
                narrow = sum(iv["narrow"] for iv in sx.intervals)
                rows.append((label, "cuspidal exact range", c, w,
                             f"{len(sx.intervals)} intervals ({narrow} narrow), {len(sx.critical)} critical values", cb / c))

    interactive(rows, args.quick)
    _print(rows)


if __name__ == "__main__":
    main()
