"""Colour and depth images on disk (PNG/JPEG/TIFF via OpenCV; PNG via imagecodecs where installed, 1.6x faster).
Depth is converted to mm here, and only here.

Images are read as bytes and decoded from memory (``cv2.imdecode``): no path ever reaches a C library (OpenCV's
``imread`` crashes on some non-UTF-8 paths). A PNG's chunk structure (lengths, CRCs, the closing ``IEND``) and
its size are checked before decoding, so a truncated or corrupt file fails with one error naming it, and what
libpng/libjpeg print on stderr while decoding is captured into that error instead of appearing beside it.
"""

from __future__ import annotations

import os
import tempfile
import threading
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from twinspect.core.camera import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE_PX, CameraIntrinsics
from twinspect.core.errors import DataFormatError, FrameError
from twinspect.io.atomic import atomic_write_bytes

__all__ = ["read_rgb", "decode_rgb", "write_rgb", "read_depth", "decode_depth", "write_depth", "encode_png",
           "decode_image", "MAX_IMAGE_SIDE_PX", "MAX_IMAGE_PIXELS"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_STDERR_LOCK = threading.Lock()
_DECODER_ERRORS = ("libpng error", "Premature end of JPEG file", "Corrupt JPEG data")
"""What the decoders print on stderr when the data is broken (they may still return an image)."""


def _check_size(path: Path | str, width: int, height: int) -> None:
    if not (0 < width <= MAX_IMAGE_SIDE_PX and 0 < height <= MAX_IMAGE_SIDE_PX) or width * height > MAX_IMAGE_PIXELS:
        raise DataFormatError(f"{path}: image is {width}x{height} px; expected at most {MAX_IMAGE_SIDE_PX} px a side "
                              f"and {MAX_IMAGE_PIXELS} px in all")


def _check_png(path: Path | str, data: bytes) -> None:
    """Walk the PNG chunks: lengths inside the file, CRCs right, IHDR first, IEND last; check the size."""
    view = memoryview(data)
    pos, n = 8, len(data)
    while True:
        if pos + 12 > n:
            raise DataFormatError(f"{path}: truncated PNG: the file ends at byte {n} before its IEND chunk; "
                                  "expected a complete PNG file")
        length = int.from_bytes(view[pos:pos + 4], "big")
        kind = bytes(view[pos + 4:pos + 8])
        end = pos + 12 + length
        if pos == 8 and (kind != b"IHDR" or length < 8):
            raise DataFormatError(f"{path}: corrupt PNG: expected the IHDR chunk first, got {kind!r}")
        if end > n:
            raise DataFormatError(f"{path}: truncated PNG: chunk {kind.decode('latin-1')!r} at byte {pos} needs "
                                  f"{length} bytes, the file ends {n - pos - 8} bytes into it; expected a complete "
                                  "PNG file")
        if zlib.crc32(view[pos + 4:end - 4]) != int.from_bytes(view[end - 4:end], "big"):
            raise DataFormatError(f"{path}: corrupt PNG: chunk {kind.decode('latin-1')!r} at byte {pos} fails its "
                                  "CRC check")
        if pos == 8:
            _check_size(path, int.from_bytes(view[16:20], "big"), int.from_bytes(view[20:24], "big"))
        if kind == b"IEND":
            return
        pos = end


@contextmanager
def _captured_stderr() -> Iterator[list[bytes]]:
    """Collect what C code writes to file descriptor 2 meanwhile (libpng's ``libpng error: ...``)."""
    got: list[bytes] = []
    with _STDERR_LOCK, tempfile.TemporaryFile() as sink:
        try:
            saved = os.dup(2)
        except OSError:  # no stderr to redirect
            yield got
            return
        os.dup2(sink.fileno(), 2)
        try:
            yield got
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            got.append(sink.read())


def _decode(data: bytes, flags: int, where: Path | str, capture: bool = True, checked: bool = False) -> np.ndarray:
    """Decode encoded image bytes (``flags`` as for ``cv2.imread``); ``where`` names them in errors.

    ``capture=False`` decodes a PNG without redirecting stderr (which is process-wide and so serialises decoders
    running in threads): its chunk structure and CRCs are checked first (unless ``checked``: done already), so
    libpng has nothing left to complain about but a corrupt stream, which fails the decode. Other formats are
    always captured.
    """
    if not data:
        raise DataFormatError(f"{where}: image file is empty")
    png = data.startswith(_PNG_SIGNATURE)
    if png and not checked:
        _check_png(where, data)
    if png and not capture:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        if img is None:
            raise DataFormatError(f"{where}: not a readable image ({len(data)} bytes that OpenCV cannot decode)")
        return img
    img = None
    with _captured_stderr() as captured:
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        except cv2.error as exc:
            captured.append(str(exc).encode())
    text = b"".join(captured).decode("utf-8", "replace").strip()
    if img is None or any(w in text for w in _DECODER_ERRORS):
        detail = f" ({' '.join(text.split())[:200]})" if text else f" ({len(data)} bytes that OpenCV cannot decode)"
        raise DataFormatError(f"{where}: not a readable image{detail}")
    if text:  # harmless decoder warnings: pass them on
        os.write(2, (text + "\n").encode())
    return img


def _fast_png(data: bytes) -> np.ndarray | None:
    """A checked PNG (:func:`_check_png`) decoded by imagecodecs (libpng with libdeflate: 1.6x faster than
    OpenCV's on a VGA colour image), channels in RGB(A) order; None when imagecodecs is not installed or cannot
    decode it, and OpenCV then decodes it (and names what is wrong)."""
    try:
        import imagecodecs
    except ImportError:
        return None
    try:
        img = imagecodecs.png_decode(data)
    except Exception:  # noqa: BLE001 - any failure goes to OpenCV, whose error the user sees
        return None
    return img if isinstance(img, np.ndarray) and img.ndim in (2, 3) else None


def _load(data: bytes, flags: int, where: Path | str, capture: bool = True) -> tuple[np.ndarray, bool]:
    """Decode image bytes; the image and whether its channels are in RGB order (a fast PNG) or OpenCV's BGR."""
    png = data.startswith(_PNG_SIGNATURE)
    if png:
        _check_png(where, data)
        img = _fast_png(data)
        if img is not None:
            return img, True
    return _decode(data, flags, where, capture, checked=png), False


def _read_bytes(path: Path) -> bytes:
    if not path.is_file():
        raise DataFormatError(f"{path}: image file not found")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read the image file: {exc.strerror or exc}") from None


def decode_image(path: str | os.PathLike[str], flags: int) -> np.ndarray:
    """Read an image file's bytes and decode them with ``cv2.imdecode`` (``flags`` as for ``cv2.imread``).

    Raises
    ------
    DataFormatError
        Missing, empty, unreadable, truncated or corrupt file (naming it, with the decoder's own message), an
        image over :data:`MAX_IMAGE_SIDE_PX` / :data:`MAX_IMAGE_PIXELS`.
    """
    path = Path(path)
    return _decode(_read_bytes(path), flags, path)


def _as_rgb(img: np.ndarray, where: str, intrinsics: CameraIntrinsics | None, rgb_order: bool = False
            ) -> np.ndarray:
    """A decoded BGR(A) (OpenCV's; RGB(A) with ``rgb_order``) / gray / 16-bit colour image as (H, W, 3) uint8
    RGB, its size checked."""
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataFormatError(f"{where}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] not in (3, 4):
        raise DataFormatError(f"{where}: expected a colour image with 3 or 4 channels, got {img.shape[2]}")
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2RGB if rgb_order else cv2.COLOR_BGRA2RGB)
    elif not rgb_order:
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
    img, rgb_order = _load(_read_bytes(path), cv2.IMREAD_UNCHANGED, path)
    return _as_rgb(img, str(path), intrinsics, rgb_order)


def decode_rgb(data: bytes, intrinsics: CameraIntrinsics | None = None, where: str = "rgb") -> np.ndarray:
    """:func:`read_rgb` of an encoded image in memory (PNG, JPEG, TIFF bytes); ``where`` names it in errors."""
    img, rgb_order = _load(data, cv2.IMREAD_UNCHANGED, where, capture=False)
    return _as_rgb(img, where, intrinsics, rgb_order)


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


# a depth image whose median depth is nearer than this (mm) is in another unit than its scale says: no RGB-D camera
# measures a scene at a few centimetres (the nearest, close-range stereo ones, start at about 7 cm)
_NEAREST_MM = 20.0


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
    if raw.dtype != np.uint16 or float(depth_scale) * 65535.0 > float(np.finfo(np.float32).max):
        depth[~np.isfinite(depth)] = 0  # 16-bit units times a scale that fits in float32 are finite
    valid = depth[::4, ::4][depth[::4, ::4] > 0]  # every 16th pixel tells the unit
    if valid.size and (med := float(np.median(valid))) < _NEAREST_MM:
        raise DataFormatError(
            f"{where}: at depth_scale {float(depth_scale):g} mm per stored unit the depth reads "
            f"{float(valid.min()):.3g}-{float(valid.max()):.3g} mm (median {med:.3g} mm), nearer "
            f"than any depth camera measures; expected the scale of the file's unit (metres: 1000, as a float "
            f"image in metres needs); pass it (CLI --depth-scale, BOP depth_scale)")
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
    raw, _ = _load(_read_bytes(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH, path)
    return _as_depth_mm(raw, depth_scale, str(path), intrinsics)


def decode_depth(
    data: bytes, depth_scale: float, intrinsics: CameraIntrinsics | None = None, where: str = "depth"
) -> np.ndarray:
    """:func:`read_depth` of an encoded depth image in memory (16-bit PNG bytes); ``where`` names it in errors."""
    _check_scale(depth_scale, where)
    raw, _ = _load(data, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH, where, capture=False)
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
