import types

import numpy as np
import pytest

from twinspect.core import CameraIntrinsics, DetectionError, FrameError, RGBDFrame, TwinspectError
from twinspect.core.geometry import fit_plane
from twinspect.detect import Detection, Detector, PlaneDetector, create_detector, detect_on_plane


def box_iou(a, b) -> float:
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_factory(motor):
    det = create_detector("plane", motor)
    assert isinstance(det, PlaneDetector)
    assert isinstance(det, Detector)
    with pytest.raises(DetectionError, match="unknown detector spec"):
        create_detector("yolo", motor)
    with pytest.raises(DetectionError, match="needs a path"):
        create_detector("onnx:", motor)


def test_onnx_spec_with_missing_file_is_a_clear_error(motor):
    with pytest.raises(TwinspectError, match="motor.onnx"):
        create_detector("onnx:weights/motor.onnx", motor)


def test_detection_validates_its_box():
    d = Detection((1.0, 2, 30, 40), 0.5)
    assert d.bbox_xyxy == (1, 2, 30, 40) and d.mask is None
    with pytest.raises(DetectionError, match="x1 > x0"):
        Detection((10, 10, 5, 20), 0.5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finds_the_motor_among_distractors(motor, motor_scene, seed):
    sc = motor_scene(seed, noise=0.5, distractors=2)
    dets = PlaneDetector(motor).detect(sc.frame)
    assert len(dets) == 1, [d.bbox_xyxy for d in dets]
    d = dets[0]
    assert box_iou(d.bbox_xyxy, sc.box) >= 0.8
    assert 0.0 < d.score <= 1.0 and d.label == motor.name
    x0, y0, x1, y1 = d.bbox_xyxy
    assert d.mask.shape == sc.frame.depth_mm.shape and d.mask.sum() == (x1 - x0) * (y1 - y0)
    assert d.mask[y0:y1, x0:x1].all()


def test_table_only_gives_nothing(motor, motor_scene):
    sc = motor_scene(0, with_object=False, distractors=2)
    res = detect_on_plane(sc.frame, motor)
    assert res.detections == []
    assert res.plane is not None and res.plane.inlier_fraction > 0.8
    # the table normal, seen from the camera, points back at it
    n_table = sc.table_to_camera.R[:, 2]
    assert res.plane.normal @ n_table > 0.999


def test_fit_plane_known_plane(rng):
    xy = rng.uniform(-100, 100, (2000, 2))
    pts = np.c_[xy, 500 + 0.2 * xy[:, 0] + rng.normal(0, 0.3, 2000)]
    plane = fit_plane(pts, 2.0)
    n = np.array([-0.2, 0.0, 1.0]) / np.linalg.norm([-0.2, 0.0, 1.0])
    assert abs(abs(plane.normal @ n) - 1) < 1e-4
    assert plane.d_mm > 0  # towards the camera (the origin)
    assert np.abs(plane.signed_distance(pts)).mean() < 0.5
    assert fit_plane(pts[:5]) is None


def test_bad_frames(motor, small_camera):
    det = PlaneDetector(motor)
    h, w = small_camera.shape
    with pytest.raises(FrameError, match="no valid pixel"):
        det.detect(RGBDFrame(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32), small_camera))
    depth = np.full((h, w), 500.0, np.float32)
    depth[3, 4] = np.nan
    with pytest.raises(FrameError, match="NaN"):
        RGBDFrame(np.zeros((h, w, 3), np.uint8), depth, small_camera)
    # frames that bypassed RGBDFrame's checks are caught by the detector too
    with pytest.raises(FrameError, match="NaN"):
        det.detect(types.SimpleNamespace(depth_mm=depth, intrinsics=small_camera))
    other = CameraIntrinsics(80, 80, 40, 30, 80, 60)
    with pytest.raises(FrameError, match="camera is 80x60"):
        det.detect(types.SimpleNamespace(depth_mm=np.full((h, w), 500.0, np.float32), intrinsics=other))


def test_a_part_cut_in_pieces_by_dropouts_is_found_whole(motor, motor_scene):
    """A real sensor's shadows cut an object into separate blobs: the detector also tries the nearby pieces
    together and prefers the whole."""
    sc = motor_scene(0, noise=0.5)
    depth = sc.frame.depth_mm.copy()
    x0, y0, x1, y1 = sc.box
    cut = (x0 + x1) // 2
    depth[:, cut - 1:cut + 2] = 0.0  # a 3 px dropout column through the middle of the part
    frame = RGBDFrame(sc.frame.rgb, depth, sc.frame.intrinsics)
    dets = PlaneDetector(motor).detect(frame)
    assert dets, "nothing found"
    assert box_iou(dets[0].bbox_xyxy, sc.box) >= 0.8, (dets[0].bbox_xyxy, sc.box)

