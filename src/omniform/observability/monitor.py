"""Numeric observability monitor along a run, simulated or recorded (paper Sec. III-B, Fig. 4c).

For every trial, time step and follower the monitor evaluates

* ``det J_bar`` of eq. (13) (rows ``[d psi; d psi'; d beta]``), the paper's index;
* the 6 x 3 extended output Jacobian of eq. (14), inputs held constant, and from it its
  smallest singular value and its condition number;
* optionally, an empirical local observability Gramian over a sliding window (Krener and Ide,
  2009): the outputs of the discretised model (Sec. III-E) started from ``s(t0) +- eps e_i``
  and driven by the recorded inputs, ``W_ij = sum_k (y+i - y-i)(k) . (y+j - y-j)(k) dt / (4 eps^2)``.

All arrays are batched over ``(trials, steps, followers)`` with no Python loop per robot or per
step. The EOJ is written in closed form from ``f = s'`` (eq. 2), its Jacobian ``F`` and the
Hessian ``H`` of ``psi'``: ``d psi' = F[1]`` and ``d psi'' = f^T H + F[1] F``; ``beta' = omega_L -
omega_F`` does not depend on the state, so the ``d beta'`` and ``d beta''`` rows are zero. The
test suite checks these rows against the symbolic engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import load_npz, write_json, write_npz
from ..geometry import wrap_angle
from ..models.leader_follower import det_jbar, polar_rates, polar_rates_jacobian_state

__all__ = [
    "eoj_numeric",
    "eoj_singular_values",
    "empirical_gramian",
    "MonitorResult",
    "monitor",
    "load_run",
    "monitor_run_dir",
    "weak_intervals",
]

EOJ_ROWS = ("d(psi)", "d(psi_dot)", "d(psi_ddot)", "d(beta)", "d(beta_dot)", "d(beta_ddot)")


def _psi_rows(s, u_f, u_l, d):
    """Components of ``d psi'`` and ``d psi''`` (the only state-dependent EOJ rows).

    Returns two tuples ``(d/d rho, d/d psi, d/d beta)`` of arrays of the broadcast batch shape.
    """
    s = np.asarray(s, dtype=float)
    u_f = np.asarray(u_f, dtype=float)
    u_l = np.asarray(u_l, dtype=float)
    rho, psi, beta = s[..., 0], s[..., 1], s[..., 2]
    vf, wf, vl, wl = u_f[..., 0], u_f[..., 1], u_l[..., 0], u_l[..., 1]
    g = beta + psi
    cg, sg, cp, sp = np.cos(g), np.sin(g), np.cos(psi), np.sin(psi)
    dwf = d * wf
    a = -vf * sg + dwf * cg  # d(rho')/d(beta)
    b = -vf * cg - dwf * sg  # d a / d gamma
    num = a + vl * sp  # N = rho (psi' + omega_L) = d(rho')/d(psi)
    num_psi = b + vl * cp
    inv = 1.0 / rho
    inv2 = inv * inv
    # f = s' (eq. 2)
    f0 = -b - vl * cp
    f1 = num * inv - wl
    f2 = wl - wf
    # d psi' = second row of F = d(s')/ds
    r1 = (-num * inv2, num_psi * inv, b * inv)
    # Hessian of psi' w.r.t. (rho, psi, beta), contracted with f
    h_rp, h_rb = -num_psi * inv2, -b * inv2
    h_pb = -a * inv
    fh0 = f0 * (2.0 * num * inv2 * inv) + f1 * h_rp + f2 * h_rb
    fh1 = f0 * h_rp - f1 * num * inv + f2 * h_pb
    fh2 = f0 * h_rb + (f1 + f2) * h_pb
    # d psi'' = f^T H + (d psi') F, with F rows (0, N, a), d psi', 0
    r2 = (fh0 + r1[1] * r1[0], fh1 + r1[0] * num + r1[1] * r1[1], fh2 + r1[0] * a + r1[1] * r1[2])
    return r1, r2


def eoj_numeric(s, u_f, u_l, d):
    """Extended output Jacobian of eq. (14) for each follower, inputs held constant.

    Parameters
    ----------
    s : ndarray, shape (..., 3)
        ``(rho, psi, beta)``.
    u_f : ndarray, shape (..., 2)
        ``(v_F, omega_F)``.
    u_l : ndarray, shape (..., 2)
        ``(v_L, omega_L)``, broadcast against ``u_f``.
    d : float or ndarray
        Marker offset (m), broadcast against ``s[..., 0]``.

    Returns
    -------
    ndarray, shape (..., 6, 3)
        Rows :data:`EOJ_ROWS` (``psi, psi', psi'', beta, beta', beta''``), columns
        ``(rho, psi, beta)``.
    """
    r1, r2 = _psi_rows(s, u_f, u_l, d)
    r1 = np.stack(np.broadcast_arrays(*r1), axis=-1)
    r2 = np.stack(np.broadcast_arrays(*r2), axis=-1)
    shape = r1.shape
    e_psi = np.broadcast_to(np.array([0.0, 1.0, 0.0]), shape)
    e_beta = np.broadcast_to(np.array([0.0, 0.0, 1.0]), shape)
    zero = np.zeros(shape)
    return np.stack([e_psi, r1, r2, e_beta, zero, zero], axis=-2)


def eoj_singular_values(J):
    """Singular values of stacked EOJs, largest first (batched SVD).

    Parameters
    ----------
    J : ndarray, shape (..., r, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return np.linalg.svd(J, compute_uv=False)


def _fast_sigma(s, u_f, u_l, d):
    """Largest and smallest singular value of the EOJ without forming it.

    ``G = J^T J = diag(0, 1, 1) + r1 r1^T + r2 r2^T`` (``r1 = d psi'``, ``r2 = d psi''``). Its
    eigenvalues come from the closed form for symmetric 3 x 3 matrices (Smith, 1961), except the
    smallest, which is ``det G / (lambda_1 lambda_2)`` with ``det G`` the sum of the squared
    3 x 3 minors of ``J`` (Cauchy-Binet): accurate even where ``J`` is nearly singular, which is
    where the monitor matters.
    """
    (p0, p1, p2), (q0, q1, q2) = _psi_rows(s, u_f, u_l, d)
    g00 = p0 * p0 + q0 * q0
    g11 = 1.0 + p1 * p1 + q1 * q1
    g22 = 1.0 + p2 * p2 + q2 * q2
    g01 = p0 * p1 + q0 * q1
    g02 = p0 * p2 + q0 * q2
    g12 = p1 * p2 + q1 * q2
    det_g = g00 + (p0 * q2 - p2 * q0) ** 2 + (p0 * q1 - p1 * q0) ** 2  # squared minors
    tr3 = (g00 + g11 + g22) / 3.0
    off = g01 * g01 + g02 * g02 + g12 * g12
    a0, a1, a2 = g00 - tr3, g11 - tr3, g22 - tr3
    p = np.sqrt((a0 * a0 + a1 * a1 + a2 * a2 + 2.0 * off) / 6.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        detb = (a0 * (a1 * a2 - g12 * g12) - g01 * (g01 * a2 - g12 * g02)
                + g02 * (g01 * g12 - a1 * g02)) / p**3
    r = np.clip(np.nan_to_num(0.5 * detb), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam1 = tr3 + 2.0 * p * np.cos(phi)
    lam3 = tr3 + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    lam2 = 3.0 * tr3 - lam1 - lam3
    lam_min = det_g / (lam1 * lam2)
    return np.sqrt(lam1), np.sqrt(np.clip(lam_min, 0.0, None))


def empirical_gramian(s, u_f, u_l, d, dt, window_steps, stride_steps, eps=1e-4):
    """Empirical local observability Gramian over sliding windows (Krener-Ide).

    Parameters
    ----------
    s : ndarray, shape (N, K, q, 3)
        States the windows start from.
    u_f : ndarray, shape (N, K, q, 2)
    u_l : ndarray, shape (K, 2)
    d : ndarray, shape (q,)
    dt : float
        Sampling time (s); the model is propagated with Euler steps of this length (Sec. III-E).
    window_steps : int
        Window length in steps.
    stride_steps : int
        Steps between window starts.
    eps : float
        Perturbation of each state coordinate (m or rad).

    Returns
    -------
    start_index : ndarray, shape (S,)
        Step index of each window's start.
    gramian : ndarray, shape (N, S, q, 3, 3)
        In units of the output squared times seconds over the state squared.
    """
    s = np.asarray(s, dtype=float)
    u_f = np.asarray(u_f, dtype=float)
    u_l = np.asarray(u_l, dtype=float)
    n_steps = s.shape[1]
    starts = np.arange(0, n_steps - window_steps, max(1, stride_steps))
    if starts.size == 0:
        raise ValueError("the run is shorter than one Gramian window")
    pert = eps * np.concatenate([np.eye(3), -np.eye(3)])  # (6, 3): +e_i then -e_i
    x = s[:, starts, :, None, :] + pert  # (N, S, q, 6, 3)
    dd = np.asarray(d, dtype=float)[None, None, :, None]
    gram = np.zeros(x.shape[:3] + (3, 3))
    for k in range(window_steps + 1):  # loop over the window only; all robots at once
        dy = wrap_angle(x[..., :3, 1:] - x[..., 3:, 1:])  # outputs (psi, beta): (N,S,q,3,2)
        w = 0.5 * dt if k in (0, window_steps) else dt
        gram += w * np.einsum("...io,...jo->...ij", dy, dy)
        if k < window_steps:
            uf = u_f[:, starts + k, :, None, :]
            ul = u_l[starts + k][None, :, None, None, :]
            x = x + dt * polar_rates(x, uf, ul, dd)
    return starts, gram / (4.0 * eps**2)


@dataclass(frozen=True)
class MonitorResult:
    """Observability along a run for one state history (true or estimated).

    Attributes
    ----------
    t : ndarray, shape (K,)
        Time (s).
    det_j : ndarray, shape (N, K, q)
        ``det J_bar`` of eq. (13), 1/(m s).
    sigma_min : ndarray, shape (N, K, q)
        Smallest singular value of the 6 x 3 EOJ of eq. (14).
    condition : ndarray, shape (N, K, q)
        Its condition number ``sigma_max / sigma_min`` (``inf`` where singular).
    gramian_t : ndarray, shape (S,) or None
        Start times of the Gramian windows.
    gramian_min_eig, gramian_condition : ndarray, shape (N, S, q) or None
        Smallest eigenvalue and condition number of the empirical Gramian.
    gramian_window : float or None
        Window length (s).
    """

    t: np.ndarray
    det_j: np.ndarray
    sigma_min: np.ndarray
    condition: np.ndarray
    gramian_t: np.ndarray | None = None
    gramian_min_eig: np.ndarray | None = None
    gramian_condition: np.ndarray | None = None
    gramian_window: float | None = None


def monitor(t, s, u_follower, u_leader, d, dt=None, gramian_window=None, gramian_stride=None,
            gramian_eps=1e-4) -> MonitorResult:
    """Evaluate the observability monitor along a run.

    Parameters
    ----------
    t : ndarray, shape (K,)
    s : ndarray, shape (N, K, q, 3)
        True or estimated polar states.
    u_follower : ndarray, shape (N, K, q, 2)
        Applied follower inputs ``(v_F, omega_F)``.
    u_leader : ndarray, shape (K, 2)
        Leader input ``(v_L, omega_L)``.
    d : ndarray, shape (q,)
        Marker offsets (m).
    dt : float, optional
        Sampling time; from ``t`` if omitted.
    gramian_window : float, optional
        Window length (s) of the empirical Gramian; no Gramian if None.
    gramian_stride : float, optional
        Seconds between Gramian windows; a tenth of the window by default.
    gramian_eps : float

    Returns
    -------
    MonitorResult
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    u_f = np.asarray(u_follower, dtype=float)
    u_l = np.asarray(u_leader, dtype=float)
    d = np.asarray(d, dtype=float)
    ul = u_l[None, :, None, :]
    s_max, s_min = _fast_sigma(s, u_f, ul, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(s_min > 0, s_max / s_min, np.inf)
    dj = det_jbar(s, u_f, ul, d)
    g_t = g_min = g_cond = None
    if gramian_window:
        dt = float(dt if dt is not None else np.median(np.diff(t)))
        w_steps = max(1, int(round(gramian_window / dt)))
        stride = gramian_stride if gramian_stride else gramian_window / 10.0
        starts, W = empirical_gramian(s, u_f, u_l, d, dt, w_steps,
                                      max(1, int(round(stride / dt))), gramian_eps)
        ev = np.linalg.eigvalsh(W)
        g_t = t[starts]
        g_min = ev[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            g_cond = np.where(ev[..., 0] > 0, ev[..., -1] / ev[..., 0], np.inf)
    return MonitorResult(t, dj, s_min, cond, g_t, g_min, g_cond, gramian_window)


def weak_intervals(t, weak):
    """Maximal time intervals where the boolean series ``weak`` (K,) holds.

    Returns
    -------
    list of (float, float)
    """
    weak = np.asarray(weak, dtype=bool)
    if not weak.any():
        return []
    edges = np.diff(np.concatenate([[0], weak.astype(int), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


REQUIRED_KEYS = ("t", "u_follower", "u_leader", "d")


def load_run(run_dir) -> dict:
    """Read the arrays the monitor needs from ``RUN_DIR/timeseries.npz``.

    Only ``t``, ``u_follower``, ``u_leader``, ``d`` and at least one of ``s_true``, ``s_est``
    are used (``dt``, ``leader_pose``, ``follower_pose`` when present), so recorded runs work
    as well as simulated ones.
    """
    path = Path(run_dir) / "timeseries.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a saved run?")
    data = load_npz(path, "saved run")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise KeyError(f"{path} lacks {missing}")
    if "s_true" not in data and "s_est" not in data:
        raise KeyError(f"{path} has neither s_true nor s_est")
    return data


def _moving_average(x, steps):
    """Centred moving average along axis 1 (time) over ``steps`` samples, edges shrunk."""
    if steps <= 1:
        return x
    c = np.cumsum(np.pad(x, [(0, 0), (1, 0)] + [(0, 0)] * (x.ndim - 2)), axis=1)
    k = np.arange(x.shape[1])
    lo = np.clip(k - steps // 2, 0, x.shape[1])
    hi = np.clip(k + steps - steps // 2, 0, x.shape[1])
    shape = (1, -1) + (1,) * (x.ndim - 2)
    return (c[:, hi] - c[:, lo]) / (hi - lo).reshape(shape)


def monitor_run_dir(run_dir, gramian_window=None, weak_fraction=0.1, smooth=0.5) -> dict:
    """Monitor a saved run and write ``observability.npz`` and ``observability.json`` into it.

    The figure is drawn from what this returns by
    :func:`omniform.plots.observability.draw_monitor_figure` (this module needs no plotting).

    Parameters
    ----------
    run_dir : path
    gramian_window : float, optional
        Seconds; adds the empirical Gramian.
    weak_fraction : float
        A step is flagged weakly observable where ``|det J_bar|``, averaged over ``smooth``
        seconds, is below this fraction of its 90th percentile over the run (per trial and
        follower). Relative, because ``det J_bar`` scales with the speeds and ranges of the
        scenario; a high percentile, because the weak stretches may fill most of a run.
    smooth : float
        Seconds of the centred moving average used for the flag (measurement noise makes the
        raw index flicker across the threshold).

    Returns
    -------
    dict
        The JSON summary (written as strict JSON: a non-finite number as ``null``), with
        ``"results"`` mapping ``"true"``/``"estimate"`` to :class:`MonitorResult` and
        ``"weak"`` to the weak-observability flags of each source.
    """
    run_dir = Path(run_dir)
    data = load_run(run_dir)
    dt = float(data["dt"]) if "dt" in data else None
    sources = {"true": "s_true", "estimate": "s_est"}
    results = {name: monitor(data["t"], data[key], data["u_follower"], data["u_leader"],
                             data["d"], dt, gramian_window)
               for name, key in sources.items() if key in data}
    arrays, summary = {}, {"run_dir": str(run_dir), "weak_fraction": weak_fraction,
                           "smooth_seconds": smooth,
                           "gramian_window": gramian_window, "sources": {}}
    t = data["t"]
    dt_run = dt if dt is not None else float(np.median(np.diff(t)))
    smooth_steps = max(1, int(round(smooth / dt_run)))
    weak_by_source = {}
    for name, r in results.items():
        for k in ("det_j", "sigma_min", "condition", "gramian_t", "gramian_min_eig",
                  "gramian_condition"):
            v = getattr(r, k)
            if v is not None:
                arrays[f"{name}_{k}"] = v
        mag = _moving_average(np.abs(r.det_j), smooth_steps)
        thr = weak_fraction * np.percentile(mag, 90, axis=1, keepdims=True)
        weak = mag < thr
        arrays[f"{name}_weak"] = weak
        weak_by_source[name] = weak
        per_f = []
        for i in range(r.det_j.shape[2]):
            per_f.append({
                "follower": i + 1,
                "weak_time_fraction": float(weak[..., i].mean()),
                "abs_det_j_median": float(np.median(mag[..., i])),
                "abs_det_j_min": float(mag[..., i].min()),
                "sigma_min_median": float(np.median(r.sigma_min[..., i])),
                "condition_median": float(np.median(r.condition[..., i])),
                "weak_intervals_trial_1": weak_intervals(t, weak[0, :, i]),
            })
        summary["sources"][name] = per_f
    arrays["t"] = t
    write_npz(run_dir / "observability.npz", arrays, compressed=True)
    write_json(run_dir / "observability.json", summary)
    summary["results"] = results
    summary["weak"] = weak_by_source
    return summary
