"""Campaign engine: trials in batches through :func:`~omniform.campaigns.kernel.run_chunk`.

Memory stays bounded: a batch holds its state, one chunk of noise and one row of ``det J_bar``
per trial; per-trial summaries are kept for every trial, full time series only when asked for
and decimated. Trial ``i`` draws its noise from ``SeedSequence(seed, spawn_key=(i,))``
exactly as :func:`omniform.simulation.simulate` does, so any trial can be replayed alone,
bit for bit, by either path.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from ..estimation import nees_band
from ..estimation.base import ALL as ALL_CAPABILITIES, Capabilities, intersect, refusal
from ..estimation.registry import make_estimator
from ..files import FileError, read_json, write_json, write_npz
from ..scenarios import Scenario
from ..scenarios.limits import campaign_bytes, check_run_size, trial_table_bytes
from ..simulation.closed_loop import NOISE_CHUNK, NoiseStreams, initial_state, trial_seed_sequence
from ..simulation.params import LoopParams, leader_inputs, leader_segments, tract_index
from ..simulation.result import loop_row, tract_row
from ..compiled import initial_controller_state, loop_constants, pack_params
from .stepwise import STEPWISE_BATCH, run_stepwise_batch
from .kernel import Accumulators, Noise, Records, RunConstants, TrialState, run_chunk
from ..jit import COMPILE_TIMES, compile_note
from .soa import BLOCKS, CAPABILITIES as SOA_CAPABILITIES, HEALTH_COUNTS, RNG_MODES, default_threads, run_soa_batch, soa_static

__all__ = ["CampaignResult", "run_campaign", "CampaignSetup", "prepare_campaign", "TRIAL_COLUMNS", "kernel_inputs", "check_campaign_scenario",
           "check_campaign_size", "Tracts", "KernelStatic", "PATHS",
           "PathCapabilities", "path_refusal", "select_kernel", "campaign_refusal"]

#: Per-trial columns independent of the tracts (``finite``: 1 if every statistic of the trial
#: is finite, 0 if the trial diverged, its non-finite cells then empty; ``nees_mean``: time
#: average of the trial's
#: 3q-state NEES; ``*_final``: RMS over followers at the last sample, m); then per tract ``j``:
#: ``rho_rms_j``, ``formation_rms_j`` (m), ``det_j_median_abs_j`` (follower 1, 1/(m s)).
TRIAL_COLUMNS = ("trial", "seed", "finite", "nees_mean", "rho_error_final", "formation_error_final")


@dataclass
class CampaignResult:
    """Outcome of a campaign.

    Attributes
    ----------
    summary : dict
        Run identity, counts, wall time and the per-tract aggregates (as in ``simulate``).
    trials : dict of ndarray
        Per-trial table: :data:`TRIAL_COLUMNS` and the per-tract columns.
    nees : ndarray, shape (K,)
        Average NEES over all trials at every step.
    timeseries : dict of ndarray or None
        Decimated time series when ``record_every > 0``.
    """

    summary: dict
    trials: dict
    nees: np.ndarray
    timeseries: dict | None = None
    columns: list = field(default_factory=list)

    def trials_csv(self) -> str:
        """The per-trial table as CSV text."""
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        n = len(self.trials["trial"])
        cols = [self.trials[c] for c in self.columns]
        for r in range(n):
            w.writerow([_csv_number(c[r]) if c.dtype.kind == "f" else int(c[r]) for c in cols])
        return buf.getvalue()

    @property
    def nonfinite_trials(self) -> list[int]:
        """Trials whose summary statistics are not finite (the run diverged)."""
        return [int(i) for i in self.trials["trial"][~self.trials["finite"].astype(bool)]]


def _csv_number(x) -> str:
    """A float as CSV text: ``repr`` when finite, an empty cell (missing) when not."""
    x = float(x)
    return repr(x) if np.isfinite(x) else ""


class PathCapabilities(NamedTuple):
    """What a campaign path runs, declared once: which kernel runs a scenario and what is
    refused both follow from these declarations intersected with the components' own
    (:func:`path_refusal`).

    Attributes
    ----------
    name, title : str
        The path's ``--kernel`` name and how messages name it.
    loop : Capabilities
        Loop features the path implements around the estimator
        (:class:`omniform.estimation.base.Capabilities`); what runs is their intersection with
        the estimator's declaration (its compiled block's when ``compiled``).
    sensors : tuple of str
        The ``sensor.kind`` it simulates.
    faults : bool
        Injects the sensor faults of :class:`omniform.sensing.faults.FaultInjector`.
    safety_filter : bool
        Runs the inter-robot safety filter (``controller.safety_distance``).
    compiled : bool
        Runs the estimator's and the controller's compiled blocks: it needs the estimator to
        declare one (``Estimator.compiled``) and the controller too
        (``capabilities.compiled``); otherwise it runs their numpy code.
    estimators, controllers : tuple of str or None
        The only kinds it has blocks for (``None``: any that declares what ``compiled`` needs).
    rng : tuple of str
        The noise modes it draws.
    """

    name: str
    title: str
    loop: Capabilities
    sensors: tuple
    faults: bool
    safety_filter: bool
    compiled: bool
    estimators: tuple | None = None
    controllers: tuple | None = None
    rng: tuple = ("exact",)


#: The campaign paths in the order ``kernel="auto"`` tries them.
PATHS = {
    "soa": PathCapabilities(
        "soa", "the vectorised kernel", SOA_CAPABILITIES, BLOCKS["sensor"], faults=True,
        safety_filter=False, compiled=True, estimators=BLOCKS["estimator"],
        controllers=BLOCKS["controller"], rng=RNG_MODES),
    "scalar": PathCapabilities(
        "scalar", "the scalar campaign kernel", ALL_CAPABILITIES, ("angles",), faults=True,
        safety_filter=True, compiled=True),
    "stepwise": PathCapabilities(
        "stepwise", "the step-by-step campaign path", ALL_CAPABILITIES, ("angles",), faults=True,
        safety_filter=True, compiled=False),
}


def _fault_settings(sc: Scenario) -> str:
    f = sc.faults
    on = [f"faults.{k}={getattr(f, k)}" for k in ("drop_probability", "spurious_probability",
                                                    "outlier_probability") if getattr(f, k)]
    return ", ".join(on + (["faults.blob_loss"] if f.blob_loss else []))


def path_refusal(sc: Scenario, path: PathCapabilities) -> str | None:
    """Why ``path`` cannot run ``sc`` (``None`` if it can), from the declarations only: the
    path's (:class:`PathCapabilities`), the estimator's (``capabilities`` / ``compiled``)
    and the controller's (``capabilities``), against what the scenario names and turns on
    (:func:`omniform.estimation.base.requested_features`, faults, the safety filter)."""
    from ..control import controller_class

    who = path.title
    if sc.sensor.kind not in path.sensors:
        return f"{who} has no sensor sensor.kind={sc.sensor.kind} (it has {', '.join(path.sensors)})"
    est = make_estimator(sc.estimator)
    if path.estimators is not None and est.kind not in path.estimators:
        return f"{who} has no estimator block {est.kind!r} (it has {', '.join(path.estimators)})"
    if path.compiled and est.compiled is None:
        return f"{who} needs a compiled block and estimator.kind={est.kind} has no compiled path"
    ctl = controller_class(sc.controller.kind)
    if path.controllers is not None and sc.controller.kind not in path.controllers:
        return (f"{who} has no controller block {sc.controller.kind!r} "
                f"(it has {', '.join(path.controllers)})")
    if path.compiled and not ctl.capabilities.compiled:
        return f"{who} needs a compiled block and controller.kind {sc.controller.kind!r} has none"
    if sc.controller.safety_distance is not None and not path.safety_filter:
        return (f"{who} does not implement the safety filter (asked for by "
                f"controller.safety_distance={sc.controller.safety_distance})")
    if sc.faults.active and not path.faults:
        return f"{who} does not implement sensor faults (asked for by {_fault_settings(sc)})"
    caps = intersect(path.loop, est.compiled if path.compiled else est.capabilities)
    return refusal(sc, caps, f"{who} (estimator.kind={est.kind})")


def _advice(why: str) -> str:
    return why + "; use `omniform simulate --trials N`"


def campaign_refusal(sc: Scenario) -> str | None:
    """Why no campaign path can run ``sc`` (``None`` if one can): see :func:`select_kernel`."""
    whys = [path_refusal(sc, p) for p in PATHS.values()]
    return None if any(w is None for w in whys) else _advice(whys[0])


def check_campaign_scenario(sc: Scenario) -> str | None:
    """Why the scalar kernel cannot run ``sc`` (``None`` if it can): :func:`path_refusal` of
    ``PATHS["scalar"]``, with the advice to use ``simulate``."""
    why = path_refusal(sc, PATHS["scalar"])
    return None if why is None else _advice(why)


#: Campaign kernels: ``auto`` and the paths of :data:`PATHS`: the vectorised
#: structure-of-arrays kernel, the scalar one, and the step-by-step path of the estimators
#: without a kernel block (:mod:`omniform.campaigns.stepwise`).
KERNELS = ("auto",) + tuple(PATHS)


def select_kernel(sc: Scenario, kernel: str = "auto", rng: str = "exact") -> tuple[str, str, list]:
    """The kernel and noise mode that run ``sc``, and notes on any substitution.

    ``auto`` takes the first path of :data:`PATHS` that accepts ``sc`` (:func:`path_refusal`):
    the structure-of-arrays kernel when it has a block for every component the scenario
    names, else the scalar kernel when the estimator and the controller have compiled blocks,
    else the step-by-step path (:mod:`omniform.campaigns.stepwise`: the reference loop batch
    by batch, e.g. for the particle filter), with a note saying why the earlier ones did not.
    A path that draws only the exact streams says so in the notes when asked for
    counter-based noise rather than change the numbers silently. Raises ``ValueError``
    naming what the asked-for path (``auto``: the first) does not run.
    """
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if rng not in RNG_MODES:
        raise ValueError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}")
    notes = []
    candidates = list(PATHS.values()) if kernel == "auto" else [PATHS[kernel]]
    first = None
    for path in candidates:
        why = path_refusal(sc, path)
        if why is None:
            if rng not in path.rng:
                notes.append(f"{path.title} draws the exact streams (rng = exact)")
            return path.name, rng if rng in path.rng else "exact", notes
        first = first or why
        if kernel == "auto":
            notes.append(f"not {path.title}: {why}")
    raise ValueError(_advice(first))


def kernel_compile_note(sc: Scenario, kernel: str = "auto", rng: str = "exact", where: str = "") -> bool:
    """The compile note (:func:`omniform.jit.compile_note`) of the kernel that runs ``sc``,
    before any of its arguments exist (a sweep, ahead of its workers): printed if numba's
    cache holds no machine code of that kernel at all (the kernel's noise mode is not told
    apart). ``where`` is added to what is compiled (``" on each worker"``)."""
    from .soa import soa_chunk

    try:
        name, _, _ = select_kernel(sc, kernel, rng)
    except ValueError:  # refused: the run says why, not the note
        return False
    if name == "stepwise":  # the estimator's own code announces itself
        return False
    what = "the vectorised campaign kernel" if name == "soa" else "the scalar campaign kernel"
    return compile_note(what + where, COMPILE_TIMES[f"campaign-{name}"],
                        soa_chunk if name == "soa" else run_chunk)


def check_campaign_size(sc: Scenario, trials: int, batch_size: int, record_every: int = 0,
                        to_disk: bool = True) -> None:
    """Refuse (``ScenarioError``) a campaign whose batch would not fit in memory.

    With ``to_disk`` the recorded time series go to the batch files, so one batch is held at a
    time; without it every batch's series are kept.
    """
    rows = min(batch_size, trials)
    need = campaign_bytes(sc, rows, record_every)
    if not to_disk and record_every > 0:
        need += campaign_bytes(sc, trials, record_every)
    check_run_size(
        need, f"a campaign batch of {rows} trials × {sc.steps} samples × {sc.q} followers",
        "lower duration, raise dt, use fewer followers, a smaller --batch-size or a larger "
        "--record-every")
    # the per-trial summaries of every batch are kept until the end
    check_run_size(
        trial_table_bytes(trials, len(leader_segments(sc))),
        f"the per-trial table of a campaign of {trials} trials", "run fewer trials")


class Tracts(NamedTuple):
    """The run's samples and the leader's tracts they fall in: the one computation the kernels,
    the campaign's summary and a sweep's aggregation all take them from.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Sample times ``k dt``, s.
    segs : list of dict
        The leader's tracts (:func:`~omniform.simulation.params.leader_segments`).
    seg_of_step : ndarray of int64, shape (K,)
        The tract of every sample (:func:`~omniform.simulation.params.tract_index`).
    """

    t: np.ndarray
    segs: list
    seg_of_step: np.ndarray

    @classmethod
    def of(cls, sc: Scenario) -> "Tracts":
        t = np.arange(sc.steps) * sc.dt
        segs = leader_segments(sc)
        return cls(t, segs, tract_index(t, [seg["t1"] for seg in segs], sc.dt).astype(np.int64))

    @property
    def steps(self) -> np.ndarray:
        """Samples per tract, shape (S,), float: what the per-tract means divide by."""
        return np.bincount(self.seg_of_step, minlength=len(self.segs)).astype(float)

    @property
    def rate_steps(self) -> np.ndarray:
        """Samples ``k >= 1`` per tract, shape (S,), float: those with a rate (a difference to
        the previous sample)."""
        return np.bincount(self.seg_of_step[1:], minlength=len(self.segs)).astype(float)


class KernelStatic(NamedTuple):
    """The kernels' run-constant inputs, by name (built by :func:`prepare_campaign`, read and
    never written by every batch).

    Attributes
    ----------
    t, segs, seg_of_step
        As in :class:`Tracts` (:attr:`tracts` gives them back as one).
    u_leader : ndarray, shape (K, 2)
        Leader input ``(v_L, omega_L)`` at every sample.
    fpar : ndarray
        Packed loop parameters (:func:`omniform.compiled.pack_params`).
    chol : ndarray, shape (q, 3, 3) or (0, 3, 3)
        Cholesky factors of ``Qd`` when the truth has process noise, else empty.
    d, Qd, R, s_des, gains : ndarray
        Marker offsets, process and measurement noise, desired states and base gains of the
        loop parameters, contiguous.
    leader_table, health, gate, blob
        The vectorised kernel's further inputs (:func:`~omniform.campaigns.soa.soa_static`);
        ``None`` for the scalar kernel.
    """

    t: np.ndarray
    u_leader: np.ndarray
    segs: list
    seg_of_step: np.ndarray
    fpar: np.ndarray
    chol: np.ndarray
    d: np.ndarray
    Qd: np.ndarray
    R: np.ndarray
    s_des: np.ndarray
    gains: np.ndarray
    leader_table: object = None
    health: object = None
    gate: object = None
    blob: object = None

    @property
    def tracts(self) -> Tracts:
        return Tracts(self.t, self.segs, self.seg_of_step)


def kernel_inputs(sc: Scenario, params: LoopParams):
    """Arrays the kernel needs that do not change within a run: ``t``, ``u_leader``, ``segs``,
    ``seg_of_step`` and ``fpar`` (as in :class:`KernelStatic`)."""
    t, segs, seg_of_step = Tracts.of(sc)
    u_leader = np.ascontiguousarray(leader_inputs(sc, t))
    fpar = pack_params(params, sc.sensor.sigma)
    return t, u_leader, segs, seg_of_step, fpar


def _config_hash(sc: Scenario, seed: int, indices, batch_size: int, record_every: int,
                 rng: str = "exact") -> str:
    blob = json.dumps(
        {"scenario": sc.to_dict(), "seed": seed, "trials": np.asarray(indices).tolist(),
         "batch_size": batch_size, "record_every": record_every,
         **({"rng": rng} if rng != "exact" else {})},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def scalar_constants(sc, params, static) -> RunConstants:
    """The scalar kernel's :class:`~omniform.campaigns.kernel.RunConstants` of ``sc``."""
    from .soa import blob_table

    f = sc.faults
    fault_par = (np.array([f.outlier_probability, f.outlier_sigma, f.spurious_probability,
                           f.drop_probability]) if f.active else np.zeros(0))
    return RunConstants(
        u_leader=static.u_leader, seg_of_step=static.seg_of_step,
        loop=loop_constants(params, static.fpar),  # fpar with the sensor's noise
        proc_chol=np.ascontiguousarray(static.chol, dtype=float), fault_par=fault_par,
        blob=blob_table(sc, static.t, params.q))


class _FaultDraws:
    """The draws of :class:`~omniform.sensing.faults.FaultInjector` from the trials' own fault
    streams (:data:`~omniform.simulation.closed_loop.STREAM_FAULTS`), in its order (each
    step: 4 q 3 uniforms, then 3 q normals), trials first."""

    def __init__(self, seed, idx, q):
        from ..simulation.closed_loop import STREAM_FAULTS, stream_generators

        self.gens = stream_generators(seed, idx, STREAM_FAULTS)
        self.q = q

    def chunk(self, steps):
        B, q = len(self.gens), self.q
        u = np.empty((B, steps, 4, q, 3))
        n = np.empty((B, steps, q, 3))
        for b, g in enumerate(self.gens):
            for c in range(steps):
                u[b, c] = g.random((4, q, 3))
                n[b, c] = g.standard_normal((q, 3))
        return u, n


_NO_FAULT_U = np.zeros((0, 1, 4, 1, 3))
_NO_FAULT_N = np.zeros((0, 1, 1, 3))
_NO_PROC = np.zeros((0, 1, 1, 3))


def _run_batch(sc, params, static, seed, idx, record_every, const=None):
    """Run one batch of trials through the scalar kernel; returns a dict of arrays (what a
    batch file holds, with the per-trial ``health`` counts)."""
    const = scalar_constants(sc, params, static) if const is None else const
    seg_of_step = static.seg_of_step
    q, K, S = params.q, sc.steps, len(static.segs)
    W = params.nis_window
    B = len(idx)
    leader, followers, prior = initial_state(sc, params, B, seed, idx)
    est = params.estimator
    x, Px = est.kernel_state(prior.belief)
    state = TrialState(
        leader=np.ascontiguousarray(leader, dtype=float),
        followers=np.ascontiguousarray(followers, dtype=float),
        s_prior=np.ascontiguousarray(x, dtype=float), P_prior=np.ascontiguousarray(Px, dtype=float),
        ctrl=initial_controller_state(params.controller, prior.s,
                                      np.broadcast_to(static.u_leader[0], (B, 2))),
        u_prev=np.zeros((B, q, 2)), unseen=np.zeros((B, q), dtype=np.int64),
        nis_ring=np.zeros((B, q, W)), dof_ring=np.zeros((B, q, W), dtype=np.int64))
    acc = Accumulators(
        acc_rho=np.zeros((B, S)), acc_form=np.zeros((B, S)), acc_loop=np.zeros((B, S, 5)),
        min_dist=np.full((B, S), np.inf), acc_nees=np.zeros(B), final_sq=np.zeros((B, 2)),
        nees_sum=np.zeros(K), det_j1=np.zeros((B, K)),
        health=np.zeros((B, len(HEALTH_COUNTS)), dtype=np.int64))
    streams = NoiseStreams([trial_seed_sequence(seed, int(i)) for i in idx], q,
                           [3, 3 if sc.truth.process_noise else 0])
    faults = _FaultDraws(seed, idx, q) if sc.faults.active else None
    Kr = (K - 1) // record_every + 1 if record_every > 0 else 1
    Br = B if record_every > 0 else 0
    rec = Records(
        every=int(record_every), s_true=np.zeros((Br, Kr, q, 3)), s_est=np.zeros((Br, Kr, q, 3)),
        P=np.zeros((Br, Kr, q, 3, 3)), u=np.zeros((Br, Kr, q, 2)), leader=np.zeros((Br, Kr, 3)),
        follower=np.zeros((Br, Kr, q, 3)), nis=np.zeros((Br, Kr, q)))
    for k0 in range(0, K, NOISE_CHUNK):
        steps = min(NOISE_CHUNK, K - k0)
        meas, proc = streams.chunk(steps)
        fu, fn = faults.chunk(steps) if faults is not None else (_NO_FAULT_U, _NO_FAULT_N)
        noise = Noise(meas=meas, proc=proc if proc is not None else _NO_PROC, fault_u=fu, fault_n=fn)
        args = (k0, const, state, noise, acc, rec)
        if k0 == 0:
            compile_note("the scalar campaign kernel", COMPILE_TIMES["campaign-scalar"], run_chunk, args)
        run_chunk(*args)
    det_j1 = acc.det_j1
    det_med = np.stack([np.median(np.abs(det_j1[:, seg_of_step == j]), axis=1) for j in range(S)], 1)
    out = dict(
        trial=np.asarray(idx, dtype=np.int64), acc_rho=acc.acc_rho, acc_form=acc.acc_form,
        acc_nees=acc.acc_nees, final_sq=acc.final_sq, det_med=det_med, nees_sum=acc.nees_sum,
        acc_loop=acc.acc_loop, min_dist=acc.min_dist, health=acc.health,
    )
    if record_every > 0:
        out.update(rec_s_true=rec.s_true, rec_s_est=rec.s_est, rec_P=rec.P, rec_u_follower=rec.u,
                   rec_leader_pose=rec.leader, rec_follower_pose=rec.follower, rec_nis=rec.nis)
    return out


def _loop_row(sums, count, rate_count, min_distance) -> dict:
    """:func:`~omniform.simulation.result.loop_row` from the kernel's sums (``acc_loop``)."""
    rc = max(rate_count, 1.0)
    return loop_row(sums[0] / count, sums[1] / count, sums[2] / count, sums[3] / rc, sums[4] / rc,
                    min_distance)


def _save_batch(path: Path, data: dict, campaign: str, bi: int) -> None:
    """Write a batch with its identity: the campaign's configuration hash and its index."""
    write_npz(path, {**data, "campaign": np.asarray(campaign), "batch_index": np.asarray(bi)})


#: Keys every batch file holds besides the recorded time series.
_BATCH_KEYS = ("trial", "acc_rho", "acc_form", "acc_nees", "final_sq", "det_med", "nees_sum",
               "acc_loop", "min_dist")
#: Per-trial health counts (B, 4), kept by the vectorised kernel.
_HEALTH_KEY = ("health",)


def _load_batch(path: Path, campaign: str, bi: int, idx, K: int, S: int, record_every: int):
    """A saved batch if it is this campaign's batch ``bi`` of trials ``idx``, else why not.

    Returns ``(data, None)`` or ``(None, reason)``; a batch is never taken on trust: it must
    open, carry this campaign's identity and index, hold exactly the expected trials and have
    arrays of the expected shapes.
    """
    from ..files import FileError, load_npz

    try:
        z = load_npz(path, "campaign batch")
    except FileError as exc:
        return None, str(exc)
    B = len(idx)
    if "campaign" not in z or str(z["campaign"]) != campaign:
        return None, f"{path} belongs to another campaign"
    if "batch_index" not in z or int(z["batch_index"]) != bi:
        return None, f"{path} is batch {int(z['batch_index']) if 'batch_index' in z else '?'}, not {bi}"
    missing = [k for k in _BATCH_KEYS if k not in z]
    if missing:
        return None, f"{path} lacks {', '.join(missing)}"
    if not np.array_equal(z["trial"], idx):
        return None, f"{path} holds other trials than {int(idx[0])}-{int(idx[-1])}"
    shapes = {"acc_rho": (B, S), "acc_form": (B, S), "acc_nees": (B,), "final_sq": (B, 2),
              "det_med": (B, S), "nees_sum": (K,), "acc_loop": (B, S, 5), "min_dist": (B, S)}
    for k, shape in shapes.items():
        if z[k].shape != shape:
            return None, f"{path}: {k} has shape {z[k].shape}, expected {shape}"
    if record_every > 0 and not all(f"rec_{k}" in z for k in _REC_KEYS):
        return None, f"{path} lacks the recorded time series"
    return z, None


_REC_KEYS = ("s_true", "s_est", "P", "u_follower", "leader_pose", "follower_pose", "nis")


@dataclass(frozen=True)
class CampaignSetup:
    """The inputs of a campaign that depend on its scenario only, built once by
    :func:`prepare_campaign` and read (never written) by every batch.

    Attributes
    ----------
    scenario : Scenario
        The scenario it was built for (checked by identity in :func:`run_campaign`).
    request : (str, str)
        The ``kernel`` and ``rng`` asked for; ``kernel``, ``rng`` and ``notes`` are what
        :func:`select_kernel` chose.
    params : LoopParams
    static : KernelStatic
        The kernel's run-constant arrays, the samples and tracts among them
        (``static.tracts``).
    """

    scenario: Scenario
    request: tuple
    kernel: str
    rng: str
    notes: list
    params: LoopParams
    static: KernelStatic


def prepare_campaign(sc: Scenario, kernel: str = "auto", rng: str = "exact") -> CampaignSetup:
    """Select the kernel (:func:`select_kernel`) and build the run-constant inputs of ``sc``:
    loop parameters, leader inputs and path, tracts, packed gains and thresholds. They depend
    on ``sc``, ``kernel`` and ``rng`` only, not on the seed or the trials."""
    chosen, rng_used, notes = select_kernel(sc, kernel, rng)
    params = LoopParams.from_scenario(sc)
    t, u_leader, segs, seg_of_step, fpar = kernel_inputs(sc, params)
    chol = np.linalg.cholesky(params.Qd) if sc.truth.process_noise else np.zeros((0, 3, 3))
    static = KernelStatic(
        t, u_leader, segs, seg_of_step, fpar, chol, np.ascontiguousarray(params.d),
        np.ascontiguousarray(params.Qd), np.ascontiguousarray(params.R),
        np.ascontiguousarray(params.s_r_des), np.ascontiguousarray(params.controller.base.k),
        *(soa_static(sc, params, u_leader, t) if chosen == "soa" else ()))
    return CampaignSetup(scenario=sc, request=(kernel, rng), kernel=chosen, rng=rng_used, notes=notes,
                         params=params, static=static)


def run_campaign(
    sc: Scenario,
    trials: int | None = None,
    seed: int | None = None,
    batch_size: int = 1024,
    record_every: int = 0,
    trial_indices=None,
    progress: Callable[[int, int], None] | None = None,
    out_dir=None,
    resume: bool = False,
    rng: str = "exact",
    kernel: str = "auto",
    threads: int | None = None,
    setup: "CampaignSetup | None" = None,
) -> CampaignResult:
    """Run Monte Carlo trials of ``sc`` with the compiled closed loop.

    Parameters
    ----------
    sc : Scenario
        Must use the noisy-angle sensor.
    trials, seed : int, optional
        Default to the scenario's.
    batch_size : int
        Trials held in memory at once (and the unit of saving and resuming).
    record_every : int
        Keep every ``record_every``-th sample of the time series (0: summaries only).
    trial_indices : sequence of int, optional
        Run only these trials of ``seed`` (replay).
    progress : callable, optional
        ``progress(done_trials, total_trials)`` after each batch.
    out_dir : path, optional
        Directory for the batch files ``batches/batch-NNNNN.npz``, each written atomically
        when its batch ends, so an interrupted campaign loses at most the running batch.
    resume : bool
        Reuse the batch files already in ``out_dir`` (the campaign's configuration must be the
        same: it is checked against ``out_dir/campaign.json``). The result is identical to that
        of an uninterrupted run.
    rng : {"exact", "counter"}
        ``exact``: each trial's numpy streams, the numbers of ``simulate``; ``counter``: the
        counter-based generator of :mod:`omniform.campaigns.rng`, drawn in place (faster).
    kernel : {"auto", "soa", "scalar"}
        See :func:`select_kernel`.
    threads : int, optional
        Threads over trial blocks (default: every core this process may use); results do not
        depend on it.
    setup : CampaignSetup, optional
        The run-constant inputs, from :func:`prepare_campaign` for this very ``sc``, ``kernel``
        and ``rng`` (a caller that runs many campaigns of one scenario builds them once).
    """
    from contextlib import nullcontext

    from ..files import OutputDir

    # the batch files' directory is owned (a file omniform did not write is never replaced),
    # or, inside the campaign command, the command's
    owner = nullcontext() if out_dir is None else OutputDir(out_dir, extend=True, command="campaign")
    with owner:
        return _run_campaign(sc, trials, seed, batch_size, record_every, trial_indices, progress,
                             out_dir, resume, rng, kernel, threads, setup)


def _run_campaign(sc, trials, seed, batch_size, record_every, trial_indices, progress, out_dir,
                  resume, rng, kernel, threads, setup) -> CampaignResult:
    """The body of :func:`run_campaign` (same arguments), inside the directory's ownership."""
    from .. import arguments as args

    sc = args.scenario(sc, "sc")
    if kernel not in KERNELS:
        raise args.ArgumentError(f"kernel must be {', '.join(KERNELS)}, got {kernel!r}"[:120])
    if rng not in RNG_MODES:
        raise args.ArgumentError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}"[:120])
    if setup is None:
        select_kernel(sc, kernel, rng)  # what no kernel runs is refused first
    elif setup.scenario is not sc or setup.request != (kernel, rng):
        raise ValueError("setup was prepared for another scenario, kernel or rng")
    batch_size = args.count("batch_size", batch_size, 1)
    record_every = args.count("record_every", record_every, 0)
    if threads is not None:
        threads = args.count("threads", threads, 1, args.MAX_WORKERS)
    args.callback("progress", progress)
    N, indices = args.run_trials(trials, trial_indices, sc.trials)
    seed = sc.seed if seed is None else args.seed(seed)
    check_campaign_size(sc, N, batch_size, record_every, to_disk=out_dir is not None)
    if indices is None:  # built once the campaign is known to fit
        indices = np.arange(N, dtype=np.int64)
    if setup is None:  # after the size check: the setup holds arrays as long as the run
        setup = prepare_campaign(sc, kernel, rng)
    kernel, rng, notes = setup.kernel, setup.rng, setup.notes
    params, static = setup.params, setup.static
    if kernel == "stepwise":  # the reference loop holds a batch's time series
        batch_size = min(batch_size, STEPWISE_BATCH)
    const = scalar_constants(sc, params, static) if kernel == "scalar" else None
    tracts = static.tracts
    t, segs, seg_of_step = tracts
    seg_steps, rate_steps = tracts.steps, tracts.rate_steps
    q, K = params.q, sc.steps
    S = len(segs)

    batch_dir = None
    if out_dir is not None:
        out = Path(out_dir)
        batch_dir = out / "batches"
        batch_dir.mkdir(parents=True, exist_ok=True)
        manifest = {"config": _config_hash(sc, seed, indices, batch_size, record_every, rng),
                    "trials": int(N), "batch_size": int(batch_size), "seed": seed}
        mpath = out / "campaign.json"
        if mpath.is_file():
            try:
                old = read_json(mpath, "campaign manifest")
            except FileError:
                old = {}
            old = old if isinstance(old, dict) else {}
            if old.get("config") != manifest["config"]:
                raise ValueError(
                    f"{out} holds a campaign with another configuration; "
                    "use a new --out directory (or --overwrite to discard it)"
                )
            if not resume and any(batch_dir.iterdir()):
                raise ValueError(f"{out} holds a partial campaign; pass --resume to continue it")
        write_json(mpath, manifest)

    n_threads = (threads or default_threads()) if kernel == "soa" else 1
    t_start = time.perf_counter()
    batches = []  # per-trial summaries of each batch (small); time series stay in the files
    recorded = []  # (batch path, rows) of the recorded time series when saved to files
    rec_in_memory = []
    resumed, recomputed = 0, []
    nees_sum = np.zeros(K)
    campaign_id = manifest["config"] if batch_dir is not None else ""
    for bi, b0 in enumerate(range(0, N, batch_size)):
        idx = indices[b0 : b0 + batch_size]
        path = batch_dir / f"batch-{bi:05d}.npz" if batch_dir is not None else None
        data = None
        if resume and path is not None and path.exists():
            data, why = _load_batch(path, campaign_id, bi, idx, K, S, record_every)
            if data is None:
                recomputed.append({"file": str(path), "reason": why})
            else:
                resumed += 1
        if data is None:
            if kernel == "soa":
                data = run_soa_batch(sc, params, static, seed, idx, record_every, rng,
                                     threads=n_threads)
            elif kernel == "stepwise":
                data = run_stepwise_batch(sc, params, static, seed, idx, record_every)
            else:
                data = _run_batch(sc, params, static, seed, idx, record_every, const)
            if path is not None:
                _save_batch(path, data, campaign_id, bi)
        nees_sum += data["nees_sum"]  # batch order, as in an uninterrupted run
        batches.append({k: data[k] for k in _BATCH_KEYS + _HEALTH_KEY if k != "nees_sum" and k in data})
        if record_every > 0:
            if path is not None:
                recorded.append((path, len(idx)))
            else:
                rec_in_memory.append({k: data[f"rec_{k}"] for k in _REC_KEYS})
        del data
        if progress is not None:
            progress(b0 + len(idx), N)
    wall = time.perf_counter() - t_start

    cat = {k: np.concatenate([b[k] for b in batches]) for k in
           ("trial", "acc_rho", "acc_form", "acc_nees", "final_sq", "det_med", "acc_loop", "min_dist")}
    nees_mean_k = nees_sum / N
    lo, hi = nees_band(N, 3 * q)
    seg_rows = []
    for j, seg in enumerate(segs):
        count = seg_steps[j] * q
        if count == 0:
            continue
        seg_rows.append(
            tract_row(
                seg, nees_mean_k[seg_of_step == j], (lo, hi),
                cat["acc_rho"][:, j].sum() / (N * count), cat["acc_form"][:, j].sum() / (N * count),
                cat["det_med"][:, j],
                _loop_row(cat["acc_loop"][:, j].sum(axis=0), N * count,
                          N * q * rate_steps[j], cat["min_dist"][:, j].min()),
            )
        )
    trials_tab = {
        "trial": cat["trial"],
        "seed": np.full(N, seed, dtype=np.int64),
        "finite": np.ones(N, dtype=np.int64),
        "nees_mean": cat["acc_nees"] / K,
        "rho_error_final": np.sqrt(cat["final_sq"][:, 0] / q),
        "formation_error_final": np.sqrt(cat["final_sq"][:, 1] / q),
    }
    columns = list(TRIAL_COLUMNS)
    for j in range(S):
        count = seg_steps[j] * q
        for name, arr in (("rho_rms", np.sqrt(cat["acc_rho"][:, j] / count)),
                          ("formation_rms", np.sqrt(cat["acc_form"][:, j] / count)),
                          ("det_j_median_abs", cat["det_med"][:, j])):
            key = f"{name}_{j}"
            trials_tab[key] = arr
            columns.append(key)
    if all("health" in b for b in batches):
        health = np.concatenate([b["health"] for b in batches])
        for j, name in enumerate(HEALTH_COUNTS):
            trials_tab[f"{name}_steps"] = health[:, j].astype(np.int64)
            columns.append(f"{name}_steps")
    finite = np.ones(N, dtype=bool)
    for key in columns:
        if trials_tab[key].dtype.kind == "f":
            finite &= np.isfinite(trials_tab[key])
    trials_tab["finite"] = finite.astype(np.int64)
    ts = None
    if record_every > 0:
        ts = {"t": t[::record_every]}
        if batch_dir is not None:
            ts.update(_gather_series(batch_dir, recorded))
        else:
            for k in _REC_KEYS:
                ts[k] = np.concatenate([b[k] for b in rec_in_memory])
    summary = {
        "scenario": sc.name,
        "trials": N,
        "followers": q,
        "seed": seed,
        "steps": K,
        "dt": sc.dt,
        "batch_size": batch_size,
        "batches_resumed": resumed,
        "kernel": kernel,
        "rng": rng,
        "threads": n_threads,
        **({"notes": notes} if notes else {}),
        "batches_recomputed": recomputed,
        "nonfinite_trials": [int(i) for i in cat["trial"][~finite]],
        "follower_steps": int(N) * int(K) * int(q),
        "wall_time_s": wall,
        "ns_per_follower_step": wall / max(1, N * K * q) * 1e9,
        "nees_band": [lo, hi],
        "nees_in_band": float(np.mean((nees_mean_k >= lo) & (nees_mean_k <= hi))),
        "segments": seg_rows,
        **_loop_row(cat["acc_loop"].sum(axis=(0, 1)), N * K * q, N * q * (K - 1),
                    cat["min_dist"].min()),
    }
    return CampaignResult(summary=summary, trials=trials_tab, nees=nees_mean_k, timeseries=ts, columns=columns)


def _gather_series(batch_dir: Path, recorded) -> dict:
    """The recorded time series of all batches as memory-mapped arrays on disk.

    Each batch's series are copied, one array at a time, into ``batch_dir/series-<key>.npy``,
    so memory holds one batch's array at most, whatever the number of trials.
    """
    from numpy.lib.format import open_memmap

    out = {}
    N = sum(n for _, n in recorded)
    for k in _REC_KEYS:
        dest = None
        row = 0
        for path, n in recorded:
            with np.load(path) as z:
                a = z[f"rec_{k}"]
            if dest is None:
                dest = open_memmap(batch_dir / f"series-{k}.npy", mode="w+", dtype=a.dtype,
                                   shape=(N,) + a.shape[1:])
            dest[row : row + n] = a
            row += n
            del a
        dest.flush()
        out[k] = dest
    return out
