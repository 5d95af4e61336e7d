"""One call from an RGB-D frame to per-part verdicts: detect, initial pose, ICP, render, compare, judge.

``Inspector(model, ...).inspect(frame)`` runs the paper's online phase (§3.1 steps 1-5) on one frame;
``inspect_views`` inspects the waypoints of one scene, estimating the pose once and carrying it to the other
views through the recorded camera poses, where ICP refines it.
"""

from __future__ import annotations

import logging
import resource
import time
from collections.abc import Iterable, Iterator, Sized
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import TYPE_CHECKING

from twinspect.cad.model import TwinModel
from twinspect.core.errors import FrameError, RegistrationError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.core.stats import median
from twinspect.inspect.aids import JudgingAids
from twinspect.inspect.config import InspectConfig
from twinspect.inspect.result import InspectionResult
from twinspect.inspect.verdicts import PartVerdict, judge_parts
from twinspect.render.base import Render

if TYPE_CHECKING:
    from twinspect.compare.comparison import Comparison
    from twinspect.core.typed import Box
    from twinspect.detect.base import Detection, Detector
    from twinspect.detect.clutter import ClutterDetector
    from twinspect.inspect.station import Station
    from twinspect.pose.local import LocalFit
    from twinspect.pose.refine import RefineResult
    from twinspect.render.base import Renderer
    from twinspect.sensor.model import SensorModel

__all__ = ["InspectConfig", "InspectionResult", "Inspector"]

log = logging.getLogger(__name__)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass(frozen=True, eq=False)
class _Outcome:
    """How the pose of one frame came out (internal to :meth:`Inspector.inspect`)."""

    pose: Pose | None
    detection: Detection | None
    refine: RefineResult | None
    reason: str
    sensor: SensorModel | None
    status: str = "failed"


class Inspector:
    """Inspects frames of one assembly; holds the renderer (one GL context) and the detector.

    Parameters
    ----------
    model : TwinModel
        The assembly (from :func:`twinspect.cad.load_model`).
    config : InspectConfig, optional
    detector : Detector, optional
        Overrides ``config.detector`` (e.g. an ONNX detector already loaded).
    station : Station, optional
        A teach-in (:mod:`~twinspect.inspect.station`, ``twinspect calibrate``): its sensor model instead of one
        measured per frame, and each part judged against its learnt bias and spread.
    """

    def __init__(self, model: TwinModel, config: InspectConfig | None = None, detector: Detector | None = None,
                 station: Station | None = None) -> None:
        from twinspect.detect import create_detector
        from twinspect.render import create_renderer

        self.model = model
        self.config = config or InspectConfig()
        self.station = station
        self.renderer: Renderer = create_renderer(model, self.config.renderer)
        self._search: tuple[TwinModel, Renderer] | None = None  # lighter copy for the pose search (made once)
        self._clutter: ClutterDetector | None = None
        self._aids = JudgingAids(model, self.config, self.search_model, self.renderer)  # what the verdict rules ask for
        self._given_detector = detector
        if detector is not None:
            self.detector: Detector = detector
        elif self.config.detector in ("plane", "auto"):
            self.detector = create_detector("plane", model, config=self.config.detect)
        elif self.config.detector == "clutter":
            self.detector = self.clutter_detector()
        else:
            self.detector = create_detector(self.config.detector, model)

    def close(self) -> None:
        self._clutter = None  # it renders with the search model's renderer, closed below
        self.renderer.close()
        if self._search is not None and self._search[1] is not self.renderer:
            self._search[1].close()
        self._search = None
        self._aids.close()

    def __enter__(self) -> Inspector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------------
    def measure_sensor(self, frame: RGBDFrame, box: Box | None) -> SensorModel:
        """The frame's depth sensor, measured around ``box`` (grown by 30 %; the whole frame when None)."""
        from twinspect.core.geometry import box_mask, grow_box
        from twinspect.sensor import measure_sensor

        if self.station is not None:
            return self.station.sensor
        shape = frame.intrinsics.shape
        if box is None:
            return measure_sensor(frame)
        grown = grow_box(box, int(0.3 * max(box[2] - box[0], box[3] - box[1])), shape)
        return measure_sensor(frame, box_mask(grown, shape))

    def search_model(self) -> tuple[TwinModel, Renderer]:
        """The model the from-scratch pose search runs on, with its renderer: a copy decimated to about
        ``config.initial.search_max_faces`` triangles when the model has more, else the model itself."""
        if self._search is None:
            limit = self.config.initial.search_max_faces
            if limit and self.model.n_faces > limit:
                from twinspect.cad.simplify import simplified
                from twinspect.render import create_renderer

                light = simplified(self.model, limit)
                self._search = (light, create_renderer(light, self.config.renderer))
            else:
                self._search = (self.model, self.renderer)
        return self._search

    def clutter_detector(self) -> ClutterDetector:
        """The training-free clutter detector (:class:`~twinspect.detect.clutter.ClutterDetector`) on the search
        model's renderer, made once."""
        if self._clutter is None:
            from twinspect.detect.clutter import ClutterDetector

            light, renderer = self.search_model()
            self._clutter = ClutterDetector(light, renderer, self.config.clutter)
        return self._clutter

    def _search_frame(self, frame: RGBDFrame) -> tuple[RGBDFrame, int]:
        """The frame detection and the from-scratch pose run on (decimated by the stride that keeps it within
        ``config.search_max_pixels``; the frame itself at VGA) and that stride."""
        from twinspect.inspect.window import decimate_frame, search_stride

        stride = search_stride(frame.intrinsics, self.config.search_max_pixels)
        return decimate_frame(frame, stride), stride

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """The detections the first frame starts from, best first, at ``frame``'s resolution: the configured
        detector's on the search frame (with ``detector="auto"``, the first of :meth:`_detection_rounds` that
        finds something)."""
        from twinspect.inspect.search import full_resolution

        small, stride = self._search_frame(frame)
        for _, dets in self._detection_rounds(small, {}):
            if dets:
                return [d if stride == 1 else full_resolution(d, stride, frame.intrinsics.shape) for d in dets]
        return []

    def _detection_rounds(self, small: RGBDFrame, timings: dict[str, float]
                          ) -> Iterator[tuple[Detector, list[Detection]]]:
        """:func:`~twinspect.inspect.search.detection_rounds` of this inspector's detectors."""
        from twinspect.inspect.search import detection_rounds

        auto = self.config.detector == "auto" and self._given_detector is None
        return detection_rounds(small, self.detector, self.clutter_detector if auto else None,
                                self.config.auto_rival, timings)

    def _from_scratch(self, frame: RGBDFrame, timings: dict[str, float]) -> _Outcome:
        """Detect, then the initial pose from the best detection, detector by detector
        (:meth:`_detection_rounds`): the best box of the plane detector (or a trained one), the best ``keep``
        of the clutter detector, until a pose fits; "ambiguous" (symmetric twins the colours cannot tell apart)
        only when no other start gives a pose."""
        from twinspect.inspect.search import starts

        small, stride = self._search_frame(frame)
        out = _Outcome(None, None, None, "no detection: the object was not found in the frame", None)
        ambiguous: _Outcome | None = None
        for detector, dets in self._detection_rounds(small, timings):
            tries = dets[: self.config.clutter.keep] if detector is self._clutter else dets[:1]
            for det in tries:
                for cand in starts(small, det, detector, self.clutter_detector, self.config.trained_box_margin,
                                   timings):
                    out = self._pose_from(frame, small, stride, cand, timings)
                    if out.status == "ok":
                        return out
                    if out.status == "ambiguous" and ambiguous is None:
                        ambiguous = out  # the answer unless another start gives a pose the colours decide
        return ambiguous or out

    def _pose_from(self, frame: RGBDFrame, small: RGBDFrame, stride: int, det: Detection, timings: dict[str, float]
                   ) -> _Outcome:
        """The initial pose from one detection on the search frame ``small`` (``frame`` decimated by ``stride``),
        searched on ``small`` decimated further for a large box (:func:`~twinspect.inspect.search.pose_search_frame`)
        and refined at full resolution when decimated."""
        from twinspect.inspect.search import full_resolution, pose_search_frame
        from twinspect.pose import estimate_initial_pose

        t0 = time.perf_counter()
        coarse, cdet, k = pose_search_frame(frame, small, stride, det, self.config.pose_search_min_px)
        sensor = self.measure_sensor(coarse, cdet.bbox_xyxy)
        init = estimate_initial_pose(coarse, self.model, self.renderer, cdet, self.config.initial, sensor=sensor,
                                     search=self.search_model())
        timings["initial_pose"] = timings.get("initial_pose", 0.0) + (time.perf_counter() - t0) * 1000
        full = det if stride == 1 else full_resolution(det, stride, frame.intrinsics.shape)
        if init.failed or init.pose is None:
            return _Outcome(None, full, init.refine, f"initial pose failed: {init.reason}", sensor,
                            "ambiguous" if init.ambiguous else "failed")
        if k == 1:
            return _Outcome(init.pose, full, init.refine, "", sensor, "ok")
        # found on the decimated frame: refined at full resolution in the part's window, as a carried pose is
        pose, refine, reason, sensor = self._carried_refine(frame, init.pose, timings, close=True)
        if pose is None:
            return _Outcome(None, full, refine, reason, sensor, "failed")
        return _Outcome(pose, full, refine, "", sensor, "ok")

    def _carried_refine(self, frame: RGBDFrame, pose: Pose, timings: dict[str, float], close: bool = False
                        ) -> tuple[Pose | None, RefineResult | None, str, SensorModel]:
        """:meth:`_given_pose` on the part's window (with room for the pose stages' reach) of ``frame``, decimated
        to at most ``config.window_max_pixels`` (then associated at sub-pixel precision)."""
        from twinspect.inspect.window import POSE_REACH, crop_frame, decimate_frame, search_stride

        win = self._window(frame, pose, POSE_REACH)
        view = frame if win is None else crop_frame(frame, win)
        stride = search_stride(view.intrinsics, self.config.window_max_pixels)
        return self._given_pose(decimate_frame(view, stride), pose, timings, close, subpixel=stride > 1)

    def _given_pose(self, frame: RGBDFrame, initial_pose: Pose, timings: dict[str, float], close: bool = False,
                    subpixel: bool = False) -> tuple[Pose | None, RefineResult | None, str, SensorModel]:
        """An external or carried pose, refined by ICP (``config.refine_external``); ``close``: known to within a
        few mm (carried, or found on the decimated frame), refined by the last ``config.close_icp_scales``;
        ``subpixel``: ``frame`` is decimated, associate at the exact projection (``subpixel_association``)."""
        from dataclasses import replace as replaced

        from twinspect.pose import refine_pose
        from twinspect.render.base import projected_box

        icp = self.config.icp
        if close and 0 < self.config.close_icp_scales < len(icp.scales):
            icp = replaced(icp, scales=icp.scales[-self.config.close_icp_scales:])
        if subpixel and not icp.subpixel_association:
            icp = replaced(icp, subpixel_association=True)

        sensor = self.measure_sensor(frame, projected_box(self.model, initial_pose, frame.intrinsics))
        if not self.config.refine_external:
            return initial_pose, None, "", sensor
        t0 = time.perf_counter()
        refine, reason, pose = None, "", None
        try:
            refine = refine_pose(frame, self.model, self.renderer, initial_pose, config=icp, sensor=sensor)
        except RegistrationError as exc:
            reason = f"refinement failed: {exc}"
        timings["refine"] = (time.perf_counter() - t0) * 1000
        if refine is not None and not refine.failed:
            pose = refine.pose
        elif refine is not None:
            reason = f"refinement failed: {refine.reason}"
        return pose, refine, reason, sensor

    def _window(self, frame: RGBDFrame, pose: Pose, reach: float = 0.0) -> Box | None:
        """The part's window at ``pose`` (None: the whole frame), with room for the position rule's and the local
        fits' search."""
        from twinspect.inspect.window import part_window

        if not self.config.window:
            return None
        search = [self.config.verdicts.position_search_mm]
        search += [self.config.local.search_factor * p.tolerance.position_mm for p in self.model.parts
                  if p.tolerance is not None]
        return part_window(self.model, pose, frame.intrinsics, max(search), reach)

    def _judge_in_window(self, frame: RGBDFrame, pose: Pose | None, sensor: SensorModel | None,
                         timings: dict[str, float]
                         ) -> tuple[Render | None, Comparison | None, list[PartVerdict], Box | None, int]:
        """:meth:`_judge` on the part's window of ``frame`` (returned; None: the whole frame), decimated by the
        returned stride to at most ``config.window_max_pixels``; the verdicts' masks brought back to every pixel
        and pasted into the full frame (the render and comparison stay the window's grid: see InspectionResult)."""
        from twinspect.inspect.window import crop_frame, decimate_frame, search_stride, uncrop_verdicts

        win = None if pose is None else self._window(frame, pose)
        view = frame if win is None else crop_frame(frame, win)
        stride = 1 if pose is None else search_stride(view.intrinsics, self.config.window_max_pixels)
        render, comparison, verdicts, twin = self._judge(decimate_frame(view, stride), pose, sensor, timings)
        t0 = time.perf_counter()
        if stride > 1 and pose is not None:
            from twinspect.inspect.upsample import full_resolution_masks

            verdicts = full_resolution_masks(self.renderer, view, pose, twin, comparison, verdicts, stride,
                                             self.station)
        if win is not None:
            verdicts = uncrop_verdicts(verdicts, win, frame.intrinsics.shape)
        timings["compare_and_judge"] = timings.get("compare_and_judge", 0.0) + (time.perf_counter() - t0) * 1000
        return render, comparison, verdicts, win, stride

    def _judge(self, frame: RGBDFrame, pose: Pose | None, sensor: SensorModel | None, timings: dict[str, float]
               ) -> tuple[Render | None, Comparison | None, list[PartVerdict], TwinModel]:
        """Render the twin at ``pose``, compare it with the frame and judge every part; the twin compared (the
        model, or its parts moved by their local fits) last."""
        if pose is None:
            return None, None, judge_parts(None, frame, self.model, self.config.verdicts), self.model
        from twinspect.compare import compare_frame

        t0 = time.perf_counter()
        render = self.renderer.render(pose, frame.intrinsics)
        timings["render"] = (time.perf_counter() - t0) * 1000
        fits: list[LocalFit] = []
        observed = None
        twin = self.model
        if sensor is not None and self.config.method != "paper" and any(p.tolerance is not None
                                                                          for p in self.model.parts):
            t0 = time.perf_counter()
            render, fits, observed, twin = self._local_fits(frame, pose, render, sensor)
            timings["local_fit"] = (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        ignore = None
        if self.model.ignore_regions:
            from twinspect.compare import ignore_mask

            ignore = ignore_mask(render.depth_mm, pose, frame.intrinsics, self.model.ignore_regions)
        thresholds = None
        if self.station is not None:
            render, thresholds = self._station_twin(render, sensor)
        comparison = compare_frame(render, frame, self.config.compare, ignore=ignore, sensor=sensor,
                                   part_thresholds_mm=thresholds)
        if self.config.method == "paper":
            from twinspect.inspect.paper import judge_parts_paper

            verdicts = judge_parts_paper(render, frame, self.model, self.config.paper)
            timings["compare_and_judge"] = (time.perf_counter() - t0) * 1000
            return render, comparison, verdicts, twin
        colour_tol = None
        if self.station is not None:
            colour_tol = {i: 2.0 * st.delta_e_own for i, p in enumerate(self.model.parts)
                          if (st := self.station.parts.get(p.name)) is not None and st.delta_e_own is not None}
        # the refit's fitness is counted off the edge band the comparison measured (as the judging's sensor)
        banded = None if sensor is None else sensor.with_bleed(comparison.silhouette_band_px)
        verdicts = judge_parts(render, frame, self.model, self.config.verdicts, comparison, sensor=sensor,
                               local_fits=fits, observed=observed, colour_tolerances=colour_tol,
                               refit=self._aids.refitter(frame, pose, render, banded),
                               occluder=self._aids.occluder(pose),
                               unseen=self._aids.unseen(frame, pose, sensor))
        verdicts = self._aids.resolve_swaps(frame, pose, render, comparison, verdicts)
        timings["compare_and_judge"] = (time.perf_counter() - t0) * 1000
        return render, comparison, verdicts, twin

    def _station_twin(self, render: Render, sensor: SensorModel | None) -> tuple[Render, dict[int, float]]:
        """The twin with each taught part's depth shifted by its learnt bias, and the parts' learnt thresholds."""
        assert self.station is not None  # the caller checks
        names = [p.name for p in self.model.parts]
        twin = render.mask
        floor = self.config.compare.depth_floor_mm
        if sensor is not None and twin.any():
            floor = max(floor, self.config.compare.noise_k * sensor.noise_at(float(median(render.depth_mm[twin]))))
        thresholds = self.station.thresholds_mm(names, self.config.compare.noise_k, floor)
        return self.station.biased(render, names), thresholds

    def _local_fits(self, frame: RGBDFrame, pose: Pose, nominal: Render, sensor: SensorModel
                    ) -> tuple[Render, list[LocalFit], Render | None, TwinModel]:
        """Local best-fit of the parts with a tolerance: the twin with the parts inside their tolerance moved to
        where they are seen (what the frame is compared with; a part in the guard band beyond it stays where the
        CAD has it), the fits, the twin with every fitted part moved (where the ones beyond their tolerance are),
        None when there is none, and the model of the first."""
        from twinspect.pose.local import fit_parts_locally
        from twinspect.render.base import render_variant

        intr = frame.intrinsics
        fits = fit_parts_locally(frame, self.model, nominal, pose, sensor, self.config.icp, self.config.local)
        inside = {f.part: f.delta for f in fits if f.conforms}
        twin = self.model.with_part_transforms(inside) if inside else self.model
        render = render_variant(self.renderer, twin, pose, intr) if inside else nominal
        observed = None
        if any(f.ok and not f.within for f in fits):
            moved = self.model.with_part_transforms({f.part: f.delta for f in fits if f.ok})
            observed = render_variant(self.renderer, moved, pose, intr)
        return render, fits, observed, twin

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
        if not isinstance(frame, RGBDFrame):
            raise FrameError(f"inspect expects an RGBDFrame, got {type(frame).__name__}")
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        source = pose_source if initial_pose is not None else "global"
        if not frame.valid.any():
            out = _Outcome(None, None, None, "the frame has no valid depth", None)
        elif initial_pose is not None:
            pose, refine, reason, measured = self._carried_refine(frame, initial_pose, timings,
                                                                  close=pose_source == "carried")
            out = _Outcome(pose, None, refine, reason, measured, "ok" if pose is not None else "failed")
            if pose is None and pose_source == "carried":
                log.info("carried pose did not refine (%s); estimating from scratch", reason)
                out, source = self._from_scratch(frame, timings), "global"
        else:
            out = self._from_scratch(frame, timings)
        render, comparison, verdicts, win, stride = self._judge_in_window(frame, out.pose, out.sensor, timings)
        if out.status == "ambiguous":
            verdicts = [replace(v, evidence=MappingProxyType({**v.evidence, "reason": out.reason})) for v in verdicts]
        sensor: SensorModel | None = out.sensor
        if sensor is not None and comparison is not None:
            sensor = sensor.with_bleed(comparison.silhouette_band_px)
        timings["total"] = (time.perf_counter() - t_start) * 1000
        return InspectionResult(out.pose, out.status, source, out.reason, out.detection, out.refine, render,
                                comparison, verdicts, timings, _peak_rss_mb(), sensor, win, frame.intrinsics.shape,
                                stride)

    def inspect_views(self, frames: list[RGBDFrame], world_to_camera: list[Pose | None],
                      initial_pose: Pose | None = None) -> list[InspectionResult]:
        """Inspect the views of one scene (one physical configuration seen from several waypoints).

        The first view whose pose succeeds fixes the object in the world frame (``inv(w2c) @ m2c``); every
        later view starts from that pose carried through its recorded ``world_to_camera`` and refines it.
        :meth:`iter_views` gives the same results one at a time (a caller that writes and drops each holds one
        result's full-frame maps at a time, not the scene's).
        """
        return list(self.iter_views(frames, world_to_camera, initial_pose))

    def iter_views(self, frames: Iterable[RGBDFrame], world_to_camera: list[Pose | None],
                   initial_pose: Pose | None = None) -> Iterator[InspectionResult]:
        """:meth:`inspect_views`, each view's result yielded as soon as it is inspected; ``frames`` may be an
        iterator that loads each view when it is its turn (a scene's views need not all be in memory)."""
        if isinstance(frames, Sized) and len(frames) != len(world_to_camera):
            raise RegistrationError(f"{len(frames)} frames but {len(world_to_camera)} camera poses")
        model_to_world = None
        n = 0
        for k, frame in enumerate(frames):
            if k >= len(world_to_camera):
                raise RegistrationError(f"more frames than the {len(world_to_camera)} camera poses")
            w2c, n = world_to_camera[k], k + 1
            if model_to_world is not None and w2c is not None:
                res = self.inspect(frame, w2c @ model_to_world, pose_source="carried")
            elif k == 0 and initial_pose is not None:
                res = self.inspect(frame, initial_pose, pose_source="external")
            else:
                res = self.inspect(frame)
            if res.pose is not None and w2c is not None and model_to_world is None:
                model_to_world = w2c.inverse() @ res.pose
            del frame
            yield res
            del res  # not held while the next view is inspected
        if n != len(world_to_camera):
            raise RegistrationError(f"{n} frames but {len(world_to_camera)} camera poses")
