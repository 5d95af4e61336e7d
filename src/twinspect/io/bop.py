"""BOP dataset files (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md).

Units as BOP defines them: translations in mm, ``depth_scale`` = mm per stored depth unit.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import DataFormatError, TwinspectError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose, check_rotation
from twinspect.io.atomic import read_json, write_json
from twinspect.io.images import read_depth, read_rgb

__all__ = [
    "SceneCamera",
    "GTInstance",
    "read_camera_json",
    "write_camera_json",
    "read_scene_camera",
    "write_scene_camera",
    "read_scene_gt",
    "write_scene_gt",
    "read_models_info",
    "write_models_info",
    "image_path",
    "load_bop_frame",
]

_T = TypeVar("_T")


@dataclass(frozen=True)
class SceneCamera:
    """One image's entry of ``scene_camera.json``.

    ``world_to_camera`` is BOP's ``cam_R_w2c`` / ``cam_t_w2c`` (mm) when recorded (e.g. a robot rig).
    """

    intrinsics: CameraIntrinsics
    depth_scale: float
    world_to_camera: Pose | None = None


@dataclass(frozen=True)
class GTInstance:
    """One object instance of ``scene_gt.json``: its id and model-to-camera pose (mm)."""

    obj_id: int
    pose: Pose


def _field(d: Any, key: str, path: Path, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise DataFormatError(f"{path}: {where} is missing the field '{key}'")
    return d[key]


def _wrap(path: Path, where: str, fn: Callable[..., _T], *args: Any) -> _T:
    try:
        with np.errstate(all="ignore"):  # absurd values (1e308) fail the checks, without numpy warnings first
            return fn(*args)
    except (TwinspectError, TypeError, ValueError) as exc:  # already naming the file when a DataFormatError
        raise DataFormatError(str(exc) if isinstance(exc, DataFormatError) else f"{path}: {where}: {exc}") from None


# Rotations in public BOP files (e.g. LM-O) deviate from orthonormal by up to ~2e-3; accept that much and
# snap to the nearest rotation, reject anything further off.
_FILE_ROT_TOL = 1e-2


def _int_key(key: str, path: Path, what: str) -> int:
    """A JSON object key that must be a non-negative integer (an image or object id), as an int."""
    if not (key.isascii() and key.isdigit()):
        raise DataFormatError(f"{path}: key {key!r}: expected a {what} (a non-negative integer), got {key!r}")
    return int(key)


def _int_value(value: Any, path: Path, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise DataFormatError(f"{path}: {where}: expected an integer, got {value!r}")
    return value


def _file_pose(R: Any, t: Any) -> Pose:
    return Pose(check_rotation(R, tol=_FILE_ROT_TOL), t)


def _positive_scale(value: Any, path: Path, where: str) -> float:
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise DataFormatError(f"{path}: {where}: depth_scale must be a number, got {value!r}") from None
    if not np.isfinite(scale) or scale <= 0:
        raise DataFormatError(f"{path}: {where}: depth_scale must be > 0 (mm per unit), got {value!r}")
    return scale


def read_camera_json(path: str | os.PathLike[str]) -> tuple[CameraIntrinsics, float | None]:
    """Read a BOP ``camera.json``: intrinsics and ``depth_scale`` (None when the file has none)."""
    path = Path(path)
    d = read_json(path)
    vals = {k: _field(d, k, path, "camera") for k in ("fx", "fy", "cx", "cy", "width", "height")}
    intr = _wrap(path, "camera", lambda: CameraIntrinsics(**vals))
    scale = d.get("depth_scale")
    return intr, (None if scale is None else _positive_scale(scale, path, "camera"))


def write_camera_json(path: str | os.PathLike[str], intrinsics: CameraIntrinsics, depth_scale: float) -> Path:
    i = intrinsics
    return write_json(
        path,
        {"cx": i.cx, "cy": i.cy, "depth_scale": float(depth_scale), "fx": i.fx, "fy": i.fy,
         "height": i.height, "width": i.width},
    )


def read_scene_camera(path: str | os.PathLike[str], width: int, height: int) -> dict[int, SceneCamera]:
    """Read ``scene_camera.json``; ``width``/``height`` come from ``camera.json`` (BOP keeps them there)."""
    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict):
        raise DataFormatError(f"{path}: expected an object keyed by image id, got {type(d).__name__}")
    out: dict[int, SceneCamera] = {}
    for key, entry in d.items():
        im_id = _int_key(key, path, "image id")
        where = f"image {key}"
        K = _field(entry, "cam_K", path, where)
        intr = _wrap(path, f"{where} cam_K", CameraIntrinsics.from_K, K, width, height)
        scale = _positive_scale(_field(entry, "depth_scale", path, where), path, where)
        w2c = None
        if "cam_R_w2c" in entry or "cam_t_w2c" in entry:
            R = _field(entry, "cam_R_w2c", path, where)
            t = _field(entry, "cam_t_w2c", path, where)
            w2c = _wrap(path, f"{where} cam_R_w2c", _file_pose, R, t)
        out[im_id] = SceneCamera(intr, scale, w2c)
    return dict(sorted(out.items()))


def write_scene_camera(path: str | os.PathLike[str], cameras: dict[int, SceneCamera]) -> Path:
    d = {}
    for im_id, cam in sorted(cameras.items()):
        entry = {"cam_K": cam.intrinsics.K.reshape(-1).tolist(), "depth_scale": float(cam.depth_scale)}
        if cam.world_to_camera is not None:
            entry["cam_R_w2c"] = cam.world_to_camera.R.reshape(-1).tolist()
            entry["cam_t_w2c"] = cam.world_to_camera.t_mm.tolist()
        d[str(im_id)] = entry
    return write_json(path, d)


def read_scene_gt(path: str | os.PathLike[str]) -> dict[int, list[GTInstance]]:
    """Read ``scene_gt.json``: per image id, the object instances with model-to-camera poses (mm)."""
    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict):
        raise DataFormatError(f"{path}: expected an object keyed by image id, got {type(d).__name__}")
    out: dict[int, list[GTInstance]] = {}
    for key, entries in d.items():
        im_id = _int_key(key, path, "image id")
        if not isinstance(entries, list):
            raise DataFormatError(f"{path}: image {key}: expected a list of instances")
        insts = []
        for n, e in enumerate(entries):
            where = f"image {key} instance {n}"
            R = _field(e, "cam_R_m2c", path, where)
            t = _field(e, "cam_t_m2c", path, where)
            obj = _int_value(_field(e, "obj_id", path, where), path, f"{where} obj_id")
            pose = _wrap(path, f"{where} cam_R_m2c", _file_pose, R, t)
            insts.append(GTInstance(obj, pose))
        out[im_id] = insts
    return dict(sorted(out.items()))


def write_scene_gt(path: str | os.PathLike[str], gt: dict[int, list[GTInstance]]) -> Path:
    d = {
        str(im_id): [
            {"cam_R_m2c": g.pose.R.reshape(-1).tolist(), "cam_t_m2c": g.pose.t_mm.tolist(), "obj_id": g.obj_id}
            for g in insts
        ]
        for im_id, insts in sorted(gt.items())
    }
    return write_json(path, d)


def read_models_info(path: str | os.PathLike[str]) -> dict[int, dict[str, Any]]:
    """Read ``models_info.json`` (diameter and extents in mm) keyed by object id."""
    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict):
        raise DataFormatError(f"{path}: expected an object keyed by object id, got {type(d).__name__}")
    out = {}
    for key, info in d.items():
        _field(info, "diameter", path, f"object {key}")
        out[_int_key(key, path, "object id")] = dict(info)
    return dict(sorted(out.items()))


def write_models_info(path: str | os.PathLike[str], info: dict[int, dict[str, Any]]) -> Path:
    return write_json(path, {str(k): v for k, v in sorted(info.items())})


def image_path(scene_dir: str | os.PathLike[str], kind: str, im_id: int) -> Path:
    """Path of ``rgb``/``depth`` image ``im_id`` in a BOP scene folder (PNG, or JPEG for rgb)."""
    scene_dir = Path(scene_dir)
    p = scene_dir / kind / f"{im_id:06d}.png"
    if not p.exists() and kind == "rgb":
        jpg = p.with_suffix(".jpg")
        if jpg.exists():
            return jpg
    return p


def load_bop_frame(
    scene_dir: str | os.PathLike[str], im_id: int, camera_json: str | os.PathLike[str]
) -> tuple[RGBDFrame, list[GTInstance], SceneCamera]:
    """Load image ``im_id`` of a BOP scene: the frame (depth in mm), its GT instances and camera entry."""
    scene_dir = Path(scene_dir)
    base, _ = read_camera_json(camera_json)
    cams = read_scene_camera(scene_dir / "scene_camera.json", base.width, base.height)
    if im_id not in cams:
        raise DataFormatError(f"{scene_dir / 'scene_camera.json'}: no entry for image {im_id}")
    cam = cams[im_id]
    gt_path = scene_dir / "scene_gt.json"
    gt = read_scene_gt(gt_path).get(im_id, []) if gt_path.exists() else []
    rgb = read_rgb(image_path(scene_dir, "rgb", im_id), cam.intrinsics)
    depth = read_depth(image_path(scene_dir, "depth", im_id), cam.depth_scale, cam.intrinsics)
    return RGBDFrame(rgb, depth, cam.intrinsics), gt, cam
