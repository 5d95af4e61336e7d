"""Training (tiny, slow-marked), its configuration, and the detector benchmark's metrics."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from twinspect.bench.detect import average_precision, match_detections
from twinspect.core import BackendUnavailableError, TwinspectError
from twinspect.train import TrainConfig

HAS_TRAIN = all(importlib.util.find_spec(m) is not None for m in ("torch", "torchvision", "ultralytics", "onnx"))


# ----------------------------------------------------------------------------------------------- metrics
def test_average_precision_known_values():
    assert average_precision([0.9, 0.8], [True, True], 2) == pytest.approx(1.0)
    assert average_precision([0.9, 0.8], [True, False], 2) == pytest.approx(0.5)
    # a false positive ranked first: precision 1/2 at recall 1/2, 2/3 at recall 1 -> 0.5 * 2/3 + 0.5 * 2/3
    assert average_precision([0.9, 0.8, 0.7], [False, True, True], 2) == pytest.approx(2 / 3)
    # VOC interpolation: precision at recall r is the best precision at any recall >= r
    assert average_precision([0.9, 0.8, 0.7, 0.6], [True, False, True, True], 4) == pytest.approx(
        0.25 * 1.0 + 0.25 * 0.75 + 0.25 * 0.75)
    assert average_precision([], [], 3) == 0.0
    assert np.isnan(average_precision([], [], 0))
    with pytest.raises(ValueError, match="one entry per detection"):
        average_precision([0.5], [True, False], 1)


def test_match_detections():
    gt = np.array([[0, 0, 10, 10], [100, 100, 120, 120]])
    boxes = np.array([[0, 0, 10, 9], [1, 0, 10, 10], [100, 100, 121, 120], [50, 50, 60, 60]])
    tp = match_detections(boxes, [0.7, 0.9, 0.5, 0.95], gt, 0.5)
    # the 0.9 box claims GT 0 first, so the 0.7 duplicate is a false positive
    np.testing.assert_array_equal(tp, [False, True, True, False])
    assert not match_detections(boxes, [1, 1, 1, 1], np.zeros((0, 4))).any()


# ----------------------------------------------------------------------------------------------- config
def test_train_config_validation():
    with pytest.raises(TwinspectError, match="multiple of 32"):
        TrainConfig(imgsz=100)
    with pytest.raises(TwinspectError, match="model YAML"):
        TrainConfig(architecture="yolov8n.pt")
    with pytest.raises(TwinspectError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(TwinspectError, match="init_weights .*nothere.pt: file not found"):
        TrainConfig(init_weights="nothere.pt")
    assert TrainConfig(epochs=12).effective_close_mosaic == 3
    assert TrainConfig(epochs=2).effective_close_mosaic == 0


def test_missing_train_extra_is_named(monkeypatch, tmp_path):
    from twinspect.synth.scenes import motor_like_model
    from twinspect.train import train_detector

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ultralytics" else real(name, *a))
    with pytest.raises(BackendUnavailableError, match=r"'ultralytics'.*twinspect\[train\]"):
        train_detector(motor_like_model(), tmp_path, TrainConfig(images=2, epochs=1, imgsz=64))
    assert not (tmp_path / "dataset").exists()  # failed before rendering anything


# ----------------------------------------------------------------------------------------------- training
@pytest.mark.slow
@pytest.mark.skipif(not HAS_TRAIN, reason="training needs torch, torchvision, ultralytics and onnx (extra 'train')")
def test_tiny_training_run_exports_a_working_onnx(tmp_path):
    from twinspect.bench.detect import bench_detect
    from twinspect.core import RGBDFrame
    from twinspect.detect import create_detector
    from twinspect.detect.onnx import OnnxDetector
    from twinspect.synth.dataset import SynthConfig, generate_dataset
    from twinspect.train import RandomizationConfig, train_detector

    data = tmp_path / "bop"
    generate_dataset(data, SynthConfig(preset="small", seed=1, waypoints=2), scene_ids=[9])
    from twinspect.cad.loaders import load_assembly

    motor = load_assembly(data / "models" / "assembly.json")
    cfg = TrainConfig(images=24, epochs=1, imgsz=160, batch=8, workers=0, render_workers=1, cache=False,
                      randomization=RandomizationConfig(width=320, height=240))
    seen = []
    res = train_detector(motor, tmp_path / "det", cfg, progress=lambda *a: seen.append(a), verbose=False)
    assert res.onnx_path.is_file() and res.detector_json.is_file() and res.epochs_run == 1
    assert ("render", 24, 24) in seen and ("train", 1, 1) in seen
    doc = json.loads(res.detector_json.read_text())
    assert doc["imgsz"] == 160 and doc["class_names"] == [motor.name] and doc["model"] == "detector.onnx"
    assert doc["ultralytics_version"] and doc["training"]["images"] == 24

    det = create_detector(f"onnx:{res.onnx_path}", motor)
    assert isinstance(det, OnnxDetector) and det.imgsz == 160
    from twinspect.io.bop import load_bop_frame

    frame, _, _ = load_bop_frame(data / "scenes" / "000009", 0, data / "camera.json")
    assert isinstance(frame, RGBDFrame)
    pred = det.predict(frame.rgb)
    assert pred.boxes_xyxy.ndim == 2 and pred.boxes_xyxy.shape[1] == 4
    assert pred.scores.shape == pred.class_ids.shape == (len(pred.boxes_xyxy),)
    h, w = frame.rgb.shape[:2]
    assert np.all(pred.boxes_xyxy[:, [0, 2]] <= w) and np.all(pred.boxes_xyxy[:, [1, 3]] <= h)
    for d in det.detect(frame):
        assert d.mask.shape == (h, w) and 0 <= d.score <= 1

    report = bench_detect(res.onnx_path, data)
    assert report["n_frames"] == 2 and report["n_gt"] == 2 and report["imgsz"] == 160
    assert 0.0 <= report["map50"] <= 1.0 and report["ms"]["inference_median"] > 0
