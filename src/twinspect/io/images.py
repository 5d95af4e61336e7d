"""Colour and depth images on disk (PNG/JPEG/TIFF via OpenCV). Depth is converted to mm here, and only here."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import DataFormatError, FrameError
from twinspect.io.atomic import atomic_write_bytes

__all__ = ["read_rgb", "decode_rgb", "write_rgb", "read_depth", "decode_depth", "write_depth", "encode_png"]


def _read(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise DataFormatError(f"{path}: image file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DataFormatError(f"{path}: not a readable image")
    return img


def _decode(data: bytes, flags: int, where: str) -> np.ndarray:
    if not data:
        raise DataFormatError(f"{where}: empty image data")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise DataFormatError(f"{where}: not a readable image ({len(data)} bytes that OpenCV cannot decode)")
    return img


def _as_rgb(img: np.ndarray, where: str, intrinsics: CameraIntrinsics | None) -> np.ndarray:
    """OpenCV's BGR(A) / gray / 16-bit colour image as (H, W, 3) uint8 RGB, its size checked."""
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataFormatError(f"{where}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if intrinsics is not None and img.shape[:2] != intrinsics.shape:
        raise FrameError(
            f"{where}: colour image is {img.shape[1]}x{img.shape[0]} px but the camera is "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    return img


def read_rgb(path: str | os.PathLike[str], intrinsics: CameraIntrinsics | None = None) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 RGB; check its size against ``intrinsics`` if given."""
    path = Path(path)
    return _as_rgb(_read(path, cv2.IMREAD_UNCHANGED), str(path), intrinsics)


def decode_rgb(data: bytes, intrinsics: CameraIntrinsics | None = None, where: str = "rgb") -> np.ndarray:
    """:func:`read_rgb` of an encoded image in memory (PNG, JPEG, TIFF bytes); ``where`` names it in errors."""
    return _as_rgb(_decode(data, cv2.IMREAD_UNCHANGED, where), where, intrinsics)


def encode_png(image: np.ndarray, compression: int = 1) -> bytes:
    """Encode an image (uint8 RGB/gray or uint16 gray) to PNG bytes."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise DataFormatError("PNG encoding failed")
    return buf.tobytes()


def write_rgb(path: str | os.PathLike[str], rgb: np.ndarray, compression: int = 1) -> Path:
    """Write (H, W, 3) uint8 RGB to ``path`` (PNG; JPEG for .jpg) atomically."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FrameError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    path = Path(path)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise DataFormatError(f"{path}: JPEG encoding failed")
        return atomic_write_bytes(path, buf.tobytes())
    return atomic_write_bytes(path, encode_png(rgb, compression))


def _check_scale(depth_scale: float, where: str) -> None:
    if depth_scale is None or not np.isfinite(depth_scale) or depth_scale <= 0:
        raise DataFormatError(f"{where}: depth_scale must be a positive number of mm per unit, got {depth_scale!r}")


def _as_depth_mm(raw: np.ndarray, depth_scale: float, where: str, intrinsics: CameraIntrinsics | None) -> np.ndarray:
    """A decoded one-channel depth image (uint16 or float32 units) as float32 mm, its size checked."""
    if raw.ndim != 2:
        raise DataFormatError(f"{where}: depth image must have one channel, got shape {raw.shape}")
    if raw.dtype not in (np.uint16, np.float32):
        raise DataFormatError(f"{where}: depth image must be uint16 (or float32), got {raw.dtype}")
    if intrinsics is not None and raw.shape != intrinsics.shape:
        raise FrameError(
            f"{where}: depth image is {raw.shape[1]}x{raw.shape[0]} px but the camera is "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    depth = (raw.astype(np.float64) * float(depth_scale)).astype(np.float32)
    depth[~np.isfinite(depth)] = 0
    return depth


def read_depth(
    path: str | os.PathLike[str], depth_scale: float, intrinsics: CameraIntrinsics | None = None
) -> np.ndarray:
    """Read a 16-bit depth PNG and convert it to mm.

    Parameters
    ----------
    path : path
        uint16 (or float32 TIFF/EXR) depth image.
    depth_scale : float
        BOP ``depth_scale``: mm per stored unit (depth_mm = stored * depth_scale). There is no default:
        the scale must come from the dataset (``scene_camera.json``) or the user.
    intrinsics : CameraIntrinsics, optional
        When given, the image size must match.

    Returns
    -------
    (H, W) float32
        Depth in mm, 0 = invalid.
    """
    path = Path(path)
    _check_scale(depth_scale, str(path))
    raw = _read(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    return _as_depth_mm(raw, depth_scale, str(path), intrinsics)


def decode_depth(
    data: bytes, depth_scale: float, intrinsics: CameraIntrinsics | None = None, where: str = "depth"
) -> np.ndarray:
    """:func:`read_depth` of an encoded depth image in memory (16-bit PNG bytes); ``where`` names it in errors."""
    _check_scale(depth_scale, where)
    raw = _decode(data, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH, where)
    return _as_depth_mm(raw, depth_scale, where, intrinsics)


def write_depth(path: str | os.PathLike[str], depth_mm: np.ndarray, depth_scale: float, compression: int = 1) -> Path:
    """Write depth in mm as a 16-bit PNG with stored = round(depth_mm / depth_scale).

    Raises :class:`FrameError` when a value does not fit in uint16 at this scale.
    """
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.ndim != 2:
        raise FrameError(f"depth must be (H, W), got shape {depth.shape}")
    if depth_scale <= 0:
        raise FrameError(f"depth_scale must be > 0, got {depth_scale}")
    stored = np.rint(np.where(np.isfinite(depth), depth, 0) / depth_scale)
    if stored.max(initial=0) > 65535 or stored.min(initial=0) < 0:
        raise FrameError(
            f"{path}: depth up to {depth.max():.1f} mm does not fit in 16 bits at depth_scale {depth_scale}"
        )
    return atomic_write_bytes(path, encode_png(stored.astype(np.uint16), compression))
