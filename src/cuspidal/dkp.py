"""Direct kinematics by symbolic elimination to one univariate polynomial.

With ``Z = B_1 - a_1``, ``d_i = a_i - a_1``, ``e_i = b_i - b_1`` and ``R_i = r_i^2``, the
differences ``f_i - f_1`` (i = 2, 3) are linear in ``Z``:

    2 Z . (R(theta) e_i - d_i) = R_i - R_1 - |e_i|^2 - |d_i|^2 + 2 d_i . R(theta) e_i.

Cramer's rule gives ``Z = (D_x, D_y) / D``; substituted in ``f_1 = |Z|^2 - R_1`` with
``t = tan(theta/2)`` this is ``D_x^2 + D_y^2 - R_1 D^2 = (1 + t^2) P(t)``, and ``P`` has degree 6
(the circular points ``t = +-i`` always solve the first form). Every real root of ``P`` with
``D != 0`` is an assembly mode. The coefficients of ``P`` are closed-form polynomials in the inputs
``rho`` and the design's dimensions (exact rationals, or expressions of a family parameter),
derived once per design with sympy and compiled with ``lambdify``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from . import kinematics as kin
from .design import Design

__all__ = ["DKPPolynomial", "DKPSolutions", "dkp_polynomial", "solve_dkp", "shift_polynomial"]

T = sp.Symbol("t", real=True)
RHO = sp.symbols("rho1 rho2 rho3", real=True)


def _circle_sym(design: Design, i: int):
    base, u = design.sym["base"][i], design.sym["u"][i]
    if design.kinds[i] == "RPR":
        return (base[0], base[1]), RHO[i] ** 2
    return (base[0] + RHO[i] * u[0], base[1] + RHO[i] * u[1]), design.sym["link"][i] ** 2


def _eliminate(design: Design) -> sp.Poly:
    """The degree-6 polynomial ``P(t; rho, p)`` of the design (sympy ``Poly`` in ``t``)."""
    c, s, w = 1 - T**2, 2 * T, 1 + T**2  # cos, sin times (1 + t^2)
    (a1x, a1y), R1 = _circle_sym(design, 0)
    b = design.sym["b"]
    rows, ks = [], []
    for i in (1, 2):
        (ax, ay), Ri = _circle_sym(design, i)
        dx, dy = ax - a1x, ay - a1y
        ex, ey = b[i][0] - b[0][0], b[i][1] - b[0][1]
        rx, ry = c * ex - s * ey, s * ex + c * ey
        rows.append((2 * (rx - dx * w), 2 * (ry - dy * w)))
        ks.append(-((ex**2 + ey**2 + dx**2 + dy**2 - Ri + R1) * w - 2 * (dx * rx + dy * ry)))
    D = sp.expand(rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0])
    Dx = sp.expand(ks[0] * rows[1][1] - ks[1] * rows[0][1])
    Dy = sp.expand(rows[0][0] * ks[1] - rows[1][0] * ks[0])
    Q = sp.Poly(sp.expand(Dx**2 + Dy**2 - R1 * D**2), T)
    P, rem = sp.div(Q, sp.Poly(1 + T**2, T))
    if not rem.is_zero:  # pragma: no cover - an identity of the elimination
        raise RuntimeError("elimination: (1 + t^2) does not divide the resultant form")
    return P


def _vectorize(exprs, args):
    fn = sp.lambdify(args, list(exprs), "numpy", cse=True)

    def f(*vals):
        out = fn(*vals)
        if all(np.ndim(o) == 0 for o in out):
            return np.array(out, float)
        return np.stack(np.broadcast_arrays(*[np.asarray(o, float) for o in out]), -1)

    return f


@dataclass(frozen=True)
class DKPPolynomial:
    """``P(t; rho, p)``: coefficient expressions (highest degree first) and compiled evaluators."""

    design_name: str
    exprs: tuple  # sympy coefficients, highest degree first, of length degree + 1
    param: sp.Symbol
    _coeffs: object
    _drho: object  # d coeffs / d(rho2, rho3): (..., 2, n)

    @property
    def degree(self) -> int:
        return len(self.exprs) - 1

    def coeffs(self, rho, p: float = 0.0) -> np.ndarray:
        """Numeric coefficients ``(..., degree + 1)``, highest first."""
        rho = np.asarray(rho, float)
        return self._coeffs(rho[..., 0], rho[..., 1], rho[..., 2], p)

    def coeffs_drho23(self, rho, p: float = 0.0) -> np.ndarray:
        """Derivatives of the coefficients with respect to ``rho2`` and ``rho3``, ``(..., 2, n)``."""
        rho = np.asarray(rho, float)
        out = self._drho(rho[..., 0], rho[..., 1], rho[..., 2], p)
        n = self.degree + 1
        return np.stack([out[..., :n], out[..., n:]], -2)

    def as_expr(self) -> sp.Expr:
        return sum(c * T ** (self.degree - k) for k, c in enumerate(self.exprs))


@lru_cache(maxsize=32)
def _dkp_polynomial_cached(key) -> DKPPolynomial:
    design = _KEYED[key]
    P = _eliminate(design)
    exprs = tuple(sp.expand(c) for c in P.all_coeffs())
    p = design.param_symbol
    args = (*RHO, p)
    d_exprs = [sp.diff(e, RHO[1]) for e in exprs] + [sp.diff(e, RHO[2]) for e in exprs]
    return DKPPolynomial(design.name, exprs, p, _vectorize(exprs, args), _vectorize(d_exprs, args))


_KEYED: dict = {}


def _key(design: Design):
    return (design.name, design.source, design.kinds, str(design.sym))


def dkp_polynomial(design: Design) -> DKPPolynomial:
    """The design's DKP polynomial (derived on first use, then cached per design/family)."""
    cached = design.__dict__.get("_dkp")
    if cached is None:
        key = _key(design)
        _KEYED[key] = design
        cached = _dkp_polynomial_cached(key)
        object.__setattr__(design, "_dkp", cached)
    return cached


def shift_polynomial(coeffs: np.ndarray, theta0: float) -> np.ndarray:
    """Re-express ``P(t)`` in ``t' = tan((theta - theta0)/2)`` (coefficients highest first).

    ``t = (t' + tau)/(1 - tau t')`` with ``tau = tan(theta0/2)``; the result is
    ``(1 - tau t')^n P(t)``, so a root ``theta = theta0`` becomes ``t' = 0``. Used to check
    multiplicities at any angle, including near ``theta = pi`` where ``t`` is unbounded.
    """
    c = np.asarray(coeffs, float)[::-1]  # lowest first
    n = len(c) - 1
    ct, st = np.cos(theta0 / 2), np.sin(theta0 / 2)
    # multiply through by cos^n(theta0/2) to stay bounded: t = (ct t' + st)/(ct - st t')
    num, den = [np.ones(1)], [np.ones(1)]  # powers 0..n of (st + ct t') and (ct - st t')
    for _ in range(n):
        num.append(np.convolve(num[-1], [st, ct]))
        den.append(np.convolve(den[-1], [ct, -st]))
    out = np.zeros(n + 1)
    for k, ck in enumerate(c):
        out += ck * np.convolve(num[k], den[n - k])
    return np.trim_zeros(out, "b")[::-1] if np.any(out) else np.zeros(1)


@dataclass(frozen=True)
class DKPSolutions:
    """The real assembly modes at one input ``rho``.

    Attributes
    ----------
    X : ndarray, shape (n, 3)
        Poses ``(x, y, theta)``, sorted by ``theta`` in ``(-pi, pi]``.
    det_j_dkp, det_j_ikp : ndarray, shape (n,)
    residual : ndarray, shape (n,)
        ``max |f_i|`` after Newton polish on the original constraints.
    """

    rho: np.ndarray
    X: np.ndarray
    det_j_dkp: np.ndarray
    det_j_ikp: np.ndarray
    residual: np.ndarray

    def __len__(self) -> int:
        return len(self.X)

    @property
    def modes(self) -> list[str]:
        """Label ``A<k><sign>``: rank ``k`` in ``theta`` and the sign (aspect) of ``det J_DKP``."""
        return [f"A{k + 1}{'+' if d > 0 else '-'}" for k, d in enumerate(self.det_j_dkp)]

    def as_dicts(self) -> list[dict]:
        return [
            {"x": float(x), "y": float(y), "theta_deg": float(np.degrees(th)),
             "det_j_dkp": float(dd), "det_j_ikp": float(di), "mode": m}
            for (x, y, th), dd, di, m in zip(self.X, self.det_j_dkp, self.det_j_ikp, self.modes)
        ]


def pose_from_theta(design: Design, rho, theta) -> np.ndarray:
    """``X(theta)`` from the two linear equations ``f_i - f_1 = 0`` (batched in ``theta``).

    With ``e_i = b_i - b_1``, ``d_i = a_i - a_1`` and ``Z = B_1 - a_1``, ``f_i - f_1 = 0`` reads
    ``2 (R e_i - d_i) . Z = -(|e_i|^2 + |d_i|^2 - r_i^2 + r_1^2 - 2 d_i . R e_i)`` (``i = 2, 3``),
    a 2 x 2 system solved by Cramer's rule; NaN where it is singular.
    """
    a, r = kin.circles(design, np.asarray(rho, float))
    return _pose(design, a, r, np.asarray(theta, float))


def _pose(design: Design, a, r, theta) -> np.ndarray:
    """:func:`pose_from_theta` given the legs' circles ``a`` (centres), ``r`` (radii)."""
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    e = design.b[1:] - design.b[0]
    d = a[1:] - a[0]
    rex, rey = c * e[:, 0] - s * e[:, 1], s * e[:, 0] + c * e[:, 1]  # (..., 2): R e_i
    m0, m1 = 2.0 * (rex - d[..., 0]), 2.0 * (rey - d[..., 1])
    k = -(np.sum(e**2, -1) + np.sum(d**2, -1) - r[..., 1:] ** 2 + r[..., :1] ** 2
          - 2.0 * (d[..., 0] * rex + d[..., 1] * rey))
    with np.errstate(divide="ignore", invalid="ignore"):
        det = m0[..., 0] * m1[..., 1] - m1[..., 0] * m0[..., 1]
        zx = (k[..., 0] * m1[..., 1] - m1[..., 0] * k[..., 1]) / det
        zy = (m0[..., 0] * k[..., 1] - k[..., 0] * m0[..., 1]) / det
    b0 = design.b[0]
    x = a[..., 0, 0] + zx - (c[..., 0] * b0[0] - s[..., 0] * b0[1])
    y = a[..., 0, 1] + zy - (s[..., 0] * b0[0] + c[..., 0] * b0[1])
    return np.stack([x, y, theta], -1)


def _real_thetas(c: np.ndarray) -> np.ndarray:
    """``theta = 2 atan t`` for the real roots ``t`` of ``P`` (coefficients highest first, scaled
    to ``max |c| = 1``), plus ``theta = pi`` when the leading coefficient has vanished (the root
    went to ``t = infinity``). One eigenvalue call on the companion matrix."""
    nz = np.flatnonzero(np.abs(c) > 1e-12)
    lead_lost = nz[0] > 0
    c = c[nz[0]:]
    n = len(c) - 1
    if n >= 1:
        A = np.eye(n, k=-1)
        A[0] = -c[1:] / c[0]
        roots = np.linalg.eigvals(A)
        real = roots.real[np.abs(roots.imag) <= 1e-6 * (1 + np.abs(roots))]
    else:
        real = np.zeros(0)
    th = 2 * np.arctan(real)
    return np.append(th, np.pi) if lead_lost else th


def solve_dkp(design: Design, rho, tol: float = 1e-8) -> DKPSolutions:
    """All real assembly modes at ``rho`` (one input vector).

    Real roots of ``P`` give ``theta``, the linear equations give ``(x, y)``, and Newton steps on
    the original constraints polish the pose. A root lost at ``t = infinity`` (``theta = pi``,
    where the leading coefficient vanishes) is recovered by testing ``theta = pi``.
    """
    rho = np.asarray(rho, float).reshape(3)
    c = dkp_polynomial(design).coeffs(rho, design.param_value)
    scale = np.max(np.abs(c))
    if not np.isfinite(scale) or scale == 0:
        return _empty(rho)
    thetas = _real_thetas(c / scale)
    if not len(thetas):
        return _empty(rho)
    a, r = kin.circles(design, rho)
    X = _pose(design, a, r, thetas)
    X = X[np.all(np.isfinite(X), -1)]
    size = 1.0 + np.max(np.abs(design.base)) + np.max(np.abs(design.b)) + np.max(np.abs(rho))
    X = kin.polish(design, X, rho, iterations=4, circles=(a, r))  # batched over the candidates
    X[:, 2] = np.angle(np.exp(1j * X[:, 2]))
    f, J = kin.residual_and_jacobian(design, X, rho, circles=(a, r))
    res = np.max(np.abs(f), -1, initial=0.0) / size**2
    ok = np.isfinite(res) & (res < tol)
    order = np.flatnonzero(ok)[np.argsort(X[ok, 2])]
    X, res, J = X[order], res[order], J[order]
    close = np.max(np.abs(X[:, None] - X[None]), -1) < 1e-7 * size  # a double root polished twice
    keep = ~np.any(np.tril(close, -1), 1)                            # is one mode
    X, res, J = X[keep], res[keep], J[keep]
    jikp = kin.j_ikp(design, X, rho, circles=(a, r))
    return DKPSolutions(rho, X, np.linalg.det(J), np.prod(jikp, -1), res)


def _empty(rho):
    z = np.zeros(0)
    return DKPSolutions(rho, np.zeros((0, 3)), z, z, z)
