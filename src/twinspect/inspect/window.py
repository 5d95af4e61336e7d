"""The part's window: the frame cropped around the twin's projection, and the results pasted back.

Everything after the pose (sensor measurement, ICP refinement, render, comparison, verdicts) only looks at the
twin's pixels and a few dozen pixels around them. Cropping the frame to the twin's projected box, grown by
more than any stage reaches beyond the twin, gives the same answers on a fraction of the pixels: the crop is a
camera of its own (same focal lengths, principal point moved by the crop's origin), so the renderer and every
stage work on it unchanged. The results are pasted back into full-frame arrays with the values the full frame
has where there is no twin.

A large window (a 2 MP view) is also decimated (``InspectConfig.window_max_pixels``): refined and judged on every
``k``-th pixel, its verdicts' masks brought back to every pixel by :func:`upsample_mask`, which follows the
twin's full-resolution part boundaries and the frame's depth deviation rather than the coarse grid's.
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
from twinspect.core.errors import FrameError
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import grow_box
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render, box_corners, projected_box

__all__ = ["part_window", "crop_frame", "uncrop_render", "uncrop_comparison", "uncrop_verdicts", "search_stride",
           "decimate_frame", "paste", "upsample_nearest", "upsample_render", "upsample_comparison", "aligned_box",
           "guide_labels", "upsample_mask"]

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


def upsample_nearest(arr: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """A map of the grid decimated by ``stride`` (:func:`decimate_frame`) on every pixel of ``shape`` (H, W):
    each pixel takes the value of the grid point at or before it in both axes."""
    if stride <= 1:
        return arr
    h, w = shape
    return np.repeat(np.repeat(arr, stride, axis=0)[:h], stride, axis=1)[:, :w]


def upsample_render(render: Render, stride: int, shape: tuple[int, int]) -> Render:
    """``render`` of the grid decimated by ``stride`` on every pixel of ``shape`` (:func:`upsample_nearest`)."""
    if stride <= 1:
        return render
    return Render(upsample_nearest(render.rgb, stride, shape), upsample_nearest(render.depth_mm, stride, shape),
                  upsample_nearest(render.part_id, stride, shape))


def upsample_comparison(cmp: Comparison, stride: int, shape: tuple[int, int]) -> Comparison:
    """``cmp`` of the grid decimated by ``stride`` on every pixel of ``shape`` (:func:`upsample_nearest`; the
    regions' boxes, areas and part counts in full-resolution pixels)."""
    if stride <= 1:
        return cmp
    d = cmp.depth
    grid = d.abs_mm.shape
    changes: dict[str, Any] = {"depth": DepthDeviation(*(upsample_nearest(a, stride, shape)
                                                         for a in (d.abs_mm, d.signed_mm, d.valid)))}
    for f in fields(cmp):
        v = getattr(cmp, f.name)
        if f.name != "depth" and isinstance(v, np.ndarray) and v.ndim == 2 and v.shape == grid:
            changes[f.name] = upsample_nearest(v, stride, shape)
    regions = []
    for r in cmp.regions:
        mask = upsample_nearest(r.mask, stride, shape)
        regions.append(replace(r, mask=mask, area_px=int(np.count_nonzero(mask)),
                               parts={p: n * stride * stride for p, n in r.parts.items()},
                               bbox=(r.bbox[0] * stride, r.bbox[1] * stride, r.bbox[2] * stride,
                                     r.bbox[3] * stride)))
    changes["regions"] = tuple(regions)
    return replace(cmp, **changes)


def aligned_box(masks: list[np.ndarray], stride: int, shape: tuple[int, int], margin: int = 1) -> Box | None:
    """The full-resolution box ``(x0, y0, x1, y1)`` (end exclusive) of ``masks`` (on the grid decimated by
    ``stride`` of a crop of ``shape`` (H, W)) grown by ``margin`` grid points, with ``x0``, ``y0`` and ``x1 - 1``,
    ``y1 - 1`` on grid points (or at the crop's end), so every pixel's grid neighbours lie inside it; None when
    every mask is empty."""
    if not masks:
        return None
    rows = np.zeros(masks[0].shape[0], bool)
    cols = np.zeros(masks[0].shape[1], bool)
    for m in masks:
        if m.any():
            rows |= m.any(axis=1)
            cols |= m.any(axis=0)
    if not rows.any():
        return None
    h, w = shape
    r, c = np.flatnonzero(rows), np.flatnonzero(cols)
    hc, wc = len(rows), len(cols)
    i0, i1 = max(int(r[0]) - margin, 0), min(int(r[-1]) + margin, hc - 1)
    j0, j1 = max(int(c[0]) - margin, 0), min(int(c[-1]) + margin, wc - 1)
    y1 = h if i1 == hc - 1 else i1 * stride + 1
    x1 = w if j1 == wc - 1 else j1 * stride + 1
    return j0 * stride, i0 * stride, x1, y1


def guide_labels(part_id: np.ndarray, signed_mm: np.ndarray, tau_mm: float) -> np.ndarray:
    """(H, W) int32 labels of the full-resolution guide of :func:`upsample_mask`: ``4 (part + 1) + c``, with the
    depth class ``c`` 1 farther / 2 nearer than the twin by more than ``tau_mm``, 3 no depth to compare (NaN in
    ``signed_mm``, frame minus twin, mm), 0 agreeing; ``part`` is -1 off the twin."""
    lab = 4 * (part_id.astype(np.int32) + 1)
    with np.errstate(invalid="ignore"):
        cls = np.where(np.isnan(signed_mm), 3, np.where(signed_mm > tau_mm, 1, np.where(signed_mm < -tau_mm, 2, 0)))
    return lab + cls.astype(np.int32)


def upsample_mask(coarse: np.ndarray, labels: np.ndarray, stride: int, origin: tuple[int, int]) -> np.ndarray:
    """A mask of the grid decimated by ``stride`` on every pixel of a box, guided by the box's full-resolution
    ``labels`` (:func:`guide_labels`).

    Each pixel takes the majority (ties in) of the grid points around it (the up to four at or next to it) that
    carry its label; without one, of those on its part; without one either (a sliver of a part one pixel wide
    between grid points), of its part's among the sixteen grid points within two steps, and the nearest grid
    point's value when none is. So a mask that follows a part's pixels follows them at full resolution, and a
    defect region's boundary follows the frame's depth deviation, not the grid.

    Parameters
    ----------
    coarse : (Hc, Wc) bool
        The mask on the grid: point ``(i, j)`` is the crop's pixel ``(stride i, stride j)``.
    labels : (h, w) int
        Labels of the box's pixels; the box starts at pixel ``origin`` (y0, x0), on a grid point, and its last row
        and column lie on grid points or at the crop's end (:func:`aligned_box`).
    stride : int
    origin : (int, int)

    Returns
    -------
    (h, w) bool
    """
    y0, x0 = origin
    if y0 % stride or x0 % stride:
        raise FrameError(f"upsample_mask: the box must start on a grid point of stride {stride}, got {origin}")
    h, w = labels.shape
    hc, wc = coarse.shape
    ys, xs = np.arange(y0, y0 + h), np.arange(x0, x0 + w)
    grid = labels[::stride, ::stride]  # the labels of the box's grid points
    gi0, gj0 = y0 // stride, x0 // stride
    part = labels >> 2
    same = np.zeros((h, w), np.int8)
    vote = np.zeros((h, w), np.int8)
    same_part = np.zeros((h, w), np.int8)
    vote_part = np.zeros((h, w), np.int8)
    for yi in (ys // stride, np.minimum(-(-ys // stride), hc - 1)):
        for xj in (xs // stride, np.minimum(-(-xs // stride), wc - 1)):
            gl = grid[(yi - gi0)[:, None], (xj - gj0)[None, :]]
            m = coarse[yi[:, None], xj[None, :]]
            s = gl == labels
            same += s
            vote += s & m
            s = (gl >> 2) == part
            same_part += s
            vote_part += s & m
    by_label = (2 * vote >= same) & (vote > 0)
    by_part = (2 * vote_part >= same_part) & (vote_part > 0)
    out: np.ndarray = np.where(same > 0, by_label, by_part)
    ly, lx = np.nonzero(same_part == 0)  # a sliver of a part between grid points: its part's points further out
    if ly.size:
        out[ly, lx] = _lone_pixels(coarse, grid, part, (ly, lx), stride, (y0, x0))
    return out


def _lone_pixels(coarse: np.ndarray, grid: np.ndarray, part: np.ndarray, idx: tuple[np.ndarray, np.ndarray],
                 stride: int, origin: tuple[int, int]) -> np.ndarray:
    """:func:`upsample_mask` for the pixels ``idx`` of the box none of whose four grid neighbours is on their part:
    the majority of their part's grid points among the 4 x 4 around them, else the nearest grid point."""
    y0, x0 = origin
    hc, wc = coarse.shape
    gh, gw = grid.shape
    gi0, gj0 = y0 // stride, x0 // stride
    ys, xs = idx[0] + y0, idx[1] + x0
    mine = part[idx]
    same = np.zeros(ys.shape, np.int16)
    vote = np.zeros(ys.shape, np.int16)
    for di in (-1, 0, 1, 2):
        yi = np.clip(ys // stride + di, gi0, min(gi0 + gh, hc) - 1)
        for dj in (-1, 0, 1, 2):
            xj = np.clip(xs // stride + dj, gj0, min(gj0 + gw, wc) - 1)
            s = (grid[yi - gi0, xj - gj0] >> 2) == mine
            same += s
            vote += s & coarse[yi, xj]
    near = coarse[np.minimum((ys + stride // 2) // stride, hc - 1), np.minimum((xs + stride // 2) // stride, wc - 1)]
    out: np.ndarray = np.where(same > 0, (2 * vote >= same) & (vote > 0), near)
    return out
