"""File formats: the only code in twinspect that touches disk."""

from twinspect.io.atomic import atomic_write_bytes, atomic_write_text, read_json, write_json
from twinspect.io.bop import (
    GTInstance,
    SceneCamera,
    image_path,
    load_bop_frame,
    read_camera_json,
    read_models_info,
    read_scene_camera,
    read_scene_gt,
    write_camera_json,
    write_models_info,
    write_scene_camera,
    write_scene_gt,
)
from twinspect.io.images import decode_depth, decode_rgb, read_depth, read_rgb, write_depth, write_rgb

__all__ = [
    "GTInstance",
    "SceneCamera",
    "atomic_write_bytes",
    "atomic_write_text",
    "decode_depth",
    "decode_rgb",
    "image_path",
    "load_bop_frame",
    "read_camera_json",
    "read_depth",
    "read_json",
    "read_models_info",
    "read_rgb",
    "read_scene_camera",
    "read_scene_gt",
    "write_camera_json",
    "write_depth",
    "write_json",
    "write_models_info",
    "write_rgb",
    "write_scene_camera",
    "write_scene_gt",
]
