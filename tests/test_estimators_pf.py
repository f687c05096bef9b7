"""Particle filter machinery against exact answers: systematic resampling counts, and the
posterior of a 1-D problem against a grid."""

import numpy as np

from omniform.estimation.pf import (
    effective_sample_size,
    normalize_log_weights,
    roughen,
    systematic_resample,
)


def test_systematic_resampling_counts_are_floor_or_ceil(rng):
    w = rng.dirichlet(np.full(50, 0.3), size=(4, 3))
    u = rng.random((4, 3))
    idx = systematic_resample(w, u)
    assert idx.shape == (4, 3, 50)
    for b in np.ndindex(4, 3):
        counts = np.bincount(idx[b], minlength=50)
        Mw = 50 * w[b]
        assert np.all(counts >= np.floor(Mw) - 1e-9) and np.all(counts <= np.ceil(Mw) + 1e-9)
        assert counts.sum() == 50


def test_particle_posterior_matches_grid_posterior(rng):
    """A static range ``x`` seen through bearings ``atan2(1, x) + noise``: the particle
    posterior (reweighting, ESS-triggered systematic resampling, no roughening on a static
    state) equals Bayes' rule on a fine grid, to Monte Carlo accuracy."""
    x_true, sigma, K, M = 1.7, 0.08, 12, 40_000
    y = np.arctan2(1.0, x_true) + sigma * rng.standard_normal(K)
    prior_mu, prior_sd = 2.5, 1.0

    grid = np.linspace(prior_mu - 8 * prior_sd, prior_mu + 8 * prior_sd, 200_001)
    logp = -0.5 * ((grid - prior_mu) / prior_sd) ** 2
    for yk in y:
        logp += -0.5 * ((yk - np.arctan2(1.0, grid)) / sigma) ** 2
    p = np.exp(logp - logp.max())
    p /= p.sum()
    mean = p @ grid
    var = p @ (grid - mean) ** 2

    x = prior_mu + prior_sd * rng.standard_normal(M)
    logw = np.full(M, -np.log(M))
    ess_min = M
    resampled = 0
    for yk in y:
        logw = normalize_log_weights(logw - 0.5 * ((yk - np.arctan2(1.0, x)) / sigma) ** 2)
        w = np.exp(logw)
        ess = effective_sample_size(w)
        ess_min = min(ess_min, ess)
        if ess < 0.5 * M:
            x = x[systematic_resample(w, rng.random())]
            logw = np.full(M, -np.log(M))
            resampled += 1
    w = np.exp(logw)
    pf_mean = w @ x
    pf_var = w @ (x - pf_mean) ** 2
    assert resampled > 0
    # standard error of a weighted mean with effective size ESS; resampling adds at most one
    # such variance per resampling, so the bound widens with their number
    se = np.sqrt(var / ess_min * (1 + resampled))
    assert abs(pf_mean - mean) < 5 * se
    assert abs(pf_var - var) < 5 * var * np.sqrt(2 * (1 + resampled) / ess_min)


def test_roughening_spreads_by_the_rule(rng):
    x = rng.uniform(0, 2, (1000, 3))
    n = rng.standard_normal(x.shape)
    out = roughen(x, 0.2, n)
    E = x.max(axis=0) - x.min(axis=0)
    np.testing.assert_allclose(out - x, 0.2 * E * 1000 ** (-1 / 3) * n, rtol=1e-9, atol=1e-15)


def test_compiled_resampling_equals_the_reference(rng):
    """The filter's fused resampling of selected blocks selects the particles of
    :func:`systematic_resample`, roughens them by :func:`roughen` with its floor, wraps the
    angles and hands on their sines and cosines; the other blocks are left alone."""
    from omniform.estimation.pf import _resample_rows
    from omniform.geometry import wrap_angle

    B, M = 5, 300
    x = np.stack([rng.uniform(0.2, 0.6, (B, M)), rng.uniform(-np.pi, np.pi, (B, M)),
                  rng.uniform(-np.pi, np.pi, (B, M))], -1)
    w = rng.dirichlet(np.full(M, 0.2), size=B)
    rows = np.array([0, 2, 3])
    u = rng.random(rows.size)
    jitter = rng.standard_normal((rows.size, M, 3))
    floor = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # block 2: a floor on rho
    for shrink in (False, True):
        out = x.copy()
        _resample_rows(x, w, u, rows, jitter, 0.2, floor, shrink, out, np.empty((B, M, 4)))
        ref = np.take_along_axis(x[rows], systematic_resample(w[rows], u)[..., None], axis=-2)
        ref = roughen(ref, 0.2, jitter, floor[:, None, :], shrink=shrink, angles=(1, 2))
        ref[..., 1:] = wrap_angle(ref[..., 1:])
        np.testing.assert_allclose(out[rows], ref, rtol=1e-12, atol=1e-13)
    out, trig = x.copy(), np.full((B, M, 4), np.nan)
    _resample_rows(x, w, u, rows, jitter, 0.2, floor, True, out, trig)
    np.testing.assert_allclose(out[rows], ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(out[[1, 4]], x[[1, 4]])
    np.testing.assert_allclose(trig[rows], np.stack([np.cos(ref[..., 1]), np.sin(ref[..., 1]),
                                                     np.cos(ref[..., 2]), np.sin(ref[..., 2])], -1),
                               atol=1e-14)
    assert np.isnan(trig[[1, 4]]).all()
    # without roughening the resampled blocks hold copies of the selected particles only
    out2 = x.copy()
    _resample_rows(x, w, u, rows, np.empty((0, M, 3)), 0.2, floor, True, out2, trig)
    idx = systematic_resample(w[rows], u)
    np.testing.assert_array_equal(out2[rows], np.take_along_axis(x[rows], idx[..., None], axis=-2))


def test_shrunk_roughening_keeps_mean_and_variance(rng):
    """Gordon's jitter adds (K E)^2 M^(-2/3) to the variance at every resampling; drawn towards
    the mean first, the cloud keeps its mean and variance (to Monte Carlo accuracy: the jitter's
    own sample mean and variance), and an angle cloud straddling +-pi is not taken as 2 pi wide."""
    M = 20_000
    x = np.stack([rng.gamma(4.0, 0.05, M), np.pi + 0.02 * rng.standard_normal(M),
                  0.3 + 0.01 * rng.standard_normal(M)], -1)
    x[:, 1] = (x[:, 1] + np.pi) % (2 * np.pi) - np.pi  # straddles +-pi
    n = rng.standard_normal(x.shape)
    plain = roughen(x, 0.5, n, angles=(1, 2))
    kept = roughen(x, 0.5, n, shrink=True, angles=(1, 2))
    r = x - x[:1]
    r[:, 1:] = (r[:, 1:] + np.pi) % (2 * np.pi) - np.pi
    var = r.var(axis=0)
    sd_jitter = 0.5 * (r.max(axis=0) - r.min(axis=0)) * M ** (-1 / 3)
    assert np.all(sd_jitter[1:] < 0.02)  # the angle spread is that of the wrapped residuals
    for out, extra in ((plain, sd_jitter**2), (kept, 0.0)):
        d = out - x[:1]
        d[:, 1:] = (d[:, 1:] + np.pi) % (2 * np.pi) - np.pi
        assert np.all(np.abs(d.mean(axis=0) - r.mean(axis=0)) < 5 * sd_jitter / np.sqrt(M))
        # sample variance of a sum: bound by 5 standard errors of a variance estimate
        assert np.all(np.abs(d.var(axis=0) - (var + extra)) < 5 * (var + extra) * np.sqrt(2 / M) + 5 * sd_jitter**2 * np.sqrt(2 / M))
    assert np.all(plain.var(axis=0)[[0, 2]] > var[[0, 2]] * 1.005)  # the plain jitter adds variance
