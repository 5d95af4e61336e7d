"""The ONNX detector backend and its numpy pre/post-processing (no torch anywhere)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from twinspect.core import CameraIntrinsics, ConfigError, DetectionError, RGBDFrame
from twinspect.detect import create_detector
from twinspect.detect.yolo_decode import Letterbox, box_iou, decode_yolov8, letterbox, nms


# ----------------------------------------------------------------------------------------------- letterbox
@pytest.mark.parametrize("shape", [(480, 640), (640, 480), (100, 100), (37, 211), (300, 64)])
def test_letterbox_shape_and_round_trip(shape, rng):
    img = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
    out, lb = letterbox(img, 320)
    assert out.shape == (320, 320, 3) and out.dtype == np.uint8
    nw, nh = round(lb.scale_x * shape[1]), round(lb.scale_y * shape[0])
    assert max(nw, nh) == 320 and lb.pad_x == (320 - nw) // 2 and lb.pad_y == (320 - nh) // 2
    if lb.pad_y:  # padding is the ultralytics grey
        assert np.all(out[: lb.pad_y] == 114)
    boxes = np.array([[0, 0, shape[1], shape[0]], [3.25, 7.5, 20.0, 30.75]])
    np.testing.assert_allclose(lb.to_original(lb.to_input(boxes)), boxes, atol=1e-9)
    np.testing.assert_allclose(lb.to_input(boxes)[0], [lb.pad_x, lb.pad_y, lb.pad_x + nw, lb.pad_y + nh], atol=1e-9)


def test_letterbox_inverse_is_exact_on_pixels():
    """A white rectangle with even edges in a 640x480 image is found at the same pixels after the mapping."""
    img = np.zeros((480, 640, 3), np.uint8)
    img[100:260, 220:500] = 255  # box (220, 100, 500, 260), end exclusive
    out, lb = letterbox(img, 320)
    assert (lb.scale_x, lb.scale_y, lb.pad_x, lb.pad_y) == (0.5, 0.5, 0, 40)
    ys, xs = np.nonzero(out[..., 0] == 255)
    found = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], float)
    np.testing.assert_array_equal(lb.to_original(found), [[220, 100, 500, 260]])


def test_letterbox_clips_boxes_to_the_image():
    lb = Letterbox(0.5, 0.5, 0, 40, 640, 480)
    np.testing.assert_array_equal(lb.to_original([[-10, 0, 400, 400]]), [[0, 0, 640, 480]])


def test_letterbox_rejects_bad_input():
    with pytest.raises(DetectionError, match=r"\(H, W, 3\)"):
        letterbox(np.zeros((10, 10), np.uint8), 32)
    with pytest.raises(DetectionError, match="positive integer"):
        letterbox(np.zeros((10, 10, 3), np.uint8), 0)


# ----------------------------------------------------------------------------------------------- decode + NMS
def _head(boxes_cxcywh, scores) -> np.ndarray:
    """A YOLOv8 head output (1, 4 + nc, N) from (N, 4) cx, cy, w, h and (N, nc) scores."""
    return np.concatenate([np.asarray(boxes_cxcywh, np.float32).T, np.asarray(scores, np.float32).T])[None]


def test_decode_known_boxes():
    out = _head([[50, 40, 20, 10], [100, 100, 40, 40], [10, 10, 4, 4]], [[0.9, 0.1], [0.2, 0.7], [0.1, 0.05]])
    assert out.shape == (1, 6, 3)
    boxes, scores, classes = decode_yolov8(out, conf_threshold=0.25)
    np.testing.assert_allclose(boxes, [[40, 35, 60, 45], [80, 80, 120, 120]])
    np.testing.assert_allclose(scores, [0.9, 0.7], rtol=1e-6)
    np.testing.assert_array_equal(classes, [0, 1])
    b1, s1, c1 = decode_yolov8(out[0], conf_threshold=0.15, class_id=1)  # (4 + nc, N) accepted too
    np.testing.assert_allclose(s1, [0.7], rtol=1e-6)
    np.testing.assert_array_equal(c1, [1])


def test_decode_rejects_bad_shapes():
    with pytest.raises(DetectionError, match=r"\(1, 4 \+ nc, N\)"):
        decode_yolov8(np.zeros((1, 4, 10)))
    with pytest.raises(DetectionError, match=r"\(1, 4 \+ nc, N\)"):
        decode_yolov8(np.zeros((2, 5, 10)))
    with pytest.raises(DetectionError, match="class_id"):
        decode_yolov8(np.zeros((1, 5, 3)), class_id=1)


def test_box_iou_known_values():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 0, 0]])
    np.testing.assert_allclose(box_iou(a, b), [[1.0, 50 / 150, 0.0, 0.0]])


def test_nms_keeps_the_best_of_each_cluster():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 9.5], [51, 50, 61, 60]], float)
    scores = np.array([0.8, 0.9, 0.3, 0.85, 0.6])
    keep = nms(boxes, scores, iou_threshold=0.5)
    np.testing.assert_array_equal(keep, [1, 4])  # best first; the other two of each cluster suppressed
    np.testing.assert_array_equal(nms(boxes, scores, iou_threshold=0.99), [1, 3, 0, 4, 2])
    np.testing.assert_array_equal(nms(boxes, scores, 0.5, max_detections=1), [1])
    assert nms(np.zeros((0, 4)), np.zeros(0)).shape == (0,)


def test_nms_per_class():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10]], float)
    np.testing.assert_array_equal(nms(boxes, [0.9, 0.8], 0.5, classes=[0, 1]), [0, 1])
    np.testing.assert_array_equal(nms(boxes, [0.9, 0.8], 0.5, classes=[1, 1]), [0])


# ----------------------------------------------------------------------------------------------- OnnxDetector
onnx = pytest.importorskip("onnx", reason="building test ONNX models needs the 'onnx' package (extra 'train')")


def _constant_yolo(path, imgsz: int, head: np.ndarray, input_hw: tuple[int, int] | None = None):
    """An ONNX model taking (1, 3, H, W) images and returning ``head`` (plus 0 x the input mean)."""
    from onnx import TensorProto, helper, numpy_helper

    h, w = input_hw or (imgsz, imgsz)
    const = numpy_helper.from_array(head.astype(np.float32), "head")
    zero = numpy_helper.from_array(np.zeros((), np.float32), "zero")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["head", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes, "constant_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(head.shape))],
        initializer=[const, zero],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def _detector_json(folder, imgsz: int, names=("motor",), model="detector.onnx", **extra):
    doc = {"format": "twinspect-detector", "format_version": 1, "model": model, "output_format": "yolov8",
           "class_names": list(names), "imgsz": imgsz, **extra}
    (folder / "detector.json").write_text(json.dumps(doc))


@pytest.fixture
def constant_detector(tmp_path):
    """A 64 px detector whose network always sees two overlapping boxes and one far box (input coordinates)."""
    head = _head([[32, 32, 16, 8], [33, 32, 16, 8], [8, 8, 4, 4], [50, 50, 2, 2]], [[0.9], [0.6], [0.5], [0.1]])
    _constant_yolo(tmp_path / "detector.onnx", 64, head)
    _detector_json(tmp_path, 64)
    return tmp_path / "detector.onnx"


def test_detector_maps_boxes_back_to_the_image(constant_detector):
    from twinspect.detect.onnx import OnnxDetector

    det = OnnxDetector(constant_detector)
    assert det.imgsz == 64 and det.class_names == ("motor",)
    rgb = np.zeros((96, 128, 3), np.uint8)  # scale 0.5, pad y = 8
    depth = np.ones((96, 128), np.float32)
    frame = RGBDFrame(rgb, depth, CameraIntrinsics(100, 100, 63.5, 47.5, 128, 96))
    dets = det.detect(frame)
    # (24, 28, 40, 36) in input pixels -> (48, 40, 80, 56); (6, 6, 10, 10) -> (12, -4 -> 0, 20, 4)
    assert [d.bbox_xyxy for d in dets] == [(48, 40, 80, 56), (12, 0, 20, 4)]
    np.testing.assert_allclose([d.score for d in dets], [0.9, 0.5], rtol=1e-6)
    assert all(d.label == "motor" for d in dets)
    for d in dets:
        x0, y0, x1, y1 = d.bbox_xyxy
        assert d.mask.shape == (96, 128) and d.mask.sum() == (x1 - x0) * (y1 - y0) and d.mask[y0:y1, x0:x1].all()
    pred = det.predict(rgb)
    np.testing.assert_allclose(pred.boxes_xyxy, [[48, 40, 80, 56], [12, 0, 20, 4]], atol=1e-4)
    assert pred.inference_ms > 0 and pred.preprocess_ms > 0


def test_factory_builds_the_onnx_backend(constant_detector, cube):
    from twinspect.detect.onnx import OnnxDetector, OnnxDetectorConfig

    det = create_detector(f"onnx:{constant_detector}", cube, config=OnnxDetectorConfig(conf_threshold=0.55))
    assert isinstance(det, OnnxDetector) and det.model is cube
    assert len(det.detect_image(np.zeros((64, 64, 3), np.uint8))) == 1


def test_a_multi_class_detector_keeps_the_models_class(tmp_path, cube):
    from dataclasses import replace

    from twinspect.detect.onnx import OnnxDetector

    # one box per class, both confident: the model's class alone survives
    _constant_yolo(tmp_path / "detector.onnx", 64, _head([[16, 16, 8, 8], [48, 48, 8, 8]], [[0.9, 0.0], [0.0, 0.8]]))
    _detector_json(tmp_path, 64, names=("ape", "can"))
    image = np.zeros((64, 64, 3), np.uint8)
    assert [d.label for d in OnnxDetector(tmp_path / "detector.onnx").detect_image(image)] == ["ape", "can"]
    can = OnnxDetector(tmp_path / "detector.onnx", replace(cube, name="can"))
    assert [(d.label, d.bbox_xyxy) for d in can.detect_image(image)] == [("can", (44, 44, 52, 52))]
    with pytest.raises(DetectionError, match=r"knows the classes \['ape', 'can'\], not the model 'duck'"):
        OnnxDetector(tmp_path / "detector.onnx", replace(cube, name="duck"))


def test_missing_onnx_file(tmp_path):
    from twinspect.detect.onnx import OnnxDetector

    with pytest.raises(DetectionError, match=r"nothere\.onnx: ONNX model file not found"):
        OnnxDetector(tmp_path / "nothere.onnx")


def test_corrupt_onnx_file(tmp_path):
    from twinspect.detect.onnx import OnnxDetector

    (tmp_path / "detector.onnx").write_bytes(b"\x08\x07 this is not a protobuf" * 10)
    _detector_json(tmp_path, 64)
    with pytest.raises(DetectionError, match=r"detector\.onnx: not a loadable ONNX model"):
        OnnxDetector(tmp_path / "detector.onnx")


def test_input_size_differs_from_detector_json(tmp_path):
    from twinspect.detect.onnx import OnnxDetector

    _constant_yolo(tmp_path / "detector.onnx", 64, _head([[1, 1, 1, 1]], [[0.5]]))
    _detector_json(tmp_path, 96)
    with pytest.raises(DetectionError, match=r"input is 64x64 px but .*detector\.json says imgsz 96"):
        OnnxDetector(tmp_path / "detector.onnx")


def test_output_rows_differ_from_class_count(tmp_path):
    from twinspect.detect.onnx import OnnxDetector

    _constant_yolo(tmp_path / "detector.onnx", 64, _head([[1, 1, 1, 1]], [[0.5]]))
    _detector_json(tmp_path, 64, names=("a", "b"))
    with pytest.raises(DetectionError, match=r"output must be \(1, 6, N\) for 2 classes"):
        OnnxDetector(tmp_path / "detector.onnx")


def test_non_square_input_is_rejected(tmp_path):
    from twinspect.detect.onnx import OnnxDetector

    _constant_yolo(tmp_path / "detector.onnx", 64, _head([[1, 1, 1, 1]], [[0.5]]), input_hw=(64, 96))
    _detector_json(tmp_path, 64)
    with pytest.raises(DetectionError, match="input is 64x96 px"):
        OnnxDetector(tmp_path / "detector.onnx")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, r"detector\.json: detector description not found"),
        ("{not json", "not valid JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"model": "detector.onnx", "class_names": ["m"]}', "missing the field 'imgsz'"),
        ('{"model": "detector.onnx", "class_names": [], "imgsz": 64}', "'class_names' must be a non-empty list"),
        ('{"model": "detector.onnx", "class_names": ["m"], "imgsz": 70}', "'imgsz' must be a positive multiple of 32"),
        ('{"model": "detector.onnx", "class_names": ["m"], "imgsz": 64, "output_format": "detr"}', "output_format"),
        ('{"model": "other.onnx", "class_names": ["m"], "imgsz": 64}', "describes the model 'other.onnx'"),
        ('{"format": "x", "model": "detector.onnx", "class_names": ["m"], "imgsz": 64}', "'format' must be"),
    ],
)
def test_bad_detector_json(tmp_path, content, message):
    from twinspect.detect.onnx import OnnxDetector

    _constant_yolo(tmp_path / "detector.onnx", 64, _head([[1, 1, 1, 1]], [[0.5]]))
    if content is not None:
        (tmp_path / "detector.json").write_text(content)
    with pytest.raises(DetectionError, match=message):
        OnnxDetector(tmp_path / "detector.onnx")


def test_config_validation():
    from twinspect.detect.onnx import OnnxDetectorConfig

    with pytest.raises(ConfigError, match="conf_threshold"):
        OnnxDetectorConfig(conf_threshold=1.5)
    with pytest.raises(ConfigError, match="max_detections"):
        OnnxDetectorConfig(max_detections=0)


def test_predict_rejects_bad_images(constant_detector):
    from twinspect.detect.onnx import OnnxDetector

    det = OnnxDetector(constant_detector)
    with pytest.raises(DetectionError, match="uint8 RGB"):
        det.predict(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(DetectionError, match="RGBDFrame"):
        det.detect(np.zeros((10, 10, 3), np.uint8))


def test_inference_path_does_not_import_torch(constant_detector):
    code = (
        "import sys, numpy as np\n"
        "from twinspect.detect.onnx import OnnxDetector\n"
        f"OnnxDetector({str(constant_detector)!r}).detect_image(np.zeros((48, 64, 3), np.uint8))\n"
        "import twinspect.bench.detect, twinspect.train\n"
        "bad = [m for m in ('torch', 'ultralytics', 'torchvision') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
