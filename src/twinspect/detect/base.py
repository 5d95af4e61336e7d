"""The detector protocol, its result type and the backend factory."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import DetectionError, FrameError, TwinspectError
from twinspect.core.frame import RGBDFrame

__all__ = ["Detection", "Detector", "create_detector", "check_frame", "box_mask", "check_box"]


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
    """

    bbox_xyxy: tuple[int, int, int, int]
    score: float
    mask: np.ndarray | None = None
    label: str = "object"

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
    if spec.startswith("onnx:"):
        path = spec[len("onnx:"):]
        if not path:
            raise DetectionError("detector spec 'onnx:' needs a path, e.g. 'onnx:weights/motor.onnx'")
        try:
            onnx_backend = importlib.import_module("twinspect.detect.onnx")
        except ModuleNotFoundError as exc:
            if exc.name != "twinspect.detect.onnx":
                raise
            raise TwinspectError(
                "the ONNX detector backend (twinspect.detect.onnx) is not available yet; use the 'plane' detector"
            ) from None
        return onnx_backend.OnnxDetector(path, model, **kwargs)
    raise DetectionError(f"unknown detector spec {spec!r}; expected 'plane' or 'onnx:PATH'")


def check_frame(frame: RGBDFrame, where: str = "frame") -> np.ndarray:
    """Validate a frame's depth for geometric work; return it as (H, W) float32 mm.

    Raises
    ------
    FrameError
        When the depth is not (H, W), holds NaN/inf or negative values, has no valid pixel, or differs in size
        from the frame's intrinsics.
    """
    depth = np.asarray(getattr(frame, "depth_mm", None))
    intr = getattr(frame, "intrinsics", None)
    if depth.ndim != 2:
        raise FrameError(f"{where}: depth must be (H, W) in mm, got shape {depth.shape}")
    if intr is None or depth.shape != intr.shape:
        size = "none" if intr is None else f"{intr.width}x{intr.height}"
        raise FrameError(f"{where}: depth is {depth.shape[1]}x{depth.shape[0]} px but the intrinsics are {size}")
    if not np.all(np.isfinite(depth)):
        raise FrameError(f"{where}: depth contains NaN or inf; mark invalid pixels with 0")
    if np.any(depth < 0):
        raise FrameError(f"{where}: depth must be >= 0 mm (0 = invalid), got minimum {depth.min()}")
    if not np.any(depth > 0):
        raise FrameError(f"{where}: depth has no valid pixel (all zero)")
    return depth.astype(np.float32, copy=False)


def check_box(
    box, shape: tuple[int, int], where: str = "box", error: type[TwinspectError] = DetectionError
) -> tuple[int, int, int, int]:
    """Clip a pixel box ``(x0, y0, x1, y1)`` (end exclusive) to an image of ``shape`` (H, W); raise when empty."""
    try:
        x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    except (TypeError, ValueError):
        raise error(f"{where} must be 4 numbers (x0, y0, x1, y1), got {box!r}") from None
    h, w = shape
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if cx1 <= cx0 or cy1 <= cy0:
        raise error(f"{where} {(x0, y0, x1, y1)} has no pixel inside the {w}x{h} image")
    return cx0, cy0, cx1, cy1


def box_mask(box: tuple[int, int, int, int], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask that is true inside ``box`` (end exclusive)."""
    m = np.zeros(shape, bool)
    x0, y0, x1, y1 = box
    m[y0:y1, x0:x1] = True
    return m
