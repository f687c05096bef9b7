"""Generated formation shapes: the same scenario with any number of followers."""

from __future__ import annotations

import numpy as np

from .config import Scenario

__all__ = ["formation_targets", "with_followers"]


def formation_targets(shape: str, q: int, spacing: float, half_angle: float = np.pi / 4) -> np.ndarray:
    """Desired ``(rho, psi)`` of ``q`` followers on a shape, in the leader's frame.

    * ``wedge``: followers alternate right/left behind the leader; rank ``r = ceil(i / 2)``
      sits at ``rho = r spacing``, ``psi = +-(pi - half_angle)``.
    * ``line``: a column behind the leader, ``rho = i spacing``, ``psi = pi``.
    * ``circle``: evenly spread around the leader, starting behind it, on a radius such that
      neighbours are at least ``spacing`` apart.

    Returns
    -------
    ndarray, shape (q, 2)
    """
    if q < 1:
        raise ValueError(f"a formation needs at least one follower, got q = {q}")
    i = np.arange(1, q + 1)
    if shape == "wedge":
        rank = np.ceil(i / 2)
        side = np.where(i % 2 == 1, -1.0, 1.0)
        return np.column_stack([rank * spacing, side * (np.pi - half_angle)])
    if shape == "line":
        return np.column_stack([i * spacing, np.full(q, np.pi)])
    if shape == "circle":
        radius = max(spacing, q * spacing / (2 * np.pi))
        psi = np.pi + 2 * np.pi * (i - 1) / q
        return np.column_stack([np.full(q, radius), np.pi - np.mod(np.pi - psi, 2 * np.pi)])
    raise ValueError(f"unknown formation shape {shape!r}: use wedge, line or circle")


def with_followers(sc: Scenario, q: int, shape: str | None = None) -> Scenario:
    """The scenario with ``q`` followers placed on its generated formation shape.

    The desired states come from :func:`formation_targets`, the initial states are the desired
    ones plus ``formation.initial_offset``, every follower gets ``formation.d``. Per-follower
    gains and covariances are taken from the scenario's first row.
    """
    f = sc.formation if shape is None else sc.formation.model_copy(update={"shape": shape})
    targets = formation_targets(f.shape, q, f.spacing, f.half_angle)
    off = np.asarray(f.initial_offset)
    s0 = np.column_stack([targets[:, 0] + off[0], targets[:, 1] + off[1], np.full(q, off[2])])
    data = sc.to_dict()
    data["formation"] = f.model_dump(mode="json")
    data["followers"] = {"d": [f.d], "s0": s0.tolist(), "s_des": targets.tolist()}
    data["controller"]["k"] = [data["controller"]["k"][0]]
    for key in ("P0_diag", "Q_diag", "R_diag"):
        data["estimator"][key] = [data["estimator"][key][0]]
    return Scenario.model_validate(data)
