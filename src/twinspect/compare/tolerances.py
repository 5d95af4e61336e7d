"""The depth side of the comparison: the automatic threshold's bounds, the occluders, and each pixel's farther and
nearer tolerance (threshold plus the pose-misalignment and edge-band allowances, capped by what the frame shows),
with the raw candidate masks they give (:func:`~twinspect.compare.comparison.compare_frame`'s first steps)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from twinspect.compare.deviation import DepthDeviation, occlusion_mask
from twinspect.compare.regions import (
    _MAD_TO_SIGMA,
    robust_threshold,
    shift_deviation_bounds_mm,
    silhouette_bleed_band_px,
    silhouette_distance_px,
)
from twinspect.core.frame import RGBDFrame
from twinspect.core.stats import median
from twinspect.render.base import Render
from twinspect.sensor.model import SensorModel

if TYPE_CHECKING:
    from twinspect.compare.comparison import CompareConfig

__all__ = ["DepthCandidates", "depth_bounds", "depth_candidates", "occluders"]


class DepthCandidates(NamedTuple):
    """What :func:`depth_candidates` derives: occluders, usable pixels, the threshold, per-pixel tolerances, the raw
    nearer / farther masks (with the nearer one before the edge band was dropped) and the band."""

    nearer_unbanded: np.ndarray
    occluded: np.ndarray
    usable: np.ndarray
    threshold_mm: float
    far_tol: np.ndarray
    near_tol: np.ndarray
    nearer_raw: np.ndarray
    farther_raw: np.ndarray
    bleed: np.ndarray | None
    band_px: int


def depth_bounds(render: Render, cfg: CompareConfig, sensor: SensorModel | None) -> tuple[float, float, float]:
    """Floor and ceiling of the automatic depth threshold and the largest residual spread that counts for the
    pose tolerance, mm (all from the sensor's noise at the twin's range; the config's floor and ceiling and no
    spread without a sensor)."""
    twin = render.mask
    if sensor is None or not twin.any():
        return cfg.depth_floor_mm, cfg.depth_ceiling_mm, 0.0
    noise = sensor.noise_at(float(median(render.depth_mm[twin])))
    return (max(cfg.depth_floor_mm, cfg.noise_k * noise),
            max(cfg.depth_ceiling_mm, cfg.noise_k * cfg.max_spread_noise_ratio * noise),
            cfg.max_spread_noise_ratio * noise)


def _seen_bounds(bounds: tuple[np.ndarray, np.ndarray], frame: RGBDFrame, radius_px: int, cfg: CompareConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The (farther, nearer) allowances of a misaligned (or bleeding) twin, capped by what the frame itself shows
    within ``radius_px`` of each pixel (where it and the pixels next to it all have depth).

    A twin shifted by ``d`` shows at ``x`` the depth the frame shows at ``x - d``: the twin's own depth at ``x``
    is seen within the radius. So a pixel the frame shows nearer than the twin is explained by a shift only up to
    the farthest depth the frame shows around it, and a farther one down to the nearest; a pixel within the edge
    band, mixing the depths across an edge, has both surfaces seen beside it too. Where the frame is flat and the
    twin is not (a pit or a ridge of the CAD that the real part lacks), neither explains the deviation. A dropout
    within the reach leaves the bound alone: the depth the sensor lost (along depth edges) may be the twin's.
    """
    if not cfg.seen_range_cap or radius_px <= 0:
        return bounds
    import cv2

    d = np.asarray(frame.depth_mm, np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    hi = cv2.dilate(d, k, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(d, k, borderType=cv2.BORDER_REPLICATE)
    # a dropout within the radius or next to it (a sensor loses the pixels along depth edges): the depth the twin
    # would show there may be what it lost
    k1 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 3, 2 * radius_px + 3))
    far, near = bounds
    seen = (cv2.erode(d, k1, borderType=cv2.BORDER_REPLICATE) > 0) & np.isfinite(far) & np.isfinite(near)
    far = np.where(seen, np.minimum(far, np.maximum(d - lo, 0.0)), far).astype(np.float32)
    near = np.where(seen, np.minimum(near, np.maximum(hi - d, 0.0)), near).astype(np.float32)
    return far, near


def _pose_tolerance_mm(signed: np.ndarray, mask: np.ndarray, cfg: CompareConfig, spread_cap_mm: float) -> float:
    """The expected misalignment of the twin: the config's, or the residuals' robust spread where the part and the
    sensor disagree with the CAD by more (counted up to ``spread_cap_mm``): a twin that matches the depth only to
    a few mm is not aligned better than that across its silhouette either."""
    if spread_cap_mm <= 0:
        return cfg.pose_tolerance_mm
    v = signed[mask]
    v = v[np.isfinite(v)]
    if len(v) < 50:
        return cfg.pose_tolerance_mm
    spread = _MAD_TO_SIGMA * float(median(np.abs(v - median(v))))
    return max(cfg.pose_tolerance_mm, min(spread, spread_cap_mm))


def occluders(render: Render, frame: RGBDFrame, dd: DepthDeviation, judged: np.ndarray, ignored: np.ndarray,
               cfg: CompareConfig, bounds: tuple[float, float, float], attached_share: float | None = None
               ) -> np.ndarray:
    """Occluders and don't-care pixels, grown through pixels nearer than a first threshold; ``attached_share``:
    occluders attached to the twin are not (:func:`~twinspect.compare.deviation.occlusion_mask`)."""
    floor, ceiling, _ = bounds
    grow = cfg.depth_threshold_mm or robust_threshold(dd.signed_mm, dd.valid & (judged >= 0), cfg.noise_k, floor,
                                                      ceiling)
    occluded = occlusion_mask(render.depth_mm, frame.depth_mm, cfg.occlusion_mm, grow_mm=grow,
                              margin_px=cfg.occlusion_margin_px, attached_share=attached_share)
    return occluded | ignored  # judged like hidden pixels; ``ignored`` tells them apart from real occluders


def depth_candidates(render: Render, frame: RGBDFrame, dd: DepthDeviation, judged: np.ndarray,
                      cfg: CompareConfig, bounds: tuple[float, float, float], occluded: np.ndarray,
                      part_thresholds_mm: Mapping[int, float] | None = None) -> DepthCandidates:
    """The noise threshold, per-pixel tolerances and the raw nearer / farther masks (edge band dropped) outside
    the ``occluded`` pixels (:func:`_occluders`: first, they would inflate the noise estimate)."""
    k = frame.intrinsics
    twin = render.mask
    floor, ceiling, spread_cap = bounds
    usable = dd.valid & ~occluded
    if cfg.depth_threshold_mm is not None:
        thr = float(cfg.depth_threshold_mm)
    else:
        thr = robust_threshold(dd.signed_mm, usable & (judged >= 0), cfg.noise_k, floor, ceiling)
    z_twin = float(median(render.depth_mm[twin])) if twin.any() else 1.0
    focal = math.sqrt(k.fx * k.fy)
    base_px = math.ceil(cfg.pose_tolerance_mm * focal / z_twin) if cfg.pose_tolerance_mm > 0 else 0
    pose_tol = _pose_tolerance_mm(dd.signed_mm, usable & (judged >= 0), cfg, spread_cap)
    shift_px = math.ceil(pose_tol * focal / z_twin) if pose_tol > 0 else 0
    far_shift, near_shift = _seen_bounds(shift_deviation_bounds_mm(render.depth_mm, shift_px), frame, shift_px, cfg)
    thr_map: np.ndarray | float = thr
    if part_thresholds_mm:
        thr_map = np.full(render.depth_mm.shape, thr, np.float32)
        for q, t in part_thresholds_mm.items():
            thr_map[render.part_id == q] = float(t)
    far_tol = (thr_map + far_shift).astype(np.float32)
    near_tol = (thr_map + near_shift).astype(np.float32)
    with np.errstate(invalid="ignore"):
        nearer_raw = usable & (dd.signed_mm < -near_tol)
        farther_raw = usable & (dd.signed_mm > far_tol)
        # the edge band is measured at the configured misalignment: the sensor's bleeding, not the fit's slack
        farther_base = farther_raw if base_px == shift_px else usable & (
            dd.signed_mm > thr + shift_deviation_bounds_mm(render.depth_mm, base_px)[0])
    band_px, bleed = 0, None
    nearer_unbanded = nearer_raw.copy()
    if cfg.silhouette_band_px != 0 and twin.any():
        dist = silhouette_distance_px(render.depth_mm, cfg.silhouette_jump_mm)
        band_px = (int(cfg.silhouette_band_px) if cfg.silhouette_band_px is not None else
                   _bleed_band(dist, farther_base, usable, render.part_id, cfg.max_silhouette_band_px))
        if band_px > 0:
            bleed = twin & (dist <= band_px)
            # in the band the sensor mixes the depths within band_px of the edge, i.e. up to band_px + 1 from the
            # pixel across it: only a deviation beyond all of them is real
            reach = max(band_px + 1, shift_px)
            band_far, band_near = _seen_bounds(shift_deviation_bounds_mm(render.depth_mm, reach), frame,
                                               reach, cfg)
            with np.errstate(invalid="ignore"):
                nearer_raw = (nearer_raw & ~bleed) | (bleed & usable & (dd.signed_mm < -(thr_map + band_near)))
                farther_raw = (farther_raw & ~bleed) | (bleed & usable & (dd.signed_mm > thr_map + band_far))
    return DepthCandidates(nearer_unbanded, occluded, usable, thr, far_tol, near_tol, nearer_raw, farther_raw, bleed,
                            band_px)


def _bleed_band(dist: np.ndarray, farther: np.ndarray, usable: np.ndarray, part_id: np.ndarray, max_px: int) -> int:
    """The sensor's edge band: the median of the parts' own bands when three or more parts are measurable (a
    missing or moved part, farther everywhere, does not hide the others' edges), else that of the whole twin."""
    bands = []
    for p in np.unique(part_id[part_id >= 0]):
        mine = usable & (part_id == p)
        if np.count_nonzero(mine & (dist > max_px)) < 20 * max_px:  # too small to hold reference rings
            continue
        bands.append(silhouette_bleed_band_px(dist, farther, mine, max_px))
    if len(bands) >= 3:
        return int(median(bands))
    return silhouette_bleed_band_px(dist, farther, usable, max_px)
