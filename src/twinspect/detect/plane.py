"""Training-free detector: fit the support plane, remove it, cluster what stands on it, keep CAD-sized clusters.

Steps: RANSAC plane (Open3D ``segment_plane``, seeded) on a subsampled back-projected cloud; pixels within a few
mm of the plane or under it are dropped; the rest is split into connected components on the image (broken at
depth discontinuities); components whose 3-D size fits the model's diameter are kept and scored. The mask of a
detection is its rectangular box, as the paper does with YOLO boxes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.config import check_fractions, check_ints, check_non_negative, check_positive
from twinspect.core.errors import ConfigError, DetectionError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import Plane, box_mask, fit_plane
from twinspect.detect.base import Detection

__all__ = ["PlaneDetectorConfig", "PlaneDetector", "PlaneDetections", "detect_on_plane"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlaneDetectorConfig:
    """Settings of :class:`PlaneDetector` (lengths in mm).

    Attributes
    ----------
    plane_distance_mm : float
        RANSAC inlier threshold of the support plane.
    above_mm : float
        Pixels less than this above the plane (or under it) are table, not object.
    grow_above_mm : float
        A kept cluster's box is grown over neighbouring pixels more than this (or 4x the table's RMS noise) above
        the plane: the object's lowest ``above_mm``, cut off with the table.
    min_size_ratio, max_size_ratio : float
        A cluster is kept when its 3-D size (largest extent on the plane combined with its height) is within these
        multiples of the model's diameter.
    min_pixels : int
        Smaller connected components are noise.
    max_jump_mm : float
        Neighbouring pixels whose depth differs by more than this are not connected (separates touching objects).
    max_plane_points : int
        Points used by RANSAC (the valid depth, evenly subsampled).
    merge_gap_fraction : float
        Components closer than this fraction of the model's diameter are also tried together.
    seed : int
        RANSAC seed (results are deterministic).
    """

    plane_distance_mm: float = 4.0
    above_mm: float = 6.0
    grow_above_mm: float = 1.5
    min_size_ratio: float = 0.5
    max_size_ratio: float = 1.5
    min_pixels: int = 80
    max_jump_mm: float = 15.0
    max_plane_points: int = 8000
    min_plane_fraction: float = 0.2
    ransac_iterations: int = 300
    seed: int = 0
    merge_gap_fraction: float = 0.05

    def __post_init__(self) -> None:
        check_positive(self, "plane_distance_mm", "above_mm", "min_size_ratio", "max_size_ratio", "max_jump_mm")
        check_non_negative(self, "grow_above_mm", "merge_gap_fraction")
        if not self.min_size_ratio < self.max_size_ratio:
            raise ConfigError(f"PlaneDetectorConfig: need min_size_ratio < max_size_ratio, got "
                              f"{self.min_size_ratio}, {self.max_size_ratio}")
        check_fractions(self, "min_plane_fraction")
        check_ints(self, "min_pixels", "seed")
        check_ints(self, "max_plane_points", "ransac_iterations", minimum=1)


@dataclass(frozen=True, eq=False)
class PlaneDetections:
    """Detections with the support plane they were found on (None when no plane was found)."""

    detections: list[Detection]
    plane: Plane | None


def _cluster_size_mm(points: np.ndarray, plane: Plane) -> tuple[float, float]:
    """(largest extent on the plane, height above it) of a cluster, mm; 1st/99th percentiles against outliers."""
    import cv2

    h = plane.signed_distance(points)
    height = float(np.percentile(h, 99))
    n = plane.normal
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = np.stack([points @ a, points @ b], axis=1)
    lo, hi = np.percentile(uv, [0.5, 99.5], axis=0)
    uv = uv[np.all((uv >= lo) & (uv <= hi), axis=1)]
    if len(uv) < 3:
        return 0.0, height
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    d = np.linalg.norm(hull[:, None] - hull[None], axis=-1)
    return float(d.max()), height


def _grow_box(component: np.ndarray, height_map: np.ndarray, valid: np.ndarray, z_mm: float, fx: float,
              config: PlaneDetectorConfig, low_mm: float) -> tuple[int, int, int, int]:
    """Box of the component grown over adjacent low object pixels (between ``low_mm`` and ``above_mm``)."""
    import cv2

    r = max(1, int(np.ceil(1.5 * config.above_mm * fx / max(z_mm, 1.0))))
    vs, us = np.nonzero(component)
    h, w = component.shape
    y0, y1 = max(vs.min() - r, 0), min(vs.max() + r + 1, h)
    x0, x1 = max(us.min() - r, 0), min(us.max() + r + 1, w)
    sub = component[y0:y1, x0:x1].astype(np.uint8)
    grown = cv2.dilate(sub, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    grown &= (height_map[y0:y1, x0:x1] > low_mm) & valid[y0:y1, x0:x1]
    grown |= sub > 0
    gv, gu = np.nonzero(grown)
    return (int(x0 + gu.min()), int(y0 + gv.min()), int(x0 + gu.max()) + 1, int(y0 + gv.max()) + 1)


def _groups(labels: np.ndarray, stats: np.ndarray, keep: list[int], gap_px: int) -> list[list[int]]:
    """The components one by one, and those within ``gap_px`` of each other joined (a part that shadows or depth
    steps cut in pieces on a real sensor)."""
    import cv2

    out = [[lab] for lab in keep]
    if gap_px < 1 or len(keep) < 2:
        return out
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * gap_px + 1, 2 * gap_px + 1))
    parent = {lab: lab for lab in keep}

    def root(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    for a in keep:
        x0, y0, bw, bh, _ = (int(v) for v in stats[a])
        ys, xs = slice(max(y0 - gap_px, 0), y0 + bh + gap_px), slice(max(x0 - gap_px, 0), x0 + bw + gap_px)
        near = cv2.dilate((labels[ys, xs] == a).astype(np.uint8), k) > 0
        for b in np.unique(labels[ys, xs][near]):
            if b != a and int(b) in parent:
                parent[root(int(b))] = root(a)
    joined: dict[int, list[int]] = {}
    for lab in keep:
        joined.setdefault(root(lab), []).append(lab)
    return out + [g for g in joined.values() if len(g) > 1]


def detect_on_plane(frame: RGBDFrame, model: TwinModel, config: PlaneDetectorConfig = PlaneDetectorConfig()
                    ) -> PlaneDetections:
    """Find instances of ``model`` standing on the dominant plane of ``frame``.

    Returns
    -------
    PlaneDetections
        Detections sorted by score (best first; empty when nothing CAD-sized stands on the plane) and the plane.

    Raises
    ------
    FrameError
        Depth all zero, NaN/inf, negative, or of another size than the intrinsics.
    """
    import cv2

    depth = check_frame(frame, "detector")
    intr = frame.intrinsics
    h, w = depth.shape
    valid = depth > 0
    vs, us = np.nonzero(valid)
    z = depth[vs, us].astype(np.float64)
    pts = np.stack([(us - intr.cx) * z / intr.fx, (vs - intr.cy) * z / intr.fy, z], axis=1)
    plane = fit_plane(pts, config.plane_distance_mm, config.ransac_iterations, config.max_plane_points,
                      config.min_plane_fraction, config.seed)
    if plane is None:
        log.info("no support plane found (no plane holds %.0f %% of the depth)", 100 * config.min_plane_fraction)
        return PlaneDetections([], None)
    height = plane.signed_distance(pts)
    above = np.zeros((h, w), bool)
    above[vs[height > config.above_mm], us[height > config.above_mm]] = True
    # break connectivity at depth discontinuities, then drop speckle
    dz_x = np.abs(np.diff(depth, axis=1)) > config.max_jump_mm
    dz_y = np.abs(np.diff(depth, axis=0)) > config.max_jump_mm
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= dz_x
    edge[1:, :] |= dz_y
    fg: np.ndarray = (above & ~edge).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    height_map = np.zeros((h, w), np.float64)
    height_map[vs, us] = height
    diameter = model.diameter_mm
    keep = [lab for lab in range(1, n_lab) if int(stats[lab][4]) >= config.min_pixels]
    z_med = float(np.median(depth[valid]))
    gap = int(np.ceil(config.merge_gap_fraction * diameter * intr.fx / max(z_med, 1.0)))
    out = []
    seen: set[tuple[int, int, int, int]] = set()
    for group in _groups(labels, stats, keep, gap):
        member = np.isin(labels, group)
        cv, cu = np.nonzero(member)
        cz = depth[cv, cu].astype(np.float64)
        cpts = np.stack([(cu - intr.cx) * cz / intr.fx, (cv - intr.cy) * cz / intr.fy, cz], axis=1)
        extent, top = _cluster_size_mm(cpts, plane)
        ratio = float(np.hypot(extent, top)) / diameter
        if not config.min_size_ratio <= ratio <= config.max_size_ratio:
            log.debug("cluster %s: %.2f x diameter, rejected", group, ratio)
            continue
        lo = np.log(config.max_size_ratio) if ratio >= 1 else -np.log(config.min_size_ratio)
        score = float(np.clip(1.0 - abs(np.log(ratio)) / lo, 0.0, 1.0))
        box = _grow_box(member, height_map, valid, float(np.median(cz)), intr.fx, config,
                        max(config.grow_above_mm, 4.0 * plane.rms_mm))
        if box not in seen:
            seen.add(box)
            out.append(Detection(box, score, box_mask(box, (h, w)), model.name))
    # best size match first; among near-equal matches the larger (a whole part rather than a piece of it)
    out.sort(key=lambda d: (-round(d.score, 1), -(d.bbox_xyxy[2] - d.bbox_xyxy[0]) * (d.bbox_xyxy[3] - d.bbox_xyxy[1])))
    return PlaneDetections(out, plane)


class PlaneDetector:
    """The training-free detector of :func:`detect_on_plane` behind the :class:`Detector` protocol."""

    name = "plane"

    def __init__(self, model: TwinModel, config: PlaneDetectorConfig = PlaneDetectorConfig()) -> None:
        if not isinstance(model, TwinModel):
            raise DetectionError(f"PlaneDetector needs a TwinModel, got {type(model).__name__}")
        self.model = model
        self.config = config

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Detections of the model in ``frame``, best first; [] when there is none."""
        return detect_on_plane(frame, self.model, self.config).detections
