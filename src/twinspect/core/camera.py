"""Pinhole camera intrinsics (OpenCV convention: x right, y down, z forward, pixel centres at integers)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from twinspect.core.errors import CameraError, FrameError

__all__ = ["CameraIntrinsics", "MAX_IMAGE_SIDE_PX", "MAX_IMAGE_PIXELS"]

MAX_IMAGE_SIDE_PX = 65535
"""Widest or highest image (and camera) accepted, pixels: in camera, image and annotation files alike."""
MAX_IMAGE_PIXELS = 2**28
"""Largest image accepted, pixels (width x height), about 16k x 16k."""


def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a camera without distortion.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in pixels; pixel ``(u, v)`` has its centre at integer coordinates.
    width, height : int
        Image size in pixels (> 0).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
                raise CameraError(f"camera {name} must be a number, got {value!r} ({type(value).__name__})")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not _finite(value):
                raise CameraError(f"camera {name} must be a finite number, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"camera focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")
        if not (_finite(self.width) and _finite(self.height)) or int(self.width) != self.width \
                or int(self.height) != self.height:
            raise CameraError(f"camera width/height must be integers, got {self.width}x{self.height}")
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"camera size must be > 0 px, got {self.width}x{self.height}")
        if max(self.width, self.height) > MAX_IMAGE_SIDE_PX or self.width * self.height > MAX_IMAGE_PIXELS:
            raise CameraError(f"camera size must be at most {MAX_IMAGE_SIDE_PX} px a side and {MAX_IMAGE_PIXELS} px "
                              f"in all, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def from_K(cls, K: ArrayLike, width: int, height: int) -> CameraIntrinsics:
        """Build from a 3x3 camera matrix ``K`` (or its 9 values, row-major)."""
        try:
            raw = np.asarray(K)
        except ValueError:  # ragged nesting
            raw = np.asarray(None)
        if raw.dtype.kind not in "iuf":
            raise CameraError(f"camera matrix K must hold 9 numbers, got {K!r:.120}")
        arr = raw.astype(np.float64)
        if arr.size != 9:
            raise CameraError(f"camera matrix K must be 3x3 (9 values), got shape {arr.shape}")
        arr = arr.reshape(3, 3)
        if abs(arr[0, 1]) > 1e-9 or np.any(np.abs(arr[2] - [0.0, 0.0, 1.0]) > 1e-9) or abs(arr[1, 0]) > 1e-9:
            raise CameraError(f"camera matrix K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {arr.tolist()}")
        return cls(arr[0, 0], arr[1, 1], arr[0, 2], arr[1, 2], width, height)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)``."""
        return (self.height, self.width)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor`` (pixel-centre convention kept)."""
        w, h = round(self.width * factor), round(self.height * factor)
        sx, sy = w / self.width, h / self.height
        return CameraIntrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, w, h
        )

    def cropped(self, box: tuple[int, int, int, int]) -> CameraIntrinsics:
        """Intrinsics of the crop ``box`` ``(x0, y0, x1, y1)`` (end exclusive): the same focal lengths, the
        principal point moved by the crop's origin."""
        x0, y0, x1, y1 = box
        return CameraIntrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, x1 - x0, y1 - y0)

    def decimated(self, stride: int) -> CameraIntrinsics:
        """Intrinsics of every ``stride``-th pixel in both axes (``image[::stride, ::stride]``): pixel ``(i, j)``
        is this camera's ``(stride * i, stride * j)``, so with pixel centres at integers ``u' = u / stride``."""
        w, h = -(-self.width // stride), -(-self.height // stride)
        return CameraIntrinsics(self.fx / stride, self.fy / stride, self.cx / stride, self.cy / stride, w, h)

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Project camera-space points to pixels.

        Parameters
        ----------
        points_mm : (n, 3) float
            Points in the camera frame, mm, z > 0.

        Returns
        -------
        (n, 2) float64
            Pixel coordinates ``(u, v)``.
        """
        p = np.asarray(points_mm, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise CameraError(f"points must have shape (n, 3), got {p.shape}")
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[:, 0] / z + self.cx
            v = self.fy * p[:, 1] / z + self.cy
        return np.stack([u, v], axis=1)

    def check_image(self, image: np.ndarray, name: str = "image") -> None:
        """Raise :class:`FrameError` when ``image`` is not ``height x width``."""
        if image.shape[:2] != self.shape:
            raise FrameError(
                f"{name} is {image.shape[1]}x{image.shape[0]} px but the camera is {self.width}x{self.height}"
            )

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) float32 rays ``K^-1 [u, v, 1]`` (z = 1) through every pixel centre."""
        u = (np.arange(self.width, dtype=np.float32) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float32) - self.cy) / self.fy
        rays = np.empty((self.height, self.width, 3), dtype=np.float32)
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = 1.0
        return rays

    def backproject(self, depth_mm: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Back-project a depth image to camera-space points.

        Parameters
        ----------
        depth_mm : (H, W) float
            Depth (camera-space Z) in mm; 0 (or negative) marks invalid pixels.
        mask : (H, W) bool, optional
            Only pixels where ``mask`` is true are used.

        Returns
        -------
        (n, 3) float32
            Points in mm, one per valid pixel, in row-major pixel order.
        """
        depth = np.asarray(depth_mm)
        if depth.ndim != 2:
            raise FrameError(f"depth must have shape (H, W), got {depth.shape}")
        self.check_image(depth, "depth")
        if not np.all(np.isfinite(depth)):
            raise FrameError("depth contains NaN or inf; mark invalid pixels with 0")
        valid = depth > 0
        if mask is not None:
            if mask.shape != depth.shape:
                raise FrameError(f"mask shape {mask.shape} differs from depth shape {depth.shape}")
            valid &= mask.astype(bool)
        vs, us = np.nonzero(valid)
        z = depth[vs, us].astype(np.float32)
        x = (us.astype(np.float32) - np.float32(self.cx)) * z / np.float32(self.fx)
        y = (vs.astype(np.float32) - np.float32(self.cy)) * z / np.float32(self.fy)
        return np.stack([x, y, z], axis=1)
