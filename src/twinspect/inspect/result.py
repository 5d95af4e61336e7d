"""What one inspection produced (:class:`InspectionResult`): pose, the twin and the comparison (the part's window,
pasted into the full frame on demand), verdicts, timings, the measured sensor; and its JSON summary."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from twinspect.core.pose import Pose
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render

if TYPE_CHECKING:
    from twinspect.compare.comparison import Comparison
    from twinspect.core.typed import Box
    from twinspect.detect.base import Detection
    from twinspect.pose.refine import RefineResult
    from twinspect.sensor.model import SensorModel

__all__ = ["InspectionResult"]

_T = TypeVar("_T")


@dataclass(frozen=True, eq=False)
class InspectionResult:
    """Everything one inspection produced.

    Attributes
    ----------
    pose : Pose or None
        Refined model-to-camera pose (mm); None when the pose failed.
    pose_status : {"ok", "failed", "ambiguous"}
        ``ambiguous``: the geometry fits several symmetric poses and the frame's colours cannot choose (a white,
        black, grey or saturated image); no pose is guessed and every verdict is ``unknown``.
    pose_source : {"global", "carried", "external"}
        Where the initial pose came from: estimated from scratch, carried from another view, or given.
    reason : str
        Why the pose failed (empty otherwise).
    detection : Detection or None
        The detection the pose was estimated from (None for an external or carried pose).
    refine : RefineResult or None
        The ICP refinement of the final pose.
    render : Render or None
        The twin at ``pose`` (full frame; made from the window's on first access).
    comparison : Comparison or None
        Deviation maps, thresholds and regions (full frame; made from the window's on first access).
    verdicts : list of PartVerdict
        One per part (all ``unknown`` when the pose failed).
    timings_ms : dict
        Per stage: detect, initial_pose, refine, render, compare_and_judge, total.
    peak_rss_mb : float
        The process's peak resident memory so far.
    sensor : SensorModel or None
        The depth sensor measured on the frame (with the comparison's edge band), when the frame had depth.
    window : (x0, y0, x1, y1) or None
        The part's window the render and comparison were made in (:mod:`~twinspect.inspect.window`); None when
        they cover the whole frame.
    window_render, window_comparison : Render, Comparison or None
        The render and comparison of ``window`` (of the whole frame when it is None), on its grid decimated by
        ``window_stride``: what ``render`` and ``comparison`` are made from, when something asks for the
        full-frame maps (images, the station's calibration), and not before (a dataset run without images never
        needs them).
    frame_shape : (int, int) or None
        The frame's (H, W).
    window_stride : int
        The window was judged on every this-many-th pixel (``InspectConfig.window_max_pixels``; 1: every pixel).
        The verdicts' masks are on every pixel of the frame; ``render`` and ``comparison`` repeat each grid
        point's value over the pixels up to the next one.
    """

    pose: Pose | None
    pose_status: str
    pose_source: str
    reason: str
    detection: Detection | None
    refine: RefineResult | None
    window_render: Render | None
    window_comparison: Comparison | None
    verdicts: list[PartVerdict]
    timings_ms: dict[str, float]
    peak_rss_mb: float = 0.0
    sensor: SensorModel | None = None
    window: Box | None = None
    frame_shape: tuple[int, int] | None = None
    window_stride: int = 1

    @property
    def window_shape(self) -> tuple[int, int] | None:
        """(H, W) of ``window`` in the frame's pixels (the frame's when it is None; None when unknown)."""
        if self.window is None:
            return self.frame_shape
        x0, y0, x1, y1 = self.window
        return y1 - y0, x1 - x0

    def _full_frame(self, value: _T | None, uncrop: Callable[[_T, Box, tuple[int, int]], _T],
                    upsample: Callable[[_T, int, tuple[int, int]], _T]) -> _T | None:
        if value is None:
            return value
        if self.window_stride > 1 and (shape := self.window_shape) is not None:
            value = upsample(value, self.window_stride, shape)
        if self.window is None or self.frame_shape is None:
            return value
        return uncrop(value, self.window, self.frame_shape)

    @cached_property
    def render(self) -> Render | None:
        from twinspect.inspect.upsample import upsample_render
        from twinspect.inspect.window import uncrop_render

        return self._full_frame(self.window_render, uncrop_render, upsample_render)

    @cached_property
    def comparison(self) -> Comparison | None:
        from twinspect.inspect.upsample import upsample_comparison
        from twinspect.inspect.window import uncrop_comparison

        return self._full_frame(self.window_comparison, uncrop_comparison, upsample_comparison)

    @property
    def defects(self) -> list[PartVerdict]:
        return [v for v in self.verdicts if v.verdict not in ("ok", "unknown")]

    def to_dict(self) -> dict:
        """JSON-ready summary (no images)."""
        r = self.refine
        return {
            "pose": None if self.pose is None else {"R": self.pose.R.reshape(-1).tolist(),
                                                    "t_mm": self.pose.t_mm.tolist()},
            "pose_status": self.pose_status,
            "pose_source": self.pose_source,
            "reason": self.reason,
            "detection": None if self.detection is None else {"bbox_xyxy": list(self.detection.bbox_xyxy),
                                                              "score": float(self.detection.score)},
            "icp": None if r is None else {"fitness": r.fitness, "inlier_rmse_mm": r.inlier_rmse_mm,
                                           "iterations": r.iterations, "converged": r.converged,
                                           "failed": r.failed, "reason": r.reason, "support": r.support,
                                           "violation": r.violation,
                                           "check_tolerance_mm": None if r.check is None else r.check.tolerance_mm,
                                           "residual_spread_mm": None if r.check is None else r.check.spread_mm,
                                           "occluded_fraction": None if r.check is None
                                           else r.check.occluded_fraction},
            "sensor": None if self.sensor is None else self.sensor.to_dict(),
            "window_stride": self.window_stride,
            "thresholds": None if (c := self.window_comparison) is None else {
                "depth_mm": float(c.depth_threshold_mm),
                "delta_e": float(c.delta_e_threshold),
                "silhouette_band_px": int(c.silhouette_band_px)},
            "ignored_px": None if c is None or c.ignored is None else int(np.count_nonzero(c.ignored)),
            "verdicts": [{"part_index": v.part_index, "part_name": v.part_name, "part_type": v.part_type,
                          "verdict": v.verdict, "score": float(v.score),
                          "evidence": {k: _jsonable(x) for k, x in v.evidence.items()}} for v in self.verdicts],
            "timings_ms": {k: round(float(t), 3) for k, t in self.timings_ms.items()},
            "peak_rss_mb": round(self.peak_rss_mb, 1),
        }


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple | list):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    return x
