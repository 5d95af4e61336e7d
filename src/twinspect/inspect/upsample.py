"""A window judged on a coarser grid, brought back to every pixel (``InspectConfig.window_max_pixels``).

A large window (a 2 MP view) is refined and judged on every ``k``-th pixel (:func:`~twinspect.inspect.window
.decimate_frame`: grid point ``(i, j)`` is pixel ``(k i, k j)``). Its verdicts' masks are brought back to every
pixel by :func:`upsample_mask`, guided by the twin rendered at full resolution in the masks' box and the frame's
depth there (:func:`full_resolution_masks`), so they follow the parts' silhouettes and the defects' boundaries at
full resolution, not the grid's. The result's maps (render, comparison, images) repeat each grid point over the
pixels up to the next one (:func:`upsample_nearest`).
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.compare.comparison import Comparison
from twinspect.compare.deviation import DepthDeviation
from twinspect.core.errors import FrameError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render, render_variant

if TYPE_CHECKING:
    from twinspect.cad.model import TwinModel
    from twinspect.inspect.station import Station
    from twinspect.render.base import Renderer

__all__ = ["upsample_nearest", "upsample_render", "upsample_comparison", "aligned_box", "guide_labels",
           "upsample_mask", "full_resolution_masks"]


def upsample_nearest(arr: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """A map of the grid decimated by ``stride`` (:func:`~twinspect.inspect.window.decimate_frame`) on every pixel
    of ``shape`` (H, W): each pixel takes the value of the grid point at or before it in both axes."""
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


def full_resolution_masks(renderer: Renderer, view: RGBDFrame, pose: Pose, twin: TwinModel,
                          comparison: Comparison | None, verdicts: list[PartVerdict], stride: int,
                          station: Station | None = None) -> list[PartVerdict]:
    """The verdicts judged on ``view`` decimated by ``stride``, their masks on every pixel of ``view``.

    ``twin`` (the model compared, its parts moved by their local fits) is rendered at full resolution in the
    masks' box only (:func:`aligned_box`; with a ``station``, its taught biases applied as to the compared twin),
    and each pixel is labelled by its part and its depth deviation beyond half the comparison's threshold
    (:func:`guide_labels`) for :func:`upsample_mask`.
    """
    shape = view.intrinsics.shape
    box = aligned_box([v.mask for v in verdicts], stride, shape)
    if box is None:
        return [replace(v, mask=np.zeros(shape, bool)) for v in verdicts]
    x0, y0, x1, y1 = box
    guide = render_variant(renderer, twin, pose, view.intrinsics.cropped(box))
    if station is not None:
        guide = station.biased(guide, [p.name for p in twin.parts])
    depth = view.depth_mm[y0:y1, x0:x1]
    with np.errstate(invalid="ignore"):
        signed = np.where((depth > 0) & (guide.depth_mm > 0), depth - guide.depth_mm, np.float32(np.nan))
    tau = 0.5 * float(comparison.depth_threshold_mm) if comparison is not None else 0.5
    labels = guide_labels(guide.part_id, signed, tau)
    out = []
    for v in verdicts:
        full = np.zeros(shape, bool)
        if v.mask.any():
            full[y0:y1, x0:x1] = upsample_mask(v.mask, labels, stride, (y0, x0))
        out.append(replace(v, mask=full))
    return out
