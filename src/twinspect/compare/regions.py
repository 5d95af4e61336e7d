"""Deviation maps to defect regions: noise-based thresholds, morphology, connected components."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from twinspect.core.errors import ConfigError, FrameError
from twinspect.core.stats import median

__all__ = [
    "RegionKind",
    "DefectRegion",
    "robust_threshold",
    "part_interiors",
    "local_depth_range_mm",
    "shift_deviation_bounds_mm",
    "clean_mask",
    "opening_px",
    "find_regions",
]

RegionKind = Literal["nearer", "farther", "color"]
_KINDS = ("nearer", "farther", "color")
_MAD_TO_SIGMA = 1.4826  # MAD of a normal distribution times this is its standard deviation


@dataclass(frozen=True, eq=False)
class DefectRegion:
    """One connected region where the frame deviates from the twin.

    Attributes
    ----------
    kind : {"nearer", "farther", "color"}
        Real surface nearer than the twin (extra material), farther (missing material), or a colour deviation.
    mask : (H, W) bool
        The region's pixels.
    area_px : int
        Pixels in ``mask``.
    mean_deviation, max_deviation : float
        Mean and maximum deviation magnitude over the region: mm for depth kinds, ΔE for ``"color"``.
    parts : dict of int to int
        Pixels of the region inside each part's judged interior (edge band excluded), largest first.
    bbox : tuple of 4 int
        ``(x, y, w, h)`` in pixels.
    """

    kind: RegionKind
    mask: np.ndarray
    area_px: int
    mean_deviation: float
    max_deviation: float
    parts: dict[int, int] = field(default_factory=dict)
    bbox: tuple[int, int, int, int] = (0, 0, 0, 0)

    @property
    def unit(self) -> str:
        """Unit of the deviations: ``"mm"`` or ``"delta_e"``."""
        return "delta_e" if self.kind == "color" else "mm"

    @property
    def judged_px(self) -> int:
        """Pixels of the region inside any part's judged interior."""
        return int(sum(self.parts.values()))

    @property
    def main_part(self) -> int:
        """Part holding most of the region's judged pixels (-1 when none)."""
        return next(iter(self.parts), -1)


def robust_threshold(
    values: np.ndarray,
    mask: np.ndarray | None = None,
    k: float = 4.0,
    floor: float = 0.0,
    ceiling: float = float("inf"),
) -> float:
    """Noise threshold ``|median| + k * 1.4826 * MAD`` of ``values`` (finite, inside ``mask``), clipped.

    Parameters
    ----------
    values : (H, W) float
        Deviations (signed depth in mm, or ΔE); NaN ignored.
    mask : (H, W) bool, optional
        Pixels to estimate the noise on.
    k : float
        Number of (robust) standard deviations above the median.
    floor, ceiling : float
        Limits of the result, in the unit of ``values``; ``floor`` when no value is usable.

    Returns
    -------
    float
    """
    v = np.asarray(values, np.float64)
    if mask is not None:
        if np.shape(mask) != v.shape:
            raise FrameError(f"mask must have shape {v.shape}, got {np.shape(mask)}")
        v = v[np.asarray(mask, bool)]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float(floor)
    med = float(median(v))
    mad = float(median(np.abs(v - med)))
    return float(np.clip(abs(med) + k * _MAD_TO_SIGMA * mad, floor, ceiling))


def part_interiors(part_id: np.ndarray, edge_band_px: int = 2) -> np.ndarray:
    """Part map with a band of ``edge_band_px`` pixels removed along every part's silhouette.

    Pose error and mixed depth pixels make deviations along silhouettes (between two parts, or a part and
    the background); a pixel is kept only when every pixel within ``edge_band_px`` has the same part.

    Parameters
    ----------
    part_id : (H, W) int
        Render part map, -1 on the background.
    edge_band_px : int
        Radius of the removed band (0 keeps the map as it is).

    Returns
    -------
    (H, W) int16
        Part map with the band set to -1.
    """
    import cv2

    pid = np.asarray(part_id)
    if pid.ndim != 2:
        raise FrameError(f"part_id must have shape (H, W), got {pid.shape}")
    pid = pid.astype(np.int16)
    if edge_band_px <= 0:
        return pid.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * edge_band_px + 1, 2 * edge_band_px + 1))
    lo = cv2.erode(pid, k, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(pid, k, borderType=cv2.BORDER_REPLICATE)
    return np.where((lo == pid) & (hi == pid), pid, np.int16(-1)).astype(np.int16)


def local_depth_range_mm(depth_mm: np.ndarray, radius_px: int) -> np.ndarray:
    """(H, W) float32 range (max - min) of depth within ``radius_px`` of every pixel, mm.

    It bounds the depth deviation a misalignment of up to ``radius_px`` pixels causes, on slopes and at
    creases alike. Where a pixel within the radius has no depth (0) the range is ``inf``: a silhouette.
    """
    import cv2

    d = np.asarray(depth_mm, np.float32)
    if d.ndim != 2:
        raise FrameError(f"depth must have shape (H, W), got {d.shape}")
    if radius_px <= 0:
        return np.zeros(d.shape, np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    hi = cv2.dilate(d, k, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(d, k, borderType=cv2.BORDER_REPLICATE)
    out = hi - lo
    out[lo <= 0] = np.inf
    return out


def shift_deviation_bounds_mm(depth_mm: np.ndarray, radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    """How much farther / nearer the twin's depth can get at each pixel when it shifts by up to ``radius_px``.

    A misaligned twin shows at pixel ``x`` the depth of a pixel ``x + d`` with ``|d| <= radius_px``: the signed
    deviation ``frame - render`` it causes lies in ``[min - D(x), max - D(x)]`` over that disk. On a slope
    both bounds are the slope times the shift (half the :func:`local_depth_range_mm`); next to a step only the
    side towards the far surface grows. Where a pixel within the radius has no depth (a silhouette against
    the background) both are ``inf``.

    Returns
    -------
    farther, nearer : (H, W) float32
        ``max - D`` and ``D - min`` over the disk, mm (>= 0).
    """
    import cv2

    d = np.asarray(depth_mm, np.float32)
    if d.ndim != 2:
        raise FrameError(f"depth must have shape (H, W), got {d.shape}")
    if radius_px <= 0:
        z = np.zeros(d.shape, np.float32)
        return z, z.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    hi = cv2.dilate(d, k, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(d, k, borderType=cv2.BORDER_REPLICATE)
    far = hi - d
    near = d - lo
    edge = lo <= 0
    far[edge] = np.inf
    near[edge] = np.inf
    return far, near


def opening_px(open_px: int) -> int:
    """Pixels of the smallest region :func:`clean_mask`'s opening of radius ``open_px`` leaves: its elliptic
    structuring element (a 5 px cross for radius 1; 1 px without an opening)."""
    import cv2

    if open_px <= 0:
        return 1
    return int(np.count_nonzero(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))))


def clean_mask(mask: np.ndarray, open_px: int = 1, close_px: int = 1) -> np.ndarray:
    """Open (remove speckle up to ``2 * open_px`` px wide) then close (fill gaps) a binary mask.

    Parameters
    ----------
    mask : (H, W) bool
    open_px, close_px : int
        Radii of the elliptic structuring elements in pixels; 0 skips the step.

    Returns
    -------
    (H, W) bool
    """
    import cv2

    m = np.asarray(mask)
    if m.ndim != 2:
        raise FrameError(f"mask must have shape (H, W), got {m.shape}")
    out: np.ndarray = m.astype(np.uint8)
    if open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, k)
    if close_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, k)
    return out.astype(bool)


def find_regions(
    candidates: np.ndarray,
    deviation: np.ndarray,
    kind: RegionKind,
    judged_part_id: np.ndarray | None = None,
    *,
    min_area_px: int = 20,
) -> list[DefectRegion]:
    """Connected components (8-connected) of a (cleaned) candidate mask, as :class:`DefectRegion` objects.

    Parameters
    ----------
    candidates : (H, W) bool
        Pixels over threshold, after :func:`clean_mask`.
    deviation : (H, W) float
        Deviation map (mm or ΔE); its magnitude gives the region statistics (NaN ignored).
    kind : {"nearer", "farther", "color"}
    judged_part_id : (H, W) int, optional
        Part map of the pixels that may be judged (:func:`part_interiors`); counts ``parts``. Without it
        every pixel counts as part -1.
    min_area_px : int
        Regions with fewer pixels are dropped, and with a part map those with no judged pixel (the judged ones
        say which part a region is on).

    Returns
    -------
    list of DefectRegion
        Largest first.
    """
    import cv2

    if kind not in _KINDS:
        raise ConfigError(f"region kind must be one of {_KINDS}, got {kind!r}")
    cand = np.asarray(candidates, bool)
    dev = np.abs(np.asarray(deviation, np.float64))
    if cand.ndim != 2 or dev.shape != cand.shape:
        raise FrameError(f"candidates {cand.shape} and deviation {dev.shape} must be the same (H, W)")
    if judged_part_id is not None and np.shape(judged_part_id) != cand.shape:
        raise FrameError(f"judged_part_id must have shape {cand.shape}, got {np.shape(judged_part_id)}")
    if not cand.any():
        return []
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
    pid = np.asarray(judged_part_id) if judged_part_id is not None else None
    out = []
    for lab in range(1, n):
        x, y, w, h, area = (int(s) for s in stats[lab])
        if area < min_area_px:
            continue  # fewer pixels than the judged ones it would need
        sub = labels[y : y + h, x : x + w] == lab
        if pid is not None:
            ids, counts = np.unique(pid[y : y + h, x : x + w][sub], return_counts=True)
            keep = ids >= 0
            order = np.argsort(-counts[keep], kind="stable")
            parts = {int(i): int(c) for i, c in zip(ids[keep][order], counts[keep][order], strict=True)}
            if not parts:
                continue  # nothing in it may be judged
        else:
            parts = {-1: area}
        vals = dev[y : y + h, x : x + w][sub]
        vals = vals[np.isfinite(vals)]
        mask = np.zeros(cand.shape, bool)
        mask[y : y + h, x : x + w] = sub
        out.append(
            DefectRegion(
                kind=kind,
                mask=mask,
                area_px=area,
                mean_deviation=float(vals.mean()) if vals.size else 0.0,
                max_deviation=float(vals.max()) if vals.size else 0.0,
                parts=parts,
                bbox=(x, y, w, h),
            )
        )
    out.sort(key=lambda r: -r.area_px)
    return out


def ignore_mask(render_depth: np.ndarray, pose, intrinsics, regions) -> np.ndarray:
    """(H, W) bool: twin pixels whose rendered surface point lies in one of the don't-care ``regions``.

    Parameters
    ----------
    render_depth : (H, W) float32
        The twin's Z-buffer depth at ``pose``, mm (0 = background).
    pose : Pose
        Model-to-camera pose of the render.
    intrinsics : CameraIntrinsics
    regions : sequence of IgnoreBox
        Model-frame boxes (:class:`twinspect.cad.IgnoreBox`).
    """
    out = np.zeros(render_depth.shape, bool)
    twin = render_depth > 0
    if not regions or not twin.any():
        return out
    pts = intrinsics.backproject(render_depth, twin).astype(np.float64)
    model_pts = (pts - pose.t_mm) @ pose.R  # R^T (p - t)
    inside = np.zeros(len(model_pts), bool)
    for box in regions:
        inside |= box.contains(model_pts)
    out[twin] = inside
    return out


def silhouette_distance_px(twin_depth: np.ndarray, jump_mm: float = 10.0) -> np.ndarray:
    """(H, W) float32: each twin pixel's Euclidean distance (px) to the nearest depth edge of the twin: a
    non-twin pixel, or a pixel whose 4-neighbour depth steps by more than ``jump_mm`` (a part in front of
    another). 1 = on the edge; 0 outside the twin; the image border counts as outside.

    Parameters
    ----------
    twin_depth : (H, W) float
        The twin's Z-buffer depth, mm (0 = background).
    jump_mm : float
        Depth step between neighbours that is an occluding edge, mm.
    """
    import cv2

    twin = twin_depth > 0
    out = np.zeros(twin.shape, np.float32)
    rows, cols = np.flatnonzero(twin.any(axis=1)), np.flatnonzero(twin.any(axis=0))
    if len(rows) == 0:
        return out
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    z = np.zeros((y1 - y0 + 2, x1 - x0 + 2), np.float32)
    z[1:-1, 1:-1] = twin_depth[y0:y1, x0:x1]
    inner = z > 0
    step_u = np.abs(np.diff(z, axis=1)) > jump_mm  # background (0) next to the twin counts as a step too
    step_v = np.abs(np.diff(z, axis=0)) > jump_mm
    edge = np.zeros(z.shape, bool)
    edge[:, 1:] |= step_u
    edge[:, :-1] |= step_u
    edge[1:, :] |= step_v
    edge[:-1, :] |= step_v
    free = (inner & ~edge).astype(np.uint8)
    # edge pixels are 1; the others 1 + their distance to the nearest edge (or background) pixel
    d = np.where(edge, 1.0, cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) + 1.0)
    out[y0:y1, x0:x1] = (d * inner)[1:-1, 1:-1]
    return out


def silhouette_bleed_band_px(distance_px: np.ndarray, farther_raw: np.ndarray, usable: np.ndarray, max_px: int,
                             min_fraction: float = 0.05, min_ring_px: int = 20) -> int:
    """Width (px) of the band along the twin's depth edges where the sensor's depth bleeds across them.

    Real depth sensors (structured light, ToF) blur or shift depth edges: just inside an object's silhouette, or
    next to a part standing in front of another, they report the surface behind, which reads as missing
    material. Per ring of pixels at distance ``d = 1 .. max_px`` from the edges, the share of ``farther_raw``
    pixels is compared with the median share over the rings ``max_px + 1 .. 2 max_px``; the band is the largest
    ``d`` whose share exceeds ``max(min_fraction, 3 x reference, reference + 0.05)``. A missing or displaced part
    at an edge raises the share at every depth into the part, not just at its edge, and leaves the band at 0.

    Parameters
    ----------
    distance_px : (H, W) float
        :func:`silhouette_distance_px` of the twin's depth.
    farther_raw, usable : (H, W) bool
        Pixels farther than their tolerance / twin pixels with valid, unoccluded depth.
    max_px : int
        Widest band considered.
    """
    if max_px <= 0:
        return 0
    sel = usable & (distance_px > 0) & (distance_px <= 2 * max_px)
    ring = np.ceil(distance_px[sel]).astype(np.int64)  # ring d holds distances in (d - 1, d]
    counts = np.bincount(ring, minlength=2 * max_px + 1)[1:]
    far = np.bincount(ring[farther_raw[sel]], minlength=2 * max_px + 1)[1:]
    shares = (far / np.maximum(counts, 1)).tolist()
    ref = float(median(shares[max_px:]))
    thr = max(min_fraction, 3.0 * ref, ref + 0.05)
    band = [d for d in range(1, max_px + 1) if counts[d - 1] >= min_ring_px and shares[d - 1] > thr]
    return max(band, default=0)
