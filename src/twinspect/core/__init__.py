"""Core types shared by every pipeline stage."""

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import (
    AnnotationError,
    BackendUnavailableError,
    CameraError,
    DataFormatError,
    DetectionError,
    FrameError,
    ModelError,
    PoseError,
    RegistrationError,
    RenderError,
    TwinspectError,
)
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose, check_rotation

__all__ = [
    "AnnotationError",
    "BackendUnavailableError",
    "CameraError",
    "CameraIntrinsics",
    "DataFormatError",
    "DetectionError",
    "FrameError",
    "ModelError",
    "Pose",
    "PoseError",
    "RGBDFrame",
    "RegistrationError",
    "RenderError",
    "TwinspectError",
    "check_rotation",
]
