"""An RGB-D frame: colour, depth in mm and the camera that took it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import FrameError

__all__ = ["RGBDFrame", "check_frame"]


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """An RGB-D image pair.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
        Colour image, RGB channel order.
    depth_mm : (H, W) float32
        Camera-space Z in mm; 0 marks invalid pixels. NaN/inf are rejected.
    intrinsics : CameraIntrinsics
        Camera of both images (registered, same size).
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        depth = np.asarray(self.depth_mm)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise FrameError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if depth.ndim != 2:
            raise FrameError(f"depth_mm must be (H, W), got shape {depth.shape}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise FrameError(
                f"depth_mm must be float32 in mm, got {depth.dtype}; convert raw sensor depth with its depth_scale"
            )
        depth = depth.astype(np.float32, copy=False)
        if not np.all(np.isfinite(depth)):
            raise FrameError("depth_mm contains NaN or inf; mark invalid pixels with 0")
        if np.any(depth < 0):
            raise FrameError(f"depth_mm must be >= 0 mm (0 = invalid), got minimum {depth.min()}")
        if rgb.shape[:2] != depth.shape:
            raise FrameError(f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]}")
        self.intrinsics.check_image(depth, "depth")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth_mm", depth)

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a depth measurement."""
        return self.depth_mm > 0


def check_frame(frame: object, where: str = "frame") -> np.ndarray:
    """``frame``'s depth as (H, W) float32 mm, once the frame is known to be usable for geometric work.

    An :class:`RGBDFrame` was validated when it was made (shape, dtype, NaN, sign, size against the intrinsics);
    any other object with ``depth_mm`` and ``intrinsics`` (and optionally ``rgb``) is validated by building one.
    What remains to check is that the depth has a valid pixel at all.

    Raises
    ------
    FrameError
        Not a frame, or a frame whose depth fails :class:`RGBDFrame`'s checks or has no valid pixel.
    """
    if not isinstance(frame, RGBDFrame):
        depth = getattr(frame, "depth_mm", None)
        intr = getattr(frame, "intrinsics", None)
        if depth is None or not isinstance(intr, CameraIntrinsics):
            raise FrameError(f"{where}: expected an RGBDFrame, got {type(frame).__name__}")
        depth = np.asarray(depth)
        rgb = getattr(frame, "rgb", None)
        if rgb is None:
            rgb = np.zeros(depth.shape[:2] + (3,), np.uint8)
        try:
            frame = RGBDFrame(rgb, depth, intr)
        except FrameError as exc:
            raise FrameError(f"{where}: {exc}") from None
    if not frame.valid.any():
        raise FrameError(f"{where}: depth has no valid pixel (all zero)")
    return frame.depth_mm
