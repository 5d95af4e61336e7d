"""Camera values must be numbers: ``fx: true`` is not 1, ``fx: "572.4"`` is not a cryptic numpy message."""

import json

import numpy as np
import pytest

from twinspect.core import CameraError, CameraIntrinsics, DataFormatError
from twinspect.io import read_camera_json, read_scene_camera

GOOD = {"fx": 572.4, "fy": 573.6, "cx": 325.3, "cy": 242.0, "width": 640, "height": 480, "depth_scale": 0.1}


@pytest.mark.parametrize("field, value, message", [
    ("fx", True, r"camera fx must be a number, got True \(bool\)"),
    ("fx", "572.4", r"camera fx must be a number, got '572.4' \(str\)"),
    ("fy", None, "camera fy must be a number, got None"),
    ("cx", [1], "camera cx must be a number"),
    ("width", True, "camera width must be a number"),
    ("height", "480", "camera height must be a number"),
    ("width", 10**9, "camera size must be at most 65535 px a side"),
    ("width", 640.5, "width/height must be integers"),
])
def test_camera_json_values(tmp_path, field, value, message):
    p = tmp_path / "camera.json"
    p.write_text(json.dumps({**GOOD, field: value}))
    with pytest.raises(DataFormatError, match=message) as info:
        read_camera_json(p)
    assert str(p) in str(info.value)


@pytest.mark.parametrize("K", [[True] * 9, ["572.4", 0, 320, 0, 572.4, 240, 0, 0, 1], [[1, 0], [2]], {"a": 1}])
def test_cam_K_must_be_numbers(tmp_path, K):
    p = tmp_path / "scene_camera.json"
    p.write_text(json.dumps({"0": {"cam_K": K, "depth_scale": 0.1}}))
    with pytest.raises(DataFormatError, match=r"scene_camera\.json: image 0 cam_K: camera matrix K must"):
        read_scene_camera(p, 640, 480)


def test_numpy_numbers_are_still_numbers():
    c = CameraIntrinsics(np.float32(500), np.float64(500), np.int64(320), 240, np.int32(640), np.int64(480))
    assert c.fx == 500.0 and c.width == 640 and type(c.width) is int
    with pytest.raises(CameraError):
        CameraIntrinsics(np.bool_(True), 1, 1, 1, 10, 10)
