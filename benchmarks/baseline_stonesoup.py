"""A second named baseline: the closed loop of Sec. V-A written as a Stone Soup user would write it.

Each follower's estimate is a :class:`stonesoup.types.state.GaussianState`, predicted by Stone
Soup's :class:`~stonesoup.predictor.kalman.ExtendedKalmanPredictor` with a transition model of
the Euler-discretised leader-follower kinematics (eq. 2, Sec. III-E; :class:`FollowerTransition`,
which supplies ``function`` and its analytic ``jacobian``) and updated by its
:class:`~stonesoup.updater.kalman.ExtendedKalmanUpdater` with a
:class:`~stonesoup.models.measurement.linear.LinearGaussian` model selecting ``(psi, beta)``
(eq. 16); the model's arithmetic is the filterpy baseline's (:func:`baseline_filterpy.euler_transition`).
The measured angles are Stone Soup :class:`~stonesoup.types.angle.Bearing` values, so
the innovations wrap as Stone Soup wraps them; the state holds plain floats (wrapped after each
prediction and update), which keeps Stone Soup's arithmetic on float arrays. The controller (eqs. 19-20), the world and the noise
streams are those of ``baseline_filterpy.py`` (one loop, :func:`baseline_filterpy.run_baseline`),
so for the same seed the estimates equal omniform's (``tests/test_baseline_stonesoup.py``, 1e-9).

As for the filterpy baseline, the safeguards that never act on the noisy-angle sensor with the
gate off (NIS gate, lost-follower timeout, covariance repair) are left out. Stone Soup is a
benchmark-only dependency (the ``bench`` extra).
"""

from __future__ import annotations

import importlib.util
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
from stonesoup.base import Property
from stonesoup.models.base import GaussianModel
from stonesoup.models.measurement.linear import LinearGaussian
from stonesoup.models.transition.base import TransitionModel
from stonesoup.predictor.kalman import ExtendedKalmanPredictor
from stonesoup.types.angle import Bearing
from stonesoup.types.array import CovarianceMatrix, StateVector
from stonesoup.types.detection import Detection
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import ExtendedKalmanUpdater

_spec = importlib.util.spec_from_file_location("baseline_filterpy", Path(__file__).with_name("baseline_filterpy.py"))
fp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fp)

__all__ = ["FollowerTransition", "make_trackers", "stonesoup_step", "run_baseline"]

_T0 = datetime(2009, 12, 1)


class FollowerTransition(GaussianModel, TransitionModel):
    """The Euler transition ``Gamma(s, u) = s + T_c G(s) u`` of one follower (eq. 2), angles wrapped.

    The inputs ``u = (v_F, omega_F, v_L, omega_L)`` come as the keyword ``u`` of
    ``predictor.predict(prior, timestamp, u=...)``, which Stone Soup passes on to
    :meth:`function` and :meth:`jacobian`.
    """

    d: float = Property(doc="Marker offset of the follower, m.")
    dt: float = Property(doc="Sampling time T_c, s.")
    Q: np.ndarray = Property(doc="Process noise covariance of one step (3 x 3).")

    @property
    def ndim_state(self):
        return 3

    def function(self, state, noise=False, u=(0.0, 0.0, 0.0, 0.0), **kwargs):
        return StateVector(fp.euler_transition(state.state_vector, u, self.d, self.dt)[0])

    def jacobian(self, state, u=(0.0, 0.0, 0.0, 0.0), **kwargs):
        return fp.euler_transition(state.state_vector, u, self.d, self.dt)[1]

    def covar(self, **kwargs):
        return CovarianceMatrix(self.Q)

    def rvs(self, num_samples=1, **kwargs):  # the truth is omniform's: never sampled here
        raise NotImplementedError

    def pdf(self, state1, state2, **kwargs):
        raise NotImplementedError


class _Bank:
    """Per follower: the predictor, the updater and the current state (Stone Soup objects)."""

    def __init__(self, predictors, updaters, states):
        self.predictors, self.updaters, self.states = predictors, updaters, states
        self.k = 0


def make_trackers(sc, params) -> _Bank:
    """One predictor/updater pair and prior ``GaussianState`` per follower (``s(0|-1), P(0|-1)``)."""
    predictors, updaters, states = [], [], []
    for i in range(params.q):
        model = FollowerTransition(d=float(params.d[i]), dt=params.dt, Q=params.Qd[i].copy())
        meas = LinearGaussian(ndim_state=3, mapping=(1, 2), noise_covar=CovarianceMatrix(params.R[i].copy()))
        predictors.append(ExtendedKalmanPredictor(model))
        updaters.append(ExtendedKalmanUpdater(meas))
        s0 = np.array(sc.followers.s0[i], dtype=float)
        s0[0] *= sc.estimator.initial_range_scale
        states.append(GaussianState(StateVector(s0),
                                    CovarianceMatrix(np.diag(sc.per_follower(sc.estimator.P0_diag)[i])),
                                    timestamp=_T0))
    return _Bank(predictors, updaters, states)


def stonesoup_step(bank: _Bank, y, u_leader, params, last=False):
    """One on-robot step for every follower with Stone Soup: update on ``y`` (q, 2), control,
    predict (skipped with ``last``). Returns ``s`` (q, 3), ``P`` (q, 3, 3), ``u_f`` (q, 2)."""
    vl, wl = float(u_leader[0]), float(u_leader[1])
    g = params.gains
    q = len(bank.states)
    s, P, u_f = np.empty((q, 3)), np.empty((q, 3, 3)), np.empty((q, 2))
    now = _T0 + timedelta(seconds=bank.k * params.dt)
    for i in range(q):
        upd = bank.updaters[i]
        det = Detection(StateVector([Bearing(y[i, 0]), Bearing(y[i, 1])]), timestamp=now,
                        measurement_model=upd.measurement_model)
        post = upd.update(SingleHypothesis(bank.states[i], det))
        x = post.state_vector
        xi = np.array([max(float(x[0, 0]), params.rho_floor), fp._wrap(float(x[1, 0])), fp._wrap(float(x[2, 0]))])
        state = GaussianState(StateVector(xi), post.covar, timestamp=now)
        s[i], P[i] = xi, np.asarray(post.covar, dtype=float)
        vf, wf = fp.control(xi, params.s_r_des[i], g.k[i], g.d[i], vl, wl, g.rho_min, g.v_max, g.omega_max)
        u_f[i] = vf, wf
        if not last:
            state = bank.predictors[i].predict(state, timestamp=now + timedelta(seconds=params.dt),
                                               u=(vf, wf, vl, wl))
        bank.states[i] = state
    bank.k += 1
    return s, P, u_f


def run_baseline(sc, trials: int, seed: int, trial_indices=None):
    """The closed loop of ``sc`` trial by trial with Stone Soup (as
    :func:`baseline_filterpy.run_baseline`, same outputs)."""
    return fp.run_baseline(sc, trials, seed, trial_indices, make=make_trackers, step=stonesoup_step)
