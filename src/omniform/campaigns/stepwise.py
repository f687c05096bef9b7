"""The campaign path of estimators without a kernel block: the reference loop, batch by batch.

The particle filter (:class:`omniform.estimation.pf.PF`) carries hundreds of particles per
follower, resamples with its own per-trial draws and has no block in the campaign kernels; its
work is already compiled (:mod:`omniform.estimation.pf`, loops over all trials, followers and
particles at once). A campaign runs such an estimator through
:func:`omniform.simulation.simulate` on each batch of trials and reduces the batch's time
series to the kernels' per-trial summaries (:func:`batch_from_result`), so the campaign's
batches, files, resume and tables are those of the compiled kernels and its numbers are those
of ``simulate --trials N`` with the same seed and the same draws (each trial draws from its
own streams, so a trial's draws do not depend on the batch it is run in; numpy's arithmetic
over a batch of another size may round the last bit differently).

Memory: ``simulate`` keeps a batch's full time series, so the batch is at most
:data:`STEPWISE_BATCH` trials.
"""

from __future__ import annotations

import numpy as np

from ..estimation import nees
from ..geometry import wrap_angle
from ..models import det_jbar
from ..simulation.result import HEALTH_DIVERGING, HEALTH_LOST, HEALTH_REJECTED, HEALTH_REPAIRED

__all__ = ["run_stepwise_batch", "batch_from_result", "STEPWISE_BATCH"]

#: Trials per batch of the step-by-step path (the reference loop holds a batch's time series).
STEPWISE_BATCH = 64

_HEALTH_BITS = (HEALTH_REJECTED, HEALTH_LOST, HEALTH_DIVERGING, HEALTH_REPAIRED)


def run_stepwise_batch(sc, params, static, seed, idx, record_every):
    """Run the trials ``idx`` of ``seed`` through :func:`omniform.simulation.simulate` and return
    what a campaign batch holds (:func:`batch_from_result`)."""
    from ..simulation import simulate

    res = simulate(sc, seed=seed, trial_indices=[int(i) for i in idx], bound=False)
    return batch_from_result(res, params, static, idx, record_every)


def batch_from_result(res, params, static, idx, record_every) -> dict:
    """The per-trial sums of the campaign kernels (:class:`omniform.campaigns.kernel.Accumulators`)
    computed from a :class:`~omniform.simulation.SimulationResult` of the batch's trials.

    Per tract ``j`` and trial: sums over samples and followers of ``(rho - rho_hat)^2``,
    ``(rho - rho_des)^2``, ``wrap(psi - psi_des)^2``, ``v_F^2``, ``omega_F^2`` and of the
    squared command rates (from the second sample on), the smallest distance between two
    robots (leader to marker, marker to marker), the median ``|det J_bar|`` of follower 1 on
    the true state; per trial the time sum of the 3q-state NEES, the final squared errors and
    the health counts; per sample the NEES summed over the batch.
    """
    seg_of_step = static.seg_of_step
    S = len(static.segs)
    dt = float(res.dt)
    s_true, s_est, P, u = res.s_true, res.s_est, res.P, res.u_follower
    N, K, q = s_true.shape[:3]
    s_des = static.s_des
    er2 = (s_true[..., 0] - s_est[..., 0]) ** 2  # (N, K, q)
    ef2 = (s_true[..., 0] - s_des[:, 0]) ** 2
    ep2 = wrap_angle(s_true[..., 1] - s_des[:, 1]) ** 2
    rates = np.zeros_like(u)
    rates[:, 1:] = (u[:, 1:] - u[:, :-1]) / dt
    # smallest distance between two robots at each sample: the leader to each marker (rho),
    # markers pairwise
    d = np.asarray(params.d, dtype=float)
    fp = res.follower_pose
    mk = fp[..., :2] + d[:, None] * np.stack([np.cos(fp[..., 2]), np.sin(fp[..., 2])], -1)
    dmin = s_true[..., 0].min(axis=-1)
    for i in range(q):
        for j in range(i + 1, q):
            dmin = np.minimum(dmin, np.hypot(*(mk[:, :, i] - mk[:, :, j]).transpose(2, 0, 1)))
    det_j1 = det_jbar(s_true, u, res.u_leader[None, :, None, :], d)[:, :, 0]
    nees_k = nees(s_true, s_est, P).sum(axis=-1)  # (N, K)
    acc_rho, acc_form = np.zeros((N, S)), np.zeros((N, S))
    acc_loop, min_dist, det_med = np.zeros((N, S, 5)), np.full((N, S), np.inf), np.zeros((N, S))
    for j in range(S):
        sel = seg_of_step == j
        if not sel.any():
            continue
        acc_rho[:, j] = er2[:, sel].sum(axis=(1, 2))
        acc_form[:, j] = ef2[:, sel].sum(axis=(1, 2))
        acc_loop[:, j, 0] = ep2[:, sel].sum(axis=(1, 2))
        for m, a in enumerate((u[..., 0], u[..., 1], rates[..., 0], rates[..., 1])):
            acc_loop[:, j, 1 + m] = (a[:, sel] ** 2).sum(axis=(1, 2))
        min_dist[:, j] = dmin[:, sel].min(axis=1)
        det_med[:, j] = np.median(np.abs(det_j1[:, sel]), axis=1)
    health = np.stack([((res.health & bit) > 0).sum(axis=(1, 2)) for bit in _HEALTH_BITS], 1)
    out = dict(
        trial=np.asarray(idx, dtype=np.int64), acc_rho=acc_rho, acc_form=acc_form,
        acc_nees=nees_k.sum(axis=1), final_sq=np.stack([er2[:, -1].sum(-1), ef2[:, -1].sum(-1)], 1),
        det_med=det_med, nees_sum=nees_k.sum(axis=0), acc_loop=acc_loop, min_dist=min_dist,
        health=health.astype(np.int64),
    )
    if record_every > 0:
        r = slice(None, None, record_every)
        out.update(
            rec_s_true=s_true[:, r], rec_s_est=s_est[:, r], rec_P=P[:, r], rec_u_follower=u[:, r],
            rec_leader_pose=res.leader_pose[:, r], rec_follower_pose=fp[:, r], rec_nis=res.nis[:, r])
        out = {k: np.ascontiguousarray(v) for k, v in out.items()}
    return out
