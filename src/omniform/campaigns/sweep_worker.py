"""What a sweep runs on a Dask worker: its tasks, the per-process cache of grid points and the
plugin that loads the compiled kernel once per worker.

A task is a block of trials of one grid point. What does not depend on the trials -- the
validated scenario and its :class:`~omniform.campaigns.engine.CampaignSetup` (loop parameters,
leader path, packed gains) -- is built by the first task of a grid point that a worker runs
and kept for the next ones (:func:`point_setup`); the kernel's machine code is loaded from
numba's cache by :class:`WarmUp` when the worker joins, not by its first task. Only the
per-trial rows travel back.

This module imports :mod:`distributed`; :mod:`omniform.campaigns.sweep` imports it only when
a sweep runs.
"""

from __future__ import annotations

import time
from collections import OrderedDict

import numpy as np
from distributed import WorkerPlugin

from ..scenarios import Scenario

__all__ = ["run_task", "point_setup", "WarmUp", "SETUP_CACHE_SIZE"]

#: Grid points whose setup a worker process keeps (least recently used dropped first).
SETUP_CACHE_SIZE = 32
_SETUPS: OrderedDict = OrderedDict()


def point_setup(key: str, scenario: dict, rng: str):
    """The campaign setup of grid point ``key`` (``scenario`` as a dict), built on first use
    in this process and then reused: the setup is read-only to the kernel, so every task of
    the point gets the numbers a fresh build would give (``tests/test_sweep_setup.py``)."""
    from .engine import prepare_campaign

    hit = _SETUPS.get(key)
    if hit is None:
        hit = prepare_campaign(Scenario.model_validate(scenario), "auto", rng)
        _SETUPS[key] = hit
        while len(_SETUPS) > SETUP_CACHE_SIZE:
            _SETUPS.popitem(last=False)
    else:
        _SETUPS.move_to_end(key)
    return hit


def run_task(key: str, scenario: dict, seed: int, trials: np.ndarray, rng: str) -> dict:
    """One task: the trials ``trials`` of grid point ``key``, on one thread of this worker.

    Returns the per-trial columns (``col_<name>``), the per-step NEES sum over these trials,
    the time spent in the campaign's batch loop (``wall_time_s``) and in this function
    (``task_s``), the CPU time of this thread in the function (``task_cpu_s``) and in the
    campaign (``campaign_cpu_s``), and the kernel's name.
    """
    from .engine import run_campaign

    t0, c0 = time.perf_counter(), time.thread_time()
    setup = point_setup(key, scenario, rng)
    c1 = time.thread_time()
    res = run_campaign(setup.scenario, seed=seed, trial_indices=trials, rng=rng, threads=1,
                       batch_size=max(1, len(trials)), setup=setup)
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
    worker included). A failure is recorded, not raised: the tasks then report it.
    """

    name = "omniform-warm-up"

    def __init__(self, scenario: dict, rng: str):
        self.scenario = scenario
        self.rng = rng
        self.seconds = None
        self.error = None

    def setup(self, worker=None):
        from .engine import run_campaign

        t0 = time.perf_counter()
        try:
            sc = Scenario.model_validate(self.scenario)
            tiny = Scenario.model_validate({**self.scenario, "duration": 2 * sc.dt})
            run_campaign(tiny, trials=1, seed=0, rng=self.rng, threads=1)
        except Exception as exc:  # noqa: BLE001 - the tasks raise it where it is seen
            self.error = repr(exc)
        self.seconds = time.perf_counter() - t0
