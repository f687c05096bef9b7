"""What an estimator of the loop provides, and what it declares it supports.

An estimator turns the view angles ``y = (psi, beta)`` of eq. (3) into a belief about the polar
state ``s = (rho, psi, beta)`` of every follower. It is a small stateless object holding only its
typed parameters (a ``NamedTuple``); everything that changes over time lives in the *belief* it
returns, so any run can be replayed. A belief is a ``NamedTuple`` whose first two fields are the
polar moments ``s`` (..., q, 3) and ``P`` (..., q, 3, 3) that everything downstream (controller,
NEES, logs, figures) reads; the rest is the estimator's own (inverse-range coordinates,
particles, random generators).

Each estimator declares its :class:`Capabilities` for the numpy path and, separately, for its
compiled block (``None``: no compiled block); a compiled host loop declares its own, and what
runs there is the :func:`intersect` of the two. A command never keeps its own list of what it
refuses: it asks :func:`refusal` with the declaration of the path it is about to run and the
features the scenario turns on (:func:`requested_features`).

The loop step (:mod:`omniform.simulation.step`) calls, per sample::

    belief, upd = est.update(belief, y, R, gate, force)     # s(k|k-1) -> s(k|k)
    belief = est.floor_range(belief, rho_floor)
    belief, repaired = est.repair(belief, eigenvalue_floor)
    ...controller on belief.s...
    belief = est.predict(belief, u_f, u_l, d, dt, Qd)        # s(k|k) -> s(k+1|k)

Estimators register themselves with :func:`register` under their ``kind``; the scenario's
``estimator.kind`` chooses one through :func:`omniform.estimation.registry.make_estimator`
(that module, not this one, imports the shipped estimators, so none of them imports it).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, NamedTuple

import numpy as np

from .health import floor_range, repair_covariance

__all__ = [
    "Capabilities",
    "Gaussian",
    "Estimator",
    "register",
    "requested_features",
    "refusal",
    "intersect",
]


class Capabilities(NamedTuple):
    """Features of the loop an estimator path supports.

    Attributes
    ----------
    gating : bool
        The NIS gate on measurements (``estimator.nis_gate``).
    covariance_repair : bool
        Lifting the posterior covariance to ``estimator.eigenvalue_floor``.
    lost_follower : bool
        The lost-follower timeout (``estimator.lost_timeout``, ``estimator.on_lost``): coasting
        or stopping an unseen follower and re-acquiring it past the gate.
    missing_measurements : bool
        Updates with some or all components of ``y`` missing (NaN).
    range_floor : bool
        Keeping ``rho_hat >= estimator.rho_floor``.
    """

    gating: bool = False
    covariance_repair: bool = False
    lost_follower: bool = False
    missing_measurements: bool = False
    range_floor: bool = False


#: Every feature supported.
ALL = Capabilities(*([True] * len(Capabilities._fields)))


class Gaussian(NamedTuple):
    """Belief of the Gaussian filters that work in the polar coordinates themselves.

    Attributes
    ----------
    s : ndarray, shape (..., 3)
        Mean ``(rho, psi, beta)``, m and rad.
    P : ndarray, shape (..., 3, 3)
        Covariance.
    """

    s: np.ndarray
    P: np.ndarray


class Estimator(ABC):
    """One estimator of the loop (see the module docstring for the call sequence).

    Subclasses set :attr:`kind`, :attr:`Params`, :attr:`capabilities`, optionally
    :attr:`compiled` and :attr:`kernel_id`, and implement :meth:`init`, :meth:`predict` and
    :meth:`update`. Every method works on any leading batch axes, e.g. ``(trials, followers)``.
    """

    #: Name used by ``estimator.kind``.
    kind: ClassVar[str] = ""
    #: ``NamedTuple`` of the estimator's own parameters, with defaults.
    Params: ClassVar[type] = NamedTuple("NoParams", [])
    #: What the numpy path supports.
    capabilities: ClassVar[Capabilities] = ALL
    #: What the compiled block (:mod:`omniform.compiled`) supports; ``None``: no compiled block.
    #: A host loop (the campaign kernel, the on-robot step) adds its own declaration.
    compiled: ClassVar[Capabilities | None] = None
    #: Index of the estimator's block in the campaign kernel (``compiled`` is not ``None``).
    kernel_id: ClassVar[int] = -1
    #: Whether the estimator draws random numbers (it then needs one generator per trial).
    stochastic: ClassVar[bool] = False

    def __init__(self, params: Any = None):
        self.params = self.Params() if params is None else params
        if not isinstance(self.params, self.Params):
            raise TypeError(f"{self.kind} parameters must be {self.Params.__name__}, got {type(params).__name__}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.params == other.params

    def __hash__(self) -> int:
        return hash((type(self), self.params))

    # ------------------------------------------------------------------ the interface
    @abstractmethod
    def init(self, s, P, rngs=None):
        """Belief from the prior ``s(0|-1)`` (..., 3) and ``P(0|-1)`` (..., 3, 3).

        ``rngs``: one ``np.random.Generator`` per entry of the first batch axis (trials), used
        by stochastic estimators only.
        """

    @abstractmethod
    def predict(self, belief, u_f, u_l, d, dt, Qd):
        """Time update ``s(k|k) -> s(k+1|k)`` through the model of Sec. III-E.

        Parameters: ``u_f`` (..., 2) follower input, ``u_l`` (..., 2) leader input (broadcast),
        ``d`` marker offset(s), ``dt`` = ``T_c``, ``Qd`` (..., 3, 3) per-step process noise.
        """

    @abstractmethod
    def update(self, belief, y, R, gate=None, force=None, C=None):
        """Measurement update with ``y`` (..., 2) (NaN = missing), ``R`` (..., 2, 2).

        ``gate``: NIS thresholds by number of present components (``None``: off); ``force``:
        blocks that bypass the gate; ``C`` (..., 2, 3): the rows of a linear measurement
        ``y = C s`` modulo ``2 pi`` (default: the paper's ``y = (psi, beta)``, eq. 16), e.g. a
        one-sided sighting of :mod:`omniform.models.bearings`. Returns
        ``(belief, UpdateResult)`` with the posterior polar moments in the result.
        """

    def init_mixture(self, priors, rngs=None):
        """Belief and log-weights of a bank of hypotheses, one bank per prior.

        ``priors``: a sequence of :class:`~omniform.estimation.initialization.SightingPrior`
        (the belief after one sighting and nothing else); ``rngs``: one generator per prior
        (stochastic estimators). Returns ``(belief, logw)`` with batch axes ``(len(priors),
        H)``: by default each prior's Gaussian bank (:meth:`SightingPrior.gaussians`), one
        hypothesis per entry of the second axis, to be weighted by the innovations; a particle
        filter overrides it with particles drawn from the prior (``H = 1``).
        """
        banks = [p.gaussians() for p in priors]
        s = np.stack([b[0] for b in banks])
        P = np.stack([b[1] for b in banks])
        return self.init(s, P), np.stack([b[2] for b in banks])

    # ------------------------------------------------------------------ health, overridable
    def floor_range(self, belief, rho_floor):
        """Keep ``rho_hat >= rho_floor``."""
        return belief._replace(s=floor_range(belief.s, rho_floor))

    def repair(self, belief, eigenvalue_floor):
        """Lift the covariance to ``eigenvalue_floor``; returns ``(belief, repaired)``."""
        P, repaired = repair_covariance(belief.P, eigenvalue_floor)
        return belief._replace(P=P), repaired

    def kernel_state(self, belief):
        """``(x, Px)`` the compiled block carries between steps (the polar moments by default)."""
        return belief.s, belief.P

    def from_kernel_state(self, x, Px):
        """The belief of a compiled block's state ``(x, Px)`` (inverse of :meth:`kernel_state`)."""
        return Gaussian(np.asarray(x, dtype=float), np.asarray(Px, dtype=float))

    def kernel_params(self) -> np.ndarray:
        """Float parameters of the compiled blocks, packed into the estimator's parameter bundle
        (:func:`omniform.estimation.blocks.estimator_params`)."""
        return np.zeros(0)

    @classmethod
    def from_config(cls, cfg) -> "Estimator":
        """The estimator with the parameters of the scenario's ``estimator`` section."""
        return cls()


_REGISTRY: dict[str, type[Estimator]] = {}


def register(cls: type[Estimator]) -> type[Estimator]:
    """Class decorator: make ``cls`` available as ``estimator.kind: <cls.kind>``
    (:func:`omniform.estimation.registry.registry`)."""
    if not cls.kind:
        raise ValueError(f"{cls.__name__} has no kind")
    _REGISTRY[cls.kind] = cls
    return cls


def requested_features(sc) -> dict[str, str]:
    """Features of :class:`Capabilities` the scenario turns on, each with the setting that
    does.

    The range floor and the covariance repair are always on (both floors are positive); the
    gate when ``estimator.nis_gate`` is set; missing measurements come from the vision sensor
    (undetected blobs) and from injected drops or blob losses; the lost-follower logic acts
    whenever measurements can be missing or refused.
    """
    est = sc.estimator
    out = {
        "range_floor": f"estimator.rho_floor={est.rho_floor}",
        "covariance_repair": f"estimator.eigenvalue_floor={est.eigenvalue_floor}",
    }
    missing = []
    if sc.sensor.kind == "vision":
        missing.append("sensor.kind=vision")
    f = sc.faults
    if f.drop_probability:
        missing.append(f"faults.drop_probability={f.drop_probability}")
    if f.blob_loss:
        missing.append("faults.blob_loss")
    if missing:
        out["missing_measurements"] = ", ".join(missing)
    if est.nis_gate is not None:
        out["gating"] = f"estimator.nis_gate={est.nis_gate}"
    if missing or est.nis_gate is not None:
        out["lost_follower"] = ", ".join(missing + ([f"estimator.nis_gate={est.nis_gate}"] if est.nis_gate is not None else []))
    return out


def intersect(a: Capabilities, b: Capabilities) -> Capabilities:
    """Features both ``a`` and ``b`` support (an estimator block inside a host loop)."""
    return Capabilities(*(x and y for x, y in zip(a, b)))


def refusal(sc, caps: Capabilities | None, who: str) -> str | None:
    """Why a path declaring ``caps`` cannot run ``sc`` (``None`` if it can).

    Derived from the declaration and :func:`requested_features`; ``who`` names the path in the
    message (e.g. ``"the campaign kernel with estimator.kind=ekf"``). ``caps=None`` (no such
    path) refuses everything.
    """
    if caps is None:
        return f"{who} does not exist"
    missing = [(name, why) for name, why in requested_features(sc).items() if not getattr(caps, name)]
    if not missing:
        return None
    what = "; ".join(f"{name.replace('_', ' ')} (asked for by {why})" for name, why in missing)
    return f"{who} does not implement {what}"
