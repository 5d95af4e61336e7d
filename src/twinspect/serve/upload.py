"""Reading ``POST /inspect``: a multipart form with the frame's images and its optional fields, checked here.

Fields: ``rgb`` and ``depth`` (files: the colour image and the 16-bit depth PNG, as ``twinspect inspect`` reads
them), ``depth_scale`` (mm per depth unit; default: the camera file's), ``pose`` (JSON of an initial
model-to-camera pose, any layout :func:`twinspect.pose.pose_file.parse_poses` reads), ``scene`` and
``world_to_camera`` (JSON ``{"R": [9], "t_mm": [3]}`` or BOP ``cam_R_w2c`` / ``cam_t_w2c``: the waypoints of one
scene are inspected as :meth:`~twinspect.inspect.Inspector.inspect_views` does), ``frame_id`` (the client's id:
a resend of a stored id is answered from the store). Every problem is a :class:`~twinspect.serve.errors.BadRequest`
with one line saying what was expected and what came; the images themselves are decoded by the worker.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass
from typing import Any

from twinspect.core.errors import TwinspectError
from twinspect.core.pose import Pose
from twinspect.serve.errors import BadRequest
from twinspect.serve.settings import ServiceInfo

__all__ = ["Upload", "read_upload", "parse_form", "check_id", "MAX_UPLOAD_BYTES", "MAX_PARTS"]

MAX_UPLOAD_BYTES = 64 * 1024 * 1024
MAX_PARTS = 40  # files and fields of one form
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_PNG = b"\x89PNG\r\n\x1a\n"
_MAGIC = ((_PNG, "png"), (b"\xff\xd8\xff", "jpg"), (b"II*\x00", "tif"), (b"MM\x00*", "tif"), (b"BM", "bmp"))
# PNG colour types: 0 gray, 2 RGB, 3 palette, 4 gray + alpha, 6 RGBA
_PNG_TYPES = {0: "gray", 2: "RGB", 3: "palette", 4: "gray+alpha", 6: "RGBA"}


@dataclass(frozen=True)
class Upload:
    """A checked upload (the images still encoded)."""

    rgb: bytes
    depth: bytes
    rgb_ext: str
    depth_scale: float
    frame_id: str | None
    pose: Pose | None
    scene: str | None
    world_to_camera: Pose | None


def check_id(value: str, what: str) -> str:
    """``value`` as a frame or scene id: 1-128 of ``A-Z a-z 0-9 . _ -``, not starting with ``.``, ``_`` or ``-``."""
    if not _ID.match(value):
        raise BadRequest(f"{what} must be 1-128 characters of A-Z, a-z, 0-9, '.', '_', '-' (starting with a letter "
                         f"or digit), got {value[:60]!r}")
    return value


def _image_kind(data: bytes, field: str) -> str:
    for magic, kind in _MAGIC:
        if data.startswith(magic):
            return kind
    head = data[:8]
    raise BadRequest(f"{field}: not an image (expected PNG, JPEG, TIFF or BMP data, got {len(data)} bytes "
                     f"starting {head!r})", 415)


def _png_header(data: bytes, field: str) -> tuple[int, int, int, int]:
    """Width, height, bit depth and colour type from a PNG's IHDR chunk."""
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise BadRequest(f"{field}: a PNG must start with its IHDR chunk ({len(data)} bytes given)")
    w, h, bits, ctype = struct.unpack(">IIBB", data[16:26])
    return w, h, bits, ctype


def _check_images(rgb: bytes, depth: bytes, info: ServiceInfo) -> str:
    """Fail fast on what the PNG headers already tell (size, channels); the worker's decoder has the last word."""
    rgb_kind, depth_kind = _image_kind(rgb, "rgb"), _image_kind(depth, "depth")
    camera = f"the camera is {info.width}x{info.height}"
    if rgb_kind == "png":
        w, h, _, _ = _png_header(rgb, "rgb")
        if (w, h) != (info.width, info.height):
            raise BadRequest(f"rgb: colour image is {w}x{h} px but {camera}", 422)
    if depth_kind == "png":
        w, h, bits, ctype = _png_header(depth, "depth")
        if ctype != 0 or bits != 16:
            raise BadRequest(f"depth: expected a one-channel 16-bit PNG, got {bits}-bit "
                             f"{_PNG_TYPES.get(ctype, f'colour type {ctype}')}", 422)
        if (w, h) != (info.width, info.height):
            raise BadRequest(f"depth: depth image is {w}x{h} px but {camera}", 422)
    return rgb_kind


def _json_field(value: Any, field: str) -> Any:
    text = value if isinstance(value, str) else value.decode("utf-8", "replace")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise BadRequest(f"{field}: not valid JSON ({exc})", 422) from None


def parse_pose(value: Any, field: str) -> Pose:
    """The one pose in a JSON field (``pose``: any layout of ``parse_poses``; ``world_to_camera`` also BOP's
    ``cam_R_w2c`` / ``cam_t_w2c``)."""
    from twinspect.pose.pose_file import parse_poses

    data = _json_field(value, field)
    if isinstance(data, dict) and "cam_R_w2c" in data:
        data = {"R": data.get("cam_R_w2c"), "t_mm": data.get("cam_t_w2c")}
    try:
        poses = parse_poses(data, field)
    except TwinspectError as exc:
        raise BadRequest(str(exc), 422) from None
    if len(poses) != 1:
        raise BadRequest(f"{field}: expected one pose, got {len(poses)}", 422)
    return poses[0]


def _depth_scale(value: Any, info: ServiceInfo) -> float:
    if value is None or value == "":
        if info.depth_scale is None:
            raise BadRequest("unknown depth scale: the camera file has no depth_scale; send the form field "
                             "depth_scale (mm per depth unit)", 422)
        return info.depth_scale
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise BadRequest(f"depth_scale must be a number of mm per depth unit, got {str(value)[:40]!r}", 422) from None
    if not math.isfinite(scale) or scale <= 0:
        raise BadRequest(f"depth_scale must be a positive number of mm per depth unit, got {scale}", 422)
    return scale


@dataclass(frozen=True)
class _Part:
    """One part of the form: a file (with its filename) or a text field (``filename`` None)."""

    data: bytes
    filename: str | None


async def _body(request: Any) -> bytes:
    """The request body, refused (413) as soon as it passes :data:`MAX_UPLOAD_BYTES`, with or without a length."""
    chunks, n = [], 0
    async for chunk in request.stream():
        n += len(chunk)
        if n > MAX_UPLOAD_BYTES:
            raise BadRequest(f"upload of more than {MAX_UPLOAD_BYTES} bytes is over the limit", 413)
        chunks.append(chunk)
    return b"".join(chunks)


def parse_form(body: bytes, content_type: str) -> dict[str, _Part]:
    """The parts of a ``multipart/form-data`` body by field name (a repeated name: the last part).

    python-multipart's parser over the whole body in one write: a VGA frame's 0.7 MB parse in 0.3-0.4 ms, where
    Starlette's form (chunk by chunk, each file through a spooled temporary file) takes 2-6 ms on a 2-core machine.
    At most :data:`MAX_PARTS` parts; a malformed form is a :class:`BadRequest`.
    """
    from python_multipart.exceptions import MultipartParseError
    from python_multipart.multipart import MultipartParser, MultipartState, parse_options_header

    boundary = parse_options_header(content_type)[1].get(b"boundary")
    if not boundary:
        raise BadRequest("malformed multipart form: the content type names no boundary")
    parts: dict[str, _Part] = {}
    count = 0
    header: list[bytes] = [b"", b""]
    disposition: list[bytes] = [b""]
    data: list[bytes] = []

    def on_part_begin() -> None:
        disposition[0] = b""
        data.clear()

    def on_header_field(b: bytes, start: int, end: int) -> None:
        header[0] += b[start:end]

    def on_header_value(b: bytes, start: int, end: int) -> None:
        header[1] += b[start:end]

    def on_header_end() -> None:
        if header[0].lower() == b"content-disposition":
            disposition[0] = header[1]
        header[0] = header[1] = b""

    def on_part_data(b: bytes, start: int, end: int) -> None:
        data.append(b[start:end])

    def on_part_end() -> None:
        nonlocal count
        count += 1
        if count > MAX_PARTS:
            raise BadRequest(f"malformed multipart form: more than {MAX_PARTS} parts")
        options = parse_options_header(disposition[0])[1]
        name = options.get(b"name")
        if name is None:
            raise BadRequest("malformed multipart form: a part has no name in its Content-Disposition")
        filename = options.get(b"filename")
        parts[name.decode("utf-8", "replace")] = _Part(
            b"".join(data), None if filename is None else filename.decode("utf-8", "replace"))

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_part_data": on_part_data, "on_part_end": on_part_end})
    try:
        parser.write(body)
        parser.finalize()
    except MultipartParseError as exc:
        raise BadRequest(f"malformed multipart form: {exc}") from None
    if parser.state != MultipartState.END:
        raise BadRequest(f"malformed multipart form: the body ({len(body)} bytes) ends before its closing boundary")
    return parts


def _file(form: dict[str, _Part], field: str, what: str) -> bytes:
    part = form.get(field)
    if part is None:
        raise BadRequest(f"missing the file field '{field}' ({what})")
    if part.filename is None:
        raise BadRequest(f"'{field}' must be a file upload ({what}), got a text field of {len(part.data)} bytes")
    if not part.data:
        raise BadRequest(f"{field}: the uploaded file is empty ({what})")
    return part.data


def _text(form: dict[str, _Part], field: str) -> str | None:
    part = form.get(field)
    return None if part is None else part.data.decode("utf-8", "replace")


async def read_upload(request: Any, info: ServiceInfo) -> Upload:
    """Parse and check the form of ``POST /inspect`` (a Starlette request)."""
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise BadRequest(f"POST /inspect expects multipart/form-data with the files rgb and depth, got "
                         f"{ctype or 'no content type'!r}", 415)
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > MAX_UPLOAD_BYTES:
        raise BadRequest(f"upload of {int(length)} bytes is over the limit of {MAX_UPLOAD_BYTES} bytes", 413)
    form = parse_form(await _body(request), ctype)
    rgb = _file(form, "rgb", "the colour image")
    depth = _file(form, "depth", "the 16-bit depth PNG")
    rgb_ext = _check_images(rgb, depth, info)
    frame_id, scene = _text(form, "frame_id"), _text(form, "scene")
    pose, w2c = _text(form, "pose"), _text(form, "world_to_camera")
    return Upload(
        rgb, depth, rgb_ext, _depth_scale(_text(form, "depth_scale"), info),
        None if not frame_id else check_id(frame_id, "frame_id"),
        None if not pose else parse_pose(pose, "pose"),
        None if not scene else check_id(scene, "scene"),
        None if not w2c else parse_pose(w2c, "world_to_camera"))
