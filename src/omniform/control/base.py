"""What a formation controller provides, and the registry that picks one by ``controller.kind``.

A controller turns the estimator's posterior into follower commands. It is a component in the
sense of the estimator seam: an immutable object holding typed parameters (``NamedTuple``\\ s),
with every quantity that changes over time in an explicit controller state passed in and out of
:meth:`Controller.control`, so that a run can be replayed and the same object serves a batch of
trials. Each controller declares its :class:`Capabilities`; scenario validation, the campaign
engine and the on-robot node derive their refusals from them.

The state convention is that of the filter: ``s_hat`` ``(..., q, 3) = (rho, psi, beta)``,
``P`` ``(..., q, 3, 3)``, leader input ``u_l`` ``(..., 2) = (v_L, omega_L)``, controller state
``(..., q, state_dim)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar, NamedTuple

import numpy as np

__all__ = [
    "Capabilities",
    "FormationParams",
    "Controller",
    "ControllerError",
    "CONTROLLERS",
    "register_controller",
    "controller_class",
    "make_controller",
]


class ControllerError(ValueError):
    """A controller cannot run the configuration it was given; the message says why."""


class Capabilities(NamedTuple):
    """What a controller supports.

    Attributes
    ----------
    marker_offset : {"positive", "zero"}
        ``"positive"``: needs ``d > 0`` for every follower (static feedback, ``det H = d/rho``);
        ``"zero"``: needs the marker on the axle, ``d = 0`` (dynamic extension).
    compiled : bool
        Has a compiled block (:mod:`omniform.compiled`), so it runs in ``omniform campaign`` and
        in the compiled :class:`~omniform.robot.FormationNode`.
    uses_covariance : bool
        Reads the posterior covariance ``P``, not only the estimate.
    uses_time : bool
        Carries a phase or other internal clock in its state (needs the actual elapsed ``dt``).
    safety_filter : bool
        Its commands can pass through the inter-robot safety filter
        (:mod:`omniform.control.safety`), which needs the marker's velocity to be free
        (``d > 0``).
    """

    marker_offset: str = "positive"
    compiled: bool = True
    uses_covariance: bool = False
    uses_time: bool = False
    safety_filter: bool = True


class FormationParams(NamedTuple):
    """Parameters every formation controller shares.

    Attributes
    ----------
    k : ndarray, shape (q, 2)
        ``(k1, k2)`` per follower, 1/s.
    d : ndarray, shape (q,)
        Marker offsets, m.
    s_r_des : ndarray, shape (q, 2)
        Desired ``(rho, psi)`` per follower, m and rad.
    v_max, omega_max : float or None
        Saturation of ``|v_F|`` (m/s) and ``|omega_F|`` (rad/s); ``None``: none.
    rho_min : float
        Floor on ``rho_hat`` where the control divides by it, m.
    """

    k: np.ndarray
    d: np.ndarray
    s_r_des: np.ndarray
    v_max: float | None = None
    omega_max: float | None = None
    rho_min: float = 1e-3

    @property
    def q(self) -> int:
        return int(np.shape(self.d)[0])


class Controller(ABC):
    """A formation controller: ``(state, s_hat, P, u_l, dt) -> (u_F, state')``.

    Subclasses set :attr:`kind`, :attr:`capabilities`, :attr:`Options` (the ``NamedTuple`` of
    their own parameters, filled from the scenario's ``controller.<kind>`` section) and
    implement :meth:`control`; controllers with internal state set :attr:`state_dim` and
    :meth:`initial_state`.

    Parameters
    ----------
    base : FormationParams
    options : NamedTuple
        An instance of :attr:`Options`.
    """

    kind: ClassVar[str]
    capabilities: ClassVar[Capabilities] = Capabilities()
    state_dim: ClassVar[int] = 0
    Options: ClassVar[type] = None

    def __init__(self, base: FormationParams, options=None):
        self.base = base
        self.options = self.Options() if options is None and self.Options is not None else options
        self.check()

    def check(self) -> None:
        """Refuse parameters the controller cannot handle (:class:`ControllerError`)."""
        d = np.asarray(self.base.d, dtype=float)
        if self.capabilities.marker_offset == "positive" and np.any(~(d > 0)):
            raise ControllerError(
                f"controller.kind {self.kind!r} needs a marker offset d > 0 for every follower "
                f"(det H = d/rho is zero at d = 0); got d = {d.tolist()}. With the marker on the "
                "axle use controller.kind: dynamic-extension"
            )
        if self.capabilities.marker_offset == "zero" and np.any(d != 0):
            raise ControllerError(
                f"controller.kind {self.kind!r} linearizes a marker on the axle (d = 0); got "
                f"d = {d.tolist()}. For d > 0 the static feedback is regular: use "
                "controller.kind: paper"
            )

    def initial_state(self, s_hat, u_l) -> np.ndarray:
        """Controller state at the first step, shape ``s_hat.shape[:-1] + (state_dim,)``."""
        s_hat = np.asarray(s_hat, dtype=float)
        return np.zeros(s_hat.shape[:-1] + (self.state_dim,))

    @abstractmethod
    def control(self, state, s_hat, P, u_l, dt):
        """Follower commands on the posterior and the controller state of the next step.

        Parameters
        ----------
        state : ndarray, shape (..., q, state_dim)
        s_hat : ndarray, shape (..., q, 3)
        P : ndarray, shape (..., q, 3, 3)
        u_l : ndarray, shape (..., 2)
        dt : float or ndarray, shape (...)
            Time until the next step, s (the period over which the command is held).

        Returns
        -------
        u_f : ndarray, shape (..., q, 2)
            ``(v_F, omega_F)`` per follower.
        state : ndarray, shape (..., q, state_dim)
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}(kind={self.kind!r}, options={self.options})"


#: Registered controllers by ``controller.kind``.
CONTROLLERS: dict[str, type[Controller]] = {}


def register_controller(cls: type[Controller]) -> type[Controller]:
    """Class decorator: make ``cls`` selectable as ``controller.kind: <cls.kind>``."""
    if cls.kind in CONTROLLERS:
        raise ValueError(f"controller kind {cls.kind!r} is registered twice")
    CONTROLLERS[cls.kind] = cls
    return cls


def controller_class(kind: str) -> type[Controller]:
    """The registered class of ``kind`` (:class:`ControllerError` naming the known kinds)."""
    try:
        return CONTROLLERS[kind]
    except KeyError:
        raise ControllerError(
            f"controller.kind: unknown kind {kind!r}; known: {', '.join(sorted(CONTROLLERS))}"
        ) from None


def make_controller(kind: str, base: FormationParams, options: dict | None = None) -> Controller:
    """Build the controller of ``kind`` with ``options`` (field names of its ``Options``)."""
    cls = controller_class(kind)
    opts = None
    if cls.Options is not None:
        opts = cls.Options(**(options or {}))
    return cls(base, opts)
