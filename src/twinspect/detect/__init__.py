"""Object detection: where the CAD model is in the frame (training-free plane clustering or clutter detector, or
ONNX)."""

from twinspect.detect.base import Detection, Detector, create_detector
from twinspect.detect.clutter import ClutterDetector, ClutterDetectorConfig
from twinspect.detect.plane import PlaneDetections, PlaneDetector, PlaneDetectorConfig, detect_on_plane

__all__ = [
    "ClutterDetector",
    "ClutterDetectorConfig",
    "Detection",
    "Detector",
    "PlaneDetections",
    "PlaneDetector",
    "PlaneDetectorConfig",
    "create_detector",
    "detect_on_plane",
]
