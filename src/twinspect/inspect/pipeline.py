"""One call from an RGB-D frame to per-part verdicts: detect, initial pose, ICP, render, compare, judge.

``Inspector(model, ...).inspect(frame)`` runs the paper's online phase (§3.1 steps 1-5) on one frame;
``inspect_views`` inspects the waypoints of one scene, estimating the pose once and carrying it to the other
views through the recorded camera poses, where ICP refines it.
"""

from __future__ import annotations

import logging
import resource
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import FrameError, RegistrationError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.inspect.config import InspectConfig
from twinspect.inspect.verdicts import PartVerdict, judge_parts

if TYPE_CHECKING:
    from twinspect.compare.comparison import Comparison
    from twinspect.detect.base import Detection, Detector
    from twinspect.pose.refine import RefineResult
    from twinspect.render.base import Render, Renderer

__all__ = ["InspectConfig", "InspectionResult", "Inspector"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class InspectionResult:
    """Everything one inspection produced.

    Attributes
    ----------
    pose : Pose or None
        Refined model-to-camera pose (mm); None when the pose failed.
    pose_status : {"ok", "failed"}
    pose_source : {"global", "carried", "external"}
        Where the initial pose came from: estimated from scratch, carried from another view, or given.
    reason : str
        Why the pose failed (empty otherwise).
    detection : Detection or None
        The detection the pose was estimated from (None for an external or carried pose).
    refine : RefineResult or None
        The ICP refinement of the final pose.
    render : Render or None
        The twin at ``pose``.
    comparison : Comparison or None
        Deviation maps, thresholds and regions.
    verdicts : list of PartVerdict
        One per part (all ``unknown`` when the pose failed).
    timings_ms : dict
        Per stage: detect, initial_pose, refine, render, compare_and_judge, total.
    """

    pose: Pose | None
    pose_status: str
    pose_source: str
    reason: str
    detection: Detection | None
    refine: RefineResult | None
    render: Render | None
    comparison: Comparison | None
    verdicts: list[PartVerdict]
    timings_ms: dict[str, float]
    peak_rss_mb: float = 0.0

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
                                           "failed": r.failed, "reason": r.reason},
            "thresholds": None if self.comparison is None else {
                "depth_mm": float(self.comparison.depth_threshold_mm),
                "delta_e": float(self.comparison.delta_e_threshold),
                "silhouette_band_px": int(self.comparison.silhouette_band_px)},
            "ignored_px": None if self.comparison is None or self.comparison.ignored is None else int(
                np.count_nonzero(self.comparison.ignored)),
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


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class Inspector:
    """Inspects frames of one assembly; holds the renderer (one GL context) and the detector.

    Parameters
    ----------
    model : TwinModel
        The assembly (from :func:`twinspect.cad.load_model`).
    config : InspectConfig, optional
    detector : Detector, optional
        Overrides ``config.detector`` (e.g. an ONNX detector already loaded).
    """

    def __init__(self, model: TwinModel, config: InspectConfig | None = None, detector: Detector | None = None
                 ) -> None:
        from twinspect.detect import create_detector
        from twinspect.render import create_renderer

        self.model = model
        self.config = config or InspectConfig()
        self.renderer: Renderer = create_renderer(model, self.config.renderer)
        if detector is not None:
            self.detector: Detector = detector
        elif self.config.detector == "plane":
            self.detector = create_detector("plane", model, config=self.config.detect)
        else:
            self.detector = create_detector(self.config.detector, model)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> Inspector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------------
    def _from_scratch(self, frame: RGBDFrame, timings: dict[str, float]
                      ) -> tuple[Pose | None, Detection | None, RefineResult | None, str]:
        from twinspect.pose import estimate_initial_pose

        t0 = time.perf_counter()
        dets = self.detector.detect(frame)
        timings["detect"] = (time.perf_counter() - t0) * 1000
        if not dets:
            return None, None, None, "no detection: the object was not found in the frame"
        t0 = time.perf_counter()
        init = estimate_initial_pose(frame, self.model, self.renderer, dets[0], self.config.initial)
        timings["initial_pose"] = (time.perf_counter() - t0) * 1000
        if init.failed or init.pose is None:
            return None, dets[0], init.refine, f"initial pose failed: {init.reason}"
        return init.pose, dets[0], init.refine, ""

    def inspect(self, frame: RGBDFrame, initial_pose: Pose | None = None, pose_source: str = "external"
                ) -> InspectionResult:
        """Inspect one frame.

        Parameters
        ----------
        frame : RGBDFrame
        initial_pose : Pose, optional
            Model-to-camera start pose (external, e.g. FoundationPose, or carried from another view); detection
            and the zero-shot initial pose are skipped. ICP refines it (``config.refine_external``); when that
            fails for a carried pose, the pipeline falls back to estimating the pose from scratch.
        pose_source : str
            Label of ``initial_pose`` in the result (``"external"`` or ``"carried"``).
        """
        from twinspect.pose import refine_pose

        if not isinstance(frame, RGBDFrame):
            raise FrameError(f"inspect expects an RGBDFrame, got {type(frame).__name__}")
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        detection = refine = None
        reason = ""
        pose = None
        source = pose_source if initial_pose is not None else "global"
        if not frame.valid.any():
            reason = "the frame has no valid depth"
        elif initial_pose is not None:
            if self.config.refine_external:
                t0 = time.perf_counter()
                try:
                    refine = refine_pose(frame, self.model, self.renderer, initial_pose, config=self.config.icp)
                except RegistrationError as exc:
                    refine, reason = None, f"refinement failed: {exc}"
                timings["refine"] = (time.perf_counter() - t0) * 1000
                if refine is not None and not refine.failed:
                    pose = refine.pose
                elif refine is not None:
                    reason = f"refinement failed: {refine.reason}"
            else:
                pose = initial_pose
            if pose is None and pose_source == "carried":
                log.info("carried pose did not refine (%s); estimating from scratch", reason)
                pose, detection, refine, reason = self._from_scratch(frame, timings)
                source = "global"
        else:
            pose, detection, refine, reason = self._from_scratch(frame, timings)
        render = comparison = None
        if pose is not None:
            from twinspect.compare import compare_frame

            t0 = time.perf_counter()
            render = self.renderer.render(pose, frame.intrinsics)
            timings["render"] = (time.perf_counter() - t0) * 1000
            t0 = time.perf_counter()
            ignore = None
            if self.model.ignore_regions:
                from twinspect.compare import ignore_mask

                ignore = ignore_mask(render.depth_mm, pose, frame.intrinsics, self.model.ignore_regions)
            comparison = compare_frame(render, frame, self.config.compare, ignore=ignore)
            verdicts = judge_parts(render, frame, self.model, self.config.verdicts, comparison)
            timings["compare_and_judge"] = (time.perf_counter() - t0) * 1000
        else:
            verdicts = judge_parts(None, frame, self.model, self.config.verdicts)
        timings["total"] = (time.perf_counter() - t_start) * 1000
        return InspectionResult(pose, "ok" if pose is not None else "failed", source, reason, detection, refine,
                                render, comparison, verdicts, timings, _peak_rss_mb())

    def inspect_views(self, frames: list[RGBDFrame], world_to_camera: list[Pose | None],
                      initial_pose: Pose | None = None) -> list[InspectionResult]:
        """Inspect the views of one scene (one physical configuration seen from several waypoints).

        The first view whose pose succeeds fixes the object in the world frame (``inv(w2c) @ m2c``); every
        later view starts from that pose carried through its recorded ``world_to_camera`` and refines it.
        """
        if len(frames) != len(world_to_camera):
            raise RegistrationError(f"{len(frames)} frames but {len(world_to_camera)} camera poses")
        results = []
        model_to_world = None
        for k, (frame, w2c) in enumerate(zip(frames, world_to_camera, strict=True)):
            if model_to_world is not None and w2c is not None:
                res = self.inspect(frame, w2c @ model_to_world, pose_source="carried")
            elif k == 0 and initial_pose is not None:
                res = self.inspect(frame, initial_pose, pose_source="external")
            else:
                res = self.inspect(frame)
            if res.pose is not None and w2c is not None and model_to_world is None:
                model_to_world = w2c.inverse() @ res.pose
            results.append(res)
        return results
