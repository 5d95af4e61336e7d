"""Read externally supplied model-to-camera poses (e.g. from FoundationPose or a robot) from JSON.

Accepted layouts (translations in mm, rotations row-major)::

    {"R": [9 values] or [[3], [3], [3]], "t_mm": [3 values]}                 one pose
    [{"R": ..., "t_mm": ...}, ...]                                           several poses
    {"cam_R_m2c": [9], "cam_t_m2c": [3], "obj_id": 5}                        one BOP instance
    {"<im_id>": [{"cam_R_m2c": ..., "cam_t_m2c": ..., "obj_id": ...}, ...]}  BOP scene_gt.json
"""

from __future__ import annotations

import os
from pathlib import Path

from twinspect.core.errors import DataFormatError, TwinspectError
from twinspect.core.pose import Pose, check_rotation
from twinspect.io.atomic import read_json

__all__ = ["read_pose_file", "parse_poses"]

_FILE_ROT_TOL = 1e-2  # rotations rounded in files (as BOP's) are snapped to the nearest rotation


def _pose(entry, where: str, keys: tuple[str, str]) -> Pose:
    kr, kt = keys
    for k in keys:
        if k not in entry:
            raise DataFormatError(f"{where}: missing the field '{k}' (expected '{kr}' with 9 values, '{kt}' with 3)")
    try:
        return Pose(check_rotation(entry[kr], name=kr, tol=_FILE_ROT_TOL), entry[kt])
    except TwinspectError as exc:
        raise DataFormatError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise DataFormatError(f"{where}: '{kr}'/'{kt}' must be numbers: {exc}") from None


def parse_poses(data, where: str = "poses", im_id: int | None = None, obj_id: int | None = None) -> list[Pose]:
    """Poses from parsed JSON in any layout of :func:`read_pose_file` (``where`` names the source in errors)."""
    if isinstance(data, dict) and "R" in data:
        return [_pose(data, where, ("R", "t_mm"))]
    if isinstance(data, dict) and "cam_R_m2c" in data:
        return [_pose(data, where, ("cam_R_m2c", "cam_t_m2c"))]
    if isinstance(data, list):
        out = []
        for i, e in enumerate(data):
            if not isinstance(e, dict):
                raise DataFormatError(f"{where}[{i}]: expected an object with R and t_mm, got {type(e).__name__}")
            if obj_id is not None and "obj_id" in e:
                oid = e["obj_id"]
                if not isinstance(oid, int) or isinstance(oid, bool):
                    raise DataFormatError(f"{where}[{i}].obj_id: expected an integer object id, got {oid!r}")
                if oid != obj_id:
                    continue
            keys = ("cam_R_m2c", "cam_t_m2c") if "cam_R_m2c" in e else ("R", "t_mm")
            out.append(_pose(e, f"{where}[{i}]", keys))
        return out
    if isinstance(data, dict) and data and all(isinstance(v, list) for v in data.values()):
        if not all(k.isascii() and k.isdigit() and str(int(k)) == k for k in data):
            raise DataFormatError(f"{where}: a scene_gt-style file must be keyed by image id (digits, no sign, space "
                                  f"or leading zero), got {list(data)[:3]}")
        ids = sorted(int(k) for k in data)
        if im_id is None:
            if len(ids) != 1:
                raise DataFormatError(f"{where}: holds images {ids[:10]}; say which one (im_id)")
            im_id = ids[0]
        if im_id not in ids:
            raise DataFormatError(f"{where}: no entry for image {im_id}; images: {ids[:10]}")
        return parse_poses(data[str(im_id)], f"{where}[{im_id}]", obj_id=obj_id)
    raise DataFormatError(
        f"{where}: expected a pose {{'R': [9], 't_mm': [3]}}, a list of them, or BOP scene_gt entries; "
        f"got {type(data).__name__}"
    )


def read_pose_file(path: str | os.PathLike[str], im_id: int | None = None, obj_id: int | None = None) -> list[Pose]:
    """Read model-to-camera poses from a JSON file (layouts in the module docstring).

    Parameters
    ----------
    path : path
        The JSON file.
    im_id : int, optional
        Image of a ``scene_gt``-style file (needed when it holds several).
    obj_id : int, optional
        Keep only instances of this object (BOP entries with ``obj_id``).

    Returns
    -------
    list of Pose
        In file order; empty when a filter matched nothing.

    Raises
    ------
    DataFormatError
        Missing or malformed file, missing fields, a matrix that is not a rotation, non-numeric values.
    """
    path = Path(path)
    return parse_poses(read_json(path), str(path), im_id, obj_id)
