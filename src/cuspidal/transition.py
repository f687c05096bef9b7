"""Nonsingular assembly-mode changes: a closed loop in (rho2, rho3) around a cusp, tracked by continuation.

Near a cusp the section's singular curve has two branches meeting tangentially; between them (the
*wedge*) three assembly modes exist close to the cusp configuration, outside only one. Starting
inside the wedge on one of the two *outer* modes (first or last in ``theta`` among the three), one
turn around the cusp leaves the wedge across the fold where the other two merge, and re-enters it
across the other fold, ending on the other outer mode; ``det J_DKP`` keeps its sign all along.
A loop that encircles no cusp returns to its start.

The path is followed by predictor-corrector continuation on the leg constraints
``f(X, rho(s)) = 0``: an Euler predictor ``dX/ds = -J_DKP^-1 J_IKP drho/ds`` and Newton corrector
steps at fixed ``rho``, with step halving when the corrector does not converge or the pose jumps.
No DKP is re-solved along the path, so nothing is matched between solutions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kinematics as kin
from .design import Design
from .dkp import mode_counts, solve_dkp
from .section import Cusp, find_cusps
from .torus import section_map

__all__ = ["Path", "track", "circle_loop", "Transition", "plan_transition", "wedge_direction", "plan_loop",
           "NoTransition"]


@dataclass(frozen=True)
class Path:
    """A tracked path: parameter ``s``, inputs ``rho`` ``(n, 3)``, poses ``X`` ``(n, 3)``."""

    s: np.ndarray
    rho: np.ndarray
    X: np.ndarray
    det_j_dkp: np.ndarray
    det_j_ikp: np.ndarray
    completed: bool

    @property
    def min_abs_det_j_dkp(self) -> float:
        return float(np.min(np.abs(self.det_j_dkp)))

    @property
    def det_j_dkp_sign_constant(self) -> bool:
        return bool(np.all(np.sign(self.det_j_dkp) == np.sign(self.det_j_dkp[0])))

    @property
    def det_j_ikp_sign_constant(self) -> bool:
        return bool(np.all(np.sign(self.det_j_ikp) == np.sign(self.det_j_ikp[0])))


def track(design: Design, rho_of_s, drho_of_s, X0, h0: float = 2e-3, h_max: float = 1e-2,
          h_min: float = 1e-8, jump: float = 0.05) -> Path:
    """Follow the solution through ``X0`` at ``rho(0)`` along ``rho(s)``, ``s`` in [0, 1].

    Parameters
    ----------
    rho_of_s, drho_of_s : callable
        The input path and its derivative.
    jump : float
        Largest accepted change of the pose per step, relative to the design's size (guards the
        corrector against landing on another branch).
    """
    size = 1.0 + np.max(np.abs(design.base)) + np.max(np.abs(design.b)) + np.max(design.link)
    X = kin.polish(design, np.asarray(X0, float), rho_of_s(0.0), iterations=8)
    s, h = 0.0, h0
    out_s, out_rho, out_X = [0.0], [rho_of_s(0.0)], [X.copy()]
    completed = True
    while s < 1.0:
        h = min(h, 1.0 - s)
        rho0, rho1 = rho_of_s(s), rho_of_s(s + h)
        _, J = kin.residual_and_jacobian(design, X, rho0)
        jik = kin.j_ikp(design, X, rho0)
        dX = -np.linalg.solve(J, jik * drho_of_s(s))
        Y = X + h * dX
        ok = False
        for _ in range(8):
            f, J = kin.residual_and_jacobian(design, Y, rho1)
            try:
                step = np.linalg.solve(J, f)
            except np.linalg.LinAlgError:
                break
            Y = Y - step
            if np.max(np.abs(step)) < 1e-11 * size:
                ok = True
                break
        d0 = np.linalg.det(kin.residual_and_jacobian(design, X, rho0)[1])
        d1 = np.linalg.det(kin.residual_and_jacobian(design, Y, rho1)[1]) if ok else 0.0
        if ok and np.max(np.abs(Y - X) / [size, size, 1.0]) < jump and np.sign(d1) == np.sign(d0):
            s, X = s + h, Y
            out_s.append(s), out_rho.append(rho1), out_X.append(X.copy())
            h = min(h * 1.5, h_max)
        else:
            h *= 0.5
            if h < h_min:
                completed = False
                break
    rho = np.array(out_rho)
    Xs = np.array(out_X)
    return Path(np.array(out_s), rho, Xs, kin.det_j_dkp(design, Xs, rho), kin.det_j_ikp(design, Xs, rho),
                completed)


def circle_loop(rho1: float, centre, radius: float, start_dir, sense: int = 1):
    """``rho(s) = (rho1, centre + radius (cos 2 pi s v + sense sin 2 pi s v_perp))`` and its derivative."""
    c = np.asarray(centre, float)
    v = np.asarray(start_dir, float) / np.linalg.norm(start_dir)
    vp = sense * np.array([-v[1], v[0]])

    def rho(s):
        a = 2 * np.pi * s
        return np.concatenate([[rho1], c + radius * (np.cos(a) * v + np.sin(a) * vp)])

    def drho(s):
        a = 2 * np.pi * s
        return np.concatenate([[0.0], 2 * np.pi * radius * (-np.sin(a) * v + np.cos(a) * vp)])

    return rho, drho


def _dg(design: Design, cusp: Cusp, branch, h: float = 1e-6) -> np.ndarray:
    cols = []
    for dq in ((h, 0.0), (0.0, h)):
        p = section_map(design, cusp.rho1, cusp.phi + dq[0], cusp.theta + dq[1], branch)
        m = section_map(design, cusp.rho1, cusp.phi - dq[0], cusp.theta - dq[1], branch)
        diff = np.array(p) - np.array(m)
        ang = design.angle_inputs[1:]
        diff[ang] = np.angle(np.exp(1j * diff[ang]))  # an RRR crank angle across its seam at +-pi
        cols.append(diff / (2 * h))
    return np.stack(cols, -1)


def _branch_signs(cusp: Cusp):
    return (1,) + tuple(1 if c == "+" else -1 for c in cusp.branch)


def _near(sol, X_c, size, n=3):
    """Indices of the ``n`` solutions closest to the cusp configuration, sorted by ``theta``."""
    if len(sol) < n:
        return []
    dist = np.max(np.abs(sol.X - X_c) / [size, size, 1.0], -1)
    idx = np.argsort(dist)[:n]
    return sorted(idx, key=lambda i: sol.X[i, 2])


def wedge_direction(design: Design, cusp: Cusp, radius: float) -> np.ndarray:
    """Unit vector in (rho2, rho3) along the cusp's tangent, pointing into the three-mode wedge."""
    DG = _dg(design, cusp, _branch_signs(cusp))
    col = DG[:, np.argmax(np.linalg.norm(DG, axis=0))]
    v = col / np.linalg.norm(col)
    rho = np.array([[cusp.rho1, cusp.rho2 + sgn * radius * v[0], cusp.rho3 + sgn * radius * v[1]] for sgn in (1, -1)])
    counts = mode_counts(design, rho)
    return v if counts[0] >= counts[1] else -v


def _wedge_start(design: Design, cusp: Cusp, radius: float, v, samples: int = 240) -> np.ndarray:
    """Direction from the cusp to the middle of the loop's arc inside the wedge.

    The loop circle is sampled and the real modes counted; the arc of highest count nearest to the
    tangent direction ``v`` is the passage through the wedge, and its midpoint is the start.
    """
    ang0 = np.arctan2(v[1], v[0])
    a = ang0 + np.linspace(-np.pi, np.pi, samples, endpoint=False)
    counts = mode_counts(design, np.stack([np.full_like(a, cusp.rho1), cusp.rho2 + radius * np.cos(a),
                                           cusp.rho3 + radius * np.sin(a)], -1))
    k0 = samples // 2  # index of ang0
    target = counts[k0 - samples // 12:k0 + samples // 12 + 1].max()
    cand = np.flatnonzero(counts == target)
    k = cand[np.argmin(np.abs(cand - k0))]
    lo, hi = k, k
    while lo - 1 >= 0 and counts[lo - 1] == target:
        lo -= 1
    while hi + 1 < samples and counts[hi + 1] == target:
        hi += 1
    mid = a[(lo + hi) // 2] if (lo + hi) % 2 == 0 else 0.5 * (a[(lo + hi) // 2] + a[(lo + hi) // 2 + 1])
    return np.array([np.cos(mid), np.sin(mid)])


@dataclass(frozen=True)
class Transition:
    """The result of :func:`plan_transition`."""

    design: str
    cusp: Cusp
    radius: float
    sense: int
    start_rho: np.ndarray
    path: Path
    start_solution: dict
    end_solution: dict
    assembly_mode_changed: bool
    wedge_solutions: list = field(default_factory=list)
    #: what the loop goes around: "cusp" or "four-mode point"
    centre_kind: str = "cusp"

    def as_dict(self) -> dict:
        return {
            "design": self.design,
            "centre": self.centre_kind,
            "certified": False,
            "reason": ("the loop is followed by predictor-corrector continuation in floating point; det J_DKP's "
                       "sign is checked at the accepted steps, not between them"),
            "cusp": self.cusp.as_dict(),
            "rho1": self.cusp.rho1,
            "radius": self.radius,
            "sense": self.sense,
            "start_rho": self.start_rho.tolist(),
            "loop": self.path.rho[:, 1:].tolist(),
            "start_solution": self.start_solution,
            "end_solution": self.end_solution,
            "assembly_mode_changed": self.assembly_mode_changed,
            "min_abs_det_j_dkp": self.path.min_abs_det_j_dkp,
            "det_j_dkp_sign_constant": self.path.det_j_dkp_sign_constant,
            "det_j_ikp_sign_constant": self.path.det_j_ikp_sign_constant,
            "completed": self.path.completed,
            "wedge_solutions": self.wedge_solutions,
        }


def _label(design: Design, rho, X) -> dict:
    sol = solve_dkp(design, rho, exact=False)
    d = sol.as_dicts()
    k = int(np.argmin(np.max(np.abs(sol.X - X), -1))) if len(sol) else None
    out = {"x": float(X[0]), "y": float(X[1]), "theta_deg": float(np.degrees(X[2])),
           "det_j_dkp": float(kin.det_j_dkp(design, X, rho)), "det_j_ikp": float(kin.det_j_ikp(design, X, rho))}
    out["mode"] = d[k]["mode"] if k is not None else None
    return out


def plan_transition(design: Design, rho1: float, cusp_index: int, radius: float | None = None,
                    cusps: list[Cusp] | None = None) -> Transition:
    """Plan and track the loop around cusp ``cusp_index`` of the section ``rho1``.

    Parameters
    ----------
    radius : float, optional
        Loop radius in input units. Default: a quarter of the distance to the nearest other cusp of
        the section (at most 5 % of the cusp's input norm); halved until the loop changes mode.

    Raises
    ------
    IndexError
        If ``cusp_index`` is out of range.
    """
    cusps = find_cusps(design, rho1) if cusps is None else cusps
    if not 0 <= cusp_index < len(cusps):
        raise IndexError(f"cusp index {cusp_index} out of range: the section rho1={rho1} has {len(cusps)} cusp(s)")
    cusp = cusps[cusp_index]
    size = 1.0 + np.max(np.abs(design.base)) + np.max(np.abs(design.b)) + np.max(design.link)
    if radius is None:
        others = [np.hypot(c.rho2 - cusp.rho2, c.rho3 - cusp.rho3) for c in cusps if c is not cusp]
        others = [o for o in others if o > 1e-9]
        radius = min([0.25 * min(others)] if others else [0.05 * size])
        radius = min(radius, 0.05 * (abs(cusp.rho2) + abs(cusp.rho3)) + 1e-3 * size)
        shrink = 6
    else:
        shrink = 1
    best = None
    for _ in range(shrink):
        v = _wedge_start(design, cusp, radius, wedge_direction(design, cusp, radius))
        centre = np.array([cusp.rho2, cusp.rho3])
        start = np.concatenate([[rho1], centre + radius * v])
        sol = solve_dkp(design, start, exact=False)
        near = _near(sol, cusp.X, size)
        if len(near) == 3:
            wedge = [sol.as_dicts()[i] for i in near]
            for X0 in (sol.X[near[0]], sol.X[near[2]]):
                for sense in (1, -1):
                    rho_s, drho_s = circle_loop(rho1, centre, radius, v, sense)
                    path = track(design, rho_s, drho_s, X0)
                    end = path.X[-1]
                    changed = bool(np.max(np.abs(end - path.X[0]) / [size, size, 1.0]) > 1e-6)
                    t = Transition(design.name, cusp, float(radius), sense, start, path,
                                   _label(design, start, path.X[0]), _label(design, start, end), changed, wedge)
                    good = path.completed and changed and path.det_j_dkp_sign_constant
                    if good:
                        return t
                    if best is None or (path.completed and not best.path.completed):
                        best = t
        radius *= 0.5
    return best if best is not None else _failed(design, cusp, radius, rho1)


class NoTransition(RuntimeError):
    """No nonsingular loop exists around the point at the radii tried (the message says why)."""


def plan_loop(design: Design, rho1: float, centre, X_centre, radius: float | None = None, samples: int = 2000,
              kind: str = "four-mode point") -> Transition:
    """A closed loop in ``(rho2, rho3)`` around ``centre`` (a point where several assembly modes
    meet, ``X_centre`` their configuration), tracked by continuation from every mode near
    ``X_centre`` at the start, in both senses; the first loop that ends on another mode with
    ``det J_DKP`` of one sign is returned.

    The circle is sampled (``samples`` DKP solves): a start is taken in the arc with the most
    modes. If some arc of the circle has no real assembly mode at every radius tried, no loop
    around the point can be nonsingular (the mode would have to cease to exist); this is raised
    as :class:`NoTransition` with the counts met along the circle.
    """
    c = np.asarray(centre, float)
    size = design.size + abs(rho1)
    if radius is None:
        radius, shrink = 0.05 * (abs(c[0]) + abs(c[1])) + 1e-3 * size, 5
    else:
        shrink = 1
    Xc = np.asarray(X_centre, float)
    pseudo = Cusp(float(rho1), float(c[0]), float(c[1]), float(Xc[0]), float(Xc[1]), float(Xc[2]), 0.0, "+",
                  0.0, 0.0, (), False)
    seen = []
    for _ in range(shrink):
        ang = np.linspace(-np.pi, np.pi, samples, endpoint=False)
        counts = mode_counts(design, np.stack([np.full_like(ang, rho1), c[0] + radius * np.cos(ang),
                                               c[1] + radius * np.sin(ang)], -1))
        runs = _runs(counts)
        seen.append((radius, runs))
        if counts.min() == 0:
            radius *= 0.5
            continue
        k = int(np.argmax(counts))
        v = np.array([np.cos(ang[k]), np.sin(ang[k])])
        start = np.concatenate([[rho1], c + radius * v])
        sol = solve_dkp(design, start, exact=False)
        order = np.argsort(np.max(np.abs(sol.X - Xc) / [size, size, 1.0], -1))
        for i in order:
            for sense in (1, -1):
                rho_s, drho_s = circle_loop(rho1, c, radius, v, sense)
                path = track(design, rho_s, drho_s, sol.X[i])
                end = path.X[-1]
                changed = bool(np.max(np.abs(end - path.X[0]) / [size, size, 1.0]) > 1e-6)
                if path.completed and changed and path.det_j_dkp_sign_constant:
                    return Transition(design.name, pseudo, float(radius), sense, start, path,
                                      _label(design, start, path.X[0]), _label(design, start, end), True,
                                      sol.as_dicts(), kind)
        radius *= 0.5
    text = "; ".join(f"radius {r:.3g}: modes along the circle " + " -> ".join(f"{n} ({m})" for n, m in runs)
                     for r, runs in seen)
    if all(min(n for n, _ in runs) == 0 for _, runs in seen):
        raise NoTransition(f"no nonsingular loop around this {kind}: at every radius tried an arc of the circle has "
                           f"no real assembly mode, so every mode followed around it must reach a singularity ({text})")
    raise NoTransition(f"no loop around this {kind} changed assembly mode without a singularity ({text})")


def _runs(counts) -> list:
    """Run-length encoding of a cyclic sequence: ``[(value, length), ...]`` starting at a change."""
    counts = list(counts)
    if len(set(counts)) == 1:
        return [(int(counts[0]), len(counts))]
    k = next(i for i in range(len(counts)) if counts[i] != counts[i - 1])
    seq = counts[k:] + counts[:k]
    out = []
    for v in seq:
        if out and out[-1][0] == v:
            out[-1][1] += 1
        else:
            out.append([int(v), 1])
    return [tuple(r) for r in out]


def _failed(design, cusp, radius, rho1):
    raise RuntimeError(f"no three-mode wedge found around cusp at rho=({cusp.rho2:.6g}, {cusp.rho3:.6g})")
