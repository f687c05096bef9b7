"""Checks of the arguments of omniform's public functions, shared with the command line.

The documented entry points (:func:`omniform.simulate`, :func:`omniform.campaign`,
:class:`omniform.FormationNode`, :func:`omniform.replay`, :func:`omniform.campaigns.run_sweep`)
take what the command line takes and refuse what it refuses, with the package's own errors:
:class:`ArgumentError` (a :class:`ValueError`) for a value out of range, and
:class:`ArgumentTypeError` (also a :class:`TypeError`) for a value of the wrong kind; each
message names the argument. Nothing is converted silently: ``trials=2.5``, ``trials=True`` and
``trials="3"`` are refused, not rounded or parsed.

Bounds shared by every command and function:

* a root seed lies in ``0 .. MAX_SEED`` (``2**63 - 1``: the seed field of a scenario);
* a trial number lies in ``0 .. MAX_TRIAL`` (``2**32 - 1``: the counter-based generator keys
  a trial on 32 bits, so trials ``i`` and ``i + 2**32`` would draw the same noise);
* threads and worker processes lie in ``1 .. MAX_WORKERS``.

The two error classes live in :mod:`omniform.errors`, below every package, so that the modules
these checks call (the scenario loader among them) raise them without importing this module.
"""

from __future__ import annotations

import math
import numbers
import os

import numpy as np

from .errors import ArgumentError, ArgumentTypeError

__all__ = ["ArgumentError", "ArgumentTypeError", "MAX_SEED", "MAX_TRIAL", "MAX_WORKERS", "MAX_BLOCK",
           "integer", "seed", "count", "trial_indices", "run_trials", "scenario", "real",
           "callback"]

#: Largest root seed (the scenario's ``seed`` field is a signed 64-bit integer).
MAX_SEED = 2**63 - 1
#: Largest trial number (the counter-based generator keys a trial on 32 bits).
MAX_TRIAL = 2**32 - 1
#: Most threads or local worker processes one run may ask for.
MAX_WORKERS = 1024
#: Most trials in one batch or task (a batch is held in memory whole).
MAX_BLOCK = 10**7




def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def integer(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as a Python ``int`` if it is an integer (``int`` or a numpy integer, not a
    boolean, a float or text) within ``minimum .. maximum``; else :class:`ArgumentTypeError`
    or :class:`ArgumentError` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        kind = "a boolean" if isinstance(value, (bool, np.bool_)) else type(value).__name__
        raise ArgumentTypeError(f"{name} must be an integer, got {kind} {_shown(value)}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ArgumentError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ArgumentError(f"{name} must be <= {maximum}, got "
                            + (str(value) if value < 10**30 else f"an integer of {len(str(value))} digits"))
    return value


def seed(value, name: str = "seed") -> int:
    """A root seed: an integer in ``0 .. MAX_SEED``."""
    return integer(name, value, 0, MAX_SEED)


def count(name: str, value, minimum: int = 1, maximum: int | None = None) -> int:
    """A count (trials, batch size, threads): an integer of at least ``minimum``."""
    return integer(name, value, minimum, maximum)


def real(name: str, value, finite: bool = True) -> float:
    """A real number (``int``, ``float`` or a numpy number; not a boolean, text or complex)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        kind = "a boolean" if isinstance(value, (bool, np.bool_)) else type(value).__name__
        raise ArgumentTypeError(f"{name} must be a real number, got {kind} {_shown(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise ArgumentError(f"{name} must be a finite number, got an integer of "
                            f"{len(str(abs(int(value))))} digits") from None
    if finite and not math.isfinite(x):
        raise ArgumentError(f"{name} must be finite, got {x}")
    return x


#: Longest list of trial numbers accepted (the same as the command line's).
MAX_TRIAL_LIST = 10**7


def trial_indices(value, name: str = "trial_indices") -> np.ndarray:
    """Trial numbers: a non-empty 1-D sequence of distinct integers in ``0 .. MAX_TRIAL``, as
    an ``int64`` array (in the order given)."""
    if isinstance(value, (str, bytes, dict, set, frozenset)) or np.isscalar(value):
        raise ArgumentTypeError(f"{name} must be a sequence of trial numbers, got "
                                f"{type(value).__name__} {_shown(value)}")
    try:
        n = len(value)
    except TypeError:
        raise ArgumentTypeError(f"{name} must be a sequence of trial numbers, got "
                                f"{type(value).__name__}") from None
    if n == 0:
        raise ArgumentError(f"{name} must name at least one trial, got an empty sequence")
    if n > MAX_TRIAL_LIST:
        raise ArgumentError(f"{name} names {n} trials, more than {MAX_TRIAL_LIST}")
    try:
        arr = value if isinstance(value, np.ndarray) else np.asarray(value)
    except (OverflowError, ValueError):  # integers beyond 64 bits, ragged nesting
        arr = np.asarray(value, dtype=object) if not _ragged(value) else None
    if arr is None or arr.ndim != 1:
        raise ArgumentError(f"{name} must be a flat sequence of trial numbers"
                            + ("" if arr is None else f", got shape {arr.shape}"))
    if arr.dtype.kind in "iu":
        bad = (arr < 0) | (arr > MAX_TRIAL)
        if bad.any():
            raise ArgumentError(f"{name}: trial numbers must lie in 0..{MAX_TRIAL}, got "
                                f"{[int(v) for v in arr[bad][:3]]}")
        out = arr.astype(np.int64)
    else:
        out = np.array([integer(f"{name}[{i}]", v, 0, MAX_TRIAL) for i, v in enumerate(arr.tolist())],
                       dtype=np.int64)
    uniq, counts = np.unique(out, return_counts=True)
    if uniq.size != out.size:
        dup = uniq[counts > 1][:3].tolist()
        raise ArgumentError(f"{name} names trial{'s' if len(dup) > 1 else ''} "
                            f"{', '.join(map(str, dup))} more than once; each trial runs once")
    return out


def _ragged(value) -> bool:
    return any(isinstance(v, (list, tuple, np.ndarray)) for v in value)


def run_trials(trials, indices, default: int, trials_name: str = "trials",
               indices_name: str = "trial_indices") -> tuple[int, np.ndarray | None]:
    """The number of trials a run has and its checked ``indices`` (``None``: ``0 .. N-1``,
    not built yet so that a run too large is refused before anything is allocated)."""
    if indices is not None:
        idx = trial_indices(indices, indices_name)
        if trials is not None and count(trials_name, trials, 1) != idx.size:
            raise ArgumentError(f"{trials_name}={trials} disagrees with the {idx.size} trial(s) of "
                                f"{indices_name}; give one of them")
        return int(idx.size), idx
    n = default if trials is None else count(trials_name, trials, 1, MAX_TRIAL + 1)
    return n, None


def scenario(value, name: str = "sc"):
    """A :class:`~omniform.scenarios.Scenario` from ``value``: a scenario as it is, a built-in
    name or the path of a scenario file (loaded by :func:`~omniform.scenarios.load_scenario`),
    or a mapping of fields (validated by :func:`~omniform.scenarios.validate_scenario`). Any
    other kind is an :class:`ArgumentTypeError` naming ``name``; an invalid scenario is a
    :class:`~omniform.scenarios.ScenarioError`."""
    from .scenarios import Scenario, load_scenario, validate_scenario

    if isinstance(value, Scenario):
        return value
    if isinstance(value, (str, os.PathLike)):
        return load_scenario(os.fspath(value))
    if isinstance(value, dict):
        import copy

        return validate_scenario(copy.deepcopy(value), f"given as {name}")
    raise ArgumentTypeError(f"{name} must be a Scenario, a scenario name or file, or a mapping of "
                            f"scenario fields, got {type(value).__name__}")


def callback(name: str, value):
    """``value`` if it is ``None`` or callable, else :class:`ArgumentTypeError`."""
    if value is not None and not callable(value):
        raise ArgumentTypeError(f"{name} must be callable or None, got {type(value).__name__}")
    return value
