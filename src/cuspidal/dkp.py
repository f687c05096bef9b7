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

import operator
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import sympy as sp

from . import kinematics as kin
from .cache import derived
from .design import Design, DesignError, exact_number

__all__ = ["DKPPolynomial", "DKPSolutions", "dkp_polynomial", "solve_dkp", "mode_counts", "real_thetas",
           "shift_polynomial", "taylor_at", "input_variables"]

T = sp.Symbol("t", real=True)
RHO = sp.symbols("rho1 rho2 rho3", real=True)


def _circle_sym(design: Design, i: int):
    """Centre and squared radius of leg ``i``'s circle, symbolic in its input ``RHO[i]``."""
    base, u = design.sym["base"][i], design.sym["u"][i]
    if design.kinds[i] == "RPR":
        return (base[0], base[1]), RHO[i] ** 2
    if design.kinds[i] == "RRR":
        l1 = design.sym["crank"][i]
        return (base[0] + l1 * sp.cos(RHO[i]), base[1] + l1 * sp.sin(RHO[i])), design.sym["link"][i] ** 2
    return (base[0] + RHO[i] * u[0], base[1] + RHO[i] * u[1]), design.sym["link"][i] ** 2


#: Cosine and sine of an RRR crank's angle: the polynomial variables of such an input.
TRIG = sp.symbols("c1 s1 c2 s2 c3 s3", real=True)


def input_variables(design: Design) -> tuple:
    """The polynomial variables of the inputs: ``rho_i`` for RPR and PRR legs, ``(cos, sin)`` of
    the crank angle (:data:`TRIG`) for RRR legs."""
    out = []
    for i in range(3):
        out += [TRIG[2 * i], TRIG[2 * i + 1]] if design.kinds[i] == "RRR" else [RHO[i]]
    return tuple(out)


def _trig_to_rho(design: Design) -> dict:
    return {TRIG[2 * i]: sp.cos(RHO[i]) for i in range(3) if design.kinds[i] == "RRR"} | \
        {TRIG[2 * i + 1]: sp.sin(RHO[i]) for i in range(3) if design.kinds[i] == "RRR"}


def _eliminate(design: Design, with_det: bool = False):
    """The degree-6 polynomial ``P(t; rho, p)`` of the design (sympy ``Poly`` in ``t``), and with
    ``with_det`` also the determinant ``D(t)`` of the linear system (times ``(1 + t^2)``).

    Computed in a polynomial ring over Q (sympy's sparse polynomials: much faster than expanding
    expressions) in ``t``, the inputs' variables (:func:`input_variables`) and the family
    parameter (whose rational functions are cleared of their denominators by the ring's fraction
    field); RRR inputs enter as ``(cos, sin)`` polynomially, written back as ``cos(rho_i)`` for the
    expressions."""
    from sympy.polys.polyerrors import CoercionFailed
    from sympy.polys.rings import ring

    gens = [T, *input_variables(design)]
    p = design.param_symbol
    dims = [e for key in ("base", "u", "b") for row in design.sym[key] for e in row] + list(design.sym["link"]) \
        + list(design.sym["crank"])
    if any(p in getattr(e, "free_symbols", ()) for e in dims):
        gens.append(p)
    domain = sp.QQ
    if any(getattr(e, "free_symbols", None) and sp.fraction(sp.together(e))[1].free_symbols for e in dims):
        domain = sp.QQ.frac_field(p)
        gens = gens[:-1]
    R, *G = ring(gens, domain)
    names = {g: G[k] for k, g in enumerate(gens)}

    def conv(e):
        e = sp.sympify(e)
        try:
            if not e.free_symbols:
                return R(domain.from_sympy(e))
            if domain != sp.QQ:  # an expression of the parameter alone: an element of the fraction field
                return R(domain.from_sympy(e))
            return R.from_expr(e)
        except (CoercionFailed, ValueError):
            raise DesignError(f"{design.name}: a dimension is {e}, not rational: the DKP polynomial's closed form "
                              "is derived over the rationals (give it as a decimal number or a fraction)") from None
    tt = names[T]
    c, s, w = 1 - tt**2, 2 * tt, 1 + tt**2  # cos, sin times (1 + t^2)

    def circle(i):
        base = [conv(v) for v in design.sym["base"][i]]
        if design.kinds[i] == "RPR":
            return base, names[RHO[i]] ** 2
        if design.kinds[i] == "RRR":
            l1 = conv(design.sym["crank"][i])
            return [base[0] + l1 * names[TRIG[2 * i]], base[1] + l1 * names[TRIG[2 * i + 1]]], \
                conv(design.sym["link"][i]) ** 2
        u = [conv(v) for v in design.sym["u"][i]]
        return [base[0] + names[RHO[i]] * u[0], base[1] + names[RHO[i]] * u[1]], conv(design.sym["link"][i]) ** 2
    (a1x, a1y), R1 = circle(0)
    b = [[conv(v) for v in row] for row in design.sym["b"]]
    rows, ks = [], []
    for i in (1, 2):
        (ax, ay), Ri = circle(i)
        dx, dy = ax - a1x, ay - a1y
        ex, ey = b[i][0] - b[0][0], b[i][1] - b[0][1]
        rx, ry = c * ex - s * ey, s * ex + c * ey
        rows.append((2 * (rx - dx * w), 2 * (ry - dy * w)))
        ks.append(-((ex**2 + ey**2 + dx**2 + dy**2 - Ri + R1) * w - 2 * (dx * rx + dy * ry)))
    D = rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0]
    Dx = ks[0] * rows[1][1] - ks[1] * rows[0][1]
    Dy = rows[0][0] * ks[1] - rows[1][0] * ks[0]
    Q = Dx**2 + Dy**2 - R1 * D**2
    P, rem = Q.div(1 + tt**2)
    if rem != 0:  # pragma: no cover - an identity of the elimination
        raise RuntimeError("elimination: (1 + t^2) does not divide the resultant form")
    back = _trig_to_rho(design)

    def to_poly(f):
        return sp.Poly(f.as_expr().xreplace(back), T)
    return (to_poly(P), to_poly(D)) if with_det else to_poly(P)


def _vectorize(exprs, args):
    fn = sp.lambdify(args, list(exprs), "numpy", cse=True)

    def f(*vals):
        out = fn(*vals)
        if all(np.ndim(o) == 0 for o in out):
            return np.array(out, float)
        return np.stack(np.broadcast_arrays(*[np.asarray(o, float) for o in out]), -1)

    return f


def _pmul(a, b):
    """Product of polynomials with coefficients on the last axis (lowest first), batched."""
    n = a.shape[-1] + b.shape[-1] - 1
    out = np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (n,), np.result_type(a, b))
    for i in range(a.shape[-1]):
        out[..., i:i + b.shape[-1]] += a[..., i:i + 1] * b
    return out


def _eliminate_circles(b, a, R, c, s_, w, mul):
    """The elimination of the module docstring, written once for any ring of polynomials in
    ``t``: ``D, D_x, D_y`` (degree 4) and ``Q = D_x^2 + D_y^2 - R_1 D^2`` (degree 8, divisible by
    ``1 + t^2``).

    ``b``: the platform points ``(3, 2)`` as scalars; ``a[i] = (a_ix, a_iy)`` and ``R[i]``: the legs'
    centres and squared radii, as coefficients (numbers, or batched arrays broadcasting against
    the polynomials); ``c, s_, w``: ``cos``, ``sin`` and ``1`` times ``1 + t^2`` as polynomials;
    ``mul``: the product of two polynomials (``+``, ``-`` and products with coefficients are the
    operators)."""
    rows, ks = [], []
    for i in (1, 2):
        dx, dy = a[i][0] - a[0][0], a[i][1] - a[0][1]
        ex, ey = b[i][0] - b[0][0], b[i][1] - b[0][1]
        rx, ry = c * ex - s_ * ey, s_ * ex + c * ey
        rows.append((2 * (rx - dx * w), 2 * (ry - dy * w)))
        kk = ex * ex + ey * ey + dx * dx + dy * dy - R[i] + R[0]
        ks.append(-(kk * w - 2 * (dx * rx + dy * ry)))
    D = mul(rows[0][0], rows[1][1]) - mul(rows[0][1], rows[1][0])
    Dx = mul(ks[0], rows[1][1]) - mul(ks[1], rows[0][1])
    Dy = mul(rows[0][0], ks[1]) - mul(rows[1][0], ks[0])
    return mul(Dx, Dx) + mul(Dy, Dy) - R[0] * mul(D, D), D


def coefficients_from_circles(b, a, R):
    """``P(t)`` and ``D(t)`` (lowest first, batched) for the platform ``b`` (3, 2) and the legs'
    circles: centres ``a`` (..., 3, 2), squared radii ``R`` (..., 3). The elimination of the
    module docstring done numerically (:func:`_eliminate_circles` on coefficient arrays): ``D``,
    ``D_x``, ``D_y`` of degree 4, ``P = (D_x^2 + D_y^2 - R_1 D^2)/(1 + t^2)`` of degree 6. Works for
    every leg type (the legs only supply circles)."""
    a = np.asarray(a)
    R = np.asarray(R)
    one = np.ones(a.shape[:-2] + (1,), dtype=a.dtype)
    c = np.array([1, 0, -1]) * one  # cos (1 + t^2)
    s_ = np.array([0, 2, 0]) * one  # sin (1 + t^2)
    w = np.array([1, 0, 1]) * one   # 1 + t^2
    centres = [(a[..., i, 0][..., None], a[..., i, 1][..., None]) for i in range(3)]
    Q, D = _eliminate_circles(b, centres, [R[..., i][..., None] for i in range(3)], c, s_, w, _pmul)
    P = np.zeros(Q.shape[:-1] + (7,), Q.dtype)
    rem = Q.copy()
    for k in range(8, 1, -1):  # synthetic division by t^2 + 1, highest first
        q = rem[..., k]
        P[..., k - 2] = q
        rem[..., k - 2] = rem[..., k - 2] - q
        rem[..., k] = rem[..., k] - q
    return P, D


@dataclass(frozen=True)
class DKPPolynomial:
    """``P(t; rho, p)`` of one design, degree 6 in ``t``.

    The coefficients at an input come from the legs' circles (:func:`coefficients_from_circles`:
    no symbolic work, every leg type alike); ``exprs`` (the coefficients as expressions of the
    inputs, for the exported conditions and the factorisation of analytic designs) are derived
    on first use."""

    design: Design = field(repr=False)

    @property
    def design_name(self) -> str:
        return self.design.name

    @property
    def param(self) -> sp.Symbol:
        return self.design.param_symbol

    @property
    def degree(self) -> int:
        return 6

    def coeffs(self, rho, p: float | None = None) -> np.ndarray:
        """Numeric coefficients ``(..., 7)``, highest first."""
        rho = np.asarray(rho, float)
        a, r = kin.circles(self.design, rho)
        P, _ = coefficients_from_circles(self.design.b, a, r**2)
        return P[..., ::-1]

    def det_coeffs(self, rho) -> np.ndarray:
        """Coefficients of ``D(t)`` (the linear system's determinant), highest first."""
        a, r = kin.circles(self.design, np.asarray(rho, float))
        return coefficients_from_circles(self.design.b, a, r**2)[1][..., ::-1]

    def coeffs_drho23(self, rho, p: float | None = None) -> np.ndarray:
        """Derivatives of the coefficients with respect to ``rho2`` and ``rho3``, ``(..., 2, 7)``
        (central differences of step ``1e-7`` relative: the triple-root check's Jacobian)."""
        rho = np.asarray(rho, float)
        out = []
        for i in (1, 2):
            h = 1e-7 * (1.0 + np.abs(rho[..., i]))
            e = np.zeros(3)
            e[i] = 1.0
            hp = h[..., None] * e
            out.append((self.coeffs(rho + hp) - self.coeffs(rho - hp)) / (2 * h[..., None]))
        return np.stack(out, -2)

    @property
    def exprs(self) -> tuple:
        """The coefficients as sympy expressions of the inputs (highest first), derived once."""
        return _symbolic(self.design)[0]

    @property
    def det_exprs(self) -> tuple:
        return _symbolic(self.design)[1]

    def as_expr(self) -> sp.Expr:
        return sum(c * T ** (self.degree - k) for k, c in enumerate(self.exprs))


def _symbolic(design: Design):
    """The coefficients of ``P`` and of the leg determinants' product as expressions of the inputs
    and the family parameter, derived once per family content key (:mod:`cuspidal.cache`)."""
    return derived(design, "dkp expressions", _derive_symbolic, scope="family")


def _derive_symbolic(design: Design):
    P, Dp = _eliminate(design, with_det=True)
    return tuple(sp.expand(c) for c in P.all_coeffs()), tuple(sp.expand(c) for c in Dp.all_coeffs())


def dkp_polynomial(design: Design) -> DKPPolynomial:
    """The design's DKP polynomial (a light object bound to the design; its symbolic coefficients
    are derived on first use and shared by designs of one content, members of a family too)."""
    return DKPPolynomial(design)


def taylor_at(design: Design, rho, theta) -> np.ndarray:
    """Normalised ``(P, P', P'', P''')`` at ``theta`` in ``t' = tan((theta' - theta)/2)``."""
    c = dkp_polynomial(design).coeffs(np.asarray(rho, float), design.param_value)
    cs = shift_polynomial(c, theta)
    cs = cs / np.max(np.abs(cs))
    low = cs[::-1][:4]
    return low * np.array([1.0, 1.0, 2.0, 6.0])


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
    #: whether the count is certified (the real roots of ``P`` at the exact rational inputs isolated
    #: exactly, each giving exactly one pose), and why or why not
    certified: bool = False
    reason: str = "floating-point roots of the companion matrix (not certified)"
    #: modes where several assembly modes coalesce (a multiple root of ``P``: rho on the singular locus)
    multiple: tuple = ()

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
    d = a[..., 1:, :] - a[..., :1, :]  # (..., 2, 2): batched over inputs too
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


def real_thetas(c, imag_tol: float = 1e-6) -> np.ndarray:
    """``theta = 2 atan t`` for the real roots ``t`` of ``P``, for many coefficient rows at once.

    Parameters
    ----------
    c : array_like, shape (N, 7)
        Coefficients of ``P``, highest first; each row is scaled to ``max |c| = 1`` here (a row
        that is not finite or all zero has no roots).
    imag_tol : float
        A root counts as real where ``|Im t| <= imag_tol (1 + |t|)``.

    Returns
    -------
    ndarray, shape (N, 7)
        The real roots' ``theta`` in the first columns (the companion matrix's eigenvalue order),
        ``theta = pi`` in the last where the leading coefficient vanished (below ``1e-12``: the
        root went to ``t = infinity``), NaN elsewhere. One eigenvalue call per number of vanished
        leading coefficients, on the batch of companion matrices.
    """
    c = np.asarray(c, float).reshape(-1, 7)
    scale = np.max(np.abs(c), -1)
    good = np.isfinite(scale) & (scale > 0)
    c = np.where(good[:, None], c / np.where(good, scale, 1.0)[:, None], 0.0)
    big = np.abs(c) > 1e-12
    first = np.where(big.any(-1), np.argmax(big, -1), 7)
    thetas = np.full(c.shape, np.nan)
    for k in np.unique(first[good]):  # k leading coefficients vanished
        rows = np.flatnonzero(good & (first == k))
        n = 6 - int(k)
        if n >= 1:
            A = np.zeros((len(rows), n, n))
            A[:, 1:, :-1] = np.eye(n - 1)
            A[:, 0, :] = -c[rows, k + 1:] / c[rows, k:k + 1]
            roots = np.linalg.eigvals(A)
            real = np.abs(roots.imag) <= imag_tol * (1 + np.abs(roots))
            thetas[rows, :n] = np.where(real, 2 * np.arctan(roots.real), np.nan)
        if k > 0:
            thetas[rows, 6] = np.pi
    return thetas


def _check_rho(rho) -> np.ndarray:
    try:
        r = np.asarray(rho, float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"rho must be three numbers, got {rho!r}") from None
    if not np.all(np.isfinite(r)):
        raise ValueError(f"rho must be finite, got {r.tolist()}")
    return r


def solve_dkp(design: Design, rho, tol: float = 1e-8, exact: bool = True) -> DKPSolutions:
    """All real assembly modes at ``rho`` (one input vector).

    With ``exact`` (default, needs python-flint): the inputs are read as exact rationals (their
    shortest decimals), the coefficients of ``P`` computed exactly and its real roots isolated
    exactly, so the count of modes is certified; each root gives ``theta``, the linear equations
    ``(x, y)`` and Newton steps on the original constraints polish the pose. A root at
    ``t = infinity`` (``theta = pi``, where the leading coefficient vanishes) is tested exactly. A
    root where the linear system is singular (``D = 0``: the pose is not fixed by ``theta``, as
    for some analytic designs) is solved as a line meeting a circle and the count is then not
    certified. Without ``exact`` (or python-flint) the roots come from the companion matrix in
    floating point (the figures' fast path).
    """
    rho = _check_rho(rho)
    if exact:
        from .optional import MissingExtra

        try:
            return _solve_exact(design, rho, tol)
        except MissingExtra:
            pass
    return _solve_float(design, rho, tol)


def _polished(design, rho, thetas, tol, extra=()):
    a, r = kin.circles(design, rho)
    X = _pose(design, a, r, np.asarray(thetas, float))
    X = X[np.all(np.isfinite(X), -1)]
    if len(extra):
        X = np.concatenate([X, np.asarray(extra, float).reshape(-1, 3)], 0)
    size = derived(design, "size", lambda d: d.size) + np.max(np.abs(rho))
    X = kin.polish(design, X, rho, iterations=4, circles=(a, r))  # batched over the candidates
    X[:, 2] = np.angle(np.exp(1j * X[:, 2]))
    f, J = kin.residual_and_jacobian(design, X, rho, circles=(a, r))
    res = np.max(np.abs(f), -1, initial=0.0) / size**2
    ok = np.isfinite(res) & (res < tol)
    order = np.flatnonzero(ok)[np.argsort(X[ok, 2])]
    X, res, J = X[order], res[order], J[order]
    close = np.max(np.abs(X[:, None] - X[None]) / [size, size, 1.0], -1) < 1e-7  # a double root polished twice
    keep = ~np.any(np.tril(close, -1), 1)                                          # is one mode
    X, res, J = X[keep], res[keep], J[keep]
    jikp = kin.j_ikp(design, X, rho, circles=(a, r))
    return X, np.linalg.det(J), np.prod(jikp, -1), res, int(np.sum(~ok))


def mode_counts(design: Design, rho, tol: float = 1e-8) -> np.ndarray:
    """How many real assembly modes each input has, all inputs at once.

    Parameters
    ----------
    rho : array_like, shape (..., 3)
        Inputs (the figures' grids, the points of a loop around a cusp).
    tol : float
        Residual bound of a polished pose, as :func:`solve_dkp`'s.

    Returns
    -------
    ndarray of int, shape (...)
        For every input, the number of modes of ``solve_dkp(design, rho_k, tol, exact=False)``
        (the floating-point path; not certified).

    Notes
    -----
    The same steps as that path, batched: the companion matrices' eigenvalues
    (:func:`real_thetas`, as that path takes them for one input), the poses, Newton steps on
    the constraints that stop per input once its steps are below ``1e-13`` of its largest
    coordinate, the residual test and the merging of a double root polished twice.
    """
    rho = np.asarray(rho, float)
    shape = rho.shape[:-1]
    R = rho.reshape(-1, 3)
    n_in = len(R)
    thetas = real_thetas(dkp_polynomial(design).coeffs(R))
    a, r = kin.circles(design, R)
    X = _pose(design, a[:, None], r[:, None], thetas)
    live = np.all(np.isfinite(X), -1)  # (n_in, 7): the candidates _polished keeps
    rows, cols = np.nonzero(live)
    Xl, Rl, al, rl = X[rows, cols], R[rows], a[rows], r[rows]
    act = np.ones(len(rows), bool)
    for _ in range(4):  # kin.polish, its stopping rule applied to each input's candidates
        m = np.flatnonzero(act)
        if not len(m):
            break
        f, J = kin.residual_and_jacobian(design, Xl[m], Rl[m], (al[m], rl[m]))
        step = _solve_per_input(J, f, rows[m])
        step = np.where(np.isfinite(step), step, 0.0)
        Xl[m] = Xl[m] - step
        big_step, big_x = np.zeros(n_in), np.zeros(n_in)
        np.maximum.at(big_step, rows[m], np.max(np.abs(step), -1))
        np.maximum.at(big_x, rows[m], np.max(np.abs(Xl[m]), -1))
        act[m] = ~(big_step < 1e-13 * (1.0 + big_x))[rows[m]]
    Xl[:, 2] = np.angle(np.exp(1j * Xl[:, 2]))
    f, _ = kin.residual_and_jacobian(design, Xl, Rl, (al, rl))
    size = derived(design, "size", lambda d: d.size) + np.max(np.abs(R), -1)
    res = np.max(np.abs(f), -1) / size[rows] ** 2
    ok = np.zeros((n_in, 7), bool)
    ok[rows, cols] = np.isfinite(res) & (res < tol)
    X = np.zeros((n_in, 7, 3))
    X[rows, cols] = Xl
    order = np.argsort(np.where(ok, X[..., 2], np.inf), -1, kind="stable")
    X, ok = np.take_along_axis(X, order[..., None], 1), np.take_along_axis(ok, order, 1)
    units = np.stack([size, size, np.ones_like(size)], -1)[:, None, None, :]
    close = np.max(np.abs(X[:, :, None] - X[:, None]) / units, -1) < 1e-7
    earlier = np.tril(close & ok[:, None, :], -1).any(-1)
    return np.sum(ok & ~earlier, -1).reshape(shape)


def _solve_per_input(J, f, rows):
    """``J^-1 f`` for candidates of several inputs (``rows``), as :func:`kinematics._solve` does
    for one input's candidates: where an input has an exactly singular ``J``, that input's
    candidates take the pseudo-inverse, the others the solve."""
    try:
        return np.linalg.solve(J, f[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.empty_like(f)
        for k in np.unique(rows):
            sel = rows == k
            out[sel] = kin._solve(J[sel], f[sel])
        return out


def _solve_float(design, rho, tol) -> DKPSolutions:
    thetas = real_thetas(dkp_polynomial(design).coeffs(rho))[0]
    thetas = thetas[np.isfinite(thetas)]
    if not len(thetas):
        return _empty(rho)
    X, dj, di, res, _ = _polished(design, rho, thetas, tol)
    return DKPSolutions(rho, X, dj, di, res)


_EXACT_GENS = ("r1", "r2", "r3", "c1", "s1", "c2", "s2", "c3", "s3", "p")


def _exact_inputs(design, rho):
    """The inputs as exact rationals: lengths as their shortest decimals, RRR crank angles through
    ``u = tan(rho/2)`` as the shortest decimal of its float (the input taken is ``2 atan u``, within
    a unit in the last place of ``rho``), with their exact cosines and sines."""
    from fractions import Fraction

    from .derive import prr_scale

    q, cs = [], {}
    for i, v in enumerate(rho):
        if design.kinds[i] == "RRR":
            u = Fraction(repr(float(np.tan(float(v) / 2))))
            cs[i] = ((1 - u * u) / (1 + u * u), 2 * u / (1 + u * u))
            q.append(Fraction(repr(float(v))))
        elif design.kinds[i] == "PRR":  # rho u = r (k u): r = rho / k as a decimal (the input taken is k r)
            k = float(prr_scale(design, i)[0])
            q.append(Fraction(repr(float(v))) if k == 1.0 else Fraction(repr(float(v) / k)))
        else:
            q.append(Fraction(repr(float(v))))
    q.append(Fraction(repr(float(design.param_value))))
    return q, cs


def exact_coefficients(design, q, cs, flint):
    """``P`` and ``D`` as exact ``fmpq_poly`` at the exact inputs (:func:`_exact_inputs`), from
    the exact circles (:func:`_eliminate_circles` in flint's polynomials over Q); ``None`` if a dimension is
    irrational."""
    try:
        a, r2, b = _exact_legs(design, q, cs)
    except ValueError:
        return None
    fq = lambda v: flint.fmpq(int(v.p), int(v.q))  # noqa: E731
    poly = flint.fmpq_poly
    w = poly([1, 0, 1])
    Q, D = _eliminate_circles([[fq(v) for v in row] for row in b], [[fq(v) for v in row] for row in a],
                              [fq(v) for v in r2], poly([1, 0, -1]), poly([0, 2]), w, operator.mul)
    P, rem = divmod(Q, w)
    if not rem.is_zero():  # an identity of the elimination: a failure is a defect, not an input
        raise ArithmeticError("D_x^2 + D_y^2 - R_1 D^2 is not divisible by 1 + t^2")
    return P, D


def _solve_exact(design, rho, tol) -> DKPSolutions:
    from fractions import Fraction

    from .optional import import_flint

    flint = import_flint()
    q, cs = _exact_inputs(design, rho)
    exact = exact_coefficients(design, q, cs, flint)
    if exact is None:
        sol = _solve_float(design, rho, tol)
        return DKPSolutions(sol.rho, sol.X, sol.det_j_dkp, sol.det_j_ikp, sol.residual, False,
                            "the design's dimensions are not rational: floating-point roots (not certified)")
    P, D = exact
    n = 6
    if P.is_zero():
        sol = _solve_float(design, rho, tol)
        return DKPSolutions(sol.rho, sol.X, sol.det_j_dkp, sol.det_j_ikp, sol.residual, False,
                            "P vanishes identically at this input (a continuum of poses)")
    extra = []
    old = flint.ctx.prec
    g = P.gcd(D) if not D.is_zero() else P
    # the roots are isolated exactly at any working precision, which only sets their accuracy:
    # 64 bits where they only give theta (a start for Newton), 128 where a root of P shared with
    # D is decided by the signs of balls (_line_circle_count)
    flint.ctx.prec = 128 if g.degree() > 0 else 64
    try:
        roots = [(r.real, m) for r, m in P.numer().complex_roots() if r.imag.is_zero()]
        bad = [r.real for r, _m in g.numer().complex_roots() if r.imag.is_zero()] if g.degree() > 0 else []
    finally:
        flint.ctx.prec = old
    thetas, degenerate, multiple, counted = [], [], [], 0
    for r, m in roots:
        th = 2 * np.arctan(float(r.mid()))
        if any(r.overlaps(b) for b in bad):
            k = _line_circle_count(design, q, r, flint, cs)
            if k is None:
                degenerate.append(th)
            else:  # k distinct poses share this theta; they coalesce only if fewer than the multiplicity
                counted += k
                extra += _poses_line_circle(design, rho, th)[:k]
                if 0 < k < m:
                    multiple.append((th, int(m)))
            continue
        thetas.append(th)
        if m > 1:
            multiple.append((th, int(m)))
    lost = n - P.degree()  # roots at t = infinity: theta = pi
    if lost > 0:
        extra_pose = _exact_pose_at_pi(design, q, flint, cs)
        if extra_pose is True:
            degenerate.append(np.pi)
        elif extra_pose is not None:
            extra.append(extra_pose)
        if lost > 1:
            multiple.append((np.pi, lost))
    for th in degenerate:
        extra += _poses_line_circle(design, rho, th)
    X, dj, di, res, failed = _polished(design, rho, thetas, tol, extra)
    expected = len(thetas) + counted + (1 if lost > 0 and extra_pose not in (None, True) else 0)
    if degenerate:
        cert, why = False, (f"{len(degenerate)} root(s) of P where the linear system is singular (D = 0): their poses "
                            "solved as a line meeting a circle in floating point")
    elif len(X) != expected or failed:
        cert, why = False, f"{expected} real roots of P isolated exactly but {len(X)} poses polished"
    else:
        cert = True
        why = (f"real roots of P at the exact rational input isolated exactly ({expected} modes"
               + ("; crank angles taken at 2 atan of the decimal of tan(rho/2)" if cs else "")
               + (f"; theta = pi tested exactly" if lost > 0 else "") + ")")
        if multiple:
            why += f"; on the singular locus: {sum(m for _, m in multiple)} modes coalesce into {len(multiple)}"
    return DKPSolutions(rho, X, dj, di, res, cert, why, tuple(multiple))


def _exact_dims(design):
    """The design's dimensions as sympy rationals at its parameter value (cached); ``None`` if
    one is irrational."""
    return derived(design, "exact dimensions", _derive_exact_dims)


def _derive_exact_dims(design):
    from .derive import prr_scale

    sub = {design.param_symbol: sp.Rational(repr(float(design.param_value)))}

    def ev(e):
        e = exact_number(e.xreplace(sub)) if getattr(e, "free_symbols", None) else exact_number(e)
        if not e.is_Rational:
            raise ValueError("irrational dimension")
        return e

    try:
        dims = {k: [[ev(v) for v in row] if isinstance(row, (list, tuple)) else ev(row) for row in design.sym[k]]
                for k in ("base", "link", "crank", "b")}
        dims["u"] = [[ev(v) for v in prr_scale(design, i)[1]] if design.kinds[i] == "PRR" else [0, 0]
                     for i in range(3)]  # k u: the inputs are r = rho / k
    except ValueError:
        return False
    return dims


def _exact_legs(design, q, cs):
    """Centres and squared radii of the legs' circles at the exact inputs (sympy rationals)."""
    dims = _exact_dims(design)
    if dims is False:
        raise ValueError("irrational dimension")
    R = lambda f: sp.Rational(f.numerator, f.denominator)  # noqa: E731
    a, r2 = [], []
    for i in range(3):
        base = dims["base"][i]
        if design.kinds[i] == "PRR":
            u = dims["u"][i]
            a.append([base[0] + R(q[i]) * u[0], base[1] + R(q[i]) * u[1]])
            r2.append(dims["link"][i] ** 2)
        elif design.kinds[i] == "RRR":
            l1 = dims["crank"][i]
            c, s_ = cs[i]
            a.append([base[0] + l1 * R(c), base[1] + l1 * R(s_)])
            r2.append(dims["link"][i] ** 2)
        else:
            a.append(list(base))
            r2.append(R(q[i]) ** 2)
    return a, r2, dims["b"]


def _line_circle_count(design, q, t, flint, cs=None):
    """Poses at a root ``t`` of ``P`` where the linear system is singular (``D(t) = 0``, hence also
    its Cramer numerators): the dependent equations' line meets leg 1's circle in 2, 1 or 0 points
    as ``R_1 - k^2/|m|^2`` is positive, zero or negative; decided with balls at 128 bits
    (``None`` if a sign cannot be decided or both rows vanish)."""
    import sympy as sp

    arb = flint.arb
    old = flint.ctx.prec
    flint.ctx.prec = 128
    try:
        try:
            a_, r2_, b_ = _exact_legs(design, q, cs or {})
        except ValueError:
            return None
        A = lambda e: arb(flint.fmpq(int(e.p), int(e.q)))  # noqa: E731
        a = [[A(v) for v in row] for row in a_]
        r2 = [A(v) for v in r2_]
        b = [[A(v) for v in row] for row in b_]
        c, s_ = (1 - t * t) / (1 + t * t), 2 * t / (1 + t * t)
        best = None
        for i in (1, 2):
            e = [b[i][0] - b[0][0], b[i][1] - b[0][1]]
            d = [a[i][0] - a[0][0], a[i][1] - a[0][1]]
            re = [c * e[0] - s_ * e[1], s_ * e[0] + c * e[1]]
            m = [2 * (re[0] - d[0]), 2 * (re[1] - d[1])]
            k = -((e[0] ** 2 + e[1] ** 2) + (d[0] ** 2 + d[1] ** 2) - r2[i] + r2[0] - 2 * (d[0] * re[0] + d[1] * re[1]))
            nm = m[0] * m[0] + m[1] * m[1]
            if nm > 0:
                best = (nm, k)
                break
        if best is None:
            return None
        h = r2[0] - best[1] * best[1] / best[0]
        if h > 0:
            return 2
        if h < 0:
            return 0
        return None
    finally:
        flint.ctx.prec = old


def _exact_pose_at_pi(design, q, flint, cs=None):
    """The pose with ``theta = pi`` if it solves the constraints exactly (``True``: the linear system
    is singular there; ``None``: no pose)."""
    import sympy as sp

    from fractions import Fraction

    try:
        a, r2, b = _exact_legs(design, q, cs or {})
    except ValueError:
        return None
    # theta = pi: R e = -e; rows 2 (R e_i - d_i) . Z = k_i
    M, k = [], []
    for i in (1, 2):
        e = [b[i][0] - b[0][0], b[i][1] - b[0][1]]
        d = [a[i][0] - a[0][0], a[i][1] - a[0][1]]
        re = [-e[0], -e[1]]
        M.append([2 * (re[0] - d[0]), 2 * (re[1] - d[1])])
        k.append(-((e[0] ** 2 + e[1] ** 2) + (d[0] ** 2 + d[1] ** 2) - r2[i] + r2[0] - 2 * (d[0] * re[0] + d[1] * re[1])))
    det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
    if det == 0:
        return True
    zx = (k[0] * M[1][1] - M[0][1] * k[1]) / det
    zy = (M[0][0] * k[1] - k[0] * M[1][0]) / det
    if sp.simplify(zx**2 + zy**2 - r2[0]) != 0:
        return None
    x = a[0][0] + zx + b[0][0]  # B1 = P + R(pi) b1 = P - b1
    y = a[0][1] + zy + b[0][1]
    _ = Fraction
    return [float(x), float(y), float(np.pi)]


def _poses_line_circle(design, rho, theta) -> list:
    """Poses at ``theta`` where the two linear equations are dependent: their common line meets the
    circle of leg 1 (floating point)."""
    a, r = kin.circles(design, rho)
    c, s_ = np.cos(theta), np.sin(theta)
    e = design.b[1:] - design.b[0]
    d = a[..., 1:, :] - a[..., :1, :]  # (..., 2, 2): batched over inputs too
    rex, rey = c * e[:, 0] - s_ * e[:, 1], s_ * e[:, 0] + c * e[:, 1]
    M = np.stack([2.0 * (rex - d[:, 0]), 2.0 * (rey - d[:, 1])], -1)
    k = -(np.sum(e**2, -1) + np.sum(d**2, -1) - r[1:] ** 2 + r[0] ** 2 - 2.0 * (d[:, 0] * rex + d[:, 1] * rey))
    row = int(np.argmax(np.linalg.norm(M, axis=-1)))
    m, kk = M[row], k[row]
    nm = np.linalg.norm(m)
    if nm == 0:
        return []
    n = m / nm
    foot = n * kk / nm
    h2 = r[0] ** 2 - foot @ foot
    if h2 < 0:
        return []
    t = np.array([-n[1], n[0]])
    out = []
    for sgn in ((1.0,) if h2 == 0 else (1.0, -1.0)):
        Z = foot + sgn * np.sqrt(h2) * t
        B1 = a[0] + Z
        P = B1 - np.array([c * design.b[0][0] - s_ * design.b[0][1], s_ * design.b[0][0] + c * design.b[0][1]])
        out.append([P[0], P[1], theta])
    return out


def _empty(rho):
    z = np.zeros(0)
    return DKPSolutions(rho, np.zeros((0, 3)), z, z, z)
