"""The part's window: the frame cropped around the twin's projection, and the results pasted back.

Everything after the pose (sensor measurement, ICP refinement, render, comparison, verdicts) only looks at the
twin's pixels and a few dozen pixels around them. Cropping the frame to the twin's projected box, grown by
more than any stage reaches beyond the twin, gives the same answers on a fraction of the pixels: the crop is a
camera of its own (same focal lengths, principal point moved by the crop's origin), so the renderer and every
stage work on it unchanged. The results are pasted back into full-frame arrays with the values the full frame
has where there is no twin.

A large window (a 2 MP view) is also decimated (``InspectConfig.window_max_pixels``): refined and judged on every
``k``-th pixel, its verdicts' masks brought back to every pixel by :mod:`~twinspect.inspect.upsample`.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.compare.comparison import Comparison
from twinspect.compare.deviation import DepthDeviation
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import grow_box
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render, box_corners, projected_box

__all__ = ["part_window", "crop_frame", "uncrop_render", "uncrop_comparison", "uncrop_verdicts", "search_stride",
           "decimate_frame", "paste"]

# the reach of the pose stages beyond the twin's projected box, as a fraction of its larger side: the sensor is
# measured in the box grown by 30 %, the ICP target in the box grown by 15 %
POSE_REACH = 0.35
# pixels more on every side: neighbourhoods of morphology, second differences, edge-band distances
_PAD_PX = 24
# a window that covers more than this fraction of the frame is not worth the copies: the whole frame is used
_MAX_FRACTION = 0.75


def part_window(model: TwinModel, pose: Pose, intrinsics: CameraIntrinsics, search_mm: float = 0.0,
                reach: float = 0.0) -> Box | None:
    """The pixel box ``(x0, y0, x1, y1)`` (end exclusive) the stages after the pose look at, or None for the
    whole frame (the model crosses the camera plane, is out of view, or fills most of the frame).

    Parameters
    ----------
    model : TwinModel
    pose : Pose
        Model-to-camera, mm.
    intrinsics : CameraIntrinsics
    search_mm : float
        How far from its place a part is looked for (the position rule's search distance), mm: added at the
        nearest range of the model's box.
    reach : float
        Room beyond the projected box as a fraction of its larger side (:data:`POSE_REACH` for the pose stages,
        0 for the comparison and the verdicts, which look at the twin's pixels and their neighbours only).
    """
    box = projected_box(model, pose, intrinsics)
    if box is None or box == (0, 0, 0, 0):
        return None
    z_near = float(box_corners(model, pose)[:, 2].min())
    search_px = math.ceil(search_mm * max(intrinsics.fx, intrinsics.fy) / max(z_near, 1.0)) if search_mm > 0 else 0
    side = max(box[2] - box[0], box[3] - box[1])
    win = grow_box(box, int(reach * side) + search_px + _PAD_PX, intrinsics.shape)
    if (win[2] - win[0]) * (win[3] - win[1]) > _MAX_FRACTION * intrinsics.width * intrinsics.height:
        return None
    return win


def crop_intrinsics(intrinsics: CameraIntrinsics, box: Box) -> CameraIntrinsics:
    """The camera of the crop ``box`` (:meth:`~twinspect.core.camera.CameraIntrinsics.cropped`)."""
    return intrinsics.cropped(box)


def crop_frame(frame: RGBDFrame, box: Box) -> RGBDFrame:
    """``frame`` cropped to ``box`` (contiguous copies), with the crop's camera."""
    x0, y0, x1, y1 = box
    return frame.derived(lambda rgb: np.ascontiguousarray(rgb[y0:y1, x0:x1]),
                         np.ascontiguousarray(frame.depth_mm[y0:y1, x0:x1]), crop_intrinsics(frame.intrinsics, box))


def search_stride(intrinsics: CameraIntrinsics, max_pixels: int) -> int:
    """The smallest integer stride that brings a frame of ``intrinsics`` to at most ``max_pixels`` (1: as it is)."""
    if max_pixels <= 0 or intrinsics.width * intrinsics.height <= max_pixels:
        return 1
    return math.ceil(math.sqrt(intrinsics.width * intrinsics.height / max_pixels))


def decimate_frame(frame: RGBDFrame, stride: int) -> RGBDFrame:
    """Every ``stride``-th pixel of ``frame`` in both axes (no averaging: depth is not mixed across edges), with
    the camera of that grid: pixel ``(i, j)`` is the frame's ``(stride * i, stride * j)``, so ``u' = u / stride``
    for the OpenCV convention of pixel centres at integers (focal lengths and principal point divided)."""
    if stride <= 1:
        return frame
    return frame.derived(lambda rgb: np.ascontiguousarray(rgb[::stride, ::stride]),
                         np.ascontiguousarray(frame.depth_mm[::stride, ::stride]), frame.intrinsics.decimated(stride))


def paste(arr: np.ndarray, box: Box, shape: tuple[int, int], fill: Any) -> np.ndarray:
    """``arr`` of the crop ``box`` in a new full-frame array of ``shape`` (H, W), ``fill`` elsewhere."""
    x0, y0, x1, y1 = box
    out = np.full(shape + arr.shape[2:], fill, arr.dtype) if fill != 0 else np.zeros(shape + arr.shape[2:],
                                                                                      arr.dtype)
    out[y0:y1, x0:x1] = arr
    return out


def uncrop_render(render: Render, box: Box, shape: tuple[int, int]) -> Render:
    """``render`` of the crop ``box`` as a render of the full frame of ``shape`` (H, W)."""
    return Render(paste(render.rgb, box, shape, 0), paste(render.depth_mm, box, shape, 0),
                  paste(render.part_id, box, shape, -1))


# the full frame's values where there is no twin (every map is computed over the twin's pixels)
_COMPARISON_FILL = {"delta_e": np.nan, "judged_part_id": -1, "farther_tolerance_mm": np.inf,
                    "nearer_tolerance_mm": np.inf}


def uncrop_comparison(cmp: Comparison, box: Box, shape: tuple[int, int]) -> Comparison:
    """``cmp`` of the crop ``box`` as the comparison of the full frame of ``shape`` (H, W)."""
    x0, y0 = box[0], box[1]
    d = cmp.depth
    depth = DepthDeviation(paste(d.abs_mm, box, shape, np.nan), paste(d.signed_mm, box, shape, np.nan),
                           paste(d.valid, box, shape, False))
    changes: dict[str, Any] = {"depth": depth}
    for f in fields(cmp):
        v = getattr(cmp, f.name)
        if isinstance(v, np.ndarray) and v.ndim == 2 and v.shape == (box[3] - box[1], box[2] - box[0]):
            changes[f.name] = paste(v, box, shape, _COMPARISON_FILL.get(f.name, 0))
    changes["regions"] = tuple(
        replace(r, mask=paste(r.mask, box, shape, False), bbox=(r.bbox[0] + x0, r.bbox[1] + y0, *r.bbox[2:]))
        for r in cmp.regions)
    return replace(cmp, **changes)


def uncrop_verdicts(verdicts: list[PartVerdict], box: Box, shape: tuple[int, int]) -> list[PartVerdict]:
    """The verdicts of the crop ``box`` with their masks in the full frame of ``shape`` (H, W)."""
    return [replace(v, mask=paste(v.mask, box, shape, False)) for v in verdicts]

