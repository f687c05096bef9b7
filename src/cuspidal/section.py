"""One constant input: the defining conditions of cusp points and all cusps of a section.

Fix ``rho1``. Leg 1 then keeps ``B_1`` on its circle, ``B_1 = a_1 + r_1 (cos phi, sin phi)``,
so the section's configuration space is the torus ``q = (phi, theta)`` and the two other inputs
are explicit, ``(rho2, rho3) = G(phi, theta)`` (inverse kinematics of legs 2 and 3; two branches
for each PRR leg). With ``d_i = B_i - a_i(rho_i)`` and

    N_ij = d_i . dB_i/dq_j            (i = 2, 3; j = phi, theta),

``DG = -2 diag(1/(df_i/drho_i)) N``, so ``N`` has the kernel of ``DG`` and

* the singular curve of the section is ``S = det N = 0`` (``det DG = 0``);
* a cusp is ``S = 0`` and ``C = (dS/dq)|_rho . k = 0`` with ``k = (-N_12, N_11)`` spanning
  ``ker DG`` (the chain-rule terms through ``rho`` vanish along the kernel), where no row of
  ``N`` vanishes.

Together with the leg constraints ``f_2 = f_3 = 0`` this is a square polynomial system in
``(cos phi, sin phi, cos theta, sin theta, rho2, rho3)``: the defining conditions. The second,
equivalent characterisation is the triple root of the DKP polynomial: ``P = P' = P'' = 0``,
``P''' != 0`` in ``t = tan(theta/2)``.

All cusps of a section (:func:`search_cusps`): the candidates come from the exact eliminant of
the section (:mod:`cuspidal.elimination`: one univariate polynomial whose exactly isolated real
roots contain the projections of all cusps), or, as an independent cross-check, from every cell
of a torus grid in which both closed-form functions ``S`` and ``C`` change sign. Each candidate
seeds a damped Newton method on the four defining equations, and every converged point is
certified (isolated: non-singular Jacobian of the system; a triple root of the DKP polynomial at
its ``theta``; no vanishing row of ``N``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from . import kinematics as kin
from .analytic import dkp_structure, four_mode_points, geometric_class
from .cache import derived
from .design import Design
from .dkp import dkp_polynomial, shift_polynomial, taylor_at
# the section's torus and its defining conditions live below every module that works on a section
# (cuspidal.torus); they are named here too, where a reader of the cusp search looks for them
from .torus import PHI, THETA, SectionConditions, branch_label, branches, section_conditions, section_map, \
    section_pose

__all__ = ["SectionConditions", "Cusp", "CuspSearch", "section_conditions", "find_cusps", "search_cusps", "branches",
           "section_map", "section_pose", "taylor_at", "triple_root_newton", "shift_matrix", "PHI", "THETA"]


@dataclass(frozen=True)
class Cusp:
    """A certified cusp point of a section.

    ``triple`` holds the normalised Taylor coefficients ``(P, P', P'', P''')`` of the DKP
    polynomial at the cusp's ``theta`` (in ``t' = tan((theta - theta_c)/2)``): the first three
    vanish, the fourth does not.
    """

    rho1: float
    rho2: float
    rho3: float
    x: float
    y: float
    theta: float
    phi: float
    branch: str
    residual: float
    jacobian_cond: float
    triple: tuple
    #: ``True`` when the cusp is the unique zero of the defining conditions in an interval box
    #: (:mod:`cuspidal.certify`); the grid cross-check's cusps are Newton-converged, not boxed.
    certified: bool = False
    #: half-widths of its box in ``(phi, theta)`` (radians) when certified
    box_radius: float = 0.0

    @property
    def rho(self) -> np.ndarray:
        return np.array([self.rho1, self.rho2, self.rho3])

    @property
    def X(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    def as_dict(self) -> dict:
        return {"rho2": self.rho2, "rho3": self.rho3, "x": self.x, "y": self.y,
                "theta_deg": float(np.degrees(self.theta)), "branch": self.branch, "certified": self.certified}

    def certificate(self) -> dict:
        d = asdict(self)
        return {"residual": d["residual"], "jacobian_cond": d["jacobian_cond"],
                "taylor_P_P1_P2_P3": list(d["triple"]), "certified": self.certified,
                "box_radius_rad": self.box_radius}


def _newton(cond: SectionConditions, v, rho1, p, weights, iterations=30, max_angle=0.05, units=None):
    """Damped Newton on the four defining equations, batched over seeds ``v`` ``(m, 4)``.

    Steps are capped (``max_angle`` rad in ``phi, theta``, the same relative change in the
    inputs) and backtracked on the weighted residual, so a seed converges to the cusp next to it
    rather than to a distant solution of the system. Returns the points and their residuals.
    """
    v = np.array(v, float)
    units = np.ones(4) if units is None else np.asarray(units, float)  # see unknown_units
    E = cond.system(v, rho1, p) / weights
    r = np.max(np.abs(E), -1)
    active = np.isfinite(r)
    it = 0
    for _ in range(iterations):
        if not np.any(active):
            break
        J = cond.jacobian(v[active], rho1, p) / weights[:, None]
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(J, E[active][..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.einsum("...ij,...j->...i", np.linalg.pinv(J), E[active])
        cap = np.maximum.reduce([np.max(np.abs(step[:, :2]), -1) / max_angle,
                                 np.max(np.abs(step[:, 2:]) / (units[2:] + np.abs(v[active, 2:])), -1) / max_angle,
                                 np.ones(len(step))])
        step = step / cap[:, None]
        idx = np.flatnonzero(active)
        lam = np.ones(len(idx))
        pending = np.ones(len(idx), bool)
        for _ in range(5):
            w = v[idx[pending]] - lam[pending, None] * step[pending]
            Ew = cond.system(w, rho1, p) / weights
            rw = np.max(np.abs(Ew), -1)
            good = np.isfinite(rw) & (rw <= (1 - 1e-4 * lam[pending]) * r[idx[pending]])
            sel = idx[pending][good]
            v[sel], E[sel], r[sel] = w[good], Ew[good], rw[good]
            done_small = np.max(np.abs(lam[pending][good, None] * step[pending][good]) / units, -1) < 1e-13
            active[sel[done_small]] = False
            pend_idx = np.flatnonzero(pending)
            pending[pend_idx[good]] = False
            lam[pending] *= 0.5
            if not np.any(pending):
                break
        active[idx[pending]] = False  # no descent: stop this seed where it is
        it += 1
        if it == 12:  # seeds still far from any solution after 12 steps lead nowhere useful
            active &= r < 1e-5
    # plain Newton steps to machine precision for the converged ones (the seed phase is damped)
    ok = np.flatnonzero(r < 1e-6)
    for _ in range(3):
        if len(ok) == 0:
            break
        J = cond.jacobian(v[ok], rho1, p) / weights[:, None]
        with np.errstate(all="ignore"):
            try:
                w = v[ok] - np.linalg.solve(J, E[ok][..., None])[..., 0]
            except np.linalg.LinAlgError:
                break
        Ew = cond.system(w, rho1, p) / weights
        rw = np.max(np.abs(Ew), -1)
        better = np.isfinite(rw) & (rw <= r[ok])
        v[ok[better]], E[ok[better]], r[ok[better]] = w[better], Ew[better], rw[better]
    return v, r


def _scale(design: Design, rho1: float) -> float:
    """The section's length scale (the design's size plus the constant input when it is a length):
    every tolerance on lengths below is relative to it, so the results do not depend on the units."""
    return float(design.size + (0.0 if design.kinds[0] == "RRR" else abs(rho1)))


def unknown_units(design: Design, scale: float) -> np.ndarray:
    """Units of the section's unknowns ``(phi, theta, rho2, rho3)``: angles 1, inputs ``scale``
    when they are lengths, 1 when they are RRR crank angles."""
    return np.array([1.0, 1.0] + [1.0 if design.kinds[i] == "RRR" else scale for i in (1, 2)])


@dataclass(frozen=True)
class CuspSearch:
    """All cusps of one section with how they were found.

    Attributes
    ----------
    cusps : list of Cusp
    method : str
        ``"elimination"`` (candidates from the exact eliminant, :mod:`cuspidal.elimination`) or
        ``"grid"`` (candidates from sign changes on a torus grid, an independent cross-check).
    candidates : int
        Seeds handed to Newton's method (all branches).
    rejected : dict
        Reason -> number of converged or unconverged candidates that were dropped (candidates that
        converged onto an already certified cusp are not counted).
    eliminant : Eliminant or None
        The exact elimination (method ``"elimination"``).
    """

    design: str
    rho1: float
    method: str
    cusps: list
    candidates: int
    rejected: dict
    eliminant: object = None
    #: whether the count is certified (every candidate accounted for), and why or why not
    certified: bool = False
    reason: str = ""
    certificate: dict | None = None
    four_mode: tuple = ()  # the section's four-mode points (analytic designs)

    def as_dict(self) -> dict:
        out = {"design": self.design, "rho1": self.rho1, "method": self.method, "cusps": len(self.cusps),
               "candidates": self.candidates, "rejected": dict(self.rejected), "certified": self.certified,
               "reason": self.reason}
        if self.certificate is not None:
            out["certificate"] = self.certificate
        if self.eliminant is not None:
            out["eliminant"] = self.eliminant.as_dict()
        return out


METHODS = ("elimination", "grid")


def find_cusps(design: Design, rho1: float, grid: int = 241, tol: float = 1e-9,
               method: str = "elimination") -> list[Cusp]:
    """All cusp points of the section ``rho1``: ``search_cusps(...).cusps``.

    Parameters
    ----------
    grid : int
        Samples per axis of the torus for ``method="grid"`` (ignored by ``"elimination"``).
    tol : float
        Residual bound (relative to the design's size squared) for a converged cusp.
    method : {"elimination", "grid"}
        Source of the Newton seeds, see :func:`search_cusps`.

    Returns
    -------
    list of Cusp
        Sorted by branch, then ``rho2``.
    """
    return search_cusps(design, rho1, grid=grid, tol=tol, method=method).cusps


def search_cusps(design: Design, rho1: float, grid: int = 241, tol: float = 1e-9,
                 method: str = "elimination") -> CuspSearch:
    """All cusp points of the section ``rho1``, with the record of the search.

    ``method="elimination"`` (default) takes its candidates from the exact eliminant of the
    section (:func:`cuspidal.elimination.eliminate`): every cusp projects to an exactly isolated
    real root of one univariate polynomial, so no cusp is missed and no sampling parameter
    enters. ``method="grid"`` seeds from the cells of a ``grid x grid`` torus sampling where both
    ``S`` and ``C`` change sign: complete only when the grid separates the cusps; it is kept as an
    independent cross-check. Both polish every candidate with the same damped Newton method on
    the four defining equations and certify it (branch read off the configuration; no serial
    singularity, zero-length leg or vanishing row of ``N``; isolated, i.e. a well-conditioned
    Jacobian; a triple root of the DKP polynomial with non-zero third derivative). Results are
    memoised per design content key and section (:func:`cuspidal.cache.derived`).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    what = ("cusp search", float(rho1), method, int(grid) if method == "grid" else 0, float(tol))
    hit = derived(design, what, lambda d: _search(d, float(rho1), grid, tol, method))
    # kept under the content key, which leaves out the labels: the record names this design
    return hit if hit.design == design.name else replace(hit, design=design.name)


def _grid_seeds(design, cond, rho1, grid):
    """``(phi, theta)`` seeds per branch from the sign changes of ``S`` and ``C`` on the torus."""
    p = design.param_value
    pad = 0.15  # the torus is sampled past its seam so no cusp sits on the sampling's edge
    ax = np.linspace(-np.pi - pad, np.pi + pad, grid)
    PH, TH = np.meshgrid(ax, ax)
    out = {}
    for br in branches(design):
        # clipped past a PRR leg's reach, so the curve is followed right up to the reach boundary
        # where two branches join (a seed there may converge on either; the branch is then read
        # off the converged configuration)
        r2, r3 = section_map(design, rho1, PH, TH, br, clip=True)
        S = cond.S_value(PH, TH, rho1, r2, r3, p)
        cells = _sign_change_cells(S)
        if not np.any(cells):
            continue
        # C only at the corners of the cells the singular curve passes through
        corner = np.pad(cells, ((0, 1), (0, 1))) | np.pad(cells, ((1, 0), (0, 1))) \
            | np.pad(cells, ((0, 1), (1, 0))) | np.pad(cells, ((1, 0), (1, 0)))
        C = np.full(S.shape, np.nan)
        C[corner] = cond.C_value(PH[corner], TH[corner], rho1, r2[corner], r3[corner], p)
        iy, ix = np.nonzero(cells & _sign_change_cells(C))
        if len(iy):
            out[br] = np.stack([0.5 * (ax[ix] + ax[ix + 1]), 0.5 * (ax[iy] + ax[iy + 1])], -1)
    return out


GRID_REASON = ("torus-grid seeds: complete only if the grid separates the cusps (a cross-check, not a "
               "certificate); each cusp Newton-converged, not boxed")


#: Half-angle charts the certified search tries, in quarter turns of (phi, theta), until one
#: certifies: the default, then charts where the crowded regions of sections far larger than the
#: design (phi, theta near 0 or pi) lie away from the chart's points at infinity.
CHARTS = ((0, 0), (0, 1), (1, 1), (1, 0))


def _search_certified(design, rho1) -> CuspSearch:
    """The elimination with the interval certificate (:func:`cuspidal.certify.certify_section`)."""
    # imported here, not above: they need python-flint (the 'cuspidal' extra), and the grid search
    # runs on the core install
    from .certify import certify_section
    from .elimination import eliminate, trig_system

    charts = list(CHARTS)
    if abs(rho1) > 20 * design.size:  # the solutions crowd near theta = pi: that chart first (speed only)
        charts.remove((0, 1))
        charts.insert(0, (0, 1))
    special, structure, four = [], None, []
    if geometric_class(design) is not None:  # an analytic class (exact geometry test, cheap)
        try:
            structure = dkp_structure(design)
        except Exception:  # noqa: BLE001 - irrational dimensions and the like: no structure to report
            structure = None
    if structure is not None and structure.analytic:
        four = four_mode_points(design, rho1)
        special = [(p_.phi, p_.theta, "four-mode point (four assembly modes meet; not a cusp)") for p_ in four]
    elim = eliminate(design, rho1, chart=charts[0])
    cert = certify_section(design, elim, trig_system(design), special)
    for chart in charts[1:]:
        if cert.certified:
            break
        # the solutions crowd near the chart's points at infinity (sections far larger than the
        # design): the same elimination in a chart turned by a quarter of a turn
        e2 = eliminate(design, rho1, chart=chart)
        c2 = certify_section(design, e2, trig_system(design), special)
        if c2.certified or sum(a.certified for a in c2.accounted) / max(1, len(c2.accounted)) > \
                sum(a.certified for a in cert.accounted) / max(1, len(cert.accounted)):
            elim, cert = e2, c2
    found = []
    for rec in cert.cusps:
        phi = float(np.angle(np.exp(1j * rec["phi"])))
        theta = float(np.angle(np.exp(1j * rec["theta"])))
        X = section_pose(design, rho1, phi, theta)
        rho = [rho1, 0.0, 0.0]
        for i in (1, 2):
            if design.kinds[i] == "PRR":
                rho[i] = float(rec["r"][f"r{i + 1}"]) * trig_system(design).scale[i]
            elif design.kinds[i] == "RRR":  # q = (kappa w + r w_perp)/|w|^2, rho its angle
                w = kin.platform_points(design, X)[i] - design.base[i]
                l1, L = design.crank[i], design.link[i]
                nw = float(w @ w)
                kappa = (nw + l1 * l1 - L * L) / (2 * l1)
                r = float(rec["r"][f"r{i + 1}"])
                if design.kinds[0] == "RRR":  # the generator is (1 + tan^2(rho1/2))^2 w_perp . q
                    r /= (1.0 + np.tan(rho1 / 2) ** 2) ** 2
                rho[i] = float(np.arctan2(kappa * w[1] + r * w[0], kappa * w[0] - r * w[1]))
            else:
                a, _ = kin.circles(design, np.array(rho))
                rho[i] = float(np.linalg.norm(kin.platform_points(design, X)[i] - design.base[i]))
        rho = np.array(rho)
        jik = kin.j_ikp(design, X, rho)
        br = [1] + [int(np.sign(jik[i])) if design.kinds[i] in ("PRR", "RRR") else 1 for i in (1, 2)]
        res, jc = float(rec["residual"]), float(rec["cond"])  # of the certified system, in its units
        tay = taylor_at(design, rho, theta)
        found.append(Cusp(float(rho1), float(rho[1]), float(rho[2]), float(X[0]), float(X[1]), theta, phi,
                          branch_label(design, br), res, jc, tuple(float(t) for t in tay), True,
                          float(rec["box"].radius[0])))
    found.sort(key=lambda c: (c.branch, c.rho2, c.rho3))
    rejected: dict = {}
    for a in cert.accounted:
        if a.outcome != "cusp":
            rejected[a.outcome] = rejected.get(a.outcome, 0) + 1
    certificate = cert.as_dict()
    if structure is not None and structure.analytic:
        certificate["analytic"] = structure.as_dict()
        certificate["four_mode_points"] = [p_.as_dict() for p_ in four]
    return CuspSearch(design.name, float(rho1), "elimination", found, len(cert.accounted), rejected, elim,
                      cert.certified, cert.reason, certificate, tuple(four))


#: Why designs with RRR legs are searched on the grid: the exact elimination is not done for them.
RRR_REASON = ("a design with RRR legs: the exact elimination is not done for them (with the crank's cosine and "
              "sine written on the unit circle the conditions of a 3-RRR grow to tens of thousands of terms, "
              "beyond the budget of a section), so its cusps come from the torus grid: " + "{grid}")


def _search(design, rho1, grid, tol, method) -> CuspSearch:
    if method == "elimination" and "RRR" in design.kinds:
        found = _search(design, rho1, grid, tol, "grid")
        return CuspSearch(found.design, found.rho1, "grid", found.cusps, found.candidates, found.rejected, None,
                          False, RRR_REASON.format(grid=GRID_REASON))
    if method == "elimination":
        return _search_certified(design, rho1)
    cond = section_conditions(design)
    p = design.param_value
    scale = _scale(design, rho1)
    elim = None
    if method == "grid":
        seeds = _grid_seeds(design, cond, rho1, grid)
    else:
        from .elimination import eliminate  # python-flint, see _search_certified

        elim = eliminate(design, rho1)
        pts = elim.seeds()
        seeds = {br: pts for br in branches(design)} if len(pts) else {}
    found: list[Cusp] = []
    rejected: dict = {}
    weights = scale ** np.array([2.0, 2.0, 4.0, 6.0])
    starts = []
    for br, g in seeds.items():  # every branch's starts in one batch (the branch enters only here)
        g2, g3 = section_map(design, rho1, g[:, 0], g[:, 1], br, clip=True)
        v0 = np.column_stack([g, g2, g3])
        starts.append(v0[np.all(np.isfinite(v0), -1)])
    v0 = np.concatenate(starts, 0) if starts else np.zeros((0, 4))
    n_cand = len(v0)
    if n_cand:
        V, res = _newton(cond, v0, rho1, p, weights, units=unknown_units(design, scale))
        for v, r in zip(V, res):
            if not np.isfinite(r) or r > tol:
                rejected["not converged"] = rejected.get("not converged", 0) + 1
                continue
            if any(_near_found(design, c, v, scale) for c in found):
                continue
            cusp, why = _certify(design, cond, rho1, v, float(r), scale)
            if cusp is None:
                rejected[why] = rejected.get(why, 0) + 1
            elif not any(_same(design, cusp, c, scale) for c in found):
                found.append(cusp)
    found.sort(key=lambda c: (c.branch, c.rho2, c.rho3))
    return CuspSearch(design.name, float(rho1), method, found, n_cand, rejected, elim, False, GRID_REASON)


def _sign_change_cells(Z: np.ndarray) -> np.ndarray:
    """Grid cells whose four corners are finite and not all of one sign, shape ``(n-1, m-1)``."""
    c = [Z[:-1, :-1], Z[1:, :-1], Z[:-1, 1:], Z[1:, 1:]]
    fin = np.all([np.isfinite(z) for z in c], 0)
    with np.errstate(invalid="ignore"):
        pos = np.any([z > 0 for z in c], 0)
        neg = np.any([z < 0 for z in c], 0)
    return fin & pos & neg


def _torus_dist(p1, t1, p2, t2) -> float:
    return max(abs(np.angle(np.exp(1j * (p1 - p2)))), abs(np.angle(np.exp(1j * (t1 - t2)))))


def _input_gap(design: Design, i: int, a: float, b: float) -> float:
    """``|a - b|`` for input ``i`` in its units: an RRR crank angle modulo a full turn (rho and
    rho + 2 pi are one configuration of the crank), divided by the section's scale otherwise."""
    if design.kinds[i] == "RRR":
        return abs(float(np.angle(np.exp(1j * (a - b)))))
    return abs(a - b)


def _same(design: Design, a: Cusp, b: Cusp, scale: float) -> bool:
    tol = [1e-6 if design.kinds[i] == "RRR" else 1e-6 * scale for i in (1, 2)]
    return (a.branch == b.branch and _input_gap(design, 1, a.rho2, b.rho2) < tol[0]
            and _input_gap(design, 2, a.rho3, b.rho3) < tol[1]
            and abs(np.angle(np.exp(1j * (a.theta - b.theta)))) < 1e-6)


def _near_found(design: Design, c: Cusp, v, scale: float) -> bool:
    units = unknown_units(design, scale)
    return (_torus_dist(c.phi, c.theta, v[0], v[1]) < 1e-7
            and _input_gap(design, 1, c.rho2, v[2]) / units[2] + _input_gap(design, 2, c.rho3, v[3]) / units[3]
            < 1e-7)


def wrap_inputs(design: Design, rho) -> np.ndarray:
    """``rho`` with every RRR crank angle taken in ``(-pi, pi]`` (lengths unchanged)."""
    rho = np.array(rho, float)
    ang = design.angle_inputs
    rho[..., ang] = np.angle(np.exp(1j * rho[..., ang]))
    return rho


def _certify(design, cond, rho1, v, res, scale):
    phi, theta = float(np.angle(np.exp(1j * v[0]))), float(np.angle(np.exp(1j * v[1])))
    v = np.array(v, float)
    v[2:] = wrap_inputs(design, [rho1, v[2], v[3]])[1:]
    X = section_pose(design, rho1, phi, theta)
    rho = np.array([rho1, v[2], v[3]])
    # the branch of the converged configuration (PRR working mode = sign of its J_IKP entry)
    jik = kin.j_ikp(design, X, rho)
    br = [1, 1, 1]
    for i in (1, 2):
        if design.kinds[i] in ("PRR", "RRR"):
            if abs(jik[i]) < 1e-9 * scale ** (1 if design.kinds[i] == "PRR" else 2):
                return None, f"serial singularity ({design.kinds[i]} reach boundary)"
            br[i] = int(np.sign(jik[i]))
        elif rho[i] <= 1e-9 * scale:
            return None, "zero or negative leg length"
    rows = cond.N_rows(v, rho1, design.param_value)
    if np.min(np.linalg.norm(rows, axis=-1)) < 1e-8 * scale**2:
        return None, "vanishing row of N"
    J = cond.jacobian(v, rho1, design.param_value) * unknown_units(design, scale)[None, :] \
        / (scale ** np.array([2.0, 2.0, 4.0, 6.0]))[:, None]  # unknowns and equations in the section's units
    jc = float(np.linalg.cond(J))
    if not np.isfinite(jc) or jc > 1e10:
        return None, "not isolated (singular Jacobian)"
    tay = taylor_at(design, rho, theta)
    if np.max(np.abs(tay[:3])) > 1e-6 or abs(tay[3]) < 1e-6:
        return None, "not a triple root of the DKP polynomial"
    return Cusp(float(rho1), float(v[2]), float(v[3]), float(X[0]), float(X[1]), theta, phi,
                branch_label(design, br), res, jc, tuple(float(x) for x in tay)), ""


def shift_matrix(n: int, theta0: float) -> np.ndarray:
    """The linear map of :func:`shift_polynomial` on coefficient vectors of length ``n``."""
    return np.stack([shift_polynomial(e, theta0) for e in np.eye(n)], -1)


def triple_root_newton(design: Design, rho1: float, rho23, theta, iterations: int = 200):
    """Solve ``P = P' = P'' = 0`` for ``(theta, rho2, rho3)`` from a start (the second route).

    Works on the DKP polynomial alone (no configuration, no section map), in
    ``t' = tan((theta - theta0)/2)`` with ``theta0`` the starting angle.

    Returns
    -------
    theta, rho2, rho3, residual
    """
    poly = dkp_polynomial(design)
    n = poly.degree + 1
    Msh = shift_matrix(n, theta)
    tp, r2, r3 = 0.0, float(rho23[0]), float(rho23[1])
    p = design.param_value
    res = np.inf
    for _ in range(iterations):
        rho = np.array([rho1, r2, r3])
        c = Msh @ poly.coeffs(rho, p)
        dc = poly.coeffs_drho23(rho, p) @ Msh.T  # (2, n)
        sc = np.max(np.abs(c))
        P = np.poly1d(c)
        ders = [P, P.deriv(1), P.deriv(2), P.deriv(3)]
        g = np.array([ders[k](tp) for k in range(3)]) / sc
        Jg = np.zeros((3, 3))
        for k in range(3):
            Jg[k, 0] = ders[k + 1](tp) / sc
            for m in range(2):
                Jg[k, 1 + m] = np.poly1d(dc[m]).deriv(k)(tp) / sc if k else np.poly1d(dc[m])(tp) / sc
        res = float(np.max(np.abs(g)))
        try:
            step = np.linalg.solve(Jg, g)
        except np.linalg.LinAlgError:
            break
        cap = max(abs(step[0]) / 0.02, max(abs(step[1]), abs(step[2])) / (0.02 * (1 + abs(r2) + abs(r3))), 1.0)
        step = step / cap  # damped: stay with the cusp the start is next to
        tp, r2, r3 = tp - step[0], r2 - step[1], r3 - step[2]
        if np.max(np.abs(step)) < 1e-14 * (1 + abs(r2) + abs(r3)):
            break
    th = float(np.angle(np.exp(1j * (theta + 2 * np.arctan(tp)))))
    c = shift_polynomial(poly.coeffs(np.array([rho1, r2, r3]), p), th)
    res = float(np.max(np.abs(c[::-1][:3] * [1, 1, 2])) / np.max(np.abs(c)))
    return th, r2, r3, res
