"""Bootstrap particle filter for the non-Gaussian range posterior of straight tracts.

On a straight tract in formation the view angles carry almost no range information
(``det J_bar -> 0``, eq. 13), and the posterior of ``rho`` becomes skewed: a Gaussian filter
represents it by a mean and a variance, a particle filter by ``M`` weighted samples per
follower. Each step:

* prediction: every particle through the Euler model of Sec. III-E plus process noise drawn
  from ``process_inflation * Qd`` (the filter's own model, as the Gaussian filters use it);
* update: log-weights plus the log-likelihood of ``y = (psi, beta)`` (eq. 16) under ``R``, with
  wrapped residuals and the present components only;
* when the effective sample size ``1 / sum w^2`` falls below ``ess_threshold * M``:
  systematic resampling, then roughening (Gordon, Salmond & Smith 1993): each component gets
  Gaussian jitter of standard deviation ``K E M^(-1/3)``, ``E`` the spread of the particles in
  that component, at least six standard deviations of the last prediction's process noise (a
  cloud resampled onto a single particle would otherwise stay a point);
* the moments ``s, P`` handed downstream are the weighted mean (circular for the angles) and
  covariance (wrapped residuals); the NIS and the gate use the predicted moments.

Random numbers come from one generator per trial (the trial's estimator stream): the process
noise every step, the resampling uniforms and the roughening jitter at the steps where one of
the trial's blocks resamples, so a trial replays alone. The work is batched over all blocks
(trials x followers) and particles in compiled loops; the sines and cosines of the particles'
angles are computed once each time the particles move and serve the moments and the next
prediction.
"""

from __future__ import annotations

from typing import NamedTuple

import math

import numba as nb
from .. import jit as _jit  # noqa: F401 - the cache locator, before the decorators below
import numpy as np

from ..blocks import polar_rates
from ..geometry import wrap_angle
from ..vmath import wrap as _wrap1
from .base import ALL, Estimator, register
from .ekf import UpdateResult, gate_refusals, measurement_rows

__all__ = [
    "PF", "PFParams", "PFBelief", "systematic_resample", "effective_sample_size", "roughen",
    "normalize_log_weights", "weighted_moments",
]


class PFParams(NamedTuple):
    """Parameters of :class:`PF`.

    Attributes
    ----------
    particles : int
        Particles per follower ``M``.
    ess_threshold : float
        Resample when ESS / M falls below this.
    roughening : float
        Roughening constant ``K``.
    process_inflation : float
        The particles' process noise is this times the filter's ``Qd``.
    shrink : bool
        Draw the resampled particles towards their mean before roughening so that the jitter
        keeps the cloud's variance (:func:`roughen`).
    """

    particles: int = 400
    ess_threshold: float = 0.5
    roughening: float = 0.2
    process_inflation: float = 1.0
    shrink: bool = True


class PFBelief(NamedTuple):
    """Belief of :class:`PF`.

    Attributes
    ----------
    s, P : ndarray, shapes (..., 3), (..., 3, 3)
        Weighted moments.
    x : ndarray, shape (..., M, 3)
        Particles.
    logw : ndarray, shape (..., M)
        Normalised log-weights.
    rngs : list of np.random.Generator
        One per trial (per entry of the axes before the followers' axis), or one in all.
    spread : ndarray, shape (..., 3), or None
        Six standard deviations of the last prediction's process noise: the least spread
        roughening assumes.
    trig : ndarray, shape (..., M, 4), or None
        ``(cos psi, sin psi, cos beta, sin beta)`` of the particles, computed once when they
        move and used by the moments and the next prediction (``None``: not yet computed).
    """

    s: np.ndarray
    P: np.ndarray
    x: np.ndarray
    logw: np.ndarray
    rngs: list
    spread: np.ndarray | None = None
    trig: np.ndarray | None = None


def normalize_log_weights(logw):
    """Log-weights shifted so that the weights sum to 1 along the last axis."""
    mx = logw.max(axis=-1, keepdims=True)
    return logw - (mx + np.log(np.exp(logw - mx).sum(axis=-1, keepdims=True)))


def effective_sample_size(w):
    """``1 / sum w^2`` of normalised weights along the last axis."""
    return 1.0 / np.sum(w * w, axis=-1)


def systematic_resample(w, u):
    """Indices of systematic resampling.

    Parameters
    ----------
    w : ndarray, shape (..., M)
        Normalised weights.
    u : ndarray, shape (...)
        One uniform draw on [0, 1) per batch entry; the ``M`` positions are ``(u + j) / M``.

    Returns
    -------
    ndarray of int, shape (..., M)
        Particle ``i`` is selected between ``floor(M w_i)`` and ``ceil(M w_i)`` times.
    """
    w = np.asarray(w, dtype=float)
    M = w.shape[-1]
    batch = w.shape[:-1]
    B = int(np.prod(batch, dtype=int))
    cum = np.cumsum(w.reshape(B, M), axis=-1)
    cum[:, -1] = 1.0
    pos = (np.asarray(u, dtype=float).reshape(B, 1) + np.arange(M)) / M
    # one monotonic search over all batch entries: entry b lives in [b, b + 1)
    off = np.arange(B)[:, None]
    idx = np.searchsorted((cum + off).ravel(), (pos + off).ravel(), side="right").reshape(B, M)
    idx = np.minimum(idx - off * M, M - 1)
    return idx.reshape(batch + (M,))


def roughen(x, K, normals, min_spread=0.0, shrink=False, angles=()):
    """Roughening jitter of standard deviation ``K E M^(-1/n)`` per component (Gordon, Salmond &
    Smith 1993).

    ``E`` is the spread (max - min) of the component over the particles, at least
    ``min_spread`` (which keeps a cloud resampled onto one particle from collapsing); for the
    components listed in ``angles`` it is taken over residuals about the first particle,
    wrapped, so a cloud straddling +-pi is not taken as 2 pi wide. With ``shrink`` the
    particles are first drawn towards their mean by ``a = sqrt(1 - sd_jitter^2 / var)`` per
    component (Liu & West 2001), so that the jitter keeps the cloud's mean and variance
    instead of adding ``(K E)^2 M^(-2/n)`` at every resampling; ``a = 0`` when the jitter alone
    exceeds the variance. Angles are returned unwrapped.

    ``x`` (..., M, n) equally weighted (resampled) particles; ``normals`` standard normals of the
    same shape; ``min_spread`` broadcast against (..., 1, n).
    """
    M, n = x.shape[-2], x.shape[-1]
    ref = x[..., :1, :]
    r = x - ref
    if len(angles):
        r[..., list(angles)] = wrap_angle(r[..., list(angles)])
    E = np.maximum(r.max(axis=-2, keepdims=True) - r.min(axis=-2, keepdims=True), min_spread)
    sd = K * E * M ** (-1.0 / n)
    if not shrink:
        return ref + r + sd * normals
    mu = r.mean(axis=-2, keepdims=True)
    var = (r * r).mean(axis=-2, keepdims=True) - mu * mu
    a = np.sqrt(np.clip(1.0 - np.divide(sd * sd, var, out=np.full_like(var, np.inf), where=var > 0), 0.0, None))
    return ref + mu + a * (r - mu) + sd * normals


@nb.njit(cache=True, forceinline=True, fastmath=False)
def _set_trig(trig, b, m, psi, beta):
    trig[b, m, 0] = math.cos(psi)
    trig[b, m, 1] = math.sin(psi)
    trig[b, m, 2] = math.cos(beta)
    trig[b, m, 3] = math.sin(beta)


@nb.njit(cache=True, fastmath=False)
def _trig(x, trig):
    """``trig[b, m] = (cos psi, sin psi, cos beta, sin beta)`` of the particles ``x`` (B, M, 3)."""
    B, M = x.shape[0], x.shape[1]
    for b in range(B):
        for m in range(M):
            _set_trig(trig, b, m, x[b, m, 1], x[b, m, 2])


@nb.njit(cache=True, fastmath=False)
def _moments(x, trig, w, s, P):
    """Weighted mean (circular for the angles, from the cached ``trig``) and covariance
    (wrapped residuals) of the rows of ``x`` (B, M, 3) with weights ``w`` (B, M)."""
    B, M = w.shape
    for b in range(B):
        r0 = 0.0
        sn1 = cs1 = sn2 = cs2 = 0.0
        for m in range(M):
            wm = w[b, m]
            r0 += wm * x[b, m, 0]
            cs1 += wm * trig[b, m, 0]
            sn1 += wm * trig[b, m, 1]
            cs2 += wm * trig[b, m, 2]
            sn2 += wm * trig[b, m, 3]
        s[b, 0] = r0
        s[b, 1] = math.atan2(sn1, cs1)
        s[b, 2] = math.atan2(sn2, cs2)
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        for m in range(M):
            wm = w[b, m]
            e0 = x[b, m, 0] - r0
            e1 = _wrap1(x[b, m, 1] - s[b, 1])
            e2 = _wrap1(x[b, m, 2] - s[b, 2])
            c00 += wm * e0 * e0
            c01 += wm * e0 * e1
            c02 += wm * e0 * e2
            c11 += wm * e1 * e1
            c12 += wm * e1 * e2
            c22 += wm * e2 * e2
        P[b, 0, 0] = c00
        P[b, 0, 1] = P[b, 1, 0] = c01
        P[b, 0, 2] = P[b, 2, 0] = c02
        P[b, 1, 1] = c11
        P[b, 1, 2] = P[b, 2, 1] = c12
        P[b, 2, 2] = c22


@nb.njit(cache=True, fastmath=False)
def _propagate(x, trig, u, d, dt, L, n, out, out_trig):
    """Euler model of Sec. III-E (eq. 2) on every particle, plus ``L n``; angles wrapped.

    ``x``, ``n``, ``out`` (B, M, 3); ``trig`` (B, M, 4) the cached ``(cos psi, sin psi, cos beta,
    sin beta)`` of ``x`` (``gamma = beta + psi`` by the addition formulas), ``out_trig`` receives
    those of ``out``; ``u`` (B, 4) = (v_F, omega_F, v_L, omega_L); ``d`` (B,); ``L`` (B, 3, 3)
    (empty: no noise)."""
    B, M = x.shape[0], x.shape[1]
    noisy = L.shape[0] > 0
    for b in range(B):
        vf, wf, vl, wl = u[b, 0], u[b, 1], u[b, 2], u[b, 3]
        db = d[b]
        for m in range(M):
            rho, psi, beta = x[b, m, 0], x[b, m, 1], x[b, m, 2]
            cp, sp, cb, sb = trig[b, m, 0], trig[b, m, 1], trig[b, m, 2], trig[b, m, 3]
            cg = cb * cp - sb * sp
            sg = sb * cp + cb * sp
            r_dot, p_dot, q_dot = polar_rates(rho, vf, wf, vl, wl, db, cg, sg, cp, sp)
            r = rho + dt * r_dot
            p = psi + dt * p_dot
            q = beta + dt * q_dot
            if noisy:
                n0, n1, n2 = n[b, m, 0], n[b, m, 1], n[b, m, 2]
                r += L[b, 0, 0] * n0 + L[b, 0, 1] * n1 + L[b, 0, 2] * n2
                p += L[b, 1, 0] * n0 + L[b, 1, 1] * n1 + L[b, 1, 2] * n2
                q += L[b, 2, 0] * n0 + L[b, 2, 1] * n1 + L[b, 2, 2] * n2
            p = _wrap1(p)
            q = _wrap1(q)
            out[b, m, 0] = r
            out[b, m, 1] = p
            out[b, m, 2] = q
            _set_trig(out_trig, b, m, p, q)


@nb.njit(cache=True, forceinline=True, fastmath=False)
def _normalise_row(out_logw, w, ess, b, mx):
    """Normalise the log-weights of block ``b`` (their maximum ``mx``); weights and ESS."""
    M = out_logw.shape[1]
    tot = 0.0
    for m in range(M):
        tot += math.exp(out_logw[b, m] - mx)
    shift = mx + math.log(tot)
    sq = 0.0
    for m in range(M):
        lw = out_logw[b, m] - shift
        out_logw[b, m] = lw
        wm = math.exp(lw)
        w[b, m] = wm
        sq += wm * wm
    ess[b] = 1.0 / sq


@nb.njit(cache=True, fastmath=False)
def _reweight(x, logw, y, Rinv, out_logw, w, ess):
    """Log-weights plus the log-likelihood of ``y`` (eq. 16), normalised; weights and ESS.

    ``x`` (B, M, 3), ``logw`` (B, M); ``y`` (B, 2) with missing or refused components zero and
    ``Rinv`` (B, 2, 2) the inverse of ``R`` with their rows and columns zero; writes the
    normalised log-weights ``out_logw``, the weights ``w`` (B, M) and ``ess`` (B,)."""
    B, M = logw.shape
    for b in range(B):
        i00, i01, i10, i11 = Rinv[b, 0, 0], Rinv[b, 0, 1], Rinv[b, 1, 0], Rinv[b, 1, 1]
        y0, y1 = y[b, 0], y[b, 1]
        mx = -np.inf
        for m in range(M):
            r0 = _wrap1(y0 - x[b, m, 1])
            r1 = _wrap1(y1 - x[b, m, 2])
            lw = logw[b, m] - 0.5 * (r0 * (i00 * r0 + i01 * r1) + r1 * (i10 * r0 + i11 * r1))
            out_logw[b, m] = lw
            if lw > mx:
                mx = lw
        _normalise_row(out_logw, w, ess, b, mx)


@nb.njit(cache=True, fastmath=False)
def _reweight_rows(x, logw, y, Rinv, C, out_logw, w, ess):
    """:func:`_reweight` for a linear measurement ``y = C s`` (mod ``2 pi``) with its own rows.

    ``C`` (B, 2, 3) per block; the rest as in :func:`_reweight`."""
    B, M = logw.shape
    for b in range(B):
        i00, i01, i10, i11 = Rinv[b, 0, 0], Rinv[b, 0, 1], Rinv[b, 1, 0], Rinv[b, 1, 1]
        c01, c02, c11, c12 = C[b, 0, 1], C[b, 0, 2], C[b, 1, 1], C[b, 1, 2]
        y0, y1 = y[b, 0], y[b, 1]
        mx = -np.inf
        for m in range(M):
            r0 = _wrap1(y0 - (c01 * x[b, m, 1] + c02 * x[b, m, 2]))
            r1 = _wrap1(y1 - (c11 * x[b, m, 1] + c12 * x[b, m, 2]))
            lw = logw[b, m] - 0.5 * (r0 * (i00 * r0 + i01 * r1) + r1 * (i10 * r0 + i11 * r1))
            out_logw[b, m] = lw
            if lw > mx:
                mx = lw
        _normalise_row(out_logw, w, ess, b, mx)


@nb.njit(cache=True, fastmath=False)
def _resample_rows(x, w, u, rows, jitter, K, floor, shrink, out, out_trig):
    """Systematic resampling (:func:`systematic_resample`) and roughening (:func:`roughen`) of
    the blocks ``rows`` of ``x`` (B, M, 3) into ``out``, with the trigonometry of the new
    particles into ``out_trig`` (B, M, 4).

    ``w`` (B, M) normalised weights; ``u`` (R,) one uniform per resampled block; ``jitter``
    (R, M, 3) standard normals (empty: no roughening); ``K`` the roughening constant;
    ``floor`` (R, 3) the least spread per component; ``shrink`` as in :func:`roughen`. The merge below selects the same
    particles as ``searchsorted(cumsum(w), (u + j) / M, side="right")``.
    """
    M = x.shape[1]
    rough = jitter.shape[0] > 0
    scale = K * M ** (-1.0 / 3.0)
    for r in range(rows.shape[0]):
        b = rows[r]
        i = 0
        c = w[b, 0]
        for j in range(M):
            pos = (u[r] + j) / M
            while i < M - 1 and c <= pos:
                i += 1
                c += w[b, i]
            out[b, j, 0] = x[b, i, 0]
            out[b, j, 1] = x[b, i, 1]
            out[b, j, 2] = x[b, i, 2]
        if rough:
            for k in range(3):
                ref = out[b, 0, k]
                lo = hi = tot = tot2 = 0.0
                for j in range(M):
                    v = out[b, j, k] - ref
                    if k > 0:
                        v = _wrap1(v)
                    if v < lo:
                        lo = v
                    elif v > hi:
                        hi = v
                    tot += v
                    tot2 += v * v
                E = hi - lo
                if E < floor[r, k]:
                    E = floor[r, k]
                sd = scale * E
                mu = tot / M
                a = 1.0
                if shrink:
                    var = tot2 / M - mu * mu
                    a = math.sqrt(max(1.0 - sd * sd / var, 0.0)) if var > 0.0 else 0.0
                for j in range(M):
                    v = out[b, j, k] - ref
                    if k > 0:
                        v = _wrap1(v)
                    out[b, j, k] = ref + mu + a * (v - mu) + sd * jitter[r, j, k]
        for j in range(M):
            p = _wrap1(out[b, j, 1])
            q = _wrap1(out[b, j, 2])
            out[b, j, 1] = p
            out[b, j, 2] = q
            _set_trig(out_trig, b, j, p, q)


def _rows(a, tail):
    """``a`` as a contiguous float array of shape (B,) + tail."""
    return np.ascontiguousarray(a, dtype=float).reshape((-1,) + tail)


def weighted_moments(x, w, trig=None):
    """Mean (circular for components 1, 2) and covariance (wrapped residuals) of particles
    ``x`` (..., M, 3) with normalised weights ``w`` (..., M); ``trig`` (..., M, 4) the
    particles' ``(cos psi, sin psi, cos beta, sin beta)`` if already known."""
    batch = x.shape[:-2]
    M = x.shape[-2]
    xb = _rows(x, (M, 3))
    wb = _rows(w, (M,))
    if trig is None:
        tb = np.empty(xb.shape[:2] + (4,))
        _trig(xb, tb)
    else:
        tb = _rows(trig, (M, 4))
    s = np.empty((xb.shape[0], 3))
    P = np.empty((xb.shape[0], 3, 3))
    _moments(xb, tb, wb, s, P)
    return s.reshape(batch + (3,)), P.reshape(batch + (3, 3))


def _trig_of(belief):
    """The belief's cached particle trigonometry as (B, M, 4), computed if absent."""
    M = belief.x.shape[-2]
    if belief.trig is not None:
        return _rows(belief.trig, (M, 4))
    xb = _rows(belief.x, (M, 3))
    trig = np.empty(xb.shape[:2] + (4,))
    _trig(xb, trig)
    return trig


def _trial_rows(rngs, B, trial_axes):
    """``(generator, first row, last row)`` of each trial among the ``B`` flattened blocks."""
    if trial_axes == 0:
        return [(rngs[0], 0, B)]
    if B % len(rngs):
        raise ValueError(f"the particle filter has {len(rngs)} generators for {B} blocks")
    per = B // len(rngs)
    return [(g, i * per, (i + 1) * per) for i, g in enumerate(rngs)]


def _normals(rngs, shape, trial_axes):
    """Standard normals of ``shape``, the first ``trial_axes`` axes (flattened) drawn by
    ``rngs`` one entry each."""
    if trial_axes == 0:
        return rngs[0].standard_normal(shape)
    n = int(np.prod(shape[:trial_axes], dtype=int))
    if len(rngs) != n:
        raise ValueError(f"the particle filter has {len(rngs)} generators for {n} trials")
    out = np.empty((n,) + tuple(shape[trial_axes:]))
    for g, o in zip(rngs, out):
        g.standard_normal(out=o)
    return out.reshape(shape)


@register
class PF(Estimator):
    """Bootstrap particle filter; see the module docstring."""

    kind = "pf"
    Params = PFParams
    capabilities = ALL
    stochastic = True

    @classmethod
    def from_config(cls, cfg):
        c = cfg.pf
        return cls(PFParams(particles=c.particles, ess_threshold=c.ess_threshold,
                            roughening=c.roughening, process_inflation=c.process_inflation,
                            shrink=c.shrink))

    @staticmethod
    def _trial_axes(s):
        # s is (..., q, 3): the axes before the followers' are trials
        return max(0, np.ndim(s) - 2)

    def init(self, s, P, rngs=None):
        s = np.array(s, dtype=float)
        P = np.array(P, dtype=float)
        if rngs is None:
            ta = self._trial_axes(s)
            n = int(np.prod(s.shape[:ta], dtype=int)) if ta else 1
            rngs = [np.random.default_rng(np.random.SeedSequence(0, spawn_key=(i,))) for i in range(n)]
        M = self.params.particles
        ta = self._trial_axes(s)
        L = np.linalg.cholesky(P)
        n = _normals(rngs, s.shape[:-1] + (M, 3), ta)
        x = s[..., None, :] + (L[..., None, :, :] @ n[..., None])[..., 0]
        return self.init_particles(x, rngs)

    def init_particles(self, x, rngs):
        """Belief of the particles ``x`` (..., M, 3), equally weighted; ``rngs`` as in :meth:`init`."""
        x = np.array(x, dtype=float)
        M = x.shape[-2]
        x[..., 1:] = wrap_angle(x[..., 1:])
        logw = np.full(x.shape[:-1], -np.log(M))
        trig = np.empty(x.shape[:-1] + (4,))
        # every run of the filter starts here and calls these three
        _jit.compile_note("the particle filter", _jit.COMPILE_TIMES["particle-filter"],
                          (_trig, _moments, _propagate))
        _trig(_rows(x, (M, 3)), trig.reshape((-1, M, 4)))
        m, Pm = weighted_moments(x, np.exp(logw), trig)
        return PFBelief(m, Pm, x, logw, rngs, None, trig)

    def init_mixture(self, priors, rngs=None):
        """The particles of each prior (:meth:`SightingPrior.sample`), one hypothesis each."""
        if rngs is None:
            rngs = [np.random.default_rng(np.random.SeedSequence(0, spawn_key=(i,))) for i in range(len(priors))]
        x = np.stack([p.sample(self.params.particles, g) for p, g in zip(priors, rngs)])[:, None]
        return self.init_particles(x, list(rngs)), np.zeros((len(priors), 1))

    def predict(self, belief, u_f, u_l, d, dt, Qd):
        x = belief.x
        batch, M = x.shape[:-2], x.shape[-2]
        u = np.concatenate(np.broadcast_arrays(np.asarray(u_f, dtype=float), np.asarray(u_l, dtype=float)), axis=-1)
        u = _rows(np.broadcast_to(u, batch + (4,)), (4,))
        db = _rows(np.broadcast_to(np.asarray(d, dtype=float), batch), ())
        Q = self.params.process_inflation * np.asarray(Qd, dtype=float)
        xb = _rows(x, (M, 3))
        if np.any(Q):
            L = _rows(np.broadcast_to(np.linalg.cholesky(Q), batch + (3, 3)), (3, 3))
            n = _normals(belief.rngs, x.shape, self._trial_axes(belief.s)).reshape(xb.shape)
        else:
            L, n = np.zeros((0, 3, 3)), xb
        out = np.empty_like(xb)
        trig = np.empty(xb.shape[:2] + (4,))
        _propagate(xb, _trig_of(belief), u, db, float(dt), L, n, out, trig)
        xf = out.reshape(x.shape)
        trig = trig.reshape(x.shape[:-1] + (4,))
        s, P = weighted_moments(xf, np.exp(belief.logw), trig)
        spread = 6.0 * np.sqrt(np.diagonal(np.broadcast_to(Q, batch + (3, 3)), axis1=-2, axis2=-1))
        return belief._replace(s=s, P=P, x=xf, spread=spread, trig=trig)

    def update(self, belief, y, R, gate=None, force=None, C=None):
        s, P, x = belief.s, belief.P, belief.x
        batch, M = x.shape[:-2], x.shape[-2]
        y = np.asarray(y, dtype=float)
        used = ~np.isnan(y)
        m = used.astype(float)
        R = np.asarray(R, dtype=float)
        mm = m[..., :, None] * m[..., None, :]
        eye_missing = np.eye(2) * (1.0 - m[..., :, None]) * (1.0 - m[..., None, :])
        R_eff = R * mm + eye_missing
        R_inv = np.linalg.inv(R_eff) * mm
        # NIS on the predicted moments, as for the Gaussian filters
        rows = measurement_rows(C, batch)
        Cm = rows * m[..., :, None]
        S = Cm @ P @ np.swapaxes(Cm, -1, -2) + R_eff
        predicted = s[..., 1:3] if C is None else (rows @ s[..., :, None])[..., 0]
        nu = wrap_angle(np.where(used, y, 0.0) - predicted) * m
        nis = (nu[..., None, :] @ np.linalg.inv(S) @ nu[..., :, None])[..., 0, 0]
        rejected = gate_refusals(nis, used, gate, force)
        used = used & ~rejected[..., None]
        R_inv = R_inv * (~rejected)[..., None, None]
        B = int(np.prod(batch, dtype=int))
        logw, w, ess = np.empty((B, M)), np.empty((B, M)), np.empty(B)
        args = (_rows(x, (M, 3)), _rows(belief.logw, (M,)),
                _rows(np.broadcast_to(np.where(used, y, 0.0), batch + (2,)), (2,)),
                _rows(np.broadcast_to(R_inv, batch + (2, 2)), (2, 2)))
        if C is None:
            _reweight(*args, logw, w, ess)
        else:
            _reweight_rows(*args, _rows(np.broadcast_to(rows, batch + (2, 3)), (2, 3)), logw, w, ess)
        low = ess < self.params.ess_threshold * M
        xb, trig = _rows(x, (M, 3)), _trig_of(belief)
        if low.any():
            xb, trig = self._resample(belief, xb, trig, w, low)
            logw[low] = -np.log(M)
            w[low] = 1.0 / M
        s_post = np.empty((B, 3))
        P_post = np.empty((B, 3, 3))
        _moments(xb, trig, w, s_post, P_post)
        s_post, P_post = s_post.reshape(batch + (3,)), P_post.reshape(batch + (3, 3))
        upd = UpdateResult(s=s_post, P=P_post, innovation=nu, S=S, nis=nis, used=used, rejected=rejected)
        return PFBelief(s_post, P_post, xb.reshape(x.shape), logw.reshape(batch + (M,)), belief.rngs,
                        belief.spread, trig.reshape(x.shape[:-1] + (4,))), upd

    def _resample(self, belief, xb, trig, w, low):
        """Systematic resampling and roughening of the blocks ``low`` (B,) of the flattened
        particles ``xb`` (B, M, 3); returns new particles and their trigonometric values.

        A trial's generator draws (one uniform per resampled block, then their jitter) only at
        the steps where one of its blocks resamples, so its stream does not depend on the
        other trials."""
        B, M = w.shape
        rows = np.flatnonzero(low)
        rough = self.params.roughening > 0
        u = np.empty(rows.size)
        jitter = np.empty((rows.size if rough else 0, M, 3))
        start = 0
        for g, a, b in _trial_rows(belief.rngs, B, self._trial_axes(belief.s)):
            n = int(np.count_nonzero(low[a:b]))
            if n:
                u[start:start + n] = g.random(n)
                if rough:
                    g.standard_normal(out=jitter[start:start + n])
                start += n
        floor = np.zeros((rows.size, 3)) if belief.spread is None else \
            np.ascontiguousarray(_rows(belief.spread, (3,))[rows])
        xb, trig = xb.copy(), trig.copy()
        _resample_rows(_rows(belief.x, (M, 3)), w, u, rows, jitter, float(self.params.roughening),
                       floor, bool(self.params.shrink), xb, trig)
        return xb, trig

    def floor_range(self, belief, rho_floor):
        if not (belief.x[..., 0] < rho_floor).any():
            return belief
        x = belief.x.copy()
        x[..., 0] = np.maximum(x[..., 0], rho_floor)
        s, P = weighted_moments(x, np.exp(belief.logw), belief.trig)
        return belief._replace(s=s, P=P, x=x)
