"""What a sweep runs on a Dask worker: its tasks, the per-process cache of grid points' setups
and the plugin that loads the compiled kernel once per worker.

A task is a block of trials of one grid point. What does not depend on the trials -- the
validated scenario and its :class:`~omniform.campaigns.engine.CampaignSetup` (loop parameters,
leader path, packed gains) -- is built by the first task of a grid point that a worker runs
and kept for the next ones (:func:`point_setup`), keyed on what the setup is built from (the
scenario and the noise mode), so tasks of any seed, trials and task size share it; the
kernel's machine code is loaded from numba's cache by :class:`WarmUp` when the worker joins,
not by its first task. Only the per-trial rows travel back.

This module imports :mod:`distributed`; :mod:`omniform.campaigns.sweep` imports it only when
a sweep runs.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import OrderedDict

import numpy as np
from distributed import WorkerPlugin

from ..scenarios import Scenario

__all__ = ["run_task", "point_setup", "setup_key", "WarmUp", "warm_up_report", "SETUP_CACHE_SIZE"]

#: Grid points whose setup a worker process keeps (least recently used dropped first).
SETUP_CACHE_SIZE = 32
_SETUPS: OrderedDict = OrderedDict()
#: The kernel a sweep asks for (the setup depends on it, the scenario and the noise mode).
KERNEL = "auto"


def setup_key(scenario: dict, rng: str) -> str:
    """The cache key of a setup: a digest of exactly what :func:`prepare_campaign
    <omniform.campaigns.engine.prepare_campaign>` builds it from (the scenario, the kernel
    and the noise mode), so it cannot disagree with the setup it names."""
    blob = json.dumps({"scenario": scenario, "kernel": KERNEL, "rng": rng}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def point_setup(scenario: dict, rng: str):
    """The campaign setup of the grid point ``scenario`` (a dict), built on first use in this
    process and then reused, the :data:`SETUP_CACHE_SIZE` most recently used kept: the setup
    is read-only to the kernel, so every task of the point gets the numbers a fresh build
    would give (``tests/test_sweep_setup.py``)."""
    from .engine import prepare_campaign

    key = setup_key(scenario, rng)
    hit = _SETUPS.get(key)
    if hit is None:
        hit = prepare_campaign(Scenario.model_validate(scenario), KERNEL, rng)
        _SETUPS[key] = hit
        while len(_SETUPS) > SETUP_CACHE_SIZE:
            _SETUPS.popitem(last=False)
    else:
        _SETUPS.move_to_end(key)
    return hit


def run_task(scenario: dict, seed: int, trials: np.ndarray, rng: str) -> dict:
    """One task: the trials ``trials`` of seed ``seed`` at grid point ``scenario``, on one
    thread of this worker.

    Returns the per-trial columns (``col_<name>``), the per-step NEES sum over these trials,
    the time spent in the campaign's batch loop (``wall_time_s``) and in this function
    (``task_s``), the CPU time of this thread in the function (``task_cpu_s``) and in the
    campaign (``campaign_cpu_s``), and the kernel's name.
    """
    from .engine import run_campaign

    t0, c0 = time.perf_counter(), time.thread_time()
    setup = point_setup(scenario, rng)
    c1 = time.thread_time()
    res = run_campaign(setup.scenario, seed=seed, trial_indices=trials, rng=rng, kernel=KERNEL,
                       threads=1, batch_size=max(1, len(trials)), setup=setup)
    c2 = time.thread_time()
    out = {f"col_{c}": res.trials[c] for c in res.columns}
    out["nees_sum"] = res.nees * len(trials)
    out["wall_time_s"] = np.array(res.summary["wall_time_s"])
    out["kernel"] = np.array(res.summary["kernel"])
    out["campaign_cpu_s"] = np.array(c2 - c1)
    out["task_s"] = np.array(time.perf_counter() - t0)
    out["task_cpu_s"] = np.array(time.thread_time() - c0)
    return out


class WarmUp(WorkerPlugin):
    """Load the compiled kernel of a sweep on every worker when it joins the cluster.

    The first call of a numba function in a process initialises numba's registries and loads
    the machine code from the cache (about 1 s); without this plugin the first task of every
    worker pays it. ``setup`` runs a two-step, one-trial campaign of the sweep's first grid
    point in the worker, which loads exactly the kernel specialisation the tasks call. It
    runs on the workers present at registration and on any that join later (a restarted
    worker included). With ``quiet_compile`` (the workers of the sweep's own local cluster,
    for which the sweep itself says that the kernel is being compiled) the workers print no
    compile note of their own.

    ``setup`` never raises (a raising plugin is only logged on a worker that joins later):
    it records how long it took (``seconds``) and what failed (``error``, ``None`` if
    nothing), and the sweep reads both from every worker (:func:`warm_up_report`): it
    reports the time in its summary and stops, naming the worker and the error, if any
    warm-up failed.
    """

    name = "omniform-warm-up"

    def __init__(self, scenario: dict, rng: str, quiet_compile: bool = False):
        self.scenario = scenario
        self.rng = rng
        self.quiet_compile = quiet_compile
        self.seconds = None
        self.error = None

    def setup(self, worker=None):
        import os

        from .engine import run_campaign

        if self.quiet_compile:  # the sweep said it (the workers of a local cluster)
            os.environ["OMNIFORM_QUIET_COMPILE"] = "1"
        t0 = time.perf_counter()
        try:
            sc = Scenario.model_validate(self.scenario)
            tiny = Scenario.model_validate({**self.scenario, "duration": 2 * sc.dt})
            run_campaign(tiny, trials=1, seed=0, rng=self.rng, kernel=KERNEL, threads=1)
        except Exception as exc:  # noqa: BLE001 - reported by the sweep through warm_up_report
            from ..optional import missing_module_message

            hint = missing_module_message(exc) if isinstance(exc, ImportError) else None
            self.error = f"{type(exc).__name__}: {exc}" + (f" ({hint})" if hint else "")
        self.seconds = time.perf_counter() - t0


def warm_up_report(name: str, dask_worker=None) -> dict | None:
    """What the warm-up plugin registered as ``name`` recorded on this worker (run with
    ``client.run``): ``{"seconds", "error"}``, or ``None`` if the plugin is not there."""
    plugin = dask_worker.plugins.get(name)
    if plugin is None:
        return None
    return {"seconds": plugin.seconds, "error": plugin.error}
