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

Random numbers come from one generator per trial (the trial's estimator stream), so a trial
replays alone.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import math

import numba as nb

from ..geometry import wrap_angle
from .base import ALL, Estimator, register
from .ekf import MEASUREMENT_MATRIX, UpdateResult, gate_refusals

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
    """

    particles: int = 400
    ess_threshold: float = 0.5
    roughening: float = 0.2
    process_inflation: float = 1.0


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
    """

    s: np.ndarray
    P: np.ndarray
    x: np.ndarray
    logw: np.ndarray
    rngs: list
    spread: np.ndarray | None = None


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


def roughen(x, K, normals, min_spread=0.0):
    """Roughening jitter ``K E M^(-1/n)`` per component (``E``: max - min over the particles,
    at least ``min_spread``, which keeps a cloud resampled onto one particle from collapsing).

    ``x`` (..., M, n); ``normals`` standard normals of the same shape; ``min_spread`` broadcast
    against (..., 1, n).
    """
    M, n = x.shape[-2], x.shape[-1]
    E = np.maximum(x.max(axis=-2, keepdims=True) - x.min(axis=-2, keepdims=True), min_spread)
    return x + K * E * M ** (-1.0 / n) * normals


@nb.njit(cache=True, inline="always")
def _wrap1(a):
    w = a - 2.0 * math.pi * np.rint(a / (2.0 * math.pi))
    if w <= -math.pi:
        w += 2.0 * math.pi
    return w


@nb.njit(cache=True)
def _moments(x, w, s, P):
    B, M = w.shape
    for b in range(B):
        r0 = 0.0
        sn1 = cs1 = sn2 = cs2 = 0.0
        for m in range(M):
            wm = w[b, m]
            r0 += wm * x[b, m, 0]
            sn1 += wm * math.sin(x[b, m, 1])
            cs1 += wm * math.cos(x[b, m, 1])
            sn2 += wm * math.sin(x[b, m, 2])
            cs2 += wm * math.cos(x[b, m, 2])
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


@nb.njit(cache=True)
def _propagate(x, u, d, dt, L, n, out):
    """Euler model of Sec. III-E (eq. 2) on every particle, plus ``L n``; angles wrapped.
    ``x``, ``n``, ``out`` (B, M, 3); ``u`` (B, 4) = (v_F, omega_F, v_L, omega_L); ``d`` (B,);
    ``L`` (B, 3, 3) (empty: no noise)."""
    B, M = x.shape[0], x.shape[1]
    noisy = L.shape[0] > 0
    for b in range(B):
        vf, wf, vl, wl = u[b, 0], u[b, 1], u[b, 2], u[b, 3]
        db = d[b]
        for m in range(M):
            rho, psi, beta = x[b, m, 0], x[b, m, 1], x[b, m, 2]
            g = beta + psi
            cg, sg = math.cos(g), math.sin(g)
            r = rho + dt * (vf * cg + db * wf * sg - vl * math.cos(psi))
            p = psi + dt * ((-vf * sg + db * wf * cg + vl * math.sin(psi)) / rho - wl)
            q = beta + dt * (wl - wf)
            if noisy:
                n0, n1, n2 = n[b, m, 0], n[b, m, 1], n[b, m, 2]
                r += L[b, 0, 0] * n0 + L[b, 0, 1] * n1 + L[b, 0, 2] * n2
                p += L[b, 1, 0] * n0 + L[b, 1, 1] * n1 + L[b, 1, 2] * n2
                q += L[b, 2, 0] * n0 + L[b, 2, 1] * n1 + L[b, 2, 2] * n2
            out[b, m, 0] = r
            out[b, m, 1] = _wrap1(p)
            out[b, m, 2] = _wrap1(q)


def weighted_moments(x, w):
    """Mean (circular for components 1, 2) and covariance (wrapped residuals) of particles
    ``x`` (..., M, 3) with normalised weights ``w`` (..., M)."""
    batch = x.shape[:-2]
    xb = np.ascontiguousarray(x, dtype=float).reshape((-1,) + x.shape[-2:])
    wb = np.ascontiguousarray(w, dtype=float).reshape(xb.shape[:2])
    s = np.empty((xb.shape[0], 3))
    P = np.empty((xb.shape[0], 3, 3))
    _moments(xb, wb, s, P)
    return s.reshape(batch + (3,)), P.reshape(batch + (3, 3))


def _normals(rngs, shape, trial_axes):
    """Standard normals of ``shape``, the first ``trial_axes`` axes (flattened) drawn by
    ``rngs`` one entry each."""
    if trial_axes == 0:
        return rngs[0].standard_normal(shape)
    lead = shape[:trial_axes]
    rest = shape[trial_axes:]
    n = int(np.prod(lead, dtype=int))
    if len(rngs) != n:
        raise ValueError(f"the particle filter has {len(rngs)} generators for {n} trials")
    return np.stack([g.standard_normal(rest) for g in rngs]).reshape(shape)


def _uniforms(rngs, shape, trial_axes):
    if trial_axes == 0:
        return rngs[0].random(shape)
    rest = shape[trial_axes:]
    return np.stack([g.random(rest) for g in rngs]).reshape(shape)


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
                            roughening=c.roughening, process_inflation=c.process_inflation))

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
        x[..., 1:] = wrap_angle(x[..., 1:])
        logw = np.full(x.shape[:-1], -np.log(M))
        m, Pm = weighted_moments(x, np.exp(logw))
        return PFBelief(m, Pm, x, logw, rngs)

    def predict(self, belief, u_f, u_l, d, dt, Qd):
        x = belief.x
        batch = x.shape[:-2]
        u = np.concatenate(np.broadcast_arrays(np.asarray(u_f, dtype=float), np.asarray(u_l, dtype=float)), axis=-1)
        u = np.ascontiguousarray(np.broadcast_to(u, batch + (4,))).reshape(-1, 4)
        db = np.ascontiguousarray(np.broadcast_to(np.asarray(d, dtype=float), batch)).reshape(-1)
        Q = self.params.process_inflation * np.asarray(Qd, dtype=float)
        xb = np.ascontiguousarray(x).reshape((-1,) + x.shape[-2:])
        if np.any(Q):
            L = np.ascontiguousarray(np.broadcast_to(np.linalg.cholesky(Q), batch + (3, 3))).reshape(-1, 3, 3)
            n = _normals(belief.rngs, x.shape, self._trial_axes(belief.s)).reshape(xb.shape)
        else:
            L, n = np.zeros((0, 3, 3)), xb
        out = np.empty_like(xb)
        _propagate(xb, u, db, float(dt), L, n, out)
        xf = out.reshape(x.shape)
        s, P = weighted_moments(xf, np.exp(belief.logw))
        spread = 6.0 * np.sqrt(np.diagonal(np.broadcast_to(Q, batch + (3, 3)), axis1=-2, axis2=-1))
        return belief._replace(s=s, P=P, x=xf, spread=spread)

    def update(self, belief, y, R, gate=None, force=None):
        s, P, x, logw = belief.s, belief.P, belief.x, belief.logw
        y = np.asarray(y, dtype=float)
        used = ~np.isnan(y)
        m = used.astype(float)
        R = np.asarray(R, dtype=float)
        mm = m[..., :, None] * m[..., None, :]
        eye_missing = np.eye(2) * (1.0 - m[..., :, None]) * (1.0 - m[..., None, :])
        R_eff = R * mm + eye_missing
        R_inv = np.linalg.inv(R_eff) * mm
        # NIS on the predicted moments, as for the Gaussian filters
        C = MEASUREMENT_MATRIX * m[..., :, None]
        S = C @ P @ np.swapaxes(C, -1, -2) + R_eff
        nu = wrap_angle(np.where(used, y, 0.0) - s[..., 1:3]) * m
        nis = (nu[..., None, :] @ np.linalg.inv(S) @ nu[..., :, None])[..., 0, 0]
        rejected = gate_refusals(nis, used, gate, force)
        used = used & ~rejected[..., None]
        R_inv = R_inv * (~rejected)[..., None, None]
        r = wrap_angle(np.where(used, y, 0.0)[..., None, :] - x[..., 1:3]) * used[..., None, :]
        loglik = -0.5 * np.einsum("...mi,...ij,...mj->...m", r, R_inv, r)
        logw = normalize_log_weights(logw + loglik)
        w = np.exp(logw)
        M = x.shape[-2]
        ta = self._trial_axes(s)
        low = effective_sample_size(w) < self.params.ess_threshold * M
        # drawn every step whether or not a block resamples, so that a trial's stream does
        # not depend on the other trials of the batch
        u = _uniforms(belief.rngs, low.shape, ta)
        jitter = _normals(belief.rngs, x.shape, ta) if self.params.roughening > 0 else None
        if low.any():
            idx = systematic_resample(w, u)
            xr = np.take_along_axis(x, idx[..., None], axis=-2)
            if jitter is not None:
                floor = 0.0 if belief.spread is None else belief.spread[..., None, :]
                xr = roughen(xr, self.params.roughening, jitter, floor)
                xr[..., 1:] = wrap_angle(xr[..., 1:])
            x = np.where(low[..., None, None], xr, x)
            logw = np.where(low[..., None], -np.log(M), logw)
            w = np.exp(logw)
        s_post, P_post = weighted_moments(x, w)
        upd = UpdateResult(s=s_post, P=P_post, innovation=nu, S=S, nis=nis, used=used, rejected=rejected)
        return PFBelief(s_post, P_post, x, logw, belief.rngs, belief.spread), upd

    def floor_range(self, belief, rho_floor):
        if not (belief.x[..., 0] < rho_floor).any():
            return belief
        x = belief.x.copy()
        x[..., 0] = np.maximum(x[..., 0], rho_floor)
        s, P = weighted_moments(x, np.exp(belief.logw))
        return belief._replace(s=s, P=P, x=x)
