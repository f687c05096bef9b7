"""The files of a campaign's output directory (``omniform campaign --out DIR``).

:func:`write_campaign` writes what a local campaign leaves beside its batches;
:func:`write_distributed_campaign` what a campaign run as tasks on a Dask cluster leaves beside
its tasks (one grid point of :func:`~omniform.campaigns.sweep.run_sweep`). Each file is
written atomically, ``summary.json`` (strict JSON) last, so a directory with a summary is whole.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

__all__ = ["write_campaign", "write_distributed_campaign"]


def write_campaign(out, sc, res) -> None:
    """Write a finished campaign's files into ``out``.

    Parameters
    ----------
    out : path
        The campaign's directory (its batches already saved there by ``run_campaign``).
    sc : Scenario
    res : CampaignResult

    Writes ``scenario.yaml``, ``trials.csv`` (one row per trial, with its seed), ``nees.npz``
    (``t``, average ``nees``), with ``res.timeseries`` ``timeseries.npz`` (the memory-mapped
    ``batches/series-*.npy`` it was gathered from are then removed), and ``summary.json``.
    """
    from ..files import write_json, write_npz, write_text

    out = Path(out)
    write_text(out / "scenario.yaml", yaml.safe_dump(sc.to_dict(), sort_keys=False))
    write_text(out / "trials.csv", res.trials_csv())
    write_npz(out / "nees.npz", {"t": np.arange(res.nees.size) * sc.dt, "nees": res.nees})
    if res.timeseries is not None:
        # memory-mapped series are written in chunks
        write_npz(out / "timeseries.npz", res.timeseries, compressed=True, level=1)
        for p in (out / "batches").glob("series-*.npy"):
            p.unlink()
    write_json(out / "summary.json", res.summary)


def write_distributed_campaign(out, sc, res, rng: str, scheduler: str) -> dict:
    """Write the files of a campaign run as tasks on a Dask cluster and return its summary.

    Parameters
    ----------
    out : path
        The campaign's directory (its tasks already saved there by ``run_sweep``).
    sc : Scenario
    res : SweepResult
        The sweep of no axes (one grid point) that ran the campaign.
    rng : str
        The noise kind the campaign ran with (``counter`` or ``exact``).
    scheduler : str
        The Dask scheduler's address.

    Returns
    -------
    dict
        ``summary.json``: scenario, seed, rng, scheduler, the sweep's counts and timings and the
        grid point's summary. ``trials.csv`` holds the point's per-trial table.
    """
    from ..files import write_json, write_text

    out = Path(out)
    point = res.points[0]["summary"]
    summary = {"scenario": sc.name, "seed": res.summary["seed"], "rng": rng,
               "scheduler": scheduler, **{k: v for k, v in res.summary.items() if k not in ("axes",)},
               **point}
    tab = res.trials[0]
    cols = list(tab)
    lines = [",".join(cols)] + [
        ",".join(repr(float(tab[c][r])) if tab[c].dtype.kind == "f" else str(int(tab[c][r])) for c in cols)
        for r in range(len(tab["trial"]))
    ]
    write_text(out / "trials.csv", "\n".join(lines) + "\n")
    write_json(out / "summary.json", summary)  # strict JSON, last
    return summary
