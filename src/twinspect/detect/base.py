"""The detector protocol, its result type and the backend factory."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import DetectionError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose

__all__ = ["rivals", "Detection", "Detector", "create_detector"]


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object instance.

    Attributes
    ----------
    bbox_xyxy : tuple of 4 int
        Pixel box ``(x0, y0, x1, y1)``, end exclusive.
    score : float
        Confidence in [0, 1].
    mask : (H, W) bool or None
        Instance mask; the plane detector returns the rectangular box mask (as the paper does with YOLO boxes).
    label : str
        Class label (the model's name for the training-free detector).
    pose_hint : Pose or None
        A model-to-camera pose found with the detection (the clutter detector's render-and-compare check), for the
        initial pose to start from.
    """

    bbox_xyxy: tuple[int, int, int, int]
    score: float
    mask: np.ndarray | None = None
    label: str = "object"
    pose_hint: Pose | None = None

    def __post_init__(self) -> None:
        box = tuple(int(v) for v in self.bbox_xyxy)
        if len(box) != 4 or box[2] <= box[0] or box[3] <= box[1]:
            raise DetectionError(f"bbox_xyxy must be (x0, y0, x1, y1) with x1 > x0 and y1 > y0, got {self.bbox_xyxy}")
        object.__setattr__(self, "bbox_xyxy", box)
        object.__setattr__(self, "score", float(self.score))
        if self.mask is not None:
            m = np.asarray(self.mask)
            if m.ndim != 2:
                raise DetectionError(f"mask must be (H, W) bool, got shape {m.shape}")
            object.__setattr__(self, "mask", m.astype(bool, copy=False))


def rivals(dets: list[Detection], share: float, same_place: float = 0.5) -> list[Detection]:
    """The detections after the best (``dets`` best first) that score at least ``share`` of it somewhere else:
    their boxes share less than ``same_place`` of the smaller one's area with the best box (a candidate that is
    a piece of the best, or the best with a piece more, is the same thing, not a rival)."""
    if len(dets) < 2:
        return []
    bx0, by0, bx1, by1 = dets[0].bbox_xyxy
    out = []
    for d in dets[1:]:
        if d.score < share * dets[0].score:
            continue
        x0, y0, x1, y1 = d.bbox_xyxy
        inter = max(min(x1, bx1) - max(x0, bx0), 0) * max(min(y1, by1) - max(y0, by0), 0)
        smaller = min((x1 - x0) * (y1 - y0), (bx1 - bx0) * (by1 - by0))
        if inter < same_place * smaller:
            out.append(d)
    return out


@runtime_checkable
class Detector(Protocol):
    """Finds instances of one CAD model in an RGB-D frame."""

    def detect(self, frame: RGBDFrame) -> list[Detection]: ...


def create_detector(spec: str, model: TwinModel, **kwargs) -> Detector:
    """Build a detector for ``model`` from a spec string (backends imported only now).

    Parameters
    ----------
    spec : str
        ``"plane"``: training-free support-plane removal + clustering (:class:`PlaneDetector`);
        ``"clutter"``: training-free footprint matching + render-and-compare for objects among others
        (:class:`~twinspect.detect.clutter.ClutterDetector`; ``renderer=`` to share one);
        ``"onnx:PATH"``: a trained detector exported to ONNX.
    model : TwinModel
        The object to find (its size filters the candidates).
    **kwargs
        Passed to the backend (e.g. ``config=PlaneDetectorConfig(...)``).
    """
    if not isinstance(spec, str):
        raise DetectionError(f"detector spec must be a string such as 'plane' or 'onnx:model.onnx', got {spec!r}")
    if spec == "plane":
        from twinspect.detect.plane import PlaneDetector

        return PlaneDetector(model, **kwargs)
    if spec == "clutter":
        from twinspect.detect.clutter import ClutterDetector

        return ClutterDetector(model, **kwargs)
    if spec.startswith("onnx:"):
        path = spec[len("onnx:"):]
        if not path:
            raise DetectionError("detector spec 'onnx:' needs a path, e.g. 'onnx:weights/motor.onnx'")
        from twinspect.detect.onnx import OnnxDetector

        return OnnxDetector(path, model, **kwargs)
    raise DetectionError(f"unknown detector spec {spec!r}; expected 'plane', 'clutter' or 'onnx:PATH'")
