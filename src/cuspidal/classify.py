"""Maps over the design space: cusp counts and maximum numbers of assembly modes against one or
two design parameters (``cuspidal classify``).

A parameter is a design field (``platform.1.0``, ``legs.1.pivot.0``, ``legs.2.link``) or the
family parameter of a family design. For each parameter value the design is rebuilt
(:func:`member`) and two quantities are computed on the section ``rho1``:

* the number of cusp points, by the certified search (:func:`cuspidal.section.search_cusps`):
  certified per value when its certificate holds (the result says, per value);
* the maximum number of real assembly modes over the section: the DKP's real roots counted on a
  ``modes_grid x modes_grid`` grid of ``(rho2, rho3)`` over the section's reachable box (the
  inverse kinematics' range over the configuration torus), in floating point: a sampled value,
  not certified (a region of more modes smaller than a grid cell can be missed).

**Boundaries.** Along a parameter axis, wherever two neighbouring samples differ the boundary is
bisected ``refine`` times: every section counted in the bisection is certified, so the boundary
lies in the final bracket — *certified bisection* for the cusp count (when the counts at both
ends of the bracket are certified), *sampled bisection* for the maximum number of modes. A
midpoint carrying a third value splits the interval into two changes, both followed, so each
change met gets its own bracket. A bracket encloses at least one change; changes closer together
than the final bracket (or two changes that cancel between samples) are not resolved. The exact route (the
discriminants and resultants of the eliminant with the parameter kept symbolic, as
``cuspidal range --method exact`` does for ``rho1``) is not taken here: with a dimension of the
design symbolic the eliminant's degree in it, hence the discriminant's, is several times that in
``rho1`` (``ipc-3rpr``: 424 for ``rho1``), beyond the budget of a map. Two-parameter maps bisect
along the first parameter, row by row.

Cost: one certified section per sample and bisection step (``ipc-3rpr``: about 0.1 s; designs with
PRR legs 0.5 to 2 s) plus one vectorised DKP grid (a few ms); a family shares its derivation, a
two-parameter map derives once per row.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field

import numpy as np

from .design import Design, DesignError, builtin_designs, design_from_dict, load_design

__all__ = ["Classification", "classify", "member", "parse_parameter", "max_modes"]

_FIELD = re.compile(r"^(legs\.[0-2]\.(pivot|origin|direction)\.[01]|legs\.[0-2]\.(link|crank)|platform\.[0-2]\.[01])$")


def parse_parameter(text: str):
    """``FIELD=LO:HI[:N]`` -> ``(field, lo, hi, n)``; raises ``ValueError`` naming what is wrong."""
    if "=" not in text:
        raise ValueError(f"--param {text!r}: expected FIELD=LO:HI[:N] (e.g. platform.1.0=12:20:21)")
    name, rng = text.split("=", 1)
    name = name.strip()
    parts = rng.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"--param {text!r}: expected LO:HI or LO:HI:N after '='")
    try:
        lo, hi = float(parts[0]), float(parts[1])
        n = int(parts[2]) if len(parts) == 3 else 21
    except ValueError:
        raise ValueError(f"--param {text!r}: LO, HI must be numbers and N an integer") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"--param {text!r}: need finite LO < HI")
    if not 2 <= n <= 201:
        raise ValueError(f"--param {text!r}: N must be between 2 and 201")
    return name, lo, hi, n


def _data(design: Design) -> dict:
    """The parsed design file of ``design`` (read again through the safe layer)."""
    from omniform.files import FileError, parse_yaml, read_text

    try:
        return parse_yaml(read_text(design.source, "design"), f"design {design.source}")
    except FileError as exc:
        raise DesignError(f"classify needs the design's file: {exc}") from None


def member(data: dict, values: dict, family_value=None) -> Design:
    """The design ``data`` (a parsed design file) with ``values`` (field path -> number) set."""
    d = copy.deepcopy(data)
    for path, v in values.items():
        if path == "__parameter__":
            continue
        if not _FIELD.match(path):
            raise DesignError(f"--param {path!r}: not a design dimension (one of legs.I.pivot.K, legs.I.origin.K, "
                              "legs.I.direction.K, legs.I.link, legs.I.crank, platform.I.K)")
        keys = path.split(".")
        node = d
        try:
            for k in keys[:-1]:
                node = node[int(k)] if isinstance(node, list) else node[k]
            last = keys[-1]
            if isinstance(node, list):
                node[int(last)] = float(v)
            else:
                if last not in node:
                    raise KeyError(last)
                node[last] = float(v)
        except (KeyError, IndexError, TypeError):
            raise DesignError(f"--param {path!r}: the design has no such field") from None
    des = design_from_dict(d, "classify")
    if family_value is not None:
        des = des.with_parameter(family_value)
    return des


def _section_box(design: Design, rho1: float, n: int = 60):
    """The range of ``(rho2, rho3)`` the section reaches: the inverse kinematics over the torus."""
    from .torus import branches, section_map

    ax = np.linspace(-np.pi, np.pi, n)
    PH, TH = np.meshgrid(ax, ax)
    vals = []
    for br in branches(design):
        r2, r3 = section_map(design, rho1, PH, TH, br)
        ok = np.isfinite(r2) & np.isfinite(r3)
        vals.append(np.stack([r2[ok], r3[ok]], -1))
    V = np.concatenate(vals, 0) if vals else np.zeros((0, 2))
    if len(V) == 0:
        return None
    lo, hi = V.min(0), V.max(0)
    return lo, hi


def _mode_counts(design: Design, rho1: float, r2, r3) -> np.ndarray:
    """Number of real assembly modes at each ``(rho1, r2[k], r3[k])``, in one vectorised pass:
    real roots of ``P`` plus ``theta = pi`` when the degree drops (:func:`cuspidal.dkp.real_thetas`).
    Floating point (see :func:`max_modes`)."""
    from . import kinematics as kin
    from .dkp import coefficients_from_circles, real_thetas

    r2, r3 = np.ravel(r2), np.ravel(r3)
    rho = np.stack([np.full(r2.size, float(rho1)), r2, r3], -1)
    ok = np.all(np.isfinite(rho), -1)
    for i in (1, 2):  # an RPR input is a length: no configuration below zero
        if design.kinds[i] == "RPR":
            ok &= rho[:, i] > 0
    counts = np.zeros(len(rho), int)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return counts
    a, r = kin.circles(design, rho[idx])
    P, _ = coefficients_from_circles(design.b, a, r**2)
    # the roots of P, not the poses dkp.mode_counts keeps: just off a fold two nearby roots
    # are two modes, where Newton's steps from both may reach one pose
    counts[idx] = np.sum(np.isfinite(real_thetas(P[:, ::-1], imag_tol=1e-7)), -1)
    return counts


OFFSETS = np.array([1e-6, 1e-5, 1e-4, 1e-3, 1e-2])


def _fold_samples(design: Design, rho1: float, n: int, span: float):
    """Points just off both sides of the section's singular curves in the joint space: the
    curves where the section map folds (``det J_DKP = 0``) or a leg's IKP is singular (a PRR
    or RRR leg at its reach, an RPR length at 0), mapped to ``(rho2, rho3)``, each point moved
    along the image's normal by ``OFFSETS`` times ``span`` (thin regions near cusps are narrower than 1e-3 of
    the section). Every region of constant
    mode count other than one filling the whole box is bounded by these curves, so these
    samples reach thin regions (near cusps) a uniform grid steps over."""
    import contourpy

    from . import kinematics as kin
    from .torus import branches, section_pose

    ax = np.linspace(-np.pi, np.pi, n)
    PH, TH = np.meshgrid(ax, ax)
    X = section_pose(design, rho1, PH, TH)
    out2, out3 = [], []
    for br in branches(design):
        rho = kin.ikp(design, X, br)
        rho[..., 0] = rho1  # leg 1 is the section's: its IKP may pick the other slider or elbow position
        with np.errstate(all="ignore"):
            S = np.linalg.det(kin.j_dkp(design, X, rho)) * np.prod(kin.j_ikp(design, X, rho)[..., 1:], -1)
        S = np.where(np.isfinite(S), S, np.nan)
        if not np.any(np.isfinite(S)):
            continue
        S = S / max(float(np.nanmax(np.abs(S))), 1e-300)
        for line in contourpy.contour_generator(ax, ax, np.ma.masked_invalid(S)).lines(0.0):
            if len(line) < 3:
                continue
            Xl = section_pose(design, rho1, line[:, 0], line[:, 1])
            rl = kin.ikp(design, Xl, br, clip=True)
            q = rl[:, 1:]
            for k in (0, 1):  # an RRR crank angle along the curve, without its jumps of 2 pi
                if design.kinds[k + 1] == "RRR":
                    q[:, k] = np.unwrap(q[:, k])
            t = np.gradient(q, axis=0)
            norm = np.linalg.norm(t, axis=-1, keepdims=True)
            good = np.all(np.isfinite(q), -1) & (norm[:, 0] > 0)
            nrm = np.stack([-t[:, 1], t[:, 0]], -1) / np.where(norm > 0, norm, 1.0)
            for delta in OFFSETS * span:
                for s in (1.0, -1.0):
                    pts = q[good] + s * delta * nrm[good]
                    out2.append(pts[:, 0])
                    out3.append(pts[:, 1])
    if not out2:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(out2), np.concatenate(out3)


def max_modes(design: Design, rho1: float, grid: int = 40) -> int:
    """Maximum number of real assembly modes over the section ``rho1``, sampled (see the module
    docstring): the DKP's real roots counted on a ``grid x grid`` grid of the section's reachable
    box and just off both sides of its singular curves (:func:`_fold_samples`)."""
    box = _section_box(design, rho1)
    if box is None:
        return 0
    lo, hi = box
    span = float(np.max(hi - lo)) or 1.0
    r2, r3 = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    f2, f3 = _fold_samples(design, rho1, 4 * grid + 1, span)
    counts = _mode_counts(design, rho1, np.concatenate([r2.ravel(), f2]), np.concatenate([r3.ravel(), f3]))
    return int(counts.max()) if counts.size else 0


@dataclass
class Classification:
    """A map of cusp counts and maximum modes over one or two parameters."""

    design: str
    rho1: float
    params: list          # [(field, values ndarray)]
    cusps: np.ndarray     # counts on the sample grid (1-D or 2-D)
    certified: np.ndarray  # bool, per sample
    modes: np.ndarray     # sampled maximum of real modes
    boundaries: list = field(default_factory=list)   # dicts: quantity, between, bracket, method, certified
    seconds: float = 0.0

    @property
    def all_certified(self) -> bool:
        return bool(np.all(self.certified)) and all(b["certified"] for b in self.boundaries
                                                    if b["quantity"] == "cusps")

    def as_dict(self) -> dict:
        return {
            "design": self.design, "rho1": self.rho1,
            "parameters": [{"field": f, "values": v.tolist()} for f, v in self.params],
            "cusps": self.cusps.tolist(), "cusps_certified": self.certified.tolist(),
            "max_modes": self.modes.tolist(),
            "boundaries": self.boundaries,
            "certified": self.all_certified,
            "reason": ("cusp counts certified at every sample and bisection point; boundaries in brackets of certified "
                       "bisection; the maximum numbers of modes are sampled on a grid of the section (not certified)")
            if self.all_certified else
            ("some cusp counts are not certified (see cusps_certified); the maximum numbers of modes are sampled "
             "(not certified)"),
            "boundary_method": "bisection (certified counts at both ends of each bracket); the discriminant route is "
                               "not taken for design parameters (see docs)",
            "seconds": self.seconds,
        }


def _count(design: Design, rho1: float, modes_grid: int):
    from .section import search_cusps

    found = search_cusps(design, rho1, method="elimination")
    return len(found.cusps), bool(found.certified), max_modes(design, rho1, modes_grid)


def _bisect(ends, depth: int, qname: str, evaluate) -> list:
    """The brackets of the changes of ``qname`` between two samples ``ends = ((a, n_a, certified_a),
    (b, n_b, certified_b))`` with ``n_a != n_b``, each bisected ``depth`` times. Where the midpoint
    carries a third value, both halves hold a change and both are followed, so every change met
    is bracketed (a bracket's ends always carry different values)."""
    (a, na, ca), (b, nb, cb) = ends
    if depth == 0:
        return [ends]
    m = 0.5 * (a + b)
    c, cc, md = evaluate(m)
    mid = (m, int(c if qname == "cusps" else md), bool(cc))
    out = []
    if mid[1] != na:
        out += _bisect((ends[0], mid), depth - 1, qname, evaluate)
    if mid[1] != nb:
        out += _bisect((mid, ends[1]), depth - 1, qname, evaluate)
    return out


def classify(design: Design, params: list, rho1: float, refine: int = 4, modes_grid: int = 40,
             progress=None) -> Classification:
    """Classify ``design`` over ``params`` (``[(field, lo, hi, n)]``, one or two) on the section
    ``rho1`` (see the module docstring). A field equal to the family's parameter name varies that."""
    import time

    t0 = time.process_time()
    if not 1 <= len(params) <= 2:
        raise ValueError("classify takes one or two parameters")
    data = _data(design)
    fam = design.param_name
    axes = [(f, np.linspace(lo, hi, n)) for f, lo, hi, n in params]
    done = [0]

    def build(values: dict) -> Design:
        fv = values.pop(fam, None) if fam else None
        return member(data, values, fv if fv is not None else (design.param_value if fam else None))

    def evaluate(values: dict):
        d = build(dict(values))
        out = _count(d, rho1, modes_grid)
        done[0] += 1
        if progress:
            progress(done[0])
        return out

    shape = tuple(len(v) for _, v in axes)
    cusps = np.zeros(shape, int)
    cert = np.zeros(shape, bool)
    modes = np.zeros(shape, int)
    for idx in np.ndindex(shape):
        vals = {axes[k][0]: float(axes[k][1][idx[k]]) for k in range(len(axes))}
        cusps[idx], cert[idx], modes[idx] = evaluate(vals)
    boundaries = []
    f0, v0 = axes[0]
    rows = [()] if len(axes) == 1 else [(j,) for j in range(shape[1])]
    for row in rows:
        fixed = {} if not row else {axes[1][0]: float(axes[1][1][row[0]])}
        for k in range(shape[0] - 1):
            i0, i1 = (k, *row), (k + 1, *row)
            for qname, arr in (("cusps", cusps), ("max_modes", modes)):
                if arr[i0] == arr[i1]:
                    continue
                ends = ((float(v0[k]), int(arr[i0]), bool(cert[i0])), (float(v0[k + 1]), int(arr[i1]), bool(cert[i1])))
                for (a, na, ca), (b, nb, cb) in _bisect(ends, refine, qname, lambda m: evaluate({f0: m, **fixed})):
                    ok = ca and cb
                    boundaries.append({"quantity": qname, "at": fixed, "parameter": f0, "bracket": [a, b],
                                       "from": na, "to": nb,
                                       "method": "certified bisection" if qname == "cusps" and ok else
                                       ("bisection" if qname == "cusps" else "sampled bisection"),
                                       "certified": bool(ok and qname == "cusps")})
    return Classification(design.name, float(rho1), axes, cusps, cert, modes, boundaries,
                          time.process_time() - t0)


def plot_classification(cl: Classification, path) -> object:
    """The map as a figure: 1-D, the two quantities against the parameter with the boundaries'
    brackets; 2-D, the cusp count as coloured cells (uncertified cells hatched) with the maximum
    number of modes in contour lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import plain, save_figure

    if len(cl.params) == 1:
        (f, v), = cl.params
        fig, ax = plt.subplots(figsize=(8, 4.8))
        ax.step(v, cl.cusps, where="mid", color="tab:red", label="cusp points on the section")
        ax.plot(v[~cl.certified], cl.cusps[~cl.certified], "kx", label="count not certified")
        ax.step(v, cl.modes, where="mid", color="tab:blue", label="maximum assembly modes (sampled)")
        for bnd in cl.boundaries:
            lo, hi = bnd["bracket"]
            ax.axvspan(lo, hi, color="tab:red" if bnd["quantity"] == "cusps" else "tab:blue", alpha=0.25, lw=0)
        ax.set_xlabel(plain(f))
        ax.set_ylabel("count")
        ax.legend(fontsize=8)
    else:
        (f1, v1), (f2, v2) = cl.params
        fig, ax = plt.subplots(figsize=(8, 6.5))
        C = cl.cusps.T
        from matplotlib.colors import BoundaryNorm

        levels = np.arange(C.min() - 0.5, C.max() + 1.0, 1.0)  # one colour per count
        cmap = plt.get_cmap("viridis", max(len(levels) - 1, 1))
        m = ax.pcolormesh(v1, v2, C, shading="nearest", cmap=cmap, norm=BoundaryNorm(levels, cmap.N))
        cb = fig.colorbar(m, ax=ax, ticks=np.arange(C.min(), C.max() + 1))
        cb.set_label("cusp points on the section")
        bad = ~cl.certified.T
        if np.any(bad):
            ax.scatter(np.meshgrid(v1, v2)[0][bad], np.meshgrid(v1, v2)[1][bad], marker="x", color="w", s=12,
                       label="count not certified")
        if cl.modes.max() > cl.modes.min():
            cs = ax.contour(v1, v2, cl.modes.T, levels=np.arange(cl.modes.min() + 0.5, cl.modes.max(), 1.0),
                            colors="w", linewidths=1.0)
            ax.clabel(cs, fmt=lambda x: f"{x + 0.5:.0f} modes", fontsize=7)
        for bnd in cl.boundaries:
            if bnd["quantity"] == "cusps":
                lo, hi = bnd["bracket"]
                y = list(bnd["at"].values())[0]
                ax.plot([lo, hi], [y, y], "r-", lw=2)
        ax.set_xlabel(plain(f1))
        ax.set_ylabel(plain(f2))
        if np.any(bad):
            ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{plain(cl.design)}: section rho1 = {cl.rho1:g}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


_ = load_design
