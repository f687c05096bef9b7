"""Building the sensor a scenario names (``sensor.kind``): the one place that maps a scenario's
sensor section to a sensor object -- the noisy angles of :mod:`omniform.sensing` or the vision
front end of :mod:`omniform.vision` -- for the loop and for whatever redraws a run's camera
frames."""

from __future__ import annotations

from ..sensing import AngleSensor

__all__ = ["make_sensor"]


def make_sensor(sc, params):
    """The sensor named by a scenario: noisy angles (eq. 3), or render -> detect.

    Parameters
    ----------
    sc : Scenario
    params : LoopParams
        Only ``params.d`` (marker offsets) and ``params.q`` are used.
    """
    if sc.sensor.kind == "angles":
        return AngleSensor(d=params.d, sigma=tuple(sc.sensor.sigma))
    if sc.sensor.kind == "vision":
        from ..scenarios.config import COLOURS
        from ..sensing.camera import CatadioptricCamera, RenderOptions, RobotLook
        from ..vision import VisionSensor

        v = sc.sensor.vision

        def camera(cfg):
            data = cfg.model_dump()
            data["principal_point"] = tuple(data["principal_point"])
            return CatadioptricCamera(**data)

        looks = (RobotLook(body_bgr=COLOURS[v.colours.leader], body_shape=v.body_shape),) + tuple(
            RobotLook(body_bgr=COLOURS[body], marker_bgr=COLOURS[marker], body_shape=v.body_shape)
            for body, marker in v.colours.followers[: params.q]
        )
        return VisionSensor(
            d=params.d,
            leader_camera=camera(v.leader_camera),
            follower_cameras=(camera(v.follower_camera),),
            looks=looks,
            render_options=RenderOptions(**v.render.model_dump()),
            hue_tolerance=v.hue_tolerance,
            angle_sigma=tuple(sc.sensor.sigma),
        )
    raise ValueError(f"unknown sensor kind {sc.sensor.kind!r}")
