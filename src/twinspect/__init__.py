"""twinspect: zero-shot visual quality inspection against a real-time RGB-D digital twin."""

from twinspect.core import (
    CameraIntrinsics,
    Pose,
    RGBDFrame,
    TwinspectError,
)

__version__ = "0.1.0"

__all__ = ["CameraIntrinsics", "Pose", "RGBDFrame", "TwinspectError", "__version__"]
