"""Working data shared by the verdict rules of :func:`~twinspect.inspect.verdicts.judge_parts` (internal).

One :class:`JudgeState` per call: the comparison, per-part masks and scales, the verdicts decided so far and
the pixels they explain. The rules (:mod:`~twinspect.inspect.logical`, :mod:`~twinspect.inspect.structural`)
read it and decide parts in the order of the module docstring of :mod:`~twinspect.inspect.verdicts`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.compare.comparison import Comparison
from twinspect.core.frame import RGBDFrame
from twinspect.core.stats import median
from twinspect.inspect.config import VerdictConfig
from twinspect.render.base import Render
from twinspect.sensor.model import DetectionLimits, SensorModel, detection_limits

if TYPE_CHECKING:  # verdicts imports this module
    from twinspect.inspect.unseen import UnseenFitter
    from twinspect.inspect.verdicts import Verdict
    from twinspect.pose.local import LocalFit

__all__ = ["JudgeState", "ramp", "dilate"]


def ramp(x: float, lo: float, hi: float) -> float:
    """0.5 at ``lo`` rising linearly to 1 at ``hi`` (clipped): the score of a measurement over a threshold."""
    if hi <= lo:
        return 1.0 if x >= lo else 0.5
    return float(0.5 + 0.5 * np.clip((x - lo) / (hi - lo), 0.0, 1.0))


def _disk(radius_px: int) -> np.ndarray:
    import cv2

    r = max(int(radius_px), 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def dilate(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """Binary dilation by a disk of ``radius_px`` (at least 1 px)."""
    import cv2

    return cv2.dilate(mask.astype(np.uint8), _disk(round(radius_px))).astype(bool)


class JudgeState:
    """Per-call working data of :func:`~twinspect.inspect.verdicts.judge_parts`.

    Attributes
    ----------
    expected, judged : list of (H, W) bool
        Per part: where the twin shows it, and the same without the silhouette edge band.
    px_per_mm : list of float
        Image scale at each part's median depth (px per mm).
    bbox : list of tuple
        Per part ``(y0, y1, x0, x1)`` of its expected pixels (empty parts: zeros).
    sensor : SensorModel
        The frame's sensor with the comparison's measured edge band (no noise figures without one).
    limits : list of DetectionLimits or None
        Per part: the smallest defects the frame resolves at its range (None when it is not in view).
    verdict : dict
        Part index -> (verdict, score, mask, evidence extras) decided so far.
    explained : (H, W) bool
        Nearer / farther pixels a verdict already accounts for (not reused by later rules).
    """

    def __init__(self, render: Render, frame: RGBDFrame, model: TwinModel, cmp: Comparison, cfg: VerdictConfig,
                 sensor: SensorModel | None = None):
        self.render, self.frame, self.model, self.cmp, self.cfg = render, frame, model, cmp, cfg
        self.sensor = (sensor or SensorModel(noise_mm=0.0, source="none")).with_bleed(cmp.silhouette_band_px)
        self.n = len(model.parts)
        self.shape = render.part_id.shape
        self.verdict: dict[int, tuple[Verdict, float, np.ndarray, dict[str, Any]]] = {}
        self.explained = np.zeros(self.shape, bool)
        k = frame.intrinsics
        self.focal_px = float(np.sqrt(k.fx * k.fy))
        self.signed = cmp.depth.signed_mm
        self.dropout = render.mask & ~cmp.depth.valid & ~cmp.occluded
        self.expected: list[np.ndarray] = []
        self.judged: list[np.ndarray] = []
        self.px_per_mm: list[float] = []
        self.bbox: list[tuple[int, int, int, int]] = []
        from scipy import ndimage

        pid = render.part_id
        depth = render.depth_mm
        boxes = ndimage.find_objects(pid.astype(np.int32) + 1, max_label=self.n)  # [p]: part p
        z_part: list[float] = []  # median twin depth of each part, mm (NaN when out of view)
        for p in range(self.n):
            box = boxes[p] if p < len(boxes) else None
            exp = np.zeros(self.shape, bool)
            jud = np.zeros(self.shape, bool)
            if box is None:
                self.bbox.append((0, 0, 0, 0))
                self.px_per_mm.append(0.0)
                z_part.append(float("nan"))
            else:
                exp[box] = pid[box] == p
                jud[box] = cmp.judged_part_id[box] == p
                self.bbox.append((box[0].start, box[0].stop, box[1].start, box[1].stop))
                z_part.append(float(median(depth[box][exp[box]])))
                self.px_per_mm.append(self.focal_px / z_part[-1])
            self.expected.append(exp)
            self.judged.append(jud)
        self.evidence = self._part_evidence()
        self.colour_tolerances: dict[int, float] = {}
        self.refit: Callable[[int], LocalFit | None] | None = None
        self.conforming: dict[int, LocalFit] = {}  # local best-fits inside their tolerance: the twin shows them there
        self.unseen: UnseenFitter | None = None  # a part refitted from its whole surface (inspect.unseen)
        # occluder(points_cam, direction_cam) -> bool: the twin blocks the way to the light (colour rule's shadows)
        self.occluder: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
        self.limits: list[DetectionLimits | None] = []
        for p in range(self.n):
            exp = self.expected[p]
            if not exp.any():
                self.limits.append(None)
                continue
            lim = detection_limits(self.sensor, z_part[p], self.focal_px, cmp.depth_threshold_mm)
            self.limits.append(lim)
            self.evidence[p]["limits"] = lim.to_dict()

    def _part_evidence(self) -> list[dict[str, Any]]:
        """Per part: pixel counts and mean deviations over its judged pixels (one pass over the image)."""
        c, n = self.cmp, self.n
        jid = c.judged_part_id.astype(np.int64)
        on = jid >= 0
        ids = jid[on]

        def count(mask: np.ndarray) -> np.ndarray:
            return np.bincount(ids[mask[on]], minlength=n)[:n]

        valid = c.usable[on]
        with np.errstate(invalid="ignore"):
            abs_dev = np.where(valid, np.nan_to_num(c.depth.abs_mm[on]), 0.0)
            de = c.delta_e[on]
            seen = np.isfinite(de)
            n_valid = np.bincount(ids[valid], minlength=n)[:n]
            sum_abs = np.bincount(ids, weights=abs_dev, minlength=n)[:n]
            n_seen = np.bincount(ids[seen], minlength=n)[:n]
            sum_de = np.bincount(ids[seen], weights=de[seen], minlength=n)[:n]
            mad = np.where(n_valid > 0, sum_abs / np.maximum(n_valid, 1), np.nan)
            mde = np.where(n_seen > 0, sum_de / np.maximum(n_seen, 1), np.nan)
        expected = np.bincount(self.render.part_id[self.render.part_id >= 0].astype(np.int64), minlength=n)[:n]
        judged = np.bincount(ids, minlength=n)[:n]
        occluded, farther, nearer = count(c.occluded), count(c.farther), count(c.nearer)
        return [{
            "expected_px": int(expected[p]),
            "judged_px": int(judged[p]),
            "valid_px": int(n_valid[p]),
            "occluded_px": int(occluded[p]),
            "farther_px": int(farther[p]),
            "nearer_px": int(nearer[p]),
            "mean_abs_depth_mm": float(mad[p]),
            "mean_delta_e": float(mde[p]),
            "depth_threshold_mm": c.depth_threshold_mm,
        } for p in range(n)]

    def decide(self, p: int, verdict: Verdict, score: float, mask: np.ndarray, **extra: Any) -> None:
        self.verdict[p] = (verdict, float(np.clip(score, 0.0, 1.0)), mask, extra)

    def area_px(self, area_mm2: float, p: int) -> float:
        """An area in mm^2 at part ``p``'s depth, in pixels (fronto-parallel)."""
        return area_mm2 * self.px_per_mm[p] ** 2

    def window(self, p: int, margin_px: float) -> tuple[slice, slice]:
        """Slices of part ``p``'s bounding box grown by ``margin_px``, clipped to the image."""
        y0, y1, x0, x1 = self.bbox[p]
        m = int(np.ceil(margin_px))
        h, w = self.shape
        return slice(max(y0 - m, 0), min(y1 + m, h)), slice(max(x0 - m, 0), min(x1 + m, w))

    def relief_mm(self, p: int) -> float:
        """How far the part stands out of the twin around it (median depth of a ring minus the part's), mm."""
        ring_px = max(3.0, 3.0 * self.px_per_mm[p])
        win = self.window(p, ring_px + 1)
        exp = self.expected[p][win]
        if not exp.any():
            return float("nan")
        ring = dilate(exp, ring_px) & ~exp & self.render.mask[win]
        if not ring.any():
            return float("nan")
        depth = self.render.depth_mm[win]
        return float(median(depth[ring]) - median(depth[exp]))

    def width_mm(self, mask: np.ndarray, p: int) -> float:
        """Width of ``mask`` (the diameter of its largest inscribed disk, ``2 r - 1`` px), mm at part ``p``."""
        import cv2

        if not mask.any():
            return 0.0
        ys, xs = np.nonzero(mask)
        sub = np.zeros((ys.max() - ys.min() + 3, xs.max() - xs.min() + 3), np.uint8)
        sub[ys - ys.min() + 1, xs - xs.min() + 1] = 1
        dist = cv2.distanceTransform(sub, cv2.DIST_L2, 3)
        return (2.0 * float(dist.max()) - 1.0) / max(self.px_per_mm[p], 1e-9)

    def beyond_silhouette(self, p: int, mask: np.ndarray, reach_mm: float, continuity_mm: float) -> np.ndarray:
        """``mask`` extended over the pixels outside the twin where the same surface continues.

        Outside the twin's silhouette there is no twin depth to compare with; extra material (or a moved part)
        seen there against the background is reached from ``mask`` through neighbours whose frame depths differ
        by less than ``continuity_mm`` (more is a jump to the background), at most ``reach_mm`` away (the
        largest overhang of a surface standing that high).
        """
        import cv2

        reach = int(np.ceil(reach_mm * self.px_per_mm[p])) if np.isfinite(reach_mm) else 0
        if reach < 1 or not mask.any():
            return mask
        win = self.window(p, reach + 2)
        depth = self.frame.depth_mm[win]
        free = ~self.render.mask[win] & (depth > 0) & ~self.cmp.occluded[win]
        if not free.any():
            return mask
        region = mask[win].copy()
        k = np.ones((3, 3), np.uint8)
        for _ in range(reach):
            lo = cv2.erode(np.where(region, depth, np.float32(1e9)).astype(np.float32), k)
            hi = cv2.dilate(np.where(region, depth, np.float32(0)).astype(np.float32), k)
            add = free & ~region & (hi > 0) & (depth >= lo - continuity_mm) & (depth <= hi + continuity_mm)
            if not add.any():
                break
            region |= add
        out = mask.copy()
        out[win] |= region
        return out
