"""The named baseline: the closed loop of Sec. V-A written as a filterpy user would write it.

One :class:`filterpy.kalman.ExtendedKalmanFilter` (``dim_x=3, dim_z=2``) per follower per trial,
Python loops over trials, steps and followers, and the controller of eqs. (19)-(20) written per
follower in plain Python. The world (unicycle kinematics, true view angles) is omniform's, and
the noise is drawn exactly as omniform draws it, so for the same seed the baseline sees the same
measurements and must give the same estimates as :func:`omniform.simulation.simulate`
(``tests/test_baseline_filterpy.py`` checks this to 1e-9).

The filter:

* ``predict``: :meth:`FollowerEKF.predict_x` is overridden to set ``F`` to the Jacobian of the
  Euler transition ``Gamma(s, u) = s + T_c G(s) u`` at the posterior and then to move ``x``
  through ``Gamma`` (angles wrapped); filterpy's ``predict`` then forms ``F P F^T + Q``.
* ``update``: ``HJacobian`` returns ``C`` of eq. (16), ``Hx`` selects ``(psi, beta)``, the
  ``residual`` wraps the angle innovations; filterpy's update is in Joseph form. The state's
  angles are wrapped after each update and ``rho_hat`` is kept above the scenario's
  ``estimator.rho_floor``, as omniform does.

omniform's other safeguards (NIS gate, lost-follower timeout, covariance repair, divergence
alarm) never act on the noisy-angle sensor with the gate off and no injected faults; the
baseline leaves them out and refuses scenarios that turn them on.

filterpy is a benchmark-only dependency (the ``bench`` extra).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from omniform.geometry import follower_poses_from_polar, polar_from_poses, wrap_angle
from omniform.models import unicycle_step
from omniform.scenarios import Scenario
from omniform.sensing import true_view_angles
from omniform.simulation import LoopParams, leader_inputs, trial_seed_sequence

__all__ = ["FollowerEKF", "euler_transition", "make_filters", "filterpy_step", "run_baseline"]

_C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a):
    """Wrap a scalar angle to ``(-pi, pi]`` (as :func:`omniform.geometry.wrap_angle`)."""
    w = a - 2.0 * math.pi * round(a / (2.0 * math.pi))
    return w + 2.0 * math.pi if w <= -math.pi else w


def hjacobian(x):
    """``dh/ds = C`` of eq. (16)."""
    return _C


def hx(x):
    """``h(s) = (psi, beta)``."""
    return x[1:3]


def angle_residual(z, z_pred):
    """Innovation with both components (angles) wrapped."""
    return np.array([_wrap(z[0] - z_pred[0]), _wrap(z[1] - z_pred[1])])


class FollowerEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the Euler-discretised leader-follower model (eq. 2, Sec. III-E).

    ``predict(u)`` takes ``u = (v_F, omega_F, v_L, omega_L)``; the marker offset ``d`` (m) and
    the sampling time ``dt`` (s) are attributes.
    """

    def __init__(self, d, dt):
        super().__init__(dim_x=3, dim_z=2)
        self.d = d
        self.dt = dt

    def predict_x(self, u=0):
        self.x, self.F = euler_transition(self.x, u, self.d, self.dt)


def euler_transition(x, u, d, dt):
    """``(Gamma(s, u), dGamma/ds)``: the Euler transition ``s + T_c G(s) u`` of one follower
    (eq. 2, angles wrapped) and its Jacobian at ``s``; ``u = (v_F, omega_F, v_L, omega_L)``."""
    vf, wf, vl, wl = u
    rho, psi, beta = (float(v) for v in np.ravel(x))
    g = psi + beta
    cg, sg, cp, sp = math.cos(g), math.sin(g), math.cos(psi), math.sin(psi)
    a = -vf * sg + d * wf * cg
    b = -vf * cg - d * wf * sg
    num = a + vl * sp
    F = np.array(
        [
            [1.0, dt * num, dt * a],
            [-dt * num / rho**2, 1.0 + dt * (b + vl * cp) / rho, dt * b / rho],
            [0.0, 0.0, 1.0],
        ]
    )
    rho_dot = vf * cg + d * wf * sg - vl * cp
    psi_dot = num / rho - wl
    beta_dot = wl - wf
    return np.array([rho + dt * rho_dot, _wrap(psi + dt * psi_dot), _wrap(beta + dt * beta_dot)]), F


def control(s, s_des, k, d, vl, wl, rho_min=1e-3, v_max=None, omega_max=None):
    """``(v_F, omega_F)`` of eqs. (19)-(20) on the estimate ``s`` of one follower."""
    rho = max(s[0], rho_min)
    psi = s[1]
    g = psi + s[2]
    w_rho = -k[0] * (rho - s_des[0]) + vl * math.cos(psi)
    w_psi = -k[1] * _wrap(psi - s_des[1]) - vl * math.sin(psi) / rho + wl
    cg, sg = math.cos(g), math.sin(g)
    vf = cg * w_rho - rho * sg * w_psi
    wf = (sg * w_rho + rho * cg * w_psi) / d
    if v_max is not None:
        vf = min(max(vf, -v_max), v_max)
    if omega_max is not None:
        wf = min(max(wf, -omega_max), omega_max)
    return vf, wf


def make_filters(sc: Scenario, params: LoopParams):
    """One :class:`FollowerEKF` per follower, set to the scenario's prior ``s(0|-1), P(0|-1)``."""
    filters = []
    for i in range(params.q):
        f = FollowerEKF(d=float(params.d[i]), dt=params.dt)
        s0 = np.array(sc.followers.s0[i], dtype=float)
        s0[0] *= sc.estimator.initial_range_scale
        f.x = s0
        f.P = np.diag(sc.per_follower(sc.estimator.P0_diag)[i])
        f.Q = params.Qd[i].copy()
        f.R = params.R[i].copy()
        filters.append(f)
    return filters


def filterpy_step(filters, y, u_leader, params: LoopParams, last=False):
    """One on-robot step for every follower: update on ``y`` (q, 2), control, predict.

    Returns the posterior estimates (q, 3), their covariances (q, 3, 3) and the commands (q, 2).
    With ``last`` the prediction is skipped (the final sample of a run).
    """
    vl, wl = u_leader
    g = params.gains
    q = len(filters)
    s = np.empty((q, 3))
    P = np.empty((q, 3, 3))
    u_f = np.empty((q, 2))
    for i, f in enumerate(filters):
        f.update(y[i], hjacobian, hx, residual=angle_residual)
        f.x = np.array([max(f.x[0], params.rho_floor), _wrap(f.x[1]), _wrap(f.x[2])])
        s[i] = f.x
        P[i] = f.P
        vf, wf = control(f.x, params.s_r_des[i], g.k[i], g.d[i], vl, wl, g.rho_min, g.v_max, g.omega_max)
        u_f[i] = vf, wf
        if not last:
            f.predict(u=(vf, wf, vl, wl))
    return s, P, u_f


def run_baseline(sc: Scenario, trials: int, seed: int, trial_indices=None, make=None, step=None):
    """Run the closed loop of ``sc`` trial by trial with filterpy (or another filter bank).

    Parameters
    ----------
    sc : Scenario
        Noisy-angle sensor, no NIS gate, no injected faults; the truth may carry process noise.
    trials : int
        Number of trials (ignored when ``trial_indices`` is given).
    seed : int
        Root seed; trial ``i`` draws from ``trial_seed_sequence(seed, i)`` as omniform does.
    trial_indices : sequence of int, optional
        Run only these trials.
    make, step : callable, optional
        Another filter bank in the same loop: ``make(sc, params)`` builds it (default
        :func:`make_filters`), ``step(bank, y, u_leader, params, last)`` runs one on-robot step
        as :func:`filterpy_step` does (``benchmarks/baseline_stonesoup.py`` passes Stone Soup's).

    Returns
    -------
    dict of ndarray
        ``s_true``, ``s_est`` (N, K, q, 3), ``P`` (N, K, q, 3, 3), ``u_follower`` (N, K, q, 2),
        ``leader_pose`` (N, K, 3).
    """
    if sc.sensor.kind != "angles":
        raise ValueError("the baseline runs the noisy-angle sensor only")
    if sc.estimator.nis_gate is not None or sc.faults.active:
        raise ValueError("the baseline has no NIS gate and no fault injection")
    make, step = make or make_filters, step or filterpy_step
    indices = list(range(trials)) if trial_indices is None else [int(i) for i in trial_indices]
    params = LoopParams.from_scenario(sc)
    q, K, dt = params.q, sc.steps, sc.dt
    sigma = np.asarray(sc.sensor.sigma, dtype=float)
    u_leader = leader_inputs(sc, np.arange(K) * dt)
    chol = np.linalg.cholesky(params.Qd) if sc.truth.process_noise else None
    N = len(indices)
    out = dict(
        s_true=np.empty((N, K, q, 3)),
        s_est=np.empty((N, K, q, 3)),
        P=np.empty((N, K, q, 3, 3)),
        u_follower=np.empty((N, K, q, 2)),
        leader_pose=np.empty((N, K, 3)),
    )
    s0_true = np.asarray(sc.followers.s0, dtype=float)
    for n, trial in enumerate(indices):
        meas_seq, proc_seq = trial_seed_sequence(seed, trial).spawn(2)
        meas_rng = np.random.Generator(np.random.PCG64(meas_seq))
        proc_rng = np.random.Generator(np.random.PCG64(proc_seq))
        leader = np.asarray(sc.leader.initial_pose, dtype=float)
        followers = follower_poses_from_polar(leader, s0_true, params.d)
        filters = make(sc, params)
        for k in range(K):
            noise = meas_rng.standard_normal((q, 3))
            ang = wrap_angle(true_view_angles(leader, followers, params.d) + noise * sigma)
            y = np.column_stack([ang[:, 1], wrap_angle(-ang[:, 0] + ang[:, 2] + np.pi)])
            s, P, u_f = step(filters, y, u_leader[k], params, last=k + 1 == K)
            out["s_true"][n, k] = polar_from_poses(leader, followers, params.d)
            out["s_est"][n, k] = s
            out["P"][n, k] = P
            out["u_follower"][n, k] = u_f
            out["leader_pose"][n, k] = leader
            if k + 1 < K:
                proc = proc_rng.standard_normal((q, 3)) if chol is not None else None
                leader_next = unicycle_step(leader, u_leader[k, 0], u_leader[k, 1], dt)
                followers = unicycle_step(followers, u_f[:, 0], u_f[:, 1], dt)
                leader = leader_next
                if chol is not None:
                    s_true = polar_from_poses(leader, followers, params.d)
                    s_true = s_true + (chol @ proc[..., None])[..., 0]
                    followers = follower_poses_from_polar(leader, s_true, params.d)
    return out
