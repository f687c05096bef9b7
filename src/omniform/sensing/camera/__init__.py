"""Central catadioptric (panoramic) camera: unified sphere model and scene renderer."""

from .model import (
    CatadioptricCamera,
    back_project,
    body_to_camera,
    camera_to_body,
    image_azimuth,
    paper_follower_camera,
    paper_leader_camera,
    project,
    view_angle_from_pixels,
)
from .render import (
    SCARAB_SIZE,
    RenderOptions,
    RobotLook,
    background_image,
    default_looks,
    ray_table,
    render_scene,
    render_view,
    save_frame,
    scene_objects,
)

__all__ = [
    "CatadioptricCamera",
    "project",
    "back_project",
    "body_to_camera",
    "camera_to_body",
    "image_azimuth",
    "view_angle_from_pixels",
    "paper_leader_camera",
    "paper_follower_camera",
    "SCARAB_SIZE",
    "RobotLook",
    "RenderOptions",
    "default_looks",
    "ray_table",
    "background_image",
    "render_view",
    "render_scene",
    "scene_objects",
    "save_frame",
]
