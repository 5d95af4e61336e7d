"""Image reading: bytes decoded in memory (no path reaches OpenCV), PNG structure and size checked first,
decoder messages inside the error instead of beside it."""

import os
import struct
import zlib

import cv2
import numpy as np
import pytest

from twinspect.core import DataFormatError
from twinspect.io import read_depth, read_rgb, write_depth, write_rgb


@pytest.fixture
def png(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    return write_rgb(tmp_path / "a.png", rgb), rgb


def test_non_utf8_path_reads(tmp_path, png):
    """The path with an undecodable byte used to crash OpenCV's imread (segfault); now it is read as bytes."""
    path, rgb = png
    odd = os.path.join(os.fsencode(tmp_path), b"bad\xff.png")
    os.rename(path, odd)
    np.testing.assert_array_equal(read_rgb(os.fsdecode(odd)), rgb)
    with pytest.raises(DataFormatError, match="image file not found"):
        read_rgb(os.fsdecode(odd + b"x"))


def test_truncated_png_is_one_error_without_libpng_output(tmp_path, png, capfd):
    path, _ = png
    data = path.read_bytes()
    for n, what in ((len(data) // 2, "truncated PNG"), (len(data) - 12, "truncated PNG"), (40, "truncated PNG")):
        cut = tmp_path / f"cut{n}.png"
        cut.write_bytes(data[:n])
        with pytest.raises(DataFormatError, match=what) as info:
            read_rgb(cut)
        assert str(cut) in str(info.value)
    assert "libpng" not in capfd.readouterr().err


def test_corrupt_png_crc_and_decoder_message_captured(tmp_path, png, capfd):
    path, _ = png
    data = bytearray(path.read_bytes())
    data[60] ^= 0xFF  # inside the first IDAT chunk: its CRC no longer matches
    bad = tmp_path / "crc.png"
    bad.write_bytes(bytes(data))
    with pytest.raises(DataFormatError, match="fails its CRC check"):
        read_rgb(bad)
    # valid chunk CRCs around garbage deflate data: only libpng can tell, and its message goes into the error
    ihdr = data[8:33]
    junk = b"\x78\x9c" + bytes(range(256)) * 4
    idat = struct.pack(">I", len(junk)) + b"IDAT" + junk + struct.pack(">I", zlib.crc32(b"IDAT" + junk))
    iend = struct.pack(">I", 0) + b"IEND" + struct.pack(">I", zlib.crc32(b"IEND"))
    crafted = tmp_path / "junk.png"
    crafted.write_bytes(bytes(data[:8]) + bytes(ihdr) + idat + iend)
    with pytest.raises(DataFormatError, match=r"junk\.png: not a readable image"):
        read_rgb(crafted)
    assert "libpng" not in capfd.readouterr().err


def test_empty_huge_and_truncated_jpeg(tmp_path, capfd):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(DataFormatError, match="image file is empty"):
        read_rgb(empty)
    # a PNG header declaring an image 1e9 px high
    ihdr = struct.pack(">IIBBBBB", 640, 10**9, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    iend = struct.pack(">I", 0) + b"IEND" + struct.pack(">I", zlib.crc32(b"IEND"))
    tall = tmp_path / "tall.png"
    tall.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + iend)
    with pytest.raises(DataFormatError, match=r"tall\.png: image is 640x1000000000 px; expected at most 65535"):
        read_rgb(tall)
    ok, buf = cv2.imencode(".jpg", np.full((64, 64, 3), 128, np.uint8))
    jpg = tmp_path / "cut.jpg"
    jpg.write_bytes(buf.tobytes()[: len(buf) // 2])
    with pytest.raises(DataFormatError, match=r"cut\.jpg: not a readable image"):
        read_rgb(jpg)
    assert capfd.readouterr().err == ""


def test_depth_round_trip_through_bytes(tmp_path):
    d = np.random.default_rng(1).uniform(300, 900, (48, 64)).astype(np.float32)
    p = write_depth(tmp_path / "d.png", d, 0.1)
    np.testing.assert_allclose(read_depth(p, 0.1), d, atol=0.051)


def test_a_depth_image_in_another_unit_than_its_scale_says(tmp_path):
    """A float depth image in metres (ROS, Open3D) read at 1 mm per unit would put the scene a millimetre from
    the camera: a clear error naming the unit and the scale to pass, not a pose failure far downstream; with
    the scale of its unit it reads in mm."""
    depth_m = np.full((48, 64), 0.95, np.float32)
    depth_m[:, :8] = 0.0
    cv2.imwrite(str(tmp_path / "d.tiff"), depth_m)
    with pytest.raises(DataFormatError, match=r"d.tiff: .*median 0.95 mm.*metres: 1000.*--depth-scale"):
        read_depth(tmp_path / "d.tiff", 1.0)
    mm = read_depth(tmp_path / "d.tiff", 1000.0)
    assert mm.dtype == np.float32 and float(mm.max()) == pytest.approx(950.0) and float(mm.min()) == 0.0
