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
from ..estimation.base import Capabilities, intersect, refusal
from ..estimation.registry import make_estimator
from ..files import FileError, read_json, write_json, write_npz
from ..scenarios import Scenario
from ..scenarios.limits import campaign_bytes, check_run_size, trial_table_bytes
from ..simulation.closed_loop import NOISE_CHUNK, NoiseStreams, initial_state, trial_seed_sequence
from ..simulation.params import LoopParams, leader_inputs, leader_segments, tract_index
from ..simulation.result import loop_row, tract_row
from ..compiled import initial_controller_state, pack_controller, pack_params
from .kernel import run_chunk
from ..jit import COMPILE_TIMES, compile_note
from .soa import HEALTH_COUNTS, RNG_MODES, default_threads, run_soa_batch, soa_refusal, soa_static

__all__ = ["CampaignResult", "run_campaign", "CampaignSetup", "prepare_campaign", "TRIAL_COLUMNS", "kernel_inputs", "check_campaign_scenario",
           "check_campaign_size", "Tracts", "KernelStatic"]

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


#: Sensors the kernel simulates.
KERNEL_SENSORS = ("angles",)
#: Whether the kernel injects sensor faults.
KERNEL_FAULTS = False
#: Loop features the kernel implements around the estimator's block: no gate, hence no
#: refused or missing measurements and no lost followers.
KERNEL_CAPABILITIES = Capabilities(covariance_repair=True, range_floor=True)


def campaign_refusal(sc: Scenario) -> str | None:
    """Why no compiled loop can run ``sc`` (``None`` if one can): see :func:`select_kernel`."""
    if soa_refusal(sc) is None:
        return None
    return check_campaign_scenario(sc)


def check_campaign_scenario(sc: Scenario) -> str | None:
    """Why the scalar kernel cannot run ``sc`` (``None`` if it can).

    The kernel simulates the sensors of :data:`KERNEL_SENSORS` (and faults if
    :data:`KERNEL_FAULTS`); of the estimator it runs the compiled block, and refuses every
    feature the scenario turns on that the estimator's compiled declaration does not list
    (:func:`omniform.estimation.base.refusal`). Everything refused runs in ``omniform simulate``.
    """
    if sc.sensor.kind not in KERNEL_SENSORS:
        return (f"campaigns run the sensors {', '.join(KERNEL_SENSORS)}; use `omniform simulate` "
                f"for sensor.kind={sc.sensor.kind}")
    if sc.faults.active and not KERNEL_FAULTS:
        return "campaigns do not inject sensor faults; use `omniform simulate --trials N` for them"
    est = make_estimator(sc.estimator)
    if est.compiled is None:
        return (f"estimator.kind={est.kind} has no compiled path for campaigns; "
                "use `omniform simulate --trials N`")
    why = refusal(sc, intersect(KERNEL_CAPABILITIES, est.compiled),
                  f"the campaign kernel (estimator.kind={est.kind})")
    if why is not None:
        return why + "; use `omniform simulate --trials N`"
    from ..control import controller_class

    if not controller_class(sc.controller.kind).capabilities.compiled:
        return (f"controller.kind {sc.controller.kind!r} has no compiled block; "
                "use `omniform simulate`")
    return None


#: Campaign kernels: the vectorised structure-of-arrays kernel and the scalar one.
KERNELS = ("auto", "soa", "scalar")


def select_kernel(sc: Scenario, kernel: str = "auto", rng: str = "exact") -> tuple[str, str, list]:
    """The kernel and noise mode that run ``sc``, and notes on any substitution.

    ``auto`` takes the structure-of-arrays kernel when it has a block for every component the
    scenario names (:data:`omniform.campaigns.soa.BLOCKS`), the scalar kernel otherwise. The
    scalar kernel draws only the exact streams: asked for counter-based noise it says so in
    the notes rather than change the numbers silently. Raises ``ValueError`` naming what no
    kernel can run.
    """
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if rng not in RNG_MODES:
        raise ValueError(f"rng must be one of {', '.join(RNG_MODES)}, got {rng!r}")
    why_soa = soa_refusal(sc)
    notes = []
    if kernel in ("auto", "soa") and why_soa is None:
        return "soa", rng, notes
    if kernel == "soa":
        raise ValueError(why_soa)
    why = check_campaign_scenario(sc)
    if why:
        raise ValueError(why_soa if kernel == "auto" and why_soa else why)
    if kernel == "auto":
        notes.append(f"scalar kernel: {why_soa}")
    if rng != "exact":
        notes.append("the scalar kernel draws the exact streams (rng = exact)")
    return "scalar", "exact", notes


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
    ccode, cpar
        The packed controller (:func:`omniform.compiled.pack_controller`).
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
    ccode: object
    cpar: object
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


def _run_batch(sc, params, static, seed, idx, record_every):
    """Run one batch of trials; returns a dict of arrays (what a batch file holds)."""
    u_leader, seg_of_step, chol = static.u_leader, static.seg_of_step, static.chol
    q, K, S = params.q, sc.steps, len(static.segs)
    B = len(idx)
    leader, followers, prior = initial_state(sc, params, B, seed, idx)
    est = params.estimator
    x, Px = est.kernel_state(prior.belief)
    s_prior, P_prior = np.ascontiguousarray(x), np.ascontiguousarray(Px)
    epar = np.ascontiguousarray(est.kernel_params(), dtype=float)
    ctrl = initial_controller_state(params.controller, prior.s, np.broadcast_to(u_leader[0], (B, 2)))
    u_prev = np.zeros((B, q, 2))
    acc_loop = np.zeros((B, S, 5))
    min_dist = np.full((B, S), np.inf)
    streams = NoiseStreams([trial_seed_sequence(seed, int(i)) for i in idx], q,
                           [3, 3 if sc.truth.process_noise else 0])
    det_j1 = np.zeros((B, K))
    ar, af, an, fin = np.zeros((B, S)), np.zeros((B, S)), np.zeros(B), np.zeros((B, 2))
    nees_sum = np.zeros(K)
    Kr = (K - 1) // record_every + 1 if record_every > 0 else 1
    Br = B if record_every > 0 else 0
    rec = dict(
        s_true=np.zeros((Br, Kr, q, 3)), s_est=np.zeros((Br, Kr, q, 3)),
        P=np.zeros((Br, Kr, q, 3, 3)), u_follower=np.zeros((Br, Kr, q, 2)),
        leader_pose=np.zeros((Br, Kr, 3)), follower_pose=np.zeros((Br, Kr, q, 3)),
        nis=np.zeros((Br, Kr, q)),
    )
    empty_noise = np.zeros((0, 1, 1, 3))
    for k0 in range(0, K, NOISE_CHUNK):
        steps = min(NOISE_CHUNK, K - k0)
        meas, proc = streams.chunk(steps)
        args = (
            k0, u_leader, seg_of_step, leader, followers, s_prior, P_prior,
            meas, chol, proc if proc is not None else empty_noise,
            static.d, static.Qd, static.R, static.s_des, static.gains, static.fpar,
            ar, af, an, fin, nees_sum, det_j1,
            record_every, rec["s_true"], rec["s_est"], rec["P"], rec["u_follower"],
            rec["leader_pose"], rec["follower_pose"], rec["nis"], est.kernel_id, epar,
            static.ccode, static.cpar, ctrl, u_prev, acc_loop, min_dist,
        )
        if k0 == 0:
            compile_note("the scalar campaign kernel", COMPILE_TIMES["campaign-scalar"], run_chunk, args)
        run_chunk(*args)
    det_med = np.stack([np.median(np.abs(det_j1[:, seg_of_step == j]), axis=1) for j in range(S)], 1)
    out = dict(
        trial=np.asarray(idx, dtype=np.int64), acc_rho=ar, acc_form=af, acc_nees=an,
        final_sq=fin, det_med=det_med, nees_sum=nees_sum, acc_loop=acc_loop, min_dist=min_dist,
    )
    if record_every > 0:
        out.update({f"rec_{k}": v for k, v in rec.items()})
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
        *pack_controller(params.controller, params.safety),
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
    if kernel not in ("auto", "soa", "scalar"):
        raise args.ArgumentError(f"kernel must be auto, soa or scalar, got {kernel!r}"[:120])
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
            else:
                data = _run_batch(sc, params, static, seed, idx, record_every)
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
