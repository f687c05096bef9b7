"""On-robot API: the estimator and controller of one leader, step by step.

:class:`FormationNode` is a thin stateful shell over the pure functions of
:mod:`omniform.simulation.step`, the very ones the simulation runs. On a real leader, call
:meth:`FormationNode.step` once per camera frame with the measured view angles and the leader's
own velocity; send the returned commands to the followers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .arguments import ArgumentError, ArgumentTypeError
from .scenarios import Scenario
from .sensing import beta_from_view_angles
from .simulation.params import LoopParams
from .compiled import (NodeState, StepInputs, StepOutputs, initial_controller_state, loop_constants,
                       node_predict, node_step)
from .jit import COMPILE_TIMES, compile_note
from .simulation.step import LoopState, closed_loop_predict, closed_loop_update


def refusal_for_node(estimator) -> str | None:
    """Why the compiled on-robot step cannot run ``estimator`` (``None`` if it can): it
    implements every loop feature around the estimator's compiled block, so it needs only
    that the estimator declares one."""
    if estimator.compiled is None:
        return (f"estimator.kind={estimator.kind} has no compiled block; "
                "use FormationNode(..., compiled=False)")
    return None

__all__ = ["FormationNode", "NodeOutput"]


class NodeOutput(NamedTuple):
    """What one step returns (an immutable named tuple: cheap to build on the on-robot path).

    Attributes
    ----------
    u_follower : ndarray, shape (q, 2)
        Commands ``(v_F, omega_F)`` to send to each follower, m/s and rad/s.
    s : ndarray, shape (q, 3)
        Current estimate ``s(k|k)`` = ``(rho, psi, beta)`` per follower.
    P : ndarray, shape (q, 3, 3)
        Its covariance.
    nis : ndarray, shape (q,)
        Normalised innovation squared of this step's measurement per follower.
    rejected : ndarray of bool, shape (q,)
        Measurement refused by the NIS gate (if the gate is on).
    lost : ndarray of bool, shape (q,)
        Follower unseen for longer than the timeout: the estimate is coasting.
    diverging : ndarray of bool, shape (q,)
        The running NIS says the filter no longer explains the measurements, or the estimate
        (or its prediction to the next frame) is not finite: the follower's filter has
        diverged and its command cannot be trusted.
    safety_active : ndarray of bool, shape (q,)
        The safety filter changed the follower's command.
    dt : float
        Time the estimate was predicted over before this frame's update, s (``T_c`` without
        timestamps; 0 at the first frame).
    invalid : ndarray of bool, shape (q,)
        The measurement was not finite (±inf): it was treated as missing (and counts as
        ``rejected``), so it cannot poison the filter.
    """

    u_follower: np.ndarray
    s: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    rejected: np.ndarray
    lost: np.ndarray
    diverging: np.ndarray
    safety_active: np.ndarray = None
    dt: float = 0.0
    invalid: np.ndarray | None = None


class FormationNode:
    """Estimator and formation controller running on the leader.

    Parameters
    ----------
    params : LoopParams
        Sampling time, marker offsets, noise covariances, desired formation and gains.
    s0 : array_like, shape (q, 3)
        Initial estimate ``s(0|-1)``.
    P0 : array_like, shape (q, 3, 3)
        Its covariance ``P(0|-1)``.
    compiled : bool, optional
        Run the step through the compiled :func:`omniform.compiled.node_step` (a few
        microseconds) or through the numpy functions of :mod:`omniform.simulation.step` that
        the simulation runs; the two are tested equal. Default: compiled when the estimator of
        ``params.estimator`` declares a compiled block, numpy otherwise; ``True`` with an
        estimator that has none is an error. Every ``controller.kind`` whose capabilities say
        ``compiled`` runs compiled.

    Notes
    -----
    Without timestamps each :meth:`step` predicts the estimate one period ``T_c`` ahead. Given
    the frame's timestamp ``t``, the prediction is deferred to the next frame and runs over the
    time actually elapsed, ``t_k - t_{k-1}``, with the per-step process noise scaled by
    ``(t_k - t_{k-1}) / T_c``: jittered frames are predicted over their true interval, a frame
    that never arrives simply lengthens the next interval, and a frame whose angles are missing
    (NaN) only predicts. The controller's internal clock (phases, the extension's speed) still
    advances by ``T_c`` per frame, and the lost-follower timeout counts frames times ``T_c``.

    Examples
    --------
    >>> from omniform.scenarios import load_scenario
    >>> node = FormationNode.from_scenario(load_scenario("paper-sim"))
    >>> out = node.step(y=[[2.18, 1.05], [-1.88, 0.52]], u_leader=[0.3, 0.0])
    >>> out.u_follower.shape
    (2, 2)
    """

    def __init__(self, params: LoopParams, s0, P0, compiled: bool | None = None, rng=None):
        if not isinstance(params, LoopParams):
            raise ArgumentTypeError(f"params must be a LoopParams (e.g. LoopParams.from_scenario(sc)), "
                                    f"got {type(params).__name__}")
        self.params = params
        q = params.q
        s0 = _array("s0", s0, (q, 3), "(rho, psi, beta) per follower")
        P0 = _array("P0", P0, (q, 3, 3), "a 3x3 covariance per follower")
        if not np.allclose(P0, np.swapaxes(P0, -1, -2)) or (np.linalg.eigvalsh(P0) <= 0).any():
            raise ArgumentError("P0 must hold symmetric positive-definite 3x3 covariances")
        if (s0[:, 0] <= 0).any():
            raise ArgumentError(f"s0[:, 0] (rho) must be > 0 m, got {s0[:, 0].tolist()}")
        est = params.estimator
        if compiled is None:
            compiled = est.compiled is not None
        if compiled:
            why = refusal_for_node(est)
            if why:
                raise ArgumentError(why)
        self.compiled = compiled
        W = params.nis_window
        self._belief = est.init(s0, P0, None if rng is None else [rng])
        if compiled:
            x, Px = est.kernel_state(self._belief)
            self._x = np.ascontiguousarray(x, dtype=float)
            self._Px = np.ascontiguousarray(Px, dtype=float)
        self._unseen = np.zeros(q, dtype=np.int64)
        self._nis_ring = np.zeros((q, W))
        self._dof_ring = np.zeros((q, W), dtype=np.int64)
        self._step = 0
        self._ctrl = None
        self._t_last = None
        self._timestamps = None
        self._last = None  # the posterior and inputs awaiting the next frame's prediction
        if compiled:
            # node_step's constants, gathered once (the call is the on-robot hot path)
            self._const = loop_constants(params)

    @classmethod
    def from_scenario(cls, sc: Scenario, compiled: bool | None = None) -> "FormationNode":
        """A node with the scenario's estimator and parameters and its start
        ``s(0|-1), P(0|-1)``; a stochastic estimator draws from trial 0's estimator stream of
        the scenario's seed."""
        from .simulation.closed_loop import STREAM_ESTIMATOR, initial_state, stream_generators

        from .arguments import scenario

        sc = scenario(sc, "sc")
        params = LoopParams.from_scenario(sc)
        _, _, prior = initial_state(sc, params, 1)
        rng = stream_generators(sc.seed, [0], STREAM_ESTIMATOR)[0] if params.estimator.stochastic else None
        return cls(params, prior.s[0], prior.P[0], compiled=compiled, rng=rng)

    @property
    def prior(self) -> LoopState:
        """The prediction ``s(k|k-1), P(k|k-1)`` the next step will update, with the health
        bookkeeping (copies)."""
        if self.compiled:
            # the compiled block carries the estimator's kernel state; rebuild its belief
            belief = self.params.estimator.from_kernel_state(self._x.copy(), self._Px.copy())
        else:
            belief = self._belief
        return LoopState(s=belief.s.copy(), P=belief.P.copy(), unseen=self._unseen.copy(),
                         nis_ring=self._nis_ring.copy(), dof_ring=self._dof_ring.copy(),
                         step=self._step, belief=belief,
                         ctrl=None if self._ctrl is None else self._ctrl.copy())

    def _elapsed(self, t):
        """Seconds to predict over before this frame (``None``: predict by ``T_c`` after it);
        the node's clock changes only when ``t`` is accepted."""
        mode = self._timestamps if self._timestamps is not None else t is not None
        if mode != (t is not None):
            raise ArgumentError("give every step a timestamp t, or none")
        if t is None:
            self._timestamps = False
            return None
        from .arguments import real

        t = real("timestamp t", t)  # a number: not text, not a boolean, finite
        dt = 0.0 if self._t_last is None else t - self._t_last
        if self._t_last is not None and not dt > 0:
            raise ArgumentError(f"timestamps must increase: got t = {t} after {self._t_last}")
        self._timestamps = True
        self._t_last = t
        return dt

    def step(self, y, u_leader, t=None) -> NodeOutput:
        """Fuse one frame's measurement, compute commands and predict to the next frame.

        Parameters
        ----------
        y : array_like, shape (q, 2)
            Measured ``(psi, beta)`` per follower, rad; NaN for a follower not seen (an
            infinite angle is treated the same, and flagged in ``invalid``).
        u_leader : array_like, shape (2,)
            The leader's ``(v_L, omega_L)`` for the coming period; must be finite.
        t : float, optional
            The frame's timestamp, s (any origin; increasing): a finite real number (not text
            or a boolean). With timestamps the estimate is predicted over the actual time
            since the previous frame (class notes).

        Raises
        ------
        omniform.arguments.ArgumentError
            (a ``ValueError``) For a wrongly shaped ``y`` or ``u_leader`` (the message gives the expected shape),
            a non-finite ``u_leader`` or a timestamp that does not increase; the node's state
            is unchanged.
        omniform.arguments.ArgumentTypeError
            For a timestamp that is not a real number (also a ``TypeError``).
        """
        y, u_l, invalid = self._inputs(y, u_leader)
        dt = self._elapsed(t)
        if self.compiled:
            return self._step_compiled(y, u_l, dt, invalid)
        return self._step_numpy(y, u_l, dt, invalid)

    def _inputs(self, y, u_leader):
        """Checked ``y`` (non-finite entries made missing), ``u_leader`` and the invalid mask."""
        q = self.params.q
        y = _array("y", y, (q, 2), "measured (psi, beta) per follower, NaN when not seen",
                   finite=False, borrow=True)
        u_l = _array("u_leader", u_leader, (2,), "the leader's (v_L, omega_L)", borrow=True)
        if not any(map(math.isinf, y.ravel().tolist())):
            return y, u_l, np.zeros(q, dtype=bool)
        invalid = np.isinf(y).any(axis=1)  # an infinite angle is no measurement: the follower
        y = y.copy()                       # counts as unseen
        y[invalid] = np.nan
        return y, u_l, invalid

    def _step_numpy(self, y, u_l, dt, invalid) -> NodeOutput:
        prior = self.prior
        if dt is not None and self._last is not None:
            prior = closed_loop_predict(*self._last, self.params, dt=dt)
        upd, u_f = closed_loop_update(prior, y, u_l, self.params)
        if dt is None:
            nxt = closed_loop_predict(upd, u_f, u_l, self.params)
        else:
            self._last = (upd, u_f, u_l.copy())
            nxt = closed_loop_predict(upd, u_f, u_l, self.params, dt=0.0)
        self._belief, self._unseen = nxt.belief, nxt.unseen
        self._nis_ring, self._dof_ring, self._step = nxt.nis_ring, nxt.dof_ring, nxt.step
        self._ctrl = nxt.ctrl
        diverging = upd.diverging | _nonfinite(upd.s, upd.P) | _nonfinite(nxt.s, nxt.P)
        return NodeOutput(
            u_follower=u_f, s=upd.s, P=upd.P, nis=upd.nis,
            rejected=upd.rejected | invalid, lost=upd.lost, diverging=diverging,
            safety_active=upd.safety_active, dt=self.params.dt if dt is None else dt,
            invalid=invalid,
        )

    def _step_compiled(self, y, u_leader, dt, invalid) -> NodeOutput:
        q, p = self.params.q, self.params
        u_l = u_leader
        vl, wl = float(u_l[0]), float(u_l[1])
        Qd, d = self._const.Qd, self._const.d
        invalid_any = invalid.any()
        if self._ctrl is None:
            self._ctrl = initial_controller_state(p.controller, self.prior.s, u_l)
        if dt is not None and self._last is not None:
            s_prev, P_prev, u_prev, vl_prev, wl_prev = self._last
            node_predict(self._const.est, s_prev, P_prev, u_prev, vl_prev, wl_prev, d, dt, Qd, dt / p.dt,
                         self._x, self._Px)
        s, P, u_f, nis = np.empty((q, 3)), np.empty((q, 3, 3)), np.empty((q, 2)), np.empty(q)
        rejected, lost, diverging, repaired, safe = (np.empty(q, dtype=np.bool_), np.empty(q, dtype=np.bool_),
                                                     np.empty(q, dtype=np.bool_), np.empty(q, dtype=np.bool_),
                                                     np.empty(q, dtype=np.bool_))
        dt_pred, q_scale = (p.dt, 1.0) if dt is None else (0.0, 0.0)
        if self._step == 0:
            compile_note("the on-robot step", COMPILE_TIMES["on-robot-step"], node_step)
        node_step(
            self._const,
            NodeState(self._x, self._Px, self._ctrl, self._unseen, self._nis_ring, self._dof_ring),
            StepInputs(y, vl, wl, int(self._step), float(dt_pred), float(q_scale)),
            StepOutputs(s, P, u_f, nis, rejected, lost, diverging, repaired, safe),
        )
        if dt is not None:
            self._last = (s.copy(), P.copy(), u_f.copy(), vl, wl)
        self._step += 1
        if invalid_any:
            rejected |= invalid
        if not (np.isfinite(s).all() and np.isfinite(P).all() and np.isfinite(self._x).all()
                and np.isfinite(self._Px).all()):
            diverging |= _nonfinite(s, P) | _nonfinite(self._x, self._Px)
        return NodeOutput(u_follower=u_f, s=s, P=P, nis=nis, rejected=rejected, lost=lost,
                          diverging=diverging, safety_active=safe,
                          dt=p.dt if dt is None else dt, invalid=invalid)

    def step_from_angles(self, xi, psi, eta, u_leader) -> NodeOutput:
        """As :meth:`step`, from the raw view angles of the two cameras (eq. 3).

        Parameters
        ----------
        xi, psi : array_like, shape (q,)
            Leader camera: view angles of each follower's centre and marker, rad.
        eta : array_like, shape (q,)
            Each follower camera's view angle of the leader, rad.
        """
        q = self.params.q
        xi, psi, eta = (_array(n, v, (q,), "one view angle per follower, rad", finite=False)
                        for n, v in (("xi", xi), ("psi", psi), ("eta", eta)))
        beta = beta_from_view_angles(xi, eta)
        return self.step(np.stack([psi, beta], axis=-1), u_leader)


def _nonfinite(s, P) -> np.ndarray:
    """Per follower: whether its estimate ``s`` (q, n) or covariance ``P`` (q, n, n) holds a
    non-finite number (the filter has diverged, whatever its NIS says)."""
    s, P = np.asarray(s), np.asarray(P)
    return ~(np.isfinite(s).reshape(s.shape[0], -1).all(axis=1)
             & np.isfinite(P).reshape(P.shape[0], -1).all(axis=1))


def _array(name, value, shape, meaning, finite=True, borrow=False) -> np.ndarray:
    """``value`` as a float array of ``shape``, or a ``ValueError`` giving the expected shape.

    With ``borrow`` a C-contiguous float64 array is taken as it is (for inputs the node only
    reads during the call); anything else, and everything without ``borrow``, is a new array.
    """
    if borrow and type(value) is np.ndarray and value.dtype == np.float64 and value.flags.c_contiguous:
        a = value
    else:
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ArgumentTypeError(f"{name} must be numbers of shape {shape} ({meaning}), got "
                                    f"{type(value).__name__}") from None
    if a.shape != shape:
        raise ArgumentError(f"{name} must have shape {shape} ({meaning}), got shape {a.shape}")
    if finite and not all(map(math.isfinite, a.ravel().tolist())):
        raise ArgumentError(f"{name} must be finite ({meaning}), got {a.tolist()}")
    return a
