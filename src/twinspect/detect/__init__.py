"""Object detection: where the CAD model is in the frame (training-free plane clustering, or ONNX)."""

from twinspect.detect.base import Detection, Detector, box_mask, check_box, check_frame, create_detector
from twinspect.detect.geometry import Plane, fit_plane
from twinspect.detect.plane import PlaneDetections, PlaneDetector, PlaneDetectorConfig, detect_on_plane

__all__ = [
    "Detection",
    "Detector",
    "Plane",
    "PlaneDetections",
    "PlaneDetector",
    "PlaneDetectorConfig",
    "box_mask",
    "check_box",
    "check_frame",
    "create_detector",
    "detect_on_plane",
    "fit_plane",
]
