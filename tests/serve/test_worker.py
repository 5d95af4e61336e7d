"""A worker's job: bad images are a 4xx, a pipeline that fails answers unknown verdicts (never a 500)."""

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.io.images import encode_png
from twinspect.serve.worker import Job, image_links, run_job

PARTS = ((0, "base_plate", "plate"), (1, "coil_00", "coil_A"))
INTR = CameraIntrinsics(fx=572.4, fy=573.6, cx=319.5, cy=239.5, width=640, height=480)


class _Failing:
    def inspect(self, frame, initial_pose=None, pose_source="external"):
        raise RuntimeError("renderer lost its context")


def _job(rgb, depth):
    return Job("f1", rgb, depth, 0.1, extra={"id": "f1"})


def test_failing_pipeline_answers_unknown(station_data):
    v = station_data["views"][0]
    out = run_job(_Failing(), PARTS, INTR, _job(v["rgb"], v["depth"]))
    assert out.status == 200 and out.record["banner"] == "CANNOT TELL"
    assert [x["verdict"] for x in out.record["verdicts"]] == ["unknown", "unknown"]
    assert "the pipeline failed on this frame: RuntimeError: renderer lost its context" in out.record["reason"]
    assert out.record["verdicts"][0]["evidence"]["reason"] == out.record["reason"]
    assert image_links(out.result, "png") == {"rgb": "rgb.png", "overlay": "overlay.png"}


def test_bad_images_are_4xx(station_data):
    v = station_data["views"][0]
    out = run_job(_Failing(), PARTS, INTR, _job(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10, v["depth"]))
    assert out.status == 400 and out.record is None and "rgb: corrupt PNG: expected the IHDR chunk first" in out.message
    small = encode_png(np.zeros((100, 120), np.uint16))
    out = run_job(_Failing(), PARTS, INTR, _job(v["rgb"], small))
    assert out.status == 422 and "depth: depth image is 120x100 px but the camera is 640x480" in out.message


class _DepthOnly:
    """A pipeline that never reads the colour image (as the pose stages do not)."""

    def inspect(self, frame, initial_pose=None, pose_source="external"):
        from twinspect.serve.worker import unknown_result

        assert frame.depth_mm.shape == (480, 640)
        return unknown_result(PARTS, "depth only")


def test_colour_decoded_beside_the_pipeline(station_data):
    """With a thread pool the colour image is decoded while the pipeline starts on the depth; a colour image that
    does not decode is still the upload's 4xx, even when the pipeline never read it."""
    from concurrent.futures import ThreadPoolExecutor

    v = station_data["views"][0]
    with ThreadPoolExecutor(1) as pool:
        out = run_job(_DepthOnly(), PARTS, INTR, _job(v["rgb"], v["depth"]), pool)
        assert out.status == 200 and out.frame.rgb.shape == (480, 640, 3) and out.decode_color_ms > 0
        out = run_job(_DepthOnly(), PARTS, INTR, _job(encode_png(np.zeros((100, 120, 3), np.uint8)), v["depth"]), pool)
        assert out.status == 422 and "rgb: colour image is 120x100 px but the camera is 640x480" in out.message
        out = run_job(_Failing(), PARTS, INTR, _job(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10, v["depth"]), pool)
        assert out.status == 400 and "rgb: corrupt PNG" in out.message
