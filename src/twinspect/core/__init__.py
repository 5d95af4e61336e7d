"""Core types shared by every pipeline stage: camera, pose, frame, errors, config validators, depth geometry."""

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import (
    AnnotationError,
    BackendUnavailableError,
    CameraError,
    ConfigError,
    DataFormatError,
    DetectionError,
    FrameError,
    ModelError,
    PoseError,
    RegistrationError,
    RenderError,
    TwinspectError,
    UsageError,
)
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import Plane, box_mask, check_box, fit_plane, grow_box
from twinspect.core.pose import Pose, check_rotation

__all__ = [
    "AnnotationError",
    "BackendUnavailableError",
    "CameraError",
    "CameraIntrinsics",
    "ConfigError",
    "DataFormatError",
    "DetectionError",
    "FrameError",
    "ModelError",
    "Plane",
    "Pose",
    "PoseError",
    "RGBDFrame",
    "RegistrationError",
    "RenderError",
    "TwinspectError",
    "UsageError",
    "box_mask",
    "check_box",
    "check_frame",
    "check_rotation",
    "fit_plane",
    "grow_box",
]
