"""Topics and JSON schemas of omniform's MCAP logs.

Every channel uses the ``json`` message encoding with a ``jsonschema`` schema. Poses, frames and
the 3-D scene use Foxglove's schemas by name (``foxglove.PoseInFrame``,
``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``), so Foxglove's 3D panel draws them; the
quantities of the paper use omniform's own schemas (``omniform.*``), whose fields Foxglove's Plot
and Raw Messages panels address by path, e.g. ``/estimate.followers[0].rho``.

Per-follower quantities are lists ``followers[i]`` in follower order (follower 1 first). Angles
are in radians, distances in metres, velocities in m/s and rad/s, and times in nanoseconds of
the run's clock (``t = 0`` at the first sample).
"""

from __future__ import annotations

import json

__all__ = ["TOPICS", "SCHEMAS", "schema_bytes", "FORMAT_VERSION"]

#: Version of the log layout written by :func:`omniform.io.write_mcap`; readers accept <= this.
FORMAT_VERSION = 1


def _num(description: str) -> dict:
    return {"type": "number", "description": description}


def _opt_num(description: str) -> dict:
    return {"type": ["number", "null"], "description": description + " (null where missing)"}


def _obj(title: str, description: str, properties: dict, required=None) -> dict:
    out = {"title": title, "description": description, "type": "object", "properties": properties}
    out["required"] = list(properties) if required is None else list(required)
    return out


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
    "description": "Timestamp of the sample",
}
_DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}
_VECTOR3 = _obj("foxglove.Vector3", "A vector in 3-D space", {k: _num(f"{k} coordinate") for k in "xyz"})
_QUATERNION = _obj("foxglove.Quaternion", "A rotation in 3-D space", {k: _num(f"{k} value") for k in "xyzw"})
_POSE = _obj("foxglove.Pose", "A position and orientation", {"position": _VECTOR3, "orientation": _QUATERNION})
_COLOR = _obj("foxglove.Color", "RGBA colour, each in [0, 1]", {k: _num(k) for k in ("r", "g", "b", "a")})


def _followers(item: dict, description: str) -> dict:
    return {"type": "array", "items": item, "description": description}


_SPHERE = _obj(
    "foxglove.SpherePrimitive",
    "An ellipsoid",
    {"pose": _POSE, "size": _VECTOR3, "color": _COLOR},
)
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    "An arrow",
    {
        "pose": _POSE,
        "shaft_length": _num("m"),
        "shaft_diameter": _num("m"),
        "head_length": _num("m"),
        "head_diameter": _num("m"),
        "color": _COLOR,
    },
)
_EMPTY_ARRAY = {"type": "array", "items": {"type": "object"}}
_SCENE_ENTITY = _obj(
    "foxglove.SceneEntity",
    "A visual element in a 3-D scene",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": {
            "type": "array",
            "items": _obj("foxglove.KeyValuePair", "A key with its value",
                          {"key": {"type": "string"}, "value": {"type": "string"}}),
        },
        "arrows": {"type": "array", "items": _ARROW},
        "cubes": _EMPTY_ARRAY,
        "spheres": {"type": "array", "items": _SPHERE},
        "cylinders": _EMPTY_ARRAY,
        "lines": _EMPTY_ARRAY,
        "triangles": _EMPTY_ARRAY,
        "texts": _EMPTY_ARRAY,
        "models": _EMPTY_ARRAY,
    },
)

_FOLLOWER_STATE = {
    "rho": _num("distance from the leader's centre to the follower's marker, m"),
    "psi": _num("view angle of the marker from the leader's heading, rad"),
    "beta": _num("relative heading theta_L - theta_F, rad"),
}

SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": _obj(
        "foxglove.PoseInFrame",
        "A timestamped pose in a named frame",
        {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    ),
    "foxglove.FrameTransforms": _obj(
        "foxglove.FrameTransforms",
        "Transforms between frames",
        {
            "transforms": {
                "type": "array",
                "items": _obj(
                    "foxglove.FrameTransform",
                    "Pose of a child frame in its parent frame",
                    {
                        "timestamp": _TIME,
                        "parent_frame_id": {"type": "string"},
                        "child_frame_id": {"type": "string"},
                        "translation": _VECTOR3,
                        "rotation": _QUATERNION,
                    },
                ),
            }
        },
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate",
        "Entities to add or replace in a 3-D scene",
        {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": _SCENE_ENTITY},
        },
    ),
    "omniform.Measurement": _obj(
        "omniform.Measurement",
        "The measurement y = (psi, beta) per follower that the EKF fuses (eq. 4)",
        {
            "timestamp": _TIME,
            "followers": _followers(
                _obj("omniform.FollowerMeasurement", "One follower's output",
                     {"psi": _opt_num("view angle of the marker in the leader's camera, rad"),
                      "beta": _opt_num("relative heading -xi + eta + pi, rad")}),
                "one entry per follower",
            ),
        },
    ),
    "omniform.ViewAngles": _obj(
        "omniform.ViewAngles",
        "View angles of each follower (eq. 3): xi and psi in the leader's camera, eta in the follower's",
        {
            "timestamp": _TIME,
            "followers": _followers(
                _obj("omniform.FollowerViewAngles", "One follower's view angles",
                     {"xi": _opt_num("leader camera: follower's centre, rad"),
                      "psi": _opt_num("leader camera: follower's marker, rad"),
                      "eta": _opt_num("follower camera: leader's centre, rad")}),
                "one entry per follower",
            ),
        },
    ),
    "omniform.PolarState": _obj(
        "omniform.PolarState",
        "The polar state s = (rho, psi, beta) of each follower relative to the leader (eq. 2)",
        {
            "timestamp": _TIME,
            "followers": _followers(_obj("omniform.FollowerState", "One follower's state", _FOLLOWER_STATE),
                                    "one entry per follower"),
        },
    ),
    "omniform.PolarEstimate": _obj(
        "omniform.PolarEstimate",
        "The estimator posterior s(k|k) with its covariance P(k|k) per follower (Sec. III-E; estimator.kind in the scenario attachment)",
        {
            "timestamp": _TIME,
            "followers": _followers(
                _obj(
                    "omniform.FollowerEstimate",
                    "One follower's estimate",
                    {
                        **_FOLLOWER_STATE,
                        "covariance": {
                            "type": "array",
                            "items": {"type": "number"},
                            "minItems": 9,
                            "maxItems": 9,
                            "description": "P(k|k), 3x3 row-major over (rho, psi, beta)",
                        },
                        "sigma_rho": _num("sqrt(P[0][0]), m"),
                    },
                ),
                "one entry per follower",
            ),
        },
    ),
    "omniform.Control": _obj(
        "omniform.Control",
        "Velocity inputs applied from this sample to the next",
        {
            "timestamp": _TIME,
            "leader": _obj("omniform.UnicycleInput", "Leader input u_L",
                           {"v": _num("linear velocity v_L, m/s"), "omega": _num("angular velocity omega_L, rad/s")}),
            "followers": _followers(
                _obj("omniform.UnicycleInput", "Follower command u_F (eqs. 19-20)",
                     {"v": _num("linear velocity v_F, m/s"), "omega": _num("angular velocity omega_F, rad/s")}),
                "one entry per follower",
            ),
        },
    ),
    "omniform.Observability": _obj(
        "omniform.Observability",
        "Observability index det J_bar = (psi' + omega_L)/rho (eq. 13) per follower, 1/(m s)",
        {
            "timestamp": _TIME,
            "followers": _followers(
                _obj("omniform.FollowerObservability", "One follower's index",
                     {"det_jbar": _opt_num("on the true state"),
                      "det_jbar_est": _opt_num("on the estimate")},
                     required=[]),
                "one entry per follower",
            ),
        },
    ),
    "foxglove.CompressedImage": _obj(
        "foxglove.CompressedImage",
        "A compressed image (Foxglove's schema): a camera frame with the detections drawn on",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string", "description": "the robot's frame (leader, follower_i)"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "the encoded image"},
            "format": {"type": "string", "description": "image format: jpeg"},
        },
    ),
}

#: Topic -> (schema name, what it carries). ``{i}`` is the follower number, from 1.
TOPICS: dict[str, tuple[str, str]] = {
    "/measurement": ("omniform.Measurement", "measured y = (psi, beta) per follower — replay input"),
    "/control": ("omniform.Control", "applied inputs u_L and u_F per follower — replay input"),
    "/view_angles": ("omniform.ViewAngles", "measured (xi, psi, eta) — replay input when /measurement is absent"),
    "/estimate": ("omniform.PolarEstimate", "EKF estimate s(k|k) and P(k|k) computed online"),
    "/observability": ("omniform.Observability", "det J_bar on the true and on the estimated state"),
    "/truth/state": ("omniform.PolarState", "true polar state (simulated runs)"),
    "/truth/view_angles": ("omniform.ViewAngles", "noise-free view angles from the true poses (simulated runs)"),
    "/tf": ("foxglove.FrameTransforms", "world -> leader and world -> follower_{i} (true poses)"),
    "/leader/pose": ("foxglove.PoseInFrame", "true leader pose in frame world"),
    "/follower_{i}/pose": ("foxglove.PoseInFrame", "true follower pose in frame world"),
    "/follower_{i}/estimate": ("foxglove.PoseInFrame", "estimated marker position and heading in frame leader"),
    "/scene": ("foxglove.SceneUpdate", "95 % ellipses of the estimated marker positions, frame leader"),
    "/leader/camera/image": ("foxglove.CompressedImage", "leader's camera frame, detections drawn (vision runs)"),
    "/follower_{i}/camera/image": ("foxglove.CompressedImage", "follower's camera frame, detections drawn (vision runs)"),
}


def schema_bytes(name: str) -> bytes:
    """The JSON schema ``name`` as bytes for an MCAP schema record."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()
