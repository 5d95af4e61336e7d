"""Where a scene's first frame starts from (internal to :class:`~twinspect.inspect.Inspector`): which detectors
are asked in which order, and which detections a pose search starts from.

The detectors run on the search frame (the frame decimated to ``InspectConfig.search_max_pixels``); their
detections are brought back to the frame's pixels by :func:`full_resolution`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np

from twinspect.core.frame import RGBDFrame
from twinspect.detect.base import Detection, Detector, rivals

if TYPE_CHECKING:
    from twinspect.detect.clutter import ClutterDetector

__all__ = ["full_resolution", "pose_search_frame", "detection_rounds", "starts"]


def full_resolution(det: Detection, stride: int, shape: tuple[int, int]) -> Detection:
    """A detection on the frame decimated by ``stride``, in the full frame's pixels (its mask dropped; its pose
    hint, a pose, kept)."""
    h, w = shape
    x0, y0, x1, y1 = det.bbox_xyxy
    box = (x0 * stride, y0 * stride, min(x1 * stride, w), min(y1 * stride, h))
    return Detection(box, det.score, None, det.label, det.pose_hint)


def pose_search_frame(frame: RGBDFrame, small: RGBDFrame, stride: int, det: Detection, min_px: int
                      ) -> tuple[RGBDFrame, Detection, int]:
    """The frame the from-scratch pose of ``det`` (a detection on ``small``, ``frame`` decimated by ``stride``) is
    searched on, ``det`` in its pixels, and its stride over ``frame``.

    The stride is the largest integer that leaves the detection box's shorter side at least ``min_px`` pixels of
    the coarser frame (a pose hypothesis is scored on the object's pixels, and a few thousand of them tell
    hypotheses apart as well as all do), and at least ``stride``: a small or distant part is searched on
    ``small`` itself (returned as it is, with ``det``), a large one on a coarser grid. ``min_px`` 0: ``small``.
    Pixel ``(i, j)`` of a coarser frame is ``frame``'s ``(k i, k j)`` (:func:`~twinspect.inspect.window
    .decimate_frame`), so the box's edges map to ``x0 // k`` and ``ceil(x1 / k)``; the mask is dropped.
    """
    from twinspect.inspect.window import decimate_frame

    full = det if stride == 1 else full_resolution(det, stride, frame.intrinsics.shape)
    x0, y0, x1, y1 = full.bbox_xyxy
    k = max(stride, min(x1 - x0, y1 - y0) // min_px) if min_px > 0 else stride
    if k == stride:
        return small, det, stride
    coarse = decimate_frame(frame, k)
    h, w = coarse.intrinsics.height, coarse.intrinsics.width
    box = (x0 // k, y0 // k, min(-(-x1 // k), w), min(-(-y1 // k), h))
    return coarse, Detection(box, det.score, None, det.label, det.pose_hint), k


def _timed(detect: Callable[[], list[Detection]], timings: dict[str, float]) -> list[Detection]:
    t0 = time.perf_counter()
    dets = detect()
    timings["detect"] = timings.get("detect", 0.0) + (time.perf_counter() - t0) * 1000
    return dets


def detection_rounds(small: RGBDFrame, detector: Detector, clutter: Callable[[], ClutterDetector] | None,
                     auto_rival: float, timings: dict[str, float]) -> Iterator[tuple[Detector, list[Detection]]]:
    """The detectors in the order they are tried, each with its detections on ``small`` (run when reached).

    One round, ``detector``, unless ``clutter`` (``detector="auto"``: it makes the clutter detector) is given:
    then the support-plane ``detector`` and the clutter detector, the clutter detector first when the plane
    detector's candidates are rivals (one elsewhere scores at least ``auto_rival`` of its best: several things of
    the model's size on the plane, :func:`~twinspect.detect.base.rivals`)."""
    first = _timed(lambda: detector.detect(small), timings)
    if clutter is None:
        yield detector, first
        return
    crowded = bool(rivals(first, auto_rival))
    if not crowded:
        yield detector, first
    other = clutter()
    yield other, _timed(lambda: other.detect(small), timings)
    if crowded:
        yield detector, first


def starts(small: RGBDFrame, det: Detection, detector: Detector, clutter: Callable[[], ClutterDetector],
           margin: float | None, timings: dict[str, float]) -> Iterator[Detection]:
    """The detections to start a pose from: a trained detector's box (no pose of its own) first as the clutter
    detector's best pose within the box grown by ``margin`` of its longer side (neighbours inside a box do not
    mislead it), then the box itself; any other detection as it is."""
    from twinspect.detect.plane import PlaneDetector

    if det.pose_hint is None and not isinstance(detector, PlaneDetector) and margin is not None:
        x0, y0, x1, y1 = det.bbox_xyxy
        g = int(np.ceil(margin * max(x1 - x0, y1 - y0)))
        region = (x0 - g, y0 - g, x1 + g, y1 + g)
        found = _timed(lambda: clutter().detect(small, region=region), timings)
        if found:
            yield found[0]
    yield det
