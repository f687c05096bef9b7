"""Scenario configuration: frozen, validated models loaded from YAML files.

A scenario holds every parameter of a run: timing, the leader's input, the formation, the
controller, the estimator, the sensor, the truth model and the Monte Carlo settings including
the seed. Numbers may be written as arithmetic expressions of ``pi`` (``3*pi/4``). Validation
happens on load, before anything runs, and each error names the field and what it allows.
"""

from __future__ import annotations

import copy
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from ..control import CONTROLLERS, ActiveOptions, ExtensionOptions, SafetyParams, SinusoidOptions
from ..control import controller_class
from ..files import FileError, load_yaml, parse_yaml
from .expr import evaluate

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "builtin_scenarios",
    "scenario_path",
    "apply_overrides",
    "validate_scenario",
    "format_errors",
    "MAX_MAGNITUDE",
]


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names each bad field."""


#: Largest magnitude of any number in a scenario. Every physical quantity of the loop (metres,
#: seconds, radians, gains, covariances) lies far inside it, and products of a few of them stay
#: finite in double precision.
MAX_MAGNITUDE = 1.0e6
#: Largest integer accepted for counts (trials, windows).
MAX_COUNT = 10**7
#: Default quantile of the running-NIS divergence alarm (``estimator.nis_alarm_probability``).
NIS_ALARM_PROBABILITY = 0.999
#: Largest length of a scenario's ``name`` (it names the default output directory).
MAX_NAME_LENGTH = 100

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._+-]*")


def _number(value):
    if isinstance(value, str):
        return evaluate(value)
    return value


def _finite_number(value) -> float:
    value = _number(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number, got {type(value).__name__}")
    try:
        x = float(value)
    except OverflowError:
        raise ValueError(f"must be at most {MAX_MAGNITUDE:g} in magnitude, got an integer of "
                         f"{len(str(abs(value)))} digits") from None
    if not math.isfinite(x):
        raise ValueError("must be a finite number (no NaN or infinity)")
    if abs(x) > MAX_MAGNITUDE:
        raise ValueError(f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {x:g}")
    return x


def _integer(value) -> int:
    if isinstance(value, str):
        try:
            value = evaluate(value)
        except ValueError as exc:
            raise ValueError(f"must be an integer; {exc}") from None
    if isinstance(value, bool):
        raise ValueError(f"must be an integer, got a boolean ({str(value).lower()})")
    if isinstance(value, float):
        if not (math.isfinite(value) and value.is_integer()):
            raise ValueError(f"must be an integer, got {value!r}")
        value = int(value)
    if not isinstance(value, int):
        raise ValueError(f"must be an integer, got {type(value).__name__}")
    if abs(value) > 2**63 - 1:
        raise ValueError(f"must fit in 64 bits, got an integer of {len(str(abs(value)))} digits")
    return value


def _boolean(value) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"must be a boolean (true or false), got {value!r}"[:120])
    return value


def _name(value) -> str:
    if not isinstance(value, str):
        raise ValueError(f"must be text, got {type(value).__name__}")
    if not 1 <= len(value) <= MAX_NAME_LENGTH or not _NAME_RE.fullmatch(value):
        raise ValueError(
            f"must be 1 to {MAX_NAME_LENGTH} letters, digits, spaces or ._+- and start with a "
            f"letter or digit (it names the output directory), got {value[:120]!r}")
    return value


FiniteNum = Annotated[float, BeforeValidator(_finite_number)]
PositiveNum = Annotated[FiniteNum, Field(gt=0)]
NonNegNum = Annotated[FiniteNum, Field(ge=0)]
Int = Annotated[int, BeforeValidator(_integer)]
Count = Annotated[Int, Field(ge=1, le=MAX_COUNT)]
Bool = Annotated[bool, BeforeValidator(_boolean)]
Name = Annotated[str, BeforeValidator(_name)]
Triple = Annotated[list[FiniteNum], Field(min_length=3, max_length=3)]
Pair = Annotated[list[FiniteNum], Field(min_length=2, max_length=2)]
PositiveTriple = Annotated[list[PositiveNum], Field(min_length=3, max_length=3)]
PositivePair = Annotated[list[PositiveNum], Field(min_length=2, max_length=2)]


class _Model(BaseModel):
    """Base of every scenario section: frozen, no unknown keys, validated on every path.

    ``model_validate`` and ``model_copy(update=...)`` run the validators and raise
    :class:`ScenarioError` naming each bad field (``Model(...)`` raises pydantic's
    ``ValidationError``, also a ``ValueError``, with the same fields); assigning an attribute
    is refused (a scenario is immutable: derive a changed one with ``model_copy``). New fields
    of any section get this behaviour without further code.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    @classmethod
    def model_validate(cls, obj, *args, **kwargs):
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as exc:
            raise ScenarioError(format_errors(exc, cls.__name__)) from None

    def model_copy(self, *, update=None, deep: bool = False):
        """A copy; with ``update`` (field -> value), the changed copy validated like a file."""
        if not update:
            return super().model_copy(deep=deep)
        data = {name: getattr(self, name) for name in type(self).model_fields}
        unknown = [k for k in update if k not in data]
        if unknown:
            raise ScenarioError(f"invalid {type(self).__name__}: unknown field(s) "
                                f"{', '.join(map(str, unknown))}; allowed: {', '.join(data)}")
        data.update(update)
        return type(self).model_validate(
            {k: v.model_dump() if isinstance(v, BaseModel) else v for k, v in data.items()})

    def __setattr__(self, name, value):
        raise ScenarioError(
            f"{type(self).__name__}.{name} cannot be assigned: scenarios are immutable; use "
            f"model_copy(update={{{name!r}: ...}}) (validated) or --set")

    def __delattr__(self, name):
        raise ScenarioError(f"{type(self).__name__}.{name} cannot be deleted: scenarios are immutable")


class LeaderSegment(_Model):
    """One tract of the leader's piecewise-constant input, held up to and including ``until``."""

    until: PositiveNum = Field(description="end time of the tract, s")
    v: FiniteNum = Field(description="linear velocity v_L, m/s")
    omega: FiniteNum = Field(description="angular velocity omega_L, rad/s")


class Leader(_Model):
    """The leader's initial pose and input (Sec. V-A)."""

    initial_pose: Triple = Field(default=[0.0, 0.0, 0.0], description="(x, y, theta), m and rad")
    segments: list[LeaderSegment] = Field(min_length=1)

    @model_validator(mode="after")
    def _increasing(self):
        ends = [seg.until for seg in self.segments]
        if any(b <= a for a, b in zip(ends, ends[1:])):
            raise ValueError(f"segments[].until must increase strictly, got {ends}")
        return self


class Followers(_Model):
    """The followers: marker offsets, initial and desired polar states (eq. 2, eq. 20)."""

    d: list[FiniteNum] = Field(
        min_length=1,
        description="marker offset per follower, m; > 0, or 0 with controller.kind dynamic-extension",
    )
    s0: list[Triple] = Field(min_length=1, description="true (rho, psi, beta) at t = 0 per follower")
    s_des: list[Pair] = Field(min_length=1, description="desired (rho, psi) per follower")

    @model_validator(mode="after")
    def _consistent(self):
        q = len(self.s0)
        for name in ("d", "s_des"):
            n = len(getattr(self, name))
            if n not in (1, q):
                raise ValueError(f"{name} must have 1 or {q} entries (one per follower), got {n}")
        for i, row in enumerate(self.s0):
            if not row[0] > 0:
                raise ValueError(f"s0[{i}][0] (rho) must be > 0 m, got {row[0]}")
        for i, row in enumerate(self.s_des):
            if not row[0] > 0:
                raise ValueError(f"s_des[{i}][0] (rho) must be > 0 m, got {row[0]}")
        return self


class Formation(_Model):
    """Generated formation shape, used when the number of followers is set at run time
    (``omniform campaign --followers q``). Positions are those of the markers ``P`` in the
    leader's frame; every follower's desired ``beta`` is zero (same heading as the leader)."""

    shape: Literal["wedge", "line", "circle"] = Field(
        default="wedge",
        description="wedge: a V behind the leader; line: a column behind it; circle: around it",
    )
    spacing: PositiveNum = Field(default=0.3, description="distance between neighbours, m")
    half_angle: Annotated[FiniteNum, Field(gt=0, lt=math.pi / 2)] = Field(
        default=math.pi / 4, description="wedge half-angle from the leader's rear axis, rad"
    )
    d: PositiveNum = Field(default=0.1, description="marker offset of every follower, m")
    initial_offset: Triple = Field(
        default=[0.05, 0.1, 0.0],
        description="s(0) - s_des of every follower: (rho [m], psi [rad], beta [rad])",
    )


_SIN = SinusoidOptions._field_defaults
_ACT = ActiveOptions._field_defaults
_EXT = ExtensionOptions._field_defaults
_SAFE = SafetyParams._field_defaults


class SinusoidConfig(_Model):
    """Fixed bearing sinusoid on straight tracts (``controller.kind: sinusoid``)."""

    amplitude: NonNegNum = Field(default=_SIN["amplitude"], description="a, rad")
    frequency: PositiveNum = Field(default=_SIN["frequency"], description="Omega, rad/s")
    turn_rate_threshold: NonNegNum = Field(
        default=_SIN["turn_rate_threshold"], description="on while |omega_L| <= this, rad/s"
    )


class ActiveConfig(_Model):
    """Observability-aware bearing excitation (``controller.kind: active``, docs/control.md)."""

    frequency: PositiveNum = Field(default=_ACT["frequency"], description="Omega, rad/s")
    det_j_target: PositiveNum = Field(
        default=_ACT["det_j_target"], description="RMS |det J_bar| to maintain, 1/(m s)"
    )
    amplitude_max: PositiveNum = Field(default=_ACT["amplitude_max"], description="largest a, rad")
    sigma_rho_target: PositiveNum = Field(
        default=_ACT["sigma_rho_target"],
        description="range std sqrt(P_rho_rho) at which the full amplitude is used, m",
    )
    time_constant: PositiveNum = Field(
        default=_ACT["time_constant"], description="of the amplitude's first-order filter, s"
    )


class ExtensionConfig(_Model):
    """Dynamic extension for the marker on the axle (``controller.kind: dynamic-extension``)."""

    v_min: PositiveNum = Field(
        default=_EXT["v_min"], description="smallest |v_F| in the decoupling matrix, m/s"
    )
    initial_speed: FiniteNum | None = Field(
        default=_EXT["initial_speed"],
        description="v_F state at t = 0, m/s (null: the leader's speed then)",
    )


class Controller(_Model):
    """Formation controller: the paper's eqs. (19)-(20) or another kind, and the safety filter."""

    kind: str = Field(default="paper", description="one of " + ", ".join(sorted(CONTROLLERS)))
    k: list[PositivePair] = Field(min_length=1, description="(k1, k2) per follower, 1/s")
    v_max: PositiveNum | None = Field(default=None, description="saturation of |v_F|, m/s")
    omega_max: PositiveNum | None = Field(default=None, description="saturation of |omega_F|, rad/s")
    sinusoid: SinusoidConfig = SinusoidConfig()
    active: ActiveConfig = ActiveConfig()
    extension: ExtensionConfig = ExtensionConfig()
    safety_distance: PositiveNum | None = Field(
        default=None, description="inter-robot safety distance enforced by CBFs, m (null: off)"
    )
    safety_rate: PositiveNum = Field(
        default=_SAFE["rate"], description="alpha of h' >= -alpha h, 1/s"
    )
    safety_margin: NonNegNum = Field(
        default=_SAFE["margin"], description="added to the safety distance in the barrier, m"
    )

    @model_validator(mode="after")
    def _known_kind(self):
        if self.kind not in CONTROLLERS:
            raise ValueError(f"controller.kind: unknown kind {self.kind!r}; known: "
                             + ", ".join(sorted(CONTROLLERS)))
        return self

    def options(self) -> dict:
        """The ``controller.<kind>`` section of the chosen kind as keyword arguments."""
        section = {"sinusoid": self.sinusoid, "active": self.active,
                   "dynamic-extension": self.extension}.get(self.kind)
        return section.model_dump() if section is not None else {}


class IEKFConfig(_Model):
    """Iterated EKF update (Gauss-Newton on the posterior)."""

    iterations: Annotated[int, Field(ge=1, le=100)] = Field(
        default=5, description="most Gauss-Newton iterations of the update")
    tolerance: PositiveNum = Field(
        default=1.0e-9, description="stop when the step of the iterate is below this (m, rad)")


class UKFConfig(_Model):
    """Unscented transform with the scaled sigma points of Van der Merwe (filterpy's
    ``MerweScaledSigmaPoints``)."""

    alpha: PositiveNum = Field(default=1.0, description="spread of the sigma points")
    beta: NonNegNum = Field(default=2.0, description="prior knowledge of the distribution (2: Gaussian)")
    kappa: FiniteNum = Field(default=0.0, description="secondary scaling")


class MPEKFConfig(_Model):
    """EKF in modified-polar (inverse-range) coordinates ``(1/rho, psi, beta)``."""

    max_range: PositiveNum = Field(
        default=100.0, description="largest rho kept, m: the inverse range stays >= 1/max_range")


class PFConfig(_Model):
    """Bootstrap particle filter."""

    particles: Annotated[int, Field(ge=10, le=1_000_000)] = Field(
        default=400, description="particles per follower")
    ess_threshold: Annotated[FiniteNum, Field(gt=0, le=1)] = Field(
        default=0.5, description="resample (systematic) when ESS / particles falls below this")
    roughening: NonNegNum = Field(
        default=0.2, description="roughening constant K of Gordon et al.: jitter of std "
        "K E M^(-1/3) per component after resampling (E: the particles' spread)")
    process_inflation: NonNegNum = Field(
        default=1.0, description="the particles' process noise is this times the filter's Q")
    shrink: bool = Field(
        default=True, description="draw the resampled particles towards their mean before "
        "roughening so that the jitter keeps the cloud's variance (Liu & West); false: the "
        "jitter adds its variance at every resampling")


class Estimator(_Model):
    """The estimator of the loop (``kind``; the paper's EKF of Sec. III-E by default) and the
    settings all estimators share. Covariances are diagonal, given per follower or once for
    all."""

    kind: Literal["ekf", "iekf", "ukf", "mp-ekf", "pf"] = Field(
        default="ekf",
        description="'ekf': the paper's EKF; 'iekf': iterated update; 'ukf': unscented; "
        "'mp-ekf': EKF in inverse-range coordinates; 'pf': particle filter",
    )
    iekf: IEKFConfig = IEKFConfig()
    ukf: UKFConfig = UKFConfig()
    mp_ekf: MPEKFConfig = MPEKFConfig()
    pf: PFConfig = PFConfig()
    initial_range_scale: PositiveNum = Field(
        default=1.5, description="s_hat(0|-1) is the true s(0) with rho multiplied by this"
    )
    P0_diag: list[PositiveTriple] = Field(min_length=1, description="diag of P(0|-1) per follower")
    Q_diag: list[PositiveTriple] = Field(min_length=1, description="diag of Q per follower")
    R_diag: list[PositivePair] = Field(min_length=1, description="diag of R per follower, rad^2")
    process_noise_convention: Literal["per-step", "of-z"] = Field(
        default="per-step",
        description="'per-step': Q is added each step; 'of-z': Q is cov(z), per step T_c^2 Q",
    )
    nis_gate: Annotated[FiniteNum, Field(gt=0, lt=1)] | None = Field(
        default=None,
        description="refuse a measurement whose NIS exceeds this chi-square quantile (null: off)",
    )
    lost_timeout: PositiveNum = Field(
        default=2.0,
        description="s without an accepted measurement after which a follower is flagged lost; "
        "a lost follower's next measurement bypasses the gate",
    )
    on_lost: Literal["coast", "stop"] = Field(
        default="coast",
        description="a lost follower keeps its control on the prediction ('coast') or is stopped",
    )
    rho_floor: PositiveNum = Field(default=1.0e-3, description="smallest rho_hat kept, m")
    eigenvalue_floor: PositiveNum = Field(default=1.0e-12, description="smallest covariance eigenvalue")
    nis_window: Annotated[Int, Field(ge=1, le=100_000)] = Field(default=50, description="steps of the running NIS")
    nis_alarm_probability: Annotated[FiniteNum, Field(gt=0, lt=1)] = Field(
        default=NIS_ALARM_PROBABILITY, description="quantile above which the running NIS flags divergence"
    )


class CameraConfig(_Model):
    """A central catadioptric camera (unified sphere model). Only the principal point is known
    to the detector; the other parameters shape the images and the estimator never sees them."""

    xi: Annotated[FiniteNum, Field(ge=0, le=1)] = Field(default=0.9, description="mirror parameter")
    fx: PositiveNum = Field(default=66.0, description="generalised focal length, px")
    fy: PositiveNum = Field(default=66.0, description="generalised focal length, px")
    principal_point: Pair = Field(default=[159.48, 123.70], description="(c_u, c_v), px")
    skew: FiniteNum = Field(default=0.0, description="px")
    mounting_yaw: FiniteNum = Field(default=0.0, description="camera x-axis bearing in the body frame, rad")
    height: PositiveNum = Field(default=0.20, description="viewpoint height above the floor, m")


class RenderConfig(_Model):
    """Image formation options of the renderer."""

    noise_sigma: NonNegNum = Field(default=0.0, description="pixel noise std, grey levels")
    blur_sigma: NonNegNum = Field(default=0.0, description="Gaussian blur std, px")
    brightness: PositiveNum = Field(default=1.0, description="global lighting gain")
    brightness_jitter: NonNegNum = Field(default=0.0, description="std of log per-frame gain")
    gradient: NonNegNum = Field(default=0.0, description="relative amplitude of a lighting ramp")


def _hue_tolerance() -> float:
    from ..vision.detector import HUE_TOLERANCE  # the detector's default, imported when needed

    return HUE_TOLERANCE


#: Named colours a scenario may give robots and markers (BGR, saturated so that hue finds them).
COLOURS = {
    "red": (0, 0, 210),
    "orange": (0, 130, 255),
    "yellow": (0, 220, 230),
    "green": (40, 200, 0),
    "cyan": (210, 210, 0),
    "blue": (220, 60, 0),
    "purple": (200, 0, 120),
    "magenta": (220, 0, 220),
}

Colour = Annotated[str, Field(description="one of " + ", ".join(COLOURS))]


def _check_colour(name: str, where: str) -> None:
    if name not in COLOURS:
        raise ValueError(f"{where}: unknown colour {name!r}; allowed: {', '.join(COLOURS)}")


class Colours(_Model):
    """Colours of the leader's body and of each follower's body and marker."""

    leader: Colour = "red"
    followers: list[Annotated[list[Colour], Field(min_length=2, max_length=2)]] = Field(
        default=[["blue", "yellow"], ["green", "magenta"], ["cyan", "orange"]],
        description="[body, marker] per follower",
    )

    @model_validator(mode="after")
    def _known_and_distinct(self):
        _check_colour(self.leader, "leader")
        used = [self.leader]
        for i, pair in enumerate(self.followers):
            for part, name in zip(("body", "marker"), pair):
                _check_colour(name, f"followers[{i}] {part}")
                used.append(name)
        dup = sorted({c for c in used if used.count(c) > 1})
        if dup:
            raise ValueError(f"each robot and marker needs its own colour; repeated: {', '.join(dup)}")
        return self


class VisionConfig(_Model):
    """Vision in the loop: render every robot's panoramic image and detect the colour blobs."""

    leader_camera: CameraConfig = CameraConfig()
    follower_camera: CameraConfig = CameraConfig(principal_point=[172.89, 126.53])
    render: RenderConfig = RenderConfig()
    hue_tolerance: Annotated[FiniteNum, Field(gt=0, le=90)] = Field(
        default_factory=_hue_tolerance, description="half-width of each colour's hue interval, degrees"
    )
    body_shape: Literal["cylinder", "box"] = Field(default="cylinder", description="robot body model")
    colours: Colours = Colours()
    snapshot_times: list[NonNegNum] = Field(
        default=[], description="times (s) at which trial 0's camera frames are saved"
    )


class Sensor(_Model):
    """Measurement model: noisy view angles (eq. 3), or vision in the loop."""

    kind: Literal["angles", "vision"] = Field(
        default="angles", description="'angles': true view angles plus noise; 'vision': render -> detect"
    )
    sigma: Triple = Field(
        description="std of (xi, psi, eta) in rad (for 'vision': extra noise added to the detections)"
    )
    vision: VisionConfig | None = Field(default=None, description="required when kind is 'vision'")

    @model_validator(mode="after")
    def _vision_present(self):
        if self.kind == "vision" and self.vision is None:
            raise ValueError("sensor.vision must be given when sensor.kind is 'vision'")
        return self

    @model_validator(mode="after")
    def _nonneg(self):
        if any(s < 0 for s in self.sigma):
            raise ValueError(f"sigma entries must be >= 0 rad, got {self.sigma}")
        return self


class Faults(_Model):
    """Sensor faults injected after the sensor, per trial from its own random stream."""

    drop_probability: Annotated[FiniteNum, Field(ge=0, le=1)] = Field(
        default=0.0, description="probability that a camera frame is dropped (its angles missing)"
    )
    blob_loss: list[Annotated[list[NonNegNum], Field(min_length=3, max_length=3)]] = Field(
        default=[], description="[follower (1-based), t0 s, duration s]: that follower unseen"
    )
    spurious_probability: Annotated[FiniteNum, Field(ge=0, le=1)] = Field(
        default=0.0,
        description="probability per view angle that a spurious blob of the same colour is taken "
        "instead (a uniformly random bearing)",
    )
    outlier_probability: Annotated[FiniteNum, Field(ge=0, le=1)] = Field(
        default=0.0, description="probability per view angle of an outlier"
    )
    outlier_sigma: NonNegNum = Field(default=0.35, description="std of an outlier's error, rad")

    @property
    def active(self) -> bool:
        return bool(self.drop_probability or self.blob_loss or self.spurious_probability
                    or self.outlier_probability)


class Truth(_Model):
    """How the simulated truth moves."""

    process_noise: Bool = Field(
        default=False,
        description="if true, the true polar state receives the estimator's per-step process noise",
    )


class Scenario(_Model):
    """A complete, validated run configuration."""

    name: Name
    description: Annotated[str, Field(max_length=2000)] = ""
    duration: PositiveNum = Field(description="simulated time, s")
    dt: PositiveNum = Field(description="sampling time T_c, s")
    trials: Count = 15
    seed: Annotated[Int, Field(ge=0)] = 0
    leader: Leader
    followers: Followers
    controller: Controller
    estimator: Estimator
    sensor: Sensor
    truth: Truth = Truth()
    faults: Faults = Faults()
    formation: Formation = Formation()
    figure_set: Literal["fig4", "fig6-7"] = Field(
        default="fig4",
        description="'fig4': the figures of Sec. V-A; 'fig6-7': those of Sec. V-B (experiment)",
    )

    @model_validator(mode="after")
    def _shapes(self):
        q = len(self.followers.s0)
        for path, rows in (
            ("controller.k", self.controller.k),
            ("estimator.P0_diag", self.estimator.P0_diag),
            ("estimator.Q_diag", self.estimator.Q_diag),
            ("estimator.R_diag", self.estimator.R_diag),
        ):
            if len(rows) not in (1, q):
                raise ValueError(f"{path} must have 1 or {q} rows (one per follower), got {len(rows)}")
        caps = controller_class(self.controller.kind).capabilities
        for i, d in enumerate(self.followers.d):
            if caps.marker_offset == "zero" and d != 0:
                raise ValueError(
                    f"followers.d.{i}: controller.kind {self.controller.kind!r} needs the marker "
                    f"on the axle (d = 0), got {d}; for d > 0 use controller.kind: paper"
                )
            if caps.marker_offset == "positive" and not d > 0:
                raise ValueError(
                    f"followers.d.{i}: must be greater than 0 for controller.kind "
                    f"{self.controller.kind!r} (det H = d/rho), got {d}; a marker on the axle "
                    "(d = 0) needs controller.kind: dynamic-extension"
                )
        if self.controller.safety_distance is not None and not caps.safety_filter:
            raise ValueError(
                f"controller.safety_distance: the safety filter needs a free marker velocity "
                f"(d > 0), which controller.kind {self.controller.kind!r} does not give"
            )
        if self.dt > self.duration:
            raise ValueError(f"dt ({self.dt} s) must not exceed duration ({self.duration} s)")
        k_max = max(max(row) for row in self.controller.k)
        if k_max * self.dt >= 2.0:
            # the sampled error dynamics of eq. (20), e(k+1) = (1 - k T_c) e(k), diverge
            raise ValueError(
                f"controller.k: gain {k_max:g} 1/s with dt {self.dt:g} s makes the sampled loop "
                f"unstable (k dt must be < 2; here {k_max * self.dt:g}): lower k or dt")
        if self.sensor.vision is not None and len(self.sensor.vision.colours.followers) < q:
            raise ValueError(
                f"sensor.vision.colours.followers gives {len(self.sensor.vision.colours.followers)} "
                f"[body, marker] pairs; {q} followers need {q}"
            )
        for i, (f, _, _) in enumerate(self.faults.blob_loss):
            if f != int(f) or not 1 <= f <= q:
                raise ValueError(f"faults.blob_loss[{i}][0] must be a follower number 1..{q}, got {f}")
        return self

    # ------------------------------------------------------------------ derived arrays
    @property
    def q(self) -> int:
        """Number of followers."""
        return len(self.followers.s0)

    @property
    def steps(self) -> int:
        """Number of samples ``K`` (``t_k = k T_c``, ``k = 0 .. K-1``)."""
        return int(round(self.duration / self.dt)) + 1

    def per_follower(self, rows) -> np.ndarray:
        """Broadcast a one-row-or-q-rows list to an array with leading axis ``q``."""
        a = np.asarray(rows, dtype=float)
        return np.broadcast_to(a, (self.q,) + a.shape[1:]).copy() if a.shape[0] == 1 else a

    def to_dict(self) -> dict:
        """Plain-data form, as written to ``scenario.yaml`` next to results."""
        return self.model_dump(mode="json")


def builtin_scenarios() -> dict[str, Path]:
    """Names and paths of the scenario files shipped with omniform."""
    root = resources.files(__package__)
    return {
        Path(p.name).stem: Path(str(p))
        for p in sorted(root.iterdir(), key=lambda p: Path(p.name).stem)
        if p.name.endswith(".yaml")
    }


def scenario_path(name_or_path: str) -> Path:
    """Resolve a built-in scenario name or a path to a scenario file."""
    builtin = builtin_scenarios()
    if name_or_path in builtin:
        return builtin[name_or_path]
    try:
        path = Path(name_or_path)
        exists = path.exists()
    except (ValueError, OSError):  # NUL in the name, a name too long
        path, exists = None, False
    if exists:
        return path
    raise ScenarioError(
        f"no scenario {name_or_path[:200]!r}: not a built-in name ({', '.join(builtin)}) nor a file"
    )


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def format_errors(err: ValidationError, source: str, blame=None) -> str:
    """One line per invalid field of a validation error.

    Parameters
    ----------
    err : pydantic.ValidationError
    source : str
        What was validated (a file, an override, a section name), for the first line.
    blame : callable, optional
        ``blame(loc) -> str | None``: the ``--set`` override responsible for an error at ``loc``.
    """
    lines = [f"invalid {source}:"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif ("input" in e and not isinstance(e["input"], (dict, BaseModel))
              and _show(e["input"]) not in msg):
            msg += f" (got {_show(e['input'])})"
        who = blame(e["loc"]) if blame is not None else None
        lines.append(f"  {loc or '(top level)'}: {msg}" + (f" [from --set {who}]" if who else ""))
    return "\n".join(lines)


#: Most parts of a field's path in ``--set`` (and ``--grid``): deeper than any scenario.
MAX_KEY_PARTS = 32


def _parse_key(dotted: str, item: str) -> list[str]:
    keys = dotted.split(".")
    if not dotted or any(not k or k != k.strip() for k in keys):
        raise ScenarioError(f"--set {item[:120]!r}: expects path.to.field=value with no empty "
                            "part in the path")
    if len(keys) > MAX_KEY_PARTS:
        raise ScenarioError(f"--set {item[:80]!r}...: a path of {len(keys)} parts; no scenario field "
                            f"is deeper than {MAX_KEY_PARTS}")
    return keys


def _set_path(data: dict, dotted: str, value, item: str | None = None):
    item = item if item is not None else f"{dotted}=..."
    keys = _parse_key(dotted, item)
    node = data
    for i, key in enumerate(keys):
        here = ".".join(keys[: i + 1])
        last = i == len(keys) - 1
        if isinstance(node, list):
            try:
                j = int(key)
            except ValueError:
                raise ScenarioError(f"--set {item[:120]}: {here!r}: {'.'.join(keys[:i]) or 'the value'} "
                                    f"is a list; index it with 0..{len(node) - 1}") from None
            if not 0 <= j < len(node):
                raise ScenarioError(f"--set {item[:120]}: {here!r}: index {j} is out of range; "
                                    f"{'.'.join(keys[:i])} has {len(node)} entries (0..{len(node) - 1})")
            if last:
                node[j] = value
            else:
                node = node[j]
        elif isinstance(node, dict):
            if last:
                node[key] = value
            else:
                # sections left out of the file take their defaults: create them; unknown names
                # are reported by validation with the allowed fields
                if node.get(key) is None:
                    node[key] = {}
                node = node[key]
        else:
            raise ScenarioError(f"--set {item[:120]}: {'.'.join(keys[:i])!r} is a value, not a section")


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``path.to.field=value`` overrides; values are parsed as YAML (``[1, 2]``, ``true``).

    Raises
    ------
    ScenarioError
        Naming the override, for a malformed item, a path that does not exist in a list, or a
        value that is not valid YAML.
    """
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ScenarioError(f"--set expects path.to.field=value, got {_show(item)}")
        key, raw = item.split("=", 1)
        try:
            value = parse_yaml(raw, f"--set {item[:120]}: the value")
        except FileError as exc:
            raise ScenarioError(str(exc)) from None
        _set_path(data, key.strip(), value, item)
    return data


def _blamer(overrides: list[str]):
    """``blame(loc)``: the override whose path contains, or lies inside, the location ``loc``."""
    paths = []
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        paths.append((tuple(key.split(".")), item if len(item) <= 80 else item[:77] + "..."))

    def blame(loc):
        loc = tuple(str(p) for p in loc)
        hits = [item for path, item in paths
                if loc and (path[: len(loc)] == loc or loc[: len(path)] == path)]
        return ", ".join(hits) or None

    return blame


def validate_scenario(data, source: str, overrides: list[str] | None = None) -> Scenario:
    """Apply ``overrides`` to ``data`` (a mapping) and validate it as a :class:`Scenario`.

    Errors name each field; an error caused by an override names the override, and when the
    data were valid without the overrides the message says so instead of blaming ``source``.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario {source} must be a mapping of fields, got {type(data).__name__}")
    overrides = list(overrides or [])
    base = copy.deepcopy(data)
    data = apply_overrides(data, overrides)
    try:
        return Scenario.__pydantic_validator__.validate_python(data)
    except ValidationError as exc:
        if overrides:
            try:
                Scenario.__pydantic_validator__.validate_python(base)
                base_ok = True
            except ValidationError:
                base_ok = False
            what = (f"override{'s' if len(overrides) > 1 else ''} --set "
                    + ", --set ".join(o[:80] for o in overrides)
                    + (f" (of scenario {source})" if base_ok else f" or scenario {source}"))
            if base_ok:
                raise ScenarioError(format_errors(exc, what)) from None
            raise ScenarioError(format_errors(exc, f"scenario {source}", _blamer(overrides))) from None
        raise ScenarioError(format_errors(exc, f"scenario {source}")) from None
    except RecursionError:
        raise ScenarioError(f"scenario {source}: nested too deeply") from None


def load_scenario(name_or_path: str = "paper-sim", overrides: list[str] | None = None) -> Scenario:
    """Load, override and validate a scenario.

    Parameters
    ----------
    name_or_path : str
        A built-in name (see :func:`builtin_scenarios`) or a path to a YAML file.
    overrides : list of str, optional
        ``path.to.field=value`` items applied before validation.

    Raises
    ------
    ScenarioError
        With one line per invalid field; for a file that cannot be read or parsed, naming it
        and what is wrong (see :func:`omniform.files.read_text`).
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        from ..errors import ArgumentTypeError

        raise ArgumentTypeError(f"name_or_path must be a scenario name or the path of a scenario "
                                f"file, got {type(name_or_path).__name__}")
    name_or_path = os.fspath(name_or_path)
    if overrides is not None:
        ok = not isinstance(overrides, (str, bytes)) and hasattr(overrides, "__iter__")
        overrides = list(overrides) if ok else overrides
        if not ok or not all(isinstance(o, str) for o in overrides):
            from ..errors import ArgumentTypeError

            raise ArgumentTypeError("overrides must be a list of 'path.to.field=value' strings, "
                                    f"got {overrides!r}"[:160])
    data, source = read_scenario_data(name_or_path)
    return validate_scenario(data, source, overrides)


def read_scenario_data(name_or_path: str):
    """The raw fields of a built-in scenario or a scenario file, read by the safe YAML layer,
    and the name messages give it (the built-in name, or the file's path); not validated.
    Raises :class:`ScenarioError` for a file that cannot be read."""
    path = scenario_path(name_or_path)
    try:
        data = load_yaml(path, "scenario")
    except FileError as exc:
        raise ScenarioError(str(exc)) from None
    return data, (name_or_path if name_or_path in builtin_scenarios() else str(path))
