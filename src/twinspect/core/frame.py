"""An RGB-D frame: colour, depth in mm and the camera that took it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import FrameError

__all__ = ["RGBDFrame", "PendingColorFrame", "check_frame"]


def _rgb_kind(rgb: object) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FrameError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    return rgb


def _checked_rgb(rgb: object, depth_shape: tuple[int, ...]) -> np.ndarray:
    rgb = _rgb_kind(rgb)
    if rgb.shape[:2] != depth_shape:
        raise FrameError(f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {depth_shape[1]}x{depth_shape[0]}")
    return rgb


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
        rgb = _rgb_kind(self.rgb)  # named before the depth's problems
        depth = self._checked_depth(self.depth_mm, rgb)
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth_mm", depth)

    def _checked_depth(self, depth_mm: object, rgb: np.ndarray | None = None) -> np.ndarray:
        depth = np.asarray(depth_mm)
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
        if rgb is not None:
            _checked_rgb(rgb, depth.shape)
        self.intrinsics.check_image(depth, "depth")
        return depth

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a depth measurement."""
        return self.depth_mm > 0

    def derived(self, rgb_view: Callable[[np.ndarray], np.ndarray], depth_mm: np.ndarray,
                intrinsics: CameraIntrinsics) -> RGBDFrame:
        """A frame made from this one (a crop, a decimation): colour ``rgb_view(self.rgb)``, ``depth_mm`` and
        ``intrinsics``. For a :class:`PendingColorFrame` the view is taken when the colour is first needed."""
        return RGBDFrame(rgb_view(self.rgb), depth_mm, intrinsics)


class PendingColorFrame(RGBDFrame):
    """An RGB-D frame whose colour image is still on its way (being decoded on another thread, say): the depth is
    checked now, ``load()`` is called when something first reads ``rgb`` (at most once; the pipeline's depth-only
    stages, the pose refinement among them, run before that), and its image is checked then as
    :class:`RGBDFrame` checks it.

    Parameters
    ----------
    load : callable
        ``load() -> (H, W, 3) uint8``, e.g. a ``concurrent.futures.Future``'s ``result``. What it raises, or a
        :class:`~twinspect.core.errors.FrameError` for an image of the wrong kind, is raised by every read of
        ``rgb``.
    depth_mm, intrinsics
        As :class:`RGBDFrame`.
    """

    _load: Callable[[], np.ndarray] | None
    _lock: threading.Lock
    _rgb: np.ndarray | None
    _error: Exception | None

    def __init__(self, load: Callable[[], np.ndarray], depth_mm: np.ndarray, intrinsics: CameraIntrinsics) -> None:
        object.__setattr__(self, "intrinsics", intrinsics)
        object.__setattr__(self, "depth_mm", self._checked_depth(depth_mm))
        object.__setattr__(self, "_load", load)
        object.__setattr__(self, "_lock", threading.Lock())
        object.__setattr__(self, "_rgb", None)
        object.__setattr__(self, "_error", None)

    @property  # a read-only view of the dataclass field
    def rgb(self) -> np.ndarray:  # noqa: D102  (documented on the class)
        with self._lock:
            if self._rgb is None and self._error is None:
                try:
                    assert self._load is not None  # until it has run
                    object.__setattr__(self, "_rgb", _checked_rgb(self._load(), self.depth_mm.shape))
                except Exception as exc:
                    object.__setattr__(self, "_error", exc)
                object.__setattr__(self, "_load", None)
        if self._error is not None:
            raise self._error
        assert self._rgb is not None  # loaded above
        return self._rgb

    def derived(self, rgb_view: Callable[[np.ndarray], np.ndarray], depth_mm: np.ndarray,
                intrinsics: CameraIntrinsics) -> RGBDFrame:
        if self._rgb is not None:
            return RGBDFrame(rgb_view(self._rgb), depth_mm, intrinsics)
        return PendingColorFrame(lambda: rgb_view(self.rgb), depth_mm, intrinsics)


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
